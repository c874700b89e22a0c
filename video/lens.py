"""Lens calibration on a printed checkerboard: the algorithms of ``odin lens`` (no file is read or written).

The standard calls::

    board = parse_board("checkerboard:9x6:25")           # inner corners (as OpenCV counts), square [mm]
    corners = detect_corners(grey, board)               # (n, 2) float [px], or None: board not found
    keep = select_views(all_corners, board, (w, h), 30)        # indices of well-spread views
    fit = calibrate([all_corners[i] for i in keep], board, (w, h), "standard")   # or "fisheye"
    fit.matrix, fit.distortion, fit.rms_px
    holdout = holdout_rms(views, board, (w, h), "standard")   # reprojection error on views not fitted
    counts, covered = coverage_grid(views, (w, h))       # where on the sensor corners were seen

Corners come from ``cv2.findChessboardCorners`` (else ``cv2.findChessboardCornersSB``, on a copy at most
``detect_width`` pixels wide, for speed) refined by ``cv2.cornerSubPix`` on the full image; the fit is OpenCV's own: ``cv2.calibrateCamera``
(standard model, k1 k2 p1 p2 k3) or ``cv2.fisheye.calibrate`` (k1..k4). The RMS reprojection error is
``sqrt(mean |reprojected - detected|^2)`` over every corner, OpenCV's convention for both models. The
held-out error refits without a fold of the views, finds each held-out view's board pose with the
refitted lens (``cv2.solvePnP``) and measures that view's reprojection error: the error a lens makes on
views it did not see.

View selection: a view is described by where the board lies (centre, size) and how it is tilted
(foreshortening of its outer quadrilateral, which does not need the lens); views are taken greedily by
the sensor cells they add (a grid over the image, cells seen fewer times worth more) plus their distance
in that description from the views already taken, so that a video's near-identical consecutive frames
count once.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "Board",
    "LensFit",
    "MIN_VIEWS",
    "parse_board",
    "detect_corners",
    "view_descriptor",
    "select_views",
    "calibrate",
    "view_errors",
    "holdout_rms",
    "coverage_grid",
]

MIN_VIEWS = 8
"""Fewest board views a calibration accepts (each view adds six pose unknowns)."""

_MODELS = ("standard", "fisheye")
_TERM = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
_SUBPIX_TERM = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 60, 1e-4)
_BOARD_RE = re.compile(r"^checkerboard:(\d+)x(\d+):([0-9]*\.?[0-9]+)$")


@dataclass(frozen=True)
class Board:
    """A printed checkerboard.

    Attributes
    ----------
    cols, rows : int
        Inner corners along the board's width and height (OpenCV's ``patternSize``).
    square_mm : float
        Side of one square [mm].
    """

    cols: int
    rows: int
    square_mm: float

    @property
    def spec(self):
        """The board as ``--board`` spells it, e.g. ``checkerboard:9x6:25``."""
        return f"checkerboard:{self.cols}x{self.rows}:{self.square_mm:g}"

    def object_points(self):
        """Inner corners on the board plane, in OpenCV's order (along a row first), shape (n, 3) [mm]."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * float(self.square_mm)


def parse_board(text):
    """The Board of ``checkerboard:COLSxROWS:SQUARE_MM`` (inner corners, square side in mm).

    Raises
    ------
    ValueError
        Any other spelling, fewer than 3 corners along a side, or a square <= 0.
    """
    m = _BOARD_RE.match(str(text).strip().lower())
    if m is None:
        raise ValueError(
            f"--board must look like checkerboard:9x6:25 (inner corners COLSxROWS, square side in mm), "
            f"got {text!r}"
        )
    cols, rows, square = int(m.group(1)), int(m.group(2)), float(m.group(3))
    if cols < 3 or rows < 3 or square <= 0:
        raise ValueError(f"--board needs at least 3x3 inner corners and a square > 0 mm, got {text!r}")
    return Board(cols, rows, square)


