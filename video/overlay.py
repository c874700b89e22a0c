"""The tracking overlay: the run's video with the calibration, the detection, the Kalman gate and the track.

The standard calls::

    layer = calibration_layer((W, H), hom, exp.camera, exp.pool, pts_px, pts_pool)   # once per video
    frame = draw_frame(bgr, k, px, row, layer=layer)   # frame k, px: PixelTrack, row: track.csv's row k

(:func:`odin_id.stages.track.write_overlay` writes a run's whole video with it.)

The calibration layer is static, drawn once and composited onto every frame: the pool outline, a 1 m
grid on the water surface (sampled densely and taken through the lens distortion, so it curves as the
image does), the pool axes at the origin corner, every calibration point (the clicked pixel as a
circle, the reprojection of its typed pool coordinate as a cross, the miss between them at true scale
with a label in px and cm) and a legend. A wrong point or a wrong homography shows as a grid that
misses the pool's markings, or as a long miss.

Per frame: the fitted outline (green; red dashed when the frame is lost), the prediction and its gate
(yellow circle), the heading (a line from the centre, when the marker was seen), the last two seconds
of the track (cyan), and a caption with the frame, the vehicle time, the pool position and the
confidence. People check trackers by watching them.

Text is drawn by :func:`draw_caption`: OpenCV's TrueType sans font (``cv2.FontFace``) sized so capital
letters are at least ``max(12 px, 2 % of the frame height)`` tall, on a dark box, with no outline.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from odin_id.video.calibration import SurfaceHomography, distort_pixels, pixels_to_surface, undistort_pixels

__all__ = [
    "OverlayLayer",
    "calibration_layer",
    "caption_box",
    "caption_font_px",
    "draw_caption",
    "draw_frame",
    "surface_to_pixels",
]

MIN_CAP_PX = 12
"""Smallest height of a capital letter of any caption [px]."""

CAP_FRACTION = 0.02
"""Height of a capital letter of a caption as a fraction of the frame height."""

BOX_OPACITY = 0.7
"""Opacity of the dark box behind a caption (1: opaque)."""

# BGR colours of the calibration layer
OUTLINE_BGR = (255, 0, 255)
GRID_BGR = (255, 255, 255)
GRID_OPACITY = 0.45
CLICKED_BGR = (0, 140, 255)
REPROJECTED_BGR = (255, 0, 255)
MISS_BGR = (0, 255, 255)
AXIS_X_BGR = (60, 60, 255)
AXIS_Y_BGR = (60, 255, 60)

_SHIFT = 4  # sub-pixel bits of the cv2 drawing calls
_S = 1 << _SHIFT


# -- captions ----------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _font():
    return cv2.FontFace("sans")


@functools.lru_cache(maxsize=256)
def _cap_height_px(font_px):
    """Rendered height of a capital "H" at a font size [px] (rows with ink >= 50 %)."""
    img = np.zeros((3 * font_px + 8, 3 * font_px + 8), np.uint8)
    cv2.putText(img, "H", (4, 2 * font_px + 4), 255, _font(), int(font_px), 400)
    rows = np.flatnonzero((img >= 128).any(axis=1))
    return int(rows[-1] - rows[0] + 1) if rows.size else 0


def caption_font_px(frame_height):
    """Font size [px] whose capital letters are at least ``max(12 px, 2 % of frame_height)`` tall."""
    target = max(MIN_CAP_PX, CAP_FRACTION * float(frame_height))
    size = max(4, int(target / 0.8))
    while _cap_height_px(size) < target:
        size += 1
    return size


def _text_width(text, font_px):
    return int(cv2.getTextSize((0, 0), text, (0, 0), _font(), int(font_px), 400)[2])


def _wrap(text, font_px, max_width):
    """Lines of `text` (split at newlines, then at spaces) no wider than `max_width` [px] where possible."""
    out = []
    for para in str(text).split("\n"):
        words = para.split(" ")
        line = words[0]
        for w in words[1:]:
            cand = f"{line} {w}"
            if max_width is not None and _text_width(cand.strip(), font_px) > max_width and line.strip():
                out.append(line.strip())
                line = w
            else:
                line = cand
        out.append(line.strip())
    return out


def _caption_layout(text, font_px, max_width):
    """(lines, box width, box height, padding, line height) [px] of a caption."""
    pad = max(2, int(round(0.3 * font_px)))
    lines = _wrap(text, font_px, None if max_width is None else max_width - 2 * pad)
    line_h = int(math.ceil(1.25 * font_px))
    w = max(_text_width(s, font_px) for s in lines) + 2 * pad
    h = line_h * len(lines) + 2 * pad
    return lines, w, h, pad, line_h


def _blend_rect(img, x0, y0, x1, y1, colour, opacity):
    """``img[rect] = (1 - opacity) img + opacity colour`` on the rectangle clipped to the image."""
    hh, ww = img.shape[:2]
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(ww, x1), min(hh, y1)
    if x1 <= x0 or y1 <= y0:
        return
    roi = img[y0:y1, x0:x1]
    c = np.asarray(colour, np.float32).reshape((1, 1, -1)) if roi.ndim == 3 else float(colour)
    roi[...] = np.clip(roi.astype(np.float32) * (1.0 - opacity) + c * opacity + 0.5, 0, 255).astype(np.uint8)


def caption_box(shape, text, org, font_px, anchor="tl", max_width=None):
    """Where :func:`draw_caption` puts a caption: (lines, (x0, y0, x1, y1), padding, line height) [px].

    The box is moved inside the image (of `shape`) when it fits.
    """
    hh, ww = shape[:2]
    x, y = int(round(org[0])), int(round(org[1]))
    if max_width is None:
        max_width = ww - 2 * min(max(x, 0), max(ww - x, 0), ww // 4)
    lines, w, h, pad, line_h = _caption_layout(text, int(font_px), max_width)
    if anchor == "c":
        x0, y0 = x - w // 2, y - h // 2
    else:
        x0 = x - w if anchor[1] == "r" else x
        y0 = y - h if anchor[0] == "b" else y
    x0 = min(max(x0, 0), max(ww - w, 0))
    y0 = min(max(y0, 0), max(hh - h, 0))
    return lines, (x0, y0, x0 + w, y0 + h), pad, line_h


def draw_caption(
    img,
    text,
    org,
    font_px=None,
    colour=(255, 255, 255),
    box=(0, 0, 0),
    opacity=BOX_OPACITY,
    anchor="tl",
    max_width=None,
    _alpha=None,
):
    """Draw a legible caption (in place): anti-aliased sans text on a dark, partly transparent box.

    Parameters
    ----------
    img : ndarray (H, W, 3) uint8
        BGR image.
    text : str
        Newlines start new lines; lines longer than `max_width` are wrapped at spaces.
    org : (int, int)
        Image point [px] of the box corner given by `anchor`.
    font_px : int, optional
        Font size [px]; default :func:`caption_font_px` of the image height.
    colour, box : BGR tuples
        Text and box colours.
    opacity : float, default :data:`BOX_OPACITY`
        Opacity of the box (the text is opaque).
    anchor : {"tl", "tr", "bl", "br", "c"}
        Which corner of the box `org` is (top/bottom, left/right), or its centre.
    max_width : int, optional
        Widest box [px]; default the image width minus `org`'s margin.

    Returns
    -------
    (x0, y0, x1, y1) : the box [px] (moved inside the image when it fits).
    """
    fp = caption_font_px(img.shape[0]) if font_px is None else int(font_px)
    lines, (x0, y0, x1, y1), pad, line_h = caption_box(img.shape, text, org, fp, anchor, max_width)
    w, h = x1 - x0, y1 - y0
    planes = [(img, colour, box)] + ([] if _alpha is None else [(_alpha, 255, 255)])
    for plane, fg, bg in planes:
        _blend_rect(plane, x0, y0, x0 + w, y0 + h, bg, opacity)
        for i, s in enumerate(lines):
            # baseline: the line box is 1.25 font sizes, the ascent ~0.95 of it
            base = y0 + pad + i * line_h + int(round(0.95 * fp))
            cv2.putText(plane, s, (x0 + pad, base), fg, _font(), fp, 400)
    return x0, y0, x0 + w, y0 + h


# -- the calibration layer ---------------------------------------------------------------------------


@dataclass(frozen=True)
class OverlayLayer:
    """A static drawing composited onto every frame (premultiplied colour and coverage).

    Attributes
    ----------
    image : ndarray (H, W, 3) uint8
        Colour already multiplied by `alpha` / 255 (what the layer adds to a frame).
    alpha : ndarray (H, W) uint8
        Coverage: 0 leaves the frame, 255 replaces it.
    text_boxes : list of (x0, y0, x1, y1)
        The caption boxes drawn [px] (they hide what lies under them).
    """

    image: np.ndarray
    alpha: np.ndarray
    text_boxes: list = field(default_factory=list)
    _keep: np.ndarray = field(init=False, repr=False)
    _rows: tuple = field(init=False, repr=False)

    def __post_init__(self):
        rows = np.flatnonzero(self.alpha.any(axis=1))
        r0, r1 = (int(rows[0]), int(rows[-1]) + 1) if rows.size else (0, 0)
        object.__setattr__(self, "_rows", (r0, r1))
        object.__setattr__(self, "_keep", cv2.merge([255 - self.alpha[r0:r1]] * 3))

    @property
    def size(self):
        """(width, height) [px]."""
        return self.alpha.shape[1], self.alpha.shape[0]

    def composite(self, frame):
        """Draw the layer onto a BGR frame of the same size (in place): ``frame (255 - alpha) / 255 + image``."""
        if frame.shape != self.image.shape or frame.dtype != np.uint8:
            raise ValueError(
                f"overlay layer is {self.size[0]}x{self.size[1]}; frame has shape {frame.shape} {frame.dtype}"
            )
        r0, r1 = self._rows
        if r1 <= r0:
            return frame
        contiguous = frame.flags.c_contiguous
        band = frame[r0:r1] if contiguous else np.ascontiguousarray(frame[r0:r1])
        cv2.multiply(band, self._keep, dst=band, scale=1.0 / 255.0)
        cv2.add(band, self.image[r0:r1], dst=band)
        if not contiguous:
            frame[r0:r1] = band
        return frame


def surface_to_pixels(xy, homography, matrix=None, distortion=None, size=None):
    """Raw pixels of water-surface points through the inverse surface homography and the lens distortion.

    Parameters
    ----------
    xy : array_like, shape (n, 2)
        Pool (x, y) on the surface [m].
    homography : SurfaceHomography or array_like (3, 3)
        Undistorted pixels -> pool surface.
    matrix, distortion : optional
        Intrinsics (the ones the homography was fitted with).
    size : (int, int), optional
        Image (width, height): points more than one image size outside it are NaN.

    Returns
    -------
    ndarray, shape (n, 2) [px]: NaN for points on or behind the horizon, where the lens model folds
    over (its distortion no longer inverts to the same undistorted pixel), or far outside `size`.
    """
    H = homography.H if isinstance(homography, SurfaceHomography) else np.asarray(homography, float)
    G = np.linalg.inv(H)
    q = np.asarray(xy, float).reshape(-1, 2)
    w = q @ G[:2, :2].T + G[:2, 2]
    s = q @ G[2, :2] + G[2, 2]
    # s = 1 / (H[2] . [u, v, 1]): its sign at the image centre is the sign of every point in view
    ref = np.zeros(2) if size is None else 0.5 * np.asarray(size, float)
    sign = np.sign(H[2, :2] @ ref + H[2, 2]) or 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        und = np.where((s * sign > 0)[:, None], w / s[:, None], np.nan)
    if size is not None:
        far = 2.0 * max(size)
        und[np.any(np.abs(und - 0.5 * np.asarray(size, float)) > far, axis=1)] = np.nan
    if matrix is None or distortion is None or not np.any(np.asarray(distortion, float)):
        return und
    ok = np.all(np.isfinite(und), axis=1)
    raw = np.full_like(und, np.nan)
    if ok.any():
        d = distort_pixels(und[ok], matrix, distortion)
        back = undistort_pixels(d, matrix, distortion)
        good = np.linalg.norm(back - und[ok], axis=1) <= 0.05
        if size is not None:
            good &= np.all(np.abs(d - 0.5 * np.asarray(size, float)) <= 2.0 * max(size), axis=1)
        d[~good] = np.nan
        raw[ok] = d
    return raw


def _runs(px):
    """Contiguous finite runs (>= 2 points) of a polyline, as int32 arrays in 1/16 px."""
    ok = np.all(np.isfinite(px), axis=1)
    out = []
    start = None
    for i, flag in enumerate(np.append(ok, False)):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            if i - start >= 2:
                out.append(np.round(px[start:i] * _S).astype(np.int32))
            start = None
    return out


def _segment(a, b, step_m):
    n = max(2, int(math.ceil(np.hypot(*(np.asarray(b, float) - a)) / step_m)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) * np.asarray(a, float) + t * np.asarray(b, float)


def _pt(p):
    return int(round(p[0] * _S)), int(round(p[1] * _S))


class _Painter:
    """Draws the same shapes on the premultiplied colour image and on the coverage plane."""

    def __init__(self, w, h):
        self.img = np.zeros((h, w, 3), np.uint8)
        self.alpha = np.zeros((h, w), np.uint8)
        self.boxes = []
        self.reserved = []

    def planes(self, colour):
        """(plane, colour) pairs: the colour image gets the colour, the coverage plane full coverage."""
        return [(self.img, colour), (self.alpha, 255)]

    def polylines(self, runs, colour, lw, opacity=1.0):
        if not runs:
            return
        if opacity >= 1.0:
            for plane, c in self.planes(colour):
                cv2.polylines(plane, runs, False, c, lw, cv2.LINE_AA, _SHIFT)
            return
        cover = np.zeros_like(self.alpha)
        cv2.polylines(cover, runs, False, 255, lw, cv2.LINE_AA, _SHIFT)
        self._blend_cover(cover.astype(np.float32) * (opacity / 255.0), colour)

    def _blend_cover(self, a, colour):
        """Composite a flat colour with coverage `a` (H, W) in [0, 1] over the layer ("over" operator)."""
        m = a > 0
        am = a[m][:, None]
        self.img[m] = np.clip(self.img[m] * (1 - am) + np.asarray(colour, np.float32) * am + 0.5, 0, 255)
        self.alpha[m] = np.clip(self.alpha[m] * (1 - am[:, 0]) + 255 * am[:, 0] + 0.5, 0, 255)

    def circle(self, c, r, colour, lw):
        for plane, col in self.planes(colour):
            cv2.circle(plane, _pt(c), int(round(r * _S)), col, lw, cv2.LINE_AA, _SHIFT)

    def line(self, a, b, colour, lw):
        for plane, col in self.planes(colour):
            cv2.line(plane, _pt(a), _pt(b), col, lw, cv2.LINE_AA, _SHIFT)

    def caption(self, text, org, anchor="tl", font_px=None):
        box = draw_caption(self.img, text, org, font_px=font_px, anchor=anchor, _alpha=self.alpha)
        self.boxes.append(box)
        return box

    def place(self, text, candidates, font_px):
        """Draw a caption at the first (org, anchor) candidate whose box overlaps no box drawn or reserved
        so far (the first candidate when all do)."""
        taken = self.boxes + self.reserved
        for org, anchor in candidates:
            _, b, _, _ = caption_box(self.img.shape, text, org, font_px, anchor)
            if not any(b[0] < t[2] and t[0] < b[2] and b[1] < t[3] and t[1] < b[3] for t in taken):
                return self.caption(text, org, anchor, font_px)
        return self.caption(text, *candidates[0], font_px)

    def layer(self):
        return OverlayLayer(self.img, self.alpha, list(self.boxes))


def _grid_lines(length_m, width_m, step_m):
    """Pool-surface polylines of the 1 m grid inside [0, L] x [0, W] (the outline excluded)."""
    lines = []
    for x in np.arange(1.0, length_m - 1e-9, 1.0):
        lines.append(_segment((x, 0.0), (x, width_m), step_m))
    for y in np.arange(1.0, width_m - 1e-9, 1.0):
        lines.append(_segment((0.0, y), (length_m, y), step_m))
    return lines


def calibration_layer(size, homography, camera, pool, points_pixel, points_pool):
    """The static calibration drawing of a video: outline, 1 m grid, axes, calibration points, legend.

    Parameters
    ----------
    size : (int, int)
        Frame (width, height) [px].
    homography : odin_id.video.calibration.SurfaceHomography
        Undistorted pixels -> pool surface.
    camera : odin_id.runs.CameraSetup or None
        Its `matrix` and `distortion` (either may be None: no lens model) take surface points to raw
        pixels.
    pool : odin_id.runs.PoolGeometry
        ``length_m`` (pool x) and ``width_m`` (pool y).
    points_pixel : array_like, shape (n, 2)
        Clicked (raw) pixels of the calibration markings [px]; n may be 0.
    points_pool : array_like, shape (n, 2)
        Their typed pool (x, y) [m].

    Returns
    -------
    OverlayLayer
        Composite it with :meth:`OverlayLayer.composite` or ``draw_frame(..., layer=layer)``.
    """
    w, h = (int(s) for s in size)
    K = None if camera is None else camera.matrix
    D = None if camera is None or K is None else camera.distortion
    L, Wd = float(pool.length_m), float(pool.width_m)
    pix = np.asarray(points_pixel, float).reshape(-1, 2)
    pts = np.asarray(points_pool, float).reshape(-1, 2)
    if pix.shape != pts.shape:
        raise ValueError(
            f"calibration points: {len(pix)} pixels but {len(pts)} pool points (they must pair up)"
        )
    fp = caption_font_px(h)
    lw = max(1, int(round(h / 720)))
    step_m = max(0.005, min(0.05, max(L, Wd) / 2000))

    def to_px(xy):
        return surface_to_pixels(xy, homography, K, D, size=(w, h))

    p = _Painter(w, h)
    grid = [r for line in _grid_lines(L, Wd, step_m) for r in _runs(to_px(line))]
    p.polylines(grid, GRID_BGR, lw, GRID_OPACITY)
    corners = [(0.0, 0.0), (L, 0.0), (L, Wd), (0.0, Wd), (0.0, 0.0)]
    outline = np.concatenate([_segment(a, b, step_m)[:-1] for a, b in zip(corners[:-1], corners[1:])])
    outline = np.vstack([outline, outline[:1]])
    p.polylines(_runs(to_px(outline)), OUTLINE_BGR, 2 * lw)

    # pool axes at the origin corner: arrows along x and y, labelled beyond their tips
    a_m = max(0.5, min(2.0, 0.25 * min(L, Wd)))
    o = to_px(np.zeros((1, 2)))[0]
    away = np.zeros(2)
    for end, colour, name in (((a_m, 0.0), AXIS_X_BGR, "x"), ((0.0, a_m), AXIS_Y_BGR, "y")):
        ax = to_px(_segment((0.0, 0.0), end, step_m))
        p.polylines(_runs(ax), colour, 2 * lw)
        tip = ax[np.all(np.isfinite(ax), axis=1)]
        if len(tip) < 2:
            continue
        d = tip[-1] - tip[max(0, len(tip) - 1 - max(2, len(tip) // 5))]
        d = d / max(np.hypot(*d), 1e-9)
        away -= d
        n = np.array([-d[1], d[0]])
        head = 0.8 * fp
        for side in (1, -1):
            p.line(tip[-1], tip[-1] - head * d + side * 0.5 * head * n, colour, 2 * lw)
        p.caption(name, tip[-1] + 1.2 * fp * d, anchor="c", font_px=fp)
    if np.all(np.isfinite(o)):
        p.caption("0", o + 1.2 * fp * away / max(np.hypot(*away), 1e-9), anchor="c", font_px=fp)

    legend = "pool outline, 1 m grid, calibration points: o clicked, + reprojected"
    rmse = getattr(homography, "rmse_px", None)
    if rmse is not None and np.isfinite(rmse):
        legend += f"\nsurface homography RMSE {rmse:.2f} px, max {homography.max_px:.2f} px"
    legend_org = (fp // 2, h - fp // 2)
    p.reserved.append(caption_box((h, w), legend, legend_org, fp, "bl")[1])
    # the per-frame caption of draw_frame
    p.reserved.append(caption_box((h, w), "frame", (fp // 2, fp // 2), fp)[1][:3] + (2 * fp,))

    # calibration points: clicked pixel (circle), reprojected typed coordinate (cross), the miss
    if len(pix):
        proj = to_px(pts)
        surf = pixels_to_surface(pix, homography, K, D)
        inl = getattr(homography, "inliers", None)
        inl = np.asarray(inl, bool) if inl is not None and len(inl) == len(pix) else np.ones(len(pix), bool)
        r = max(3.0, 0.45 * fp)
        arm = 0.7 * r
        labels = []
        for i, (c, q) in enumerate(zip(pix, proj)):
            seen = np.all(np.isfinite(q))
            miss_px = float(np.hypot(*(q - c))) if seen else float("nan")
            miss_cm = 100.0 * float(np.hypot(*(surf[i] - pts[i])))
            if seen and miss_px > r + lw:  # the miss, from the circle's edge to the cross
                p.line(c + (q - c) * (r + lw) / miss_px, q, MISS_BGR, lw)
            p.circle(c, r, CLICKED_BGR, lw)
            if seen:
                for dv in ((arm, 0), (0, arm)):
                    p.line(q - dv, q + dv, REPROJECTED_BGR, lw)
            ends = np.vstack([c - r, c + r] + ([q - arm, q + arm] if seen else []))
            p.reserved.append(tuple(ends.min(axis=0) - lw - 1) + tuple(ends.max(axis=0) + lw + 1))
            label = f"{i + 1}: {miss_px:.1f} px {miss_cm:.1f} cm" + ("" if inl[i] else " outlier")
            g = 1.5 * r
            sides = [((c[0] + g, c[1] + g), "tl"), ((c[0] - g, c[1] + g), "tr")]
            sides += [((c[0] + g, c[1] - g), "bl"), ((c[0] - g, c[1] - g), "br")]
            labels.append((label, sides if c[0] < 0.7 * w else sides[1::-1] + sides[:1:-1]))
        for label, sides in labels:  # after every marker, so no label hides one when there is room
            p.place(label, sides, fp)

    p.caption(legend, legend_org, anchor="bl", font_px=fp)
    return p.layer()


# -- per frame ---------------------------------------------------------------------------------------


def draw_frame(frame, k, px, row, trail=60, layer=None):
    """Draw frame `k`'s tracking state on a BGR frame (in place) and return it.

    Parameters
    ----------
    frame : ndarray (H, W, 3) uint8
    k : int
    px : odin_id.video.track.PixelTrack
    row : pandas.Series or None
        The frame's track.csv row (t_s, x_m, y_m, heading_rad, confidence, lost).
    trail : int, default 60
        Frames of track drawn behind the vehicle.
    layer : OverlayLayer, optional
        The video's :func:`calibration_layer`, composited first (under the track).
    """
    if layer is not None:
        layer.composite(frame)
    lw = max(1, int(round(frame.shape[0] / 720)))

    def pt(u, v):
        return int(round(u * _S)), int(round(v * _S))

    lo = max(0, k - trail)
    seg = np.column_stack([px.u_px[lo : k + 1], px.v_px[lo : k + 1]])
    ok = np.all(np.isfinite(seg), axis=1)
    for a, b, ka, kb in zip(seg[:-1], seg[1:], ok[:-1], ok[1:]):
        if ka and kb:
            cv2.line(frame, pt(*a), pt(*b), (255, 255, 0), lw, cv2.LINE_AA, _SHIFT)
    pu, pv, g = px.pred_u_px[k], px.pred_v_px[k], px.gate_px[k]
    if np.isfinite(pu) and np.isfinite(pv) and np.isfinite(g):
        cv2.circle(
            frame,
            pt(pu, pv),
            int(round((px.radius_px[k] if np.isfinite(px.radius_px[k]) else 8) * _S + g * _S)),
            (0, 220, 255),
            lw,
            cv2.LINE_AA,
            _SHIFT,
        )
        cv2.drawMarker(frame, (int(round(pu)), int(round(pv))), (0, 220, 255), cv2.MARKER_CROSS, 6 * lw, lw)
    if not px.lost[k]:
        u, v, r = px.u_px[k], px.v_px[k], px.radius_px[k]
        cv2.circle(frame, pt(u, v), int(round(r * _S)), (0, 255, 0), lw, cv2.LINE_AA, _SHIFT)
        a = px.marker_angle_rad[k]
        if np.isfinite(a) and px.marker_confidence[k] > 0:
            cv2.line(
                frame,
                pt(u, v),
                pt(u + 1.6 * r * math.cos(a), v + 1.6 * r * math.sin(a)),
                (0, 0, 255),
                lw,
                cv2.LINE_AA,
                _SHIFT,
            )
    elif np.isfinite(pu):
        cv2.circle(frame, pt(pu, pv), 10 * _S * lw, (0, 0, 255), lw, cv2.LINE_AA, _SHIFT)
    if row is not None:
        if row["lost"]:
            txt = f"frame {k}  t {row['t_s']:.2f} s  LOST"
        else:
            txt = (
                f"frame {k}  t {row['t_s']:.2f} s  x {row['x_m']:.3f} y {row['y_m']:.3f} m  "
                f"conf {row['confidence']:.2f}"
            )
        fp = caption_font_px(frame.shape[0])
        draw_caption(frame, txt, (fp // 2, fp // 2), font_px=fp)
    return frame
