"""Tracker throughput: `odin track RUN` end to end on a 1280x720 mp4v synthetic run, beside the decode-only rate.

    python benchmarks/track.py                 # makes (once) a 20 s 1280x720 mp4v synthetic run in a cache folder
    python benchmarks/track.py --run RUN_DIR   # any run folder
    python benchmarks/track.py --video-start   # give the true clock (truth.json) instead of estimating it
    python benchmarks/track.py --parallel 1    # odin track --parallel 1: one decoder, one pass

Prints, for the run's video:
- decode only: frames/s of cv2.VideoCapture.read (BGR, what the tracker reads), one decoder, and two
  decoders on the two halves at once (what `odin track` runs by default);
- end to end: `odin track RUN --quiet --json` run as a separate process, exactly what a user runs (clock
  estimated unless --video-start), from start to the written derived/track.csv and track.json. Two
  figures: the whole command's wall time (Python start-up and imports included) and the command's own
  wall time from track.json (``summary.wall_s``: from reading the run folder to the written track,
  imports excluded); best and median of --repeat runs;
- the stages of the best run (set-up, tracking loop, the rest: clock, geometry, heading, writing);
- for synthetic runs, the position error against truth.csv and the clock error against truth.json.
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
    from odin_id.synth import SynthConfig, generate_run

    cfg = SynthConfig(plan_path=str(Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"),
                      seconds=seconds, size=(1280, 720), codec="mp4v", seed=seed, progress=True)
    generate_run(folder, cfg, force=True)
    return folder


def decode_rate(path):
    """(frames, frames/s, CPU s per frame) of reading every frame with one cv2.VideoCapture."""
    cap = cv2.VideoCapture(str(path))
    n = 0
    t, c = time.perf_counter(), time.process_time()
    while True:
        ok, _ = cap.read()
        if not ok:
            break
        n += 1
    dt, dc = time.perf_counter() - t, time.process_time() - c
    cap.release()
    return n, n / dt, dc / max(n, 1)


def decode_rate_parallel(path, n_frames, parts=2):
    """frames/s of reading every frame with `parts` readers in threads, each over its consecutive part
    (what `odin track --parallel 2` decodes; OpenCV releases the GIL while decoding)."""
    import threading

    edges = [int(round(i * n_frames / parts)) for i in range(parts + 1)]
    counts = [0] * parts

    def read(i):
        cap = cv2.VideoCapture(str(path))
        if edges[i]:
            cap.set(cv2.CAP_PROP_POS_FRAMES, edges[i])
        while counts[i] < edges[i + 1] - edges[i]:
            ok, _ = cap.read()
            if not ok:
                break
            counts[i] += 1
        cap.release()

    t = time.perf_counter()
    threads = [threading.Thread(target=read, args=(i,)) for i in range(parts)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    return sum(counts) / (time.perf_counter() - t)


def odin_track(run, video_start=None, parallel=None):
    """Run `odin track RUN --quiet --json` in a new process: (whole wall [s], its JSON output)."""
    cmd = [sys.executable, "-m", "odin_id.cli.main", "track", str(run), "--quiet", "--json"]
    if parallel is not None:
        cmd += ["--parallel", str(int(parallel))]
    if video_start is not None:
        cmd += ["--video-start", repr(float(video_start))]
    t = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return time.perf_counter() - t, json.loads(out.stdout)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", help="run folder (default: a cached 20 s 1280x720 mp4v synthetic run)")
    ap.add_argument("--repeat", type=int, default=3, help="end-to-end repetitions (best and median reported)")
    ap.add_argument("--video-start", action="store_true", help="give the true clock from truth.json")
    ap.add_argument("--parallel", type=int, default=None, help="passed to odin track --parallel (default: its own)")
    args = ap.parse_args()
    from odin_id.runs import read_experiment

    if args.run:
        run = Path(args.run)
    else:
        run = Path(os.environ.get("ODIN_BENCH_DIR", Path(tempfile.gettempdir()) / "odin-bench-track"))
        if not (run / "experiment.toml").exists():
            print(f"making a 20 s 1280x720 mp4v synthetic run in {run} (once) ...")
            make_run(run)
    exp = read_experiment(run)
    truth = run / "truth.json"
    true_start = json.loads(truth.read_text())["video_start_s"] if truth.exists() else None
    print(f"load average before: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (figures scale with the load)")
    n, fps_dec, cpu_dec = decode_rate(exp.video_path)
    print(f"video {exp.video_path.name}: {n} frames {exp.video_path.stat().st_size / 1e6:.0f} MB; decode only "
          f"(one cv2 reader, BGR): {fps_dec:.0f} frames/s, {1e3 * cpu_dec:.2f} ms CPU per frame; two readers on "
          f"the two halves at once: {decode_rate_parallel(exp.video_path, n):.0f} frames/s")
    runs = [odin_track(run, true_start if args.video_start else None, args.parallel) for _ in range(max(1, args.repeat))]
    whole = np.array([w for w, _ in runs])
    own = np.array([o["summary"]["wall_s"] for _, o in runs])
    best = runs[int(np.argmin(own))][1]
    s = best["summary"]
    print(f"end to end, `odin track RUN --quiet --json` ({'clock given' if args.video_start else 'clock estimated'}), "
          f"{len(runs)} runs:")
    print(f"  whole command incl. Python start-up: best {n / whole.min():.0f} frames/s ({whole.min():.2f} s), "
          f"median {n / np.median(whole):.0f} frames/s")
    print(f"  the command's own time (track.json wall_s, imports excluded): best {n / own.min():.0f} frames/s "
          f"({own.min():.2f} s), median {n / np.median(own):.0f} frames/s")
    rest = s["wall_s"] - s["setup_s"] - s["tracking_s"]
    print(f"  stages of the best: set-up {s['setup_s']:.2f} s (background samples, medians, cleaning; decoding has "
          f"begun), tracking loop {s['tracking_s']:.2f} s, clock + geometry + heading + writing {rest:.2f} s; "
          f"tracked {s['tracked_fraction']:.1%}, {s['acquisitions']} acquisition(s)")
    if (run / "truth.csv").exists():
        tr = pd.read_csv(run / "truth.csv")
        df = pd.read_csv(run / "derived" / "track.csv")
        df = df[df["lost"] == 0]
        e = np.hypot(df["x_m"] - np.interp(df["t_s"], tr["t_s"], tr["x_m"]),
                     df["y_m"] - np.interp(df["t_s"], tr["t_s"], tr["y_m"]))
        clock = best["clock"]
        msg = f"position error vs truth.csv: RMSE {100 * np.sqrt(np.mean(e ** 2)):.2f} cm, max {100 * e.max():.2f} cm"
        if true_start is not None and clock["source"] == "estimated":
            msg += f"; clock error {1e3 * (clock['video_start_s'] - true_start):+.0f} ms ({clock['method']})"
        print(msg)
    print(f"load average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
