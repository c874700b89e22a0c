"""Prescribed vs experimental runs: alignment, per-channel metrics, refit prediction, figures.

The standard call::

    cmp = compare_run(plan, measured, params, thrusters=thr_df, table2=load_params())
    cmp.metrics["measured"]["b1"]["rmse"]        # [m]
    cmp.metrics_table()                          # DataFrame, one row per channel and source
    figs = comparison_figures(cmp)               # {"channels", "controls", "path"}: Figure objects

Everything here works on arrays, DataFrames and a Plan; reading a run folder and writing
RUN/derived/compare/ is the stage's (odin_id.stages.compare).

`measured` is a state history on the vehicle clock (the fused ``derived/state.csv``, or truth.csv of a
synthetic run) with columns t_s, x_m, y_m, z_m, roll_rad, pitch_rad, yaw_rad; with the body velocities
u_mps .. r_radps as well, predictions start from the measured velocities at the plan start (else at rest).
The plan's eta is relative to the vehicle's start pose; as in the paper, the measured run is aligned to
the plan by its start position and start yaw (roll and pitch are absolute). The plan's t = 0 on the
vehicle clock is the first change of the commanded thruster voltages (or given).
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

__all__ = [
    "CHANNELS",
    "MEASURED_COLUMNS",
    "compare_run",
    "Comparison",
    "align_to_plan",
    "channel_metrics",
    "plan_start_time",
    "comparison_figures",
]

CHANNELS = ("b1", "b2", "b3", "phi", "theta", "psi")
MEASURED_COLUMNS = ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad")
_BODY_COLUMNS = ("u_mps", "v_mps", "w_mps", "p_radps", "q_radps", "r_radps")
_UNITS = ("m", "m", "m", "rad", "rad", "rad")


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

    def metrics_table(self):
        """Metrics as a DataFrame: one row per (source, channel)."""
        rows = []
        for src, m in self.metrics.items():
            if src == "prediction_rmse":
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
            f"measured state history covers {ts[0]:.3f}..{ts[-1]:.3f} s but the plan runs "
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


def compare_run(
    plan,
    measured,
    params,
    *,
    thrusters=None,
    t0_vehicle_s=None,
    table2=None,
    rate_hz=10.0,
    tolerance=(0.1, 0.1, 0.1, 0.05, 0.05, 0.05),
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
    rate_hz : float, default 10.0
        Rate of the comparison time base [Hz].
    tolerance : sequence of 6 float
        "Reached the target" tolerance per channel [m, m, m, rad, rad, rad].

    Returns
    -------
    Comparison
    """
    if t0_vehicle_s is None:
        if thrusters is None:
            raise ValueError(
                "give `thrusters` (thrusters.csv) or `t0_vehicle_s` to place the plan on the vehicle clock"
            )
        t0_vehicle_s = plan_start_time(thrusters)
    T = plan.final_time_s
    t = np.linspace(0.0, T, int(np.floor(T * rate_hz)) + 1)
    if T - t[-1] > 1e-9:
        t = np.append(t, T)
    sig = plan.control_signal()
    prescribed = simulate(sig, params, x0=plan.start, t_eval=t).x[:, :6]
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
    )


def comparison_figures(cmp, pool_size_m=(25.0, 16.0)):
    """The comparison figures as matplotlib Figures (no pyplot: the user's backend is left alone).

    Returns
    -------
    dict name -> matplotlib.figure.Figure:

    - ``channels``: six panels like the paper's: measured (solid) vs prescribed (dashed) vs
      refit-predicted (dotted) for b1, b2, b3, phi, theta, psi;
    - ``controls``: the plan's six DOF control vs the one the logged commands produced;
    - ``path``: top-down path on the pool outline (pool frame).
    """
    figs = {}
    fig = Figure(figsize=(11, 8))
    axes = fig.subplots(3, 2, sharex=True)
    for k, (ax, name) in enumerate(zip(axes.T.ravel(), CHANNELS)):
        scale, unit = (1.0, "m") if k < 3 else (180 / np.pi, "deg")
        ax.plot(cmp.t, cmp.measured[:, k] * scale, "-", color="C0", label="measured")
        ax.plot(cmp.t, cmp.prescribed[:, k] * scale, "--", color="k", label="prescribed")
        for j, (pname, pred) in enumerate(cmp.predicted.items()):
            ax.plot(cmp.t, pred[:, k] * scale, ":", color=f"C{j + 1}", label=f"{pname} prediction")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time from plan start [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Prescribed vs measured vs predicted (plan frame)")
    fig.tight_layout()
    figs["channels"] = fig

    fig = Figure(figsize=(11, 7))
    axes = fig.subplots(3, 2, sharex=True)
    for k, (ax, name) in enumerate(zip(axes.T.ravel(), CONTROL_NAMES)):
        ax.plot(cmp.t, cmp.controls_plan[:, k], "--", color="k", label="plan")
        if cmp.controls_applied is not None:
            ax.plot(cmp.t, cmp.controls_applied[:, k], "-", color="C0", lw=1, label="logged commands")
        ax.set_ylabel(f"{name} [{CONTROL_UNITS[k]}]")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time from plan start [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Six DOF controls")
    fig.tight_layout()
    figs["controls"] = fig

    fig = Figure(figsize=(8, 8 * pool_size_m[1] / pool_size_m[0] + 0.6))
    ax = fig.subplots()
    L, W = pool_size_m
    ax.plot([0, L, L, 0, 0], [0, 0, W, W, 0], "-", color="0.3", lw=2)
    xy = cmp.to_pool(cmp.measured)
    ax.plot(xy[:, 0], xy[:, 1], "-", color="C0", label="measured")
    xy = cmp.to_pool(cmp.prescribed)
    ax.plot(xy[:, 0], xy[:, 1], "--", color="k", label="prescribed")
    for j, (pname, pred) in enumerate(cmp.predicted.items()):
        xy = cmp.to_pool(pred)
        ax.plot(xy[:, 0], xy[:, 1], ":", color=f"C{j + 1}", label=f"{pname} prediction")
    ax.plot(*cmp.to_pool(cmp.prescribed[:1])[0], "o", color="k")
    ax.set_aspect("equal")
    ax.set_xlim(-0.5, L + 0.5)
    ax.set_ylim(-0.5, W + 0.5)
    ax.set_xlabel("pool x [m]")
    ax.set_ylabel("pool y [m]")
    ax.legend(fontsize=8)
    ax.set_title("Top-down path")
    fig.tight_layout()
    figs["path"] = fig
    return figs
