"""Simulation of the ODIN model over any control signal.

The standard call::

    res = simulate(signal, params, x0=np.zeros(12))          # DOP853, rtol 1e-10, atol 1e-12
    res.t, res.x                                             # (n,), (n, 12) at 100 Hz + the end
    res.x_final

Methods (``METHODS``): ``"DOP853"`` (SciPy, the default), ``"RK45"``/``"Radau"`` (SciPy), and
``"cvodes"`` (CasADi's SUNDIALS integrator on the CasADi Function, an independent code path used
to cross-check). Each affine piece of the control is integrated separately, so no step straddles
a kink of u(t).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odin_id.controls import ControlSignal
from odin_id.params import load_params

# scipy.integrate, CasADi and the model are imported where they are used: ``odin_id`` imports this
# module for ``from odin_id import simulate``, and commands that never simulate (odin track, odin
# --help) would otherwise pay for their import at start-up

__all__ = ["simulate", "SimulationResult", "METHODS", "output_times"]


@dataclass(frozen=True)
class SimulationResult:
    """Result of :func:`simulate`.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Output times [s].
    x : ndarray, shape (n, 12)
        States at `t`.
    success : bool
    status : int
        0 on success, -1 on failure.
    message : str
    method : str
    nfev : int
        Right-hand-side evaluations (SciPy methods; 0 for cvodes).
    """

    t: np.ndarray
    x: np.ndarray
    success: bool
    status: int
    message: str
    method: str
    nfev: int = 0

    @property
    def x_final(self):
        """State at the end of the simulation, shape (12,)."""
        return self.x[-1]

    def __iter__(self):  # t, x = simulate(...)
        return iter((self.t, self.x))


def output_times(t_start, t_end, rate_hz=100.0):
    """Uniform output grid from `t_start` at `rate_hz`, with `t_end` appended if not on the grid."""
    n = int(np.floor((t_end - t_start) * rate_hz + 1e-9))
    t = t_start + np.arange(n + 1) / rate_hz
    if t_end - t[-1] > 1e-9:
        t = np.append(t, t_end)
    return t


def _scipy(method):
    def run(signal, p, x0, t_eval, rtol, atol):
        from scipy.integrate import solve_ivp

        from odin_id.model import NX, rhs

        pv = p.to_vector()
        xs = np.empty((t_eval.size, NX))
        xs[t_eval <= signal.t_start] = x0
        x = np.array(x0, dtype=float)
        nfev = 0
        for t0, t1, u0, u1 in signal.pieces():
            slope = (u1 - u0) / (t1 - t0)

            def f(t, y, u0=u0, slope=slope, t0=t0):
                return rhs(y, u0 + slope * (t - t0), pv)

            sel = (t_eval > t0) & (t_eval <= t1)
            sol = solve_ivp(f, (t0, t1), x, method=method, rtol=rtol, atol=atol, dense_output=bool(sel.any()))
            nfev += sol.nfev
            if sol.status != 0:
                return xs, False, f"{method} failed at t = {sol.t[-1]:.6g} s: {sol.message}", nfev
            if sel.any():
                xs[sel] = sol.sol(t_eval[sel]).T
                # exact end values where an output time is a piece end
                xs[sel & (np.abs(t_eval - t1) < 1e-12)] = sol.y[:, -1]
            x = sol.y[:, -1]
        return xs, True, "integration successful", nfev

    return run


def _cvodes(signal, p, x0, t_eval, rtol, atol):
    import casadi as ca

    from odin_id.model import NX, rhs_function

    f = rhs_function()
    x = ca.SX.sym("x", NX)
    t = ca.SX.sym("t")
    q = ca.SX.sym("q", 6 + 6 + 1 + p.to_vector().size)  # u0, slope, t0, model params
    u = q[0:6] + q[6:12] * (t - q[12])
    ode = f(x, u, q[13:])
    pv = p.to_vector()
    xs = np.empty((t_eval.size, NX))
    xs[t_eval <= signal.t_start] = x0
    xk = np.array(x0, dtype=float)
    for t0, t1, u0, u1 in signal.pieces():
        sel = (t_eval > t0) & (t_eval <= t1)
        grid = list(t_eval[sel]) + ([] if (sel.any() and abs(t_eval[sel][-1] - t1) < 1e-12) else [t1])
        F = ca.integrator(
            "F",
            "cvodes",
            {"x": x, "t": t, "p": q, "ode": ode},
            float(t0),
            grid,
            {"abstol": atol, "reltol": rtol, "max_num_steps": 200000},
        )
        qv = np.concatenate([u0, (u1 - u0) / (t1 - t0), [t0], pv])
        try:
            out = np.array(F(x0=xk, p=qv)["xf"]).T
        except RuntimeError as exc:
            return xs, False, f"cvodes failed on the piece starting at {t0:.6g} s: {exc}", 0
        n = int(sel.sum())
        xs[sel] = out[:n]
        xk = out[-1]
    return xs, True, "integration successful", 0


METHODS = {"DOP853": _scipy("DOP853"), "RK45": _scipy("RK45"), "Radau": _scipy("Radau"), "cvodes": _cvodes}


def simulate(
    signal,
    params=None,
    x0=None,
    t_eval=None,
    *,
    method="DOP853",
    rtol=1e-10,
    atol=1e-12,
    raise_on_failure=True,
):
    """Integrate the ODIN model driven by `signal`.

    Parameters
    ----------
    signal : ControlSignal
        Six DOF control u(t) (see odin_id.controls); integration runs over its time span.
    params : VehicleParams, optional
        Default: the packaged Table 2 set.
    x0 : array_like, shape (12,), optional
        Initial state at ``signal.t_start``; default: rest at the origin.
    t_eval : array_like, optional
        Output times within the signal's span; default: 100 Hz grid plus the end time.
    method : str, default "DOP853"
        One of ``METHODS``.
    rtol, atol : float, default 1e-10, 1e-12
        Integrator tolerances.
    raise_on_failure : bool, default True
        Raise RuntimeError on integrator failure instead of returning ``success=False``.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ValueError
        For a bad argument, a non-finite initial state, or a state reaching theta = +-pi/2.
    """
    from odin_id.model import NX, check_state

    if not isinstance(signal, ControlSignal):
        raise TypeError("`signal` must be a ControlSignal (see odin_id.controls)")
    if method not in METHODS:
        raise ValueError(f"unknown integration method {method!r}; choose one of {', '.join(METHODS)}")
    params = params if params is not None else load_params()
    x0 = np.zeros(NX) if x0 is None else np.asarray(x0, dtype=float).ravel()
    check_state(x0)
    if t_eval is None:
        t_eval = output_times(signal.t_start, signal.t_end)
    t_eval = np.asarray(t_eval, dtype=float).ravel()
    if t_eval.size == 0 or np.any(np.diff(t_eval) < 0):
        raise ValueError("`t_eval` must be a non-empty, non-decreasing time vector")
    if t_eval[0] < signal.t_start - 1e-12 or t_eval[-1] > signal.t_end + 1e-12:
        raise ValueError(f"`t_eval` must lie within the signal's span [{signal.t_start}, {signal.t_end}] s")
    xs, ok, msg, nfev = METHODS[method](signal, params, x0, t_eval, rtol, atol)
    if not ok and raise_on_failure:
        raise RuntimeError(msg)
    return SimulationResult(t_eval, xs, ok, 0 if ok else -1, msg, method, nfev)
