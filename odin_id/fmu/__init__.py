"""FMU export of the ODIN model (FMI 2.0 and 3.0): see docs/fmu.md."""
