"""odin_id.video.detect on frames these tests draw themselves: a shaded yellow sphere with a dark heading mark
on a textured, noisy blue pool floor with moving caustics and white glare blobs. The disc is drawn by 4x4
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


def _assert_same_fit(kernel, reference, xy, r_hint):
    """A robust fit kernel against its plain reference: both None, or the same inliers (exactly) and the
    same centre, radius, RMS and shape figures to rounding."""
    want, got = reference(xy, r_hint), kernel(xy, r_hint)
    if want is None:
        assert got is None
        return
    assert got is not None
    np.testing.assert_allclose(got[:3] + got[4:], want[:3] + want[4:], rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(got[3], want[3])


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
        _assert_same_fit(robust_circle, robust_circle_reference, np.stack([x, y]), r)


@pytest.mark.parametrize("seed", range(4))
def test_robust_ellipse_agrees_with_the_reference(seed):
    """Limb points on ovals (axis ratios up to 1.5, as off nadir) with noise, outliers and missing rays: the
    same inliers, centre, radius, RMS and axis ratio as the reference implementation, to rounding (the
    robust circle it starts from agrees with its reference so)."""
    from odin_id.video._kernels import robust_ellipse, robust_ellipse_reference

    rng = np.random.default_rng(seed)
    for trial in range(40):
        n = int(rng.choice([24, 32, 40]))
        r = rng.uniform(6, 60)
        q = rng.uniform(1.0, 1.5)
        t = np.arange(n) * 2 * np.pi / n
        ang = rng.uniform(0, np.pi)
        cx, cy = rng.uniform(50, 1200), rng.uniform(50, 700)
        rad = 1 + rng.normal(0, rng.uniform(0.002, 0.02), n)
        bad = rng.random(n) < rng.uniform(0, 0.3)
        rad[bad] += rng.uniform(-0.4, 0.4, bad.sum())
        ex, ey = r * q * np.cos(t) * rad, r / q * np.sin(t) * rad
        x = (cx + np.cos(ang) * ex - np.sin(ang) * ey).astype(np.float32)
        y = (cy + np.sin(ang) * ex + np.cos(ang) * ey).astype(np.float32)
        if trial % 5 == 0:
            x[rng.integers(0, n, 2)] = np.nan
        _assert_same_fit(robust_ellipse, robust_ellipse_reference, np.stack([x, y]), r)


def test_row_medians_are_the_reference():
    """The upper median of each row's finite values: one partition when all are finite, per row otherwise."""
    from odin_id.video._kernels import row_medians, row_medians_reference

    rng = np.random.default_rng(2)
    for trial in range(30):
        n = int(rng.integers(1, 41))
        props = rng.normal(10, 3, (3, n))
        keep = rng.random(n) < 0.8
        if trial % 3 == 1:
            props[rng.integers(0, 3), rng.integers(0, n)] = np.nan
        if trial % 7 == 2:
            keep[:] = False
        np.testing.assert_array_equal(row_medians(props.copy(), keep), row_medians_reference(props, keep))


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
        np.testing.assert_array_equal(got.median, want.median)
        np.testing.assert_array_equal(got.spread, want.spread)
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


