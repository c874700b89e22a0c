"""Pure motions: one degree of freedom at a time, bang-bang, the other states held still.

The standard call::

    res = solve_pure(params, start, target, ramp_s=0.9)
    res.plan, res.final_time_s, res.motions       # [(axis name, distance, accelerate s, decelerate s), ...]

Each pure motion drives one body axis (surge, sway, heave, then yaw, pitch, roll) with the full control
to accelerate and the full opposite control to decelerate, while the other five components hold the
values that keep the vehicle still against the net weight and the CB offset
(odin_id.planning.constraints.holding_control). The two durations of each motion are solved in the full
12-state model (DOP853) so the axis arrives at rest. Translations are exact in the full model (at
rest at a fixed attitude nothing couples into the other states); the yaw at a level attitude too. Pitch
and roll change the restoring moment and the weight components along the motion, which constant
holding controls cannot follow exactly: those motions reach the target only approximately, and
``check`` says by how much.

With ramps (ramp_s > 0) each motion but the last ends with a settle arc of length ramp_s that ramps the
control back to the holding values; the settle is part of the solved motion.

This is the paper's baseline (Chyba et al. 2008, section 6: 79.92 s to (6, 4, 1, 0, 0, 0)); the
one-switch motion along the line to the target is STPP_1 (``solve_stpp(..., switches=1)``).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import fsolve

from odin_id.controls import arcs_control
from odin_id.model import rhs
from odin_id.planning.constraints import InfeasibleRequest, check_request, holding_control
from odin_id.planning.plan import Arc, Plan
from odin_id.planning.result import PlanResult
from odin_id.planning.stpp import final_state_error, params_record
from odin_id.simulation import simulate

__all__ = ["solve_pure", "AXES"]

AXES = ("surge", "sway", "heave", "roll", "pitch", "yaw")
"""Names of the six pure motions, by control component (0..5)."""
_ORDER = (0, 1, 2, 5, 4, 3)  # translations, then yaw (pure at a level attitude), pitch, roll


def _rotation(eta, params):
    """R(phi, theta, psi): body to earth, taken from the model's kinematics (b_dot = R nu, one definition)."""
    R = np.empty((3, 3))
    for i in range(3):
        x = np.zeros(12)
        x[3:6] = eta[3:6]
        x[6 + i] = 1.0
        R[:, i] = rhs(x, np.zeros(6), params)[:3]
    return R


def _one_d_guess(params, axis, distance, f_acc, f_dec):
    """Accelerate/decelerate times of the 1-D drag law of `axis` (no restoring moment): a start guess."""
    if axis < 3:
        m = params.m_kg + params.added_mass_kg[axis]
        d1, d3 = params.drag_lin[axis], params.drag_cubic[axis]
    else:
        m = params.inertia_kgm2[axis - 3] + params.added_inertia_kgm2[axis - 3]
        d1, d3 = params.rot_drag_lin[axis - 3], params.rot_drag_cubic[axis - 3]
    dt = 0.01

    def run(t_acc):
        v = x = 0.0
        t = 0.0
        while t < t_acc:
            v += dt * (f_acc + d1 * v + d3 * v**3) / m
            x += dt * v
            t += dt
        t_dec = 0.0
        while v * np.sign(f_acc) > 0 and t_dec < 1e3:
            v += dt * (f_dec + d1 * v + d3 * v**3) / m
            x += dt * v
            t_dec += dt
        return abs(x), t_dec

    lo, hi = 0.0, 1.0
    while run(hi)[0] < abs(distance) and hi < 1e4:
        hi *= 2
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if run(mid)[0] < abs(distance) else (lo, mid)
    return hi, max(run(hi)[1], 0.05)


