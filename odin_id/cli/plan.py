"""`odin plan --target ...`: time-optimal plans (NLP, STPP_p, pure motions), schedules, time/energy front."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from odin_id.cli._args import SEED_MAX, finite_float, number, whole

_DESCRIPTION = """\
Plan a rest-to-rest motion of ODIN from --start (default: rest at the origin) to --target and write
plan.json (format odin-plan/1).

Methods:
  stpp   piecewise-constant controls with --switches p switchings (p + 1 arcs), time-optimal, with
         --ramp seconds of linear ramp at each change of control inside the optimised dynamics
         (default 0.9 s, the vehicle's safe slew); --starts deterministic starts (--seed);
         --start-from-nlp first solves the NLP (on --nodes) and starts from it.
         --switches 1 is the one-switch motion along the line to the target (STPP_1).
  nlp    the time-optimal direct method (free final time, --nodes intervals, Heun or RK4 scheme):
         sampled controls, no ramps.
  pure   concatenated pure surge/sway/heave/yaw/pitch/roll motions (the paper's baseline).

Constraints: --pool-box xmin xmax ymin ymax zmin zmax [m] bounds the position (z down: zmin >= 0 keeps
the centre below the surface, zmax above the floor), in the frame of --start/--target: relative to the
start when --start is omitted (the start is the origin), absolute pool coordinates when --start gives
the pool position. --max-attitude phi theta psi [rad] bounds |angles| (0 = free). Requests that cannot
be met (a target outside the box, a target roll/pitch the restoring moment makes impossible to hold at
rest with the torque box) are refused before solving, with the reason.

A failed solve exits with status 2, names the solver status and the best infeasibility, and writes no
plan. --schedule writes the 33 Hz on-board schedule (six DOF controls, eight thrusts, eight voltages).
--pareto sweeps --energy-weights and writes the time/energy front (--out gets the CSV, a PNG next to it).
"""


def register(sub):
    p = sub.add_parser(
        "plan",
        help="time-optimal plans: STPP_p, NLP, pure motions; schedules; time/energy front",
        description=_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--target",
        nargs=6,
        type=finite_float,
        required=True,
        metavar=("B1", "B2", "B3", "PHI", "THETA", "PSI"),
        help="target pose at rest: position [m] (z down) and Z-Y-X Euler angles [rad]",
    )
    p.add_argument(
        "--start", nargs=12, type=finite_float, metavar="X", help="start state (12 values; default rest at 0)"
    )
    p.add_argument(
        "--method", default="stpp", choices=("stpp", "nlp", "pure"), help="planning method (default stpp)"
    )
    p.add_argument(
        "--switches", type=whole(0, 12), default=4, help="STPP: number of switchings p (default 4)"
    )
    p.add_argument(
        "--ramp",
        type=number(0, 10, unit="s"),
        default=0.9,
        help="ramp at each change of control [s] (default 0.9)",
    )
    p.add_argument(
        "--nodes", type=whole(10, 100000), default=1000, help="NLP: grid intervals N (default 1000)"
    )
    p.add_argument("--scheme", default="heun", help="NLP: integration scheme, heun (default) or rk4")
    p.add_argument(
        "--starts",
        type=whole(1, 1000),
        default=None,
        help="number of starts (default: 8 for stpp, 1 for nlp)",
    )
    p.add_argument(
        "--seed", type=whole(0, SEED_MAX), default=0, help="seed of the perturbed starts (default 0)"
    )
    p.add_argument("--start-from-nlp", action="store_true", help="STPP: start from the NLP solution")
    p.add_argument(
        "--energy-weight",
        type=number(0, 1000),
        default=0.0,
        help="w in T + w * integral(sum of squared thrusts) [s/(N^2 s)] (default 0)",
    )
    p.add_argument(
        "--pareto", action="store_true", help="sweep --energy-weights and write the time/energy front"
    )
    p.add_argument(
        "--energy-weights",
        nargs="+",
        type=number(0, 1000),
        default=None,
        metavar="W",
        help="weights of the --pareto sweep (default 0 0.001 0.003 0.01 0.03 0.1)",
    )
    p.add_argument(
        "--pool-box",
        nargs=6,
        type=finite_float,
        default=None,
        metavar=("XMIN", "XMAX", "YMIN", "YMAX", "ZMIN", "ZMAX"),
        help="position box [m] (see above)",
    )
    p.add_argument(
        "--max-attitude",
        nargs=3,
        type=number(0, math.pi, unit="rad"),
        default=None,
        metavar=("PHI", "THETA", "PSI"),
        help="bounds on |phi|, |theta|, |psi| [rad]; 0 leaves an angle free",
    )
    p.add_argument("--max-iter", type=whole(1, 100000), default=None, help="IPOPT iteration limit per solve")
    p.add_argument(
        "--workers",
        type=whole(1, 64),
        default=None,
        help="STPP: processes solving the starts (default 2 where possible; the result does not depend on it)",
    )
    p.add_argument("--params", metavar="P.toml", help="vehicle parameters (default: packaged Table 2)")
    p.add_argument(
        "--out",
        metavar="plan.json",
        default=None,
        help="output file (default plan.json; pareto.csv with --pareto)",
    )
    p.add_argument("--schedule", metavar="sched.csv", help="also write the 33 Hz on-board schedule")
    p.add_argument("--json", action="store_true", help="print the plan (or the front) as JSON on stdout")
    p.set_defaults(func=run)


def _bounds(args):
    from odin_id.planning.constraints import pool_box_from_args, state_bounds

    box = pool_box_from_args(args.pool_box)
    att = None
    if args.max_attitude is not None:
        att = [None if v == 0 else v for v in args.max_attitude]
    if box is None and att is None:
        return None, None
    return state_bounds(box, att)


def run(args):
    import numpy as np

    from odin_id.params import load_params
    from odin_id.planning.methods import solve_plan
    from odin_id.planning.plan import plan_to_json, write_plan

    params = load_params(args.params)
    start = np.zeros(12) if args.start is None else np.array(args.start, float)
    target = np.concatenate([np.array(args.target, float), np.zeros(6)])
    lower, upper = _bounds(args)
    if args.switches < 0:
        raise ValueError(f"--switches must be >= 0, got {args.switches}")
    if args.ramp < 0:
        raise ValueError(f"--ramp must be >= 0 [s], got {args.ramp}")
    starts = args.starts if args.starts is not None else (8 if args.method == "stpp" else 1)
    if starts < 1:
        raise ValueError(f"--starts must be >= 1, got {starts}")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    opts = dict(
        switches=args.switches,
        ramp_s=args.ramp,
        starts=starts,
        seed=args.seed,
        nodes=args.nodes,
        scheme=args.scheme,
        state_lower=lower,
        state_upper=upper,
        energy_weight=args.energy_weight,
        progress=True,
        max_iter=args.max_iter,
        workers=args.workers,
    )
    if args.pareto:
        return _pareto(args, params, start, target, opts)
    if args.start_from_nlp:
        if args.method != "stpp":
            raise ValueError("--start-from-nlp applies to --method stpp only")
        nlp = solve_plan("nlp", params, start, target, **dict(opts, starts=1))
        if not nlp.success:
            raise RuntimeError(f"the NLP solve for the STPP start failed: {nlp.message}")
        opts["guess"] = nlp.plan
    res = solve_plan(args.method, params, start, target, **opts)
    if not res.success:
        raise RuntimeError(f"{args.method} failed ({res.status}): {res.message}; no plan written")
    out = args.out or "plan.json"
    write_plan(res.plan, out)
    if args.schedule:
        from odin_id.planning.schedule import plan_schedule
        from odin_id.runs import write_csv

        write_csv(plan_schedule(res.plan, params), args.schedule)
    if args.json:
        print(plan_to_json(res.plan))
        return 0
    plan = res.plan
    print(f"{res.message}")
    print(
        f"final time {plan.final_time_s:.4f} s, {len(plan.arcs) or len(plan.samples['t_s'])} "
        f"{'arcs' if plan.arcs else 'samples'}, ramp {plan.ramp_s} s, wall {res.wall_s:.2f} s"
    )
    for k, a in enumerate(plan.arcs):
        print(
            f"  arc {k + 1}: {a.duration_s:8.4f} s  u = [" + ", ".join(f"{v: .3f}" for v in a.control) + "]"
        )
    chk = plan.check
    if chk:
        print(f"DOP853 check: final-state error {chk.get('final_state_error', float('nan')):.3g}")
    print(f"plan written to {out}" + (f", schedule to {args.schedule}" if args.schedule else ""))
    return 0


def _pareto(args, params, start, target, opts):
    from odin_id.fileio import save_figure
    from odin_id.planning.energy import DEFAULT_WEIGHTS, front_figure, pareto_front
    from odin_id.runs import write_csv

    weights = args.energy_weights or DEFAULT_WEIGHTS
    opts = {k: v for k, v in opts.items() if k not in ("energy_weight", "progress")}
    front = pareto_front(params, start, target, weights=weights, method=args.method, progress=True, **opts)
    if not front["success"].any():
        raise RuntimeError(
            f"no solve of the sweep succeeded ({', '.join(sorted(set(front['status'])))}); nothing written"
        )
    out = args.out or "pareto.csv"
    write_csv(front, out)
    png = Path(out).with_suffix(".png")
    save_figure(front_figure(front), png, dpi=120)
    if args.json:
        print(json.dumps(front.to_dict(orient="records")))
        return 0
    print(front.to_string(index=False, float_format=lambda v: f"{v:.5g}"))
    print(f"front written to {out} and {png}", file=sys.stdout)
    return 0
