"""Prescribed vs experimental runs: alignment, per-channel metrics, refit prediction, figures.

The standard call::

    cmp = compare_run(plan, measured, params, thrusters=thr_df, table2=load_params())
    cmp.metrics["measured"]["b1"]["rmse"]        # [m]
    cmp.metrics_table()                          # DataFrame, one row per channel and source
    cmp.metrics["following"]["final_position_error_m"]   # did the vehicle follow the plan? [m]
    figs = comparison_figures(cmp)               # {"channels", "controls", "path"}: Figure objects
    miss_by_group(x_end, target)                 # {"position_m", "attitude_rad", "velocity_mps", "rates_radps"}

Everything here works on arrays, DataFrames and a Plan; reading a run folder and writing
RUN/derived/compare/ is the stage's (odin_id.stages.compare).

`measured` is a state history on the vehicle clock (the fused ``derived/state.csv``, or truth.csv of a
synthetic run) with columns t_s, x_m, y_m, z_m, roll_rad, pitch_rad, yaw_rad; with the body velocities
u_mps .. r_radps as well, predictions start from the measured velocities at the plan start (else at rest).
The plan's eta is relative to the vehicle's start pose; as in the paper, the measured run is aligned to
the plan by its start position and start yaw (roll and pitch are absolute). The plan's t = 0 on the
vehicle clock is the first change of the commanded thruster voltages (or given). A recording that ends
before the plan does is compared over the overlap (``Comparison.warnings``: recording-shorter-than-plan).

The four curves every figure of the toolkit may show have one meaning and one look (:data:`SERIES`):
"prescribed" is the plan's controls run on the model the plan was made for, "predicted (Table 2)" and
"predicted (refit)" are those models driven by the logged thruster commands from the measured start,
and "measured" is the run itself. Plots of the pool use one frame (:data:`POOL_AXES`): seen from above,
x along the pool to the right, y across the pool downwards (the camera's view; with z down into the
water this is a right-handed frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from odin_id.controls import thruster_voltage_control
from odin_id.model import CONTROL_NAMES, CONTROL_UNITS, wrap_angle
from odin_id.runs import THRUSTER_COLUMNS
from odin_id.simulation import simulate
from odin_id.stage_warnings import stage_warning

__all__ = [
    "CHANNELS",
    "MEASURED_COLUMNS",
    "compare_run",
    "Comparison",
    "align_to_plan",
    "channel_metrics",
    "plan_start_time",
    "comparison_figures",
    "following_metrics",
    "miss_by_group",
    "describe_following",
    "describe_final_offset",
    "describe_miss",
    "draw_pool",
    "SERIES",
    "POOL_AXES",
    "MISS_GROUPS",
]

CHANNELS = ("b1", "b2", "b3", "phi", "theta", "psi")
MEASURED_COLUMNS = ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad")
_BODY_COLUMNS = ("u_mps", "v_mps", "w_mps", "p_radps", "q_radps", "r_radps")
_UNITS = ("m", "m", "m", "rad", "rad", "rad")

SERIES = {
    "prescribed": {"label": "prescribed", "color": "#000000", "linestyle": "--", "dash": "dash"},
    "measured": {"label": "measured", "color": "#1f77b4", "linestyle": "-", "dash": "solid"},
    "table2": {"label": "predicted (Table 2)", "color": "#ff7f0e", "linestyle": ":", "dash": "dot"},
    "refit": {"label": "predicted (refit)", "color": "#2ca02c", "linestyle": "-.", "dash": "dashdot"},
    "replanned": {"label": "new plan (refit model)", "color": "#9467bd", "linestyle": "-", "dash": "solid"},
}
"""One label, colour and line style per curve, for every figure (matplotlib `linestyle`, Plotly `dash`).

