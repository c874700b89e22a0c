"""Tracker throughput: `odin track RUN` end to end on a 1280x720 mp4v synthetic run, beside the decode-only rate.

    python benchmarks/track.py                 # makes (once) a 20 s 1280x720 mp4v synthetic run in a cache folder
    python benchmarks/track.py --run RUN_DIR   # any run folder
    python benchmarks/track.py --seconds 60    # a 60 s run of the same plan (made once, in a cache folder of its own)
    python benchmarks/track.py --video-start   # give the true clock (truth.json) instead of estimating it
    python benchmarks/track.py --parallel 1    # odin track --parallel 1: one decoder, one pass

Each of --repeat rounds measures, one after the other (this VM's speed drifts by +-40 % from minute to
minute, so the figures are taken alternately and their medians compared):
- decode only, PyAV (what the tracker reads, video.frames.VideoFrames: FFmpeg's planes, no conversion):
  one reader over the whole video (FFmpeg's own threads), and two single-threaded readers on the two
  halves at once (what `odin track` decodes by default, there in two processes);
- decode only, cv2.VideoCapture.read (BGR, the previous reader), one reader, for reference;
- end to end: `odin track RUN --quiet --json` as a separate process, exactly what a user runs (clock
  estimated unless --video-start), from start to the written derived/track.csv and track.json. Two
  figures: the whole command's wall time (Python start-up and imports included) and the command's own
  wall time from track.json (``summary.wall_s``: from reading the run folder to the written track,
  imports excluded). The command runs with Python's bytecode cache (in a folder of its own where the
  environment turns it off, as this sandbox does; --no-bytecode-cache: as the environment is).
Then the medians (and best) with the time of day, the stages of the fastest run (set-up, tracking loop,
the rest), and for synthetic runs the position error against truth.csv and the clock error against truth.json.
The target is >= 300 frames/s end to end (10x real time at 30 fps) on a 2-core machine. Timings scale
with the load of the machine: the load average is printed before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd


def make_run(folder, seconds=20.0, seed=11):
    from odin_id.stages.synth import SynthConfig, generate_run

    cfg = SynthConfig(
        plan_path=str(Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"),
        seconds=seconds,
        size=(1280, 720),
        codec="mp4v",
        seed=seed,
        progress=True,
    )
    generate_run(folder, cfg, force=True)
    return folder


def decode_rate_cv2(path):
    """frames/s of reading every frame with one cv2.VideoCapture (BGR)."""
    cap = cv2.VideoCapture(str(path))
    n = 0
    t = time.perf_counter()
    while True:
        ok, _ = cap.read()
        if not ok:
            break
        n += 1
    dt = time.perf_counter() - t
    cap.release()
    return n / dt


def decode_rate(path, n_frames, parts=1):
    """frames/s of decoding every frame with `parts` video.frames.VideoFrames readers at once in this process,
    each over its consecutive part, with the threads `odin track` gives them (one reader: FFmpeg's own
    threads; several: none each)."""
    from odin_id.video.frames import VideoFrames

    edges = [int(round(i * n_frames / parts)) for i in range(parts + 1)]
    readers = [
        VideoFrames(
            path,
            queue_size=16,
            start_frame=edges[i],
            count=edges[i + 1] - edges[i],
            threads=0 if parts == 1 else 1,
        )
        for i in range(parts)
    ]
    t = time.perf_counter()
    for r in readers:
        r.start()
    n = 0
    its = [iter(r) for r in readers]
    active = list(range(parts))
    while active:  # whichever has a frame waiting, like the tracker's loop
        for i in [i for i in active if readers[i].ready()] or active[:1]:
            if next(its[i], None) is None:
                active.remove(i)
            else:
                n += 1
    return n / (time.perf_counter() - t)


def bytecode_env():
    """The environment for the measured command with Python's bytecode cache on, as in an installed package:
    where PYTHONDONTWRITEBYTECODE is set (this sandbox sets it) the project's modules would be compiled
    again at every start (~0.05 s); the cache then goes to a folder of its own (PYTHONPYCACHEPREFIX), not
    into the checkout. None when the environment already caches bytecode."""
    if not (sys.flags.dont_write_bytecode or os.environ.get("PYTHONDONTWRITEBYTECODE")):
        return None
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env.setdefault("PYTHONPYCACHEPREFIX", str(Path(tempfile.gettempdir()) / "odin-bench-pycache"))
    return env


def odin_track(run, video_start=None, parallel=None, env=None):
    """Run `odin track RUN --quiet --json` in a new process (environment `env`, default this one's):
    (whole wall [s], its JSON output)."""
    cmd = [sys.executable, "-m", "odin_id.cli.main", "track", str(run), "--quiet", "--json"]
    if parallel is not None:
        cmd += ["--parallel", str(int(parallel))]
    if video_start is not None:
        cmd += ["--video-start", repr(float(video_start))]
    t = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    return time.perf_counter() - t, json.loads(out.stdout)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", help="run folder (default: a cached 20 s 1280x720 mp4v synthetic run)")
    ap.add_argument(
        "--seconds",
        type=float,
        default=20.0,
        help="length of the cached synthetic run when no --run is given (default 20; another length has "
        "its own cache folder)",
    )
    ap.add_argument("--repeat", type=int, default=3, help="end-to-end repetitions (best and median reported)")
    ap.add_argument("--video-start", action="store_true", help="give the true clock from truth.json")
    ap.add_argument(
        "--parallel", type=int, default=None, help="passed to odin track --parallel (default: its own)"
    )
    ap.add_argument(
        "--no-bytecode-cache",
        action="store_true",
        help="run the command in this environment as it is (here PYTHONDONTWRITEBYTECODE=1: the project's "
        "modules compiled at every start) instead of with a bytecode cache, as an installed package has",
    )
    args = ap.parse_args()
    env = None if args.no_bytecode_cache else bytecode_env()
    from odin_id.runs import read_experiment

    if args.run:
        run = Path(args.run)
    else:
        run = Path(os.environ.get("ODIN_BENCH_DIR", Path(tempfile.gettempdir()) / "odin-bench-track"))
        if args.seconds != 20.0:
            run = run.with_name(f"{run.name}-{args.seconds:g}s")
        if not (run / "experiment.toml").exists():
            print(f"making a {args.seconds:g} s 1280x720 mp4v synthetic run in {run} (once) ...")
            make_run(run, seconds=args.seconds)
    exp = read_experiment(run)
    truth = run / "truth.json"
    true_start = json.loads(truth.read_text())["video_start_s"] if truth.exists() else None
    from odin_id.video.frames import probe_video

    n = probe_video(exp.video_path).frame_count
    print(
        f"{time.strftime('%H:%M:%S', time.gmtime())} UTC; load average before: {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} cores (figures scale with the load)"
    )
    print(f"video {exp.video_path.name}: {n} frames {exp.video_path.stat().st_size / 1e6:.0f} MB")
    if env is not None:
        print(
            f"bytecode cache for the command in {env['PYTHONPYCACHEPREFIX']} (PYTHONDONTWRITEBYTECODE is set here)"
        )
        subprocess.run(
            [sys.executable, "-c", "import odin_id.cli.main, odin_id.stages.track"], check=True, env=env
        )
    rows = []
    for k in range(max(1, args.repeat)):
        dec1, dec2, cv = (
            decode_rate(exp.video_path, n),
            decode_rate(exp.video_path, n, 2),
            decode_rate_cv2(exp.video_path),
        )
        whole, out = odin_track(run, true_start if args.video_start else None, args.parallel, env)
        own = out["summary"]["wall_s"]
        rows.append((dec1, dec2, cv, n / own, n / whole, out))
        print(
            f"  round {k + 1} ({time.strftime('%H:%M:%S', time.gmtime())}): decode only PyAV {dec1:.0f} (one reader) / "
            f"{dec2:.0f} (two on the halves), cv2 {cv:.0f} frames/s; odin track own {n / own:.0f}, whole command "
            f"{n / whole:.0f} frames/s",
            flush=True,
        )
    a = np.array([r[:5] for r in rows])
    med, best = np.median(a, axis=0), a.max(axis=0)
    print(
        f"medians of {len(rows)} rounds ({'clock given' if args.video_start else 'clock estimated'}; best in brackets):"
    )
    print(
        f"  decode only: PyAV one reader {med[0]:.0f} ({best[0]:.0f}), two readers on the halves {med[1]:.0f} "
        f"({best[1]:.0f}); cv2.VideoCapture BGR, one reader {med[2]:.0f} ({best[2]:.0f}) frames/s"
    )
    print(
        f"  end to end, `odin track RUN --quiet --json`: own time (track.json wall_s, imports excluded) {med[3]:.0f} "
        f"({best[3]:.0f}) frames/s; whole command incl. Python start-up {med[4]:.0f} ({best[4]:.0f}) frames/s"
    )
    best_out = rows[int(np.argmax(a[:, 3]))][5]
    s = best_out["summary"]
    rest = s["wall_s"] - s["setup_s"] - s["tracking_s"]
    print(
        f"  stages of the fastest: set-up {s['setup_s']:.2f} s (background samples, medians, cleaning; decoding has "
        f"begun), tracking loop {s['tracking_s']:.2f} s, clock + geometry + heading + writing {rest:.2f} s; "
        f"tracked {s['tracked_fraction']:.1%}, {s['acquisitions']} acquisition(s)"
    )
    best = best_out
    if (run / "truth.csv").exists():
        tr = pd.read_csv(run / "truth.csv")
        df = pd.read_csv(run / "derived" / "track.csv")
        df = df[df["lost"] == 0]
        e = np.hypot(
            df["x_m"] - np.interp(df["t_s"], tr["t_s"], tr["x_m"]),
            df["y_m"] - np.interp(df["t_s"], tr["t_s"], tr["y_m"]),
        )
        clock = best["clock"]
        msg = f"position error vs truth.csv: RMSE {100 * np.sqrt(np.mean(e**2)):.2f} cm, max {100 * e.max():.2f} cm"
        if true_start is not None and clock["source"] == "estimated":
            msg += f"; clock error {1e3 * (clock['video_start_s'] - true_start):+.0f} ms ({clock['method']})"
        print(msg)
    print(f"load average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
