"""Small synthetic runs with known truth for the fusion and identification tests (and benchmarks).

Not the project's run generator (``odin_id.stages.synth``, ``odin synth``): a self-contained stand-in that
drives the foundation simulator with rich, seeded thruster-voltage excitation and adds sensor errors
of the documented default sizes:

- IMU at 33.3 Hz: roll/pitch/yaw white noise 0.15 deg, constant roll/pitch bias N(0, 0.05 deg),
  yaw bias N(0, 2 deg) plus a slow drift of 0.5 deg/min, and yaw that cannot follow the true heading
  faster than 6 deg/s (rate limited);
- depth at 33.3 Hz: 5 mm white noise, quantised to 1 mm;
- video track at 30 Hz: x, y with 1 cm white noise, heading with 2 deg noise where the marker is
  visible (about 75 % of the time, in blocks), about 1 % lost frames;
- about 0.5 % dropped and 0.2 % duplicated lines in the IMU and depth logs.

The truth vehicle is Table 2 with drag, CB and thruster maps perturbed by a seeded amount.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from odin_id.controls import thruster_voltage_control
from odin_id.params import load_params
from odin_id.runs import IMU_COLUMNS, THRUSTER_COLUMNS, trajectory_frame, write_csv
from odin_id.simulation import simulate
from odin_id.stage_outputs import record_outputs

LOOP_DT = 0.03  # on-board loop [s] (33.3 Hz)
VIDEO_DT = 1.0 / 30.0


@dataclass
class SynthRun:
    truth_params: object
    truth: pd.DataFrame  # truth.csv columns, 100 Hz
    imu: pd.DataFrame
    depth: pd.DataFrame
    thrusters: pd.DataFrame
    track: pd.DataFrame


def truth_params(seed, base=None):
    """Table 2 with drag (+-15 %), CB (+-0.5 mm) and thruster maps (+-10 %) perturbed, seeded."""
    rng = np.random.default_rng(1000 + seed)
    p = base or load_params()
    f = lambda v, s: tuple(float(a) * (1 + s * rng.uniform(-1, 1)) for a in v)
    newt = [np.array(n) * (1 + 0.10 * rng.uniform(-1, 1, len(n))) for n in p.thruster_newtons]
    return p.replace(
        drag_lin=f(p.drag_lin, 0.15),
        drag_cubic=f(p.drag_cubic, 0.15),
        rot_drag_lin=f(p.rot_drag_lin, 0.15),
        rot_drag_cubic=f(p.rot_drag_cubic, 0.15),
        cb_m=tuple(float(c) + 0.0005 * rng.uniform(-1, 1) for c in p.cb_m),
        name="synthetic-truth",
    ).with_thruster_newtons(newt)


def excitation_volts(seconds, seed, level=1.0, quiet_axes=()):
    """Commanded voltages (n, 8) on the loop grid: independent held levels per thruster, rests, pushes.

    quiet_axes: subset of {"h", "v"} whose thrusters stay at 0 V (a run without that excitation).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, LOOP_DT)
    V = np.zeros((t.size, 8))
    levels = np.array([-5.0, -4.2, -3.5, -2.7, -2.0, -1.2, 0.0, 0.0, 1.2, 2.0, 2.7, 3.5, 4.2, 5.0])
    k = 0
    while k < t.size:
        hold = int(rng.uniform(0.6, 3.0) / LOOP_DT)
        phase = rng.uniform()
        if phase < 0.12:  # rest
            v = np.zeros(8)
        elif phase < 0.30:  # full-thrust push in a body direction, or a fast spin
            sgn = rng.choice([-1.0, 1.0])
            kind = rng.integers(3)
            hold = int(rng.uniform(3.0, 6.0) / LOOP_DT)
            if kind == 0:
                v = np.array([-sgn, sgn, sgn, -sgn, 0, 0, 0, 0]) * 5.0  # surge
            elif kind == 1:
                v = np.array([sgn, sgn, -sgn, -sgn, 0, 0, 0, 0]) * 5.0  # sway
            else:
                v = np.array([sgn, -sgn, sgn, -sgn, 0, 0, 0, 0]) * 4.0  # yaw spin
        else:
            v = rng.choice(levels, 8) * level
            v[4:] *= 0.7
        V[k : k + hold] = v
        k += hold
    V[: int(1.0 / LOOP_DT)] = 0.0
    if "h" in quiet_axes:
        V[:, :4] = 0.0
    if "v" in quiet_axes:
        V[:, 4:] = 0.0
    return t, V


