"""The pixel tracker: ODIN followed through the frames of an overhead pool video.

The standard calls::

    bg, resting, hints, mask, hom, radius_at = setup_background(frames, idx, cam, hom, pool, size, 0.6)
    px = track_pixels(read_frames(path), n_frames, bg, radius_at, mask=mask, hints=hints)
    px.u_px, px.v_px, px.lost                           # the sphere's image per frame (NaN / True: lost)

A run folder is tracked by :func:`odin_id.stages.track.track_run`, which adds the pool geometry
(:mod:`odin_id.video.geometry`), the heading (:mod:`odin_id.video.heading`) and the clock
(:mod:`odin_id.video.clock`).

How it works
------------
1. **Background** (:func:`setup_background`; :mod:`odin_id.video.background`) from frames sampled across the
   video, then cleaned of the vehicle where it was found in them.
2. **Pixel tracking** (:func:`track_pixels`): a constant-velocity Kalman filter in the image predicts
   the sphere; the sphere is measured near the prediction (only ~2000 pixels read); the measurement is
   accepted when it passes the detector's tests and falls inside the gate (Mahalanobis distance of the
   innovation). When it fails, the frame is flagged lost (not guessed) and the filter coasts; after
   `coast_s` the whole frame is searched again (re-acquisition). A new lock is confirmed by
   `confirm_frames` consistent detections, so a glare blob that looks round for a frame is not a track.
3. **Parts** (:mod:`odin_id.video.parts`): a long video is cut into consecutive parts,
   each decoded by its own reader and tracked at once (the parts after the first in forked processes,
   :mod:`odin_id.parallel`), and the parts' tracks are joined.
"""

from __future__ import annotations

import collections
import math
import sys
from dataclasses import dataclass, field

import numpy as np

from odin_id.video.background import background_model, clean_background, find_resting_vehicle
from odin_id.video.detect import (
    DetectorSettings,
    SphereDetection,
    blob_candidates,
    find_candidates,
    marker_centroid,
    marker_response,
    measure_sphere,
    to_gray,
    vehicle_channel,
)
from odin_id.video.frames import CHANNELS
from odin_id.video.geometry import snap_markings, sphere_radius_px, water_mask

