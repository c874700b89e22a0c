"""Detector CPU per tracked frame: the video.detect calls of one `odin track` pass, recorded and replayed.

    python benchmarks/detect.py                       # records the benchmark run of benchmarks/track.py, replays
    python benchmarks/detect.py --run RUN_DIR         # any run folder (its video is tracked once, in one pass)
    python benchmarks/detect.py --against OLD.py      # also replay with another version of video/detect.py,
                                                      # alternately, and compare every result with it
    (e.g. git show HEAD~1:video/detect.py > /tmp/old_detect.py)
    python benchmarks/detect.py --cv-threads 1        # replay with OpenCV's thread pool off

Recording: ``odin_id.stages.track.track_run`` runs in this process with ``TrackerSettings(segments=1)`` while the
detector functions it calls (measure_sphere, find_candidates, marker_response, marker_centroid,
background_model, find_resting_vehicle, clean_background) are wrapped to keep their arguments (arrays
copied) and results. The recording is cached in ``odin_id.fileio.cache_dir("bench-detect")`` (keyed on the
run folder and its video's size and time stamp; --rerecord makes it anew, e.g. after video/track.py changed
its calls).

Replay: each group of calls (the per-frame tracking calls of locked frames, the whole-frame acquisition
calls, the set-up calls) is run again --repeat times; the CPU time (time.process_time) of each round,
per tracked frame for the tracking group, is printed with its median and best. With --against the two
modules take turns every 64 calls within each round (this VM's speed drifts by +-40 % from minute to
minute and within seconds), and every result of one is compared with the other's (bit-identical fields,
or the largest difference).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import math
import os
import pickle
import sys
import tempfile
import time
from dataclasses import fields, is_dataclass
from pathlib import Path

import numpy as np

RECORDED = (
    "measure_sphere",
    "find_candidates",
    "marker_response",
    "marker_centroid",
    "background_model",
    "find_resting_vehicle",
    "clean_background",
)
GROUPS = {
    "tracking": ("measure_sphere", "marker_response", "marker_centroid"),
    "acquisition": ("find_candidates", "measure_sphere"),
    "set-up": ("background_model", "find_resting_vehicle", "clean_background"),
}


def _copy(a):
    return np.array(a, copy=True) if isinstance(a, np.ndarray) else a


def record(run_dir):
    """The detector calls of one single-pass track of a run: list of (group, name, args, kwargs, result)."""
    import odin_id.stages.track as stage
    import odin_id.video.parts as vparts
    import odin_id.video.track as vt

    calls = []
    state = {"group": "set-up"}

    def wrap(name, fn):
        def wrapped(*args, **kw):
            out = fn(*args, **kw)
            if name == "background_model":
                args = ([_copy(f) for f in args[0]],) + tuple(args[1:])
            else:
                args = tuple(_copy(a) for a in args)
            group = state["group"]
            if name in ("find_candidates",) or (name == "measure_sphere" and group == "acquisition"):
                group = "acquisition"
            calls.append((group, name, args, {k: _copy(v) for k, v in kw.items()}, out))
            return out

        return wrapped

    saved = {name: getattr(vt, name) for name in RECORDED if hasattr(vt, name)}
    acquire = vt._acquire
    steps = vt.track_steps

    def acquire_wrapped(*a, **k):
        prev, state["group"] = state["group"], "acquisition"
        try:
            return acquire(*a, **k)
        finally:
            state["group"] = prev

    def steps_wrapped(frames, *a, **k):
        prev, state["group"] = state["group"], "tracking"
        try:
            return (yield from steps(frames, *a, **k))
        finally:
            state["group"] = prev

    try:
        for name, fn in saved.items():
            setattr(vt, name, wrap(name, fn))
        # the parts call track_steps through their own import of it: patched in both modules
        vt._acquire, vt.track_steps, vparts.track_steps = acquire_wrapped, steps_wrapped, steps_wrapped
        res = stage.track_run(run_dir, settings=vt.TrackerSettings(segments=1), progress=False)
    finally:
        for name, fn in saved.items():
            setattr(vt, name, fn)
        vt._acquire, vt.track_steps, vparts.track_steps = acquire, steps, steps
    return calls, int(np.count_nonzero(~np.asarray(res.pixels.lost)))


def load_module(path):
    spec = importlib.util.spec_from_file_location(f"detect_alt_{abs(hash(str(path)))}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # (dataclasses look their module up there)
    spec.loader.exec_module(mod)
    return mod


def _rebind(obj, mod):
    """A dataclass result/argument of video.detect re-made as the same class of `mod` (for the alternate module)."""
    if is_dataclass(obj) and hasattr(mod, type(obj).__name__):
        cls = getattr(mod, type(obj).__name__)
        new = cls(**{f.name: getattr(obj, f.name) for f in fields(obj)})
        return new
    return obj


def prepare(calls, mod, group):
    """The group's calls bound to module `mod`: list of (function, args, kwargs)."""
    bgs = {}
    prepared = []
    for g, name, args, kw, _ in calls:
        if g != group or (name not in GROUPS[group]):
            continue
        a = []
        for x in args:
            if type(x).__name__ == "BackgroundModel":
                key = id(x)
                if key not in bgs:
                    bgs[key] = _rebind(x, mod)
                x = bgs[key]
            elif is_dataclass(x):
                x = _rebind(x, mod)
            a.append(x)
        kw = {k: (_rebind(v, mod) if is_dataclass(v) else v) for k, v in kw.items()}
        prepared.append((getattr(mod, name), a, kw))
    for b in bgs.values():  # warm the model's caches, as the first frames of a track do
        _ = b.typical_spread
    return prepared


