"""Tracking ODIN through an overhead pool video: pixels per frame, then the pool frame.

The standard calls::

    result = track_run("RUN")                       # read the run, track, geometry, clock
    write_track(result, "RUN")                      # RUN/derived/track.csv + track.json (atomic)
    result.frame[["t_s", "x_m", "y_m"]]             # the track (pool frame, vehicle clock)

    px = track_pixels(read_frames(path), n_frames, bg, radius_px=12.0)   # the pixel tracker alone (video.frames)

Stages
------
1. **Background** (:func:`video.detect.background_model`) from frames sampled across the video, then
   cleaned of the vehicle where it was found in them (:func:`video.detect.clean_background`).
2. **Pixel tracking** (:func:`track_pixels`): a constant-velocity Kalman filter in the image predicts
   the sphere; the sphere is measured near the prediction (only ~2000 pixels read); the measurement is
   accepted when it passes the detector's tests and falls inside the gate (Mahalanobis distance of the
   innovation). When it fails, the frame is flagged lost (not guessed) and the filter coasts; after
   `coast_s` the whole frame is searched again (re-acquisition). A new lock is confirmed by
   `confirm_frames` consistent detections, so a glare blob that looks round for a frame is not a track.
3. **Geometry** (:mod:`video.calibration` only): undistort, surface homography (RANSAC) from the
   correspondences in experiment.toml, then Snell refraction down to the depth logged at the frame's
   vehicle time (the sphere's centre is at the logged depth).
4. **Clock** (:mod:`video.clock`): without ``video.start_s`` the offset is estimated.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import sys
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from odin_id.video.detect import (
    CHANNELS,
    DetectorSettings,
    SphereDetection,
    background_model,
    clean_background,
    find_candidates,
    find_resting_vehicle,
    marker_centroid,
    marker_response,
    measure_sphere,
    to_gray,
    vehicle_channel,
)
from odin_id.video.frames import VideoFrames, frame_digest, probe_video, sample_frames

__all__ = [
    "TRACK_COLUMNS",
    "SPHERE_RADIUS_M",
    "REFRACTION_MODELS",
    "TrackerSettings",
    "PixelTrack",
    "TrackResult",
    "track_pixels",
    "track_run",
    "write_track",
    "sphere_radius_px",
    "silhouette_offset_px",
    "image_to_pool",
    "pool_heading",
    "heading_outliers",
    "project_hull_points",
    "water_mask",
    "tilt_marker",
    "MOUNT_BAND_DEG",
]

TRACK_COLUMNS = ("t_s", "frame", "u_px", "v_px", "x_m", "y_m", "heading_rad", "confidence", "lost")
SPHERE_RADIUS_M = 0.325
"""ODIN's hull radius [m] (65 cm sphere)."""

REFRACTION_MODELS = {
    "snell": "the ray through the surface point is bent by Snell's law (n from [pool]) and followed to the depth",
    "straight": "no refraction: the ray is followed straight down to the depth (n = 1)",
    "surface": "no depth correction at all: the surface point under the image ray",
}


@dataclass(frozen=True)
class TrackerSettings:
    """Settings of the pixel tracker.

    Attributes
    ----------
    accel_px : float, default 0.05
        Process noise: standard deviation of the image acceleration [px/frame^2].
    meas_px : float, default 0.3
        Measurement noise of the sphere's centre [px].
    gate_sigma : float, default 4.0
        Gate on the innovation's Mahalanobis distance.
    coast_s : float, default 0.5
        How long to coast on the prediction before searching the whole frame [s].
    confirm_frames : int, default 3
        Consistent detections that confirm a new lock.
    background_samples : int, default 15
        Frames sampled across the video for the background.
    marker_polarity : int, default -1
        The heading marker is darker (-1) or brighter (+1) than the hull (in grey levels).
    channel : str, default "opponent"
        Image the sphere is detected in (video.detect.CHANNELS): "opponent" (R - B) or "luma".
    refine_luma : bool, default True
        Refine each colour detection on the grey level (full resolution in compressed video).
    min_heading_confidence : float, default 0.1
        Headings with a lower marker confidence are left empty.
    heading_tilt_deg : (float, float), default (8, 40)
        The heading confidence tapers linearly from 1 at the first IMU tilt (hypot of roll and pitch) to 0
        at the second (below `min_heading_confidence`, about 37 deg, the heading is left empty). With the
        stripe model (:func:`pool_heading` with `tilt_rad`) and the thruster mounts' band left out of the
        marker (:func:`tilt_marker`), the packaged plan run's heading errors were median |e| 3.0 deg below
        8 deg of tilt and 7.0 deg (90th percentile 18 deg, no bias) at 25-35 deg, so a tilted frame's heading
        is kept with a confidence of ~0.3 there (fusion divides the heading noise by the confidence: 3.3x
        the level noise, against a measured 2.3x, on the safe side).
    heading_sensitivity : float, default 0.3
        The heading confidence is also scaled by min(1, s / (this x radius)), s the predicted stripe
        centroid's motion per radian of yaw at the frame's attitude (``pool_heading(...,
        return_sensitivity=True)``): a level vehicle's moves ~0.35 radii per radian; at some tilts it barely
        moves and a sub-pixel centroid error becomes tens of degrees.
    heading_outlier_deg : float, default 15
        A heading further than this from the circular median of the headings within +-0.33 s (an
        outline clipped by glare, a stripe lost in blur) is left empty (:func:`heading_outliers`).
    colour_check_every : int, default 1
        While the lock is steady, run the colour check on every n-th frame only and let a grey-level fit
        from the prediction measure the others: faster, but on the 640x360 mp4v test run n = 3 raised
        the RMSE from 1.9 to 2.1 cm, so the default checks every frame.
    snap_markings : bool, default True
        Snap the clicked calibration pixels to the markings seen in the video before the homography is
        refitted; kept only when it fits better (:func:`snap_markings`).
    read_ahead_mb : float, default 512
        Memory for frames decoded ahead [MB]: ``track_run`` starts decoding the video for tracking before it
        builds the background, so the first frames (about 370 of 1280x720 4:2:0, shared by the parts) are
        decoded during the set-up.
    segments : int, default 2
        The video is cut into this many consecutive parts (each at least `segment_min_s` long), decoded by as many
        decoders and tracked in parallel (`segment_processes`; each part acquires the vehicle afresh). A part
        that starts by seeking is checked against the frame the previous part's decoder reaches there and is
        decoded sequentially if they differ.
    segment_min_s : float, default 5
        Shortest part [s] (shorter videos are tracked in one pass).
    segment_processes : bool, default True
        Track the parts after the first in forked processes (Linux), so that the tracker's
        Python work, not only the decoding, runs on every core; each part's reader starts decoding at
        the fork, during the set-up. False: one process, the parts' trackers stepped in turn by one thread.
    decoder_threads : int, default 0
        FFmpeg's own decoding threads per part's reader (video.frames.VideoFrames; 0: none when the video is
        cut in parts, one reader per core, else FFmpeg's choice for the machine; 1: none).
    decoder_nice : int, default 4
        The readers' threads run this many nice levels below the tracking (video.frames.VideoFrames): the
        set-up on the main thread then gets a core of its own while the readers decode ahead on the other.
        On the 20 s benchmark run (in-process, alternating, 19:54 UTC, a fast minute) the set-up took
        0.35 s instead of 0.48 s and the whole 411 instead of 394 frames/s; under load from other
        processes it made no difference to the total (the readers then also yield to those).
    detector : DetectorSettings
    """

    accel_px: float = 0.05
    meas_px: float = 0.3
    gate_sigma: float = 4.0
    coast_s: float = 0.5
    confirm_frames: int = 3
    background_samples: int = 15
    marker_polarity: int = -1
    channel: str = "opponent"
    refine_luma: bool = True
    min_heading_confidence: float = 0.1
    heading_tilt_deg: tuple = (8.0, 40.0)
    heading_outlier_deg: float = 15.0
    heading_sensitivity: float = 0.3
    colour_check_every: int = 1
    read_ahead_mb: float = 512.0
    snap_markings: bool = True
    segments: int = 2
    segment_min_s: float = 5.0
    segment_processes: bool = True
    decoder_threads: int = 0
    decoder_nice: int = 4
    detector: DetectorSettings = field(default_factory=DetectorSettings)


