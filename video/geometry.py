"""Pool and sphere geometry of the tracker, on top of the camera geometry of :mod:`odin_id.video.calibration`.

The standard calls::

    xy = image_to_pool(uv, depth_m, hom, camera)          # outline centres [px] -> sphere centres [m]
    radius_at = sphere_radius_px(hom, camera.position_m, 0.6)   # the detector's radius prior at (u, v)
    mask = water_mask(hom, camera, pool, (W, H))           # where in the image the vehicle can be
    px = project_hull_points(xyz, hom, camera)             # underwater points -> raw pixels

Everything here goes through :mod:`odin_id.video.calibration` (distortion, the surface homography, Snell
refraction); this module adds what is particular to a sphere in a pool: its image radius, the offset of
its outline's centre from its centre's image, the water's outline in the image, and the snapping of the
calibration clicks to the markings the video shows.
"""

from __future__ import annotations

import dataclasses
import functools

import cv2
import numpy as np

from odin_id.params import HULL_RADIUS_M
from odin_id.video.calibration import (
    distort_pixels,
    fit_surface_homography,
    pixels_to_surface,
    refine_marking_pixels,
    refract_to_depth,
    refracted_directions,
    surface_crossing,
    undistort_pixels,
)
from odin_id.video.detect import to_gray

__all__ = [
    "REFRACTION_MODELS",
    "image_to_pool",
    "project_hull_points",
    "silhouette_offset_px",
    "snap_markings",
    "sphere_radius_px",
    "water_mask",
]

REFRACTION_MODELS = {
    "snell": "the ray through the surface point is bent by Snell's law (n from [pool]) and followed to the depth",
    "straight": "no refraction: the ray is followed straight down to the depth (n = 1)",
    "surface": "no depth correction at all: the surface point under the image ray",
}


