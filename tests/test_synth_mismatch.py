"""odin synth --truth-model: each mismatch effect checked against an independent measurement of the truth.

References: the foundation model (odin_id.model.rhs, odin_id.synthesis.truth.simulate_truth) for the
right-hand side with every effect off; hand-written force laws, time constants and rotations for the
effects, measured from the integrated truth (states, thrusts, logged attitude), not from the code's own
formulas.
"""

import json

import numpy as np
import pandas as pd
import pytest

from odin_id.cli.main import main
from odin_id.model import body_to_pool, rhs
from odin_id.params import THRUSTER_NAMES, load_params
from odin_id.synthesis.mismatch import (
    EFFECTS,
    TYPICAL_SPEED_MPS,
    ThrusterCurve,
    curve_thrust_from_info,
    draw_mismatch,
    fit_thruster_curve,
    mismatch_rhs,
    parse_truth_model,
    simulate_mismatch_truth,
)
from odin_id.synthesis.mismatch import _physics as physics
from odin_id.synthesis.sensors import SensorSpec, imu_log
from odin_id.synthesis.truth import TetherDrag, perturb_params, simulate_truth
from odin_id.thrusters import control_from_volts, thrust_from_volts

NO_TETHER = TetherDrag(0.0)


def _rest(depth=2.5):
    x0 = np.zeros(12)
    x0[:3] = [10.0, 8.0, depth]
    return x0


def test_rhs_without_effects_is_the_model(table2, rng):
    """Reference: odin_id.model.rhs (generated from the CasADi equations); mismatch_rhs is written apart."""
    truth = perturb_params(table2, rng)
    c = physics(truth, draw_mismatch("", truth, 0))
    for _ in range(20):
        x = np.r_[rng.uniform(0, 5, 3), rng.uniform(-0.6, 0.6, 3), rng.normal(0, 0.3, 6)]
        volts = rng.uniform(-5, 5, 8)
        f = rng.normal(0, 0.5, 3)
        u = control_from_volts(volts, truth)
        u[:3] += f
        assert np.allclose(
            mismatch_rhs(x, thrust_from_volts(volts, truth), f, c), rhs(x, u, truth), atol=1e-12
        )


def test_simulation_without_effects_matches_the_default_truth(table2):
    """Reference: simulate_truth (odin_id.simulation on the model) over the same closed loop, tether on."""
    truth = perturb_params(table2, np.random.default_rng(3))
    volts = np.array([3.0, -2.0, -3.0, 2.5, 1.0, 1.5, 1.0, 0.5])

    def commander(t, x):
        return volts if t < 1.5 else -0.5 * volts

    ref = simulate_truth(commander, truth, _rest(), 3.0, tether=TetherDrag(1.5))
    got = simulate_mismatch_truth(
        commander, truth, draw_mismatch("", truth, 0), _rest(), 3.0, TetherDrag(1.5)
    )
    assert np.max(np.abs(got.x - ref.x)) < 1e-7 and np.array_equal(got.volts, ref.volts)


