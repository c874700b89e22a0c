"""`odin demo`: one pool day on the packaged example, end to end, into one folder.

The standard call::

    summary = run_demo("odin-demo")          # -> odin-demo/report.html, odin-demo/summary.json

Stages (each is the library call behind the matching `odin` command):

1. synth-or-load  the packaged example runs (odin_id.stages.synth.example_run), generated deterministically
                  into OUT_DIR/runs/ on first use, reused afterwards
2. track          video -> RUN/derived/track.csv                       (odin_id.stages.track)
3. fuse           track + depth + IMU -> RUN/derived/state.csv         (odin_id.stages.fuse)
4. fit            the excitation run, the plan run held out -> params  (odin_id.stages.fit)
5. replan         the plan's target on the refit model                 (odin_id.stages.replan)
6. compare        plan vs measured, refit vs Table 2 predictions       (odin_id.stages.compare)
7. export FMU     the refit model as an FMU, checked with fmpy         (odin_id.fmu)
8. report         one HTML page                                        (odin_id.stages.report)

Everything is written under OUT_DIR; the packaged files are never modified.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from odin_id.comparison import describe_final_offset, describe_miss
from odin_id.fileio import atomic_write_text, ensure_writable_dir
from odin_id.fmu import check_fmu, export_fmu
from odin_id.params import MODEL_PARAM_NAMES, load_params
from odin_id.runs import TRACK_COLUMNS, read_log_csv, read_truth, read_truth_info
from odin_id.stage_warnings import collect_warnings
from odin_id.stages.compare import compare_run_folder
from odin_id.stages.fit import fit_runs, write_fit_outputs
from odin_id.stages.fuse import fuse_run
from odin_id.stages.replan import replan_run
from odin_id.stages.report import Section, build_run_report
from odin_id.stages.synth import example_run
from odin_id.stages.track import track_run, write_track

__all__ = ["run_demo", "DemoSummary", "STAGES", "tracking_error", "answer_rows"]

STAGES = ("synth-or-load", "track", "fuse", "fit", "replan", "compare", "export FMU", "report")

# fitted parameters shown in the summary table (name in MODEL_PARAM_NAMES or "thrust:<thruster>:<k>")
_SHOWN = ("drag_lin_1", "drag_lin_2", "drag_lin_3", "drag_cubic_1", "xB", "yB", "zB", "rot_drag_lin_3")


@dataclass
class DemoSummary:
    """What `odin demo` measured; ``rows`` is the printed summary table."""

    out_dir: Path
    report: Path = None
    stage_s: dict = field(default_factory=dict)
    rows: list = field(default_factory=list)
    data: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)


def _read_json(path):
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        return None


def tracking_error(run):
    """Horizontal RMSE and max error [m] of derived/track.csv against truth.csv (synthetic runs).

    Tracked (not lost) frames only; truth interpolated to the frame times (vehicle clock).
    Returns (rmse_m, max_m, tracked_fraction).
    """
    track = read_log_csv(Path(run) / "derived" / "track.csv", TRACK_COLUMNS, allow_nan=True)
    truth = read_truth(run)
    ok = (track["lost"].to_numpy() == 0) & np.isfinite(track["x_m"].to_numpy())
    t = track["t_s"].to_numpy()[ok]
    inside = (t >= truth["t_s"].iloc[0]) & (t <= truth["t_s"].iloc[-1])
    t = t[inside]
    ex = track["x_m"].to_numpy()[ok][inside] - np.interp(t, truth["t_s"], truth["x_m"])
    ey = track["y_m"].to_numpy()[ok][inside] - np.interp(t, truth["t_s"], truth["y_m"])
    e = np.hypot(ex, ey)
    return float(np.sqrt(np.mean(e**2))), float(e.max()), float(ok.mean())


def answer_rows(compare_doc, replan_doc):
    """The summary rows that answer "did the vehicle follow the plan?" and "what does the replan give?".

    Parameters
    ----------
    compare_doc : dict or None
        derived/compare/metrics.json.
    replan_doc : dict or None
        derived/replan/replan.json.

    Returns
    -------
    list of {"quantity", "value", "note"}: the same words as the run report, a unit on every number
    (angles in degrees).
    """
    rows = []
    f = (compare_doc or {}).get("following")
    if f:
        reached = f["target_reached_s"]
        rows += [
            {
                "quantity": "did the vehicle follow the plan? final position error",
                "value": f"{f['final_position_error_m']:.2f} m",
                "note": describe_final_offset(f)
                + ("" if f["complete"] else f" (recording ends at {f['compared_s']:.1f} s)"),
            },
            {
                "quantity": "final yaw error",
                "value": f"{np.degrees(f['final_yaw_error_rad']):+.1f} deg",
                "note": "measured minus target",
            },
            {
                "quantity": "path deviation from the prescribed trajectory",
                "value": f"RMSE {f['path_deviation_rmse_m']:.2f} m, max {f['path_deviation_max_m']:.2f} m",
                "note": "3-D distance at the same time from the plan start",
            },
            {
                "quantity": "target reached / plan time",
                "value": ("not reached" if reached is None else f"{reached:.1f} s")
                + f" / {f['plan_time_s']:.1f} s",
                "note": f"within {f['target_tolerance_m']:.2f} m and "
                f"{np.degrees(f['target_tolerance_rad']):.1f} deg of the target, to the end",
            },
        ]
    if replan_doc:
        t_old, t_new = replan_doc.get("original_time_s"), replan_doc.get("new_time_s")
        rows.append(
            {
                "quantity": "what does the replan give? plan time: old / new",
                "value": f"{t_old:.2f} s / {t_new:.2f} s" if t_new is not None else f"{t_old:.2f} s / failed",
                "note": f"{t_new - t_old:+.2f} s" if t_new is not None else "",
            }
        )
        old = replan_doc.get("original_miss_on_refit_model")
        if old:
            rows.append(
                {
                    "quantity": "old plan's miss on the refit model",
                    "value": describe_miss(old),
                    "note": "where the old plan would end on the refit model (the miss the replan removes)",
                }
            )
    return rows


def _say(msg):
    print(msg, file=sys.stderr, flush=True)


def run_demo(out_dir="odin-demo", progress=True, starts=8):
    """Run the whole pool-day loop on the packaged example into `out_dir`.

    Parameters
    ----------
    out_dir : str or Path, default "odin-demo"
    progress : bool, default True
        Stage lines and progress bars on stderr.
    starts : int, default 8
        Multi-starts of the replanning.

    Returns
    -------
    DemoSummary
    """
    out = ensure_writable_dir(out_dir).resolve()
    summary = DemoSummary(out)
    clock = {"t": time.perf_counter()}

    def stage(k):
        if k > 0:
            summary.stage_s[STAGES[k - 1]] = time.perf_counter() - clock["t"]
        clock["t"] = time.perf_counter()
        if progress:
            _say(f"[{k + 1}/{len(STAGES)}] {STAGES[k]}")

    stage(0)
    runs = {
        name: example_run(name, cache_dir=out / "runs", progress=progress)
        for name in ("example_run", "example_excite")
    }
    plan_run, excite_run = runs["example_run"], runs["example_excite"]

    stage(1)
    track = {}
    for name, run in runs.items():
        res = track_run(run, progress=progress)
        write_track(res, run)
        track[name] = tracking_error(run)

    stage(2)
    fusion = {name: fuse_run(run).summary for name, run in runs.items()}

    stage(3)
    table2 = load_params()
    fit, report = fit_runs([excite_run], table2, holdout=plan_run, progress=progress)
    fit_dir = excite_run / "derived" / "fit"
    write_fit_outputs(fit, report, fit_dir)
    fit_params = fit_dir / "params.toml"

    stage(4)
    replan = replan_run(plan_run, params_path=fit_params, starts=starts, progress=progress)

    stage(5)
    cmp, _ = compare_run_folder(plan_run, params_path=fit_params, table2=table2)

    stage(6)
    fmu_path = out / "odin_refit.fmu"
    export_fmu(load_params(fit_params), fmu_path, fmi_version=2, kind="both", inputs="thrusters")
    fmu = check_fmu(fmu_path)

    stage(7)
    truth_params = load_params(excite_run / "truth_params.toml")
    # the unmodelled tether drag of the example runs adds to the horizontal linear drag the fit sees
    tether = float(read_truth_info(excite_run).get("tether_N_s_per_m") or 0.0)
    rows = []
    for name, (rmse, mx, frac) in track.items():
        rows.append(
            {
                "quantity": f"tracking RMSE / max, {name}",
                "value": f"{100 * rmse:.2f} / {100 * mx:.2f} cm",
                "note": f"{100 * frac:.1f} % of frames tracked",
            }
        )
    for name, s in fusion.items():
        tr = s.get("truth_rmse", {}).get("smoother", {})
        if tr:
            rows.append(
                {
                    "quantity": f"fusion RMSE against the truth, {name}",
                    "value": ", ".join(
                        f"{k[: -len('_m')].replace('_', ' ')} {v * 100:.2f} cm"
                        for k, v in tr.items()
                        if k.endswith("_m") and isinstance(v, float)
                    ),
                    "note": "smoother",
                }
            )
    tab = fit.table.set_index("name")
    tv = dict(zip(MODEL_PARAM_NAMES, truth_params.to_vector()))
    t2 = dict(zip(MODEL_PARAM_NAMES, table2.to_vector()))
    for name in _SHOWN:
        if name in tab.index:
            r = tab.loc[name]
            u = r.unit
            ci = f" (95 %: {r.ci_low:.4g} … {r.ci_high:.4g} {u})" if r.se == r.se else ""
            truth = f"truth {tv[name]:.5g} {u}"
            if tether and name in ("drag_lin_1", "drag_lin_2"):
                # the tether's -c v adds c to the drag's magnitude (drag coefficients are negative)
                truth += f" ({tv[name] - tether:.5g} {u} with the tether's {tether:g} N s/m)"
            rows.append(
                {
                    "quantity": f"refit {name}",
                    "value": f"{r.value:.5g} {u}{ci}",
                    "note": f"{truth}, Table 2 {t2[name]:.5g} {u}, {r.identifiability}",
                }
            )
    rows = (
        answer_rows(
            _read_json(plan_run / "derived" / "compare" / "metrics.json"),
            _read_json(plan_run / "derived" / "replan" / "replan.json")
            if replan.success
            else {
                "original_time_s": replan.original_time_s,
                "new_time_s": None,
                "original_miss_on_refit_model": {
                    k: v for k, v in replan.original_miss.items() if k != "components"
                },
            },
        )
        + rows
    )
    ho = report.get("holdout", {})
    if ho:
        pos, dep = ho["position_rmse_fused_m"], ho["depth_rmse_m"]
        rows.append(
            {
                "quantity": f"hold-out prediction RMSE, {ho['horizon_s']:.0f} s windows",
                "value": f"refit {100 * pos['refit']:.1f} cm, Table 2 {100 * pos['start']:.1f} cm "
                f"(ratio {pos['refit_over_start']:.2f})",
                "note": f"position against the fused track of the plan run (not fitted); depth refit "
                f"{100 * dep['refit']:.1f} cm, Table 2 {100 * dep['start']:.1f} cm",
            }
        )
    pr = cmp.metrics.get("prediction_rmse", {})
    rows.append(
        {
            "quantity": "whole-plan prediction RMSE from logged commands",
            "value": f"predicted (refit) {100 * pr.get('refit', np.nan):.1f} cm, "
            f"predicted (Table 2) {100 * pr.get('table2', np.nan):.1f} cm",
            "note": f"position, open loop over the {cmp.t[-1]:.0f} s plan from the measured start",
        }
    )
    diff = {k: float(np.max(v)) for k, v in fmu.max_abs_diff.items()}
    rows.append(
        {
            "quantity": "FMU check (fmpy vs native)",
            "value": ", ".join(f"{k.upper()} {v:.1e} (state units)" for k, v in diff.items()),
            "note": "passed" if fmu.success else f"FAILED: {fmu.message}",
        }
    )
    summary.rows = rows
    sec = Section("Demo summary")
    sec.text(f"Everything below was produced by `odin demo {out}` from the packaged example runs.")
    sec.table(rows, ["quantity", "value", "note"])
    page = build_run_report(
        plan_run, title="ODIN pool day (packaged example)", fit_dir=fit_dir, extra_sections=[sec]
    )
    summary.report = page.write(out / "report.html")
    summary.stage_s[STAGES[-1]] = time.perf_counter() - clock["t"]
    docs = {}
    for name, run in runs.items():
        docs[f"track {name}"] = _read_json(run / "derived" / "track.json")
        docs[f"fuse {name}"] = _read_json(run / "derived" / "fusion.json")
    docs.update(
        {
            "fit": report,
            "replan": {"warnings": list(replan.warnings)},
            "compare": {"warnings": list(cmp.warnings)},
        }
    )
    summary.warnings = collect_warnings(docs)
    summary.data = {
        "warnings": summary.warnings,
        "tracking": {k: {"rmse_m": v[0], "max_m": v[1], "tracked_fraction": v[2]} for k, v in track.items()},
        "following": cmp.metrics.get("following"),
        "prediction_rmse": pr,
        "holdout": ho,
        "fmu": {"success": fmu.success, "max_abs_diff": diff},
        "replan": {
            "success": replan.success,
            "original_time_s": replan.original_time_s,
            "new_time_s": replan.new_time_s if replan.success else None,
            "original_miss_on_refit_model": {
                k: v for k, v in replan.original_miss.items() if k != "components"
            },
            "new_miss_on_refit_model": {k: v for k, v in replan.new_miss.items() if k != "components"},
        },
        "stage_s": summary.stage_s,
        "runs": {k: str(v) for k, v in runs.items()},
        "report": str(summary.report),
    }
    atomic_write_text(out / "summary.json", json.dumps(summary.data, indent=2, default=float) + "\n")
    return summary
