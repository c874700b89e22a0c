"""One self-contained HTML page per run: the answers first, figures embedded, diagnostics folded away.

The standard call::

    page = Report("stpp2-demo")
    sec = page.section("Tracking quality")
    sec.table([{"metric": "tracked frames", "value": "99.8 %"}])
    sec.image("RUN/derived/compare/channels.png", "Measured against prescribed pose; read ...")
    page.write("RUN/derived/report.html")

``build_run_report(run_dir)`` assembles the standard page from whatever the stages wrote into
RUN/derived/, in this order:

1. the warnings of every stage (:func:`odin_id.stage_warnings.collect_warnings`), each with what to do;
2. the answers: did the vehicle follow the plan (derived/compare/metrics.json "following"), what did the
   refit change (fit/report.json, per parameter group), what does the replan give (replan/replan.json,
   the old plan's miss on the refit model split by group);
3. the figures, each with a caption saying what it shows and how to read it: the pool-frame path and the
   pose time series interactive (Plotly, plotly.js inlined: the page fetches nothing) with static PNGs
   for printing, the controls, the old against the new plan, the parameter change per group;
4. calibration, tracking and fusion in short tables;
5. diagnostics in collapsed ``<details>``: clock details, set-up timings, noise settings, the whole
   parameter table, the raw JSON.

A stage that has not run is named with the command that makes it. Angles are shown in degrees (the
files keep radians).
"""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from odin_id.comparison import POOL_AXES, SERIES, describe_following, describe_miss
from odin_id.fileio import atomic_write_text
from odin_id.stage_outputs import require_outputs
from odin_id.stage_warnings import collect_warnings

__all__ = ["Report", "Section", "Cell", "build_run_report", "WARNING_ADVICE", "FIGURE_CAPTIONS"]

_CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1100px; padding: 0 1em; color: #222;
       line-height: 1.4; }
