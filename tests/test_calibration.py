"""video/calibration.py against independent computations: Fermat least time, hand-worked Snell, pinhole maths."""

import numpy as np
import pytest
from scipy.optimize import minimize

from odin_id.video.calibration import (
    distort_pixels,
    fit_surface_homography,
    overhead_camera,
    pixels_to_surface,
    project_points,
    project_surface_points,
    project_underwater_points,
    refract_to_depth,
    refracted_directions,
    surface_crossing,
    surface_points_from_pixels,
    undistort_pixels,
)

CAM_POS = (12.5, 8.0, 10.0)
DIST = (-0.10, 0.02, 0.0005, -0.0003, 0.0)


@pytest.fixture(scope="module")
def cam():
    return overhead_camera(
        CAM_POS, size=(1280, 720), focal_px=384.0, tilt_deg=(3.0, 0.5), yaw_deg=0.5, distortion=DIST
    )


def fermat_crossing(p, cam_pos, n=1.333):
    """Surface point of least optical path camera -> surface -> p (independent of Snell's law)."""
    C = np.array([cam_pos[0], cam_pos[1], -cam_pos[2]])

    def T(s):
        S = np.array([s[0], s[1], 0.0])
        return np.linalg.norm(S - C) + n * np.linalg.norm(p - S)

    x0 = 0.5 * (C[:2] + p[:2])
    r = minimize(T, x0, method="Nelder-Mead", options={"xatol": 1e-11, "fatol": 1e-14, "maxiter": 20000})
    return r.x


def pinhole_pixel(X, cam):
    """Independent pinhole + Brown-Conrady distortion, written out from the formulas."""
    Xc = cam.rotation @ (np.asarray(X, float) - cam.centre)
    x, y = Xc[0] / Xc[2], Xc[1] / Xc[2]
    k1, k2, p1, p2, k3 = cam.distortion
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    K = cam.matrix
    return np.array([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]])


def test_hand_worked_snell():
    # camera 10 m up, surface point 10 m away horizontally: 45 deg in air,
    # sin(a_w) = sin(45 deg) / 1.333, at 2 m depth the point lies 2 tan(a_w) further out
    sw = np.sin(np.pi / 4) / 1.333
    expect = 10.0 + 2.0 * sw / np.sqrt(1 - sw**2)
    xy = refract_to_depth([[10.0, 0.0]], (0.0, 0.0, 10.0), 2.0)
    assert xy[0] == pytest.approx([expect, 0.0], abs=1e-12)
    assert expect == pytest.approx(11.25154, abs=1e-4)
    # directly below the camera nothing moves
    assert refract_to_depth([[3.0, 4.0]], (3.0, 4.0, 10.0), 4.0)[0] == pytest.approx([3.0, 4.0])
    d = refracted_directions([[10.0, 0.0]], (0.0, 0.0, 10.0))[0]
    assert np.linalg.norm(d) == pytest.approx(1.0)
    assert d[0] == pytest.approx(sw)


def test_surface_crossing_matches_fermat_least_time(rng):
    pts = np.column_stack([rng.uniform(0, 25, 6), rng.uniform(0, 16, 6), rng.uniform(0.1, 5, 6)])
    s = surface_crossing(pts, CAM_POS)
    for p, sk in zip(pts, s):
        assert np.linalg.norm(sk - fermat_crossing(p, CAM_POS)) < 1e-6


def test_refract_and_cross_are_inverse(rng):
    pts = np.column_stack([rng.uniform(-5, 30, 200), rng.uniform(-5, 20, 200), rng.uniform(0, 6, 200)])
    s = surface_crossing(pts, CAM_POS)
    back = refract_to_depth(s, CAM_POS, pts[:, 2])
    assert np.max(np.abs(back - pts[:, :2])) < 1e-9
    # and the other way round
    sxy = pts[:, :2]
    deep = refract_to_depth(sxy, CAM_POS, 3.0)
    again = surface_crossing(np.column_stack([deep, np.full(len(deep), 3.0)]), CAM_POS)
    assert np.max(np.abs(again - sxy)) < 1e-9


def test_refraction_shift_is_decimetres_off_nadir():
    # a vehicle 1 m deep, 7 m off nadir from 10 m: it appears ~0.45 m nearer the camera's foot
    true = np.array([[19.5, 8.0, 1.0]])
    s = surface_crossing(true, CAM_POS)
    assert 0.4 < 19.5 - s[0, 0] < 0.5


