"""pool_heading with the vehicle tilted and seen obliquely: the stripe's image is built point by point
(scipy's Z-Y-X rotation, each stripe point's own refracted ray for its visibility and its projection),
independently of the centroid model."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from odin_id.params import HULL_RADIUS_M
from odin_id.runs import CameraSetup
from odin_id.video.calibration import (
    CameraModel,
    fit_surface_homography,
    project_surface_points,
    project_underwater_points,
    surface_crossing,
)
from odin_id.video.heading import pool_heading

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
    pts = centre + HULL_RADIUS_M * n
    s = surface_crossing(pts, cam.position_m)  # each point's own ray to the camera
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
    assert err(level) > 3.0 * err(tilted) and err(level) > 5.0  # the level model is visibly off


@pytest.fixture(scope="module")
def rendered():
    """A clean 1280x720 render of the pool (no water effects) with its calibration, as the tracker sees it."""
    from odin_id.video.background import background_model
    from odin_id.video.calibration import overhead_camera
    from odin_id.video.detect import to_gray
    from odin_id.video.render import PoolScene, RenderEffects, Renderer, measure_markers

    cam = overhead_camera(
        (12.5, 8.0, 10.0), size=(1280, 720), focal_px=384.0, distortion=(-0.1, 0.02, 0, 0, 0)
    )
    r = Renderer(cam, PoolScene(), RenderEffects.none(), seed=3, duration_s=1.0)
    px, pool = measure_markers(r, np.random.default_rng(0), click_px=0.0)
    setup = CameraSetup(cam.position_m, px, pool, cam.matrix, cam.distortion)
    hom = fit_surface_homography(px, pool, cam.matrix, cam.distortion)
    empty = to_gray(np.clip(np.round(r.background), 0, 255).astype(np.uint8))
    return r, setup, hom, background_model([empty] * 3)


def _render_marker(rendered, roll_deg, pitch_deg, yaw_deg):
    """Render ODIN at an attitude; detect it and its marker as the tracker does. Returns what pool_heading needs."""
    from odin_id.video.detect import marker_centroid, marker_response, measure_sphere, to_gray
    from odin_id.video.geometry import image_to_pool, sphere_radius_px
    from odin_id.video.track import PixelTrack

    r, setup, hom, bg = rendered
    roll, pitch, yaw = np.radians([roll_deg, pitch_deg, yaw_deg])
    frame, info = r.render(0, np.array([15.0, 10.0, 1.0, roll, pitch, yaw]))
    g = to_gray(frame)
    u, v = info["centre_px"]
    det = measure_sphere(
        g, bg, u, v, sphere_radius_px(hom, setup.position_m, 1.0, setup.matrix, setup.distortion)(u, v)
    )
    assert det.success
    resp = marker_response(g, det)
    mk = marker_centroid(*resp, det)
    one = lambda x: np.array([x], float)
    px = PixelTrack(
        one(det.u_px),
        one(det.v_px),
        one(det.radius_px),
        one(1.0),
        np.array([False]),
        one(mk.angle_rad),
        one(mk.confidence),
        one(np.nan),
        one(np.nan),
        one(np.nan),
        1,
        one(mk.u_px),
        one(mk.v_px),
        [(resp[0].astype(np.float16), resp[1], resp[2])],
    )
    xy = image_to_pool(np.array([[det.u_px, det.v_px]]), np.array([1.0]), hom, setup)
    return px, xy, np.array([[roll, pitch]]), yaw


@pytest.mark.slow
@pytest.mark.parametrize("yaw_deg", [20.0, 110.0, -100.0])
def test_mounts_left_out_of_the_marker_at_large_tilt(rendered, yaw_deg):
    """Rolled by 30 deg, the dark thruster mounts on the raised side of the equator enter the marker search
    disc and pull the centroid (errors of 45-155 deg at two of these yaws); tilt_marker leaves their band out:
    within 15 deg at every yaw, and never worse."""
    from odin_id.video.heading import tilt_marker

    _, setup, hom, _ = rendered
    px, xy, tilt, yaw = _render_marker(rendered, 30.0, 0.0, yaw_deg)
    mu, mv, _ = tilt_marker(px, np.column_stack([xy, [1.0]]), tilt, hom, setup)
    err = lambda m: abs(
        np.degrees(
            np.angle(np.exp(1j * (pool_heading(xy, np.array([1.0]), m, hom, setup, tilt_rad=tilt)[0] - yaw)))
        )
    )
    plain = err(np.column_stack([px.marker_u_px, px.marker_v_px]))
    masked = err(np.column_stack([mu, mv]))
    print(f"yaw {yaw_deg}: heading error {plain:.1f} deg with the mounts, {masked:.1f} deg without")
    assert masked < 15.0 and masked <= plain + 1.0


@pytest.mark.slow
def test_heading_sensitivity_flags_unobservable_attitudes(rendered):
    """Pitched 30 deg, at some yaws the visible stripe's centroid hardly moves as the vehicle turns: the
    sensitivity pool_heading reports falls far below a level vehicle's (and so does the confidence)."""
    _, setup, hom, _ = rendered
    sens = {}
    for att in ((0.0, 0.0, 20.0), (0.0, 30.0, 20.0)):
        px, xy, tilt, _ = _render_marker(rendered, *att)
        _, s = pool_heading(
            xy,
            np.array([1.0]),
            np.column_stack([px.marker_u_px, px.marker_v_px]),
            hom,
            setup,
            tilt_rad=tilt,
            return_sensitivity=True,
        )
        sens[att] = s[0] / px.radius_px[0]
    assert sens[(0.0, 0.0, 20.0)] > 0.25
    assert sens[(0.0, 30.0, 20.0)] < 0.1