@dataclass(frozen=True)
class PixelTrack:
    """Per-frame pixel track (arrays of length n_frames).

    Attributes
    ----------
    u_px, v_px, radius_px : ndarray
        Measured sphere centre and radius [px]; NaN where lost.
    confidence : ndarray
        0..1 (0 where lost).
    lost : ndarray of bool
    marker_angle_rad, marker_confidence : ndarray
        Heading marker angle in the image (from +u towards +v) and its confidence (0: not seen).
    marker_u_px, marker_v_px : ndarray
        The marker's centroid [px] (NaN: not seen).
    marker_response : list or None
        Per frame: the marker filter response around the sphere and its first pixel, (float16 (m, m), x0,
        y0) (:func:`video.detect.marker_response`), or None; None instead of the list when not kept
        (``track_pixels(marker_responses=False)``); ``track_run`` re-reads it once the IMU tilt
        is known (:func:`tilt_marker`).
    pred_u_px, pred_v_px, gate_px : ndarray
        Kalman prediction and gate radius used in each frame (NaN while searching), for the overlay.
    acquisitions : int
        Number of times a lock was (re)acquired.
    """

    u_px: np.ndarray
    v_px: np.ndarray
    radius_px: np.ndarray
    confidence: np.ndarray
    lost: np.ndarray
    marker_angle_rad: np.ndarray
    marker_confidence: np.ndarray
    pred_u_px: np.ndarray
    pred_v_px: np.ndarray
    gate_px: np.ndarray
    acquisitions: int = 0
    marker_u_px: np.ndarray = None
    marker_v_px: np.ndarray = None
    marker_response: list = None

    @property
    def n_frames(self):
        return int(self.u_px.size)

    @property
    def tracked_fraction(self):
        return float(np.mean(~self.lost)) if self.u_px.size else 0.0


@dataclass(frozen=True)
class TrackResult:
    """A run's track.

    Attributes
    ----------
    success, status, message
        status 0: tracked; 1: tracked with less than 99 % of the frames.
    columns : dict of ndarray
        The TRACK_COLUMNS per video frame (track.csv), plus heading_confidence, radius_px and depth_m.
    info : dict
        Everything track.json holds: calibration residuals, clock, summary, settings.
    pixels : PixelTrack
    """

    success: bool
    status: int
    message: str
    columns: dict
    info: dict
    pixels: PixelTrack

    @functools.cached_property
    def frame(self):
        """:attr:`columns` as a pandas DataFrame (made on first use: ``odin track`` does not import pandas)."""
        import pandas as pd

        return pd.DataFrame(self.columns)


# -- the pixel tracker --------------------------------------------------------------------------------


class _CVKalman:
    """Constant-velocity Kalman filter on the image centre (per axis position and velocity, stored
    u, du, v, dv; one step = one frame).

    The two image axes are independent (the covariance starts diagonal and the motion model, the process
    and the measurement noise do not couple them), so each is a two-state filter, written out in floats
    (the 4x4 matrix products cost more than the arithmetic): the 4x4 filter up to rounding (~1e-12 px).
    """

    def __init__(self, u, v, accel_px, meas_px):
        self.x = [float(u), 0.0, float(v), 0.0]  # u, du, v, dv
        r = meas_px**2
        self.P = [[r, 0.0, 4.0], [r, 0.0, 4.0]]  # per axis: var(pos), cov(pos, vel), var(vel)
        self.q = accel_px**2  # white acceleration: Q = q [[1/4, 1/2], [1/2, 1]]
        self.r = r

    def predict(self):
        """One frame ahead; returns the predicted centre (u, v) and its innovation variances (s_u, s_v)."""
        q = self.q
        x = self.x
        x[0] += x[1]
        x[2] += x[3]
        for P in self.P:
            a, b, c = P
            P[0] = a + 2.0 * b + c + 0.25 * q
            P[1] = b + c + 0.5 * q
            P[2] = c + q
        return x[0], x[2], self.P[0][0] + self.r, self.P[1][0] + self.r

    def update(self, z):
        for i, P in enumerate(self.P):
            a, b, c = P
            s = a + self.r
            k1, k2 = a / s, b / s
            e = z[i] - self.x[2 * i]
            self.x[2 * i] += k1 * e
            self.x[2 * i + 1] += k2 * e
            P[0], P[1], P[2] = a - k1 * a, b - k1 * b, c - k2 * b
        return self


