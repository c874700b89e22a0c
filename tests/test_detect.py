"""video.detect on frames these tests draw themselves: a shaded yellow sphere with a dark heading mark on a
textured, noisy blue pool floor with moving caustics and white glare blobs. The disc is drawn by 4x4
supersampling at an exactly known sub-pixel centre, independent of the detector's code."""

import numpy as np
import pytest

from odin_id.video.background import background_model, clean_background
from odin_id.video.detect import (
    find_candidates,
    measure_heading_marker,
    measure_sphere,
    to_gray,
    vehicle_channel,
)

W, H = 320, 240


class Scene:
    """A pool floor (texture + lane lines) with moving caustics, glare and sensor noise."""

    def __init__(self, seed=0, w=W, h=H):
        import cv2

        self.rng = np.random.default_rng(seed)
        base = np.full((h, w), 90.0)
        base += cv2.GaussianBlur(self.rng.normal(0, 25, (h, w)), (0, 0), 6)
        for x in range(20, w, 60):
            base[:, x : x + 3] = 45.0  # lane lines
        self.base = base.astype(np.float32)
        self.yy, self.xx = np.mgrid[0:h, 0:w].astype(np.float32)
        self.p1 = 0.11 * self.xx + 0.07 * self.yy
        self.p2 = 0.09 * self.xx - 0.12 * self.yy

    FLOOR = np.array([0.9, 0.8, 0.4])  # BGR gains of the (blue) floor
    HULL = np.array([0.2, 0.8, 1.0])  # yellow hull
    MARK = np.array([0.15, 0.15, 0.9])  # red stripe (darker than the hull in grey levels)

    def frame(self, t, centre=None, r=9.0, heading=0.0, glare=(), noise=3.0, occluder=None):
        """BGR uint8 frame."""
        floor = self.base * (
            1 + 0.15 * np.sin(self.p1 + np.float32(2.1 * t)) * np.sin(self.p2 + np.float32(1.3 * t))
        )
        img = floor[..., None] * self.FLOOR.astype(np.float32) + np.array([40.0, 20.0, 0.0], np.float32)
        h, w = floor.shape
        for gx, gy, gs, ga in glare:  # white glare: the same in every channel
            x0, x1 = max(0, int(gx - 5 * gs)), min(w, int(gx + 5 * gs) + 1)
            y0, y1 = max(0, int(gy - 5 * gs)), min(h, int(gy + 5 * gs) + 1)
            if x1 <= x0 or y1 <= y0:
                continue
            xx, yy = self.xx[y0:y1, x0:x1], self.yy[y0:y1, x0:x1]
            img[y0:y1, x0:x1] += (ga * np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2) / (2 * gs * gs)))[..., None]
        if centre is not None:
            self._disc(img, centre, r, heading)
        if occluder is not None:  # a grey board (x0, y0, x1, y1)
            x0, y0, x1, y1 = occluder
            img[y0:y1, x0:x1] = 60.0
        img += np.float32(noise) * self.rng.standard_normal(img.shape, dtype=np.float32)
        return np.clip(img, 0, 255).astype(np.uint8)

    @staticmethod
    def _disc(img, centre, r, heading, ss=4):
        cx, cy = centre
        x0, x1 = int(cx - r - 3), int(cx + r + 4)
        y0, y1 = int(cy - r - 3), int(cy + r + 4)
        X, Y = np.meshgrid(
            (np.arange((x1 - x0) * ss) + 0.5) / ss - 0.5 + x0,
            (np.arange((y1 - y0) * ss) + 0.5) / ss - 0.5 + y0,
        )
        d2 = ((X - cx) ** 2 + (Y - cy) ** 2) / (r * r)
        inside = d2 < 1
        shade = 150.0 + 80.0 * np.sqrt(np.clip(1 - d2, 0, 1))  # lit sphere, ambient at the limb
        mx, my = cx + 0.55 * r * np.cos(heading), cy + 0.55 * r * np.sin(heading)
        mark = (X - mx) ** 2 + (Y - my) ** 2 < (0.22 * r) ** 2  # heading mark
        col = np.where(mark[..., None], Scene.MARK, Scene.HULL) * shade[..., None]
        shape = (y1 - y0, ss, x1 - x0, ss, 3)
        val = np.where(inside[..., None], col, 0.0).reshape(shape).mean(axis=(1, 3))
        cov = inside.reshape(shape[:-1]).mean(axis=(1, 3))[..., None]
        img[y0:y1, x0:x1] = img[y0:y1, x0:x1] * (1 - cov) + val


