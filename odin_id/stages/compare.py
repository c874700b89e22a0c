"""`odin compare`: a run folder's plan vs its measured run -> RUN/derived/compare/.

The standard call::

    cmp, paths = compare_run_folder("runs/r1", params_path="runs/ex/derived/fit/params.toml")
    paths["metrics"]                             # RUN/derived/compare/metrics.json

Reads the plan, the measured state (derived/state.csv from `odin fuse`, or truth.csv of a synthetic
run), thrusters.csv and the parameters; the comparison itself is :func:`odin_id.comparison.compare_run`.
Writes (:func:`write_compare_outputs`) metrics.json (the headline "following" numbers, per-channel
metrics, prediction RMSE, warnings), series.csv (every curve against time, plan frame and pool frame: what
the report's interactive figures draw) and channels.png, controls.png, path.png
(:func:`odin_id.comparison.comparison_figures`).

"prescribed" is the plan's controls on the model the plan was made for: the parameter file named in
plan.json's ``params`` when it exists and its sha256 matches, else the packaged Table 2 set.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from odin_id.comparison import CHANNELS, MEASURED_COLUMNS, compare_run, comparison_figures
from odin_id.fileio import atomic_write_text, save_figure
from odin_id.params import load_params
from odin_id.planning.plan import check_plan_controls, read_plan
from odin_id.runs import (
    derived_dir,
    read_experiment,
    read_log_csv,
    read_thrusters,
    read_truth,
    voltage_range_warnings,
    write_csv,
)
from odin_id.stage_outputs import manifest_path, require_outputs, require_stage, stage_outputs

FIGURE_FILES = ("channels.png", "controls.png", "path.png")
"""The figures a comparison writes (an older set's are moved away with it)."""

__all__ = [
    "compare_run_folder",
    "write_comparison_figures",
    "write_compare_outputs",
    "comparison_series",
    "plan_model",
]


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


def comparison_series(cmp):
    """Every curve of a comparison against time, as columns (series.csv).

    Columns: t_s (from the plan start), then for each source (prescribed, measured, table2, refit; the
    predictions when they exist) ``<source>_<channel>`` for b1 b2 b3 [m] phi theta psi [rad] (plan
    frame) and ``<source>_pool_x_m``, ``<source>_pool_y_m`` (pool frame).
    """
    cols = {"t_s": cmp.t}
    sources = {"prescribed": cmp.prescribed, "measured": cmp.measured}
    sources.update({k: cmp.predicted[k] for k in ("table2", "refit") if k in cmp.predicted})
    for src, poses in sources.items():
        for k, ch in enumerate(CHANNELS):
            cols[f"{src}_{ch}"] = poses[:, k]
        xy = cmp.to_pool(poses)
        cols[f"{src}_pool_x_m"], cols[f"{src}_pool_y_m"] = xy[:, 0], xy[:, 1]
    return cols


def write_compare_outputs(cmp, doc, out_dir, pool_size_m=(25.0, 16.0)):
    """Write RUN/derived/compare/: the figures, series.csv and metrics.json (`doc` plus the figure paths).

    Returns
    -------
    dict name -> path ("channels", "controls", "path", "series", "metrics").
    """
    out = Path(out_dir)
    paths = write_comparison_figures(cmp, out, pool_size_m=pool_size_m)
    paths["series"] = out / "series.csv"
    write_csv(comparison_series(cmp), paths["series"])
    doc = {**doc, "figures": {k: v.name for k, v in paths.items()}}  # beside metrics.json
    paths["metrics"] = out / "metrics.json"
    atomic_write_text(paths["metrics"], json.dumps(doc, indent=2, default=_json_default) + "\n")
    return paths


def plan_model(plan, run_dir, table2):
    """(VehicleParams, description) of the model the plan was made for (see the module docstring)."""
    src, sha = plan.params.get("source"), plan.params.get("sha256")
    if sha and sha == table2.sha256:
        return table2, "table2"
    if src and src != "table2":
        f = Path(src) if Path(src).is_absolute() else Path(run_dir) / src
        if f.is_file():
            try:
                p = load_params(f)
            except ValueError:
                p = None
            if p is not None and (not sha or p.sha256 == sha):
                return p, str(f)
    return table2, "table2 (the plan's own parameter file was not found)" if src not in (
        None,
        "table2",
    ) else "table2"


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
        require_stage(run.run_dir, "fuse")  # a state.csv whose inputs changed since is refused
        state = derived_dir(run, create=False) / "state.csv"
        meas = read_log_csv(state, ("t_s",) + MEASURED_COLUMNS)
    elif measured == "truth":
        state = run.truth_path
        meas = read_truth(run)
    else:
        raise ValueError(f"unknown measured source {measured!r}; choose 'fused' or 'truth'")
    if params_path is None:
        fit = run.run_dir / "derived" / "fit" / "params.toml"
        params_path = fit if fit.exists() else run.params_path
    if params_path is not None and manifest_path(Path(params_path).parent, "fit").exists():
        require_outputs(Path(params_path).parent, "fit")  # a refit whose runs changed since is refused
    params = load_params(params_path)
    thr = read_thrusters(run)
    if plan_start_s is None:
        plan_start_s = run.plan_start_s
    table2 = table2 if table2 is not None else load_params()
    prescribed_model, plan_model_name = plan_model(plan, run.run_dir, table2)
    check_plan_controls(plan, prescribed_model, str(plan_file))
    cmp = compare_run(
        plan,
        meas,
        params,
        thrusters=thr,
        t0_vehicle_s=plan_start_s,
        table2=table2,
        plan_params=prescribed_model,
    )
    pool = (run.pool.length_m, run.pool.width_m) if run.pool else (25.0, 16.0)
    doc = {
        "run": str(run.run_dir),
        "plan": str(plan_file),
        "measured": measured,
        "params": {"path": str(params_path) if params_path else "table2", "sha256": params.sha256},
        "plan_params": {"path": plan_model_name, "sha256": prescribed_model.sha256},
        "plan_start_vehicle_s": cmp.t0_vehicle_s,
        "final_time_s": plan.final_time_s,
        "compared_s": float(cmp.t[-1]),
        "following": cmp.metrics["following"],
        "target_pool_m": [float(v) for v in cmp.to_pool(np.asarray(cmp.target)[None, :])[0]],
        "channels": {k: v for k, v in cmp.metrics.items() if k not in ("prediction_rmse", "following")},
        "prediction_rmse": cmp.metrics.get("prediction_rmse", {}),
        "warnings": list(run.warnings)
        + list(plan.warnings)
        + voltage_range_warnings(thr, params, run.log_paths["thrusters"])
        + list(cmp.warnings),
    }
    folder = derived_dir(run) / "compare"
    inputs = [p for p in (state, plan_file, run.log_paths["thrusters"]) if p is not None]
    config = [p for p in (run.experiment_path, params_path) if p is not None]
    options = {"measured": measured, "plan_start_s": plan_start_s, "params": str(params_path or "table2")}
    with stage_outputs(folder, "compare", inputs, config, options, replaces=FIGURE_FILES) as out:
        staged = write_compare_outputs(cmp, doc, out.staging, pool_size_m=pool)
        for p in staged.values():
            out.path(p.name)
    cmp = dataclasses.replace(cmp, warnings=tuple(doc["warnings"]))
    return cmp, {k: folder / p.name for k, p in staged.items()}
