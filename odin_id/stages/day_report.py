"""The report of a pool day: one row per run and the runs' fitted parameters tested against each other.

The standard call (the last task of ``odin day``)::

    runs = [{"name": "excite1", "path": Path("DAY/excite1"), "kind": "excitation"}, ...]
    html, csv = write_day_report("DAY", runs, "DAY/derived/fit", failures={"plan3": "one-line error"})
    # DAY/derived/day.html and day.csv, one output set with DAY/derived/day.manifest.json

It reads every run's stage outputs (RUN/derived: track.json, fusion.json, fit/report.json,
compare/metrics.json, replan/replan.json), each only through its manifest
(:func:`odin_id.stage_outputs.require_outputs`: a stage that has not run, or whose outputs changed since,
leaves its cells empty and is named in the warnings box), and the joint fit's report.json.

The consistency test (:func:`consistency`): per parameter group, each excitation run's own estimate
against the joint fit's (against the inverse-variance mean of the runs when there is no joint fit),
chi-square ``d' C^-1 d`` with ``d`` the difference and ``C`` the run's covariance of the group (the full
block when report.json holds a ``covariance`` {"names", "matrix"}, else the diagonal of the ``se``), its
degrees of freedom the number of parameters compared. A run with p < :data:`P_FLAG` is flagged.
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from odin_id.stage_outputs import require_outputs, stage_outputs
from odin_id.stage_warnings import collect_warnings
from odin_id.stages.report import WARNING_ADVICE, Cell, Report

__all__ = ["P_FLAG", "consistency", "day_rows", "write_day_report"]

P_FLAG = 0.01
"""A run's group estimate with a chi-square p-value below this disagrees with the day's."""

_DEG = 180.0 / math.pi

# (CSV column, heading in the page, decimals shown, what it is); the fusion columns are added per sensor
_COLUMNS = [
    ("name", "run", None, "the run folder's name, linked to its report"),
    ("kind", "kind", None, "excitation (fitted) or plan (followed a plan)"),
    ("status", "status", None, "failed: the run's chain stopped (its error in the last column)"),
    ("duration_s", "duration [s]", 1, "the fused span on the vehicle clock"),
    ("tracked_fraction", "tracked [%]", 1, "frames in which the tracker found the vehicle"),
    ("mean_confidence", "conf.", 2, "the detector's mean confidence on tracked frames"),
    ("loo_rmse_cm", "LOO [cm]", 2, "calibration: leave-one-out RMSE of the pool-surface points"),
    (
        "fusion",
        "fusion NIS (rejected)",
        None,
        "per sensor: normalised innovation RMS (≈ 1 when the "
        "noise settings fit) and the samples the gate rejected",
    ),
    ("warnings", "warn.", 0, "warnings of all the run's stages (listed in the box above)"),
    ("warning_codes", "codes", None, "their codes"),
    ("plan_time_s", "plan [s]", 2, "duration of the plan that was run"),
    ("replanned_time_s", "replan [s]", 2, "duration of the replanned plan on the joint fit"),
    ("final_position_error_m", "final pos. [m]", 3, "distance from the target at the end of the plan"),
    ("final_yaw_error_deg", "final yaw [deg]", 1, "yaw minus the target's at the end of the plan"),
    (
        "holdout_position_rmse_m",
        "hold-out [m]",
        3,
        "a fit that held this run out: open-loop position prediction RMSE with the refit parameters",
    ),
    ("holdout_position_rmse_start_m", "hold-out start [m]", 3, "the same with the starting parameters"),
    (
        "inconsistent_groups",
        "disagrees in",
        None,
        "parameter groups in which the run's own fit disagrees with the day's (Parameter consistency below)",
    ),
    ("error", "error", None, "the one-line error of a failed run"),
]
"""The run table's columns; the percentage column is the CSV's fraction times 100."""

_SCALE = {"tracked_fraction": 100.0}

_RUN_COLORS = ("#246", "#2a7", "#75b", "#08c", "#593", "#888")
"""Colours of the consistent runs in the group figures (a flagged run is orange)."""

_TABLE_CSS = (
    ".day-runs table { font-size: 0.78em; } .day-runs th, .day-runs td { padding: 2px 4px; } "
    ".day-runs td:first-child { white-space: nowrap; }"
)

CAUSES = (
    "a tether caught, a thruster fouled or a loose part, a changed payload or trim, or a tracking or "
    "clock problem in that run"
)
"""What commonly makes one run's parameters disagree with the day's (shown with a flagged run)."""


# -- reading the runs ---------------------------------------------------------------------------------


def _trusted(path, folder, stage, outdated, where):
    """The JSON document at `path` when the stage's manifest vouches for it; None (and a line in
    `outdated` when there is something, but not to be trusted) otherwise."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        outdated.append(f"{where}: {path} cannot be read ({exc})")
        return None
    try:
        require_outputs(folder, stage)
    except ValueError as exc:
        outdated.append(f"{where}: " + " ".join(str(exc).split()))
        return None
    return doc if isinstance(doc, dict) else None


