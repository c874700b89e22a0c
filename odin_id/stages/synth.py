"""`odin synth`: a synthetic pool run with ground truth (truth vehicle + sensors + rendered video) -> a run folder.

The standard calls::

    cfg = SynthConfig(plan_path="plan.json", seconds=None, seed=1)      # or SynthConfig(excite=True)
    res = generate_run("runs/r1", cfg)                                  # writes the whole run folder
    run = example_run()                                                  # the packaged example (cached)

What a run contains and every effect's default size: docs/synth.md. Clock convention: every CSV's
``t_s`` is on the VEHICLE clock (truth.csv included, 100 Hz); video frame k was taken at vehicle time
``video_start_s + k / fps``. experiment.toml omits ``video.start_s`` unless ``known_clock=True``; the true
value is in truth.json.

The algorithms are in odin_id.synthesis (the truth vehicle: ``truth``; its start pose and the pool
check: ``placement``; IMU, depth and log models: ``sensors``), the identification excitation and the
plan commander in odin_id.identification.excitation, the camera and the renderer in odin_id.video; this module
assembles them into a run folder, and caches the packaged examples.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from tqdm import tqdm

import odin_id
import odin_id.identification.excitation
import odin_id.synthesis.mismatch
import odin_id.synthesis.placement
import odin_id.synthesis.sensors
import odin_id.synthesis.truth
import odin_id.video.calibration
import odin_id.video.render
from odin_id import fileio
from odin_id.data import example
from odin_id.fileio import ensure_writable_dir, read_toml
from odin_id.identification.excitation import (
    IdentificationExcitation,
    PlanCommander,
    holding_control,
    volts_for_control,
)
from odin_id.params import load_params, save_params
from odin_id.planning.plan import read_plan
from odin_id.planning.schedule import VOLT_COLUMNS, plan_schedule
from odin_id.runs import (
    THRUSTER_COLUMNS,
    CameraSetup,
    PoolGeometry,
    write_csv,
    write_experiment,
    write_trajectory_csv,
)
from odin_id.simulation import simulate
from odin_id.synthesis.mismatch import draw_mismatch, parse_truth_model, simulate_mismatch_truth
from odin_id.synthesis.placement import inside_pool, plan_initial_state, plan_start_pose, plan_to_pool
from odin_id.synthesis.sensors import SensorSpec, depth_log, imu_log, log_glitches
from odin_id.synthesis.truth import TetherDrag, TruthPerturbation, perturb_params, simulate_truth
from odin_id.video.calibration import overhead_camera
from odin_id.video.render import (
    CODECS,
    PoolScene,
    RenderEffects,
    Renderer,
    measure_markers,
    pose_at,
    write_video,
)

__all__ = [
    "SynthConfig",
    "SynthResult",
    "generate_run",
    "write_preview",
    "example_config",
    "example_run",
    "EXAMPLES",
]

DEFAULT_CAMERA = {
    "position_m": (12.5, 8.0, 10.0),
    "tilt_deg": (3.0, 0.5),
    "yaw_deg": 0.5,
    "focal_rel": 0.30,
    "distortion": (-0.10, 0.02, 0.0005, -0.0003, 0.0),
}


@dataclass(frozen=True)
class SynthConfig:
    """Everything `odin synth` can set (defaults: docs/synth.md).

    Attributes
    ----------
    plan_path : str or None
        Drive the vehicle open loop with this plan (plan.json), or
    excite : bool
        drive it with the seeded identification excitation (odin_id.identification.excitation).
    excite_schedule : str or None
        With `excite`: replay this 33 Hz schedule (``odin excite``'s excitation.csv) open loop instead.
    truth_params_path : str or None
        The true vehicle; default Table 2 perturbed (TruthPerturbation) with the seed.
    seed : int
    seconds : float or None
        Run length [s]; default: plan + 2 s before and after, or 90 s of excitation.
    size : (int, int)
        Video width, height [px].
    fps : float
    codec : str
        "ffv1" (lossless .mkv) or "mp4v" (.mp4).
    video : bool
        False: logs and truth only (no video, no camera section).
    known_clock : bool
        Write the true ``video.start_s`` into experiment.toml.
    preview : bool
        Write preview.png (top-down path on the pool outline).
    tether_N_s_per_m : float
        Unmodelled tether drag coefficient (0: off).
    start_pose : (x, y, z, yaw) or None
        Start pose in the pool [m, rad]; default: a plan's path centred in the pool at 0.6 m depth,
        or the pool centre at 2 m depth for the excitation.
    truth_model : str, odin_id.synthesis.mismatch.TruthModel or None
        Effects the estimator cannot represent (``--truth-model``: "all" or e.g. "lag=0.3,current";
        odin_id.synthesis.mismatch). None: the default truth (the model's own structure).
    """

    plan_path: str = None
    excite: bool = False
    excite_schedule: str = None
    truth_params_path: str = None
    seed: int = 0
    seconds: float = None
    size: tuple = (1280, 720)
    fps: float = 30.0
    codec: str = "ffv1"
    video: bool = True
    known_clock: bool = False
    preview: bool = False
    tether_N_s_per_m: float = 1.5
    start_pose: tuple = None
    name: str = None
    perturbation: TruthPerturbation = field(default_factory=TruthPerturbation)
    sensors: SensorSpec = field(default_factory=SensorSpec)
    effects: object = None  # odin_id.video.render.RenderEffects; default RenderEffects()
    pool: tuple = (25.0, 16.0, 5.0)
    camera: dict = field(default_factory=lambda: dict(DEFAULT_CAMERA))
    pre_roll_s: float = 2.0
    post_roll_s: float = 2.0
    progress: bool = True
    truth_model: object = None


@dataclass(frozen=True)
class SynthResult:
    """What :func:`generate_run` made."""

    run_dir: Path
    seconds: float
    n_frames: int
    video_start_s: float
    wall_s: dict
    success: bool = True
    status: int = 0
    message: str = "run written"
    warnings: tuple = ()


def _validate(cfg):
    if (cfg.plan_path is None) == (not cfg.excite):
        raise ValueError(
            "give exactly one of a plan (--plan P.json) or the identification excitation (--excite)"
        )
    if cfg.codec not in CODECS:
        raise ValueError(f"unknown codec {cfg.codec!r}; choose one of {', '.join(CODECS)}")
    w, h = (int(v) for v in cfg.size)
    if w < 64 or h < 36 or w % 2 or h % 2:
        raise ValueError(f"video size must be even and at least 64x36 pixels, got {w}x{h}")
    if not (np.isfinite(cfg.fps) and 1.0 <= cfg.fps <= 240.0):
        raise ValueError(f"`fps` must be between 1 and 240, got {cfg.fps}")
    if cfg.seconds is not None and not (np.isfinite(cfg.seconds) and 1.0 <= cfg.seconds <= 3600.0):
        raise ValueError(f"`seconds` must be between 1 and 3600 s, got {cfg.seconds}")
    if cfg.tether_N_s_per_m < 0:
        raise ValueError(f"the tether drag coefficient must be >= 0, got {cfg.tether_N_s_per_m}")
    if int(cfg.seed) != cfg.seed or cfg.seed < 0:
        raise ValueError(f"`seed` must be a non-negative integer, got {cfg.seed}")
    parse_truth_model(cfg.truth_model)


def _prepare_out_dir(out_dir, force):
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output {str(out)!r} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ValueError(f"output folder {str(out)!r} exists and is not empty; use --force to replace it")
    ensure_writable_dir(out.resolve().parent)
    return out


def generate_run(out_dir, cfg=SynthConfig(), force=False):
    """Generate a complete synthetic run folder (see docs/synth.md).

    The run is built in a temporary folder next to `out_dir` and renamed into place at the end, so a
    failure leaves nothing behind.

    Parameters
    ----------
    out_dir : str or Path
        The run folder to create; an existing non-empty folder is replaced only with `force`.
    cfg : SynthConfig
    force : bool, default False

    Returns
    -------
    SynthResult

    Raises
    ------
    ValueError
        Bad configuration, an existing non-empty `out_dir` without `force`, an unwritable location,
        a plan whose path leaves the pool.
    """
    walls = {}
    t_all = time.perf_counter()
    _validate(cfg)
    out = _prepare_out_dir(out_dir, force)
    pool = tuple(float(v) for v in cfg.pool)
    nominal = load_params()
    seed = int(cfg.seed)

    def rng(stream):
        return np.random.default_rng([seed, stream])

    if cfg.truth_params_path:
        truth_params = load_params(cfg.truth_params_path)
    else:
        truth_params = perturb_params(nominal, rng(1), cfg.perturbation)
    truth_model = parse_truth_model(cfg.truth_model)
    mismatch = draw_mismatch(truth_model, truth_params, seed) if truth_model else None
    period = cfg.sensors.period_s
    pre = round(cfg.pre_roll_s / period) * period

    plan = None
    if cfg.plan_path is not None:
        plan = read_plan(cfg.plan_path)
        sig = plan.control_signal()
        nominal_path = simulate(sig, nominal, x0=np.asarray(plan.start, float)).x
        if cfg.start_pose is not None:
            pose = np.asarray(cfg.start_pose, dtype=float)
            if pose.size != 4:
                raise ValueError(f"`start_pose` must be x, y, z, yaw, got {cfg.start_pose}")
        else:
            pose = np.r_[plan_start_pose(nominal_path[:, :3] - np.asarray(plan.start[:3]), pool), 0.0]
        x0 = plan_initial_state(plan, pose)
        ok, _, msg = inside_pool(plan_to_pool(nominal_path[:, :3], plan, pose), pool)
        if not ok:
            raise ValueError(
                f"the plan {cfg.plan_path!r} leaves the pool from start pose "
                f"{np.round(pose, 3).tolist()}: the prescribed path reaches {msg}"
            )
        schedule = plan_schedule(plan, nominal, period_s=period)
        hold = volts_for_control(holding_control(nominal), nominal)
        commander = PlanCommander(
            schedule[list(VOLT_COLUMNS)].to_numpy(), t0=pre, period_s=period, hold_volts=hold
        )
        seconds = cfg.seconds if cfg.seconds is not None else pre + sig.t_end + cfg.post_roll_s
    else:
        pose = (
            np.asarray(cfg.start_pose, dtype=float)
            if cfg.start_pose is not None
            else np.array([pool[0] / 2, pool[1] / 2, 2.0, 0.0])
        )
        x0 = np.zeros(12)
        x0[:3], x0[5] = pose[:3], pose[3]
        commander = IdentificationExcitation(nominal, pool=pool, seed=seed, start_rest_s=pre)
        seconds = cfg.seconds if cfg.seconds is not None else 90.0
        if cfg.excite_schedule is not None:
            commander, seconds, pose, x0 = _replay_schedule(cfg, nominal, period, pose, x0)
    ok, _, msg = inside_pool(x0[None, :3], pool)
    if not ok:
        raise ValueError(f"the start pose {np.round(pose, 3).tolist()} is not inside the pool: {msg}")

    tmp = fileio.make_temp_dir(out.resolve().parent, f".{out.name}.")  # the user's umask, not mkdtemp's 0700
    try:
        t0 = time.perf_counter()
        n_per = int(np.floor(seconds / period + 1e-9))
        with tqdm(total=n_per, desc="truth", unit="step", disable=not cfg.progress, leave=False) as bar:
            if mismatch is None:
                truth = simulate_truth(
                    commander,
                    truth_params,
                    x0,
                    seconds,
                    TetherDrag(cfg.tether_N_s_per_m),
                    period,
                    progress=lambda k: bar.update(1),
                )
            else:
                truth = simulate_mismatch_truth(
                    commander,
                    truth_params,
                    mismatch,
                    x0,
                    seconds,
                    TetherDrag(cfg.tether_N_s_per_m),
                    period,
                    progress=lambda k: bar.update(1),
                )
        walls["truth_s"] = time.perf_counter() - t0
        ok, k, msg = inside_pool(truth.x[:, :3], pool)
        if not ok:
            what = f"the plan {cfg.plan_path!r}" if plan is not None else "the excitation"
            raise ValueError(
                f"{what} drives the true vehicle out of the pool at t = {truth.t[k]:.2f} s: {msg}"
            )

        # logs
        sens = cfg.sensors
        imu = imu_log(
            truth.t, truth.x, sens, rng(3), misalignment=None if mismatch is None else mismatch.imu_rotation()
        )
        depth = depth_log(truth.t, truth.x, sens, rng(4))
        cmd = pd.DataFrame(np.column_stack([truth.command_t, truth.volts]), columns=list(THRUSTER_COLUMNS))
        glitches = {}
        logs = {}
        for name, df, stream in (("imu", imu, 5), ("depth", depth, 6), ("thrusters", cmd, 7)):
            g = log_glitches(df, sens, rng(stream))
            glitches[name] = {"dropped_t_s": g.attrs["dropped"], "duplicated_t_s": g.attrs["duplicated"]}
            logs[name] = g
        write_trajectory_csv(truth.t, truth.x, tmp / "truth.csv")
        write_csv(logs["imu"], tmp / "imu.csv", float_format="%.7f")
        write_csv(logs["depth"], tmp / "depth.csv", float_format="%.4f")
        write_csv(logs["thrusters"], tmp / "thrusters.csv", float_format="%.3f")
        save_params(
            truth_params if mismatch is None else mismatch.recorded_params(truth_params),
            tmp / "truth_params.toml",
        )
        if mismatch is not None:
            write_csv(
                pd.DataFrame(
                    np.column_stack([truth.t, truth.thrust]),
                    columns=["t_s"] + [f"{c[:-2]}_N" for c in THRUSTER_COLUMNS[1:]],
                ),
                tmp / "truth_thrust.csv",
                float_format="%.6f",
            )
        if plan is not None:
            shutil.copyfile(cfg.plan_path, tmp / "plan.json")

        # video
        video_start = float(np.round(rng(8).uniform(0.2, 0.8), 4))
        n_frames = 0
        camera_setup = None
        cam = None
        effects = cfg.effects if cfg.effects is not None else RenderEffects()
        video_file = None
        if cfg.video:
            c = cfg.camera
            w, h = (int(v) for v in cfg.size)
            cam = overhead_camera(
                c["position_m"],
                size=(w, h),
                focal_px=c["focal_rel"] * w,
                tilt_deg=c["tilt_deg"],
                yaw_deg=c["yaw_deg"],
                distortion=c["distortion"],
            )
            exposure = effects.exposure_s
            n_frames = int(np.floor((truth.t[-1] - exposure / 2 - video_start) * cfg.fps + 1e-9)) + 1
            tf = video_start + np.arange(n_frames) / cfg.fps
            poses = pose_at(tf, truth.t, truth.x)
            blur = None
            if exposure > 0:
                offs = np.array([-0.5, 0.0, 0.5]) * exposure
                blur = pose_at(
                    np.clip(tf[:, None] + offs[None, :], truth.t[0], truth.t[-1]), truth.t, truth.x
                )
            t0 = time.perf_counter()
            scene = PoolScene(*pool)
            renderer = Renderer(cam, scene, effects, seed=seed, duration_s=n_frames / cfg.fps)
            video_file = "video" + CODECS[cfg.codec][1]
            centres, occluded = write_video(
                tmp / video_file, renderer, poses, cfg.fps, cfg.codec, blur, cfg.progress
            )
            walls["video_s"] = time.perf_counter() - t0
            px, pool_xy = measure_markers(renderer, rng(9))
            camera_setup = CameraSetup(
                np.asarray(c["position_m"], float), np.round(px, 2), pool_xy, cam.matrix, cam.distortion
            )
            pd.DataFrame(
                {
                    "frame": np.arange(n_frames),
                    "t_s": np.round(tf, 6),
                    "u_px": centres[:, 0],
                    "v_px": centres[:, 1],
                    "occluded": occluded.astype(int),
                }
            ).to_csv(tmp / "truth_pixels.csv", index=False, float_format="%.6f")

        name = cfg.name or out.name
        write_experiment(
            tmp,
            name=name,
            pool=PoolGeometry(*pool, 1.333),
            camera=camera_setup,
            video_file=video_file,
            fps=cfg.fps if video_file else None,
            start_s=video_start if (video_file and cfg.known_clock) else None,
            plan="plan.json" if plan is not None else None,
            plan_start_s=float(pre) if plan is not None else None,
            extra={"synth": {"truth": "truth.json", "seed": seed}},
        )
        info = {
            "format": "odin-synth-truth/1",
            "seed": seed,
            "driver": "plan" if plan is not None else "excitation",
            "plan_file": "plan.json" if plan is not None else None,
            "plan_start_s": float(pre) if plan is not None else None,
            "start_pose": [float(v) for v in pose],
            "seconds": float(truth.t[-1]),
            "command_period_s": period,
            "video_start_s": video_start if video_file else None,
            "video_frames": n_frames,
            "fps": cfg.fps if video_file else None,
            "truth_params": "truth_params.toml",
            "truth_params_source": str(cfg.truth_params_path)
            if cfg.truth_params_path
            else "table2 perturbed",
            "perturbation": cfg.perturbation.to_dict() if not cfg.truth_params_path else None,
            "tether_N_s_per_m": cfg.tether_N_s_per_m,
            "truth_model": None if mismatch is None else mismatch.to_dict(truth_params),
            "sensors": sens.to_dict(),
            "log_glitches": glitches,
            "effects": effects.to_dict() if video_file else None,
            "camera": None
            if cam is None
            else {
                "position_m": cam.position_m.tolist(),
                "matrix": cam.matrix.tolist(),
                "distortion": cam.distortion.tolist(),
                "rotation_pool_to_camera": cam.rotation.tolist(),
                "size": list(cam.size),
                "marker_click_error_px": 0.7,
            },
            "excitation_phases": getattr(commander, "phases", None),
            "clock": "every t_s is vehicle time; video frame k is at vehicle time video_start_s + k / fps",
        }
        (tmp / "truth.json").write_text(json.dumps(info, indent=2, default=_json_default), encoding="utf-8")
        if cfg.preview:
            write_preview(
                tmp / "preview.png",
                truth,
                pool,
                plan=plan,
                pose=pose,
                nominal=nominal,
                camera=cam,
                markers=None if camera_setup is None else camera_setup.points_pool,
            )
        # into place
        if out.exists():
            shutil.rmtree(out) if any(out.iterdir()) else out.rmdir()
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    walls["total_s"] = time.perf_counter() - t_all
    warnings = tuple(plan.warnings) if plan is not None else ()
    return SynthResult(out, float(truth.t[-1]), n_frames, video_start, walls, warnings=warnings)


def _replay_schedule(cfg, nominal, period, pose, x0):
    """`--excite-schedule`: (commander, seconds, pose, x0) replaying a schedule CSV open loop from t = 0,
    as the vehicle does; the start pose is the schedule's designed one (its JSON) unless given."""
    from odin_id.stages.excite import read_excitation

    volts, t_s, designed = read_excitation(cfg.excite_schedule)
    if abs(float(np.median(np.diff(t_s))) - period) > 1e-6:
        raise ValueError(f"{cfg.excite_schedule!r}: rows are not {period} s apart (the sensors' period)")
    if cfg.start_pose is None and designed is not None:
        pose = designed
        x0 = np.zeros(12)
        x0[:3], x0[5] = pose[:3], pose[3]
    hold = volts_for_control(holding_control(nominal), nominal)
    seconds = cfg.seconds if cfg.seconds is not None else t_s.size * period
    return PlanCommander(volts, t0=0.0, period_s=period, hold_volts=hold), seconds, pose, x0


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")


def write_preview(path, truth, pool, plan=None, pose=None, nominal=None, camera=None, markers=None):
    """Top-down check image: the pool outline, lane lines, markers, the true path (and the prescribed one)."""
    L, W, D = pool
    fig = Figure(figsize=(9, 6.4), dpi=110)
    ax = fig.subplots()
    ax.add_patch(Rectangle((0, 0), L, W, fill=True, fc="#d8eef8", ec="k", lw=1.5))
    for y in np.arange(2.0, W - 1.0 + 1e-9, 2.0):
        ax.plot([2, L - 2], [y, y], color="#1f3a80", lw=1, alpha=0.5)
    if markers is not None:
        ax.plot(markers[:, 0], markers[:, 1], "ks", ms=4, label="calibration markers")
    if camera is not None:
        ax.plot(camera.position_m[0], camera.position_m[1], "m^", ms=8, label="camera (below it)")
    x = truth.x
    sc = ax.scatter(
        x[::10, 0], x[::10, 1], c=x[::10, 2], s=3, cmap="viridis", label="true path (colour: depth)"
    )
    fig.colorbar(sc, ax=ax, label="depth [m]", shrink=0.8)
    if plan is not None and nominal is not None:
        res = simulate(plan.control_signal(), nominal, x0=plan_initial_state(plan, pose))
        ax.plot(res.x[:, 0], res.x[:, 1], "r--", lw=1.2, label="prescribed (Table 2 model)")
    ax.plot(x[0, 0], x[0, 1], "go", ms=8, label="start")
    ax.plot(x[-1, 0], x[-1, 1], "rx", ms=9, mew=2, label="end")
    ax.set_xlim(-1.5, L + 1.5)
    ax.set_ylim(W + 1.5, -1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("pool x [m]")
    ax.set_ylabel("pool y [m]")
    ax.set_title(f"synthetic run: {truth.t[-1]:.1f} s, top view (y down as in the video)")
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    fileio.save_figure(fig, path, format="png")


# -- packaged examples ---------------------------------------------------------------------------------

EXAMPLES = ("example_run", "example_excite")

# The modules the generator consists of: their source is part of the examples' cache key. Named by
# their module objects, so that a module moved or renamed cannot silently drop out of the key.
_GENERATOR_MODULES = (
    sys.modules[__name__],
    odin_id.synthesis.truth,
    odin_id.synthesis.mismatch,
    odin_id.synthesis.placement,
    odin_id.synthesis.sensors,
    odin_id.identification.excitation,
    odin_id.video.calibration,
    odin_id.video.render,
)


def _packaged(name):
    """Path of the packaged file `name` (odin_id.data.example), or None if there is none."""
    try:
        return example(name)
    except ValueError:
        return None


def _recipe(name):
    if name not in EXAMPLES:
        raise ValueError(f"unknown example {name!r}; choose one of {', '.join(EXAMPLES)}")
    path = example(f"{name}/recipe.toml")
    return path, read_toml(path, f"example recipe {str(path)!r}")


def example_config(name="example_run"):
    """(SynthConfig, cache key) of a packaged example recipe (data/<name>/recipe.toml).

    The key hashes the recipe, the package version, the plan and truth parameter files, and the source
    of every module of the generator (_GENERATOR_MODULES).
    """
    path, r = _recipe(name)
    h = hashlib.sha256(path.read_bytes() + odin_id.__version__.encode())
    plan = None
    if "plan" in r:
        options = r["plan"] if isinstance(r["plan"], list) else [r["plan"]]
        found = [f for f in map(_packaged, options) if f is not None]
        if not found:
            raise ValueError(f"{path}: none of the plan files {options} exists")
        plan = str(found[0])
        h.update(Path(plan).read_bytes())
    truth = None
    if "truth_params" in r:  # the day's vehicle, shared by the examples
        truth = _packaged(r["truth_params"])
        if truth is None:
            raise ValueError(f"{path}: truth parameter file {r['truth_params']!r} not found")
        h.update(truth.read_bytes())
    for m in _GENERATOR_MODULES:
        h.update(Path(m.__file__).read_bytes())
    cfg = SynthConfig(
        plan_path=plan,
        excite=bool(r.get("excite", False)),
        seed=int(r.get("seed", 0)),
        truth_params_path=str(truth) if truth else None,
        seconds=r.get("seconds"),
        size=tuple(r.get("size", (1280, 720))),
        fps=float(r.get("fps", 30.0)),
        codec=r.get("codec", "mp4v"),
        name=r.get("name", name),
        preview=True,
    )
    return cfg, h.hexdigest()


def example_run(name="example_run", cache_dir=None, progress=True):
    """Path of a packaged example run, generated deterministically on first use and cached.

    Parameters
    ----------
    name : str, default "example_run"
        "example_run" (a plan to (6, 4, 1)) or "example_excite" (identification excitation).
    cache_dir : str or Path, optional
        Default ``odin_id.fileio.cache_dir("examples")``: ``$ODIN_CACHE_DIR/examples`` or
        ``~/.cache/odin/examples``.
    progress : bool, default True

    Returns
    -------
    Path of the run folder (``derived/`` outputs of later stages go inside it).
    """
    cfg, key = example_config(name)
    base = Path(cache_dir) if cache_dir else fileio.cache_dir("examples")
    out = base / f"{name}-{key[:12]}"
    if (out / "experiment.toml").is_file():
        return out
    try:
        generate_run(out, dataclasses.replace(cfg, progress=progress))
    except ValueError:
        if (out / "experiment.toml").is_file():  # made meanwhile by another process
            return out
        raise
    return out
