"""ODIN's heading from the image of the markings on its hull (ODIN's stripe unless others are documented).

The standard calls::

    tilt = imu_tilt(imu, t_vehicle)                                  # roll, pitch at the frames [rad]
    heading, confidence = track_heading(px, xy, depth, tilt, hom, camera, n_water, fps, settings)

The stripe runs on the hull from the top towards the front (body +x). The detector measures the centroid
of its dark image inside the outline (:func:`odin_id.video.detect.marker_centroid`); :func:`tilt_marker`
re-reads it at the IMU's tilt with the thruster mounts' band left out; :func:`pool_heading` finds the yaw
whose predicted stripe centroid lies nearest the measured one; :func:`heading_outliers` flags headings that
depart from their neighbours'. A heading is left empty (NaN, confidence 0) where it cannot be trusted:
flagged, not guessed.

Markings documented in experiment.toml (``[[vehicle.markings]]``, :class:`odin_id.runs.Marking`) are
matched as an image instead: :func:`marking_scores` correlates the marker response with the predicted
image of the markings at each trial yaw (:func:`marking_mask` on the hull normals the pixels see), and
:func:`marking_heading` takes the best yaw. The same match checks the stripe centroid's heading where no
markings are documented, so a hull painted otherwise gives no heading rather than a wrong one
(docs/tracking.md, "Markings").
"""

from __future__ import annotations

import math

import numpy as np

from odin_id.params import HULL_RADIUS_M
from odin_id.runs import DEFAULT_MARKINGS
from odin_id.video.calibration import pixels_to_surface, refracted_directions, surface_crossing
from odin_id.video.detect import SphereDetection, marker_centroid
from odin_id.video.geometry import project_hull_points

__all__ = [
    "MARKING_ERROR_PX",
    "MAX_MARKING_HEADING_DEG",
    "MIN_MARKING_SCORE",
    "MOUNT_BAND_DEG",
    "STRIPE",
    "marking_heading",
    "marking_mask",
    "marking_polarity",
    "marking_scores",
    "yaw_markings",
    "heading_outliers",
    "imu_tilt",
    "pool_heading",
    "tilt_marker",
    "track_heading",
]


STRIPE = DEFAULT_MARKINGS
"""ODIN's own marking, assumed where none are documented (:data:`odin_id.runs.DEFAULT_MARKINGS`)."""


def imu_tilt(imu, t_vehicle):
    """Roll and pitch [rad], shape (n, 2), of an IMU log (dict of arrays or DataFrame with t_s, roll_rad,
    pitch_rad) interpolated at the given vehicle times."""
    t = imu["t_s"]
    return np.column_stack(
        [np.interp(t_vehicle, t, imu["roll_rad"]), np.interp(t_vehicle, t, imu["pitch_rad"])]
    )


MIN_MARKING_SCORE = 0.45
"""Lowest normalised correlation (:func:`marking_scores`) of the marker response with the predicted image
of the markings at the best yaw for a heading to be reported; and the best score at a yaw more than 30 deg
away must stay below half the best (else the image is ambiguous)."""


MARKING_ERROR_PX = 0.6
"""Error [px] assumed for the image of a documented marking (the filter's response is a few pixels wide,
its centroid good to about half a pixel on a small sphere)."""

MAX_MARKING_HEADING_DEG = 4.0
"""A documented marking's heading is reported only where :data:`MARKING_ERROR_PX` moves it by at most
this much (its predicted image moves at least MARKING_ERROR_PX per this many degrees of yaw)."""


