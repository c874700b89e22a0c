"""Planning constraints users need in a pool: position/attitude boxes, and refusal of infeasible requests.

The standard calls::

    box = PoolBox(lower=(-1, -1, 0.3), upper=(20, 12, 4.5))     # earth frame of start/target, z down
    lo, hi = state_bounds(box, attitude_max_rad=(0.5, 0.5, None))  # 12-state bounds for the solvers
    check_request(params, start, target, lo, hi)                 # raises InfeasibleRequest with the reason
    u = holding_control(params, target)                          # control that holds a pose at rest

The box is expressed in the frame of the plan's start and target (formats.md: a plan's eta is relative
to the start pose unless an absolute ``--start`` is given), so a box "relative to the start" is simply a
box around the zero start.

Checks done BEFORE any solve (cheap, with a message that says why):

- start and target are finite, with |theta| < pi/2 (Euler singularity), and differ;
- start and target inside the state bounds (pool box, attitude box);
- a target at rest must be holdable: the control that keeps the vehicle still at the target pose
  (against the net weight G and the restoring moment of the CB offset, docs/model.md) must lie in the
  control box. E.g. with Table 2 the restoring moment rho g V |zB| sin(phi) exceeds tau1_max = 3 N m for
  |phi| > about 20 degrees, so such a roll cannot be held at rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odin_id.model import CONTROL_NAMES, CONTROL_UNITS, PITCH_LIMIT_RAD, STATE_NAMES, jacobians, rhs

__all__ = [
    "PoolBox",
    "InfeasibleRequest",
    "state_bounds",
    "holding_control",
    "check_request",
    "pool_box_from_args",
    "HOLD_TOL",
]

HOLD_TOL = 1e-6
"""Relative slack [-] on the control box when checking the holding control."""


class InfeasibleRequest(ValueError):
    """A planning request that no plan can satisfy (refused before solving)."""


@dataclass(frozen=True)
class PoolBox:
    """Axis-aligned box on the position (b1, b2, b3) [m], earth frame of the plan (z down).

    Attributes
    ----------
    lower, upper : tuple of 3 float
        Bounds [m]; use -inf/inf for an open side. ``lower[2] >= 0`` keeps the vehicle's centre below
        the surface, ``upper[2]`` above the floor (pool depth minus the hull radius, 0.325 m for ODIN).
    """

    lower: tuple
    upper: tuple

    def __post_init__(self):
        lo = np.asarray(self.lower, dtype=float)
        hi = np.asarray(self.upper, dtype=float)
        if lo.shape != (3,) or hi.shape != (3,):
            raise ValueError("pool box: `lower` and `upper` must have 3 values (x, y, z) [m]")
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
            raise ValueError("pool box: bounds contain NaN")
        bad = np.flatnonzero(lo >= hi)
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"pool box: {'xyz'[k]}min = {lo[k]} must be below {'xyz'[k]}max = {hi[k]} [m]")
        object.__setattr__(self, "lower", tuple(map(float, lo)))
        object.__setattr__(self, "upper", tuple(map(float, hi)))


def pool_box_from_args(values):
    """PoolBox from the CLI's ``--pool-box xmin xmax ymin ymax zmin zmax`` (6 numbers [m]) or None."""
    if values is None:
        return None
    v = [float(a) for a in values]
    if len(v) != 6:
        raise ValueError(f"--pool-box needs 6 numbers (xmin xmax ymin ymax zmin zmax) [m], got {len(v)}")
    return PoolBox(lower=(v[0], v[2], v[4]), upper=(v[1], v[3], v[5]))


def state_bounds(box=None, attitude_max_rad=None):
    """Lower/upper bounds on the 12-state for the solvers.

    Parameters
    ----------
    box : PoolBox, optional
        Position box [m].
    attitude_max_rad : sequence of 3 (float or None), optional
        Bound on |phi|, |theta|, |psi| [rad]; None leaves that angle free (theta is always kept
        inside +-pi/2).

    Returns
    -------
    lower, upper : ndarray, shape (12,)
        -inf/inf where unconstrained.
    """
    lo = np.full(12, -np.inf)
    hi = np.full(12, np.inf)
    if box is not None:
        lo[:3], hi[:3] = box.lower, box.upper
    if attitude_max_rad is not None:
        a = list(attitude_max_rad)
        if len(a) != 3:
            raise ValueError("`attitude_max_rad` must have 3 entries (phi, theta, psi) [rad], None for free")
        for k, v in enumerate(a):
            if v is None:
                continue
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"attitude bound on {STATE_NAMES[3 + k]} must be > 0 [rad], got {v}")
            lo[3 + k], hi[3 + k] = -float(v), float(v)
    lo[4] = max(lo[4], -PITCH_LIMIT_RAD)
    hi[4] = min(hi[4], PITCH_LIMIT_RAD)
    return lo, hi


