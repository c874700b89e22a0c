"""The video clock: when frame 0 was taken on the vehicle's clock, estimated from the logs.

The standard call::

    est = estimate_video_start(t_video, xy, ok, experiment)     # from a pool-frame track
    est.video_start_s, est.method, est.score

Method ("path", the default)
----------------------------
The commanded thruster voltages (thrusters.csv, vehicle clock) drive the ODIN model (odin_id.simulate,
the run's parameters or Table 2) from rest, which predicts the horizontal path the vehicle should
follow. The tracked path (pool frame, video clock) must be that path shifted in time by the unknown
offset, up to a similarity (the unknown start position and start yaw, and a scale that absorbs the
model's thrust error): for every trial offset tau the complex least-squares fit

    z_track(t) ~ c * z_model(tau + t) + b        (z = x + i y, c = scale * exp(i yaw), b = start)

is solved in closed form, over the frames from `lead_s` before the first horizontal command to a few
seconds after it (before the model's drag error has accumulated). The offset with the smallest RMS
residual wins (grid at one frame, then refined to 1 ms); this is repeated for three window lengths and
the median is taken, their spread being the reported uncertainty. A free scale trades off against a
time shift while the vehicle gathers speed, so the offset is good to a few hundredths of a second, not
milliseconds (see docs/tracking.md for measured figures).

Fallback ("onset"): when the model cannot be run, the first thruster command is matched with the
first frame where the tracked vehicle has moved 3 cm from where it rested.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ClockEstimate", "CLOCK_METHODS", "estimate_video_start", "first_command_time", "predicted_path"]

CLOCK_METHODS = {
    "path": "fit the model-predicted horizontal path (from thrusters.csv) to the track over trial offsets",
    "onset": "match the first thruster command with the track's motion onset",
}


@dataclass(frozen=True)
class ClockEstimate:
    """Estimated vehicle-clock time of video frame 0.

    Attributes
    ----------
    success, status, message
        status 0 ok; 1 no thruster command in the log; 2 the vehicle does not move in the track;
        3 the command happens outside the video.
    video_start_s : float
        Vehicle-clock time of frame 0 [s] (NaN on failure).
    method : str
        Key of CLOCK_METHODS used.
    score : float
        RMS residual of the path fit [m] ("path") or NaN.
    details : dict
    """
    success: bool
    status: int
    message: str
    video_start_s: float = float("nan")
    method: str = ""
    score: float = float("nan")
    details: dict = field(default_factory=dict)


def first_command_time(thrusters, threshold_V=0.05, columns=("h1_V", "h2_V", "h3_V", "h4_V")):
    """Vehicle time [s] of the first horizontal thruster command above `threshold_V`, or None."""
    v = np.abs(thrusters[list(columns)].to_numpy(float))
    hit = np.flatnonzero(np.any(v > threshold_V, axis=1))
    return float(thrusters["t_s"].iloc[hit[0]]) if hit.size else None


def predicted_path(thrusters, params, t0_s, t1_s, depth0_m=0.0, rate_hz=100.0):
    """Horizontal path of the model driven by the logged commands, from rest at t0_s.

    Returns
    -------
    t : ndarray (n,)
        Vehicle times [s].
    xy : ndarray (n, 2)
        Model earth-frame x, y [m] relative to the start (start yaw 0).
    """
    from odin_id.controls import thruster_voltage_control
    from odin_id.simulate import simulate

    t = thrusters["t_s"].to_numpy(float)
    volts = thrusters[["h1_V", "h2_V", "h3_V", "h4_V", "v1_V", "v2_V", "v3_V", "v4_V"]].to_numpy(float)
    keep = (t >= t0_s - 1.0) & (t <= t1_s)
    t, volts = t[keep], volts[keep]
    if t.size < 2:
        raise ValueError("fewer than two thruster commands in the fit window")
    t_end = max(t1_s, t[-1] + 1e-3)
    sig = thruster_voltage_control(t - t[0], volts, params, t_end=t_end - t[0])
    x0 = np.zeros(12)
    x0[2] = depth0_m
    te = np.arange(0.0, sig.t_end, 1.0 / rate_hz)
    res = simulate(sig, params, x0=x0, t_eval=te, rtol=1e-7, atol=1e-9)
    return te + t[0], res.x[:, :2] - res.x[0, :2]


def _fit_residual(tau, t_video, z, tm, zm, lo, hi, min_cover=0.8):
    """RMS residual [m] of the complex similarity fit at offset tau, over vehicle times [lo, hi].

    Offsets at which the tracked frames cover less than `min_cover` of the window are refused (a short
    overlap of two resting stretches would otherwise fit perfectly).
    """
    tv = tau + t_video
    lo, hi = max(lo, tm[0]), min(hi, tm[-1])
    m = (tv >= lo) & (tv <= hi)
    if m.sum() < 10 or (tv[m][-1] - tv[m][0]) < min_cover * (hi - lo):
        return np.inf, None
    zp = np.interp(tv[m], tm, zm.real) + 1j * np.interp(tv[m], tm, zm.imag)
    zt = z[m]
    A = np.column_stack([zp, np.ones_like(zp)])
    coef, *_ = np.linalg.lstsq(A, zt, rcond=None)
    r = zt - A @ coef
    return float(np.sqrt(np.mean(np.abs(r) ** 2))), coef


def estimate_video_start(t_video, xy, ok, experiment, params=None, method="path", window_s=8.0, lead_s=1.0):
    """Estimate the vehicle-clock time of video frame 0 from a pool-frame track and the run's logs.

    Parameters
    ----------
    t_video : ndarray (n,)
        Frame times on the video clock (k / fps) [s].
    xy : ndarray (n, 2)
        Tracked pool position [m] (NaN where lost).
    ok : ndarray of bool (n,)
        Frames with a position.
    experiment : odin_id.runs.Experiment
    params : VehicleParams, optional
        Default: the run's params file, else Table 2.
    method : str, default "path"
        One of CLOCK_METHODS.
    window_s, lead_s : float, default 8, 1
        Fit window after / before the first horizontal command [s]. The fit is made over windows of
        0.5, 0.75 and 1 times `window_s` (those that fit in the video); the median offset is returned and
        half their range is reported as ``details["uncertainty_s"]``.

    Returns
    -------
    ClockEstimate
    """
    from odin_id.params import load_params
    from odin_id.runs import read_depth, read_thrusters

    if method not in CLOCK_METHODS:
        raise ValueError(f"unknown clock method {method!r}; valid: {', '.join(CLOCK_METHODS)}")
    thr = read_thrusters(experiment)
    t_cmd = first_command_time(thr)
    if t_cmd is None:
        return ClockEstimate(False, 1, "thrusters.csv has no horizontal thruster command to align with")
    t_video = np.asarray(t_video, float)
    ok = np.asarray(ok, bool) & np.all(np.isfinite(xy), axis=1)
    if ok.sum() < 10:
        return ClockEstimate(False, 2, "too few tracked frames")
    z = xy[:, 0] + 1j * xy[:, 1]
    zs = z[ok]
    rest = zs[: max(10, int(ok.sum() * 0.02))]
    c0 = np.median(rest.real) + 1j * np.median(rest.imag)
    noise = 1.4826 * np.median(np.abs(rest - c0))
    far = np.abs(z - c0) > max(0.03, 4.0 * noise)
    far &= ok
    # moved: the first frame from which the vehicle stays away for 5 frames in a row
    run5 = np.convolve(far.astype(int), np.ones(5, int), "full")[4:] == 5
    moved = run5 if run5.any() else far
    if not moved.any():
        return ClockEstimate(False, 2, "the tracked vehicle never moves 3 cm from where it starts")
    t_move = float(t_video[np.argmax(moved)])
    onset = t_cmd - t_move          # the vehicle starts moving a little after the command: a first guess
    details = {"first_command_s": t_cmd, "motion_onset_video_s": t_move, "onset_estimate_s": onset}
    if method == "onset":
        return ClockEstimate(True, 0, "motion onset matched to the first thruster command", onset, "onset",
                             details=details)
    params = params if params is not None else load_params(experiment.params_path)
    depth = read_depth(experiment)
    lo, hi = t_cmd - lead_s, t_cmd + window_s
    try:
        tm, pm = predicted_path(thr, params, lo - 1.0, hi + 1.0, float(depth["depth_m"].iloc[0]))
    except (ValueError, RuntimeError) as exc:
        details["path_error"] = str(exc)
        return ClockEstimate(True, 0, f"model path unavailable ({exc}); motion onset used", onset, "onset",
                             details=details)
    zm = pm[:, 0] + 1j * pm[:, 1]
    if np.max(np.abs(zm)) < 0.05:
        return ClockEstimate(True, 0, "the model predicts no horizontal motion in the window; motion onset used",
                             onset, "onset", details=details)
    tz, zz = t_video[ok], z[ok]
    dt = float(np.median(np.diff(t_video))) if t_video.size > 1 else 1 / 30
    span = t_video[-1] - t_video[0]
    # the fit window must fit in the video: shorter runs get shorter windows
    windows = [w for w in (0.5 * window_s, 0.75 * window_s, window_s) if lead_s + w <= 0.9 * span]
    if not windows:
        windows = [max(1.0, 0.9 * span - lead_s)]
    grid = np.arange(t_cmd - span, t_cmd + dt, dt)
    near = np.abs(grid - onset) <= max(3.0, 0.25 * span)
    grid = grid[near] if near.any() else grid
    taus, fits = [], []
    for w in windows:
        lo, hi = t_cmd - lead_s, t_cmd + w
        res = np.array([_fit_residual(tau, tz, zz, tm, zm, lo, hi)[0] for tau in grid])
        if not np.isfinite(res).any():
            continue
        i = int(np.nanargmin(res))
        fine = np.arange(grid[i] - 1.5 * dt, grid[i] + 1.5 * dt + 1e-9, 0.001)
        rf = np.array([_fit_residual(tau, tz, zz, tm, zm, lo, hi)[0] for tau in fine])
        j = int(np.argmin(rf))
        taus.append(float(fine[j]))
        fits.append((w, float(rf[j]), _fit_residual(fine[j], tz, zz, tm, zm, lo, hi)[1]))
    if not taus:
        return ClockEstimate(False, 3, "the first command falls outside the video", details=details)
    k = int(np.argsort(taus)[len(taus) // 2])
    tau = taus[k]
    w, rms, coef = fits[k]
    spread = 0.5 * (max(taus) - min(taus)) if len(taus) > 1 else float("nan")
    details.update({"fit_windows_s": windows, "offsets_s": taus, "uncertainty_s": spread,
                    "scale": float(np.abs(coef[0])), "start_yaw_rad": float(np.angle(coef[0])), "residual_m": rms})
    if len(taus) < 2:
        msg = ("model-predicted path fitted to the track over one short window only (a short run): the offset "
               "is uncertain, give --video-start if it is known")
    else:
        msg = f"model-predicted path fitted to the track over {len(taus)} windows (spread +-{spread:.3f} s)"
    return ClockEstimate(True, 0, msg, tau, "path", rms, details)

