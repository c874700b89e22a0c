"""`odin compare`: a run folder's plan vs its measured run -> RUN/derived/compare/.

The standard call::

    cmp, paths = compare_run_folder("runs/r1", params_path="runs/ex/derived/fit/params.toml")
    paths["metrics"]                             # RUN/derived/compare/metrics.json

Reads the plan, the measured state (derived/state.csv from `odin fuse`, or truth.csv of a synthetic
run), thrusters.csv and the parameters; the comparison itself is :func:`odin_id.comparison.compare_run`.
Writes metrics.json and channels.png, controls.png, path.png (:func:`odin_id.comparison.comparison_figures`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from odin_id.comparison import MEASURED_COLUMNS, compare_run, comparison_figures
from odin_id.fileio import atomic_write_text, save_figure
from odin_id.params import load_params
from odin_id.planning.plan import read_plan
from odin_id.runs import derived_dir, read_experiment, read_log_csv, read_thrusters, read_truth

__all__ = ["compare_run_folder", "write_comparison_figures"]


def write_comparison_figures(cmp, out_dir, pool_size_m=(25.0, 16.0)):
    """Write the comparison figures (PNG) into `out_dir`; returns {name: path}.

    channels.png, controls.png and path.png: see :func:`odin_id.comparison.comparison_figures`.
    """
    out_dir = Path(out_dir)
    paths = {}
    for name, fig in comparison_figures(cmp, pool_size_m=pool_size_m).items():
        paths[name] = out_dir / f"{name}.png"
        save_figure(fig, paths[name], format="png", dpi=90)
    return paths


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def compare_run_folder(
    run_dir, params_path=None, plan_path=None, measured="fused", plan_start_s=None, table2=None
):
    """`odin compare`: compare a run folder's plan with its measured run; write derived/compare/.

    Parameters
    ----------
    run_dir : str or Path
        The run folder (docs/formats.md).
    params_path : str or Path, optional
        Parameters for the prediction; default RUN/derived/fit/params.toml when it exists, else the
        run's own parameter file, else Table 2.
    plan_path : str or Path, optional
        Default: the plan named in experiment.toml, else RUN/plan.json.
    measured : {"fused", "truth"}, default "fused"
        The measured state: RUN/derived/state.csv (from `odin fuse`) or truth.csv (synthetic runs).
    plan_start_s : float, optional
        Vehicle-clock time of the plan start; default ``[run] plan_start_s`` of experiment.toml, else
        the first change of the commanded voltages.
    table2 : VehicleParams, optional
        Reference model for the second prediction (default: packaged Table 2).

    Returns
    -------
    (Comparison, dict of output paths)
    """
    run = read_experiment(run_dir)
    plan_file = Path(plan_path) if plan_path else (run.plan_path or run.run_dir / "plan.json")
    if not Path(plan_file).exists():
        raise ValueError(
            f"run {str(run.run_dir)!r} has no plan (no plan.json and none named in experiment.toml); "
            "give one with --plan"
        )
    plan = read_plan(plan_file)
    if measured == "fused":
        state = run.run_dir / "derived" / "state.csv"
        if not state.exists():
            raise ValueError(
                f"{state} not found: run `odin fuse {run.run_dir}` first (or use --measured truth)"
            )
        meas = read_log_csv(state, ("t_s",) + MEASURED_COLUMNS)
    elif measured == "truth":
        meas = read_truth(run)
    else:
        raise ValueError(f"unknown measured source {measured!r}; choose 'fused' or 'truth'")
    if params_path is None:
        fit = run.run_dir / "derived" / "fit" / "params.toml"
        params_path = fit if fit.exists() else run.params_path
    params = load_params(params_path)
    thr = read_thrusters(run)
    if plan_start_s is None:
        plan_start_s = run.plan_start_s
    cmp = compare_run(
        plan,
        meas,
        params,
        thrusters=thr,
        t0_vehicle_s=plan_start_s,
        table2=table2 if table2 is not None else load_params(),
    )
    out = derived_dir(run) / "compare"
    pool = (run.pool.length_m, run.pool.width_m) if run.pool else (25.0, 16.0)
    paths = write_comparison_figures(cmp, out, pool_size_m=pool)
    doc = {
        "run": str(run.run_dir),
        "plan": str(plan_file),
        "measured": measured,
        "params": {"path": str(params_path) if params_path else "table2", "sha256": params.sha256},
        "plan_start_vehicle_s": cmp.t0_vehicle_s,
        "final_time_s": plan.final_time_s,
        "channels": {k: v for k, v in cmp.metrics.items() if k != "prediction_rmse"},
        "prediction_rmse": cmp.metrics.get("prediction_rmse", {}),
        "figures": {k: str(v) for k, v in paths.items()},
    }
    paths["metrics"] = out / "metrics.json"
    atomic_write_text(paths["metrics"], json.dumps(doc, indent=2, default=_json_default) + "\n")
    return cmp, paths