def make_run(seconds=60.0, seed=0, params=None, quiet_axes=(), level=1.0):
    """Simulate a run and its sensors; returns a SynthRun of DataFrames (vehicle clock)."""
    rng = np.random.default_rng(seed)
    p = params or truth_params(seed)
    tc, V = excitation_volts(seconds, seed, level, quiet_axes)
    sig = thruster_voltage_control(tc, V, p, t_end=seconds)
    x0 = np.zeros(12)
    x0[:3] = [5.0, 4.0, 1.5]
    t100 = np.arange(0.0, seconds + 1e-9, 0.01)
    res = simulate(sig, p, x0=x0, t_eval=t100, rtol=1e-9, atol=1e-11)
    X = res.x
    truth = trajectory_frame(res.t, X)

    def at(ts):
        return np.column_stack([np.interp(ts, res.t, X[:, j]) for j in range(12)])

    d2r = np.pi / 180
    # IMU
    ti = np.arange(0.0, seconds, LOOP_DT) + 0.004
    xi = at(ti)
    bias = rng.normal(0, 0.05 * d2r, 2)
    roll = xi[:, 3] + bias[0] + rng.normal(0, 0.15 * d2r, ti.size)
    pitch = xi[:, 4] + bias[1] + rng.normal(0, 0.15 * d2r, ti.size)
    yaw_true = xi[:, 5]
    lim = 6.0 * d2r * LOOP_DT
    yaw = np.empty_like(yaw_true)
    yaw[0] = yaw_true[0]
    for k in range(1, ti.size):
        yaw[k] = yaw[k - 1] + np.clip(yaw_true[k] - yaw[k - 1], -lim, lim)
    yaw = yaw + rng.normal(0, 2.0 * d2r) + 0.5 * d2r / 60 * ti + rng.normal(0, 0.15 * d2r, ti.size)
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
    imu = pd.DataFrame(np.column_stack([ti, roll, pitch, yaw]), columns=list(IMU_COLUMNS))
    # depth
    td = np.arange(0.0, seconds, LOOP_DT) + 0.011
    z = at(td)[:, 2] + rng.normal(0, 0.005, td.size)
    depth = pd.DataFrame({"t_s": td, "depth_m": np.round(z, 3)})
    imu, depth = _drop_dup(imu, rng), _drop_dup(depth, rng)
    thr = pd.DataFrame(np.column_stack([tc, V]), columns=list(THRUSTER_COLUMNS))
    # video track
    tv = np.arange(0.0, seconds, VIDEO_DT)
    xv = at(tv)
    n = tv.size
    lost = rng.uniform(size=n) < 0.01
    vis = np.ones(n, bool)
    k = 0
    while k < n:  # marker hidden in blocks of 1-4 s
        k += int(rng.uniform(2, 8) * 30)
        vis[k : k + int(rng.uniform(1, 4) * 30)] = False
        k += 60
    xm = np.where(lost, np.nan, xv[:, 0] + rng.normal(0, 0.01, n))
    ym = np.where(lost, np.nan, xv[:, 1] + rng.normal(0, 0.01, n))
    hd = xv[:, 5] + rng.normal(0, 2.0 * d2r, n)
    hd = np.where(vis & ~lost, (hd + np.pi) % (2 * np.pi) - np.pi, np.nan)
    track = pd.DataFrame(
        {
            "t_s": tv,
            "frame": np.arange(n),
            "u_px": np.nan,
            "v_px": np.nan,
            "x_m": xm,
            "y_m": ym,
            "heading_rad": hd,
            "confidence": np.where(lost, 0.0, 0.95),
            "lost": lost.astype(int),
        }
    )
    return SynthRun(p, truth, imu, depth, thr, track)


def fit_run(run, name):
    """`run` (a SynthRun) fused and wrapped for the fit: an ``odin_id.identification.FitRun`` called `name`."""
    from odin_id.fusion import fuse
    from odin_id.identification import FitRun

    fr = fuse(run.track, run.depth, run.imu)
    return FitRun.from_frames(fr.state, run.thrusters, run.track, run.depth, run.imu, fr.summary, name=name)


