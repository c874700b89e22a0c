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

Uncertainty of the new plan (:func:`montecarlo_run`, after ``replan_run(..., alternatives=True)``)::

    mc = montecarlo_run("RUN", n=200, seed=0, radius_m=0.25, client=None)   # -> replan/montecarlo.json
    mc.summary["arrival"]["ellipse_95"], mc.summary["arrival"]["p_within"], mc.summary["plans"]
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from odin_id.comparison import POOL_AXES, SERIES, describe_miss, miss_by_group
from odin_id.fileio import atomic_write_text, save_figure
from odin_id.model import CONTROL_NAMES, CONTROL_UNITS
from odin_id.params import load_params
from odin_id.planning.methods import METHODS, solve_plan
from odin_id.planning.plan import plan_from_dict, read_plan, write_plan
from odin_id.planning.robustness import distinct_optima
from odin_id.planning.schedule import map_extrapolation, plan_schedule
from odin_id.runs import derived_dir, read_experiment, write_csv
from odin_id.simulation import simulate
from odin_id.stage_outputs import manifest_path, require_outputs, stage_outputs
from odin_id.stage_warnings import stage_warning
from odin_id.stages.compare import plan_model

__all__ = [
    "ReplanResult",
    "replan_run",
    "replan_figure",
    "write_replan_outputs",
    "TARGET_TOLERANCE",
    "MonteCarloResult",
    "montecarlo_run",
    "montecarlo_figure",
    "MONTECARLO_RADIUS_M",
]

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


