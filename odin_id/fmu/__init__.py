"""FMU export of the ODIN model (FMI 2.0 and 3.0, Model Exchange and Co-Simulation): see docs/fmu.md.

The standard calls::

    from odin_id.fmu import export_fmu, check_fmu
    export_fmu(load_params(), "odin.fmu", fmi_version=3, kind="both", inputs="thrusters")
    check_fmu("odin.fmu").max_abs_diff          # per-state |FMU - native| for ME and CS

Modules: ``variables`` (the variable table), ``sources`` (CasADi code generation, config.h, model.c;
the shared FMI layer is in ``c/``), ``description`` (modelDescription.xml, buildDescription.xml),
``export`` (compile, zip), ``check`` (validation and comparison with the native simulator).
"""

from odin_id.fmu.check import CheckResult, check_fmu
from odin_id.fmu.export import ExportResult, FmuBuildError, export_fmu

__all__ = ["export_fmu", "ExportResult", "FmuBuildError", "check_fmu", "CheckResult"]