def test_power_law_curves_fit_the_map_points(table2):
    """Reference: the packaged Table 2 points; least squares checked by perturbing the fitted (c, p)."""
    for tm in table2.thrusters:
        cur = fit_thruster_curve(tm, 0.4)
        v, n = np.array(tm.volts), np.array(tm.newtons)
        far = np.abs(v) >= 2.0
        assert np.all(np.abs(cur.thrust(v[far]) - n[far]) <= np.maximum(0.06 * np.abs(n[far]), 0.25))
        assert np.all(cur.thrust(np.linspace(-0.4, 0.4, 41)) == 0.0)
        assert cur.thrust(0.41) > 0 > cur.thrust(-0.41)
        fine = np.linspace(-6, 6, 1201)
        assert np.all(np.diff(cur.thrust(fine)) >= 0) and cur.thrust(6.0) == cur.thrust(5.0)
        assert (
            abs(cur.forward_exp - cur.reverse_exp) > 0.02 or abs(cur.forward_coef - cur.reverse_coef) > 0.02
        )
        # a least-squares optimum: any small change of (c, p) on one side increases that side's residual
        fwd = v > 0.4

        xs, ns = v[fwd] - 0.4, n[fwd]
        best = np.sum((cur.forward_coef * xs**cur.forward_exp - ns) ** 2)
        for dc, dp in ((1.01, 0), (0.99, 0), (1, 0.01), (1, -0.01)):
            assert np.sum((cur.forward_coef * dc * xs ** (cur.forward_exp + dp) - ns) ** 2) > best
    # the curve is not piecewise linear on the knots: between two knots it leaves the chord
    cur = fit_thruster_curve(table2.thrusters[0], 0.4)
    mid = cur.thrust(2.75)
    chord = 0.5 * (cur.thrust(2.0) + cur.thrust(3.5))
    assert abs(mid - chord) > 0.02


def test_curves_drive_the_truth_and_are_recorded(table2):
    """Reference: the thrust in the truth's own thrust output against the curve formula by hand."""
    mm = draw_mismatch("curves", table2, 4)
    d = np.array([c.dead_band_V for c in mm.curves])
    assert np.all((0.3 <= d) & (d <= 0.5)) and np.ptp(d) > 0
    volts = np.array([3.0, -2.0, 0.35, 4.5, -4.0, 1.0, -0.2, 2.0])
    tr = simulate_mismatch_truth(lambda t, x: volts, table2, mm, _rest(), 0.09, NO_TETHER)
    for i, c in enumerate(mm.curves):
        v = volts[i]
        if abs(v) <= c.dead_band_V:
            want = 0.0
        elif v > 0:
            want = c.forward_coef * (v - c.dead_band_V) ** c.forward_exp
        else:
            want = -c.reverse_coef * (-v - c.dead_band_V) ** c.reverse_exp
        assert tr.thrust[-1, i] == pytest.approx(want, abs=1e-12)
    rec = mm.recorded_params(table2)
    info = {"truth_model": mm.to_dict(table2)}
    for tm, c in zip(rec.thrusters, mm.curves):
        assert np.allclose(tm.newtons, c.thrust(np.array(tm.volts)))
        assert info["truth_model"]["thrust_at_knots"][tm.name]["thrust_N"] == pytest.approx(list(tm.newtons))
        assert curve_thrust_from_info(info, tm.name, 2.6) == pytest.approx(c.thrust(2.6))
        back = ThrusterCurve.from_dict(tm.name, json.loads(json.dumps(c.to_dict())))
        assert back == c


def test_lag_step_response_time_constant(table2):
    """Reference: tau measured from the truth's thrust after a voltage step (log-linear fit of the approach)."""
    mm = draw_mismatch("lag", table2, 2)
    assert all(0.05 <= t <= 0.3 for t in mm.lag_s) and np.ptp(mm.lag_s) > 0.01
    step = np.array([2.0, -2.0, -2.0, 2.0, 3.0, 3.0, -3.0, -3.0])
    tr = simulate_mismatch_truth(
        lambda t, x: step if t >= 0.3 else np.zeros(8), table2, mm, _rest(), 1.5, NO_TETHER
    )
    k0 = np.searchsorted(tr.t, 0.3)
    g_ss = thrust_from_volts(step, table2)
    assert np.all(tr.thrust[:k0] == 0.0)
    for i in range(8):
        tau = mm.lag_s[i]
        s = slice(k0 + 1, k0 + 1 + int(2 * tau / 0.01))  # the first two time constants
        rest = 1 - tr.thrust[s, i] / g_ss[i]
        slope = np.polyfit(tr.t[s] - 0.3, np.log(rest), 1)[0]
        assert -1 / slope == pytest.approx(tau, rel=1e-4)
    # without lag the same step gives the full thrust at once: the lagged vehicle is slower
    nolag = simulate_mismatch_truth(
        lambda t, x: step if t >= 0.3 else np.zeros(8),
        table2,
        draw_mismatch("", table2, 0),
        _rest(),
        1.5,
        NO_TETHER,
    )
    assert abs(tr.x[k0 + 20, 8] - tr.x[k0, 8]) < 0.9 * abs(nolag.x[k0 + 20, 8] - nolag.x[k0, 8])


