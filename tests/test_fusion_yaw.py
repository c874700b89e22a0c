"""Yaw channel of the fusion with a bad video heading: the IMU must not be dragged or locked out."""

import _idsim
import numpy as np
import pytest

from odin_id.fusion import fuse, smooth_axes
from odin_id.measurements import video_heading_channel
from odin_id.model import wrap_angle
from odin_id.stages.fuse import truth_errors


@pytest.fixture(scope="module")
def slow_yaw():
    """A run without horizontal thrust: the heading changes slowly, the IMU follows all the time."""
    return _idsim.make_run(40.0, 5, quiet_axes=("h",))


def _imu_yaw_error(run):
    ti = run.imu.t_s.to_numpy()
    return wrap_angle(run.imu.yaw_rad.to_numpy() - np.interp(ti, run.truth.t_s, np.unwrap(run.truth.yaw_rad)))


def _bad_heading(track, truth, rng, offset_deg, wander_deg, flip_frac):
    """A tracker-like heading: constant offset, slow correlated wander, and flipped (wrong-end) reads."""
    tr = track.copy()
    tv = tr.t_s.to_numpy()
    yaw = np.interp(tv, truth.t_s, np.unwrap(truth.yaw_rad.to_numpy()))
    wander = np.deg2rad(wander_deg) * np.sin(2 * np.pi * tv / 7.0 + 1.0)
    h = yaw + np.deg2rad(offset_deg) + wander + rng.normal(0, np.deg2rad(3.0), tv.size)
    flip = rng.uniform(size=tv.size) < flip_frac
    h[flip] += np.deg2rad(rng.uniform(100, 180, flip.sum()))
    tr["heading_rad"] = np.where(np.isfinite(tr.heading_rad), wrap_angle(h), np.nan)
    tr["heading_confidence"] = 1.0
    return tr


@pytest.mark.slow
def test_biased_wandering_heading_does_not_drag_the_imu_yaw(slow_yaw, rng):
    run = slow_yaw
    true_bias_deg = np.rad2deg(np.mean(_imu_yaw_error(run)))
    imu_rms_deg = np.rad2deg(np.sqrt(np.mean(_imu_yaw_error(run) ** 2)))
    good = fuse(run.track, run.depth, run.imu)
    # a good heading (2 deg white noise) finds the IMU bias and beats the raw IMU
    assert abs(good.summary["imu_yaw_bias"]["mean_deg"] - true_bias_deg) < 0.5
    assert truth_errors(good.state, run.truth)["yaw_deg"] < 0.5
    tr = _bad_heading(run.track, run.truth, rng, offset_deg=-18.0, wander_deg=25.0, flip_frac=0.03)
    bad = fuse(tr, run.depth, run.imu)
    eb = truth_errors(bad.state, run.truth)
    # a heading 18 deg off that wanders by 25 deg cannot tell the IMU bias: the fused yaw is no
    # worse than the IMU alone (the old pass-1 bias followed the heading: tens of degrees)
    assert eb["yaw_deg"] < imu_rms_deg + 0.5, (eb["yaw_deg"], imu_rms_deg)
    assert abs(bad.summary["imu_yaw_bias"]["mean_deg"]) < abs(true_bias_deg) + 1.0
    assert max(eb["body_velocity_mps"]) < 0.01
    assert bad.summary["video_heading"]["scatter_deg"] > 10.0  # the real scatter, not 3 deg
    assert abs(np.rad2deg(bad.summary["video_heading"]["offset_rad"]) + 18.0) < 8.0
    assert bad.summary["sources"]["video_heading"]["outliers_removed"] > 0
    assert np.abs(bad.state.r_radps).max() < 0.5  # no aliased spin


@pytest.mark.slow
def test_spinning_run_with_flipped_heading_reads_keeps_the_rate_physical(rng):
    run = _idsim.make_run(30.0, 5)  # spins: the IMU is rate limited most of the time
    ref = run.track.copy()
    ref["heading_rad"] = np.where(ref.lost == 0, 0.0, np.nan)  # the heading seen in every frame
    ref = _bad_heading(ref, run.truth, rng, offset_deg=0.0, wander_deg=0.0, flip_frac=0.0)
    flipped = _bad_heading(
        ref.assign(heading_rad=np.where(ref.lost == 0, 0.0, np.nan)),
        run.truth,
        rng,
        offset_deg=0.0,
        wander_deg=0.0,
        flip_frac=0.05,
    )
    eref = truth_errors(fuse(ref, run.depth, run.imu).state, run.truth)
    res = fuse(flipped, run.depth, run.imu)
    e = truth_errors(res.state, run.truth)
    assert res.summary["sources"]["video_heading"]["outliers_removed"] >= 0.5 * 0.05 * len(ref)
    assert e["yaw_deg"] < max(2 * eref["yaw_deg"], 2.0), (e["yaw_deg"], eref["yaw_deg"])
    assert np.abs(res.state.r_radps).max() < np.abs(run.truth.r_radps).max() + 0.3


def test_heading_outlier_screen_and_wrap():
    t = np.arange(0, 10, 1 / 15)
    z = wrap_angle(np.pi - 0.3 + 0.6 * t)  # spins through +-pi
    z[[20, 21, 22, 80]] = wrap_angle(z[[20, 21, 22, 80]] + np.pi * 0.8)
    ch, n = video_heading_channel((5, t, z, np.full(t.size, 0.05), True, "video_heading"), 0.0, 3.0)
    assert n == 4
    assert not np.isin(t[[20, 21, 22, 80]], ch[1]).any()
    ch, n = video_heading_channel((5, t, z, np.full(t.size, 0.05), True, "video_heading"), 0.1, 3.0)
    assert np.allclose(wrap_angle(ch[2] - (np.pi - 0.3 + 0.6 * ch[1]) + 0.1), 0, atol=1e-9)
    assert np.allclose(ch[3], np.deg2rad(3.0))


def test_gate_reopens_instead_of_locking_a_sensor_out():
    # the filter is started 90 deg wrong and confident; a pure gate rejects the good sensor forever
    t = np.arange(0, 6, 0.03)
    z = 0.2 * np.sin(t)
    chans = [(0, np.arange(t.size), z, np.full(t.size, 0.005), True, "yaw")]
    x0, p0 = np.array([[np.pi / 2, 0, 0]]), np.diag([1e-6, 1e-6, 1e-6])[None]
    locked = smooth_axes(t, chans, np.array([2.0]), 5.0, x0, p0)
    assert locked["rejected"]["yaw"] > 0.9 * t.size
    r = smooth_axes(t, chans, np.array([2.0]), 5.0, x0, p0, gate_reopen=10)
    assert r["reopened"][0] >= 1 and r["rejected"]["yaw"] <= 20
    err = wrap_angle(r["xs"][30:, 0, 0] - z[30:])
    assert np.sqrt(np.mean(err**2)) < 0.01
