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
- **Heading marker** (:func:`measure_heading_marker`): a morphological black-hat (narrow dark things)
  inside the outline, away from the limb where the thruster mounts are; its weighted centroid is the
  marker's position. The pool-frame heading follows from the geometry (video.track).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from odin_id.video.frames import YUVFrame

__all__ = [
    "BackgroundModel",
    "Candidate",
    "SphereDetection",
    "MarkerDetection",
    "DetectorSettings",
    "PROFILES",
    "OUTLINES",
    "background_model",
    "clean_background",
    "find_resting_vehicle",
    "inpaint_vehicle",
    "find_candidates",
    "measure_sphere",
    "measure_heading_marker",
    "marker_response",
    "marker_centroid",
    "to_gray",
    "vehicle_channel",
    "CHANNELS",
]


@dataclass(frozen=True)
class DetectorSettings:
    """Thresholds of the sphere detector (defaults suit 640x360 to 1920x1080 overhead video).

    Attributes
    ----------
    n_rays : int, default 32
        Rays cast from the start point to find the limb.
    min_inlier_fraction : float, default 0.55
        Fraction of rays that must agree on one circle.
    radius_tolerance : float, default 0.3
        Accepted fitted radius: expected radius times (1 -/+ this).
    max_rms_px : float, default 1.2
        Largest RMS distance [px] of the inlier limb points from the fitted circle (plus 4 % of r).
    min_contrast_sigma : float, default 3.0
        Smallest limb step, in units of the background's flicker (1.4826 MAD) at the limb.
    max_edge_px : float, default 2.2
        Largest limb width [px]: the step across +-1.5 px over the steepest gradient, 1.7-2.2 px for a
        sharp limb blurred by optics and compression, 2.9-3 px for a soft glare blob of any size.
    foreground_sigma : float, default 4.0
        Candidate threshold in units of the local flicker.
    """

    n_rays: int = 32
    min_inlier_fraction: float = 0.55
    radius_tolerance: float = 0.3
    max_rms_px: float = 1.2
    min_contrast_sigma: float = 3.0
    max_edge_px: float = 2.2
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

    @property
    def typical_spread(self):
        """Median of the spread over the image [grey level]."""
        cache = self.__dict__.setdefault("_cache", {})
        if "typical" not in cache:
            cache["typical"] = float(np.median(self.spread[::4, ::4]))
        return cache["typical"]

    def without_samples(self):
        """The model without its sample frames, what tracking needs (a forked tracking process is sent
        this: ~7 MB at 1280x720 instead of ~21), with the figures computed from it (the typical spread:
        computed once, not in every process; np.median imports numpy.ma, ~20 ms)."""
        _ = self.typical_spread
        light = BackgroundModel(
            self.median, self.spread, self.samples[:0], self.sample_frames, self.noise_floor
        )
        light.__dict__["_cache"] = dict(self.__dict__.get("_cache", {}))
        return light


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
        Median size of the limb step [grey level].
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
    """The heading marker seen in the image.

    angle_rad [rad] from the image +u axis towards +v (outline centre -> marker centroid), confidence 0..1,
    strength_sigma (response over the hull's texture), u_px, v_px (marker centroid, NaN if none).
    """

    angle_rad: float
    confidence: float
    strength_sigma: float
    u_px: float = float("nan")
    v_px: float = float("nan")


CHANNELS = {
    "opponent": "128 + (R - B) / 2: a yellow or orange hull against blue water; white glare and the "
    "brightness of caustics hardly change it",
    "luma": "grey level: for monochrome cameras or a hull the colour of the pool",
}
_OPPONENT = np.array([[-0.5, 0.0, 0.5, 128.0]], np.float32)


def vehicle_channel(frame, channel="opponent"):
    """The image the sphere is detected in (uint8, (H, W)) from a decoded, BGR (or grey) frame.

    Parameters
    ----------
    frame : video.frames.YUVFrame, or ndarray (H, W, 3) BGR or (H, W) grey
        A YUVFrame computes the channel from its planes (:meth:`video.frames.YUVFrame.channel`).
    channel : str, default "opponent"
        One of CHANNELS. A grey frame is returned as it is.
    """
    if isinstance(frame, YUVFrame):
        return frame.channel(channel)
    if frame.ndim == 2:
        return frame
    if channel == "opponent":
        if frame.shape[0] * frame.shape[1] > 40000:  # whole frames: two planes are cheaper
            return cv2.addWeighted(
                cv2.extractChannel(frame, 2), 0.5, cv2.extractChannel(frame, 0), -0.5, 128.0
            )
        return cv2.transform(frame, _OPPONENT)
    if channel == "luma":
        return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    raise ValueError(f"unknown detection channel {channel!r}; valid: {', '.join(CHANNELS)}")


