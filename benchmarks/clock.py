"""Cost of the video clock estimate (video.clock.estimate_video_start) as `odin track` makes it.

    python benchmarks/clock.py                          # log-only synthetic runs of 20 s and 45 s (made once)
    python benchmarks/clock.py --run RUN_DIR            # a tracked run: RUN/derived/track.csv is the track
    python benchmarks/clock.py --baseline OLD_CLOCK.py  # alternate with another version of video/clock.py,
                                                        # e.g. `git show REV:video/clock.py > /tmp/clock_old.py`
    python benchmarks/clock.py --battery 12 --per-truth 5   # accuracy: synthetic runs of tests/_clocksim.py

--battery N: N truths (a different vehicle, Table 2, a different vehicle without heave, in turn), each seen
from --per-truth video starts drawn in +-30 s; printed per run: the error, the uncertainty, the
disagreeing evidence, the ambiguity; then, per warning threshold, the fraction within 30 ms, the misses
without a warning, the false alarms among the good estimates and the fraction warned.

Each round makes the three passes `track_run` makes with one run's logs (the first over every offset at
which video and log overlap, the next two with the speed peak searched within 1 s of the previous one),
from an empty model-path cache as in a fresh `odin track`; the CasADi RK4 chain is built once before the
rounds (once per process in `odin track` too: its build time, CasADi's import included, is printed
apart). The synthetic track is truth.csv seen from a known video start with 5 mm of noise and a lost
second (as tests/test_track_clock.py makes it), 30 frames/s. With --baseline the two versions are timed
alternately (this VM's speed drifts by +-40 % from minute to minute) and their offsets compared.
Printed: the time of day and load, the medians per pass and in total, the offset found and its error.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd


def synthetic_case(seconds, start=0.61, seed=8, fps=30.0):
    """(run, t_video, xy, ok, true start) of a log-only synthetic run of the plan surge_6m (made once)."""
    from odin_id.fileio import cache_dir
    from odin_id.stages.synth import SynthConfig, generate_run

    run = cache_dir("bench-clock") / f"surge_{seconds:g}s"
    if not (run / "experiment.toml").exists():
        print(f"making a {seconds:g} s log-only synthetic run in {run} (once) ...", flush=True)
        plan = Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"
        generate_run(
            run,
            SynthConfig(
                plan_path=str(plan), seconds=seconds, video=False, seed=seed, progress=False, pre_roll_s=1.0
            ),
            force=True,
        )
    tr = pd.read_csv(run / "truth.csv")
    t_video = np.arange(0.0, seconds - 1.5, 1 / fps)
    xy = np.column_stack([np.interp(t_video + start, tr["t_s"], tr[c]) for c in ("x_m", "y_m")])
    xy += np.random.default_rng(seed).normal(0.0, 0.005, xy.shape)
    ok = np.ones(len(t_video), bool)
    ok[200:230] = False
    xy[~ok] = np.nan
    return run, t_video, xy, ok, start


def tracked_case(run):
    """(run, t_video, xy, ok, true start or None) from a run's derived/track.csv."""
    from odin_id.runs import read_experiment

    run = Path(run)
    df = pd.read_csv(run / "derived" / "track.csv")
    fps = read_experiment(run).video_fps
    ok = df["lost"].to_numpy() == 0
    truth = run / "truth.json"
    start = json.loads(truth.read_text()).get("video_start_s") if truth.exists() else None
    return run, df["frame"].to_numpy(float) / fps, df[["x_m", "y_m"]].to_numpy(float), ok, start


def load_clock(path, name):
    """A version of video/clock.py loaded from `path` as module `name`."""
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def passes(clock, case, logs, n_passes=3):
    """Times [s] of `n_passes` estimate_video_start calls as track_run makes them, and the last estimate."""
    run, t_video, xy, ok, _ = case
    exp, params, thrusters, depth = logs
    clock._PATH_CACHE.clear()
    near, times = None, []
    for _ in range(n_passes):
        t0 = time.perf_counter()
        est = clock.estimate_video_start(t_video, xy, ok, thrusters, depth, params, speed_search=near)
        times.append(time.perf_counter() - t0)
        if "speed_offset_s" in est.details:
            near = (est.details["speed_offset_s"], 1.0)
    return times, est


