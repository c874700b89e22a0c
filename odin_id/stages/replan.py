"""Replan a run's target with its refit parameters; write the new plan and its 33 Hz schedule.

The standard call::

    res = replan_run("RUN", params_path="RUN/derived/fit/params.toml")   # -> RUN/derived/replan/
    res.original_time_s, res.new_time_s, res.original_end_error

What users do after `odin fit`: the same start and target, the same kind of plan (method, switchings
and ramp of the original unless asked otherwise), but planned on the refit model. The report also tells
how the ORIGINAL plan would end on the refit model (the miss that replanning removes).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from odin_id.fileio import atomic_write_text
from odin_id.params import load_params
from odin_id.planning.methods import METHODS, solve_plan
from odin_id.planning.plan import read_plan, write_plan
from odin_id.planning.schedule import plan_schedule
from odin_id.runs import derived_dir, read_experiment, write_csv
from odin_id.simulation import simulate

__all__ = ["ReplanResult", "replan_run"]


@dataclass(frozen=True)
class ReplanResult:
    """Outcome of :func:`replan_run` (``success``, ``status``, ``message`` and the numbers)."""

    success: bool
    status: str
    message: str
    original_time_s: float
    new_time_s: float
    original_end_error: float
    new_end_error: float
    method: str
    switches: int
    wall_s: float
    plan_path: Path = None
    schedule_path: Path = None
    summary_path: Path = None


def _end_error(plan, params):
    res = simulate(plan.control_signal(), params, x0=plan.start, t_eval=[0.0, plan.final_time_s])
    return float(np.max(np.abs(res.x_final - np.asarray(plan.target))))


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
    )
    original_err = _end_error(original, params)
    if not res.success:
        return ReplanResult(
            False,
            str(res.status),
            f"replanning failed: {res.message}",
            original.final_time_s,
            float("nan"),
            original_err,
            float("nan"),
            method,
            switches,
            res.wall_s,
        )
    new_plan = res.plan.replace(params={"source": str(params_path), "sha256": params.sha256})
    schedule = plan_schedule(new_plan, params)
    out = derived_dir(run) / "replan"
    plan_path, sched_path, summary_path = out / "plan.json", out / "schedule.csv", out / "replan.json"
    new_err = _end_error(new_plan, params)
    summary = {
        "original_plan": str(plan_file),
        "params": str(params_path),
        "params_sha256": params.sha256,
        "method": method,
        "switches": switches,
        "ramp_s": ramp_s,
        "original_time_s": original.final_time_s,
        "new_time_s": new_plan.final_time_s,
        "original_end_error_on_refit_model": original_err,
        "new_end_error_on_refit_model": new_err,
        "solver_wall_s": res.wall_s,
        "schedule_rows": len(schedule),
    }
    write_plan(new_plan, plan_path)
    write_csv(schedule, sched_path)
    atomic_write_text(summary_path, json.dumps(summary, indent=2) + "\n")
    return ReplanResult(
        True,
        str(res.status),
        "replanned",
        original.final_time_s,
        new_plan.final_time_s,
        original_err,
        new_err,
        method,
        switches,
        res.wall_s,
        plan_path,
        sched_path,
        summary_path,
    )
