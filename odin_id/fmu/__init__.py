"""FMU export of the ODIN model (FMI 2.0 and 3.0, Model Exchange and Co-Simulation): see docs/fmu.md.

The standard calls::

    from odin_id.fmu import export_fmu, check_fmu
    export_fmu(load_params(), "odin.fmu", fmi_version=3, kind="both", inputs="thrusters")
    check_fmu("odin.fmu").max_abs_diff          # per-state |FMU - native| for ME and CS

Modules: ``variables`` (the variable table), ``sources`` (CasADi code generation, config.h, model.c;
the shared FMI layer is in ``c/``), ``description`` (modelDescription.xml, buildDescription.xml),
``export`` (compile, zip), ``check`` (validation and comparison with the native simulator).

Each public name is imported from its module on first use (importing the package loads nothing heavy).
"""

from odin_id._exports import lazy_exports

_NAMES = {
    "export_fmu": "export",
    "ExportResult": "export",
    "FmuBuildError": "export",
    "check_fmu": "check",
    "CheckResult": "check",
}
__getattr__, __dir__, __all__ = lazy_exports(__name__, _NAMES)