def _drop_dup(df, rng):
    keep = rng.uniform(size=len(df)) > 0.005
    keep[0] = True
    df = df[keep]
    dup = rng.uniform(size=len(df)) < 0.002
    return pd.concat([df, df[dup]]).sort_index(kind="stable").reset_index(drop=True)


def write_run(run, folder, with_track=True, with_truth=True):
    """Write a run folder (docs/formats.md) with derived/track.csv made from truth + noise."""
    folder = Path(folder)
    (folder / "derived").mkdir(parents=True, exist_ok=True)
    (folder / "experiment.toml").write_text(
        '[run]\nname = "idsim"\n\n[pool]\nlength_m = 25.0\nwidth_m = 16.0\ndepth_m = 5.0\n\n[logs]\nimu = "imu.csv"\ndepth = "depth.csv"\nthrusters = "thrusters.csv"\n'
    )
    write_csv(run.imu, folder / "imu.csv")
    write_csv(run.depth, folder / "depth.csv")
    write_csv(run.thrusters, folder / "thrusters.csv")
    if with_truth:
        write_csv(run.truth, folder / "truth.csv", float_format="%.12g")
    if with_track:
        write_csv(run.track, folder / "derived" / "track.csv")
        (folder / "derived" / "track.json").write_text(json.dumps({"clock_offset_s": 0.0}))
        record_outputs(folder / "derived", "track", ["track.csv", "track.json"])
    return folder


def track_from_truth(truth, seed=0, xy_sd=0.01, heading_sd_deg=2.0):
    """A video track (derived/track.csv columns) from truth.csv + noise, for runs made without video."""
    rng = np.random.default_rng(500 + seed)
    t_end = float(truth["t_s"].iloc[-1])
    tv = np.arange(0.3, t_end, VIDEO_DT)
    tt = truth["t_s"].to_numpy(float)
    x = np.interp(tv, tt, truth["x_m"])
    y = np.interp(tv, tt, truth["y_m"])
    yaw = np.interp(tv, tt, np.unwrap(truth["yaw_rad"].to_numpy(float)))
    n = tv.size
    lost = rng.uniform(size=n) < 0.01
    vis = np.ones(n, bool)
    k = 0
    while k < n:
        k += int(rng.uniform(4, 10) * 30)
        vis[k : k + int(rng.uniform(0.5, 2) * 30)] = False
        k += 60
    hd = yaw + rng.normal(0, np.deg2rad(heading_sd_deg), n)
    return pd.DataFrame(
        {
            "t_s": tv,
            "frame": np.arange(n),
            "u_px": np.nan,
            "v_px": np.nan,
            "x_m": np.where(lost, np.nan, x + rng.normal(0, xy_sd, n)),
            "y_m": np.where(lost, np.nan, y + rng.normal(0, xy_sd, n)),
            "heading_rad": np.where(vis & ~lost, (hd + np.pi) % (2 * np.pi) - np.pi, np.nan),
            "confidence": np.where(lost, 0.0, 0.95),
            "lost": lost.astype(int),
        }
    )


def synth_run(folder, seconds=60, seed=0, tether=False, truth_params=None, truth_model=None):
    """`odin synth --excite --no-video` (the project's generator) plus a track.csv from truth + noise.

    truth_model: ``odin synth --truth-model`` text ("all", "lag=0.3,current", ...): a truth the model
    cannot represent exactly (odin_id.synthesis.mismatch); None: the default truth.
    """
    import subprocess
    import sys

    from odin_id.runs import read_truth

    cmd = [
        sys.executable,
        "-m",
        "odin_id",
        "synth",
        str(folder),
        "--excite",
        "--no-video",
        "--seconds",
        str(seconds),
        "--seed",
        str(seed),
        "--quiet",
        "--force",
    ] + ([] if tether else ["--no-tether"])
    if truth_params:
        cmd += ["--truth-params", str(truth_params)]
    if truth_model:
        cmd += ["--truth-model", str(truth_model)]
    subprocess.run(cmd, check=True, capture_output=True)
    tr = track_from_truth(read_truth(folder), seed)
    (Path(folder) / "derived").mkdir(exist_ok=True)
    write_csv(tr, Path(folder) / "derived" / "track.csv")
    (Path(folder) / "derived" / "track.json").write_text(
        json.dumps({"clock_offset_s": 0.0, "source": "truth + noise"})
    )
    record_outputs(Path(folder) / "derived", "track", ["track.csv", "track.json"])
    return Path(folder)
