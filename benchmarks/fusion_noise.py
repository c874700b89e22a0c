"""Benchmark: `odin fuse` with the documented noise and with the noise estimated from the data.

    python benchmarks/fusion_noise.py [SECONDS] [SEED]          (default 300 s, seed 1)
    python benchmarks/fusion_noise.py --run RUN_DIR [RUN_DIR ...]  (fused run folders with truth.csv)

Makes a generator run (`odin synth --excite --no-video --no-tether`, default sensor specs, a track
from truth + 1 cm / 2 deg noise: tests/_idsim.py), fuses it both ways, and prints the wall times,
every estimated noise sd beside the generator's true value and the default it replaces, and the
RMS errors against truth. Timings on a shared machine are inflated.
"""

import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import _idsim  # noqa: E402

from odin_id.fusion import FusionNoise  # noqa: E402
from odin_id.stages.fuse import fuse_run  # noqa: E402

_TRUE = {
    "video_x": 1.0,
    "video_y": 1.0,
    "depth": 100 * np.hypot(0.003, 0.002 / np.sqrt(12)),
    "imu_roll": 0.1,
    "imu_pitch": 0.1,
    "imu_yaw": 0.2,
    "video_heading": 2.0,
}  # cm / deg (odin_id.synthesis.sensors defaults)


def _errors(e):
    return (
        f"position {100 * e['horizontal_position_m']:.3f} cm, depth {100 * e['depth_m']:.3f} cm, body velocity "
        f"{'/'.join(f'{100 * v:.3f}' for v in e['body_velocity_mps'])} cm/s, roll/pitch/yaw "
        f"{e['roll_deg']:.3f}/{e['pitch_deg']:.3f}/{e['yaw_deg']:.3f} deg"
    )


def compare(run, generator=True):
    t0 = time.perf_counter()
    a = fuse_run(run, FusionNoise(), write=False)
    t1 = time.perf_counter()
    b = fuse_run(run, FusionNoise(estimate_noise=True), write=False)
    t2 = time.perf_counter()
    ne = b.summary["noise_estimate"]
    print(
        f"{run}: fuse {t1 - t0:.1f} s with the defaults, {t2 - t1:.1f} s with estimation "
        f"(estimation itself {ne['seconds']:.1f} s, {len(ne['windows_s'])} window(s)) wall"
    )
    for name, c in ne["channels"].items():
        k = 100.0 if c["unit"] == "m" else 1.0
        u = "cm" if c["unit"] == "m" else "deg"
        true = (
            f", generator {_TRUE[name]:.3f} ({100 * (k * c['sd'] / _TRUE[name] - 1):+.1f} %)"
            if generator
            else ""
        )
        print(
            f"  {name:14s} estimated {k * c['sd']:.3f} {u} (default {k * c['default_sd']:.3f}){true}, "
            f"{c['samples']} samples"
        )
    for axis, p in ne["process"].items():
        fast = f", spinning {p['jerk_fast']:.3g}" if "jerk_fast" in p else ""
        print(f"  jerk {axis:6s} {p['jerk']:.3g}{fast} {p['unit']} (default {p['default_jerk']:.3g})")
    for axis, why in list(ne["kept_default"].items()) + list(ne["at_search_bound"].items()):
        print(f"  {axis}: {why}")
    for label, res in (("defaults ", a), ("estimated", b)):
        print(f"  smoother, {label}: {_errors(res.summary['truth_rmse']['smoother'])}")


def main():
    if "--run" in sys.argv:
        for run in sys.argv[sys.argv.index("--run") + 1 :]:
            compare(run, generator=False)
        return
    args = sys.argv[1:]
    seconds = float(args[0]) if args else 300.0
    seed = int(args[1]) if len(args) > 1 else 1
    with tempfile.TemporaryDirectory() as d:
        compare(_idsim.synth_run(Path(d) / "run", seconds, seed))


if __name__ == "__main__":
    main()
