"""The background model of the pool: what the floor looks like without the vehicle, and how much it flickers.

The standard calls::

    bg = background_model(gray_frames)                 # temporal median + per-pixel spread
    bg = clean_background(bg, vehicle_px, radius_px)   # the vehicle removed where the samples show it
    bg, found = find_resting_vehicle(bg, radius_px)    # a vehicle that rested into the median, inpainted

The per-pixel temporal median of frames sampled across the whole video: caustics, glare and ripples move,
so the median is the pool floor with its markings; the per-pixel median absolute deviation (MAD) of the
samples measures how much each pixel flickers, so the detector's foreground threshold is higher where
caustics dance. A vehicle that rests somewhere for part of the run is removed by :func:`clean_background`,
which recomputes the median of those pixels from the samples in which the vehicle was elsewhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from odin_id.video._kernels import stack_median
from odin_id.video.detect import DetectorSettings, blob_candidates, measure_sphere, to_gray

__all__ = [
    "BackgroundModel",
    "background_model",
    "clean_background",
    "find_resting_vehicle",
    "inpaint_vehicle",
]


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
        computed once, not in every process: np.median's first call imports numpy.ma)."""
        _ = self.typical_spread
        light = BackgroundModel(
            self.median, self.spread, self.samples[:0], self.sample_frames, self.noise_floor
        )
        light.__dict__["_cache"] = dict(self.__dict__.get("_cache", {}))
        return light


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
    median = stack_median(stack)
    spread = _spread(stack, median, noise_floor)
    idx = np.arange(stack.shape[0]) if sample_frames is None else np.asarray(sample_frames, int)
    return BackgroundModel(median, spread, stack, idx, float(noise_floor))


def _spread(stack, median, noise_floor):
    m8 = np.clip(np.rint(median), 0, 255).astype(np.uint8)
    dev = np.empty_like(stack)
    for f, d in zip(stack, dev):
        cv2.absdiff(f, m8, dst=d)
    mad = stack_median(dev)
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
    best, best_score = None, 0.0
    for c in blob_candidates(med, r_mid, polarity, mask, max_candidates):
        r0 = float(radius_at(c.u_px, c.v_px))
        d = measure_sphere(med, bg, c.u_px, c.v_px, r0, search_px=max(3.0, 0.45 * r0), settings=settings)
        score = d.confidence * c.score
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
