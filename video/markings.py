"""Calibration markings in an image of the pool: candidates to click, the pool's template, snapping a click.

The standard calls (the picking page of ``odin calibrate``)::

    cands = marking_candidates(gray)                  # blobs, corners and line ends [px]
    snap = snap_to_candidate((u, v), cands, 6.0)      # the nearest candidate within 6 px, or the click
    template = pool_template(25.0, 16.0, lanes=8)     # named pool points on the water surface [m]

Candidates are where a person would click: the centres of dark discs on the coping (the centroid the
tracker's own marking snap measures, :func:`odin_id.video.calibration.refine_marking_pixels`), corners
(``cv2.goodFeaturesToTrack`` refined by ``cv2.cornerSubPix``) and the ends of straight stripes (a lane line
or a painted edge: the ends of a long thin dark or light blob along its axis). Only points on the water
surface (z = 0: the water's edge, the coping, the deck at water level) belong in ``[camera] points``; lane
lines on the floor are seen through the water and are offered only because they look like markings.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from odin_id.video.calibration import refine_marking_pixels

__all__ = [
    "CANDIDATE_KINDS",
    "MarkingCandidates",
    "Snap",
    "TemplatePoint",
    "marking_candidates",
    "pool_template",
    "snap_to_candidate",
]

CANDIDATE_KINDS = {
    "blob": "the centre of a dark disc (a marking on the coping), darkness-weighted",
    "corner": "a corner (cv2.goodFeaturesToTrack + cv2.cornerSubPix)",
    "line_end": "an end of a straight dark or light stripe, on its centre line",
}


@dataclass(frozen=True)
class MarkingCandidates:
    """Points of an image a calibration click may snap to.

    Attributes
    ----------
    pixels : ndarray, shape (n, 2)
        (u, v) [px], in the image's pixels (0, 0 the centre of the top-left pixel).
    kinds : tuple of str
        One of :data:`CANDIDATE_KINDS` per candidate.
    """

    pixels: np.ndarray
    kinds: tuple

    def __len__(self):
        return len(self.kinds)


@dataclass(frozen=True)
class Snap:
    """Where a click lands.

    Attributes
    ----------
    pixel : ndarray, shape (2,)
        The candidate's pixel, or the click itself when none is near [px].
    offset_px : ndarray, shape (2,)
        ``pixel - click`` [px] (zeros when not snapped).
    kind : str or None
        The candidate's kind (:data:`CANDIDATE_KINDS`), None when not snapped.
    index : int or None
        The candidate's index in the :class:`MarkingCandidates`.
    """

    pixel: np.ndarray
    offset_px: np.ndarray
    kind: str = None
    index: int = None

    @property
    def snapped(self):
        return self.index is not None


@dataclass(frozen=True)
class TemplatePoint:
    """A named point of a rectangular pool on the water surface (pool frame, docs/formats.md) [m]."""

    name: str
    x_m: float
    y_m: float


def _gray(image):
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim != 2 or min(img.shape) < 16:
        raise ValueError(f"`image` must be a grey (H, W) or BGR (H, W, 3) image, got shape {img.shape}")
    return np.clip(np.rint(img), 0, 255).astype(np.uint8) if img.dtype != np.uint8 else img


def marking_candidates(
    image,
    min_contrast=40.0,
    max_blob_radius_px=None,
    max_corners=300,
    min_line_length_px=None,
):
    """Blobs, corners and line ends of an image of the pool: what a calibration click may snap to.

    Parameters
    ----------
    image : ndarray, (H, W) grey or (H, W, 3) BGR
        The pool without the vehicle (a background image).
    min_contrast : float, default 40
        Smallest darkness of a blob / stripe against its surroundings [grey levels].
    max_blob_radius_px : float, optional
        Largest disc radius [px]; default 12 px at 1280 wide, scaled with the width (at least 5).
    max_corners : int, default 300
        At most this many corners, the strongest (``cv2.goodFeaturesToTrack``).
    min_line_length_px : float, optional
        Shortest stripe whose ends count [px]; default 20 px at 1280 wide, scaled (at least 10).

    Returns
    -------
    MarkingCandidates
    """
    g = _gray(image)
    h, w = g.shape
    scale = w / 1280.0
    r_max = max(5.0, 12.0 * scale) if max_blob_radius_px is None else float(max_blob_radius_px)
    l_min = max(10.0, 20.0 * scale) if min_line_length_px is None else float(min_line_length_px)
    blobs = _blobs(g, r_max, min_contrast)
    centres = np.array([c for c, _ in blobs], float).reshape(-1, 2)
    reach = np.array([r + 1.5 for _, r in blobs], float)
    pts, kinds = list(centres), ["blob"] * len(centres)
    others = [(p, "corner") for p in _corners(g, max_corners, max(3, int(round(6 * scale))))]
    others += [(p, "line_end") for p in _line_ends(g, r_max, l_min, min_contrast)]
    for p, kind in others:
        # a corner or stripe end on a disc's rim is not a marking of its own: the disc's centre is
        if len(centres) and np.any(np.hypot(*(centres - p).T) <= reach):
            continue
        pts.append(p)
        kinds.append(kind)
    return MarkingCandidates(np.array(pts, float).reshape(-1, 2), tuple(kinds))


def _kernel(radius_px):
    k = 2 * int(np.ceil(radius_px)) + 3
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


def _blobs(g, r_max, min_contrast):
    """(centre, radius) [px] of dark, roundish blobs no larger than `r_max` [px]: the tracker's marking
    centroid (:func:`odin_id.video.calibration.refine_marking_pixels`) where it finds one, else the
    darkness-weighted centroid of the blob in the black-hat image (small discs that function leaves alone);
    the radius of a disc of the blob's area."""
    h, w = g.shape
    dark = cv2.morphologyEx(g, cv2.MORPH_BLACKHAT, _kernel(r_max)).astype(np.float32)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(
        (dark >= min_contrast).astype(np.uint8), connectivity=8
    )
    half = max(5, int(round(8 * w / 1280)))
    padded = cv2.copyMakeBorder(g, half, half, half, half, cv2.BORDER_REPLICATE).astype(float)
    out = []
    for i in range(1, n):
        x0, y0, bw, bh, area = stats[i]
        if area < 3 or max(bw, bh) > 2 * r_max + 1 or max(bw, bh) > 2.5 * min(bw, bh) + 1:
            continue
        if area < 0.35 * bw * bh:  # not a disc: a thin diagonal or a ring
            continue
        win = (slice(max(y0 - 1, 0), min(y0 + bh + 1, h)), slice(max(x0 - 1, 0), min(x0 + bw + 1, w)))
        blob = cv2.dilate((lab[win] == i).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        wgt = np.where(blob, dark[win], 0.0)
        yy, xx = np.mgrid[win[0], win[1]]
        c = np.array([(wgt * xx).sum(), (wgt * yy).sum()]) / wgt.sum()
        iu, iv = int(round(c[0])), int(round(c[1]))
        patch = padded[iv : iv + 2 * half + 1, iu : iu + 2 * half + 1]
        off = refine_marking_pixels(patch[None], half, min_contrast=min_contrast)[0]
        out.append(
            (np.array([iu, iv]) + off if np.all(np.isfinite(off)) else c, float(np.sqrt(area / np.pi)))
        )
    return out


def _corners(g, max_corners, min_distance):
    """Sub-pixel corners (``cv2.goodFeaturesToTrack``, ``cv2.cornerSubPix``)."""
    c = cv2.goodFeaturesToTrack(g, int(max_corners), 0.05, float(min_distance), blockSize=5)
    if c is None:
        return []
    c = c.astype(np.float32)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 0.01)
    c = cv2.cornerSubPix(g, c, (3, 3), (-1, -1), crit)
    return list(c.reshape(-1, 2).astype(float))


