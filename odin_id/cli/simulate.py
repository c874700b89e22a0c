"""`odin simulate PLAN.json`: integrate a plan from its start state with the foundation simulator."""

from __future__ import annotations

import json


def register(sub):
    p = sub.add_parser(
        "simulate",
        help="integrate a plan (plan.json) and print the final state",
        description="Integrate the ODIN model (DOP853, rtol 1e-10, atol 1e-12) driven by a plan's controls "
        "(arcs with ramps, or samples) from the plan's start state.",
    )
    p.add_argument("plan", metavar="PLAN.json", help="plan file (format odin-plan/1)")
    p.add_argument("--params", metavar="P.toml", help="vehicle parameters (default: packaged Table 2)")
    p.add_argument("--out", metavar="traj.csv", help="write the trajectory at 100 Hz (truth.csv columns)")
    p.add_argument("--method", default="DOP853", help="integrator: DOP853 (default), RK45, Radau, cvodes")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args):
    from odin_id.model import STATE_NAMES
    from odin_id.params import load_params
    from odin_id.planning.plan import read_plan
    from odin_id.runs import write_trajectory_csv
    from odin_id.simulation import simulate

    params = load_params(args.params)
    plan = read_plan(args.plan, params)
    from odin_id.stage_warnings import print_warnings

    print_warnings(plan.warnings, "odin simulate")
    res = simulate(plan.control_signal(), params, x0=plan.start, method=args.method)
    if args.out:
        write_trajectory_csv(res.t, res.x, args.out)
    out = {"final_state": [float(v) for v in res.x_final], "t_final_s": float(res.t[-1])}
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"plan {args.plan}: {plan.method}, {len(plan.arcs) or 'sampled'} arcs, ramp {plan.ramp_s} s, "
        f"params {params.name} ({params.sha256[:12]})"
    )
    print(f"t_final = {out['t_final_s']:.4f} s")
    for name, v, tgt in zip(STATE_NAMES, res.x_final, plan.target):
        print(f"  {name:7s} {v: .6f}   (target {tgt: .6f})")
    if args.out:
        print(f"trajectory written to {args.out}")
    return 0
