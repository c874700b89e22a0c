"""One self-contained HTML page per run: figures embedded, tables, nothing fetched.

The standard call::

    page = Report("stpp2-demo")
    sec = page.section("Tracking quality")
    sec.table([{"metric": "tracked frames", "value": "99.8 %"}])
    sec.image("RUN/derived/compare/channels.png", "measured vs prescribed")
    page.write("RUN/derived/report.html")

``build_run_report(run_dir)`` assembles the standard page from whatever the stages wrote into
RUN/derived/ (calibration residuals, tracking quality, fusion diagnostics, fitted parameters with
intervals, plan vs measured, replan); a stage that has not run is listed as such.
"""

from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass, field
from pathlib import Path

from odin_id.fileio import atomic_write_text
from odin_id.stage_warnings import collect_warnings

__all__ = ["Report", "Section", "build_run_report"]

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { border-bottom: 2px solid #246; } h2 { color: #246; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 3px 8px; text-align: right; }
th { background: #eef; } td:first-child, th:first-child { text-align: left; }
figure { margin: 0.8em 0; } figcaption { font-size: 0.85em; color: #555; }
img { max-width: 100%; border: 1px solid #ddd; }
.missing { color: #a40; font-style: italic; } .flag { color: #a40; font-weight: bold; }
.warnings { border: 2px solid #c60; background: #fff4e5; padding: 0.2em 1em; margin: 1em 0; }
.warnings h2 { color: #a40; margin-top: 0.4em; } .warnings li { margin: 0.3em 0; }
.warnings.none { border-color: #6a6; background: #f2fbf2; } .warnings.none h2 { color: #363; }
"""


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    if v is None:
        return "–"
    return str(v)


@dataclass
class Section:
    """A titled part of the page: paragraphs, tables and embedded PNG figures, in order."""

    title: str
    parts: list = field(default_factory=list)
    css_class: str = None

    def items(self, lines):
        """Add a bulleted list of plain-text lines."""
        self.parts.append("<ul>" + "".join(f"<li>{html.escape(t)}</li>" for t in lines) + "</ul>")

    def text(self, text, css_class=None):
        cls = f' class="{css_class}"' if css_class else ""
        self.parts.append(f"<p{cls}>{html.escape(text)}</p>")

    def table(self, rows, columns=None):
        """Add a table from a list of dicts (or a DataFrame); `columns` picks and orders them."""
        if hasattr(rows, "to_dict"):
            rows = rows.to_dict(orient="records")
        rows = list(rows)
        if not rows:
            self.text("(no rows)", "missing")
            return
        columns = columns or list(rows[0].keys())
        head = "".join(f"<th>{html.escape(str(c))}</th>" for c in columns)
        body = "".join(
            "<tr>" + "".join(f"<td>{html.escape(_fmt(r.get(c)))}</td>" for c in columns) + "</tr>"
            for r in rows
        )
        self.parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")

    def image(self, path, caption=""):
        """Embed a PNG file (base64 data URI: the page needs no other file)."""
        data = Path(path).read_bytes()
        if data[:8] != b"\x89PNG\r\n\x1a\n":
            raise ValueError(f"{path}: only PNG figures can be embedded")
        uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
        cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
        self.parts.append(
            f'<figure><img src="{uri}" alt="{html.escape(caption or Path(path).name)}">{cap}</figure>'
        )


@dataclass
class Report:
    """An HTML page made of sections."""

    title: str
    sections: list = field(default_factory=list)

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
        return (
            f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(self.title)}'
            f"</title><style>{_CSS}</style></head><body><h1>{html.escape(self.title)}</h1>{body}</body></html>\n"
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


def _images(sec, folder, captions):
    for name, cap in captions.items():
        f = Path(folder) / name
        if f.exists():
            sec.image(f, cap)


def _warnings_box(rep, documents):
    """The first section: every stage's warnings (:func:`odin_id.stage_warnings.collect_warnings`)."""
    found = collect_warnings(documents)
    if found:
        sec = rep.section(f"Warnings ({len(found)})")
        sec.css_class = "warnings"
        sec.items(f"{w['stage']}: [{w['code']}] {w['message']}" for w in found)
    else:
        sec = rep.section("Warnings")
        sec.css_class = "warnings none"
        sec.text("No stage reported a warning.")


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


def build_run_report(run_dir, title=None, extra_sections=(), fit_dir=None):
    """The standard report of a run folder, from what the stages wrote into RUN/derived/.

    Parameters
    ----------
    run_dir : str or Path
        The run folder.
    title : str, optional
        Page title (default: the folder's name).
    extra_sections : sequence of Section
        Appended at the end (e.g. the demo's summary).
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

    track = _load_json(d / "track.json")
    fusion = _load_json(d / "fusion.json")
    fit_dir = Path(fit_dir) if fit_dir is not None else d / "fit"
    fit = _load_json(fit_dir / "report.json")
    cmp = _load_json(d / "compare" / "metrics.json")
    replan = _load_json(d / "replan" / "replan.json")
    _warnings_box(rep, {"track": track, "fusion": fusion, "fit": fit, "compare": cmp, "replan": replan})

    sec = rep.section("Calibration and tracking")
    if track is None:
        sec.text("The tracker has not run (no derived/track.json).", "missing")
    else:
        _calibration_points(sec, track.get("calibration"))
        sec.table(_flat_rows(track))
        _images(sec, d, {"track.png": "tracked path", "track_quality.png": "tracking quality"})

    sec = rep.section("Fusion diagnostics")
    if fusion is None:
        sec.text("Fusion has not run (no derived/fusion.json).", "missing")
    else:
        sec.table(_flat_rows(fusion))
        _images(sec, d, {"fusion.png": "smoothed states", "fusion_residuals.png": "innovations"})

    sec = rep.section("Fitted parameters")
    if fit is None:
        sec.text(f"No fit (no {fit_dir / 'report.json'}).", "missing")
    else:
        sec.text(f"Fit written to {fit_dir}.")
        params = fit.get("parameters")
        if isinstance(params, list) and params and isinstance(params[0], dict):
            sec.table(params)
        elif isinstance(params, dict):
            sec.table(
                [{"parameter": k, **(v if isinstance(v, dict) else {"value": v})} for k, v in params.items()]
            )
        sec.table(_flat_rows({k: v for k, v in fit.items() if k != "parameters"}))
        for png in sorted(fit_dir.glob("*.png")):
            sec.image(png, png.stem.replace("_", " "))

    sec = rep.section("Plan vs measured")
    if cmp is None:
        sec.text("No comparison (no derived/compare/metrics.json).", "missing")
    else:
        rows = []
        for src, m in cmp.get("channels", {}).items():
            for ch, v in m.items():
                rows.append({"source": src, "channel": ch, **v})
        if rows:
            sec.table(rows, ["source", "channel", "rmse", "max_abs", "end", "time_to_target_s", "unit"])
        if "prediction_rmse" in cmp:
            sec.table(
                [{"model": k, "position prediction RMSE [m]": v} for k, v in cmp["prediction_rmse"].items()]
            )
        _images(
            sec,
            d / "compare",
            {
                "channels.png": "measured (solid), prescribed (dashed), predicted (dotted)",
                "controls.png": "six DOF controls",
                "path.png": "top-down path",
            },
        )

    sec = rep.section("Replan with the refit model")
    if replan is None:
        sec.text("No replan (no derived/replan/replan.json).", "missing")
    else:
        sec.table(_flat_rows(replan))
    rep.sections.extend(extra_sections)
    return rep