def moving_glare(t):
    return [(250 + 20 * np.sin(t), 60 + 10 * t, 5.0, 120.0), (80 + 15 * t, 200, 7.0, 90.0)]


@pytest.fixture(scope="module")
def scene():
    return Scene(0)


@pytest.fixture(scope="module")
def bg(scene):
    frames = [
        scene.frame(0.3 * k, centre=(40 + 8 * k, 60 + 5 * k), heading=0.2 * k, glare=moving_glare(0.3 * k))
        for k in range(25)
    ]
    return background_model([vehicle_channel(f) for f in frames])


def chan(f):
    return vehicle_channel(f)


def test_background_is_the_floor(scene, bg):
    # the median removes the moving sphere, glare and most of the caustics
    floor = vehicle_channel(
        np.clip(scene.base[..., None] * Scene.FLOOR + [40.0, 20.0, 0.0], 0, 255).astype(np.uint8)
    )
    err = np.abs(bg.median - floor)
    assert np.median(err) < 2.0
    assert np.percentile(err, 99) < 6.0
    assert bg.spread.min() >= 2.0


def test_sphere_centre_subpixel(scene, bg):
    rng = np.random.default_rng(3)
    errs, rerr = [], []
    for k in range(25):
        c = (rng.uniform(40, 280), rng.uniform(40, 200))
        f = scene.frame(
            10 + 0.37 * k, centre=c, heading=rng.uniform(-3, 3), glare=moving_glare(10 + 0.37 * k)
        )
        start = (c[0] + rng.uniform(-2, 2), c[1] + rng.uniform(-2, 2))
        d = measure_sphere(chan(f), bg, *start, radius_px=9.0)
        assert d.success, d.message
        errs.append(np.hypot(d.u_px - c[0], d.v_px - c[1]))
        rerr.append(d.radius_px - 9.0)
        assert 0.3 < d.confidence <= 1.0
    errs = np.array(errs)
    assert np.sqrt(np.mean(errs**2)) < 0.15, errs
    assert errs.max() < 0.4
    assert abs(np.median(rerr)) < 0.5


def test_candidates_find_the_sphere(scene, bg):
    c = (201.3, 97.8)
    f = scene.frame(7.0, centre=c, glare=moving_glare(7.0))
    cands = find_candidates(chan(f), bg, 9.0)
    assert cands
    d = min(np.hypot(k.u_px - c[0], k.v_px - c[1]) for k in cands)
    assert d < 3.0


def test_glare_only_is_rejected(scene, bg):
    glare = [(200, 120, 6.0, 150.0), (100, 60, 4.0, 120.0), (260, 190, 9.0, 110.0), (60, 180, 8.0, 140.0)]
    f = scene.frame(3.0, glare=glare)
    # white glare hardly shows in the opponent channel: no candidate there, and none accepted where it is
    for c in find_candidates(chan(f), bg, 9.0):
        assert not measure_sphere(chan(f), bg, c.u_px, c.v_px, 9.0).success
    for gx, gy, _, _ in glare:
        assert not measure_sphere(chan(f), bg, gx, gy, 9.0).success
    # in grey levels the blobs are bright candidates; their soft edges fail the sharpness test
    gbg = background_model([to_gray(scene.frame(0.3 * k)) for k in range(9)])
    cands = find_candidates(to_gray(f), gbg, 9.0)
    assert cands, "the glare blobs should at least be grey-level candidates"
    for c in cands:
        d = measure_sphere(to_gray(f), gbg, c.u_px, c.v_px, 9.0)
        assert not d.success, (c, d)
    assert not measure_sphere(chan(f), bg, 150.0, 150.0, 9.0).success


