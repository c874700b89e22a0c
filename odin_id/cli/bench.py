"""`odin bench table1|stpp`: the planners' benchmarks (the paper's Table 1 side by side; STPP speed)."""

from __future__ import annotations

import argparse

from odin_id.cli._args import finite_float, whole


def register(sub):
    p = sub.add_parser(
        "bench",
        help="benchmarks: Table 1 of the paper side by side, STPP speed",
        description="Run a benchmark and print its figures. `table1`: NLP (N nodes, Heun) and "
        "STPP_2..4 for a list of targets, the paper's values where known, wall "
        "times, and the paper's pool runs with 0.9 s ramps. `stpp`: wall/CPU time of "
        "an 8-start STPP_4 (cold, then with the NLP already built). Timings depend "
        "on the machine's load.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("which", choices=("table1", "stpp"), help="benchmark to run")
    p.add_argument("--starts", type=whole(1, 1000), default=8, help="STPP starts (default 8)")
    p.add_argument("--nodes", type=whole(10, 100000), default=1000, help="NLP grid intervals (default 1000)")
    p.add_argument(
        "--switches",
        nargs="+",
        type=whole(0, 12),
        default=[2, 3, 4],
        help="table1: STPP switchings (default 2 3 4)",
    )
    p.add_argument(
        "--targets",
        nargs="+",
        type=finite_float,
        default=None,
        metavar="V",
        help="table1: targets as groups of 6 numbers (b1 b2 b3 phi theta psi ...)",
    )
    p.add_argument("--no-nlp", action="store_true", help="table1: skip the NLP solves")
    p.add_argument("--csv", metavar="out.csv", help="table1: also write the table as CSV")
    p.set_defaults(func=run)


def run(args):
    from odin_id.planning.bench import TABLE1_TARGETS, format_table1, stpp_speed, table1

    if args.which == "stpp":
        for k, r in enumerate(stpp_speed(starts=args.starts)):
            print(
                f"STPP_4, {args.starts} starts, {r['workers']} workers, {'cold' if k == 0 else 'warm'}: "
                f"{r['wall_s']:.2f} s wall, {r['cpu_s']:.2f} s CPU (workers included), T = {r['final_time_s']:.4f} s, {r['converged']} converged, "
                f"check {r['check_error']:.1e}"
            )
        return 0
    targets = TABLE1_TARGETS
    if args.targets is not None:
        if len(args.targets) % 6:
            raise ValueError(f"--targets needs groups of 6 numbers, got {len(args.targets)}")
        targets = tuple(tuple(args.targets[i : i + 6]) for i in range(0, len(args.targets), 6))
    df = table1(
        targets=targets,
        switches=tuple(args.switches),
        starts=args.starts,
        nodes=args.nodes,
        nlp=not args.no_nlp,
        progress=True,
    )
    print(format_table1(df))
    if args.csv:
        from odin_id.runs import write_csv

        write_csv(df, args.csv)
    return 0
