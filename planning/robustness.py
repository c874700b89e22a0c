"""Uncertainty of a plan: Monte Carlo of its schedule over the fit's parameter distribution.

The standard calls::

    names, cov, kind = fit_covariance(params, report)          # from [fit] (+ report.json's matrix)
    values, rejected = draw_parameter_sets(params, names, cov, n=200, seed=0)
    ends = simulate_draws(t_s, volts, plan.final_time_s, plan.start, params, names, values, client=None)
    summary = arrival_summary(ends, plan.target, radius_m=0.25)   # 95 % ellipse, spreads, P(within)

Pure functions, no files: the stage (odin_id.stages.replan.montecarlo_run) reads and writes. Every
parameter set is drawn up front from one numpy Generator and each simulation depends only on its own
set, so the numbers do not depend on how the draws are split into tasks or on how many Dask workers
run them (``client``: a dask.distributed Client; without one, a plain loop in this process).

Parameter names are the fit's (odin_id.identification.layout): ``MODEL_PARAM_NAMES`` (drag_lin_1, xB,
...) and thruster-map breakpoints ``NAME@+2V`` (thrust at that voltage). A draw that is not a valid
parameter set (a drag of the wrong sign, a non-monotonic thruster map) is rejected and drawn again from
the same Generator: the distribution is the fit's Gaussian restricted to valid parameters.
"""

from __future__ import annotations

import math

import numpy as np

from odin_id.model import wrap_angle
from odin_id.params import MODEL_PARAM_NAMES
from odin_id.simulation import simulate

__all__ = [
    "ELLIPSE_CHI2_95",
    "fit_covariance",
    "parameter_values",
    "with_parameters",
    "draw_parameter_sets",
    "arrival_states",
    "simulate_draws",
    "arrival_summary",
    "distinct_optima",
    "rank_plans",
    "RECOMMEND_Z",
]

ELLIPSE_CHI2_95 = 5.991464547107979
"""chi-square(2) 95 % quantile: the 95 % ellipse of a 2-D Gaussian is d^T C^-1 d <= this."""

_MAX_REJECT_ROUNDS = 50


def _thruster_index(params):
    """name ``T@+2V`` -> (thruster index, breakpoint index), the fit's naming."""
    out = {}
    for i, t in enumerate(params.thrusters):
        for k, v in enumerate(t.volts):
            out[f"{t.name}@{v:+g}V"] = (i, k)
    return out


def parameter_values(params, names):
    """Current values of the named parameters of `params` (ndarray, shape (len(names),))."""
    p = params.to_vector()
    th = _thruster_index(params)
    out = []
    for n in names:
        if n in MODEL_PARAM_NAMES:
            out.append(p[MODEL_PARAM_NAMES.index(n)])
        elif n in th:
            i, k = th[n]
            out.append(params.thrusters[i].newtons[k])
        else:
            raise ValueError(f"unknown fitted parameter {n!r} (expected a model parameter or NAME@+xV)")
    return np.array(out, dtype=float)


def with_parameters(params, names, values):
    """A copy of `params` with the named parameters set to `values` (ValueError if not a valid set)."""
    p = params.to_vector()
    th = _thruster_index(params)
    newtons = [list(t.newtons) for t in params.thrusters]
    for n, v in zip(names, values, strict=True):
        if n in MODEL_PARAM_NAMES:
            p[MODEL_PARAM_NAMES.index(n)] = v
        elif n in th:
            i, k = th[n]
            newtons[i][k] = float(v)
        else:
            raise ValueError(f"unknown fitted parameter {n!r} (expected a model parameter or NAME@+xV)")
    return params.with_vector(p).with_thruster_newtons(newtons)


def fit_covariance(params, report=None):
    """The fitted parameters' names and covariance.

    Parameters
    ----------
    params : VehicleParams
        A refit set: its ``fit["standard_error"]`` (name -> standard error) gives the names and, without
        a full matrix, the diagonal.
    report : dict, optional
        The fit's report.json; its ``covariance`` ({"names": [...], "matrix": [[...]]}), when present, is
        used in full.

    Returns
    -------
    (names, cov, kind): tuple of str, ndarray (k, k), "full" or "diagonal".
    """
    cov_rec = (report or {}).get("covariance")
    if cov_rec:
        names = tuple(cov_rec["names"])
        cov = np.asarray(cov_rec["matrix"], dtype=float)
        if cov.shape != (len(names), len(names)) or not np.all(np.isfinite(cov)):
            raise ValueError(
                f"fit report: `covariance.matrix` must be a finite {len(names)}x{len(names)} matrix"
            )
        parameter_values(params, names)  # names check
        return names, 0.5 * (cov + cov.T), "full"
    se = (params.fit or {}).get("standard_error") or {}
    se = {n: float(s) for n, s in se.items() if math.isfinite(float(s)) and float(s) > 0}
    if not se:
        raise ValueError(
            "the parameters have no [fit] standard_error: a Monte Carlo needs a refit params.toml from `odin fit`"
        )
    names = tuple(se)
    parameter_values(params, names)
    return names, np.diag([se[n] ** 2 for n in names]), "diagonal"


