"""`odin day` on a 4-run synthetic day (one 40 s excitation run, three 10 s plan runs, 640x360), with 1 and
with 2 LocalCluster workers in the same run, then the no-op second day.

    python benchmarks/day.py                # the day made once in a cache folder
    python benchmarks/day.py --keep DIR     # make / reuse the day in DIR

Each measurement runs `odin day COPY --workers N --quiet` as a separate process on a fresh copy of the
untouched day (so both do every stage), then `odin day` once more on the 2-worker copy (every stage
current). Printed: the wall times, the ratio 2 workers / 1 worker (goal <= 0.6 on a 2-core machine) and
the no-op day's time (goal <= 5 s). The machine's load average is printed before and after: the figures
scale with it.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import odin_id

PLAN = Path(odin_id.__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"


def make_day(root):
    from odin_id.stages.synth import SynthConfig, generate_run

    base = dict(size=(640, 360), known_clock=True, progress=False)
    if not (root / "exc1" / "experiment.toml").is_file():
        generate_run(root / "exc1", SynthConfig(excite=True, seconds=40.0, seed=1, **base), force=True)
    for i in (1, 2, 3):
        if not (root / f"plan{i}" / "experiment.toml").is_file():
            generate_run(
                root / f"plan{i}",
                SynthConfig(plan_path=str(PLAN), seconds=10.0, seed=1 + i, **base),
                force=True,
            )
    return root


def timed_day(day, *extra):
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "odin_id", "day", str(day), "--quiet", *extra], capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"odin day {day} {' '.join(extra)} failed:\n{proc.stdout}\n{proc.stderr}")
    return wall, proc.stdout


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", metavar="DIR", help="make / reuse the day here")
    args = ap.parse_args()
    src = Path(args.keep) if args.keep else Path(tempfile.gettempdir()) / "odin-bench-day"
    t0 = time.perf_counter()
    make_day(src)
    print(f"day {src}: 4 runs ready in {time.perf_counter() - t0:.0f} s; load average {os.getloadavg()}")
    work = Path(tempfile.mkdtemp(prefix="odin-bench-day-"))
    try:
        walls = {}
        for n in (1, 2):
            copy = work / f"w{n}"
            shutil.copytree(src, copy, ignore=shutil.ignore_patterns("derived"))
            walls[n], out = timed_day(copy, "--workers", str(n))
            print(f"{n} worker(s): {walls[n]:.1f} s")
        noop, out = timed_day(work / "w2", "--workers", "2")
        print(out.strip())
        print(f"ratio 2 workers / 1 worker: {walls[2] / walls[1]:.2f} (goal <= 0.6)")
        print(f"no-op second day: {noop:.1f} s (goal <= 5 s)")
        print(f"load average {os.getloadavg()}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