def detect_corners(grey, board, detect_width=1000):
    """The board's inner corners in a grey image, sub-pixel, or None when the whole board is not found.

    The classic detector (with its fast check) first; when it finds nothing, the sector-based one
    (slower, ~0.05-0.5 s a frame, but it finds boards tilted or distorted too much for the classic one).

    Parameters
    ----------
    grey : ndarray, shape (H, W), uint8
    board : Board
    detect_width : int, default 1000
        The search runs on a copy scaled down to at most this width; the corners are refined on `grey`.

    Returns
    -------
    ndarray, shape (cols * rows, 2), float, or None
        In OpenCV's order, starting from the end nearer the image's top-left (the two orders of a
        detection are the same board turned by 180 degrees, a rigid motion of its plane).
    """
    grey = np.ascontiguousarray(grey)
    h, w = grey.shape[:2]
    f = min(1.0, detect_width / float(w))
    small = grey if f == 1.0 else cv2.resize(grey, (round(w * f), round(h * f)), interpolation=cv2.INTER_AREA)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    found, c = cv2.findChessboardCorners(small, (board.cols, board.rows), flags=flags)
    if not found or c is None or len(c) != board.cols * board.rows:
        # the sector-based detector finds strongly tilted and distorted boards the classic one misses
        found, c = cv2.findChessboardCornersSB(small, (board.cols, board.rows))
        if not found or c is None or len(c) != board.cols * board.rows:
            return None
    c = c.reshape(-1, 2).astype(np.float32)
    if f != 1.0:
        c = (c + 0.5) / f - 0.5
    grid = c.reshape(board.rows, board.cols, 2)
    spacing = min(
        np.linalg.norm(np.diff(grid, axis=1), axis=-1).min(),
        np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(),
    )
    half = int(np.clip(0.4 * spacing, 2, 15))
    c = cv2.cornerSubPix(grey, c.reshape(-1, 1, 2), (half, half), (-1, -1), _SUBPIX_TERM).reshape(-1, 2)
    if c[0].sum() > c[-1].sum():
        c = c[::-1].copy()
    return c.astype(float)


def view_descriptor(corners, board, image_size):
    """Where a view's board lies and how it is tilted: (centre u, centre v, size, tilt across, tilt down).

    Centre and size are fractions of the image (size: the square root of the outer quadrilateral's area
    over the image's); the tilts are the logarithms of the ratios of the quadrilateral's opposite sides
    (0 for a board facing the camera), sign-independent of the detection's 180-degree ambiguity.
    """
    w, h = image_size
    g = np.asarray(corners, float).reshape(board.rows, board.cols, 2)
    q = np.array([g[0, 0], g[0, -1], g[-1, -1], g[-1, 0]])
    d1, d2 = q[2] - q[0], q[3] - q[1]
    area = 0.5 * abs(d1[0] * d2[1] - d1[1] * d2[0])
    top, right = np.linalg.norm(q[1] - q[0]), np.linalg.norm(q[2] - q[1])
    bottom, left = np.linalg.norm(q[2] - q[3]), np.linalg.norm(q[3] - q[0])
    return np.array(
        [
            g[..., 0].mean() / w,
            g[..., 1].mean() / h,
            np.sqrt(area / (w * h)),
            abs(np.log(left / right)),
            abs(np.log(top / bottom)),
        ]
    )


def _cells(corners, image_size, grid):
    w, h = image_size
    gw, gh = grid
    c = np.asarray(corners, float).reshape(-1, 2)
    iu = np.clip((c[:, 0] / w * gw).astype(int), 0, gw - 1)
    iv = np.clip((c[:, 1] / h * gh).astype(int), 0, gh - 1)
    return np.unique(iv * gw + iu)


def _grid(image_size, cells_across=12):
    w, h = image_size
    return cells_across, max(1, round(cells_across * h / w))


