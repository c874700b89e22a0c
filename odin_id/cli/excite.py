"""`odin excite --seconds S --pool-box ... --out excitation.csv`: design the identification excitation."""

from __future__ import annotations

import argparse
import json

from odin_id.cli._args import SEED_MAX, finite_float, number, whole

_EPILOG = """\
example:
  odin excite --seconds 90 --pool-box 1 24 1 15 0.4 4.6 --out day/excitation.csv
  odin synth runs/designed --excite-schedule day/excitation.csv      # try it on a synthetic vehicle

then play day/excitation.csv on the vehicle (33 Hz, row k from t_s[k]; the designed start pose is in
day/excitation.json), film it, and `odin track`, `odin fuse`, `odin fit` the run as usual. The
predicted standard error of every parameter is in day/excitation.json. See docs/excitation.md."""


def _pose(text):
    try:
        v = [float(s) for s in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 4:
        raise argparse.ArgumentTypeError(f"start pose must be X,Y,Z,YAW (m, m, m, rad), got {text!r}")
    return tuple(v)


def register(sub):
    p = sub.add_parser(
        "excite",
        help="design the identification excitation for a vehicle, pool box and duration (-> 33 Hz schedule)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Tune the identification excitation (pushes and coasts, spins, tilts, random voltages, "
        "rests, the TCM null space) for the most information of the fit (D-optimal over the fit's "
        "Cramer-Rao bound), window by window, with the path predicted on the nominal parameters as the "
        "excitation runs it, kept --margin inside --pool-box. Writes the 33 Hz thruster-voltage schedule "
        "(--out, the thrusters.csv columns) and beside it a JSON (same name, .json) with the predicted "
        "standard error of every parameter and the goal check (every linear drag term, the CB and every "
        "map point within 2 %, the cubic surge/sway drag within 7 %); an `excitation-weak` warning names "
        "the parameters that miss it.",
        epilog=_EPILOG,
    )
    p.add_argument(
        "--seconds",
        type=number(10, 1800, unit="s"),
        required=True,
        help="length of the excitation [s] (10-1800)",
    )
    p.add_argument(
        "--pool-box",
        nargs=6,
        type=finite_float,
        required=True,
        metavar=("XMIN", "XMAX", "YMIN", "YMAX", "ZMIN", "ZMAX"),
        help="where the vehicle's centre may go, pool frame [m] (z down: ZMIN >= 0 below the surface)",
    )
    p.add_argument(
        "--out",
        default="excitation.csv",
        metavar="excitation.csv",
        help="schedule to write (default excitation.csv)",
    )
    p.add_argument("--params", metavar="P.toml", help="vehicle parameters (default: packaged Table 2)")
    p.add_argument(
        "--margin",
        type=number(0, 10, unit="m"),
        default=1.0,
        help="distance the predicted path keeps from the box (the real vehicle's drift) [m] (default 1)",
    )
    p.add_argument(
        "--start",
        type=_pose,
        metavar="X,Y,Z,YAW",
        help="start pose [m, m, m, rad] (default: the box's centre at mid depth, yaw 0)",
    )
    p.add_argument("--seed", type=whole(0, SEED_MAX), default=0, help="random seed of the design (default 0)")
    p.add_argument(
        "--candidates",
        type=whole(1, 64),
        default=4,
        metavar="K",
        help="candidate continuations tried per fit window (default 4; time grows with K)",
    )
    p.add_argument(
        "--min-point-s",
        type=number(0, 60, unit="s"),
        default=0.5,
        metavar="S",
        help="least time each thruster-map point must be driven [s] (default 0.5)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    p.set_defaults(func=run)


def run(args):
    from odin_id.planning.constraints import pool_box_from_args
    from odin_id.stage_warnings import print_warnings
    from odin_id.stages.excite import design_excitation_file, excitation_json_path

    box = pool_box_from_args(args.pool_box)
    des, info = design_excitation_file(
        args.out,
        args.seconds,
        box,
        params_path=args.params,
        margin_m=args.margin,
        start=args.start,
        seed=args.seed,
        candidates=args.candidates,
        min_point_s=args.min_point_s,
        progress=not (args.quiet or args.json),
    )
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        tab = des.table
        goal = tab[tab.goal.notna() & tab.fitted]
        worst = goal.loc[(goal.rel_se / goal.goal).idxmax()] if len(goal) else None
        print(
            f"excitation written to {args.out} ({info['seconds']:.2f} s, {info['rows']} rows); report "
            f"{excitation_json_path(args.out)}; designed in {des.wall_s:.1f} s"
        )
        print(
            f"information: log det {des.log_det:.1f} (starting excitation {des.start_log_det:.1f}); "
            + (
                f"worst against its goal: {worst['name']} {100 * worst.rel_se:.2f} % (goal {100 * worst.goal:g} %)"
                if worst is not None
                else ""
            )
        )
        dc = info["drift_check"]
        print(
            f"open loop on {dc['vehicles']} perturbed vehicles: up to {dc['max_deviation_m']:.2f} m from the "
            f"predicted path, {dc['closest_to_box_m']:.2f} m from the box at the closest"
        )
    print_warnings(info["warnings"], "odin excite")
    return 0
