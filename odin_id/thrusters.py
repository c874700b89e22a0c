"""Thrusters: the Thrust Control Matrices, allocation, and piecewise-linear voltage <-> thrust maps.

The standard calls::

    g = allocate(u, params)                 # six DOF control (6,) -> eight thrusts (8,) [N]
    u = thrusts_to_control(g, params)       # eight thrusts -> six DOF control
    g = thrust_from_volts(volts, params)    # eight voltages -> eight thrusts (PL maps)
    volts = volts_from_thrust(g, params)    # inverse maps
    m = resample_map(params.thrusters[0], [-4, -2, 2, 4], deadband_V=0.4)   # new knots, dead band
    start, mean = lag_filter(g_held, h, tau)  # first-order lag of zero-order-hold values (exact)

Conventions (docs/model.md): (phi_nu1, phi_nu2, tau3) = TCM_h (h1..h4) and
(phi_nu3, tau1, tau2) = TCM_v (v1..v4). Thrusters are ordered h1..h4, v1..v4.

The PL map is written as a sum of "hat" basis functions, ``g(V) = sum_j newtons_j * hat_j(V)``, so it
is linear in the thrust values (identification fits them by linear least squares) and the same
formula serves NumPy and CasADi (model, FMU).

The dead band is part of the map: its knots next to zero sit at -d and +d with 0 N (``ThrusterMap.
deadband_V`` records d); a map without the key has the dead band its zero knots give (Table 2: 0.5 V).
Beyond the end knots the map saturates (constant), so a map is only as good as the voltages it was fitted
on (the fit records them, ``[fit] voltage_range_V``).

Thruster lag (``ThrusterMap.lag_s`` = tau): the thrust g follows the map's value at the commanded voltage
through ``tau dg/dt = g(V) - g``. The map is linear in its thrust values, so lagging the thrust is lagging
each hat basis value through the same filter (:func:`lag_filter`, exact for zero-order-hold commands).
"""

from __future__ import annotations

import numpy as np

from odin_id.params import ThrusterMap

__all__ = [
    "pl_basis",
    "thrust_from_volts",
    "volts_from_thrust",
    "thrusts_to_control",
    "allocate",
    "AllocationError",
    "control_from_volts",
    "thrust_effort_matrix",
    "map_deadband",
    "resample_map",
    "lag_filter",
    "lag_times",
]

# control components driven by each group: indices into the six DOF control
_H_ROWS = (0, 1, 5)  # phi_nu1, phi_nu2, tau3
_V_ROWS = (2, 3, 4)  # phi_nu3, tau1, tau2


class AllocationError(ValueError):
    """A demanded six DOF control is outside what the thrusters can give."""


def _np_ops():
    return np.minimum, np.maximum


def pl_basis(v, volts, fmin=None, fmax=None):
    """Hat basis of a piecewise-linear map at voltage `v`.

    Parameters
    ----------
    v : float, ndarray or CasADi expression
        Voltage [V].
    volts : sequence of float
        Strictly increasing breakpoints [V], length n >= 2.
    fmin, fmax : callable, optional
        Element-wise min/max (default NumPy's; pass ``casadi.fmin``/``casadi.fmax`` for symbols).

    Returns
    -------
    list of n basis values (same type as `v`); they sum to 1, and beyond the end breakpoints the
    map saturates (constant extrapolation).
    """
    if fmin is None:
        fmin, fmax = _np_ops()
    vb = [float(x) for x in volts]
    n = len(vb)
    out = []
    for j in range(n):
        if j == 0:
            out.append(fmin(fmax((vb[1] - v) / (vb[1] - vb[0]), 0.0), 1.0))
        elif j == n - 1:
            out.append(fmin(fmax((v - vb[j - 1]) / (vb[j] - vb[j - 1]), 0.0), 1.0))
        else:
            rise = (v - vb[j - 1]) / (vb[j] - vb[j - 1])
            fall = (vb[j + 1] - v) / (vb[j + 1] - vb[j])
            out.append(fmax(fmin(rise, fall), 0.0))
    return out


def map_deadband(tmap):
    """The dead band d [V] of a thruster map: ``deadband_V`` when set, else half the width of the map's run
    of zero-thrust knots (Table 2: 0.5 V); 0 when no knot is at 0 N."""
    if tmap.deadband_V is not None:
        return float(tmap.deadband_V)
    v, n = np.asarray(tmap.volts, float), np.asarray(tmap.newtons, float)
    zero = np.flatnonzero(n == 0.0)
    return 0.5 * float(v[zero[-1]] - v[zero[0]]) if zero.size else 0.0