def test_heading_marker(scene, bg):
    rng = np.random.default_rng(5)
    errs = []
    for k in range(12):
        a = rng.uniform(-np.pi, np.pi)
        c = (rng.uniform(50, 270), rng.uniform(50, 190))
        f = scene.frame(2 + k, centre=c, r=12.0, heading=a)
        d = measure_sphere(chan(f), bg, c[0] + 0.7, c[1] - 0.4, 12.0)
        assert d.success
        m = measure_heading_marker(to_gray(f), d)
        assert m.confidence > 0.3
        errs.append(np.angle(np.exp(1j * (m.angle_rad - a))))
    assert np.max(np.abs(errs)) < np.radians(6)


def test_no_marker_no_confidence(scene, bg):
    img = scene.frame(4.0).astype(float)
    Scene._disc(img, (160.0, 120.0), 12.0, 0.0)
    # a plain hull: paint the mark over in hull colour
    yy, xx = np.mgrid[0:H, 0:W]
    d2 = ((xx - 160.0) ** 2 + (yy - 120.0) ** 2) / 144.0
    inside = d2 < 0.9
    img[inside] = (150 + 80 * np.sqrt(1 - d2[inside]))[:, None] * Scene.HULL
    img = np.clip(img, 0, 255).astype(np.uint8)
    d = measure_sphere(chan(img), bg, 160.0, 120.0, 12.0)
    assert d.success
    assert measure_heading_marker(to_gray(img), d).confidence == 0.0


def test_clean_background_removes_a_resting_vehicle(scene):
    # the vehicle rests at one place in 60 % of the samples: it is in the plain median
    pos = [(100.0, 100.0)] * 15 + [(40 + 15 * k, 180.0) for k in range(10)]
    frames = [chan(scene.frame(0.4 * k, centre=p)) for k, p in enumerate(pos)]
    bg0 = background_model(frames)
    f = chan(scene.frame(20.0, centre=(100.0, 100.0)))
    # the frame-minus-background profile cannot see it; the frame profile (the default) can
    assert not measure_sphere(f, bg0, 100.5, 100.0, 9.0, profile="difference").success
    assert measure_sphere(f, bg0, 100.5, 100.0, 9.0).success
    bg1 = clean_background(bg0, np.array(pos), 9.0)
    assert np.median(np.abs(bg1.median - bg0.median)[95:106, 95:106]) > 20
    d = measure_sphere(f, bg1, 100.5, 100.0, 9.0, profile="difference")
    assert d.success and np.hypot(d.u_px - 100.0, d.v_px - 100.0) < 0.3


@pytest.mark.parametrize("k", [3, 4, 9, 14, 15, 16, 17])
def test_stack_median_is_the_median(k):
    """The sorting-network median of uint8 planes equals numpy's median (odd and even counts, ties)."""
    from odin_id.video._kernels import stack_median, stack_median_reference

    rng = np.random.default_rng(k)
    stack = rng.integers(0, 256, size=(k, 40, 50), dtype=np.uint8)
    stack[:, :4] = 9  # ties
    stack[:, 4:8] = rng.integers(0, 3, size=(k, 4, 50))  # few distinct values
    np.testing.assert_array_equal(stack_median(stack), stack_median_reference(stack))


def test_stack_median_leaves_its_input_alone():
    """The median network works in arrays of its own: the caller's stack (bg.samples) is not written."""
    from odin_id.video._kernels import stack_median, stack_median_reference

    rng = np.random.default_rng(1)
    stack = rng.integers(0, 256, size=(15, 30, 40), dtype=np.uint8)
    before = stack.copy()
    med = stack_median(stack)
    np.testing.assert_array_equal(stack, before)
    np.testing.assert_array_equal(med, stack_median_reference(before))