def _limb_cases(scene, rng, n_frames):
    """Arguments (gray, u, v, r0, half_width, n_rays, step, profile, origin) of limb_points on drawn frames:
    spheres inside the frame, spheres whose searches cross its edges, and crops of the frame as the tracker
    cuts them (a box of half-width r0 + half_width + 8 px about the start point, shifted into the frame); in
    the opponent channel and in grey levels, both profiles, start points up to 2 px off, r0 up to 10 % off."""
    cases = []
    for k in range(n_frames):
        r = float(rng.choice([6.0, 9.0, 12.0, 20.0]))
        where = k % 3
        c = (rng.uniform(r + 3, W - r - 5), rng.uniform(r + 3, H - r - 5))
        if where == 1:  # 3 to 5 px from an edge (the disc itself whole): the search crosses the edge
            a = rng.uniform(r + 3, r + 5)
            c = [(a, c[1]), (W - 1 - a, c[1]), (c[0], a), (c[0], H - 1 - a)][k // 3 % 4]
        t = 5 + 0.37 * k
        f = scene.frame(t, centre=c, r=r, heading=rng.uniform(-3, 3), glare=moving_glare(t))
        for img in (chan(f), to_gray(f)):
            for profile in ("frame", "difference"):
                u, v = c[0] + rng.uniform(-2, 2), c[1] + rng.uniform(-2, 2)
                r0 = r * rng.uniform(0.9, 1.1)
                hw = float(rng.choice([1.5, 2.5, max(4.0, 0.35 * r0)]))
                n = int(rng.choice([24, 32, 40]))
                step = float(rng.choice([0.5, 0.5, 1.0]))  # (see test_limb_points_agree_with_the_reference)
                gray, origin = img, (0, 0)
                if where == 2 or rng.random() < 0.25:
                    half = int(r0 + hw + 8)
                    ox = min(max(int(u) - half, 0), max(W - 2 * half, 0))
                    oy = min(max(int(v) - half, 0), max(H - 2 * half, 0))
                    gray, origin = img[oy : oy + 2 * half, ox : ox + 2 * half], (ox, oy)
                cases.append((gray, u, v, r0, hw, n, step, profile, origin))
    return cases


def _limb_rays_agree(got, want, bg):
    """Per ray, whether the kernel's limb point and properties are the reference's to float32 rounding.

    The kernel works in float32: its limb points are float32 (an ulp is 3e-5 px at 300 px) and so are its
    profile samples (an ulp is 1.5e-5 at 255 grey levels), whose rounding the parabola's sub-sample offset
    (a ratio of differences of samples) and the step size and width read at the limb point carry on. So:
    points within 1e-3 px, step sizes [grey level] and widths [px] within 1e-3 + 1e-3 of their size (the
    differences measured are an order of magnitude smaller: benchmarks/RESULTS.md). The background's spread
    is looked up at the limb point's nearest pixel: the same number, except where the point is within
    rounding of the boundary between two pixels (float32 and float64 round it to different ones, rarely):
    there it must be the spread at the kernel's own point."""
    (gxy, gp), (wxy, wp) = got, want
    ok = np.all(np.abs(gxy - wxy) <= 1e-3, axis=0)
    for q in (0, 2):
        ok &= np.abs(gp[q] - wp[q]) <= 1e-3 + 1e-3 * np.abs(wp[q])
    on_boundary = np.any(np.abs(wxy - np.floor(wxy) - 0.5) <= 1e-3, axis=0)
    col = np.clip(np.rint(gxy[0]).astype(int), 0, bg.shape[1] - 1)
    row = np.clip(np.rint(gxy[1]).astype(int), 0, bg.shape[0] - 1)
    ok &= (gp[1] == wp[1]) | (on_boundary & (gp[1] == bg.spread[row, col]))
    return ok


def _opencv_major():
    import cv2

    return int(cv2.__version__.split(".")[0])


@pytest.mark.skipif(
    _opencv_major() < 5,
    reason="OpenCV 4's remap rounds sample coordinates to 1/32 px (limb points ~0.005 px off the reference's)",
)
@pytest.mark.parametrize("seed", range(3))
def test_limb_points_agree_with_the_reference(scene, bg, seed):
    """limb_points (float32, few NumPy calls) against limb_points_reference (per ray, float64) on drawn
    frames: the same limb points and properties to float32 rounding, ray by ray.

    Where two neighbouring weighted gradient samples tie to within the kernel's rounding (its float32
    samples, and its cached prior, a Gaussian about r0 and the first radius rounded to 0.001 px: weights up
    to 4e-4 off), which of them is the outermost peak is decided by that rounding, and the two choices'
    limb points differ by up to half a sample (the parabola's offset is clipped at half a sample from the
    one, not from the other; how rarely: benchmarks/RESULTS.md). Such a ray must agree with the reference
    for an r0 1e-3 px off instead (the samples 1e-3 px along the ray: the gradients ~1e-3 relative), and be
    rare; a ray that agrees with none of the three is an error.

    Steps of 0.5 px (the detector's) and 1 px: at 0.25 px the six samples a parabola's three gradients are
    made from can lie in one pixel's bilinear patch, where the gradient is linear along the ray, the
    parabola is a line (its curvature 0 to rounding) and its offset 0 or half a sample by rounding."""
    from odin_id.video._kernels import limb_points, limb_points_reference

    rng = np.random.default_rng(100 + seed)
    rays = ties = 0
    for gray, u, v, r0, hw, n, step, profile, origin in _limb_cases(scene, rng, 12):
        kw = dict(step=step, profile=profile, origin=origin)
        got = limb_points(gray, bg, u, v, r0, hw, n, **kw)
        want = limb_points_reference(gray, bg, u, v, r0, hw, n, **kw)
        assert got is not None and want is not None
        assert got[0].shape == want[0].shape == (2, n) and got[1].shape == want[1].shape == (3, n)
        ok = _limb_rays_agree(got, want, bg)
        rays += n
        if not ok.all():
            near = np.zeros(n, bool)
            for dr in (-1e-3, 1e-3):
                near |= _limb_rays_agree(got, limb_points_reference(gray, bg, u, v, r0 + dr, hw, n, **kw), bg)
            ties += int(np.count_nonzero(~ok & near))
            bad = np.flatnonzero(~(ok | near))
            case = (u, v, r0, hw, n, step, profile, origin)
            assert bad.size == 0, f"rays {bad} of {case}: {got[0][:, bad]} vs {want[0][:, bad]}"
    assert ties <= rays // 1000, (ties, rays)


def test_limb_points_without_a_step_agree_with_the_reference(bg):
    """A profile without any step (a flat frame; the background itself, profile "difference"): no peak on any
    ray, so the limb point is at the last gradient sample with two neighbours, the step size 0, in both."""
    from odin_id.video._kernels import limb_points, limb_points_reference

    for gray, profile in ((np.full((H, W), 97, np.uint8), "frame"), (bg.median.copy(), "difference")):
        for u, v, r0, hw, origin in ((160.3, 120.6, 9.0, 4.0, (0, 0)), (40.2, 30.7, 12.5, 2.5, (0, 0))):
            got = limb_points(gray, bg, u, v, r0, hw, 32, profile=profile, origin=origin)
            want = limb_points_reference(gray, bg, u, v, r0, hw, 32, profile=profile, origin=origin)
            assert _limb_rays_agree(got, want, bg).all()
            assert np.all(got[1][0] == 0) and np.all(want[1][0] == 0)
            # the samples are at r0 - hw - 3 to r0 + hw + 3 px by 0.5 px, the gradients half-way between them:
            # the last gradient with two neighbours is at r0 + hw + 3 - 0.5 - 0.25 px (its parabola flat: no offset)
            np.testing.assert_allclose(np.hypot(want[0][0] - u, want[0][1] - v), r0 + hw + 2.25, rtol=1e-12)


@pytest.mark.slow
def test_limb_points_are_none_where_the_reference_is(scene, bg):
    """Start points across the frame's edges and beside a crop: None (fewer than 4 columns or rows of the
    rays' box in the image) exactly where the reference says None. (Only None is compared here: where the
    search lies beyond the image, the profiles are the replicated edge, straight lines whose gradient ties
    everywhere, and the limb points on them are rounding noise, in float32 and float64 alike.)"""
    from odin_id.video._kernels import limb_points, limb_points_reference

    img = chan(scene.frame(2.0, centre=(30.0, 40.0), r=9.0))
    crop = img[70:130, 60:120]  # full-frame pixels (60, 70) to (119, 129)
    seen = set()
    for r0, hw in ((9.0, 4.0), (6.3, 1.5), (20.0, 7.0)):
        reach = r0 + hw + 5.5  # about the rays' box's half-width, last radius + 2 px
        for d in np.arange(-3.0, 8.0, 0.23):  # the box from 0 to about 8 columns (rows) in the frame
            for u, v, gray, origin in (
                (d - reach, 100.0, img, (0, 0)),
                (150.0, d - reach, img, (0, 0)),
                (W - 1 - d + reach, H - 1 - d + reach, img, (0, 0)),
                (d - reach + 60, 100.0, crop, (60, 70)),  # left of the crop
                (90.0, 130 + reach - d, crop, (60, 70)),  # below it
            ):
                for profile in ("frame", "difference"):
                    args = (gray, bg, u, v, r0, hw, 32)
                    got = limb_points(*args, profile=profile, origin=origin)
                    want = limb_points_reference(*args, profile=profile, origin=origin)
                    assert (got is None) == (want is None), (u, v, r0, hw, origin)
                    seen.add(got is None)
    assert seen == {True, False}
