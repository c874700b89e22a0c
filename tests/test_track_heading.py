"""pool_heading with the vehicle tilted and seen obliquely: the stripe's image is built point by point
(scipy's Z-Y-X rotation, each stripe point's own refracted ray for its visibility and its projection),
independently of the centroid model."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from odin_id.runs import CameraSetup
from video.calibration import (CameraModel, fit_surface_homography, project_surface_points, project_underwater_points,
                               surface_crossing)
from video.track import SPHERE_RADIUS_M, pool_heading

K = np.array([[700.0, 0.0, 639.5], [0.0, 700.0, 359.5], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def camera():
    cam = CameraModel(K, np.zeros(5), np.array([12.5, 8.0, 10.0]), np.eye(3), (1280, 720))
    pool = np.array([[x, y] for x in (6.0, 12.5, 19.0) for y in (3.0, 8.0, 13.0)])
    setup = CameraSetup(cam.position_m, project_surface_points(pool, cam), pool, K, None)
    return cam, setup, fit_surface_homography(setup.points_pixel, setup.points_pool, K, None)


def _stripe_image(cam, centre, yaw, pitch, roll):
    """Foreshortening-weighted image centroid of the visible stripe points inside 0.75 radii."""
    th = np.radians(np.linspace(0.0, 81.0, 200))
    nb = np.stack([np.sin(th), np.zeros_like(th), -np.cos(th)], axis=1)
    n = Rotation.from_euler("ZYX", [yaw, pitch, roll]).apply(nb)
    pts = centre + SPHERE_RADIUS_M * n
    s = surface_crossing(pts, cam.position_m)                       # each point's own ray to the camera
    v = np.column_stack([s - pts[:, :2], -pts[:, 2]])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    nv = np.einsum("ij,ij->i", n, v)
    w = np.clip(nv, 0, None) * (np.linalg.norm(n - nv[:, None] * v, axis=1) < 0.75)
    px = project_underwater_points(pts[w > 0], cam)
    return (w[w > 0, None] * px).sum(axis=0) / w.sum()


@pytest.mark.parametrize("yaw_deg, pitch_deg, roll_deg", [(30, 12, 6), (-100, 0, -12), (160, 9, 8)])
def test_tilt_is_taken_into_account(camera, yaw_deg, pitch_deg, roll_deg):
    cam, setup, hom = camera
    centre = np.array([16.0, 10.5, 2.0])
    yaw, pitch, roll = np.radians([yaw_deg, pitch_deg, roll_deg])
    mk = _stripe_image(cam, centre, yaw, pitch, roll)[None]
    args = (centre[None, :2], np.array([centre[2]]), mk, hom, setup)
    level = pool_heading(*args)[0]
    tilted = pool_heading(*args, tilt_rad=np.array([[roll, pitch]]))[0]
    err = lambda h: abs(np.degrees(np.angle(np.exp(1j * (h - yaw)))))
    assert err(tilted) < 2.0
    assert err(level) > 3.0 * err(tilted) and err(level) > 5.0        # the level model is visibly off
