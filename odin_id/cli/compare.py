"""`odin compare RUN_DIR`: prescribed vs measured (fused) run, with model predictions; derived/compare/."""

from __future__ import annotations


def register(sub):
    from odin_id.cli._args import finite_float

    p = sub.add_parser(
        "compare",
        help="compare the prescribed plan with the measured run (metrics + figures)",
        description="Align the run's plan with the measured (fused) state history by start position and start "
        "yaw, report per channel (b1, b2, b3, phi, theta, psi) the RMSE, maximum deviation, "
        "deviation at the end and time to reach the target, and predict the run from the logged "
        "thruster commands with the refit model and with Table 2. Writes "
        "RUN/derived/compare/metrics.json, series.csv and channels.png, controls.png, path.png. A recording "
        "that ends before the plan is compared over the overlap (with a warning).",
    )
    p.add_argument("run", metavar="RUN_DIR", help="run folder (experiment.toml, logs, plan.json)")
    p.add_argument(
        "--params",
        metavar="P.toml",
        help="parameters for the prediction (default: RUN/derived/fit/params.toml if present)",
    )
    p.add_argument("--plan", metavar="PLAN.json", help="the prescribed plan (default: the run's plan)")
    p.add_argument(
        "--measured",
        choices=("fused", "truth"),
        default="fused",
        help="measured state: derived/state.csv from `odin fuse` (default) or truth.csv",
    )
    p.add_argument(
        "--plan-start",
        type=finite_float,
        metavar="S",
        help="vehicle-clock time of the plan start (default: from experiment.toml or the first "
        "thruster command)",
    )
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.set_defaults(func=run)


def run(args):
    from odin_id.comparison import describe_following
    from odin_id.stage_warnings import print_warnings
    from odin_id.stages.compare import compare_run_folder

    cmp, paths = compare_run_folder(
        args.run,
        params_path=args.params,
        plan_path=args.plan,
        measured=args.measured,
        plan_start_s=args.plan_start,
    )
    if args.json:
        print(paths["metrics"].read_text().strip())
        print_warnings(cmp.warnings, "odin compare")
        return 0
    print(f"plan start at vehicle time {cmp.t0_vehicle_s:.3f} s, compared over {cmp.t[-1]:.2f} s")
    print("did the vehicle follow the plan?")
    for line in describe_following(cmp.metrics["following"]):
        print(f"  {line}")
    print(f"{'channel':8s} {'RMSE':>10s} {'max':>10s} {'end':>10s} {'t_target':>9s}")
    for ch, m in cmp.metrics["measured"].items():
        scale, unit = (1.0, "m") if m["unit"] == "m" else (57.29577951308232, "deg")
        reach = "never" if m["time_to_target_s"] is None else f"{m['time_to_target_s']:.1f} s"
        print(
            f"{ch:8s} {m['rmse'] * scale:8.4f} {unit:3s}{m['max_abs'] * scale:8.4f}   {m['end'] * scale:8.4f}   "
            f"{reach:>9s}"
        )
    for name, v in cmp.metrics.get("prediction_rmse", {}).items():
        label = {"refit": "predicted (refit)", "table2": "predicted (Table 2)"}.get(name, name)
        print(f"position RMSE against the measurement from the logged commands, {label}: {v:.4f} m")
    print_warnings(cmp.warnings, "odin compare")
    print(
        f"written: {paths['metrics']} and {', '.join(str(p.name) for k, p in paths.items() if k != 'metrics')}"
    )
    return 0
