"""Synthetic runs for the video clock's battery, made without video (tests/test_clock_battery.py,
benchmarks/clock.py).

The truth is the foundation simulator driven by the identification excitation of tests/_idsim.py (held
thruster levels, pushes, spins, rests; the first command after 1 s), for either Table 2 itself (the
estimator's own model: a self-consistency case) or a DIFFERENT vehicle, Table 2 with each drag coefficient
and each thrust map value scaled by U(0.8, 1.2) (odin_id.synthesis.truth.perturb_params). The logs are the
synthesis library's sensors (odin_id.synthesis.sensors: IMU with its 6 deg/s yaw rate limit, bias and drift;
depth with noise and quantisation; dropped and duplicated lines). The "track" is the truth seen at the
frame times of a video whose frame 0 is at a known vehicle time: 1 cm of position noise, about 2 % of the
frames dropped (their timestamps missing), lost stretches and single lost frames, optionally a variable
frame rate; the sphere's image radius f R / (H + depth / n) (an overhead camera) with 0.3 px of noise; the
heading with 2 deg of noise, unknown in blocks. Outside the logged span the vehicle rests where the
truth starts or ends.
"""

from __future__ import annotations

from dataclasses import dataclass

import _idsim
import numpy as np
import pandas as pd

from odin_id.params import load_params
from odin_id.runs import THRUSTER_COLUMNS
from odin_id.simulation import simulate
from odin_id.synthesis.sensors import SensorSpec, depth_log, imu_log, log_glitches
from odin_id.synthesis.truth import TruthPerturbation, perturb_params

VEHICLES = ("table2", "different")


@dataclass
class ClockTruth:
    vehicle: str
    t: np.ndarray  # truth times [s], 100 Hz
    x: np.ndarray  # truth states (n, 12)
    thrusters: pd.DataFrame
    depth: pd.DataFrame
    imu: pd.DataFrame


def clock_truth(seconds=75.0, seed=0, vehicle="different", quiet_axes=()):
    """Truth and logs of a log-only excitation run (see the module docstring); `quiet_axes` as in
    _idsim.excitation_volts (("v",): no heave, so no depth evidence)."""
    rng = np.random.default_rng(7000 + seed)
    p = load_params()
    if vehicle == "different":
        p = perturb_params(p, rng, TruthPerturbation(drag_rel=0.2, thruster_rel=0.2))
    elif vehicle != "table2":
        raise ValueError(f"vehicle must be one of {VEHICLES}, got {vehicle!r}")
    tc, V = _idsim.excitation_volts(seconds, seed, quiet_axes=quiet_axes)
    from odin_id.controls import thruster_voltage_control

    sig = thruster_voltage_control(tc, V, p, t_end=seconds)
    x0 = np.zeros(12)
    x0[:3] = [5.0, 4.0, 1.5]
    t = np.arange(0.0, seconds + 1e-9, 0.01)
    x = simulate(sig, p, x0=x0, t_eval=t, rtol=1e-7, atol=1e-9).x
    spec = SensorSpec()
    imu = log_glitches(imu_log(t, x, spec, rng), spec, rng).reset_index(drop=True)
    depth = log_glitches(depth_log(t, x, spec, rng), spec, rng).reset_index(drop=True)
    thr = pd.DataFrame(np.column_stack([tc, V]), columns=list(THRUSTER_COLUMNS))
    return ClockTruth(vehicle, t, x, thr, depth, imu)


def frame_times(duration_s, rng, fps=30.0, drop=0.02, vfr=False):
    """Video-clock frame times from 0: k / fps, or a variable rate (each interval 1/fps x U(0.7, 1.3));
    a fraction `drop` of the frames missing (never frame 0)."""
    n = int(duration_s * fps)
    if vfr:
        t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.7, 1.3, n - 1) / fps)])
    else:
        t = np.arange(n) / fps
    keep = rng.uniform(size=n) >= drop
    keep[0] = True
    return t[keep]


