"""Implementable schedules: a plan sampled for the on-board loop (30 ms, 33 Hz).

The standard calls::

    sched = plan_schedule(plan, params)          # DataFrame: t_s, six DOF controls, 8 thrusts, 8 voltages
    odin_id.runs.write_csv(sched, "sched.csv")   # atomic CSV (written by the callers, not here)
    err = schedule_roundtrip(plan, params)       # simulate the schedule, compare with the plan's end state

Columns (``SCHEDULE_COLUMNS``): ``t_s``; ``phi_nu1_N, phi_nu2_N, phi_nu3_N, tau1_Nm, tau2_Nm, tau3_Nm``;
``h1_N .. v4_N`` (thrusts from the minimum-norm TCM allocation, odin_id.thrusters.allocate); ``h1_V .. v4_V``
(voltages through the inverse PL maps, odin_id.thrusters.volts_from_thrust). Row k holds from t_s[k] to
t_s[k + 1] (the last row until the plan's final time). The voltage columns are exactly the
``thrusters.csv`` format of a run folder, so a schedule can be replayed with
``odin_id.controls.thruster_voltage_control``.

Sampling: each row is the average of the plan's control over its 30 ms interval (not the value at the
interval start), so the impulse of every interval is exact and the zero-order hold adds no lag.

Thruster lag (``lag_s`` = tau in a map): the voltage columns command ``g + tau dg/dt`` (the planned thrust
g, its rate by central differences of the rows, clipped to the map's range), so the lagged thrust follows
the plan; the thrust columns stay the planned thrusts. Where the clip acts the thrust falls behind.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from odin_id.controls import sampled_control, thruster_voltage_control
from odin_id.params import THRUSTER_NAMES
from odin_id.simulation import simulate
from odin_id.thrusters import AllocationError, allocate, volts_from_thrust

__all__ = [
    "plan_schedule",
    "schedule_signal",
    "schedule_roundtrip",
    "map_extrapolation",
    "SCHEDULE_COLUMNS",
    "LOOP_PERIOD_S",
    "CONTROL_COLUMNS",
    "THRUST_COLUMNS",
    "VOLT_COLUMNS",
]

LOOP_PERIOD_S = 0.030
"""Period of ODIN's on-board control loop [s] (33 Hz)."""
CONTROL_COLUMNS = ("phi_nu1_N", "phi_nu2_N", "phi_nu3_N", "tau1_Nm", "tau2_Nm", "tau3_Nm")
THRUST_COLUMNS = tuple(f"{n}_N" for n in THRUSTER_NAMES)
VOLT_COLUMNS = tuple(f"{n}_V" for n in THRUSTER_NAMES)
SCHEDULE_COLUMNS = ("t_s",) + CONTROL_COLUMNS + THRUST_COLUMNS + VOLT_COLUMNS


def _interval_means(sig, t, t_end):
    """Average of the piecewise-affine signal over [t[k], t[k+1]] (t[n] = t_end), shape (n, 6)."""
    edges = np.append(t, t_end)
    out = np.empty((t.size, 6))
    for k in range(t.size):
        a, b = edges[k], edges[k + 1]
        # exact for affine pieces: split at the signal's knots inside the interval
        knots = sig.knots[(sig.knots > a) & (sig.knots < b)]
        pts = np.concatenate([[a], knots, [b]])
        acc = np.zeros(6)
        for p0, p1 in zip(pts[:-1], pts[1:]):
            acc += (p1 - p0) * sig(0.5 * (p0 + p1))  # an affine piece's mean is its midpoint value
        out[k] = acc / (b - a)
    return out


def plan_schedule(plan, params, period_s=LOOP_PERIOD_S):
    """The plan as an on-board schedule: six DOF controls, eight thrusts and eight voltages per loop tick.

    Parameters
    ----------
    plan : Plan
    params : VehicleParams
        TCMs and thruster maps (allocation and inverse PL maps).
    period_s : float, default 0.030
        Loop period [s].

    Returns
    -------
    pandas.DataFrame with ``SCHEDULE_COLUMNS``; ``df.attrs["t_end_s"]`` is the plan's final time.

    Raises
    ------
    ValueError
        If a scheduled control cannot be produced by the thrusters (names the time and the demand).
    """
    if not (np.isfinite(period_s) and period_s > 0):
        raise ValueError(f"`period_s` must be > 0 [s], got {period_s}")
    sig = plan.control_signal()
    T = plan.final_time_s
    n = int(np.ceil(T / period_s - 1e-9))
    t = np.arange(n) * period_s
    u = _interval_means(sig, t, T)
    lo, hi = (np.asarray(b, float) for b in params.control_bounds)
    u = np.clip(u, lo, hi)  # averaging cannot leave the (convex) box; this only removes round-off
    try:
        g = allocate(u, params)
    except AllocationError as exc:
        bad = next(k for k in range(n) if not _allocatable(u[k], params))
        raise ValueError(f"schedule at t = {t[bad]:.3f} s: {exc}") from None
    volts = volts_from_thrust(_lead(g, t, params), params)
    df = pd.DataFrame(np.column_stack([t, u, g, volts]), columns=list(SCHEDULE_COLUMNS))
    df.attrs["t_end_s"] = float(T)
    return df


