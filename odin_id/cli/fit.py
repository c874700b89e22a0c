"""`odin fit RUN_DIR [RUN_DIR ...]`: refit drag, CB and thruster maps from fused runs."""

from __future__ import annotations

from odin_id.cli._args import number


def register(sub):
    from odin_id.identification.layout import PARAM_GROUPS

    p = sub.add_parser(
        "fit",
        help="refit drag, centre of buoyancy and thruster maps from fused runs",
        description="Identify the ODIN model from one or more fused runs (run `odin fuse` first): stage 1 "
        "equation error (weighted linear least squares, a unique start), stage 2 multiple-shooting "
        "output error against the measurements (video, depth, IMU). Writes "
        "FIRST_RUN/derived/fit/params.toml (with a [fit] section), report.json (value, standard "
        "error, 95 %% interval, Cramer-Rao bound and identifiability of every parameter, correlations "
        "above 0.9) and PNG plots. Masses, inertias and added inertias stay fixed "
        "(docs/identification.md).",
    )
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="fused run folders")
    p.add_argument("--holdout", metavar="RUN_DIR", help="fused run for the prediction check (not fitted)")
    p.add_argument("--params", metavar="P.toml", help="starting/fixed parameters (default: packaged Table 2)")
    p.add_argument(
        "--fix",
        action="append",
        default=[],
        metavar="GROUP",
        help=f"keep a parameter group fixed (repeatable): {', '.join(PARAM_GROUPS)}",
    )
    p.add_argument(
        "--free",
        action="append",
        default=[],
        metavar="GROUP",
        help="fit only these groups (repeatable; default: all)",
    )
    p.add_argument(
        "--window",
        type=number(2, 600, unit="s"),
        default=None,
        metavar="S",
        help="multiple-shooting window [s] (default 15, reached by continuation from 5 s windows)",
    )
    p.add_argument(
        "--holdout-window",
        type=number(3, 3600, unit="s"),
        default=None,
        metavar="S",
        help="hold-out prediction window [s] (default 30; the first 2 s of each window fix its "
        "initial state and are not scored)",
    )
    p.add_argument(
        "--thruster-knots",
        metavar="SPEC",
        type=_knot_spec,
        default=None,
        help="knots of the thruster maps: `auto` (where the runs have commands), a list "
        '("-4,-2,-0.5,0.5,2,4"; the innermost pair are the dead band\'s edges) or per thruster '
        '("h=auto;v1=-4,-2,-0.5,0.5,2,4"); the dead bands are then fitted too (default: the params '
        "file's knots and dead bands)",
    )
    p.add_argument(
        "--thruster-lag",
        metavar="auto|none|SECONDS",
        type=_lag_spec,
        default="auto",
        help="first-order thrust lag of each thruster: `auto` fits one time constant per thruster (a "
        "profile of the equation-error cost), `none` keeps the params file's `lag_s` (none without the "
        "key), a number [s] sets it for every fitted thruster (default: auto)",
    )
    p.add_argument(
        "--covariance",
        choices=("larger", "model", "robust"),
        default="larger",
        help="standard errors of the intervals: per parameter the larger of the model-based and the "
        "mismatch-robust (sandwich) one (default), or either; report.json has both",
    )
    p.add_argument("--out", metavar="DIR", help="output folder (default FIRST_RUN/derived/fit)")
    p.set_defaults(func=run)


def _lag_spec(text):
    """argparse type of --thruster-lag: auto, none or a time constant >= 0 [s]."""
    import argparse
    import math

    if text in ("auto", "none"):
        return text
    try:
        tau = float(text)
    except ValueError:
        tau = math.nan
    if not (math.isfinite(tau) and tau >= 0):
        raise argparse.ArgumentTypeError(f"expected auto, none or a time constant >= 0 [s], got {text!r}")
    return text


