"""Checks of a camera calibration that its own reprojection residuals cannot make.

A homography has 8 parameters: 4 markings fit it exactly (a residual of 0.00 px says nothing), and n
markings always fit better than they predict. These checks return data and warnings
(:func:`odin_id.stage_warnings.stage_warning`) for the track stage to write into track.json::

    pts = check_points(pixels, pool_xy, matrix, distortion, homography)   # count, leave-one-out
    lens = check_lens(image, homography, (L, W), matrix, distortion)      # do the pool edges bend?
    pose = check_pose(pose, given_position_m)                            # the pose estimate's warnings
    warnings = pts["warnings"] + lens["warnings"] + pose["warnings"]

Leave-one-out (:func:`check_points`): each marking's pool point is predicted by the homography of the
others (:func:`odin_id.video.calibration.leave_one_out_surface_errors`). Part of that miss is the pixel
noise of the markings, which on a coarse view is several cm per pixel: the miss that noise explains is
propagated from an estimate of it (the fit's residual scale, within 0.25 to 1 px) through the
finite-difference Jacobian of the leave-one-out errors with respect to every pixel. A marking is flagged
when it misses by more than 2 cm AND by more than 3.7 standard deviations of that noise (Mahalanobis);
the worst is then left out and the others checked again, as a bad marking spoils its neighbours' errors.

Lens (:func:`check_lens`): the pool's edges (the water / coping boundary of the rectangle [0, L] x [0, W])
are straight. Along the predicted image of each edge (the homography, and the lens when given) the edge is
found at many stations as the sub-pixel peak of the brightness gradient across it; the measured points,
undistorted when the lens is known, are compared with their best straight line. The sagitta (peak-to-peak
deviation from that line of a smooth curve fitted to them) is the edge's bow: a few tenths of a pixel for
a straight edge, tens of pixels for an uncorrected wide lens.
"""

from __future__ import annotations

import cv2
import numpy as np

from odin_id.stage_warnings import stage_warning
from odin_id.video.calibration import distort_pixels, leave_one_out_surface_errors, undistort_pixels

__all__ = [
    "check_camera_geometry",
    "POOL_MARGIN_M",
    "MIN_VERIFIED_POINTS",
    "LOO_LIMIT_M",
    "SAGITTA_LIMIT_PX",
    "POSE_MISMATCH_M",
    "POSE_SD_LIMIT_M",
    "check_points",
    "marking_noise_px",
    "edge_sagitta",
    "check_lens",
    "check_pose",
]

POOL_MARGIN_M = 3.0
"""How far outside the pool's water rectangle [m] a calibration marking may lie (markings on the coping
and the deck): beyond it, the pool coordinates are wrong (or are pixels)."""
MIN_VERIFIED_POINTS = 6
"""Fewest correspondences whose leave-one-out errors test a homography (8 parameters)."""
LOO_LIMIT_M = 0.02
"""A marking that misses its pool point by more than this [m] (and more than its noise explains) is flagged."""
LOO_SIGMAS = 3.7
"""... and by more than this many standard deviations of the miss its pixel noise explains (Mahalanobis
length; a Gaussian error exceeds it with probability 0.1 %, the chi-square of 2 degrees of freedom)."""
MAX_NOISE_PX = 1.0
"""Pixel noise [px] above which a marking's miss is no longer explained away by it."""
MIN_NOISE_PX = 0.25
"""Smallest pixel noise [px] assumed (snapped markings fit to a tenth of a pixel, but not more surely)."""
SAGITTA_LIMIT_PX = 2.0
"""Bow [px] of a straight pool edge above which the lens distortion is visible."""
POSE_MISMATCH_M = 0.2
"""Distance [m] between the given camera position and the estimated one that is reported."""
POSE_SD_LIMIT_M = 0.1
"""1-sd uncertainty [m] (worst direction) of an estimated camera position that is reported."""

_CALIBRATE = "add markings (well spread, their pool coordinates measured) with `odin calibrate RUN`"


def marking_noise_px(residuals_px, n_params=8, min_px=MIN_NOISE_PX, max_px=MAX_NOISE_PX):
    """Pixel noise [px] per coordinate of the markings from a fit's reprojection residual lengths.

    ``sqrt(RSS / (2 n - p))`` for the fit's `n_params` parameters (the inliers' residuals: a gross
    outlier is RANSAC's to drop), clipped to [`min_px`, `max_px`].
    """
    r = np.asarray(residuals_px, float)
    r = r[np.isfinite(r)]
    dof = 2 * len(r) - n_params
    if dof <= 0:
        return float(max_px)
    return float(np.clip(np.sqrt(np.sum(r**2) / dof), min_px, max_px))


def _loo_covariance(px, pool, matrix, distortion, noise_px, step_px=0.05):
    """Covariance [m^2] of each leave-one-out error due to `noise_px` of noise on every marking's raw
    pixel, shape (n, 2, 2): ``noise^2 J J^T`` with J the finite-difference Jacobian of the errors by the
    raw pixels (through the undistortion, which stretches a raw pixel near the border of a wide lens)."""
    n = len(px)
    und = px if matrix is None else undistort_pixels(px, matrix, distortion)
    base = leave_one_out_surface_errors(und, pool)
    J = np.zeros((n, 2, 2 * n))
    for j in range(n):
        for a in range(2):
            raw = px[j].copy()
            raw[a] += step_px
            u = und.copy()
            u[j] = raw if matrix is None else undistort_pixels(raw, matrix, distortion)[0]
            J[:, :, 2 * j + a] = (leave_one_out_surface_errors(u, pool) - base) / step_px
    return noise_px**2 * np.einsum("ikl,iml->ikm", J, J)


def _sigmas(err, cov):
    """Mahalanobis length of each error (n, 2) under its covariance (n, 2, 2); NaN where undefined."""
    out = np.full(len(err), np.nan)
    for i, (e, c) in enumerate(zip(err, cov)):
        if np.all(np.isfinite(e)) and np.all(np.isfinite(c)) and np.linalg.det(c) > 0:
            out[i] = float(np.sqrt(e @ np.linalg.solve(c, e)))
    return out


def _flag(und, pool, cov):
    """Flagged markings, worst first: the worst one beyond both limits is dropped and the others'
    leave-one-out errors are recomputed without it, until none is (a bad marking spoils its
    neighbours' errors too). Returns (indices, miss [m] and sigmas of each when flagged)."""
    keep = np.arange(len(und))
    flagged, miss_at, sig_at = [], {}, {}
    while len(keep) >= 5:
        err = leave_one_out_surface_errors(und[keep], pool[keep])
        miss = np.hypot(err[:, 0], err[:, 1])
        sig = _sigmas(err, cov[keep])
        bad = (miss > LOO_LIMIT_M) & (sig > LOO_SIGMAS)
        if not bad.any():
            break
        k = int(np.nanargmax(np.where(bad, sig, np.nan)))
        i = int(keep[k])
        flagged.append(i)
        miss_at[i], sig_at[i] = float(miss[k]), float(sig[k])
        keep = np.delete(keep, k)
    return flagged, miss_at, sig_at


def check_points(pixels, pool_xy, matrix=None, distortion=None, homography=None):
    """How many markings there are and how well each is predicted by the others.

    Parameters
    ----------
    pixels : array_like, shape (n, 2)
        Raw pixels of the markings the homography was fitted to [px].
    pool_xy : array_like, shape (n, 2)
        Their pool (x, y) [m].
    matrix, distortion : optional
        Intrinsics (pixels undistorted first), as for the homography.
    homography : SurfaceHomography, optional
        The fit (its RANSAC inliers and residuals); residuals are taken from it for the noise estimate.

    Returns
    -------
    dict
        ``points``, ``pool_m`` (the points' pool x, y); with >= 5 points also ``loo_cm`` (n,) leave-one-out miss [cm], ``loo_dx_cm``,
        ``loo_dy_cm``, ``loo_explained_cm`` (n,) the miss the pixel noise explains, ``noise_px``,
        ``loo_rmse_cm``, ``loo_max_cm``, ``flagged`` (indices), ``outliers`` (RANSAC-dropped indices);
        and ``warnings``: ``calibration-unverified`` below 6 points, ``calibration-residual`` for
        flagged markings.
    """
    px = np.asarray(pixels, float).reshape(-1, 2)
    pool = np.asarray(pool_xy, float).reshape(-1, 2)
    n = len(px)
    out = {"points": n, "pool_m": [[float(x), float(y)] for x, y in pool], "warnings": []}
    if n < MIN_VERIFIED_POINTS:
        out["warnings"].append(
            stage_warning(
                "calibration-unverified",
                f"only {n} calibration points: a homography fits {n} points exactly (its reprojection "
                f"residual says nothing), so nothing tests the calibration; {_CALIBRATE} "
                f"(at least {MIN_VERIFIED_POINTS}, better 10 or more)",
            )
        )
    outliers = [] if homography is None else [int(i) for i in np.flatnonzero(~homography.inliers)]
    out["outliers"] = outliers
    if n < 5:
        return out
    und = px if matrix is None else undistort_pixels(px, matrix, distortion)
    err = leave_one_out_surface_errors(und, pool)
    if homography is not None and homography.residuals_px is not None:
        res = np.asarray(homography.residuals_px, float)[homography.inliers]
    else:
        from odin_id.video.calibration import fit_surface_homography

        res = fit_surface_homography(und, pool).residuals_px
    noise = marking_noise_px(res)
    cov = _loo_covariance(px, pool, matrix, distortion, noise)
    explained = np.sqrt(np.trace(cov, axis1=1, axis2=2))
    miss = np.hypot(err[:, 0], err[:, 1])
    flagged, miss_at, sig_at = _flag(und, pool, cov)
    fin = np.isfinite(miss)
    out.update(
        {
            "noise_px": noise,
            "loo_cm": _cm(miss),
            "loo_dx_cm": _cm(err[:, 0]),
            "loo_dy_cm": _cm(err[:, 1]),
            "loo_explained_cm": _cm(explained),
            "loo_sigmas": [None if not np.isfinite(v) else round(float(v), 3) for v in _sigmas(err, cov)],
            "loo_rmse_cm": float(100 * np.sqrt(np.mean(miss[fin] ** 2))) if fin.any() else None,
            "loo_max_cm": float(100 * miss[fin].max()) if fin.any() else None,
            "flagged": flagged,
        }
    )
    if flagged:
        parts = []
        for i in flagged[:4]:
            note = ", dropped by the fit as an outlier" if i in outliers else ""
            parts.append(
                f"point {i} at pool ({pool[i, 0]:.2f}, {pool[i, 1]:.2f}) m misses by {100 * miss_at[i]:.1f} cm "
                f"({sig_at[i]:.1f} sd of its pixel noise{note})"
            )
        more = f" and {len(flagged) - 4} more" if len(flagged) > 4 else ""
        out["warnings"].append(
            stage_warning(
                "calibration-residual",
                "calibration points predicted from the others miss (leave-one-out): "
                + "; ".join(parts)
                + more
                + "; check their pool coordinates and pixels (`odin calibrate RUN`)",
            )
        )
    return out


def _cm(a):
    return [None if not np.isfinite(v) else round(float(100 * v), 3) for v in np.asarray(a, float)]


def _edges(length_m, width_m):
    """Pool edges: name, start, end, outward normal (pool frame)."""
    L, W = float(length_m), float(width_m)
    return (
        ("y=0", (0.0, 0.0), (L, 0.0), (0.0, -1.0)),
        ("x=L", (L, 0.0), (L, W), (1.0, 0.0)),
        ("y=W", (L, W), (0.0, W), (0.0, 1.0)),
        ("x=0", (0.0, W), (0.0, 0.0), (-1.0, 0.0)),
    )


def _to_pixels(pool_pts, H, matrix, distortion):
    """Raw pixels of pool surface points through the inverse of the pixels -> pool homography H."""
    G = np.linalg.inv(np.asarray(H, float))
    q = np.column_stack([pool_pts, np.ones(len(pool_pts))]) @ G.T
    und = q[:, :2] / q[:, 2:3]
    return und if matrix is None else distort_pixels(und, matrix, distortion)


def _profiles(img, base, normal, offsets):
    """Bilinear brightness at base + s normal for each station (rows) and offset s (columns)."""
    mx = (base[:, 0:1] + offsets[None, :] * normal[:, 0:1]).astype(np.float32)
    my = (base[:, 1:2] + offsets[None, :] * normal[:, 1:2]).astype(np.float32)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(float)


def _peaks(prof, offsets, polarity):
    """Sub-pixel offset (parabola through the largest gradient and its neighbours) and strength per row."""
    g = polarity * np.gradient(prof, offsets, axis=1)
    k = np.clip(np.argmax(g[:, 1:-1], axis=1) + 1, 1, g.shape[1] - 2)
    r = np.arange(len(g))
    gm, g0, gp = g[r, k - 1], g[r, k], g[r, k + 1]
    den = gm - 2 * g0 + gp
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(den < 0, 0.5 * (gm - gp) / den, 0.0)
    step = offsets[1] - offsets[0]
    return offsets[k] + np.clip(frac, -0.5, 0.5) * step, g0


def _consensus_poly(t, y, deg=2, tol=1.5, iters=200, seed=0):
    """Robust polynomial y(t): the fit through random `deg` + 1 points that most others lie within `tol`
    of, refitted on those (the stations may have found a second edge nearby: a coping's inner and outer
    boundary, a marking, a deck joint). Returns (coeffs, keep) or (None, keep) with too few points."""
    ok = np.flatnonzero(np.isfinite(y))
    keep = np.zeros(len(y), bool)
    if len(ok) < max(10, deg + 2):
        return None, keep
    rng = np.random.default_rng(seed)
    best = None
    for _ in range(iters):
        pick = rng.choice(ok, deg + 1, replace=False)
        if np.ptp(t[pick]) <= 0:
            continue
        c = np.polyfit(t[pick], y[pick], deg)
        n_in = int(np.sum(np.abs(y[ok] - np.polyval(c, t[ok])) <= tol))
        if best is None or n_in > best[0]:
            best = (n_in, c)
    if best is None:
        return None, keep
    keep[ok] = np.abs(y[ok] - np.polyval(best[1], t[ok])) <= tol
    return _robust_poly(t, np.where(keep, y, np.nan), deg)


def _robust_poly(t, y, deg, iters=4, min_keep=10):
    """Polynomial fit of y(t) with points beyond max(1 px, 3.5 robust sd) dropped; (coeffs, keep)."""
    keep = np.isfinite(y)
    c = None
    for _ in range(iters):
        if keep.sum() < max(min_keep, deg + 2):
            return None, keep
        c = np.polyfit(t[keep], y[keep], deg)
        r = y - np.polyval(c, t)
        mad = 1.4826 * np.median(np.abs(r[keep] - np.median(r[keep])))
        new = np.isfinite(y) & (np.abs(r) <= max(1.0, 3.5 * mad))
        if np.array_equal(new, keep):
            break
        keep = new
    return c, keep