def water_mask(homography, camera, pool, size, margin_m=0.3):
    """Image pixels (bool (H, W)) whose surface point lies inside the pool, `margin_m` from the walls.

    The image of an underwater sphere's centre crosses the surface inside the pool, so the vehicle can
    only appear there.
    """
    L, Wd = pool.length_m, pool.width_m
    m = margin_m
    t = np.linspace(0.0, 1.0, 60)
    edge = np.concatenate(
        [
            np.column_stack([m + t * (L - 2 * m), np.full_like(t, m)]),
            np.column_stack([np.full_like(t, L - m), m + t * (Wd - 2 * m)]),
            np.column_stack([L - m - t * (L - 2 * m), np.full_like(t, Wd - m)]),
            np.column_stack([np.full_like(t, m), Wd - m - t * (Wd - 2 * m)]),
        ]
    )
    px = _surface_to_pixels(edge, homography, camera)
    w, h = size
    img = np.zeros((h, w), np.uint8)
    cv2.fillPoly(img, [np.round(px * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    return img.astype(bool)


def sphere_radius_px(
    homography,
    camera_position,
    depth_m,
    matrix=None,
    distortion=None,
    radius_m=HULL_RADIUS_M,
    n_water=1.333,
):
    """Approximate image radius [px] of the sphere at an image point, for the detector's prior.

    Returns a function (u, v) -> radius: the sphere's radius over the surface's metres per pixel in the
    direction that is not foreshortened, shrunk by L / (L + d / n) for a centre at depth d seen along a
    slant range L (paraxial apparent depth). Good to about 10 %; the tracker then follows the measured
    radius. (A partial of a module function: it can be sent to a forked tracking process.)
    """
    return functools.partial(
        _sphere_radius_at,
        homography,
        np.asarray(camera_position, float),
        float(depth_m),
        matrix,
        distortion,
        radius_m,
        n_water,
    )


def _sphere_radius_at(homography, cam, depth_m, matrix, distortion, radius_m, n_water, u, v):

    p = np.array([[u, v], [u + 1.0, v], [u, v + 1.0]])
    s = pixels_to_surface(p, homography, matrix, distortion)
    J = np.column_stack([s[1] - s[0], s[2] - s[0]])
    m = float(np.linalg.svd(J, compute_uv=False)[-1])
    L = float(np.hypot(np.hypot(*(s[0] - cam[:2])), cam[2]))
    return radius_m / max(m, 1e-9) * L / (L + depth_m / n_water)


def silhouette_offset_px(
    uv, depth_m, homography, camera_position, n_water=1.333, radius_m=HULL_RADIUS_M, n_azimuths=32
):
    """Offset [px] of the centre of a sphere's apparent outline from the image of its centre.

    Perspective and refraction make a sphere's outline an oval whose centre lies slightly outward of
    the image of the sphere's centre (by up to about a pixel near the pool's edges from 10 m). The
    detector measures the outline's centre; this is the correction. For each image point the outline
    is found exactly: along `n_azimuths` directions from the centre's image, the (undistorted) pixel
    whose camera ray, refracted at the surface (:func:`odin_id.video.calibration.refracted_directions`), is
    tangent to the sphere (secant iterations); a circle is then fitted to the outline points the way the
    detector fits its limb points.

    Parameters
    ----------
    uv : ndarray, shape (n, 2)
        Undistorted pixels of the sphere centres [px].
    depth_m : ndarray, shape (n,)
        Centre depths [m].
    homography : SurfaceHomography
        Undistorted pixels -> surface.
    camera_position : sequence of 3 float
    n_water : float, default 1.333 (1: no refraction)
    radius_m : float, default 0.325
    n_azimuths : int, default 32

    Returns
    -------
    ndarray, shape (n, 2): outline centre minus centre image [px].
    """

    uv = np.asarray(uv, float).reshape(-1, 2)
    n = uv.shape[0]
    if n == 0:
        return np.zeros((0, 2))
    depth = np.broadcast_to(np.asarray(depth_m, float), (n,))
    s0 = pixels_to_surface(uv, homography)
    c = np.column_stack([refract_to_depth(s0, camera_position, depth, n_water=n_water), depth])
    a = np.arange(n_azimuths) * (2 * np.pi / n_azimuths)
    e = np.stack([np.cos(a), np.sin(a)], axis=-1)  # (m, 2)

    def miss(rho):  # (n, m) distance of ray from centre - R
        p = uv[:, None, :] + rho[..., None] * e[None]
        S = pixels_to_surface(p.reshape(-1, 2), homography)
        d = refracted_directions(S, camera_position, n_water)
        S3 = np.column_stack([S, np.zeros(len(S))])
        cc = np.repeat(c, n_azimuths, axis=0)
        w = cc - S3
        perp = w - np.einsum("ij,ij->i", w, d)[:, None] * d
        return (np.linalg.norm(perp, axis=1) - radius_m).reshape(n, n_azimuths)

    # secant from two guesses (scale from the surface's local metres per pixel)
    s1 = pixels_to_surface(uv + [1.0, 0.0], homography)
    mpp = np.linalg.norm(s1 - s0, axis=1)
    r_a = (radius_m / np.maximum(mpp, 1e-9))[:, None] * np.ones((1, n_azimuths)) * 0.8
    r_b = r_a * 1.25
    f_a, f_b = miss(r_a), miss(r_b)
    for _ in range(8):
        den = np.where(np.abs(f_b - f_a) > 1e-15, f_b - f_a, 1e-15)
        r_new = r_b - f_b * (r_b - r_a) / den
        r_a, f_a = r_b, f_b
        r_b = np.clip(r_new, 0.2 * r_a, 5 * r_a)
        f_b = miss(r_b)
        if np.max(np.abs(f_b)) < 1e-7:
            break
    pts = uv[:, None, :] + r_b[..., None] * e[None]
    centre = _fit_circles(pts)
    for i in range(n):  # the detector fits an ellipse to the outline: do the same
        try:
            (cx, cy), (w, h), _ = cv2.fitEllipseDirect(pts[i].astype(np.float32))
        except cv2.error:
            continue
        if np.isfinite(cx) and np.isfinite(cy) and min(w, h) > 0:
            centre[i] = (cx, cy)
    return centre - uv


def _fit_circles(pts):
    """Algebraic circle fit of each row of points (n, m, 2) -> centres (n, 2)."""
    m = pts.mean(axis=1, keepdims=True)
    q = pts - m
    x, y = q[..., 0], q[..., 1]
    z = x * x + y * y
    sxx, syy, sxy = (x * x).sum(1), (y * y).sum(1), (x * y).sum(1)
    bx, by = (x * z).sum(1) / 2, (y * z).sum(1) / 2
    det = sxx * syy - sxy * sxy
    a = (bx * syy - by * sxy) / det
    b = (by * sxx - bx * sxy) / det
    return m[:, 0, :] + np.column_stack([a, b])


def image_to_pool(uv, depth_m, homography, camera, refraction="snell", n_water=1.333, silhouette=True):
    """Pool (x, y) of the sphere's centre from the measured centre of its outline in raw pixels.

    Parameters
    ----------
    uv : ndarray, shape (n, 2)
        Measured outline centres, raw (distorted) pixels [px]; NaN rows give NaN.
    depth_m : ndarray, shape (n,)
        Depth of the sphere's centre at each frame [m].
    homography : SurfaceHomography
        From undistorted pixels to the surface (odin_id.video.calibration.fit_surface_homography).
    camera : odin_id.runs.CameraSetup
        position_m, matrix and distortion (None: no undistortion).
    refraction : str, default "snell"
        One of REFRACTION_MODELS.
    silhouette : bool, default True
        Correct the outline-centre offset (:func:`silhouette_offset_px`).

    Returns
    -------
    ndarray, shape (n, 2) [m]
    """

    if refraction not in REFRACTION_MODELS:
        raise ValueError(f"unknown refraction model {refraction!r}; valid: {', '.join(REFRACTION_MODELS)}")
    uv = np.asarray(uv, float).reshape(-1, 2)
    depth = np.clip(np.broadcast_to(np.asarray(depth_m, float), (uv.shape[0],)), 0.0, None)
    out = np.full_like(uv, np.nan)
    ok = np.all(np.isfinite(uv), axis=1) & np.isfinite(depth)
    if not ok.any():
        return out
    und = uv[ok] if camera.matrix is None else undistort_pixels(uv[ok], camera.matrix, camera.distortion)
    n_eff = n_water if refraction == "snell" else 1.0
    if silhouette and refraction != "surface":
        centre = und.copy()
        for _ in range(2):  # fixed point: outline centre of the corrected centre = measured
            centre = und - silhouette_offset_px(centre, depth[ok], homography, camera.position_m, n_eff)
        und = centre
    surf = pixels_to_surface(und, homography)
    out[ok] = (
        surf
        if refraction == "surface"
        else refract_to_depth(surf, camera.position_m, depth[ok], n_water=n_eff)
    )
    return out


def _surface_to_pixels(sxy, homography, camera):
    """Raw pixels of surface points through the inverse homography (and the lens distortion)."""

    G = np.linalg.inv(homography.H)
    q = np.asarray(sxy, float).reshape(-1, 2)
    w = q @ G[:2, :2].T + G[:2, 2]
    s = q @ G[2, :2] + G[2, 2]
    und = w / s[:, None]
    if camera.matrix is None:
        return und
    return distort_pixels(und, camera.matrix, camera.distortion)


def project_hull_points(xyz, homography, camera, n_water=1.333):
    """Raw pixels where underwater points appear, from the surface homography and the camera position."""

    xyz = np.asarray(xyz, float).reshape(-1, 3)
    return _surface_to_pixels(surface_crossing(xyz, camera.position_m, n_water), homography, camera)


def snap_markings(frames, cam, hom, accept_ratio=0.8):
    """The surface homography refitted on the calibration markings as the video shows them.

    Each clicked pixel of ``cam.points_pixel`` is snapped to the darkness-weighted centroid of the marking
    under it (:func:`odin_id.video.calibration.refine_marking_pixels`) in the median of the sampled `frames`
    (people on the deck pass; markings stay). The snapped homography is kept only when its reprojection
    RMSE is below `accept_ratio` times that of the clicks (markings that are not dark blobs, or clicks
    far off, leave `hom` as it is). Returns the homography to use, with ``snapped`` points recorded on it
    (``snapped["pixels"]``: every marking's pixel the fit used, snapped or, where not found, clicked).
    """

    H, W = frames[0].shape[:2]
    half = max(5, int(round(8 * W / 1280)))
    px = np.asarray(cam.points_pixel, float)
    iu, iv = np.rint(px[:, 0]).astype(int), np.rint(px[:, 1]).astype(int)
    inside = (iu - half >= 0) & (iv - half >= 0) & (iu + half < W) & (iv + half < H)
    if inside.sum() < 4:
        return hom
    patches = np.stack(
        [
            np.median([to_gray(f[v - half : v + half + 1, u - half : u + half + 1]) for f in frames], axis=0)
            for u, v in zip(iu[inside], iv[inside])
        ]
    )
    off = np.full_like(px, np.nan)
    off[inside] = refine_marking_pixels(patches, half)
    ok = np.all(np.isfinite(off), axis=1)
    if ok.sum() < max(4, 0.75 * len(px)):
        return hom
    snapped = px.copy()
    snapped[ok] = np.column_stack([iu[ok], iv[ok]]) + off[ok]
    try:
        new = fit_surface_homography(snapped, cam.points_pool, cam.matrix, cam.distortion)
    except ValueError:
        return hom
    if not new.rmse_px < accept_ratio * hom.rmse_px:
        return hom
    return dataclasses.replace(
        new,
        snapped={
            "points": int(ok.sum()),
            "clicked_rmse_px": hom.rmse_px,
            "max_shift_px": float(np.max(np.hypot(*(snapped - px)[ok].T))),
            "pixels": [[float(u), float(v)] for u, v in snapped],
        },
    )
