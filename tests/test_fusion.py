"""Fusion: the smoother against independent references, and on a synthetic run with known truth."""

import json

import _idsim
import numpy as np
import pandas as pd
import pytest

from odin_id.fusion import FusionNoise, fuse, noise_from_config, smooth_axes, transition
from odin_id.stages.fuse import fuse_run, truth_errors


def _dense_map(t, idx, z, sigma, q, x0, p0):
    """MAP of the same linear-Gaussian problem by one dense least-squares solve (no recursion)."""
    n = t.size
    rows, rhs = [], []
    L0 = np.linalg.cholesky(np.linalg.inv(p0))
    A = np.zeros((3, 3 * n))
    A[:, 0:3] = L0.T
    rows.append(A)
    rhs.append(L0.T @ x0)
    for k in range(1, n):
        F, Q = transition(t[k] - t[k - 1])
        W = np.linalg.cholesky(np.linalg.inv(q * Q)).T
        A = np.zeros((3, 3 * n))
        A[:, 3 * k : 3 * k + 3] = W
        A[:, 3 * (k - 1) : 3 * k] = -W @ F
        rows.append(A)
        rhs.append(np.zeros(3))
    for k, zk, s in zip(idx, z, sigma):
        A = np.zeros((1, 3 * n))
        A[0, 3 * k] = 1 / s
        rows.append(A)
        rhs.append(np.array([zk / s]))
    A, b = np.vstack(rows), np.concatenate(rhs)
    x = np.linalg.lstsq(A, b, rcond=None)[0].reshape(n, 3)
    cov = np.linalg.inv(A.T @ A)
    return x, np.array([cov[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] for k in range(n)])


def test_smoother_equals_dense_least_squares_with_variable_steps(rng):
    t = np.cumsum(rng.uniform(0.005, 0.08, 120))
    idx = np.sort(rng.choice(t.size, 70, replace=False))
    z = np.sin(t[idx]) + rng.normal(0, 0.05, idx.size)
    s = np.full(idx.size, 0.05)
    x0, p0 = np.array([0.0, 1.0, 0.0]), np.diag([1.0, 1.0, 1.0])
    r = smooth_axes(
        t, [(0, idx, z, s, False, "m")], np.array([0.7]), gate_sigma=1e9, x0=x0[None], p0=p0[None]
    )
    xd, Pd = _dense_map(t, idx, z, s, 0.7, x0, p0)
    assert np.allclose(r["xs"][:, 0], xd, atol=1e-8)
    assert np.allclose(r["Ps"][:, 0], Pd, rtol=0, atol=1e-5 * np.abs(Pd).max())  # dense inverse: ~1e-6


@pytest.mark.slow
def test_smoother_matches_filterpy_method_constant_step(rng):
    from filterpy.kalman import KalmanFilter

    dt, n = 0.03, 200
    t = np.arange(n) * dt
    z = 0.3 * t**2 + rng.normal(0, 0.02, n)
    F, Q = transition(dt)
    kf = KalmanFilter(dim_x=3, dim_z=1)
    kf.x = np.zeros(3)
    kf.P = np.eye(3)
    kf.F, kf.Q, kf.H, kf.R = F, 0.5 * Q, np.array([[1.0, 0, 0]]), np.array([[0.02**2]])
    # ours updates at t[0] without a prediction: give filterpy an identity first step (same thing)
    mu, cov, _, _ = kf.batch_filter(
        z, Fs=[np.eye(3)] + [F] * (n - 1), Qs=[np.zeros((3, 3))] + [0.5 * Q] * (n - 1)
    )
    xs, Ps, _, _ = kf.rts_smoother(
        mu, cov, Fs=[np.eye(3)] + [F] * (n - 1), Qs=[np.zeros((3, 3))] + [0.5 * Q] * (n - 1)
    )
    r = smooth_axes(
        t,
        [(0, np.arange(n), z, np.full(n, 0.02), False, "m")],
        np.array([0.5]),
        1e9,
        np.zeros((1, 3)),
        np.eye(3)[None],
    )
    assert np.allclose(r["xf"][:, 0], mu, atol=1e-9)
    # filterpy's method pairs Fs[k+1] with step k -> k+1 (as ours); equal for a constant step
    assert np.allclose(r["xs"][:, 0], xs, atol=1e-8)


