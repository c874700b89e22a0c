"""The calibrate stage: a run's surface markings -> ``[camera] points`` of its experiment.toml.

The standard calls::

    run = read_calibration_run("RUN")                  # video, pool, intrinsics, the points so far
    image = background_image(run.video_path)           # the pool without the vehicle (BGR)
    table = evaluate_points(px, pool_xy, run.matrix, run.distortion)   # residuals [px], [cm], leave-one-out
    print(table.format())
    pixels, pool_xy = read_points_csv("points.csv")    # u_px, v_px, x_m, y_m
    save_camera_points("RUN", pixels, pool_xy)         # experiment.toml, after RUN/derived/experiment.toml.bak

experiment.toml is the user's description of the run: this is the one stage that edits it, and only its
``[camera] points`` (tomlkit keeps every other key, the layout and the comments). The video and the logs are
only read. The picking page is :mod:`odin_id.stages.calibrate_page`.
"""

from __future__ import annotations

import csv
import math
import shutil
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from odin_id.fileio import atomic_path, atomic_write_text
from odin_id.runs import EXPERIMENT_FILE, PoolGeometry, derived_dir, read_experiment
from odin_id.video.calibration import (
    fit_surface_homography,
    leave_one_out_surface_errors,
    pixels_to_surface,
)
from odin_id.video.frames import probe_video, sample_frames

__all__ = [
    "BACKUP_FILE",
    "POINTS_COLUMNS",
    "CalibrationRun",
    "PointResiduals",
    "background_image",
    "evaluate_points",
    "read_calibration_run",
    "read_points_csv",
    "save_camera_points",
]

BACKUP_FILE = "experiment.toml.bak"
"""The copy of experiment.toml in RUN/derived/ made before each save."""

POINTS_COLUMNS = ("u_px", "v_px", "x_m", "y_m")
"""Columns of the points file of ``odin calibrate RUN --points points.csv``."""


@dataclass(frozen=True)
class CalibrationRun:
    """What the calibration of a run reads from its folder.

    Attributes
    ----------
    run_dir, experiment_path, video_path : Path
    pool : odin_id.runs.PoolGeometry
    matrix, distortion : ndarray or None
        The run's intrinsics (``[camera] lens`` or ``matrix`` / ``distortion``), None when not given.
    points_pixel, points_pool : ndarray, shape (n, 2)
        The ``[camera] points`` so far (n = 0 when there are none).
    """

    run_dir: Path
    experiment_path: Path
    video_path: Path
    pool: PoolGeometry
    matrix: np.ndarray = None
    distortion: np.ndarray = None
    points_pixel: np.ndarray = None
    points_pool: np.ndarray = None


def read_calibration_run(run_dir):
    """The video, the pool, the intrinsics and the points so far of a run folder.

    A run to be calibrated may have no ``[camera] points`` yet (or fewer than the tracker needs, or no
    ``position_m``): everything else is validated as :func:`odin_id.runs.read_experiment` does.

    Raises
    ------
    ValueError
        Naming the file and key (no [video] section, missing [pool], a bad lens, ...).
    """
    exp = read_experiment(run_dir, calibrated=False)
    if exp.video_path is None:
        raise ValueError(f"{exp.experiment_path}: no [video] section: there is nothing to calibrate on")
    cam = exp.camera
    return CalibrationRun(
        exp.run_dir,
        exp.experiment_path,
        exp.video_path,
        exp.pool,
        cam.matrix,
        cam.distortion,
        np.asarray(cam.points_pixel, float).reshape(-1, 2),
        np.asarray(cam.points_pool, float).reshape(-1, 2),
    )