def to_gray(frame):
    """Grey image (uint8, shape (H, W)) from a decoded (video.frames.YUVFrame), BGR or grey frame."""
    if isinstance(frame, YUVFrame):
        return frame.gray()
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
    stack = np.stack([to_gray(f) for f in frames]).astype(np.uint8, copy=False)
    if stack.shape[0] < 3:
        raise ValueError(f"background model: need at least 3 frames, got {stack.shape[0]}")
    median = _stack_median(stack)
    spread = _spread(stack, median, noise_floor)
    idx = np.arange(stack.shape[0]) if sample_frames is None else np.asarray(sample_frames, int)
    return BackgroundModel(median, spread, stack, idx, float(noise_floor))


def _stack_median(stack):
    """Per-pixel median of a (K, H, W) uint8 stack -> float32 (the mean of the two middle values for even K).

    A sorting network (Batcher's odd-even merge sort of the K planes padded with 255 to a power of two,
    pruned to the comparators the middle ranks depend on) of element-wise minima and maxima over whole
    planes: ~10x faster than ``np.partition`` along the first axis, the same numbers. Whole frames go by
    bands of rows (~40 KB a plane) so that the planes stay in the processor's cache: 1.7x faster at
    1280x720 than whole planes.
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
    """:func:`_stack_median` of one (K, h, W) block."""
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


def _spread(stack, median, noise_floor):
    m8 = np.clip(np.rint(median), 0, 255).astype(np.uint8)
    dev = np.empty_like(stack)
    for f, d in zip(stack, dev):
        cv2.absdiff(f, m8, dst=d)
    mad = _stack_median(dev)
    spread = 1.4826 * mad
    # flicker is spatially smooth (caustic cells): a small blur stops single-pixel holes in the threshold
    spread = cv2.GaussianBlur(spread, (0, 0), 2.0)
    return np.maximum(spread, noise_floor).astype(np.float32, copy=False)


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
    discs = [
        (k, int(round(vehicle_px[k, 0] * 16)), int(round(vehicle_px[k, 1] * 16)), int(round(r[k] * 16)))
        for k in range(K)
        if np.all(np.isfinite(vehicle_px[k])) and np.isfinite(r[k])
    ]
    if not discs:
        return bg
    # the work is done in the box that holds every disc (1/16 px centres and radii; a filled circle lies
    # within its radius + 1 px), 3 px more for the dilation below: the same pixels as on whole frames
    x0 = max(0, min((cx - rr) // 16 for _, cx, _, rr in discs) - 5)
    x1 = min(W, max((cx + rr) // 16 for _, cx, _, rr in discs) + 6)
    y0 = max(0, min((cy - rr) // 16 for _, _, cy, rr in discs) - 5)
    y1 = min(H, max((cy + rr) // 16 for _, _, cy, rr in discs) + 6)
    if x1 <= x0 or y1 <= y0:
        return bg
    covered = np.zeros((K, y1 - y0, x1 - x0), np.uint8)
    for k, cx, cy, rr in discs:
        cv2.circle(covered[k], (cx - 16 * x0, cy - 16 * y0), rr, 1, -1, lineType=cv2.LINE_8, shift=4)
    covered = covered.view(bool)
    touched = covered.any(axis=0) & ~covered.all(axis=0)
    if not touched.any():
        return bg
    ys, xs = np.nonzero(touched)
    vals = bg.samples[:, ys + y0, xs + x0].astype(np.float32)
    vals[covered[:, ys, xs]] = np.nan
    med = np.nanmedian(vals, axis=0)
    mad = np.nanmedian(np.abs(vals - med), axis=0)
    ys += y0
    xs += x0
    median = bg.median.copy()
    median[ys, xs] = med
    spread = bg.spread.copy()
    # replace the spread around the touched pixels (re-smoothed the same way as in background_model)
    raw = (1.4826 * mad).astype(np.float32)
    filled = bg.spread.copy()
    filled[ys, xs] = np.where(np.isnan(raw), filled[ys, xs], raw)
    filled = np.maximum(cv2.GaussianBlur(filled, (0, 0), 2.0), bg.noise_floor)
    grow = cv2.dilate(touched.view(np.uint8), np.ones((7, 7), np.uint8)).view(bool)
    box = (slice(y0, y1), slice(x0, x1))
    spread[box][grow] = filled[box][grow]
    return BackgroundModel(median, spread, bg.samples, bg.sample_frames, bg.noise_floor)


def find_resting_vehicle(
    bg, radius_px, settings=None, max_candidates=40, mask=None, min_confidence=0.35, polarity=0
):
    """Find a vehicle that rested long enough to be part of the background median; inpaint it away.

    A vehicle that sits still for much of the run is in the temporal median, and the foreground
    cannot show it there. The median image is clean (no caustics, glare or noise), so the sphere is
    looked for in it by its appearance: blob candidates of the sphere's scale (difference of Gaussians)
    inside the water, each measured on the median image itself. The disc found (1.5 radii) is filled by
    inpainting from the surrounding floor, in the median and the spread.

    Parameters
    ----------
    bg : BackgroundModel
    radius_px : float or callable (u, v) -> float
        Expected image radius [px].
    mask : ndarray (H, W) of bool, optional
        Where the vehicle can be (the water).
    polarity : int, default 0
        +1: the vehicle is brighter than the pool in this channel (the "opponent" channel), -1 darker,
        0 either.

    Returns
    -------
    bg : BackgroundModel
        Cleaned (or the input when no resting vehicle was found).
    found : SphereDetection or None
    """
    settings = settings or DetectorSettings()
    radius_at = radius_px if callable(radius_px) else (lambda u, v, r=float(radius_px): r)
    H, W = bg.shape
    r_mid = float(radius_at(W / 2, H / 2))
    med = bg.median
    # the blob filter on an image down-sampled to ~6 px per sphere radius (peaks are only start points)
    s = max(1, min(8, int(round(r_mid / 6))))
    small = cv2.resize(med, (W // s, H // s), interpolation=cv2.INTER_AREA) if s > 1 else med
    rs = r_mid / s
    dog = cv2.GaussianBlur(small, (0, 0), 0.5 * rs) - cv2.GaussianBlur(small, (0, 0), 1.6 * rs)
    dog = np.abs(dog) if polarity == 0 else dog * float(np.sign(polarity))
    k = max(3, int(2 * rs) | 1)
    peaks = (dog >= cv2.dilate(dog, np.ones((k, k), np.uint8))) & (dog > 4.0)
    if mask is not None:
        peaks &= mask[s // 2 :: s, s // 2 :: s][: peaks.shape[0], : peaks.shape[1]]
    ys, xs = np.nonzero(peaks)
    order = np.argsort(-dog[ys, xs])[:max_candidates]
    best, best_score = None, 0.0
    for i in order:
        u, v = float(xs[i] * s + (s - 1) / 2), float(ys[i] * s + (s - 1) / 2)
        r0 = float(radius_at(u, v))
        d = measure_sphere(med, bg, u, v, r0, search_px=max(3.0, 0.45 * r0), settings=settings)
        score = d.confidence * float(dog[ys[i], xs[i]])
        if d.success and d.confidence >= min_confidence and (best is None or score > best_score):
            best, best_score = d, score
    if best is None:
        return bg, None
    return inpaint_vehicle(bg, best), best


def inpaint_vehicle(bg, det, margin=1.5):
    """The background with a disc (`margin` radii) around a detection filled from the surrounding floor."""
    H, W = bg.shape
    mask = np.zeros((H, W), np.uint8)
    cv2.circle(
        mask, (int(round(det.u_px)), int(round(det.v_px))), int(np.ceil(margin * det.radius_px)) + 1, 255, -1
    )
    med = bg.median
    m8 = np.clip(med, 0, 255).astype(np.uint8)
    median = cv2.inpaint(m8, mask, 3, cv2.INPAINT_TELEA).astype(np.float32)
    median[mask == 0] = med[mask == 0]
    spread = bg.spread.copy()
    ring = cv2.dilate(mask, np.ones((5, 5), np.uint8)) > 0
    ring &= mask == 0
    spread[mask > 0] = float(np.median(spread[ring])) if ring.any() else bg.noise_floor
    return BackgroundModel(median, spread, bg.samples, bg.sample_frames, bg.noise_floor)


def find_candidates(gray, bg, radius_px, settings=None, scale=None, max_candidates=8, mask=None):
    """Foreground blobs of about the sphere's size in a whole grey frame.

    Parameters
    ----------
    gray : ndarray, shape (H, W), uint8
    bg : BackgroundModel
    radius_px : float
        Expected image radius of the sphere [px].
    scale : int, optional
        Down-sampling factor for the search (default: so that the sphere is about 6 px in radius).
    max_candidates : int, default 8
    mask : ndarray (H, W) of bool, optional
        Where the vehicle can be (the water); candidates elsewhere are dropped.

    Returns
    -------
    list of Candidate
        Best first (area closest to the sphere's).
    """
    settings = settings or DetectorSettings()
    if gray.shape != bg.shape:
        raise ValueError(f"frame size {gray.shape[::-1]} differs from the background's {bg.shape[::-1]}")
    s = int(scale or max(1, min(8, int(round(radius_px / 6)))))
    if s > 1:
        size = (gray.shape[1] // s, gray.shape[0] // s)
        g = cv2.resize(gray, size, interpolation=cv2.INTER_AREA).astype(np.float32)
        b, sp = _downscaled(bg, s)
    else:
        g, b, sp = gray.astype(np.float32), bg.median, bg.spread
    z = cv2.absdiff(g, b)
    np.divide(z, sp, out=z)
    fg = (z > settings.foreground_sigma).view(np.uint8)  # (0/1, as astype would give, without a copy)
    rs = radius_px / s
    k = max(1, int(round(rs * 0.3)))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, kernel)
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel)
    # 16-bit labels (2-3x faster) whenever they cannot overflow: at most one 8-connected blob per 2x2 pixels
    ltype = cv2.CV_16U if fg.size // 4 < 65535 else cv2.CV_32S
    n, _, stats, cent = cv2.connectedComponentsWithStats(fg, connectivity=8, ltype=ltype)
    area0 = np.pi * rs * rs
    out = []
    # (the many small blobs of noise are skipped at once: 0.29 leaves the exact test of 0.3 below to decide)
    big = stats[:, cv2.CC_STAT_AREA] >= 0.29 * area0
    big[0] = False
    for i in np.flatnonzero(big).tolist():
        area = stats[i, cv2.CC_STAT_AREA]
        w, h = stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT]
        ratio = area / area0
        if not 0.3 <= ratio <= 2.5 or max(w, h) > 3.5 * rs or min(w, h) < 0.8 * rs:
            continue
        score = float(np.exp(-abs(np.log(ratio))))
        cu, cv = cent[i, 0] * s + (s - 1) / 2, cent[i, 1] * s + (s - 1) / 2
        if (
            mask is not None
            and not mask[min(int(round(cv)), mask.shape[0] - 1), min(int(round(cu)), mask.shape[1] - 1)]
        ):
            continue
        out.append(
            Candidate(
                float(cent[i, 0] * s + (s - 1) / 2),
                float(cent[i, 1] * s + (s - 1) / 2),
                float(area * s * s),
                score,
            )
        )
    out.sort(key=lambda c: -c.score)
    return out[:max_candidates]


def _downscaled(bg, s):
    cache = bg.__dict__.setdefault("_cache", {})
    if s not in cache:
        size = (bg.shape[1] // s, bg.shape[0] // s)
        cache[s] = (
            cv2.resize(bg.median, size, interpolation=cv2.INTER_AREA),
            cv2.resize(bg.spread, size, interpolation=cv2.INTER_AREA),
        )
    return cache[s]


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


def _limb_points(gray, bg, u, v, r0, half_width, n_rays, step=0.5, profile="frame", origin=(0, 0)):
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


def _fit_circle(xy, sums=None):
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


def _upper_median_of(a, k):
    """a[k] of `a` sorted (a scratch copy, partitioned in place: np.partition without its wrapper's copy)."""
    a.partition(k)
    return a[k]


def _rms(res, nk):
    """sqrt(mean(res**2)) of a 1-D float array of nk values, as np.sqrt(np.mean(res * res)) computes it."""
    q = res * res
    return float(np.sqrt(q.dtype.type(float(np.add.reduce(q)) / nk)))


def _robust_circle(xy, r_hint, tol_frac=0.2):
    """Circle fit with iterated outlier rejection to points xy (2, n); returns (a, b, r, inlier mask, rms) or None."""
    x, y = xy
    n = xy.shape[1]
    sums = np.add.reduce(xy, axis=1)
    sx, sy = sums.tolist()
    if math.isfinite(sx) and math.isfinite(sy):  # (finite sums: every point finite)
        keep, nk = _all_points(n), n
        if nk < 6:
            return None
        a, b, r = _fit_circle(xy, sums)
    else:
        fin = np.isfinite(xy)
        keep = fin[0] & fin[1]
        nk = int(np.count_nonzero(keep))
        if nk < 6:
            return None
        a, b, r = _fit_circle(xy.compress(keep, axis=1))
    for _ in range(3):
        res = np.hypot(x - a, y - b)
        res -= r
        np.abs(res, out=res)
        mad = _upper_median_of(res[keep], nk // 2) * 1.4826
        new = res <= min(max(0.75, 3.0 * mad, tol_frac * r_hint), 0.35 * r_hint + 0.75)
        nn = int(np.count_nonzero(new))
        if nn < 6:
            return None
        if nn == nk and new.tobytes() == keep.tobytes():  # converged: the fit of these points is (a, b, r)
            break
        keep, nk = new, nn
        a, b, r = _fit_circle(xy.compress(keep, axis=1))
    else:
        res = np.hypot(x - a, y - b) - r
    return a, b, r, keep, _rms(res[keep], nk)


def _ellipse_residuals(xy, ell):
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


def _robust_ellipse(xy, r_hint):
    """The sphere's outline is an oval (perspective and refraction): an ellipse fit after a robust circle.

    Returns (u, v, radius = sqrt(a b), inlier mask, rms [px], axis ratio) or None.
    """
    circ = _robust_circle(xy, r_hint)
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
        res = _ellipse_residuals(xy, ell)  # of every point to this ellipse, the last one fitted
        np.abs(res, out=res)
        # = `if not np.isfinite(res).all()`, tested first on the sum (one call: a finite sum has finite terms)
        if not math.isfinite(np.add.reduce(res)) and not np.isfinite(res).all():
            ell = None
            break
        mad = _upper_median_of(res[keep], nk // 2) * 1.4826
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
        _rms(res[keep], nk),
        float(max(w, h) / min(w, h)),
    )


@lru_cache(maxsize=32)
def _ellipse_kernel(k):
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


def _median(a):
    """The upper median of the finite values (NaN when none)."""
    a = a[np.isfinite(a)]  # a new array: partitioned in place
    if a.size == 0:
        return float("nan")
    return float(_upper_median_of(a, a.size // 2))


def _row_medians(props, keep):
    """:func:`_median` of each row of props[:, keep] (a list of floats)."""
    sel = props[:, keep]
    nk = sel.shape[1]
    if nk and np.isfinite(sel).all():
        sel.partition(nk // 2, axis=1)
        return sel[:, nk // 2].tolist()
    return [_median(row) for row in sel]


PROFILES = {
    "frame": "limb steps in the frame itself: immune to a vehicle that is part of the background",
    "difference": "limb steps in frame minus background: static pool markings cancel",
}


OUTLINES = {
    "ellipse": "ellipse fit after a robust circle (the outline is an oval off nadir)",
    "circle": "robust circle fit only (faster; a start point or a check)",
}


def measure_sphere(
    gray,
    bg,
    u0,
    v0,
    radius_px,
    search_px=None,
    settings=None,
    profile="frame",
    origin=(0, 0),
    outline="ellipse",
):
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
    profile : str, default "frame"
        One of PROFILES: where the limb steps are looked for. The background is always used for the
        contrast test (its flicker at the limb).
    origin : (int, int), default (0, 0)
        Full-frame pixel of `gray`'s first pixel when `gray` is a crop (coordinates stay full-frame).
    outline : str, default "ellipse"
        One of OUTLINES.

    Returns
    -------
    SphereDetection
    """
    st = settings or DetectorSettings()
    H, W = bg.shape
    r0 = float(radius_px)
    if profile not in PROFILES:
        raise ValueError(f"unknown limb profile {profile!r}; valid: {', '.join(PROFILES)}")
    if outline not in OUTLINES:
        raise ValueError(f"unknown outline model {outline!r}; valid: {', '.join(OUTLINES)}")
    if not (math.isfinite(u0) and math.isfinite(v0)) or not (-r0 < u0 < W + r0 and -r0 < v0 < H + r0):
        return SphereDetection(False, 6, "start point outside the frame")
    hw = float(search_px if search_px is not None else max(4.0, 0.35 * r0))
    u, v, r = float(u0), float(v0), r0
    for it in range(2):
        pts = _limb_points(gray, bg, u, v, r if it else r0, hw, st.n_rays, profile=profile, origin=origin)
        if pts is None:
            return SphereDetection(False, 6, "start point outside the frame")
        xy, props = pts
        fit = _robust_ellipse(xy, r0) if outline == "ellipse" else _robust_circle(xy, r0)
        if fit is None:
            return SphereDetection(False, 1, "too few limb points agree on an outline")
        a, b, rr, keep, rms = fit[:5]
        moved = np.hypot(a - u, b - v)
        u, v, r = a, b, rr
        hw = max(2.5, min(hw, 2.0 * moved + 2.5))
        if moved < 0.5:  # the limb points along rays from a start this close are already on the limb
            break
    inl = int(np.count_nonzero(keep)) / keep.size
    # directional light can make the limb darker than the pool on one side and brighter on the other:
    # the outline's contrast is the size of the step, whatever its sign
    contrast, sig, width = _row_medians(props, keep)
    # the pool's flicker at the limb; where the vehicle itself moved through the samples the spread is
    # high, so it is capped at twice the typical spread of the pool
    sig = min(sig, 2.0 * bg.typical_spread)
    csig = contrast / max(sig, 1e-6) if math.isfinite(contrast) else 0.0
    contrast = contrast if math.isfinite(contrast) else 0.0
    ew = width / max(r, 1e-6)
    inl_eff = inl
    base = dict(
        u_px=float(u),
        v_px=float(v),
        radius_px=float(r),
        rms_px=float(rms),
        inlier_fraction=inl_eff,
        contrast=contrast,
        contrast_sigma=float(csig),
        edge_width=ew,
    )
    if inl_eff < st.min_inlier_fraction:
        return SphereDetection(False, 1, f"only {inl_eff:.0%} of the limb rays agree", **base)
    if abs(r / r0 - 1) > st.radius_tolerance:
        return SphereDetection(False, 2, f"radius {r:.1f} px, expected {r0:.1f} px", **base)
    if rms > st.max_rms_px + 0.04 * r0:
        return SphereDetection(False, 3, f"limb points {rms:.2f} px RMS from the circle", **base)
    if csig < st.min_contrast_sigma:
        return SphereDetection(False, 4, f"limb contrast {csig:.1f} sigma", **base)
    if not ew * r <= st.max_edge_px:
        return SphereDetection(False, 5, f"soft edge ({ew * r:.1f} px): glare-like", **base)
    conf = (
        inl_eff
        * float(np.exp(-((rms / (0.5 + 0.02 * r0)) ** 2) / 2))
        * float(min(1.0, csig / (2 * max(st.min_contrast_sigma, 1.0))))
    )
    return SphereDetection(True, 0, "ok", confidence=min(max(conf, 0.0), 1.0), **base)


def measure_heading_marker(gray, det, polarity=-1, ring=0.75, origin=(0, 0)):
    """The heading marker inside a detected outline: its centroid and angle in the image.

    ODIN's marker is a narrow stripe (or any small mark) that contrasts with the hull. A morphological
    top-hat the size of a third of the radius keeps narrow structures and drops the hull's smooth
    shading; the marker is the weighted centroid of that response inside `ring` times the radius (the
    thruster mounts sit at the limb, outside).

    Parameters
    ----------
    gray : ndarray, shape (H, W)
    det : SphereDetection
        A successful detection.
    polarity : int, default -1
        -1: the marker is darker than the hull; +1: brighter.
    ring : float, default 0.75
        Search radius, fraction of the sphere's radius.
    origin : (int, int), default (0, 0)
        Full-frame pixel of `gray`'s first pixel when `gray` is a crop.

    Returns
    -------
    MarkerDetection
        angle_rad: direction from the outline centre to the marker's centroid, from the image +u axis
        towards +v; u_px, v_px: the centroid; confidence 0 when no mark stands out (response below
        6 sigma of the hull's texture).
    """
    resp = marker_response(gray, det, polarity, origin)
    if resp is None:
        return MarkerDetection(float("nan"), 0.0, 0.0)
    return marker_centroid(*resp, det, ring=ring)


def marker_response(gray, det, polarity=-1, origin=(0, 0)):
    """The heading-marker filter response around a detection: (response (float32, (m, m)), x0, y0).

    The morphological black-hat (polarity -1; top-hat for +1) with a disc a third of the radius across,
    over the square of half-width radius + 2 around the outline centre; (x0, y0) is the full-frame pixel
    of its first element. None when the square leaves `gray` (a crop starting at `origin`)."""
    if not det.success:
        return None
    r = float(det.radius_px)
    ox, oy = origin
    H, W = gray.shape[:2]
    half = int(np.ceil(r)) + 2
    x0, y0 = int(round(det.u_px)) - half, int(round(det.v_px)) - half
    x1, y1 = x0 + 2 * half + 1, y0 + 2 * half + 1
    if x0 < ox or y0 < oy or x1 > ox + W or y1 > oy + H:
        return None
    crop = gray[y0 - oy : y1 - oy, x0 - ox : x1 - ox]
    k = max(3, int(round(r * 0.45)) | 1)
    op = cv2.MORPH_BLACKHAT if polarity < 0 else cv2.MORPH_TOPHAT
    if crop.dtype == np.uint8:
        # closing >= the image >= opening, so the black-hat (closing - image) and top-hat (image - opening)
        # of grey levels are exact in uint8 (min/max of the same integers; the border never wins either
        # way), as in float32, and the morphology is several times cheaper
        return cv2.morphologyEx(crop, op, _ellipse_kernel(k)).astype(np.float32), x0, y0
    return cv2.morphologyEx(crop.astype(np.float32), op, _ellipse_kernel(k)), x0, y0


def marker_centroid(resp, x0, y0, det, ring=0.75, exclude=None):
    """The marker's centroid and angle from a :func:`marker_response` (see :func:`measure_heading_marker`).

    Parameters
    ----------
    resp : ndarray (m, m)
    x0, y0 : int
        Full-frame pixel of ``resp[0, 0]``.
    det : SphereDetection
    ring : float, default 0.75
    exclude : ndarray (m, m) of bool, optional
        Pixels left out (e.g. where the thruster mounts are at the frame's tilt).

    Returns
    -------
    MarkerDetection
    """
    nan = float("nan")
    r = float(det.radius_px)
    m = resp.shape[0]
    resp = np.asarray(resp, np.float32)
    xs = np.arange(x0, x0 + resp.shape[1], dtype=np.float32) - np.float32(det.u_px)
    ys = np.arange(y0, y0 + m, dtype=np.float32) - np.float32(det.v_px)
    inside = (xs[None, :] ** 2 + ys[:, None] ** 2) < np.float32((ring * r) ** 2)
    if exclude is not None:
        inside &= ~exclude
    vals = resp[inside]
    if vals.size < 10:
        return MarkerDetection(nan, 0.0, 0.0)
    med = _median(vals)
    noise = 1.4826 * _median(np.abs(vals - med)) + 1.0
    peak = float(vals.max())
    strength = (peak - med) / noise
    w = np.where(inside, resp - max(med + 3 * noise, 0.5 * peak), 0.0)
    np.maximum(w, 0, out=w)
    ws = float(w.sum())
    if strength < 6.0 or ws <= 0:
        return MarkerDetection(nan, 0.0, float(strength))
    cu = float(det.u_px + (w.sum(axis=0) @ xs) / ws)
    cv = float(det.v_px + (w.sum(axis=1) @ ys) / ws)
    off = math.hypot(cu - det.u_px, cv - det.v_px)
    if off < 0.1 * r:  # a mark at the centre has no direction
        return MarkerDetection(nan, 0.0, float(strength), cu, cv)
    conf = float(min(max((strength - 6.0) / 10.0, 0.0), 1.0) * min(1.0, off / (0.25 * r)))
    return MarkerDetection(math.atan2(cv - det.v_px, cu - det.u_px), conf, float(strength), cu, cv)
