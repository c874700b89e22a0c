"""Calibration checks (odin_id.video.calibration_check) against markings projected through known cameras
and pool images drawn by the renderer (odin_id.video.render), a model independent of the checks."""

import cv2
import numpy as np
import pytest

from odin_id.stages.synth import DEFAULT_CAMERA
from odin_id.video.calibration import fit_surface_homography, overhead_camera, project_surface_points
from odin_id.video.calibration_check import check_lens, check_points
from odin_id.video.render import PoolScene, RenderEffects, Renderer, measure_markers


def _camera(size=(1280, 720), distortion=DEFAULT_CAMERA["distortion"]):
    c = DEFAULT_CAMERA
    return overhead_camera(
        c["position_m"],
        size=size,
        focal_px=c["focal_rel"] * size[0],
        tilt_deg=c["tilt_deg"],
        yaw_deg=c["yaw_deg"],
        distortion=distortion,
    )


def _clicked(cam, seed, click_px=0.7):
    pool = PoolScene().markers()
    px = project_surface_points(pool, cam)
    return px + np.random.default_rng(seed).normal(0.0, click_px, px.shape), pool


def _codes(out):
    return [w["code"] for w in out["warnings"]]


@pytest.mark.parametrize("n", [4, 5])
def test_few_points_are_unverified(n):
    """Fewer than 6 points: calibration-unverified, saying how many and what to do."""
    cam = _camera()
    px, pool = _clicked(cam, 1)
    out = check_points(px[:n], pool[:n], cam.matrix, cam.distortion)
    assert "calibration-unverified" in _codes(out)
    msg = out["warnings"][0]["message"]
    assert f"only {n} calibration points" in msg and "odin calibrate" in msg


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_good_markings_give_no_warning(seed):
    """15 markings clicked with 0.7 px noise (the synthetic runs' clicks): no warning; every point's
    leave-one-out miss is reported, within a few times the miss its noise explains."""
    cam = _camera()
    px, pool = _clicked(cam, seed)
    hom = fit_surface_homography(px, pool, cam.matrix, cam.distortion)
    out = check_points(px, pool, cam.matrix, cam.distortion, hom)
    assert out["warnings"] == [] and out["flagged"] == []
    assert len(out["loo_cm"]) == len(px) and all(v is not None for v in out["loo_cm"])
    assert 0.4 < out["noise_px"] <= 1.0


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_point_typed_off_is_named(seed):
    """A marking whose pool coordinates are typed 0.2 m off: calibration-residual names it first, with its
    pool coordinates and miss (20 cm within its click noise)."""
    cam = _camera()
    px, pool = _clicked(cam, seed)
    bad = pool.copy()
    bad[4, 1] += 0.2
    hom = fit_surface_homography(px, bad, cam.matrix, cam.distortion)
    out = check_points(px, bad, cam.matrix, cam.distortion, hom)
    assert _codes(out) == ["calibration-residual"]
    assert out["flagged"][0] == 4
    assert abs(out["loo_cm"][4] - 20.0) < 3 * out["loo_explained_cm"][4]
    assert "point 4 at pool (12.50, 0.03) m misses by" in out["warnings"][0]["message"]


@pytest.fixture(scope="module")
def renders():
    """Grey renders of the empty pool at 640x360: the default lens, and a camera without distortion."""
    out = {}
    for name, dist in (("lens", DEFAULT_CAMERA["distortion"]), ("pinhole", (0.0,) * 5)):
        cam = _camera((640, 360), dist)
        r = Renderer(cam, PoolScene(), RenderEffects(), seed=1, duration_s=1.0)
        px, pool = measure_markers(r, np.random.default_rng(3))
        img = cv2.cvtColor(np.clip(r.background, 0, 255).astype(np.uint8), cv2.COLOR_BGR2GRAY)
        out[name] = (cam, img, px, pool)
    return out


def test_distorted_edges_without_a_lens_are_flagged(renders):
    """The default synthetic lens (k1 = -0.10) bends the pool's long edges by several pixels at 640x360:
    without intrinsics, lens-distortion-unknown."""
    cam, img, px, pool = renders["lens"]
    hom = fit_surface_homography(px, pool)
    out = check_lens(img, hom.H, (25.0, 16.0), markings_pool_xy=pool)
    assert _codes(out) == ["lens-distortion-unknown"]
    assert out["max_sagitta_px"] > 5
    assert out["edges"]["y=0"]["stations"] > 50


def test_straight_edges_pass(renders):
    """A distortion-free camera without intrinsics, and the distorted one with its lens given: the edges
    are straight to well under the 2 px limit, no warning."""
    cam, img, px, pool = renders["pinhole"]
    out = check_lens(img, fit_surface_homography(px, pool).H, (25.0, 16.0), markings_pool_xy=pool)
    assert out["warnings"] == [] and out["max_sagitta_px"] < 1.0
    cam, img, px, pool = renders["lens"]
    hom = fit_surface_homography(px, pool, cam.matrix, cam.distortion)
    out = check_lens(img, hom.H, (25.0, 16.0), cam.matrix, cam.distortion, pool)
    assert out["warnings"] == [] and out["max_sagitta_px"] < 1.0
    assert sum(e["stations"] >= 20 for e in out["edges"].values()) >= 3