def track_heading(px, xy, depth_m, tilt_rad, homography, camera, n_water, fps, settings, markings=None):
    """Pool-frame heading [rad] and its confidence (0..1) per frame of a pixel track.

    Without `markings` (not documented), the hull is taken to carry ODIN's stripe: the heading is that
    of the stripe centroid (:func:`pool_heading`), kept only where the stored marker response also
    matches the stripe's predicted image at a yaw within `heading_outlier_deg` of it
    (:func:`marking_heading`, :data:`MIN_MARKING_SCORE`): on a hull painted otherwise no heading is
    reported rather than a wrong one. With documented `markings`, the heading is the yaw whose predicted
    image of them matches the response best (:func:`marking_heading`); none where no stripe or patch
    gives the yaw (a band does not), or where the match is poor or ambiguous.

    Parameters
    ----------
    px : odin_id.video.track.PixelTrack
    xy : ndarray (n, 2)
        Pool position of the sphere's centre [m].
    depth_m : ndarray (n,)
    tilt_rad : ndarray (n, 2) or None
        Roll and pitch [rad] (:func:`imu_tilt`); None without an IMU log (the vehicle taken as level).
    homography, camera : as for :func:`odin_id.video.geometry.image_to_pool`
    n_water : float
        Refractive index the rays are bent with (1: no refraction).
    fps : float
        Frame rate [1/s] (the outlier window is +-1/3 s).
    settings : odin_id.video.track.TrackerSettings
        ``heading_sensitivity``, ``heading_tilt_deg``, ``min_heading_confidence``, ``heading_outlier_deg``.
    markings : sequence of Marking, optional
        What is painted on the hull (:class:`odin_id.runs.Marking`, ``[[vehicle.markings]]``); the
        marker responses in `px` must be of their polarity (:func:`marking_polarity`).

    Returns
    -------
    heading, confidence : ndarray (n,)
        NaN and 0 where the heading is not trusted.
    """
    st = settings
    centre = np.column_stack([xy, depth_m])
    if markings is not None:
        return _documented_heading(px, centre, tilt_rad, homography, camera, n_water, fps, st, markings)
    mu, mv, mconf = px.marker_u_px, px.marker_v_px, px.marker_confidence
    if tilt_rad is not None:  # the thruster mounts' band left out where tilted
        mu, mv, mconf = tilt_marker(px, np.column_stack([xy, depth_m]), tilt_rad, homography, camera, n_water)
    heading, sens = pool_heading(
        xy,
        depth_m,
        np.column_stack([mu, mv]),
        homography,
        camera,
        n_water,
        tilt_rad=tilt_rad,
        return_sensitivity=True,
    )
    # observability: a level vehicle's stripe centroid moves ~0.35 radii per radian of yaw
    hconf = np.where(
        np.isfinite(heading),
        mconf * np.clip(np.nan_to_num(sens) / (st.heading_sensitivity * px.radius_px), 0.0, 1.0),
        0.0,
    )
    if tilt_rad is not None:
        t_full, t_zero = st.heading_tilt_deg
        tilt_deg = np.degrees(np.hypot(tilt_rad[:, 0], tilt_rad[:, 1]))
        hconf = hconf * np.clip((t_zero - tilt_deg) / max(t_zero - t_full, 1e-9), 0.0, 1.0)
    weak = hconf < st.min_heading_confidence  # flagged, not guessed
    if px.marker_response is not None:  # the stripe must be what the response shows
        th, best, rival = marking_heading(px, centre, tilt_rad, homography, camera, STRIPE, n_water)
        agree = np.abs(np.angle(np.exp(1j * (th - heading)))) <= np.radians(st.heading_outlier_deg)
        weak |= ~((best >= MIN_MARKING_SCORE) & (rival < 0.5 * best) & agree)
    weak |= heading_outliers(
        np.where(weak, np.nan, heading), max(1, int(round(fps / 3))), st.heading_outlier_deg
    )
    heading[weak] = np.nan
    hconf[weak] = 0.0
    return heading, hconf


def _documented_heading(px, centre, tilt_rad, homography, camera, n_water, fps, st, markings):
    """track_heading's heading from documented markings (see there)."""
    n = px.n_frames
    if px.marker_response is None or not yaw_markings(markings):
        return np.full(n, np.nan), np.zeros(n)
    heading, best, rival, sens = marking_heading(
        px, centre, tilt_rad, homography, camera, markings, n_water, return_sensitivity=True
    )
    ok = np.isfinite(heading) & (best >= MIN_MARKING_SCORE) & (rival < 0.5 * best)
    # a centroid error of MARKING_ERROR_PX must not be more than MAX_MARKING_HEADING_DEG of heading
    ok &= sens * np.radians(MAX_MARKING_HEADING_DEG) >= MARKING_ERROR_PX
    hconf = np.where(ok, np.clip((best - rival) / 0.5, 0.0, 1.0), 0.0)
    if tilt_rad is not None:  # as for the stripe: tilted frames are noisier, none above ~37 deg
        t_full, t_zero = st.heading_tilt_deg
        tilt_deg = np.degrees(np.hypot(tilt_rad[:, 0], tilt_rad[:, 1]))
        hconf = hconf * np.clip((t_zero - tilt_deg) / max(t_zero - t_full, 1e-9), 0.0, 1.0)
    weak = ~ok | (hconf < st.min_heading_confidence)
    weak |= heading_outliers(
        np.where(weak, np.nan, heading), max(1, int(round(fps / 3))), st.heading_outlier_deg
    )
    heading[weak] = np.nan
    hconf[weak] = 0.0
    return heading, hconf


