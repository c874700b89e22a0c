"""Camera geometry of the overhead pool view: the ONE module the renderer and the tracker share.

Pool frame (docs/formats.md): origin at a pool corner on the water surface, x along the pool length,
y along its width, z DOWN (depth). The water surface is the plane z = 0. A camera is described by its
position ``(x, y, height above the water)`` [m]; its centre in the pool frame is ``(x, y, -height)``.

The standard calls (tracker side: pixels -> pool)::

    hom = fit_surface_homography(pixels, pool_xy, matrix, distortion)   # >= 4 surface markings
    hom.rmse_px, hom.max_px                                             # reprojection residuals
    sxy = pixels_to_surface(px, hom, matrix, distortion)                # (n, 2) on the surface
    xy = refract_to_depth(sxy, camera_position, depth_m)                # (n, 2) at the vehicle's depth

and (renderer side: pool -> pixels)::

    cam = overhead_camera((12.5, 8.0, 10.0), size=(1280, 720), focal_px=384, tilt_deg=(3.0, 0.5))
    px = project_underwater_points(xyz, cam)           # where an underwater point appears
    px = project_surface_points(xy, cam)               # points on the water surface (markings)
    sxy = surface_points_from_pixels(px, cam)          # exact inverse of project_surface_points

Refraction: the flat surface bends a camera ray by Snell's law, ``sin(a_air) = n sin(a_water)``
(n = 1.333 for water). The ray stays in the vertical plane through the camera centre, so a point
at depth d whose image ray crosses the surface at horizontal distance r from the point below the
camera lies at horizontal distance ``r + d tan(a_water)``. :func:`refract_to_depth` follows that ray
down; :func:`surface_crossing` solves the inverse one-dimensional equation for r.

Distortion follows one of OpenCV's two lens models (:data:`DISTORTION_MODELS`), told apart by the number
of coefficients: ``standard`` has five (k1, k2, p1, p2, k3: ``cv2.calibrateCamera``), ``fisheye`` four
(k1..k4 of ``cv2.fisheye``, an equidistant lens). Pixels in ``points`` / videos are raw (distorted);
:func:`undistort_pixels` returns ideal pinhole pixels (same camera matrix).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from odin_id.lensfile import DISTORTION_MODELS, distortion_model

__all__ = [
    "DISTORTION_MODELS",
    "distortion_model",
    "CameraModel",
    "SurfaceHomography",
    "N_WATER",
    "overhead_camera",
    "project_points",
    "project_surface_points",
    "surface_points_from_pixels",
    "undistort_pixels",
    "distort_pixels",
    "distort_normalized",
    "fit_surface_homography",
    "surface_orientation",
    "refine_marking_pixels",
    "leave_one_out_surface_errors",
    "pixels_to_surface",
    "refract_to_depth",
    "refracted_directions",
    "surface_crossing",
    "project_underwater_points",
]

N_WATER = 1.333
"""Refractive index of pool water (relative to air) used by default."""

# cv2.undistortPoints runs 5 fixed iterations by default: too few for a wide lens at the corners.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)


@dataclass(frozen=True)
class CameraModel:
    """A calibrated camera looking at the pool.

    Attributes
    ----------
    matrix : ndarray, shape (3, 3)
        Intrinsic matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] [px].
    distortion : ndarray, shape (5,) or (4,)
        OpenCV distortion coefficients: standard k1, k2, p1, p2, k3, or fisheye k1..k4.
    position_m : ndarray, shape (3,)
        Camera centre: pool x, y [m] and height above the water surface [m] (> 0).
    rotation : ndarray, shape (3, 3)
        Rotation pool -> camera: ``X_cam = rotation @ (X_pool - centre)``; camera axes are OpenCV's
        (x right, y down in the image, z along the optical axis).
    size : tuple of int
        Image (width, height) [px].
    """

    matrix: np.ndarray
    distortion: np.ndarray
    position_m: np.ndarray
    rotation: np.ndarray
    size: tuple

    def __post_init__(self):
        K = np.array(self.matrix, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(
                f"camera `matrix` must be a finite 3x3 intrinsic matrix with fx, fy > 0, got {K}"
            )
        D = np.array(self.distortion, dtype=float).ravel()
        distortion_model(D)
        P = _position(self.position_m).copy()
        R = np.array(self.rotation, dtype=float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise ValueError("camera `rotation` must be a proper 3x3 rotation matrix")
        size = tuple(int(s) for s in self.size)
        if len(size) != 2 or min(size) < 8:
            raise ValueError(f"camera `size` must be (width, height) in pixels, got {self.size}")
        for name, v in (("matrix", K), ("distortion", D), ("position_m", P), ("rotation", R)):
            v.setflags(write=False)
            object.__setattr__(self, name, v)
        object.__setattr__(self, "size", size)

    @property
    def centre(self):
        """Camera centre in the pool frame (x, y, z = -height) [m], shape (3,)."""
        return np.array([self.position_m[0], self.position_m[1], -self.position_m[2]])

    @property
    def rvec_tvec(self):
        """OpenCV (rvec, tvec) of the pool -> camera transform."""
        rvec, _ = cv2.Rodrigues(np.ascontiguousarray(self.rotation))
        return rvec.ravel(), -self.rotation @ self.centre


@dataclass(frozen=True)
class SurfaceHomography:
    """Homography from undistorted pixels to pool (x, y) on the water surface.

    Attributes
    ----------
    H : ndarray, shape (3, 3)
        ``[x, y, 1] ~ H @ [u, v, 1]`` with (u, v) undistorted pixels and (x, y) pool metres.
    rmse_px, max_px : float
        RMS and largest reprojection error of the inlier correspondences [px] (pool -> pixel).
    inliers : ndarray of bool, shape (n,)
        RANSAC inlier flag of each correspondence.
    n_points : int
        Number of correspondences given.
    residuals_px : ndarray, shape (n,)
        Reprojection error of every correspondence [px] (outliers included).
    snapped : dict or None
        When the points were snapped to the markings in the video
        (:func:`odin_id.video.geometry.snap_markings`): how many, the RMSE of the clicked points [px] and the
        largest shift [px].
    """

    H: np.ndarray
    rmse_px: float
    max_px: float
    inliers: np.ndarray
    n_points: int
    residuals_px: np.ndarray = None
    snapped: dict = None


def _position(position_m):
    P = np.asarray(position_m, dtype=float).ravel()
    if P.size != 3 or not np.all(np.isfinite(P)):
        raise ValueError(f"camera position must be 3 finite numbers (x, y, height above water) [m], got {P}")
    if P[2] <= 0:
        raise ValueError(f"camera height above the water must be > 0 m, got {P[2]}")
    return P


def _points(a, ncol, name):
    a = np.asarray(a, dtype=float)
    if a.ndim == 1 and a.size == ncol:
        a = a[None]
    if a.ndim < 1 or a.shape[-1] != ncol:
        raise ValueError(f"`{name}` must have shape (n, {ncol}), got {a.shape}")
    return a


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def overhead_camera(
    position_m,
    size=(1280, 720),
    focal_px=None,
    tilt_deg=(0.0, 0.0),
    yaw_deg=0.0,
    distortion=(0.0, 0.0, 0.0, 0.0, 0.0),
    principal_px=None,
):
    """A camera looking down at the pool, image x along pool x and image y along pool y at zero tilt.

    Parameters
    ----------
    position_m : sequence of 3 float
        Pool x, y [m] and height above the water [m].
    size : (int, int), default (1280, 720)
        Image width and height [px].
    focal_px : float, optional
        Focal length fx = fy [px]; default 0.30 * width (sees a 25 x 16 m pool and a 1 m deck from 10 m
        with the default synthetic lens).
    tilt_deg : (float, float), default (0, 0)
        Rotation of the optical axis away from nadir about the camera's y axis (tilts the view
        along pool x) and then about its x axis (along pool y) [deg].
    yaw_deg : float, default 0
        Rotation of the image about the vertical [deg].
    distortion : sequence of 5 or 4 float, default zeros
        OpenCV standard k1, k2, p1, p2, k3, or fisheye k1..k4 (:data:`DISTORTION_MODELS`).
    principal_px : (float, float), optional
        Principal point [px]; default the image centre.
    """
    w, h = (int(s) for s in size)
    f = 0.30 * w if focal_px is None else float(focal_px)
    cx, cy = ((w - 1) / 2.0, (h - 1) / 2.0) if principal_px is None else principal_px
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    ty, tx = np.radians(tilt_deg[0]), np.radians(tilt_deg[1])
    # camera -> pool: nadir axes (identity), then yaw about the vertical, then the tilts
    R_cam_to_pool = _rot_z(np.radians(yaw_deg)) @ _rot_y(ty) @ _rot_x(tx)
    return CameraModel(
        K, np.asarray(distortion, float), np.asarray(position_m, float), R_cam_to_pool.T, (w, h)
    )


def distort_normalized(xy, distortion):
    """Apply OpenCV's lens distortion to normalized pinhole coordinates (x/z, y/z).

    Parameters
    ----------
    xy : array_like, shape (n, 2)
    distortion : sequence of 5 float (standard: k1, k2, p1, p2, k3) or 4 (fisheye: k1..k4)
        Fisheye: the image radius is ``theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``
        for a ray at angle ``theta = atan(r)`` from the optical axis (OpenCV's fisheye model).
    """
    xy = _points(xy, 2, "xy")
    D = np.asarray(distortion, float).ravel()
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    if distortion_model(D) == "fisheye":
        r = np.sqrt(r2)
        th = np.arctan(r)
        t2 = th * th
        th_d = th * (1 + t2 * (D[0] + t2 * (D[1] + t2 * (D[2] + t2 * D[3]))))
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(r > 1e-12, th_d / np.where(r > 1e-12, r, 1.0), 1.0)
        return np.stack([x * scale, y * scale], axis=-1)
    k1, k2, p1, p2, k3 = D
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def project_points(xyz, camera):
    """Distorted pixels of pool-frame points seen directly (through air, no refraction).

    Parameters
    ----------
    xyz : array_like, shape (n, 3)
        Pool-frame points [m] (z down).
    camera : CameraModel

    Returns
    -------
    ndarray, shape (n, 2): (u, v) [px]; NaN for points behind the camera.
    """
    xyz = _points(xyz, 3, "xyz")
    shape = xyz.shape[:-1]
    P = xyz.reshape(-1, 3)
    Xc = (P - camera.centre) @ camera.rotation.T
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        n = Xc[:, :2] / z[:, None]
    uv = _normalized_to_pixels(distort_normalized(n, camera.distortion), camera.matrix)
    uv[z <= 0] = np.nan
    return uv.reshape(shape + (2,))


def _normalized_to_pixels(d, K):
    """Pixels of normalized coordinates (n, 2) through the camera matrix K (skew included)."""
    return np.column_stack([K[0, 0] * d[:, 0] + K[0, 1] * d[:, 1] + K[0, 2], K[1, 1] * d[:, 1] + K[1, 2]])


def project_surface_points(xy, camera):
    """Distorted pixels of points on the water surface (z = 0).

    Parameters
    ----------
    xy : array_like, shape (n, 2)
        Pool (x, y) [m] on the surface.
    camera : CameraModel

    Returns
    -------
    ndarray, shape (n, 2) [px].
    """
    xy = _points(xy, 2, "xy")
    return project_points(np.concatenate([xy, np.zeros(xy.shape[:-1] + (1,))], axis=-1), camera)


def undistort_pixels(px, matrix, distortion):
    """Ideal (undistorted) pixel coordinates of raw pixels, same camera matrix.

    Uses ``cv2.undistortPoints(..., P=matrix)`` iterated to convergence (OpenCV's default of five
    iterations leaves errors near the corners of a wide lens).

    Parameters
    ----------
    px : array_like, shape (n, 2)
        Raw (distorted) pixels [px].
    matrix : array_like, shape (3, 3)
    distortion : sequence of 5 or 4 float (:data:`DISTORTION_MODELS`), or None (no distortion)
    """
    px = _points(px, 2, "px")
    if distortion is None or not np.any(np.asarray(distortion, float)):
        return px.astype(float).copy()
    shape = px.shape
    K = np.asarray(matrix, dtype=float)
    D = np.asarray(distortion, float).ravel()
    src = np.ascontiguousarray(px.reshape(-1, 1, 2), dtype=np.float64)
    if distortion_model(D) == "fisheye":
        out = cv2.fisheye.undistortPoints(src, K, D, P=K, criteria=_UNDISTORT_CRITERIA)
    else:
        out = cv2.undistortPoints(src, K, D, P=K, criteria=_UNDISTORT_CRITERIA)
    return out.reshape(shape)


def distort_pixels(px, matrix, distortion):
    """Raw (distorted) pixels of ideal (undistorted) ones, same camera matrix: :func:`undistort_pixels`
    inverted (back to normalized coordinates, OpenCV's lens distortion, the matrix again).

    Parameters
    ----------
    px : array_like, shape (n, 2)
        Undistorted pixels [px].
    matrix : array_like, shape (3, 3)
    distortion : sequence of 5 or 4 float (:data:`DISTORTION_MODELS`), or None (no distortion)
    """
    px = _points(px, 2, "px").reshape(-1, 2)
    if distortion is None or not np.any(np.asarray(distortion, float)):
        return px.astype(float).copy()
    K = np.asarray(matrix, dtype=float)
    y = (px[:, 1] - K[1, 2]) / K[1, 1]
    x = (px[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return _normalized_to_pixels(distort_normalized(np.column_stack([x, y]), distortion), K)


def surface_points_from_pixels(px, camera):
    """Pool (x, y) on the water surface seen at raw pixels `px` (exact inverse of project_surface_points).

    Parameters
    ----------
    px : array_like, shape (n, 2)
        Raw pixels [px].
    camera : CameraModel

    Returns
    -------
    ndarray, shape (n, 2) [m]; NaN where the ray does not reach the water (points above the horizon).
    """
    d = _pixel_rays(px, camera)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = camera.position_m[2] / d[..., 2]
    xy = camera.centre[:2] + t[..., None] * d[..., :2]
    xy[~(d[..., 2] > 0)] = np.nan
    return xy


def _pixel_rays(px, camera):
    """Unit ray directions in the pool frame for raw pixels."""
    px = _points(px, 2, "px")
    K = camera.matrix
    und = undistort_pixels(px, K, camera.distortion)
    y = (und[..., 1] - K[1, 2]) / K[1, 1]
    x = (und[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    dc = np.stack([x, y, np.ones_like(x)], axis=-1)
    d = dc @ camera.rotation  # R^T applied to row vectors
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _check_correspondences(a, name):
    n = a.shape[0]
    if n < 4:
        raise ValueError(f"a surface homography needs at least 4 pixel <-> pool correspondences, got {n}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"correspondence `{name}` coordinates contain NaN or infinite values")
    scale = max(float(np.ptp(a, axis=0).max()), 1e-12)
    dist = np.linalg.norm(a[:, None, :] - a[None, :, :], axis=-1)
    i, j = np.triu_indices(n, 1)
    rep = dist[i, j] < 1e-6 * scale
    if np.any(rep):
        k = int(np.argmax(rep))
        raise ValueError(
            f"degenerate correspondences: `{name}` points {i[k]} and {j[k]} are the same ({a[i[k]].tolist()})"
        )
    c = a - a.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[1] < 1e-3 * s[0]:
        raise ValueError(
            f"degenerate correspondences: the `{name}` points are (nearly) collinear; pick "
            "markings that span the pool in both directions"
        )
    if n == 4:
        for tri in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)):
            p = a[list(tri)]
            u, v = p[1] - p[0], p[2] - p[0]
            area = abs(u[0] * v[1] - u[1] * v[0]) / 2
            if area < 1e-4 * scale * scale:
                raise ValueError(
                    f"degenerate correspondences: `{name}` points {tri} are collinear; with "
                    "4 points no three may lie on a line"
                )


def surface_orientation(G, pool_xy):
    """Sign of the pool -> pixel map's orientation at pool points: +1 where it keeps it, -1 where it
    mirrors.

    The Jacobian determinant of a homography G at (x, y) is det(G) / w^3, w the third row of
    G @ [x, y, 1]. The pool frame (x along, y across, z down) and the image (u right, v down, the view
    down into the water) are both right-handed about the same downward axis, so a camera sees the pool
    unmirrored: +1 everywhere. -1 means the pool coordinates are a left-handed frame.

    Parameters
    ----------
    G : ndarray, shape (3, 3)
        Pool (x, y) -> undistorted pixel homography.
    pool_xy : array_like, shape (n, 2)

    Returns
    -------
    ndarray, shape (n,)
    """
    xy = np.asarray(pool_xy, float).reshape(-1, 2)
    w = np.column_stack([xy, np.ones(len(xy))]) @ np.asarray(G, float)[2]
    return np.sign(np.linalg.det(G) * w**3)


def fit_surface_homography(pixels, pool_xy, matrix=None, distortion=None, ransac_px=3.0):
    """Homography from image pixels to the water-surface plane, from >= 4 correspondences.

    Parameters
    ----------
    pixels : array_like, shape (n, 2)
        Raw pixels of surface markings [px] (distorted when `distortion` is given).
    pool_xy : array_like, shape (n, 2)
        Their pool (x, y) [m].
    matrix, distortion : optional
        Intrinsics; when given the pixels are undistorted first.
    ransac_px : float, default 3.0
        RANSAC inlier threshold on the reprojection error [px].

    Returns
    -------
    SurfaceHomography

    Raises
    ------
    ValueError
        Fewer than 4 points, NaNs, repeated or collinear points, or no homography found.
    """
    px = np.asarray(pixels, dtype=float)
    pool = np.asarray(pool_xy, dtype=float)
    if px.ndim != 2 or px.shape[1] != 2 or pool.shape != px.shape:
        raise ValueError(
            f"`pixels` and `pool_xy` must both have shape (n, 2), got {px.shape} and {pool.shape}"
        )
    _check_correspondences(px, "pixel")
    _check_correspondences(pool, "pool")
    und = px if matrix is None else undistort_pixels(px, matrix, distortion)
    # estimate pool -> pixel so the RANSAC threshold and the residuals are in pixels
    G, mask = cv2.findHomography(
        pool.reshape(-1, 1, 2),
        und.reshape(-1, 1, 2),
        cv2.RANSAC,
        float(ransac_px),
        maxIters=2000,
        confidence=0.999,
    )
    if G is None or not np.all(np.isfinite(G)) or abs(np.linalg.det(G)) < 1e-12:
        raise ValueError(
            "no surface homography fits the correspondences (check that pixels and pool points "
            "are listed in the same order)"
        )
    inl = mask.ravel().astype(bool)
    if np.all(surface_orientation(G, pool[inl]) < 0):
        raise ValueError(
            "the [camera] points' pool coordinates are mirrored (a left-handed pool frame): with z down, "
            "x runs along the pool's length and y across it so that, seen from above, y is x turned "
            "90 degrees clockwise (docs/formats.md); measure y from the other side wall (y -> width - y)"
        )
    proj = cv2.perspectiveTransform(pool.reshape(-1, 1, 2), G).reshape(-1, 2)
    res = np.linalg.norm(proj - und, axis=1)
    H = np.linalg.inv(G)
    H = H / H[2, 2]
    return SurfaceHomography(
        H, float(np.sqrt(np.mean(res[inl] ** 2))), float(res[inl].max()), inl, int(len(px)), res
    )


def leave_one_out_surface_errors(pixels, pool_xy, matrix=None, distortion=None):
    """How far each correspondence's pixel lands from its pool point when the homography is fitted
    without it: the check of a calibration that its own residuals cannot give (n points always fit
    better than they predict; 4 fit exactly).

    Parameters
    ----------
    pixels : array_like, shape (n, 2)
        Raw pixels [px] (distorted when `distortion` is given), n >= 5.
    pool_xy : array_like, shape (n, 2)
        Their pool (x, y) on the surface [m].
    matrix, distortion : optional
        Intrinsics; when given the pixels are undistorted first.

    Returns
    -------
    errors : ndarray, shape (n, 2)
        Pool (x, y) predicted from the other n - 1 points minus the given one [m] (least-squares
        homographies, no RANSAC); NaN rows where the others are degenerate (collinear).

    Raises
    ------
    ValueError
        Fewer than 5 points or non-matching shapes.
    """
    px = _points(pixels, 2, "pixels").reshape(-1, 2)
    pool = _points(pool_xy, 2, "pool_xy").reshape(-1, 2)
    if px.shape != pool.shape:
        raise ValueError(f"`pixels` and `pool_xy` must have the same shape, got {px.shape} and {pool.shape}")
    n = len(px)
    if n < 5:
        raise ValueError(f"a leave-one-out check needs at least 5 correspondences, got {n}")
    und = px if matrix is None else undistort_pixels(px, matrix, distortion)
    out = np.full((n, 2), np.nan)
    for i in range(n):
        keep = np.arange(n) != i
        try:
            _check_correspondences(und[keep], "pixel")
            _check_correspondences(pool[keep], "pool")
        except ValueError:
            continue
        G, _ = cv2.findHomography(und[keep].reshape(-1, 1, 2), pool[keep].reshape(-1, 1, 2), 0)
        if G is None or not np.all(np.isfinite(G)):
            continue
        out[i] = pixels_to_surface(und[i], G)[0] - pool[i]
    return out


def refine_marking_pixels(patches, half_px, min_contrast=25.0, min_radius_px=3.0):
    """Snap hand-picked marking pixels to the dark marking under them (darkness-weighted centroid).

    People click a marking to within a pixel or so; the marking itself (a dark disc or cross on the
    light coping) is measured to a tenth of that by the centroid of its darkness. The caller keeps the
    snapped points only when they fit the homography better than the clicks (see
    :func:`odin_id.video.geometry.snap_markings`).

    Parameters
    ----------
    patches : ndarray, shape (n, 2 h + 1, 2 h + 1)
        Grey image around each clicked pixel (the pixel rounded, at the patch centre), h = `half_px`.
    half_px : int
        Half size of the patches [px].
    min_contrast : float, default 25
        Smallest light - dark difference [grey levels] of a patch that holds a marking.
    min_radius_px : float, default 3
        Smallest marking radius [px] (from its dark area) worth snapping to: a marking of 2 px radius (the
        synthetic pool's 12 cm discs at 640x360) has its centroid pulled by the water edge next to it and
        does worse than the clicks; at 4 px (1280x720) snapping helps (benchmarks/RESULTS.md).

    Returns
    -------
    offsets : ndarray, shape (n, 2)
        Centroid minus patch centre [px] (u, v); NaN where no marking was found.
    """
    patches = np.asarray(patches, dtype=float)
    n, size = patches.shape[0], 2 * int(half_px) + 1
    if patches.shape[1:] != (size, size):
        raise ValueError(f"`patches` must have shape (n, {size}, {size}), got {patches.shape}")
    yy, xx = np.mgrid[-half_px : half_px + 1, -half_px : half_px + 1].astype(float)
    out = np.full((n, 2), np.nan)
    for i, win in enumerate(patches):
        light, dark = np.percentile(win, 90), np.percentile(win, 2)
        if light - dark < min_contrast:
            continue
        # the dark blob under the click: the connected component of dark pixels nearest the centre; one that
        # reaches the patch border is not a marking alone (water or a lane line next to it): no snap
        n_lab, lab = cv2.connectedComponents((win <= 0.5 * (light + dark)).astype(np.uint8), connectivity=8)
        if n_lab < 2:
            continue
        d2 = np.where(lab > 0, xx**2 + yy**2, np.inf)
        blob = lab == lab.flat[int(np.argmin(d2))]
        edge = np.concatenate([blob[0], blob[-1], blob[:, 0], blob[:, -1]])
        if edge.any():
            continue
        rim = cv2.dilate(blob.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        w = np.where(rim, np.clip((light - win) / (light - dark), 0.0, 1.0), 0.0)
        if w.sum() < np.pi * min_radius_px**2:  # too small to centroid better than a click
            continue
        c = np.array([(w * xx).sum(), (w * yy).sum()]) / w.sum()
        if np.hypot(*c) <= 0.5 * half_px:
            out[i] = c
    return out


def pixels_to_surface(px, homography, matrix=None, distortion=None):
    """Pool (x, y) on the water surface of raw pixels, through a surface homography.

    Parameters
    ----------
    px : array_like, shape (n, 2)
        Raw pixels [px].
    homography : SurfaceHomography or array_like (3, 3)
    matrix, distortion : optional
        Intrinsics (the same ones the homography was fitted with).

    Returns
    -------
    ndarray, shape (n, 2) [m].
    """
    px = _points(px, 2, "px")
    H = homography.H if isinstance(homography, SurfaceHomography) else np.asarray(homography, dtype=float)
    shape = px.shape
    und = px if matrix is None else undistort_pixels(px, matrix, distortion)
    q = und.reshape(-1, 2)
    w = q @ H[:2, :2].T + H[:2, 2]
    s = q @ H[2, :2] + H[2, 2]
    return (w / s[:, None]).reshape(shape)


def _horizontal(surface_xy, camera_position):
    cam = _position(camera_position)
    sxy = _points(surface_xy, 2, "surface_xy")
    dxy = sxy - cam[:2]
    r = np.linalg.norm(dxy, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where(r[..., None] > 0, dxy / np.where(r > 0, r, 1.0)[..., None], 0.0)
    return cam, sxy, r, e


def _sin_water(r, h, n_water):
    return r / (n_water * np.hypot(r, h))


def refracted_directions(surface_xy, camera_position, n_water=N_WATER):
    """Unit directions (pool frame, z down) of camera rays after refraction at surface points.

    Parameters
    ----------
    surface_xy : array_like, shape (n, 2)
        Where the rays cross the surface [m].
    camera_position : sequence of 3 float
        Camera x, y and height above the water [m].
    n_water : float, default 1.333

    Returns
    -------
    ndarray, shape (n, 3).
    """
    if not n_water >= 1.0:
        raise ValueError(f"`n_water` must be >= 1, got {n_water}")
    cam, sxy, r, e = _horizontal(surface_xy, camera_position)
    s = _sin_water(r, cam[2], n_water)
    return np.concatenate([e * s[..., None], np.sqrt(1 - s * s)[..., None]], axis=-1)


def refract_to_depth(surface_xy, camera_position, depth_m, n_water=N_WATER):
    """Pool (x, y) at depth `depth_m` of the point whose image ray crosses the surface at `surface_xy`.

    The ray from the camera centre through the surface point is bent by Snell's law at the flat
    surface and followed down to the depth.

    Parameters
    ----------
    surface_xy : array_like, shape (n, 2)
        Surface points [m] (e.g. from :func:`pixels_to_surface`).
    camera_position : sequence of 3 float
        Camera x, y and height above the water [m].
    depth_m : float or array_like, shape (n,)
        Depth of the point [m] (>= 0, z down).
    n_water : float, default 1.333

    Returns
    -------
    ndarray, shape (n, 2) [m].
    """
    depth = np.asarray(depth_m, dtype=float)
    if np.any(depth < 0) or not np.all(np.isfinite(depth)):
        raise ValueError("`depth_m` must be finite and >= 0 (z down from the surface)")
    if not n_water >= 1.0:
        raise ValueError(f"`n_water` must be >= 1, got {n_water}")
    cam, sxy, r, e = _horizontal(surface_xy, camera_position)
    s = _sin_water(r, cam[2], n_water)
    shift = depth * s / np.sqrt(1 - s * s)
    return sxy + e * shift[..., None]


def surface_crossing(xyz, camera_position, n_water=N_WATER, tol_m=1e-12):
    """Surface point where the refracted ray from an underwater point to the camera crosses the water.

    The inverse of :func:`refract_to_depth`: solves ``r + d tan(a_water(r)) = R`` for the horizontal
    distance r of the crossing from the point below the camera (R: horizontal distance of the point,
    d: its depth) by safeguarded Newton iteration (the left side is increasing in r, slope >= 1).

    Parameters
    ----------
    xyz : array_like, shape (n, 3)
        Pool-frame points [m], z >= 0 (under or on the surface).
    camera_position : sequence of 3 float
        Camera x, y and height above the water [m].
    n_water : float, default 1.333
    tol_m : float, default 1e-12
        Convergence tolerance on r [m].

    Returns
    -------
    ndarray, shape (n, 2) [m].
    """
    xyz = _points(xyz, 3, "xyz")
    if not np.all(np.isfinite(xyz)):
        raise ValueError("`xyz` contains NaN or infinite values")
    if np.any(xyz[..., 2] < 0):
        raise ValueError("`xyz` must be under the water surface (z >= 0, z down)")
    if not n_water >= 1.0:
        raise ValueError(f"`n_water` must be >= 1, got {n_water}")
    cam, _, R, e = _horizontal(xyz[..., :2], camera_position)
    h, d = cam[2], xyz[..., 2]
    lo, hi = np.zeros_like(R), R.copy()
    r = R * h / (h + d / n_water)  # paraxial first guess
    for _ in range(60):
        s = _sin_water(r, h, n_water)
        c = np.sqrt(1 - s * s)
        f = r + d * s / c - R
        lo = np.where(f < 0, r, lo)
        hi = np.where(f > 0, r, hi)
        df = 1 + d * h * h / (n_water * np.hypot(r, h) ** 3 * c**3)
        rn = r - f / df
        bad = (rn <= lo) | (rn >= hi)
        rn = np.where(bad, 0.5 * (lo + hi), rn)
        step = np.abs(rn - r)
        r = rn
        if np.all(step <= tol_m * np.maximum(1.0, R)):
            break
    return cam[:2] + e * r[..., None]


def project_underwater_points(xyz, camera, n_water=N_WATER):
    """Distorted pixels where underwater points appear (refraction at the surface, then perspective).

    Parameters
    ----------
    xyz : array_like, shape (n, 3)
        Pool-frame points [m], z >= 0.
    camera : CameraModel
    n_water : float, default 1.333

    Returns
    -------
    ndarray, shape (n, 2) [px].
    """
    return project_surface_points(surface_crossing(xyz, camera.position_m, n_water), camera)