def track_pixels(
    frames,
    n_frames,
    bg,
    radius_px,
    fps=30.0,
    settings=None,
    progress=False,
    desc="track",
    mask=None,
    hints=(),
    marker_responses=True,
):
    """Track the sphere through grey frames.

    Parameters
    ----------
    frames : iterable of ndarray (H, W) uint8
    n_frames : int
        Expected number of frames (arrays are sized by the frames actually given).
    bg : BackgroundModel
    radius_px : float or callable (u, v) -> float
        Expected image radius of the sphere [px] (a callable: at an image point).
    fps : float, default 30
        Frame rate [1/s] (sets the coasting time in frames).
    settings : TrackerSettings, optional
    progress : bool or tqdm-like, default False
        tqdm progress bar on stderr (frames per second); an object with ``update(n)`` (a bar shared by
        several segments) is updated and left open.
    mask : ndarray (H, W) of bool, optional
        Where the vehicle can be (the water); acquisition looks nowhere else.
    hints : sequence of (u, v)
        Places tried first when acquiring (e.g. where a resting vehicle was found in the background).
    marker_responses : bool, default True
        Keep each frame's heading-marker response (:attr:`PixelTrack.marker_response`, ~4 KB a frame), which
        ``track_run`` re-reads at the IMU's tilt; False: None (a run without an IMU log).

    Returns
    -------
    PixelTrack
    """
    steps = _track_steps(
        frames, n_frames, bg, radius_px, fps, settings, progress, desc, mask, hints, marker_responses
    )
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def _track_steps(
    frames,
    n_frames,
    bg,
    radius_px,
    fps=30.0,
    settings=None,
    progress=False,
    desc="track",
    mask=None,
    hints=(),
    marker_responses=True,
):
    """:func:`track_pixels` as a generator: yields after each frame, returns the PixelTrack (several
    segments are tracked in one thread by stepping their generators in turn)."""
    st = settings or TrackerSettings()
    det_st = st.detector
    radius_at = radius_px if callable(radius_px) else (lambda u, v, r=float(radius_px): r)
    coast_frames = max(1, int(round(st.coast_s * fps)))
    keys = ("u", "v", "r", "conf", "ma", "mc", "mu", "mv", "pu", "pv", "gate")
    cols = {key: [] for key in keys}
    lost = []
    responses = {}  # frame -> marker filter response (float16), x0, y0: re-read at the IMU tilt later
    kf = None
    r_est = None
    misses = 0
    tentative = []  # frame indices of an unconfirmed lock
    acquisitions = 0
    bar, own_bar = None, False
    if hasattr(progress, "update"):
        bar = progress
    elif progress:
        from tqdm import tqdm

        own_bar = True
        bar = tqdm(
            total=n_frames or None,
            unit="frame",
            desc=desc,
            file=sys.stderr,
            dynamic_ncols=True,
            mininterval=0.5,
        )
    nan = float("nan")
    H, W = bg.shape
    quick_st = DetectorSettings(**{**det_st.__dict__, "n_rays": 24})
    # a pixel's grey level does not depend on the window it is converted in (4:2:0 windows are widened to
    # the chroma pairs, which they are on every side in a frame of even size): the locked frame's crop is
    # converted once, for the grey-level fit and the heading marker
    share_gray = H % 2 == 0 and W % 2 == 0
    refine_st = DetectorSettings(**{**det_st.__dict__, "min_contrast_sigma": 0.0})
    try:
        for k, frame in enumerate(frames):
            colour = frame.ndim == 3
            refine = bool(st.refine_luma and colour)
            for key in keys:
                cols[key].append(nan)
            lost.append(True)
            det = None
            gcrop = None  # grey of the crop (full-frame pixel (ox, oy) first), once converted
            if kf is not None:
                pu, pv, su, sv = kf.predict()
                sig = math.sqrt(max(su, sv, 1e-6))
                r0 = r_est
                gate = max(st.gate_sigma * sig, 0.15 * r0, 1.5)
                cols["pu"][k], cols["pv"][k], cols["gate"][k] = pu, pv, gate
                # locked: the limb is within a pixel or two of where the prediction puts it, so search only
                # there (caustic lines a few pixels off the limb are not looked at)
                hw = min(max(2.0, 2.0 * sig + 1.0), max(4.0, 0.35 * r0))
                half = int(r0 + hw + 8)
                ox = min(max(int(pu) - half, 0), max(W - 2 * half, 0))
                oy = min(max(int(pv) - half, 0), max(H - 2 * half, 0))
                crop = frame[oy : oy + 2 * half, ox : ox + 2 * half]
                # once the lock is established, the colour check runs every `colour_check_every` frames and
                # the grey-level fit from the prediction does the measuring in between
                steady = not tentative and misses == 0 and k % max(1, st.colour_check_every) != 0
                if refine:
                    gcrop = to_gray(crop)
                    g_origin = (ox, oy)
                if refine and steady:
                    d = measure_sphere(
                        gcrop, bg, pu, pv, r0, search_px=min(hw, 1.5), settings=refine_st, origin=(ox, oy)
                    )
                    if d.success and abs(d.radius_px / r0 - 1) > 0.15:
                        d = SphereDetection(False, 2, "grey-level radius disagrees with the track")
                    chan_crop = None
                elif refine:  # colour: a quick check and start point; grey: the measurement
                    chan_crop = vehicle_channel(crop, st.channel)
                    d = measure_sphere(
                        chan_crop,
                        bg,
                        pu,
                        pv,
                        r0,
                        search_px=hw,
                        settings=quick_st,
                        origin=(ox, oy),
                        outline="circle",
                    )
                else:
                    chan_crop = vehicle_channel(crop, st.channel)
                    d = measure_sphere(
                        chan_crop, bg, pu, pv, r0, search_px=hw, settings=det_st, origin=(ox, oy)
                    )
                if d.success:
                    du, dv = d.u_px - pu, d.v_px - pv
                    m2 = du * du / su + dv * dv / sv  # the innovation's Mahalanobis distance squared
                    if m2 <= st.gate_sigma**2 or math.hypot(du, dv) <= max(0.15 * r0, 1.5):
                        det = d
                        if refine and chan_crop is not None:
                            det = _refine_luma(gcrop, ox, oy, bg, d, refine_st)
                            if det is d:  # the grey level did not confirm: the full colour fit
                                d = measure_sphere(
                                    chan_crop, bg, pu, pv, r0, search_px=hw, settings=det_st, origin=(ox, oy)
                                )
                                det = d if d.success else None
                if det is None:
                    misses += 1
                    if tentative:  # an unconfirmed lock that fails is dropped, its frames lost
                        for j in tentative:
                            lost[j] = True
                        tentative = []
                        kf = None
                    elif misses > coast_frames:
                        kf = None
                else:
                    kf.update((det.u_px, det.v_px))
                    r_est = 0.9 * r_est + 0.1 * det.radius_px
                    misses = 0
                    if tentative:
                        tentative.append(k)
                        if len(tentative) >= st.confirm_frames:
                            tentative = []
            elif det is None and (colour or st.channel == "luma"):
                det = _acquire(vehicle_channel(frame, st.channel), bg, radius_at, det_st, mask, hints)
                if det is not None:
                    kf = _CVKalman(det.u_px, det.v_px, st.accel_px, st.meas_px)
                    r_est = det.radius_px
                    tentative = [k] if st.confirm_frames > 1 else []
                    misses = 0
                    acquisitions += 1
            if det is not None:
                cols["u"][k], cols["v"][k], cols["r"][k], cols["conf"][k] = (
                    det.u_px,
                    det.v_px,
                    det.radius_px,
                    det.confidence,
                )
                lost[k] = False
                resp = None
                if gcrop is not None and share_gray:
                    resp = marker_response(gcrop, det, polarity=st.marker_polarity, origin=g_origin)
                if resp is None:
                    half = int(det.radius_px) + 4
                    ox, oy = max(int(det.u_px) - half, 0), max(int(det.v_px) - half, 0)
                    resp = marker_response(
                        to_gray(frame[oy : oy + 2 * half + 1, ox : ox + 2 * half + 1]),
                        det,
                        polarity=st.marker_polarity,
                        origin=(ox, oy),
                    )
                if resp is not None:
                    mk = marker_centroid(*resp, det)
                    cols["ma"][k], cols["mc"][k], cols["mu"][k], cols["mv"][k] = (
                        mk.angle_rad,
                        mk.confidence,
                        mk.u_px,
                        mk.v_px,
                    )
                    if marker_responses:
                        responses[k] = (resp[0].astype(np.float16), resp[1], resp[2])
            if bar is not None:
                bar.update(1)
            yield k
    finally:
        if own_bar:
            bar.close()
    for j in tentative:  # a lock still unconfirmed at the end of the video
        lost[j] = True
    lost = np.array(lost, bool)
    out = {key: np.array(cols[key], float) for key in keys}
    for key in ("u", "v", "r", "ma", "mu", "mv"):
        out[key][lost] = np.nan
    for key in ("conf", "mc"):
        out[key][lost] = 0.0
        out[key] = np.nan_to_num(out[key])
    responses = (
        [None if lost[k] else responses.get(k) for k in range(len(lost))] if marker_responses else None
    )
    return PixelTrack(
        out["u"],
        out["v"],
        out["r"],
        out["conf"],
        lost,
        out["ma"],
        out["mc"],
        out["pu"],
        out["pv"],
        out["gate"],
        acquisitions,
        out["mu"],
        out["mv"],
        responses,
    )


def _refine_luma(g, ox, oy, bg, det, det_st):
    """Re-measure the outline in grey levels, which are not chroma-subsampled by the codec.

    Colour in compressed video (4:2:0) has half the resolution of the grey level and can be offset by a
    fraction of a pixel; the grey-level limb (hull against floor) is sharp. The grey fit starts from the
    colour fit and searches only 1.5 px around it; it replaces it when it succeeds and agrees within 1 px and
    5 % in radius (a grey fit whose radius strays further has taken part of its limb from something else:
    with 15 % the example plan run kept a 1.2 px outlier, 3.8 cm in the pool; with 5 % RMSE/max went 1.09/3.81
    -> 1.08/3.32 cm there, 1.81/3.98 -> 1.73/3.83 cm on the 640x360 test run, the others unchanged).
    `g` is the grey level of the frame's crop whose first pixel is the full-frame pixel (ox, oy).
    """
    d = measure_sphere(
        g, bg, det.u_px, det.v_px, det.radius_px, search_px=1.5, settings=det_st, origin=(ox, oy)
    )
    if (
        d.success
        and math.hypot(d.u_px - det.u_px, d.v_px - det.v_px) < 1.0
        and abs(d.radius_px / det.radius_px - 1) < 0.05
    ):
        return SphereDetection(
            True,
            0,
            "ok (grey-level refinement)",
            d.u_px,
            d.v_px,
            d.radius_px,
            d.rms_px,
            d.inlier_fraction,
            det.contrast,
            det.contrast_sigma,
            d.edge_width,
            min(det.confidence, max(d.confidence, 0.5 * det.confidence)),
        )
    return det


def _acquire(gray, bg, radius_at, det_st, mask=None, hints=()):
    """Whole-frame search: the most confident sphere among the hints and foreground candidates, or None."""
    H, W = gray.shape
    r_mid = radius_at(W / 2, H / 2)
    best = None
    starts = [(float(u), float(v)) for u, v in hints]
    starts += [(c.u_px, c.v_px) for c in find_candidates(gray, bg, r_mid, det_st, mask=mask)]
    for u, v in starts:
        r0 = radius_at(u, v)
        d = measure_sphere(gray, bg, u, v, r0, search_px=max(4.0, 0.45 * r0), settings=det_st)
        if d.success and (best is None or d.confidence > best.confidence):
            best = d
    return best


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


# -- geometry and the run ------------------------------------------------------------------------------


