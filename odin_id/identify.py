"""Identification: refit drag, centre of buoyancy and thruster maps from fused pool runs.

The standard call::

    data = [FitRun.from_frames(state, thrusters, track, depth, imu, fusion_summary, name="run1")]
    res = identify(data, params)               # params: the starting VehicleParams (Table 2)
    res.params                                  # refit VehicleParams (with a [fit] section)
    res.table                                   # DataFrame: value, se, ci95, crlb, flags per parameter

Unknowns (groups, see ``PARAM_GROUPS``): per-axis linear and cubic drag, translational and
rotational (12), the CB (xB, yB, zB), and each thruster's thrust value at each of its voltage
breakpoints. Masses, inertias, added masses, g and rho g V stay at the given parameter file: the
equations contain them only as m_i nu_dot_i and J_i Omega_dot_i against thrust and drag, so a common
scale of mass, drag and thrust is not identifiable from motion data (and the buoyancy comes from
the vehicle's trim).

Stage 1 (equation error): with the smoothed states and accelerations of the fusion, the dynamic
equations are affine in all unknowns; the exact parameter Jacobian d xdot / d p of the CasADi model
and d xdot / d u (times the linear PL-map basis) give the regression, solved by weighted (Huber-
reweighted) linear least squares: a unique start.

Stage 2 (output error, multiple shooting): the run is cut into windows (a dropped thruster-log
line is held across when the commands on both sides agree, else it ends the window); each window's
initial state is free, the model (RK4 on the thruster-command grid, one step per command, exact
sensitivities from the CasADi model's Jacobians of the step) is simulated and its output compared
with the measurements themselves (video x, y, heading, depth, IMU roll, pitch and bias-corrected
yaw); IMU roll/pitch biases are nuisance parameters with a prior. (No continuity ties between
windows: tight ties make the problem as non-convex as single shooting.) Solved by Levenberg-Marquardt on the sparse
Jacobian, assembled window by window (the problem has a few hundred unknowns).

Uncertainty: channel noise is re-estimated from the residuals (never below the documented sensor
noise; inflated for residual autocorrelation); standard errors from the Gauss-Newton covariance,
the Cramer-Rao bound from the same Jacobian with the documented sensor noise. Parameters the runs
do not excite are kept at their starting value and flagged "unidentifiable"; relative CRLB above
1 % is "fair", above 10 % "weak", above 100 % "unidentifiable"; correlations above 0.9 are listed.
"""

from __future__ import annotations

import datetime
import functools
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pandas as pd

from odin_id.fusion import (
    FusionNoise,
    imu_yaw_channel,
    measurement_channels,
    video_heading_channel,
    wrap_angle,
)
from odin_id.params import MODEL_PARAM_NAMES, MODEL_PARAM_UNITS, THRUSTER_NAMES
from odin_id.thrusters import pl_basis

__all__ = [
    "PARAM_GROUPS",
    "FitRun",
    "FitResult",
    "identify",
    "load_fit_run",
    "fit_runs",
    "write_fit_outputs",
    "parameter_layout",
    "equation_error_fit",
    "output_error_fit",
    "predict_windows",
    "control_basis",
]

_STATE_COLS = (
    "x_m",
    "y_m",
    "z_m",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "u_mps",
    "v_mps",
    "w_mps",
    "p_radps",
    "q_radps",
    "r_radps",
)
_ACC_COLS = ("du_mps2", "dv_mps2", "dw_mps2", "dp_radps2", "dq_radps2", "dr_radps2")
_MODEL_GROUPS = {
    "drag_lin": ("drag_lin_1", "drag_lin_2", "drag_lin_3"),
    "drag_cubic": ("drag_cubic_1", "drag_cubic_2", "drag_cubic_3"),
    "rot_drag_lin": ("rot_drag_lin_1", "rot_drag_lin_2", "rot_drag_lin_3"),
    "rot_drag_cubic": ("rot_drag_cubic_1", "rot_drag_cubic_2", "rot_drag_cubic_3"),
    "cb": ("xB", "yB", "zB"),
}
PARAM_GROUPS = tuple(_MODEL_GROUPS) + ("thrusters",) + tuple(f"thrusters.{n}" for n in THRUSTER_NAMES)
"""Groups for ``free``/``fix``: the model groups, all thruster maps, or one thruster's map."""

# prior on the IMU roll/pitch bias [rad] (documented IMU spec)
_IMU_BIAS_PRIOR = 0.2 * np.pi / 180  # IMU roll/pitch bias spec (docs/synth.md)
_INTEGRAL_WINDOW_S = 0.5  # stage-1 integration window [s]
_WINDOW_REJECT = 3.0  # windows with residual RMS above 3x the median (and above 3) are left out
# a thruster map point the runs (almost) never reach carries no information and is held; every other
# point is fitted (and flagged by its Cramer-Rao bound). Holding a point the data do see at a wrong
# start value biases its neighbours, the CB and the rotational drag: with a 1 s threshold, points
# reached for 0.1-1 s stayed at Table 2 (10 % off) and pulled e.g. v3@+5V 14 standard errors off.
DEFAULT_WINDOW_S = 15.0  # multiple-shooting window of stage 2 [s] (reached by continuation from 5 s)
_MIN_WINDOW_S = 5.0
# unknowns of one window: its initial state (12) and an offset of the bias-corrected IMU yaw (1):
# the IMU yaw error left after the fusion's bias correction (a random walk, the bias knots' own
# error) is slow, so within a window it is a constant; taken as white, it pulled the horizontal
# maps and drag off (seed 8 of the 90 s runs: 55 -> 62 of 63 intervals covering the truth)
_NL = 13
HOLDOUT_HORIZON_S = 30.0  # hold-out prediction windows [s] (see predict_windows, docs/identification.md)
HOLDOUT_OBSERVE_S = 2.0  # of which the first seconds fix the initial state and are not scored
_GAP_HOLD_V = 0.1  # a thruster-log gap is held across when the commands on both sides agree to this [V]
_GAP_HOLD_S = 0.5  # ... and it is no longer than this [s]; otherwise it ends the fit window
_MIN_EXCITATION_S = 0.02  # basis weight x time [s] (less than one 30 ms command at the breakpoint)


@dataclass(frozen=True)
class FitRun:
    """One run's data for the fit (all times on the vehicle clock).

    Attributes
    ----------
    name : str
    state : DataFrame
        Fusion output (derived/state.csv columns).
    t_cmd : ndarray (n,)
        Thruster command times [s] (strictly increasing).
    volts : ndarray (n, 8)
        Commanded voltages [V], held until the next command.
    channels : list
        Measurement channels (``odin_id.fusion.measurement_channels`` + IMU yaw).
    """

    name: str
    state: pd.DataFrame
    t_cmd: np.ndarray
    volts: np.ndarray
    channels: list = field(repr=False)

    @classmethod
    def from_frames(cls, state, thrusters, track, depth, imu, fusion_summary=None, noise=None, name="run"):
        """Build from DataFrames: fusion state, thrusters log, track, depth and IMU logs.

        `fusion_summary` (derived/fusion.json) supplies the IMU yaw bias; without it the IMU yaw
        is not used.
        """
        noise = noise or FusionNoise()
        missing = [c for c in ("t_s",) + _STATE_COLS + _ACC_COLS if c not in state.columns]
        if missing:
            raise ValueError(
                f"run {name}: state (derived/state.csv) lacks column `{missing[0]}`: run `odin fuse` first"
            )
        cols = ["t_s"] + [f"{n}_V" for n in THRUSTER_NAMES]
        miss = [c for c in cols if c not in thrusters.columns]
        if miss:
            raise ValueError(f"run {name}: thrusters log lacks column `{miss[0]}`")
        thr = thrusters.drop_duplicates(subset=["t_s"], keep="first")
        t_cmd = thr["t_s"].to_numpy(float)
        V = thr[cols[1:]].to_numpy(float)
        if not (np.all(np.isfinite(t_cmd)) and np.all(np.isfinite(V))):
            raise ValueError(f"run {name}: thrusters log has NaN values")
        if np.any(np.diff(t_cmd) <= 0):
            raise ValueError(f"run {name}: thrusters log time `t_s` goes backwards")
        t0, t1 = float(state["t_s"].iloc[0]), float(state["t_s"].iloc[-1])
        chans, meta = measurement_channels(track, depth, imu, noise, t_range=(t0, t1))
        # the heading as the fusion used it: its offset against the IMU removed, its measured
        # scatter as noise, outliers (marker read as the wrong end) dropped
        vh = (fusion_summary or {}).get("video_heading")
        if vh:
            chans[5] = video_heading_channel(chans[5], vh["offset_rad"], vh["scatter_deg"])[0]
        else:
            chans[5] = video_heading_channel(chans[5])[0]
        if fusion_summary and "imu_yaw_bias_knots" in fusion_summary:
            k = fusion_summary["imu_yaw_bias_knots"]
            if k.get("estimated"):
                chans.append(imu_yaw_channel(meta, noise, k["t_s"], k["rad"], True))
        return cls(name, state, t_cmd, V, chans)