def heading_outliers(heading, half_window, max_dev_deg=15.0):
    """Frames whose heading [rad] departs from its neighbours' by more than `max_dev_deg`.

    For each frame the median of the wrapped differences to the finite headings within `half_window`
    frames either side (itself excluded) is taken; frames with fewer than two neighbours are kept.

    Returns
    -------
    ndarray of bool (n,)
    """
    h = np.asarray(heading, float)
    n = len(h)
    out = np.zeros(n, bool)
    w = int(half_window)
    if n == 0 or w < 1:
        return out
    pad = np.concatenate([np.full(w, np.nan), h, np.full(w, np.nan)])
    offs = np.concatenate([np.arange(-w, 0), np.arange(1, w + 1)])
    nb = pad[np.arange(n)[:, None] + w + offs[None, :]]  # (n, 2w) neighbours, NaN outside
    d = np.angle(np.exp(1j * (nb - h[:, None])))
    d[~np.isfinite(nb)] = np.nan
    cnt = np.sum(np.isfinite(d), axis=1)
    check = np.isfinite(h) & (cnt >= 2)
    if check.any():
        med = np.nanmedian(d[check], axis=1)
        out[np.flatnonzero(check)] = np.abs(med) > np.radians(max_dev_deg)
    return out


MOUNT_BAND_DEG = 24.0
"""Half-width [deg] of the band around the body's equator left out of the heading-marker search at large
tilt: ODIN's thruster mounts (dark discs of ~17 deg radius on the equator) enter the search disc there."""


