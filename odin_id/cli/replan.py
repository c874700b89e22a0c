"""`odin replan RUN_DIR`: plan the run's target again with the refit parameters (+ 33 Hz schedule)."""

from __future__ import annotations


def register(sub):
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
    p.add_argument("--switches", type=int, metavar="p", help="STPP switchings (default: the original plan's)")
    p.add_argument(
        "--ramp",
        type=float,
        metavar="S",
        help="ramp at each change of control [s] (default: the original plan's)",
    )
    p.add_argument("--starts", type=int, default=8, help="multi-start count (default 8)")
    p.add_argument("--seed", type=int, default=0, help="multi-start seed (default 0)")
    p.add_argument("--nodes", type=int, default=1000, help="NLP nodes (default 1000)")
    p.set_defaults(func=run)


def run(args):
    from odin_id.comparison import describe_miss
    from odin_id.stage_warnings import print_warnings
    from odin_id.stages.replan import replan_run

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
    return 0