def _local_optima(res, params, original, switches, ramp_s, workers, best_T):
    """The other distinct local optima of the multi-start, each polished (one STPP solve from it).

    Returns a list of {"start", "final_time_s", "plan"} (plan.json dicts), fastest first; an optimum whose
    polish fails, or lands on an optimum already listed (or the chosen plan's), is left out.
    """
    out, seen = [], [best_T]
    for j, coarse in distinct_optima(res):
        pol = solve_plan(
            "stpp",
            params,
            original.start,
            original.target,
            switches=switches,
            ramp_s=ramp_s,
            starts=1,
            guess=coarse,
            workers=1 if workers is None else workers,
        )
        if not pol.success or any(abs(pol.final_time_s - T) <= 1e-3 * T for T in seen):
            continue
        seen.append(pol.final_time_s)
        out.append({"start": j, "final_time_s": pol.final_time_s, "plan": pol.plan.to_dict()})
    return sorted(out, key=lambda r: r["final_time_s"])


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
    alternatives=False,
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
    alternatives : bool, default False
        Also polish the multi-start's other distinct local optima (STPP) on the refit model and keep
        them in replan.json's ``local_optima`` (for :func:`montecarlo_run`'s ranking); one more solve each.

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
    beyond = map_extrapolation(schedule, params)
    if beyond:
        warnings.append(
            stage_warning(
                "map-extrapolated",
                "the new schedule drives thrusters beyond the voltages their maps were fitted on: "
                + "; ".join(
                    f"{n} {a:.2f}..{b:.2f} V (fitted {c:.2f}..{d:.2f} V)" for n, (a, b), (c, d) in beyond
                )
                + ". Their thrust there is extrapolated: fit on runs that reach these voltages",
            )
        )
    over = [k for k, tol in TARGET_TOLERANCE.items() if new_miss[k] > tol]
    if over:
        warnings.append(
            stage_warning(
                "plan-constraints-unmet",
                f"the new plan misses the target on the refit model ({describe_miss(new_miss)}); do not run "
                "it as it is: replan with more multi-starts (--starts) or another method (--method nlp)",
            )
        )
    local_optima = (
        _local_optima(res, params, original, switches, ramp_s, workers, new_plan.final_time_s)
        if alternatives
        else []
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
    if alternatives:
        summary["local_optima"] = local_optima
    fig = replan_figure(original, new_plan, original_model, params)
    folder = derived_dir(run) / "replan"
    options = {"method": method, "switches": switches, "ramp_s": ramp_s, "starts": starts, "seed": seed}
    if alternatives:
        options["alternatives"] = True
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


MONTECARLO_RADIUS_M = 0.25
"""Default radius of P(within) [m]: the 3-D distance of the end position from the target."""


@dataclass(frozen=True)
class MonteCarloResult:
    """Outcome of :func:`montecarlo_run`: the summary written to montecarlo.json, and the paths."""

    summary: dict
    ends: np.ndarray
    summary_path: Path
    figure_path: Path


def _schedule_arrays(schedule):
    from odin_id.planning.schedule import VOLT_COLUMNS

    return schedule["t_s"].to_numpy(float), schedule[list(VOLT_COLUMNS)].to_numpy(float)


def montecarlo_figure(plan, ends, summary, rows):
    """Top view of the end points and the 95 % ellipse (plan frame drawn like the pool: y downwards)."""
    fig = Figure(figsize=(8, 7))
    ax = fig.add_subplot(1, 1, 1)
    ok = np.all(np.isfinite(ends), axis=1)
    ax.plot(
        ends[ok, 0],
        ends[ok, 1],
        ".",
        color=SERIES["replanned"]["color"],
        ms=4,
        alpha=0.6,
        label=f"end points ({int(ok.sum())} parameter sets)",
    )
    el = summary["arrival"]["xy"]["ellipse_95"]
    C = np.asarray(summary["arrival"]["xy"]["covariance_m2"])
    w, V = np.linalg.eigh(C)
    a = np.linspace(0, 2 * np.pi, 200)
    circle = np.column_stack([np.cos(a), np.sin(a)]) * np.sqrt(5.991464547107979 * np.clip(w, 0, None))
    xy = np.asarray(el["centre_m"]) + circle @ V.T
    ax.plot(
        xy[:, 0],
        xy[:, 1],
        "-",
        color="k",
        label=f"95 % ellipse ({100 * el['semi_major_m']:.1f} x {100 * el['semi_minor_m']:.1f} cm)",
    )
    r = summary["radius_m"]
    tx, ty = plan.target[0], plan.target[1]
    ax.plot(
        tx + r * np.cos(a),
        ty + r * np.sin(a),
        ":",
        color="grey",
        label=f"{r:g} m of the target: P = {summary['arrival']['p_within']:.2f}",
    )
    ax.plot(tx, ty, "x", color="k", ms=10, mew=2, label="target")
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()
    ax.set_xlabel("b1, plan frame [m] → (drawn as " + POOL_AXES["x"].split(" [")[0] + ")")
    ax.set_ylabel("b2, plan frame [m] ↓")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"Arrival of the replanned schedule ({plan.final_time_s:.1f} s) over the fit's uncertainty")
    fig.tight_layout()
    return fig