def resample_map(tmap, knots, deadband_V=None):
    """The map `tmap` re-sampled on new knots, with its dead band at +-`deadband_V`.

    Parameters
    ----------
    tmap : ThrusterMap
    knots : sequence of float
        Knots outside the dead band [V]; knots with ``|v| <= deadband_V`` are dropped (the dead band's
        edges -d and +d replace them). Needs at least one negative and one positive knot beyond d.
    deadband_V : float, optional
        Dead band d [V] (default: the map's own, :func:`map_deadband`).

    Returns
    -------
    ThrusterMap with knots ``sorted(knots beyond d) + [-d, +d]``, thrust 0 N at +-d, and elsewhere the old
    map's thrust at the new knot (linear interpolation, the old map's saturation beyond its ends), kept on
    its side of zero (a knot moved out of the old dead band starts at 0 N or more, never negative).

    Raises
    ------
    ValueError
        If a side has no knot beyond d, or the re-sampled map has no negative or no positive thrust.
    """
    d = map_deadband(tmap) if deadband_V is None else float(deadband_V)
    if not (np.isfinite(d) and d > 0):
        raise ValueError(f"thruster {tmap.name}: the dead band must be > 0 V, got {d:g}")
    k = np.unique(np.asarray(knots, float))
    neg, pos = k[k < -d], k[k > d]
    if neg.size == 0 or pos.size == 0:
        raise ValueError(
            f"thruster {tmap.name}: knots {list(map(float, k))} need at least one below -{d:g} V and one "
            f"above +{d:g} V (the dead band's edges)"
        )
    volts = np.concatenate([neg, [-d, d], pos])
    g = np.interp(volts, tmap.volts, tmap.newtons)
    g[: neg.size] = np.minimum(g[: neg.size], 0.0)
    g[neg.size : neg.size + 2] = 0.0
    g[neg.size + 2 :] = np.maximum(g[neg.size + 2 :], 0.0)
    if not (g[0] < 0 < g[-1]):
        raise ValueError(
            f"thruster {tmap.name}: re-sampled on knots {list(map(float, volts))} V the map has no "
            f"{'negative' if g[0] >= 0 else 'positive'} thrust (the knots lie inside its old dead band)"
        )
    return ThrusterMap(tmap.name, tuple(map(float, volts)), tuple(map(float, g)), d, tmap.lag_s)


def thrust_from_volts(volts, params):
    """Thrust of each thruster for its voltage, through its PL map.

    Parameters
    ----------
    volts : array_like, shape (8,) or (n, 8)
        Thruster voltages [V], order h1..h4, v1..v4.
    params : VehicleParams

    Returns
    -------
    ndarray, same shape as `volts`: thrusts [N].
    """
    volts = np.asarray(volts, dtype=float)
    if volts.shape[-1] != 8:
        raise ValueError(f"`volts` must have 8 columns (h1..h4, v1..v4), got shape {volts.shape}")
    if not np.all(np.isfinite(volts)):
        raise ValueError("`volts` contains NaN or infinite values")
    out = np.empty_like(volts)
    for i, t in enumerate(params.thrusters):
        out[..., i] = np.interp(volts[..., i], t.volts, t.newtons)
    return out


