"""The public API of each package: every listed name resolves to its module's object, lazily."""

import importlib
import subprocess
import sys

import pytest

PACKAGES = (
    "odin_id",
    "odin_id.planning",
    "odin_id.video",
    "odin_id.synthesis",
    "odin_id.stages",
    "odin_id.fusion",
    "odin_id.identification",
    "odin_id.fmu",
)


@pytest.mark.parametrize("name", PACKAGES)
def test_every_public_name_resolves(name):
    package = importlib.import_module(name)
    missing = [n for n in package.__all__ if not hasattr(package, n)]
    assert not missing, f"{name}.__all__ names what it cannot give: {missing}"
    assert set(package.__all__) <= set(dir(package))


def test_lazy_name_is_its_module_object():
    from odin_id.planning import solve_plan
    from odin_id.planning.methods import solve_plan as defined
    from odin_id.stages import track_run
    from odin_id.stages.track import track_run as track_defined

    assert solve_plan is defined and track_run is track_defined
    with pytest.raises(AttributeError, match="no attribute 'solve_plans'"):
        _ = importlib.import_module("odin_id.planning").solve_plans


def test_importing_a_package_loads_none_of_its_heavy_modules():
    # a fresh interpreter: the packages alone, and plan.json's reader, load neither CasADi nor pandas
    code = (
        "import sys, odin_id.planning, odin_id.video, odin_id.stages, odin_id.synthesis\n"
        "import odin_id.fusion, odin_id.identification, odin_id.fmu\n"
        "from odin_id.planning.plan import read_plan\n"
        "print(sorted(m for m in ('casadi', 'pandas', 'matplotlib') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_odin_help_loads_neither_pandas_nor_casadi():
    # `odin --help` imports every command module (their parsers); none may load the heavy packages
    code = (
        "import runpy, sys\n"
        "sys.argv = ['odin', '--help']\n"
        "try:\n"
        "    runpy.run_module('odin_id', run_name='__main__')\n"
        "except SystemExit as exc:\n"
        "    assert exc.code in (0, None), exc.code\n"
        "print(sorted(m for m in ('casadi', 'pandas') if m in sys.modules), file=sys.stderr)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "usage: odin" in out.stdout
    assert out.stderr.strip() == "[]"