def _lead(g, t, params):
    """Thrust commands (n, 8) whose first-order lagged response follows the thrusts `g` (n, 8) at times
    `t`: ``g + tau dg/dt`` per thruster, clipped to its map's range; `g` itself without lag."""
    tau = np.array([m.tau_s for m in params.thrusters])
    if not np.any(tau > 0) or g.shape[0] < 2:
        return g
    lo = np.array([m.gmin for m in params.thrusters])
    hi = np.array([m.gmax for m in params.thrusters])
    return np.clip(g + tau * np.gradient(g, t, axis=0), lo, hi)


def _allocatable(u, params):
    try:
        allocate(u, params)
        return True
    except AllocationError:
        return False


def schedule_signal(schedule, params, kind="volts", t_end=None):
    """ControlSignal that replays a schedule: ``kind`` "volts" (PL maps + TCMs) or "control" (six DOF)."""
    kinds = {"volts": VOLT_COLUMNS, "control": CONTROL_COLUMNS}
    if kind not in kinds:
        raise ValueError(f"unknown schedule replay kind {kind!r}; choose one of {', '.join(kinds)}")
    t_end = schedule.attrs.get("t_end_s") if t_end is None else t_end
    t = schedule["t_s"].to_numpy()
    vals = schedule[list(kinds[kind])].to_numpy()
    if kind == "volts":
        return thruster_voltage_control(t, vals, params, t_end=t_end)
    return sampled_control(t, vals, t_end=t_end)


def schedule_roundtrip(plan, params, period_s=LOOP_PERIOD_S, kind="volts"):
    """Simulate the plan and its schedule (DOP853); errors of the schedule's end state against the plan's.

    Returns
    -------
    dict: ``plan_final`` and ``schedule_final`` (12 states), and the max abs differences ``position_m``,
    ``attitude_rad``, ``velocity_mps``, ``rate_radps``.
    """
    sched = plan_schedule(plan, params, period_s)
    xs = simulate(
        schedule_signal(sched, params, kind), params, x0=plan.start, t_eval=[0.0, plan.final_time_s]
    ).x_final
    xp = simulate(plan.control_signal(), params, x0=plan.start, t_eval=[0.0, plan.final_time_s]).x_final
    e = np.abs(xs - xp)
    return {
        "plan_final": xp.tolist(),
        "schedule_final": xs.tolist(),
        "position_m": float(e[:3].max()),
        "attitude_rad": float(e[3:6].max()),
        "velocity_mps": float(e[6:9].max()),
        "rate_radps": float(e[9:].max()),
    }


def map_extrapolation(schedule, params):
    """The thrusters a schedule drives beyond the voltages their fitted maps were fitted on.

    Parameters
    ----------
    schedule : DataFrame
        :func:`plan_schedule`'s output (columns ``h1_V`` .. ``v4_V``).
    params : VehicleParams
        Its ``fit["voltage_range_V"]`` (written by ``odin fit``) gives each thruster's commanded range; a
        params file without it (Table 2) is not checked.

    Returns
    -------
    list of (name, (lowest, highest) scheduled V, (lowest, highest) fitted V), the thrusters out of range.
    """
    cover = (params.fit or {}).get("voltage_range_V") or {}
    out = []
    for name, col in zip(THRUSTER_NAMES, VOLT_COLUMNS):
        if name not in cover or col not in schedule:
            continue
        lo, hi = (float(x) for x in cover[name])
        v = schedule[col].to_numpy(float)
        tol = 1e-6
        if v.size and (v.min() < lo - tol or v.max() > hi + tol):
            out.append((name, (float(v.min()), float(v.max())), (lo, hi)))
    return out