def _motion(params, x0, axis, distance, hold, ramp_s, settle):
    """Arcs (durations, controls) of one pure motion of `distance` along `axis` from rest at x0."""
    lo, hi = (np.asarray(b, float) for b in params.control_bounds)
    up = distance > 0
    acc, dec = hold.copy(), hold.copy()
    acc[axis], dec[axis] = (hi[axis], lo[axis]) if up else (lo[axis], hi[axis])
    ta, td = _one_d_guess(params, axis, distance, acc[axis] - hold[axis], dec[axis] - hold[axis])
    # translations move along the body axis at the start attitude; measure progress along it
    R = _rotation(x0, params)
    direction = R[:, axis] if axis < 3 else None

    def arcs(d, scaled=False):
        """d = (accelerate, decelerate) durations, or with `scaled` (accelerate duration, braking fraction)
        for motions whose braking is shorter than the ramp (the braking arc then lasts exactly ramp_s)."""
        if scaled:
            frac = float(np.clip(d[1], 0.0, 1.0))
            dur = [max(abs(d[0]), max(ramp_s, 1e-3)), ramp_s]
            ctl = [acc, hold + frac * (dec - hold)]
        else:
            d = np.maximum(np.abs(d), max(ramp_s, 1e-3))
            dur, ctl = [d[0], d[1]], [acc, dec]
        if settle:
            dur, ctl = dur + [ramp_s], ctl + [hold]
        return dur, ctl

    def end_state(d, prev, scaled):
        dur, ctl = arcs(d, scaled)
        sig = _shifted(dur, ctl, prev, ramp_s)
        return simulate(sig, params, x0=x0, t_eval=[0.0, sig.t_end]).x_final

    def residual(d, prev, scaled=False):
        xe = end_state(d, prev, scaled)
        if axis < 3:
            pos = float(direction @ (xe[:3] - x0[:3]))
            return [pos - distance, xe[6 + axis] * 10.0]
        return [xe[axis] - x0[axis] - distance, xe[9 + axis - 3] * 10.0]

    return arcs, residual, np.array([ta, td]), acc, dec


def _shifted(durations, controls, prev, ramp_s):
    """arcs_control whose first ramp starts from `prev` (the control held before this motion)."""
    sig = arcs_control(durations, controls, ramp_s)
    if ramp_s > 0:
        u_start = sig.u_start.copy()
        u_start[0] = prev
        sig = type(sig)(sig.knots, u_start, sig.u_end)
    return sig