def edge_sagitta(
    image,
    H,
    length_m,
    width_m,
    matrix=None,
    distortion=None,
    band_px=None,
    stations=160,
    min_strength=4.0,
    avoid_pool_xy=None,
    avoid_m=0.5,
):
    """The bow of each pool edge's image away from a straight line.

    Parameters
    ----------
    image : ndarray, shape (h, w)
        Grey image of the empty pool (a median or background frame).
    H : array_like, shape (3, 3)
        Undistorted pixels -> pool (x, y) surface homography (:attr:`SurfaceHomography.H`).
    length_m, width_m : float
        The pool rectangle [0, L] x [0, W] whose edges are measured.
    matrix, distortion : optional
        Intrinsics: the edge is predicted through them and the measured points are undistorted before
        the straight line is fitted (what remains is the bow the lens model leaves).
    band_px : float, optional
        Half-width [px] of the first search across the predicted edge; default 5 % of the image's
        larger side (at least 12 px): it must hold the bow and the calibration's error.
    stations : int, default 160
        Stations along each edge (those inside the image are used).
    min_strength : float, default 4
        Smallest brightness gradient [grey levels / px] of an edge station.
    avoid_pool_xy : array_like, shape (m, 2), optional
        Pool points (the calibration markings, which sit on the coping next to the edge) whose stations
        within `avoid_m` [m] are not used: a marking's outline is an edge of its own.

    Returns
    -------
    dict: edge name -> ``{"stations", "sagitta_px", "max_deviation_px", "rms_px"}`` (None values when
    fewer than 20 stations found the edge).
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    h, w = img.shape[:2]
    band = float(band_px) if band_px is not None else max(12.0, 0.05 * max(w, h))
    wide = np.arange(-band, band + 0.5, 1.0)
    narrow = np.arange(-4.0, 4.5, 0.5)
    out = {}
    for name, a, b, nrm in _edges(length_m, width_m):
        t = np.linspace(0.0, 1.0, stations + 2)[1:-1]
        pts = np.outer(1 - t, a) + np.outer(t, b)
        if avoid_pool_xy is not None and len(avoid_pool_xy):
            d = np.linalg.norm(pts[:, None, :] - np.asarray(avoid_pool_xy, float)[None], axis=2).min(axis=1)
            pts = pts[d > avoid_m]
        base = _to_pixels(pts, H, matrix, distortion)
        outward = _to_pixels(pts + 0.05 * np.asarray(nrm), H, matrix, distortion) - base
        normal = outward / np.linalg.norm(outward, axis=1, keepdims=True)
        m = 3.0  # the search lines may leave the image: its border is replicated, no edge there
        inside = (
            np.all(np.isfinite(base), axis=1)
            & (base[:, 0] > m)
            & (base[:, 0] < w - 1 - m)
            & (base[:, 1] > m)
            & (base[:, 1] < h - 1 - m)
        )
        res = {"stations": 0, "sagitta_px": None, "max_deviation_px": None, "rms_px": None}
        out[name] = res
        if inside.sum() < 20:
            continue
        base, normal = base[inside], normal[inside]
        prof = _profiles(img, base, normal, wide)
        grad = np.gradient(prof, wide, axis=1)
        polarity = 1.0 if np.median(grad.max(axis=1)) >= np.median((-grad).max(axis=1)) else -1.0
        s1, g1 = _peaks(prof, wide, polarity)
        strong = g1 >= max(min_strength, 0.3 * np.median(g1))
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(base, axis=0), axis=1))]
        arc = arc / max(arc[-1], 1.0)
        c, keep = _consensus_poly(arc, np.where(strong, s1, np.nan), 2)
        if c is None:
            continue
        # second pass: a narrow band around the smooth first-pass edge
        centre = base + np.polyval(c, arc)[:, None] * normal
        s2, g2 = _peaks(_profiles(img, centre, normal, narrow), narrow, polarity)
        ok = keep & (g2 >= max(min_strength, 0.3 * np.median(g2[keep])))
        edge = centre + s2[:, None] * normal
        if matrix is not None:
            edge = undistort_pixels(edge, matrix, distortion)
        res.update(_bow(edge[ok]))
    return out


def _bow(points):
    """Deviation of edge points from their best straight line: sagitta, max and RMS [px]."""
    if len(points) < 20:
        return {"stations": int(len(points))}
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    along, across = (points - c) @ vt[0], (points - c) @ vt[1]
    span = max(np.ptp(along), 1e-9)
    u = (along - along.min()) / span * 2 - 1
    coef, keep = _robust_poly(u, across, 3)
    if coef is None:
        return {"stations": int(len(points))}
    smooth = np.polyval(coef, np.linspace(-1, 1, 201))
    return {
        "stations": int(keep.sum()),
        "sagitta_px": float(np.ptp(smooth)),
        "max_deviation_px": float(np.abs(smooth).max()),
        "rms_px": float(np.sqrt(np.mean((across[keep] - np.polyval(coef, u[keep])) ** 2))),
    }


def check_lens(image, H, pool_size, matrix=None, distortion=None, markings_pool_xy=None):
    """Whether the pool's straight edges image as straight lines; ``lens-distortion-unknown`` without a lens.

    Parameters
    ----------
    image : ndarray, shape (h, w)
        Grey median / background frame.
    H : array_like, shape (3, 3)
        Undistorted pixels -> pool homography.
    pool_size : (float, float)
        Pool length and width [m].
    matrix, distortion : optional
        The lens; when given, the bow measured is what remains after undistorting.
    markings_pool_xy : array_like, shape (m, 2), optional
        Calibration markings, whose surroundings are not measured.

    Returns
    -------
    dict: ``edges`` (:func:`edge_sagitta`), ``max_sagitta_px`` (None: no edge measured),
    ``undistorted`` and ``warnings``.
    """
    edges = edge_sagitta(
        image, H, pool_size[0], pool_size[1], matrix, distortion, avoid_pool_xy=markings_pool_xy
    )
    sag = {k: v["sagitta_px"] for k, v in edges.items() if v.get("sagitta_px") is not None}
    worst = max(sag, key=sag.get) if sag else None
    out = {
        "edges": edges,
        "max_sagitta_px": None if worst is None else sag[worst],
        "undistorted": matrix is not None,
        "warnings": [],
    }
    if matrix is None and worst is not None and sag[worst] > SAGITTA_LIMIT_PX:
        out["warnings"].append(
            stage_warning(
                "lens-distortion-unknown",
                f"no lens given ([camera] lens or matrix/distortion), while the straight pool edge "
                f"{worst} images bent by {sag[worst]:.1f} px (limit {SAGITTA_LIMIT_PX:.0f} px): positions "
                "away from the markings are off; measure the lens with `odin lens` and give "
                '`lens = "../lens.toml"` in [camera]',
            )
        )
    return out


def check_pose(pose, given_m=None):
    """Warnings of an estimated camera pose: uncertain, or far from the given position.

    Parameters
    ----------
    pose : odin_id.video.pose.CameraPose
    given_m : sequence of 3 float, optional
        The position [camera] gives (x, y, height above the water) [m].

    Returns
    -------
    dict: ``position_m``, ``sd_m``, ``sd_max_m``, ``rmse_px``, ``noise_px``, ``given_m``,
    ``disagreement_m`` (given - estimated) and ``distance_m`` (None without `given_m`), ``warnings``.
    """
    from odin_id.video.pose import compare_position

    out = {
        "position_m": [float(v) for v in pose.position_m],
        "sd_m": [float(v) for v in pose.sd_m],
        "sd_max_m": pose.sd_max_m,
        "rmse_px": pose.rmse_px,
        "noise_px": pose.noise_px,
        "given_m": None,
        "disagreement_m": None,
        "distance_m": None,
        "warnings": [],
    }
    p = pose.position_m
    where = f"({p[0]:.2f}, {p[1]:.2f}) m at {p[2]:.2f} m above the water"
    if pose.sd_max_m > POSE_SD_LIMIT_M:
        out["warnings"].append(
            stage_warning(
                "camera-pose-uncertain",
                f"the camera pose from the markings, {where}, is uncertain by {pose.sd_max_m:.2f} m (1 sd, "
                f"limit {POSE_SD_LIMIT_M} m); {_CALIBRATE}, or give camera.position_m measured",
            )
        )
    if given_m is not None:
        cmp = compare_position(pose, given_m)
        out.update(
            given_m=[float(v) for v in given_m],
            disagreement_m=cmp["difference_m"],
            distance_m=cmp["distance_m"],
        )
        if cmp["distance_m"] > POSE_MISMATCH_M:
            g = np.asarray(given_m, float)
            out["warnings"].append(
                stage_warning(
                    "camera-position-mismatch",
                    f"camera.position_m ({g[0]:.2f}, {g[1]:.2f}, {g[2]:.2f}) m is {cmp['distance_m']:.2f} m "
                    f"from the pose the markings and the lens give, {where} (1 sd {pose.sd_max_m:.2f} m); "
                    "check the position, the lens file and the calibration points",
                )
            )
    return out


def check_camera_geometry(camera, image_size, pool):
    """Check a run's calibration against its video's frame size and its pool, before any decoding.

    Catches in a moment what a tracking pass would otherwise report only as "vehicle not found" or a
    wrong clock: pixel and pool columns swapped, pool coordinates far outside the pool, a video
    re-encoded at another size than the lens file or the points were measured on, and marking pixels
    outside the frame.

    Parameters
    ----------
    camera : odin_id.runs.CameraSetup
        ``points_pixel`` (n, 2) raw pixels, ``points_pool`` (n, 2) [m], ``image_size`` (the lens file's
        (width, height), or None), ``lens_path``.
    image_size : (int, int)
        The video's (width, height) [px].
    pool : odin_id.runs.PoolGeometry
        ``length_m`` and ``width_m``.

    Raises
    ------
    ValueError
        One line naming the key of experiment.toml (or the lens file) and what was expected.
    """
    w, h = (int(v) for v in image_size)
    px = np.asarray(camera.points_pixel, float).reshape(-1, 2)
    xy = np.asarray(camera.points_pool, float).reshape(-1, 2)
    L, W = float(pool.length_m), float(pool.width_m)
    m = POOL_MARGIN_M

    def in_pool(a):
        return (a[:, 0] >= -m) & (a[:, 0] <= L + m) & (a[:, 1] >= -m) & (a[:, 1] <= W + m)

    far = ~in_pool(xy)
    if px.size and far.all() and in_pool(px).all():
        raise ValueError(
            "experiment.toml [camera] points: the `pixel` and `pool` values look swapped (every pool point "
            f"is outside the {L:g} x {W:g} m pool, every pixel inside it): write "
            "{ pixel = [u, v], pool = [x, y] } with u, v in pixels and x, y in metres"
        )
    if far.any():
        i = int(np.argmax(far))
        raise ValueError(
            f"experiment.toml [camera] points[{i}].pool = {xy[i].tolist()} lies more than {m:g} m outside "
            f"the {L:g} x {W:g} m pool ([pool] length_m, width_m): pool coordinates are metres from the "
            "corner at the origin, x along the length, y across"
        )
    lens = getattr(camera, "image_size", None)
    if lens is not None and (int(lens[0]), int(lens[1])) != (w, h):
        scale = w / float(lens[0])
        hint = (
            f" (the video is {scale:g} times the lens's size: re-encoded or resized?)"
            if abs(h / float(lens[1]) - scale) < 1e-3
            else ""
        )
        raise ValueError(
            f"the lens file {str(getattr(camera, 'lens_path', '') or 'camera.lens')!r} was measured on "
            f"{int(lens[0])}x{int(lens[1])} frames but the video's are {w}x{h}{hint}: use the video the "
            "camera recorded, or measure the lens at this size (`odin lens`)"
        )
    out = (px[:, 0] < 0) | (px[:, 0] > w) | (px[:, 1] < 0) | (px[:, 1] > h)
    if out.any():
        i = int(np.argmax(out))
        big = px.max(axis=0)
        hint = (
            " (all of them fit a frame twice as large: was the video re-encoded at half size?)"
            if big[0] <= 2 * w and big[1] <= 2 * h and (big[0] > w or big[1] > h) and px.min() >= 0
            else ""
        )
        raise ValueError(
            f"experiment.toml [camera] points[{i}].pixel = {px[i].tolist()} is outside the video's {w}x{h} "
            f"frame{hint}: pixels are (u, v) from the top-left corner of the video's frames"
        )
