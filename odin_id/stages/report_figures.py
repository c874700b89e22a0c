"""The report's own figures: interactive Plotly versions of the comparison, the parameter change per group.

The standard calls::

    series = read_series("RUN/derived/compare/series.csv")        # dict of columns
    html = plotly_div(pool_path_figure(series, (25.0, 16.0)), "path")   # a <div> for the page
    png = parameter_groups_png(report_json["parameters"])         # PNG bytes (None if nothing fitted)

Every curve has the look of :data:`odin_id.comparison.SERIES` and every top view the pool frame of
:data:`odin_id.comparison.POOL_AXES` (y downwards), as in the static figures. Plotly is imported when a
figure is made; the page inlines plotly.js once (:func:`plotly_bundle`), so it fetches nothing.
"""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from odin_id.comparison import CHANNELS, POOL_AXES, SERIES

__all__ = [
    "read_series",
    "series_sources",
    "pool_path_figure",
    "time_series_figure",
    "plotly_div",
    "plotly_bundle",
    "parameter_groups_png",
    "relative_change",
]

_SOURCES = ("measured", "prescribed", "table2", "refit")


def read_series(path):
    """series.csv of `odin compare` as a dict of NumPy columns (None if the file does not exist)."""
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        return None
    return {c: df[c].to_numpy(dtype=float) for c in df.columns}


def series_sources(series):
    """The curves series.csv holds, in drawing order."""
    return [s for s in _SOURCES if f"{s}_b1" in series]


def _line(name):
    st = SERIES[name]
    return {"color": st["color"], "dash": st["dash"], "width": 2}


def pool_path_figure(series, pool_size_m, target_xy=None):
    """Plotly figure: the top view of the pool with every curve of series.csv (pool frame, y down).

    The start (first prescribed point) is a dot, `target_xy` (pool frame [m], optional) a cross."""
    import plotly.graph_objects as go

    L, W = pool_size_m
    fig = go.Figure()
    fig.add_trace(
        go.Scatter(
            x=[0, L, L, 0, 0],
            y=[0, 0, W, W, 0],
            mode="lines",
            line={"color": "#555", "width": 2},
            name="pool outline",
            hoverinfo="skip",
        )
    )
    t = series["t_s"]
    for src in series_sources(series):
        fig.add_trace(
            go.Scatter(
                x=series[f"{src}_pool_x_m"],
                y=series[f"{src}_pool_y_m"],
                mode="lines",
                line=_line(src),
                name=SERIES[src]["label"],
                customdata=t,
                hovertemplate="x %{x:.2f} m, y %{y:.2f} m at %{customdata:.1f} s<extra>"
                + SERIES[src]["label"]
                + "</extra>",
            )
        )
    marks = [("start", series["prescribed_pool_x_m"][0], series["prescribed_pool_y_m"][0], "circle")]
    if target_xy is not None:
        marks.append(("target", target_xy[0], target_xy[1], "x"))
    for name, x, y, symbol in marks:
        fig.add_trace(
            go.Scatter(
                x=[x],
                y=[y],
                mode="markers",
                name=name,
                marker={"symbol": symbol, "size": 11, "color": "#000"},
            )
        )
    fig.update_layout(
        xaxis={"title": POOL_AXES["x"], "range": [-0.5, L + 0.5], "zeroline": False},
        yaxis={
            "title": POOL_AXES["y"],
            "range": [W + 0.5, -0.5],
            "scaleanchor": "x",
            "scaleratio": 1,
            "zeroline": False,
        },
        margin={"l": 60, "r": 20, "t": 30, "b": 50},
        legend={"orientation": "h", "y": -0.15},
        template="plotly_white",
    )
    return fig


