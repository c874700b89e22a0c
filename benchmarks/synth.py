"""Generation time of synthetic runs: the two packaged examples and a small test-sized run.

    python benchmarks/synth.py              # all three, in a temporary folder
    python benchmarks/synth.py --example example_run
    python benchmarks/synth.py --accuracy   # where the vehicle is drawn vs an independent projection

Prints wall times of the truth simulation, the video (render + encode) and the whole run, the
render rate in frames per second, and the process CPU time (less sensitive to other load; OpenCV may
use a second thread). Timings on a loaded machine are inflated: re-run on a quiet one.
"""

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from odin_id.stages.synth import EXAMPLES, SynthConfig, example_config, generate_run


def one(label, out, cfg):
    t0, c0 = time.perf_counter(), time.process_time()
    res = generate_run(out, dataclasses.replace(cfg, progress=False))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    fr = res.n_frames / res.wall_s["video_s"] if res.n_frames else float("nan")
    size = sum(p.stat().st_size for p in Path(out).iterdir()) / 1e6
    print(
        f"{label:16s} {res.seconds:6.1f} s run, {res.n_frames:5d} frames {cfg.size[0]}x{cfg.size[1]} {cfg.codec}: "
        f"truth {res.wall_s['truth_s']:6.1f} s, video {res.wall_s.get('video_s', 0):6.1f} s "
        f"({fr:5.1f} frames/s), total {wall:6.1f} s wall / {cpu:6.1f} s CPU, {size:6.1f} MB"
    )


def accuracy():
    """Drawn sphere vs an independent Fermat + pinhole projection of its centre, effects off."""
    import sys

    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_calibration import fermat_crossing, pinhole_pixel
    from test_render import POSES

    from odin_id.video.calibration import overhead_camera
    from odin_id.video.render import PoolScene, RenderEffects, Renderer

    for size in ((640, 360), (960, 540), (1280, 720)):
        cam = overhead_camera(
            (12.5, 8.0, 10.0),
            size=size,
            focal_px=0.3 * size[0],
            tilt_deg=(3.0, 0.5),
            yaw_deg=0.5,
            distortion=(-0.10, 0.02, 0.0005, -0.0003, 0.0),
        )
        r = Renderer(cam, PoolScene(), RenderEffects.none(), seed=3, duration_s=5)
        for pose in POSES:
            pose = np.array(pose)
            frame, info = r.render(0, pose)
            ref = pinhole_pixel(np.r_[fermat_crossing(pose[:3], cam.position_m), 0.0], cam)
            diff = np.abs(frame.astype(float) - np.clip(np.round(r.background), 0, 255)).sum(axis=2)
            v, u = np.nonzero(diff > 0)
            w = np.clip(diff[v, u] / np.percentile(diff[diff > 0], 60), 0, 1)
            c = np.array([(w * u).sum(), (w * v).sum()]) / w.sum()
            print(
                f"{size[0]}x{size[1]} sphere at {pose[:3]}: reported centre - independent "
                f"{np.linalg.norm(info['centre_px'] - ref):.1e} px, silhouette centroid - independent "
                f"{np.linalg.norm(c - ref):.3f} px"
            )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--example", choices=EXAMPLES, action="append")
    ap.add_argument("--accuracy", action="store_true")
    args = ap.parse_args()
    if args.accuracy:
        accuracy()
        return
    with tempfile.TemporaryDirectory() as tmp:
        if not args.example:
            plan = str(Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json")
            one(
                "test-size 10 s",
                Path(tmp) / "small",
                SynthConfig(plan_path=plan, seconds=10.0, size=(640, 360), codec="ffv1"),
            )
            one(
                "test-size mp4v",
                Path(tmp) / "small2",
                SynthConfig(plan_path=plan, seconds=10.0, size=(640, 360), codec="mp4v"),
            )
        for name in args.example or EXAMPLES:
            cfg, _ = example_config(name)
            one(name, Path(tmp) / name, cfg)


if __name__ == "__main__":
    main()