def tilt_marker(
    px,
    centre_xyz,
    tilt_rad,
    homography,
    camera,
    n_water=1.333,
    band_deg=MOUNT_BAND_DEG,
    min_tilt_deg=10.0,
    radius_m=HULL_RADIUS_M,
    ring=0.75,
):
    """Heading-marker centroids re-read at the IMU tilt, with the thruster mounts' band left out.

    The dark thruster mounts sit on the body's equator, at the limb when ODIN is level (outside the
    marker search disc). Tilted by more than ~20 deg, the equator on the raised side comes into the disc and
    the mounts, darker than the stripe, pull the centroid towards them (a heading bias; the size measured
    is in benchmarks/RESULTS.md). For each frame tilted by at least `min_tilt_deg`, every pixel of the stored marker
    response (:attr:`PixelTrack.marker_response`) inside the marker search disc (`ring` radii, one pixel
    to spare; marker_centroid looks nowhere else) is traced through the surface (refraction) to the hull;
    where the hull normal is within `band_deg` of the body's equatorial plane (yaw does not matter: the
    band is the same at any heading) the pixel is left out, and the centroid is taken again
    (:func:`odin_id.video.detect.marker_centroid`).

    Parameters
    ----------
    px : PixelTrack
    centre_xyz : ndarray (n, 3)
        Sphere centre (pool x, y and depth) per frame [m].
    tilt_rad : ndarray (n, 2)
        Roll and pitch [rad].
    homography, camera : as for :func:`image_to_pool`

    Returns
    -------
    u, v, confidence : ndarray (n,)
        The marker centroid [px] and its confidence (those of `px` where not re-read).
    """

    mu, mv, mc = px.marker_u_px.copy(), px.marker_v_px.copy(), px.marker_confidence.copy()
    resp = px.marker_response or [None] * px.n_frames
    tilt_deg = np.degrees(np.hypot(tilt_rad[:, 0], tilt_rad[:, 1]))
    todo = [
        k
        for k in range(px.n_frames)
        if resp[k] is not None and tilt_deg[k] >= min_tilt_deg and np.all(np.isfinite(centre_xyz[k]))
    ]
    if not todo:
        return mu, mv, mc
    grids, owner, discs = [], [], []
    for k in todo:
        r, x0, y0 = resp[k]
        yy, xx = np.mgrid[y0 : y0 + r.shape[0], x0 : x0 + r.shape[1]]
        disc = (xx - px.u_px[k]) ** 2 + (yy - px.v_px[k]) ** 2 < (ring * px.radius_px[k] + 1.0) ** 2
        discs.append(disc)
        grids.append(np.column_stack([xx[disc], yy[disc]]).astype(float))
        owner.append(np.full(grids[-1].shape[0], k))
    uv, owner = np.vstack(grids), np.concatenate(owner)
    S = pixels_to_surface(uv, homography, camera.matrix, camera.distortion)
    d = refracted_directions(S, camera.position_m, n_water)
    oc = np.column_stack([S, np.zeros(len(S))]) - centre_xyz[owner]
    b = np.einsum("ij,ij->i", d, oc)
    disc = b * b - (np.einsum("ij,ij->i", oc, oc) - radius_m**2)
    t = -b - np.sqrt(np.where(disc >= 0, disc, np.nan))
    nrm = (oc + t[:, None] * d) / radius_m
    roll, pitch = tilt_rad[owner, 0], tilt_rad[owner, 1]
    # body z of the normal: n . (Ry(pitch) Rx(roll))[:, 2], the same at any yaw
    nz = (
        nrm[:, 0] * np.sin(pitch) * np.cos(roll)
        - nrm[:, 1] * np.sin(roll)
        + nrm[:, 2] * np.cos(pitch) * np.cos(roll)
    )
    band = np.abs(nz) < np.sin(np.radians(band_deg))
    start = 0
    for k, disc, uv_k in zip(todo, discs, grids):
        r, x0, y0 = resp[k]
        ex = np.zeros(r.shape, bool)
        ex[disc] = band[start : start + len(uv_k)]
        start += len(uv_k)
        det = SphereDetection(True, 0, "", float(px.u_px[k]), float(px.v_px[k]), float(px.radius_px[k]))
        mk = marker_centroid(r.astype(np.float32), x0, y0, det, ring=ring, exclude=ex)
        mu[k], mv[k], mc[k] = mk.u_px, mk.v_px, mk.confidence
    return mu, mv, mc


def _stripe_centroid(tilt_rad, view, psi, ring=0.75, stripe_end_deg=81.0, n_samples=96):
    """Unit-sphere centroid of the heading stripe's part the camera sees, per frame and trial yaw.

    The stripe runs in the body x-z plane from the top (body -z) to `stripe_end_deg` from it, towards
    body +x. At the frame's roll, pitch and each trial yaw, the stripe points facing the camera (unit
    normal n with n.v > 0, v the refracted ray towards the camera) and inside `ring` radii of the centre
    across the line of sight (the marker search disc: |n - (n.v) v| < ring, i.e. n.v > sqrt(1 - ring^2)
    for unit vectors) are averaged, weighted by their foreshortening n.v.

    Parameters
    ----------
    tilt_rad : ndarray (n, 2)
        Roll and pitch [rad] (Z-Y-X Euler angles).
    view : ndarray (n, 3)
        Unit vector from the sphere centre along the ray to the camera (pool frame, z down).
    psi : ndarray (g,)
        Trial yaws [rad].

    Returns
    -------
    ndarray (n, g, 3), NaN where no stripe point is seen.
    """
    th = np.radians(np.linspace(0.0, stripe_end_deg, n_samples))
    nb = np.stack([np.sin(th), np.zeros_like(th), -np.cos(th)], axis=1)  # (K, 3) body frame
    roll, pitch = tilt_rad[:, 0], tilt_rad[:, 1]
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    R = np.empty((len(roll), 3, 3))  # Ry(pitch) Rx(roll)
    R[:, 0] = np.stack([cp, sp * sr, sp * cr], axis=1)
    R[:, 1] = np.stack([np.zeros_like(cr), cr, -sr], axis=1)
    R[:, 2] = np.stack([-sp, cp * sr, cp * cr], axis=1)
    q = np.einsum("nij,kj->nki", R, nb)  # (n, K, 3) level-yaw stripe
    cs, sn = np.cos(psi), np.sin(psi)
    # Rz(psi) q . v = q . Rz(-psi) v: the view turned back by each trial yaw, (n, 3, g)
    vx, vy, vz = view[:, 0:1], view[:, 1:2], view[:, 2:3]
    vr = np.stack([cs * vx + sn * vy, -sn * vx + cs * vy, np.broadcast_to(vz, (len(view), len(psi)))], axis=1)
    nv = q @ vr  # (n, K, g)
    w = np.where(nv > math.sqrt(max(1.0 - ring * ring, 0.0)), nv, 0.0)
    ws = w.sum(axis=1)  # (n, g)
    m = np.swapaxes(w, 1, 2) @ q  # (n, g, 3) in the level-yaw frame
    g = np.empty_like(m)
    g[..., 0] = cs * m[..., 0] - sn * m[..., 1]
    g[..., 1] = sn * m[..., 0] + cs * m[..., 1]
    g[..., 2] = m[..., 2]
    g /= np.where(ws > 0, ws, 1.0)[..., None]
    g[ws <= 0] = np.nan
    return g