def solve_pure(params, start, target, ramp_s=0.9, *, state_lower=None, state_upper=None, check_tol=1e-3):
    """Concatenated pure motions from `start` to `target` (both at rest).

    Parameters
    ----------
    params : VehicleParams
    start, target : array_like, shape (12,)
        Start and target states (velocities zero).
    ramp_s : float, default 0.9
        Ramp at each change of control [s].
    state_lower, state_upper : array_like, shape (12,), optional
        State bounds; only start and target are checked (pure motions are straight lines between them
        and the box is convex, so translations stay inside).
    check_tol : float, default 1e-3
        Largest accepted DOP853 final-state error [m, rad, m/s, rad/s].

    Returns
    -------
    PlanResult
        With ``motions``: (axis, displacement, accelerate s, decelerate s) per motion.

    Raises
    ------
    InfeasibleRequest
        As odin_id.planning.constraints.check_request, or for a moving start/target, or for yaw/pitch motions
        from a start that is not level (they would not be pure).
    """
    t0 = time.perf_counter()
    start, target = check_request(params, start, target, state_lower, state_upper)
    if np.any(start[6:] != 0) or np.any(target[6:] != 0):
        raise InfeasibleRequest(
            "pure motions go from rest to rest: the velocities of `start` and `target` must be zero"
        )
    if ramp_s < 0 or not np.isfinite(ramp_s):
        raise ValueError(f"`ramp_s` must be >= 0 [s], got {ramp_s}")
    R = _rotation(start, params)
    disp = np.concatenate([R.T @ (target[:3] - start[:3]), target[3:6] - start[3:6]])
    todo = [a for a in _ORDER if abs(disp[a]) > 1e-9]
    if any(a in (4, 5) for a in todo) and (abs(start[3]) > 1e-9 or abs(start[4]) > 1e-9):
        raise InfeasibleRequest(
            "pure yaw and pitch motions need a level start (phi = theta = 0); use --method stpp"
        )
    x = start.copy()
    prev = np.zeros(6)
    durations, controls, motions = [], [], []
    lo, hi = (np.asarray(b, float) for b in params.control_bounds)
    for n, axis in enumerate(todo):
        last = n == len(todo) - 1
        pose_after = x.copy()
        if axis < 3:
            pose_after[:3] = x[:3] + R[:, axis] * disp[axis]
        else:
            pose_after[axis] = target[axis]
        hold = np.clip(holding_control(params, pose_after), lo, hi)
        arcs, residual, guess, acc, dec = _motion(
            params, x, axis, disp[axis], hold, ramp_s, settle=ramp_s > 0 and not last
        )
        scaled = False
        sol, info, ier, msg = fsolve(residual, guess, args=(prev, False), full_output=True, xtol=1e-12)
        if ramp_s > 0 and (np.max(np.abs(info["fvec"])) > 1e-6 or abs(sol[1]) < ramp_s):
            # braking shorter than the ramp: brake for exactly ramp_s with a fraction of the full control
            scaled = True
            sol, info, ier, msg = fsolve(
                residual, [guess[0], 0.5], args=(prev, True), full_output=True, xtol=1e-12
            )
        if np.max(np.abs(info["fvec"])) > 1e-6:
            return PlanResult(
                False,
                "no_convergence",
                f"pure {AXES[axis]} motion: the durations did not converge ({msg.strip()})",
                wall_s=time.perf_counter() - t0,
            )
        dur, ctl = arcs(sol, scaled)
        sig = _shifted(dur, ctl, prev, ramp_s)
        x = simulate(sig, params, x0=x, t_eval=[0.0, sig.t_end]).x_final
        durations += dur
        controls += ctl
        motions.append((AXES[axis], float(disp[axis]), float(dur[0]), float(dur[1])))
        prev = ctl[-1]
    if not durations:
        raise InfeasibleRequest("the target equals the start: nothing to plan")
    arcs_ = tuple(Arc(float(d), tuple(map(float, c))) for d, c in zip(durations, controls))
    plan = Plan(
        method="pure",
        start=tuple(map(float, start)),
        target=tuple(map(float, target)),
        arcs=arcs_,
        ramp_s=float(ramp_s),
        switches=len(arcs_) - 1,
        params=params_record(params),
    )
    res = simulate(plan.control_signal(), params, x0=plan.start, t_eval=[0.0, plan.final_time_s])
    chk = final_state_error(res.x_final, target)
    chk["integrator"] = "DOP853"
    wall = time.perf_counter() - t0
    plan = plan.replace(
        solver={
            "wall_s": wall,
            "status": "solved",
            "motions": [list(m) for m in motions],
            "note": "durations by fsolve in the full model",
        },
        check=chk,
    )
    exact = chk["final_state_error"] <= check_tol
    msg = (
        f"pure motions ({', '.join(m[0] for m in motions)}): {plan.final_time_s:.4f} s; DOP853 final-state "
        f"error {chk['final_state_error']:.2g}"
    )
    if not exact:
        why = []
        if ramp_s > 0:
            why.append(
                f"the first ramp starts from zero control, so the holding forces are missing for {ramp_s:g} s"
            )
        if any(m[0] in ("roll", "pitch") for m in motions):
            why.append("pitch/roll motions are only approximately pure with constant holding controls")
        msg += f" (above {check_tol:g}: {'; '.join(why)}; --method stpp reaches the target exactly)"
    return PlanResult(
        True,
        "solved" if exact else "approximate",
        msg,
        final_time_s=plan.final_time_s,
        plan=plan,
        wall_s=wall,
        check=chk,
        motions=tuple(motions),
    )
