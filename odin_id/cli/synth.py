"""`odin synth OUT_DIR`: generate a synthetic pool run (truth, logs, rendered video) in a run folder."""

from __future__ import annotations

import argparse
import dataclasses

from odin_id.cli._args import SEED_MAX, number, whole


def _size(text):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 1280x720, got {text!r}") from None
    return w, h


def _pose(text):
    try:
        v = [float(s) for s in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 4:
        raise argparse.ArgumentTypeError(f"start pose must be X,Y,Z,YAW (m, m, m, rad), got {text!r}")
    return tuple(v)


def _occlusion(text):
    try:
        t0, dur = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T0:DURATION in seconds, got {text!r}") from None
    if t0 < 0 or dur <= 0:
        raise argparse.ArgumentTypeError(f"expected T0 >= 0 and DURATION > 0, got {text!r}")
    return t0, dur


def register(sub):
    p = sub.add_parser(
        "synth",
        help="generate a synthetic pool run with ground truth (video, IMU, depth, thruster logs)",
        description="Simulate a 'true' ODIN (Table 2 with perturbed drag, CB and thruster maps, plus a small "
        "unmodelled tether drag) driven by a plan or by a seeded identification excitation; write "
        "its IMU and depth logs (33 Hz, noise, bias, drift, the IMU's 6 deg/s heading limit, "
        "dropped/duplicated lines), the commanded thruster voltages, truth.csv (100 Hz) and an "
        "overhead video rendered through the water (refraction, lens distortion, caustics, glare, "
        "ripples, bubbles, motion blur, noise) into OUT_DIR in the run-folder format. "
        "Every CSV time is on the vehicle clock; the video start on that clock is in truth.json "
        "(and in experiment.toml only with --known-clock). See docs/synth.md.",
    )
    p.add_argument("out_dir", metavar="OUT_DIR", help="run folder to create (must not exist or be empty)")
    drv = p.add_mutually_exclusive_group(required=True)
    drv.add_argument(
        "--plan",
        metavar="P.json",
        help="run this plan open loop, as ODIN does: its 30 ms voltage "
        "schedule (odin_id.planning.schedule, Table 2 maps), holding level before and after",
    )
    drv.add_argument(
        "--excite",
        action="store_true",
        help="seeded identification excitation (pushes to terminal "
        "speed, spins, heave/tilt steps, random per-thruster voltages, rests) with pool keeping",
    )
    drv.add_argument(
        "--excite-schedule",
        metavar="excitation.csv",
        help="replay this 33 Hz excitation schedule (`odin excite`) open loop, from its designed start pose",
    )
    p.add_argument(
        "--truth-params",
        metavar="P.toml",
        help="the true vehicle (default: Table 2 perturbed by the seed, written to truth_params.toml)",
    )
    p.add_argument(
        "--seed", type=whole(0, SEED_MAX), default=0, help="random seed of every effect (default 0)"
    )
    p.add_argument(
        "--seconds",
        type=number(0, 3600, low_open=True, unit="s"),
        help="run length [s] (default: the plan + 2 s before and after; 90 s of excitation)",
    )
    p.add_argument(
        "--size", type=_size, default=(1280, 720), metavar="WxH", help="video size (default 1280x720)"
    )
    p.add_argument(
        "--fps", type=number(1, 240, unit="frames/s"), default=30.0, help="video frame rate (default 30)"
    )
    p.add_argument("--codec", default="ffv1", help="ffv1 (lossless .mkv, default) or mp4v (.mp4, compressed)")
    p.add_argument("--no-video", action="store_true", help="logs and truth only (fast)")
    p.add_argument(
        "--known-clock",
        action="store_true",
        help="write the true video start time into experiment.toml (by default the tracker must estimate it)",
    )
    p.add_argument("--no-tether", action="store_true", help="switch the unmodelled tether drag off")
    p.add_argument(
        "--truth-model",
        metavar="EFFECTS",
        help="a true vehicle the fit cannot represent exactly: 'all' or a comma list of "
        "curves (smooth power-law thruster curves past a dead band, forward/reverse apart; VALUE: the "
        "dead band [V], drawn U(0.3, 0.5)), lag (first-order thrust lag; tau [s], drawn U(0.05, 0.3) per "
        "thruster), quadratic (|v| v drag instead of cubic on one axis; VALUE surge|sway|heave, drawn), "
        "added-mass (error e of every added mass; drawn U(-0.1, 0.1) per axis), current (a horizontal "
        "pool current; speed [m/s], drawn U(0.01, 0.03), direction drawn), imu (IMU misalignment; angle "
        "[deg], drawn U(0.25, 1), axis drawn). NAME=VALUE gives a size instead of drawing it from --seed, "
        "e.g. --truth-model lag=0.3,current or --truth-model all,current=0.03. Everything drawn is in "
        "truth.json; see docs/synth.md",
    )
    p.add_argument("--no-effects", action="store_true", help="render without water/camera effects")
    p.add_argument(
        "--occlude",
        type=_occlusion,
        action="append",
        metavar="T0:DUR",
        help="cover the vehicle with a floating board from video time T0 (s after frame 0) for DUR s "
        "(repeatable)",
    )
    p.add_argument(
        "--swimmer",
        type=_occlusion,
        action="append",
        metavar="T0:DUR",
        help="a swimmer crosses over the vehicle from video time T0 for DUR s, hiding it (repeatable)",
    )
    p.add_argument(
        "--tether-cable",
        action="store_true",
        help="draw a yellow tether cable from the vehicle's top to the deck (the video only; the tether's "
        "drag on the truth is --no-tether's business)",
    )
    p.add_argument(
        "--glitter",
        type=number(0, 5000, unit="glints per frame"),
        default=0.0,
        metavar="N",
        help="sun glitter: about N small bright glints per frame on the surface (default 0)",
    )
    p.add_argument(
        "--cloud",
        type=_occlusion,
        action="append",
        metavar="T0:DUR",
        help="a cloud dims the light by 30 %% from video time T0 for DUR s (repeatable)",
    )
    p.add_argument(
        "--start",
        type=_pose,
        metavar="X,Y,Z,YAW",
        help="start pose in the pool (default: a plan's "
        "path centred in the pool at 0.6 m depth; the pool centre at 2 m for --excite)",
    )
    p.add_argument(
        "--preview", action="store_true", help="also write preview.png: the path on the pool outline"
    )
    p.add_argument("--force", action="store_true", help="replace an existing non-empty OUT_DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args):
    from odin_id.stages.synth import SynthConfig, generate_run
    from odin_id.video.render import RenderEffects

    effects = RenderEffects.none() if args.no_effects else RenderEffects()
    if args.occlude:
        effects = dataclasses.replace(effects, occlusions=tuple(args.occlude))
    effects = dataclasses.replace(
        effects,
        swimmers=tuple(args.swimmer or ()),
        tether=args.tether_cable,
        glitter=float(args.glitter),
        clouds=tuple(args.cloud or ()),
    )

    cfg = SynthConfig(
        plan_path=args.plan,
        excite=args.excite or args.excite_schedule is not None,
        excite_schedule=args.excite_schedule,
        truth_params_path=args.truth_params,
        seed=args.seed,
        seconds=args.seconds,
        size=args.size,
        fps=args.fps,
        codec=args.codec.lower(),
        video=not args.no_video,
        known_clock=args.known_clock,
        preview=args.preview,
        tether_N_s_per_m=0.0 if args.no_tether else 1.5,
        start_pose=args.start,
        effects=effects,
        progress=not args.quiet,
        truth_model=args.truth_model,
    )
    res = generate_run(args.out_dir, cfg, force=args.force)
    print(
        f"run written to {res.run_dir}: {res.seconds:.2f} s of truth and logs, {res.n_frames} video frames"
        + (
            f", video starts at vehicle time {res.video_start_s:.4f} s (in truth.json)"
            if res.n_frames
            else ""
        )
    )
    print("timings: " + ", ".join(f"{k} {v:.1f} s" for k, v in res.wall_s.items()))
    from odin_id.stage_warnings import print_warnings

    print_warnings(res.warnings, "odin synth")
    return 0