prescribed: the plan's controls on the model the plan was made for; measured: the run; predicted
(Table 2) / predicted (refit): that model driven by the logged commands from the measured start;
new plan (refit model): the replanned trajectory."""

POOL_AXES = {
    "x": "x along the pool [m] →",
    "y": "y across the pool [m] ↓",
    "note": "seen from above, as the camera sees it: x along the pool to the right, y across it downwards",
}
"""Axis labels of every top view of the pool (y increases downwards on the page)."""

MISS_GROUPS = (
    ("position_m", slice(0, 3), "m"),
    ("attitude_rad", slice(3, 6), "rad"),
    ("velocity_mps", slice(6, 9), "m/s"),
    ("rates_radps", slice(9, 12), "rad/s"),
)
"""The state groups a miss is split into: key, slice of the 12 states, unit."""


def miss_by_group(x, target):
    """How far a state is from the target, per group of like units (never a norm over mixed units).

    Parameters
    ----------
    x, target : array_like, shape (12,)
        End state and target (b1 b2 b3 [m], phi theta psi [rad], nu [m/s], Omega [rad/s]).

    Returns
    -------
    dict: ``position_m``, ``attitude_rad``, ``velocity_mps``, ``rates_radps``: the Euclidean norm of
    each group's difference (angles wrapped), and ``components``: the 12 differences x - target.
    """
    d = np.asarray(x, dtype=float)[:12] - np.asarray(target, dtype=float)[:12]
    d[3:6] = wrap_angle(d[3:6])
    out = {key: float(np.linalg.norm(d[sl])) for key, sl, _ in MISS_GROUPS}
    out["components"] = [float(v) for v in d]
    return out


def plan_start_time(thrusters, threshold_V=1e-9):
    """Vehicle-clock time [s] at which the plan starts: the first change of any commanded voltage.

    Parameters
    ----------
    thrusters : DataFrame
        thrusters.csv (t_s, h1_V .. v4_V).
    threshold_V : float, default 1e-9
        Smallest change that counts [V].

    Raises
    ------
    ValueError
        If the commanded voltages never change (nothing was run).
    """
    v = thrusters[list(THRUSTER_COLUMNS[1:])].to_numpy(dtype=float)
    changed = np.flatnonzero(np.any(np.abs(v - v[0]) > threshold_V, axis=1))
    if changed.size == 0:
        raise ValueError(
            "thrusters.csv: the commanded voltages never change, so no plan start can be found; "
            "give the plan start time explicitly"
        )
    return (
        float(thrusters["t_s"].iloc[max(changed[0] - 1, 0)])
        if changed[0] > 0
        else float(thrusters["t_s"].iloc[0])
    )


def align_to_plan(eta, start_plan):
    """Express a measured pose history in the plan's frame (start position and start yaw aligned).

    Parameters
    ----------
    eta : ndarray, shape (n, 6)
        Measured (b1, b2, b3, phi, theta, psi) in the pool frame; row 0 is the start.
    start_plan : array_like, shape (>= 6,)
        The plan's start state (only eta is used).

    Returns
    -------
    ndarray, shape (n, 6): the poses in the plan frame. Position: rotated about z by the yaw
    difference and shifted so the start positions coincide; yaw shifted by the same difference.
    """
    eta = np.asarray(eta, dtype=float)
    s = np.asarray(start_plan, dtype=float)[:6]
    dpsi = s[5] - eta[0, 5]
    c, sn = np.cos(dpsi), np.sin(dpsi)
    d = eta[:, :2] - eta[0, :2]
    out = eta.copy()
    out[:, 0] = s[0] + c * d[:, 0] - sn * d[:, 1]
    out[:, 1] = s[1] + sn * d[:, 0] + c * d[:, 1]
    out[:, 2] = eta[:, 2] - eta[0, 2] + s[2]
    out[:, 5] = wrap_angle(eta[:, 5] + dpsi)
    return out


def channel_metrics(t, actual, reference, target, tolerance):
    """Per-channel deviation metrics of `actual` from `reference`.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Times [s] from the plan start.
    actual, reference : ndarray, shape (n, 6)
        Poses (b1, b2, b3 [m], phi, theta, psi [rad]) on the same time base.
    target : array_like, shape (6,)
        Target pose.
    tolerance : array_like, shape (6,)
        Per-channel tolerance for "reached the target" [m or rad].

    Returns
    -------
    dict channel -> {rmse, max_abs, end, time_to_target_s}: deviations actual - reference (angles
    wrapped); time_to_target_s is the first time after which |actual - target| stays within the
    tolerance to the end (None if never).
    """
    out = {}
    for k, name in enumerate(CHANNELS):
        dev = actual[:, k] - reference[:, k]
        err = actual[:, k] - target[k]
        if k >= 3:
            dev, err = wrap_angle(dev), wrap_angle(err)
        outside = np.flatnonzero(np.abs(err) > tolerance[k])
        if outside.size == 0:
            reach = float(t[0])
        elif outside[-1] == t.size - 1:
            reach = None
        else:
            reach = float(t[outside[-1] + 1])
        out[name] = {
            "rmse": float(np.sqrt(np.mean(dev**2))),
            "max_abs": float(np.max(np.abs(dev))),
            "end": float(dev[-1]),
            "time_to_target_s": reach,
            "unit": _UNITS[k],
        }
    return out


@dataclass(frozen=True)
class Comparison:
    """Result of :func:`compare_run`.

    Attributes
    ----------
    t : ndarray (n,)
        Time from the plan start [s].
    prescribed, measured : ndarray (n, 6)
        Poses in the plan frame.
    predicted : dict name -> ndarray (n, 6)
        Model predictions driven by the logged thruster commands ("refit", "table2").
    controls_plan, controls_applied : ndarray (n, 6)
        Six DOF control of the plan, and the one the logged voltages produce through the maps of
        the refit parameters.
    metrics : dict
        {"measured": channel metrics vs the plan, "<prediction>": channel metrics vs the plan,
        "prediction_rmse": {name: position RMSE of the prediction against the measurement [m]}}.
    t0_vehicle_s : float
        Vehicle-clock time of the plan start.
    pool_transform : tuple
        (yaw difference [rad], measured start position (3,)) to map plan-frame poses to the pool.
    target : ndarray (6,)
        The plan's target pose (plan frame).
    warnings : tuple of dict
        Stage warnings (recording-shorter-than-plan).
    plan_time_s : float
        The plan's duration [s] (``t`` may end earlier: the overlap with the recording).
    """

    t: np.ndarray
    prescribed: np.ndarray
    measured: np.ndarray
    predicted: dict
    controls_plan: np.ndarray
    controls_applied: np.ndarray
    metrics: dict
    t0_vehicle_s: float
    pool_transform: tuple
    target: np.ndarray = field(default=None)
    warnings: tuple = ()
    plan_time_s: float = None

    def metrics_table(self):
        """Metrics as a DataFrame: one row per (source, channel)."""
        rows = []
        for src, m in self.metrics.items():
            if src in ("prediction_rmse", "following"):
                continue
            for ch, v in m.items():
                rows.append({"source": src, "channel": ch, **v})
        return pd.DataFrame(rows)

    def to_pool(self, poses):
        """Map plan-frame poses (n, >= 3) back to pool-frame positions (n, 2) for a top-down view."""
        dpsi, p0 = self.pool_transform
        c, s = np.cos(-dpsi), np.sin(-dpsi)
        d = poses[:, :2] - self.prescribed[0, :2]
        return np.column_stack([p0[0] + c * d[:, 0] - s * d[:, 1], p0[1] + s * d[:, 0] + c * d[:, 1]])


def _interp_eta(df, t):
    cols = list(MEASURED_COLUMNS)
    missing = [c for c in ("t_s",) + MEASURED_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(
            f"measured state history: missing column `{missing[0]}` (expected t_s, {', '.join(cols)})"
        )
    ts = df["t_s"].to_numpy(dtype=float)
    if t[0] < ts[0] - 1e-9 or t[-1] > ts[-1] + 1e-9:
        raise ValueError(
            f"measured state history covers {ts[0]:.3f}..{ts[-1]:.3f} s but is needed over "
            f"{t[0]:.3f}..{t[-1]:.3f} s on the vehicle clock"
        )
    out = np.empty((t.size, 6))
    for k, c in enumerate(cols):
        y = df[c].to_numpy(dtype=float)
        if k >= 3:
            y = np.unwrap(y)
        out[:, k] = np.interp(t, ts, y)
    out[:, 3:] = wrap_angle(out[:, 3:])
    return out


def _commands_during(thrusters, t0, T):
    """Thruster commands held during [t0, t0 + T], re-timed from the plan start (first at 0)."""
    tv = thrusters["t_s"].to_numpy(dtype=float)
    volts = thrusters[list(THRUSTER_COLUMNS[1:])].to_numpy(dtype=float)
    first = max(int(np.searchsorted(tv, t0 + 1e-9, side="right")) - 1, 0)  # command active at t0
    last = int(np.searchsorted(tv, t0 + T - 1e-9, side="left"))
    if tv[first] > t0 + 1e-9 or last <= first:
        raise ValueError(f"thrusters.csv has no commands covering the plan ({t0:.3f}..{t0 + T:.3f} s)")
    t_cmd = tv[first:last] - t0
    t_cmd[0] = 0.0
    return t_cmd, volts[first:last]


def _overlap_end(measured, thrusters, t0, T):
    """Plan time [s] up to which the recording covers the plan (measured state and, if given, commands)."""
    ts = measured["t_s"].to_numpy(dtype=float) if "t_s" in measured.columns else None
    if ts is None:
        return T
    if ts[0] > t0 + 1e-9:
        raise ValueError(
            f"measured state history starts at {ts[0]:.3f} s, after the plan start at {t0:.3f} s on the "
            "vehicle clock: the run cannot be aligned with its plan"
        )
    end = ts[-1] - t0
    if thrusters is not None and len(thrusters):
        end = min(end, float(thrusters["t_s"].iloc[-1]) - t0)
    return min(T, end)


def compare_run(
    plan,
    measured,
    params,
    *,
    thrusters=None,
    t0_vehicle_s=None,
    table2=None,
    plan_params=None,
    rate_hz=10.0,
    tolerance=(0.1, 0.1, 0.1, 0.05, 0.05, 0.05),
    min_overlap_s=1.0,
):
    """Compare a prescribed plan with a measured run, and with model predictions from the logged commands.

    Parameters
    ----------
    plan : odin_id.planning.plan.Plan
        The prescribed plan.
    measured : DataFrame
        State history on the vehicle clock (t_s, x_m, y_m, z_m, roll_rad, pitch_rad, yaw_rad).
    params : VehicleParams
        The refit parameters ("refit" prediction and applied controls).
    thrusters : DataFrame, optional
        thrusters.csv; needed for predictions and to find the plan start.
    t0_vehicle_s : float, optional
        Vehicle-clock time of the plan start; default: :func:`plan_start_time` of `thrusters`.
    table2 : VehicleParams, optional
        Second prediction for reference (usually the packaged Table 2 set).
    plan_params : VehicleParams, optional
        The model the plan was made for: the "prescribed" trajectory is the plan's controls on it
        (default `params`).
    rate_hz : float, default 10.0
        Rate of the comparison time base [Hz].
    tolerance : sequence of 6 float
        "Reached the target" tolerance per channel [m, m, m, rad, rad, rad].
    min_overlap_s : float, default 1.0
        Shortest overlap of recording and plan that is compared [s].

    Returns
    -------
    Comparison. A recording (state history or thruster log) that ends before the plan does is compared
    over the overlap, with a ``recording-shorter-than-plan`` warning in ``Comparison.warnings``.
    """
    if t0_vehicle_s is None:
        if thrusters is None:
            raise ValueError(
                "give `thrusters` (thrusters.csv) or `t0_vehicle_s` to place the plan on the vehicle clock"
            )
        t0_vehicle_s = plan_start_time(thrusters)
    T_plan = plan.final_time_s
    T = _overlap_end(measured, thrusters, t0_vehicle_s, T_plan)
    warnings = []
    if T < T_plan - 1e-6:
        if T < min_overlap_s:
            raise ValueError(
                f"the recording covers only {max(T, 0.0):.3f} s of the {T_plan:.3f} s plan (plan start at "
                f"{t0_vehicle_s:.3f} s on the vehicle clock): nothing to compare; check [run] plan_start_s"
            )
        warnings.append(
            stage_warning(
                "recording-shorter-than-plan",
                f"the recording ends {T:.2f} s into the {T_plan:.2f} s plan: the comparison covers "
                f"0..{T:.2f} s only and says nothing about the end of the plan; record until the plan has "
                "ended (camera and logger), or check the plan start time ([run] plan_start_s)",
            )
        )
    t = np.linspace(0.0, T, int(np.floor(T * rate_hz)) + 1)
    if T - t[-1] > 1e-9:
        t = np.append(t, T)
    sig = plan.control_signal()
    prescribed = simulate(sig, plan_params if plan_params is not None else params, x0=plan.start, t_eval=t).x[
        :, :6
    ]
    eta_pool = _interp_eta(measured, t + t0_vehicle_s)
    meas = align_to_plan(eta_pool, plan.start)
    target = np.asarray(plan.target[:6], dtype=float)
    tol = np.asarray(tolerance, dtype=float)
    metrics = {"measured": channel_metrics(t, meas, prescribed, target, tol)}
    predicted, applied = {}, None
    if thrusters is not None:
        t_cmd, volts = _commands_during(thrusters, t0_vehicle_s, T)
        x0 = np.zeros(12)
        x0[:6] = meas[0]  # the measured start pose (plan frame) ...
        if all(c in measured.columns for c in _BODY_COLUMNS):  # ... and body velocities (frame-invariant)
            ts = measured["t_s"].to_numpy(dtype=float)
            x0[6:] = [np.interp(t0_vehicle_s, ts, measured[c].to_numpy(dtype=float)) for c in _BODY_COLUMNS]
        models = {"refit": params}
        if table2 is not None:
            models["table2"] = table2
        for name, p in models.items():
            cs = thruster_voltage_control(t_cmd, volts, p, t_end=T)
            predicted[name] = simulate(cs, p, x0=x0, t_eval=t).x[:, :6]
            if name == "refit":
                applied = cs(t)
            metrics[name] = channel_metrics(t, predicted[name], prescribed, target, tol)
        metrics["prediction_rmse"] = {
            name: float(np.sqrt(np.mean(np.sum((pred[:, :3] - meas[:, :3]) ** 2, axis=1))))
            for name, pred in predicted.items()
        }
    dpsi = plan.start[5] - eta_pool[0, 5]
    metrics["following"] = following_metrics(
        t, meas, prescribed, plan.start, target, dpsi, T_plan, tol[0], tol[5]
    )
    return Comparison(
        t,
        prescribed,
        meas,
        predicted,
        sig(t),
        applied,
        metrics,
        float(t0_vehicle_s),
        (float(dpsi), eta_pool[0, :3].copy()),
        target,
        tuple(warnings),
        float(T_plan),
    )


def following_metrics(t, measured, prescribed, start, target, dpsi, plan_time_s, tol_m=0.1, tol_rad=0.05):
    """Did the vehicle follow the plan? The headline numbers of a comparison.

    Parameters
    ----------
    t : ndarray (n,)
        Time from the plan start [s] (the overlap of recording and plan).
    measured, prescribed : ndarray (n, 6)
        Poses in the plan frame.
    start, target : array_like (>= 6,)
        The plan's start and target (plan frame).
    dpsi : float
        Plan-frame yaw minus pool-frame yaw at the start [rad] (pool-frame directions of the error).
    plan_time_s : float
        The plan's duration [s].
    tol_m, tol_rad : float
        "Target reached": within `tol_m` of the target position and `tol_rad` of its yaw, to the end.

    Returns
    -------
    dict with final_position_error_m (distance at the end of the overlap), final_position_error_pool_m
    (x along, y across, z down, pool frame), final_along_travel_m (+ beyond the target, - short of it,
    along the start -> target direction; None if the target is straight above/below the start),
    final_across_travel_m (+ right of that direction seen from above), final_depth_error_m (+ deeper),
    final_yaw_error_rad, path_deviation_rmse_m / path_deviation_max_m (3-D distance from the prescribed
    trajectory at the same time), target_reached_s (None if never), plan_time_s, compared_s, complete.
    """
    e = measured[-1, :3] - np.asarray(target, dtype=float)[:3]
    c, s = np.cos(-dpsi), np.sin(-dpsi)
    e_pool = [c * e[0] - s * e[1], s * e[0] + c * e[1], e[2]]
    travel = np.asarray(target, dtype=float)[:2] - np.asarray(start, dtype=float)[:2]
    along = across = None
    if np.linalg.norm(travel) > 1e-6:
        u = travel / np.linalg.norm(travel)
        along = float(e[:2] @ u)
        across = float(e[:2] @ np.array([-u[1], u[0]]))
    dev = np.linalg.norm(measured[:, :3] - prescribed[:, :3], axis=1)
    dist = np.linalg.norm(measured[:, :3] - np.asarray(target, dtype=float)[:3], axis=1)
    yaw = np.abs(wrap_angle(measured[:, 5] - target[5]))
    outside = np.flatnonzero((dist > tol_m) | (yaw > tol_rad))
    if outside.size == 0:
        reached = float(t[0])
    elif outside[-1] == t.size - 1:
        reached = None
    else:
        reached = float(t[outside[-1] + 1])
    return {
        "final_position_error_m": float(np.linalg.norm(e)),
        "final_position_error_pool_m": [float(v) for v in e_pool],
        "final_along_travel_m": along,
        "final_across_travel_m": across,
        "final_depth_error_m": float(e[2]),
        "final_yaw_error_rad": float(wrap_angle(measured[-1, 5] - target[5])),
        "path_deviation_rmse_m": float(np.sqrt(np.mean(dev**2))),
        "path_deviation_max_m": float(dev.max()),
        "target_reached_s": reached,
        "target_tolerance_m": float(tol_m),
        "target_tolerance_rad": float(tol_rad),
        "plan_time_s": float(plan_time_s),
        "compared_s": float(t[-1]),
        "complete": bool(t[-1] >= plan_time_s - 1e-6),
    }


def describe_final_offset(f):
    """Where the vehicle ended relative to the target, in words (along and across the way to it, depth)."""
    parts = []
    if f.get("final_along_travel_m") is not None:
        a, c = f["final_along_travel_m"], f["final_across_travel_m"]
        parts.append(f"{abs(a):.2f} m {'beyond' if a >= 0 else 'short of'} it along the way to it")
        parts.append(f"{abs(c):.2f} m to the {'right' if c >= 0 else 'left'}")
    dz = f["final_depth_error_m"]
    parts.append(f"{abs(dz):.2f} m {'deeper' if dz >= 0 else 'shallower'}")
    return ", ".join(parts)


def describe_following(f):
    """The answer to "did the vehicle follow the plan?" in words, from :func:`following_metrics`'s dict."""
    words = []
    end = "at the end of the plan" if f["complete"] else f"when the recording ends ({f['compared_s']:.1f} s)"
    pos = f"{end} the vehicle was {f['final_position_error_m']:.2f} m from the target"
    words.append(pos + " (" + describe_final_offset(f) + ")")
    words.append(f"final yaw error {np.degrees(f['final_yaw_error_rad']):+.1f} deg")
    words.append(
        f"path deviation from the prescribed trajectory: RMSE {f['path_deviation_rmse_m']:.2f} m, "
        f"max {f['path_deviation_max_m']:.2f} m"
    )
    tol = f"within {f['target_tolerance_m']:.2f} m and {np.degrees(f['target_tolerance_rad']):.1f} deg"
    if f["target_reached_s"] is None:
        words.append(f"the target was not reached ({tol}); the plan takes {f['plan_time_s']:.1f} s")
    else:
        words.append(
            f"target reached ({tol}) at {f['target_reached_s']:.1f} s; the plan takes {f['plan_time_s']:.1f} s"
        )
    return words


