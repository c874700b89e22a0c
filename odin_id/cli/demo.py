"""`odin demo [OUT_DIR]`: the whole pool-day loop on the packaged example."""

from __future__ import annotations

import sys


def register(sub):
    from odin_id.cli._args import whole

    p = sub.add_parser(
        "demo",
        help="run the whole loop on the packaged example (synth, track, fuse, fit, replan, compare, "
        "FMU, report)",
        description="On the packaged example (no network, no arguments needed): generate or reuse the example "
        "plan run and excitation run, track the vehicle in their videos, fuse video + depth + IMU, "
        "refit the model on the excitation run (the plan run held out), replan the plan's target "
        "with the refit model, compare prescribed vs measured vs predicted, export and check the "
        "refit model as an FMU, and write one HTML report. Everything goes under OUT_DIR; the "
        "packaged files are never modified. Prints a summary table and the report's path.",
    )
    p.add_argument(
        "out_dir",
        nargs="?",
        default="odin-demo",
        metavar="OUT_DIR",
        help="output folder (default ./odin-demo); the example runs are cached in OUT_DIR/runs",
    )
    p.add_argument(
        "--starts", type=whole(1, 1000), default=8, help="multi-starts of the replanning (default 8)"
    )
    p.add_argument("--quiet", action="store_true", help="no stage lines or progress bars")
    p.set_defaults(func=run)


def run(args):
    from odin_id.stages.demo import run_demo

    s = run_demo(args.out_dir, progress=not args.quiet, starts=args.starts)
    w = max(len(r["quantity"]) for r in s.rows)
    v = max(len(r["value"]) for r in s.rows)
    print(f"{'quantity':{w}s}  {'value':{v}s}  note")
    for r in s.rows:
        print(f"{r['quantity']:{w}s}  {r['value']:{v}s}  {r['note']}")
    print(
        "stage times: "
        + ", ".join(f"{k} {t:.0f} s" for k, t in s.stage_s.items())
        + f" (total {sum(s.stage_s.values()):.0f} s)"
    )
    print(f"report: {s.report}")
    for w in s.warnings:  # every stage's, as the report's box shows them
        print(f"odin demo: warning [{w['code']}] ({w['stage']}): {w['message']}", file=sys.stderr)
    return 0