def volts_from_thrust(thrust, params):
    """Voltage that makes each thruster produce the given thrust (inverse PL maps).

    A thrust of zero maps to the middle of the dead band (where the map is flat at zero);
    other values are inverted on the strictly monotonic part of the map.

    Parameters
    ----------
    thrust : array_like, shape (8,) or (n, 8)
        Thrusts [N], order h1..h4, v1..v4.
    params : VehicleParams

    Raises
    ------
    ValueError
        If a thrust lies outside the thruster's range [gmin, gmax].
    """
    thrust = np.asarray(thrust, dtype=float)
    if thrust.shape[-1] != 8:
        raise ValueError(f"`thrust` must have 8 columns (h1..h4, v1..v4), got shape {thrust.shape}")
    out = np.empty_like(thrust)
    for i, t in enumerate(params.thrusters):
        g = thrust[..., i]
        vb, nb = np.array(t.volts), np.array(t.newtons)
        tol = 1e-9 * max(1.0, abs(t.gmin), abs(t.gmax))
        if np.any(g < t.gmin - tol) or np.any(g > t.gmax + tol):
            raise ValueError(
                f"thruster {t.name}: thrust outside its range [{t.gmin}, {t.gmax}] N "
                f"(asked {float(np.min(g)):.4g} .. {float(np.max(g)):.4g} N)"
            )
        zero = np.flatnonzero(nb == 0.0)
        v0 = 0.5 * (vb[zero[0]] + vb[zero[-1]]) if zero.size else float(np.interp(0.0, nb, vb))
        pos, neg = nb > 0, nb < 0
        # positive branch: last zero/negative point, then strictly increasing positive values
        lo_p = np.flatnonzero(~pos)[-1]
        hi_n = np.flatnonzero(~neg)[0]
        vp = np.interp(g, nb[lo_p:], vb[lo_p:])
        vn = np.interp(g, nb[: hi_n + 1], vb[: hi_n + 1])
        out[..., i] = np.where(g > 0, vp, np.where(g < 0, vn, v0))
    return out


def _tcms(params):
    return np.array(params.tcm_h), np.array(params.tcm_v)


def thrusts_to_control(thrust, params):
    """Six DOF control produced by eight thrusts (the TCMs).

    Parameters
    ----------
    thrust : array_like, shape (8,) or (n, 8)
        Thrusts [N], order h1..h4, v1..v4.

    Returns
    -------
    ndarray, shape (6,) or (n, 6): (phi_nu1, phi_nu2, phi_nu3 [N], tau1, tau2, tau3 [N m]).
    """
    thrust = np.asarray(thrust, dtype=float)
    th, tv = _tcms(params)
    u = np.empty(thrust.shape[:-1] + (6,))
    u[..., list(_H_ROWS)] = thrust[..., :4] @ th.T
    u[..., list(_V_ROWS)] = thrust[..., 4:] @ tv.T
    return u


def control_from_volts(volts, params):
    """Six DOF control produced by eight thruster voltages (PL maps, then TCMs)."""
    return thrusts_to_control(thrust_from_volts(volts, params), params)


def _allocate_group(T, w, gmin, gmax):
    """Minimum-norm g with T g = w and gmin <= g <= gmax, for a 3x4 T of rank 3.

    The solutions of T g = w form a line g = g0 + s n (n spans the null space); the bounds cut
    an interval of s, and the minimum-norm point is the projection of -g0 onto it.
    """
    g0 = np.linalg.lstsq(T, w, rcond=None)[0]  # the unconstrained minimum-norm solution
    n = np.linalg.svd(T)[2][-1]  # null-space direction
    lo, hi = -np.inf, np.inf
    for gi, ni, a, b in zip(g0, n, gmin, gmax):
        if abs(ni) < 1e-12:
            if gi < a - 1e-9 or gi > b + 1e-9:
                return None
            continue
        s1, s2 = (a - gi) / ni, (b - gi) / ni
        lo, hi = max(lo, min(s1, s2)), min(hi, max(s1, s2))
    if lo > hi + 1e-12:
        return None
    s = float(np.clip(-(g0 @ n) / (n @ n), lo, hi))
    return np.clip(g0 + s * n, gmin, gmax)


