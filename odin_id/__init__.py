"""ODIN toolkit: model, parameters, thrusters, simulation, fusion, identification and FMU export.

The standard call::

    from odin_id import load_params, simulate
    from odin_id.planning.plan import read_plan
    plan = read_plan("plan.json")
    res = simulate(plan.control_signal(), load_params(), x0=plan.start)
    res.x[-1]          # final 12-state

See ``docs/architecture.md`` for the module map.
"""

from odin_id.params import VehicleParams, load_params, save_params
from odin_id.simulation import simulate  # (its scipy and CasADi load on the first simulation)


def _package_version():
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("odin-id")
    except PackageNotFoundError:  # running from a checkout without installing
        return "0.1.0+checkout"


def __getattr__(name):
    # ``__version__`` needs importlib.metadata (30-60 ms): looked up on first use, so that commands
    # that don't print it start quickly.
    if name == "__version__":
        globals()["__version__"] = v = _package_version()
        return v
    raise AttributeError(f"module 'odin_id' has no attribute {name!r}")


__all__ = ["VehicleParams", "load_params", "save_params", "simulate", "__version__"]