def _valid(params, names, v):
    try:
        with_parameters(params, names, v)
        return True
    except ValueError:
        return False


def draw_parameter_sets(params, names, cov, n, seed=0):
    """`n` valid parameter vectors from N(values of `params`, `cov`), all from one Generator(`seed`).

    Returns
    -------
    (values, rejected): ndarray (n, k) in `names` order, and the number of invalid draws replaced.
    """
    n = int(n)
    if n < 2:
        raise ValueError(f"--monte-carlo: need at least 2 parameter sets, got {n}")
    mean = parameter_values(params, names)
    cov = np.asarray(cov, dtype=float)
    w, V = np.linalg.eigh(cov)
    if w.min() < -1e-9 * max(w.max(), 1e-300):
        raise ValueError("the fit's covariance is not positive semi-definite")
    L = V * np.sqrt(np.clip(w, 0, None))  # cov = L L^T, also for a singular matrix
    rng = np.random.default_rng(seed)
    kept, rejected = [], 0
    for _ in range(_MAX_REJECT_ROUNDS):
        z = rng.standard_normal((n, len(names)))
        for v in mean + z @ L.T:
            if len(kept) == n:
                break
            if _valid(params, names, v):
                kept.append(v)
            else:
                rejected += 1
        if len(kept) == n:
            return np.array(kept), rejected
    raise ValueError(
        f"only {len(kept)} of {rejected + len(kept)} parameter sets drawn from the fit's covariance are "
        "valid (drag signs, monotonic thruster maps): the fit's standard errors are too large to sample"
    )


def arrival_states(t_s, volts, t_end, x0, params, names, values):
    """End states (k, 12) of the voltage schedule (t_s, volts) run on each parameter set (row of `values`).

    The schedule goes through each set's own thruster maps (the vehicle runs the voltages). A simulation
    that fails (the model diverges) gives a row of NaN. Pure: the Dask task.
    """
    from odin_id.controls import thruster_voltage_control

    out = np.full((len(values), 12), np.nan)
    for i, v in enumerate(values):
        p = with_parameters(params, names, v)
        sig = thruster_voltage_control(t_s, volts, p, t_end=t_end)
        try:
            out[i] = simulate(sig, p, x0=x0, t_eval=[sig.t_start, t_end]).x_final
        except (RuntimeError, ValueError):
            pass
    return out


def simulate_draws(t_s, volts, t_end, x0, params, names, values, client=None, chunk=None):
    """:func:`arrival_states` over every parameter set; as Dask tasks on `client` if given.

    Parameters
    ----------
    client : dask.distributed.Client, optional
        Runs chunks of draws as tasks; the result is the same as without (a loop in this process).
    chunk : int, optional
        Draws per task (default: about 4 tasks per worker thread).

    Returns
    -------
    ndarray (n, 12): end states, in the order of `values`.
    """
    values = np.asarray(values, dtype=float)
    if client is None:
        return arrival_states(t_s, volts, t_end, x0, params, names, values)
    if chunk is None:
        threads = max(1, sum(client.nthreads().values()))
        chunk = max(1, math.ceil(len(values) / (4 * threads)))
    parts = [values[i : i + chunk] for i in range(0, len(values), chunk)]
    futures = [
        client.submit(arrival_states, t_s, volts, t_end, x0, params, names, part, pure=False)
        for part in parts
    ]
    return np.vstack(client.gather(futures))


def arrival_summary(ends, target, radius_m=0.25):
    """Arrival error distribution of end states against the target.

    Parameters
    ----------
    ends : ndarray (n, 12)
        End states (rows of NaN: failed simulations, counted and left out).
    target : array_like (12,)
    radius_m : float
        Radius of P(within): the 3-D distance of the end position from the target's.

    Returns
    -------
    dict: ``draws``, ``failed``; ``xy`` (mean error, covariance, 95 % ellipse: centre, semi-axes major
    and minor [m], orientation of the major axis from x towards y [deg]); ``depth_m`` and ``yaw_rad`` (mean,
    sd, 95 % range of the error); ``miss_m`` (mean, median, 95th percentile of the 3-D distance);
    ``radius_m``, ``p_within`` and its binomial standard error.
    """
    ends = np.asarray(ends, dtype=float)
    target = np.asarray(target, dtype=float)
    ok = np.all(np.isfinite(ends), axis=1)
    e = ends[ok] - target
    n = int(ok.sum())
    if n < 2:
        raise ValueError(f"only {n} of {len(ends)} Monte Carlo simulations succeeded: no distribution")
    e[:, 3:6] = wrap_angle(e[:, 3:6])
    mean_xy = e[:, :2].mean(axis=0)
    C = np.cov(e[:, :2], rowvar=False)
    w, V = np.linalg.eigh(C)
    major = V[:, 1] * (1.0 if V[0, 1] >= 0 else -1.0)
    angle = float(np.degrees(np.arctan2(major[1], major[0])))
    d = np.linalg.norm(e[:, :3], axis=1)
    p = float(np.mean(d <= radius_m))

    def spread(x):
        lo, hi = np.percentile(x, [2.5, 97.5])
        return {"mean": float(x.mean()), "sd": float(x.std(ddof=1)), "range_95": [float(lo), float(hi)]}

    return {
        "draws": int(len(ends)),
        "failed": int(len(ends) - n),
        "xy": {
            "mean_error_m": mean_xy.tolist(),
            "covariance_m2": C.tolist(),
            "ellipse_95": {
                "centre_m": (target[:2] + mean_xy).tolist(),
                "semi_major_m": float(np.sqrt(ELLIPSE_CHI2_95 * max(w[1], 0.0))),
                "semi_minor_m": float(np.sqrt(ELLIPSE_CHI2_95 * max(w[0], 0.0))),
                "orientation_deg": angle,
            },
        },
        "depth_m": spread(e[:, 2]),
        "yaw_rad": spread(e[:, 5]),
        "miss_m": {
            "mean": float(d.mean()),
            "median": float(np.median(d)),
            "p95": float(np.percentile(d, 95)),
        },
        "radius_m": float(radius_m),
        "p_within": p,
        "p_within_se": float(np.sqrt(p * (1 - p) / n)),
    }


