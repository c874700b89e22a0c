"""Replan a run's target with its refit parameters; write the new plan and its 33 Hz schedule.

The standard call::

    res = replan_run("RUN", params_path="RUN/derived/fit/params.toml")   # -> RUN/derived/replan/
    res.original_time_s, res.new_time_s, res.original_miss["position_m"]

What users do after `odin fit`: the same start and target, the same kind of plan (method, switchings
and ramp of the original unless asked otherwise), but planned on the refit model. The report also tells
how the ORIGINAL plan would end on the refit model (the miss that replanning removes), split by group
(:func:`odin_id.comparison.miss_by_group`: position m, attitude rad, velocity m/s, rates rad/s).

Writes (:func:`write_replan_outputs`) plan.json, schedule.csv, replan.json and plans.png (the old against
the new plan: path and controls). A new plan that misses its target on the refit model by more than
:data:`TARGET_TOLERANCE` gets a ``plan-constraints-unmet`` warning.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from odin_id.comparison import SERIES, describe_miss, miss_by_group
from odin_id.fileio import atomic_write_text, save_figure
from odin_id.model import CONTROL_NAMES, CONTROL_UNITS
from odin_id.params import load_params
from odin_id.planning.methods import METHODS, solve_plan
from odin_id.planning.plan import read_plan, write_plan
from odin_id.planning.schedule import plan_schedule
from odin_id.runs import derived_dir, read_experiment, write_csv
from odin_id.simulation import simulate
from odin_id.stage_outputs import manifest_path, require_outputs, stage_outputs
from odin_id.stage_warnings import stage_warning
from odin_id.stages.compare import plan_model

__all__ = ["ReplanResult", "replan_run", "replan_figure", "write_replan_outputs", "TARGET_TOLERANCE"]

TARGET_TOLERANCE = {
    "position_m": 0.01,
    "attitude_rad": np.radians(0.5),
    "velocity_mps": 0.01,
    "rates_radps": np.radians(0.5),
}
"""Largest miss per group of a new plan on the refit model that still counts as reaching the target."""


@dataclass(frozen=True)
class ReplanResult:
    """Outcome of :func:`replan_run` (``success``, ``status``, ``message`` and the numbers)."""

    success: bool
    status: str
    message: str
    original_time_s: float
    new_time_s: float
    original_miss: dict
    new_miss: dict
    method: str
    switches: int
    wall_s: float
    plan_path: Path = None
    schedule_path: Path = None
    summary_path: Path = None
    figure_path: Path = None
    warnings: tuple = ()


def _end_miss(plan, params):
    res = simulate(plan.control_signal(), params, x0=plan.start, t_eval=[0.0, plan.final_time_s])
    return miss_by_group(res.x_final, plan.target)


def replan_figure(original, new_plan, original_model, refit):
    """The old against the new plan: top view of the paths (plan frame) and the six DOF controls.

    Curves: the old plan on the model it was made for ("prescribed"), the old plan on the refit model
    ("predicted (refit)": where it would really end) and the new plan on the refit model.
    """
    fig = Figure(figsize=(11, 9))
    grid = fig.add_gridspec(4, 2, height_ratios=(2.2, 1, 1, 1))
    ax = fig.add_subplot(grid[0, :])
    curves = [
        ("prescribed", original, original_model, "old plan (its own model)"),
        ("refit", original, refit, "old plan on the refit model"),
        ("replanned", new_plan, refit, "new plan on the refit model"),
    ]
    for key, plan, model, label in curves:
        T = plan.final_time_s
        x = simulate(plan.control_signal(), model, x0=plan.start, t_eval=np.linspace(0, T, 301)).x
        st = SERIES[key]
        ax.plot(x[:, 0], x[:, 1], color=st["color"], linestyle=st["linestyle"], label=f"{label}, {T:.1f} s")
    ax.plot(original.start[0], original.start[1], "o", color="k", label="start")
    ax.plot(original.target[0], original.target[1], "x", color="k", ms=9, mew=2, label="target")
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()
    ax.set_xlabel("b1, plan frame [m] → (from the start, along its heading)")
    ax.set_ylabel("b2, plan frame [m] ↓")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Top view of the old and the new plan")
    axes = [fig.add_subplot(grid[1 + k // 2, k % 2]) for k in range(6)]
    for k, ax in enumerate(axes):
        for key, plan, label in (("prescribed", original, "old plan"), ("replanned", new_plan, "new plan")):
            t = np.linspace(0, plan.final_time_s, 600)
            st = SERIES[key]
            ax.plot(
                t, plan.control_signal()(t)[:, k], color=st["color"], linestyle=st["linestyle"], label=label
            )
        ax.set_ylabel(f"{CONTROL_NAMES[k]} [{CONTROL_UNITS[k]}]", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes[-2:]:
        ax.set_xlabel("time from plan start [s]")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def write_replan_outputs(new_plan, schedule, summary, figure, out_dir):
    """Write RUN/derived/replan/: plan.json, schedule.csv, replan.json, plans.png; returns the paths."""
    out = Path(out_dir)
    paths = {
        "plan": out / "plan.json",
        "schedule": out / "schedule.csv",
        "summary": out / "replan.json",
        "figure": out / "plans.png",
    }
    write_plan(new_plan, paths["plan"])
    write_csv(schedule, paths["schedule"])
    save_figure(figure, paths["figure"], format="png", dpi=90)
    atomic_write_text(paths["summary"], json.dumps(summary, indent=2) + "\n")
    return paths


def replan_run(
    run_dir,
    params_path=None,
    method=None,
    switches=None,
    ramp_s=None,
    starts=8,
    seed=0,
    nodes=1000,
    progress=False,
    workers=None,
):
    """Plan the run's start -> target again with refit parameters; write RUN/derived/replan/.

    Parameters
    ----------
    run_dir : str or Path
        Run folder with a plan (experiment.toml's [run] plan, or RUN/plan.json).
    params_path : str or Path, optional
        Refit parameters; default RUN/derived/fit/params.toml (an error if it does not exist).
    method : str, optional
        Planning method (odin_id.planning.methods.METHODS); default: the original plan's, "stpp" if unknown.
    switches : int, optional
        STPP switchings; default: the original plan's (2 if unknown).
    ramp_s : float, optional
        Ramp at each change of control [s]; default: the original plan's.
    starts, seed, nodes
        Multi-start count, seed, and NLP nodes (see `odin plan`).
    workers : int, optional
        Processes solving the STPP starts (default: the planner's own choice). ``workers=1`` solves
        them in this process without forking, as required inside Dask worker processes (daemonic).

    Returns
    -------
    ReplanResult. On a failed solve nothing is written and ``success`` is False.
    """
    run = read_experiment(run_dir)
    plan_file = run.plan_path or run.run_dir / "plan.json"
    if not Path(plan_file).exists():
        raise ValueError(f"run {str(run.run_dir)!r} has no plan to replan (no plan.json)")
    original = read_plan(plan_file)
    if params_path is None:
        params_path = run.run_dir / "derived" / "fit" / "params.toml"
        if not params_path.exists():
            raise ValueError(f"{params_path} not found: run `odin fit` first, or give --params")
    if manifest_path(Path(params_path).parent, "fit").exists():
        require_outputs(Path(params_path).parent, "fit")  # a refit whose runs changed since is refused
    params = load_params(params_path)
    method = method or (original.method if original.method in METHODS else "stpp")
    switches = (
        switches if switches is not None else (original.switches if original.switches is not None else 2)
    )
    ramp_s = original.ramp_s if ramp_s is None else ramp_s
    res = solve_plan(
        method,
        params,
        original.start,
        original.target,
        switches=switches,
        ramp_s=ramp_s,
        starts=starts,
        seed=seed,
        nodes=nodes,
        progress=progress,
        workers=workers,
    )
    original_miss = _end_miss(original, params)
    if not res.success:
        return ReplanResult(
            False,
            str(res.status),
            f"replanning failed: {res.message}",
            original.final_time_s,
            float("nan"),
            original_miss,
            {},
            method,
            switches,
            res.wall_s,
        )
    new_plan = res.plan.replace(params={"source": str(params_path), "sha256": params.sha256})
    schedule = plan_schedule(new_plan, params)
    new_miss = _end_miss(new_plan, params)
    warnings = list(run.warnings) + list(original.warnings)
    over = [k for k, tol in TARGET_TOLERANCE.items() if new_miss[k] > tol]
    if over:
        warnings.append(
            stage_warning(
                "plan-constraints-unmet",
                f"the new plan misses the target on the refit model ({describe_miss(new_miss)}); do not run "
                "it as it is: replan with more multi-starts (--starts) or another method (--method nlp)",
            )
        )
    original_model, original_model_name = plan_model(original, run.run_dir, load_params())
    summary = {
        "original_plan": str(plan_file),
        "original_params": original_model_name,
        "params": str(params_path),
        "params_sha256": params.sha256,
        "method": method,
        "switches": switches,
        "ramp_s": ramp_s,
        "original_time_s": original.final_time_s,
        "new_time_s": new_plan.final_time_s,
        "original_miss_on_refit_model": {k: v for k, v in original_miss.items() if k != "components"},
        "new_miss_on_refit_model": {k: v for k, v in new_miss.items() if k != "components"},
        "original_end_state_minus_target": original_miss["components"],
        "solver_wall_s": res.wall_s,
        "schedule_rows": len(schedule),
        "warnings": warnings,
    }
    fig = replan_figure(original, new_plan, original_model, params)
    folder = derived_dir(run) / "replan"
    options = {"method": method, "switches": switches, "ramp_s": ramp_s, "starts": starts, "seed": seed}
    config = [run.experiment_path, params_path]
    with stage_outputs(folder, "replan", [plan_file], config, options) as out:
        staged = write_replan_outputs(new_plan, schedule, summary, fig, out.staging)
        for p in staged.values():
            out.path(p.name)
    paths = {k: folder / p.name for k, p in staged.items()}
    return ReplanResult(
        True,
        str(res.status),
        "replanned",
        original.final_time_s,
        new_plan.final_time_s,
        original_miss,
        new_miss,
        method,
        switches,
        res.wall_s,
        paths["plan"],
        paths["schedule"],
        paths["summary"],
        paths["figure"],
        tuple(warnings),
    )
