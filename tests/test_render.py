"""video/render.py: the vehicle is drawn where an independent refraction + pinhole computation puts it."""

import numpy as np
import pytest
from test_calibration import fermat_crossing, pinhole_pixel

from odin_id.video.calibration import fit_surface_homography, overhead_camera
from odin_id.video.render import PoolScene, RenderEffects, Renderer, measure_markers

DIST = (-0.10, 0.02, 0.0005, -0.0003, 0.0)


def independent_pixel(p, cam, n=1.333):
    """Sphere centre -> pixel: Fermat least-time surface crossing, then pinhole + Brown-Conrady by hand."""
    s = fermat_crossing(np.asarray(p, float), cam.position_m, n)
    return pinhole_pixel(np.array([s[0], s[1], 0.0]), cam)


@pytest.fixture(scope="module")
def clean():
    cam = overhead_camera(
        (12.5, 8.0, 10.0),
        size=(960, 540),
        focal_px=0.3 * 960,
        tilt_deg=(3.0, 0.5),
        yaw_deg=0.5,
        distortion=DIST,
    )
    return Renderer(cam, PoolScene(), RenderEffects.none(), seed=3, duration_s=5.0)


POSES = [
    (6.0, 4.0, 1.0, 0.0, 0.0, 0.3),
    (12.5, 8.0, 2.0, 0.05, -0.04, 2.0),
    (21.0, 13.5, 3.5, 0.0, 0.1, -1.0),
    (3.0, 12.0, 0.6, -0.1, 0.0, 4.0),
]


@pytest.mark.slow
@pytest.mark.parametrize("pose", POSES)
def test_vehicle_drawn_where_independent_projection_says(clean, pose):
    pose = np.array(pose)
    frame, info = clean.render(0, pose)
    expect = independent_pixel(pose[:3], clean.camera)
    assert np.linalg.norm(info["centre_px"] - expect) < 0.01  # the reported centre
    # what was actually drawn: the silhouette (pixels that differ from the empty pool), coverage-weighted
    bg = np.clip(np.round(clean.background), 0, 255)
    diff = np.abs(frame.astype(float) - bg).sum(axis=2)
    v, u = np.nonzero(diff > 0)
    assert 100 < u.size < 2000
    full = np.percentile(diff[diff > 0], 60)  # interior pixels differ by this much or more
    w = np.clip(diff[v, u] / full, 0, 1)
    centroid = np.array([(w * u).sum(), (w * v).sum()]) / w.sum()
    assert np.linalg.norm(centroid - expect) < 0.5


@pytest.mark.slow
def test_refraction_visible_in_render(clean):
    # the same horizontal position at two depths appears at different pixels (off nadir), as predicted
    a = clean.render(0, np.array([20.0, 12.0, 0.6, 0, 0, 0]))[1]["centre_px"]
    b = clean.render(0, np.array([20.0, 12.0, 4.0, 0, 0, 0]))[1]["centre_px"]
    pa, pb = (
        independent_pixel(np.array([20.0, 12.0, 0.6]), clean.camera),
        independent_pixel(np.array([20.0, 12.0, 4.0]), clean.camera),
    )
    assert np.linalg.norm(a - pa) < 0.01 and np.linalg.norm(b - pb) < 0.01
    assert np.linalg.norm(a - b) > 10


def test_markers_measured_with_a_pixel_of_error(clean, rng):
    px, pool = measure_markers(clean, rng, click_px=0.0)
    assert len(px) >= 12
    exact = np.array([independent_pixel(np.r_[p, 0.0], clean.camera) for p in pool])
    assert np.max(np.abs(px - exact)) < 0.35  # the drawn discs sit at their pool coordinates
    noisy, _ = measure_markers(clean, np.random.default_rng(1))
    hom = fit_surface_homography(noisy, pool, clean.camera.matrix, clean.camera.distortion)
    assert 0.2 < hom.rmse_px < 1.6


def test_effects_change_frames_but_are_reproducible():
    cam = overhead_camera((12.5, 8.0, 10.0), size=(320, 180), distortion=DIST)
    r1 = Renderer(cam, PoolScene(), RenderEffects(occlusions=((0.0, 0.5),)), seed=5, duration_s=2.0)
    r2 = Renderer(cam, PoolScene(), RenderEffects(occlusions=((0.0, 0.5),)), seed=5, duration_s=2.0)
    pose = np.array([10.0, 6.0, 1.5, 0, 0, 0])
    f1, i1 = r1.render(3, pose)
    f2, _ = r2.render(3, pose)
    assert np.array_equal(f1, f2) and i1["occluded"]
    f3, i3 = r1.render(20, pose, t_s=20 / 30)
    assert not i3["occluded"] and not np.array_equal(f1, f3)


def test_empty_pool_frames():
    cam = overhead_camera((12.5, 8.0, 10.0), size=(320, 180), distortion=DIST)
    r = Renderer(cam, PoolScene(), RenderEffects(), seed=2, duration_s=2.0)
    f, info = r.render(0, None)
    assert np.all(np.isnan(info["centre_px"])) and f.shape == (180, 320, 3)
    clean = Renderer(cam, PoolScene(), RenderEffects.none(), seed=2, duration_s=2.0)
    assert np.array_equal(
        clean.render(0, None)[0], np.clip(np.round(clean.background), 0, 255).astype(np.uint8)
    )