def test_current_carries_a_vehicle_without_thrust(table2):
    """Reference: a passive body in a uniform current ends up moving with the water (drag on relative speed)."""
    mm = draw_mismatch("current=0.03", table2, 5)
    assert np.hypot(*mm.current_mps) == pytest.approx(0.03)
    tr = simulate_mismatch_truth(lambda t, x: np.zeros(8), table2, mm, _rest(3.0), 40.0, NO_TETHER)
    v_ground = (tr.x[-1, :2] - tr.x[-201, :2]) / (tr.t[-1] - tr.t[-201])  # positions over ground
    assert np.allclose(v_ground, mm.current_mps, atol=0.0005)
    still = simulate_mismatch_truth(
        lambda t, x: np.zeros(8), table2, draw_mismatch("", table2, 0), _rest(3.0), 40.0, NO_TETHER
    )
    assert np.hypot(*(still.x[-1, :2] - still.x[-201, :2])) / 2.0 < 0.001
    drawn = draw_mismatch("current", table2, 5)
    assert 0.01 <= np.hypot(*drawn.current_mps) <= 0.03


def _coast_force(params, mm, axis, speed):
    """Force on a level vehicle coasting at `speed` along `axis` [N]: (m + M_f) x its initial deceleration."""
    x0 = _rest()
    x0[6 + axis] = speed
    tr = simulate_mismatch_truth(lambda t, x: np.zeros(8), params, mm, x0, 0.03, NO_TETHER)
    # second-order fit of the velocity over 30 ms: the slope at t = 0
    a = np.polyfit(tr.t, tr.x[:, 6 + axis], 2)[1]
    return a


def test_quadratic_drag_force_law(table2):
    """Reference: the deceleration of the coasting truth at two speeds against D1 v + D2 |v| v by hand."""
    p = table2.replace(cb_m=(0.0, 0.0, table2.cb_m[2]))  # level at rest: no restoring force along surge
    mm = draw_mismatch("quadratic=surge", p, 1)
    q = mm.quadratic
    assert q.axis == 0 and q.coefficient == pytest.approx(p.drag_cubic[0] * TYPICAL_SPEED_MPS)
    mass = p.m_kg + p.added_mass_kg[0]
    for v in (0.1, 0.3):
        force = mass * _coast_force(p, mm, 0, v)
        assert force == pytest.approx(p.drag_lin[0] * v + q.coefficient * v * v, rel=1e-4)
        cubic = p.drag_lin[0] * v + p.drag_cubic[0] * v**3
        assert abs(force - cubic) > 0.02 * abs(cubic)
    # the same force as the cubic term at the typical speed; a reverse coast is the mirror image
    v0 = TYPICAL_SPEED_MPS
    force = mass * _coast_force(p, mm, 0, v0)
    assert force == pytest.approx(p.drag_lin[0] * v0 + p.drag_cubic[0] * v0**3, rel=1e-4)
    assert mass * _coast_force(p, mm, 0, -0.3) == pytest.approx(
        -(p.drag_lin[0] * 0.3 + q.coefficient * 0.09), rel=1e-4
    )


def test_added_mass_error_changes_the_inertia(table2):
    """Reference: the coast deceleration scales with 1 / (m + M_f): the drag force is the same."""
    p = table2.replace(cb_m=(0.0, 0.0, table2.cb_m[2]))
    mm = draw_mismatch("added-mass=0.1", p, 0)
    assert mm.vehicle(p).added_mass_kg == pytest.approx([77.0, 77.0, 77.0])
    a_true = _coast_force(p, mm, 1, 0.2)
    a_nom = _coast_force(p, draw_mismatch("", p, 0), 1, 0.2)
    assert a_true / a_nom == pytest.approx((p.m_kg + 70.0) / (p.m_kg + 77.0), rel=1e-5)
    drawn = draw_mismatch("added-mass", p, 3).added_mass_rel
    assert all(abs(e) <= 0.1 for e in drawn) and np.ptp(drawn) > 0