def test_projection_matches_pinhole_formula(cam, rng):
    X = np.column_stack([rng.uniform(0, 25, 20), rng.uniform(0, 16, 20), rng.uniform(-1, 5, 20)])
    px = project_points(X, cam)
    ref = np.array([pinhole_pixel(x, cam) for x in X])
    assert np.max(np.abs(px - ref)) < 1e-9
    under = X[X[:, 2] > 0]
    pu = project_underwater_points(under, cam)
    ref_u = np.array([pinhole_pixel(np.r_[fermat_crossing(p, CAM_POS), 0.0], cam) for p in under[:4]])
    assert np.max(np.abs(pu[:4] - ref_u)) < 1e-4


def test_surface_pixels_round_trip(cam, rng):
    xy = np.column_stack([rng.uniform(-1, 26, 300), rng.uniform(-1, 17, 300)])
    px = project_surface_points(xy, cam)
    assert np.all((px > 0) & (px < [1280, 720]))  # the whole pool and a deck margin in view
    back = surface_points_from_pixels(px, cam)
    assert np.max(np.abs(back - xy)) < 1e-7
    und = undistort_pixels(px, cam.matrix, cam.distortion)
    assert not np.allclose(und, px)
    assert np.max(np.abs(distort_pixels(und, cam.matrix, cam.distortion) - px)) < 1e-6
    assert np.array_equal(distort_pixels(und, cam.matrix, None), und)


def test_homography_recovers_surface_points(cam, rng):
    marks = np.array([[x, y] for x in (0.0, 5.0, 12.5, 20.0, 25.0) for y in (0.0, 16.0)] + [[12.5, 8.0]])
    px = project_surface_points(marks, cam) + rng.normal(0, 0.3, (len(marks), 2))
    hom = fit_surface_homography(px, marks, cam.matrix, cam.distortion)
    assert hom.n_points == len(marks) and hom.inliers.all()
    assert 0.05 < hom.rmse_px < 1.0
    test = np.column_stack([rng.uniform(1, 24, 50), rng.uniform(1, 15, 50)])
    got = pixels_to_surface(project_surface_points(test, cam), hom, cam.matrix, cam.distortion)
    assert np.max(np.linalg.norm(got - test, axis=1)) < 0.03
    # a gross outlier is rejected by RANSAC
    bad = px.copy()
    bad[3] += 40.0
    hom2 = fit_surface_homography(bad, marks, cam.matrix, cam.distortion)
    assert not hom2.inliers[3] and hom2.inliers.sum() == len(marks) - 1


def test_full_chain_pixel_to_depth(cam):
    # the tracker's chain inverts the renderer's: pixels -> homography -> surface -> depth
    true = np.array([[6.0, 4.0, 1.0], [20.0, 13.0, 2.5]])
    px = project_underwater_points(true, cam)
    marks = np.array([[0, 0], [25, 0], [25, 16], [0, 16], [12.5, 0], [12.5, 16]], float)
    hom = fit_surface_homography(project_surface_points(marks, cam), marks, cam.matrix, cam.distortion)
    xy = refract_to_depth(pixels_to_surface(px, hom, cam.matrix, cam.distortion), cam.position_m, true[:, 2])
    assert np.max(np.abs(xy - true[:, :2])) < 1e-6


@pytest.mark.parametrize(
    "pixels,pool,match",
    [
        ([[0, 0], [1, 0], [0, 1]], [[0, 0], [1, 0], [0, 1]], "at least 4"),
        ([[0, 0], [1, 0], [0, np.nan], [1, 1]], [[0, 0], [1, 0], [0, 1], [1, 1]], "NaN"),
        ([[0, 0], [1, 0], [2, 0], [3, 0]], [[0, 0], [1, 0], [0, 1], [1, 1]], "collinear"),
        ([[0, 0], [1, 0], [1, 0], [5, 9]], [[0, 0], [1, 0], [0, 1], [1, 1]], "same"),
        ([[0, 0], [10, 0], [20, 0], [5, 9]], [[0, 0], [1, 0], [2, 0.0], [1, 1]], "collinear"),
    ],
)
def test_homography_refuses_bad_points(pixels, pool, match):
    with pytest.raises(ValueError, match=match):
        fit_surface_homography(pixels, pool)


def test_bad_geometry_arguments():
    with pytest.raises(ValueError, match="height"):
        refract_to_depth([[0, 0]], (0, 0, -1), 1.0)
    with pytest.raises(ValueError, match="under the water"):
        surface_crossing([[0, 0, -1.0]], CAM_POS)
    with pytest.raises(ValueError, match="depth_m"):
        refract_to_depth([[0, 0]], CAM_POS, -1.0)