def replay(calls, mods, group, chunk=64):
    """CPU seconds of each module in `mods` to make the group's calls, and their results.

    The modules take turns every `chunk` calls (in alternating order), so that the machine's drift from
    second to second falls on all of them alike."""
    prepared = [prepare(calls, mod, group) for mod in mods]
    times = [0.0] * len(mods)
    outs = [[] for _ in mods]
    clock = time.process_time
    for c, i0 in enumerate(range(0, len(prepared[0]), chunk)):
        order = range(len(mods)) if c % 2 == 0 else reversed(range(len(mods)))
        for j in order:
            part = prepared[j][i0 : i0 + chunk]
            out = outs[j]
            t = clock()
            for fn, a, kw in part:
                out.append(fn(*a, **kw))
            times[j] += clock() - t
    return times, outs


def _max_diff(x, y):
    """0.0 when identical, +inf on a structural difference, else the largest absolute difference."""
    if is_dataclass(x) and is_dataclass(y):
        return max((_max_diff(getattr(x, f.name), getattr(y, f.name)) for f in fields(x)), default=0.0)
    if isinstance(x, (tuple, list)) and isinstance(y, (tuple, list)):
        if len(x) != len(y):
            return math.inf
        return max((_max_diff(a, b) for a, b in zip(x, y)), default=0.0)
    if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        x, y = np.asarray(x), np.asarray(y)
        if x.shape != y.shape:
            return math.inf
        if x.dtype.kind in "fc":
            if not np.array_equal(np.isnan(x), np.isnan(y)):
                return math.inf
            ok = ~np.isnan(x)
            return float(np.max(np.abs(x[ok].astype(float) - y[ok]), initial=0.0))
        return 0.0 if np.array_equal(x, y) else math.inf
    if type(x).__name__ == "BackgroundModel":
        return max(_max_diff(x.median, y.median), _max_diff(x.spread, y.spread))
    if isinstance(x, float) and isinstance(y, float):
        if math.isnan(x) and math.isnan(y):
            return 0.0
        if x == y:
            return 0.0
        return abs(x - y) if math.isfinite(x - y) else math.inf
    if x is None and y is None:
        return 0.0
    if isinstance(x, (int, float, str, bool)) and isinstance(y, (int, float, str, bool)):
        return 0.0 if x == y else (abs(x - y) if not isinstance(x, str) else math.inf)
    return 0.0 if x == y else math.inf


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", help="run folder (default: the cached benchmark run of benchmarks/track.py)")
    ap.add_argument("--repeat", type=int, default=7, help="rounds per module and group")
    ap.add_argument("--against", help="another video/detect.py to replay alternately and compare with")
    ap.add_argument(
        "--groups", default="tracking,acquisition,set-up", help="comma-separated: " + ", ".join(GROUPS)
    )
    ap.add_argument("--rerecord", action="store_true", help="record the calls again")
    ap.add_argument(
        "--cv-threads",
        type=int,
        default=None,
        metavar="N",
        help="cv2.setNumThreads(N) before replaying (default: OpenCV's own; 1: no thread pool, whose "
        "wake-ups and spinning on small calls are counted in the process CPU and vary with the load)",
    )
    args = ap.parse_args(argv)
    if args.cv_threads is not None:
        import cv2

        cv2.setNumThreads(args.cv_threads)
    if args.run:
        run = Path(args.run)
    else:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from track import make_run

        run = Path(tempfile.gettempdir()) / "odin-bench-track"
        if not (run / "video.mp4").exists():
            print(f"making the benchmark run in {run} ...", flush=True)
            make_run(run)
    video = next(p for p in sorted(run.iterdir()) if p.stem == "video")
    st = video.stat()
    from odin_id.fileio import cache_dir

    folder = cache_dir("bench-detect")  # (never in the run folder)
    folder.mkdir(parents=True, exist_ok=True)
    tag = hashlib.sha1(str(run.resolve()).encode()).hexdigest()[:12]
    cache = folder / f"{tag}-{st.st_size}-{int(st.st_mtime)}.pkl"
    if cache.exists() and not args.rerecord:
        with open(cache, "rb") as f:
            calls, tracked = pickle.load(f)
    else:
        print(f"recording the detector calls of one track of {run} ...", flush=True)
        calls, tracked = record(run)
        try:
            with open(cache, "wb") as f:
                pickle.dump((calls, tracked), f, protocol=pickle.HIGHEST_PROTOCOL)
        except OSError as e:
            print(f"(not cached: {e})")
    counts = {}
    for g, name, *_ in calls:
        counts[(g, name)] = counts.get((g, name), 0) + 1
    n_track = counts.get(("tracking", "marker_centroid"), 0)
    print(
        f"run {run}: {tracked} frames tracked; recorded calls: "
        + ", ".join(f"{g}/{n} {c}" for (g, n), c in sorted(counts.items()))
    )
    import types

    import odin_id.video.background as background
    import odin_id.video.detect as detect

    # the detector and the background model (the set-up group's calls) as one module, as an alternate
    # detect.py written before video.background was split off holds them
    current = types.SimpleNamespace(**{**vars(detect), **vars(background)})

    mods = [("current", current)]
    if args.against:
        mods.append(("against", load_module(args.against)))
    import cv2

    print(
        f"load average {os.getloadavg()[0]:.2f}, {time.strftime('%H:%M:%S', time.gmtime())} UTC, "
        f"OpenCV threads {cv2.getNumThreads()}"
    )
    for group in args.groups.split(","):
        if group not in GROUPS:
            raise SystemExit(f"unknown group {group!r}; valid: {', '.join(GROUPS)}")
        times = {label: [] for label, _ in mods}
        results = {}
        for _ in range(args.repeat):
            dts, outs = replay(calls, [mod for _, mod in mods], group)
            for (label, _), dt, out in zip(mods, dts, outs):
                times[label].append(dt)
                results[label] = out
        n = n_track if group == "tracking" else 1
        unit = "ms per tracked frame" if group == "tracking" else "ms per pass"
        for label, _ in mods:
            t = np.array(times[label]) / max(n, 1) * 1e3
            print(
                f"{group:12s} {label:8s} median {np.median(t):8.4f} best {t.min():8.4f} {unit} "
                f"(rounds: {' '.join(f'{x:.3f}' for x in t)})"
            )
        if args.against:
            a, b = results["current"], results["against"]
            diffs = [_max_diff(x, y) for x, y in zip(a, b)]
            n_diff = sum(d > 0 for d in diffs)
            ratios = np.array(times["current"]) / np.array(times["against"])
            print(
                f"{group:12s} current/against CPU, median of the rounds' ratios {np.median(ratios):.3f} "
                f"(rounds: {' '.join(f'{x:.3f}' for x in ratios)})"
            )
            print(
                f"{group:12s} results: {len(diffs)} calls, {n_diff} differ"
                + (f" (largest difference {max(diffs):.3g})" if n_diff else " (bit-identical)")
            )
    print(f"load average {os.getloadavg()[0]:.2f}, {time.strftime('%H:%M:%S', time.gmtime())} UTC")


if __name__ == "__main__":
    main()
