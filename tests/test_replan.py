"""odin replan: same start and target, the refit model, a new plan + schedule; nothing written on failure."""

import json

import numpy as np
import pandas as pd
import pytest

from odin_id.cli.main import main
from odin_id.params import save_params
from odin_id.planning.plan import read_plan, write_plan
from odin_id.planning.pure import solve_pure
from odin_id.runs import PoolGeometry, write_experiment
from odin_id.simulation import simulate
from odin_id.stages.replan import replan_run


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, table2):
    d = tmp_path_factory.mktemp("run")
    target = np.r_[1.5, 0.0, 0.0, np.zeros(9)]
    pure = solve_pure(table2, np.zeros(12), target, ramp_s=0.9)
    assert pure.success
    write_plan(pure.plan, d / "plan.json")
    write_experiment(d, name="replan-test", pool=PoolGeometry(25.0, 16.0, 5.0), plan="plan.json")
    refit = table2.replace(drag_lin=(-35.0, -35.0, -30.0), drag_cubic=(-700.0,) * 3)
    save_params(refit, d / "refit.toml")
    return d, refit


@pytest.mark.slow
def test_replan_reaches_the_target_on_the_refit_model(run_dir):
    d, refit = run_dir
    res = replan_run(d, params_path=d / "refit.toml", method="stpp", switches=2, starts=2)
    assert res.success, res.message
    new = read_plan(res.plan_path)
    assert new.params["sha256"] == refit.sha256
    end = simulate(new.control_signal(), refit, x0=new.start).x_final
    np.testing.assert_allclose(end, new.target, atol=1e-3)  # independent re-simulation
    assert res.new_miss["position_m"] < 1e-3 and not res.warnings
    # the original plan, made for Table 2, misses on the refit model: the split by group is that of an
    # independent re-simulation of the original plan
    orig = read_plan(d / "plan.json")
    x = simulate(orig.control_signal(), refit, x0=orig.start).x_final - np.asarray(orig.target)
    assert res.original_miss["position_m"] == pytest.approx(np.linalg.norm(x[:3]), rel=1e-6)
    assert res.original_miss["velocity_mps"] == pytest.approx(np.linalg.norm(x[6:9]), rel=1e-6)
    assert res.original_miss["position_m"] > 10 * res.new_miss["position_m"]
    assert res.figure_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    sched = pd.read_csv(res.schedule_path)
    assert np.diff(sched.t_s).max() == pytest.approx(0.03)
    summary = json.loads(res.summary_path.read_text())
    assert summary["new_time_s"] == pytest.approx(new.final_time_s)
    assert set(summary["original_miss_on_refit_model"]) == {
        "position_m",
        "attitude_rad",
        "velocity_mps",
        "rates_radps",
    }
    assert summary["warnings"] == []


def test_miss_is_split_by_units():
    """An end state off by known amounts per group: each group's norm, angles wrapped, never mixed."""
    from odin_id.comparison import describe_miss, miss_by_group

    target = np.zeros(12)
    x = np.array([3.0, 4.0, 0.0, 2 * np.pi + 0.1, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, np.radians(2.0), 0.0])
    m = miss_by_group(x, target)
    assert m["position_m"] == pytest.approx(5.0)
    assert m["attitude_rad"] == pytest.approx(0.1)
    assert m["velocity_mps"] == pytest.approx(0.5)
    assert m["rates_radps"] == pytest.approx(np.radians(2.0))
    assert describe_miss(m) == "position 5 m, attitude 5.73 deg, velocity 0.5 m/s, rates 2 deg/s"


def test_replan_without_fit_or_with_infeasible_target_writes_nothing(run_dir, tmp_path, capsys, table2):
    d, _ = run_dir
    assert main(["replan", str(d)]) == 2  # no derived/fit/params.toml
    assert "run `odin fit` first" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    plan = read_plan(d / "plan.json").replace(target=(1.0, 0.0, 0.0, 1.2) + (0.0,) * 8)  # 69 deg roll at rest
    write_plan(plan, bad / "plan.json")
    write_experiment(bad, name="bad", pool=PoolGeometry(25.0, 16.0, 5.0), plan="plan.json")
    assert main(["replan", str(bad), "--params", str(d / "refit.toml"), "--starts", "1"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert not (bad / "derived" / "replan" / "plan.json").exists()
