"""The track stage: a run folder's video -> RUN/derived/track.csv and track.json.

The standard calls::

    result = track_run("RUN")                       # read the run, track, geometry, clock
    write_track(result, "RUN")                      # RUN/derived/track.csv + track.json (atomic)
    write_overlay(result, "RUN", "check.mp4")       # the video with the track drawn on it
    result.frame[["t_s", "x_m", "y_m"]]             # the track (pool frame, vehicle clock)

Steps of :func:`track_run`
--------------------------
1. **Run** (:func:`odin_id.runs.read_experiment`): the video, the camera and the surface homography
   (RANSAC) of the correspondences in experiment.toml.
2. **Decoding** starts at once, in consecutive parts (:func:`odin_id.video.parts.start_parts`), while the
   logs are read and the background is built from frames sampled across the video
   (:func:`odin_id.video.track.setup_background`). The calibration is checked
   (:mod:`odin_id.video.calibration_check`): how many markings, their leave-one-out misses, whether the
   pool's straight edges image straight; with the lens known the camera pose is estimated from the markings
   (:mod:`odin_id.video.pose`) and used for the refraction when ``camera.position_m`` is not given.
3. **Pixel tracking** (:func:`odin_id.video.parts.track_segments`): the sphere's image in every frame.
4. **Clock** (:mod:`odin_id.video.clock`): without ``video.start_s`` (or ``--video-start``) the offset of
   the video clock is estimated from the thruster and depth logs.
5. **Geometry** (:mod:`odin_id.video.geometry`): undistort, the homography, then Snell refraction down to
   the depth logged at the frame's vehicle time (the sphere's centre is at the logged depth); the heading
   from the hull's stripe at the IMU's tilt (:mod:`odin_id.video.heading`).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from odin_id.fileio import atomic_path, write_json
from odin_id.parallel import fork_context
from odin_id.params import load_params
from odin_id.runs import (
    TRACK_COLUMNS,
    derived_dir,
    read_depth,
    read_experiment,
    read_imu,
    read_thrusters,
    voltage_range_warnings,
    write_csv,
)
from odin_id.stage_outputs import stage_outputs
from odin_id.stage_warnings import stage_warning
from odin_id.video.calibration import fit_surface_homography
from odin_id.video.calibration_check import check_camera_geometry, check_lens, check_points, check_pose
from odin_id.video.clock import clock_warnings, estimate_video_start
from odin_id.video.detect import to_gray
from odin_id.video.frames import (
    frame_time_warnings,
    frame_times,
    probe_video,
    read_frames,
    sample_frames,
    video_writer,
)
from odin_id.video.geometry import REFRACTION_MODELS, image_to_pool
from odin_id.video.heading import imu_tilt, track_heading
from odin_id.video.overlay import calibration_layer, draw_frame
from odin_id.video.parts import segment_bounds, start_parts, track_part, track_segments
from odin_id.video.pose import estimate_pose
from odin_id.video.track import PixelTrack, TrackerSettings, setup_background

__all__ = ["TrackResult", "track_run", "track_video_part", "write_overlay", "write_track"]


@dataclass(frozen=True)
class TrackResult:
    """A run's track.

    Attributes
    ----------
    success, status, message
        status 0: tracked; 1: tracked with less than 99 % of the frames.
    columns : dict of ndarray
        The columns of track.csv (:data:`odin_id.runs.TRACK_COLUMNS`) per video frame.
    info : dict
        Everything track.json holds: calibration residuals, clock, summary, settings.
    pixels : PixelTrack
    homography : SurfaceHomography
        The surface homography the track used (after the markings were snapped).
    """

    success: bool
    status: int
    message: str
    columns: dict
    info: dict
    pixels: PixelTrack
    homography: object = None

    @functools.cached_property
    def frame(self):
        """:attr:`columns` as a pandas DataFrame (made on first use: ``odin track`` does not import pandas,
        whose import takes longer than a short run's tracking)."""
        import pandas as pd

        return pd.DataFrame(self.columns)


def track_run(
    run_dir,
    *,
    video_start_s=None,
    refraction="snell",
    silhouette=True,
    settings=None,
    progress=True,
    params=None,
    part_runner=None,
):
    """Track the vehicle in a run folder's video and express the track in the pool frame.

    Parameters
    ----------
    run_dir : str or Path
        Run folder (docs/formats.md) with a [video] and a [camera] section and a depth log.
    video_start_s : float, optional
        Vehicle-clock time of frame 0 [s]; overrides ``video.start_s``; when both are absent the offset
        is estimated from the logs (:func:`odin_id.video.clock.estimate_video_start`).
    refraction : str, default "snell"
        One of REFRACTION_MODELS: "snell", "straight" (no refraction) or "surface" (no depth correction).
    silhouette : bool, default True
        Correct the offset of the sphere's outline centre from its centre's image
        (:func:`odin_id.video.geometry.silhouette_offset_px`).
    settings : TrackerSettings, optional
    progress : bool, default True
        Progress bar (frames per second) on stderr.
    params : VehicleParams, optional
        Vehicle model for the clock estimate (default: the run's params file or Table 2).
    part_runner : callable, optional
        ``part_runner(video_path, bounds, q_size, threads)`` -> an object with ForkedPart's ``send``,
        ``result``, ``count`` and ``stop`` that tracks the part `bounds` elsewhere with
        :func:`track_video_part` (e.g. as a task of another scheduler). Default: the parts after the
        first run in forked processes (:func:`odin_id.parallel.fork_context`) or in this one.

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
    # BLAS (NumPy's and OpenCV's OpenBLAS) on one thread, in the forked parts too: the matrices here are
    # tiny and the parts already fill the cores, on which idle BLAS threads otherwise spin
    with threadpool_limits(limits=1, user_api="blas"):
        opts = _Options(
            video_start_s,
            refraction,
            silhouette,
            settings or TrackerSettings(),
            progress,
            params,
            part_runner,
        )
        return _track_run(run_dir, opts)


def track_video_part(
    path, bounds, q_size, threads, fps, settings, bg, radius_at, clock_logs=None, track_kw=None
):
    """Track one part [b0, b1) of a video in this process, from its own reader: what a forked part of
    :func:`track_run` does (:func:`odin_id.video.parts.track_part`), as a plain function of its inputs for
    a `part_runner`'s task. Returns track_part's (PixelTrack, first frame's digest, extra last frame's
    digest, clock model paths)."""
    with threadpool_limits(limits=1, user_api="blas"):
        (reader,), _ = start_parts(path, [tuple(bounds)], q_size, threads, fps, settings, None)
        try:
            return track_part(reader, False, bounds, fps, settings, bg, radius_at, clock_logs, track_kw)
        finally:
            reader.close()


@dataclass(frozen=True)
class _Options:
    """The options of :func:`track_run` (`settings` filled in)."""

    video_start_s: float
    refraction: str
    silhouette: bool
    settings: TrackerSettings
    progress: bool
    params: object
    part_runner: object = None


@dataclass(frozen=True)
class _Setup:
    """What the set-up read and built besides the pixel track.

    Attributes
    ----------
    depth : dict of ndarray
        The depth log.
    thrusters : dict of ndarray or None
        The thruster log, read only when the clock is to be estimated.
    params : VehicleParams or None
        The vehicle model of the clock estimate (None when it is not estimated and none was given).
    depth_median_m : float
        The depth log's median: the depth of the radius prior and of the clock's first pass.
    homography : SurfaceHomography
        The one kept after the markings were snapped.
    background : dict
        track.json's "background".
    lens_check : dict
        :func:`odin_id.video.calibration_check.check_lens` on the sampled frames' median.
    seconds : float
        The set-up's time since the start of the command [s].
    log_warnings : list
        Warnings about the logs read (thruster commands outside the maps).
    """

    depth: dict
    thrusters: dict
    params: object
    depth_median_m: float
    homography: object
    background: dict
    lens_check: dict
    seconds: float
    log_warnings: list


class _Marks:
    """Times [s] since the start of the command at the end of the set-up's steps (track.json's summary)."""

    def __init__(self):
        self.t0 = time.perf_counter()
        self.marks = {}

    def __call__(self, name):
        self.marks[name] = time.perf_counter() - self.t0
        return self.marks[name]

    def since(self):
        return time.perf_counter() - self.t0


def _track_run(run_dir, opts):
    if opts.refraction not in REFRACTION_MODELS:
        raise ValueError(
            f"unknown refraction model {opts.refraction!r}; valid: {', '.join(REFRACTION_MODELS)}"
        )
    marks = _Marks()
    exp, hom = _read_run(run_dir)
    info_v = probe_video(exp.video_path, exp.video_fps)
    check_camera_geometry(exp.camera, (info_v.width, info_v.height), exp.pool)
    _check_image_size(exp, info_v)
    ft = frame_times(exp.video_path, exp.video_fps)  # before the parts fork: they reuse its table
    _check_overlap(exp, opts, ft)
    given = exp.camera.position_m is not None
    exp, pose = _camera_pose(exp, exp.camera.points_pixel, (info_v.width, info_v.height))
    px, setup = _track_pixels(exp, info_v, ft, hom, opts, marks)
    exp, calib = _check_calibration(exp, setup, pose, given, (info_v.width, info_v.height))
    t_loop = marks.since() - setup.seconds
    _check_frames(exp, px, ft.n_frames)
    fps = ft.fps
    n = px.n_frames
    uv = np.column_stack([px.u_px, px.v_px])
    t_video = ft.of_frames(n)  # each frame's presentation time [s] after frame 0's
    clock = _clock(exp, opts, uv, ~px.lost, t_video, setup, px, fps)
    columns, outside = _pool_track(exp, px, uv, clock["video_start_s"] + t_video, setup, opts, fps)
    info = _track_info(exp, info_v, ft, px, opts, clock, setup, outside, columns, calib)
    wall = marks.since()
    info["summary"].update(
        {
            "wall_s": wall,
            "setup_s": setup.seconds,
            "setup_marks_s": marks.marks,
            "tracking_s": t_loop,
            "tracking_fps": n / max(t_loop, 1e-9),
            "overall_fps": n / max(wall, 1e-9),
        }
    )
    tracked = info["summary"]["tracked_fraction"]
    status = 0 if tracked >= 0.99 else 1
    if status:
        info["warnings"].append(_lost_warning(px, t_video))
    msg = (
        f"tracked {tracked:.1%} of {n} frames"
        if status == 0
        else f"tracked only {tracked:.1%} of {n} frames (lost frames are flagged, not guessed)"
    )
    return TrackResult(True, status, msg, columns, info, px, setup.homography)


def _check_overlap(exp, opts, ft):
    """A given video start must put the video inside the logs' time span (else nothing can be placed)."""
    start = opts.video_start_s if opts.video_start_s is not None else exp.video_start_s
    if start is None or ft.n_frames == 0:
        return
    source = "--video-start" if opts.video_start_s is not None else f"video.start_s in {exp.experiment_path}"
    t = read_depth(exp, as_frame=False)["t_s"]
    v0, v1 = start + ft.times_s[0], start + ft.times_s[-1]
    if v1 < t[0] or v0 > t[-1]:
        raise ValueError(
            f"{source} = {start:g} s puts the video at vehicle time {v0:.3f}..{v1:.3f} s, outside the "
            f"depth log's {t[0]:.3f}..{t[-1]:.3f} s: no frame can be placed; give the vehicle-clock time "
            "of frame 0, or leave it out to have it estimated"
        )


