"""Tracking ODIN through an overhead pool video: pixels per frame, then the pool frame.

The standard calls::

    result = track_run("RUN")                       # read the run, track, geometry, clock
    write_track(result, "RUN")                      # RUN/derived/track.csv + track.json (atomic)
    result.frame[["t_s", "x_m", "y_m"]]             # the track (pool frame, vehicle clock)

    px = track_pixels(read_frames(path), n_frames, bg, radius_px=12.0)   # the pixel tracker alone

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

import json
import math
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from video.detect import (DetectorSettings, background_model, clean_background, find_candidates,
                          measure_heading_marker, measure_sphere)

__all__ = ["TRACK_COLUMNS", "SPHERE_RADIUS_M", "REFRACTION_MODELS", "TrackerSettings", "PixelTrack", "TrackResult",
           "VideoInfo", "probe_video", "read_frames", "sample_frames", "track_pixels", "track_run",
           "write_track", "sphere_radius_px"]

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
    background_samples : int, default 31
        Frames sampled across the video for the background.
    detector : DetectorSettings
    """
    accel_px: float = 0.05
    meas_px: float = 0.3
    gate_sigma: float = 4.0
    coast_s: float = 0.5
    confirm_frames: int = 3
    background_samples: int = 31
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

    @property
    def n_frames(self):
        return int(self.u_px.size)

    @property
    def tracked_fraction(self):
        return float(np.mean(~self.lost)) if self.u_px.size else 0.0


@dataclass(frozen=True)
class VideoInfo:
    """What the container says about a video: size (W, H) [px], fps [frames/s], frame count (-1 unknown)."""
    path: Path
    width: int
    height: int
    fps: float
    frame_count: int


@dataclass(frozen=True)
class TrackResult:
    """A run's track.

    Attributes
    ----------
    success, status, message
        status 0: tracked; 1: tracked with less than 99 % of the frames.
    frame : pandas.DataFrame
        The TRACK_COLUMNS per video frame (track.csv), plus radius_px and heading_confidence.
    info : dict
        Everything track.json holds: calibration residuals, clock, summary, settings.
    pixels : PixelTrack
    """
    success: bool
    status: int
    message: str
    frame: pd.DataFrame
    info: dict
    pixels: PixelTrack


# -- video input ---------------------------------------------------------------------------------------

def probe_video(path, fps_fallback=None):
    """Open a video and read its size, frame rate and frame count.

    Raises
    ------
    ValueError
        The file is missing or OpenCV cannot decode its first frame.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"video file {str(path)!r} not found")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise ValueError(f"video file {str(path)!r} cannot be opened (corrupt, truncated or an unknown format)")
        ok, fr = cap.read()
        if not ok or fr is None:
            raise ValueError(f"video file {str(path)!r}: no frame can be decoded (corrupt or empty)")
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT) or -1))
    finally:
        cap.release()
    if not (fps > 0 and math.isfinite(fps)):
        if fps_fallback is None:
            raise ValueError(f"video file {str(path)!r} has no frame rate; give `video.fps` in experiment.toml")
        fps = float(fps_fallback)
    return VideoInfo(path, fr.shape[1], fr.shape[0], fps, n if n > 0 else -1)


def _open_gray(path):
    """VideoCapture that yields grey frames: the decoder's luma plane when it gives one, else BGR."""
    cap = cv2.VideoCapture(str(path))
    cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
    ok, fr = cap.read()
    w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
    h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    if ok and fr is not None and fr.ndim == 2 and fr.shape == (h, w) and fr.dtype == np.uint8:
        cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
        if int(cap.get(cv2.CAP_PROP_POS_FRAMES)) == 0:
            return cap, False
    cap.release()
    return cv2.VideoCapture(str(path)), True