def sphere_radius_px(
    homography,
    camera_position,
    depth_m,
    matrix=None,
    distortion=None,
    radius_m=SPHERE_RADIUS_M,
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
    from odin_id.video.calibration import pixels_to_surface

    p = np.array([[u, v], [u + 1.0, v], [u, v + 1.0]])
    s = pixels_to_surface(p, homography, matrix, distortion)
    J = np.column_stack([s[1] - s[0], s[2] - s[0]])
    m = float(np.linalg.svd(J, compute_uv=False)[-1])
    L = float(np.hypot(np.hypot(*(s[0] - cam[:2])), cam[2]))
    return radius_m / max(m, 1e-9) * L / (L + depth_m / n_water)


def _segment_bounds(n_expected, fps, segments, min_s=5.0):
    """Frame ranges [(start, end), ..., (start, None)] tracked in parallel: `segments` equal parts of videos
    with a known frame count of at least `min_s` per part (and 30 frames), else the whole video."""
    k = max(1, int(segments))
    if n_expected is None or k == 1 or n_expected < k * max(min_s * fps, 30):
        return [(0, None)]
    edges = [int(round(i * n_expected / k)) for i in range(k)]
    return [(edges[i], edges[i + 1] if i + 1 < k else None) for i in range(k)]


def _take(frames, n, tail):
    """The first `n` frames of an iterable; the one after them (if any) goes to `tail`."""
    for k, fr in enumerate(frames):
        if k < n:
            yield fr
        else:
            tail.append(fr)
            return


def _peek_first(frames, store):
    """All frames of an iterable; the first is also put in `store`."""
    for k, fr in enumerate(frames):
        if k == 0:
            store.append(fr)
        yield fr


class _SharedCount:
    """Frames tracked by a forked part, counted in shared memory (the parent's progress bar adds them)."""

    def __init__(self, value):
        self.value = value

    def update(self, n=1):
        self.value.value += n


class _SegmentWorker:
    """A part of the video tracked in a forked process: its reader starts decoding at once, the tracking
    when the parent sends the background and the radius prior (:meth:`send`); :meth:`result` gives the
    PixelTrack, the digests of its first and extra last frame (for the junction check) and the clock's
    model paths it was asked to make ({} if none), or raises the part's error."""

    def __init__(self, ctx, path, b0, b1, q_size, threads, fps, settings):
        self._conn, child = ctx.Pipe()
        self.count = ctx.Value("q", 0, lock=False)
        self.proc = ctx.Process(
            target=_segment_worker,
            daemon=True,
            args=(child, self.count, path, b0, b1, q_size, threads, fps, settings),
        )
        self.proc.start()
        child.close()
        self._sent = False

    def send(self, bg, radius_at, clock_logs=None, **track_kw):
        """Start the tracking: the background, the radius prior and track_pixels' `mask`, `hints` and
        `marker_responses`; with `clock_logs` (thrusters, params, depth) the part then makes the clock's
        model paths (video.clock.model_paths)."""
        self._conn.send((bg.without_samples(), radius_at, clock_logs, track_kw))
        self._sent = True

    def result(self):
        try:
            msg = self._conn.recv()
        except EOFError:
            raise RuntimeError(
                f"a tracking process ended without a result (exit code {self.proc.exitcode})"
            ) from None
        if msg[0] == "error":
            kind = ValueError if msg[1] == "ValueError" else RuntimeError
            raise kind(msg[2])
        return msg[1:]

    def stop(self):
        """End the process (idempotent)."""
        if self.proc.is_alive() and not self._sent:
            try:
                self._conn.send(None)
            except OSError:
                pass
        self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(1.0)
        self._conn.close()


def _part_reader(path, b0, b1, q_size, threads=None, nice=0, seek=True, extra=1):
    """The reader (not started) of the video's part [b0, b1) (b1 None: to the end), and of `extra` frames
    after it: the first frame of the next part, decoded by both parts' readers for the junction check."""
    return VideoFrames(
        path,
        queue_size=q_size,
        start_frame=b0,
        count=None if b1 is None else b1 - b0 + extra,
        seek=seek,
        threads=threads,
        nice=nice,
    )


def _segment_worker(conn, count, path, b0, b1, q_size, threads, fps, settings):
    """The forked process of a _SegmentWorker."""
    reader = None
    try:
        reader = _part_reader(path, b0, b1, q_size, threads, settings.decoder_nice).start()
        msg = conn.recv()
        if msg is None:
            return
        bg, radius_at, clock_logs, track_kw = msg
        tail, head = [], []
        frames = reader if b1 is None else _take(reader, b1 - b0, tail)
        px = track_pixels(
            _peek_first(frames, head),
            0,
            bg,
            radius_at,
            fps=fps,
            settings=settings,
            progress=_SharedCount(count),
            **track_kw,
        )
        paths = {}
        if clock_logs is not None:  # after the part: the forked part usually ends first
            from odin_id.video.clock import model_paths

            try:
                paths = model_paths(*clock_logs)
            except Exception:  # (the estimate makes them itself and reports any error)
                paths = {}
        conn.send(
            (
                "ok",
                px,
                frame_digest(head[0]) if head else None,
                frame_digest(tail[0]) if tail else None,
                paths,
            )
        )
    except BaseException as exc:  # handed to the parent, which raises it
        conn.send(("error", type(exc).__name__, str(exc)))
    finally:
        if reader is not None:
            reader.close()
        conn.close()


def _fork_context():
    """multiprocessing's fork context on Linux, else None (macOS's frameworks are not fork-safe, Windows
    cannot fork): the parts are then tracked in this process."""
    import multiprocessing

    if not sys.platform.startswith("linux") or "fork" not in multiprocessing.get_all_start_methods():
        return None
    return multiprocessing.get_context("fork")


def _track_segments(readers, bounds, path, q_size, bg, radius_at, kw, workers=(), clock_logs=None):
    """Track each segment with its own reader, and join the tracks.

    Segments with a worker (:class:`_SegmentWorker`, one per segment after the first) are tracked in their
    forked processes; the others (all, without workers) by generators stepped in turn by this thread,
    preferring one whose decoder has a frame ready (two Python threads would convoy on the GIL).
    A segment reached by seeking is checked at its first frame: the previous segment's reader decodes that
    frame too and the two must be identical. Where they are not (a seek that lands on another frame), the
    segment is tracked again from a reader that decodes its way there.
    """
    if len(bounds) == 1:
        return track_pixels(readers[0], 0, bg, radius_at, **kw)
    workers = list(workers)
    for j, w in enumerate(workers):
        w.send(
            bg,
            radius_at,
            clock_logs=clock_logs if j == len(workers) - 1 else None,
            mask=kw["mask"],
            hints=kw["hints"],
            marker_responses=kw["marker_responses"],
        )
    local = list(range(len(bounds) - len(workers)))
    results = [None] * len(bounds)
    tails, heads = [[] for _ in bounds], [[] for _ in bounds]
    steps = {}
    for i in local:
        b0, b1 = bounds[i]
        frames = readers[i] if b1 is None else _take(readers[i], b1 - b0, tails[i])
        steps[i] = _track_steps(_peek_first(frames, heads[i]), 0, bg, radius_at, **kw)
    bar = kw.get("progress")
    bar = bar if hasattr(bar, "update") else None
    seen = [0] * len(workers)
    active = list(local)
    while active:
        ready = [i for i in active if readers[i].ready()] or active[:1]
        for i in ready:
            try:
                k = next(steps[i])
            except StopIteration as done:
                results[i] = done.value
                readers[i].close()
                active.remove(i)
                continue
            if bar is not None and workers and k % 16 == 0:
                for j, w in enumerate(workers):
                    c = w.count.value
                    bar.update(c - seen[j])
                    seen[j] = c
    heads = [frame_digest(h[0]) if h else None for h in heads]
    tails = [frame_digest(t[0]) if t else None for t in tails]
    for j, w in enumerate(workers):
        i = len(local) + j
        results[i], heads[i], tails[i], paths = w.result()
        if paths:
            from odin_id.video.clock import remember_paths

            remember_paths(paths)
        if bar is not None:
            bar.update(w.count.value - seen[j])
    for i in range(1, len(bounds)):
        ok = tails[i - 1] is not None and tails[i - 1] == heads[i]
        if not ok and results[i - 1].n_frames == bounds[i][0] - bounds[i - 1][0]:
            b0, b1 = bounds[i]
            again = _part_reader(path, b0, b1, q_size, seek=False, extra=0)
            results[i] = track_pixels(again, 0, bg, radius_at, **{**kw, "progress": False})
        elif not ok:  # the previous segment ended early (a truncated video)
            results = results[:i]
            break
    return _join_tracks(results)


def _join_tracks(parts):
    """One PixelTrack from consecutive segments."""
    if len(parts) == 1:
        return parts[0]
    names = (
        "u_px",
        "v_px",
        "radius_px",
        "confidence",
        "lost",
        "marker_angle_rad",
        "marker_confidence",
        "pred_u_px",
        "pred_v_px",
        "gate_px",
    )
    arrays = {k: np.concatenate([getattr(p, k) for p in parts]) for k in names}
    return PixelTrack(
        **arrays,
        acquisitions=sum(p.acquisitions for p in parts),
        marker_u_px=np.concatenate([p.marker_u_px for p in parts]),
        marker_v_px=np.concatenate([p.marker_v_px for p in parts]),
        marker_response=None
        if all(p.marker_response is None for p in parts)
        else [r for p in parts for r in (p.marker_response or [None] * p.n_frames)],
    )


def _setup_background(exp, info_v, n_expected, hom, cam, depth_m, st, t_wall, clock_marks):
    """The background of a run's video, cleaned of the vehicle wherever it was found in the samples.

    The samples are keyframes spread over the video (:func:`video.frames.sample_frames`: one seek and
    about one decode each), read while the tracking's readers have begun decoding. The calibration
    markings are snapped in them (:func:`snap_markings`); the sphere's radius prior
    (:func:`sphere_radius_px` at the median depth `depth_m`) comes from the homography that is kept.
    Returns (bg, sample indices, resting vehicle or None, acquisition hints, water mask, homography,
    radius prior); the stages' ends [s from `t_wall`] are added to `clock_marks`."""
    frames_s, idx_s = sample_frames(exp.video_path, n_expected or 10**6, st.background_samples)
    clock_marks["samples"] = time.perf_counter() - t_wall
    if len(frames_s) < 3:
        raise ValueError(
            f"video file {str(exp.video_path)!r}: could not decode frames across the video "
            f"(corrupt or truncated)"
        )
    if frames_s[0].shape[:2] != (info_v.height, info_v.width):
        raise ValueError(f"video file {str(exp.video_path)!r}: frame size changes inside the video")
    if st.channel not in CHANNELS:
        raise ValueError(f"unknown detection channel {st.channel!r}; valid: {', '.join(CHANNELS)}")
    chans = [vehicle_channel(f, st.channel) for f in frames_s]
    if st.snap_markings:
        hom = snap_markings(frames_s, cam, hom)
    del frames_s
    radius_at = sphere_radius_px(
        hom, cam.position_m, depth_m, cam.matrix, cam.distortion, n_water=exp.pool.refractive_index
    )
    bg = background_model(chans, idx_s)
    clock_marks["background"] = time.perf_counter() - t_wall
    mask = water_mask(hom, cam, exp.pool, (info_v.width, info_v.height))
    bg, resting = find_resting_vehicle(
        bg, radius_at, st.detector, mask=mask, polarity=1 if st.channel == "opponent" else 0
    )
    hints = [] if resting is None else [(resting.u_px, resting.v_px)]
    clock_marks["resting"] = time.perf_counter() - t_wall
    veh = np.full((len(chans), 2), np.nan)
    rad = np.full(len(chans), np.nan)
    for i, fr in enumerate(chans):
        d = _acquire(fr, bg, radius_at, st.detector, mask, hints)
        if d is not None:
            veh[i], rad[i] = (d.u_px, d.v_px), d.radius_px
    if np.isfinite(rad).any():
        bg = clean_background(bg, veh, np.where(np.isfinite(rad), rad, np.nanmedian(rad)))
    return bg, idx_s, resting, hints, mask, hom, radius_at


def snap_markings(frames, cam, hom, accept_ratio=0.8):
    """The surface homography refitted on the calibration markings as the video shows them.

    Each clicked pixel of ``cam.points_pixel`` is snapped to the darkness-weighted centroid of the marking
    under it (:func:`video.calibration.refine_marking_pixels`) in the median of the sampled `frames`
    (people on the deck pass; markings stay). The snapped homography is kept only when its reprojection
    RMSE is below `accept_ratio` times that of the clicks (markings that are not dark blobs, or clicks
    far off, leave `hom` as it is). Returns the homography to use, with ``snapped`` points recorded on it.
    """
    from odin_id.video.calibration import fit_surface_homography, refine_marking_pixels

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
        },
    )