__all__ = [
    "TrackerSettings",
    "PixelTrack",
    "setup_background",
    "track_pixels",
    "track_steps",
]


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
        Image the sphere is detected in (odin_id.video.frames.CHANNELS): "opponent" (R - B) or "luma".
    refine_luma : bool, default True
        Refine each colour detection on the grey level (full resolution in compressed video).
    min_heading_confidence : float, default 0.1
        Headings with a lower marker confidence are left empty.
    heading_tilt_deg : (float, float), default (8, 40)
        The heading confidence tapers linearly from 1 at the first IMU tilt (hypot of roll and pitch) to 0
        at the second (below `min_heading_confidence`, about 37 deg, the heading is left empty). A tilted
        frame's heading (the stripe model of :func:`odin_id.video.heading.pool_heading` with the thruster
        mounts' band left out, :func:`odin_id.video.heading.tilt_marker`) is a few times noisier than a level
        one's, so it is kept with a lower confidence (fusion divides the heading noise by the confidence); the
        figures behind the default are in benchmarks/RESULTS.md.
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
        from the prediction measure the others: faster, but less accurate (benchmarks/RESULTS.md),
        so the default checks every frame.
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
        FFmpeg's own decoding threads per part's reader (odin_id.video.frames.VideoFrames; 0: none when the
        video is cut in parts, one reader per core, else FFmpeg's choice for the machine; 1: none).
    decoder_nice : int, default 4
        The readers' threads run this many nice levels below the tracking (odin_id.video.frames.VideoFrames):
        the set-up on the main thread then gets a core of its own while the readers decode ahead on the other
        (under load from other processes the readers yield to those too).
    radius_prior_tolerance : float, default 0.2
        A measurement whose radius differs from the prior (the camera geometry's at the median depth) by
        more than this fraction is not accepted, locked or not (the prior is good to ~10 %, the depth
        changes it by up to ~10 % more).
    radius_step_tolerance : float, default 0.08
        ... or by more than this fraction from the lock's radius: the first accepted radius, then moved
        towards each accepted one by at most `radius_slew` of itself a frame.
    radius_slew : float, default 0.005
        (0.5 % a frame: 15 % a second, several times what heave at 0.3 m/s does from 7-10 m.)
    radius_rate : float, default 0.06
        A new lock's radius must be within `radius_step_tolerance` plus this fraction per second since
        the last confirmed frame of the radius the recent confirmed frames had (heave at 0.3 m/s changes it by ~2 % a second from
        10 m).
    reacquire_after_frames : int, default 2
        From this many missed frames of a coasting lock on, the whole frame is searched too.
    locked_inlier_fraction : float, default 0.55
        Fraction of the limb rays that must agree for a locked measurement to be accepted.
    locked_min_confidence : float, default 0.4
        Lowest confidence (agreeing rays x fit residual x contrast) of an accepted locked measurement: a
        fit that takes limb points from bubbles, glints or an occluder next to the limb has a larger
        residual and fewer agreeing rays, and is off-centre by more than a clean one.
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
    radius_prior_tolerance: float = 0.2
    radius_step_tolerance: float = 0.08
    radius_slew: float = 0.005
    radius_rate: float = 0.06
    reacquire_after_frames: int = 2
    locked_inlier_fraction: float = 0.55
    locked_min_confidence: float = 0.3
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
        y0) (:func:`odin_id.video.detect.marker_response`), or None; None instead of the list when not kept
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
    steps = track_steps(
        frames, n_frames, bg, radius_px, fps, settings, progress, desc, mask, hints, marker_responses
    )
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def track_steps(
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
    prior_at = _radius_cells(radius_at)
    coast_frames = max(1, int(round(st.coast_s * fps)))
    keys = ("u", "v", "r", "conf", "ma", "mc", "mu", "mv", "pu", "pv", "gate")
    cols = {key: [] for key in keys}
    lost = []
    responses = {}  # frame -> marker filter response (float16), x0, y0: re-read at the IMU tilt later
    kf = None
    r_est = None
    r_ref = None  # the lock's radius, slew-limited (the check against walking off, see _plausible)
    # measured radius / prior of the last 3 s of confirmed frames (its median: robust to a biased spell)
    ratios = collections.deque(maxlen=max(10, int(3 * fps)))
    k_last = 0  # the last confirmed frame
    misses = 0
    tentative = []  # frame indices of an unconfirmed lock
    acquisitions = 0
    bar, own_bar = None, False
    if hasattr(progress, "update"):
        bar = progress
    elif progress:
        from tqdm import tqdm  # only for a bar of its own (its import: ~25 ms of `odin track --quiet`)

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
                if det is not None and not _plausible(det, prior_at, st, r_ref, ratios):
                    det = None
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
                    step = st.radius_slew * r_ref
                    r_ref += min(max(det.radius_px - r_ref, -step), step)
                    misses = 0
                    if tentative:
                        tentative.append(k)
                        if len(tentative) >= st.confirm_frames:
                            tentative = []
                    if not tentative:
                        ratios.append(det.radius_px / prior_at(det.u_px, det.v_px))
                        k_last = k
            # whole-frame search: when not locked, and from the `reacquire_after_frames`-th missed frame of a
            # coasting lock on (a vehicle that reappears after an occlusion is found at once, not only once
            # the coasting ends)
            coasting = kf is not None and not tentative and misses >= st.reacquire_after_frames
            if det is None and (kf is None or coasting) and (colour or st.channel == "luma"):
                cand = _acquire(
                    vehicle_channel(frame, st.channel), bg, radius_at, det_st, mask, hints, _polarity(st)
                )
                if cand is not None and len(ratios) >= 10:
                    # the radius the recent confirmed locks had (over the prior), changed at most at
                    # `radius_rate` since: a fit on a half-hidden sphere that takes part of its outline from
                    # the occluder is larger
                    tol = st.radius_step_tolerance + st.radius_rate * (k - k_last) / fps
                    if abs(cand.radius_px / (prior_at(cand.u_px, cand.v_px) * _median(ratios)) - 1.0) > tol:
                        cand = None
                if cand is not None:
                    det = cand
                    kf = _CVKalman(det.u_px, det.v_px, st.accel_px, st.meas_px)
                    r_est = r_ref = det.radius_px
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
    5 % in radius (a grey fit whose radius strays further has taken part of its limb from something else;
    a looser 15 % kept outliers of over a pixel, benchmarks/RESULTS.md).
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


def _radius_cells(radius_at, cell_px=8):
    """`radius_at` evaluated once per `cell_px` square of the image (at its centre) and remembered: the
    prior changes by a few per cent across the whole frame, and each evaluation costs ~0.2 ms."""
    memo = {}

    def prior(u, v):
        key = (int(u // cell_px), int(v // cell_px))
        r = memo.get(key)
        if r is None:
            r = memo[key] = float(radius_at((key[0] + 0.5) * cell_px, (key[1] + 0.5) * cell_px))
        return r

    return prior


def _median(values):
    v = sorted(values)
    return v[len(v) // 2]


def _plausible(det, radius_at, st, r_track, ratios=()):
    """A locked measurement is kept only when its radius is within `radius_prior_tolerance` of the camera
    geometry's prior there, within `radius_step_tolerance` of the lock's radius and of the prior times the
    median ratio of measured to prior radius over the last 3 s of confirmed frames, and enough of its
    limb rays agree (`locked_inlier_fraction`). The sphere's image radius changes by well under 1 % a
    frame (heave), while a fit that takes part of its outline from a swimmer, a tether or a ring of
    bubbles next to the limb is larger and off-centre: unchecked, the tracked radius would follow it
    frame by frame and the lock walk off the sphere."""
    prior = radius_at(det.u_px, det.v_px)
    learned = prior * _median(ratios) if len(ratios) >= 10 else r_track
    return (
        abs(det.radius_px / prior - 1.0) <= st.radius_prior_tolerance
        and abs(det.radius_px / r_track - 1.0) <= st.radius_step_tolerance
        and abs(det.radius_px / learned - 1.0) <= st.radius_step_tolerance
        and det.inlier_fraction >= st.locked_inlier_fraction
        and det.confidence >= st.locked_min_confidence
    )


def _polarity(st):
    """The vehicle is brighter than the pool in the "opponent" channel (+1); in grey levels either (0)."""
    return 1 if st.channel == "opponent" else 0


def _acquire(gray, bg, radius_at, det_st, mask=None, hints=(), polarity=0):
    """Whole-frame search: the most confident sphere among the hints and foreground candidates, or None."""
    H, W = gray.shape
    r_mid = radius_at(W / 2, H / 2)
    best = None
    starts = [(float(u), float(v)) for u, v in hints]
    starts += [
        (c.u_px, c.v_px)
        for c in find_candidates(gray, bg, r_mid, det_st, mask=mask, max_candidates=12, polarity=polarity)
    ]
    for u, v in starts:
        r0 = radius_at(u, v)
        d = measure_sphere(gray, bg, u, v, r0, search_px=max(4.0, 0.45 * r0), settings=det_st)
        if d.success and (best is None or d.confidence > best.confidence):
            best = d
    if best is None:
        # nothing moved there: look for the sphere by its appearance alone (a vehicle at rest since the
        # start is in the background too, and a cloud changes the whole frame's difference)
        for c in blob_candidates(gray, r_mid, polarity, mask, max_candidates=8, min_response=8.0):
            r0 = radius_at(c.u_px, c.v_px)
            d = measure_sphere(gray, bg, c.u_px, c.v_px, r0, search_px=max(4.0, 0.45 * r0), settings=det_st)
            if d.success and (best is None or d.confidence > best.confidence):
                best = d
    return best


# -- geometry and the run ------------------------------------------------------------------------------


def setup_background(frames, sample_frames, cam, hom, pool, size, depth_m, settings=None, marks=None):
    """The background of a video from its sampled frames, cleaned of the vehicle wherever it was found.

    The calibration markings are snapped in the samples (:func:`odin_id.video.geometry.snap_markings`); the
    sphere's radius prior (:func:`odin_id.video.geometry.sphere_radius_px` at the median depth `depth_m`)
    comes from the homography that is kept.

    Parameters
    ----------
    frames : list of frames
        Frames sampled across the video (:func:`odin_id.video.frames.sample_frames`), left as they are
        (only their vehicle channels are kept once the markings are snapped).
    sample_frames : sequence of int
        Their frame indices.
    cam : odin_id.runs.CameraSetup
    hom : SurfaceHomography
        From the clicked calibration points.
    pool : odin_id.runs.PoolGeometry
        Size and refractive index.
    size : (int, int)
        Frame width and height [px].
    depth_m : float
    settings : TrackerSettings, optional
    marks : callable (name), optional
        Called at the end of the set-up's steps ("background", "resting"), for their times.

    Returns
    -------
    (bg, resting vehicle or None, acquisition hints, water mask, homography, radius prior)
    """
    st = settings or TrackerSettings()
    mark = marks or (lambda name: None)
    if st.channel not in CHANNELS:
        raise ValueError(f"unknown detection channel {st.channel!r}; valid: {', '.join(CHANNELS)}")
    chans = [vehicle_channel(f, st.channel) for f in frames]
    if st.snap_markings:
        hom = snap_markings(frames, cam, hom)
    del frames
    radius_at = sphere_radius_px(
        hom, cam.position_m, depth_m, cam.matrix, cam.distortion, n_water=pool.refractive_index
    )
    bg = background_model(chans, sample_frames)
    mark("background")
    mask = water_mask(hom, cam, pool, size)
    bg, resting = find_resting_vehicle(
        bg, radius_at, st.detector, mask=mask, polarity=1 if st.channel == "opponent" else 0
    )
    hints = [] if resting is None else [(resting.u_px, resting.v_px)]
    mark("resting")
    veh = np.full((len(chans), 2), np.nan)
    rad = np.full(len(chans), np.nan)
    for i, fr in enumerate(chans):
        d = _acquire(fr, bg, radius_at, st.detector, mask, hints, _polarity(st))
        if d is not None:
            veh[i], rad[i] = (d.u_px, d.v_px), d.radius_px
    if np.isfinite(rad).any():
        bg = clean_background(bg, veh, np.where(np.isfinite(rad), rad, np.nanmedian(rad)))
    return bg, resting, hints, mask, hom, radius_at
