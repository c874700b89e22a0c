"""`odin plan`: plan.json validity, schedules, and one-line errors with no output left behind."""

import json

import numpy as np
import pandas as pd
import pytest

from odin_id.cli.main import main
from odin_id.planning.plan import plan_from_dict, read_plan
from odin_id.planning.schedule import SCHEDULE_COLUMNS
from odin_id.simulation import simulate


def _one_line_error(capsys, needle):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("odin plan: error:"), err
    assert needle in err[0], err[0]


def test_plan_pure_json_file_and_schedule(tmp_path, capsys, table2):
    out, sched = tmp_path / "p.json", tmp_path / "s.csv"
    rc = main(
        [
            "plan",
            "--target",
            "1",
            "0.5",
            "0",
            "0",
            "0",
            "0",
            "--method",
            "pure",
            "--ramp",
            "0",
            "--out",
            str(out),
            "--schedule",
            str(sched),
            "--json",
        ]
    )
    assert rc == 0
    printed = plan_from_dict(json.loads(capsys.readouterr().out))
    plan = read_plan(out)  # the file validates as odin-plan/1
    assert printed == plan and plan.method == "pure"
    x = simulate(plan.control_signal(), table2, x0=plan.start, t_eval=[0, plan.final_time_s]).x_final
    np.testing.assert_allclose(x, plan.target, atol=1e-6)
    s = pd.read_csv(sched)
    assert list(s.columns) == list(SCHEDULE_COLUMNS)


def test_plan_stpp_writes_valid_plan(tmp_path, capsys):
    out = tmp_path / "p.json"
    rc = main(
        [
            "plan",
            "--target",
            "1",
            "0",
            "0.5",
            "0",
            "0",
            "0",
            "--switches",
            "1",
            "--starts",
            "1",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    plan = read_plan(out)
    assert plan.method == "stpp" and plan.switches == 1 and plan.ramp_s == 0.9
    assert plan.check["final_state_error"] < 1e-3 and plan.solver["starts"] == 1
    assert "plan written to" in capsys.readouterr().out


def test_infeasible_target_refused_one_line_no_file(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["plan", "--target", "1", "0", "0", "0.6", "0", "0", "--out", str(out)]) == 2
    _one_line_error(capsys, "cannot be held at rest")
    assert not out.exists()
    assert (
        main(
            [
                "plan",
                "--target",
                "1",
                "1",
                "5",
                "0",
                "0",
                "0",
                "--pool-box",
                "-1",
                "10",
                "-1",
                "10",
                "0",
                "4",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    _one_line_error(capsys, "outside the pool box: b3 = 5")
    assert (
        main(
            [
                "plan",
                "--target",
                "1",
                "1",
                "1",
                "0",
                "0",
                "0",
                "--pool-box",
                "3",
                "1",
                "0",
                "1",
                "0",
                "1",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    _one_line_error(capsys, "xmin = 3.0 must be below xmax = 1.0")
    assert not out.exists()


def test_solver_failure_exits_nonzero_and_writes_nothing(tmp_path, capsys):
    out, sched = tmp_path / "p.json", tmp_path / "s.csv"
    rc = main(
        [
            "plan",
            "--target",
            "1",
            "1",
            "0.5",
            "0",
            "0",
            "0",
            "--switches",
            "2",
            "--starts",
            "1",
            "--max-iter",
            "1",
            "--out",
            str(out),
            "--schedule",
            str(sched),
        ]
    )
    assert rc == 2
    _one_line_error(capsys, "Maximum_Iterations_Exceeded")
    assert not out.exists() and not sched.exists()
    assert list(tmp_path.iterdir()) == []


def test_pareto_front_csv_and_png(tmp_path, capsys):
    out = tmp_path / "front.csv"
    rc = main(
        [
            "plan",
            "--target",
            "1",
            "0",
            "0",
            "0",
            "0",
            "0",
            "--pareto",
            "--switches",
            "1",
            "--ramp",
            "0",
            "--starts",
            "1",
            "--energy-weights",
            "0",
            "0.05",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    f = pd.read_csv(out)
    assert list(f["energy_weight"]) == [0, 0.05] and f["success"].all()
    assert f["final_time_s"].iloc[1] > f["final_time_s"].iloc[0] + 1.0
    assert f["energy_N2s"].iloc[1] < 0.8 * f["energy_N2s"].iloc[0]
    assert (tmp_path / "front.png").stat().st_size > 1000


@pytest.mark.slow
def test_nlp_plan_and_stpp_started_from_it(tmp_path, capsys):
    nlp, stpp = tmp_path / "nlp.json", tmp_path / "stpp.json"
    assert (
        main(
            [
                "plan",
                "--target",
                "1",
                "0",
                "0.5",
                "0",
                "0",
                "0",
                "--method",
                "nlp",
                "--nodes",
                "60",
                "--out",
                str(nlp),
            ]
        )
        == 0
    )
    p_nlp = read_plan(nlp)
    assert p_nlp.method == "nlp" and p_nlp.samples is not None and not p_nlp.arcs
    assert (
        main(
            [
                "plan",
                "--target",
                "1",
                "0",
                "0.5",
                "0",
                "0",
                "0",
                "--switches",
                "2",
                "--starts",
                "1",
                "--start-from-nlp",
                "--nodes",
                "60",
                "--ramp",
                "0",
                "--out",
                str(stpp),
            ]
        )
        == 0
    )
    p = read_plan(stpp)
    assert p.check["final_state_error"] < 1e-3
    # STPP (3 constant arcs) cannot beat the time-optimal NLP on the same target by more than its grid error
    assert p.final_time_s >= 0.98 * p_nlp.final_time_s