def test_imu_misalignment_rotates_the_logged_attitude(rng):
    """Reference: the rotation between the true and the logged attitude, both built by body_to_pool."""
    mm = draw_mismatch("imu", load_params(), 6)
    angle = np.linalg.norm(mm.imu_rotvec_rad)
    assert np.deg2rad(0.25) <= angle <= np.deg2rad(1.0)
    t = np.arange(0.0, 3.0 + 1e-9, 0.01)
    x = np.zeros((t.size, 12))
    x[:, 3] = 0.2 * np.sin(t)
    x[:, 4] = -0.15 * np.cos(0.7 * t)
    x[:, 5] = 0.4 * t - 1.0
    quiet = SensorSpec(
        imu_tilt_noise_deg=0, imu_tilt_bias_deg=0, imu_yaw_noise_deg=0, imu_yaw_bias_deg=0,
        imu_yaw_drift_deg_per_min=0, imu_yaw_random_walk_deg_per_rts=0, imu_yaw_rate_limit_deg_s=1e6,
    )  # fmt: skip
    log = imu_log(t, x, quiet, rng, misalignment=mm.imu_rotation())
    aligned = imu_log(t, x, quiet, rng)
    for k in range(0, len(log), 7):
        k_truth = int(round(log.t_s[k] / 0.01))
        R_true = body_to_pool(x[k_truth])
        ang = np.r_[0, 0, 0, log.roll_rad[k], log.pitch_rad[k], log.yaw_rad[k]]
        R_log = body_to_pool(ang)
        rel = R_true.T @ R_log
        assert np.allclose(rel, mm.imu_rotation(), atol=1e-9)
        assert np.arccos((np.trace(rel) - 1) / 2) == pytest.approx(angle, rel=1e-6)
        assert np.allclose(aligned.iloc[k, 1:3], x[k_truth, 3:5], atol=1e-12)


def test_parse_truth_model():
    assert parse_truth_model("all").effects == EFFECTS
    m = parse_truth_model(" Lag=0.3 , current")
    assert m.effects == ("lag", "current") and m.value("lag") == 0.3 and m.value("current") is None
    assert parse_truth_model(m.to_text()) == m
    assert parse_truth_model("all,quadratic=heave").value("quadratic") == "heave"
    assert not parse_truth_model(None) and not parse_truth_model("")
    # each size is drawn from its own stream: the same with the effect alone as with all of them
    p = load_params()
    alone, every = draw_mismatch("lag", p, 9), draw_mismatch("all", p, 9)
    assert alone.lag_s == every.lag_s and alone.curves is None and every.imu_rotvec_rad is not None
    assert draw_mismatch("lag=0.2", p, 9).lag_s == (0.2,) * 8


@pytest.mark.parametrize(
    "spec,match",
    [
        ("lagg", "unknown effect 'lagg'"),
        ("lag=9", "lag=9 must be in [0.001, 2] s"),
        ("quadratic=up", "quadratic='up': the axis must be one of surge, sway, heave"),
        ("current=-0.01", "current=-0.01 must be in [0, 0.2] m/s"),
        ("lag,lag=0.1", "effect 'lag' given twice"),
        ("imu=abc", "imu='abc' is not a number"),
    ],
)
def test_bad_truth_model_is_one_line(tmp_path, capsys, spec, match):
    out = tmp_path / "bad"
    assert main(["synth", str(out), "--excite", "--no-video", "--quiet", "--truth-model", spec]) == 2
    err = capsys.readouterr().err
    assert "--truth-model" in err and match in err and err.count("\n") == 1
    assert not out.exists() and not list(tmp_path.iterdir())
    with pytest.raises(ValueError, match="--truth-model"):
        parse_truth_model(spec)


