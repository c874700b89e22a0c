"""odin synth: truth vehicle against independent references, a whole small run, determinism, bad arguments."""

import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.optimize import brentq

from odin_id.cli.main import main
from odin_id.controls import thruster_voltage_control
from odin_id.runs import read_depth, read_experiment, read_imu, read_thrusters, read_truth, read_truth_info
from odin_id.simulation import simulate
from odin_id.synthesis.truth import TetherDrag, perturb_params, simulate_truth
from odin_id.video.calibration import CameraModel, fit_surface_homography, project_underwater_points

PLAN = str(Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json")


def test_truth_follows_true_maps(table2):
    truth = perturb_params(table2, np.random.default_rng(4))
    assert (
        truth.drag_lin != table2.drag_lin
        and truth.thruster_newtons[0].tolist() != table2.thruster_newtons[0].tolist()
    )
    volts = np.array([3.0, -2.0, -3.0, 2.5, 1.0, 1.0, 1.0, 1.0])
    x0 = np.zeros(12)
    x0[:3] = [10, 8, 2]
    tr = simulate_truth(lambda t, x: volts if t < 1.5 else -volts, truth, x0, 3.0, tether=TetherDrag(0.0))
    # independent path: the foundation's voltage-log signal through the same (true) maps, one integration
    ts = np.array([0.0, 1.5, 3.0])
    ref = simulate(
        thruster_voltage_control(ts, np.array([volts, -volts, -volts]), truth), truth, x0=x0, t_eval=tr.t
    )
    assert np.max(np.abs(ref.x - tr.x)) < 1e-7
    assert np.all(tr.volts[:50] == volts) and np.all(tr.volts[50:] == -volts)


@pytest.mark.slow
def test_tether_drag_terminal_speed(table2):
    p = table2
    f = 6.0
    c = 1.5
    # steady surge under force f: drag_lin v + drag_cubic v^3 - c v + f = 0 (coefficients negative)
    v_ref = brentq(lambda v: p.drag_lin[0] * v + p.drag_cubic[0] * v**3 - c * v + f, 0, 1)
    from odin_id.thrusters import allocate, volts_from_thrust

    hold = np.array([0.0, 0.0, -p.net_weight_N, p.rho_g_V_N * p.cb_m[1], -p.rho_g_V_N * p.cb_m[0], 0.0])
    volts = volts_from_thrust(allocate(hold + [f, 0, 0, 0, 0, 0], p), p)
    x0 = np.zeros(12)
    x0[:3] = [5, 8, 2]
    tr = simulate_truth(lambda t, x: volts, p, x0, 40.0, tether=TetherDrag(c))
    # volts are rounded to mV when commanded: a small force error
    assert tr.x[-1, 6] == pytest.approx(v_ref, rel=3e-3)
    assert abs(tr.x[-1, 6] - brentq(lambda v: p.drag_lin[0] * v + p.drag_cubic[0] * v**3 + f, 0, 1)) > 1e-3


@pytest.fixture(scope="module")
def small_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("synth")
    args = [
        "synth",
        "--plan",
        PLAN,
        "--seconds",
        "6",
        "--size",
        "320x180",
        "--seed",
        "11",
        "--preview",
        "--quiet",
    ]
    for name in ("a", "b"):
        assert main(args[:1] + [str(base / name)] + args[1:]) == 0
    return base / "a", base / "b"


@pytest.mark.slow
def test_small_run_is_a_valid_run_folder(small_runs):
    run = small_runs[0]
    exp = read_experiment(run)
    assert exp.video_start_s is None and exp.plan_path == run / "plan.json" and exp.plan_start_s == 2.01
    info = read_truth_info(run)
    assert 0.2 <= info["video_start_s"] <= 0.8
    truth = read_truth(exp)
    assert np.allclose(np.diff(truth["t_s"]), 0.01)
    for reader in (read_imu, read_depth, read_thrusters):
        df = reader(exp)
        assert df["t_s"].iloc[0] == 0.0 and df["t_s"].iloc[-1] <= truth["t_s"].iloc[-1]
    cap = cv2.VideoCapture(str(exp.video_path))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    assert n == info["video_frames"] and cap.get(cv2.CAP_PROP_FRAME_WIDTH) == 320
    hom = fit_surface_homography(
        exp.camera.points_pixel, exp.camera.points_pool, exp.camera.matrix, exp.camera.distortion
    )
    assert hom.rmse_px < 2.0 and hom.n_points >= 12
    assert (run / "preview.png").stat().st_size > 10_000


@pytest.mark.slow
def test_drawn_centres_reproject_from_truth(small_runs):
    # truth.csv (vehicle clock) + camera + video start -> the pixels the renderer reports drawing
    run = small_runs[0]
    info = read_truth_info(run)
    truth = read_truth(run)
    cam_info = info["camera"]
    cam = CameraModel(
        np.array(cam_info["matrix"]),
        np.array(cam_info["distortion"]),
        np.array(cam_info["position_m"]),
        np.array(cam_info["rotation_pool_to_camera"]),
        tuple(cam_info["size"]),
    )
    import pandas as pd

    drawn = pd.read_csv(run / "truth_pixels.csv")
    k = np.array([0, 50, 100, len(drawn) - 1])
    t = info["video_start_s"] + k / info["fps"]
    xyz = np.column_stack([np.interp(t, truth["t_s"], truth[c]) for c in ("x_m", "y_m", "z_m")])
    assert np.max(np.abs(project_underwater_points(xyz, cam) - drawn[["u_px", "v_px"]].to_numpy()[k])) < 0.01
    # and independently of video.calibration: Fermat least time + the pinhole/distortion formulas
    from test_calibration import fermat_crossing, pinhole_pixel

    ref = np.array([pinhole_pixel(np.r_[fermat_crossing(p, cam.position_m), 0.0], cam) for p in xyz])
    assert np.max(np.abs(ref - drawn[["u_px", "v_px"]].to_numpy()[k])) < 0.01


@pytest.mark.slow
def test_same_seed_same_files(small_runs):
    a, b = small_runs
    for name in (
        "truth.csv",
        "imu.csv",
        "depth.csv",
        "thrusters.csv",
        "truth.json",
        "truth_params.toml",
        "truth_pixels.csv",
    ):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    # experiment.toml differs only in the run name (the folder name)
    ea = (a / "experiment.toml").read_text().replace('name = "a"', "")
    assert ea == (b / "experiment.toml").read_text().replace('name = "b"', "")
    ca, cb = cv2.VideoCapture(str(a / "video.mkv")), cv2.VideoCapture(str(b / "video.mkv"))
    frames = 0
    while True:
        oa, fa = ca.read()
        ob, fb = cb.read()
        assert oa == ob
        if not oa:
            break
        assert np.array_equal(fa, fb)
        frames += 1
    assert frames > 100


@pytest.mark.slow
def test_excitation_logs(tmp_path):
    out = tmp_path / "ex"
    assert (
        main(["synth", str(out), "--excite", "--no-video", "--seconds", "90", "--seed", "2", "--quiet"]) == 0
    )
    exp = read_experiment(out)
    assert exp.video_path is None and exp.camera is None
    cmd = read_thrusters(exp)
    v = cmd[[c for c in cmd.columns if c.endswith("_V")]].to_numpy()
    assert np.all(v.min(axis=0) < -2.0) and np.all(v.max(axis=0) > 2.0)  # both directions on every thruster
    for j in range(8):  # many distinct levels
        assert len(np.unique(np.round(v[:, j], 1))) > 20
    info = read_truth_info(out)
    kinds = [k for _, k in info["excitation_phases"]]
    assert set(kinds) == {"push", "spin", "tilt", "random", "rest"}
    assert kinds[::2] == ["push"] * len(kinds[::2]) and "push" not in kinds[1::2]  # every other phase
    assert kinds.count("push") >= 4
    truth = read_truth(exp)
    assert truth["x_m"].between(0.5, 24.5).all() and truth["z_m"].between(0.4, 4.6).all()
    dup = info["log_glitches"]["imu"]["duplicated_t_s"]
    assert read_imu(exp).attrs["dropped_duplicates"] == len(dup)
    # each push ends in a coast: >= 5 s of 0 V on the horizontal thrusters, the horizontal speed
    # decaying from its push speed; the pushes reach distinct speeds
    t = cmd["t_s"].to_numpy()
    off = np.all(v[:, :4] == 0.0, axis=1)
    tt = truth["t_s"].to_numpy()
    speed = np.hypot(truth["u_mps"], truth["v_mps"]).to_numpy()
    starts = [ts for ts, k in info["excitation_phases"] if k == "push"]
    peaks = []
    for t0, t1 in zip(starts, [ts for ts, k in info["excitation_phases"][1::2]]):
        inside = (t >= t0) & (t < t1)
        k0 = np.flatnonzero(inside & ~off)[-1] + 1  # the coast starts after the last thrust
        assert t1 - t[k0] > 5.0 and off[k0 : np.searchsorted(t, t1)].all()
        s0 = np.interp(t[k0], tt, speed)
        s1 = np.interp(t1, tt, speed)
        assert s0 > 0.1 and s1 < 0.6 * s0
        peaks.append(s0)
    assert np.ptp(peaks) > 0.04


def test_existing_folder_needs_force(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    args = ["synth", str(out), "--excite", "--no-video", "--seconds", "3", "--quiet"]
    assert main(args) == 2
    assert "not empty" in capsys.readouterr().err and (out / "keep.txt").exists()
    assert main(args + ["--force"]) == 0
    assert not (out / "keep.txt").exists() and (out / "truth.csv").exists()


@pytest.mark.parametrize(
    "extra,match",
    [
        (["--codec", "h265"], "unknown codec 'h265'; choose one of ffv1, mp4v"),
        (["--size", "100x11"], "video size"),
        (["--start", "20.0,8.0,1.0,0", "--no-video"], "leaves the pool"),
    ],
)
def test_bad_arguments(tmp_path, capsys, extra, match):
    out = tmp_path / "bad"
    assert main(["synth", str(out), "--plan", PLAN, "--quiet"] + extra) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1
    assert not out.exists() and not [p for p in os.listdir(tmp_path)]  # nothing half-written


def test_unwritable_location(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["synth", str(blocker / "run"), "--excite", "--no-video", "--quiet"]) == 2
    assert "cannot create" in capsys.readouterr().err


def test_missing_plan_file_and_example_recipes(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "r"), "--plan", str(tmp_path / "nope.json"), "--quiet"]) == 2
    assert "nope.json" in capsys.readouterr().err and not (tmp_path / "r").exists()
    from odin_id.stages.synth import example_config

    cfg, key = example_config("example_run")
    assert Path(cfg.plan_path).name in ("stpp2_641.json", "plan_2arc.json") and cfg.codec == "mp4v"
    assert example_config("example_run")[1] == key  # deterministic cache key
    cfg2, key2 = example_config("example_excite")
    assert cfg2.excite and key2 != key
    with pytest.raises(ValueError, match="unknown example 'nope'; choose one of example_run, example_excite"):
        example_config("nope")


