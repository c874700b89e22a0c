"""Time and energy: the front of final time against thrust effort, swept over the energy weight.

The standard call::

    front = pareto_front(params, start, target, weights=DEFAULT_WEIGHTS, method="stpp", switches=2)
    write_front(front, "pareto.csv")      # and pareto.png next to it

Objective of each solve: T + w * integral of sum_i g_i(t)^2 dt, the thrusts g of the minimum-norm TCM
allocation (u^T W u with W = odin_id.thrusters.thrust_effort_matrix). w = 0 is the time-optimal plan;
larger w trades time for effort.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from odin_id.fileio import atomic_path
from odin_id.planning.methods import solve_plan
from odin_id.runs import write_csv

__all__ = ["pareto_front", "write_front", "DEFAULT_WEIGHTS", "FRONT_COLUMNS"]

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
        from tqdm import tqdm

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


def write_front(front, path):
    """Write the front as CSV at `path` and a plot (final time against energy) next to it (.png)."""
    path = Path(path)
    write_csv(front, path)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = front[front["success"]]
    fig, ax = plt.subplots(figsize=(5.5, 4))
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
    png = path.with_suffix(".png")
    with atomic_path(png, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return png