def _knot_spec(text):
    """argparse type of --thruster-knots: the spec's syntax checked when the command line is parsed."""
    import argparse

    from odin_id.identification.layout import thruster_knots
    from odin_id.params import load_params

    try:
        thruster_knots(text, load_params(), [])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--thruster-knots").lstrip(": ")) from None
    return text


def run(args):
    from pathlib import Path

    from odin_id.identification import DEFAULT_WINDOW_S, HOLDOUT_HORIZON_S
    from odin_id.params import load_params
    from odin_id.stages.fit import fit_runs, write_fit_outputs

    params = load_params(args.params)
    res, report = fit_runs(
        args.runs,
        params,
        holdout=args.holdout,
        free=args.free or None,
        fix=args.fix,
        window_s=args.window or DEFAULT_WINDOW_S,
        progress=True,
        holdout_horizon_s=args.holdout_window or HOLDOUT_HORIZON_S,
        thruster_knots=args.thruster_knots,
        thruster_lag=args.thruster_lag,
        covariance=args.covariance,
    )
    out = Path(args.out) if args.out else Path(args.runs[0]) / "derived" / "fit"
    write_fit_outputs(res, report, out)
    from odin_id.stage_warnings import print_warnings

    print_warnings(report["warnings"], "odin fit")
    tab = res.table
    print(
        f"refit from {len(args.runs)} run(s), {res.iterations} iterations -> {out}/params.toml, report.json"
    )
    for r in tab.itertuples():
        if r.identifiability == "fixed" and not r.note:
            continue
        se = f"+- {r.se:.3g}" if r.se == r.se else ""
        print(
            f"  {r.name:18s} {r.value: .5g} {se:12s} [{r.unit}] {r.identifiability}"
            + (f"  ({r.note})" if r.note else "")
        )
    for name, b in (report.get("lag_s") or {}).items():
        se = f"+- {b['se']:.2g} s" if "se" in b else ""
        how = "" if b["determined"] else " (not told from no lag by the runs)"
        print(f"  lag {name:14s} {b['value']: .3g} s {se}{how}")
    for name, w in res.windows.items():
        if w.get("left_out") or w.get("diverged"):
            print(
                f"  run {name}: {w['left_out']} of {w['total']} windows left out of the fit "
                f"({w.get('diverged', 0)} because the simulation diverged)"
            )
            if w["left_out"] > w["total"] / 2:
                print(
                    f"  WARNING: most windows of run {name} were left out: the fused state is probably wrong "
                    "(check derived/fusion.json: yaw bias, heading scatter, rejections)"
                )
    unc = report.get("uncertainty") or {}
    if unc.get("robust_over_model_median") is not None:
        print(
            f"  standard errors ({unc['covariance_used']}): the robust one is above the model-based one for "
            f"{len(unc['robust_above_model'])} parameters (robust / model: median "
            f"{unc['robust_over_model_median']:.2f}, max {unc['robust_over_model_max']:.2f})"
        )
    if res.correlations:
        print(f"  {len(res.correlations)} parameter pairs correlated above 0.9 (see report.json)")
    if "holdout" in report:
        ho = report["holdout"]
        print(
            f"  held-out {args.holdout}: open-loop predictions over {ho['horizon_s']:g} s windows "
            f"(first {ho['observe_s']:g} s observed, {ho['scored_s']:.0f} s scored), position RMSE:"
        )
        for key, what in (
            ("position_rmse_fused_m", "vs fused position"),
            ("position_rmse_m", "vs track"),
            ("position_rmse_vs_truth_m", "vs truth"),
        ):
            if key in ho:
                h = ho[key]
                print(
                    f"    {what:18s} start {100 * h['start']:.2f} cm, refit {100 * h['refit']:.2f} cm "
                    f"(refit / start {h['refit_over_start']:.2f})"
                )
        d = report["holdout"].get("diverged_windows", {})
        if d.get("start") or d.get("refit"):
            print(
                f"  held-out windows not scored (simulation diverged): start {d['start']}, refit {d['refit']} "
                f"of {report['holdout']['windows']}"
            )
    return 0
