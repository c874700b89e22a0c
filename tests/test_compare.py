"""Compare metrics against cases with a known answer."""

import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from conftest import holding_control

from odin_id.comparison import align_to_plan, compare_run, plan_start_time
from odin_id.controls import arcs_control, thruster_voltage_control
from odin_id.planning.plan import Arc, Plan
from odin_id.runs import THRUSTER_COLUMNS, TRUTH_COLUMNS
from odin_id.simulation import simulate
from odin_id.stages.compare import write_comparison_figures
from odin_id.thrusters import allocate, volts_from_thrust

T0 = 3.0  # plan start on the vehicle clock
START_POOL = np.array([8.0, 5.0, 0.6, 0.0, 0.0, 0.4])  # start pose in the pool


@pytest.fixture(scope="module")
def case():
    from odin_id.params import load_params

    p = load_params()
    h = holding_control(p)
    c1, c2 = h.copy(), h.copy()
    c1[[0, 1, 5]] = [6.0, 4.0, 0.2]
    c2[[0, 1, 5]] = [-6.0, -4.0, -0.2]
    arcs = (Arc(12.0, tuple(c1)), Arc(4.0, tuple(c2)))
    end = simulate(arcs_control([a.duration_s for a in arcs], [a.control for a in arcs], 0.9), p).x_final
    plan = Plan("test", (0.0,) * 12, tuple(end[:6]) + (0.0,) * 6, arcs=arcs, ramp_s=0.9)
    # logged commands: the plan sampled at 33 Hz, through allocation and the inverse maps
    t_cmd = np.arange(0.0, T0 + plan.final_time_s + 2.0, 1 / 33)
    u = plan.control_signal()(np.clip(t_cmd - T0, 0, plan.final_time_s))
    u[t_cmd < T0] = 0.0
    u[t_cmd > T0 + plan.final_time_s] = 0.0
    volts = volts_from_thrust(allocate(u, p), p)
    thr = pd.DataFrame(np.column_stack([t_cmd, volts]), columns=list(THRUSTER_COLUMNS))
    # "measured" = the vehicle driven by exactly those commands, at rest before the start, moved into the pool
    sig = thruster_voltage_control(t_cmd, volts, p, t_end=t_cmd[-1] + 1 / 33)
    x0 = np.zeros(12)
    res = simulate(sig, p, x0=x0, t_eval=np.arange(0, t_cmd[-1], 0.01))
    eta = res.x[:, :6].copy()
    c, s = np.cos(START_POOL[5]), np.sin(START_POOL[5])
    eta[:, 0], eta[:, 1] = (
        START_POOL[0] + c * res.x[:, 0] - s * res.x[:, 1],
        START_POOL[1] + s * res.x[:, 0] + c * res.x[:, 1],
    )
    eta[:, 2] += START_POOL[2]
    eta[:, 5] += START_POOL[5]
    meas = pd.DataFrame(np.column_stack([res.t, eta, res.x[:, 6:]]), columns=list(TRUTH_COLUMNS))
    return p, plan, thr, meas


def _plan_as_measurement(p, plan):
    """The plan's own trajectory (100 Hz), placed in the pool at START_POOL, plan start at T0."""
    t = np.append(np.arange(0, plan.final_time_s, 0.01), plan.final_time_s)
    x = simulate(plan.control_signal(), p, t_eval=t).x
    c, s = np.cos(START_POOL[5]), np.sin(START_POOL[5])
    eta = np.column_stack(
        [
            START_POOL[0] + c * x[:, 0] - s * x[:, 1],
            START_POOL[1] + s * x[:, 0] + c * x[:, 1],
            x[:, 2] + START_POOL[2],
            x[:, 3],
            x[:, 4],
            x[:, 5] + START_POOL[5],
        ]
    )
    return pd.DataFrame(np.column_stack([t + T0, eta]), columns=list(TRUTH_COLUMNS[:7]))


@pytest.mark.slow
def test_run_that_follows_its_plan_has_zero_deviation(case):
    p, plan, thr, meas = case
    cmp = compare_run(plan, _plan_as_measurement(p, plan), p, t0_vehicle_s=T0)
    for ch, m in cmp.metrics["measured"].items():
        assert m["rmse"] < 1e-9 and m["max_abs"] < 1e-9 and abs(m["end"]) < 1e-9, ch
    # time to reach within 0.1 m of the target: found independently on a dense grid
    t = np.linspace(0, plan.final_time_s, 20001)
    b1 = simulate(plan.control_signal(), p, t_eval=t).x[:, 0]
    t_ref = t[np.flatnonzero(np.abs(b1 - plan.target[0]) > 0.1)[-1] + 1]
    assert cmp.metrics["measured"]["b1"]["time_to_target_s"] == pytest.approx(t_ref, abs=0.1 + 1e-3)


@pytest.mark.slow
def test_constant_offset_is_reported_as_that_offset(case):
    p, plan, thr, meas = case
    df = _plan_as_measurement(p, plan)
    df["pitch_rad"] += 0.03  # an absolute channel: a constant bias shows up whole
    m = compare_run(plan, df, p, t0_vehicle_s=T0).metrics["measured"]
    for key in ("rmse", "max_abs", "end"):
        assert m["theta"][key] == pytest.approx(0.03, abs=1e-9)
    assert m["phi"]["rmse"] < 1e-9
    # positions and yaw are aligned on the start pose: a constant shift of the whole record changes nothing
    df = _plan_as_measurement(p, plan)
    df["x_m"] += 1.5
    df["z_m"] += 0.2
    m = compare_run(plan, df, p, t0_vehicle_s=T0).metrics["measured"]
    for ch in ("b1", "b2", "b3", "psi"):
        assert m[ch]["rmse"] < 1e-9


