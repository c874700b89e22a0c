"""The fusion's heading gate: wrong video headings cannot pull a good IMU yaw off; good ones still correct it.

References: the truth is that of the synthetic runs of tests/_idsim.py (the generator's simulated vehicle,
not a rendered video), and the heading errors are injected here on purpose, drawn from chosen mixtures
(not the renderer's nor a real tracker's): the errors a tracker makes when it reads another marking as its
marker (clusters near 90 or 180 deg, uniform reads, a cluster 20 deg off) beside right reads. The IMU yaw
is built from the same truth with a known white noise, bias and drift, so its own error against the truth
is the bar the fused yaw is held to.
"""

import _idsim
import numpy as np
import pytest

from odin_id.fusion import FusionNoise, fuse
from odin_id.measurements import heading_gate_deg, video_heading_gate
from odin_id.model import wrap_angle
from odin_id.stages.fuse import fusion_warnings

_DEG = np.pi / 180


@pytest.fixture(scope="module")
def slow_yaw():
    """A 40 s run without horizontal thrust: the heading changes slowly and the IMU follows all the time."""
    return _idsim.make_run(40.0, 5, quiet_axes=("h",))


def _truth_yaw(run, t):
    return np.interp(t, run.truth.t_s, np.unwrap(run.truth.yaw_rad.to_numpy()))


def _imu(run, rng, sd_deg, bias_deg=0.0, drift_dpm=0.0):
    """The run's IMU log with its yaw replaced by truth + bias + drift + white noise."""
    imu = run.imu.copy()
    ti = imu.t_s.to_numpy()
    err = bias_deg + drift_dpm / 60 * ti + rng.normal(0, sd_deg, ti.size)
    imu["yaw_rad"] = wrap_angle(_truth_yaw(run, ti) + err * _DEG)
    return imu


def _headings(run, rng, weights, wrong_deg, frames=None):
    """The run's track with injected headings: a mixture of right reads N(0, 3 deg), a wrong cluster
    N(wrong_deg, 5 deg) and uniform reads, with the mixture `weights`; on a random `frames` fraction
    of the tracked frames (default: where the track has a heading), confidence 0.6-1."""
    tr = run.track.copy()
    tv = tr.t_s.to_numpy()
    kind = rng.choice(3, tv.size, p=weights)
    err = np.select(
        [kind == 0, kind == 1],
        [rng.normal(0, 3, tv.size), rng.normal(wrong_deg, 5, tv.size)],
        rng.uniform(-180, 180, tv.size),
    )
    if frames is None:
        has = np.isfinite(tr.heading_rad.to_numpy())
    else:
        has = (rng.uniform(size=tv.size) < frames) & (tr.lost.to_numpy() == 0)
    tr["heading_rad"] = np.where(has, wrap_angle(_truth_yaw(run, tv) + err * _DEG), np.nan)
    tr["heading_confidence"] = np.where(has, rng.uniform(0.6, 1.0, tv.size), np.nan)
    return tr


def _yaw_errors(run, res, imu):
    """(RMSE, max) [deg] of the fused yaw and of the IMU yaw log over the fused interval, against the truth."""
    t = res.state.t_s.to_numpy()
    ef = wrap_angle(res.state.yaw_rad.to_numpy() - _truth_yaw(run, t))
    ti = imu.t_s.to_numpy()
    m = (ti >= t[0]) & (ti <= t[-1])
    ei = wrap_angle(imu.yaw_rad.to_numpy()[m] - _truth_yaw(run, ti[m]))
    stats = lambda e: (float(np.sqrt(np.mean(e**2))) / _DEG, float(np.max(np.abs(e))) / _DEG)
    return stats(ef), stats(ei)


@pytest.mark.parametrize("wrong_deg", [90.0, 180.0, 20.0])
def test_wrong_headings_do_not_pull_a_good_imu_off(slow_yaw, rng, wrong_deg):
    """Headings on 45 % of the frames, 40 % right, 30 % in a wrong cluster, 30 % uniform (fewer than
    half agree with the IMU); IMU yaw good to 0.3 deg. The fused yaw is within 0.5 deg of the IMU's
    own RMSE and max error, the headings are counted as rejected and the warning fires."""
    run = slow_yaw
    imu = _imu(run, rng, 0.3)
    tr = _headings(run, rng, [0.4, 0.3, 0.3], wrong_deg, frames=0.45)
    res = fuse(tr, run.depth, imu)
    (f_rms, f_max), (i_rms, i_max) = _yaw_errors(run, res, imu)
    assert f_rms <= i_rms + 0.5, (f_rms, i_rms)
    assert f_max <= i_max + 0.5, (f_max, i_max)
    vh = res.summary["sources"]["video_heading"]
    assert not res.summary["video_heading"]["usable"]
    assert res.summary["video_heading"]["agreement_with_imu"] < 0.5
    assert vh["rejected_against_imu"] > 0
    assert vh["samples"] == int(np.isfinite(tr.heading_rad).sum())
    assert vh["rejected_by_gate"] > 0.05 * vh["samples"]
    warned = [w for w in fusion_warnings(res.summary) if w["code"] == "fusion-samples-rejected"]
    assert any(" video_heading samples " in w["message"] for w in warned)


