"""ODIN toolkit: model, parameters, thrusters, simulation, fusion, identification and FMU export.

The standard call::

    from odin_id import load_params, simulate
    from planning.plan import read_plan
    plan = read_plan("plan.json")
    res = simulate(plan.control_signal(), load_params(), x0=plan.start)
    res.x[-1]          # final 12-state

See ``docs/architecture.md`` for the module map.
"""
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("odin-id")
except PackageNotFoundError:  # running from a checkout without installing
    __version__ = "0.1.0+checkout"

from odin_id.params import VehicleParams, load_params, save_params  # noqa: E402


def __getattr__(name):
    # ``simulate`` pulls in scipy.integrate (0.4-1 s); load it on first use so that commands that
    # never simulate (odin track, odin --help) start quickly.
    if name == "simulate":
        from odin_id.simulate import simulate
        return simulate
    raise AttributeError(f"module 'odin_id' has no attribute {name!r}")


__all__ = ["VehicleParams", "load_params", "save_params", "simulate", "__version__"]
