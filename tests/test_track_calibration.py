"""`odin track` checks its calibration: end to end on a small synthetic run (odin_id.stages.synth, 640x360,
5 s, the true clock given), whose experiment.toml is rewritten the ways people get it wrong. Truth is the
generator's (truth.csv, the camera it rendered through); the checks are not part of the renderer."""

import contextlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomlkit

from odin_id.cli.main import main

PLAN = Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"
L, W = 25.0, 16.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from odin_id.stages.synth import SynthConfig, generate_run

    out = tmp_path_factory.mktemp("synth") / "run"
    cfg = SynthConfig(
        plan_path=str(PLAN),
        seconds=5.0,
        size=(640, 360),
        codec="mp4v",
        seed=5,
        progress=False,
        pre_roll_s=0.5,
        known_clock=True,
    )
    generate_run(out, cfg)
    return out


def _variant(run, tmp_path, edit):
    """A copy of the run (no derived/) with its [camera] table edited in place by `edit(camera)`."""
    dst = tmp_path / "run"
    shutil.copytree(run, dst, ignore=shutil.ignore_patterns("derived"))
    doc = tomlkit.parse((dst / "experiment.toml").read_text())
    edit(doc["camera"])
    (dst / "experiment.toml").write_text(tomlkit.dumps(doc))
    return dst


def _track(run_dir, capsys):
    assert main(["track", str(run_dir), "--quiet"]) == 0
    out = capsys.readouterr()
    info = json.loads((run_dir / "derived" / "track.json").read_text())
    return info, out.out, out.err


def _rmse(run_dir):
    """Track RMSE [m] against truth.csv over the tracked frames."""
    df, tr = pd.read_csv(run_dir / "derived" / "track.csv"), pd.read_csv(run_dir / "truth.csv")
    ok = df["lost"].to_numpy() == 0
    e = np.hypot(
        df["x_m"] - np.interp(df["t_s"], tr["t_s"], tr["x_m"]),
        df["y_m"] - np.interp(df["t_s"], tr["t_s"], tr["y_m"]),
    )
    return float(np.sqrt(np.mean(e.to_numpy()[ok] ** 2)))


def _codes(info):
    return [w["code"] for w in info["warnings"]]


@pytest.fixture(scope="module")
def good(run, tmp_path_factory):
    """The run as generated (15 markings, the lens and the camera position): its track and output."""
    dst = tmp_path_factory.mktemp("good") / "run"
    shutil.copytree(run, dst)
    err = io.StringIO()  # capsys is function-scoped: the module's CLI run captures its own output
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()) as out:
        assert main(["track", str(dst), "--quiet"]) == 0
    return dst, json.loads((dst / "derived" / "track.json").read_text()), out.getvalue(), err.getvalue()


@pytest.mark.slow
def test_good_calibration_gives_no_warning(good):
    """The generator's calibration (like the packaged example's): no warning anywhere, the leave-one-out
    miss of every point reported, the pose from the markings within 0.1 m of the true camera."""
    dst, info, out, err = good
    assert info["warnings"] == [] and "warning" not in err
    loo = info["calibration"]["leave_one_out"]
    assert loo["points"] == 15 and len(loo["loo_cm"]) == 15 and loo["flagged"] == []
    assert "leave-one-out miss RMSE" in out
    pose = info["calibration"]["pose"]
    assert pose["source"] == "given" and pose["distance_m"] < 0.1
    assert info["calibration"]["lens_check"]["max_sagitta_px"] < 1.0
    assert _rmse(dst) < 0.025


@pytest.mark.slow
def test_four_hand_typed_corners_are_flagged(run, tmp_path, capsys):
    """The issue's calibration: only the four corner markings, typed as the pool's corners (0.175 m off),
    no lens. Four points fit exactly (0.00 px), so odin track says it cannot check them, and the default
    lens (k1 = -0.10) bends the pool edges: calibration-unverified and lens-distortion-unknown, on stderr
    and in track.json; the track is indeed far off the truth."""

    def edit(cam):
        pts = tomlkit.array()
        for p, q in zip(list(cam["points"])[:4], [[0.0, 0.0], [L, 0.0], [L, W], [0.0, W]]):
            t = tomlkit.inline_table()
            t.update({"pixel": list(p["pixel"]), "pool": q})
            pts.append(t)
        cam["points"] = pts
        del cam["matrix"]
        del cam["distortion"]

    dst = _variant(run, tmp_path, edit)
    info, out, err = _track(dst, capsys)
    assert _codes(info) == ["calibration-unverified", "lens-distortion-unknown"]
    assert "odin track: warning [calibration-unverified]: only 4 calibration points" in err
    assert "odin track: warning [lens-distortion-unknown]" in err
    assert info["calibration"]["lens_check"]["max_sagitta_px"] > 5
    assert _rmse(dst) > 0.1


