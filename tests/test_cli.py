import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from odin_id.cli.main import main
from odin_id.params import default_params_path
from odin_id.planning.plan import read_plan
from odin_id.runs import TRUTH_COLUMNS

EXAMPLE = str(default_params_path().parent.parent / "plans" / "surge_6m.json")


def _plan_dict():
    return json.loads(open(EXAMPLE).read())


@pytest.mark.slow
def test_version_and_help():
    out = subprocess.run([sys.executable, "-m", "odin_id", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("odin ")
    out = subprocess.run([sys.executable, "-m", "odin_id", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "simulate" in out.stdout


def test_simulate_json_matches_library(capsys, table2):
    from odin_id.simulation import simulate

    assert main(["simulate", EXAMPLE, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    plan = read_plan(EXAMPLE)
    ref = simulate(plan.control_signal(), table2, x0=plan.start)
    assert out["t_final_s"] == pytest.approx(plan.final_time_s)
    np.testing.assert_allclose(out["final_state"], ref.x_final, atol=1e-12)
    assert out["final_state"][0] == pytest.approx(6.0, abs=1e-6)


def test_simulate_writes_trajectory_at_100hz(tmp_path, capsys):
    f = tmp_path / "traj.csv"
    assert main(["simulate", EXAMPLE, "--out", str(f)]) == 0
    df = pd.read_csv(f)
    assert tuple(df.columns) == TRUTH_COLUMNS
    np.testing.assert_allclose(np.diff(df.t_s)[:-1], 0.01, atol=1e-9)
    assert df.t_s.iloc[-1] == pytest.approx(read_plan(EXAMPLE).final_time_s)


def _bad(tmp_path, capsys, args, match):
    out = tmp_path / "traj.csv"
    code = main(args + ["--out", str(out)])
    err = capsys.readouterr().err
    assert code != 0
    assert len(err.strip().splitlines()) == 1 and err.startswith("odin simulate: error:")
    assert match in err
    assert not out.exists() and not list(tmp_path.glob(".traj*"))
    return err


def test_malformed_plan(tmp_path, capsys):
    f = tmp_path / "p.json"
    f.write_text("{ not json")
    _bad(tmp_path, capsys, ["simulate", str(f)], "not valid JSON")
    d = _plan_dict()
    del d["start"]
    f.write_text(json.dumps(d))
    _bad(tmp_path, capsys, ["simulate", str(f)], "missing key `start`")
    d = _plan_dict()
    d["arcs"][1]["duration_s"] = -1
    f.write_text(json.dumps(d))
    _bad(tmp_path, capsys, ["simulate", str(f)], "arcs[1].duration_s must be a number > 0")


def test_nan_control(tmp_path, capsys):
    f = tmp_path / "p.json"
    d = _plan_dict()
    d["arcs"][0]["control"][2] = float("nan")
    f.write_text(json.dumps(d))  # json writes NaN, Python reads it back
    _bad(tmp_path, capsys, ["simulate", str(f)], "NaN")


def test_singular_start_state(tmp_path, capsys):
    f = tmp_path / "p.json"
    d = _plan_dict()
    d["start"][4] = np.pi / 2
    f.write_text(json.dumps(d))
    _bad(tmp_path, capsys, ["simulate", str(f)], "theta = +-pi/2")


def test_wrong_parameter_sign(tmp_path, capsys):
    p = tmp_path / "p.toml"
    p.write_text(default_params_path().read_text().replace("rot_drag_lin = [-13.79", "rot_drag_lin = [13.79"))
    err = _bad(tmp_path, capsys, ["simulate", EXAMPLE, "--params", str(p)], "`rot_drag_lin`")
    assert "wrong sign" in err
