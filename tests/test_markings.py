"""Heading from the vehicle as it is painted (video/heading.py with [[vehicle.markings]]).

The footage is the project's own renders (video/render.py) of a vehicle that moves, yaws and rolls and
pitches by up to ~10 deg, at 640x360 from 6 m (the sphere ~24 px across its radius). Besides ODIN's
default stripe, the renderer paints other markings, ``RenderEffects(markings="patch-band")``: a bright
patch on the +x side and a dark equatorial band, which the default tracker (built for the stripe) was not
made for. The truth is the rendered pose; the tracker sees pixels only (background set-up, pixel
tracking), as ``odin track`` does.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from odin_id.model import body_to_pool
from odin_id.runs import DEFAULT_MARKINGS, Marking, PoolGeometry
from odin_id.video.calibration import (
    fit_surface_homography,
    overhead_camera,
    project_surface_points,
    surface_crossing,
)
from odin_id.video.geometry import image_to_pool
from odin_id.video.heading import marking_polarity, track_heading
from odin_id.video.render import PoolScene, RenderEffects, Renderer
from odin_id.video.track import TrackerSettings, setup_background, track_pixels

FPS = 30.0
SIZE = (640, 360)
PATCH_BAND = (Marking("patch", "bright", 0.0, 40.0, 12.0), Marking("band", "dark", 0.0, 0.0, 10.0))
"""The renderer's "patch-band" markings as a user documents them."""


def _camera():
    return overhead_camera(
        (12.5, 8.0, 6.0), size=SIZE, focal_px=520.0, tilt_deg=(3.0, 0.5), distortion=(-0.1, 0.02, 0, 0, 0)
    )


def _poses(seconds, x0=11.5, y0=7.5):
    """Moving at 0.25 m/s, turning at 0.6 rad/s through every heading, rolling +-6 deg, pitching +-10 deg."""
    t = np.arange(int(round(seconds * FPS))) / FPS
    return t, np.column_stack(
        [
            x0 + 0.25 * t,
            y0 + 0.5 * np.sin(0.3 * t),
            1.2 + 0.1 * np.sin(0.5 * t),
            np.radians(6.0) * np.sin(0.9 * t),
            np.radians(10.0) * np.sin(0.6 * t + 1.0),
            0.3 + 0.6 * t,
        ]
    )


def _render(markings, poses, seed=1):
    cam = _camera()
    r = Renderer(cam, PoolScene(), RenderEffects(markings=markings), seed=seed, duration_s=len(poses) / FPS)
    frames = [r.render(k, poses[k], t_s=k / FPS)[0] for k in range(len(poses))]
    return SimpleNamespace(camera=cam, poses=poses, frames=frames)


def _headings(clip, markings=None):
    """The tracker's headings [rad] and confidences on `clip`, the marker filter of the markings' polarity
    (the stripe's without markings), at the true depth and tilt (the IMU's in ``odin track``)."""
    cam, P = clip.camera, clip.poses
    pol = marking_polarity(markings) if markings is not None else -1
    st = TrackerSettings(snap_markings=False, marker_polarity=pol)
    grid = np.array([[x, y] for x in np.linspace(4, 21, 6) for y in np.linspace(3, 13, 5)])
    hom = fit_surface_homography(project_surface_points(grid, cam), grid, cam.matrix, cam.distortion)
    setup = SimpleNamespace(position_m=cam.position_m, matrix=cam.matrix, distortion=cam.distortion)
    n = len(clip.frames)
    idx = np.linspace(0, n - 1, st.background_samples).round().astype(int)
    bg, _, hints, mask, hom, radius_at = setup_background(
        [clip.frames[i] for i in idx], idx, setup, hom, PoolGeometry(25.0, 16.0, 5.0), SIZE,
        float(np.median(P[:, 2])), settings=st,
    )  # fmt: skip
    px = track_pixels(iter(clip.frames), n, bg, radius_at, fps=FPS, settings=st, mask=mask, hints=hints)
    xy = image_to_pool(np.column_stack([px.u_px, px.v_px]), P[:, 2], hom, setup)
    return track_heading(px, xy, P[:, 2], P[:, 3:5], hom, setup, 1.333, FPS, st, markings=markings)


def _err_deg(h, yaw):
    return np.degrees(np.abs(np.angle(np.exp(1j * (h - yaw)))))


def _patch_visible(clip, min_cos=0.5):
    """Frames where the patch's centre faces the camera within 60 deg (its refracted line of sight)."""
    mk = PATCH_BAND[0]
    az, el = np.radians([mk.azimuth_deg, mk.elevation_deg])
    nb = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
    P = clip.poses
    n = np.array([body_to_pool(p) @ nb for p in P])
    s = surface_crossing(P[:, :3], clip.camera.position_m)
    v = np.column_stack([s - P[:, :2], -P[:, 2]])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.einsum("ij,ij->i", n, v) > min_cos


@pytest.fixture(scope="module")
def patch_band():
    return _render("patch-band", _poses(3.0)[1])


def test_stripe_headings_by_default():
    """The default stripe, not documented: headings on (nearly) every frame, near the truth (the stripe
    check that guards hulls painted otherwise lets the stripe through)."""
    clip = _render("odin", _poses(2.0)[1])
    h, conf = _headings(clip)
    e = _err_deg(h, clip.poses[:, 5])
    ok = np.isfinite(h)
    assert ok.mean() >= 0.9
    assert np.median(e[ok]) < 5.0 and np.all(conf[ok] > 0) and np.all(conf[~ok] == 0)
    h2, _ = _headings(clip, DEFAULT_MARKINGS)  # the stripe documented: matched as an image
    ok2 = np.isfinite(h2)
    assert ok2.mean() >= 0.9 and np.max(_err_deg(h2[ok2], clip.poses[ok2, 5])) < 5.0


def test_undocumented_markings_give_no_wrong_heading(patch_band):
    """Other markings, not documented (the tracker looks for the stripe): every reported heading is
    within 5 deg of the truth, or none is reported."""
    h, conf = _headings(patch_band)
    ok = np.isfinite(h)
    assert np.all(_err_deg(h[ok], patch_band.poses[ok, 5]) <= 5.0)
    assert np.all(conf[~ok] == 0)


def test_documented_markings_give_the_heading(patch_band):
    """Other markings, documented: headings on >= 50 % of the frames where the patch faces the camera,
    all within 5 deg."""
    h, conf = _headings(patch_band, PATCH_BAND)
    vis = _patch_visible(patch_band)
    ok = np.isfinite(h)
    assert vis.mean() > 0.3  # the clip shows the patch on a good part of its frames
    assert ok[vis].mean() >= 0.5
    assert np.all(_err_deg(h[ok], patch_band.poses[ok, 5]) <= 5.0)
    assert np.all((conf[ok] > 0) & (conf[ok] <= 1))


def test_a_band_alone_gives_no_heading(patch_band):
    """A band about the yaw axis looks the same at every heading: documented alone, no heading."""
    h, conf = _headings(patch_band, (PATCH_BAND[1],))
    assert not np.isfinite(h).any() and not conf.any()