def _line_ends(g, r_max, l_min, min_contrast):
    """The two ends of each long, thin, straight dark or light stripe: the mean of its pixels within a pixel
    of its extreme extent along its principal axis, half a pixel beyond the last pixel centres."""
    out = []
    k = _kernel(r_max)
    for resp in (cv2.morphologyEx(g, cv2.MORPH_BLACKHAT, k), cv2.morphologyEx(g, cv2.MORPH_TOPHAT, k)):
        n, lab, stats, _ = cv2.connectedComponentsWithStats(
            (resp >= min_contrast).astype(np.uint8), connectivity=8
        )
        for i in range(1, n):
            x0, y0, bw, bh, area = stats[i]
            if np.hypot(bw, bh) < l_min or area < 2 * l_min / 2:
                continue
            ys, xs = np.nonzero(lab[y0 : y0 + bh, x0 : x0 + bw] == i)
            p = np.column_stack([xs + x0, ys + y0]).astype(float)
            m = p.mean(axis=0)
            evals, evecs = np.linalg.eigh(np.cov((p - m).T))
            if evals[0] <= 0 and evals[1] <= 0:
                continue
            if evals[1] < 16.0 * max(evals[0], 1e-9):  # not elongated (length / width below 4)
                continue
            a = evecs[:, 1]
            t = (p - m) @ a
            if t.max() - t.min() < l_min:
                continue
            for sign, tt in ((-1.0, t.min()), (1.0, t.max())):
                near = np.abs(t - tt) <= 1.0
                out.append(p[near].mean(axis=0) + sign * 0.5 * a)
    return out