@dataclass(frozen=True)
class FitResult:
    """Result of :func:`identify`.

    Attributes
    ----------
    params : VehicleParams
        The refit parameters (fixed and unidentifiable ones at their starting values), with ``fit``.
    table : DataFrame
        One row per candidate parameter: name, unit, group, start, stage1, value, se, ci_low,
        ci_high, crlb, rel_crlb, identifiability, fitted (bool), note.
    correlations : list of (name_a, name_b, r)
        Pairs with |r| > 0.9.
    residuals : dict
        Per run and channel: t, residual (physical units) of stage 2.
    channel_sigma : dict
        Per channel: documented, estimated and used noise.
    """

    success: bool
    status: int
    message: str
    params: object
    table: pd.DataFrame
    correlations: list
    residuals: dict = field(repr=False)
    channel_sigma: dict
    iterations: int = 0
    cost: float = float("nan")
    windows: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------------
# parameter layout
@dataclass(frozen=True)
class _Layout:
    names: tuple
    units: tuple
    groups: tuple
    model_idx: np.ndarray  # for each candidate: index into p (27) or -1
    newton_idx: np.ndarray  # for each candidate: index into concatenated newtons or -1
    free: np.ndarray  # bool per candidate
    p0: np.ndarray  # (27,)
    n0: np.ndarray  # (n_newtons,)

    @property
    def theta0(self):
        return np.array(
            [self.p0[m] if m >= 0 else self.n0[k] for m, k in zip(self.model_idx, self.newton_idx)]
        )

    def split(self, theta):
        """Full p (27) and newtons vectors from candidate values `theta` (all candidates)."""
        p, n = self.p0.copy(), self.n0.copy()
        mi, ni = self.model_idx >= 0, self.newton_idx >= 0
        p[self.model_idx[mi]] = theta[mi]
        n[self.newton_idx[ni]] = theta[ni]
        return p, n


def parameter_layout(params, free=None, fix=()):
    """The candidate unknowns of `params` and which are free.

    Parameters
    ----------
    params : VehicleParams
    free : sequence of str, optional
        Groups to fit (default: all of PARAM_GROUPS).
    fix : sequence of str
        Groups to keep at their value (applied after `free`).
    """
    for g in list(free or ()) + list(fix):
        if g not in PARAM_GROUPS:
            raise ValueError(f"unknown parameter group {g!r} (valid: {', '.join(PARAM_GROUPS)})")
    free_set = set(free) if free else set(PARAM_GROUPS)
    if "thrusters" in free_set:
        free_set |= {f"thrusters.{n}" for n in THRUSTER_NAMES}
    for g in fix:
        free_set.discard(g)
        if g == "thrusters":
            free_set -= {f"thrusters.{n}" for n in THRUSTER_NAMES}
    names, units, groups, mi, ni, fr = [], [], [], [], [], []
    for g, members in _MODEL_GROUPS.items():
        for m in members:
            k = MODEL_PARAM_NAMES.index(m)
            names.append(m)
            units.append(MODEL_PARAM_UNITS[k])
            groups.append(g)
            mi.append(k)
            ni.append(-1)
            fr.append(g in free_set)
    k = 0
    for t in params.thrusters:
        for v in t.volts:
            names.append(f"{t.name}@{v:+g}V")
            units.append("N")
            groups.append(f"thrusters.{t.name}")
            mi.append(-1)
            ni.append(k)
            fr.append(f"thrusters.{t.name}" in free_set)
            k += 1
    return _Layout(
        tuple(names),
        tuple(units),
        tuple(groups),
        np.array(mi),
        np.array(ni),
        np.array(fr),
        params.to_vector(),
        np.concatenate(params.thruster_newtons),
    )


def control_basis(volts, params):
    """Matrix M (n, 6, n_newtons) with six DOF control u = M @ newtons for voltages `volts` (n, 8).

    The PL maps are linear in their thrust values (hat basis, ``odin_id.thrusters.pl_basis``) and
    the TCMs are linear in the thrusts, so this is exact.
    """
    volts = np.atleast_2d(np.asarray(volts, float))
    sizes = [len(t.volts) for t in params.thrusters]
    M = np.zeros((volts.shape[0], 6, sum(sizes)))
    th, tv = np.array(params.tcm_h), np.array(params.tcm_v)
    rows_h, rows_v = (0, 1, 5), (2, 3, 4)
    k = 0
    for i, t in enumerate(params.thrusters):
        basis = np.stack(pl_basis(volts[:, i], t.volts), axis=1)  # (n, n_i)
        col = th[:, i] if i < 4 else tv[:, i - 4]
        rows = rows_h if i < 4 else rows_v
        for r, c in zip(rows, col):
            M[:, r, k : k + sizes[i]] = c * basis
        k += sizes[i]
    return M


def _zoh_index(t_cmd, t):
    return np.clip(np.searchsorted(t_cmd, t, side="right") - 1, 0, t_cmd.size - 1)


# ---------------------------------------------------------------------------------------------------
# stage 1
@functools.cache
def _mapped_jac(n):
    from odin_id.model import jacobian_function

    return jacobian_function().map(n)


@functools.cache
def _mapped_rhs(n):
    from odin_id.model import rhs_function

    return rhs_function().map(n)


def _regression(run, layout, params, theta):
    """Integrated equation-error regression of one run: J (6m, n_cand), residual r (6m,), sd (6m,)."""
    st = run.state
    t = st["t_s"].to_numpy(float)
    keep = t >= run.t_cmd[0]
    t = t[keep]
    X = st.loc[keep, list(_STATE_COLS)].to_numpy(float)
    sd = st.loc[keep, [c + "_sd" for c in _ACC_COLS]].to_numpy(float)
    sdx = st.loc[keep, [c + "_sd" for c in _STATE_COLS]].to_numpy(float)
    V = run.volts[_zoh_index(run.t_cmd, t)]
    M = control_basis(V, params)
    p, nw = layout.split(theta)
    u = M @ nw
    n = t.size
    f = np.array(_mapped_rhs(n)(X.T, u.T, p))[6:12].T  # (n, 6)
    A, B, P = (np.array(a) for a in _mapped_jac(n)(X.T, u.T, p))
    A = A.reshape(12, n, 12).transpose(1, 0, 2)[:, 6:12]  # (n, 6, 12)
    # equation-error variance: acceleration noise plus the state uncertainty through d f / d x
    sd = np.sqrt(sd**2 + np.einsum("nij,nj->ni", A**2, sdx**2))
    B = B.reshape(12, n, 6).transpose(1, 0, 2)[:, 6:12]  # (n, 6, 6)
    P = P.reshape(12, n, 27).transpose(1, 0, 2)[:, 6:12]  # (n, 6, 27)
    J = np.zeros((n, 6, len(layout.names)))
    mi, ni = layout.model_idx >= 0, layout.newton_idx >= 0
    J[:, :, mi] = P[:, :, layout.model_idx[mi]]
    J[:, :, ni] = np.einsum("nij,njk->nik", B, M[:, :, layout.newton_idx[ni]])
    # integrated equation error over windows of about 0.5 s: (nu, Omega)(b) - (nu, Omega)(a) =
    # integral of f dt. Velocities are smoothed far better than accelerations (which the smoother
    # smears at every thrust step), so this removes most of the stage-1 bias.
    dt = np.diff(t)[:, None]
    cf = np.concatenate([np.zeros((1, 6)), np.cumsum(0.5 * (f[1:] + f[:-1]) * dt, axis=0)])
    cJ = np.concatenate(
        [np.zeros((1,) + J.shape[1:]), np.cumsum(0.5 * (J[1:] + J[:-1]) * dt[:, :, None], axis=0)]
    )
    var_int = np.concatenate([np.zeros((1, 6)), np.cumsum((sd[1:] ** 2) * dt**2, axis=0)])
    L = max(int(round(_INTEGRAL_WINDOW_S / np.median(dt))), 1)
    a = np.arange(0, n - L, L)
    b = a + L
    vel = X[:, 6:12]
    sdv = sdx[:, 6:12]
    r = ((cf[b] - cf[a]) - (vel[b] - vel[a])).reshape(-1)
    Jw = (cJ[b] - cJ[a]).reshape(a.size * 6, -1)
    sdw = np.sqrt(sdv[a] ** 2 + sdv[b] ** 2 + (var_int[b] - var_int[a])).reshape(-1)
    return Jw, r, sdw, M