def select_views(views, board, image_size, max_views=30, diversity=1.0):
    """Indices of at most `max_views` views that together cover the sensor and vary the board's pose.

    Greedy: the first view is the one covering most grid cells; each next one maximises the cells it adds
    (a cell seen k times before adds 1 / (1 + k)^2, over the number of cells) plus `diversity` times its
    distance (:func:`view_descriptor`) to the nearest view taken. All views when there are at most
    `max_views`.

    Parameters
    ----------
    views : list of ndarray (n, 2)
        Detected corners of each view.
    board : Board
    image_size : (int, int)
    max_views : int, default 30
    diversity : float, default 1.0

    Returns
    -------
    list of int, in the order taken
    """
    n = len(views)
    if n <= max_views:
        return list(range(n))
    grid = _grid(image_size)
    n_cells = grid[0] * grid[1]
    cells = [_cells(v, image_size, grid) for v in views]
    desc = np.array([view_descriptor(v, board, image_size) for v in views])
    count = np.zeros(n_cells)
    nearest = np.full(n, np.inf)
    taken = []
    free = np.ones(n, bool)
    for _ in range(max_views):
        gain = np.array([np.sum(1.0 / (1.0 + count[c]) ** 2) / n_cells for c in cells])
        score = gain + (diversity * np.where(np.isfinite(nearest), nearest, 0.0))
        score[~free] = -np.inf
        k = int(np.argmax(score))
        taken.append(k)
        free[k] = False
        count[cells[k]] += 1
        nearest = np.minimum(nearest, np.linalg.norm(desc - desc[k], axis=1))
    return taken


@dataclass(frozen=True)
class LensFit:
    """A calibrated lens.

    Attributes
    ----------
    model : str
        "standard" or "fisheye".
    matrix : ndarray, shape (3, 3)
    distortion : ndarray, shape (5,) or (4,)
    rms_px : float
        RMS reprojection error over every corner of every view [px].
    view_rms_px : ndarray, shape (n_views,)
        Each view's RMS reprojection error [px].
    rvecs, tvecs : ndarray, shape (n_views, 3)
        Board -> camera pose of each view (tvec in mm).
    """

    model: str
    matrix: np.ndarray
    distortion: np.ndarray
    rms_px: float
    view_rms_px: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray


def _project(obj, rvec, tvec, K, D, model):
    obj = np.ascontiguousarray(obj, float).reshape(-1, 1, 3)
    rvec, tvec = np.asarray(rvec, float).reshape(3, 1), np.asarray(tvec, float).reshape(3, 1)
    if model == "fisheye":
        px, _ = cv2.fisheye.projectPoints(obj, rvec, tvec, K, D)
    else:
        px, _ = cv2.projectPoints(obj, rvec, tvec, K, D)
    return px.reshape(-1, 2)


def calibrate(views, board, image_size, model="standard"):
    """Fit the lens to board views with OpenCV.

    Parameters
    ----------
    views : list of ndarray (cols * rows, 2)
        Detected corners of each view [px].
    board : Board
    image_size : (int, int)
        (width, height) [px].
    model : {"standard", "fisheye"}

    Returns
    -------
    LensFit

    Raises
    ------
    ValueError
        Fewer than 3 views, an unknown model, or OpenCV's fit failing (degenerate views).
    """
    if model not in _MODELS:
        raise ValueError(f"lens model must be one of {', '.join(_MODELS)}, got {model!r}")
    if len(views) < 3:
        raise ValueError(f"a lens fit needs at least 3 board views, got {len(views)}")
    obj = board.object_points()
    size = (int(image_size[0]), int(image_size[1]))
    try:
        if model == "fisheye":
            flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
            _, K, D, rvecs, tvecs = cv2.fisheye.calibrate(
                [obj.reshape(-1, 1, 3).astype(np.float64) for _ in views],
                [np.asarray(v, np.float64).reshape(-1, 1, 2) for v in views],
                size,
                None,
                None,
                flags=flags,
                criteria=_TERM,
            )
        else:
            _, K, D, rvecs, tvecs = cv2.calibrateCamera(
                [obj.astype(np.float32) for _ in views],
                [np.asarray(v, np.float32).reshape(-1, 1, 2) for v in views],
                size,
                None,
                None,
                flags=0,
                criteria=_TERM,
            )
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else "no detail"
        raise ValueError(f"OpenCV's {model} lens fit failed on {len(views)} views ({msg})") from None
    K, D = np.asarray(K, float), np.asarray(D, float).ravel()
    rvecs = np.array([np.ravel(r) for r in rvecs])
    tvecs = np.array([np.ravel(t) for t in tvecs])
    sq = np.array(
        [
            np.sum((_project(obj, r, t, K, D, model) - np.asarray(v, float).reshape(-1, 2)) ** 2, axis=1)
            for v, r, t in zip(views, rvecs, tvecs, strict=True)
        ]
    )
    if not np.all(np.isfinite(sq)) or not np.all(np.isfinite(K)) or not np.all(np.isfinite(D)):
        raise ValueError(f"OpenCV's {model} lens fit on {len(views)} views did not converge")
    return LensFit(model, K, D, float(np.sqrt(sq.mean())), np.sqrt(sq.mean(axis=1)), rvecs, tvecs)


