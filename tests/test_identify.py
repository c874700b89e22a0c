"""Identification on short synthetic runs with known truth (small, fast cases)."""

import _idsim
import numpy as np
import pytest

from odin_id.identification import (
    DEFAULT_WINDOW_S,
    control_basis,
    identify,
    parameter_layout,
    predict_windows,
)
from odin_id.identification.shooting import Shooter
from odin_id.stages.fit import fit_runs
from odin_id.thrusters import control_from_volts


@pytest.fixture(scope="module")
def run30():
    r = _idsim.make_run(30.0, 0)
    return r, _idsim.fit_run(r, "r30")


def test_control_basis_is_the_pl_maps_and_tcms(table2, rng):
    V = rng.uniform(-6, 6, (50, 8))
    M = control_basis(V, table2)
    u = M @ np.concatenate(table2.thruster_newtons)
    assert np.allclose(u, control_from_volts(V, table2), atol=1e-12)


def test_parameter_groups_and_errors(table2):
    lay = parameter_layout(table2, free=["cb"], fix=[])
    assert [n for n, f in zip(lay.names, lay.free) if f] == ["xB", "yB", "zB"]
    lay = parameter_layout(table2, fix=["thrusters"])
    # the 15 drag and CB parameters, the added masses and the pool current (cx, cy)
    assert [n for n, f in zip(lay.names, lay.free) if f][-2:] == ["current_x", "current_y"]
    assert lay.free.sum() == 15 + 3 + 2
    assert lay.free[[lay.names.index(f"Mf_{k}") for k in (1, 2, 3)]].all()
    lay = parameter_layout(table2, free=["added_mass"])
    assert [n for n, f in zip(lay.names, lay.free) if f] == ["Mf_1", "Mf_2", "Mf_3"]
    with pytest.raises(ValueError, match="unknown parameter group 'drag'"):
        parameter_layout(table2, free=["drag"])


@pytest.mark.slow
def test_fit_recovers_cb_and_rotational_drag_with_honest_intervals(run30):
    r, run = run30
    truth = r.truth_params
    start = truth.replace(cb_m=(0.0, 0.0, -0.006), rot_drag_lin=(-12.0, -12.0, -12.0))
    res = identify([run], start, free=["cb", "rot_drag_lin"])
    tab = res.table.set_index("name")
    tv = dict(zip(("xB", "yB", "zB"), truth.cb_m)) | dict(
        zip(("rot_drag_lin_1", "rot_drag_lin_2", "rot_drag_lin_3"), truth.rot_drag_lin)
    )
    for name, t in tv.items():
        row = tab.loc[name]
        assert row.ci_low <= t <= row.ci_high, (name, row.value, t, row.se)
        assert row.se >= row.crlb * (1 - 1e-9)  # never narrower than the Cramer-Rao bound
    for name in ("xB", "yB", "zB"):
        assert abs(tab.loc[name].value - tv[name]) < 3e-4
    for name in ("rot_drag_lin_1", "rot_drag_lin_2"):
        assert abs(tab.loc[name].value / tv[name] - 1) < 0.05
    assert res.params.fit["source_runs"] == ["r30"]
    assert "xB" in res.params.fit["standard_error"]
    # the covariance the Monte Carlo draws from: its diagonal is the table's se, and it is symmetric
    C = np.array(res.covariance["matrix"])
    assert sorted(res.covariance["names"]) == sorted(tv)
    np.testing.assert_allclose(np.sqrt(np.diag(C)), tab.loc[res.covariance["names"], "se"], rtol=1e-9)
    np.testing.assert_allclose(C, C.T, rtol=1e-9, atol=0)


@pytest.mark.slow
def test_unexcited_axis_is_flagged_not_returned(table2):
    r = _idsim.make_run(20.0, 1, quiet_axes=("h",))
    run = _idsim.fit_run(r, "quiet")
    res = identify([run], r.truth_params, free=["thrusters.h1", "cb"], stage2=False)
    tab = res.table.set_index("name")
    assert not any(
        n.startswith("h1@") and tab.loc[n].identifiability == "unidentifiable"
        for n in res.covariance["names"]
    )
    for v in ("-5", "-3.5", "+5"):
        assert tab.loc[f"h1@{v}V"].identifiability == "unidentifiable"
        assert "not excited" in tab.loc[f"h1@{v}V"].note
        assert tab.loc[f"h1@{v}V"].value == tab.loc[f"h1@{v}V"].start
    assert "h1@+5V" in res.params.fit["unidentifiable"]


def test_fit_of_an_unfused_run_fails_and_writes_nothing(tmp_path):
    r = _idsim.make_run(10.0, 2)
    d = _idsim.write_run(r, tmp_path / "r")
    with pytest.raises(ValueError, match="state.csv not found: run `odin fuse"):
        fit_runs([d])
    assert not (d / "derived" / "fit").exists()


def _drop_lines(run, idx):
    from dataclasses import replace

    return replace(run, t_cmd=np.delete(run.t_cmd, idx), volts=np.delete(run.volts, idx, axis=0))


def _held_and_step_lines(volts):
    """Indices of command lines inside held steps (both neighbours equal) and first lines of a step."""
    d = np.max(np.abs(np.diff(volts, axis=0)), axis=1)
    held = np.flatnonzero((d[:-1] == 0) & (d[1:] == 0)) + 1
    step = np.flatnonzero(d > 1.0) + 1
    return held, step[(step > 40) & (step < len(volts) - 40)]