def equation_error_fit(runs, layout, params, huber=2.0, iterations=4):
    """Stage 1: Huber-reweighted weighted linear least squares of the equation error.

    Returns
    -------
    theta : ndarray (n_cand,)
        Candidate values (non-free ones unchanged).
    info : dict
        "excitation": per candidate, the time-integrated basis weight for thruster points [s]
        (inf for model parameters), "rms": weighted residual RMS.
    """
    theta = layout.theta0.copy()
    Js, rs, sds, Ms = zip(*(_regression(r, layout, params, theta) for r in runs))
    J, r, sd = np.vstack(Js), np.concatenate(rs), np.concatenate(sds)
    exc = np.full(len(layout.names), np.inf)
    ni = layout.newton_idx >= 0
    tot = np.zeros(layout.n0.size)
    for run in runs:
        dt = np.diff(np.append(run.t_cmd, run.t_cmd[-1]))
        sizes = [len(t.volts) for t in params.thrusters]
        k = 0
        for i, tmap in enumerate(params.thrusters):
            b = np.stack(pl_basis(run.volts[:, i], tmap.volts), axis=1)
            tot[k : k + sizes[i]] += dt @ b
            k += sizes[i]
    exc[ni] = tot[layout.newton_idx[ni]]
    free = layout.free & (exc >= _MIN_EXCITATION_S)
    # dead band: the zero-thrust breakpoints stay at 0 N (a thrust offset along the null vector of a
    # TCM, e.g. the same offset on h1..h4, moves no force or torque and cannot be seen in motion)
    free &= ~((layout.newton_idx >= 0) & (layout.theta0 == 0.0))
    colnorm = np.linalg.norm(J, axis=0)
    free &= colnorm > 1e-12 * max(colnorm.max(), 1.0)
    sd = np.maximum(sd, 1e-6)
    w = 1.0 / sd
    Jf = J[:, free]
    for _ in range(iterations):
        A = Jf * w[:, None]
        b = -r * w
        scale = np.linalg.norm(A, axis=0)
        scale[scale == 0] = 1.0
        As = A / scale
        d = np.linalg.solve(As.T @ As + 1e-12 * np.eye(As.shape[1]), As.T @ b) / scale
        e = (r + Jf @ d) / sd
        s = 1.4826 * np.median(np.abs(e))
        hub = np.where(np.abs(e) <= huber * s, 1.0, huber * s / np.maximum(np.abs(e), 1e-300))
        w = np.sqrt(hub) / sd
    theta[free] += d
    # a drag with the wrong sign is no start for stage 2: use the starting value
    drag = np.array([g.startswith(("drag", "rot_drag")) for g in layout.groups])
    wrong = free & drag & (theta > 0)
    theta[wrong] = layout.theta0[wrong]
    rms = float(np.sqrt(np.mean(((r + Jf @ d) / sd) ** 2)))
    # covariance of the weighted regression (residual variance from the fit)
    As = (Jf / sd[:, None]) / scale
    cov = np.linalg.pinv(As.T @ As) / np.outer(scale, scale) * max(rms, 1.0) ** 2
    return theta, {"excitation": exc, "free": free, "rms": rms, "cov": cov}


# ---------------------------------------------------------------------------------------------------
# stage 2: RK4 shooting with exact sensitivities
@functools.cache
def _step_functions():
    from odin_id.model import rhs_function
    from odin_id.schemes import rk4_step

    f = rhs_function()
    x = ca.SX.sym("x", 12)
    u = ca.SX.sym("u", 6)
    p = ca.SX.sym("p", 27)
    h = ca.SX.sym("h")
    xn = rk4_step(f, x, u, p, h)
    sim = ca.Function("odin_rk4", [x, u, p, h], [xn])
    sens = ca.Function("odin_rk4_sens", [x, u, p, h], [xn, ca.jacobian(xn, ca.vertcat(x, u, p))])
    return sim, sens


@functools.lru_cache(maxsize=64)
def _mapped_step(n, with_sens):
    sim, sens = _step_functions()
    return (sens if with_sens else sim).map(n)


class _Shooter:
    """Windows of one run on the thruster-command grid, and its measurements assigned to steps."""

    def __init__(self, run, params, window_s, split_at_dropped=True):
        t0, t1 = float(run.state["t_s"].iloc[0]), float(run.state["t_s"].iloc[-1])
        tc = run.t_cmd
        grid = np.concatenate([[max(t0, tc[0])], tc[(tc > max(t0, tc[0])) & (tc < t1)], [t1]])
        if grid.size < 3:
            raise ValueError(f"run {run.name}: the thruster log does not cover the fused interval")
        h = np.diff(grid)
        volts = run.volts[_zoh_index(tc, grid[:-1])]
        M = control_basis(volts, params)
        hmed = np.median(h)
        K = max(int(round(window_s / hmed)), 4)
        # windows of K steps. A dropped thruster-log line (a step much longer than the loop period)
        # hides the command sent during it. When the commands on both sides of the gap agree (within
        # _GAP_HOLD_V on every thruster) and the gap is short (<= _GAP_HOLD_S), the vehicle held that
        # command (ODIN's commands change smoothly or in held steps): the previous command is held
        # across the gap (zero-order hold) and the window goes on. Otherwise (a step inside the gap: its
        # time is unknown, an unknown impulse) the gap ends the window, so the next window's free initial
        # state absorbs the impulse instead of biasing the parameters.
        gap = h > 1.5 * hmed
        jump = np.zeros(h.size, bool)
        jump[:-1] = np.max(np.abs(volts[1:] - volts[:-1]), axis=1) > _GAP_HOLD_V
        breaks = gap & (jump | (h > _GAP_HOLD_S))
        starts = [0]
        for i in range(1, h.size):
            if i - starts[-1] >= K or (split_at_dropped and breaks[i - 1]):
                starts.append(i)
        starts.append(h.size)
        W = len(starts) - 1
        self.K, self.W = K, W
        self.h = np.zeros((W, K))
        self.M = np.zeros((W, K, 6, M.shape[2]))
        self.t_start = np.zeros((W, K))
        flat = np.empty(h.size, int)
        for w in range(W):
            i0, i1 = starts[w], starts[w + 1]
            n = i1 - i0
            self.h[w, :n] = h[i0:i1]
            self.M[w, :n] = M[i0:i1]
            self.t_start[w, :n] = grid[i0:i1]
            self.t_start[w, n:] = grid[i1]
            flat[i0:i1] = w * K + np.arange(n)
        self.t_win0 = self.t_start[:, 0]
        self.n_dropped_commands = int(np.sum(gap))
        self.n_gap_breaks = int(np.sum(breaks)) if split_at_dropped else 0
        self.name = run.name
        st = run.state
        ts = st["t_s"].to_numpy(float)
        Xs = st[list(_STATE_COLS)].to_numpy(float)
        self.x0_guess = np.column_stack([np.interp(self.t_win0, ts, Xs[:, j]) for j in range(12)])
        # measurements: flat step index s = w * K + j; alpha in [0, 1]
        self.meas = []
        for axis, t, z, sig, wrap, name in run.channels:
            inside = (t >= grid[0]) & (t <= grid[-1])  # only samples the simulation covers
            t, z, sig = t[inside], z[inside], sig[inside]
            if t.size == 0:
                continue
            i = np.clip(np.searchsorted(grid[:-1], t, side="right") - 1, 0, h.size - 1)
            a = np.clip((t - grid[i]) / np.maximum(h[i], 1e-12), 0.0, 1.0)
            self.meas.append(
                dict(axis=axis, step=flat[i], alpha=a, z=z, sigma=sig, wrap=wrap, name=name, t=t)
            )

    def simulate(self, x0, p, nw, with_sens=False, n_theta_cols=None):
        """States at every grid point (W, K+1, 12); with sensitivities (W, K+1, 12, 12 + n_cand).

        A window whose state leaves the physical range (non-finite, |pitch| > 1.4 rad, speed
        > 10 m/s, rate > 20 rad/s, position > 1 km) is frozen at its last good state with zero
        sensitivities from there on, and flagged in ``self.diverged`` (W,): no NaN or overflow
        leaves this method, the caller decides what to do with the window.
        """
        W, K = self.W, self.K
        X = np.empty((W, K + 1, 12))
        X[:, 0] = x0
        step = _StepBuffer(W, with_sens, p)
        div = ~_physical(X[:, 0])
        X[div, 0] = np.nan_to_num(X[div, 0], nan=0.0, posinf=0.0, neginf=0.0)
        if with_sens:
            ncand = n_theta_cols
            S = np.empty((W, K + 1, 12, 12 + ncand[0].size + ncand[1].size))
            S[:, 0] = 0.0
            S[:, 0, :, :12] = np.eye(12)
        with np.errstate(all="ignore"):
            for j in range(K):
                Xn, J = step(X[:, j], self.M[:, j] @ nw, self.h[:, j])
                bad = div | ~_physical(Xn)
                Xn[bad] = X[bad, j]
                X[:, j + 1] = Xn
                if with_sens:
                    Jx, Ju, Jp = J[:, :, :12], J[:, :, 12:18], J[:, :, 18:]
                    mcols, ncols = ncand
                    Jth = np.concatenate([Jp[:, :, mcols], Ju @ self.M[:, j][:, :, ncols]], axis=2)
                    S[:, j + 1] = Jx @ S[:, j]
                    S[:, j + 1, :, 12:] += Jth
                    S[bad, j + 1] = 0.0
                    bad |= ~np.all(np.isfinite(S[:, j + 1]), axis=(1, 2))
                    S[bad, j + 1] = 0.0
                div = bad
        self.diverged = div
        return (X, S) if with_sens else X


