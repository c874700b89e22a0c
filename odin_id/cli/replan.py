"""`odin replan RUN_DIR`: plan the run's target again with the refit parameters (+ 33 Hz schedule)."""

from __future__ import annotations

import numpy as np


def register(sub):
    from odin_id.cli._args import SEED_MAX, number, whole

    p = sub.add_parser(
        "replan",
        help="plan the same target with the run's refit parameters (plan.json + 33 Hz schedule)",
        description="Plan the run's start -> target again on the refit model (RUN/derived/fit/params.toml from "
        "`odin fit`, or --params), with the original plan's method, switchings and ramp unless "
        "given. Reports the new plan's time against the original, and how the original plan would "
        "end on the refit model. Writes RUN/derived/replan/plan.json, schedule.csv (33 Hz: six DOF "
        "controls, thrusts and thruster voltages), replan.json and plans.png (old against new plan).",
    )
    p.add_argument("run", metavar="RUN_DIR", help="run folder with a plan")
    p.add_argument(
        "--params", metavar="P.toml", help="refit parameters (default: RUN/derived/fit/params.toml)"
    )
    p.add_argument("--method", help="planning method: stpp, pure or nlp (default: the original plan's)")
    p.add_argument(
        "--switches", type=whole(0, 12), metavar="p", help="STPP switchings (default: the original plan's)"
    )
    p.add_argument(
        "--ramp",
        type=number(0.0, 10.0, unit="s"),
        metavar="S",
        help="ramp at each change of control [s] (default: the original plan's)",
    )
    p.add_argument("--starts", type=whole(1, 1000), default=8, help="multi-start count (default 8)")
    p.add_argument(
        "--seed",
        type=whole(0, SEED_MAX),
        default=0,
        help="seed of the multi-start and of the Monte Carlo draws (default 0)",
    )
    p.add_argument("--nodes", type=whole(10, 100000), default=1000, help="NLP nodes (default 1000)")
    p.add_argument(
        "--monte-carlo",
        type=whole(1, 100000),
        metavar="N",
        help="also simulate the new 33 Hz schedule on N parameter sets drawn from the fit's covariance, "
        "and the multi-start's other local optima, ranked by expected miss and time "
        "(RUN/derived/replan/montecarlo.json and montecarlo.png)",
    )
    p.add_argument(
        "--radius",
        type=number(0.0, 100.0, low_open=True, unit="m"),
        default=0.25,
        metavar="R",
        help="radius [m] of the Monte Carlo's P(end within R of the target) (default 0.25)",
    )
    p.set_defaults(func=run)


def run(args):
    from odin_id.comparison import describe_miss
    from odin_id.stage_warnings import print_warnings
    from odin_id.stages.replan import replan_run

    if args.monte_carlo is not None and args.monte_carlo < 2:
        raise ValueError(f"--monte-carlo must be at least 2 parameter sets, got {args.monte_carlo}")
    if not args.radius > 0:
        raise ValueError(f"--radius must be > 0 [m], got {args.radius}")
    res = replan_run(
        args.run,
        params_path=args.params,
        method=args.method,
        switches=args.switches,
        ramp_s=args.ramp,
        starts=args.starts,
        seed=args.seed,
        nodes=args.nodes,
        progress=True,
        alternatives=args.monte_carlo is not None,
    )
    print(
        f"original plan: {res.original_time_s:.2f} s; on the refit model it misses the target by "
        f"{describe_miss(res.original_miss)}"
    )
    if not res.success:
        raise RuntimeError(res.message)
    print(
        f"new plan ({res.method}, {res.switches} switchings): {res.new_time_s:.2f} s "
        f"({res.new_time_s - res.original_time_s:+.2f} s); on the refit model it misses by "
        f"{describe_miss(res.new_miss)}; solved in {res.wall_s:.1f} s"
    )
    print_warnings(res.warnings, "odin replan")
    print(f"written {res.plan_path}, {res.schedule_path}, {res.summary_path}, {res.figure_path}")
    if args.monte_carlo is not None:
        from odin_id.stages.replan import montecarlo_run

        mc = montecarlo_run(args.run, args.monte_carlo, seed=args.seed, radius_m=args.radius)
        print_montecarlo(mc.summary)
        print(f"written {mc.summary_path}, {mc.figure_path}")
    return 0


def print_montecarlo(s):
    """The Monte Carlo's arrival distribution and the ranking of the candidate plans, on stdout."""
    a = s["arrival"]
    el = a["xy"]["ellipse_95"]
    cov = "full covariance" if s["covariance_kind"] == "full" else "standard errors only (diagonal)"
    print(
        f"Monte Carlo: {a['draws'] - a['failed']} of {s['draws']} parameter sets (seed {s['seed']}) from the "
        f"fit's {cov}, {len(s['parameters'])} parameters"
    )
    print(
        f"  95 % ellipse in x-y: semi-axes {100 * el['semi_major_m']:.1f} x {100 * el['semi_minor_m']:.1f} cm, "
        f"major axis at {el['orientation_deg']:.0f} deg, centre off the target by "
        f"({100 * a['xy']['mean_error_m'][0]:+.1f}, {100 * a['xy']['mean_error_m'][1]:+.1f}) cm"
    )
    d, y = a["depth_m"], a["yaw_rad"]
    print(
        f"  depth error sd {100 * d['sd']:.1f} cm (95 %: {100 * d['range_95'][0]:+.1f} .. "
        f"{100 * d['range_95'][1]:+.1f} cm); yaw error sd {np.degrees(y['sd']):.2f} deg (95 %: "
        f"{np.degrees(y['range_95'][0]):+.2f} .. {np.degrees(y['range_95'][1]):+.2f} deg)"
    )
    print(
        f"  P(end within {s['radius_m']:g} m of the target) = {a['p_within']:.3f} +- {a['p_within_se']:.3f}"
    )
    print("  plans, most robust first:   time [s]  expected miss [m]  P(within)  Pareto")
    for r in s["plans"]:
        print(
            f"  {r['rank_by_miss']}. {r['plan']:<24} {r['time_s']:8.2f}  {r['expected_miss_m']:17.3f}  "
            f"{r['p_within']:9.3f}  {'yes' if r['pareto'] else 'no'}"
            + ("  <- recommended" if r.get("recommended") else "")
        )
    if s.get("recommended") and len(s["plans"]) > 1:
        print(
            f"  recommended: {s['recommended']} (the fastest plan whose expected miss is within 2 paired "
            "standard errors of the most robust one's)"
        )