def _lost_warning(px, t_video):
    """The frames-lost warning: how many frames, and the longest stretch without the vehicle."""
    lost = np.asarray(px.lost, bool)
    n = lost.size
    edges = np.flatnonzero(np.diff(np.concatenate([[0], lost.astype(int), [0]])))
    starts, ends = edges[::2], edges[1::2]
    k = int(np.argmax(ends - starts))
    t0, t1 = t_video[starts[k]], t_video[ends[k] - 1]
    return stage_warning(
        "frames-lost",
        f"the vehicle was found in only {np.mean(~lost):.1%} of the {n} frames; the longest gap is "
        f"{ends[k] - starts[k]} frames, video time {t0:.2f}..{t1:.2f} s. Lost frames have empty positions "
        "(the fusion bridges them with the IMU and depth logs). Watch `odin track --overlay` to see what "
        "hid the vehicle there (glare, an occlusion, the pool edge).",
    )


def _read_run(run_dir):
    """The run's Experiment and the surface homography of its [camera] points."""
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
    return exp, hom


def _check_image_size(exp, info_v):
    """The video must have the size the lens was measured at (intrinsics scale with the image)."""
    cam = exp.camera
    if cam.image_size is None:
        return
    w, h = (int(v) for v in cam.image_size)
    if (w, h) != (info_v.width, info_v.height):
        where = cam.lens_path if cam.lens_path is not None else exp.experiment_path
        raise ValueError(
            f"{where}: the lens was measured at {w}x{h} px but the video {exp.video_path.name} is "
            f"{info_v.width}x{info_v.height} px; measure the lens at the video's size (`odin lens`)"
        )