def _run_documents(run_dir, outdated, name):
    """The stage documents of one run folder (None for each stage not run or not trusted)."""
    d = Path(run_dir) / "derived"
    return {
        "track": _trusted(d / "track.json", d, "track", outdated, name),
        "fuse": _trusted(d / "fusion.json", d, "fuse", outdated, name),
        "fit": _trusted(d / "fit" / "report.json", d / "fit", "fit", outdated, name),
        "compare": _trusted(d / "compare" / "metrics.json", d / "compare", "compare", outdated, name),
        "replan": _trusted(d / "replan" / "replan.json", d / "replan", "replan", outdated, name),
    }


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def _number(v):
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _count(v):
    """A count from JSON as an int (None when absent)."""
    v = _number(v)
    return None if v is None else int(round(v))


def _same_run(a, b):
    """Whether run paths `a` and `b` name the same run: the same folder, or the same name (a fit records
    its hold-out run's path as it was given, perhaps relative to another folder; names are unique in a
    day)."""
    try:
        return Path(a).resolve() == Path(b).resolve() or Path(a).name == Path(b).name
    except (OSError, TypeError):
        return False


def _holdout_for(run_path, fits):
    """(refit, start) hold-out position RMSE [m] of the run, from the first fit that held it out."""
    for fit in fits:
        ho = _get(fit, "holdout")
        if not isinstance(ho, dict) or not _same_run(ho.get("run", ""), run_path):
            continue
        pos = ho.get("position_rmse_fused_m") or ho.get("position_rmse_m") or {}
        return _number(pos.get("refit")), _number(pos.get("start"))
    return None, None


def _row(run, docs, fits, day_derived):
    """The run table's row of one run (CSV values in the files' units but the yaw, in degrees)."""
    track, fusion, cmp, replan = docs["track"], docs["fuse"], docs["compare"], docs["replan"]
    summ = _get(track, "summary") or {}
    row = {"name": run["name"], "kind": run.get("kind") or "", "status": "ok"}
    span = None
    if _number(_get(fusion, "t_end_s")) is not None and _number(_get(fusion, "t_start_s")) is not None:
        span = fusion["t_end_s"] - fusion["t_start_s"]
    elif _number(_get(track, "video", "frames")) and _number(_get(track, "video", "fps")):
        span = track["video"]["frames"] / track["video"]["fps"]
    row["duration_s"] = span
    row["frames"] = _count(summ.get("frames"))
    row["frames_tracked"] = _count(summ.get("tracked"))
    row["tracked_fraction"] = _number(summ.get("tracked_fraction"))
    row["mean_confidence"] = _number(summ.get("mean_confidence"))
    row["loo_rmse_cm"] = _number(_get(track, "calibration", "leave_one_out", "loo_rmse_cm"))
    sensors = _get(fusion, "sources")
    row["_sensors"] = {}
    if isinstance(sensors, dict):
        for s, v in sensors.items():
            if isinstance(v, dict):
                row["_sensors"][s] = (
                    _number(v.get("normalised_innovation_rms")),
                    _count(v.get("rejected_by_gate")),
                )
    row["fusion_rejected_total"] = _count(_get(fusion, "rejected_total"))
    found = collect_warnings(docs)
    row["_warnings"] = found
    row["warnings"] = len(found)
    row["warning_codes"] = " ".join(dict.fromkeys(w["code"] for w in found))
    following = _get(cmp, "following") or {}
    row["plan_time_s"] = _number(following.get("plan_time_s"))
    if row["plan_time_s"] is None:
        row["plan_time_s"] = _number(_get(replan, "original_time_s"))
    row["replanned_time_s"] = _number(_get(replan, "new_time_s"))
    row["final_position_error_m"] = _number(following.get("final_position_error_m"))
    yaw = _number(following.get("final_yaw_error_rad"))
    row["final_yaw_error_deg"] = None if yaw is None else yaw * _DEG
    row["holdout_position_rmse_m"], row["holdout_position_rmse_start_m"] = _holdout_for(run["path"], fits)
    report = Path(run["path"]) / "derived" / "report.html"
    row["report"] = os.path.relpath(report.resolve(), day_derived.resolve()) if report.is_file() else ""
    row["error"] = ""
    return row


