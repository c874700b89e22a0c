"""`odin report RUN_DIR`: one self-contained HTML page of everything the stages wrote for a run."""

from __future__ import annotations

from pathlib import Path


def register(sub):
    p = sub.add_parser(
        "report",
        help="write one self-contained HTML report of a run (figures embedded)",
        description="Collect what the stages wrote into RUN/derived/ (calibration residuals and tracking quality "
        "from track.json, fusion diagnostics, fitted parameters with intervals, plan vs measured, "
        "replan) into one HTML page with embedded figures; stages that have not run are listed as "
        "such. Writes RUN/derived/report.html (or --out).",
    )
    p.add_argument("run", metavar="RUN_DIR", help="run folder")
    p.add_argument(
        "--fit",
        metavar="FIT_DIR",
        help="show this fit folder (default RUN/derived/fit), e.g. the fit made from an excitation run",
    )
    p.add_argument("--out", metavar="report.html", help="output file (default RUN/derived/report.html)")
    p.set_defaults(func=run)


def run(args):
    from odin_id.runs import derived_dir, read_experiment
    from odin_id.stages.report import build_run_report

    exp = read_experiment(args.run)
    if args.fit is not None and not (Path(args.fit) / "report.json").is_file():
        raise ValueError(
            f"--fit {args.fit}: no fit there (expected a folder with report.json, written by `odin fit`)"
        )
    out = Path(args.out) if args.out else derived_dir(exp) / "report.html"
    page = build_run_report(exp.run_dir, fit_dir=args.fit).write(out)
    print(f"report written to {page}")
    return 0