def clock_track(truth, start_s, duration_s=50.0, seed=0, vfr=False, xy_sd=0.01, drop=0.02):
    """The pool-frame "track" of a video whose frame 0 is at vehicle time `start_s`: a dict of t_video, xy,
    ok, radius_px, heading_rad (see the module docstring)."""
    rng = np.random.default_rng(9000 + seed)
    tv = frame_times(duration_s, rng, drop=drop, vfr=vfr)
    tt = np.clip(start_s + tv, truth.t[0], truth.t[-1])
    st = np.column_stack([np.interp(tt, truth.t, truth.x[:, j]) for j in (0, 1, 2)])
    yaw = np.interp(tt, truth.t, np.unwrap(truth.x[:, 5]))
    n = tv.size
    ok = rng.uniform(size=n) >= 0.01
    for _ in range(rng.integers(1, 4)):  # lost stretches of 0.3-2 s
        k = rng.integers(0, n)
        ok[k : k + int(rng.uniform(0.3, 2.0) * 30)] = False
    xy = st[:, :2] + rng.normal(0.0, xy_sd, (n, 2))
    xy[~ok] = np.nan
    # overhead camera 3 m above the water, focal length 800 px, sphere radius 0.3 m; refraction shortens
    # the apparent depth by n = 1.333; off the camera axis the sphere is a little farther away
    rho2 = (st[:, 0] - 5.0) ** 2 + (st[:, 1] - 4.0) ** 2
    radius = 800.0 * 0.3 / np.sqrt((3.0 + st[:, 2] / 1.333) ** 2 + 0.2 * rho2) + rng.normal(0.0, 0.3, n)
    radius[~ok] = np.nan
    vis = rng.uniform(size=n) >= 0.02
    k = 0
    while k < n:  # the marker hidden in blocks of 1-3 s
        k += int(rng.uniform(3, 8) * 30)
        vis[k : k + int(rng.uniform(1, 3) * 30)] = False
        k += 30
    heading = np.where(vis & ok, yaw + rng.normal(0.0, np.deg2rad(2.0), n), np.nan)
    heading = (heading + np.pi) % (2 * np.pi) - np.pi
    return {"t_video": tv, "xy": xy, "ok": ok, "radius_px": radius, "heading_rad": heading}


def battery(n_truths=3, per_truth=4, seed=0, seconds=75.0, duration_s=50.0, max_offset_s=30.0, progress=None):
    """Clock estimates on synthetic runs: `n_truths` truths (cycling through a different vehicle, Table 2,
    and a different vehicle without heave), `per_truth` video starts each drawn in +-`max_offset_s` (every
    other one with a variable frame rate). Returns a list of dicts (start, estimate, vehicle, vfr, heave)."""
    from odin_id.video.clock import estimate_video_start

    rng = np.random.default_rng(seed)
    kinds = [("different", ()), ("table2", ()), ("different", ("v",))]
    p = load_params()
    rows = []
    for i in range(n_truths):
        vehicle, quiet = kinds[i % len(kinds)]
        tr = clock_truth(seconds, seed * 100 + i, vehicle, quiet_axes=quiet)
        for j in range(per_truth):
            start = float(rng.uniform(-max_offset_s, max_offset_s))
            vfr = j % 2 == 1
            trk = clock_track(tr, start, duration_s, seed=seed * 1000 + i * 10 + j, vfr=vfr)
            est = estimate_video_start(
                trk["t_video"],
                trk["xy"],
                trk["ok"],
                tr.thrusters,
                tr.depth,
                p,
                radius_px=trk["radius_px"],
                heading_rad=trk["heading_rad"],
                imu=tr.imu,
            )
            rows.append(dict(start=start, est=est, vehicle=vehicle, vfr=vfr, heave=not quiet))
            if progress:
                progress(rows[-1])
    return rows


def battery_figures(rows, max_uncertainty_s=0.1, tol_s=0.03):
    """(fraction within `tol_s`, misses without a warning (count), false alarms among the good (fraction),
    warnings (fraction)) of battery rows, with clock_warnings at `max_uncertainty_s`."""
    from odin_id.video.clock import clock_warnings

    good = np.array([r["est"].success and abs(r["est"].video_start_s - r["start"]) <= tol_s for r in rows])
    warned = np.array(
        [bool(clock_warnings(r["est"], max_uncertainty_s)) or not r["est"].success for r in rows]
    )
    silent_miss = int(np.sum(~good & ~warned))
    false_alarm = float(np.mean(warned[good])) if good.any() else float("nan")
    return float(good.mean()), silent_miss, false_alarm, float(warned.mean())
