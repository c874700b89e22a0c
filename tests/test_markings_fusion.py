"""Through the fusion: a vehicle painted with markings the default tracker was not built for.

The truth is a synthetic run of tests/_idsim.py (the simulated vehicle); the video headings are the
tracker's own on the project's renders (video/render.py, ``RenderEffects(markings="patch-band")``: a
bright patch on the +x side and a dark equatorial band) of that run's true attitude, moved into the
camera's view (a translation: the heading does not depend on it). The IMU yaw log is the truth plus a
0.3 deg white noise, so its own error against the truth is the bar the fused yaw is held to.
"""

import _idsim
import numpy as np
import pytest
from test_markings import PATCH_BAND, _err_deg, _headings, _render

from odin_id.fusion import fuse
from odin_id.model import wrap_angle

_DEG = np.pi / 180


@pytest.fixture(scope="module")
def run_and_clip():
    run = _idsim.make_run(10.0, 5, quiet_axes=("h",))
    tv = run.track.t_s.to_numpy()
    tr = run.truth
    cols = ["x_m", "y_m", "z_m", "roll_rad", "pitch_rad"]
    poses = np.column_stack(
        [np.interp(tv, tr.t_s, tr[c]) for c in cols]
        + [np.interp(tv, tr.t_s, np.unwrap(tr.yaw_rad.to_numpy()))]
    )
    poses[:, :2] += np.array([12.5, 8.0]) - poses[0, :2]  # into the middle of the camera's view
    return run, _render("patch-band", poses, seed=2)


def _imu(run, rng, sd_deg):
    imu = run.imu.copy()
    ti = imu.t_s.to_numpy()
    yaw = np.interp(ti, run.truth.t_s, np.unwrap(run.truth.yaw_rad.to_numpy()))
    imu["yaw_rad"] = wrap_angle(yaw + rng.normal(0, sd_deg, ti.size) * _DEG)
    return imu


def _yaw_errors(run, res, imu):
    """(RMSE, max) [deg] of the fused yaw and of the IMU yaw log over the fused interval, against the truth."""
    truth = lambda t: np.interp(t, run.truth.t_s, np.unwrap(run.truth.yaw_rad.to_numpy()))
    t = res.state.t_s.to_numpy()
    ef = wrap_angle(res.state.yaw_rad.to_numpy() - truth(t))
    ti = imu.t_s.to_numpy()
    m = (ti >= t[0]) & (ti <= t[-1])
    ei = wrap_angle(imu.yaw_rad.to_numpy()[m] - truth(ti[m]))
    stats = lambda e: (float(np.sqrt(np.mean(e**2))) / _DEG, float(np.max(np.abs(e))) / _DEG)
    return stats(ef), stats(ei)


@pytest.mark.slow
@pytest.mark.parametrize("documented", [False, True])
def test_fused_yaw_no_worse_than_the_imu(run_and_clip, documented):
    """Markings documented or not: the fused yaw's RMSE and max error are within 0.5 deg of the IMU yaw
    log's; every video heading the fusion gets is within 5 deg of the truth."""
    run, clip = run_and_clip
    h, conf = _headings(clip, PATCH_BAND if documented else None)
    ok = np.isfinite(h)
    assert np.all(_err_deg(h[ok], clip.poses[ok, 5]) <= 5.0)
    if documented:
        assert ok.mean() >= 0.5
    tr = run.track.copy()
    tr["heading_rad"] = np.where(ok, wrap_angle(h), np.nan)
    tr["heading_confidence"] = conf
    imu = _imu(run, np.random.default_rng(4), 0.3)
    res = fuse(tr, run.depth, imu)
    (f_rms, f_max), (i_rms, i_max) = _yaw_errors(run, res, imu)
    assert f_rms <= i_rms + 0.5, (f_rms, i_rms)
    assert f_max <= i_max + 0.5, (f_max, i_max)