def read_frames(path, start=0, stop=None, queue_size=48):
    """Iterate over the grey frames (uint8, (H, W)) of a video, decoded in a background thread.

    Yields
    ------
    ndarray
        Frames start, start + 1, ... until the end of the stream or `stop`.
    """
    cap, convert = _open_gray(path)
    if start:
        cap.set(cv2.CAP_PROP_POS_FRAMES, start)
    q = queue.Queue(maxsize=queue_size)
    stop_flag = threading.Event()
    n_max = None if stop is None else stop - start

    def worker():
        n = 0
        try:
            while not stop_flag.is_set() and (n_max is None or n < n_max):
                ok, fr = cap.read()
                if not ok or fr is None:
                    break
                if convert:
                    fr = cv2.cvtColor(fr, cv2.COLOR_BGR2GRAY) if fr.ndim == 3 else fr
                q.put(fr)
                n += 1
        finally:
            q.put(None)

    th = threading.Thread(target=worker, daemon=True)
    th.start()
    try:
        while True:
            fr = q.get()
            if fr is None:
                break
            yield fr
    finally:
        stop_flag.set()
        while th.is_alive():
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(0.01)
        cap.release()


def sample_frames(path, n_frames, k):
    """`k` grey frames spread evenly over a video (seeking), with their indices."""
    cap, convert = _open_gray(path)
    idx = np.unique(np.linspace(0, max(n_frames - 1, 0), k).round().astype(int))
    frames, got = [], []
    try:
        for i in idx:
            cap.set(cv2.CAP_PROP_POS_FRAMES, int(i))
            ok, fr = cap.read()
            if not ok or fr is None:
                continue
            if convert and fr.ndim == 3:
                fr = cv2.cvtColor(fr, cv2.COLOR_BGR2GRAY)
            frames.append(fr)
            got.append(int(i))
    finally:
        cap.release()
    return frames, np.array(got, int)


# -- the pixel tracker --------------------------------------------------------------------------------

class _CVKalman:
    """Constant-velocity Kalman filter on the image centre (state u, v, du, dv; one step = one frame)."""

    def __init__(self, u, v, accel_px, meas_px):
        self.x = np.array([u, v, 0.0, 0.0])
        self.P = np.diag([meas_px ** 2, meas_px ** 2, 4.0, 4.0])
        q = accel_px ** 2
        self.Q = q * np.array([[0.25, 0, 0.5, 0], [0, 0.25, 0, 0.5], [0.5, 0, 1, 0], [0, 0.5, 0, 1]])
        self.R = np.eye(2) * meas_px ** 2
        self.F = np.array([[1.0, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]])

    def predict(self):
        self.x = self.F @ self.x
        self.P = self.F @ self.P @ self.F.T + self.Q
        return self.x[:2].copy(), self.P[:2, :2] + self.R

    def update(self, z):
        S = self.P[:2, :2] + self.R
        K = self.P[:, :2] @ np.linalg.inv(S)
        self.x = self.x + K @ (np.asarray(z) - self.x[:2])
        self.P = self.P - K @ self.P[:2, :]
        return self