def distinct_optima(result, rel_tol=1e-3):
    """The multi-start's local optima other than the chosen plan's: [(start index, Plan)], fastest first.

    Starts whose final times agree within `rel_tol` (relative) are one optimum; so are those within it of
    the chosen plan's, polished (``result.final_time_s``) or as its start ended on the multi-start mesh
    (``start_plans[best_start]``). Uses ``PlanResult.start_plans`` (STPP); other methods give [].
    """
    plans = getattr(result, "start_plans", ()) or ()
    best = [result.final_time_s]
    jb = getattr(result, "best_start", -1)
    if 0 <= jb < len(plans) and plans[jb] is not None:
        best.append(plans[jb].final_time_s)
    seen = [T for T in best if math.isfinite(T)]
    out = []
    order = sorted(
        (j for j, pl in enumerate(plans) if pl is not None and j != jb),
        key=lambda j: plans[j].final_time_s,
    )
    for j in order:
        T = plans[j].final_time_s
        if all(abs(T - s) > rel_tol * max(abs(s), 1e-9) for s in seen):
            seen.append(T)
            out.append((j, plans[j]))
    return out


RECOMMEND_Z = 2.0
"""A plan counts as robust as the most robust one when its expected miss exceeds the lowest by at most
this many standard errors of the paired difference (the same draws)."""


def rank_plans(rows, misses=None, z=RECOMMEND_Z):
    """Rank candidate plans by expected miss, flag the time / expected-miss Pareto front, recommend one.

    Parameters
    ----------
    rows : list of dict
        Each with ``time_s`` and ``expected_miss_m`` (other keys kept).
    misses : list of array_like, optional
        Each row's miss [m] on each parameter draw, the same draws for every row (NaN: a failed
        simulation, left out of that pair).
    z : float
        See :data:`RECOMMEND_Z`.

    Returns
    -------
    list of dict: the rows sorted by expected miss, each with ``rank_by_miss`` (1 = most robust),
    ``rank_by_time`` (1 = fastest), ``pareto`` (no other plan is both faster and more robust) and
    ``recommended``: True for one row, the fastest of the plans as robust as the most robust one (with
    `misses`: within `z` standard errors of the mean paired difference; without them: equal expected miss),
    and the row's ``miss_excess_se_m`` (the standard error of its paired difference from the most robust
    plan, 0 for that one; None without `misses`).
    """
    rows = [dict(r) for r in rows]
    by_time = sorted(range(len(rows)), key=lambda i: rows[i]["time_s"])
    for r, i in enumerate(by_time, 1):
        rows[i]["rank_by_time"] = r
    for r in rows:
        r["pareto"] = not any(
            o["time_s"] <= r["time_s"]
            and o["expected_miss_m"] <= r["expected_miss_m"]
            and (o["time_s"] < r["time_s"] or o["expected_miss_m"] < r["expected_miss_m"])
            for o in rows
        )
    order = sorted(range(len(rows)), key=lambda i: (rows[i]["expected_miss_m"], rows[i]["time_s"]))
    best = order[0] if order else None
    robust = []
    for i in order:
        excess = rows[i]["expected_miss_m"] - rows[best]["expected_miss_m"]
        se = None
        if misses is not None:
            d = np.asarray(misses[i], float) - np.asarray(misses[best], float)
            d = d[np.isfinite(d)]
            se = float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else 0.0
        rows[i]["miss_excess_se_m"] = se
        if excess <= (z * se if se is not None else 0.0):
            robust.append(i)
    pick = min(robust, key=lambda i: (rows[i]["time_s"], rows[i]["expected_miss_m"])) if robust else None
    for i, r in enumerate(rows):
        r["recommended"] = i == pick
    rows = [rows[i] for i in order]
    for r, row in enumerate(rows, 1):
        row["rank_by_miss"] = r
    return rows
