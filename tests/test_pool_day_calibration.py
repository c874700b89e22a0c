"""From nothing to a verified calibration, the way docs/pool-day.md tells a user: a board video filmed with
the run's camera -> `odin lens`; a run folder whose [camera] names only the lens file -> `odin calibrate
--points` (the markings a careful person picks); `odin track` -> no warning, the camera pose estimated
from the markings, and an accurate track.

Truth is the generator's: the run is rendered through a known camera (truth.json), and the board video
through the same intrinsics by a separate renderer (odin_id.synthesis.board, inverse mapping of each
pixel). The lens the track uses is the one `odin lens` measured, not the generator's."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomlkit

from odin_id.cli.main import main

PLAN = Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"


@pytest.mark.slow
def test_board_video_to_verified_calibration(tmp_path, capsys):
    from odin_id.stages.synth import SynthConfig, generate_run
    from odin_id.synthesis.board import BoardLens, render_board_video
    from odin_id.video.calibration import CameraModel, project_surface_points
    from odin_id.video.lens import parse_board

    day = tmp_path / "day"
    run = day / "r01"
    cfg = SynthConfig(
        plan_path=str(PLAN),
        seconds=5.0,
        size=(640, 360),
        codec="mp4v",
        seed=8,
        progress=False,
        pre_roll_s=0.5,
        known_clock=True,
    )
    generate_run(run, cfg)
    truth_cam = json.loads((run / "truth.json").read_text())["camera"]
    K, D = np.array(truth_cam["matrix"]), np.array(truth_cam["distortion"])

    # step 1 of the doc: film the board in air with the pool camera, measure the lens
    board = "checkerboard:9x6:25"
    render_board_video(
        day / "board.mkv", BoardLens(K, tuple(D), size=(640, 360)), parse_board(board), 4.0, 8.0
    )
    assert (
        main(["lens", str(day / "board.mkv"), "--board", board, "--out", str(day / "lens.toml"), "--quiet"])
        == 0
    )
    assert (day / "lens.png").is_file()

    # step 2: the run folder as a user writes it: [camera] names the lens file, nothing else yet
    path = run / "experiment.toml"
    doc = tomlkit.parse(path.read_text())
    pool_xy = np.array([p["pool"] for p in doc["camera"]["points"]], float)
    cam = tomlkit.table()
    cam.add(tomlkit.comment("the pool camera; points picked with odin calibrate"))
    cam["lens"] = "../lens.toml"
    doc["camera"] = cam
    path.write_text(tomlkit.dumps(doc))

    # step 3: pick the markings (here: where they are, to 0.3 px, as a snapped click is)
    cm = CameraModel(
        K, D, truth_cam["position_m"], np.array(truth_cam["rotation_pool_to_camera"]), (640, 360)
    )
    px = project_surface_points(pool_xy, cm) + np.random.default_rng(3).normal(0, 0.3, (len(pool_xy), 2))
    pd.DataFrame({"u_px": px[:, 0], "v_px": px[:, 1], "x_m": pool_xy[:, 0], "y_m": pool_xy[:, 1]}).to_csv(
        tmp_path / "points.csv", index=False
    )
    assert main(["calibrate", str(run), "--points", str(tmp_path / "points.csv")]) == 0
    assert (run / "derived" / "experiment.toml.bak").is_file()
    assert "the pool camera; points picked" in path.read_text()
    capsys.readouterr()

    # step 4: track; the calibration is verified: no warning, the pose from the markings
    assert main(["track", str(run), "--quiet"]) == 0
    err = capsys.readouterr().err
    info = json.loads((run / "derived" / "track.json").read_text())
    assert info["warnings"] == [], err
    assert "warning" not in err
    cal = info["calibration"]
    assert cal["camera_position_source"] == "estimated"
    assert np.linalg.norm(np.subtract(cal["camera_position_m"], truth_cam["position_m"])) < 0.1
    df, tr = pd.read_csv(run / "derived" / "track.csv"), pd.read_csv(run / "truth.csv")
    ok = df["lost"].to_numpy() == 0
    e = np.hypot(
        df["x_m"] - np.interp(df["t_s"], tr["t_s"], tr["x_m"]),
        df["y_m"] - np.interp(df["t_s"], tr["t_s"], tr["y_m"]),
    )
    assert ok.mean() > 0.99 and float(np.sqrt(np.mean(e[ok] ** 2))) < 0.03
