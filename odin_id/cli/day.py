"""`odin day DAY_DIR`: every stage of every run of a pool day, as one Dask task graph, incremental."""

from __future__ import annotations

import sys

from odin_id.cli._args import whole


def register(sub):
    from odin_id.stages.day import DAY_STAGES

    p = sub.add_parser(
        "day",
        help="run every stage of every run below DAY_DIR on Dask, redoing only what changed",
        description="Every folder below DAY_DIR with an experiment.toml is a run ([run] kind = "
        '"excitation" or "plan"; without it a run with a plan is a plan run). Tracks and fuses every '
        "run, fits each excitation run alone (RUN/derived/fit) and all of them jointly "
        "(DAY_DIR/derived/fit, holding out the first plan run), replans and compares each plan run with "
        "the joint fit, writes each run's report and the day report (DAY_DIR/derived/day.html, day.csv). "
        "The stages run as Dask tasks on a local cluster (one process per core) or on the cluster at "
        "--scheduler, whose workers must see DAY_DIR at the same path. A stage whose outputs' manifest "
        "records the inputs and options it would use now is not run again. A failing run stops only its "
        "own chain; the summary lists it and the exit status is 1 (docs/day.md).",
    )
    p.add_argument("day_dir", metavar="DAY_DIR", help="folder holding the day's run folders")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="address of a running Dask scheduler (tcp://HOST:8786); default: a local cluster",
    )
    p.add_argument(
        "--workers",
        type=whole(1, 512),
        metavar="N",
        help="worker processes of the local cluster (default: one per core)",
    )
    p.add_argument(
        "--force",
        action="append",
        default=[],
        choices=DAY_STAGES,
        metavar="STAGE",
        help=f"run this stage for every run even if its outputs are current (repeatable): {', '.join(DAY_STAGES)}",
    )
    p.add_argument("--only", nargs="+", metavar="RUN", help="only these runs (folder names)")
    p.add_argument(
        "--monte-carlo",
        type=whole(1, 100000),
        metavar="N",
        help="also simulate each replanned schedule on N parameter sets drawn from the joint fit",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args):
    from odin_id.stages.day import run_day

    res = run_day(
        args.day_dir,
        scheduler=args.scheduler,
        workers=args.workers,
        force=args.force,
        only=args.only,
        monte_carlo=args.monte_carlo,
        progress=not args.quiet,
    )
    counts = {}
    for t in res.tasks:
        counts.setdefault(t.stage, {}).setdefault(t.status, 0)
        counts[t.stage][t.status] += 1
    print(f"day {args.day_dir}: {len(res.runs)} run(s)")
    for stage, c in counts.items():
        print(f"  {stage:10s} " + ", ".join(f"{n} {s}" for s, n in sorted(c.items())))
    if res.day_report is not None:
        print(f"day report: {res.day_report[0]}, {res.day_report[1]}")
    if res.failures:
        print(f"{len(res.failures)} run(s) failed:", file=sys.stderr)
        for name, err in res.failures.items():
            print(f"  {name}: {err}", file=sys.stderr)
        return 1
    return 0