def track_pixels(frames, n_frames, bg, radius_px, fps=30.0, settings=None, progress=False, desc="track"):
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
    progress : bool, default False
        tqdm progress bar on stderr (frames per second).

    Returns
    -------
    PixelTrack
    """
    st = settings or TrackerSettings()
    det_st = st.detector
    radius_at = radius_px if callable(radius_px) else (lambda u, v, r=float(radius_px): r)
    coast_frames = max(1, int(round(st.coast_s * fps)))
    keys = ("u", "v", "r", "conf", "ma", "mc", "pu", "pv", "gate")
    cols = {key: [] for key in keys}
    lost = []
    kf = None
    r_est = None
    misses = 0
    tentative = []            # frame indices of an unconfirmed lock
    acquisitions = 0
    marker_votes = []
    marker_pol = 0
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n_frames or None, unit="frame", desc=desc, file=sys.stderr, dynamic_ncols=True,
                   mininterval=0.5)
    nan = float("nan")
    try:
        for k, gray in enumerate(frames):
            for key in keys:
                cols[key].append(nan)
            lost.append(True)
            det = None
            if kf is not None:
                (pu, pv), S = kf.predict()
                sig = math.sqrt(max(np.linalg.eigvalsh(S)[-1], 1e-6))
                r0 = r_est
                gate = max(st.gate_sigma * sig, 0.15 * r0, 1.5)
                cols["pu"][k], cols["pv"][k], cols["gate"][k] = pu, pv, gate
                d = measure_sphere(gray, bg, pu, pv, r0, search_px=max(4.0, 0.35 * r0, 1.5 * gate), settings=det_st)
                if d.success:
                    innov = np.array([d.u_px - pu, d.v_px - pv])
                    m2 = float(innov @ np.linalg.solve(S, innov))
                    if m2 <= st.gate_sigma ** 2 or math.hypot(*innov) <= max(0.15 * r0, 1.5):
                        det = d
                if det is None:
                    misses += 1
                    if tentative:               # an unconfirmed lock that fails is dropped, its frames lost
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
            elif det is None:
                det = _acquire(gray, bg, radius_at, det_st)
                if det is not None:
                    kf = _CVKalman(det.u_px, det.v_px, st.accel_px, st.meas_px)
                    r_est = det.radius_px
                    tentative = [k] if st.confirm_frames > 1 else []
                    misses = 0
                    acquisitions += 1
            if det is not None:
                cols["u"][k], cols["v"][k], cols["r"][k], cols["conf"][k] = (det.u_px, det.v_px, det.radius_px,
                                                                             det.confidence)
                lost[k] = False
                mk = measure_heading_marker(gray, det, polarity=marker_pol)
                cols["ma"][k], cols["mc"][k] = mk.angle_rad, mk.confidence
                if marker_pol == 0 and mk.confidence > 0.5:
                    marker_votes.append(1 if _marker_sign(gray, det, mk) > 0 else -1)
                    if len(marker_votes) >= 15:
                        marker_pol = 1 if sum(marker_votes) >= 0 else -1
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    for j in tentative:                             # a lock still unconfirmed at the end of the video
        lost[j] = True
    lost = np.array(lost, bool)
    out = {key: np.array(cols[key], float) for key in keys}
    for key in ("u", "v", "r", "ma"):
        out[key][lost] = np.nan
    for key in ("conf", "mc"):
        out[key][lost] = 0.0
        out[key] = np.nan_to_num(out[key])
    return PixelTrack(out["u"], out["v"], out["r"], out["conf"], lost, out["ma"], out["mc"],
                      out["pu"], out["pv"], out["gate"], acquisitions)


def _marker_sign(gray, det, mk):
    """+1 when the marker is brighter than the sphere around it, -1 when darker."""
    a = mk.angle_rad
    r = det.radius_px * 0.52
    x, y = det.u_px + r * math.cos(a), det.v_px + r * math.sin(a)
    xo, yo = det.u_px + r * math.cos(a + math.pi / 2), det.v_px + r * math.sin(a + math.pi / 2)
    val = cv2.getRectSubPix(gray, (1, 1), (x, y))[0, 0]
    ref = cv2.getRectSubPix(gray, (1, 1), (xo, yo))[0, 0]
    return float(val) - float(ref)


def _acquire(gray, bg, radius_at, det_st):
    """Whole-frame search: the most confident sphere among the foreground candidates, or None."""
    H, W = gray.shape
    r_mid = radius_at(W / 2, H / 2)
    best = None
    for c in find_candidates(gray, bg, r_mid, det_st):
        r0 = radius_at(c.u_px, c.v_px)
        d = measure_sphere(gray, bg, c.u_px, c.v_px, r0, search_px=max(4.0, 0.45 * r0), settings=det_st)
        if d.success and (best is None or d.confidence > best.confidence):
            best = d
    return best


# -- geometry and the run ------------------------------------------------------------------------------

def sphere_radius_px(homography, camera_position, depth_m, matrix=None, distortion=None, radius_m=SPHERE_RADIUS_M,
                     n_water=1.333):
    """Approximate image radius [px] of the sphere at an image point, for the detector's prior.

    Returns a function (u, v) -> radius: the sphere's radius over the surface's metres per pixel in the
    direction that is not foreshortened, shrunk by L / (L + d / n) for a centre at depth d seen along a
    slant range L (paraxial apparent depth). Good to about 10 %; the tracker then follows the measured
    radius.
    """
    from video.calibration import pixels_to_surface

    cam = np.asarray(camera_position, float)

    def radius(u, v):
        p = np.array([[u, v], [u + 1.0, v], [u, v + 1.0]])
        s = pixels_to_surface(p, homography, matrix, distortion)
        J = np.column_stack([s[1] - s[0], s[2] - s[0]])
        m = float(np.linalg.svd(J, compute_uv=False)[-1])
        L = float(np.hypot(np.hypot(*(s[0] - cam[:2])), cam[2]))
        return radius_m / max(m, 1e-9) * L / (L + depth_m / n_water)

    return radius


def track_run(run_dir, *, video_start_s=None, refraction="snell", settings=None, progress=True, params=None):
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
    from odin_id.runs import read_depth, read_experiment
    from video.calibration import fit_surface_homography, pixels_to_surface
    from video.clock import estimate_video_start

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
    depth = read_depth(exp)
    n_water = exp.pool.refractive_index
    info_v = probe_video(exp.video_path, exp.video_fps)
    fps = info_v.fps
    n_expected = info_v.frame_count if info_v.frame_count > 0 else None

    d_med = float(np.median(depth["depth_m"]))
    radius_at = sphere_radius_px(hom, cam.position_m, d_med, cam.matrix, cam.distortion, n_water=n_water)

    # background, cleaned of the vehicle wherever it was found in the samples
    frames_s, idx_s = sample_frames(exp.video_path, n_expected or 10 ** 6, st.background_samples)
    if len(frames_s) < 3:
        raise ValueError(f"video file {str(exp.video_path)!r}: could not decode frames across the video "
                         f"(corrupt or truncated)")
    if frames_s[0].shape != (info_v.height, info_v.width):
        raise ValueError(f"video file {str(exp.video_path)!r}: frame size changes inside the video")
    bg = background_model(frames_s, idx_s)
    veh = np.full((len(frames_s), 2), np.nan)
    rad = np.full(len(frames_s), np.nan)
    for i, fr in enumerate(frames_s):
        d = _acquire(fr, bg, radius_at, st.detector)
        if d is not None:
            veh[i], rad[i] = (d.u_px, d.v_px), d.radius_px
    if np.isfinite(rad).any():
        bg = clean_background(bg, veh, np.where(np.isfinite(rad), rad, np.nanmedian(rad)))

    n_hint = n_expected or 0
    px = track_pixels(read_frames(exp.video_path), n_hint, bg, radius_at, fps=fps, settings=st, progress=progress,
                      desc=f"track {exp.run_dir.name}")
    t_loop = time.perf_counter() - t_wall
    n = px.n_frames
    if n_expected is not None and n < n_expected - 1:
        raise ValueError(f"video file {str(exp.video_path)!r} is truncated or corrupt: decoded {n} of the "
                         f"{n_expected} frames its container announces")
    if not np.any(~px.lost):
        raise RuntimeError(f"the vehicle was not found in any of the {n} frames of {str(exp.video_path)!r} "
                           "(check the video and the [camera] section)")

    uv = np.column_stack([px.u_px, px.v_px])
    ok = ~px.lost
    surf = np.full((n, 2), np.nan)
    surf[ok] = pixels_to_surface(uv[ok], hom, cam.matrix, cam.distortion)
    t_video = np.arange(n) / fps

    # clock
    if video_start_s is not None:
        clock = {"video_start_s": float(video_start_s), "method": "given", "source": "--video-start"}
    elif exp.video_start_s is not None:
        clock = {"video_start_s": float(exp.video_start_s), "method": "given", "source": "experiment.toml video.start_s"}
    else:
        xy0 = _to_depth(surf, np.full(n, d_med), cam.position_m, refraction, n_water)
        est = estimate_video_start(t_video, xy0, ok, exp, params=params)
        if not est.success:
            raise ValueError(f"cannot estimate the video clock offset: {est.message}; give it with --video-start S "
                             "or video.start_s in experiment.toml")
        clock = {"video_start_s": est.video_start_s, "method": est.method, "source": "estimated",
                 "score": est.score, "message": est.message, "details": est.details}
    t_vehicle = clock["video_start_s"] + t_video
    dt = depth["t_s"].to_numpy(float)
    dz = depth["depth_m"].to_numpy(float)
    depth_at = np.interp(t_vehicle, dt, dz)
    outside = (t_vehicle < dt[0]) | (t_vehicle > dt[-1])
    xy = _to_depth(surf, np.clip(depth_at, 0.0, None), cam.position_m, refraction, n_water)
    heading = _pool_heading(uv, px.marker_angle_rad, hom, cam, ok)
    hconf = np.where(np.isfinite(heading), px.marker_confidence, 0.0)

    df = pd.DataFrame({"t_s": t_vehicle, "frame": np.arange(n), "u_px": px.u_px, "v_px": px.v_px,
                       "x_m": xy[:, 0], "y_m": xy[:, 1], "heading_rad": heading,
                       "confidence": px.confidence, "lost": px.lost.astype(int),
                       "heading_confidence": hconf, "radius_px": px.radius_px, "depth_m": depth_at})
    tracked = float(np.mean(ok))
    wall = time.perf_counter() - t_wall
    info = {
        "format": "odin-track/1",
        "run": exp.name,
        "video": {"file": exp.video_path.name, "width": info_v.width, "height": info_v.height, "fps": fps,
                  "frames": n, "frames_announced": info_v.frame_count},
        "calibration": {"points": hom.n_points, "inliers": int(np.sum(hom.inliers)),
                        "rmse_px": hom.rmse_px, "max_px": hom.max_px,
                        "residuals_px": [float(r) for r in (hom.residuals_px if hom.residuals_px is not None else [])],
                        "homography": hom.H.tolist(), "undistorted": cam.distortion is not None,
                        "camera_position_m": [float(c) for c in cam.position_m], "refraction": refraction,
                        "refractive_index": n_water},
        "clock": clock,
        "depth": {"log_frames_outside": int(np.sum(outside)), "median_m": d_med},
        "summary": {"frames": n, "tracked": int(np.sum(ok)), "tracked_fraction": tracked,
                    "acquisitions": px.acquisitions,
                    "heading_frames": int(np.sum(hconf > 0)),
                    "mean_confidence": float(np.mean(px.confidence[ok])),
                    "wall_s": wall, "tracking_fps": n / max(t_loop, 1e-9), "overall_fps": n / max(wall, 1e-9)},
    }
    status = 0 if tracked >= 0.99 else 1
    msg = (f"tracked {tracked:.1%} of {n} frames" if status == 0 else
           f"tracked only {tracked:.1%} of {n} frames (lost frames are flagged, not guessed)")
    return TrackResult(True, status, msg, df, info, px)


def _to_depth(surf, depth, camera_position, refraction, n_water):
    from video.calibration import refract_to_depth

    out = np.full_like(surf, np.nan)
    ok = np.all(np.isfinite(surf), axis=1)
    if refraction == "surface":
        out[ok] = surf[ok]
    else:
        out[ok] = refract_to_depth(surf[ok], camera_position, depth[ok], n_water=n_water if refraction == "snell" else 1.0)
    return out


def _pool_heading(uv, angle, hom, cam, ok):
    """Pool-frame heading [rad] of image directions at image points (NaN where no marker)."""
    from video.calibration import pixels_to_surface

    out = np.full(uv.shape[0], np.nan)
    m = ok & np.isfinite(angle)
    if not m.any():
        return out
    step = 3.0
    p1 = uv[m] + step * np.column_stack([np.cos(angle[m]), np.sin(angle[m])])
    s0 = pixels_to_surface(uv[m], hom, cam.matrix, cam.distortion)
    s1 = pixels_to_surface(p1, hom, cam.matrix, cam.distortion)
    d = s1 - s0
    out[m] = np.arctan2(d[:, 1], d[:, 0])
    return out


def write_track(result, run_dir):
    """Write RUN/derived/track.csv and track.json atomically; returns their paths."""
    from odin_id.fileio import atomic_write_text
    from odin_id.runs import derived_dir, write_csv

    out = derived_dir(run_dir)
    csv_path, json_path = out / "track.csv", out / "track.json"
    cols = list(TRACK_COLUMNS) + ["heading_confidence", "radius_px", "depth_m"]
    write_csv(result.frame[cols], csv_path)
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