def test_mostly_right_headings_still_correct_a_drifting_imu(slow_yaw, rng):
    """65 % right reads, the rest wrong (near 90 deg or uniform); IMU yaw with a 2.5 deg bias and a
    1 deg/min drift. The right reads pass the gate and correct the IMU (the fused yaw beats the IMU
    log by half), the wrong ones are rejected and counted."""
    run = slow_yaw
    imu = _imu(run, rng, 0.15, bias_deg=2.5, drift_dpm=1.0)
    tr = _headings(run, rng, [0.65, 0.175, 0.175], 90.0)
    res = fuse(tr, run.depth, imu)
    (f_rms, f_max), (i_rms, i_max) = _yaw_errors(run, res, imu)
    assert f_rms < 0.5 * i_rms and f_max < i_max, (f_rms, f_max, i_rms, i_max)
    assert res.summary["video_heading"]["usable"]
    vh = res.summary["sources"]["video_heading"]
    assert vh["used"] > 0.5 * vh["samples"]
    assert vh["rejected_by_gate"] > 0.2 * vh["samples"]  # the 35 % wrong reads, most of them


def test_good_headings_are_kept_and_correct_a_drifting_imu(slow_yaw, rng):
    """The track's own headings (2 deg white noise); IMU yaw with a 2.5 deg bias and a 1 deg/min drift.
    The gate throws (almost) nothing away and the fused yaw follows the headings, not the IMU's bias."""
    run = slow_yaw
    imu = _imu(run, rng, 0.15, bias_deg=2.5, drift_dpm=1.0)
    res = fuse(run.track, run.depth, imu)
    (f_rms, f_max), (i_rms, i_max) = _yaw_errors(run, res, imu)
    assert f_rms < 0.5 * i_rms and f_max < i_max, (f_rms, f_max, i_rms, i_max)
    vh = res.summary["sources"]["video_heading"]
    assert vh["rejected_by_gate"] <= 0.01 * vh["samples"]
    assert not any(" video_heading " in w["message"] for w in fusion_warnings(res.summary))
    t = res.summary["imu_yaw_bias_knots"]["t_s"]
    assert np.allclose(
        res.summary["imu_yaw_bias_knots"]["rad"], np.deg2rad(2.5 + np.array(t) / 60), atol=0.02
    )


def test_gate_threshold_and_which_samples_it_rejects():
    """Analytic case: an IMU yaw of 0 with no bias and headings at known offsets. The threshold is
    max(3 sqrt(sh^2 + si^2), 10 deg); samples beyond it are rejected where the IMU follows, kept where
    it is rate limited, and all rejected when the heading is marked unusable."""
    assert heading_gate_deg(3.0, 0.4) == pytest.approx(10.0)
    assert heading_gate_deg(6.0, 0.4) == pytest.approx(3 * np.hypot(6.0, 0.4))
    ti = np.arange(0.0, 10.0, 0.03)
    meta = {
        "imu_t": ti,
        "imu_yaw_raw": np.zeros(ti.size),
        "imu_yaw_rate_limited": ti > 8.0,
        "t_range": (0.0, 10.0),
    }
    t = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 9.0])
    z = np.deg2rad([9.0, -11.0, 14.0, 179.0, 14.0, 90.0])
    s = np.deg2rad([3.0, 3.0, 3.0, 3.0, 6.0, 3.0])
    ch = (5, t, z, s, True, "video_heading")
    noise = FusionNoise()
    out, n_rej, n_nc = video_heading_gate(ch, meta, noise, [0.0, 10.0], [0.0, 0.0])
    assert list(out[1]) == [1.0, 5.0, 9.0] and n_rej == 3 and n_nc == 1
    out, n_rej, _ = video_heading_gate(ch, meta, noise, [0.0, 10.0], [0.0, 0.0], usable=False)
    assert out[1].size == 0 and n_rej == t.size
    # a known IMU bias is removed before the comparison: a bias of 12 deg puts the 14 deg heading in
    out, _, _ = video_heading_gate(ch, meta, noise, [0.0, 10.0], np.deg2rad([-12.0, -12.0]))
    assert list(out[1]) == [1.0, 3.0, 5.0, 9.0]
