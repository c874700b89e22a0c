"""Hand-tuned kernels of the detector and the background model, each next to its plain reference.

The tracker calls these thousands of times per second of video on small arrays, where each NumPy call's
fixed cost (a microsecond or two) outweighs its arithmetic; they are written for few calls, in-place
operations and cached constants. Each has a plain reference implementation here, written for reading, that
the tests compare it with (tests/test_detect.py):

==========================  ==================================  ============================================
kernel                      reference                           what
==========================  ==================================  ============================================
:func:`stack_median`        :func:`stack_median_reference`      per-pixel median of a uint8 stack (a sorting
                                                                network of element-wise minima and maxima)
:func:`limb_points`         :func:`limb_points_reference`       limb point per ray around a start point
:func:`fit_circle`          (inside robust_circle_reference)    algebraic (Kasa) circle fit, one reduction
:func:`upper_median_of`     ``np.partition(a, k)[k]``           k-th smallest, partitioned in place
:func:`rms_of`              ``np.sqrt(np.mean(res * res))``     root mean square
:func:`robust_circle`       :func:`robust_circle_reference`     circle fit with iterated outlier rejection
:func:`ellipse_residuals`   none (the ellipse's geometry:       scaled distances of points from an ellipse
                            tests/test_detect.py)
:func:`robust_ellipse`      :func:`robust_ellipse_reference`    ellipse fit after a robust circle, iterated
                                                                outlier rejection
:func:`row_medians`         :func:`row_medians_reference`       upper median of each row's finite values
                                                                (:func:`finite_upper_median`)
==========================  ==================================  ============================================
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

# -- median of a stack of frames ----------------------------------------------------------------------


def stack_median(stack):
    """Per-pixel median of a (K, H, W) uint8 stack -> float32 (the mean of the two middle values for even K).

    A sorting network (Batcher's odd-even merge sort of the K planes padded with 255 to a power of two,
    pruned to the comparators the middle ranks depend on) of element-wise minima and maxima over whole
    planes: several times faster than ``np.partition`` along the first axis, the same numbers. Whole frames
    go by bands of rows (~40 KB a plane) so that the planes stay in the processor's cache.
    """
    K, H, W = stack.shape
    rows = max(1, 40000 // max(W, 1))
    if H <= 2 * rows:
        return _network_median(stack)
    out = np.empty((H, W), np.float32)
    for y in range(0, H, rows):
        out[y : y + rows] = _network_median(stack[:, y : y + rows])
    return out


def _network_median(stack):
    """:func:`stack_median` of one (K, h, W) block."""
    k = stack.shape[0]
    mids = (k // 2,) if k % 2 else (k // 2 - 1, k // 2)
    pairs, n = _median_network(k)
    # planes[i]: an input plane (a view, never written), an array of our own (written in place: no new
    # arrays in the loop) or None, a padding plane of 255s: min(a, 255) = a and max(a, 255) = 255, so a
    # comparator with a padding plane moves at most a reference
    planes = [stack[i] for i in range(k)] + [None] * (n - k)
    own = [False] * n
    spare = None  # an array of our own no longer used
    for i, j in pairs:
        a, b = planes[i], planes[j]
        if b is None:
            continue
        if a is None:
            planes[i], planes[j], own[i], own[j] = b, None, own[j], False
            continue
        lo = np.minimum(a, b, out=spare)
        spare = None
        if own[j]:
            hi = np.maximum(a, b, out=b)
            if own[i]:
                spare = a
        elif own[i]:
            hi = np.maximum(a, b, out=a)
        else:
            hi = np.maximum(a, b)
        planes[i], planes[j], own[i], own[j] = lo, hi, True, True
    if len(mids) == 1:
        return planes[mids[0]].astype(np.float32)
    return 0.5 * (planes[mids[0]].astype(np.float32) + planes[mids[1]])


@lru_cache(maxsize=16)
def _median_network(k):
    """Comparators (i, j), i < j, that sort ranks k//2 (and k//2 - 1) of k inputs padded to n = 2^m; and n."""
    n = 1
    while n < k:
        n *= 2
    pairs = []

    def merge(lo, hi, r):
        step = 2 * r
        if step < hi - lo:
            merge(lo, hi, step)
            merge(lo + r, hi, step)
            pairs.extend((i, i + r) for i in range(lo + r, hi - r, step))
        else:
            pairs.append((lo, lo + r))

    def sort(lo, hi):
        if hi - lo >= 1:
            mid = lo + (hi - lo) // 2
            sort(lo, mid)
            sort(mid + 1, hi)
            merge(lo, hi, 1)

    sort(0, n - 1)
    need = {k // 2, k // 2 - 1} if k % 2 == 0 else {k // 2}
    kept = []
    for i, j in reversed(pairs):  # keep only comparators the wanted ranks depend on
        if i in need or j in need:
            kept.append((i, j))
            need |= {i, j}
    return tuple(reversed(kept)), n


def stack_median_reference(stack):
    """:func:`stack_median` as NumPy computes it."""
    return np.median(np.asarray(stack, float), axis=0).astype(np.float32)


# -- limb points and circle fits ----------------------------------------------------------------------


@lru_cache(maxsize=64)
def _unit_rays(n):
    """Directions of n rays: rows (cos, sin), shape (2, n), float32 (read-only)."""
    a = np.arange(n) * (2 * np.pi / n)
    rows = np.stack([np.cos(a).astype(np.float32), np.sin(a).astype(np.float32)])
    rows.flags.writeable = False
    return rows


@lru_cache(maxsize=64)
def _neighbours(n):
    """Flat-index offsets, shape (3, n), of ray i's samples one radius before, at and after a radius of an
    (m, n) array of samples (radius-major: row j holds radius j of every ray) (read-only)."""
    a = np.arange(n) + np.array([[-n], [0], [n]])
    a.flags.writeable = False
    return a


def _sample(img, xs, ys):
    """Bilinear samples of a float32/uint8 image at float coordinates (replicated border)."""
    return cv2.remap(img, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


_STEP_OFFSETS = np.array([[-1.5], [1.5]], np.float32)  # the limb step: 1.5 px inside and outside
_STEP_OFFSETS.flags.writeable = False


def _const(value, dtype=np.float32):
    """A read-only 0-d array: as an operand it costs less than a Python or NumPy scalar (whose type NumPy
    resolves on every call) and gives the same numbers where the scalar would be cast to `dtype`."""
    a = np.array(value, dtype)
    a.flags.writeable = False
    return a


_TINY32 = _const(np.finfo(np.float32).tiny)


_ZERO32, _QUARTER32, _HALF32, _MINUS_HALF32, _TWO32, _GRAD_FLOOR32 = (
    _const(x) for x in (0.0, 0.25, 0.5, -0.5, 2.0, 1e-6)
)


_ONE64 = _const(1.0, np.float64)


_ZERO_INT = _const(0, int)


@lru_cache(maxsize=8)
def _step_constants(step):
    """(step / 2, step) as float32 0-d arrays."""
    return _const(step / 2), _const(step)


@lru_cache(maxsize=16)
def _index_bounds(H, W):
    """Largest (column, row) index of an (H, W) image as a (2, 1) array (read-only)."""
    a = np.array([[W - 1], [H - 1]])
    a.flags.writeable = False
    return a


def limb_points(gray, bg, u, v, r0, half_width, n_rays, step=0.5, profile="frame", origin=(0, 0)):
    """Limb point per ray: radius of the outermost sharp step of the frame (or frame - background) near r0.

    `gray` may be a crop of the frame whose first pixel is at `origin` (full-frame coordinates).
    Returns None when less than 4 px of the search window is inside the image, else (xy, props): xy (2, n_rays) float32, the limb points'
    columns and rows [px]; props (3, n_rays) float64, per ray the size of the step across the limb
    |profile 1.5 px inside - 1.5 px outside| [grey level], the background's spread at the limb point [grey
    level] and the limb width (step / steepest gradient) [px].
    (Written for few NumPy calls on these small arrays: each costs a microsecond or two whatever its size.
    The samples are radius-major, (m radii, n rays), so that the steps along the rays are whole-row slices:
    contiguous blocks, cheaper than strided ones. The x and y of the limb points are the rows of one array.)"""
    pad = int(round(3.0 / step))  # samples beyond the search window, for the step size
    r_lo = max(1.0, r0 - half_width - pad * step)
    radii = np.arange(r_lo, r0 + half_width + (pad + 1) * step, step, dtype=np.float32)
    H, W = bg.shape
    ox, oy = origin
    m = radii.size
    rmax = float(radii[-1]) + 2
    x0, x1 = max(ox, int(u - rmax)), min(ox + gray.shape[1], int(u + rmax) + 2)
    y0, y1 = max(oy, int(v - rmax)), min(oy + gray.shape[0], int(v + rmax) + 2)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None
    diff = gray[y0 - oy : y1 - oy, x0 - ox : x1 - ox].astype(np.float32)
    if profile == "difference":
        diff -= bg.median[y0:y1, x0:x1]
    xy = _unit_rays(n_rays)[:, None, :] * radii[:, None]  # (2, m, n)
    xy += np.array([u - x0, v - y0], np.float32)[:, None, None]
    # (sampled as one row: OpenCV runs a one-row remap on this thread, not its pool: the same samples)
    diff = _sample(diff, xy[0].reshape(1, -1), xy[1].reshape(1, -1)).reshape(m, n_rays)
    # light smoothing along the ray (0.25 a + 0.5 b + 0.25 c, as 0.25 ((2 b + a) + c): the same floats, the
    # scalings by powers of two being exact), then the gradient between samples
    p = diff.copy()
    pm = p[1:-1]
    np.add(diff[1:-1], diff[1:-1], out=pm)
    pm += diff[:-2]
    pm += diff[2:]
    pm *= _QUARTER32
    g = p[1:] - p[:-1]  # (m-1, n), at radii[:-1] + step/2
    np.abs(g, out=g)
    half_step32, step32 = _step_constants(step)
    rg = radii[:-1] + half_step32
    # the prior, zero outside the search window (a range of samples: rg increases)
    lo = int(rg.searchsorted(np.float32(r0 - half_width - 1e-6), "left"))  # = count of rg < ...
    hi = int(rg.searchsorted(np.float32(r0 + half_width + 1e-6), "right"))  # = count of rg <= ...
    gw = g * _prior(rg, r0, half_width, lo, hi)
    # the limb is the OUTERMOST strong step (shading inside a sphere can be steeper than its limb): the last
    # local maximum of at least half the ray's largest (and above zero: the threshold is at least the
    # smallest normal float); a >= b and a >= c and a >= t <=> a >= max(b, c, t), NaN or not
    inner = gw[1:-1]
    thr = np.maximum.reduce(inner, 0)
    thr *= _HALF32
    np.maximum(thr, _TINY32, out=thr)
    nb = np.maximum(gw[:-2], gw[2:])
    np.maximum(nb, thr, out=nb)
    peak = inner >= nb
    k = inner.shape[0] - peak[::-1].argmax(axis=0)  # index in g (inner's last True + 1; none: the last)
    g0, g1, g2 = g.ravel()[k * n_rays + _neighbours(n_rays)]
    den = g0 - _TWO32 * g1 + g2
    neg = den < _ZERO32
    if neg.all():  # (a peak on every ray: the usual case)
        off = _HALF32 * (g0 - g2) / den
    else:
        off = np.where(neg, 0.5 * (g0 - g2) / np.where(neg, den, -1), 0.0)
    np.minimum(np.maximum(off, _MINUS_HALF32, out=off), _HALF32, out=off)  # (np.clip's wrapper costs more)
    r_edge = rg[k] + off * step32
    # step across the limb: the profile 1.5 px inside minus 1.5 px outside the limb point
    fio = r_edge + _STEP_OFFSETS  # (r_edge - 1.5, r_edge + 1.5)
    fio -= radii[0]
    fio /= step32
    np.minimum(np.maximum(fio, _ZERO32, out=fio), m - 1.001, out=fio)
    io = fio.astype(int)
    fr = fio - io
    io *= n_rays
    io = io + _neighbours(n_rays)[1:, None, :]  # (2 radii: at and after, 2 sides, n)
    d0, d1 = diff.ravel()[io]
    v_io = d0 * (_ONE64 - fr) + d1 * fr
    props = np.empty((3, n_rays))
    np.subtract(v_io[0], v_io[1], out=props[0])
    np.abs(props[0], out=props[0])
    np.divide(props[0], np.maximum(g1 / step32, _GRAD_FLOOR32), out=props[2])  # [px]
    pxy = _unit_rays(n_rays) * r_edge
    pxy += np.array([[u], [v]], np.float32)
    ixy = np.rint(pxy).astype(int)
    np.minimum(np.maximum(ixy, _ZERO_INT, out=ixy), _index_bounds(H, W), out=ixy)
    props[1] = bg.spread[ixy[1], ixy[0]]
    return pxy, props


@lru_cache(maxsize=64)
def _grid(n, step):
    """step * arange(n), float64 (read-only)."""
    a = step * np.arange(n)
    a.flags.writeable = False
    return a


@lru_cache(maxsize=256)
def _prior_cached(key, lo, hi):
    rg0, n, step, r0, hw = key
    x = _grid(n, step) + rg0  # = rg0 + step * arange(n)
    x -= r0  # the Gaussian exp(-0.5 ((x - r0) / s) ** 2), in place
    x /= max(1.5, hw)
    np.square(x, out=x)
    x *= -0.5
    np.exp(x, out=x)
    w = x.astype(np.float32)
    w[:lo] = 0
    w[hi:] = 0
    w.flags.writeable = False
    return w[:, None]


def _prior(rg, r0, hw, lo, hi):
    """Weight of the gradient samples at radii rg, shape (rg.size, 1): a Gaussian about r0 [px], zero outside
    rg[lo:hi] (read-only)."""
    rg0, rg1 = rg[:2].tolist()  # (their difference is exact in float32 too: Sterbenz)
    return _prior_cached((round(rg0, 3), rg.size, round(rg1 - rg0, 3), round(r0, 3), round(hw, 3)), lo, hi)


def limb_points_reference(gray, bg, u, v, r0, half_width, n_rays, step=0.5, profile="frame", origin=(0, 0)):
    """:func:`limb_points` written plainly: one ray at a time, in float64; xy and props both float64.

    The samples are bilinear interpolations written out here (:func:`_bilinear_reference`), not
    :func:`_sample`: a comparison with the kernel then checks its sampling too (the box of pixels it cuts,
    the crop's origin, the replicated border, the direction of the rays), not only what follows it. Since
    OpenCV 5, cv2.remap of a float32 image at float32 coordinates is this interpolation to float32 rounding;
    OpenCV 4 rounds the coordinates to 1/32 px first (up to 1/64 px off), which this reference does not do.
    The prior is the Gaussian about r0 itself; the kernel's cached one is that for r0, half_width and the
    first gradient radius rounded to 0.001 px (weights up to 4e-4 off), which can decide a near-tie between
    two peaks the other way (see tests/test_detect.py).
    """
    # the radii of the samples along every ray: the search window r0 +- half_width, and `pad` samples (3 px)
    # beyond it on either side, where the step across the limb is read 1.5 px inside and outside a limb
    # point; the rays start 1 px from (u, v) at the least. (np.arange counts its values in float64 whatever
    # its dtype: these are as many as the kernel's float32 radii.)
    pad = int(round(3.0 / step))
    r_lo = max(1.0, r0 - half_width - pad * step)
    radii = np.arange(r_lo, r0 + half_width + (pad + 1) * step, step)
    m = radii.size

    # the box of pixels about (u, v) that the rays reach (their last radius + 2 px), within `gray`, whose
    # first pixel is the full-frame pixel `origin`: with fewer than 4 of its columns or rows in `gray` there
    # is too little of the search to measure
    H, W = bg.shape
    ox, oy = origin
    h, w = gray.shape
    reach = radii[-1] + 2.0
    x0, x1 = max(ox, int(u - reach)), min(ox + w, int(u + reach) + 2)
    y0, y1 = max(oy, int(v - reach)), min(oy + h, int(v + reach) + 2)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None

    # the image the profiles are read in: the frame itself, or the frame minus the background (where static
    # pool markings cancel); the background is full-frame, `gray` may be a crop of it
    img = np.asarray(gray, np.float64)
    if profile == "difference":
        img = img - bg.median[oy : oy + h, ox : ox + w]

    xy = np.empty((2, n_rays))
    props = np.empty((3, n_rays))
    for i in range(n_rays):
        # the profile along ray i, at angle 2 pi i / n from the column axis towards the row axis, sampled
        # at the radii (crop coordinates: full-frame ones less the origin)
        angle = 2.0 * math.pi * i / n_rays
        c, s = math.cos(angle), math.sin(angle)
        f = _bilinear_reference(img, u + radii * c - ox, v + radii * s - oy)

        # light smoothing along the ray, [0.25, 0.5, 0.25] (the two end samples kept as they are), then the
        # size of the gradient between neighbouring samples, at the radii half-way between them
        p = f.copy()
        p[1:-1] = 0.25 * f[:-2] + 0.5 * f[1:-1] + 0.25 * f[2:]
        g = np.abs(p[1:] - p[:-1])
        rg = radii[:-1] + step / 2

        # the prior: a Gaussian about r0 (at least 1.5 px wide), zero outside the search window r0 +-
        # half_width (its edges included, to 1e-6 px against rounding); the samples beyond it are only for
        # the step size
        in_window = (rg >= r0 - half_width - 1e-6) & (rg <= r0 + half_width + 1e-6)
        prior = np.exp(-0.5 * ((rg - r0) / max(1.5, half_width)) ** 2)
        gw = np.where(in_window, g * prior, 0.0)

        # the limb is the OUTERMOST strong step, since shading inside a sphere can be steeper than its limb:
        # the last local maximum (>= both neighbours) of the weighted gradient that is at least half the
        # largest on the ray and above zero; only the samples with two neighbours, 1 .. m - 3, are looked
        # at, and without such a peak (a flat or NaN profile) the last of them is taken
        largest = np.max(gw[1:-1])
        k = m - 3
        for j in range(m - 3, 0, -1):
            if gw[j] > 0 and gw[j] >= 0.5 * largest and gw[j] >= gw[j - 1] and gw[j] >= gw[j + 1]:
                k = j
                break

        # sub-sample position of the peak: the vertex of the parabola through the (unweighted) gradient at
        # samples k - 1, k, k + 1, if it opens downwards, and at most half a sample from sample k
        g0, g1, g2 = g[k - 1], g[k], g[k + 1]
        den = g0 - 2.0 * g1 + g2
        off = 0.5 * (g0 - g2) / den if den < 0 else 0.0
        off = min(max(off, -0.5), 0.5)
        r_edge = rg[k] + off * step

        # the step across the limb: the (unsmoothed) profile 1.5 px inside minus 1.5 px outside the limb
        # point, interpolated linearly between the samples (beyond the ends of the ray: its end samples; the
        # kernel stops 0.001 sample short of the last one, which only a ray without a peak reaches); its
        # size, and the limb's width, the step over the steepest gradient [grey level / px] (floored)
        inside = np.interp(r_edge - 1.5, radii, f)
        outside = np.interp(r_edge + 1.5, radii, f)
        size = abs(inside - outside)
        width = size / max(g1 / step, 1e-6)

        # the limb point (full-frame), and the background's spread at the pixel it is in (rounded to the
        # nearest pixel, half to even as np.rint does; clipped to the frame)
        px, py = u + r_edge * c, v + r_edge * s
        col = min(max(int(np.rint(px)), 0), W - 1)
        row = min(max(int(np.rint(py)), 0), H - 1)
        xy[:, i] = px, py
        props[:, i] = size, float(bg.spread[row, col]), width
    return xy, props


def _bilinear_reference(img, x, y):
    """Bilinear interpolation of the 2-D array img at the points (x, y) [px; pixel centres at integers]:
    float64, the edge pixels replicated beyond the edges (as cv2.BORDER_REPLICATE)."""
    h, w = img.shape
    col, row = np.floor(x), np.floor(y)  # the upper left of the four pixels about each point
    fx, fy = x - col, y - row  # the weights of the right and of the lower two
    left = np.clip(col, 0, w - 1).astype(int)
    right = np.clip(col + 1, 0, w - 1).astype(int)
    upper = np.clip(row, 0, h - 1).astype(int)
    lower = np.clip(row + 1, 0, h - 1).astype(int)
    top = (1 - fx) * img[upper, left] + fx * img[upper, right]
    bottom = (1 - fx) * img[lower, left] + fx * img[lower, right]
    return (1 - fy) * top + fy * bottom


def fit_circle(xy, sums=None):
    """Algebraic (Kasa) circle fit on centred coordinates: centre (a, b) and radius.

    `xy` (2, n): the points' x and y in C-contiguous rows (each row's sums are then those of the row alone);
    `sums`: their row sums when already known."""
    n = xy.shape[1]
    total = np.add.reduce  # = ndarray.sum without its Python wrapper
    mxy = (total(xy, axis=1) if sums is None else sums) / n
    c = xy - mxy[:, None]  # (xc, yc)
    # the six sums in one reduction over the rows of (xx, yy, xc yc, xc z, yc z, z), z = xx + yy
    p = np.empty((6, n), c.dtype)
    np.multiply(c, c, out=p[:2])
    np.add(p[0], p[1], out=p[5])
    np.multiply(c[0], c[1], out=p[2])
    np.multiply(c, p[5], out=p[3:5])
    sxx, syy, sxy, bx, by, sz = total(p, axis=1)
    bx, by = bx / 2, by / 2
    mx, my = mxy
    det = sxx * syy - sxy * sxy
    if not det > 1e-9:
        return mx, my, 0.0
    a = (bx * syy - by * sxy) / det
    b = (by * sxx - bx * sxy) / det
    return mx + a, my + b, float(np.sqrt(a * a + b * b + sz / n))


@lru_cache(maxsize=64)
def _all_points(n):
    a = np.ones(n, bool)
    a.flags.writeable = False
    return a


def upper_median_of(a, k):
    """a[k] of `a` sorted (a scratch copy, partitioned in place: np.partition without its wrapper's copy)."""
    a.partition(k)
    return a[k]


def rms_of(res, nk):
    """sqrt(mean(res**2)) of a 1-D float array of nk values, as np.sqrt(np.mean(res * res)) computes it."""
    q = res * res
    return float(np.sqrt(q.dtype.type(float(np.add.reduce(q)) / nk)))


def robust_circle(xy, r_hint, tol_frac=0.2):
    """Circle fit with iterated outlier rejection to points xy (2, n); returns (a, b, r, inlier mask, rms) or None."""
    x, y = xy
    n = xy.shape[1]
    sums = np.add.reduce(xy, axis=1)
    sx, sy = sums.tolist()
    if math.isfinite(sx) and math.isfinite(sy):  # (finite sums: every point finite)
        keep, nk = _all_points(n), n
        if nk < 6:
            return None
        a, b, r = fit_circle(xy, sums)
    else:
        fin = np.isfinite(xy)
        keep = fin[0] & fin[1]
        nk = int(np.count_nonzero(keep))
        if nk < 6:
            return None
        a, b, r = fit_circle(xy.compress(keep, axis=1))
    for _ in range(3):
        res = np.hypot(x - a, y - b)
        res -= r
        np.abs(res, out=res)
        mad = upper_median_of(res[keep], nk // 2) * 1.4826
        new = res <= min(max(0.75, 3.0 * mad, tol_frac * r_hint), 0.35 * r_hint + 0.75)
        nn = int(np.count_nonzero(new))
        if nn < 6:
            return None
        if nn == nk and new.tobytes() == keep.tobytes():  # converged: the fit of these points is (a, b, r)
            break
        keep, nk = new, nn
        a, b, r = fit_circle(xy.compress(keep, axis=1))
    else:
        res = np.hypot(x - a, y - b) - r
    return a, b, r, keep, rms_of(res[keep], nk)


def ellipse_residuals(xy, ell):
    """Signed distances [px] (scaled by sqrt(a b)) of the points xy (2, n) from an ellipse of cv2.fitEllipse*."""
    (cx, cy), (w, h), ang = ell
    a, b = max(w / 2, 1e-6), max(h / 2, 1e-6)
    t = math.radians(ang)
    c, s = np.float64(math.cos(t)), np.float64(math.sin(t))
    d = xy - np.array((cx, cy), np.float32)[:, None]  # (dx, dy), float32
    e = np.array((c, s, -s, c)).reshape(2, 2, 1) * d  # (2, 2, n): (c dx, s dy), (-s dx, c dy)
    e = e[:, 0] + e[:, 1]  # (xe, ye), float64
    e /= np.array((a, b))[:, None]
    np.square(e, out=e)
    rho = e[0] + e[1]
    np.sqrt(rho, out=rho)
    rho -= _ONE64
    rho *= np.sqrt(a * b)
    return rho


def robust_circle_reference(xy, r_hint, tol_frac=0.2):
    """:func:`robust_circle` written plainly (separate x and y, np.partition, np.mean, np.array_equal)."""
    x, y = np.asarray(xy[0]), np.asarray(xy[1])

    def fit(x, y):
        n = x.size
        mx, my = np.sum(x) / n, np.sum(y) / n
        xc, yc = x - mx, y - my
        z = xc * xc + yc * yc
        sxx, syy, sxy = np.sum(xc * xc), np.sum(yc * yc), np.sum(xc * yc)
        bx, by = np.sum(xc * z) / 2, np.sum(yc * z) / 2
        det = sxx * syy - sxy * sxy
        if not det > 1e-9:
            return mx, my, 0.0
        a = (bx * syy - by * sxy) / det
        b = (by * sxx - bx * sxy) / det
        return mx + a, my + b, float(np.sqrt(a * a + b * b + np.sum(z) / n))

    keep = np.isfinite(x) & np.isfinite(y)
    if keep.sum() < 6:
        return None
    a, b, r = fit(x[keep], y[keep])
    for _ in range(3):
        res = np.abs(np.hypot(x - a, y - b) - r)
        nk = int(keep.sum())
        mad = np.partition(res[keep], nk // 2)[nk // 2] * 1.4826
        new = res <= min(max(0.75, 3.0 * mad, tol_frac * r_hint), 0.35 * r_hint + 0.75)
        if new.sum() < 6:
            return None
        if np.array_equal(new, keep):
            break
        keep = new
        a, b, r = fit(x[keep], y[keep])
    else:
        res = np.hypot(x - a, y - b) - r
    res = res[keep]
    return a, b, r, keep, float(np.sqrt(np.mean(res * res)))


def robust_ellipse(xy, r_hint):
    """The sphere's outline is an oval (perspective and refraction): an ellipse fit after a robust circle.

    Returns (u, v, radius = sqrt(a b), inlier mask, rms [px], axis ratio) or None.
    """
    circ = robust_circle(xy, r_hint)
    if circ is None:
        return None
    a, b, r, keep, rms = circ
    nk = int(np.count_nonzero(keep))
    if nk < 8:
        return a, b, r, keep, rms, 1.0
    ell = None
    for _ in range(2):
        pts = xy[:, keep].T  # (nk, 2), C-contiguous (the boolean index is column-major)
        try:
            ell = cv2.fitEllipseDirect(pts)
        except cv2.error:
            break
        res = ellipse_residuals(xy, ell)  # of every point to this ellipse, the last one fitted
        np.abs(res, out=res)
        # = `if not np.isfinite(res).all()`, tested first on the sum (one call: a finite sum has finite terms)
        if not math.isfinite(np.add.reduce(res)) and not np.isfinite(res).all():
            ell = None
            break
        mad = upper_median_of(res[keep], nk // 2) * 1.4826
        new = res <= max(0.6, 3.0 * mad)
        nn = int(np.count_nonzero(new))
        if nn < 8 or (nn == nk and new.tobytes() == keep.tobytes()):
            break
        keep, nk = new, nn
    if ell is None:
        return a, b, r, keep, rms, 1.0
    (cx, cy), (w, h), _ = ell
    if not (math.isfinite(cx) and math.isfinite(cy)) or min(w, h) <= 0 or max(w, h) / min(w, h) > 2.0:
        return a, b, r, keep, rms, 1.0
    return (
        float(cx),
        float(cy),
        float(np.sqrt(w * h) / 2),
        keep,
        rms_of(res[keep], nk),
        float(max(w, h) / min(w, h)),
    )


def robust_ellipse_reference(xy, r_hint):
    """:func:`robust_ellipse` written plainly (robust_circle_reference, np.isfinite(...).all(), np.partition,
    np.array_equal, np.mean)."""
    circ = robust_circle_reference(xy, r_hint)
    if circ is None:
        return None
    a, b, r, keep, rms = circ
    if keep.sum() < 8:
        return a, b, r, keep, rms, 1.0
    ell = None
    for _ in range(2):
        try:
            ell = cv2.fitEllipseDirect(np.ascontiguousarray(xy[:, keep].T))
        except cv2.error:
            break
        res = np.abs(ellipse_residuals(xy, ell))
        if not np.isfinite(res).all():
            ell = None
            break
        nk = int(keep.sum())
        mad = np.partition(res[keep], nk // 2)[nk // 2] * 1.4826
        new = res <= max(0.6, 3.0 * mad)
        if new.sum() < 8 or np.array_equal(new, keep):
            break
        keep = new
    if ell is None:
        return a, b, r, keep, rms, 1.0
    (cx, cy), (w, h), _ = ell
    if not (np.isfinite(cx) and np.isfinite(cy)) or min(w, h) <= 0 or max(w, h) / min(w, h) > 2.0:
        return a, b, r, keep, rms, 1.0
    res = res[keep]
    return (
        float(cx),
        float(cy),
        float(np.sqrt(w * h) / 2),
        keep,
        float(np.sqrt(np.mean(res * res))),
        float(max(w, h) / min(w, h)),
    )


# -- medians of the limb rays' properties ---------------------------------------------------------------


def finite_upper_median(a):
    """The upper median of the finite values of a 1-D array (NaN when none)."""
    a = a[np.isfinite(a)]  # a new array: partitioned in place
    if a.size == 0:
        return float("nan")
    return float(upper_median_of(a, a.size // 2))


def row_medians(props, keep):
    """:func:`finite_upper_median` of each row of props[:, keep] (a list of floats): when every value is
    finite, one partition of the whole selection along its rows."""
    sel = props[:, keep]
    nk = sel.shape[1]
    if nk and np.isfinite(sel).all():
        sel.partition(nk // 2, axis=1)
        return sel[:, nk // 2].tolist()
    return [finite_upper_median(row) for row in sel]


def row_medians_reference(props, keep):
    """:func:`row_medians` written plainly: np.partition of each row's finite values."""
    out = []
    for row in props[:, keep]:
        f = row[np.isfinite(row)]
        out.append(float(np.partition(f, f.size // 2)[f.size // 2]) if f.size else float("nan"))
    return out
