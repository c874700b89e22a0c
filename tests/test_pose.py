"""Camera pose from surface markings (odin_id.video.pose): against cameras the markings were projected
through (odin_id.video.calibration.overhead_camera, tilted, with distortion), exact and with noise."""

import numpy as np
import pytest

from odin_id.video.calibration import overhead_camera, project_surface_points
from odin_id.video.calibration_check import check_pose
from odin_id.video.pose import estimate_pose
from odin_id.video.render import PoolScene

STANDARD = (-0.10, 0.02, 0.0005, -0.0003, 0.0)
FISHEYE = (0.05, 0.01, 0.0, 0.0)


def _markings(cam):
    """The synthetic pool's markings that the camera sees (pixels, pool)."""
    pool = PoolScene().markers()
    px = project_surface_points(pool, cam)
    w, h = cam.size
    ok = np.all(np.isfinite(px), axis=1) & (px[:, 0] > 0) & (px[:, 0] < w) & (px[:, 1] > 0) & (px[:, 1] < h)
    return px[ok], pool[ok]


def _camera(distortion=STANDARD):
    return overhead_camera(
        (11.0, 7.0, 9.0),
        size=(1280, 720),
        focal_px=384,
        tilt_deg=(8.0, -4.0),
        yaw_deg=3.0,
        distortion=distortion,
    )


@pytest.mark.parametrize("distortion", [STANDARD, FISHEYE, None])
def test_exact_pixels_recover_the_camera(distortion):
    """Pixels projected exactly through a known tilted camera give back its centre (to far below a mm)
    and rotation, for both lens models and none."""
    cam = _camera(distortion if distortion is not None else (0.0,) * 5)
    px, pool = _markings(cam)
    pose = estimate_pose(px, pool, cam.matrix, distortion)
    assert np.abs(pose.position_m - cam.position_m).max() < 1e-6
    assert np.abs(pose.rotation - cam.rotation).max() < 1e-8
    assert pose.position_m[2] > 0 and pose.rmse_px < 1e-6


def test_noisy_pixels_give_an_honest_uncertainty():
    """With 0.5 px Gaussian noise on the pixels, the reported 1-sd is the error's size: over 50 draws
    the RMS of error / sd per coordinate lies in [0.6, 1.6], and the errors are below 5 sd."""
    cam = _camera()
    px, pool = _markings(cam)
    rng = np.random.default_rng(7)
    z = []
    for _ in range(50):
        pose = estimate_pose(px + rng.normal(0.0, 0.5, px.shape), pool, cam.matrix, cam.distortion)
        z.append((pose.position_m - cam.position_m) / pose.sd_m)
    z = np.array(z)
    ratio = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio
    assert np.abs(z).max() < 5


def test_mismatch_with_the_given_position():
    """camera-position-mismatch when the given position is 0.3 m from the camera, not when 0.05 m."""
    cam = _camera()
    px, pool = _markings(cam)
    pose = estimate_pose(px, pool, cam.matrix, cam.distortion)
    far = check_pose(pose, cam.position_m + [0.3, 0.0, 0.0])
    near = check_pose(pose, cam.position_m + [0.0, 0.03, 0.04])
    assert [w["code"] for w in far["warnings"]] == ["camera-position-mismatch"]
    assert abs(far["distance_m"] - 0.3) < 1e-6
    assert near["warnings"] == [] and abs(near["distance_m"] - 0.05) < 1e-6


def test_few_markings_make_an_uncertain_pose():
    """Four markings close together in a corner of the image fix the pose poorly: camera-pose-uncertain."""
    cam = _camera()
    pool = np.array([[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.2]])
    px = project_surface_points(pool, cam)
    pose = estimate_pose(px, pool, cam.matrix, cam.distortion)
    assert pose.sd_max_m > 0.1
    assert "camera-pose-uncertain" in [w["code"] for w in check_pose(pose)["warnings"]]


def test_mirrored_pool_frame_is_refused():
    """Pool x and y swapped (a left-handed frame) put the only fitting camera under the water: refused."""
    cam = _camera()
    px, pool = _markings(cam)
    with pytest.raises(ValueError, match="above the water"):
        estimate_pose(px, pool[:, ::-1], cam.matrix, cam.distortion)
