"""Finding ODIN in one overhead frame: a sub-pixel sphere detector against the pool's background.

The standard calls::

    bg = background_model(gray_frames)                       # odin_id.video.background
    cands = find_candidates(gray, bg, radius_px=30.0)        # whole-frame search (acquisition)
    det = measure_sphere(gray, bg, cands[0].u_px, cands[0].v_px, radius_px=30.0)
    if det.success: print(det.u_px, det.v_px, det.radius_px, det.confidence)
    mark = measure_heading_marker(gray, det)                 # angle of the marker in the image

How it works
------------
- **Background** (:mod:`odin_id.video.background`): the per-pixel temporal median of sampled frames and
  how much each pixel flickers.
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
  never touches the rest of the frame. The per-ray and fitting kernels are in :mod:`odin_id.video._kernels`.
- **Heading marker** (:func:`measure_heading_marker`): a morphological black-hat (narrow dark things)
  inside the outline, away from the limb where the thruster mounts are; its weighted centroid is the
  marker's position. The pool-frame heading follows from the geometry (odin_id.video.heading).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from odin_id.video._kernels import (
    finite_upper_median,
    limb_points,
    robust_circle,
    robust_ellipse,
    row_medians,
)
from odin_id.video.frames import CHANNELS, YUVFrame

__all__ = [
    "Candidate",
    "SphereDetection",
    "MarkerDetection",
    "DetectorSettings",
    "PROFILES",
    "OUTLINES",
    "find_candidates",
    "blob_candidates",
    "measure_sphere",
    "measure_heading_marker",
    "marker_response",
    "marker_centroid",
    "to_gray",
    "vehicle_channel",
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


_OPPONENT = np.array([[-0.5, 0.0, 0.5, 128.0]], np.float32)


def vehicle_channel(frame, channel="opponent"):
    """The image the sphere is detected in (uint8, (H, W)) from a decoded, BGR (or grey) frame.

    Parameters
    ----------
    frame : odin_id.video.frames.YUVFrame, or ndarray (H, W, 3) BGR or (H, W) grey
        A YUVFrame computes the channel from its planes (:meth:`odin_id.video.frames.YUVFrame.channel`).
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
    """Grey image (uint8, shape (H, W)) from a decoded (odin_id.video.frames.YUVFrame), BGR or grey frame."""
    if isinstance(frame, YUVFrame):
        return frame.gray()
    if frame.ndim == 2:
        return frame
    if frame.ndim == 3 and frame.shape[2] == 1:
        return frame[:, :, 0]
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


def find_candidates(gray, bg, radius_px, settings=None, scale=None, max_candidates=8, mask=None, polarity=0):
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
    polarity : int, default 0
        +1: only what is brighter than the background is foreground (the vehicle in the "opponent"
        channel: the yellow hull against blue water), -1 only darker, 0 either. Caustics and a passing
        cloud darken the opponent channel's water as often as they brighten it, so +1 halves the blobs
        that are not the vehicle.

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
    z = cv2.absdiff(g, b) if polarity == 0 else (g - b if polarity > 0 else b - g)
    np.divide(z, sp, out=z)
    fg = (z > settings.foreground_sigma).view(np.uint8)  # (0/1, as astype would give, without a copy)
    rs = radius_px / s
    k = max(1, int(round(rs * 0.3)))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, kernel)
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel)
    # 16-bit labels (faster) whenever they cannot overflow: at most one 8-connected blob per 2x2 pixels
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


def blob_candidates(image, radius_px, polarity=0, mask=None, max_candidates=40, min_response=4.0):
    """Places that look like the sphere in one image by appearance alone (no background, no motion).

    A difference-of-Gaussians blob filter at the sphere's scale on the image down-sampled to ~6 px per
    radius; its local maxima above `min_response` grey levels, strongest first. They are only start
    points for :func:`measure_sphere` (a vehicle that rests, whose image the background holds too).

    Parameters
    ----------
    image : ndarray (H, W), uint8 or float32
    radius_px : float
        Expected image radius [px].
    polarity : int, default 0
        +1: blobs brighter than their surroundings, -1 darker, 0 either.
    mask : ndarray (H, W) of bool, optional
        Where the vehicle can be.
    max_candidates : int, default 40
    min_response : float, default 4.0

    Returns
    -------
    list of Candidate
        ``score`` is the filter response [grey levels]; ``area_px`` the expected disc's.
    """
    H, W = image.shape
    s = max(1, min(8, int(round(radius_px / 6))))
    img = np.asarray(image, np.float32)
    small = cv2.resize(img, (W // s, H // s), interpolation=cv2.INTER_AREA) if s > 1 else img
    rs = radius_px / s
    dog = cv2.GaussianBlur(small, (0, 0), 0.5 * rs) - cv2.GaussianBlur(small, (0, 0), 1.6 * rs)
    dog = np.abs(dog) if polarity == 0 else dog * float(np.sign(polarity))
    k = max(3, int(2 * rs) | 1)
    peaks = (dog >= cv2.dilate(dog, np.ones((k, k), np.uint8))) & (dog > min_response)
    if mask is not None:
        peaks &= mask[s // 2 :: s, s // 2 :: s][: peaks.shape[0], : peaks.shape[1]]
    ys, xs = np.nonzero(peaks)
    order = np.argsort(-dog[ys, xs])[:max_candidates]
    area = float(np.pi * radius_px**2)
    return [
        Candidate(
            float(xs[i] * s + (s - 1) / 2), float(ys[i] * s + (s - 1) / 2), area, float(dog[ys[i], xs[i]])
        )
        for i in order
    ]


def _downscaled(bg, s):
    cache = bg.__dict__.setdefault("_cache", {})
    if s not in cache:
        size = (bg.shape[1] // s, bg.shape[0] // s)
        cache[s] = (
            cv2.resize(bg.median, size, interpolation=cv2.INTER_AREA),
            cv2.resize(bg.spread, size, interpolation=cv2.INTER_AREA),
        )
    return cache[s]


@lru_cache(maxsize=32)
def _ellipse_kernel(k):
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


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
        pts = limb_points(gray, bg, u, v, r if it else r0, hw, st.n_rays, profile=profile, origin=origin)
        if pts is None:
            return SphereDetection(False, 6, "start point outside the frame")
        xy, props = pts
        fit = robust_ellipse(xy, r0) if outline == "ellipse" else robust_circle(xy, r0)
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
    contrast, sig, width = row_medians(props, keep)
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
    med = finite_upper_median(vals)
    noise = 1.4826 * finite_upper_median(np.abs(vals - med)) + 1.0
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