def holding_control(params, pose):
    """Six DOF control that keeps the vehicle at rest at `pose`.

    Parameters
    ----------
    params : VehicleParams
    pose : array_like, shape (6,) or (12,)
        eta = (b1, b2, b3 [m], phi, theta, psi [rad]); velocities, if given, are ignored (set to 0).

    Returns
    -------
    ndarray, shape (6,): (phi_nu1, phi_nu2, phi_nu3 [N], tau1, tau2, tau3 [N m]); not clipped to the box.
    """
    x = np.zeros(12)
    x[:6] = np.asarray(pose, dtype=float).ravel()[:6]
    u0 = np.zeros(6)
    _, B = jacobians(x, u0, params)
    f0 = rhs(x, u0, params)
    # the dynamics are affine in u with B[6:] invertible (diagonal 1/m_i, 1/J_i)
    return np.linalg.solve(B[6:], -f0[6:])


def _describe(k, v, lo, hi):
    unit = "m" if k < 3 else "rad" if k < 6 else "m/s" if k < 9 else "rad/s"
    return f"{STATE_NAMES[k]} = {v:.6g} {unit} outside [{lo:.6g}, {hi:.6g}]"


def check_request(params, start, target, state_lower=None, state_upper=None):
    """Refuse an infeasible planning request before any solve.

    Parameters
    ----------
    params : VehicleParams
    start, target : array_like, shape (12,)
        Start and target states.
    state_lower, state_upper : array_like, shape (12,), optional
        State bounds (from :func:`state_bounds`).

    Returns
    -------
    start, target : ndarray, shape (12,)

    Raises
    ------
    InfeasibleRequest
        With the reason: a pose outside the box, a singular pitch, or a target at rest whose holding
        control (named component, value and limit) is outside the control box.
    """
    out = []
    for name, v in (("start", start), ("target", target)):
        a = np.asarray(v, dtype=float).ravel()
        if a.shape != (12,):
            raise InfeasibleRequest(
                f"`{name}` must have 12 values (b1 b2 b3 phi theta psi nu1 nu2 nu3 "
                f"Omega1 Omega2 Omega3), got {a.size}"
            )
        if not np.all(np.isfinite(a)):
            raise InfeasibleRequest(f"`{name}` contains NaN or infinite values")
        if abs(a[4]) >= PITCH_LIMIT_RAD:
            raise InfeasibleRequest(
                f"{name} pitch theta = {a[4]:.6g} rad is at the Euler-angle singularity "
                "(|theta| must be < pi/2)"
            )
        out.append(a)
    lo = np.full(12, -np.inf) if state_lower is None else np.asarray(state_lower, dtype=float)
    hi = np.full(12, np.inf) if state_upper is None else np.asarray(state_upper, dtype=float)
    for name, a in zip(("start", "target"), out):
        bad = np.flatnonzero((a < lo - 1e-12) | (a > hi + 1e-12))
        if bad.size:
            k = int(bad[0])
            where = "pool box" if k < 3 else "attitude box" if k < 6 else "state bounds"
            raise InfeasibleRequest(f"the {name} is outside the {where}: {_describe(k, a[k], lo[k], hi[k])}")
    tgt = out[1]
    if np.array_equal(out[0], tgt):
        raise InfeasibleRequest("the target equals the start: there is nothing to plan")
    if np.all(tgt[6:] == 0.0):
        u = holding_control(params, tgt)
        clo, chi = (np.asarray(b, dtype=float) for b in params.control_bounds)
        span = chi - clo
        bad = np.flatnonzero((u < clo - HOLD_TOL * span) | (u > chi + HOLD_TOL * span))
        if bad.size:
            k = int(bad[0])
            raise InfeasibleRequest(
                f"the target pose cannot be held at rest: at phi = {tgt[3]:.4g}, theta = {tgt[4]:.4g} rad the "
                f"restoring moment and net weight need {CONTROL_NAMES[k]} = {u[k]:.4g} {CONTROL_UNITS[k]}, "
                f"outside the control box [{clo[k]:g}, {chi[k]:g}]"
            )
    return out[0], out[1]