def track_run(
    run_dir,
    *,
    video_start_s=None,
    refraction="snell",
    silhouette=True,
    settings=None,
    progress=True,
    params=None,
):
    """Track the vehicle in a run folder's video and express the track in the pool frame.

    Parameters
    ----------
    run_dir : str or Path
        Run folder (docs/formats.md) with a [video] and a [camera] section and a depth log.
    video_start_s : float, optional
        Vehicle-clock time of frame 0 [s]; overrides ``video.start_s``; when both are absent the offset
        is estimated from the logs (:func:`video.clock.estimate_video_start`).
    refraction : str, default "snell"
        One of REFRACTION_MODELS: "snell", "straight" (no refraction) or "surface" (no depth correction).
    silhouette : bool, default True
        Correct the offset of the sphere's outline centre from its centre's image
        (:func:`silhouette_offset_px`).
    settings : TrackerSettings, optional
    progress : bool, default True
        Progress bar (frames per second) on stderr.
    params : VehicleParams, optional
        Vehicle model for the clock estimate (default: the run's params file or Table 2).

    Returns
    -------
    TrackResult

    Raises
    ------
    ValueError
        Missing video/camera/depth log, a degenerate calibration, an unreadable, truncated or corrupt
        video, an unknown `refraction`.
    RuntimeError
        The vehicle was not found in any frame.
    """
    from threadpoolctl import threadpool_limits

    # BLAS (NumPy's and OpenCV's OpenBLAS) on one thread, in the forked parts too: the matrices here are
    # tiny and the parts already fill the cores, on which idle BLAS threads otherwise spin (perf: ~4 % of
    # the command's CPU; 0.2 s less CPU on the 20 s benchmark run)
    with threadpool_limits(limits=1, user_api="blas"):
        return _track_run(run_dir, video_start_s, refraction, silhouette, settings, progress, params)


