"""The ODIN model: the twelve state equations, written once, symbolically in CasADi.

The standard calls::

    xdot = rhs(x, u, params)                  # NumPy, fast (generated from the CasADi graph)
    f = rhs_function()                         # casadi.Function f(x, u, p) -> xdot, for optimisers
    A, B = jacobians(x, u, params)             # exact d xdot/dx, d xdot/du
    fv = rhs_volts_function(params)            # casadi.Function f(x, volts, p, newtons) -> xdot

State x (12): b1, b2, b3 [m], phi, theta, psi [rad] (Z-Y-X Euler), nu1, nu2, nu3 [m/s] (body),
Omega1, Omega2, Omega3 [rad/s] (body). Control u (6): phi_nu1, phi_nu2, phi_nu3 [N], tau1, tau2, tau3
[N m]. Parameters p (27): ``odin_id.params.MODEL_PARAM_NAMES``. Earth frame z points down.

Equations: Chyba, Haberkorn, Smith, Choi, Ocean Engineering 35 (2008), restated in docs/model.md.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from odin_id import _sxpy
from odin_id.params import MODEL_PARAM_NAMES
from odin_id.thrusters import pl_basis

__all__ = [
    "STATE_NAMES",
    "STATE_UNITS",
    "CONTROL_NAMES",
    "CONTROL_UNITS",
    "PITCH_LIMIT_RAD",
    "odin_dynamics",
    "body_to_pool",
    "rhs",
    "rhs_batch",
    "rhs_function",
    "rhs_volts_function",
    "jacobian_function",
    "jacobians",
    "control_from_volts_expr",
    "check_state",
    "kinetic_energy",
    "wrap_angle",
]

STATE_NAMES = ("b1", "b2", "b3", "phi", "theta", "psi", "nu1", "nu2", "nu3", "Omega1", "Omega2", "Omega3")
STATE_UNITS = ("m", "m", "m", "rad", "rad", "rad", "m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s")
CONTROL_NAMES = ("phi_nu1", "phi_nu2", "phi_nu3", "tau1", "tau2", "tau3")
CONTROL_UNITS = ("N", "N", "N", "N.m", "N.m", "N.m")
PITCH_LIMIT_RAD = np.pi / 2 - 1e-6
"""States with |theta| beyond this are refused: the Euler-angle kinematics are singular at +-pi/2."""

NX, NU, NP = 12, 6, len(MODEL_PARAM_NAMES)


def odin_dynamics(x, u, p):
    """The twelve state equations, for CasADi symbols (SX or MX) of x (12), u (6), p (27).

    Returns the CasADi expression of xdot. This is the only place the equations are written;
    every numeric path (simulation, planning, identification, fusion, FMU) is derived from it.
    """
    b_phi, b_th, b_psi = x[3], x[4], x[5]
    nu = [x[6], x[7], x[8]]
    om = [x[9], x[10], x[11]]
    m, g, rgv = p[0], p[1], p[2]
    xb, yb, zb = p[3], p[4], p[5]
    mf = [p[6], p[7], p[8]]
    ib = [p[9], p[10], p[11]]
    jf = [p[12], p[13], p[14]]
    d1 = [p[15], p[16], p[17]]  # linear drag D_nu_i1
    d3 = [p[18], p[19], p[20]]  # cubic drag D_nu_i2
    r1 = [p[21], p[22], p[23]]  # rotational linear D_Om_i1
    r3 = [p[24], p[25], p[26]]  # rotational cubic D_Om_i2

    cf, sf = ca.cos(b_phi), ca.sin(b_phi)
    ct, st = ca.cos(b_th), ca.sin(b_th)
    cp, sp = ca.cos(b_psi), ca.sin(b_psi)
    tt = st / ct

    # kinematics: b_dot = R(phi, theta, psi) nu, Euler-angle rates
    b1d = nu[0] * cp * ct + nu[1] * (cp * st * sf - sp * cf) + nu[2] * (sp * sf + cp * cf * st)
    b2d = nu[0] * sp * ct + nu[1] * (cp * cf + sf * st * sp) + nu[2] * (st * sp * cf - cp * sf)
    b3d = -nu[0] * st + nu[1] * ct * sf + nu[2] * ct * cf
    phid = om[0] + om[1] * sf * tt + om[2] * cf * tt
    thd = om[1] * cf - om[2] * sf
    psid = (sf * om[1] + cf * om[2]) / ct

    mi = [m + mf[i] for i in range(3)]
    ji = [ib[i] + jf[i] for i in range(3)]
    G = m * g - rgv
    dnu = [d3[i] * nu[i] ** 3 + d1[i] * nu[i] for i in range(3)]
    dom = [r3[i] * om[i] ** 3 + r1[i] * om[i] for i in range(3)]

    nu1d = (-mi[2] * nu[2] * om[1] + mi[1] * nu[1] * om[2] + dnu[0] - G * st + u[0]) / mi[0]
    nu2d = (mi[2] * nu[2] * om[0] - mi[0] * nu[0] * om[2] + dnu[1] + G * ct * sf + u[1]) / mi[1]
    nu3d = (-mi[1] * nu[1] * om[0] + mi[0] * nu[0] * om[1] + dnu[2] + G * ct * cf + u[2]) / mi[2]
    om1d = (
        (ji[1] - ji[2]) * om[1] * om[2]
        + (mf[1] - mf[2]) * nu[1] * nu[2]
        + dom[0]
        + rgv * (-yb * ct * cf + zb * ct * sf)
        + u[3]
    ) / ji[0]
    om2d = (
        (ji[2] - ji[0]) * om[0] * om[2]
        + (mf[2] - mf[0]) * nu[0] * nu[2]
        + dom[1]
        + rgv * (zb * st + xb * ct * cf)
        + u[4]
    ) / ji[1]
    om3d = (
        (ji[0] - ji[1]) * om[0] * om[1]
        + (mf[0] - mf[1]) * nu[0] * nu[1]
        + dom[2]
        + rgv * (-xb * ct * sf - yb * st)
        + u[5]
    ) / ji[2]
    return ca.vertcat(b1d, b2d, b3d, phid, thd, psid, nu1d, nu2d, nu3d, om1d, om2d, om3d)


def body_to_pool(x):
    """Rotation matrix body -> pool frame (3, 3) of state `x` (Euler Z-Y-X: yaw, pitch, roll): the R of the
    kinematics ``b_dot = R nu`` in :func:`odin_dynamics`."""
    cf, sf = np.cos(x[3]), np.sin(x[3])
    ct, st = np.cos(x[4]), np.sin(x[4])
    cp, sp = np.cos(x[5]), np.sin(x[5])
    return np.array(
        [
            [cp * ct, cp * st * sf - sp * cf, sp * sf + cp * cf * st],
            [sp * ct, cp * cf + sf * st * sp, st * sp * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


@functools.cache
def _symbols():
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", NP)
    return x, u, p


@functools.cache
def rhs_function():
    """casadi.Function ``odin_rhs(x[12], u[6], p[27]) -> xdot[12]`` (SX, for optimisers and codegen)."""
    x, u, p = _symbols()
    return ca.Function("odin_rhs", [x, u, p], [odin_dynamics(x, u, p)], ["x", "u", "p"], ["xdot"])


@functools.cache
def jacobian_function():
    """casadi.Function ``odin_jac(x, u, p) -> (A = dxdot/dx, B = dxdot/du, P = dxdot/dp)``, exact."""
    x, u, p = _symbols()
    f = odin_dynamics(x, u, p)
    return ca.Function(
        "odin_jac",
        [x, u, p],
        [ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(f, p)],
        ["x", "u", "p"],
        ["A", "B", "P"],
    )


def control_from_volts_expr(volts, newtons, volt_breaks, tcm_h, tcm_v):
    """Six DOF control from eight voltages as a CasADi expression (PL maps, then TCMs).

    Parameters
    ----------
    volts : casadi SX/MX, 8 entries
        Thruster voltages [V], order h1..h4, v1..v4.
    newtons : list of 8 CasADi vectors
        Thrust values at the breakpoints [N] (symbols, so they can be fitted or tuned).
    volt_breaks : list of 8 sequences of float
        Voltage breakpoints [V] (fixed structure).
    tcm_h, tcm_v : array_like, shape (3, 4)
    """
    g = []
    for i in range(8):
        basis = pl_basis(volts[i], volt_breaks[i], ca.fmin, ca.fmax)
        g.append(sum(newtons[i][j] * basis[j] for j in range(len(basis))))
    th, tv = np.asarray(tcm_h, float), np.asarray(tcm_v, float)
    h = [sum(th[r, c] * g[c] for c in range(4)) for r in range(3)]
    v = [sum(tv[r, c] * g[4 + c] for c in range(4)) for r in range(3)]
    return ca.vertcat(h[0], h[1], v[0], v[1], v[2], h[2])


def rhs_volts_function(params):
    """casadi.Function ``odin_rhs_volts(x[12], volts[8], p[27], newtons[n_total]) -> xdot``.

    The voltage breakpoints and TCMs of `params` are fixed structure; the thrust values at the
    breakpoints are the input `newtons` (all thrusters concatenated, h1..v4).
    """
    x, _, p = _symbols()
    volts = ca.SX.sym("volts", 8)
    sizes = [len(t.volts) for t in params.thrusters]
    nw = ca.SX.sym("newtons", sum(sizes))
    parts, k = [], 0
    for n in sizes:
        parts.append(nw[k : k + n])
        k += n
    u = control_from_volts_expr(volts, parts, params.thruster_volts, params.tcm_h, params.tcm_v)
    return ca.Function(
        "odin_rhs_volts",
        [x, volts, p, nw],
        [odin_dynamics(x, u, p)],
        ["x", "volts", "p", "newtons"],
        ["xdot"],
    )


@functools.cache
def _numeric():
    return _sxpy.compile_scalar(rhs_function()), _sxpy.compile_vector(rhs_function())


def check_state(x):
    """Raise ValueError if state `x` is not finite or its pitch is at the Euler singularity."""
    x = np.asarray(x, dtype=float)
    if x.shape[-1] != NX:
        raise ValueError(f"state must have {NX} components, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("state contains NaN or infinite values")
    if np.any(np.abs(x[..., 4]) > PITCH_LIMIT_RAD):
        raise ValueError(
            "pitch theta = +-pi/2 is a singular state of the Euler-angle kinematics "
            "(the model is not defined there); keep |theta| < pi/2"
        )


def rhs(x, u, params_or_vector):
    """xdot = f(x, u, p) for one state, NumPy floats (much faster than calling the CasADi Function).

    Parameters
    ----------
    x : array_like, shape (12,)
        State.
    u : array_like, shape (6,)
        Six DOF control [N, N m].
    params_or_vector : VehicleParams or array_like, shape (27,)

    Raises
    ------
    ValueError
        If |theta| >= pi/2 (the kinematics are singular there).
    """
    p = params_or_vector.to_vector() if hasattr(params_or_vector, "to_vector") else params_or_vector
    if abs(x[4]) > PITCH_LIMIT_RAD:
        check_state(x)
    f_scalar, _ = _numeric()
    return np.array(f_scalar(x, u, p))


def rhs_batch(x, u, params_or_vector):
    """xdot for many states at once: x (n, 12), u (n, 6) -> (n, 12). Vectorised NumPy."""
    p = params_or_vector.to_vector() if hasattr(params_or_vector, "to_vector") else params_or_vector
    x = np.atleast_2d(np.asarray(x, dtype=float))
    u = np.broadcast_to(np.asarray(u, dtype=float), (x.shape[0], NU))
    check_state(x)
    _, f_vec = _numeric()
    return np.stack(f_vec(x.T, u.T, np.asarray(p, dtype=float)), axis=1)


def jacobians(x, u, params):
    """Exact Jacobians (A = d xdot/dx (12, 12), B = d xdot/du (12, 6)) at (x, u)."""
    check_state(x)
    A, B, _ = jacobian_function()(x, u, params.to_vector())
    return np.array(A), np.array(B)


def kinetic_energy(x, params):
    """Kinetic energy [J] of state(s) x, with added mass and inertia: sum(m_i nu_i^2 + J_i Om_i^2) / 2."""
    x = np.asarray(x, dtype=float)
    mi = params.m_kg + np.array(params.added_mass_kg)
    ji = np.array(params.inertia_kgm2) + np.array(params.added_inertia_kgm2)
    return 0.5 * (x[..., 6:9] ** 2 @ mi + x[..., 9:12] ** 2 @ ji)


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi) [rad] (the one definition; fusion, sensors and compare use it)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi
