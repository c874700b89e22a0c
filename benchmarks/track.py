"""Tracker throughput: `odin track` end to end on a 1280x720 mp4v synthetic run, beside the decode-only rate.

    python benchmarks/track.py                 # makes (once) a 20 s 1280x720 mp4v run in a cache folder
    python benchmarks/track.py --run RUN_DIR   # any run folder

Prints: decode-only frames/s of the same file (cv2.VideoCapture.read, BGR, what the tracker reads),
the tracking loop's frames/s, end-to-end frames/s (open, background, tracking, geometry, writing
derived/track.csv), and, for synthetic runs, the position error against truth.csv. The target is
>= 300 frames/s end to end (10x real time at 30 fps) on a 2-core machine.
"""
from __future__ import annotations

import argparse
import json
import os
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


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", help="run folder (default: a cached 20 s 1280x720 mp4v synthetic run)")
    ap.add_argument("--repeat", type=int, default=2, help="end-to-end repetitions (best is reported)")
    args = ap.parse_args()
    from odin_id.runs import read_experiment
    from video.track import track_run, write_track

    if args.run:
        run = Path(args.run)
    else:
        run = Path(os.environ.get("ODIN_BENCH_DIR", Path(tempfile.gettempdir()) / "odin-bench-track"))
        if not (run / "experiment.toml").exists():
            print(f"making a 20 s 1280x720 mp4v synthetic run in {run} (once) ...")
            make_run(run)
    exp = read_experiment(run)
    truth = run / "truth.json"
    start = json.loads(truth.read_text())["video_start_s"] if truth.exists() else None
    n, fps_dec, cpu_dec = decode_rate(exp.video_path)
    print(f"video {exp.video_path.name}: {n} frames; decode only (cv2 read, BGR): {fps_dec:.0f} frames/s, "
          f"{1e3 * cpu_dec:.2f} ms CPU per frame")
    best = None
    for _ in range(max(1, args.repeat)):
        t, c = time.perf_counter(), time.process_time()
        res = track_run(run, video_start_s=start, progress=False)
        write_track(res, run)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if best is None or wall < best[0]:
            best = (wall, res, cpu)
    wall, res, cpu = best
    s = res.info["summary"]
    print(f"setup (open, {res.info['background']['samples']} background samples, median): {s['setup_s']:.2f} s; "
          f"tracking loop (decode thread + detection): {s['tracking_fps']:.0f} frames/s")
    print(f"end to end (incl. background, geometry, "
          f"writing): {n / wall:.0f} frames/s ({wall:.2f} s for {n} frames); tracked {s['tracked_fraction']:.1%}")
    print(f"CPU time end to end: {1e3 * cpu / n:.2f} ms per frame (all threads); a 2-core machine with nothing "
          f"else running could reach about {2 * n / cpu:.0f} frames/s if decoding and tracking overlap fully")
    if (run / "truth.csv").exists():
        tr = pd.read_csv(run / "truth.csv")
        df = res.frame[res.frame["lost"] == 0]
        e = np.hypot(df["x_m"] - np.interp(df["t_s"], tr["t_s"], tr["x_m"]),
                     df["y_m"] - np.interp(df["t_s"], tr["t_s"], tr["y_m"]))
        print(f"position error vs truth.csv: RMSE {100 * np.sqrt(np.mean(e ** 2)):.2f} cm, max {100 * e.max():.2f} cm")
    print(f"load average now: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (figures scale with the load)")


if __name__ == "__main__":
    main()