@pytest.mark.slow
def test_pool_keeping_brings_the_vehicle_back(tmp_path):
    # start inside the pool but outside the 2.5 m safe box, 0.6 m deep (above the depth band)
    out = tmp_path / "edge"
    assert (
        main(
            [
                "synth",
                str(out),
                "--excite",
                "--no-video",
                "--seconds",
                "40",
                "--seed",
                "5",
                "--quiet",
                "--start",
                "1.0,1.2,0.6,0.5",
            ]
        )
        == 0
    )
    truth = read_truth(out)
    assert truth["x_m"].min() > 0.4 and truth["y_m"].min() > 0.4 and truth["z_m"].min() > 0.35
    end = truth.iloc[-1]
    assert end["x_m"] > 2.0 and end["y_m"] > 2.0 and 0.9 < end["z_m"] < 3.6


def test_body_to_pool_matches_model_kinematics(table2, rng):
    from odin_id.model import body_to_pool, rhs

    for _ in range(5):
        x = np.r_[
            rng.uniform(0, 10, 3),
            rng.uniform(-0.5, 0.5, 2),
            rng.uniform(-3, 3),
            rng.normal(0, 0.3, 3),
            0,
            0,
            0,
        ]
        assert np.allclose(body_to_pool(x) @ x[6:9], rhs(x, np.zeros(6), table2)[:3], atol=1e-12)


def test_example_cache_key_covers_the_generator_modules():
    # the examples are regenerated when the generator's code changes: every synthesis module that makes
    # runs and the stage itself are part of the key (synthesis.board renders lens-calibration boards)
    import odin_id.synthesis
    from odin_id.stages import synth

    keyed = {Path(m.__file__).resolve() for m in synth._GENERATOR_MODULES}
    package = Path(odin_id.synthesis.__file__).resolve().parent
    assert {p for p in package.glob("*.py") if p.name not in ("__init__.py", "board.py")} <= keyed
    assert Path(synth.__file__).resolve() in keyed
    assert all(p.is_file() for p in keyed)
