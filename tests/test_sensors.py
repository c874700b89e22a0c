"""odin_id/synthesis/sensors.py: rate limit, noise sizes, quantisation, glitches (checked against their definitions)."""

import numpy as np
import pandas as pd
import pytest

from odin_id.synthesis.sensors import (
    SensorSpec,
    depth_log,
    imu_log,
    log_glitches,
    rate_limited_angle,
    sample_times,
)


def truth(seconds=60.0, yaw_rate=0.5):
    t = np.arange(int(seconds * 100) + 1) / 100
    x = np.zeros((t.size, 12))
    x[:, 2] = 1.0 + 0.3 * np.sin(0.2 * t)
    x[:, 3] = 0.05 * np.sin(0.5 * t)
    x[:, 5] = yaw_rate * t
    return t, x


def test_rate_limited_angle_hand_case():
    t = np.arange(5) * 0.5
    a = np.array([0.0, 1.0, 1.0, 1.0, -0.2])
    out = rate_limited_angle(t, a, max_rate=0.8)  # at most 0.4 rad per step
    np.testing.assert_allclose(out, [0.0, 0.4, 0.8, 1.0, 0.6])


def test_imu_heading_limit_and_noise(rng):
    t, x = truth(60.0, yaw_rate=np.radians(20.0))  # spinning at 20 deg/s, the IMU follows at 6
    spec = SensorSpec()
    imu = imu_log(t, x, spec, rng)
    assert np.allclose(np.diff(imu["t_s"]), 0.03)
    yaw = np.unwrap(imu["yaw_rad"].to_numpy())
    slope = np.degrees(np.polyfit(imu["t_s"], yaw, 1)[0])
    assert slope == pytest.approx(6.0, abs=0.05)  # drift of at most 1 deg/min on top
    quiet = SensorSpec(imu_yaw_bias_deg=0, imu_yaw_drift_deg_per_min=0, imu_yaw_random_walk_deg_per_rts=0)
    t2, x2 = truth(60.0, yaw_rate=np.radians(2.0))  # slower than the limit: followed
    imu2 = imu_log(t2, x2, quiet, rng)
    err = np.degrees(np.unwrap(imu2["yaw_rad"]) - np.interp(imu2["t_s"], t2, x2[:, 5]))
    assert np.std(err) == pytest.approx(0.2, rel=0.1)
    droll = np.degrees(imu2["roll_rad"] - np.interp(imu2["t_s"], t2, x2[:, 3]))
    assert np.std(droll) == pytest.approx(0.1, rel=0.1)


def test_depth_noise_and_quantum(rng):
    t, x = truth()
    d = depth_log(t, x, SensorSpec(), rng)
    q = d["depth_m"].to_numpy() / 0.002
    assert np.allclose(q, np.round(q), atol=1e-6)
    err = d["depth_m"] - np.interp(d["t_s"], t, x[:, 2])
    assert abs(err.mean()) < 5e-4 and np.std(err) == pytest.approx(np.sqrt(0.003**2 + 0.002**2 / 12), rel=0.1)


def test_glitches(rng):
    df = pd.DataFrame({"t_s": sample_times(0, 300, 0.03), "a": 1.0})
    g = log_glitches(df, SensorSpec(drop_probability=0.01, duplicate_probability=0.01), rng)
    nd, nu = len(g.attrs["dropped"]), len(g.attrs["duplicated"])
    assert 50 < nd < 150 and 50 < nu < 150
    assert len(g) == len(df) - nd + nu
    assert g["t_s"].duplicated().sum() == nu
    with pytest.raises(ValueError, match="depth_noise_m"):
        SensorSpec(depth_noise_m=-1)