def describe_miss(miss):
    """A miss of :func:`miss_by_group` in words with units (angles in degrees)."""
    return (
        f"position {miss['position_m']:.3g} m, attitude {np.degrees(miss['attitude_rad']):.3g} deg, "
        f"velocity {miss['velocity_mps']:.3g} m/s, rates {np.degrees(miss['rates_radps']):.3g} deg/s"
    )


def draw_pool(ax, pool_size_m):
    """The pool outline in the pool frame of :data:`POOL_AXES` (y downwards), equal scales, labelled axes."""
    L, W = pool_size_m
    ax.plot([0, L, L, 0, 0], [0, 0, W, W, 0], "-", color="0.3", lw=2)
    ax.set_aspect("equal")
    ax.set_xlim(-0.5, L + 0.5)
    ax.set_ylim(W + 0.5, -0.5)
    ax.set_xlabel(POOL_AXES["x"])
    ax.set_ylabel(POOL_AXES["y"])


def _style(name):
    st = SERIES[name]
    return {"color": st["color"], "linestyle": st["linestyle"], "label": st["label"]}


def comparison_figures(cmp, pool_size_m=(25.0, 16.0)):
    """The comparison figures as matplotlib Figures (no pyplot: the user's backend is left alone).

    Every curve is drawn in the style of :data:`SERIES` (one meaning, one colour).

    Returns
    -------
    dict name -> matplotlib.figure.Figure:

    - ``channels``: six panels like the paper's, b1, b2, b3 [m] and phi, theta, psi [deg] in the plan
      frame: measured, prescribed, predicted (Table 2) and predicted (refit) against time;
    - ``controls``: the plan's six DOF control vs the one the logged commands produced;
    - ``path``: top-down path on the pool outline (pool frame of :data:`POOL_AXES`).
    """
    figs = {}
    order = [("measured", cmp.measured), ("prescribed", cmp.prescribed)] + [
        (k, cmp.predicted[k]) for k in ("table2", "refit") if k in cmp.predicted
    ]
    fig = Figure(figsize=(11, 8))
    axes = fig.subplots(3, 2, sharex=True)
    for k, (ax, name) in enumerate(zip(axes.T.ravel(), CHANNELS)):
        scale, unit = (1.0, "m") if k < 3 else (180 / np.pi, "deg")
        for src, poses in order:
            ax.plot(cmp.t, poses[:, k] * scale, lw=1.2, **_style(src))
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time from plan start [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Pose against time (plan frame: start position and start yaw of the plan)")
    fig.tight_layout()
    figs["channels"] = fig

    fig = Figure(figsize=(11, 7))
    axes = fig.subplots(3, 2, sharex=True)
    for k, (ax, name) in enumerate(zip(axes.T.ravel(), CONTROL_NAMES)):
        ax.plot(cmp.t, cmp.controls_plan[:, k], lw=1.2, **_style("prescribed"))
        if cmp.controls_applied is not None:
            ax.plot(
                cmp.t, cmp.controls_applied[:, k], lw=1, **{**_style("measured"), "label": "logged commands"}
            )
        ax.set_ylabel(f"{name} [{CONTROL_UNITS[k]}]")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time from plan start [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Six DOF controls: the plan's and those the logged thruster commands produced (refit maps)")
    fig.tight_layout()
    figs["controls"] = fig

    fig = Figure(figsize=(8, 8 * pool_size_m[1] / pool_size_m[0] + 0.6))
    ax = fig.subplots()
    draw_pool(ax, pool_size_m)
    for src, poses in order:
        xy = cmp.to_pool(poses)
        ax.plot(xy[:, 0], xy[:, 1], lw=1.4, **_style(src))
    ax.plot(*cmp.to_pool(cmp.prescribed[:1])[0], "o", color="k", label="start")
    if cmp.target is not None:
        ax.plot(*cmp.to_pool(np.asarray(cmp.target)[None, :])[0], "x", color="k", ms=9, mew=2, label="target")
    ax.legend(fontsize=8)
    ax.set_title("Top view of the pool")
    fig.tight_layout()
    figs["path"] = fig
    return figs
