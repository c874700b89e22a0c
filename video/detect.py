"""Finding ODIN in one overhead frame: a background model of the pool and a sub-pixel sphere detector.

The standard calls::

    bg = background_model(gray_frames)                       # temporal median + per-pixel spread
    cands = find_candidates(gray, bg, radius_px=30.0)        # whole-frame search (acquisition)
    det = measure_sphere(gray, bg, cands[0].u_px, cands[0].v_px, radius_px=30.0)
    if det.success: print(det.u_px, det.v_px, det.radius_px, det.confidence)
    mark = measure_heading_marker(gray, det)                 # angle of the marker in the image

How it works
------------
- **Background** (:func:`background_model`): the per-pixel temporal median of frames sampled across the
  whole video. Caustics, glare and ripples move, so the median is the pool floor with its markings; the
  per-pixel median absolute deviation (MAD) of the samples measures how much each pixel flickers, so the
  foreground threshold is higher where caustics dance. A vehicle that rests somewhere for part of the
  run is removed by :func:`clean_background`, which recomputes the median of those pixels from the
  samples in which the vehicle was elsewhere.
- **Candidates** (:func:`find_candidates`): the frame minus the background, divided by the local
  flicker, is thresholded on a 4x smaller image; connected blobs whose area is that of a sphere of the
  expected image radius are kept. Glare and caustics make blobs too, so a candidate is only a place to
  look.
- **Measurement** (:func:`measure_sphere`): rays are cast from a start point; along each ray the
  difference image (frame minus background) is sampled and the sphere's limb is the sharpest step
  nearest to the expected radius, located to sub-pixel by a parabola through the gradient peak. A
  circle is fitted to the limb points (algebraic fit, then iterated outlier rejection), twice. Static
  pool markings cancel in the difference image, the thruster mounts and partial occlusion are rejected
  as outlying rays. A detection is accepted only when enough rays agree on one circle of a plausible
  radius with a sharp edge: soft glare blobs and caustic cells fail the sharpness and agreement tests.
  Only about 2000 pixels are read per frame (``cv2.remap`` at the ray points), so a locked tracker
  never touches the rest of the frame.
- **Heading marker** (:func:`measure_heading_marker`): the mean brightness on a ring inside the disc as
  a function of angle, minus its four-fold symmetric part (the thruster mounts) and its first harmonic
  (directional shading); the marker is the strongest remaining peak, refined to sub-bin accuracy.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

__all__ = ["BackgroundModel", "Candidate", "SphereDetection", "MarkerDetection", "DetectorSettings",
           "background_model", "clean_background", "find_candidates", "measure_sphere",
           "measure_heading_marker", "to_gray"]


@dataclass(frozen=True)
class DetectorSettings:
    """Thresholds of the sphere detector (defaults suit 640x360 to 1920x1080 overhead video).

    Attributes
    ----------
    n_rays : int, default 64
        Rays cast from the start point to find the limb.
    min_inlier_fraction : float, default 0.55
        Fraction of rays that must agree on one circle.
    radius_tolerance : float, default 0.3
        Accepted fitted radius: expected radius times (1 -/+ this).
    max_rms_px : float, default 1.2
        Largest RMS distance [px] of the inlier limb points from the fitted circle (plus 4 % of r).
    min_contrast_sigma : float, default 5.0
        Smallest limb step, in units of the background's flicker (1.4826 MAD) at the limb.
    max_edge_width : float, default 0.3
        Largest limb width (step / steepest gradient) as a fraction of the radius: a sphere has a sharp
        limb, a glare blob a soft one.
    foreground_sigma : float, default 4.0
        Candidate threshold in units of the local flicker.
    """
    n_rays: int = 64
    min_inlier_fraction: float = 0.55
    radius_tolerance: float = 0.3
    max_rms_px: float = 1.2
    min_contrast_sigma: float = 5.0
    max_edge_width: float = 0.3
    foreground_sigma: float = 4.0


@dataclass(frozen=True)
class BackgroundModel:
    """Per-pixel background of the pool.

    Attributes
    ----------
    median : ndarray, shape (H, W), float32
        Temporal median of the sampled grey frames [grey level].
    spread : ndarray, shape (H, W), float32
        Robust temporal standard deviation, 1.4826 MAD, floored at `noise_floor` [grey level].
    samples : ndarray, shape (K, H, W), uint8
        The grey frames the model was made from (kept for :func:`clean_background`).
    sample_frames : ndarray, shape (K,), int
        Their frame indices.
    """
    median: np.ndarray
    spread: np.ndarray
    samples: np.ndarray
    sample_frames: np.ndarray
    noise_floor: float = 2.0

    @property
    def shape(self):
        return self.median.shape


@dataclass(frozen=True)
class Candidate:
    """A foreground blob the size of the sphere: a place to look (pixel coordinates, score = area match)."""
    u_px: float
    v_px: float
    area_px: float
    score: float


@dataclass(frozen=True)
class SphereDetection:
    """The measured image of the sphere in one frame.

    Attributes
    ----------
    success : bool
        True when the limb points agree on one plausible, sharp circle.
    status : int
        0 accepted; 1 too few limb points; 2 radius implausible; 3 poor circle fit; 4 low contrast;
        5 soft edge (glare-like); 6 start point outside the frame.
    message : str
    u_px, v_px : float
        Centre of the fitted circle [px] (image column, row; pixel centres at integers).
    radius_px : float
        Fitted radius [px].
    rms_px : float
        RMS distance of the inlier limb points from the circle [px].
    inlier_fraction : float
        Fraction of rays whose limb point is an inlier.
    contrast : float
        Median limb step [grey level] (signed: positive when the sphere is brighter than the pool).
    contrast_sigma : float
        |contrast| in units of the background flicker at the limb.
    edge_width : float
        Median limb width / radius.
    confidence : float
        0..1, from the inlier fraction, fit residual and contrast.
    """
    success: bool
    status: int
    message: str
    u_px: float = float("nan")
    v_px: float = float("nan")
    radius_px: float = float("nan")
    rms_px: float = float("nan")
    inlier_fraction: float = 0.0
    contrast: float = 0.0
    contrast_sigma: float = 0.0
    edge_width: float = float("nan")
    confidence: float = 0.0


@dataclass(frozen=True)
class MarkerDetection:
    """The heading marker seen in the image: angle [rad] from the image +u axis towards +v, confidence 0..1."""
    angle_rad: float
    confidence: float
    strength_sigma: float


def to_gray(frame):
    """Grey image (uint8, shape (H, W)) from a BGR or grey frame."""
    if frame.ndim == 2:
        return frame
    if frame.ndim == 3 and frame.shape[2] == 1:
        return frame[:, :, 0]
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


def background_model(frames, sample_frames=None, noise_floor=2.0):
    """Temporal median background of the pool from grey frames sampled across the video.

    Parameters
    ----------
    frames : sequence of ndarray, each (H, W) uint8 (or BGR, converted)
        At least 3 frames, ideally 20-60 spread over the whole run.
    sample_frames : sequence of int, optional
        Frame indices of `frames` (default 0..K-1).
    noise_floor : float, default 2.0
        Smallest spread [grey level] (sensor noise of a still pixel).

    Returns
    -------
    BackgroundModel
    """
    stack = np.stack([to_gray(f) for f in frames]).astype(np.uint8)
    if stack.shape[0] < 3:
        raise ValueError(f"background model: need at least 3 frames, got {stack.shape[0]}")
    median = np.median(stack, axis=0).astype(np.float32)
    spread = _spread(stack, median, noise_floor)
    idx = np.arange(stack.shape[0]) if sample_frames is None else np.asarray(sample_frames, int)
    return BackgroundModel(median, spread, stack, idx, float(noise_floor))


def _spread(stack, median, noise_floor):
    mad = np.median(np.abs(stack.astype(np.float32) - median), axis=0)
    spread = 1.4826 * mad
    # flicker is spatially smooth (caustic cells): a small blur stops single-pixel holes in the threshold
    spread = cv2.GaussianBlur(spread, (0, 0), 2.0)
    return np.maximum(spread, noise_floor).astype(np.float32)


def clean_background(bg, vehicle_px, radius_px, margin=1.35):
    """Background with the vehicle removed from the pixels it covered in some of the samples.

    Parameters
    ----------
    bg : BackgroundModel
    vehicle_px : ndarray, shape (K, 2)
        Vehicle centre [px] in each sample frame of `bg` (NaN where it was not found).
    radius_px : float or ndarray (K,)
        Its image radius [px].
    margin : float, default 1.35
        Masked disc radius as a multiple of the sphere radius.

    Returns
    -------
    BackgroundModel
        Each pixel's median and spread over the samples in which the vehicle did not cover it (pixels
        covered in every sample keep the old values).
    """
    K, H, W = bg.samples.shape
    vehicle_px = np.asarray(vehicle_px, float).reshape(K, 2)
    r = np.broadcast_to(np.asarray(radius_px, float), (K,)) * margin
    covered = np.zeros((K, H, W), bool)
    for k in range(K):
        if np.all(np.isfinite(vehicle_px[k])) and np.isfinite(r[k]):
            m = np.zeros((H, W), np.uint8)
            cv2.circle(m, (int(round(vehicle_px[k, 0] * 16)), int(round(vehicle_px[k, 1] * 16))),
                       int(round(r[k] * 16)), 1, -1, lineType=cv2.LINE_8, shift=4)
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
    # replace the spread around the touched pixels (re-smoothed the same way as in background_model)
    filled = np.where(np.isnan(spread_raw), bg.spread, spread_raw).astype(np.float32)
    filled = np.maximum(cv2.GaussianBlur(filled, (0, 0), 2.0), bg.noise_floor)
    grow = cv2.dilate(touched.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    spread[grow] = filled[grow]
    return BackgroundModel(median, spread, bg.samples, bg.sample_frames, bg.noise_floor)


def find_candidates(gray, bg, radius_px, settings=None, scale=None, max_candidates=8):
    """Foreground blobs of about the sphere's size in a whole grey frame.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
    bg : BackgroundModel
    radius_px : float
        Expected image radius of the sphere [px].
    scale : int, optional
        Down-sampling factor for the search (default: so that the sphere is about 8 px in radius).
    max_candidates : int, default 8

    Returns
    -------
    list of Candidate
        Best first (area closest to the sphere's).
    """
    settings = settings or DetectorSettings()
    if gray.shape != bg.shape:
        raise ValueError(f"frame size {gray.shape[::-1]} differs from the background's {bg.shape[::-1]}")
    s = int(scale or max(1, min(8, int(radius_px // 8))))
    if s > 1:
        size = (gray.shape[1] // s, gray.shape[0] // s)
        g = cv2.resize(gray, size, interpolation=cv2.INTER_AREA).astype(np.float32)
        b, sp = _downscaled(bg, s)
    else:
        g, b, sp = gray.astype(np.float32), bg.median, bg.spread
    z = cv2.absdiff(g, b) / sp
    fg = (z > settings.foreground_sigma).astype(np.uint8)
    rs = radius_px / s
    k = max(1, int(round(rs * 0.3)))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, kernel)
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel)
    n, _, stats, cent = cv2.connectedComponentsWithStats(fg, connectivity=8)
    area0 = np.pi * rs * rs
    out = []
    for i in range(1, n):
        area = stats[i, cv2.CC_STAT_AREA]
        w, h = stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT]
        ratio = area / area0
        if not 0.3 <= ratio <= 2.5 or max(w, h) > 3.5 * rs or min(w, h) < 0.8 * rs:
            continue
        score = float(np.exp(-abs(np.log(ratio))))
        out.append(Candidate(float(cent[i, 0] * s + (s - 1) / 2), float(cent[i, 1] * s + (s - 1) / 2),
                             float(area * s * s), score))
    out.sort(key=lambda c: -c.score)
    return out[:max_candidates]


def _downscaled(bg, s):
    cache = bg.__dict__.setdefault("_cache", {})
    if s not in cache:
        size = (bg.shape[1] // s, bg.shape[0] // s)
        cache[s] = (cv2.resize(bg.median, size, interpolation=cv2.INTER_AREA),
                    cv2.resize(bg.spread, size, interpolation=cv2.INTER_AREA))
    return cache[s]


@lru_cache(maxsize=64)
def _unit_rays(n):
    a = np.arange(n) * (2 * np.pi / n)
    return np.cos(a).astype(np.float32), np.sin(a).astype(np.float32)


def _sample(img, xs, ys):
    """Bilinear samples of a float32/uint8 image at float coordinates (replicated border)."""
    return cv2.remap(img, xs, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _limb_points(gray, bg, u, v, r0, half_width, n_rays, step=0.5):
    """Limb point per ray: radius of the outermost sharp step of (frame - background) near r0."""
    c, s = _unit_rays(n_rays)
    radii = np.arange(max(2.0, r0 - half_width), r0 + half_width + 3 * step, step, dtype=np.float32)
    H, W = gray.shape[:2]
    rmax = float(radii[-1]) + 2
    x0, x1 = max(0, int(u - rmax)), min(W, int(u + rmax) + 2)
    y0, y1 = max(0, int(v - rmax)), min(H, int(v + rmax) + 2)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None
    diff = gray[y0:y1, x0:x1].astype(np.float32)
    diff -= bg.median[y0:y1, x0:x1]
    xs = (u - x0) + c[:, None] * radii[None, :]
    ys = (v - y0) + s[:, None] * radii[None, :]
    diff = _sample(diff, xs, ys)
    # light smoothing along the ray, then the gradient between samples
    p = diff.copy()
    p[:, 1:-1] = 0.25 * diff[:, :-2] + 0.5 * diff[:, 1:-1] + 0.25 * diff[:, 2:]
    g = np.abs(p[:, 1:] - p[:, :-1])                      # (n, m-1), at radii[:-1] + step/2
    rg = radii[:-1] + step / 2
    prior = _prior(rg, r0, half_width)
    gw = g * prior
    # the limb is the OUTERMOST strong step (shading inside a sphere can be steeper than its limb)
    inner = gw[:, 1:-1]
    peak = (inner >= gw[:, :-2]) & (inner >= gw[:, 2:]) & (inner >= 0.5 * inner.max(axis=1, keepdims=True))
    k = (inner.shape[1] - 1 - np.argmax(peak[:, ::-1], axis=1)) + 1
    rows = np.arange(n_rays)
    g0, g1, g2 = g[rows, k - 1], g[rows, k], g[rows, k + 1]
    den = g0 - 2 * g1 + g2
    off = np.where(den < 0, 0.5 * (g0 - g2) / np.where(den < 0, den, -1), 0.0)
    off = np.clip(off, -0.5, 0.5)
    r_edge = rg[k] + off * step
    # step across the limb: mean difference 1.5..4 px inside minus 1.5..4 px outside
    ni = max(1, int(round(1.5 / step)))
    no = max(ni + 1, int(round(4.0 / step)))
    cs = np.concatenate([np.zeros((n_rays, 1), np.float32), np.cumsum(diff, axis=1)], axis=1)
    m = diff.shape[1]
    a_in, b_in = np.clip(k - no + 1, 0, m), np.clip(k - ni + 1, 0, m)
    a_out, b_out = np.clip(k + 1 + ni, 0, m), np.clip(k + 1 + no, 0, m)
    with np.errstate(invalid="ignore", divide="ignore"):
        m_in = (cs[rows, b_in] - cs[rows, a_in]) / (b_in - a_in)
        m_out = (cs[rows, b_out] - cs[rows, a_out]) / (b_out - a_out)
    stepv = m_in - m_out
    width = np.abs(stepv) / np.maximum(g1 / step, 1e-6)        # [px]
    px = u + c * r_edge
    py = v + s * r_edge
    iy = np.clip(np.rint(py).astype(int), 0, H - 1)
    ix = np.clip(np.rint(px).astype(int), 0, W - 1)
    return px, py, stepv, width, bg.spread[iy, ix]


@lru_cache(maxsize=256)
def _prior_cached(key):
    rg0, n, step, r0, hw = key
    rg = rg0 + step * np.arange(n)
    return np.exp(-0.5 * ((rg - r0) / max(1.5, hw)) ** 2).astype(np.float32)[None, :]


def _prior(rg, r0, hw):
    return _prior_cached((round(float(rg[0]), 3), rg.size, round(float(rg[1] - rg[0]), 3), round(r0, 3),
                          round(hw, 3)))


def _fit_circle(x, y):
    """Algebraic (Kasa) circle fit on centred coordinates: centre (a, b) and radius."""
    mx, my = x.mean(), y.mean()
    xc, yc = x - mx, y - my
    z = xc * xc + yc * yc
    sxx, syy, sxy = (xc * xc).sum(), (yc * yc).sum(), (xc * yc).sum()
    bx, by = (xc * z).sum() / 2, (yc * z).sum() / 2
    det = sxx * syy - sxy * sxy
    if not det > 1e-9:
        return mx, my, 0.0
    a = (bx * syy - by * sxy) / det
    b = (by * sxx - bx * sxy) / det
    return mx + a, my + b, float(np.sqrt(a * a + b * b + z.mean()))


def _robust_circle(x, y, r_hint):
    keep = np.isfinite(x) & np.isfinite(y)
    if keep.sum() < 5:
        return None
    a, b, r = _fit_circle(x[keep], y[keep])
    for _ in range(3):
        res = np.abs(np.hypot(x - a, y - b) - r)
        mad = np.partition(res[keep], keep.sum() // 2)[keep.sum() // 2] * 1.4826
        tol = max(0.75, 3.0 * mad)
        new = (res <= min(tol, 0.25 * r_hint + 0.75))
        if new.sum() < 5:
            return None
        same = np.array_equal(new, keep)
        keep = new
        a, b, r = _fit_circle(x[keep], y[keep])
        if same:
            break
    res = np.hypot(x[keep] - a, y[keep] - b) - r
    return a, b, r, keep, float(np.sqrt(np.mean(res ** 2)))


def _median(a):
    a = a[np.isfinite(a)]
    if a.size == 0:
        return float("nan")
    return float(np.partition(a, a.size // 2)[a.size // 2])


def measure_sphere(gray, bg, u0, v0, radius_px, search_px=None, settings=None):
    """Measure the sphere's image (centre and radius, sub-pixel) near a start point.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8 or float32
        The grey frame.
    bg : BackgroundModel
    u0, v0 : float
        Start point [px] (prediction or candidate), within `search_px` of the true centre.
    radius_px : float
        Expected image radius [px].
    search_px : float, optional
        Half-width of the limb search along each ray [px] (default max(4, 0.35 r)).
    settings : DetectorSettings, optional

    Returns
    -------
    SphereDetection
    """
    st = settings or DetectorSettings()
    H, W = gray.shape[:2]
    r0 = float(radius_px)
    if not (np.isfinite(u0) and np.isfinite(v0)) or not (-r0 < u0 < W + r0 and -r0 < v0 < H + r0):
        return SphereDetection(False, 6, "start point outside the frame")
    hw = float(search_px if search_px is not None else max(4.0, 0.35 * r0))
    u, v, r = float(u0), float(v0), r0
    for it in range(2):
        pts = _limb_points(gray, bg, u, v, r if it else r0, hw, st.n_rays)
        if pts is None:
            return SphereDetection(False, 6, "start point outside the frame")
        px, py, stepv, width, spread = pts
        fit = _robust_circle(px, py, r0)
        if fit is None:
            return SphereDetection(False, 1, "too few limb points agree on a circle")
        a, b, rr, keep, rms = fit
        moved = np.hypot(a - u, b - v)
        u, v, r = a, b, rr
        hw = max(2.5, min(hw, 2.0 * moved + 2.5))
        if moved < 0.5:      # the limb points along rays from a start this close are already on the limb
            break
    inl = float(keep.mean())
    contrast = _median(stepv[keep])
    sig = _median(spread[keep])
    csig = abs(contrast) / max(sig, 1e-6) if np.isfinite(contrast) else 0.0
    contrast = contrast if np.isfinite(contrast) else 0.0
    ew = _median(width[keep]) / max(r, 1e-6)
    # the limb polarity of the inliers must agree (a circle pieced from bright and dark steps is not one)
    pol = np.sign(stepv[keep])
    agree = float(np.mean(pol == np.sign(contrast))) if keep.any() else 0.0
    inl_eff = inl * agree
    base = dict(u_px=float(u), v_px=float(v), radius_px=float(r), rms_px=float(rms), inlier_fraction=inl_eff,
                contrast=contrast, contrast_sigma=float(csig), edge_width=ew)
    if inl_eff < st.min_inlier_fraction:
        return SphereDetection(False, 1, f"only {inl_eff:.0%} of the limb rays agree", **base)
    if abs(r / r0 - 1) > st.radius_tolerance:
        return SphereDetection(False, 2, f"radius {r:.1f} px, expected {r0:.1f} px", **base)
    if rms > st.max_rms_px + 0.04 * r0:
        return SphereDetection(False, 3, f"limb points {rms:.2f} px RMS from the circle", **base)
    if csig < st.min_contrast_sigma:
        return SphereDetection(False, 4, f"limb contrast {csig:.1f} sigma", **base)
    if not ew <= st.max_edge_width:
        return SphereDetection(False, 5, f"soft edge ({ew:.2f} of the radius): glare-like", **base)
    conf = inl_eff * float(np.exp(-(rms / (0.5 + 0.02 * r0)) ** 2 / 2)) * float(min(1.0, csig / (2 * st.min_contrast_sigma)))
    return SphereDetection(True, 0, "ok", confidence=float(np.clip(conf, 0, 1)), **base)


def measure_heading_marker(gray, det, polarity=0, n_bins=72, ring=(0.25, 0.8)):
    """Angle of the heading marker inside a detected disc.

    Parameters
    ----------
    gray : ndarray, shape (H, W)
    det : SphereDetection
        A successful detection.
    polarity : int, default 0
        +1: the marker is brighter than the sphere, -1: darker, 0: whichever stands out more.
    n_bins : int, default 72
        Angular bins (a multiple of 4).
    ring : (float, float), default (0.25, 0.8)
        Inner and outer radius of the sampled ring, as fractions of the sphere's radius.

    Returns
    -------
    MarkerDetection
        angle_rad from the image +u axis towards +v (image rows go down), in (-pi, pi]; confidence 0 when
        no marker stands out (strength below 4 sigma of the angular profile's noise).
    """
    if not det.success:
        return MarkerDetection(float("nan"), 0.0, 0.0)
    c, s = _unit_rays(n_bins)
    radii = np.linspace(ring[0], ring[1], 6, dtype=np.float32) * np.float32(det.radius_px)
    xs = (det.u_px + c[:, None] * radii[None, :]).astype(np.float32)
    ys = (det.v_px + s[:, None] * radii[None, :]).astype(np.float32)
    prof = _sample(gray, xs, ys).astype(np.float32).mean(axis=1).astype(float)
    q = prof - np.median(prof)
    if polarity == 0:
        sign = 1.0 if q.max() >= -q.min() else -1.0
    else:
        sign = float(np.sign(polarity))
    k = int(np.argmax(sign * q))
    # the peak region (bins above 30 % of the peak, plus two), excluded from the baseline and the noise
    above = sign * q > 0.3 * sign * q[k]
    region = np.zeros(n_bins, bool)
    for direction in (1, -1):
        j = k
        while above[j % n_bins] and abs(j - k) < n_bins // 2:
            region[j % n_bins] = True
            j += direction
    region = np.convolve(np.concatenate([region[-2:], region, region[:2]]).astype(float), np.ones(5), "valid") > 0
    ang = np.arange(n_bins) * (2 * np.pi / n_bins)
    basis = np.column_stack([np.ones(n_bins), np.cos(ang), np.sin(ang)])   # offset + directional shading
    out = ~region
    if out.sum() < 8:
        return MarkerDetection(float("nan"), 0.0, 0.0)
    coef, *_ = np.linalg.lstsq(basis[out], prof[out], rcond=None)
    qs = sign * (prof - basis @ coef)
    k = int(np.argmax(np.where(region, qs, -np.inf)))
    q1 = qs[k]
    # the marker's angle: circular centroid of the peak region weighted by its depth above 30 % of the peak
    wgt = np.where(region, np.clip(qs - 0.3 * q1, 0, None), 0.0)
    angle = float(np.angle(np.sum(wgt * np.exp(1j * ang)))) if wgt.sum() > 0 else float(ang[k])
    rest = qs[out]
    noise = 1.4826 * np.median(np.abs(rest - np.median(rest))) + 0.5
    strength = float(q1 / noise)
    # a marker is narrow: a peak region wider than a quarter turn is shading, not a marker
    conf = float(np.clip((strength - 4.0) / 8.0, 0.0, 1.0)) if region.sum() <= n_bins // 4 + 4 else 0.0
    return MarkerDetection(float(np.arctan2(np.sin(angle), np.cos(angle))), conf, strength)
