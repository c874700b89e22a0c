"""Synthetic images of a printed checkerboard seen through a known lens: the truth for ``odin lens``.

The standard calls::

    lens = BoardLens(K, (-0.30, 0.10, 0.0005, -0.0004, 0.0), size=(640, 480))   # standard model
    lens = BoardLens(K, (0.05, -0.01, 0.002, 0.0), size=(640, 480))             # fisheye (4 coefficients)
    lens = BoardLens(K, division=-0.25, size=(640, 480))                        # division model
    board = Board(9, 6, 25.0)                       # odin_id.video.lens: inner corners, square [mm]
    poses = board_poses(lens, board, 20, seed=1)     # (rvec, tvec) pairs spread over the sensor
    img = render_board(lens, board, *poses[0])       # (H, W) uint8
    px = lens.project(board.object_points(), *poses[0])   # the true corner pixels
    render_board_video("board.mkv", lens, board, seconds=3.0, fps=10)

Every image is rendered by inverse mapping: for each of ``supersample``**2 samples of every pixel, the
lens's inverse (raw pixel -> undistorted normalized coordinates) gives a camera ray, the ray meets the
board plane, and the board point's colour is black or white (a one-square white margin around the
squares, a grey background beyond); the samples' mean is the pixel (a box filter: anti-aliased edges).
The rays of a lens are computed once and reused for every pose.

Lens models: OpenCV's standard and fisheye models through :mod:`odin_id.video.calibration`, and the
one-parameter division model (Fitzgibbon 2001) written here from its formula, independent of OpenCV:
in normalized coordinates about the principal point, ``r_u = r_d / (1 + lambda r_d^2)`` (lambda < 0:
barrel). A board rendered through the division model and calibrated with the standard model tests the
calibration against a lens it cannot represent exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from odin_id.video.calibration import distort_normalized, distortion_model, undistort_pixels
from odin_id.video.frames import video_writer

__all__ = [
    "BoardLens",
    "division_distort",
    "division_undistort",
    "render_board",
    "board_poses",
    "board_sweep",
    "render_board_video",
]

_WHITE = 235.0
_BLACK = 25.0
_BACKGROUND = 120.0


def division_undistort(xy_d, lam):
    """Undistorted normalized coordinates of distorted ones under the division model.

    ``x_u = x_d / (1 + lam r_d^2)`` with ``r_d = |x_d|`` (normalized coordinates about the principal
    point).
    """
    xy_d = np.asarray(xy_d, float)
    r2 = np.sum(xy_d * xy_d, axis=-1, keepdims=True)
    return xy_d / (1.0 + lam * r2)


def division_distort(xy_u, lam):
    """Distorted normalized coordinates of undistorted ones under the division model.

    The inverse of :func:`division_undistort`: ``r_d`` is the root of ``lam r_u r_d^2 - r_d + r_u = 0``
    that tends to ``r_u`` as ``lam`` -> 0, ``r_d = 2 r_u / (1 + sqrt(1 - 4 lam r_u^2))``.
    """
    xy_u = np.asarray(xy_u, float)
    r_u2 = np.sum(xy_u * xy_u, axis=-1, keepdims=True)
    disc = 1.0 - 4.0 * lam * r_u2
    with np.errstate(invalid="ignore"):
        scale = 2.0 / (1.0 + np.sqrt(disc))  # r_d / r_u; NaN beyond the model's field of view
    return xy_u * scale


@dataclass(frozen=True)
class BoardLens:
    """A known lens: camera matrix and one distortion model.

    Attributes
    ----------
    matrix : array_like, shape (3, 3)
        [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] [px].
    distortion : sequence of 5 or 4 float, optional
        OpenCV standard k1 k2 p1 p2 k3 or fisheye k1..k4 (``odin_id.lensfile.DISTORTION_MODELS``).
    division : float, optional
        Lambda of the division model instead (never both).
    size : (int, int)
        Image (width, height) [px].
    """

    matrix: np.ndarray
    distortion: tuple = None
    division: float = None
    size: tuple = (640, 480)

    def __post_init__(self):
        K = np.array(self.matrix, float)
        if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"BoardLens matrix must be a 3x3 intrinsic matrix, got {K.tolist()}")
        if (self.distortion is None) == (self.division is None):
            raise ValueError("BoardLens needs exactly one of `distortion` (OpenCV) and `division` (lambda)")
        if self.distortion is not None:
            distortion_model(self.distortion)
        object.__setattr__(self, "matrix", K)
        object.__setattr__(self, "size", tuple(int(s) for s in self.size))

    @property
    def model(self):
        """ "standard", "fisheye" or "division"."""
        return "division" if self.division is not None else distortion_model(self.distortion)

    def normalized(self, px):
        """Undistorted normalized coordinates (x/z, y/z) of raw pixels `px` (n, 2): the rays."""
        px = np.asarray(px, float).reshape(-1, 2)
        K = self.matrix
        if self.division is None:
            px = undistort_pixels(px, K, self.distortion)
        y = (px[:, 1] - K[1, 2]) / K[1, 1]
        x = (px[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        xy = np.column_stack([x, y])
        return xy if self.division is None else division_undistort(xy, self.division)

    def project(self, points, rvec, tvec):
        """Raw pixels (n, 2) of board-frame points (n, 3) [mm] at the board pose (rvec, tvec); NaN behind
        the camera or beyond the lens's field of view."""
        R, _ = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))
        Xc = np.asarray(points, float).reshape(-1, 3) @ R.T + np.asarray(tvec, float).ravel()
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = Xc[:, :2] / z[:, None]
        if self.division is None:
            d = distort_normalized(xy, self.distortion)
        else:
            d = division_distort(xy, self.division)
        K = self.matrix
        uv = np.column_stack([K[0, 0] * d[:, 0] + K[0, 1] * d[:, 1] + K[0, 2], K[1, 1] * d[:, 1] + K[1, 2]])
        uv[~(z > 0)] = np.nan
        return uv

    def sample_rays(self, supersample):
        """Normalized rays of every sub-pixel sample, shape (H * s, W * s, 2) (pixel centres at whole
        pixel coordinates, OpenCV's convention; sample k of s at offset (k + 0.5) / s - 0.5)."""
        w, h = self.size
        s = int(supersample)
        off = (np.arange(s) + 0.5) / s - 0.5
        u = (np.arange(w)[:, None] + off[None, :]).ravel()
        v = (np.arange(h)[:, None] + off[None, :]).ravel()
        uu, vv = np.meshgrid(u, v)
        return self.normalized(np.column_stack([uu.ravel(), vv.ravel()])).reshape(h * s, w * s, 2)