@pytest.mark.slow
def test_point_typed_off_is_named(run, tmp_path, capsys):
    """One marking's pool y typed 0.3 m off (at 640x360 a pixel is 5 cm on the surface, the clicks' noise
    about 4 cm): calibration-residual names it."""

    def edit(cam):
        cam["points"][4]["pool"][1] = float(cam["points"][4]["pool"][1]) + 0.3

    info, out, err = _track(_variant(run, tmp_path, edit), capsys)
    assert _codes(info) == ["calibration-residual"]
    assert info["calibration"]["leave_one_out"]["flagged"][0] == 4
    assert "point 4 at pool (12.50, 0.12) m misses by" in err


@pytest.mark.slow
def test_pose_from_the_markings_replaces_the_position(run, good, tmp_path, capsys):
    """A [camera] with the lens but no position_m: the pose estimated from the markings is used for the
    refraction, and the track is as accurate as with the true position (within 5 mm RMSE)."""

    def edit(cam):
        del cam["position_m"]

    dst = _variant(run, tmp_path, edit)
    info, out, err = _track(dst, capsys)
    assert info["warnings"] == []
    cal = info["calibration"]
    assert cal["camera_position_source"] == "estimated" and cal["pose"]["source"] == "estimated"
    truth = json.loads((run / "truth.json").read_text())["camera"]["position_m"]
    assert np.linalg.norm(np.subtract(cal["camera_position_m"], truth)) < 3 * max(cal["pose"]["sd_m"]) + 0.01
    assert abs(_rmse(dst) - _rmse(good[0])) < 0.005
    assert "refraction uses the estimated position" in out


@pytest.mark.slow
def test_lens_measured_at_another_size_is_refused(run, tmp_path, capsys):
    """A lens file measured at 1280x720 for a 640x360 video: exit 2, one line naming the file and sizes."""
    from odin_id.lensfile import Lens, write_lens

    def edit(cam):
        cam["lens"] = "lens.toml"
        del cam["matrix"]
        del cam["distortion"]

    dst = _variant(run, tmp_path, edit)
    write_lens(
        Lens(np.array([[384.0, 0, 639.5], [0, 384.0, 359.5], [0, 0, 1]]), np.zeros(5), (1280, 720)),
        dst / "lens.toml",
    )
    assert main(["track", str(dst), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "lens.toml" in err[0] and "1280x720" in err[0] and "640x360" in err[0]


@pytest.mark.slow
def test_fisheye_lens_run(tmp_path):
    """A run rendered through a fisheye lens (cv2.fisheye's model, 4 coefficients), the lens given in
    experiment.toml as `distortion_model = "fisheye"`: the tracker undistorts, snaps and refracts through
    that model. Truth is the generator's truth.csv; the bar is that of a standard-lens run of the same
    size and focal length (about 4 cm at 640x360 with the generator's 0.7 px clicks)."""
    from odin_id.stages.synth import DEFAULT_CAMERA, SynthConfig, generate_run
    from odin_id.stages.track import track_run, write_track

    out = tmp_path / "run"
    cam = dict(DEFAULT_CAMERA, distortion=(0.05, -0.02, 0.004, -0.001), focal_rel=0.28)
    cfg = SynthConfig(
        plan_path=str(PLAN),
        seconds=4.0,
        size=(640, 360),
        codec="mp4v",
        seed=4,
        progress=False,
        pre_roll_s=0.5,
        known_clock=True,
        camera=cam,
    )
    generate_run(out, cfg)
    assert 'distortion_model = "fisheye"' in (out / "experiment.toml").read_text()
    res = track_run(out, progress=False)
    write_track(res, out)
    assert res.info["warnings"] == []
    assert res.info["summary"]["tracked_fraction"] > 0.99
    assert _rmse(out) < 0.06