def view_errors(views, board, matrix, distortion):
    """Reprojection residuals of views through a known lens, each view's board pose fitted to it alone.

    The pose comes from ``cv2.solvePnP`` (standard model: on the raw pixels; fisheye: on the corners
    undistorted by ``cv2.fisheye.undistortPoints``, then refined on the raw pixels by Levenberg-Marquardt
    with the lens's own projection).

    Returns
    -------
    ndarray, shape (n_views, cols * rows, 2): reprojected - detected [px]
    """
    K = np.asarray(matrix, float)
    D = np.asarray(distortion, float).ravel()
    model = "fisheye" if D.size == 4 else "standard"
    obj = board.object_points()
    out = []
    for v in views:
        img = np.asarray(v, float).reshape(-1, 2)
        if model == "fisheye":
            und = cv2.fisheye.undistortPoints(img.reshape(-1, 1, 2), K, D, criteria=_TERM).reshape(-1, 2)
            ok, r, t = cv2.solvePnP(obj, und, np.eye(3), None)
            r, t = _refine_pose(obj, img, r, t, K, D, model)
        else:
            ok, r, t = cv2.solvePnP(obj, img, K, D)
            r, t = cv2.solvePnPRefineLM(obj, img, K, D, r, t)
        out.append(_project(obj, r, t, K, D, model) - img)
    return np.array(out)


def _refine_pose(obj, img, r, t, K, D, model, iterations=10):
    """Gauss-Newton on the reprojection error of one pose (numerical Jacobian): the fisheye model has no
    ``solvePnPRefineLM``."""
    p = np.concatenate([np.ravel(r), np.ravel(t)]).astype(float)

    def res(q):
        return (_project(obj, q[:3], q[3:], K, D, model) - img).ravel()

    for _ in range(iterations):
        e = res(p)
        J = np.empty((e.size, 6))
        for k in range(6):
            dq = np.zeros(6)
            dq[k] = 1e-6 * max(1.0, abs(p[k]))
            J[:, k] = (res(p + dq) - e) / dq[k]
        step = np.linalg.lstsq(J, -e, rcond=None)[0]
        p = p + step
        if np.linalg.norm(step) < 1e-10:
            break
    return p[:3], p[3:]


def holdout_rms(views, board, image_size, model="standard", folds=5):
    """RMS reprojection error [px] of views left out of the fit (k-fold over the views).

    The views are dealt round-robin into `folds` folds; for each fold the lens is fitted to the other
    views and each held-out view's residuals come from :func:`view_errors` (its board pose fitted to it,
    the lens fixed).
    """
    n = len(views)
    folds = int(min(folds, n))
    sq = []
    for f in range(folds):
        test = [i for i in range(n) if i % folds == f]
        train = [views[i] for i in range(n) if i % folds != f]
        fit = calibrate(train, board, image_size, model)
        e = view_errors([views[i] for i in test], board, fit.matrix, fit.distortion)
        sq.append(np.sum(e**2, axis=-1).ravel())
    return float(np.sqrt(np.concatenate(sq).mean()))


def coverage_grid(views, image_size, cells_across=12):
    """How often each cell of a grid over the sensor holds a detected corner.

    Returns
    -------
    counts : ndarray of int, shape (cells down, cells across)
        Views with a corner in each cell.
    covered : float
        Fraction of cells with a corner of at least one view.
    """
    gw, gh = _grid(image_size, cells_across)
    counts = np.zeros(gw * gh, int)
    for v in views:
        counts[_cells(v, image_size, (gw, gh))] += 1
    counts = counts.reshape(gh, gw)
    return counts, float(np.mean(counts > 0))
