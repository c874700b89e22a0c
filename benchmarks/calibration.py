"""Calibration figures: the lens fits of tests/test_lens.py, and a hand-made calibration checked by `odin track`.

    python benchmarks/calibration.py lens        # focal, principal point, RMS on views never fitted, per lens
    python benchmarks/calibration.py bad [DIR]   # issue #15's hand-made calibration against the generated one

`lens`: the three known lenses of tests/test_lens.py (barrel k1 = -0.30 and fisheye fitted with their own
models; a division-model lens, which OpenCV does not have, fitted with the standard model), 14 rendered
views fitted, 5 from other poses held out.

`bad`: a 1280x720, 8 s synthetic run (the generator's default camera, k1 = -0.10) tracked as generated
(15 markings, lens and position given), and again with experiment.toml rewritten the way issue #15's user
wrote it: the four pool corners typed as (0, 0) .. (25, 16) while the markings sit 0.175 m outside them,
no lens. Prints `odin track`'s output, its warnings and the track's error against truth.csv. Both runs are
the generator's: the figures check the warnings, not the tracker's accuracy on real footage.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def lens_figures():
    sys.path.insert(0, str(ROOT))
    from odin_id.video.lens import calibrate, view_errors
    from tests.test_lens import BOARD, LENSES, N_FIT, N_TEST, SIZE, _views

    for name, lens in LENSES.items():
        model = "fisheye" if lens.model == "fisheye" else "standard"
        fit = calibrate([c for _, c, _ in _views(name, N_FIT, seed=1)], BOARD, SIZE, model)
        K = lens.matrix
        fx, fy = 100 * (fit.matrix[0, 0] / K[0, 0] - 1), 100 * (fit.matrix[1, 1] / K[1, 1] - 1)
        pp = fit.matrix[:2, 2] - K[:2, 2]
        e = view_errors([c for _, c, _ in _views(name, N_TEST, seed=2)], BOARD, fit.matrix, fit.distortion)
        held = np.sqrt(np.mean(np.sum(e**2, axis=-1)))
        print(
            f"{name:9s} fitted {model:8s} fx {fx:+.3f} % fy {fy:+.3f} % principal point ({pp[0]:+.2f}, "
            f"{pp[1]:+.2f}) px, fit RMS {fit.rms_px:.3f} px, views never fitted {held:.3f} px"
        )


def _rmse(run):
    import pandas as pd

    df, tr = pd.read_csv(run / "derived" / "track.csv"), pd.read_csv(run / "truth.csv")
    ok = df["lost"].to_numpy() == 0
    e = np.hypot(
        df["x_m"] - np.interp(df["t_s"], tr["t_s"], tr["x_m"]),
        df["y_m"] - np.interp(df["t_s"], tr["t_s"], tr["y_m"]),
    ).to_numpy()[ok]
    return 100 * np.sqrt(np.mean(e**2)), 100 * e.max(), ok.mean()


def bad_calibration(root):
    import tomlkit

    from odin_id.stages.synth import SynthConfig, generate_run

    good = root / "good"
    if not good.exists():
        plan = ROOT / "data" / "plans" / "surge_6m.json"
        cfg = SynthConfig(
            plan_path=str(plan),
            seconds=8.0,
            size=(1280, 720),
            codec="mp4v",
            seed=21,
            progress=False,
            pre_roll_s=0.5,
            known_clock=True,
        )
        generate_run(good, cfg)
    bad = root / "bad"
    shutil.rmtree(bad, ignore_errors=True)
    shutil.copytree(good, bad, ignore=shutil.ignore_patterns("derived"))
    doc = tomlkit.parse((bad / "experiment.toml").read_text())
    cam = doc["camera"]
    typed = {
        (-0.175, -0.175): (0.0, 0.0),
        (25.175, -0.175): (25.0, 0.0),
        (25.175, 16.175): (25.0, 16.0),
        (-0.175, 16.175): (0.0, 16.0),
    }
    points = tomlkit.array()
    for p in cam["points"]:
        key = (round(float(p["pool"][0]), 3), round(float(p["pool"][1]), 3))
        if key in typed:
            t = tomlkit.inline_table()
            t["pixel"], t["pool"] = [float(v) for v in p["pixel"]], list(typed[key])
            points.append(t)
    cam["points"] = points
    del cam["matrix"], cam["distortion"]
    (bad / "experiment.toml").write_text(tomlkit.dumps(doc))
    for name, run in (("generated calibration", good), ("hand-made calibration", bad)):
        p = subprocess.run(["odin", "track", str(run), "--quiet"], capture_output=True, text=True)
        print(f"== {name}: exit {p.returncode}\n{p.stdout.strip()}\n{p.stderr.strip()}")
        info = json.loads((run / "derived" / "track.json").read_text())
        print("warnings:", [w["code"] for w in info["warnings"]])
        print("track RMSE {:.1f} cm, max {:.1f} cm, tracked {:.3f}".format(*_rmse(run)))


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "lens"
    if what == "lens":
        lens_figures()
    elif what == "bad":
        bad_calibration(
            Path(sys.argv[2]) if len(sys.argv) > 2 else Path(tempfile.mkdtemp(prefix="odin-cal-"))
        )
    else:
        sys.exit("usage: python benchmarks/calibration.py lens | bad [DIR]")