def background_image(video_path, samples=31):
    """The pool without the vehicle: the per-pixel, per-channel median of frames sampled evenly across the
    video (:func:`odin_id.video.frames.sample_frames`, the samples of the tracker's background).

    A vehicle that moves is in each pixel in fewer than half of the samples and disappears; one resting
    in the same place for more than half the video stays in the image.

    Parameters
    ----------
    video_path : str or Path
    samples : int, default 31

    Returns
    -------
    ndarray, shape (H, W, 3), uint8: BGR.
    """
    import cv2

    from odin_id.video._kernels import stack_median

    info = probe_video(video_path, fps_fallback=30.0)
    frames, _ = sample_frames(video_path, info.frame_count if info.frame_count > 0 else 10**6, samples)
    if len(frames) < 1:
        raise ValueError(f"video file {str(video_path)!r}: no frame could be decoded for the background")
    bgr = np.stack([_bgr(f, cv2) for f in frames])
    if len(bgr) < 3:
        return bgr[0]
    return np.stack(
        [np.clip(np.rint(stack_median(np.ascontiguousarray(bgr[..., c]))), 0, 255) for c in range(3)],
        axis=-1,
    ).astype(np.uint8)


def _bgr(frame, cv2):
    """BGR (H, W, 3) uint8 of a decoded frame (YUVFrame: 4:2:0 through OpenCV, other chroma as grey)."""
    if isinstance(frame, np.ndarray):
        return frame if frame.ndim == 3 else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    y, u, v = frame.planes()
    h, w = y.shape
    if h % 2 == 0 and w % 2 == 0 and u.shape == (h // 2, w // 2) and v.shape == u.shape:
        buf = np.concatenate([y.reshape(-1), u.reshape(-1), v.reshape(-1)]).reshape(h * 3 // 2, w)
        return cv2.cvtColor(buf, cv2.COLOR_YUV2BGR_I420)
    return cv2.cvtColor(frame.gray(), cv2.COLOR_GRAY2BGR)


@dataclass(frozen=True)
class PointResiduals:
    """How well each correspondence fits the surface homography of all of them, and of all but it.

    Attributes
    ----------
    pixels, pool_xy : ndarray, shape (n, 2)
        The points [px], [m].
    residual_px : ndarray, shape (n,)
        Reprojection error (pool point through the homography -> undistorted pixel, minus the undistorted
        pixel) [px]; NaN when there is no fit.
    residual_cm : ndarray, shape (n,)
        The pixel mapped to the water surface minus its pool point, its length [cm].
    loo_cm : ndarray, shape (n,)
        The same with the homography fitted without the point
        (:func:`odin_id.video.calibration.leave_one_out_surface_errors`) [cm]; NaN below 5 points.
    inliers : ndarray of bool, shape (n,)
        RANSAC inliers of the fit (3 px threshold): the tracker uses only these.
    rmse_px, rmse_cm, loo_rmse_cm : float
        RMS of the inliers' residuals, and of all the leave-one-out errors (NaN when not available).
    message : str
        "" when the points fit, else why there is no homography (too few, collinear, ...).
    """

    pixels: np.ndarray
    pool_xy: np.ndarray
    residual_px: np.ndarray
    residual_cm: np.ndarray
    loo_cm: np.ndarray
    inliers: np.ndarray
    rmse_px: float
    rmse_cm: float
    loo_rmse_cm: float
    message: str = ""

    @property
    def fitted(self):
        return not self.message

    def to_dict(self):
        """The table as JSON-ready lists (NaN as None)."""

        def num(v):
            v = float(v)
            return v if math.isfinite(v) else None

        return {
            "fitted": self.fitted,
            "message": self.message,
            "rmse_px": num(self.rmse_px),
            "rmse_cm": num(self.rmse_cm),
            "loo_rmse_cm": num(self.loo_rmse_cm),
            "points": [
                {
                    "residual_px": num(self.residual_px[i]),
                    "residual_cm": num(self.residual_cm[i]),
                    "loo_cm": num(self.loo_cm[i]),
                    "inlier": bool(self.inliers[i]),
                }
                for i in range(len(self.pixels))
            ],
        }

    def format(self):
        """The residual table as text (one line per point, then the totals)."""

        def f(v, d=2):
            return "-" if not np.isfinite(v) else f"{v:.{d}f}"

        lines = [
            f"{'#':>3} {'u_px':>9} {'v_px':>9} {'x_m':>9} {'y_m':>9} {'res_px':>7} {'res_cm':>7} "
            f"{'loo_cm':>7}  inlier"
        ]
        for i, ((u, v), (x, y)) in enumerate(zip(self.pixels, self.pool_xy)):
            lines.append(
                f"{i + 1:>3} {u:>9.2f} {v:>9.2f} {x:>9.3f} {y:>9.3f} {f(self.residual_px[i]):>7} "
                f"{f(self.residual_cm[i]):>7} {f(self.loo_cm[i]):>7}  {'yes' if self.inliers[i] else 'NO'}"
            )
        if self.fitted:
            lines.append(
                f"{int(self.inliers.sum())}/{len(self.pixels)} inliers: RMSE {f(self.rmse_px)} px, "
                f"{f(self.rmse_cm)} cm on the surface; leave-one-out RMSE {f(self.loo_rmse_cm)} cm"
                + ("" if len(self.pixels) >= 5 else " (needs >= 5 points)")
            )
        else:
            lines.append(f"no fit: {self.message}")
        return "\n".join(lines)


def evaluate_points(pixels, pool_xy, matrix=None, distortion=None):
    """The residual table of a set of pixel <-> pool correspondences.

    Parameters
    ----------
    pixels : array_like, shape (n, 2)
        Raw pixels of surface markings [px].
    pool_xy : array_like, shape (n, 2)
        Their pool (x, y) [m].
    matrix, distortion : optional
        The run's intrinsics (the pixels are undistorted first, as the tracker does).

    Returns
    -------
    PointResiduals
        Without a fit (``message`` set) when the points cannot give one: NaN residuals.
    """
    px = np.asarray(pixels, float).reshape(-1, 2)
    pool = np.asarray(pool_xy, float).reshape(-1, 2)
    if px.shape != pool.shape:
        raise ValueError(f"`pixels` and `pool_xy` must have the same shape, got {px.shape} and {pool.shape}")
    n = len(px)
    nan = np.full(n, np.nan)
    try:
        hom = fit_surface_homography(px, pool, matrix, distortion)
    except ValueError as exc:
        return PointResiduals(px, pool, nan, nan, nan, np.zeros(n, bool), np.nan, np.nan, np.nan, str(exc))
    res_cm = 100.0 * np.hypot(*(pixels_to_surface(px, hom, matrix, distortion) - pool).T)
    loo = nan
    if n >= 5:
        loo = 100.0 * np.hypot(*leave_one_out_surface_errors(px, pool, matrix, distortion).T)
    inl = hom.inliers
    fin = np.isfinite(loo)
    return PointResiduals(
        px,
        pool,
        np.asarray(hom.residuals_px, float),
        res_cm,
        loo,
        inl,
        float(hom.rmse_px),
        float(np.sqrt(np.mean(res_cm[inl] ** 2))),
        float(np.sqrt(np.mean(loo[fin] ** 2))) if fin.any() else np.nan,
    )


def read_points_csv(path):
    """The correspondences of a points file (columns u_px, v_px, x_m, y_m; others ignored).

    A UTF-8 byte-order mark, CRLF line ends, blank lines and lines starting with ``#`` are allowed.

    Returns
    -------
    pixels, pool_xy : ndarray, shape (n, 2)

    Raises
    ------
    ValueError
        Naming the file, and the row (the file's line number) and column of a bad value.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ValueError(f"points file {str(path)!r} not found") from None
    except UnicodeDecodeError:
        raise ValueError(f"points file {str(path)!r} is not UTF-8 text") from None
    lines = [
        (i + 1, s) for i, s in enumerate(text.splitlines()) if s.strip() and not s.lstrip().startswith("#")
    ]
    if not lines:
        raise ValueError(f"points file {str(path)!r} is empty (expected columns {', '.join(POINTS_COLUMNS)})")
    rows = list(csv.reader([s for _, s in lines]))
    header = [h.strip() for h in rows[0]]
    missing = [c for c in POINTS_COLUMNS if c not in header]
    if missing:
        raise ValueError(
            f"points file {str(path)!r}: missing column(s) {', '.join(missing)} in the header "
            f"(line {lines[0][0]}: {lines[0][1].strip()!r}); expected {', '.join(POINTS_COLUMNS)}"
        )
    col = {c: header.index(c) for c in POINTS_COLUMNS}
    out = []
    for (lineno, _), row in zip(lines[1:], rows[1:]):
        vals = []
        for c in POINTS_COLUMNS:
            if col[c] >= len(row):
                raise ValueError(f"points file {str(path)!r}, line {lineno}: no value in column `{c}`")
            s = row[col[c]].strip()
            try:
                v = float(s)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise ValueError(
                    f"points file {str(path)!r}, line {lineno}, column `{c}`: expected a finite number, got {s!r}"
                )
            vals.append(v)
        out.append(vals)
    if len(out) < 4:
        raise ValueError(f"points file {str(path)!r}: needs at least 4 points, got {len(out)}")
    a = np.array(out, float)
    return a[:, :2], a[:, 2:]


def save_camera_points(run_dir, pixels, pool_xy):
    """Replace ``[camera] points`` of RUN/experiment.toml, keeping everything else of the file.

    The old file is first copied to RUN/derived/experiment.toml.bak (:data:`BACKUP_FILE`, replaced at each
    save); the new one is written atomically. The document is edited with tomlkit, so the other keys, their
    order and the user's comments stay as they were; a missing [camera] table is added. The points must
    give a surface homography (:func:`odin_id.video.calibration.fit_surface_homography`).

    Parameters
    ----------
    run_dir : str or Path
    pixels : array_like, shape (n, 2)
        Raw pixels [px], n >= 4.
    pool_xy : array_like, shape (n, 2)
        Pool (x, y) on the surface [m].

    Returns
    -------
    experiment_path, backup_path : Path
    """
    import tomlkit

    run_dir = Path(run_dir)
    path = run_dir / EXPERIMENT_FILE
    px = np.asarray(pixels, float).reshape(-1, 2)
    pool = np.asarray(pool_xy, float).reshape(-1, 2)
    if px.shape != pool.shape:
        raise ValueError(f"`pixels` and `pool_xy` must have the same shape, got {px.shape} and {pool.shape}")
    try:
        fit_surface_homography(px, pool)
    except ValueError as exc:
        raise ValueError(f"{path}: not saved: the points give no surface homography: {exc}") from None
    try:
        old_bytes = path.read_bytes()
    except FileNotFoundError:
        raise ValueError(
            f"{path} not found: a run folder needs an {EXPERIMENT_FILE} (docs/formats.md)"
        ) from None
    old_text = old_bytes.decode("utf-8")
    try:
        doc = tomlkit.parse(old_text)
        old = tomllib.loads(old_text)
    except (tomllib.TOMLDecodeError, tomlkit.exceptions.ParseError) as exc:
        raise ValueError(f"{path} is not valid TOML: {exc}") from None
    arr = tomlkit.array()
    for (u, v), (x, y) in zip(px, pool):
        t = tomlkit.inline_table()
        t.update(
            {
                "pixel": [round(float(u), 3), round(float(v), 3)],
                "pool": [round(float(x), 4), round(float(y), 4)],
            }
        )
        arr.append(t)
    arr.multiline(True)
    if "camera" not in doc:
        doc.add("camera", tomlkit.table())
    doc["camera"]["points"] = arr
    new_text = tomlkit.dumps(doc)
    _check_only_points_changed(old, tomllib.loads(new_text), path)
    backup = derived_dir(run_dir) / BACKUP_FILE
    with atomic_path(backup) as tmp:
        shutil.copyfile(path, tmp)
        shutil.copymode(path, tmp)
    atomic_write_text(path, new_text)
    return path, backup


def _check_only_points_changed(old, new, path):
    """The edited document must equal the old one but for camera.points (a tomlkit edit gone wrong must not
    reach the user's file)."""
    a, b = dict(old), dict(new)
    ca, cb = dict(a.pop("camera", {})), dict(b.pop("camera", {}))
    ca.pop("points", None)
    cb.pop("points", None)
    if a != b or ca != cb:
        raise RuntimeError(f"{path}: not saved: editing [camera] points would have changed other keys")