class _StepBuffer:
    """One RK4 step of W windows at once, evaluated by CasADi straight into NumPy buffers.

    (``Function.buffer``: no DM conversion of inputs or outputs; half the time of a plain call.)
    Call with x (W, 12), u (W, 6), h (W,); returns (x_next (W, 12), J (W, 12, 45) or None), where
    J = d x_next / d (x, u, p) (dense copy of CasADi's sparse Jacobian).
    """

    def __init__(self, W, with_sens, p):
        f = _mapped_step(W, with_sens)
        self._buf, self._eval = f.buffer()
        self.x = np.zeros((W, 12))
        self.u = np.zeros((W, 6))
        self.p = np.ascontiguousarray(np.tile(np.asarray(p, float), (W, 1)))
        self.h = np.zeros(W)
        self.xn = np.zeros((W, 12))
        for i, a in enumerate((self.x, self.u, self.p, self.h)):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(self.xn))
        self.with_sens = with_sens
        if with_sens:
            rows, cols, nnz = _jac_pattern()
            self._rc = (rows, cols)
            self.jnz = np.zeros((W, nnz))
            self.J = np.zeros((W, 12, 45))
            self._buf.set_res(1, memoryview(self.jnz))

    def __call__(self, x, u, h):
        self.x[:] = x
        self.u[:] = u
        self.h[:] = h
        self._eval()
        if not self.with_sens:
            return self.xn.copy(), None
        self.J[:, self._rc[0], self._rc[1]] = self.jnz
        return self.xn.copy(), self.J  # J is overwritten by the next call: use it at once


@functools.cache
def _jac_pattern():
    sp = _step_functions()[1].sparsity_out(1)
    rows, cols = sp.get_triplet()
    return np.array(rows), np.array(cols), sp.nnz()


def _physical(X):
    """Rows of states (n, 12) inside the range a simulation of ODIN can reach (bool, (n,))."""
    fin = np.all(np.isfinite(X), axis=1)
    Xs = np.where(fin[:, None], X, 0.0)
    return (
        fin
        & (np.abs(Xs[:, 4]) < 1.4)
        & (np.max(np.abs(Xs[:, 0:3]), axis=1) < 1e3)
        & (np.linalg.norm(Xs[:, 6:9], axis=1) < 10.0)
        & (np.linalg.norm(Xs[:, 9:12], axis=1) < 20.0)
    )


def _predict_meas(X, m, K, bias, yaw_offset=None):
    s = m["step"]
    w, j = s // K, s % K
    a = m["alpha"]
    ax = m["axis"]
    pred = (1 - a) * X[w, j, ax] + a * X[w, j + 1, ax]
    if m["name"] == "imu_roll":
        pred = pred + bias[0]
    elif m["name"] == "imu_pitch":
        pred = pred + bias[1]
    elif m["name"] == "imu_yaw" and yaw_offset is not None:
        pred = pred + yaw_offset[w]
    e = pred - m["z"]
    return wrap_angle(e) if m["wrap"] else e