def montecarlo_run(run_dir, n, seed=0, radius_m=MONTECARLO_RADIUS_M, client=None):
    """Monte Carlo of the replanned schedule over the fit's parameter distribution; RUN/derived/replan/.

    Reads the replan outputs (:func:`replan_run` first: plan.json, schedule.csv, replan.json and its
    ``local_optima`` when replanned with ``alternatives=True``), the refit parameters replan.json names,
    and that fit's report.json (its ``covariance`` when present, else the [fit] standard errors:
    ``covariance_kind`` says which). Draws `n` parameter sets from one Generator(`seed`) and runs the
    33 Hz voltage schedule through each set's thruster maps and model
    (:mod:`odin_id.planning.robustness`); as Dask tasks on `client` (a dask.distributed Client) when
    given, with the same numbers as without.

    Writes montecarlo.json (the arrival error distribution of the replanned schedule; ``plans``: the
    candidate plans, the replanned one and the other local optima, each with time, expected miss and
    P(within `radius_m`), ranked; ``recommended``: the fastest plan as robust as the most robust one,
    :func:`odin_id.planning.robustness.rank_plans`) and montecarlo.png, as the output set "montecarlo".

    Returns
    -------
    MonteCarloResult
    """
    import pandas as pd

    from odin_id.planning.robustness import (
        arrival_summary,
        draw_parameter_sets,
        fit_covariance,
        rank_plans,
        simulate_draws,
    )

    run = read_experiment(run_dir)
    folder = derived_dir(run) / "replan"
    if not (folder / "replan.json").exists():
        raise ValueError(f"{folder / 'replan.json'} not found: run `odin replan` first")
    require_outputs(folder, "replan")
    if not (radius_m > 0 and np.isfinite(radius_m)):
        raise ValueError(f"--radius must be > 0 [m], got {radius_m}")
    rep = json.loads((folder / "replan.json").read_text())
    params_path = Path(rep["params"])
    params = load_params(params_path)
    report_path = params_path.parent / "report.json"
    report = json.loads(report_path.read_text()) if report_path.exists() else None
    names, cov, kind = fit_covariance(params, report)
    values, rejected = draw_parameter_sets(params, names, cov, n, seed)
    plan = read_plan(folder / "plan.json")
    schedule = pd.read_csv(folder / "schedule.csv")
    candidates = [("replanned", None, plan, schedule)]
    for opt in rep.get("local_optima", []):
        alt = plan_from_dict(opt["plan"], where=f"{folder / 'replan.json'} local_optima")
        candidates.append(
            (f"local optimum (start {opt['start']})", opt["start"], alt, plan_schedule(alt, params))
        )
    rows, misses, ends_main, arrival_main = [], [], None, None
    for label, start_j, pl, sched in candidates:
        t_s, volts = _schedule_arrays(sched)
        ends = simulate_draws(t_s, volts, pl.final_time_s, pl.start, params, names, values, client=client)
        arr = arrival_summary(ends, pl.target, radius_m)
        misses.append(np.linalg.norm(ends[:, :3] - np.asarray(pl.target)[:3], axis=1))
        nominal = simulate_draws(t_s, volts, pl.final_time_s, pl.start, params, (), np.zeros((1, 0)))[0]
        rows.append(
            {
                "plan": label,
                "start": start_j,
                "time_s": pl.final_time_s,
                "expected_miss_m": arr["miss_m"]["mean"],
                "miss_p95_m": arr["miss_m"]["p95"],
                "p_within": arr["p_within"],
                "nominal_miss_m": float(np.linalg.norm(nominal[:3] - np.asarray(pl.target)[:3])),
            }
        )
        if ends_main is None:
            ends_main, arrival_main = ends, arr
    summary = {
        "format": "odin-montecarlo/1",
        "params": str(params_path),
        "params_sha256": params.sha256,
        "fit_report": str(report_path) if report is not None else None,
        "covariance_kind": kind,
        "parameters": list(names),
        "draws": int(n),
        "seed": int(seed),
        "rejected_draws": int(rejected),
        "schedule": "33 Hz thruster voltages through each parameter set's thruster maps",
        "radius_m": float(radius_m),
        "plan_time_s": plan.final_time_s,
        "arrival": arrival_main,
        "plans": rank_plans(rows, misses),
        "warnings": [],
    }
    summary["recommended"] = next(r["plan"] for r in summary["plans"] if r["recommended"])
    fig = montecarlo_figure(plan, ends_main, summary, rows)
    options = {"draws": int(n), "seed": int(seed), "radius_m": float(radius_m)}
    config = [run.experiment_path, params_path] + ([report_path] if report is not None else [])
    with stage_outputs(
        folder, "montecarlo", [folder / "replan.json", folder / "schedule.csv"], config, options
    ) as out:
        atomic_write_text(out.path("montecarlo.json"), json.dumps(summary, indent=2) + "\n")
        save_figure(fig, out.path("montecarlo.png"), format="png", dpi=90)
    return MonteCarloResult(summary, ends_main, folder / "montecarlo.json", folder / "montecarlo.png")