@pytest.mark.parametrize("seed", range(6))
def test_robust_circle_agrees_with_the_reference(seed):
    """Limb points (float32, as the detector makes them) on a circle with noise, outliers (thruster mounts,
    glare) and missing rays: the same inliers, and the centre, radius and RMS of the reference
    implementation to rounding."""
    from odin_id.video._kernels import robust_circle, robust_circle_reference

    rng = np.random.default_rng(seed)
    for trial in range(40):
        n = int(rng.choice([24, 32, 40]))
        r = rng.uniform(6, 60)
        t = np.arange(n) * 2 * np.pi / n
        cx, cy = rng.uniform(50, 1200), rng.uniform(50, 700)
        rad = r + rng.normal(0, rng.uniform(0.05, 0.6), n)
        bad = rng.random(n) < rng.uniform(0, 0.35)
        rad[bad] += rng.uniform(-0.4, 0.4, bad.sum()) * r
        x = (cx + np.cos(t) * rad).astype(np.float32)
        y = (cy + np.sin(t) * rad).astype(np.float32)
        if trial % 5 == 0:
            x[rng.integers(0, n, 2)] = np.nan
        want = robust_circle_reference(np.stack([x, y]), r)
        got = robust_circle(np.stack([x, y]), r)
        if want is None:
            assert got is None
            continue
        assert got is not None
        np.testing.assert_allclose(got[:3] + got[4:], want[:3] + want[4:], rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(got[3], want[3])


def test_ellipse_residuals_against_the_geometry():
    """Points on an ellipse have zero residual; a point d px outside along an axis has (d / a) sqrt(a b)."""
    import cv2

    from odin_id.video._kernels import ellipse_residuals

    cx, cy, a, b, ang = 400.25, 300.5, 20.0, 16.0, 30.0
    t = np.linspace(0, 2 * np.pi, 33)[:-1]
    c, s = np.cos(np.radians(ang)), np.sin(np.radians(ang))
    ex, ey = a * np.cos(t), b * np.sin(t)
    xy = np.stack([cx + c * ex - s * ey, cy + s * ex + c * ey]).astype(np.float32)
    ell = ((cx, cy), (2 * a, 2 * b), ang)
    np.testing.assert_allclose(ellipse_residuals(xy, ell), 0.0, atol=2e-4)
    out = np.array([[cx + c * (a + 2.0)], [cy + s * (a + 2.0)]], np.float32)
    np.testing.assert_allclose(ellipse_residuals(out, ell), 2.0 / a * np.sqrt(a * b), rtol=1e-5)
    fit = cv2.fitEllipseDirect(np.ascontiguousarray(xy.T))
    np.testing.assert_allclose(ellipse_residuals(xy, fit), 0.0, atol=1e-3)


@pytest.mark.parametrize("polarity", [-1, 1])
def test_marker_response_of_grey_levels_is_exact(scene, bg, polarity):
    """The black-hat/top-hat of a uint8 crop (done in uint8) equals that of the same crop as float32."""
    from odin_id.video.detect import marker_response

    f = scene.frame(5.0, centre=(150.3, 110.8), r=12.0, heading=0.7)
    d = measure_sphere(chan(f), bg, 150.0, 111.0, 12.0)
    assert d.success
    g = to_gray(f)
    r8, x0, y0 = marker_response(g, d, polarity=polarity)
    r32, x1, y1 = marker_response(g.astype(np.float32), d, polarity=polarity)
    assert (x0, y0) == (x1, y1) and r8.dtype == r32.dtype == np.float32
    np.testing.assert_array_equal(r8, r32)
    assert r8.max() > 20  # the mark (dark) or the highlight (bright) stands out


@pytest.mark.parametrize("k", [4, 9])
def test_stack_median_of_wide_frames_by_bands(k):
    """Frames wide enough to be done by bands of rows (a last band shorter): numpy's median still."""
    from odin_id.video._kernels import stack_median, stack_median_reference

    rng = np.random.default_rng(10 + k)
    stack = rng.integers(0, 256, size=(k, 47, 2000), dtype=np.uint8)
    np.testing.assert_array_equal(stack_median(stack), stack_median_reference(stack))


def _whole_frame_clean_background(bg, vehicle_px, radius_px, margin=1.35):
    """clean_background's computation written plainly on whole frames (clean_background works in the box
    that holds the vehicle's discs)."""
    import cv2

    from odin_id.video.background import BackgroundModel

    K, H, W = bg.samples.shape
    r = np.broadcast_to(np.asarray(radius_px, float), (K,)) * margin
    covered = np.zeros((K, H, W), bool)
    for k in range(K):
        if np.all(np.isfinite(vehicle_px[k])) and np.isfinite(r[k]):
            m = np.zeros((H, W), np.uint8)
            cv2.circle(
                m,
                (int(round(vehicle_px[k, 0] * 16)), int(round(vehicle_px[k, 1] * 16))),
                int(round(r[k] * 16)),
                1,
                -1,
                lineType=cv2.LINE_8,
                shift=4,
            )
            covered[k] = m.astype(bool)
    touched = covered.any(axis=0) & ~covered.all(axis=0)
    if not touched.any():
        return bg
    ys, xs = np.nonzero(touched)
    vals = bg.samples[:, ys, xs].astype(np.float32)
    vals[covered[:, ys, xs]] = np.nan
    med = np.nanmedian(vals, axis=0)
    mad = np.nanmedian(np.abs(vals - med), axis=0)
    median = bg.median.copy()
    median[ys, xs] = med
    spread_raw = np.full((H, W), np.nan, np.float32)
    spread_raw[ys, xs] = 1.4826 * mad
    spread = bg.spread.copy()
    filled = np.where(np.isnan(spread_raw), bg.spread, spread_raw).astype(np.float32)
    filled = np.maximum(cv2.GaussianBlur(filled, (0, 0), 2.0), bg.noise_floor)
    grow = cv2.dilate(touched.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    spread[grow] = filled[grow]
    return BackgroundModel(median, spread, bg.samples, bg.sample_frames, bg.noise_floor)


def test_clean_background_in_its_box_is_the_whole_frame_result(scene):
    """Discs inside, across the edges of and outside the frame, samples without a vehicle, per-sample radii:
    the same median and spread as the whole-frame computation."""

    rng = np.random.default_rng(4)
    pos = [(100.0, 100.0)] * 6 + [(40 + 27 * k, 180.0 + 3 * k) for k in range(7)]
    frames = [chan(scene.frame(0.4 * k, centre=p)) for k, p in enumerate(pos)]
    bg0 = background_model(frames)
    K = len(frames)
    for trial in range(4):
        px = np.array(pos) + rng.normal(0, 0.3, (K, 2))
        px[rng.integers(0, K)] = np.nan
        if trial == 1:
            px[0] = (-4.3, 50.2)  # across the left edge
            px[1] = (W + 30.0, H + 30.0)  # outside the frame
        if trial == 2:
            px[:] = np.nan
        rad = rng.uniform(8.0, 10.0, K) if trial % 2 else 9.0
        got, want = clean_background(bg0, px, rad), _whole_frame_clean_background(bg0, px, rad)
        np.testing.assert_allclose(got.median, want.median, rtol=1e-6, atol=1e-4)
        np.testing.assert_allclose(got.spread, want.spread, rtol=1e-6, atol=1e-4)
        assert (got is bg0) == (want is bg0)


def test_background_without_samples_keeps_its_figures(monkeypatch):
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 255, (40, 60), dtype=np.uint8) for _ in range(5)]
    bg = background_model(frames)
    typical = bg.typical_spread
    light = bg.without_samples()
    assert light.samples.shape == (0, 40, 60) and light.median is bg.median and light.spread is bg.spread

    def no_median(*args, **kwargs):
        raise AssertionError("recomputed")

    monkeypatch.setattr(np, "median", no_median)
    assert light.typical_spread == typical
