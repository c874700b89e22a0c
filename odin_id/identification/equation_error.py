"""Stage 1 of the fit: the integrated equation error, a weighted (Huber-reweighted) linear least squares.

The standard call::

    theta, info = equation_error_fit(runs, layout, params)   # runs: FitRun, layout: parameter_layout()

With the smoothed states and accelerations of the fusion, the dynamic equations are affine in all
unknowns; the exact parameter Jacobian d xdot / d p of the CasADi model and d xdot / d u (times the
linear PL-map basis) give the regression: a unique start for the output-error stage.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from odin_id.fusion import ACCELERATION_COLUMNS
from odin_id.identification.data import MODEL_STATE_COLUMNS
from odin_id.identification.layout import (
    control_basis,
    deadband_knots,
    parameter_layout,
    reknot_params,
    zoh_index,
)
from odin_id.model import jacobian_function, rhs_function
from odin_id.thrusters import lag_filter, map_deadband, pl_basis

__all__ = [
    "equation_error_fit",
    "deadband_profile",
    "lag_profile",
    "with_lags",
    "MIN_EXCITATION_S",
    "DEADBAND_GRID_V",
    "LAG_GRID_S",
]

_INTEGRAL_WINDOW_S = 0.5  # stage-1 integration window [s]
# A thruster map point the runs (almost) never reach carries no information and is held; every other
# point is fitted (and flagged by its Cramer-Rao bound): holding a point the data do see at a wrong
# start value biases its neighbours, the CB and the rotational drag (benchmarks/RESULTS.md).
MIN_EXCITATION_S = 0.02  # basis weight x time [s] (less than one 30 ms command at the breakpoint)
DEADBAND_GRID_V = tuple(round(0.05 * k, 2) for k in range(1, 21))
"""Dead bands [V] the profile tries (0.05 .. 1 V; each thruster's capped below its first knot)."""
LAG_GRID_S = tuple(round(0.025 * k, 3) for k in range(0, 21))
"""Thruster time constants [s] the lag profile tries (0 .. 0.5 s)."""
LAG_CHI2 = 9.0
"""A lag is taken when it lowers the stage-1 cost below no lag by this chi-square (3 standard errors): the
stage-1 residuals are not white, and on model truths (no lag) a 1-sigma test finds spurious lags of a few
tens of ms that bias the heave drag."""
_DEADBAND_KNOT_GAP_V = 0.1  # the dead band stays this far inside the first knot beyond it [V]


@functools.cache
def _mapped_jac(n):
    return jacobian_function().map(n)


@functools.cache
def _mapped_rhs(n):
    return rhs_function().map(n)


def _regression(run, layout, params, theta, cache=None):
    """Integrated equation-error regression of one run: J (6m, n_cand), residual r (6m,), sd (6m,).

    `cache` (a dict, optional): the run's linearisation is kept there and later calls with other thruster
    maps (knots, dead bands: the dead-band profile) are assembled from it (:func:`_reassembled`)."""
    lin = cache.get(id(run)) if cache is not None else None
    if lin is not None and np.array_equal(lin["p"], layout.split(theta)[0]):
        return _reassembled(lin, layout, params, theta)
    st = run.state
    t = st["t_s"].to_numpy(float)
    keep = t >= run.t_cmd[0]
    t = t[keep]
    X = st.loc[keep, list(MODEL_STATE_COLUMNS)].to_numpy(float)
    sd = st.loc[keep, [c + "_sd" for c in ACCELERATION_COLUMNS]].to_numpy(float)
    sdx = st.loc[keep, [c + "_sd" for c in MODEL_STATE_COLUMNS]].to_numpy(float)
    V = run.volts[zoh_index(run.t_cmd, t)]
    hs = np.append(np.diff(t), np.median(np.diff(t)))
    M = control_basis(V, params, h=hs, at="start")  # thruster lag: the lagged thrust at each sample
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
    if cache is not None and np.all(np.abs(B - B[0]) <= 1e-12 * np.abs(B[0]).max()):
        # the control enters the equations linearly with a constant d f / d u (B), and d f / d p of the
        # fitted groups does not depend on u: f = f0 + B u, and the thrust columns are B times the
        # windowed integrals of the hat basis, whatever the knots
        f0 = f - np.einsum("nij,nj->ni", B, u)
        cf0 = np.concatenate([np.zeros((1, 6)), np.cumsum(0.5 * (f0[1:] + f0[:-1]) * dt, axis=0)])
        cP = np.concatenate(
            [np.zeros((1, 6, 27)), np.cumsum(0.5 * (P[1:] + P[:-1]) * dt[:, :, None], axis=0)]
        )
        cache[id(run)] = {
            "p": p.copy(),
            "V": V,
            "dt": dt,
            "a": a,
            "b": b,
            "B": B[0],
            "r0": ((cf0[b] - cf0[a]) - (vel[b] - vel[a])).reshape(-1),
            "JP": cP[b] - cP[a],
            "sdw": sdw,
        }
    return Jw, r, sdw, M


def _reassembled(lin, layout, params, theta):
    """:func:`_regression` from a run's cached linearisation, for any knots (the same J, r, sd)."""
    _, nw = layout.split(theta)
    V, dt, a, b, B = lin["V"], lin["dt"], lin["a"], lin["b"], lin["B"]
    th, tv = np.array(params.tcm_h), np.array(params.tcm_v)
    bases = [np.stack(pl_basis(V[:, i], tmap.volts), axis=1) for i, tmap in enumerate(params.thrusters)]
    taus = np.concatenate([np.full(b.shape[1], t.tau_s) for b, t in zip(bases, params.thrusters)])
    if np.any(taus > 0):  # thruster lag: all map points at once (one pass of the filter)
        allb = lag_filter(np.hstack(bases), np.append(dt[:, 0], dt[-1, 0]), taus)[0][:-1]
        bases = np.split(allb, np.cumsum([b.shape[1] for b in bases])[:-1], axis=1)
    cols = []
    for i, basis in enumerate(bases):
        c = np.concatenate(
            [np.zeros((1, basis.shape[1])), np.cumsum(0.5 * (basis[1:] + basis[:-1]) * dt, axis=0)]
        )
        e = np.zeros(6)
        e[[0, 1, 5] if i < 4 else [2, 3, 4]] = th[:, i] if i < 4 else tv[:, i - 4]
        cols.append((c[b] - c[a])[:, None, :] * (B @ e)[None, :, None])  # (W, 6, k_i)
    JN = np.concatenate(cols, axis=2)
    r = lin["r0"] + (JN @ nw).reshape(-1)
    J = np.zeros((a.size, 6, len(layout.names)))
    mi, ni = layout.model_idx >= 0, layout.newton_idx >= 0
    J[:, :, mi] = lin["JP"][:, :, layout.model_idx[mi]]
    J[:, :, ni] = JN[:, :, layout.newton_idx[ni]]
    return J.reshape(a.size * 6, -1), r, lin["sdw"], None


def equation_error_fit(runs, layout, params, huber=2.0, iterations=4, cache=None):
    """Stage 1: Huber-reweighted weighted linear least squares of the equation error.

    Returns
    -------
    theta : ndarray (n_cand,)
        Candidate values (non-free ones unchanged).
    info : dict
        "excitation": per candidate, the time-integrated basis weight for thruster points [s]
        (inf for model parameters), "rms": weighted residual RMS, "n": residual count, "deadband": per
        candidate, True for the map points held at 0 N in a dead band.
    """
    theta = layout.theta0.copy()
    Js, rs, sds, Ms = zip(*(_regression(r, layout, params, theta, cache) for r in runs))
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
    free = layout.free & (exc >= MIN_EXCITATION_S)
    # dead band: the zero-thrust breakpoints stay at 0 N (a thrust offset along the null vector of a
    # TCM, e.g. the same offset on h1..h4, moves no force or torque and cannot be seen in motion)
    held = np.zeros(len(layout.names), bool)
    held[ni] = deadband_knots(params)[layout.newton_idx[ni]]
    free &= ~held
    colnorm = np.linalg.norm(J, axis=0)
    free &= colnorm > 1e-12 * max(colnorm.max(), 1.0)
    # the pool current is not in the equations of the body velocities: stage 2 fits it (from 0 m/s)
    current = layout.free & (layout.current_idx >= 0)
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
    out_free = free | current
    pos = np.flatnonzero(free[out_free])
    full = np.zeros((out_free.sum(), out_free.sum()))
    full[np.ix_(pos, pos)] = cov
    full[np.flatnonzero(current[out_free]), np.flatnonzero(current[out_free])] = np.inf
    return theta, {
        "excitation": exc,
        "free": out_free,
        "rms": rms,
        "cov": full,
        "n": int(r.size),
        "deadband": held,
    }


def _beyond_deadband(tmap):
    v = np.asarray(tmap.volts, float)
    return v[np.abs(v) > map_deadband(tmap) + 1e-12]


def deadband_profile(runs, params, free=None, fix=(), grid=DEADBAND_GRID_V, sweeps=2):
    """Each thruster's dead band d_i by a profile of the stage-1 cost (coordinate search over a grid).

    The maps are linear in their thrust values but not in d: for each fitted thruster in turn, the map is
    re-sampled with its dead band's edges at +-d for every d of `grid` below its first knot (others held),
    the equation-error problem is solved, and d goes to the grid value of least weighted cost, refined by
    the parabola through it and its neighbours; `sweeps` passes over the thrusters. The standard error
    comes from that parabola's curvature (the chi-square rise of 1 with the residual variance of the best
    fit), so it is a profile-likelihood error with the other parameters re-fitted, not a Gauss-Newton one.
    A thruster whose starting dead band costs less than that chi-square of 1 more than the best keeps its
    starting value (``determined`` False): the runs do not tell.

    Parameters
    ----------
    runs : list of FitRun
    params : VehicleParams
        Starting maps (their knots beyond the dead band stay).
    free, fix
        Parameter groups as for :func:`odin_id.identification.layout.parameter_layout`; the dead band of
        a thruster whose map is not fitted stays.

    Returns
    -------
    (VehicleParams with the fitted dead bands, dict name -> {"deadband_V", "se_V", "determined", "grid_V",
    "cost"})
    """
    cache, count = {}, [1]
    lay0 = parameter_layout(params, free, fix)
    fitted = {g.split(".", 1)[1] for g, f in zip(lay0.groups, lay0.free) if f and g.startswith("thrusters.")}
    d = [map_deadband(t) for t in params.thrusters]
    # only the fitted maps are re-sampled: a fixed map stays exactly as given
    knots = [
        (_beyond_deadband(t), d[i]) if t.name in fitted else None for i, t in enumerate(params.thrusters)
    ]

    def with_d(i, x):
        return [x if j == i else (d[j] if knots[j] is not None else None) for j in range(8)]

    def cost(ds):
        p = reknot_params(params, knots, ds)
        _, info = equation_error_fit(runs, parameter_layout(p, free, fix), p, cache=cache)
        count[0] = info["n"]
        return info["n"] * info["rms"] ** 2

    start = list(d)
    out = {}
    for _ in range(sweeps):
        for i, t in enumerate(params.thrusters):
            if t.name not in fitted:
                continue
            inner = float(np.min(np.abs(knots[i][0])))
            g = np.array([x for x in grid if x <= inner - _DEADBAND_KNOT_GAP_V])
            if g.size == 0:
                continue
            g = np.unique(np.append(g, start[i])) if start[i] < inner else g
            c = np.array([cost(with_d(i, x)) for x in g])
            k = int(np.argmin(c))
            s2 = max(float(c.min()) / count[0], 1.0)  # residual variance, never below the model's
            best, se = float(g[k]), float("nan")
            if 0 < k < g.size - 1:
                x3, c3 = g[k - 1 : k + 2], c[k - 1 : k + 2]
                a2, a1, _ = np.polyfit(x3, c3, 2)
                if a2 > 0:
                    best = float(np.clip(-a1 / (2 * a2), x3[0], x3[2]))
                    se = float(np.sqrt(s2 / a2))
            # the runs must say so: a dead band no better than the start by a chi-square of 1 stays there
            at_start = np.flatnonzero(g == start[i])
            determined = not (at_start.size and c[at_start[0]] - c[k] < s2)
            d[i] = round(best, 3) if determined else start[i]
            out[t.name] = {
                "deadband_V": d[i],
                "se_V": se,
                "determined": bool(determined),
                "grid_V": g.tolist(),
                "cost": c.tolist(),
            }
    return reknot_params(params, knots, with_d(-1, None)), out


def with_lags(params, lags):
    """`params` with each thruster's ``lag_s`` set from `lags` (8 values [s]; None keeps the map's; a lag of
    0 on a map without the key leaves it without the key)."""
    maps = []
    for t, x in zip(params.thrusters, lags, strict=True):
        if x is None or (x == 0 and t.lag_s is None):
            maps.append(t)
        else:
            maps.append(dataclasses.replace(t, lag_s=float(x)))
    return params.replace(thrusters=tuple(maps), name=params.name, description=params.description)


def _parabola(g, c, k, s2):
    """Refined minimum and its profile standard error from the cost `c` on grid `g` around index k."""
    if not 0 < k < g.size - 1:
        return float(g[k]), float("nan")
    x3, c3 = g[k - 1 : k + 2], c[k - 1 : k + 2]
    a2, a1, _ = np.polyfit(x3, c3, 2)
    if a2 <= 0:
        return float(g[k]), float("nan")
    return float(np.clip(-a1 / (2 * a2), x3[0], x3[2])), float(np.sqrt(s2 / a2))


def lag_profile(runs, params, free=None, fix=(), grid=LAG_GRID_S, per_thruster=True, sweeps=2):
    """The thrusters' first-order time constants by a profile of the stage-1 cost over a grid.

    The model is linear in the thrust values for a given lag (the lagged hat basis,
    :func:`odin_id.identification.layout.control_basis`) but not in the lag: first one common tau for all
    fitted thrusters (the cost of the equation-error problem at every value of `grid`), then, with
    `per_thruster`, each fitted thruster's own tau in turn (the others held), as in
    :func:`deadband_profile`: the grid value of least cost refined by the parabola through it and its
    neighbours, a profile standard error from the parabola's curvature. A common lag that does not lower
    the cost below no lag by LAG_CHI2 (3 standard errors) is 0 (``determined`` False) and no thruster gets
    its own; a thruster whose own profile has no inner minimum keeps the common tau (``determined``
    False, the common standard error).

    Parameters
    ----------
    runs : list of FitRun
    params : VehicleParams
    free, fix
        Parameter groups; the lag of a thruster whose map is not fitted stays at the map's.
    grid : sequence of float
        Time constants [s] to try (increasing, starting at 0).
    per_thruster : bool
        Also fit each thruster's own tau (else all fitted thrusters share one).
    sweeps : int
        Coordinate passes over the thrusters.

    Returns
    -------
    (VehicleParams with the fitted lags, dict: "common" and each fitted thruster's name ->
    {"lag_s", "se_s", "determined", "grid_s", "cost"})
    """
    cache, count = {}, [1]
    lay0 = parameter_layout(params, free, fix)
    fitted = [
        i
        for i, t in enumerate(params.thrusters)
        if any(f and g == f"thrusters.{t.name}" for g, f in zip(lay0.groups, lay0.free))
    ]
    tau = [t.tau_s for t in params.thrusters]
    g = np.asarray(grid, float)

    def cost(taus):
        p = with_lags(params, taus)
        _, info = equation_error_fit(runs, parameter_layout(p, free, fix), p, cache=cache)
        count[0] = info["n"]
        return info["n"] * info["rms"] ** 2

    def sweep(set_tau):
        c = np.array([cost(set_tau(x)) for x in g])
        k = int(np.argmin(c))
        s2 = max(float(c.min()) / count[0], 1.0)
        best, se = _parabola(g, c, k, s2)
        zero = np.flatnonzero(g == 0.0)
        determined = not (zero.size and c[zero[0]] - c[k] < LAG_CHI2 * s2)
        return (best if determined else 0.0), se, determined, c

    out = {}
    if not fitted:
        return params, out
    best, se, det, c = sweep(lambda x: [x if i in fitted else tau[i] for i in range(8)])
    out["common"] = {"lag_s": best, "se_s": se, "determined": det, "grid_s": g.tolist(), "cost": c.tolist()}
    for i in fitted:
        tau[i] = best
    # each thruster's own tau, where its profile has an inner minimum; `sweeps` passes
    order = [i for _ in range(sweeps) for i in fitted] if per_thruster and det else []
    for i in order:
        c = np.array([cost([x if j == i else tau[j] for j in range(8)]) for x in g])
        k = int(np.argmin(c))
        bi, si = _parabola(g, c, k, max(float(c.min()) / count[0], 1.0))
        own = bool(np.isfinite(si))
        tau[i] = round(bi, 4) if own else tau[i]
        out[params.thrusters[i].name] = {
            "lag_s": tau[i],
            "se_s": si if own else se,
            "determined": own,
            "grid_s": g.tolist(),
            "cost": c.tolist(),
        }
    return with_lags(params, [tau[i] if i in fitted else None for i in range(8)]), out