def allocate(u, params):
    """Eight thrusts that produce the six DOF control `u`: minimum norm within the thrust bounds.

    Parameters
    ----------
    u : array_like, shape (6,) or (n, 6)
        Six DOF control (phi_nu1, phi_nu2, phi_nu3 [N], tau1, tau2, tau3 [N m]).
    params : VehicleParams
        TCMs and thruster maps (the bounds are the ends of each map).

    Returns
    -------
    ndarray, shape (8,) or (n, 8): thrusts [N], order h1..h4, v1..v4.

    Raises
    ------
    AllocationError
        If no thrusts within the bounds produce `u`; the message names the group and the demand.
    """
    u = np.asarray(u, dtype=float)
    if u.shape[-1] != 6:
        raise ValueError(f"`u` must have 6 components, got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("`u` contains NaN or infinite values")
    th, tv = _tcms(params)
    gmin = np.array([t.gmin for t in params.thrusters])
    gmax = np.array([t.gmax for t in params.thrusters])
    flat = u.reshape(-1, 6)
    out = np.empty((flat.shape[0], 8))
    for k, uk in enumerate(flat):
        for T, rows, sl, label in (
            (th, _H_ROWS, slice(0, 4), "horizontal (phi_nu1, phi_nu2, tau3)"),
            (tv, _V_ROWS, slice(4, 8), "vertical (phi_nu3, tau1, tau2)"),
        ):
            g = _allocate_group(T, uk[list(rows)], gmin[sl], gmax[sl])
            if g is None:
                raise AllocationError(
                    f"control {np.array2string(uk, precision=4)} is outside what the thrusters can give: "
                    f"the {label} demand {np.array2string(uk[list(rows)], precision=4)} needs thrusts beyond "
                    f"[{gmin[sl].min():g}, {gmax[sl].max():g}] N"
                )
            out[k, sl] = g
    return out.reshape(u.shape[:-1] + (8,))


def thrust_effort_matrix(params):
    """W (6, 6) with ``sum_i g_i**2 = u @ W @ u`` for the minimum-norm allocation g of control u.

    Exact while the allocation stays inside the thrust bounds (then g = pinv(TCM) u per group);
    planners use it for the energy term "integral of the sum of squared thrusts".
    """
    th, tv = _tcms(params)
    W = np.zeros((6, 6))
    for T, rows in ((th, _H_ROWS), (tv, _V_ROWS)):
        P = np.linalg.pinv(T)  # g = P w for the group's demand w
        W[np.ix_(rows, rows)] = P.T @ P
    return W


def lag_filter(values, h, tau, start=None):
    """First-order lag ``tau dy/dt = x - y`` of a zero-order-hold input, exactly (no discretisation error).

    Parameters
    ----------
    values : array_like, shape (n, ...)
        Input x, held at ``values[j]`` over step j.
    h : array_like, shape (n,)
        Length of each step [s] (> 0).
    tau : float or array_like broadcasting against ``values[0]``
        Time constants [s]; 0 gives no lag (y = x).
    start : array_like, optional
        y at the start of step 0 (default ``values[0]``: at rest at the first input).

    Returns
    -------
    (y_start (n + 1, ...), y_mean (n, ...)): y at each step's start (and the end of the last) and its mean
    over each step. With ``a = exp(-h / tau)``: ``y_{j+1} = a y_j + (1 - a) x_j`` and
    ``mean_j = x_j + (y_j - x_j) tau (1 - a) / h``.
    """
    x = np.asarray(values, float)
    h = np.asarray(h, float)
    tau = np.broadcast_to(np.asarray(tau, float), x.shape[1:])
    shape = (h.size,) + (1,) * (x.ndim - 1)
    lagged = tau > 0
    ts = np.where(lagged, tau, 1.0)
    a = np.where(lagged, np.exp(-h.reshape(shape) / ts), 0.0)  # (n, ...)
    # mean factor tau (1 - a) / h (-> 0 without lag)
    q = np.where(lagged, ts * (1.0 - a) / np.maximum(h.reshape(shape), 1e-300), 0.0)
    y = np.empty((x.shape[0] + 1,) + x.shape[1:])
    y[0] = x[0] if start is None else start
    for j in range(x.shape[0]):
        y[j + 1] = a[j] * y[j] + (1.0 - a[j]) * x[j]
    return y, x + (y[:-1] - x) * q


def lag_times(t_cmd, values, tau, t):
    """The lagged value (:func:`lag_filter`, at rest at the first command) at times `t`.

    Parameters
    ----------
    t_cmd : array_like, shape (n,)
        Command times [s], strictly increasing; ``values[j]`` holds from ``t_cmd[j]`` to the next.
    values : array_like, shape (n, ...)
    tau : float or array_like
    t : array_like, shape (m,)
        Times [s] at or after ``t_cmd[0]``.
    """
    t_cmd = np.asarray(t_cmd, float)
    x = np.asarray(values, float)
    t = np.asarray(t, float)
    y, _ = lag_filter(x[:-1], np.diff(t_cmd), tau) if t_cmd.size > 1 else (x[:1], None)
    i = np.clip(np.searchsorted(t_cmd, t, side="right") - 1, 0, t_cmd.size - 1)
    tau = np.broadcast_to(np.asarray(tau, float), x.shape[1:])
    dt = (t - t_cmd[i]).reshape((t.size,) + (1,) * (x.ndim - 1))
    a = np.where(tau > 0, np.exp(-dt / np.where(tau > 0, tau, 1.0)), 0.0)
    return a * y[i] + (1.0 - a) * x[i]