def _camera_pose(exp, pixels, size):
    """(exp, pose): the camera pose from the markings when the lens is known (None otherwise); without
    ``camera.position_m`` the run's camera gets the estimated position."""
    cam = exp.camera
    if cam.matrix is None:
        return exp, None
    try:
        pose = estimate_pose(pixels, cam.points_pool, cam.matrix, cam.distortion, size=size)
    except ValueError as exc:
        if cam.position_m is None:
            raise ValueError(f"{exp.experiment_path}: [camera] points: {exc}") from None
        return exp, None
    if cam.position_m is None:
        exp = dataclasses.replace(exp, camera=dataclasses.replace(cam, position_m=pose.position_m.copy()))
    return exp, pose


def _check_calibration(exp, setup, pose, given, size):
    """(exp, calibration checks): the markings (as the homography used them: snapped where they were),
    the lens (from the set-up) and the pose, re-estimated from snapped markings; the estimated position
    replaces the set-up's one when the position was not `given`."""
    cam, hom = exp.camera, setup.homography
    used = np.asarray(hom.snapped["pixels"], float) if hom.snapped else cam.points_pixel
    points = check_points(used, cam.points_pool, cam.matrix, cam.distortion, hom)
    pose_info = None
    if pose is not None:
        if hom.snapped:
            exp0 = (
                exp if given else dataclasses.replace(exp, camera=dataclasses.replace(cam, position_m=None))
            )
            exp1, pose1 = _camera_pose(exp0, used, size)
            if pose1 is not None:
                exp, pose = exp1, pose1
        pose_info = check_pose(pose, cam.position_m if given else None)
        pose_info["source"] = "given" if given else "estimated"
    warnings = points.pop("warnings") + setup.lens_check["warnings"]
    if pose_info is not None:
        warnings += pose_info.pop("warnings")
    lens = {k: v for k, v in setup.lens_check.items() if k != "warnings"}
    return exp, {"points": points, "lens": lens, "pose": pose_info, "warnings": warnings}