_RAY_CACHE = {}


def _rays(lens, supersample):
    key = (lens.matrix.tobytes(), None if lens.distortion is None else tuple(lens.distortion), lens.division,
           lens.size, int(supersample))  # fmt: skip
    if key not in _RAY_CACHE:
        if len(_RAY_CACHE) > 4:
            _RAY_CACHE.clear()
        _RAY_CACHE[key] = lens.sample_rays(supersample)
    return _RAY_CACHE[key]


def render_board(lens, board, rvec, tvec, supersample=4, blur_px=0.5, noise=1.0, rng=None):
    """A grey image of `board` at pose (rvec, tvec) through `lens`.

    Parameters
    ----------
    lens : BoardLens
    board : odin_id.video.lens.Board
        Inner corner (i, j) at board point (i * square, j * square, 0) [mm].
    rvec, tvec : array_like, shape (3,)
        Board -> camera: ``X_cam = R(rvec) X_board + tvec`` [mm].
    supersample : int, default 4
        Samples per pixel along each axis (box-filtered).
    blur_px : float, default 0.5
        Gaussian blur sigma [px] (optics); 0: none.
    noise : float, default 1.0
        Gaussian noise sigma [grey levels]; 0: none.
    rng : numpy Generator, optional
        For the noise (default: seeded from the pose).

    Returns
    -------
    ndarray, shape (H, W), uint8
    """
    w, h = lens.size
    s = int(supersample)
    R, _ = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))
    t = np.asarray(tvec, float).ravel()
    img = np.full((h, w), _BACKGROUND)
    (u0, u1), (v0, v1) = _sheet_window(lens, board, rvec, tvec)
    if u1 > u0 and v1 > v0:
        rays = _rays(lens, s)[v0 * s : v1 * s, u0 * s : u1 * s]
        img[v0:v1, u0:u1] = (
            _board_samples(rays, board, R, t).reshape(v1 - v0, s, u1 - u0, s).mean(axis=(1, 3))
        )
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    if noise > 0:
        if rng is None:
            rng = np.random.default_rng(abs(hash((tuple(np.round(t, 6)), tuple(np.round(R.ravel(), 6))))))
        img = img + rng.normal(0.0, noise, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _board_samples(rays, board, R, t):
    """Grey level of each ray's board point: black or white squares, the white margin, the background."""
    n = R[:, 2]  # board normal in the camera frame; the board plane is n . X = n . t
    denom = rays[..., 0] * n[0] + rays[..., 1] * n[1] + n[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (n @ t) / denom
    X = rays * depth[..., None]  # camera x, y of the intersection (z = depth)
    dx, dy, dz = X[..., 0] - t[0], X[..., 1] - t[1], depth - t[2]
    bu = R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz  # board coordinates R^T (X - t) [mm]
    bv = R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz
    S = float(board.square_mm)
    with np.errstate(invalid="ignore"):
        iu, iv = np.floor(bu / S), np.floor(bv / S)
    squares = (iu >= -1) & (iu <= board.cols - 1) & (iv >= -1) & (iv <= board.rows - 1)
    paper = (iu >= -2) & (iu <= board.cols) & (iv >= -2) & (iv <= board.rows)
    black = squares & ((iu + iv) % 2 == 0)
    out = np.where(black, _BLACK, np.where(paper, _WHITE, _BACKGROUND))
    out[~(depth > 0)] = _BACKGROUND
    return out


def _sheet_outline(board, per_side=4):
    """Points along the edge of the board's sheet (squares and one-square margin), board frame [mm]."""
    S = board.square_mm
    u = np.linspace(-2 * S, (board.cols + 1) * S, per_side * (board.cols + 3))
    v = np.linspace(-2 * S, (board.rows + 1) * S, per_side * (board.rows + 3))
    edge = np.concatenate(
        [np.column_stack([u, np.full_like(u, v[0])]), np.column_stack([u, np.full_like(u, v[-1])]),
         np.column_stack([np.full_like(v, u[0]), v]), np.column_stack([np.full_like(v, u[-1]), v])]
    )  # fmt: skip
    return np.column_stack([edge, np.zeros(len(edge))])


def _sheet_window(lens, board, rvec, tvec, pad_px=3):
    """((u0, u1), (v0, v1)): the pixel window holding the board's sheet (the whole image when its outline
    does not project, e.g. beyond a fisheye's field of view). The sheet is convex and the lens maps its
    straight edges to curves bulging by less than the outline's sampling allows for in `pad_px`."""
    w, h = lens.size
    px = lens.project(_sheet_outline(board, per_side=8), rvec, tvec)
    if not np.all(np.isfinite(px)):
        return (0, w), (0, h)
    u0, v0 = np.floor(px.min(axis=0)).astype(int) - pad_px
    u1, v1 = np.ceil(px.max(axis=0)).astype(int) + pad_px + 1
    return (max(0, u0), min(w, u1)), (max(0, v0), min(h, v1))


def _pose_at(lens, board, u, v, distance_mm, tilt_x_deg, tilt_y_deg, roll_deg):
    """(rvec, tvec) of the board centred on the ray of pixel (u, v) at `distance_mm`, turned by the tilts
    about the camera's x and y axes and rolled about the board normal."""
    ray = lens.normalized([[u, v]])[0]
    d = np.array([ray[0], ray[1], 1.0])
    centre = d / np.linalg.norm(d) * distance_mm
    ax, ay, az = np.radians([tilt_x_deg, tilt_y_deg, roll_deg])
    Rx = cv2.Rodrigues(np.array([ax, 0.0, 0.0]))[0]
    Ry = cv2.Rodrigues(np.array([0.0, ay, 0.0]))[0]
    Rz = cv2.Rodrigues(np.array([0.0, 0.0, az]))[0]
    R = Ry @ Rx @ Rz
    mid = np.array([(board.cols - 1) / 2.0, (board.rows - 1) / 2.0, 0.0]) * board.square_mm
    t = centre - R @ mid
    return cv2.Rodrigues(R)[0].ravel(), t


def _fits(lens, board, rvec, tvec, margin_px):
    """True when the whole board sheet (squares and white margin) is inside the image by `margin_px`."""
    px = lens.project(_sheet_outline(board), rvec, tvec)
    w, h = lens.size
    return bool(
        np.all(np.isfinite(px))
        and px[:, 0].min() >= margin_px
        and px[:, 1].min() >= margin_px
        and px[:, 0].max() <= w - 1 - margin_px
        and px[:, 1].max() <= h - 1 - margin_px
    )


def _board_width_distance(lens, board, fraction):
    """Distance [mm] at which the board's width spans `fraction` of the image width (pinhole)."""
    return lens.matrix[0, 0] * (board.cols + 1) * board.square_mm / (fraction * lens.size[0])


def board_poses(lens, board, n, seed=0, max_tilt_deg=40.0, scale=(0.35, 0.7), margin_px=4.0):
    """`n` random board poses whose whole sheet is in view, spread over the sensor.

    The board centre is drawn uniformly over the image, its apparent width over `scale` (fraction of the
    image width), its tilts about the camera's x and y axes up to `max_tilt_deg`, its roll up to 15 deg;
    poses that leave the image are drawn again.

    Returns
    -------
    list of (rvec, tvec) [mm]
    """
    rng = np.random.default_rng(seed)
    w, h = lens.size
    out = []
    for _ in range(200 * n):
        if len(out) == n:
            break
        frac = rng.uniform(*scale)
        pose = _pose_at(
            lens,
            board,
            rng.uniform(0.1, 0.9) * (w - 1),
            rng.uniform(0.1, 0.9) * (h - 1),
            _board_width_distance(lens, board, frac),
            rng.uniform(-max_tilt_deg, max_tilt_deg),
            rng.uniform(-max_tilt_deg, max_tilt_deg),
            rng.uniform(-15.0, 15.0),
        )
        if _fits(lens, board, *pose, margin_px):
            out.append(pose)
    if len(out) < n:
        raise ValueError(f"only {len(out)} of {n} board poses fit in the image; make the board smaller")
    return out


def board_sweep(lens, board, n, max_tilt_deg=35.0, scale=0.45, margin_px=4.0):
    """`n` board poses of a smooth sweep: the centre follows a Lissajous path over the sensor while the
    board tilts back and forth, as a hand-held board in front of a fixed camera would. A pose that would
    leave the image is pulled towards the image centre (and away from the camera) until the sheet fits.

    Returns
    -------
    list of (rvec, tvec) [mm]
    """
    w, h = lens.size
    s = np.linspace(0.0, 1.0, int(n), endpoint=False)
    out = []
    for k, sk in enumerate(s):
        cu, cv = 0.5 + 0.36 * np.sin(2 * np.pi * sk), 0.5 + 0.36 * np.sin(2 * np.pi * 2 * sk + 0.5)
        tx = max_tilt_deg * np.sin(2 * np.pi * 3 * sk)
        ty = max_tilt_deg * np.cos(2 * np.pi * 2 * sk)
        dist = _board_width_distance(lens, board, scale * (1 + 0.25 * np.sin(2 * np.pi * 5 * sk)))
        for pull in np.linspace(1.0, 0.0, 11):
            pose = _pose_at(
                lens,
                board,
                (0.5 + pull * (cu - 0.5)) * (w - 1),
                (0.5 + pull * (cv - 0.5)) * (h - 1),
                dist * (1.0 + 1.5 * (1.0 - pull)),
                tx,
                ty,
                10.0 * np.sin(2 * np.pi * sk),
            )
            if _fits(lens, board, *pose, margin_px):
                break
        else:
            raise ValueError(f"board sweep pose {k} does not fit in the image; make the board smaller")
        out.append(pose)
    return out


def render_board_video(
    path, lens, board, seconds=3.0, fps=10.0, fourcc="FFV1", supersample=3, blur_px=0.5, noise=1.0, seed=0
):
    """Write a short video of `board` swept over the sensor (:func:`board_sweep`) through `lens`.

    Parameters
    ----------
    path : str or Path
        Output video (.mkv for FFV1, .mp4 for mp4v).
    lens : BoardLens
    board : odin_id.video.lens.Board
    seconds, fps : float
    fourcc : str, default "FFV1"
        OpenCV's codec (odin_id.video.frames.video_writer).
    supersample, blur_px, noise :
        As :func:`render_board`.
    seed : int
        Noise seed.

    Returns
    -------
    list of (rvec, tvec)
        The pose of each frame.
    """
    n = max(1, int(round(seconds * fps)))
    poses = board_sweep(lens, board, n)
    rng = np.random.default_rng(seed)
    wr = video_writer(path, float(fps), lens.size, fourcc)
    try:
        for rvec, tvec in poses:
            img = render_board(lens, board, rvec, tvec, supersample, blur_px, noise, rng)
            wr.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    finally:
        wr.release()
    return poses
