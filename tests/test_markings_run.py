"""`odin track` (track_run) on a run whose vehicle carries markings the default tracker was not built for.

The run is the generator's (odin_id.stages.synth) with the project's renderer painting a bright patch on
the +x side and a dark equatorial band (``RenderEffects(markings="patch-band")``), 640x360 from 6.5 m above a 10 x 6 m
pool so the sphere is ~15 px across its radius; the truth is truth.csv. Undocumented, every reported heading is
within 5 deg or none is; documented in experiment.toml, the markings are passed to the tracker and give
headings, all within 5 deg.
"""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from odin_id.stages.track import track_run

PLAN = Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"
DOC = """
[[vehicle.markings]]
kind = "patch"
polarity = "bright"
azimuth_deg = 0.0
elevation_deg = 40.0
extent_deg = 12.0

[[vehicle.markings]]
kind = "band"
polarity = "dark"
elevation_deg = 0.0
extent_deg = 10.0
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    import json

    from odin_id.stages.synth import DEFAULT_CAMERA, SynthConfig, generate_run
    from odin_id.video.render import RenderEffects

    out = tmp_path_factory.mktemp("synth") / "run"
    # a small pool under a low camera: its coping markings in view, the sphere large enough for a heading
    cam = dict(DEFAULT_CAMERA, position_m=(5.0, 3.0, 6.5), focal_rel=0.5, tilt_deg=(0.0, 0.0))
    cfg = SynthConfig(
        plan_path=str(PLAN),
        seconds=4.0,
        pool=(10.0, 6.0, 2.5),
        size=(640, 360),
        seed=3,
        progress=False,
        pre_roll_s=0.5,
        camera=cam,
        effects=RenderEffects(markings="patch-band"),
    )
    generate_run(out, cfg)
    return out, json.loads((out / "truth.json").read_text())["video_start_s"], pd.read_csv(out / "truth.csv")


def _heading_errors(res, truth):
    c = res.columns
    h = np.asarray(c["heading_rad"], float)
    yaw = np.interp(c["t_s"], truth["t_s"], np.unwrap(truth["yaw_rad"]))
    ok = np.isfinite(h)
    return ok, np.degrees(np.abs(np.angle(np.exp(1j * (h[ok] - yaw[ok])))))


@pytest.mark.slow
def test_track_run_with_and_without_documented_markings(run):
    folder, start, truth = run
    res = track_run(folder, video_start_s=start, progress=False)
    ok, e = _heading_errors(res, truth)
    assert np.all(e <= 5.0), np.sort(e)[-5:]
    with open(folder / "experiment.toml", "a") as f:
        f.write(DOC)
    res = track_run(folder, video_start_s=start, progress=False)
    ok, e = _heading_errors(res, truth)
    tracked = np.asarray(res.columns["lost"]) == 0
    assert ok.sum() >= 0.5 * tracked.sum()
    assert np.all(e <= 5.0), np.sort(e)[-5:]