@pytest.mark.slow
def test_dropped_thruster_line_is_held_or_ends_a_window(run30, table2):
    _, run = run30
    base = Shooter(run, table2, 5.0)
    held, step = _held_and_step_lines(run.volts)
    # inside a held step (the commands on both sides agree): the command is held, the window goes on
    k = held[held > 400][0]
    sh = Shooter(_drop_lines(run, k), table2, 5.0)
    assert base.n_dropped_commands == 0 and sh.n_dropped_commands == 1 and sh.n_gap_breaks == 0
    assert sh.W == base.W
    # the first line of a new step (neighbours differ: when the step came is unknown): the window ends
    k = step[0]
    sh = Shooter(_drop_lines(run, k), table2, 5.0)
    assert sh.n_dropped_commands == 1 and sh.n_gap_breaks == 1 and sh.W == base.W + 1
    assert np.any(np.isclose(sh.t_win0, run.t_cmd[k + 1]))
    # a long gap (0.6 s) ends the window even inside a held step
    k0 = next(i for i in range(40, len(run.volts) - 22) if np.all(run.volts[i : i + 22] == run.volts[i]))
    sh = Shooter(_drop_lines(run, np.arange(k0 + 1, k0 + 21)), table2, 5.0)
    assert sh.n_dropped_commands == 1 and sh.n_gap_breaks == 1 and sh.W == base.W + 1


@pytest.mark.slow
def test_fit_through_dropped_thruster_lines_keeps_its_windows_and_bars(run30):
    # about 1 % of the command lines dropped where the commands are held (10x the generator's rate):
    # the windows are those of the complete log and the fit stays within its bars
    r, run = run30
    truth = r.truth_params
    held, _ = _held_and_step_lines(run.volts)
    drop = np.random.default_rng(3).choice(
        held[(held > 40) & (held < len(run.volts) - 40)], 10, replace=False
    )
    cut = _drop_lines(run, np.sort(drop))
    start = truth.replace(cb_m=(0.0, 0.0, -0.006), rot_drag_lin=(-12.0, -12.0, -12.0))
    res = identify([cut], start, free=["cb", "rot_drag_lin"])
    win = res.windows[cut.name]
    assert win["dropped_thruster_commands"] == 10 and win["windows_ended_at_dropped_commands"] == 0
    assert win["total"] == Shooter(run, start, DEFAULT_WINDOW_S).W
    tab = res.table.set_index("name")
    for name, t in zip(("xB", "yB", "zB"), truth.cb_m):
        assert tab.loc[name].ci_low <= t <= tab.loc[name].ci_high
        assert abs(tab.loc[name].value - t) < 3e-4
    for name, t in zip(("rot_drag_lin_1", "rot_drag_lin_2", "rot_drag_lin_3"), truth.rot_drag_lin):
        assert tab.loc[name].ci_low <= t <= tab.loc[name].ci_high
        assert abs(tab.loc[name].value / t - 1) < 0.05


@pytest.mark.slow
def test_holdout_prediction_scores_the_model_not_the_track_noise(run30, table2):
    from dataclasses import replace

    r, run = run30
    good = predict_windows(run, r.truth_params, horizon_s=10.0, truth=r.truth)
    bad = predict_windows(run, table2, horizon_s=10.0, truth=r.truth)
    assert good["windows"] == bad["windows"] == 3
    assert 20.0 < good["scored_s"] <= 24.0  # 3 x (10 - 2) s minus the last window's tail
    # the track's 1 cm frame noise floors the score against the track; against the fused position
    # the true vehicle scores what it scores against the truth (within the smoother's few mm)
    assert good["position_rmse_m"] > 0.01
    assert good["position_rmse_fused_m"] < 0.6 * good["position_rmse_m"]
    assert abs(good["position_rmse_fused_m"] - good["position_rmse_truth_m"]) < 0.004
    assert good["position_rmse_truth_m"] < 0.5 * bad["position_rmse_truth_m"]
    assert good["depth_rmse_truth_m"] < 0.2 * bad["depth_rmse_truth_m"]
    # a dropped thruster-log line does not cut a prediction window (the command is held)
    k = 400
    cut = replace(run, t_cmd=np.delete(run.t_cmd, k), volts=np.delete(run.volts, k, axis=0))
    assert predict_windows(cut, r.truth_params, horizon_s=10.0)["windows"] == 3
    with pytest.raises(ValueError, match="observe_s < horizon_s"):
        predict_windows(run, table2, horizon_s=2.0, observe_s=2.0)


def test_a_bad_holdout_window_fails_before_the_fit_and_writes_nothing(tmp_path, monkeypatch):
    import odin_id.stages.fit as fit_stage
    from odin_id.stages.fuse import fuse_run

    r = _idsim.make_run(10.0, 2)
    d = _idsim.write_run(r, tmp_path / "r")
    fuse_run(d)

    def no_fit(*a, **k):
        raise AssertionError("the fit ran before the hold-out window was checked")

    monkeypatch.setattr(fit_stage, "identify", no_fit)
    with pytest.raises(ValueError, match=r"hold-out window \(--holdout-window\) must be longer than the 2 s"):
        fit_runs([d], holdout=d, holdout_horizon_s=1.0)
    assert not (d / "derived" / "fit").exists()