def _track_run(run_dir, video_start_s, refraction, silhouette, settings, progress, params):
    from odin_id.runs import read_depth, read_experiment, read_thrusters
    from odin_id.video.calibration import fit_surface_homography
    from odin_id.video.clock import estimate_video_start

    if refraction not in REFRACTION_MODELS:
        raise ValueError(f"unknown refraction model {refraction!r}; valid: {', '.join(REFRACTION_MODELS)}")
    st = settings or TrackerSettings()
    t_wall = time.perf_counter()
    exp = read_experiment(run_dir)
    if exp.video_path is None:
        raise ValueError(f"{exp.experiment_path}: no [video] section, nothing to track")
    if exp.camera is None:
        raise ValueError(f"{exp.experiment_path}: no [camera] section (camera position and surface points)")
    cam = exp.camera
    try:
        hom = fit_surface_homography(cam.points_pixel, cam.points_pool, cam.matrix, cam.distortion)
    except ValueError as exc:
        raise ValueError(f"{exp.experiment_path}: [camera] points: {exc}") from None
    n_water = exp.pool.refractive_index
    info_v = probe_video(exp.video_path, exp.video_fps)
    fps = info_v.fps
    n_expected = info_v.frame_count if info_v.frame_count > 0 else None

    # decoding for the tracking starts now, in parallel with the rest of the set-up (reading the logs,
    # the background; bounded read-ahead), in segments decoded and tracked in parallel (each by its own
    # decoder; the parts after the first in forked processes, which get the background when it is ready)
    frame_mb = info_v.width * info_v.height * 1.5 / 1e6  # decoded 4:2:0 planes
    bounds = _segment_bounds(n_expected, fps, st.segments, st.segment_min_s)
    q_size = max(8, int(st.read_ahead_mb / len(bounds) / max(frame_mb, 1e-3)))
    threads = st.decoder_threads or (1 if len(bounds) > 1 else 0)
    ctx = _fork_context() if st.segment_processes and len(bounds) > 1 else None
    workers, readers = [], []
    bar = None
    try:
        if ctx is not None:  # forked before any thread of this call starts
            workers = [
                _SegmentWorker(ctx, exp.video_path, b0, b1, q_size, threads, fps, st) for b0, b1 in bounds[1:]
            ]
        readers = [
            _part_reader(exp.video_path, b0, b1, q_size, threads, st.decoder_nice)
            for b0, b1 in bounds[: len(bounds) - len(workers)]
        ]
        for r in readers:
            r.start()
        clock_marks = {"decoding": time.perf_counter() - t_wall}
        depth = read_depth(exp, as_frame=False)
        d_med = float(np.median(depth["depth_m"]))
        estimate_clock = video_start_s is None and exp.video_start_s is None
        if estimate_clock:
            thrusters = read_thrusters(exp, as_frame=False)
            if params is None:
                from odin_id.params import load_params

                params = load_params(exp.params_path)
        clock_marks["logs"] = time.perf_counter() - t_wall
        bg, idx_s, resting, hints, mask, hom, radius_at = _setup_background(
            exp, info_v, n_expected, hom, cam, d_med, st, t_wall, clock_marks
        )
        t_setup = time.perf_counter() - t_wall
        clock_marks["cleaned"] = t_setup
        if progress:
            from tqdm import tqdm

            bar = tqdm(
                total=n_expected or None,
                unit="frame",
                desc=f"track {exp.run_dir.name}",
                file=sys.stderr,
                dynamic_ncols=True,
                mininterval=0.5,
            )
        # the marker responses are re-read at the IMU's tilt (tilt_marker): not kept for a run without one
        kw = dict(
            fps=fps,
            settings=st,
            progress=bar if bar is not None else False,
            mask=mask,
            hints=hints,
            marker_responses=exp.log_paths["imu"].is_file(),
        )
        px = _track_segments(
            readers,
            bounds,
            exp.video_path,
            q_size,
            bg,
            radius_at,
            kw,
            workers,
            clock_logs=(thrusters, params, depth) if estimate_clock else None,
        )
    finally:
        for r in readers:
            r.close()
        for w in workers:
            w.stop()
        if bar is not None:
            bar.close()
    t_loop = time.perf_counter() - t_wall - t_setup
    n = px.n_frames
    if n_expected is not None and n < n_expected - 1:
        raise ValueError(
            f"video file {str(exp.video_path)!r} is truncated or corrupt: decoded {n} of the "
            f"{n_expected} frames its container announces"
        )
    if not np.any(~px.lost):
        raise RuntimeError(
            f"the vehicle was not found in any of the {n} frames of {str(exp.video_path)!r} "
            "(check the video and the [camera] section)"
        )

    uv = np.column_stack([px.u_px, px.v_px])
    ok = ~px.lost
    t_video = np.arange(n) / fps

    # clock
    if video_start_s is not None:
        clock = {"video_start_s": float(video_start_s), "method": "given", "source": "--video-start"}
    elif exp.video_start_s is not None:
        clock = {
            "video_start_s": float(exp.video_start_s),
            "method": "given",
            "source": "experiment.toml video.start_s",
        }
    else:
        # first with the median depth, then once more with the depth log read at the first estimate (a
        # run with heave moves the vehicle's image as much as a horizontal motion would)
        depth_v = np.full(n, d_med)
        passes = []
        near = None
        for _ in range(4):  # converges in 2-4 passes on the example runs
            xy0 = image_to_pool(uv, depth_v, hom, cam, refraction, n_water, silhouette=False)
            est = estimate_video_start(
                t_video, xy0, ok, exp, params=params, speed_search=near, thrusters=thrusters, depth=depth
            )
            if "speed_offset_s" in est.details:  # later passes: the speed peak is searched within 1 s of it
                near = (est.details["speed_offset_s"], 1.0)
            if not est.success or est.method == "onset":
                break
            passes.append(est.video_start_s)
            if len(passes) > 1 and abs(passes[-1] - passes[-2]) < 0.005:
                break
            depth_v = np.interp(est.video_start_s + t_video, depth["t_s"], depth["depth_m"])
        if not est.success:
            raise ValueError(
                f"cannot estimate the video clock offset: {est.message}; give it with --video-start S "
                "or video.start_s in experiment.toml"
            )
        unc = est.details.get("uncertainty_s")
        if len(passes) > 1 and unc is not None and np.isfinite(unc):
            unc = max(unc, abs(passes[-1] - passes[-2]))  # an unconverged last pass counts as uncertainty
        clock = {
            "video_start_s": est.video_start_s,
            "method": est.method,
            "source": "estimated",
            "uncertainty_s": unc,
            "score": est.score,
            "message": est.message,
            "passes_s": passes,
            "details": est.details,
        }
    t_vehicle = clock["video_start_s"] + t_video
    dt, dz = depth["t_s"], depth["depth_m"]
    depth_at = np.interp(t_vehicle, dt, dz)
    outside = (t_vehicle < dt[0]) | (t_vehicle > dt[-1])
    xy = image_to_pool(uv, depth_at, hom, cam, refraction, n_water, silhouette=silhouette)
    tilt = _imu_tilt(exp, t_vehicle)
    n_eff = n_water if refraction == "snell" else 1.0
    mu, mv, mconf = px.marker_u_px, px.marker_v_px, px.marker_confidence
    if tilt is not None:  # the thruster mounts' band left out where tilted
        mu, mv, mconf = tilt_marker(px, np.column_stack([xy, depth_at]), tilt, hom, cam, n_eff)
    heading, sens = pool_heading(
        xy, depth_at, np.column_stack([mu, mv]), hom, cam, n_eff, tilt_rad=tilt, return_sensitivity=True
    )
    # observability: a level vehicle's stripe centroid moves ~0.35 radii per radian of yaw
    hconf = np.where(
        np.isfinite(heading),
        mconf * np.clip(np.nan_to_num(sens) / (st.heading_sensitivity * px.radius_px), 0.0, 1.0),
        0.0,
    )
    if tilt is not None:
        t_full, t_zero = st.heading_tilt_deg
        tilt_deg = np.degrees(np.hypot(tilt[:, 0], tilt[:, 1]))
        hconf = hconf * np.clip((t_zero - tilt_deg) / max(t_zero - t_full, 1e-9), 0.0, 1.0)
    weak = hconf < st.min_heading_confidence  # flagged, not guessed
    weak |= heading_outliers(
        np.where(weak, np.nan, heading), max(1, int(round(fps / 3))), st.heading_outlier_deg
    )
    heading[weak] = np.nan
    hconf[weak] = 0.0

    columns = {
        "t_s": t_vehicle,
        "frame": np.arange(n),
        "u_px": px.u_px,
        "v_px": px.v_px,
        "x_m": xy[:, 0],
        "y_m": xy[:, 1],
        "heading_rad": heading,
        "confidence": px.confidence,
        "lost": px.lost.astype(int),
        "heading_confidence": hconf,
        "radius_px": px.radius_px,
        "depth_m": depth_at,
    }
    tracked = float(np.mean(ok))
    wall = time.perf_counter() - t_wall
    info = {
        "format": "odin-track/1",
        "run": exp.name,
        "video": {
            "file": exp.video_path.name,
            "width": info_v.width,
            "height": info_v.height,
            "fps": fps,
            "frames": n,
            "frames_announced": info_v.frame_count,
        },
        "calibration": {
            "points": hom.n_points,
            "inliers": int(np.sum(hom.inliers)),
            "rmse_px": hom.rmse_px,
            "max_px": hom.max_px,
            "residuals_px": [float(r) for r in (hom.residuals_px if hom.residuals_px is not None else [])],
            "homography": hom.H.tolist(),
            "undistorted": cam.distortion is not None,
            "snapped_markings": hom.snapped,
            "camera_position_m": [float(c) for c in cam.position_m],
            "refraction": refraction,
            "silhouette_correction": bool(silhouette),
            "refractive_index": n_water,
        },
        "clock": clock,
        "background": {
            "samples": int(len(idx_s)),
            "resting_vehicle_px": None if resting is None else [float(resting.u_px), float(resting.v_px)],
        },
        "depth": {"log_frames_outside": int(np.sum(outside)), "median_m": d_med},
        "summary": {
            "frames": n,
            "tracked": int(np.sum(ok)),
            "tracked_fraction": tracked,
            "acquisitions": px.acquisitions,
            "heading_frames": int(np.sum(hconf > 0)),
            "mean_confidence": float(np.mean(px.confidence[ok])),
            "wall_s": wall,
            "setup_s": t_setup,
            "setup_marks_s": clock_marks,
            "tracking_s": t_loop,
            "tracking_fps": n / max(t_loop, 1e-9),
            "overall_fps": n / max(wall, 1e-9),
        },
    }
    status = 0 if tracked >= 0.99 else 1
    msg = (
        f"tracked {tracked:.1%} of {n} frames"
        if status == 0
        else f"tracked only {tracked:.1%} of {n} frames (lost frames are flagged, not guessed)"
    )
    return TrackResult(True, status, msg, columns, info, px)