def pool_heading(
    xy,
    depth_m,
    marker_px,
    homography,
    camera,
    n_water=1.333,
    radius_m=HULL_RADIUS_M,
    polar_deg=45.0,
    n_grid=72,
    tilt_rad=None,
    return_sensitivity=False,
):
    """Pool-frame heading [rad] from the image of ODIN's heading stripe.

    The stripe runs on the hull from the top towards the front (body +x). For each trial yaw, the centroid
    of its part seen along the refracted line of sight at the frame's roll and pitch
    (:func:`_stripe_centroid`) is projected through refraction and the homography; the heading is the
    yaw whose predicted centroid lies nearest the measured one in pixels (grid of `n_grid`, then refined
    by a parabola). `polar_deg` (a fixed point of the level hull, that far from its top towards the
    front) is only the fallback where no stripe point would be visible.

    Parameters
    ----------
    xy : ndarray (n, 2)
        Pool position of the sphere centre [m].
    depth_m : ndarray (n,)
    marker_px : ndarray (n, 2)
        Measured stripe centroid, raw pixels (NaN: none).
    homography, camera : as for :func:`image_to_pool`
    tilt_rad : ndarray (n, 2), optional
        Roll and pitch [rad] of each frame (from the IMU). When given, the stripe point is the centroid of
        the stripe's visible part at that attitude (:func:`_stripe_centroid`) instead of the level hull
        point at `polar_deg`: a pitch of tens of degrees otherwise turns the measured direction by tens of
        degrees.
    return_sensitivity : bool, default False
        Also return how far the predicted centroid moves per radian of yaw at the solution [px/rad]: the
        heading's observability (a centroid error e [px] is a heading error of about e / sensitivity). It
        falls to a fraction of a pixel per radian at some attitudes (pitched by ~30 deg along the line of
        sight the visible stripe hardly moves as the vehicle turns).

    Returns
    -------
    ndarray (n,) [rad], NaN where there is no marker (and the sensitivity (n,) [px/rad] if asked).
    """
    n = len(xy)
    out = np.full(n, np.nan)
    m = np.all(np.isfinite(xy), axis=1) & np.all(np.isfinite(marker_px), axis=1) & np.isfinite(depth_m)
    if not m.any():
        return out
    c = np.column_stack([xy[m], depth_m[m]])
    psi = np.arange(n_grid) * (2 * np.pi / n_grid)

    tilt = np.zeros((len(c), 2)) if tilt_rad is None else np.nan_to_num(np.asarray(tilt_rad, float)[m])
    sxy = surface_crossing(c, camera.position_m, n_water)
    view = np.column_stack([sxy - c[:, :2], -c[:, 2]])
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    dirs = np.empty((len(c), n_grid, 3))
    for i0 in range(0, len(c), 200):  # (frames, yaws, samples, 3) blocks stay small
        dirs[i0 : i0 + 200] = _stripe_centroid(tilt[i0 : i0 + 200], view[i0 : i0 + 200], psi)
    bad = ~np.all(np.isfinite(dirs), axis=2)
    b = np.radians(polar_deg)
    dirs[bad] = np.column_stack(
        [np.cos(psi) * np.sin(b), np.sin(psi) * np.sin(b), -np.cos(b) * np.ones_like(psi)]
    )[np.nonzero(bad)[1]]
    P = (c[:, None, :] + radius_m * dirs).reshape(-1, 3)
    P[:, 2] = np.maximum(P[:, 2], 0.0)
    img = project_hull_points(P, homography, camera, n_water).reshape(-1, n_grid, 2)
    meas = marker_px[m]
    cost = np.sum((img - meas[:, None, :]) ** 2, axis=2)
    k = np.argmin(cost, axis=1)
    rows = np.arange(len(k))
    c0, c1, c2 = cost[rows, (k - 1) % n_grid], cost[rows, k], cost[rows, (k + 1) % n_grid]
    den = c0 - 2 * c1 + c2
    off = np.where(den > 0, np.clip(0.5 * (c0 - c2) / np.where(den > 0, den, 1), -0.5, 0.5), 0.0)
    out[m] = np.angle(np.exp(1j * (psi[k] + off * (2 * np.pi / n_grid))))
    if not return_sensitivity:
        return out
    sens = np.full(n, np.nan)
    step = np.linalg.norm(img[rows, (k + 1) % n_grid] - img[rows, (k - 1) % n_grid], axis=1)
    sens[m] = step / (2 * (2 * np.pi / n_grid))
    return out, sens