def test_gate_counts_outliers_and_angle_wraps(rng):
    t = np.arange(300) * 0.03
    yaw = np.pi - 0.2 + 0.3 * t  # crosses +-pi
    z = (yaw + rng.normal(0, 0.01, t.size) + np.pi) % (2 * np.pi) - np.pi
    z[[50, 150]] += 1.0  # two outliers
    r = smooth_axes(
        t,
        [(0, np.arange(t.size), z, np.full(t.size, 0.01), True, "yaw")],
        np.array([1.0]),
        5.0,
        np.array([[z[0], 0.3, 0.0]]),
        np.diag([1e-2, 1e-2, 1e-2])[None],
    )
    assert r["rejected"]["yaw"] == 2
    err = (r["xs"][:, 0, 0] - yaw + np.pi) % (2 * np.pi) - np.pi
    assert np.sqrt(np.mean(err**2)) < 0.01


@pytest.fixture(scope="module")
def run40():
    return _idsim.make_run(40.0, 5)


@pytest.mark.slow
def test_fusion_accuracy_on_synthetic_run(run40):
    res = fuse(run40.track, run40.depth, run40.imu)
    e, ef = truth_errors(res.state, run40.truth), truth_errors(res.filtered, run40.truth)
    assert e["horizontal_position_m"] <= 0.015 and e["depth_m"] <= 0.01
    assert max(e["body_velocity_mps"]) <= 0.01
    assert e["roll_deg"] <= 0.5 and e["pitch_deg"] <= 0.5
    # the smoother beats the filter alone
    assert e["horizontal_position_m"] < ef["horizontal_position_m"]
    assert max(e["body_velocity_mps"]) < max(ef["body_velocity_mps"])
    # standard deviations are honest: about 95 % of position errors within 2 sd
    t = res.state.t_s.to_numpy()
    ex = res.state.x_m - np.interp(t, run40.truth.t_s, run40.truth.x_m)
    assert 0.85 < np.mean(np.abs(ex) < 2 * res.state.x_m_sd) <= 1.0
    assert set(res.summary["sources"]) >= {"video_x", "depth", "imu_roll", "imu_yaw"}


@pytest.mark.slow
def test_fusion_gaps_are_not_zeros(run40):
    tr = run40.track.copy()
    gap = (tr.t_s > 10) & (tr.t_s < 13)
    tr.loc[gap, ["x_m", "y_m"]] = np.nan
    res = fuse(tr, run40.depth, run40.imu)
    s = res.state[(res.state.t_s > 10) & (res.state.t_s < 13)]
    assert np.all(np.abs(s.x_m) > 1.0)  # interpolated through the gap, not pulled to 0
    assert s.x_m_sd.max() > 2 * res.state.x_m_sd.median()


@pytest.mark.slow
def test_bad_logs_give_clear_errors(run40):
    imu = run40.imu.copy()
    imu.loc[5, "roll_rad"] = np.nan
    with pytest.raises(ValueError, match="roll_rad.*NaN"):
        fuse(run40.track, run40.depth, imu)
    dep = run40.depth.copy()
    dep.loc[10, "t_s"] = dep.loc[3, "t_s"]
    with pytest.raises(ValueError, match="backwards"):
        fuse(run40.track, dep, run40.imu)
    with pytest.raises(ValueError, match="missing column `depth_m`"):
        fuse(run40.track, run40.depth.rename(columns={"depth_m": "d"}), run40.imu)
    with pytest.raises(ValueError, match="unknown key `video_xy`"):
        noise_from_config({"video_xy": 0.01})
    with pytest.raises(ValueError, match="positive"):
        FusionNoise(depth_m=-1.0)


@pytest.mark.slow
def test_fuse_run_writes_outputs_and_nothing_on_failure(tmp_path, run40):
    d = _idsim.write_run(run40, tmp_path / "r")
    res = fuse_run(d)
    st = pd.read_csv(d / "derived" / "state.csv")
    assert len(st) == len(res.state) and "u_mps_sd" in st.columns
    info = json.loads((d / "derived" / "fusion.json").read_text())
    assert info["truth_rmse"]["smoother"]["horizontal_position_m"] < 0.015
    bad = _idsim.write_run(run40, tmp_path / "bad")
    (bad / "imu.csv").unlink()
    with pytest.raises(ValueError, match="imu"):
        fuse_run(bad)
    assert not (bad / "derived" / "state.csv").exists()


@pytest.mark.slow
def test_cli_fuse_missing_track_is_one_line_error(tmp_path, run40, capsys):
    from odin_id.cli.main import main

    d = _idsim.write_run(run40, tmp_path / "r", with_track=False)
    assert main(["fuse", str(d)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "track.csv not found" in err[0] and "odin track" in err[0]
    assert not (d / "derived" / "state.csv").exists()
    _idsim.write_run(run40, d)
    assert main(["fuse", str(d)]) == 0
    assert "vs truth (smoother)" in capsys.readouterr().out
