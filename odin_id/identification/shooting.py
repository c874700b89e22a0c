"""Multiple shooting for the output-error fit: windows, RK4 steps with exact sensitivities, residuals.

The standard call (what :func:`odin_id.identification.output_error_fit` does)::

    prob = ShootingProblem(runs, layout, params, window_s)   # one Shooter per run
    prob.set_free(free)
    z0 = prob.pack(theta, [s.x0_guess for s in prob.sh], np.zeros((len(runs), 2)))
    r, J = prob.residuals(z0, theta, jac=True)                # normalised residuals, _JacBlocks

The run is cut into windows on the thruster-command grid (a dropped thruster-log line is held across
when the commands on both sides agree, else it ends the window); each window's initial state is free,
the model (RK4, one step per command, exact sensitivities from the CasADi model's Jacobians of the
step) is simulated and its output compared with the measurement channels themselves (video x, y,
heading, depth, IMU roll, pitch and bias-corrected yaw); IMU roll/pitch biases are nuisance
parameters with a prior.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from odin_id.identification.data import MODEL_STATE_COLUMNS
from odin_id.identification.layout import control_basis, zoh_index
from odin_id.model import rhs_function, wrap_angle
from odin_id.schemes import rk4_step

__all__ = ["Shooter", "ShootingProblem", "predict_measurement", "WINDOW_UNKNOWNS"]

_IMU_BIAS_PRIOR = 0.2 * np.pi / 180  # prior on the IMU roll/pitch bias [rad] (IMU spec, docs/synth.md)
# unknowns of one window: its initial state (12) and an offset of the bias-corrected IMU yaw (1):
# the IMU yaw error left after the fusion's bias correction (a random walk, the bias knots' own
# error) is slow, so within a window it is a constant; taken as white, it pulls the horizontal
# maps and drag off (benchmarks/RESULTS.md)
WINDOW_UNKNOWNS = 13
_GAP_HOLD_V = 0.1  # a thruster-log gap is held across when the commands on both sides agree to this [V]
_GAP_HOLD_S = 0.5  # ... and it is no longer than this [s]; otherwise it ends the fit window


@functools.cache
def _step_functions():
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


class Shooter:
    """Windows of one run on the thruster-command grid, and its measurements assigned to steps."""

    def __init__(self, run, params, window_s, split_at_dropped=True):
        t0, t1 = float(run.state["t_s"].iloc[0]), float(run.state["t_s"].iloc[-1])
        tc = run.t_cmd
        grid = np.concatenate([[max(t0, tc[0])], tc[(tc > max(t0, tc[0])) & (tc < t1)], [t1]])
        if grid.size < 3:
            raise ValueError(f"run {run.name}: the thruster log does not cover the fused interval")
        h = np.diff(grid)
        volts = run.volts[zoh_index(tc, grid[:-1])]
        M = control_basis(volts, params, h=h)  # thruster lag: the mean lagged thrust of each step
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
        Xs = st[list(MODEL_STATE_COLUMNS)].to_numpy(float)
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
            w = flat[i] // K
            self.meas.append(
                dict(
                    axis=axis,
                    step=flat[i],
                    alpha=a,
                    z=z,
                    sigma=sig,
                    wrap=wrap,
                    name=name,
                    t=t,
                    since=t - self.t_win0[w],
                )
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


def predict_measurement(X, m, K, bias, yaw_offset=None, current=None):
    """Residual (prediction - measurement) of channel `m` from the windows' states X (W, K+1, 12).

    With the pool current (cx, cy) [m/s], the states are relative to the water (an inertial frame: the
    model holds there unchanged) and the measured pool-frame position drifts with the water:
    x_pool = x + cx (t - t_window_start), the same for y.
    """
    s = m["step"]
    w, j = s // K, s % K
    a = m["alpha"]
    ax = m["axis"]
    pred = (1 - a) * X[w, j, ax] + a * X[w, j + 1, ax]
    if current is not None and ax in (0, 1):
        pred = pred + current[ax] * m["since"]
    if m["name"] == "imu_roll":
        pred = pred + bias[0]
    elif m["name"] == "imu_pitch":
        pred = pred + bias[1]
    elif m["name"] == "imu_yaw" and yaw_offset is not None:
        pred = pred + yaw_offset[w]
    e = pred - m["z"]
    return wrap_angle(e) if m["wrap"] else e


class ShootingProblem:
    def __init__(self, runs, layout, params, window_s, split_at_dropped=True):
        self.layout = layout
        self.sh = [Shooter(r, params, window_s, split_at_dropped) for r in runs]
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
        cur = self.layout.current(th)
        for ir, (s, x0) in enumerate(zip(self.sh, x0s)):
            X = s.simulate(x0[:, :12], p, nw)
            ss, nn = np.zeros(s.W), np.zeros(s.W)
            for m in s.meas:
                e = predict_measurement(X, m, s.K, biases[ir], x0[:, 12], cur) / self.sigma[m["name"]]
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
        fc = free & (lay.current_idx >= 0)
        self.mcols = lay.model_idx[fm]
        self.ncols = lay.newton_idx[fn]
        self.ccols = lay.current_idx[fc]
        # order of theta columns: model, newtons (inside S), then the current; map to candidate indices
        self.cand_of_col = np.concatenate([np.flatnonzero(fm), np.flatnonzero(fn), np.flatnonzero(fc)])
        self.nth = self.cand_of_col.size
        self.nsim = self.nth - self.ccols.size  # parameter columns of the simulation's sensitivities
        self.nx = WINDOW_UNKNOWNS * sum(s.W for s in self.sh)
        self.nz = self.nth + self.nx + 2 * len(self.sh)

    def unpack(self, z, theta_full):
        th = theta_full.copy()
        th[self.cand_of_col] = z[: self.nth]
        out, k = [], self.nth
        for s in self.sh:
            x0 = z[k : k + WINDOW_UNKNOWNS * s.W].reshape(s.W, WINDOW_UNKNOWNS)
            k += WINDOW_UNKNOWNS * s.W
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
        cur = self.layout.current(th)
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
                e = predict_measurement(X, m, s.K, biases[ir], x0[:, 12], cur)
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
                    D[:, : 12 + self.nsim] = ((1 - a) * S[w, j, m["axis"]] + a * S[w, j + 1, m["axis"]]) / sg[
                        :, None
                    ]
                    for k, c in enumerate(self.ccols):  # the current's drift of the position
                        if c == m["axis"]:
                            D[:, 12 + self.nsim + k] = m["since"] / sg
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
            xoff += WINDOW_UNKNOWNS * s.W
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
                        xoff + WINDOW_UNKNOWNS * w + np.arange(12),
                        np.arange(nth),
                        bcol + np.arange(2),
                        [xoff + WINDOW_UNKNOWNS * w + 12],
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