def _body_rotation(tilt_rad):
    """Ry(pitch) Rx(roll) per frame, (n, 3, 3): the body-to-level rotation (yaw left out)."""
    roll, pitch = np.asarray(tilt_rad, float)[:, 0], np.asarray(tilt_rad, float)[:, 1]
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    R = np.empty((len(roll), 3, 3))
    R[:, 0] = np.stack([cp, sp * sr, sp * cr], axis=1)
    R[:, 1] = np.stack([np.zeros_like(cr), cr, -sr], axis=1)
    R[:, 2] = np.stack([-sp, cp * sr, cp * cr], axis=1)
    return R


def marking_mask(nb, markings):
    """Which body-frame unit normals `nb` (..., 3; z down) lie on one of `markings`.

    Parameters
    ----------
    nb : ndarray (..., 3)
    markings : sequence of Marking
        Each with ``kind`` ("stripe": a meridian at ``azimuth_deg`` from the top down to ``elevation_deg``,
        ``extent_deg`` either side; "patch": a disc of angular radius ``extent_deg`` around the direction
        (``azimuth_deg``, ``elevation_deg``); "band": within ``extent_deg`` of the latitude
        ``elevation_deg``). Azimuth from body +x towards +y, elevation above the body equator (90: top).

    Returns
    -------
    ndarray of bool (...)
    """
    out = np.zeros(nb.shape[:-1], bool)
    up = -nb[..., 2]  # sin(elevation)
    for mk in markings:
        az, el, ext = np.radians([mk.azimuth_deg, mk.elevation_deg, mk.extent_deg])
        if mk.kind == "band":
            lat = np.arcsin(np.clip(up, -1.0, 1.0))
            out |= np.abs(lat - el) <= ext
        elif mk.kind == "patch":
            c = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
            out |= nb @ c >= np.cos(ext)
        elif mk.kind == "stripe":
            across = -np.sin(az) * nb[..., 0] + np.cos(az) * nb[..., 1]  # out of the meridian's plane
            along = np.cos(az) * nb[..., 0] + np.sin(az) * nb[..., 1]
            out |= (np.abs(across) <= np.sin(ext)) & (along >= 0) & (up >= np.sin(el))
        else:
            raise ValueError(f"marking kind {mk.kind!r}: expected stripe, patch or band")
    return out