def silhouette_offset_px(
    uv, depth_m, homography, camera_position, n_water=1.333, radius_m=SPHERE_RADIUS_M, n_azimuths=32
):
    """Offset [px] of the centre of a sphere's apparent outline from the image of its centre.

    Perspective and refraction make a sphere's outline an oval whose centre lies slightly outward of
    the image of the sphere's centre (by up to about a pixel near the pool's edges from 10 m). The
    detector measures the outline's centre; this is the correction. For each image point the outline
    is found exactly: along `n_azimuths` directions from the centre's image, the (undistorted) pixel
    whose camera ray, refracted at the surface (:func:`video.calibration.refracted_directions`), is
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
    from odin_id.video.calibration import pixels_to_surface, refract_to_depth, refracted_directions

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
        From undistorted pixels to the surface (video.calibration.fit_surface_homography).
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
    from odin_id.video.calibration import pixels_to_surface, refract_to_depth, undistort_pixels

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
    from odin_id.video.calibration import distort_normalized

    G = np.linalg.inv(homography.H)
    q = np.asarray(sxy, float).reshape(-1, 2)
    w = q @ G[:2, :2].T + G[:2, 2]
    s = q @ G[2, :2] + G[2, 2]
    und = w / s[:, None]
    if camera.matrix is None or camera.distortion is None or not np.any(camera.distortion):
        return und
    K = np.asarray(camera.matrix, float)
    y = (und[:, 1] - K[1, 2]) / K[1, 1]
    x = (und[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    d = distort_normalized(np.column_stack([x, y]), camera.distortion)
    return np.column_stack([K[0, 0] * d[:, 0] + K[0, 1] * d[:, 1] + K[0, 2], K[1, 1] * d[:, 1] + K[1, 2]])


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


def _imu_tilt(exp, t_vehicle):
    """Roll and pitch [rad] from the run's IMU log at the given vehicle times, or None without an IMU log."""
    from odin_id.runs import read_imu

    try:
        imu = read_imu(exp, as_frame=False)
    except (ValueError, OSError):
        return None
    t = imu["t_s"]
    return np.column_stack(
        [np.interp(t_vehicle, t, imu["roll_rad"]), np.interp(t_vehicle, t, imu["pitch_rad"])]
    )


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
    radius_m=SPHERE_RADIUS_M,
    ring=0.75,
):
    """Heading-marker centroids re-read at the IMU tilt, with the thruster mounts' band left out.

    The dark thruster mounts sit on the body's equator, at the limb when ODIN is level (outside the
    marker search disc). Tilted by more than ~20 deg, the equator on the raised side comes into the disc and
    the mounts, darker than the stripe, pull the centroid towards them (a heading bias of ~20 deg on the
    packaged plan run). For each frame tilted by at least `min_tilt_deg`, every pixel of the stored marker
    response (:attr:`PixelTrack.marker_response`) inside the marker search disc (`ring` radii, one pixel
    to spare; marker_centroid looks nowhere else) is traced through the surface (refraction) to the hull;
    where the hull normal is within `band_deg` of the body's equatorial plane (yaw does not matter: the
    band is the same at any heading) the pixel is left out, and the centroid is taken again
    (:func:`video.detect.marker_centroid`).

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
    from odin_id.video.calibration import pixels_to_surface, refracted_directions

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


def project_hull_points(xyz, homography, camera, n_water=1.333):
    """Raw pixels where underwater points appear, from the surface homography and the camera position."""
    from odin_id.video.calibration import surface_crossing

    xyz = np.asarray(xyz, float).reshape(-1, 3)
    return _surface_to_pixels(surface_crossing(xyz, camera.position_m, n_water), homography, camera)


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
    radius_m=SPHERE_RADIUS_M,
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
    by a parabola). `polar_deg` (the level hull point used by earlier versions) is
    only the fallback where no stripe point would be visible.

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
    from odin_id.video.calibration import surface_crossing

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


def write_track(result, run_dir):
    """Write RUN/derived/track.csv and track.json atomically; returns their paths."""
    from odin_id.fileio import atomic_write_text
    from odin_id.runs import derived_dir, write_csv

    out = derived_dir(run_dir)
    csv_path, json_path = out / "track.csv", out / "track.json"
    cols = list(TRACK_COLUMNS) + ["heading_confidence", "radius_px", "depth_m"]
    write_csv({c: result.columns[c] for c in cols}, csv_path)
    atomic_write_text(json_path, json.dumps(_jsonable(result.info), indent=2) + "\n")
    return csv_path, json_path


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    return v