class _Problem:
    def __init__(self, runs, layout, params, window_s, split_at_dropped=True):
        self.layout = layout
        self.sh = [_Shooter(r, params, window_s, split_at_dropped) for r in runs]
        self.sigma = {}  # channel name -> used sigma (physical)
        for s in self.sh:
            for m in s.meas:
                self.sigma.setdefault(m["name"], float(np.median(m["sigma"])))
        self.nominal = dict(self.sigma)
        self.window_ok = [np.ones(s.W, bool) for s in self.sh]
        self.diverged_windows = [np.zeros(s.W, bool) for s in self.sh]

    def window_rms(self, z, theta_full):
        """Normalised residual RMS of every window (list per run)."""
        _, x0s, biases = self.unpack(z, theta_full)
        th = self.unpack(z, theta_full)[0]
        p, nw = self.layout.split(th)
        out = []
        for ir, (s, x0) in enumerate(zip(self.sh, x0s)):
            X = s.simulate(x0[:, :12], p, nw)
            ss, nn = np.zeros(s.W), np.zeros(s.W)
            for m in s.meas:
                e = _predict_meas(X, m, s.K, biases[ir], x0[:, 12]) / self.sigma[m["name"]]
                w = m["step"] // s.K
                np.add.at(ss, w, e * e)
                np.add.at(nn, w, 1)
            rms = np.sqrt(ss / np.maximum(nn, 1))
            rms[s.diverged] = np.inf
            out.append(rms)
        return out

    def set_free(self, free):
        self.free = free
        lay = self.layout
        fm = free & (lay.model_idx >= 0)
        fn = free & (lay.newton_idx >= 0)
        self.mcols = lay.model_idx[fm]
        self.ncols = lay.newton_idx[fn]
        # order of theta columns inside S: model first then newtons; map to candidate indices
        self.cand_of_col = np.concatenate([np.flatnonzero(fm), np.flatnonzero(fn)])
        self.nth = self.cand_of_col.size
        self.nx = _NL * sum(s.W for s in self.sh)
        self.nz = self.nth + self.nx + 2 * len(self.sh)

    def unpack(self, z, theta_full):
        th = theta_full.copy()
        th[self.cand_of_col] = z[: self.nth]
        out, k = [], self.nth
        for s in self.sh:
            x0 = z[k : k + _NL * s.W].reshape(s.W, _NL)
            k += _NL * s.W
            out.append(x0)
        biases = z[k:].reshape(len(self.sh), 2)
        return th, out, biases

    def pack(self, theta_full, x0s, biases):
        """z from candidate values, window unknowns (W, 12) states (IMU yaw offsets 0) or (W, 13)."""
        x0s = [np.column_stack([x, np.zeros(len(x))]) if x.shape[1] == 12 else x for x in x0s]
        return np.concatenate(
            [theta_full[self.cand_of_col]] + [x.reshape(-1) for x in x0s] + [np.asarray(biases).reshape(-1)]
        )

    def residuals(self, z, theta_full, jac=False, sigma=None, physical=False):
        """Normalised residuals (and with `jac` their Jacobian as a _JacBlocks)."""
        sigma = sigma or self.sigma
        th, x0s, biases = self.unpack(z, theta_full)
        p, nw = self.layout.split(th)
        res, blocks, prior = [], [], []
        phys = {}
        row_ch = []
        r0 = 0
        xoff = self.nth
        boff = self.nth + self.nx
        for ir, (s, x0) in enumerate(zip(self.sh, x0s)):
            if jac:
                X, S = s.simulate(x0[:, :12], p, nw, True, (self.mcols, self.ncols))
            else:
                X = s.simulate(x0[:, :12], p, nw)
            new_div = s.diverged & self.window_ok[ir]
            if new_div.any():
                if not jac:  # a trial step: the step is refused (the LM damps further)
                    raise RuntimeError(
                        f"run {s.name}: the model simulation diverged in {int(new_div.sum())} window(s)"
                    )
                # at an accepted point (or the start): those windows are left out and counted
                self.window_ok[ir] = self.window_ok[ir] & ~new_div
                self.diverged_windows[ir] |= new_div
            ok = self.window_ok[ir]
            rows_r, win_r, D_r = [], [], []
            for m in s.meas:
                e = _predict_meas(X, m, s.K, biases[ir], x0[:, 12])
                keep = ok[m["step"] // s.K]
                sg = np.where(keep, sigma[m["name"]], np.inf)  # left-out windows: zero weight
                res.append(e / sg)
                row_ch.append(np.full(e.size, m["name"], dtype=object))
                phys.setdefault(s.name, {})[m["name"]] = (m["t"], e)
                if jac:
                    st = m["step"]
                    w, j = st // s.K, st % s.K
                    a = m["alpha"][:, None]
                    # columns: window state (12), parameters (nth), run IMU biases (2), window IMU yaw offset
                    D = np.zeros((e.size, 15 + self.nth))
                    D[:, : 12 + self.nth] = ((1 - a) * S[w, j, m["axis"]] + a * S[w, j + 1, m["axis"]]) / sg[
                        :, None
                    ]
                    if m["name"] == "imu_roll":
                        D[:, -3] = 1.0 / sg
                    elif m["name"] == "imu_pitch":
                        D[:, -2] = 1.0 / sg
                    elif m["name"] == "imu_yaw":
                        D[:, -1] = 1.0 / sg
                    rows_r.append(r0 + np.arange(e.size))
                    win_r.append(w)
                    D_r.append(D)
                r0 += e.size
            if jac:
                blocks.append(
                    (np.concatenate(rows_r), np.concatenate(win_r), np.vstack(D_r), xoff, boff + 2 * ir)
                )
            # prior on the IMU biases
            res.append(biases[ir] / _IMU_BIAS_PRIOR)
            row_ch.append(np.full(2, None, dtype=object))
            prior += [
                (r0, boff + 2 * ir, 1.0 / _IMU_BIAS_PRIOR),
                (r0 + 1, boff + 2 * ir + 1, 1.0 / _IMU_BIAS_PRIOR),
            ]
            r0 += 2
            xoff += _NL * s.W
        r = np.concatenate(res)
        if physical:
            return r, phys
        if not jac:
            return r
        self.row_channel = np.concatenate(row_ch)
        return r, _JacBlocks(blocks, prior, r.size, self.nz, self.nth)

    def rescaled(self, J, sigma_from, sigma_to):
        """J of the same point with the channel noise `sigma_to` instead of `sigma_from`."""
        f = np.array([1.0 if c is None else sigma_from[c] / sigma_to[c] for c in self.row_channel])
        return J.scaled(f)


class _JacBlocks:
    """The shooting Jacobian by windows: each measurement row depends only on its window's initial
    state (12), the parameters (nth) and its run's two IMU biases; normal equations are assembled
    window by window with dense products (no general sparse product)."""

    def __init__(self, blocks, prior, n_rows, nz, nth, row_scale=None):
        self.blocks, self.prior, self.shape, self.nth = blocks, prior, (n_rows, nz), nth
        self.row_scale = row_scale

    def scaled(self, f):
        return _JacBlocks(
            self.blocks,
            self.prior,
            self.shape[0],
            self.shape[1],
            self.nth,
            f if self.row_scale is None else f * self.row_scale,
        )

    def normal(self, r=None):
        """(J^T J, J^T r) as dense arrays."""
        nz, nth = self.shape[1], self.nth
        N = np.zeros((nz, nz))
        g = np.zeros(nz)
        for rows, win, D, xoff, bcol in self.blocks:
            if not np.all(np.isfinite(D)):
                raise RuntimeError("non-finite sensitivities reached the normal equations of the fit")
            if self.row_scale is not None:
                D = D * self.row_scale[rows][:, None]
            order = np.argsort(win, kind="stable")
            ws = win[order]
            cuts = np.flatnonzero(np.diff(ws)) + 1
            for seg in np.split(order, cuts):
                w = win[seg[0]]
                cols = np.concatenate(
                    [
                        xoff + _NL * w + np.arange(12),
                        np.arange(nth),
                        bcol + np.arange(2),
                        [xoff + _NL * w + 12],
                    ]
                )
                Dw = D[seg]
                N[np.ix_(cols, cols)] += Dw.T @ Dw
                if r is not None:
                    g[cols] += Dw.T @ r[rows[seg]]
        for row, col, v in self.prior:
            f = 1.0 if self.row_scale is None else self.row_scale[row]
            N[col, col] += (v * f) ** 2
            if r is not None:
                g[col] += v * f * r[row]
        return N, g


def _lm(problem, z0, theta_full, max_iter=30, tol=1e-7, progress=None, active=None):
    """Levenberg-Marquardt with Marquardt scaling on the normal equations of the window Jacobian.

    `active` (bool mask over z): only these unknowns move (the others are held).
    """
    z = z0.copy()
    act = np.ones(z.size, bool) if active is None else np.asarray(active, bool)
    r, J = problem.residuals(z, theta_full, jac=True)
    cost = 0.5 * r @ r
    if not np.isfinite(cost):
        raise RuntimeError("the fit's residuals at the start are not finite (NaN in a measurement or state)")
    lam = 1e-3
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is reported after the loop)
        N, g = J.normal(r)
        ia = np.flatnonzero(act)
        N, g = N[np.ix_(ia, ia)], g[ia]
        dN = np.maximum(np.diag(N), 1e-12 * max(np.diag(N).max(), 1.0))
        improved = False
        for _ in range(12):
            try:
                dz = np.zeros(z.size)
                dz[act] = -np.linalg.solve(N + lam * np.diag(dN), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            try:
                r_new = problem.residuals(z + dz, theta_full)
            except RuntimeError:
                lam *= 10
                continue
            c_new = 0.5 * r_new @ r_new
            if np.isfinite(c_new) and c_new < cost:
                improved = True
                break
            lam *= 5
        if progress is not None:
            progress.update(1)
            progress.set_postfix(cost=f"{cost:.6g}", lam=f"{lam:.1e}")
        if not improved:
            break
        rel = (cost - c_new) / max(cost, 1e-300)
        z = z + dz
        lam = max(lam / 3, 1e-9)
        r, J = problem.residuals(z, theta_full, jac=True)
        cost = 0.5 * r @ r
        if rel < tol:
            break
    return z, r, J, cost, it


def output_error_fit(
    runs, layout, params, theta_start, free, window_s=5.0, max_iter=30, progress=False, covariance=True
):
    """Stage 2: multiple-shooting output-error fit. Returns (theta, info dict)."""
    prob = _Problem(runs, layout, params, window_s)
    prob.set_free(free)
    z0 = prob.pack(theta_start, [s.x0_guess for s in prob.sh], np.zeros((len(prob.sh), 2)))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=2 * max_iter, desc="odin fit (output error)", unit="it", leave=False)
    # the windows' initial states first (parameters held): puts every window in its basin
    hold = np.zeros(z0.size, bool)
    hold[prob.nth :] = True
    z0, _, _, _, it0 = _lm(prob, z0, theta_start, 8, 1e-4, progress=bar, active=hold)
    # windows the model cannot follow even with their own initial state (a lost heading during a
    # fast spin, a glitch) are left out of the fit, counted and reported
    rms = prob.window_rms(z0, theta_start)
    for ir, rw in enumerate(rms):
        lim = max(_WINDOW_REJECT * np.median(rw), 3.0)
        prob.window_ok[ir] = rw <= lim
    z, r, J, cost, it1 = _lm(prob, z0, theta_start, max_iter, progress=bar)
    it1 += it0
    if not covariance:
        if bar is not None:
            bar.close()
        return prob.unpack(z, theta_start)[0], {"iterations": it1, "cost": float(cost)}
    # re-estimate the channel noise (never below the documented level), refit once
    theta, _, _ = prob.unpack(z, theta_start)
    _, phys = prob.residuals(z, theta_start, physical=True)
    est, infl = {}, {}
    for name in prob.sigma:
        e = np.concatenate([phys[run][name][1] for run in phys if name in phys[run]])
        est[name] = float(np.sqrt(np.mean(e**2)))
        es = [phys[run][name] for run in phys if name in phys[run]]
        rho = _lag1(es)
        infl[name] = float(np.sqrt((1 + rho) / (1 - rho))) if rho > 0 else 1.0
    prob.sigma = {k: est[k] for k in prob.sigma}
    z, r, J, cost, it2 = _lm(prob, z, theta_start, max_iter, progress=bar)
    if bar is not None:
        bar.close()
    theta, x0s, biases = prob.unpack(z, theta_start)
    yaw_off = [x[:, 12] for x in x0s]
    x0s = [x[:, :12] for x in x0s]
    # covariance with the conservative noise; CRLB with the documented noise
    used = {k: max(est[k], prob.nominal[k]) * infl[k] for k in prob.sigma}
    Ju = prob.rescaled(J, prob.sigma, used)
    Jn = prob.rescaled(J, prob.sigma, prob.nominal)
    cov = _cov(Ju)
    crlb_cov = _cov(Jn)
    _, phys = prob.residuals(z, theta_start, physical=True)
    info = {
        "cov": cov[: prob.nth, : prob.nth],
        "crlb_cov": crlb_cov[: prob.nth, : prob.nth],
        "cand_of_col": prob.cand_of_col,
        "iterations": it1 + it2,
        "cost": float(cost),
        "sigma": {
            k: {
                "documented": prob.nominal[k],
                "estimated": est[k],
                "autocorr_inflation": infl[k],
                "used_for_errors": used[k],
            }
            for k in prob.sigma
        },
        "residuals": phys,
        "imu_bias_rad": biases,
        "x0": x0s,
        "imu_yaw_offset_rad": yaw_off,
        "windows": {
            s.name: {
                "total": int(s.W),
                "left_out": int((~ok).sum()),
                "diverged": int(dv.sum()),
                "dropped_thruster_commands": s.n_dropped_commands,
                "windows_ended_at_dropped_commands": s.n_gap_breaks,
                "left_out_start_s": [float(t) for t in s.t_win0[~ok]],
            }
            for s, ok, dv in zip(prob.sh, prob.window_ok, prob.diverged_windows)
        },
    }
    return theta, info