def yaw_markings(markings):
    """The markings that tell the yaw: stripes and patches (a band about the yaw axis looks the same at
    every heading, so it gives none)."""
    return tuple(mk for mk in markings if mk.kind != "band")


def marking_polarity(markings):
    """-1 (dark) or +1 (bright): the polarity of the first yaw-giving marking, the one the marker filter
    looks for (0 when no marking gives the yaw)."""
    ym = yaw_markings(markings)
    if not ym:
        return 0
    return -1 if ym[0].polarity == "dark" else 1


def marking_scores(
    resp,
    x0,
    y0,
    centre_px,
    radius_px,
    centre_xyz,
    tilt_rad,
    homography,
    camera,
    markings,
    psi,
    n_water=1.333,
    ring=0.9,
    radius_m=HULL_RADIUS_M,
    max_pixels=1600,
    return_centroids=False,
):
    """How well the marker filter response of one frame matches the predicted image of `markings`, per
    trial yaw.

    Every pixel of `resp` within `ring` radii of the outline centre is traced through the surface
    (refraction) to the hull; its normal, turned into the body frame at the frame's roll, pitch and each
    trial yaw, is on a marking or not (:func:`marking_mask`, the markings of the filter's polarity only).
    The score is the normalised correlation of the response (its median removed, clipped at 0) with the
    yaw-varying part of that predicted mask (the mask minus its mean over the trial yaws): what looks
    the same at every yaw (a highlight, a band, a marking never seen) adds nothing.

    Parameters
    ----------
    resp : ndarray (m, m)
        Marker filter response (:func:`odin_id.video.detect.marker_response`); (x0, y0) its first pixel.
    centre_px : (float, float)
    radius_px : float
    centre_xyz : ndarray (3,)
        Sphere centre (pool x, y, depth) [m].
    tilt_rad : (float, float)
        Roll, pitch [rad].
    homography, camera : as for :func:`image_to_pool`
    markings : sequence of Marking
        The yaw-giving markings of the response's polarity.
    psi : ndarray (g,)
        Trial yaws [rad].
    max_pixels : int, default 1600
        At most about this many pixels are traced (a regular subgrid of the disc beyond).
    return_centroids : bool, default False
        Also return the predicted markings' image centroid per trial yaw, (g, 2) [px] (NaN where none).

    Returns
    -------
    ndarray (g,) in [-1, 1], NaN where no marking is predicted to be seen at any trial yaw.
    """
    r = np.asarray(resp, float)
    yy, xx = np.mgrid[y0 : y0 + r.shape[0], x0 : x0 + r.shape[1]]
    disc = (xx - centre_px[0]) ** 2 + (yy - centre_px[1]) ** 2 < (ring * radius_px) ** 2
    step = int(np.ceil(np.sqrt(disc.sum() / max_pixels)))
    if step > 1:  # a large sphere: a regular subgrid (the filter's features are a third of the radius)
        disc &= ((yy - y0) % step == 0) & ((xx - x0) % step == 0)
    uv = np.column_stack([xx[disc], yy[disc]]).astype(float)
    nan = np.full(len(psi), np.nan)
    if return_centroids:
        nan = (nan, np.full((len(psi), 2), np.nan))
    if len(uv) < 10:
        return nan
    S = pixels_to_surface(uv, homography, camera.matrix, camera.distortion)
    d = refracted_directions(S, camera.position_m, n_water)
    oc = np.column_stack([S, np.zeros(len(S))]) - np.asarray(centre_xyz, float)
    b = np.einsum("ij,ij->i", d, oc)
    dd = b * b - (np.einsum("ij,ij->i", oc, oc) - radius_m**2)
    hit = dd >= 0
    t = -b[hit] - np.sqrt(dd[hit])
    n = (oc[hit] + t[:, None] * d[hit]) / radius_m  # pool-frame normals
    val = r[disc][hit]
    if len(val) < 10:
        return nan
    val = np.maximum(val - np.median(val), 0.0)
    Rt = _body_rotation(np.asarray(tilt_rad, float)[None])[0].T
    cs, sn = np.cos(psi), np.sin(psi)
    # body normal at yaw psi: (Ry Rx)^T Rz(psi)^T n
    nl = np.stack(
        [cs[:, None] * n[:, 0] + sn[:, None] * n[:, 1], -sn[:, None] * n[:, 0] + cs[:, None] * n[:, 1]],
        axis=-1,
    )
    nl = np.concatenate([nl, np.broadcast_to(n[:, 2], nl.shape[:2])[..., None]], axis=-1)  # (g, N, 3)
    M = marking_mask(nl @ Rt.T, markings).astype(float)
    T = M - M.mean(axis=0, keepdims=True)
    tn = np.linalg.norm(T, axis=1)
    vn = np.linalg.norm(val)
    if vn <= 0 or not np.any(tn > 0):
        return nan
    s = (T @ val) / np.where(tn > 0, tn * vn, 1.0)
    s[tn <= 0] = np.nan
    if not return_centroids:
        return s
    m = M.sum(axis=1)
    cen = (M @ uv[hit]) / np.where(m > 0, m, 1.0)[:, None]
    cen[m <= 0] = np.nan
    return s, cen