@pytest.mark.slow
def test_prediction_with_true_parameters_explains_the_run(case, table2):
    p, plan, thr, meas = case
    other = p.replace(drag_lin=(-40.0, -40.0, -40.0), drag_cubic=(-600.0,) * 3)
    cmp = compare_run(plan, meas, p, thrusters=thr, t0_vehicle_s=T0, table2=other)
    assert cmp.metrics["prediction_rmse"]["refit"] < 1e-4
    assert cmp.metrics["prediction_rmse"]["table2"] > 0.05
    # the measurement follows the plan up to the 33 Hz sampling of the commands
    assert cmp.metrics["measured"]["b1"]["rmse"] < 0.02


@pytest.mark.slow
def test_following_metrics_of_a_known_drift(case):
    """A measurement that is the plan plus a drift of 0.4 m along pool x growing linearly in time."""
    p, plan, thr, meas = case
    df = _plan_as_measurement(p, plan)
    s = (df["t_s"] - T0) / plan.final_time_s
    df["x_m"] += 0.4 * s
    cmp = compare_run(plan, df, p, t0_vehicle_s=T0)
    f = cmp.metrics["following"]
    assert f["final_position_error_m"] == pytest.approx(0.4, abs=1e-6)
    np.testing.assert_allclose(f["final_position_error_pool_m"], [0.4, 0.0, 0.0], atol=1e-6)
    # along the start -> target direction of the plan frame, which is the pool frame turned by -0.4 rad
    e_plan = 0.4 * np.array([np.cos(-START_POOL[5]), np.sin(-START_POOL[5])])
    u = np.asarray(plan.target[:2]) / np.linalg.norm(plan.target[:2])
    assert f["final_along_travel_m"] == pytest.approx(e_plan @ u, abs=1e-6)
    assert f["path_deviation_max_m"] == pytest.approx(0.4, abs=1e-6)
    assert f["path_deviation_rmse_m"] == pytest.approx(
        0.4 * np.sqrt(np.mean((cmp.t / cmp.t[-1]) ** 2)), rel=1e-6
    )
    assert f["target_reached_s"] is None and f["complete"] and not cmp.warnings


@pytest.mark.slow
def test_recording_shorter_than_plan_is_compared_over_the_overlap(case):
    p, plan, thr, meas = case
    df = _plan_as_measurement(p, plan)
    stop = T0 + 0.6 * plan.final_time_s
    cmp = compare_run(plan, df[df["t_s"] <= stop], p, t0_vehicle_s=T0)
    assert [w["code"] for w in cmp.warnings] == ["recording-shorter-than-plan"]
    assert cmp.t[-1] == pytest.approx(df["t_s"][df["t_s"] <= stop].iloc[-1] - T0)
    f = cmp.metrics["following"]
    assert not f["complete"] and f["plan_time_s"] == pytest.approx(plan.final_time_s)
    assert f["path_deviation_max_m"] < 1e-9  # the part recorded follows the plan exactly
    with pytest.raises(ValueError, match="covers only"):
        compare_run(plan, df[df["t_s"] <= T0 + 0.5], p, t0_vehicle_s=T0)


def test_plan_start_detection(case):
    p, plan, thr, meas = case
    assert plan_start_time(thr) == pytest.approx(T0, abs=1 / 33 + 1e-9)
    with pytest.raises(ValueError, match="never change"):
        plan_start_time(thr.iloc[:10])


def test_alignment_is_a_rigid_motion():
    eta = np.array([[3.0, 2.0, 0.5, 0.1, 0.0, 1.0], [4.0, 2.0, 0.7, 0.1, 0.0, 1.0]])
    a = align_to_plan(eta, np.zeros(6))
    np.testing.assert_allclose(a[0], [0, 0, 0, 0.1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(a[1, :3], [np.cos(-1.0), np.sin(-1.0), 0.2], atol=1e-12)


@pytest.mark.slow
def test_figures_are_written(case, tmp_path):
    p, plan, thr, meas = case
    cmp = compare_run(plan, meas, p, thrusters=thr, t0_vehicle_s=T0)
    paths = write_comparison_figures(cmp, tmp_path)
    assert set(paths) == {"channels", "controls", "path"}
    for f in paths.values():
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_figures_leave_the_backend_alone(tmp_path):
    # the figures are Figure objects saved without pyplot: the user's backend stays unselected
    code = f"""
import sys, matplotlib, numpy as np
from matplotlib.figure import Figure
from odin_id.comparison import Comparison, comparison_figures
import odin_id.stages.compare
t = np.linspace(0, 1, 5)
poses = np.column_stack([t, t, 0 * t, 0 * t, 0 * t, t])
cmp = Comparison(t, poses, poses + 0.01, {{"refit": poses}}, np.zeros((5, 6)), None, {{}}, 0.0,
                 (0.0, np.zeros(3)))
figs = comparison_figures(cmp)
assert set(figs) == {{"channels", "controls", "path"}}
assert all(isinstance(f, Figure) for f in figs.values())
assert [len(f.axes) for f in figs.values()] == [6, 6, 1]
odin_id.stages.compare.write_comparison_figures(cmp, {str(tmp_path)!r})
assert "matplotlib.pyplot" not in sys.modules
get = getattr(matplotlib.rcParams, "_get_backend_or_none", None)
assert get is None or get() is None
"""
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "MPLBACKEND": ""})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["channels.png", "controls.png", "path.png"]