def _window_schedule(window_s):
    """Continuation in the window length: from windows of >= 5 s up to `window_s` in steps of 3x.

    Short windows are nearly linear in the unknowns (a safe basin); each longer stage starts from
    the previous parameters. Long windows carry the information of the slow dynamics (the drag /
    thrust balance: ODIN's surge time constant (m + M_f) / |D| is ~7 s, and a free initial state
    every 5 s absorbs most of it)."""
    ws = [float(window_s)]
    while ws[0] / 3.0 >= _MIN_WINDOW_S - 1e-9:
        ws.insert(0, ws[0] / 3.0)
    return ws


def _lag1(series):
    num = den = 0.0
    for _t, e in series:
        e = e - e.mean()
        num += float(e[1:] @ e[:-1])
        den += float(e @ e)
    return min(max(num / den, 0.0), 0.95) if den > 0 else 0.0


def _cov(J):
    """(J^T J)^-1 by a scaled eigen-decomposition; directions without information get a huge
    variance (1e14 times the best-determined one) instead of being dropped, so parameters in a null
    space of the data show up as unidentifiable rather than falsely precise."""
    N, _ = J.normal()
    dg = np.diag(N)
    has = dg > 1e-300 * max(dg.max(), 1.0)  # unknowns without any data (left-out windows): inf
    cov = np.zeros_like(N)
    cov[np.diag_indices_from(cov)] = np.inf
    if has.any():
        Ns = N[np.ix_(has, has)]
        d = np.sqrt(np.diag(Ns))
        w, V = np.linalg.eigh(Ns / np.outer(d, d))
        w = np.maximum(w, 1e-14 * w.max())
        cov[np.ix_(has, has)] = (V / w) @ V.T / np.outer(d, d)
    return cov


