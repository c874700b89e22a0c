"""`odin excite` (odin_id.identification.design, odin_id.stages.excite) and its replay by `odin synth`."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from odin_id.cli.main import main
from odin_id.controls import thruster_voltage_control
from odin_id.identification.design import PERIOD_S, design_excitation, evaluate_schedule
from odin_id.planning.constraints import PoolBox
from odin_id.runs import read_experiment, read_thrusters, read_truth
from odin_id.simulation import simulate
from odin_id.stages.excite import design_excitation_file, read_excitation

BOX = PoolBox((1.0, 1.0, 0.4), (24.0, 15.0, 4.6))


@pytest.mark.parametrize(
    "args, match",
    [
        (["--seconds", "-3"], "--seconds"),
        (["--seconds", "30", "--pool-box", "1", "4", "1", "15", "0.4", "4.6"], "--pool-box 1 4 1 15"),
        (["--seconds", "30", "--pool-box", "1", "24", "1", "15", "0.4", "1.8"], "--pool-box depth"),
        (["--seconds", "30", "--start", "0.5,8,2,0"], "--start"),
        (["--seconds", "30", "--out", "x.txt"], "--out"),
    ],
)
def test_bad_options_give_one_line(tmp_path, capsys, args, match):
    """Refused before any design, with one error line on stderr naming the option (no traceback)."""
    if "--pool-box" not in args:
        args = args + ["--pool-box", "1", "24", "1", "15", "0.4", "4.6"]
    if "--out" not in args:
        args = args + ["--out", str(tmp_path / "e.csv")]
    try:
        code = main(["excite", "--quiet"] + args)
    except SystemExit as e:  # argparse's range check at parse time
        code = e.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "error:" in err[-1] and match in err[-1] and "Traceback" not in "".join(err)
    assert not (tmp_path / "e.csv").exists()


@pytest.fixture(scope="module")
def short_design(tmp_path_factory):
    d = tmp_path_factory.mktemp("excite")
    des, info = design_excitation_file(d / "excitation.csv", 20.0, BOX, seed=3, candidates=4, progress=False)
    return d, des, info


@pytest.mark.slow
def test_designed_path_stays_in_the_box_and_volts_in_the_maps(short_design, table2):
    """A second, independent simulation (scipy DOP853 of the schedule played open loop, not the design's
    RK4 closed loop) stays inside the box by the margin; every voltage is within its map."""
    d, des, info = short_design
    volts, t_s, start = read_excitation(d / "excitation.csv")
    assert np.allclose(volts, des.volts, atol=5e-4) and np.allclose(t_s, np.arange(t_s.size) * PERIOD_S)
    x0 = np.zeros(12)
    x0[:3], x0[5] = start[:3], start[3]
    sig = thruster_voltage_control(t_s, volts, table2, t_end=t_s[-1] + PERIOD_S)
    res = simulate(sig, table2, x0=x0, rtol=1e-9, atol=1e-11)
    lo, hi = np.asarray(BOX.lower) + info["margin_m"], np.asarray(BOX.upper) - info["margin_m"]
    assert np.all(res.x[:, :3] >= lo - 0.01) and np.all(res.x[:, :3] <= hi + 0.01)
    end = np.interp(des.t[-1], res.t, res.x[:, 0]), np.interp(des.t[-1], res.t, res.x[:, 1])
    assert np.hypot(end[0] - des.x[-1, 0], end[1] - des.x[-1, 1]) < 0.01  # the same path
    for i, tm in enumerate(table2.thrusters):
        assert tm.volts[0] <= volts[:, i].min() and volts[:, i].max() <= tm.volts[-1]
    assert np.all(volts[: int(2.0 / PERIOD_S)] == 0.0)  # the start rest


@pytest.mark.slow
def test_design_has_more_information_than_the_starting_excitation(short_design, table2):
    """The D-criterion of the design beats that of today's excitation with the same seed, both computed
    by evaluate_schedule (the fit's Jacobian over the whole run)."""
    _, des, info = short_design
    _, ld = evaluate_schedule(des.t, des.x, des.t_cmd, des.volts, table2)
    assert ld == pytest.approx(des.log_det, rel=1e-9)
    assert des.log_det > des.start_log_det
    assert info["log_det_information"] > info["start_log_det_information"]
    doc = json.loads((short_design[0] / "excitation.json").read_text())
    assert doc["format"] == "odin-excitation/1" and len(doc["parameters"]) == len(des.table)
    assert doc["drift_check"]["vehicles"] == 3 and doc["drift_check"]["max_deviation_m"] > 0
    # a 20 s design cannot reach the 2 % goal: the warning names what misses it
    assert doc["weak"] and doc["warnings"][0]["code"] == "excitation-weak"
    assert doc["weak"][0] in doc["warnings"][0]["message"] or len(doc["weak"]) > 8


@pytest.mark.slow
def test_synth_replays_the_schedule(short_design, tmp_path):
    """`odin synth --excite-schedule` logs exactly the schedule's voltages (where its log has the line)
    and starts at the designed pose."""
    d, des, info = short_design
    out = tmp_path / "run"
    args = ["synth", str(out), "--excite-schedule", str(d / "excitation.csv"), "--no-video", "--quiet"]
    assert main(args) == 0
    exp = read_experiment(out)
    cmd = read_thrusters(exp)
    t = cmd["t_s"].to_numpy()
    k = np.round(t / PERIOD_S).astype(int)
    v = cmd[[c for c in cmd.columns if c.endswith("_V")]].to_numpy()
    assert np.allclose(v, des.volts[k], atol=1e-6)
    truth = read_truth(exp)
    assert np.allclose(truth[["x_m", "y_m", "z_m"]].iloc[0], info["start_pose"][:3])
    assert abs(truth["t_s"].iloc[-1] - info["seconds"]) < 0.05


@pytest.mark.slow
def test_predicted_se_matches_the_fit_on_the_designed_run(tmp_path, table2):
    """The designer's predicted se against the fit's own Cramer-Rao bound on a synthetic run that replays
    the design (`odin synth --excite-schedule` on the vehicle designed for, with its sensor noise and log
    glitches, a track from truth + noise with lost frames and hidden headings, `odin fuse`, `odin fit`):
    within 30 % for most parameters, and no bias. (A short run is ill-conditioned: the fit's bound, taken
    at its estimate, moves with it; the truth is therefore the design's vehicle here, and the 90 s runs
    of benchmarks/excite_design.py, also on perturbed vehicles, are the full check.)"""
    sys.path.insert(0, str(Path(__file__).parent))
    import _idsim

    from odin_id.runs import write_csv
    from odin_id.stage_outputs import record_outputs
    from odin_id.stages.fit import fit_runs
    from odin_id.stages.fuse import fuse_run

    des = design_excitation(table2, 36.0, BOX, seed=1, n_candidates=2)
    csv = tmp_path / "excitation.csv"
    design_info = design_excitation_file(csv, 36.0, BOX, seed=1, candidates=2, progress=False)[1]
    assert design_info["log_det_information"] == pytest.approx(des.log_det, rel=1e-9)  # reproducible
    run = tmp_path / "run"
    assert (
        main(["synth", str(run), "--excite-schedule", str(csv), "--no-video", "--no-tether", "--quiet"]) == 0
    )
    tr = _idsim.track_from_truth(read_truth(run), 1)
    (run / "derived").mkdir(exist_ok=True)
    write_csv(tr, run / "derived" / "track.csv")
    (run / "derived" / "track.json").write_text('{"clock_offset_s": 0.0}')
    record_outputs(run / "derived", "track", ["track.csv", "track.json"])
    fuse_run(run)
    res, _ = fit_runs([run], table2)
    tab = res.table.set_index("name")
    pred = des.table.set_index("name")
    names = [n for n in tab.index if tab.fitted[n] and pred.fitted[n] and np.isfinite(tab.crlb[n])]
    ratio = np.array([pred.se[n] / tab.crlb[n] for n in names])
    assert len(names) > 40
    assert np.mean(np.abs(ratio - 1.0) <= 0.3) >= 0.75, dict(zip(names, np.round(ratio, 2)))
    assert 0.85 < np.median(ratio) < 1.15