def test_refine_marking_pixels_finds_disc_centre():
    """Clicks up to 2 px off a dark disc snap back to its centre to about a tenth of a pixel."""
    from odin_id.video.calibration import refine_marking_pixels

    rng = np.random.default_rng(3)
    half, sup = 8, 16  # patch half size; supersampling of the drawing
    centres = rng.uniform(-2.0, 2.0, (12, 2))  # true disc centre minus the (rounded) click
    patches = []
    yy, xx = (np.mgrid[0 : (2 * half + 1) * sup, 0 : (2 * half + 1) * sup] + 0.5) / sup - half - 0.5
    for cu, cv in centres:
        hi = np.where((xx - cu) ** 2 + (yy - cv) ** 2 <= 4.0**2, 40.0, 215.0)  # disc radius 4 px
        img = hi.reshape(2 * half + 1, sup, 2 * half + 1, sup).mean(axis=(1, 3))  # area-averaged pixels
        patches.append(img + rng.normal(0.0, 1.5, img.shape))
    off = refine_marking_pixels(np.array(patches), half)
    assert np.all(np.isfinite(off))
    err = np.hypot(*(off - centres).T)
    assert np.max(err) < 0.15 and np.sqrt(np.mean(err**2)) < 0.08  # clicks: 0.7 px per coordinate
    # a patch without a marking (plain coping) is not snapped
    flat = np.full((1, 2 * half + 1, 2 * half + 1), 215.0) + rng.normal(0.0, 1.5, (1, 17, 17))
    assert np.all(np.isnan(refine_marking_pixels(flat, half)))


def test_fisheye_model_matches_opencv_and_inverts():
    """Fisheye (4 coefficients): our forward model against cv2.fisheye.distortPoints (OpenCV's own code),
    and undistort_pixels(distort_pixels(.)) is the identity out to the image corners."""
    import cv2

    from odin_id.video.calibration import distortion_model

    K = np.array([[600.0, 0.0, 640.0], [0.0, 600.0, 360.0], [0.0, 0.0, 1.0]])
    D = np.array([0.05, -0.02, 0.004, -0.001])
    assert distortion_model(D) == "fisheye" and distortion_model(np.zeros(5)) == "standard"
    uu, vv = np.meshgrid(np.linspace(0, 1279, 9), np.linspace(0, 719, 7))
    und = np.column_stack([uu.ravel(), vv.ravel()])
    got = distort_pixels(und, K, D)
    n = (und - K[:2, 2]) / 600.0
    ref = cv2.fisheye.distortPoints(n.reshape(-1, 1, 2), K, D).reshape(-1, 2)
    assert np.max(np.abs(got - ref)) < 1e-6
    assert np.max(np.abs(undistort_pixels(got, K, D) - und)) < 1e-6
    cam = overhead_camera(CAM_POS, size=(1280, 720), focal_px=600.0, distortion=D)
    marks = np.array([[2.0, 3.0], [20.0, 1.5], [13.0, 14.0], [5.0, 12.0]])
    back = surface_points_from_pixels(project_surface_points(marks, cam), cam)
    assert np.max(np.abs(back - marks)) < 1e-9
    with pytest.raises(ValueError, match="5 numbers"):
        distortion_model([0.1, 0.0, 0.0])


def test_leave_one_out_finds_the_wrong_point(cam):
    """Leave-one-out errors on the surface: ~0 for exact correspondences through the true lens; one pool
    point typed 0.2 m off shows up at that point (its error is the typo, to a few cm), while the in-fit
    residual of 4 points could not show it at all."""
    from odin_id.video.calibration import leave_one_out_surface_errors

    marks = np.array([[0.0, 0], [25, 0], [25, 16], [0, 16], [12.5, 0], [12.5, 16], [0, 8], [25, 8.0]])
    px = project_surface_points(marks, cam)
    e = leave_one_out_surface_errors(px, marks, cam.matrix, cam.distortion)
    assert np.nanmax(np.hypot(*e.T)) < 1e-5
    bad = marks.copy()
    bad[5] += [0.2, 0.0]
    e = np.hypot(*leave_one_out_surface_errors(px, bad, cam.matrix, cam.distortion).T)
    assert int(np.argmax(e)) == 5 and abs(e[5] - 0.2) < 0.05
    with pytest.raises(ValueError, match="at least 5"):
        leave_one_out_surface_errors(px[:4], marks[:4])