def _read_logs(exp, estimate_clock, params):
    """(depth, thrusters, params): the depth log; the thruster log and the vehicle model only when the
    clock is to be estimated (else None and `params`)."""
    depth = read_depth(exp, as_frame=False)
    thrusters = None
    if estimate_clock:
        thrusters = read_thrusters(exp, as_frame=False)
        if params is None:
            params = load_params(exp.params_path)
    return depth, thrusters, params


def _track_pixels(exp, info_v, ft, hom, opts, marks):
    """The pixel track of the run's video, and the :class:`_Setup` made on the way.

    Decoding for the tracking starts first, in parallel with the rest of the set-up (reading the logs,
    the background; bounded read-ahead), in parts decoded and tracked in parallel (each by its own
    decoder; the parts after the first in forked processes, which get the background when it is ready)."""
    st = opts.settings
    fps = ft.fps
    n_expected = ft.n_frames
    estimate_clock = opts.video_start_s is None and exp.video_start_s is None
    frame_mb = info_v.width * info_v.height * 1.5 / 1e6  # decoded 4:2:0 planes
    bounds = segment_bounds(n_expected, fps, st.segments, st.segment_min_s)
    q_size = max(8, int(st.read_ahead_mb / len(bounds) / max(frame_mb, 1e-3)))
    threads = st.decoder_threads or (1 if len(bounds) > 1 else 0)
    ctx = fork_context() if st.segment_processes and len(bounds) > 1 else None
    readers, workers, bar = [], [], None
    try:
        if opts.part_runner is not None and len(bounds) > 1:  # the parts after the first elsewhere
            workers = [opts.part_runner(exp.video_path, b, q_size, threads) for b in bounds[1:]]
            readers, _ = start_parts(exp.video_path, bounds[:1], q_size, threads, fps, st, None)
        else:
            readers, workers = start_parts(exp.video_path, bounds, q_size, threads, fps, st, ctx)
        marks("decoding")
        depth, thrusters, params = _read_logs(exp, estimate_clock, opts.params)
        marks("logs")
        d_med = float(np.median(depth["depth_m"]))
        bg, bg_info, mask, hints, hom, radius_at, lens = _background(exp, info_v, ft, hom, d_med, st, marks)
        log_warnings = (
            [] if thrusters is None else voltage_range_warnings(thrusters, params, exp.log_paths["thrusters"])
        )
        setup = _Setup(depth, thrusters, params, d_med, hom, bg_info, lens, marks("cleaned"), log_warnings)
        if opts.progress:
            from tqdm import tqdm  # only for the bar (its import: ~25 ms of `odin track --quiet`)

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
        px = track_segments(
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
    return px, setup


def _background(exp, info_v, ft, hom, depth_m, st, marks):
    """The background from keyframes spread over the video (:func:`odin_id.video.frames.sample_frames`: one
    seek and about one decode each), read while the tracking's readers have begun decoding; the radius prior
    at depth `depth_m`; the lens check on the samples' median grey frame. Returns (bg, background info, water
    mask, acquisition hints, homography, radius prior, lens check)."""
    frames_s, idx_s = sample_frames(exp.video_path, ft.n_frames, st.background_samples)
    marks("samples")
    if len(frames_s) < 3:
        raise ValueError(
            f"video file {str(exp.video_path)!r}: could not decode frames across the video "
            f"(corrupt or truncated)"
        )
    if frames_s[0].shape[:2] != (info_v.height, info_v.width):
        raise ValueError(f"video file {str(exp.video_path)!r}: frame size changes inside the video")
    gray = np.median(np.stack([to_gray(f) for f in frames_s[:: max(1, len(frames_s) // 7)]]), axis=0)
    bg, resting, hints, mask, hom, radius_at = setup_background(
        frames_s, idx_s, exp.camera, hom, exp.pool, (info_v.width, info_v.height), depth_m, st, marks
    )
    bg_info = {
        "samples": int(len(idx_s)),
        "resting_vehicle_px": None if resting is None else [float(resting.u_px), float(resting.v_px)],
    }
    cam = exp.camera
    lens = check_lens(
        gray, hom.H, (exp.pool.length_m, exp.pool.width_m), cam.matrix, cam.distortion, cam.points_pool
    )
    marks("lens")
    return bg, bg_info, mask, hints, hom, radius_at, lens


def _check_frames(exp, px, n_expected):
    """The errors of a truncated video and of a vehicle found nowhere."""
    n = px.n_frames
    if n_expected is not None and n < n_expected - 1:
        raise ValueError(
            f"video file {str(exp.video_path)!r} is truncated or corrupt: decoded {n} of the "
            f"{n_expected} frames its packets hold"
        )
    if not np.any(~px.lost):
        raise RuntimeError(
            f"the vehicle was not found in any of the {n} frames of {str(exp.video_path)!r} "
            "(check the video and the [camera] section)"
        )


def _clock(exp, opts, uv, ok, t_video, setup, px, fps):
    """track.json's clock: the given video start, or the estimate (several passes, see below)."""
    if opts.video_start_s is not None:
        return {"video_start_s": float(opts.video_start_s), "method": "given", "source": "--video-start"}
    if exp.video_start_s is not None:
        return {
            "video_start_s": float(exp.video_start_s),
            "method": "given",
            "source": "experiment.toml video.start_s",
        }
    # first with the median depth, then once more with the depth log read at the first estimate (a run
    # with heave moves the vehicle's image as much as a horizontal motion would); the first pass searches
    # every offset where video and logs overlap, later ones within 1 s of the combined estimate
    n_water = exp.pool.refractive_index
    n_eff = n_water if opts.refraction == "snell" else 1.0
    depth, hom = setup.depth, setup.homography
    depth_v = np.full(len(t_video), setup.depth_median_m)
    try:
        imu = read_imu(exp, as_frame=False)
    except (ValueError, OSError):
        imu = None
    passes, near, first, heading = [], None, None, None
    for _ in range(4):  # converges in 2-4 passes on the example runs
        xy0 = image_to_pool(uv, depth_v, hom, exp.camera, opts.refraction, n_water, silhouette=False)
        if imu is not None and heading is None:
            heading, _ = track_heading(px, xy0, depth_v, None, hom, exp.camera, n_eff, fps, opts.settings)
        est = estimate_video_start(
            t_video,
            xy0,
            ok,
            setup.thrusters,
            depth,
            setup.params,
            speed_search=near,
            radius_px=px.radius_px,
            heading_rad=heading,
            imu=imu,
        )
        first = first or est
        if not est.success or est.method == "onset":
            break
        near = (est.video_start_s, 1.0)
        passes.append(est.video_start_s)
        if len(passes) > 1 and abs(passes[-1] - passes[-2]) < 0.005:
            break
        depth_v = np.interp(est.video_start_s + t_video, depth["t_s"], depth["depth_m"])
    if not est.success:
        raise ValueError(
            f"cannot estimate the video clock offset: {est.message}; give it with --video-start S "
            "or video.start_s in experiment.toml"
        )
    # the whole-range ambiguity is the first pass's (later passes search near the estimate only)
    keys = ("second_peak_s", "second_score", "best_score", "ambiguous")
    est = dataclasses.replace(est, details={**est.details, **{k: first.details.get(k) for k in keys}})
    unc = est.details.get("uncertainty_s")
    if len(passes) > 1 and unc is not None and np.isfinite(unc):
        unc = max(unc, abs(passes[-1] - passes[-2]))  # an unconverged last pass counts as uncertainty
        est = dataclasses.replace(est, details={**est.details, "uncertainty_s": unc})
    return {
        "video_start_s": est.video_start_s,
        "method": est.method,
        "source": "estimated",
        "uncertainty_s": unc,
        "score": est.score,
        "message": est.message,
        "passes_s": passes,
        "details": est.details,
        "warnings": clock_warnings(est),
    }


def _read_tilt(exp, t_vehicle):
    """Roll and pitch [rad] from the run's IMU log at the given vehicle times, or None without an IMU log."""
    try:
        imu = read_imu(exp, as_frame=False)
    except (ValueError, OSError):
        return None
    return imu_tilt(imu, t_vehicle)


def _pool_track(exp, px, uv, t_vehicle, setup, opts, fps):
    """track.csv's columns (pool position at the logged depth, heading) from the pixel track `px` (its
    centres `uv`), and the number of frames outside the depth log."""
    n_water = exp.pool.refractive_index
    cam, hom = exp.camera, setup.homography
    dt, dz = setup.depth["t_s"], setup.depth["depth_m"]
    depth_at = np.interp(t_vehicle, dt, dz)
    outside = int(np.sum((t_vehicle < dt[0]) | (t_vehicle > dt[-1])))
    xy = image_to_pool(uv, depth_at, hom, cam, opts.refraction, n_water, silhouette=opts.silhouette)
    tilt = _read_tilt(exp, t_vehicle)
    n_eff = n_water if opts.refraction == "snell" else 1.0
    heading, hconf = track_heading(px, xy, depth_at, tilt, hom, cam, n_eff, fps, opts.settings)
    columns = {
        "t_s": t_vehicle,
        "frame": np.arange(px.n_frames),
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
    return columns, outside


def _track_info(exp, info_v, ft, px, opts, clock, setup, outside, columns, calib):
    """track.json (the summary's times are added by the caller)."""
    cam, hom = exp.camera, setup.homography
    n = px.n_frames
    ok = ~px.lost
    timing = ft.summary()
    return {
        "format": "odin-track/1",
        "run": exp.name,
        "warnings": calib["warnings"]
        + frame_time_warnings(timing, exp.video_path)
        + clock.pop("warnings", []),
        "video": {
            "file": exp.video_path.name,
            "width": info_v.width,
            "height": info_v.height,
            "fps": ft.fps,
            "frames": n,
            "frames_announced": info_v.frame_count,
            "frame_times": ft.source,
            "timing": timing,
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
            "camera_position_source": "estimated"
            if calib["pose"] and calib["pose"]["source"] == "estimated"
            else "given",
            "leave_one_out": calib["points"],
            "lens_check": calib["lens"],
            "pose": calib["pose"],
            "refraction": opts.refraction,
            "silhouette_correction": bool(opts.silhouette),
            "refractive_index": exp.pool.refractive_index,
        },
        "clock": clock,
        "background": setup.background,
        "depth": {"log_frames_outside": outside, "median_m": setup.depth_median_m},
        "summary": {
            "frames": n,
            "tracked": int(np.sum(ok)),
            "tracked_fraction": float(np.mean(ok)),
            "acquisitions": px.acquisitions,
            "heading_frames": int(np.sum(columns["heading_confidence"] > 0)),
            "mean_confidence": float(np.mean(px.confidence[ok])),
        },
    }


def write_track(result, run_dir):
    """Write RUN/derived/track.csv and track.json as one output set (with derived/track.manifest.json,
    recording the video, logs, lens and parameter files read: docs/outputs.md); returns their paths.

    Raises ValueError when another `odin track` is writing to the run (its lock) or the disk is full."""
    exp = read_experiment(run_dir)
    out = derived_dir(run_dir)
    data = [exp.video_path] + [p for p in exp.log_paths.values() if p is not None]
    config = [exp.experiment_path] + [
        p for p in (exp.camera.lens_path if exp.camera else None, exp.params_path) if p is not None
    ]
    cal, clock = result.info.get("calibration", {}), result.info.get("clock", {})
    options = {
        "refraction": cal.get("refraction"),
        "silhouette_correction": cal.get("silhouette_correction"),
        "video_start_s": clock.get("video_start_s") if clock.get("source") != "estimated" else None,
    }
    with stage_outputs(out, "track", [p for p in data if Path(p).is_file()], config, options) as files:
        write_csv({c: result.columns[c] for c in TRACK_COLUMNS}, files.path("track.csv"))
        write_json(files.path("track.json"), result.info)
    return out / "track.csv", out / "track.json"


def write_overlay(result, run_dir, out_path, progress=True):
    """Write the run's video with the calibration and the track drawn on it, atomically (mp4v): the pool
    outline, a 1 m grid and every calibration point with its reprojection
    (:func:`odin_id.video.overlay.calibration_layer`, through the homography the track used), then the
    detection, the gate and the track (:func:`odin_id.video.overlay.draw_frame`).

    Parameters
    ----------
    result : TrackResult
    run_dir : str or Path
        The run folder (its video is read again).
    out_path : str or Path
        Output video file (.mp4 recommended).
    progress : bool, default True
    """
    exp = read_experiment(run_dir)
    fps = float(result.info["video"]["fps"])
    size = (result.info["video"]["width"], result.info["video"]["height"])
    px = result.pixels
    rows = result.frame
    hom = result.homography
    if hom is None:
        hom = fit_surface_homography(
            exp.camera.points_pixel, exp.camera.points_pool, exp.camera.matrix, exp.camera.distortion
        )
    points = np.asarray(hom.snapped["pixels"], float) if hom.snapped else exp.camera.points_pixel
    layer = calibration_layer(size, hom, exp.camera, exp.pool, points, exp.camera.points_pool)
    bar = None
    if progress:
        from tqdm import tqdm  # only for the bar (its import: ~25 ms of `odin track --quiet`)

        bar = tqdm(total=px.n_frames, unit="frame", desc="overlay", file=sys.stderr, mininterval=0.5)
    try:
        with atomic_path(out_path, suffix=".mp4") as tmp:
            vw = video_writer(tmp, fps, size, name=out_path, what="overlay video")
            try:
                for k, fr in enumerate(read_frames(exp.video_path, bgr=True)):
                    if k >= px.n_frames:
                        break
                    if fr.ndim == 2:
                        fr = cv2.cvtColor(fr, cv2.COLOR_GRAY2BGR)
                    vw.write(draw_frame(fr.copy(), k, px, rows.iloc[k], layer=layer))
                    if bar is not None:
                        bar.update(1)
            finally:
                vw.release()
    finally:
        if bar is not None:
            bar.close()
    return out_path