def day_rows(runs, joint_fit=None, failures=None, day_derived=Path(".")):
    """The run table: one dict per run (and per failure naming no run of `runs`), and the outdated lines.

    Parameters
    ----------
    runs : list of dict
        ``{"name", "path", "kind"}`` per run.
    joint_fit : dict, optional
        The joint fit's report.json (its hold-out run gets the hold-out error).
    failures : dict, optional
        Run name -> one-line error.
    day_derived : Path
        DAY_DIR/derived (the links to the run reports are relative to it).

    Returns
    -------
    (rows, documents, outdated): rows as in day.csv (plus ``_sensors``, ``_warnings``), each run's
    stage documents by name, and the messages of outputs not trusted.
    """
    failures = dict(failures or {})
    outdated, documents, rows = [], {}, []
    for run in runs:
        documents[run["name"]] = _run_documents(run["path"], outdated, run["name"])
    fits = [joint_fit] + [d["fit"] for d in documents.values()]
    for run in runs:
        row = _row(run, documents[run["name"]], fits, Path(day_derived))
        if run["name"] in failures:
            row["status"], row["error"] = "failed", " ".join(str(failures[run["name"]]).split())
        rows.append(row)
    for name, err in failures.items():
        if name not in documents:
            rows.append(
                {
                    "name": name,
                    "kind": "",
                    "status": "failed",
                    "error": " ".join(str(err).split()),
                    "_sensors": {},
                    "_warnings": [],
                    "report": "",
                }
            )
    return rows, documents, outdated


# -- the consistency test -----------------------------------------------------------------------------


def _estimates(fit):
    """{name: row} of a fit report's fitted parameters with a finite value and a positive se."""
    out = {}
    for r in _get(fit, "parameters") or ():
        if not isinstance(r, dict) or not r.get("fitted", True):
            continue
        if r.get("identifiability") in ("fixed", "unidentifiable"):
            continue
        v, se = _number(r.get("value")), _number(r.get("se"))
        if v is None or se is None or se <= 0:
            continue
        out[r["name"]] = r
    return out


def _covariance(fit, names, est):
    """The covariance block of `names` from report.json's ``covariance`` {"names", "matrix"} when it has
    all of them (and is positive definite), else the diagonal of their se squared; and which it is."""
    cov = _get(fit, "covariance")
    if isinstance(cov, dict) and isinstance(cov.get("names"), list) and isinstance(cov.get("matrix"), list):
        index = {n: i for i, n in enumerate(cov["names"])}
        if all(n in index for n in names):
            try:
                m = np.asarray(cov["matrix"], dtype=float)
                idx = [index[n] for n in names]
                block = m[np.ix_(idx, idx)]
                np.linalg.cholesky(block)
                return block, "full"
            except (ValueError, IndexError, np.linalg.LinAlgError):
                pass
    return np.diag([float(est[n]["se"]) ** 2 for n in names]), "diagonal"