h1 { border-bottom: 2px solid #246; font-size: 1.6em; } h2 { color: #246; margin-top: 1.6em; }
h3 { color: #246; margin: 1.1em 0 0.3em; }
.scroll { overflow-x: auto; max-width: 100%; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 3px 8px; text-align: right; vertical-align: top; }
th { background: #eef; text-align: left; } td:first-child { text-align: left; }
td.text { text-align: left; }
figure { margin: 1em 0; } figcaption { font-size: 0.88em; color: #444; margin-top: 0.3em; }
img { max-width: 100%; height: auto; border: 1px solid #ddd; }
.plotly-box { width: 100%; border: 1px solid #ddd; }
.missing { color: #a40; font-style: italic; } .flag { color: #a40; font-weight: bold; }
.warnings { border: 2px solid #c60; background: #fff4e5; padding: 0.2em 1em; margin: 1em 0; }
.warnings h2 { color: #a40; margin-top: 0.4em; } .warnings li { margin: 0.4em 0; }
.warnings .todo { display: block; color: #333; }
.warnings.none { border-color: #6a6; background: #f2fbf2; } .warnings.none h2 { color: #363; }
.answers { border: 1px solid #246; background: #f6f8fc; padding: 0.2em 1em 0.6em; }
.answers ul { margin: 0.3em 0; }
details { margin: 0.5em 0; border: 1px solid #ccc; padding: 0.3em 0.8em; }
summary { cursor: pointer; font-weight: bold; color: #246; }
pre { white-space: pre-wrap; word-break: break-all; font-size: 0.8em; background: #f7f7f7; padding: 0.5em; }
"""

WARNING_ADVICE = {
    "calibration-unverified": "Add calibration markings until at least 6 pool-surface points are known "
    "(`odin calibrate RUN`), then run `odin track RUN` again.",
    "calibration-residual": "Check the flagged point in `odin calibrate RUN` (a wrong click or a wrong pool "
    "coordinate), fix or drop it, then track again.",
    "lens-distortion-unknown": "Measure the lens on a checkerboard with `odin lens` and name the lens file in "
    "experiment.toml ([camera] lens), then track again.",
    "camera-position-mismatch": "Check [camera] position_m in experiment.toml against the pose estimated from "
    "the markings (Calibration and tracking below).",
    "camera-pose-uncertain": "Add markings spread over the whole pool (`odin calibrate RUN`).",
    "clock-uncertain": "Look at the clock evidence (Diagnostics, clock); if the video's start on the vehicle "
    "clock is known, give it with `odin track RUN --video-start S`.",
    "frame-times-invented": "Record with a camera or container that keeps frame timestamps; the frame times "
    "here are nominal.",
    "frames-dropped": "Check the camera's recording settings (bit rate, storage speed); the tracker uses the "
    "real timestamps, so the times stay right, but samples are missing.",
    "frames-lost": "Look at the overlay video (`odin track RUN --overlay`) where the vehicle was lost; improve "
    "the lighting or the contrast of the vehicle against the floor.",
    "unknown-key": "Correct the key's spelling in experiment.toml or plan.json (it is ignored as it is).",
    "voltage-outside-map": "The thruster maps do not cover these commands: measure the maps over the range used, "
    "or keep the commands inside it.",
    "fusion-samples-rejected": "Look at the fusion residuals; check the sensor's noise settings ([fusion] of "
    "experiment.toml) or estimate them with `odin fuse RUN --estimate-noise`.",
    "fit-windows-diverged": "The fit left those windows out: check the measurements there, or fit with shorter "
    "windows (`odin fit --window S`).",
    "parameters-weak": "Record an excitation run that moves the weak terms (see the parameter table), or fix "
    "their groups (`odin fit --fix GROUP`).",
    "fit-worse-than-start": "Do not use the refit: check the hold-out run and the fit's residuals, or fit on "
    "more or richer runs.",
    "plan-constraints-unmet": "Do not run the new plan as it is: replan with more multi-starts "
    "(`odin replan RUN --starts N`) or another method (`--method nlp`).",
    "recording-shorter-than-plan": "Record until the plan has ended (camera and logger), or check the plan "
    "start ([run] plan_start_s); the numbers cover the recorded part only.",
}
"""What to do about each warning code, shown under the warning in the report's box."""

FIGURE_CAPTIONS = {
    "path": "Top view of the pool (x along the pool to the right, y across it downwards, as the camera sees "
    "it): where the vehicle went (measured) against where the plan sends it (prescribed) and where the "
    "Table 2 and the refit model say the logged commands take it. A refit curve closer to the measured "
    "one than the Table 2 curve means the refit explains the run better. Start: dot; target: cross.",
    "channels": "Pose against time in the plan frame (positions in m, angles in deg): measured, prescribed "
    "and both predictions for b1, b2, b3 (position from the start along the start heading, across it, "
    "depth change) and roll, pitch, yaw. The gap between measured and prescribed at the right edge is the "
    "final error of the headline.",
    "controls": "The six DOF controls (forces in N, torques in N m) against time: the plan's (prescribed) "
    "and those the logged thruster voltages produced through the refit thruster maps. A gap means the "
    "vehicle was not commanded what the plan asked.",
    "plans": "The old against the new plan. Top: the paths seen from above in the plan frame (from the "
    "start, y downwards): the old plan on the model it was made for, the old plan on the refit model "
    "(where it would really end: the miss the replan removes) and the new plan on the refit model. "
    "Below: the six DOF controls of both plans against time.",
    "parameters": "Refit change per parameter group, each panel on its own scale: the refit value against "
    "the start (Table 2) value in %, with its 95 % interval. Hollow markers are weakly identified or "
    "unidentifiable terms; intervals beyond ±100 % end in an arrow. An interval that contains 0 means "
    "the data do not show a change.",
    "holdout.png": "The held-out run (not fitted on), predicted open loop in windows from its measured "
    "start: measured x, y and depth against the start and the refit parameters. The refit curve should "
    "lie on the measured points.",
    "residuals.png": "Output-error residuals of the fit (measured minus model) per channel against time, in cm "
    "and deg. They should scatter around zero without structure; a drift or a step points to a model or "
    "clock problem there.",
    "track.png": "The tracked path of the vehicle in the pool frame.",
    "track_quality.png": "Tracking quality per frame (detector confidence and lost frames).",
    "fusion.png": "The smoothed states of the fusion against time.",
    "fusion_residuals.png": "The fusion's innovations per sensor: they should scatter around zero.",
}
"""Caption of each figure the report shows (key: figure name or file name)."""

_DEG = 180.0 / np.pi


@dataclass(frozen=True)
class Cell:
    """A table cell with a display text and, for a headline number, the key it comes from.

    ``key`` (e.g. "compare.following.final_position_error_m") and ``scale`` (the factor from the file's
    unit to the displayed one) become data attributes, so that tests can compare the page with the files.
    """

    text: str
    key: str = None
    scale: float = 1.0
    css_class: str = None

    def html(self):
        attrs = ""
        if self.key:
            attrs += f' data-key="{html.escape(self.key)}" data-scale="{self.scale!r}"'
        if self.css_class:
            attrs += f' class="{self.css_class}"'
        return f"<td{attrs}>{html.escape(self.text)}</td>"


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    if v is None:
        return "–"
    return str(v)


def _cell(v):
    if isinstance(v, Cell):
        return v.html()
    cls = ' class="text"' if isinstance(v, str) else ""
    return f"<td{cls}>{html.escape(_fmt(v))}</td>"


@dataclass
class Section:
    """A titled part of the page: paragraphs, tables, figures and folded details, in order."""

    title: str
    parts: list = field(default_factory=list)
    css_class: str = None

    def items(self, lines):
        """Add a bulleted list of plain-text lines."""
        self.parts.append("<ul>" + "".join(f"<li>{html.escape(t)}</li>" for t in lines) + "</ul>")

    def text(self, text, css_class=None):
        cls = f' class="{css_class}"' if css_class else ""
        self.parts.append(f"<p{cls}>{html.escape(text)}</p>")

    def heading(self, text):
        self.parts.append(f"<h3>{html.escape(text)}</h3>")

    def raw(self, markup):
        """Add markup as it is (the report's own HTML only)."""
        self.parts.append(markup)

    def table(self, rows, columns=None):
        """Add a table from a list of dicts (or a DataFrame); `columns` picks and orders them.

        Values may be :class:`Cell` objects. Wide tables scroll inside their box, never the page.
        """
        if hasattr(rows, "to_dict"):
            rows = rows.to_dict(orient="records")
        rows = list(rows)
        if not rows:
            self.text("(no rows)", "missing")
            return
        columns = columns or list(rows[0].keys())
        head = "".join(f"<th>{html.escape(str(c))}</th>" for c in columns)
        body = "".join("<tr>" + "".join(_cell(r.get(c)) for c in columns) + "</tr>" for r in rows)
        self.parts.append(
            f'<div class="scroll"><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>'
        )

    def image(self, path, caption=""):
        """Embed a PNG file (base64 data URI: the page needs no other file)."""
        data = Path(path).read_bytes()
        if data[:8] != b"\x89PNG\r\n\x1a\n":
            raise ValueError(f"{path}: only PNG figures can be embedded")
        self.image_bytes(data, caption, alt=Path(path).name)

    def image_bytes(self, data, caption, alt="figure"):
        """Embed PNG bytes with a caption."""
        uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        self.parts.append(f'<figure><img src="{uri}" alt="{html.escape(caption or alt)}">{cap}</figure>')

    def interactive(self, div, caption):
        """Add an interactive (Plotly) figure: the <div> of :func:`odin_id.stages.report_figures.plotly_div`."""
        self.parts.append(
            f'<figure class="interactive"><div class="plotly-box">{div}</div>'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )

    def details(self, summary, build):
        """Add a collapsed <details> block; `build(section)` fills it like a section."""
        inner = Section(summary)
        build(inner)
        self.parts.append(
            f"<details><summary>{html.escape(summary)}</summary>{''.join(inner.parts)}</details>"
        )


@dataclass
class Report:
    """An HTML page made of sections."""

    title: str
    sections: list = field(default_factory=list)
    subtitle: str = ""

    def section(self, title):
        s = Section(title)
        self.sections.append(s)
        return s

    def to_html(self):
        body = "".join(
            (f'<section class="{s.css_class}">' if s.css_class else "<section>")
            + f"<h2>{html.escape(s.title)}</h2>{''.join(s.parts)}</section>"
            for s in self.sections
        )
        head = ""
        if 'class="interactive"' in body:
            from odin_id.stages.report_figures import plotly_bundle

            head = plotly_bundle()
        sub = f"<p>{html.escape(self.subtitle)}</p>" if self.subtitle else ""
        return (
            '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{html.escape(self.title)}</title><style>{_CSS}</style>{head}</head>"
            f"<body><h1>{html.escape(self.title)}</h1>{sub}{body}</body></html>\n"
        )

    def write(self, path):
        atomic_write_text(path, self.to_html())
        return Path(path)


def _load_json(path):
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        return None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None


def _flat_rows(d, prefix=""):
    """Rows {item, value} for the scalar leaves of a nested dict (lists of numbers joined)."""
    rows = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            rows += _flat_rows(v, key + ".")
        elif isinstance(v, list):
            if all(isinstance(x, (int, float)) for x in v) and len(v) <= 12:
                rows.append({"item": key, "value": ", ".join(_fmt(float(x)) for x in v)})
        else:
            rows.append({"item": key, "value": v})
    return rows


def _num(value, digits, unit="", key=None, scale=1.0, css_class=None, signed=False):
    """A Cell showing ``value * scale`` with `digits` decimals and a unit; "–" for None."""
    if value is None:
        return Cell("–", None, scale, css_class)
    text = f"{value * scale:{'+' if signed else ''}.{digits}f}" + (f" {unit}" if unit else "")
    return Cell(text, key, scale, css_class)


def _missing(sec, what, command):
    sec.text(f"{what} Run {command} to make it.", "missing")


# -- sections ---------------------------------------------------------------------------------------


def _trusted(path, folder, stage, outdated):
    """The stage's JSON document at `path`, or None when the stage did not run or its set is not to be
    trusted (no manifest, or changed since: :func:`odin_id.stage_outputs.require_outputs`'s message is
    added to `outdated`)."""
    doc = _load_json(path)
    if doc is None:
        return None
    try:
        require_outputs(folder, stage)
    except ValueError as exc:
        outdated.append(" ".join(str(exc).split()))
        return None
    return doc


def _warnings_box(rep, documents, outdated=()):
    """The first section: every stage's warnings (:func:`odin_id.stage_warnings.collect_warnings`), and
    the outputs not shown because they are out of date."""
    found = collect_warnings(documents)
    if found or outdated:
        sec = rep.section(f"Warnings ({len(found) + len(outdated)})")
        sec.css_class = "warnings"
        lis = [
            f'<li><b>not shown</b>: {html.escape(msg)}<span class="todo">What to do: re-run the command '
            "it names; until then the page treats that stage as not run.</span></li>"
            for msg in outdated
        ]
        for w in found:
            todo = WARNING_ADVICE.get(w["code"], "")
            lis.append(
                f"<li><b>{html.escape(w['stage'])}</b> [{html.escape(w['code'])}]: {html.escape(w['message'])}"
                + (f'<span class="todo">What to do: {html.escape(todo)}</span>' if todo else "")
                + "</li>"
            )
        sec.raw("<ul>" + "".join(lis) + "</ul>")
    else:
        sec = rep.section("Warnings")
        sec.css_class = "warnings none"
        sec.text("No stage reported a warning.")


def _answer_following(sec, cmp, has_plan, run):
    sec.heading("Did the vehicle follow the plan?")
    if cmp is None or not isinstance(cmp.get("following"), dict):
        if not has_plan:
            _missing(
                sec,
                "This run has no plan (no plan.json and none named in experiment.toml), so there is nothing "
                "to follow.",
                f"`odin compare {run} --plan PLAN.json` with the plan that was run",
            )
        else:
            _missing(
                sec,
                "No comparison of the plan with the measured run (no derived/compare/metrics.json).",
                f"`odin fuse {run}` and then `odin compare {run}`",
            )
        return
    f = cmp["following"]
    sec.items(describe_following(f))
    k = "compare.following."
    pool = f.get("final_position_error_pool_m") or [None] * 3
    reached = f.get("target_reached_s")
    rows = [
        {
            "quantity": "final position error (distance to the target)",
            "value": _num(f["final_position_error_m"], 2, "m", k + "final_position_error_m"),
        },
        {
            "quantity": "  of it along / across the way to the target (+ beyond, + right)",
            "value": Cell(
                "–"
                if f.get("final_along_travel_m") is None
                else f"{f['final_along_travel_m']:+.2f} m / {f['final_across_travel_m']:+.2f} m"
            ),
        },
        {
            "quantity": "  of it in the pool frame: x along, y across, z down",
            "value": Cell(
                "–" if pool[0] is None else f"{pool[0]:+.2f} m, {pool[1]:+.2f} m, {pool[2]:+.2f} m"
            ),
        },
        {
            "quantity": "final yaw error",
            "value": _num(f["final_yaw_error_rad"], 1, "deg", k + "final_yaw_error_rad", _DEG, signed=True),
        },
        {
            "quantity": "path deviation from the prescribed trajectory, RMSE",
            "value": _num(f["path_deviation_rmse_m"], 2, "m", k + "path_deviation_rmse_m"),
        },
        {
            "quantity": "path deviation from the prescribed trajectory, max",
            "value": _num(f["path_deviation_max_m"], 2, "m", k + "path_deviation_max_m"),
        },
        {
            "quantity": "target reached at (and stayed)",
            "value": _num(reached, 1, "s", k + "target_reached_s")
            if reached is not None
            else Cell("not reached", css_class="flag"),
        },
        {"quantity": "plan time", "value": _num(f["plan_time_s"], 1, "s", k + "plan_time_s")},
    ]
    if not f.get("complete", True):
        rows.append(
            {
                "quantity": "compared over (the recording ends before the plan)",
                "value": _num(f["compared_s"], 1, "s", k + "compared_s", css_class="flag"),
            }
        )
    sec.table(rows, ["quantity", "value"])


def _change_text(row, change_pct):
    """The change column: percent of the Table 2 value; for the centre of buoyancy (values near zero,
    where a percentage says little) the shift in millimetres."""
    if change_pct is None:
        return "–"
    if row.get("group") == "cb" and row.get("value") is not None and row.get("start") is not None:
        return f"{1e3 * (row['value'] - row['start']):+.2f} mm"
    return f"{change_pct:+.1f} %"


def _group_rows(params):
    """One row per model parameter (grouped) and one per thruster map, for the answers table."""
    from odin_id.stages.report_figures import relative_change

    rows = []
    model = [r for r in params if not str(r.get("group", "")).startswith("thrusters")]
    for r in model:
        c, lo, hi = relative_change(r)
        flag = r.get("identifiability")
        weak = flag in ("weak", "unidentifiable")
        interval = (
            f"{r['ci_low']:.4g} … {r['ci_high']:.4g}"
            if r.get("ci_low") is not None and r.get("ci_high") is not None
            else "–"
        )
        rows.append(
            {
                "group": r.get("group"),
                "parameter": f"{r['name']} [{r.get('unit', '')}]",
                "Table 2": _fmt(r.get("start")),
                "refit": _fmt(r.get("value")),
                "95 % interval": interval,
                "change": Cell(_change_text(r, c)),
                "identifiability": Cell(
                    flag + (" (weak: do not rely on it)" if weak else ""), css_class="flag" if weak else None
                ),
            }
        )
    groups = list(
        dict.fromkeys(r["group"] for r in params if str(r.get("group", "")).startswith("thrusters."))
    )
    for g in groups:
        members = [r for r in params if r.get("group") == g and r.get("fitted")]
        if not members:
            continue
        ch = [relative_change(r)[0] for r in members]
        ch = [c for c in ch if c is not None]
        flags = [r.get("identifiability") for r in members]
        weak = [r["name"] for r in members if r.get("identifiability") in ("weak", "unidentifiable")]
        rows.append(
            {
                "group": g,
                "parameter": f"thrust map, {len(members)} voltages [N]",
                "Table 2": "map",
                "refit": "map",
                "95 % interval": "per voltage (Diagnostics)",
                "change": Cell(f"{min(ch):+.1f} … {max(ch):+.1f} %" if ch else "–"),
                "identifiability": Cell(
                    (f"weak: {', '.join(weak)}" if weak else ", ".join(sorted(set(flags)))),
                    css_class="flag" if weak else None,
                ),
            }
        )
    return rows


def _answer_refit(sec, fit, fit_dir, run):
    sec.heading("What did the refit change?")
    if fit is None:
        _missing(
            sec,
            f"No fit (no {fit_dir / 'report.json'}).",
            f"`odin fit {run}` (after `odin fuse`), or show a fit of another run with "
            f"`odin report {run} --fit FIT_DIR`",
        )
        return
    params = fit.get("parameters") if isinstance(fit.get("parameters"), list) else []
    start = (fit.get("start_params") or {}).get("name", "start")
    weak, unid = fit.get("weak") or [], fit.get("unidentifiable") or []
    lines = [f"Refit from {start} on {', '.join(Path(r).name for r in fit.get('runs', [])) or 'the runs'}."]
    if weak or unid:
        lines.append(
            f"Weakly identified: {', '.join(weak) or 'none'}; unidentifiable (kept at the start value): "
            f"{', '.join(unid) or 'none'}. They are marked in the table, not hidden."
        )
    ho = fit.get("holdout") or {}
    pos = ho.get("position_rmse_fused_m") or ho.get("position_rmse_m")
    if pos:
        lines.append(
            f"Held-out run {Path(ho.get('run', '')).name}: position prediction RMSE {pos['refit']:.3f} m with "
            f"the refit against {pos['start']:.3f} m with {start} ({ho.get('horizon_s', 0):.0f} s windows)."
        )
    sec.items(lines)
    if params:
        sec.table(
            _group_rows(params),
            ["group", "parameter", "Table 2", "refit", "95 % interval", "change", "identifiability"],
        )


def _answer_replan(sec, replan, run, has_fit):
    sec.heading("What does the replan give?")
    if replan is None:
        _missing(
            sec,
            "No replan (no derived/replan/replan.json).",
            f"`odin replan {run}`" + ("" if has_fit else " (after `odin fit`, or with --params P.toml)"),
        )
        return
    old, new = replan.get("original_miss_on_refit_model"), replan.get("new_miss_on_refit_model")
    t_old, t_new = replan.get("original_time_s"), replan.get("new_time_s")
    lines = [f"New plan: {t_new:.2f} s against {t_old:.2f} s of the old plan ({t_new - t_old:+.2f} s)."]
    if isinstance(old, dict):
        lines.append(f"The old plan on the refit model misses the target by {describe_miss(old)}.")
    if isinstance(new, dict):
        lines.append(f"The new plan on the refit model misses it by {describe_miss(new)}.")
    sec.items(lines)
    if isinstance(old, dict):
        k = "replan.original_miss_on_refit_model."
        kn = "replan.new_miss_on_refit_model."
        new = new if isinstance(new, dict) else {}
        rows = [
            {
                "": "plan time",
                "old plan": _num(t_old, 2, "s", "replan.original_time_s"),
                "new plan": _num(t_new, 2, "s", "replan.new_time_s"),
            },
            {
                "": "miss on the refit model: position",
                "old plan": _num(old["position_m"], 3, "m", k + "position_m"),
                "new plan": _num(new.get("position_m"), 3, "m", kn + "position_m"),
            },
            {
                "": "attitude",
                "old plan": _num(old["attitude_rad"], 2, "deg", k + "attitude_rad", _DEG),
                "new plan": _num(new.get("attitude_rad"), 2, "deg", kn + "attitude_rad", _DEG),
            },
            {
                "": "velocity",
                "old plan": _num(old["velocity_mps"], 3, "m/s", k + "velocity_mps"),
                "new plan": _num(new.get("velocity_mps"), 3, "m/s", kn + "velocity_mps"),
            },
            {
                "": "rates",
                "old plan": _num(old["rates_radps"], 2, "deg/s", k + "rates_radps", _DEG),
                "new plan": _num(new.get("rates_radps"), 2, "deg/s", kn + "rates_radps", _DEG),
            },
        ]
        sec.table(rows, ["", "old plan", "new plan"])
    elif "original_end_error_on_refit_model" in replan:
        sec.text(
            "This replan.json is from an older version (one max-norm over twelve states of mixed units); "
            f"run `odin replan {run}` again for the miss split by position, attitude, velocity and rates.",
            "missing",
        )


def _calibration_points(sec, cal):
    """track.json's calibration checks: the pose and the leave-one-out miss of each point."""
    if not isinstance(cal, dict):
        return
    pose = cal.get("pose")
    if isinstance(pose, dict) and pose.get("position_m"):
        p, sd = pose["position_m"], pose.get("sd_m") or [None] * 3
        sec.text(
            f"Camera from the markings ({pose.get('source')} position used for refraction): x {p[0]:.3f} m, "
            f"y {p[1]:.3f} m, height {p[2]:.3f} m; 1 sd {', '.join(_fmt(v) for v in sd)} m"
            + (
                f"; {pose['distance_m']:.3f} m from the given position"
                if pose.get("distance_m") is not None
                else ""
            )
        )
    loo = cal.get("leave_one_out")
    if not isinstance(loo, dict) or not loo.get("loo_cm"):
        return
    pool = loo.get("pool_m") or []
    flagged = set(loo.get("flagged") or [])
    outliers = set(loo.get("outliers") or [])
    rows = []
    for i, miss in enumerate(loo["loo_cm"]):
        xy = pool[i] if i < len(pool) else (None, None)
        rows.append(
            {
                "point": i,
                "pool x [m]": xy[0],
                "pool y [m]": xy[1],
                "leave-one-out miss [cm]": miss,
                "noise explains [cm]": (loo.get("loo_explained_cm") or [None] * (i + 1))[i],
                "flag": ("flagged" if i in flagged else "") + (" outlier" if i in outliers else ""),
            }
        )
    sec.text(
        f"Leave-one-out check of the {loo.get('points')} calibration points (each predicted by the "
        f"others' homography): RMSE {_fmt(loo.get('loo_rmse_cm'))} cm, max {_fmt(loo.get('loo_max_cm'))} cm."
    )
    sec.table(rows)


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def _tracking(sec, track, run):
    if track is None:
        _missing(sec, "The tracker has not run (no derived/track.json).", f"`odin track {run}`")
        return
    cal, clk, summ = track.get("calibration") or {}, track.get("clock") or {}, track.get("summary") or {}
    rows = []

    def add(q, v):
        if v is not None:
            rows.append({"quantity": q, "value": Cell(v)})

    if cal.get("points") is not None:
        add("calibration points (inliers)", f"{cal.get('points')} ({cal.get('inliers', '–')})")
    if cal.get("rmse_px") is not None:
        add(
            "calibration residual RMSE / max",
            f"{cal['rmse_px']:.2f} / {cal.get('max_px', float('nan')):.2f} px",
        )
    if summ.get("tracked_fraction") is not None:
        add(
            "frames tracked",
            f"{summ.get('tracked', '–')} of {summ.get('frames', '–')} ({100 * summ['tracked_fraction']:.1f} %)",
        )
    elif track.get("tracked_fraction") is not None:
        add("frames tracked", f"{100 * track['tracked_fraction']:.1f} %")
    if clk.get("video_start_s") is not None:
        unc = clk.get("uncertainty_s")
        add(
            "video start on the vehicle clock",
            f"{clk['video_start_s']:.3f} s"
            + (f" ± {unc:.3f} s" if unc is not None else "")
            + f" ({clk.get('source', '')})",
        )
    vid = track.get("video") or {}
    if vid.get("frames"):
        add(
            "video",
            f"{vid.get('width')}×{vid.get('height')} px, {vid.get('fps')} fps, {vid.get('frames')} frames",
        )
    if rows:
        sec.table(rows, ["quantity", "value"])
    _calibration_points(sec, cal)


def _fusion(sec, fusion, run):
    if fusion is None:
        _missing(sec, "Fusion has not run (no derived/fusion.json).", f"`odin fuse {run}`")
        return
    sec.text(
        f"{fusion.get('method', 'fusion')}: {fusion.get('t_start_s', 0):.2f} … {fusion.get('t_end_s', 0):.2f} s "
        f"on the vehicle clock at {fusion.get('rate_hz', '–')} Hz."
    )
    src = fusion.get("sources")
    if isinstance(src, dict):
        rows = [
            {
                "sensor": k,
                "samples": v.get("samples"),
                "used": v.get("used"),
                "rejected by the gate": v.get("rejected_by_gate"),
                "normalised innovation RMS (≈ 1 if the noise settings fit)": v.get(
                    "normalised_innovation_rms"
                ),
            }
            for k, v in src.items()
            if isinstance(v, dict)
        ]
        sec.table(rows)


def _figures(rep, d, cmp, replan, fit, fit_dir, pool):
    from odin_id.stages import report_figures as rf

    sec = rep.section("Figures")
    cdir = d / "compare"
    series = rf.read_series(cdir / "series.csv") if cmp is not None else None
    sec.text(
        f"Pool frame in every top view: {POOL_AXES['note']}. Curves: "
        + "; ".join(f"{v['label']}" for k, v in SERIES.items() if k != "replanned")
        + " — the same colour and line in every figure. Interactive figures: drag to zoom, double-click to "
        "reset, click a legend entry to hide a curve; the static pictures below them are for printing."
    )
    shown = False
    if series is not None:
        sec.interactive(
            rf.plotly_div(rf.pool_path_figure(series, pool, (cmp or {}).get("target_pool_m")), "path"),
            FIGURE_CAPTIONS["path"] + " (interactive)",
        )
        sec.interactive(
            rf.plotly_div(rf.time_series_figure(series), "series", height="900px"),
            FIGURE_CAPTIONS["channels"] + " (interactive: zooming one panel zooms the time axis of all)",
        )
        shown = True
    for name in ("path", "channels", "controls"):
        f = cdir / f"{name}.png"
        if cmp is not None and f.exists():
            sec.image(f, FIGURE_CAPTIONS[name])
            shown = True
    if replan is not None and (d / "replan" / "plans.png").exists():
        sec.image(d / "replan" / "plans.png", FIGURE_CAPTIONS["plans"])
        shown = True
    if fit is not None:
        png = rf.parameter_groups_png(fit.get("parameters") or [])
        if png is not None:
            sec.image_bytes(png, FIGURE_CAPTIONS["parameters"], alt="parameters")
            shown = True
        for name in ("holdout.png", "residuals.png"):
            if (fit_dir / name).exists():
                sec.image(fit_dir / name, FIGURE_CAPTIONS[name])
                shown = True
    for name in ("track.png", "track_quality.png", "fusion.png", "fusion_residuals.png"):
        if (d / name).exists():
            sec.image(d / name, FIGURE_CAPTIONS[name])
            shown = True
    if not shown:
        sec.text(
            "No stage has written a figure yet: run `odin compare RUN`, `odin replan RUN` and `odin fit RUN` "
            "to make them.",
            "missing",
        )


def _diagnostics(rep, docs, fit):
    sec = rep.section("Diagnostics")
    sec.text("Details for checking a run that looks odd; click a line to open it.")
    track, fusion = docs.get("track"), docs.get("fusion")
    clock = _get(track, "clock")
    if isinstance(clock, dict):

        def clock_tables(s):
            s.table([{"item": k, "value": v} for k, v in clock.items() if not isinstance(v, (dict, list))])
            if isinstance(clock.get("details"), dict):
                s.table(_flat_rows(clock["details"]))

        sec.details("Video clock: how frame 0 was placed on the vehicle clock", clock_tables)
    marks = _get(track, "summary", "setup_marks_s")
    if isinstance(marks, dict):
        sec.details(
            "Tracker set-up timings",
            lambda s: s.table([{"step (done at)": k, "time since start [s]": v} for k, v in marks.items()]),
        )
    noise = _get(fusion, "noise")
    if isinstance(noise, dict):
        sec.details(
            "Fusion noise settings",
            lambda s: s.table(
                [{"setting": k, "value": v} for k, v in noise.items() if not isinstance(v, (dict, list))]
            ),
        )
    cn = _get(fit, "channel_noise")
    if isinstance(cn, dict):
        sec.details(
            "Fit channel noise (documented, estimated, used)",
            lambda s: s.table([{"channel": k, **v} for k, v in cn.items() if isinstance(v, dict)]),
        )
    params = _get(fit, "parameters")
    if isinstance(params, list) and params:
        cols = [
            "name",
            "unit",
            "group",
            "start",
            "value",
            "se",
            "ci_low",
            "ci_high",
            "identifiability",
            "note",
        ]
        sec.details(f"All {len(params)} fitted parameters (files' units)", lambda s: s.table(params, cols))
    for name, doc in docs.items():
        if doc is not None:
            text = json.dumps(doc, indent=1)
            sec.details(f"Raw JSON: {name}", lambda s, text=text: s.raw(f"<pre>{html.escape(text)}</pre>"))


def build_run_report(run_dir, title=None, extra_sections=(), fit_dir=None):
    """The standard report of a run folder, from what the stages wrote into RUN/derived/.

    Parameters
    ----------
    run_dir : str or Path
        The run folder.
    title : str, optional
        Page title (default: the folder's name).
    extra_sections : sequence of Section
        Shown right after the answers (e.g. the demo's summary).
    fit_dir : str or Path, optional
        Folder of the fit to show (default RUN/derived/fit; a fit made from another run, e.g. the
        excitation run, can be shown instead).

    Returns
    -------
    Report
    """
    run = Path(run_dir)
    d = run / "derived"
    rep = Report(title or f"ODIN run report: {run.name}")
    fit_dir = Path(fit_dir) if fit_dir is not None else d / "fit"
    rep.subtitle = f"Run folder {run}; fit shown from {fit_dir}."
    # a stage's JSON is shown only through its manifest: files without one, or whose inputs changed since,
    # are treated as not run (odin_id.stage_outputs), and the box at the top says which and why
    outdated = []
    docs = {
        "track": _trusted(d / "track.json", d, "track", outdated),
        "fusion": _trusted(d / "fusion.json", d, "fuse", outdated),
        "fit": _trusted(fit_dir / "report.json", fit_dir, "fit", outdated),
        "compare": _trusted(d / "compare" / "metrics.json", d / "compare", "compare", outdated),
        "replan": _trusted(d / "replan" / "replan.json", d / "replan", "replan", outdated),
    }
    track, fusion, fit, cmp, replan = docs.values()
    _warnings_box(rep, docs, outdated)

    has_plan, pool = _run_facts(run)
    sec = rep.section("The answers")
    sec.css_class = "answers"
    _answer_following(sec, cmp, has_plan, run)
    _answer_refit(sec, fit, fit_dir, run)
    _answer_replan(sec, replan, run, fit is not None)
    rep.sections.extend(extra_sections)

    _figures(rep, d, cmp, replan, fit, fit_dir, pool)
    _tracking(rep.section("Calibration and tracking"), track, run)
    _fusion(rep.section("Fusion"), fusion, run)
    _diagnostics(rep, docs, fit)
    return rep


def _run_facts(run):
    """(has a plan, pool size (L, W)) of a run folder; tolerant of a folder without experiment.toml."""
    from odin_id.runs import read_experiment

    try:
        exp = read_experiment(run)
    except ValueError:
        return (run / "plan.json").exists(), (25.0, 16.0)
    plan = exp.plan_path or exp.run_dir / "plan.json"
    pool = (exp.pool.length_m, exp.pool.width_m) if exp.pool else (25.0, 16.0)
    return Path(plan).exists(), pool
