"""`odin lens`: a camera's lens from a printed checkerboard filmed in air -> lens.toml and lens.png.

The standard calls::

    res = calibrate_lens(["board.mp4"], "checkerboard:9x6:25")              # LensResult; nothing written
    res = calibrate_lens(["shots/"], "checkerboard:9x6:25", fisheye=True)   # a folder of images
    toml_path, png_path = write_lens_outputs(res, "day/lens.toml")          # lens.toml + lens.png beside it

A video is scanned at a stride (about :data:`SCAN_FRAMES` frames over its length); images are all read.
The board's corners are detected in each, a well-spread subset of at most ``max_views`` views is chosen
(odin_id.video.lens.select_views), and OpenCV fits the lens to it. Views whose reprojection error is
far above the others' (a corner mis-detected, motion blur) are dropped once and the lens refitted. The
held-out error is a 5-fold cross-validation over the views used. See docs/lens.md.

Refusals (ValueError, one line naming the input; nothing is written): an input that is missing or
unreadable, frames of different sizes, the board found in fewer than
:data:`odin_id.video.lens.MIN_VIEWS` views, a fit whose RMS reprojection error is above ``max_rms_px``.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from odin_id.fileio import save_figure
from odin_id.lensfile import Lens, write_lens
from odin_id.video.detect import to_gray
from odin_id.video.frames import probe_video, read_frames
from odin_id.video.lens import (
    MIN_VIEWS,
    Board,
    calibrate,
    coverage_grid,
    detect_corners,
    holdout_rms,
    parse_board,
    select_views,
)

__all__ = [
    "IMAGE_SUFFIXES",
    "SCAN_FRAMES",
    "LensResult",
    "calibrate_lens",
    "write_lens_outputs",
    "lens_figure",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
"""Inputs with these suffixes (and the files of a folder) are images; any other file is a video."""

SCAN_FRAMES = 300
"""About how many frames of a video are searched for the board (a stride over its length)."""

_OUTLIER_FACTOR = 3.0  # a view is dropped when its RMS is this many times the median view's ...
_OUTLIER_MIN_PX = 0.5  # ... and above this


@dataclass(frozen=True)
class LensResult:
    """What ``odin lens`` measured.

    Attributes
    ----------
    lens : odin_id.lensfile.Lens
        What lens.toml holds (extra: holdout_rms_px, coverage, detected, scanned, dropped, source).
    fit : odin_id.video.lens.LensFit
        The final fit (per-view errors, board poses).
    views : list of ndarray (n, 2)
        Corners of the views used [px].
    view_names : list of str
        Where each view used came from ("board.mp4 frame 120", "shot03.png").
    holdout_rms_px : float
    coverage : float
        Fraction of the sensor grid's cells with a corner of a view used.
    coverage_counts : ndarray of int, shape (cells down, cells across)
    scanned : int
        Frames and images searched for the board.
    detected : int
        Of those, where the whole board was found.
    dropped : list of str
        Views left out of the final fit as outliers.
    source : str
        The inputs, as the messages name them.
    board : odin_id.video.lens.Board
    """

    lens: Lens
    fit: object
    views: list
    view_names: list
    holdout_rms_px: float
    coverage: float
    coverage_counts: np.ndarray
    scanned: int
    detected: int
    dropped: list
    source: str
    board: Board


def _expand(inputs):
    """[(path, is_image)] of the inputs, folders expanded to their image files (sorted)."""
    out = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            imgs = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
            if not imgs:
                raise ValueError(f"folder {str(p)!r} holds no images ({', '.join(IMAGE_SUFFIXES)})")
            out += [(f, True) for f in imgs]
        elif p.is_file():
            out.append((p, p.suffix.lower() in IMAGE_SUFFIXES))
        else:
            raise ValueError(f"input {str(p)!r} not found (a board video, an image or a folder of images)")
    if not out:
        raise ValueError("odin lens needs at least one input (a board video, images or a folder of them)")
    return out


def _source_name(inputs):
    inputs = [str(i) for i in inputs]
    return repr(inputs[0]) if len(inputs) == 1 else f"{inputs[0]!r} and {len(inputs) - 1} more inputs"


class _SizeCheck:
    """The one image size of all inputs; ValueError naming the first input of another size."""

    def __init__(self):
        self.size, self.first = None, None

    def __call__(self, size, name):
        size = (int(size[0]), int(size[1]))
        if self.size is None:
            self.size, self.first = size, name
        elif size != self.size:
            raise ValueError(
                f"{name} is {size[0]}x{size[1]} but {self.first} is {self.size[0]}x{self.size[1]}: "
                "a lens is measured on frames of one size (the size the camera films the pool at)"
            )


def _scan_video(path, board, stride, check, bar):
    info = probe_video(path, fps_fallback=1.0)
    check((info.width, info.height), f"video {str(path)!r}")
    n = info.frame_count
    step = int(stride) if stride else max(1, math.ceil(n / SCAN_FRAMES) if n > 0 else 1)
    found, scanned = [], 0
    for i, frame in enumerate(read_frames(path)):
        if bar is not None:
            bar.update(1)
        if i % step:
            continue
        scanned += 1
        c = detect_corners(to_gray(frame), board)
        if c is not None:
            found.append((c, f"{path.name} frame {i}"))
    return found, scanned


def _read_image(path, board, check):
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"image {str(path)!r} cannot be read (not an image OpenCV decodes)")
    check((img.shape[1], img.shape[0]), f"image {str(path)!r}")
    c = detect_corners(img, board)
    return [] if c is None else [(c, path.name)]


def calibrate_lens(inputs, board, fisheye=False, max_views=30, stride=None, max_rms_px=1.0, progress=True):
    """Measure a lens on board videos and/or images.

    Parameters
    ----------
    inputs : list of str or Path
        Videos, images, or folders of images, all of one size.
    board : str or odin_id.video.lens.Board
        ``checkerboard:COLSxROWS:SQUARE_MM`` (inner corners).
    fisheye : bool, default False
        Fit cv2.fisheye's model (k1..k4) instead of the standard one (k1 k2 p1 p2 k3).
    max_views : int, default 30
        Most views the fit uses.
    stride : int, optional
        Search every `stride`-th frame of a video (default: about :data:`SCAN_FRAMES` frames per video).
    max_rms_px : float, default 1.0
        Refuse a fit whose RMS reprojection error is above this [px].
    progress : bool, default True
        tqdm progress bar on stderr while scanning.

    Returns
    -------
    LensResult

    Raises
    ------
    ValueError
        One line naming the input: see the module docstring.
    """
    board = board if isinstance(board, Board) else parse_board(board)
    if max_views < MIN_VIEWS:
        raise ValueError(f"--max-views must be at least {MIN_VIEWS}, got {max_views}")
    if stride is not None and stride < 1:
        raise ValueError(f"--stride must be at least 1, got {stride}")
    items = _expand(inputs)
    source = _source_name(inputs)
    check = _SizeCheck()
    found, scanned = [], 0
    bar = None
    if progress:
        from tqdm import tqdm

        total = sum(
            max(probe_video(p, fps_fallback=1.0).frame_count, 0) if not img else 1 for p, img in items
        )
        bar = tqdm(total=total or None, unit="frame", desc="board", file=sys.stderr, mininterval=0.5)
    try:
        for path, is_image in items:
            if is_image:
                found += _read_image(path, board, check)
                scanned += 1
                if bar is not None:
                    bar.update(1)
            else:
                f, s = _scan_video(path, board, stride, check, bar)
                found += f
                scanned += s
    finally:
        if bar is not None:
            bar.close()
    size = check.size
    if len(found) < MIN_VIEWS:
        raise ValueError(
            f"{source}: board {board.spec} found in {len(found)} of {scanned} frames/images searched; "
            f"at least {MIN_VIEWS} views needed (whole board in view, sharp, well lit; is "
            f"{board.cols}x{board.rows} the count of INNER corners?)"
        )
    corners = [c for c, _ in found]
    keep = select_views(corners, board, size, max_views)
    model = "fisheye" if fisheye else "standard"
    fit = calibrate([corners[i] for i in keep], board, size, model)
    med = float(np.median(fit.view_rms_px))
    bad = fit.view_rms_px > max(_OUTLIER_FACTOR * med, _OUTLIER_MIN_PX)
    dropped = []
    if bad.any() and len(keep) - bad.sum() >= MIN_VIEWS:
        dropped = [found[keep[k]][1] for k in np.flatnonzero(bad)]
        keep = [i for i, b in zip(keep, bad, strict=True) if not b]
        fit = calibrate([corners[i] for i in keep], board, size, model)
    if not fit.rms_px <= max_rms_px:
        raise ValueError(
            f"{source}: the lens fit's RMS reprojection error is {fit.rms_px:.2f} px, above {max_rms_px:g} px "
            f"over {len(keep)} views (frames of different cameras or zoom settings, a bent or wrongly "
            "described board, or motion blur); nothing written"
        )
    views = [corners[i] for i in keep]
    holdout = holdout_rms(views, board, size, model)
    counts, covered = coverage_grid(views, size)
    extra = {
        "holdout_rms_px": holdout,
        "coverage": covered,
        "detected": len(found),
        "scanned": scanned,
        "source": ", ".join(str(i) for i in inputs),
    }
    if dropped:
        extra["dropped"] = len(dropped)
    lens = Lens(fit.matrix, fit.distortion, size, fit.rms_px, len(views), board.spec, extra)
    return LensResult(
        lens,
        fit,
        views,
        [found[i][1] for i in keep],
        holdout,
        covered,
        counts,
        scanned,
        len(found),
        dropped,
        source,
        board,
    )


def lens_figure(result):
    """The coverage figure: every corner used on the sensor (one colour per view, each board's outline),
    the grid cells no corner fell in shaded, and each view's RMS reprojection error."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    w, h = result.lens.image_size
    fig = Figure(figsize=(11.0, 4.6), layout="constrained")
    ax, bx = fig.subplots(1, 2, gridspec_kw={"width_ratios": [2.2, 1.0]})
    counts = result.coverage_counts
    gh, gw = counts.shape
    for j in range(gh):
        for i in range(gw):
            if counts[j, i] == 0:
                ax.add_patch(Rectangle((i * w / gw, j * h / gh), w / gw, h / gh, color="#f4c7c3", lw=0))
    ax.add_patch(Rectangle((0, 0), w, h, fill=False, ec="k", lw=1.0))
    cmap = colormaps["viridis"]
    n = len(result.views)
    cols = result.board.cols
    for k, c in enumerate(result.views):
        col = cmap(k / max(1, n - 1))
        g = c.reshape(-1, cols, 2)
        q = np.array([g[0, 0], g[0, -1], g[-1, -1], g[-1, 0], g[0, 0]])
        ax.plot(q[:, 0], q[:, 1], "-", color=col, lw=0.6, alpha=0.7)
        ax.plot(c[:, 0], c[:, 1], ".", color=col, ms=2.0)
    ax.set_xlim(-0.02 * w, 1.02 * w)
    ax.set_ylim(1.02 * h, -0.02 * h)
    ax.set_aspect("equal")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    ax.set_title(
        f"{n} views ({result.detected} with the board), {100 * result.coverage:.0f} % of the sensor's "
        f"cells; uncovered cells red",
        fontsize=9,
    )
    bx.bar(np.arange(n), result.fit.view_rms_px, color=[cmap(k / max(1, n - 1)) for k in range(n)])
    bx.axhline(result.fit.rms_px, color="k", lw=0.8, ls="--", label=f"all: {result.fit.rms_px:.3f} px")
    bx.axhline(
        result.holdout_rms_px, color="C3", lw=0.8, ls=":", label=f"held out: {result.holdout_rms_px:.3f} px"
    )
    bx.set_xlabel("view")
    bx.set_ylabel("RMS reprojection error [px]")
    bx.legend(fontsize=8)
    bx.set_title(f"{result.lens.model} model", fontsize=9)
    return fig


def write_lens_outputs(result, out):
    """Write lens.toml (`out`) and the coverage figure beside it (same name, .png), atomically.

    Returns
    -------
    (Path, Path): the lens file and the figure.
    """
    out = Path(out)
    if out.suffix.lower() != ".toml":
        raise ValueError(f"--out must name a .toml file, got {str(out)!r}")
    png = out.with_suffix(".png")
    save_figure(lens_figure(result), png, dpi=110)
    write_lens(result.lens, out)
    return out, png