def time_series_figure(series):
    """Plotly figure: b1, b2, b3 [m] and phi, theta, psi [deg] against time, shared time axis (zoom one,
    zoom all)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    units = ["m", "m", "m", "deg", "deg", "deg"]
    fig = make_subplots(rows=6, cols=1, shared_xaxes=True, vertical_spacing=0.02)
    t = series["t_s"]
    for k, ch in enumerate(CHANNELS):
        scale = 1.0 if k < 3 else 180.0 / np.pi
        for src in series_sources(series):
            fig.add_trace(
                go.Scatter(
                    x=t,
                    y=series[f"{src}_{ch}"] * scale,
                    mode="lines",
                    line=_line(src),
                    name=SERIES[src]["label"],
                    legendgroup=src,
                    showlegend=k == 0,
                    hovertemplate=f"{ch} %{{y:.3f}} {units[k]} at %{{x:.2f}} s<extra>{SERIES[src]['label']}</extra>",
                ),
                row=k + 1,
                col=1,
            )
        fig.update_yaxes(title_text=f"{ch} [{units[k]}]", row=k + 1, col=1)
    fig.update_xaxes(title_text="time from plan start [s]", row=6, col=1)
    fig.update_layout(
        height=900,
        margin={"l": 60, "r": 20, "t": 30, "b": 50},
        legend={"orientation": "h", "y": 1.04},
        template="plotly_white",
    )
    return fig


def plotly_div(fig, name, height="560px"):
    """The figure as an HTML <div> (no plotly.js: the page carries it once, see :func:`plotly_bundle`)."""
    import plotly.io as pio

    return pio.to_html(
        fig,
        full_html=False,
        include_plotlyjs=False,
        div_id=f"odin-{name}",
        default_width="100%",
        default_height=height,
        config={"responsive": True, "displaylogo": False},
    )


def plotly_bundle():
    """The plotly.js library as one <script> element, to inline in the page."""
    from plotly.offline import get_plotlyjs

    return "<script>" + get_plotlyjs() + "</script>"


def relative_change(row):
    """(change, interval low, interval high) of a fit table row relative to its starting value [%].

    Centre of buoyancy terms (start 0) are relative to 1 mm, as the fit's identifiability flags are.
    """
    start = row.get("start")
    value = row.get("value")
    if start is None or value is None:
        return None, None, None
    ref = 1e-3 if row.get("group") == "cb" else max(abs(start), 1e-12)
    lo, hi = row.get("ci_low"), row.get("ci_high")
    change = 100.0 * (value - start) / ref
    if lo is None or hi is None:
        return change, None, None
    return change, 100.0 * (lo - start) / ref, 100.0 * (hi - start) / ref


def parameter_groups_png(parameters, clip_pct=100.0):
    """PNG bytes: the refit against the start value per parameter group, each on its own relative scale.

    One panel per group (drag_lin, drag_cubic, ..., one per thruster map): the change [%] with its 95 %
    interval; intervals wider than `clip_pct` are drawn to the edge with an arrow, so that the wide
    intervals of weak terms do not squash the rest. Weak and unidentifiable terms are drawn hollow.
    Returns None when no parameter was fitted.
    """
    rows = [r for r in parameters if r.get("fitted")]
    if not rows:
        return None
    groups = list(dict.fromkeys(r["group"] for r in rows))
    heights = [max(len([r for r in rows if r["group"] == g]), 2) for g in groups]
    fig = Figure(figsize=(10, 0.9 + 0.24 * sum(heights) + 0.35 * len(groups)))
    axes = fig.subplots(len(groups), 1, squeeze=False, gridspec_kw={"height_ratios": heights})[:, 0]
    for ax, g in zip(axes, groups):
        members = [r for r in rows if r["group"] == g]
        y = np.arange(len(members))
        span = 1.0
        for k, r in enumerate(members):
            c, lo, hi = relative_change(r)
            if c is None:
                continue
            weak = r.get("identifiability") in ("weak", "unidentifiable")
            if lo is not None:
                a, b = max(lo, -clip_pct), min(hi, clip_pct)
                ax.plot([a, b], [k, k], "-", color="0.4", lw=1.5)
                for edge, clipped in ((a, lo < -clip_pct), (b, hi > clip_pct)):
                    if clipped:
                        ax.plot(edge, k, "<" if edge < 0 else ">", color="0.4", ms=5)
                span = max(span, abs(a), abs(b))
            ax.plot(
                c,
                k,
                "o",
                ms=5,
                color=SERIES["refit"]["color"],
                mfc="white" if weak else SERIES["refit"]["color"],
            )
            span = max(span, min(abs(c), clip_pct))
        ax.set_yticks(y, [f"{r['name']} ({r.get('identifiability')})" for r in members], fontsize=7)
        ax.set_ylim(len(members) - 0.5, -0.5)
        ax.axvline(0, color="k", lw=0.6)
        ax.set_xlim(-1.15 * span, 1.15 * span)
        ax.set_title(g, fontsize=9, loc="left")
        ax.grid(axis="x", alpha=0.3)
        ax.tick_params(axis="x", labelsize=7)
    axes[-1].set_xlabel("refit against the start value [%] (95 % interval; centre of buoyancy: % of 1 mm)")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()
