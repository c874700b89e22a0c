"""Benchmarks of the planners: Table 1 of the paper side by side, and the STPP speed figure.

The standard calls::

    df = table1(targets=TABLE1_TARGETS, switches=(2, 3, 4), starts=8, nodes=1000)   # one row per solve
    print(format_table1(df))
    s = stpp_speed(switches=4, starts=8)        # wall/CPU time of an 8-start STPP_4 (cold and warm)

Published values (Chyba et al. 2008, restated in docs/model.md) are matched by target, method, switches
and ramp; other cells show "-".
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd
from tqdm import tqdm

from odin_id.params import load_params
from odin_id.planning.methods import solve_plan
from odin_id.planning.stpp import solve_stpp

__all__ = ["table1", "format_table1", "stpp_speed", "TABLE1_TARGETS", "PAPER_TIMES_S"]

TABLE1_TARGETS = (
    (6.0, 4.0, 1.0, 0.0, 0.0, 0.0),
    (3.0, 2.0, 0.5, 0.0, 0.0, 0.0),
    (4.0, -2.0, 1.0, 0.0, 0.0, 0.8),
    (2.0, 3.0, 0.5, 0.1, 0.0, -0.5),
)
"""Targets of ``odin bench table1`` (the paper's (6, 4, 1, 0, 0, 0) first)."""

PAPER_TIMES_S = {
    ((6.0, 4.0, 1.0, 0.0, 0.0, 0.0), "nlp", None, 0.0): 26.58,
    ((6.0, 4.0, 1.0, 0.0, 0.0, 0.0), "stpp", 2, 0.0): 28.72,
    ((6.0, 4.0, 1.0, 0.0, 0.0, 0.0), "stpp", 3, 0.0): 28.10,
    ((6.0, 4.0, 1.0, 0.0, 0.0, 0.0), "stpp", 4, 0.0): 28.02,
    ((6.0, 4.0, 1.0, 0.0, 0.0, 0.0), "stpp", 1, 0.9): 42.55,
    ((6.0, 4.0, 1.0, 0.0, 0.0, 0.0), "stpp", 2, 0.9): 28.66,
    ((6.0, 4.0, 1.0, 0.0, 0.0, 0.0), "pure", None, 0.0): 79.92,
}
"""Published final times [s] by (target pose, method, switches, ramp)."""


def _paper(target, method, switches, ramp):
    key = (tuple(float(v) for v in target), method, switches, float(ramp))
    return PAPER_TIMES_S.get(key, np.nan)


def table1(
    targets=TABLE1_TARGETS,
    switches=(2, 3, 4),
    starts=8,
    nodes=1000,
    nlp=True,
    pool_runs=True,
    params=None,
    progress=False,
    seed=0,
):
    """Solve NLP and STPP_p for each target; with `pool_runs`, also the paper's 0.9 s-ramp runs to the first.

    Returns
    -------
    pandas.DataFrame, one row per solve: target, method, switches, ramp_s, final_time_s, paper_s,
    vs_nlp_pct (STPP time above the NLP time of the same target), wall_s, success, check_error, message.
    """
    params = params or load_params()
    jobs = []
    for tgt in targets:
        if nlp:
            jobs.append((tgt, "nlp", None, 0.0))
        jobs += [(tgt, "stpp", p, 0.0) for p in switches]
    if pool_runs and targets:
        jobs += [(targets[0], "stpp", 1, 0.9), (targets[0], "stpp", 2, 0.9)]
    it = jobs
    if progress:
        it = tqdm(jobs, desc="table1", unit="solve", disable=None)
    rows, nlp_time = [], {}
    for tgt, method, p, ramp in it:
        target = np.concatenate([np.asarray(tgt, float), np.zeros(6)])
        t0 = time.perf_counter()
        try:
            r = solve_plan(
                method,
                params,
                np.zeros(12),
                target,
                switches=p,
                ramp_s=ramp,
                nodes=nodes,
                starts=starts if method == "stpp" else 1,
                seed=seed,
            )
            ok, T, msg = r.success, r.final_time_s, r.message
            chk = r.plan.check.get("final_state_error", np.nan) if r.plan is not None else np.nan
        except ValueError as exc:  # refused before solving
            ok, T, msg, chk = False, np.nan, str(exc), np.nan
        wall = time.perf_counter() - t0
        if method == "nlp" and ok:
            nlp_time[tuple(tgt)] = T
        ref = nlp_time.get(tuple(tgt), np.nan)
        rows.append(
            {
                "target": " ".join(f"{v:g}" for v in tgt),
                "method": method,
                "switches": "" if p is None else p,
                "ramp_s": ramp,
                "final_time_s": T,
                "paper_s": _paper(tgt, method, p, ramp),
                "vs_nlp_pct": 100 * (T / ref - 1) if method == "stpp" and ramp == 0 else np.nan,
                "wall_s": wall,
                "success": ok,
                "check_error": chk,
                "message": msg,
            }
        )
    return pd.DataFrame(rows)


def format_table1(df):
    """The table as fixed-width text (numbers with 2-3 decimals, '-' where unknown)."""

    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and np.isnan(v)) else format(v, fmt)

    lines = [
        f"{'target':<20} {'method':<8} {'ramp':>5} {'T [s]':>8} {'paper':>7} {'vs NLP':>7} "
        f"{'wall [s]':>8} {'check':>8}"
    ]
    for _, r in df.iterrows():
        name = r["method"] if r["method"] != "stpp" else f"STPP_{r['switches']}"
        lines.append(
            f"{r['target']:<20} {name:<8} {r['ramp_s']:>5.1f} {f(r['final_time_s'], '8.3f'):>8} "
            f"{f(r['paper_s'], '7.2f'):>7} {f(r['vs_nlp_pct'], '+6.1f') + ('%' if r['vs_nlp_pct'] == r['vs_nlp_pct'] else ''):>7} "
            f"{r['wall_s']:>8.2f} {f(r['check_error'], '8.1e'):>8}"
            + ("" if r["success"] else f"  FAILED: {r['message']}")
        )
    return "\n".join(lines)


def _cpu_s():
    """CPU time [s] of this process and of its finished child processes (the multi-start workers)."""
    import resource

    return sum(
        resource.getrusage(who).ru_utime + resource.getrusage(who).ru_stime
        for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
    )


def stpp_speed(
    target=(6.0, 4.0, 1.0, 0.0, 0.0, 0.0),
    switches=4,
    starts=8,
    ramp_s=0.0,
    repeats=2,
    params=None,
    workers=None,
):
    """Wall and CPU time of ``solve_stpp`` (the first call builds the NLP; later calls reuse it).

    Returns
    -------
    list of dict (one per repeat): wall_s, cpu_s (this process and its worker processes), final_time_s,
    converged starts, check error, workers.
    """
    params = params or load_params()
    tgt = np.concatenate([np.asarray(target, float), np.zeros(6)])
    out = []
    for _ in range(repeats):
        t, c = time.perf_counter(), _cpu_s()
        r = solve_stpp(
            params, np.zeros(12), tgt, switches=switches, ramp_s=ramp_s, starts=starts, workers=workers
        )
        out.append(
            {
                "wall_s": time.perf_counter() - t,
                "cpu_s": _cpu_s() - c,
                "workers": r.plan.solver.get("workers") if r.plan is not None else None,
                "final_time_s": r.final_time_s,
                "converged": int(np.sum(np.isfinite(r.start_times_s))),
                "check_error": r.check.get("final_state_error", np.nan),
                "success": r.success,
            }
        )
    return out