def run_battery(n_truths, per_truth, seed):
    """Print the clock battery's runs and figures (tests/_clocksim.py)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import _clocksim

    def show(r):
        e, d = r["est"], r["est"].details
        err = 1e3 * (e.video_start_s - r["start"]) if e.success else float("nan")
        print(
            f"  {r['vehicle']:9s} heave={int(r['heave'])} vfr={int(r['vfr'])} start {r['start']:+7.2f} s: "
            f"error {err:+9.1f} ms, +-{1e3 * d.get('uncertainty_s', float('nan')):6.1f} ms, "
            f"disagreeing {d.get('disagreeing')}, ambiguous {d.get('ambiguous')}",
            flush=True,
        )

    t0 = time.perf_counter()
    rows = _clocksim.battery(n_truths, per_truth, seed=seed, progress=show)
    print(f"{len(rows)} runs in {time.perf_counter() - t0:.1f} s")
    for th in (0.1, 0.05, 0.03):
        good, silent, fa, warned = _clocksim.battery_figures(rows, th)
        print(
            f"  warning above +-{th:.2f} s: within 30 ms {good:.0%}, misses without a warning {silent}, "
            f"false alarms among the good {fa:.0%}, warned {warned:.0%}"
        )


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", action="append", help="tracked run folder(s) (default: log-only synthetic runs)")
    ap.add_argument(
        "--seconds",
        type=float,
        nargs="+",
        default=[20.0, 45.0],
        help="lengths of the synthetic runs [s] (default 20 45)",
    )
    ap.add_argument("--baseline", help="another video/clock.py to time alternately with the checkout's")
    ap.add_argument("--repeat", type=int, default=9, help="rounds (medians reported)")
    ap.add_argument("--battery", type=int, help="accuracy battery over this many synthetic truths")
    ap.add_argument("--per-truth", type=int, default=4, help="video starts per truth (--battery)")
    ap.add_argument("--seed", type=int, default=0, help="battery seed")
    args = ap.parse_args()
    if args.battery:
        return run_battery(args.battery, args.per_truth, args.seed)
    from odin_id.params import load_params
    from odin_id.runs import read_depth, read_experiment, read_thrusters

    t0 = time.perf_counter()
    import odin_id.video.clock as current

    current._rk4_chain()
    print(f"CasADi import and RK4 chain build (once per process): {time.perf_counter() - t0:.3f} s")
    versions = {"current": current}
    if args.baseline:
        versions["baseline"] = load_clock(args.baseline, "clock_baseline")
        versions["baseline"]._rk4_chain()
    cases = [tracked_case(r) for r in args.run] if args.run else [synthetic_case(s) for s in args.seconds]
    for case in cases:
        run, t_video = case[0], case[1]
        exp = read_experiment(run)
        logs = (exp, load_params(exp.params_path), read_thrusters(exp), read_depth(exp))
        print(
            f"{time.strftime('%H:%M:%S', time.gmtime())} UTC, load average {os.getloadavg()[0]:.1f} on "
            f"{os.cpu_count()} cores; {run}: {len(t_video)} frames, {args.repeat} rounds"
        )
        times = {k: [] for k in versions}
        found = {}
        for r in range(args.repeat):
            order = list(versions) if r % 2 == 0 else list(versions)[::-1]
            for k in order:
                ts, est = passes(versions[k], case, logs)
                times[k].append(ts)
                found[k] = est
        for k, v in times.items():
            v = np.asarray(v)
            est = found[k]
            err = "" if case[4] is None else f", error {1e3 * (est.video_start_s - case[4]):+.1f} ms"
            print(
                f"  {k:8s}: median per pass {', '.join(f'{x:.4f}' for x in np.median(v, axis=0))} s, "
                f"total {np.median(v.sum(axis=1)):.4f} s (best {v.sum(axis=1).min():.4f}); "
                f"video start {est.video_start_s:.6f} s ({est.method}){err}"
            )
        if "baseline" in found:
            d = abs(found["baseline"].video_start_s - found["current"].video_start_s)
            print(f"  offsets differ by {1e3 * d:.4f} ms")
        print(f"  load average after: {os.getloadavg()[0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