def consistency(run_fits, joint_fit=None, p_flag=P_FLAG):
    """Each run's parameter groups tested against the day's estimate.

    Parameters
    ----------
    run_fits : dict
        Run name -> that run's own fit report.json (dict).
    joint_fit : dict, optional
        The joint fit's report.json: the reference. Without it the reference of a parameter is the
        inverse-variance mean of the runs' estimates.
    p_flag : float
        Flag a run's group when its p-value is below this.

    Returns
    -------
    list of dict, one per (group, run): group, run, parameters (names compared), chi2, dof, p, flagged,
    covariance ("full" or "diagonal"), reference ("joint fit" or "inverse-variance mean") and, per
    parameter, the values: ``{"name": {"value", "se", "reference", "reference_se"}}``.
    """
    from scipy.stats import chi2 as chi2_dist

    est = {run: _estimates(fit) for run, fit in run_fits.items()}
    joint = _estimates(joint_fit) if joint_fit is not None else {}
    groups = {}
    for e in est.values():
        for n, r in e.items():
            groups.setdefault(str(r.get("group", "")), {}).setdefault(n, None)
    out = []
    for group, members in groups.items():
        for run, e in est.items():
            names = [n for n in members if n in e and (n in joint or joint_fit is None)]
            if not names:
                continue
            ref, ref_se = [], []
            for n in names:
                if joint_fit is not None:
                    ref.append(float(joint[n]["value"]))
                    ref_se.append(float(joint[n]["se"]))
                else:
                    w = np.array([1 / float(x[n]["se"]) ** 2 for x in est.values() if n in x])
                    v = np.array([float(x[n]["value"]) for x in est.values() if n in x])
                    ref.append(float(np.sum(w * v) / np.sum(w)))
                    ref_se.append(float(1 / math.sqrt(np.sum(w))))
            d = np.array([float(e[n]["value"]) for n in names]) - np.array(ref)
            cov, kind = _covariance(run_fits[run], names, e)
            stat = float(d @ np.linalg.solve(cov, d))
            p = float(chi2_dist.sf(stat, len(names)))
            out.append(
                {
                    "group": group,
                    "run": run,
                    "parameters": names,
                    "chi2": stat,
                    "dof": len(names),
                    "p": p,
                    "flagged": p < p_flag,
                    "covariance": kind,
                    "reference": "joint fit" if joint_fit is not None else "inverse-variance mean",
                    "values": {
                        n: {
                            "value": float(e[n]["value"]),
                            "se": float(e[n]["se"]),
                            "unit": e[n].get("unit", ""),
                            "reference": r0,
                            "reference_se": s0,
                        }
                        for n, r0, s0 in zip(names, ref, ref_se)
                    },
                }
            )
    return out