def _run(tmp_path, name, *extra):
    out = tmp_path / name
    args = ["synth", str(out), "--excite", "--no-video", "--quiet", "--seconds", "3", "--seed", "4"]
    assert main(args + list(extra)) == 0
    return out


def test_run_folder_records_every_effect(tmp_path):
    """Reference: truth.json against truth_params.toml, truth_thrust.csv and the thruster log."""
    out = _run(tmp_path, "all", "--truth-model", "all,lag=0.2")
    info = json.loads((out / "truth.json").read_text())
    tm = info["truth_model"]
    assert tm["effects"] == list(EFFECTS) and tm["given"] == {"lag": 0.2}
    assert set(tm) >= {"curves", "lag", "quadratic", "added_mass", "current", "imu", "thrust_at_knots"}
    assert tm["lag"]["time_constant_s"] == {n: 0.2 for n in THRUSTER_NAMES}
    assert tm["undefined_truth"] == [tm["quadratic"]["replaces"]]
    assert 0.25 <= tm["imu"]["angle_deg"] <= 1.0 and 0.01 <= tm["current"]["speed_mps"] <= 0.03
    rec = load_params(out / "truth_params.toml")
    assert list(rec.added_mass_kg) == pytest.approx(tm["added_mass"]["true_added_mass_kg"])
    for t in rec.thrusters:
        assert list(t.newtons) == pytest.approx(tm["thrust_at_knots"][t.name]["thrust_N"])
    # the thrust settles on the curve of the commanded voltage (held, lag 0.2 s)
    thrust = pd.read_csv(out / "truth_thrust.csv")
    volts = pd.read_csv(out / "thrusters.csv")
    assert len(thrust) == 301
    curve = ThrusterCurve.from_dict("h1", tm["curves"]["thrusters"]["h1"])
    assert thrust["h1_N"].iloc[0] == pytest.approx(float(curve.thrust(volts["h1_V"].iloc[0])))


def test_each_effect_alone_and_the_default(tmp_path):
    """Reference: the default run (the model's structure) from the same seed.

    imu alone changes the IMU log only (the dynamics are the default's, integrated apart); current alone
    changes the path; the default run has no truth_model and no truth_thrust.csv.
    """
    base = _run(tmp_path, "base")
    info = json.loads((base / "truth.json").read_text())
    assert info["truth_model"] is None and not (base / "truth_thrust.csv").exists()
    imu = _run(tmp_path, "imu", "--truth-model", "imu")
    t0, t1 = pd.read_csv(base / "truth.csv"), pd.read_csv(imu / "truth.csv")
    assert np.max(np.abs(t0.to_numpy() - t1.to_numpy())) < 1e-6
    i0, i1 = pd.read_csv(base / "imu.csv"), pd.read_csv(imu / "imu.csv")
    d = np.abs(i0[["roll_rad", "pitch_rad"]].to_numpy() - i1[["roll_rad", "pitch_rad"]].to_numpy())
    angle = np.deg2rad(json.loads((imu / "truth.json").read_text())["truth_model"]["imu"]["angle_deg"])
    assert d.max() > 0.1 * angle and d.max() <= angle + 1e-6
    assert (base / "truth_params.toml").read_text() == (imu / "truth_params.toml").read_text()
    cur = _run(tmp_path, "cur", "--truth-model", "current=0.03")
    t2 = pd.read_csv(cur / "truth.csv")
    assert np.max(np.abs(t2[["x_m", "y_m"]].to_numpy() - t0[["x_m", "y_m"]].to_numpy())) > 1e-3


def test_help_names_every_effect(capsys):
    with pytest.raises(SystemExit):
        main(["synth", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert all(name in text for name in EFFECTS) and "--truth-model lag=0.3,current" in text