# ---------------------------------------------------------------------------------------------------
def predict_windows(run, params, horizon_s=HOLDOUT_HORIZON_S, observe_s=HOLDOUT_OBSERVE_S, truth=None):
    """Open-loop predictions of `params` over windows of `horizon_s` of a run.

    Each window's initial state is fitted, with `params`, to the measurements of its first
    `observe_s` seconds only (parameters held); the model then predicts the rest of the window
    open loop from the logged commands, and only that part is scored. So the score is the model's
    prediction error, not the smoother's initial-state error nor a fit of the scored data. (A
    dropped thruster-log line does not end a prediction window: the previous command is held.)

    The predicted positions are scored against the measured track, against the fused (smoothed)
    position of derived/state.csv (the sound reference on a real run: the track's own frame noise
    of ~1 cm would otherwise floor every model's score) and, given `truth`, against the truth.

    Parameters
    ----------
    run : FitRun
    params : VehicleParams
    horizon_s, observe_s : float
        Window length and observation segment [s].
    truth : DataFrame, optional
        truth.csv of a synthetic run: the errors are then also given against the true positions.

    Returns
    -------
    dict: per channel {"t", "meas", "pred", "err"} (scored samples), "position_rmse_m" (horizontal,
    against the track), "position_rmse_fused_m", "depth_rmse_m" (against the depth log),
    "depth_rmse_fused_m", "scored_s" (predicted time scored), "windows", "diverged_windows", and
    "position_rmse_truth_m", "depth_rmse_truth_m" when `truth` is given.
    """
    if not (0 <= observe_s < horizon_s):
        raise ValueError(f"hold-out: need 0 <= observe_s < horizon_s, got {observe_s}, {horizon_s}")
    lay = parameter_layout(params, free=None)
    prob = _Problem([run], lay, params, horizon_s, split_at_dropped=False)
    sh = prob.sh[0]
    scored = []
    for m in sh.meas:
        w = m["step"] // sh.K
        late = (m["t"] - sh.t_win0[w]) >= observe_s
        scored.append(
            {
                k: (v[late] if isinstance(v, np.ndarray) and v.shape[:1] == late.shape else v)
                for k, v in m.items()
            }
        )
        for k, v in list(m.items()):
            if isinstance(v, np.ndarray) and v.shape[:1] == late.shape:
                m[k] = v[~late]
    prob.set_free(np.zeros(len(lay.names), bool))
    z0 = prob.pack(lay.theta0, [sh.x0_guess], np.zeros((1, 2)))
    # the IMU yaw offsets stay 0 here: over a 2 s observation the bias-corrected IMU yaw is the best
    # absolute heading there is (freeing them leaves the yaw to the video heading: true parameters
    # 2.6 cm instead of 1.9 cm on the 120 s hold-out of benchmarks/fuse_fit.py)
    act = np.ones(z0.size, bool)
    act[prob.nth + _NL * np.arange(sh.W) + 12] = False
    z, _, _, _, _ = _lm(prob, z0, lay.theta0, 8, 1e-5, active=act)
    x0 = prob.unpack(z, lay.theta0)[1][0][:, :12]
    X = sh.simulate(x0, params.to_vector(), np.concatenate(params.thruster_newtons))
    # a window the model cannot predict (its simulation diverges) is not scored, but counted
    good = ~(sh.diverged | prob.diverged_windows[0])
    if not good.any():
        raise RuntimeError(f"run {run.name}: the model simulation diverged in every prediction window")
    out = {"diverged_windows": int((~good).sum()), "windows": int(sh.W)}
    for m in scored:
        keep = good[m["step"] // sh.K]
        m = {
            k: (v[keep] if isinstance(v, np.ndarray) and v.shape[:1] == keep.shape else v)
            for k, v in m.items()
        }
        e = _predict_meas(X, m, sh.K, (0.0, 0.0))
        out[m["name"]] = {"t": m["t"], "meas": m["z"], "pred": m["z"] + e, "err": e}
    if "video_x" not in out or out["video_x"]["t"].size == 0:
        raise ValueError(
            f"run {run.name}: no track samples to score after the first {observe_s:g} s of "
            f"the {horizon_s:g} s hold-out windows (run too short?)"
        )
    ex, ey = out["video_x"]["err"], out["video_y"]["err"]
    out["position_rmse_m"] = float(np.sqrt(np.mean(ex**2 + ey**2)))
    out["depth_rmse_m"] = float(np.sqrt(np.mean(out["depth"]["err"] ** 2)))
    out["scored_s"] = float(
        sum(max(0.0, min(horizon_s, float(sh.h[w].sum())) - observe_s) for w in np.flatnonzero(good))
    )
    for ref, key in ((run.state, "fused"), (truth, "truth")):
        if ref is None:
            continue
        tt = ref["t_s"].to_numpy(float)
        t = out["video_x"]["t"]
        px = out["video_x"]["pred"] - np.interp(t, tt, ref["x_m"].to_numpy(float))
        py = out["video_y"]["pred"] - np.interp(t, tt, ref["y_m"].to_numpy(float))
        pz = out["depth"]["pred"] - np.interp(out["depth"]["t"], tt, ref["z_m"].to_numpy(float))
        out[f"position_rmse_{key}_m"] = float(np.sqrt(np.mean(px**2 + py**2)))
        out[f"depth_rmse_{key}_m"] = float(np.sqrt(np.mean(pz**2)))
    return out


def _isotonic(y, w):
    """Pool-adjacent-violators: the non-decreasing sequence closest to y in weighted least squares."""
    blocks = [[float(y[i]), float(w[i]), 1] for i in range(len(y))]
    i = 0
    while i < len(blocks) - 1:
        if blocks[i][0] > blocks[i + 1][0]:
            a, b = blocks[i], blocks[i + 1]
            wt = a[1] + b[1]
            blocks[i] = [(a[0] * a[1] + b[0] * b[1]) / wt, wt, a[2] + b[2]]
            del blocks[i + 1]
            i = max(i - 1, 0)
        else:
            i += 1
    return np.concatenate([[v] * n for v, _, n in blocks])


def identify(
    runs,
    params,
    free=None,
    fix=(),
    window_s=DEFAULT_WINDOW_S,
    max_iter=30,
    stage2=True,
    progress=False,
    source=None,
):
    """Refit drag, CB and thruster maps from one or more runs (stage 1, then stage 2).

    Parameters
    ----------
    runs : list of FitRun
    params : VehicleParams
        Starting values; masses, inertias, added masses, g, rho g V and the fixed groups stay.
    free, fix : sequence of str
        Parameter groups (PARAM_GROUPS) to fit / to keep.
    window_s : float, default DEFAULT_WINDOW_S (15)
        Multiple-shooting window length [s] (each window has its own free initial state), reached
        by continuation from 5 s windows (``_window_schedule``).
    stage2 : bool, default True
        False: stop after the equation-error stage (its covariance is then reported).
    source : list of str, optional
        Run names/paths recorded in the [fit] section.

    Returns
    -------
    FitResult
    """
    if not runs:
        raise ValueError("identify: give at least one run")
    lay = parameter_layout(params, free, fix)
    if not lay.free.any():
        raise ValueError("identify: every parameter group is fixed; nothing to fit")
    th1, info1 = equation_error_fit(runs, lay, params)
    free = info1["free"]
    notes = {}
    for i in range(len(lay.names)):
        if lay.free[i] and not free[i] and lay.newton_idx[i] >= 0 and lay.theta0[i] == 0.0:
            notes[i] = "dead band: held at 0 N (a thrust offset along a TCM null vector is unobservable)"
        elif lay.free[i] and not free[i]:
            notes[i] = (
                (
                    f"not excited: voltage breakpoint reached for {info1['excitation'][i]:.2g} s "
                    f"(need {_MIN_EXCITATION_S} s)"
                )
                if lay.newton_idx[i] >= 0
                else "not excited by the runs"
            )
    if stage2:
        # continuation: short windows first (nearly linear in the unknowns: a safe basin), then
        # the full window length from there
        theta_s = th1
        for w in _window_schedule(window_s):
            theta_s, info_w = output_error_fit(
                runs,
                lay,
                params,
                theta_s,
                free,
                w,
                max_iter if w == window_s else 10,
                progress,
                covariance=(w == window_s),
            )
        theta, info2 = theta_s, info_w
        cov, crlb = info2["cov"], info2["crlb_cov"]
        cols = info2["cand_of_col"]
    else:
        theta, info2 = th1, None
        cols = np.flatnonzero(free)
        cov = crlb = info1["cov"]
    se = np.full(len(lay.names), np.nan)
    cr = np.full(len(lay.names), np.nan)
    se[cols] = np.sqrt(np.maximum(np.diag(cov), 0))
    cr[cols] = np.sqrt(np.maximum(np.diag(crlb), 0))
    corr = cov / np.outer(se[cols], se[cols])
    pairs = []
    for a in range(cols.size):
        for b in range(a + 1, cols.size):
            if abs(corr[a, b]) > 0.9:
                pairs.append((lay.names[cols[a]], lay.names[cols[b]], float(corr[a, b])))
    # identifiability from the relative Cramer-Rao bound
    ident = []
    for i in range(len(lay.names)):
        if not lay.free[i] or notes.get(i, "").startswith("dead band"):
            ident.append("fixed")
        elif not free[i]:
            ident.append("unidentifiable")
        else:
            ref = abs(theta[i]) if lay.groups[i] != "cb" else 1e-3  # CB: relative to 1 mm
            rel = cr[i] / max(ref, 1e-12)
            if not np.isfinite(rel) or rel > 1.0:
                ident.append("unidentifiable")
                notes.setdefault(i, "Cramer-Rao bound above 100 % of the value")
            elif rel > 0.10:
                ident.append("weak")
            elif rel > 0.01:
                ident.append("fair")
            else:
                ident.append("good")
    # a valid parameter file: drag <= 0, monotonic thruster maps
    final = theta.copy()
    for i in range(len(lay.names)):
        if ident[i] == "unidentifiable" and free[i]:
            notes[i] = notes.get(i, "") + "; kept at the starting value"
            final[i] = lay.theta0[i]
        if lay.groups[i].startswith(("drag", "rot_drag")) and final[i] > 0:
            notes[i] = notes.get(i, "") + f"; fitted {final[i]:.4g} > 0 (wrong sign) clipped to 0"
            final[i] = 0.0
    p, nw = lay.split(final)
    sizes = [len(t.volts) for t in params.thrusters]
    maps, k = [], 0
    for n in sizes:
        seg = nw[k : k + n]
        if np.any(np.diff(seg) < 0):
            wts = (
                1.0
                / np.maximum(np.nan_to_num(se[np.flatnonzero(lay.newton_idx >= 0)[k : k + n]], nan=1.0), 1e-6)
                ** 2
            )
            seg2 = _isotonic(seg, wts)
            for j in np.flatnonzero(np.abs(seg2 - seg) > 0):
                ci = np.flatnonzero(lay.newton_idx == k + j)[0]
                notes[ci] = (
                    notes.get(ci, "") + f"; {seg[j]:.4g} N adjusted to {seg2[j]:.4g} N (monotonic map)"
                )
            seg = seg2
        maps.append(seg)
        k += n
    start = lay.theta0
    table = pd.DataFrame(
        {
            "name": lay.names,
            "unit": lay.units,
            "group": lay.groups,
            "start": start,
            "stage1": th1,
            "value": np.concatenate([p[lay.model_idx[lay.model_idx >= 0]], np.concatenate(maps)]),
            "se": se,
            "ci_low": theta - 1.96 * se,
            "ci_high": theta + 1.96 * se,
            "crlb": cr,
            "rel_crlb": cr / np.maximum(np.abs(theta), 1e-12),
            "identifiability": ident,
            "fitted": free,
            "note": [notes.get(i, "").lstrip("; ") for i in range(len(lay.names))],
        }
    )
    fit_section = {
        "source_runs": list(source or [r.name for r in runs]),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "method": "equation error (weighted LS) + multiple-shooting output error (LM)"
        if stage2
        else "equation error (weighted LS)",
        "fitted": [n for n, f in zip(lay.names, free) if f],
        "standard_error": {n: float(s) for n, s, f in zip(lay.names, se, free) if f and np.isfinite(s)},
        "unidentifiable": [n for n, s in zip(lay.names, ident) if s == "unidentifiable"],
        "weak": [n for n, s in zip(lay.names, ident) if s == "weak"],
    }
    desc = f"refit by odin fit from {', '.join(fit_section['source_runs'])}"
    newp = params.with_vector(p).with_thruster_newtons(maps)
    newp = newp.replace(name=f"{params.name}-refit", description=desc, fit=fit_section)
    res = info2["residuals"] if info2 else {}
    sig = info2["sigma"] if info2 else {}
    return FitResult(
        True,
        0,
        "ok",
        newp,
        table,
        pairs,
        res,
        sig,
        info2["iterations"] if info2 else 0,
        info2["cost"] if info2 else float("nan"),
        info2["windows"] if info2 else {},
    )


# ---------------------------------------------------------------------------------------------------
# run folders, outputs, report
def load_fit_run(run_dir):
    """FitRun of a fused run folder (derived/state.csv, fusion.json, track, logs).

    Raises
    ------
    ValueError
        Naming the missing file (run `odin fuse` first) or the invalid log.
    """
    import json
    from pathlib import Path

    from odin_id.fusion import noise_from_config
    from odin_id.runs import read_depth, read_experiment, read_imu, read_log_csv, read_thrusters

    exp = read_experiment(run_dir)
    der = Path(exp.run_dir) / "derived"
    for f in ("state.csv", "fusion.json", "track.csv"):
        if not (der / f).is_file():
            raise ValueError(f"{der / f} not found: run `odin fuse {exp.run_dir}` first")
    state = read_log_csv(der / "state.csv", ("t_s",) + _STATE_COLS + _ACC_COLS)
    try:
        summary = json.loads((der / "fusion.json").read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{der / 'fusion.json'} is not valid JSON: {exc}") from None
    noise = noise_from_config(exp.extra.get("fusion"), where=f"{exp.experiment_path} [fusion]")
    track = read_log_csv(der / "track.csv", ("t_s", "x_m", "y_m"), allow_nan=True)
    return FitRun.from_frames(
        state,
        read_thrusters(exp),
        track,
        read_depth(exp),
        read_imu(exp),
        summary,
        noise,
        name=str(exp.run_dir),
    )


def fit_runs(
    run_dirs,
    params=None,
    holdout=None,
    free=None,
    fix=(),
    window_s=DEFAULT_WINDOW_S,
    progress=False,
    holdout_horizon_s=HOLDOUT_HORIZON_S,
):
    """Fit from run folders; evaluate the prediction error on a held-out run.

    The hold-out score (``report["holdout"]``, see :func:`predict_windows`) runs the starting
    and the refit model open loop over `holdout_horizon_s` windows of the held-out run and gives
    the position/depth RMSE against the measured track, the fused position and (synthetic runs)
    the truth, each with the ratio refit / start.

    Returns
    -------
    (FitResult, report dict)
    """
    from odin_id.params import load_params

    params = params if params is not None and not isinstance(params, str) else load_params(params)
    runs = [load_fit_run(d) for d in run_dirs]
    if holdout is not None:  # check the hold-out before the (long) fit, not after it
        if not holdout_horizon_s > HOLDOUT_OBSERVE_S:
            raise ValueError(
                f"the hold-out window (--holdout-window) must be longer than the "
                f"{HOLDOUT_OBSERVE_S:g} s observed at its start, got {holdout_horizon_s:g} s"
            )
        hr = load_fit_run(holdout)
    res = identify(
        runs,
        params,
        free=free,
        fix=fix,
        window_s=window_s,
        progress=progress,
        source=[str(d) for d in run_dirs],
    )
    report = {
        "format": "odin-fit-report/1",
        "runs": [str(d) for d in run_dirs],
        "start_params": {"name": params.name, "sha256": params.sha256},
        "refit_params_sha256": res.params.sha256,
        "iterations": res.iterations,
        "windows": res.windows,
        "channel_noise": res.channel_sigma,
        "parameters": json_table(res.table),
        "correlations_above_0.9": res.correlations,
        "unidentifiable": list(res.table.name[res.table.identifiability == "unidentifiable"]),
        "weak": list(res.table.name[res.table.identifiability == "weak"]),
    }
    if holdout is not None:
        from odin_id.runs import read_experiment, read_truth

        exp = read_experiment(holdout)
        truth = read_truth(exp) if exp.truth_path is not None else None
        before = predict_windows(hr, params, holdout_horizon_s, HOLDOUT_OBSERVE_S, truth=truth)
        after = predict_windows(hr, res.params, holdout_horizon_s, HOLDOUT_OBSERVE_S, truth=truth)

        def pair(key):
            return {
                "start": before[key],
                "refit": after[key],
                "refit_over_start": after[key] / before[key] if before[key] > 0 else float("nan"),
            }

        report["holdout"] = {
            "run": str(holdout),
            "horizon_s": float(holdout_horizon_s),
            "observe_s": HOLDOUT_OBSERVE_S,
            "scored_s": after["scored_s"],
            "position_rmse_m": pair("position_rmse_m"),
            "position_rmse_fused_m": pair("position_rmse_fused_m"),
            "depth_rmse_m": pair("depth_rmse_m"),
            "depth_rmse_fused_m": pair("depth_rmse_fused_m"),
            "windows": before["windows"],
            "diverged_windows": {"start": before["diverged_windows"], "refit": after["diverged_windows"]},
        }
        if truth is not None:
            report["holdout"]["position_rmse_vs_truth_m"] = pair("position_rmse_truth_m")
            report["holdout"]["depth_rmse_vs_truth_m"] = pair("depth_rmse_truth_m")
        report["_holdout_series"] = (before, after)
    return res, report


def json_table(table):
    rows = []
    for rec in table.to_dict("records"):
        rows.append(
            {
                k: (
                    None
                    if isinstance(v, float) and not np.isfinite(v)
                    else (
                        float(v)
                        if isinstance(v, (np.floating, float))
                        else (bool(v) if isinstance(v, (np.bool_, bool)) else v)
                    )
                )
                for k, v in rec.items()
            }
        )
    return rows


def write_fit_outputs(res, report, out_dir):
    """Write params.toml, report.json and the PNG plots into `out_dir` (atomically, each file)."""
    import json
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from odin_id.fileio import atomic_path, atomic_write_text, ensure_writable_dir
    from odin_id.params import save_params

    out = ensure_writable_dir(Path(out_dir))
    series = report.pop("_holdout_series", None)
    ho = report.get("holdout", {})
    win = f"{ho.get('horizon_s', HOLDOUT_HORIZON_S):g} s windows, first {ho.get('observe_s', HOLDOUT_OBSERVE_S):g} s observed"
    figs = {}
    # residuals of stage 2 per channel
    chans = sorted({c for r in res.residuals.values() for c in r})
    if chans:
        fig, axs = plt.subplots(len(chans), 1, figsize=(10, 1.8 * len(chans)), sharex=True, squeeze=False)
        for ax, c in zip(axs[:, 0], chans):
            for d in res.residuals.values():
                if c in d:
                    t, e = d[c]
                    scale = 180 / np.pi if c.startswith(("imu", "video_heading")) else 100.0
                    ax.plot(t, e * scale, ".", ms=1)
            ax.set_ylabel(c + (" [deg]" if c.startswith(("imu", "video_heading")) else " [cm]"), fontsize=7)
        axs[-1, 0].set_xlabel("t [s] (vehicle clock)")
        fig.suptitle("output-error residuals (measured - model)")
        figs["residuals.png"] = fig
    # parameter change with 95 % intervals
    tab = res.table[res.table.fitted]
    if len(tab):
        fig, ax = plt.subplots(figsize=(10, max(3, 0.16 * len(tab))))
        rel = (tab.value - tab.start) / np.maximum(np.abs(tab.start), 1e-3)
        err = 1.96 * tab.se / np.maximum(np.abs(tab.start), 1e-3)
        y = np.arange(len(tab))
        ax.errorbar(100 * rel, y, xerr=100 * np.minimum(err, 10), fmt="o", ms=3)
        ax.set_yticks(y, tab.name, fontsize=6)
        ax.axvline(0, color="k", lw=0.5)
        ax.set_xlabel("refit vs start [%] with 95 % interval")
        figs["parameters.png"] = fig
    if series is not None:
        before, after = series
        fig, axs = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
        for ax, c, lab in zip(axs, ("video_x", "video_y", "depth"), ("x [m]", "y [m]", "depth [m]")):
            ax.plot(before[c]["t"], before[c]["meas"], "k.", ms=1, label="measured")
            ax.plot(before[c]["t"], before[c]["pred"], "-", lw=0.8, label=f"start params ({win})")
            ax.plot(after[c]["t"], after[c]["pred"], "-", lw=0.8, label=f"refit ({win})")
            ax.set_ylabel(lab)
        axs[0].legend(fontsize=7)
        axs[-1].set_xlabel("t [s]")
        fig.suptitle("held-out run: measured vs predicted")
        figs["holdout.png"] = fig
    save_params(res.params, out / "params.toml")
    atomic_write_text(out / "report.json", json.dumps(report, indent=2, default=float))
    for name, fig in figs.items():
        with atomic_path(out / name, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)
    return out