def _group_png(group, tests):
    """PNG bytes: per parameter of `group`, each run's estimate with its 95 % interval and the day's.

    Up to four parameters (a model group): one panel each, in the parameter's unit. More (a thruster
    map, one term per voltage): one panel, the terms along x, so the map's shape shows."""
    names = list(dict.fromkeys(n for t in tests for n in t["parameters"]))
    ref_label = tests[0]["reference"]

    def style(t):
        k = [x["run"] for x in tests].index(t["run"])
        color = "#c60" if t["flagged"] else _RUN_COLORS[k % len(_RUN_COLORS)]
        return color, t["run"] + (" (disagrees)" if t["flagged"] else "")

    def reference(n):
        return next((t["values"][n] for t in tests if n in t["values"]), None)

    if len(names) > 4:
        fig = Figure(figsize=(9, 4.2))
        ax = fig.subplots()
        x = np.arange(len(names))
        refs = [reference(n) for n in names]
        ax.errorbar(
            x,
            np.zeros(len(names)),
            yerr=[1.96 * r["reference_se"] for r in refs],
            fmt="s",
            ms=4,
            color="k",
            capsize=2,
            label=ref_label,
        )
        ax.axhline(0.0, color="k", lw=0.6, ls=":")
        for k, t in enumerate(tests):
            have = [i for i, n in enumerate(names) if n in t["values"]]
            color, label = style(t)
            ax.errorbar(
                x[have] + 0.12 * (k + 1),
                [t["values"][names[i]]["value"] - refs[i]["reference"] for i in have],
                yerr=[1.96 * t["values"][names[i]]["se"] for i in have],
                fmt="o",
                ms=3,
                color=color,
                capsize=2,
                label=label,
            )
        ax.set_xticks(x, names, fontsize=7, rotation=45, ha="right")
        ax.set_ylabel(f"estimate minus the {ref_label} [{refs[0]['unit']}]", fontsize=8)
        ax.tick_params(axis="y", labelsize=7)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    else:
        fig = Figure(figsize=(9, 0.6 + (0.35 * (len(tests) + 1) + 0.45) * len(names)))
        axes = fig.subplots(len(names), 1, squeeze=False)[:, 0]
        for ax, n in zip(axes, names):
            labels = []
            for k, t in enumerate(tests):
                color, label = style(t)
                labels.append(label)
                v = t["values"].get(n)
                if v is not None:
                    ax.errorbar(v["value"], k, xerr=1.96 * v["se"], fmt="o", ms=4, color=color, capsize=3)
            ref = reference(n)
            ax.errorbar(
                ref["reference"],
                len(tests),
                xerr=1.96 * ref["reference_se"],
                fmt="s",
                ms=5,
                color="k",
                capsize=3,
            )
            ax.axvline(ref["reference"], color="k", lw=0.6, ls=":")
            labels.append(ref_label)
            ax.set_yticks(range(len(labels)), labels, fontsize=7)
            ax.set_ylim(len(labels) - 0.5, -0.5)
            ax.set_title(f"{n} [{ref['unit']}]", fontsize=8, loc="left")
            ax.tick_params(axis="x", labelsize=7)
            ax.grid(axis="x", alpha=0.3)
    fig.suptitle(f"group {group}: estimates with 95 % intervals", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


# -- the page and the table ---------------------------------------------------------------------------


class _LinkCell(Cell):
    """A text cell that links to another page (a run's report)."""

    def __init__(self, text, href):
        super().__init__(text)
        object.__setattr__(self, "href", href)

    def html(self):
        return f'<td class="text"><a href="{html.escape(self.href)}">{html.escape(self.text)}</a></td>'


def _fmt(v, digits, scale=1.0):
    return "" if v is None else f"{v * scale:.{digits}f}"


def _csv_columns(sensors):
    cols = [c for c, *_ in _COLUMNS if c != "fusion"]
    i = cols.index("warnings")
    extra = [f"fusion_nis_{s}" for s in sensors] + [f"fusion_rejected_{s}" for s in sensors]
    extra.append("fusion_rejected_total")
    cols[i:i] = extra
    i = cols.index("tracked_fraction")
    cols[i:i] = ["frames", "frames_tracked"]
    cols.append("report")
    return cols


def _csv_text(rows, sensors):
    cols = _csv_columns(sensors)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        flat = dict(r)
        for s in sensors:
            nis, rej = r.get("_sensors", {}).get(s, (None, None))
            flat[f"fusion_nis_{s}"], flat[f"fusion_rejected_{s}"] = nis, rej
        w.writerow(
            [
                "" if flat.get(c) is None else (repr(flat[c]) if isinstance(flat[c], float) else flat[c])
                for c in cols
            ]
        )
    return buf.getvalue()


def _page_row(r):
    out = {}
    for col, head, digits, _ in _COLUMNS:
        v = r.get(col)
        if col == "name":
            out[head] = (
                _LinkCell(r["name"], r["report"]) if r.get("report") else Cell(r["name"], css_class="text")
            )
        elif col == "fusion":
            parts = [
                f"{s} {_fmt(nis, 2) or '–'} ({'–' if rej is None else int(rej)})"
                for s, (nis, rej) in r.get("_sensors", {}).items()
            ]
            out[head] = Cell("; ".join(parts), css_class="text")
        elif col == "status":
            out[head] = Cell(v or "", css_class="text flag" if v == "failed" else "text")
        elif col == "inconsistent_groups":
            out[head] = Cell(v or "", css_class="text flag" if v else "text")
        elif digits is None:
            out[head] = Cell(v or "", css_class="text")
        elif v is None:
            out[head] = Cell("")
        else:
            out[head] = Cell(_fmt(v, digits, _SCALE.get(col, 1.0)), key=col, scale=_SCALE.get(col, 1.0))
    return out


def _warnings_box(rep, rows, joint_fit, outdated):
    """First section: failed runs, every stage's warnings by run, and outputs not shown."""
    items = []
    for r in rows:
        if r["status"] == "failed":
            items.append(f"<li><b>{html.escape(r['name'])}</b> failed: {html.escape(r['error'])}</li>")
    found = [(r["name"], w) for r in rows for w in r.get("_warnings", [])]
    found += [("joint fit", w) for w in collect_warnings({"fit": joint_fit})]
    for name, w in found:
        todo = WARNING_ADVICE.get(w["code"], "")
        items.append(
            f"<li><b>{html.escape(name)} / {html.escape(w['stage'])}</b> [{html.escape(w['code'])}]: "
            f"{html.escape(w['message'])}"
            + (f'<span class="todo">What to do: {html.escape(todo)}</span>' if todo else "")
            + "</li>"
        )
    for msg in outdated:
        items.append(
            f'<li><b>not shown</b>: {html.escape(msg)}<span class="todo">What to do: re-run the command it '
            "names (or `odin day` again); until then the table treats that stage as not run.</span></li>"
        )
    if items:
        sec = rep.section(f"Warnings ({len(items)})")
        sec.css_class = "warnings"
        sec.raw("<ul>" + "".join(items) + "</ul>")
    else:
        sec = rep.section("Warnings")
        sec.css_class = "warnings none"
        sec.text("No run failed and no stage reported a warning.")


def _consistency_section(rep, tests, joint_fit, n_runs):
    sec = rep.section("Parameter consistency")
    if not tests:
        sec.text(
            "No excitation run has its own fit (RUN/derived/fit/report.json) with fitted parameters, so "
            "the runs' parameters cannot be compared. `odin day` fits each excitation run on its own.",
            "missing",
        )
        return
    ref = tests[0]["reference"]
    kinds = sorted({t["covariance"] for t in tests})
    sec.text(
        f"Each excitation run is fitted on its own; per parameter group its estimate is compared with the "
        f"{ref}: chi-square d' C⁻¹ d of the difference d with the run's covariance C "
        f"({' and '.join(kinds)}), degrees of freedom = parameters compared. A run with p < {P_FLAG:g} "
        "disagrees with the day in that group. Using the run's covariance alone ignores the joint "
        "estimate's own (smaller) uncertainty and its correlation with the run: a flag is conservative."
    )
    if n_runs == 2:
        sec.text(
            "With two excitation runs the test shows reliably that they disagree, less reliably which one "
            "is off: the one farther from the joint estimate in its own standard errors is flagged. A third "
            "excitation run settles it."
        )
    flagged = [t for t in tests if t["flagged"]]
    if flagged:
        sec.items(
            f"{t['run']} disagrees in {t['group']} (chi-square {t['chi2']:.1f} on {t['dof']} degrees of "
            f"freedom, p = {t['p']:.2g}). Likely causes: {CAUSES}. Check that run before trusting the joint fit."
            for t in flagged
        )
    else:
        sec.text(f"No run disagrees with the {ref} in any group (every p ≥ {P_FLAG:g}).")
    sec.table(
        [
            {
                "group": t["group"],
                "run": t["run"],
                "parameters": ", ".join(t["parameters"]),
                "chi-square": Cell(f"{t['chi2']:.2f}", key="chi2"),
                "degrees of freedom": Cell(str(t["dof"])),
                "p": Cell(f"{t['p']:.3g}"),
                "verdict": Cell(
                    "disagrees" if t["flagged"] else "consistent",
                    css_class="flag" if t["flagged"] else "text",
                ),
            }
            for t in tests
        ],
        ["group", "run", "parameters", "chi-square", "degrees of freedom", "p", "verdict"],
    )
    for group in dict.fromkeys(t["group"] for t in tests):
        gt = [t for t in tests if t["group"] == group]
        sec.heading(f"Group {group}")
        names = list(dict.fromkeys(n for t in gt for n in t["parameters"]))
        rows = []
        for n in names:
            row = {"parameter": n}
            first = next(t["values"][n] for t in gt if n in t["values"])
            row[ref] = f"{first['reference']:.4g} ± {1.96 * first['reference_se']:.2g}"
            for t in gt:
                v = t["values"].get(n)
                row[t["run"]] = "–" if v is None else f"{v['value']:.4g} ± {1.96 * v['se']:.2g}"
            rows.append(row)
        sec.table(rows, ["parameter", ref] + [t["run"] for t in gt])
        if len(names) > 4:
            how = (
                f"each excitation run's estimate minus the {ref}'s (dots, beside each term) with its 95 % "
                f"interval, and the {ref}'s own interval around zero (squares)"
            )
        else:
            how = f"each excitation run's estimate (dot) with its 95 % interval and the {ref} (square, dotted line)"
        sec.image_bytes(
            _group_png(group, gt),
            f"Group {group}: {how}. A run whose intervals miss the reference by far, marked 'disagrees', saw "
            "a different vehicle in that run.",
            alt=f"group {group}",
        )


def write_day_report(day_dir, runs, joint_fit_dir, failures):
    """Write DAY_DIR/derived/day.html and day.csv as one output set (manifest ``day``).

    Parameters
    ----------
    day_dir : str or Path
        The day's folder.
    runs : list of dict
        ``{"name": str, "path": Path, "kind": "excitation" | "plan"}`` per run.
    joint_fit_dir : str or Path or None
        Folder of the joint fit (report.json); None or a folder without a trusted fit: the runs are
        compared with their inverse-variance mean.
    failures : dict
        Run name -> one-line error of the runs whose chain failed.

    Returns
    -------
    (html_path, csv_path)

    Raises
    ------
    ValueError
        `day_dir` is not a folder, a run entry lacks "name" or "path", or two runs have one name.
    """
    day = Path(day_dir)
    if not day.is_dir():
        raise ValueError(f"{day}: the day folder does not exist")
    for r in runs:
        if not isinstance(r, dict) or "name" not in r or "path" not in r:
            raise ValueError(f"day report: a run must be a dict with 'name' and 'path', got {r!r}")
    names = [r["name"] for r in runs]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"day report: two runs are named {', '.join(twice)} (run names must be unique)")
    derived = day / "derived"
    outdated = []
    joint_fit, joint_dir = None, None
    if joint_fit_dir is not None:
        joint_dir = Path(joint_fit_dir)
        joint_fit = _trusted(joint_dir / "report.json", joint_dir, "fit", outdated, "joint fit")
    rows, documents, run_outdated = day_rows(runs, joint_fit, failures, derived)
    outdated = run_outdated + outdated
    excitation = [r["name"] for r in runs if r.get("kind") == "excitation"]
    run_fits = {n: documents[n]["fit"] for n in excitation if documents[n]["fit"] is not None}
    tests = consistency(run_fits, joint_fit)
    for row in rows:
        row["inconsistent_groups"] = " ".join(
            t["group"] for t in tests if t["run"] == row["name"] and t["flagged"]
        )
    sensors = list(dict.fromkeys(s for r in rows for s in r.get("_sensors", {})))

    rep = Report(f"ODIN day report: {day.resolve().name}")
    rep.subtitle = (
        f"Day folder {day}; {len(runs)} runs ({len(excitation)} excitation), {len(failures or {})} failed; "
        f"joint fit {joint_dir if joint_fit is not None else '(none)'}. The run names link to each run's "
        "report."
    )
    _warnings_box(rep, rows, joint_fit, outdated)
    sec = rep.section("Runs")
    sec.text(
        "One row per run. Final errors are the vehicle's against the plan's target at the end of the plan "
        "(odin compare); the hold-out error is the open-loop position prediction of the run a fit held out; "
        "an empty cell: that stage has not run for the run (or its outputs are out of date, see the warnings)."
    )
    sec.raw(f'<style>{_TABLE_CSS}</style><div class="day-runs">')
    sec.table([_page_row(r) for r in rows], [c[1] for c in _COLUMNS])
    sec.raw("</div>")
    sec.details(
        "What the columns are",
        lambda s: s.table([{"column": h, "what": w} for _, h, _, w in _COLUMNS], ["column", "what"]),
    )
    _consistency_section(rep, tests, joint_fit, len(run_fits))

    inputs = []
    for r in runs:
        d = Path(r["path"]) / "derived"
        for stage, p in (
            ("track", d / "track.json"),
            ("fuse", d / "fusion.json"),
            ("fit", d / "fit" / "report.json"),
            ("compare", d / "compare" / "metrics.json"),
            ("replan", d / "replan" / "replan.json"),
        ):
            if documents[r["name"]][stage] is not None:
                inputs.append(p)
    if joint_fit is not None:
        inputs.append(joint_dir / "report.json")
    options = {
        "runs": [{"name": r["name"], "path": str(r["path"]), "kind": r.get("kind")} for r in runs],
        "failures": dict(failures or {}),
        "joint_fit_dir": None if joint_dir is None else str(joint_dir),
    }
    with stage_outputs(derived, "day", inputs=inputs, options=options) as out:
        rep.write(out.path("day.html"))
        out.path("day.csv").write_text(_csv_text(rows, sensors), encoding="utf-8")
    return derived / "day.html", derived / "day.csv"