def snap_to_candidate(click_px, candidates, radius_px):
    """The nearest candidate to a click within `radius_px`, else the click itself.

    Parameters
    ----------
    click_px : sequence of 2 float
        (u, v) of the click [px].
    candidates : MarkingCandidates
    radius_px : float
        Largest distance of a candidate from the click [px] (0: no snapping).

    Returns
    -------
    Snap
    """
    c = np.asarray(click_px, float).ravel()
    if c.size != 2 or not np.all(np.isfinite(c)):
        raise ValueError(f"a click must be two finite pixel coordinates (u, v), got {click_px!r}")
    if len(candidates) and radius_px > 0:
        d = np.hypot(*(candidates.pixels - c).T)
        i = int(np.argmin(d))
        if d[i] <= radius_px:
            p = candidates.pixels[i].copy()
            return Snap(p, p - c, candidates.kinds[i], i)
    return Snap(c.copy(), np.zeros(2))


def pool_template(length_m, width_m, lanes, edge_offset_m=0.0):
    """Named points of a rectangular pool where its markings meet the water's edge (z = 0).

    The four corners; the ends of the lane lines (lane boundaries at ``y = k width / lanes``) on both end
    walls; the T-marks (the end-wall targets at the lanes' centres); the halfway marks on the side walls.

    Parameters
    ----------
    length_m, width_m : float
        Pool length (x) and width (y) [m] (``[pool]``).
    lanes : int
        Number of lanes across the width (>= 1).
    edge_offset_m : float, default 0
        The markings lie this far outside the water's edge (on the coping) [m]: every point moves outward
        from the walls it is on.

    Returns
    -------
    tuple of TemplatePoint
    """
    L, W = float(length_m), float(width_m)
    if not (L > 0 and W > 0 and np.isfinite(L) and np.isfinite(W)):
        raise ValueError(f"pool length and width must be > 0 m, got {length_m!r} and {width_m!r}")
    if isinstance(lanes, bool) or int(lanes) != lanes or lanes < 1:
        raise ValueError(f"`lanes` must be a whole number >= 1, got {lanes!r}")
    lanes = int(lanes)
    o = float(edge_offset_m)
    if not np.isfinite(o) or abs(o) >= min(L, W) / 4:
        raise ValueError(f"`edge_offset_m` must be a small distance [m], got {edge_offset_m!r}")
    x0, x1, y0, y1 = -o, L + o, -o, W + o

    def f(v):
        return f"{v:g}"

    pts = [
        TemplatePoint("corner x=0 y=0", x0, y0),
        TemplatePoint(f"corner x={f(L)} y=0", x1, y0),
        TemplatePoint(f"corner x={f(L)} y={f(W)}", x1, y1),
        TemplatePoint(f"corner x=0 y={f(W)}", x0, y1),
    ]
    lane_w = W / lanes
    for k in range(1, lanes):
        y = k * lane_w
        pts.append(TemplatePoint(f"lane line {k} (y={f(round(y, 4))}), end x=0", x0, y))
        pts.append(TemplatePoint(f"lane line {k} (y={f(round(y, 4))}), end x={f(L)}", x1, y))
    for k in range(lanes):
        y = (k + 0.5) * lane_w
        pts.append(TemplatePoint(f"T-mark lane {k + 1} (y={f(round(y, 4))}), wall x=0", x0, y))
        pts.append(TemplatePoint(f"T-mark lane {k + 1} (y={f(round(y, 4))}), wall x={f(L)}", x1, y))
    pts.append(TemplatePoint(f"halfway x={f(L / 2)}, side y=0", L / 2, y0))
    pts.append(TemplatePoint(f"halfway x={f(L / 2)}, side y={f(W)}", L / 2, y1))
    return tuple(pts)