def marking_heading(
    px,
    centre_xyz,
    tilt_rad,
    homography,
    camera,
    markings,
    n_water=1.333,
    n_grid=72,
    ring=0.9,
    return_sensitivity=False,
):
    """Pool-frame heading [rad] per frame from the documented `markings`, by matching the predicted image.

    For every frame with a stored marker response (:attr:`PixelTrack.marker_response`, of the yaw-giving
    markings' polarity), :func:`marking_scores` is evaluated on a grid of `n_grid` trial yaws; the
    heading is the best one (refined by a parabola).

    Returns
    -------
    heading : ndarray (n,) [rad], NaN where no score
    best : ndarray (n,)
        The best score (normalised correlation, 0 where none).
    rival : ndarray (n,)
        The best score further than 30 deg from the best yaw (how well another heading would do).
    sensitivity : ndarray (n,), only with `return_sensitivity`
        How far the predicted markings' image centroid moves per radian of yaw at the best yaw [px/rad]
        (0 where none): a centroid error of e px is a heading error of about e / sensitivity.
    """
    n = px.n_frames
    heading, best, rival = np.full(n, np.nan), np.zeros(n), np.zeros(n)
    sens = np.zeros(n)
    pol = marking_polarity(markings)
    ym = [mk for mk in yaw_markings(markings) if (-1 if mk.polarity == "dark" else 1) == pol]
    resp = px.marker_response or [None] * n
    if not ym:
        return heading, best, rival
    tilt = np.zeros((n, 2)) if tilt_rad is None else np.nan_to_num(np.asarray(tilt_rad, float))
    psi = np.arange(n_grid) * (2 * np.pi / n_grid)
    far = np.abs(np.angle(np.exp(1j * (psi[:, None] - psi[None, :])))) > np.radians(30.0)
    for k in range(n):
        if resp[k] is None or not np.all(np.isfinite(centre_xyz[k])):
            continue
        r, x0, y0 = resp[k]
        s = marking_scores(
            r,
            x0,
            y0,
            (px.u_px[k], px.v_px[k]),
            px.radius_px[k],
            centre_xyz[k],
            tilt[k],
            homography,
            camera,
            ym,
            psi,
            n_water=n_water,
            ring=ring,
            return_centroids=True,
        )
        s, cen = s
        if not np.any(np.isfinite(s)):
            continue
        s = np.nan_to_num(s, nan=-1.0)
        j = int(np.argmax(s))
        c0, c1, c2 = s[(j - 1) % n_grid], s[j], s[(j + 1) % n_grid]
        den = c0 - 2 * c1 + c2
        off = float(np.clip(0.5 * (c0 - c2) / den, -0.5, 0.5)) if den < 0 else 0.0
        heading[k] = np.angle(np.exp(1j * (psi[j] + off * 2 * np.pi / n_grid)))
        best[k] = c1
        rival[k] = float(np.max(s[far[j]]))
        step = np.linalg.norm(cen[(j + 1) % n_grid] - cen[(j - 1) % n_grid])
        sens[k] = step / (2 * (2 * np.pi / n_grid)) if np.isfinite(step) else 0.0
    if return_sensitivity:
        return heading, best, rival, sens
    return heading, best, rival
