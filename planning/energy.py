"""Time and energy: the front of final time against thrust effort, swept over the energy weight.

The standard call::

    front = pareto_front(params, start, target, weights=DEFAULT_WEIGHTS, method="stpp", switches=2)
    fig = front_figure(front)             # final time against energy (matplotlib Figure)

Objective of each solve: T + w * integral of sum_i g_i(t)^2 dt, the thrusts g of the minimum-norm TCM
allocation (u^T W u with W = odin_id.thrusters.thrust_effort_matrix). w = 0 is the time-optimal plan;
larger w trades time for effort.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from tqdm import tqdm

from odin_id.planning.methods import solve_plan

__all__ = ["pareto_front", "front_figure", "DEFAULT_WEIGHTS", "FRONT_COLUMNS"]

DEFAULT_WEIGHTS = (0.0, 0.001, 0.003, 0.01, 0.03, 0.1)
"""Energy weights of the default sweep [s / (N^2 s)]."""
FRONT_COLUMNS = ("energy_weight", "final_time_s", "energy_N2s", "objective", "success", "status", "wall_s")


def pareto_front(params, start, target, weights=DEFAULT_WEIGHTS, method="stpp", progress=False, **options):
    """Solve for each energy weight; one row per weight (failed solves kept with success = False).

    Each solve after the first starts from the previous plan (a warm start along the front) in addition to
    its own starts.

    Returns
    -------
    pandas.DataFrame with ``FRONT_COLUMNS``.
    """
    w = [float(v) for v in weights]
    if not w or any(not np.isfinite(v) or v < 0 for v in w):
        raise ValueError(f"`weights` must be a non-empty list of numbers >= 0, got {weights!r}")
    rows, guess = [], None
    it = w
    if progress:
        it = tqdm(w, desc="pareto", unit="weight", disable=None)
    for wk in it:
        opts = dict(options, energy_weight=wk)
        if guess is not None and method in ("stpp", "nlp"):
            opts["guess"] = guess
        r = solve_plan(method, params, start, target, **opts)
        if r.success:
            guess = r.plan
        rows.append(
            {
                "energy_weight": wk,
                "final_time_s": r.final_time_s,
                "energy_N2s": r.energy,
                "objective": r.final_time_s + wk * r.energy,
                "success": bool(r.success),
                "status": r.status,
                "wall_s": r.wall_s,
            }
        )
    return pd.DataFrame(rows, columns=list(FRONT_COLUMNS))


def front_figure(front):
    """The front's successful solves as a figure: final time against energy, each point labelled by its weight.

    Returns
    -------
    matplotlib.figure.Figure (not registered with pyplot; save it with ``fig.savefig``).
    """
    from matplotlib.figure import Figure  # deferred: matplotlib takes a while to import

    ok = front[front["success"]]
    fig = Figure(figsize=(5.5, 4))
    ax = fig.add_subplot()
    ax.plot(ok["energy_N2s"], ok["final_time_s"], "o-")
    for _, r in ok.iterrows():
        ax.annotate(
            f"w={r['energy_weight']:g}",
            (r["energy_N2s"], r["final_time_s"]),
            fontsize=7,
            textcoords="offset points",
            xytext=(4, 4),
        )
    ax.set_xlabel("thrust effort  integral sum g_i^2 dt  [N^2 s]")
    ax.set_ylabel("final time [s]")
    ax.set_title("time / energy front")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig
