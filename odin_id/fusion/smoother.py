"""Constant-acceleration Kalman filter and Rauch-Tung-Striebel smoother of independent axes.

The standard call::

    r = smooth_axes(t_grid, channels, jerk)   # channels: (axis, grid_index, z, sigma, wrap, name)
    r["xs"], r["Ps"]                          # smoothed (position, rate, acceleration) per axis

Each axis is a white-jerk (constant-acceleration) process; :func:`transition` is its discrete-time
model over a step, shared with the noise estimation (:mod:`odin_id.fusion.noise`).

The smoother is this module's own (verified against a dense least-squares solution of the same
problem and against filterpy's ``KalmanFilter.rts_smoother``; filterpy 2.0's module-level
``rts_smoother`` pairs the transition matrices with the wrong step when steps vary).
"""

from __future__ import annotations

import numpy as np

__all__ = ["transition", "smooth_axes"]


def transition(dt):
    """Transition matrix F and unit-density process covariance Q of the white-jerk model over `dt`.

    The state of an axis is (position, rate, acceleration); Q is the covariance added over a step
    of `dt` [s] by white jerk of spectral density 1 (scale it by the axis' jerk density).

    Returns
    -------
    F, Q : ndarray, shape (3, 3)
    """
    F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q = np.array(
        [[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2], [dt**3 / 6, dt**2 / 2, dt]]
    )
    return F, Q


def smooth_axes(t_grid, channels, jerk, gate_sigma=5.0, x0=None, p0=None, gate_reopen=None, jerk_steps=None):
    """Constant-acceleration Kalman filter and RTS smoother of independent axes on a time grid.

    Parameters
    ----------
    t_grid : ndarray, shape (n,)
        Strictly increasing times [s]; every measurement time must be one of them.
    channels : list of (axis, grid_index (m,), z (m,), sigma (m,), wrap, name)
        Scalar measurements of the position of an axis; `wrap` = angle (innovation wrapped).
        Channels are applied in list order at each time.
    jerk : ndarray, shape (A,)
        Spectral density of the white jerk of each axis.
    gate_sigma : float
        Innovations with |nu| / sqrt(S) above this are rejected.
    x0, p0 : ndarray, shape (A, 3) and (A, 3, 3), optional
        Prior of the first grid point (default: zero with a vague covariance).
    gate_reopen : int, optional
        After this many rejections in a row on one axis (no accepted measurement in between) the
        axis is taken as lost: its position variance is inflated by the innovation squared and the
        measurement is accepted (counted in "reopened"). Default: never (a pure gate).
    jerk_steps : ndarray, shape (n, A), optional
        Jerk density of each axis over the step k-1 -> k (row 0 unused), overriding `jerk`
        (a process whose noise level changes with a regime seen in the data).

    Returns
    -------
    dict with "xs", "Ps" (smoothed), "xf", "Pf" (filtered), "rejected" (per channel name),
    "used" (per channel name), "nis" (normalised innovation sum of squares per channel), "loglik",
    "reopened" (per axis).
    """
    t = np.asarray(t_grid, float)
    n, A = t.size, len(jerk)
    jerk = np.asarray(jerk, float)
    per_step = [[] for _ in range(n)]
    for c, (axis, idx, z, s, wrap, _name) in enumerate(channels):
        for k, zi, si in zip(idx, z, s):
            per_step[k].append((c, axis, zi, si * si, wrap))
    x = np.zeros((A, 3)) if x0 is None else np.array(x0, float)
    P = np.tile(np.diag([1e4, 1e2, 1e2]), (A, 1, 1)) if p0 is None else np.array(p0, float)
    xp = np.empty((n, A, 3))
    Pp = np.empty((n, A, 3, 3))
    xf = np.empty((n, A, 3))
    Pf = np.empty((n, A, 3, 3))
    Fs = np.empty((n, 3, 3))
    names = [ch[5] for ch in channels]
    rejected = dict.fromkeys(names, 0)
    used = dict.fromkeys(names, 0)
    nis = dict.fromkeys(names, 0.0)
    gate2 = gate_sigma**2
    reopen = np.inf if gate_reopen is None else int(gate_reopen)
    run_rej = np.zeros(A, int)
    reopened = np.zeros(A, int)
    loglik = 0.0
    jq = jerk[:, None, None]
    cache = {}
    for k in range(n):
        if k > 0:
            dt = t[k] - t[k - 1]
            key = round(dt, 9)
            if key not in cache:
                cache[key] = transition(dt)
            F, Q = cache[key]
            x = x @ F.T
            if jerk_steps is not None:
                jq = jerk_steps[k][:, None, None]
            P = F @ P @ F.T + jq * Q
        else:
            F = np.eye(3)
        Fs[k] = F
        xp[k], Pp[k] = x, P
        for c, a, zi, r, wrap in per_step[k]:
            Pa = P[a]
            S = Pa[0, 0] + r
            inn = zi - x[a, 0]
            if wrap:
                inn = (inn + np.pi) % (2 * np.pi) - np.pi
            d2 = inn * inn / S
            name = names[c]
            if d2 > gate2:
                if run_rej[a] + 1 < reopen:
                    run_rej[a] += 1
                    rejected[name] += 1
                    continue
                # the axis is lost (every measurement rejected): inflate its covariance, accept
                P[a] = P[a] + np.diag([inn * inn, P[a][1, 1], P[a][2, 2]])
                Pa = P[a]
                S = Pa[0, 0] + r
                d2 = inn * inn / S
                reopened[a] += 1
            run_rej[a] = 0
            used[name] += 1
            nis[name] += d2
            loglik -= 0.5 * (d2 + np.log(2 * np.pi * S))
            K = Pa[:, 0] / S
            x[a] = x[a] + K * inn
            P[a] = Pa - np.outer(K, Pa[0, :])
        xf[k], Pf[k] = x, P
    xs = np.empty_like(xf)
    Ps = np.empty_like(Pf)
    xs[-1], Ps[-1] = xf[-1], Pf[-1]
    for k in range(n - 2, -1, -1):
        F = Fs[k + 1]
        # C = Pf F^T Pp^-1  (Pp symmetric): solve Pp C^T = F Pf
        C = np.linalg.solve(Pp[k + 1], F @ Pf[k]).transpose(0, 2, 1)
        xs[k] = xf[k] + np.einsum("aij,aj->ai", C, xs[k + 1] - xp[k + 1])
        Ps[k] = Pf[k] + C @ (Ps[k + 1] - Pp[k + 1]) @ C.transpose(0, 2, 1)
    return {
        "xs": xs,
        "Ps": Ps,
        "xf": xf,
        "Pf": Pf,
        "rejected": rejected,
        "used": used,
        "nis": nis,
        "loglik": loglik,
        "reopened": reopened,
    }
