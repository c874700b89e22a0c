"""The camera's pose from the calibration markings, when its intrinsics are known.

The markings lie on the water surface, the plane z = 0 of the pool frame (x along the length, y along the
width, z down: right-handed), so with a known camera matrix and distortion their pixels fix the camera's
rotation and centre (a planar perspective-n-point problem). The standard call::

    pose = estimate_pose(pixels, pool_xy, matrix, distortion)   # >= 4 markings
    pose.position_m, pose.sd_m          # (x, y, height above the water) [m] and its 1-sd uncertainty
    pose.camera                         # the CameraModel (odin_id.video.calibration) of the estimate

Steps: the pixels are undistorted (both lens models, :func:`odin_id.video.calibration.undistort_pixels`);
``cv2.solvePnPGeneric`` with IPPE gives the (up to two) planar solutions; the physical one (camera above the
water, every marking in front of it) with the smaller error is refined by ``cv2.solvePnPRefineLM`` (on the
raw pixels through the standard model's distortion; on the undistorted pixels for the fisheye model, which
OpenCV's refinement does not know). Its covariance is ``s^2 (J^T J)^-1`` with J the Jacobian of the raw
pixels (projected through :func:`odin_id.video.calibration.project_points`) with respect to the rotation
vector and the camera centre, and s the residual scale ``sqrt(RSS / (2 n - 6))`` but at least
`noise_floor_px` (0.5 px: markings are not located better than that, and a few points can fit by chance).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from odin_id.lensfile import distortion_model
from odin_id.video.calibration import CameraModel, project_points, undistort_pixels

__all__ = ["CameraPose", "estimate_pose", "compare_position"]

NOISE_FLOOR_PX = 0.5
"""Smallest pixel noise [px] the pose covariance assumes."""


@dataclass(frozen=True)
class CameraPose:
    """A camera pose estimated from surface markings.

    Attributes
    ----------
    position_m : ndarray, shape (3,)
        Pool x, y [m] and height above the water [m] (the convention of
        :class:`odin_id.video.calibration.CameraModel`: centre ``(x, y, -height)``).
    covariance_m2 : ndarray, shape (3, 3)
        Covariance of `position_m` [m^2].
    rotation : ndarray, shape (3, 3)
        Rotation pool -> camera (``X_cam = rotation @ (X_pool - centre)``).
    rmse_px : float
        RMS reprojection error of the markings [px] (raw pixels).
    residuals_px : ndarray, shape (n,)
        Reprojection error of each marking [px].
    noise_px : float
        The pixel noise the covariance assumes: the residual scale, at least the floor [px].
    camera : CameraModel
        The estimated camera (intrinsics as given).
    """

    position_m: np.ndarray
    covariance_m2: np.ndarray
    rotation: np.ndarray
    rmse_px: float
    residuals_px: np.ndarray
    noise_px: float
    camera: CameraModel

    @property
    def sd_m(self):
        """1-sd uncertainty of x, y and height [m], shape (3,)."""
        return np.sqrt(np.clip(np.diag(self.covariance_m2), 0.0, None))

    @property
    def sd_max_m(self):
        """1-sd uncertainty along the worst direction [m] (largest eigenvalue of the covariance)."""
        return float(np.sqrt(max(np.linalg.eigvalsh(self.covariance_m2).max(), 0.0)))


def _camera(rvec, centre, K, D, size):
    R, _ = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))
    return CameraModel(K, D, (centre[0], centre[1], -centre[2]), R, size)


def _centre(rvec, tvec):
    R, _ = cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))
    return -R.T @ np.asarray(tvec, float).ravel()


def _physical(rvec, tvec, obj):
    """Camera above the water (centre z < 0, z down) and every marking in front of it."""
    R, _ = cv2.Rodrigues(rvec)
    zc = (obj @ R.T + np.asarray(tvec).ravel())[:, 2]
    return _centre(rvec, tvec)[2] < 0 and bool(np.all(zc > 0))


def estimate_pose(pixels, pool_xy, matrix, distortion=None, size=None, noise_floor_px=NOISE_FLOOR_PX):
    """Camera position and rotation from surface markings with known intrinsics.

    Parameters
    ----------
    pixels : array_like, shape (n, 2)
        Raw (distorted) pixels of the markings [px], n >= 4, not all on a line.
    pool_xy : array_like, shape (n, 2)
        Their pool (x, y) on the water surface [m].
    matrix : array_like, shape (3, 3)
        Camera matrix [px].
    distortion : sequence of 5 or 4 float, or None
        Standard k1, k2, p1, p2, k3 or fisheye k1..k4; None: no distortion.
    size : (int, int), optional
        Image (width, height) [px] of the returned camera; default twice the principal point.
    noise_floor_px : float, default 0.5
        Smallest pixel noise the covariance assumes [px].

    Returns
    -------
    CameraPose

    Raises
    ------
    ValueError
        Fewer than 4 points, non-matching shapes, or no pose with the camera above the water (e.g. the
        pool coordinates are mirrored: x and y swapped make a left-handed frame).
    """
    px = np.asarray(pixels, float).reshape(-1, 2)
    pool = np.asarray(pool_xy, float).reshape(-1, 2)
    if px.shape != pool.shape:
        raise ValueError(f"`pixels` and `pool_xy` must have the same shape, got {px.shape} and {pool.shape}")
    n = len(px)
    if n < 4:
        raise ValueError(f"a camera pose needs at least 4 markings, got {n}")
    K = np.asarray(matrix, float)
    D = np.zeros(5) if distortion is None else np.asarray(distortion, float).ravel()
    fisheye = distortion_model(D) == "fisheye"
    if size is None:
        size = (int(round(2 * K[0, 2] + 1)), int(round(2 * K[1, 2] + 1)))
    obj = np.column_stack([pool, np.zeros(n)])
    und = undistort_pixels(px, K, D)
    _, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        obj.reshape(-1, 1, 3), und.reshape(-1, 1, 2), K, None, flags=cv2.SOLVEPNP_IPPE
    )
    best = None
    for rv, tv in zip(rvecs, tvecs):
        if not _physical(rv, tv, obj):
            continue
        if fisheye:
            rv, tv = cv2.solvePnPRefineLM(obj, und, K, None, rv.copy(), tv.copy())
        else:
            rv, tv = cv2.solvePnPRefineLM(obj, px, K, D, rv.copy(), tv.copy())
        if not _physical(rv, tv, obj):
            continue
        cam = _camera(rv.ravel(), _centre(rv, tv), K, D, size)
        res = np.linalg.norm(project_points(obj, cam) - px, axis=1)
        if best is None or np.sum(res**2) < np.sum(best[2] ** 2):
            best = (rv.ravel(), _centre(rv, tv), res)
    if best is None:
        raise ValueError(
            "no camera pose above the water fits the markings (check that pixels and pool points are "
            "listed in the same order, and that pool x runs along the length and y along the width)"
        )
    rvec, centre, res = best
    J = _jacobian(np.r_[rvec, centre], obj, K, D, size)
    dof = max(2 * n - 6, 1)
    noise = max(float(np.sqrt(np.sum(res**2) / dof)), float(noise_floor_px))
    try:
        cov = noise**2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((6, 6), np.inf)
    flip = np.diag([1.0, 1.0, -1.0])  # centre z -> height
    cam = _camera(rvec, centre, K, D, size)
    return CameraPose(
        position_m=cam.position_m.copy(),
        covariance_m2=flip @ cov[3:, 3:] @ flip,
        rotation=cam.rotation.copy(),
        rmse_px=float(np.sqrt(np.mean(res**2))),
        residuals_px=res,
        noise_px=noise,
        camera=cam,
    )


def _jacobian(p, obj, K, D, size, step=(1e-6, 1e-5)):
    """d(raw pixels, 2 n) / d(rotation vector, centre) by central differences, shape (2 n, 6)."""
    cols = []
    for k in range(6):
        h = step[0] if k < 3 else step[1]
        e = np.zeros(6)
        e[k] = h
        hi = project_points(obj, _camera(p[:3] + e[:3], p[3:] + e[3:], K, D, size))
        lo = project_points(obj, _camera(p[:3] - e[:3], p[3:] - e[3:], K, D, size))
        cols.append(((hi - lo) / (2 * h)).ravel())
    return np.column_stack(cols)


def compare_position(pose, given_m):
    """The disagreement of a given camera position with an estimated pose.

    Parameters
    ----------
    pose : CameraPose
    given_m : sequence of 3 float
        The given (x, y, height above the water) [m].

    Returns
    -------
    dict: ``difference_m`` (given - estimated, x, y, height), ``distance_m`` (its length) and ``sigma``
    (the distance in units of the estimate's 1-sd along it).
    """
    d = np.asarray(given_m, float).ravel() - pose.position_m
    dist = float(np.linalg.norm(d))
    sd_along = float(np.sqrt(d @ pose.covariance_m2 @ d)) / dist if dist > 0 else 0.0
    return {
        "difference_m": [float(v) for v in d],
        "distance_m": dist,
        "sigma": dist / sd_along if sd_along > 0 else float("inf"),
    }
