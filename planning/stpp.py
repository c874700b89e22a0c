"""STPP_p: time-optimal plans with p switchings of piecewise-constant six DOF controls.

The standard call::

    res = solve_stpp(params, start, target, switches=4, ramp_s=0.9, starts=8, seed=0)
    res.success, res.final_time_s, res.plan          # plan: odin_id.planning.plan.Plan (see write_plan)
    res.plan.check["final_state_error"]              # DOP853 re-simulation of the plan

Problem (Chyba et al. 2008, section 5, "switching time parametrisation"): unknowns are the p + 1 arc
durations T_k and the p + 1 constant controls u_k (inside the control box); minimise sum T_k (plus, if
asked, ``energy_weight`` times the integral of the sum of squared thrusts) subject to the dynamics of
docs/model.md and reaching `target` (all 12 states: the pose, at rest).

Implementable plans: with ``ramp_s = r > 0`` the control of arc k ramps linearly from u_{k-1} (u_{-1} = 0)
to u_k during the first r seconds of the arc, exactly as ``odin_id.controls.arcs_control`` executes it, and
every T_k >= r. The ramp is part of the optimised dynamics, so the plan reaches the target as executed.

Transcription: multiple shooting with a node at each arc start, at each ramp segment end and every 5 RK4
steps of a hold. Each segment is integrated by fixed-step RK4 over normalised time (the step is the
segment's free duration over its step count). The segment map and its Jacobian are SX functions built from
``odin_id.model.rhs_function()`` and compiled to C once per machine (``odin_id.planning.codegen``, cache
"stpp"); the NLP is a small MX graph of mapped calls of them, and IPOPT gets the constraint Jacobian assembled
from the per-segment Jacobians (exact first derivatives) and a limited-memory Hessian. Explicit RK4 needs
steps of at most ``_MAX_STEP_S``, which bounds each arc's duration by the step count. The starts are solved in
up to 2 forked worker processes (each start's result depends only on its guess, so the outcome does not depend
on the number of workers), each capped at ``_MAX_ITER`` iterations; the best local optimum is then polished
with twice the shooting segments until the DOP853 re-simulation of the plan reaches the target within
``check_tol``.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import casadi as ca
import numpy as np

from odin_id.controls import ControlSignal, arcs_control
from odin_id.model import rhs, rhs_function
from odin_id.parallel import fork_context
from odin_id.planning.codegen import ccs_sparsity as _ccs
from odin_id.planning.codegen import compiled
from odin_id.planning.constraints import check_request, holding_control
from odin_id.planning.plan import Arc, Plan
from odin_id.planning.result import PlanResult
from odin_id.simulation import simulate
from odin_id.thrusters import thrust_effort_matrix

__all__ = ["solve_stpp", "params_record", "final_state_error"]

_POLISH_LEVELS = 4  # the polish doubles the RK4 steps up to this many times
_MIN_ARC_S = 1e-2  # shortest arc without ramps [s]
_T_SCALE = 10.0  # duration scaling [s]
_MAX_STEP_S = 1.5  # longest RK4 step in a hold (explicit RK4 stability; bounds the holds) [s]
_STEPS_PER_SEGMENT = 5  # RK4 steps between two shooting nodes of a hold
_FEASIBLE = 1e-6  # constraint violation of a capped start that may still be polished
_MAX_ITER = 150  # IPOPT iteration limit of each start and polish (converging starts need 15-60)
_OK_STATUS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def params_record(params):
    """The ``params`` entry of plan.json: source name and sha256 of the parameter set."""
    return {"source": str(params.source_path or params.name), "sha256": params.sha256}


def final_state_error(x_final, target):
    """Errors of a final state against the target: max norm and per group (position, angles, velocities).

    Returns
    -------
    dict with ``final_state_error`` (max |x - target| over the 12 states), ``position_m``, ``attitude_rad``,
    ``velocity_mps``, ``rate_radps`` (max abs error in each group).
    """
    e = np.abs(np.asarray(x_final, float) - np.asarray(target, float))
    return {
        "final_state_error": float(e.max()),
        "position_m": float(e[0:3].max()),
        "attitude_rad": float(e[3:6].max()),
        "velocity_mps": float(e[6:9].max()),
        "rate_radps": float(e[9:12].max()),
    }


# ---------------------------------------------------------------------------------------------------------
# transcription

_RAMP_STEPS = 2  # RK4 steps of a ramp segment (a ramp has 1, 2, 4, ... segments)


@functools.cache
def _segment_functions(kind, n_steps):
    """RK4 over one shooting segment, and its Jacobian, as SX functions of z and the segment data q.

    kind "hold": z = (x0 (12), u (6), T (1)), u held for T seconds; q = model vector (27).
    kind "ramp": z = (x0, ua (6), ub (6)); q = (model vector, sa, sb, r): the piece s in [sa, sb] of a
    ramp of r seconds on which u = ua + s (ub - ua).
    Output y: the end state, then the states after steps 1 .. n - 1 (for state bounds between nodes).
    Returns (fun, jac, jac_sparsity); jac gives the nonzeros of dy/dz.
    """
    f = rhs_function()
    x0 = ca.SX.sym("x0", 12)
    if kind == "hold":
        u = ca.SX.sym("u", 6)
        T = ca.SX.sym("T")
        q = ca.SX.sym("q", 27)
        z = ca.vertcat(x0, u, T)
        ua = ub = u
        sa, sb = 0.0, 1.0
    else:
        ua, ub = ca.SX.sym("ua", 6), ca.SX.sym("ub", 6)
        q = ca.SX.sym("q", 30)
        z = ca.vertcat(x0, ua, ub)
        sa, sb, T = q[27], q[28], q[29] * (q[28] - q[27])
    p = q[:27]
    h = T / n_steps
    x, inner = x0, []
    for i in range(n_steps):
        s0, s1 = sa + (sb - sa) * i / n_steps, sa + (sb - sa) * (i + 1) / n_steps
        u0, u1 = ua + s0 * (ub - ua), ua + s1 * (ub - ua)
        um = 0.5 * (u0 + u1)
        k1 = f(x, u0, p)
        k2 = f(x + 0.5 * h * k1, um, p)
        k3 = f(x + 0.5 * h * k2, um, p)
        k4 = f(x + h * k3, u1, p)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        inner.append(x)
    y = ca.vertcat(x, *inner[:-1])
    jac = ca.jacobian(y, z)
    name = f"stpp_{kind}{n_steps}"
    return (
        ca.Function(name, [z, q], [y]),
        ca.Function(name + "_jac", [z, q], [ca.vertcat(*jac.nonzeros())]),
        jac.sparsity(),
    )


@functools.cache
def _compiled_segments(kinds):
    """{kind: (fun, jac)} compiled to C (odin_id.planning.codegen, cache "stpp"): the first build on a machine
    runs the compilers two at a time; later ones load them."""
    funs = []
    for kind, steps in kinds:
        fun, jac, _ = _segment_functions(kind, steps)
        key = fun.serialize()  # identifies the Jacobian too, and is much cheaper to produce
        funs += [(kind, 0, fun, key), (kind, 1, jac, "jacobian nonzeros of " + key)]
    funs.sort(key=lambda t: -t[2].n_instructions())
    with ThreadPoolExecutor(max_workers=2) as pool:
        built = list(pool.map(lambda t: compiled(t[2], "stpp", t[3]), funs))
    out = {kind: [None, None] for kind, _ in kinds}
    for (kind, i, _, _), f in zip(funs, built):
        out[kind][i] = f
    return {k: tuple(v) for k, v in out.items()}


@dataclass(frozen=True)
class _Layout:
    """Decision vector w = [hold times (K), scaled controls (K*6), node states (n_nodes*12)].

    Arc k is `ramp_seg` ramp segments (if ramp_s > 0) then `shoot` hold segments of equal length; a node
    sits at the start of each segment, and the last node is the end state.
    """

    K: int
    ramp_seg: int
    shoot: int

    @property
    def ramp(self):
        return self.ramp_seg > 0

    @property
    def seg_per_arc(self):
        return self.shoot + self.ramp_seg

    @property
    def n_nodes(self):
        return self.K * self.seg_per_arc + 1

    @property
    def size(self):
        return 7 * self.K + 12 * self.n_nodes

    def node(self, j):
        o = 7 * self.K + 12 * j
        return slice(o, o + 12)


class _Transcription:
    """The STPP NLP for one (params, K, ramp, mesh, bounds, energy weight); built once, solved many times.

    mesh = (ramp segments per ramp, hold segments per arc): a ramp segment has ``_RAMP_STEPS`` RK4 steps,
    a hold segment ``_STEPS_PER_SEGMENT``. The segment functions and their Jacobians are compiled to C
    once per machine (odin_id.planning.codegen, cache "stpp"); the NLP is an MX graph of mapped calls of them,
    and IPOPT gets the constraint Jacobian assembled from the per-segment Jacobians (exact first
    derivatives; limited-memory Hessian), so building it costs milliseconds whatever the mesh.
    """

    def __init__(self, params, K, ramp_s, mesh, state_lower, state_upper, energy_weight, ipopt_options):
        self.K, self.ramp_s = K, float(ramp_s)
        ramp_seg, shoot = (int(mesh[0]) if ramp_s > 0 else 0), int(mesh[1])
        self.lay = lay = _Layout(K, ramp_seg, shoot)
        self.max_hold_s = shoot * _STEPS_PER_SEGMENT * _MAX_STEP_S
        lo, hi = (np.asarray(b, float) for b in params.control_bounds)
        self.u_lo, self.u_hi = lo, hi
        self.pvec = pvec = params.to_vector()
        self.state_lower = np.full(12, -np.inf) if state_lower is None else np.asarray(state_lower, float)
        self.state_upper = np.full(12, np.inf) if state_upper is None else np.asarray(state_upper, float)
        finite = np.flatnonzero(np.isfinite(self.state_lower) | np.isfinite(self.state_upper))
        finite = (
            finite[finite != 4]
            if not (np.isfinite(self.state_lower[4]) and self.state_lower[4] > -1.5)
            else finite
        )
        rows = [int(i) for i in finite]
        w = ca.MX.sym("w", lay.size)
        hold = w[0:K] * _T_SCALE  # hold time of each arc [s] (arc = ramp + hold)
        v = ca.reshape(w[K : 7 * K], 6, K)  # scaled controls in [-1, 1]
        half = (hi - lo) / 2
        U = [ca.DM(lo) + ca.DM(half) * (v[:, k] + 1) for k in range(K)]
        # segments: (kind, node j, arc k); their inputs z and the columns of w each z entry depends on
        segs = {"hold": [], "ramp": []}
        j = 0
        for k in range(K):
            for i in range(lay.ramp_seg):
                segs["ramp"].append((j, k, i))
                j += 1
            for _ in range(shoot):
                segs["hold"].append((j, k, None))
                j += 1
        vcol = lambda k: K + 6 * k + np.arange(6)
        node_col = lambda j: 7 * K + 12 * j + np.arange(12)
        gc_parts, lbg, ubg, trip_r, trip_c, vals = [], [], [], [], [], []
        self._w, self._reference_parts = w, []
        row0 = 0
        kinds = [
            (kind, steps)
            for kind, steps in (("ramp", _RAMP_STEPS), ("hold", _STEPS_PER_SEGMENT))
            if segs[kind]
        ]
        fast = _compiled_segments(tuple(kinds))
        for kind, steps in kinds:
            items = segs[kind]
            fun, _, sp = _segment_functions(kind, steps)
            # the compiled copies serve IPOPT (constraint values and Jacobian); the uncompiled `fun` is
            # kept for the reference g on CasADi's virtual machine (g_reference, built when asked for)
            func, jac = fast[kind]
            out_rows = list(range(12)) + [12 + 12 * i + r for i in range(steps - 1) for r in rows]
            n_out = len(out_rows)
            Z, Q, cols, scale = [], [], [], []
            for j, k, i in items:
                if kind == "hold":
                    Z.append(ca.vertcat(w[lay.node(j)], U[k], hold[k] / shoot))
                    cols.append(np.r_[node_col(j), vcol(k), k])
                    scale.append(np.r_[np.ones(12), half, _T_SCALE / shoot])
                    Q.append(pvec)
                else:
                    prev = U[k - 1] if k > 0 else ca.DM.zeros(6)
                    Z.append(ca.vertcat(w[lay.node(j)], prev, U[k]))
                    cols.append(np.r_[node_col(j), vcol(k - 1) if k > 0 else np.full(6, -1), vcol(k)])
                    scale.append(np.r_[np.ones(12), half, half])
                    Q.append(np.r_[pvec, i / lay.ramp_seg, (i + 1) / lay.ramp_seg, self.ramp_s])
            n = len(items)
            Zm = ca.horzcat(*Z)
            Qm = ca.DM(np.column_stack(Q))
            nxt = ca.horzcat(*[w[lay.node(j + 1)] for (j, _, _) in items])
            Y = func.map(n)(Zm, Qm)
            gc_parts.append(ca.vec(ca.vertcat(nxt - Y[:12, :], Y[out_rows[12:], :])))
            self._reference_parts.append((fun, n, Zm, Qm, nxt, out_rows[12:]))
            eq = np.zeros(12)
            lbg.append(np.tile(np.r_[eq, np.tile(self.state_lower[list(rows)], steps - 1)], n))
            ubg.append(np.tile(np.r_[eq, np.tile(self.state_upper[list(rows)], steps - 1)], n))
            # Jacobian: -dY_end/dz and +dY_inner/dz, through the (linear) map w -> z; +I at the next node
            jr, jc = sp.get_triplet()
            where = np.full(12 * steps, -1)
            where[out_rows] = np.arange(n_out)
            jr, jc = where[np.asarray(jr)], np.asarray(jc)  # row in the segment's constraints, or -1
            sign = np.where(jr < 12, -1.0, 1.0)
            J = ca.vec(jac.map(n)(Zm, Qm))
            r_all, c_all, s_all = [], [], []
            for q, (j, _k, _i) in enumerate(items):
                r_all.append(np.where(jr >= 0, row0 + q * n_out + jr, -1))
                c_all.append(np.where(jr >= 0, cols[q][jc], -1))
                s_all.append(sign * scale[q][jc])
                trip_r.append(row0 + q * n_out + np.arange(12))
                trip_c.append(node_col(j + 1))
            r_all, c_all, s_all = np.concatenate(r_all), np.concatenate(c_all), np.concatenate(s_all)
            keep = np.flatnonzero(c_all >= 0)  # unused inner rows; the first ramp starts from the constant 0
            vals.append((J[keep.tolist()] * ca.DM(s_all[keep]), r_all[keep], c_all[keep]))
            row0 += n * n_out
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        ones_r, ones_c = np.concatenate(trip_r), np.concatenate(trip_c)
        rr = np.concatenate([r for _, r, _ in vals] + [ones_r])
        cc = np.concatenate([c for _, _, c in vals] + [ones_c])
        sp_j, order = _ccs(row0, lay.size, rr, cc)
        jv = ca.vertcat(*[x for x, _, _ in vals], ca.DM.ones(ones_r.size))
        jac_g = ca.MX(sp_j, jv[order.tolist()])
        par = ca.MX.sym("p", 0)
        Wm = ca.DM(thrust_effort_matrix(params))
        energy = 0
        prev = ca.DM.zeros(6)
        for k in range(K):
            if lay.ramp:
                energy += (
                    self.ramp_s
                    / 3
                    * (ca.bilin(Wm, prev, prev) + ca.bilin(Wm, prev, U[k]) + ca.bilin(Wm, U[k], U[k]))
                )
            energy += hold[k] * ca.bilin(Wm, U[k], U[k])
            prev = U[k]
        total = ca.sum1(hold) + K * self.ramp_s
        obj = total + energy_weight * energy
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "show_eval_warnings": False,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-9,
            "ipopt.hessian_approximation": "limited-memory",
            "ipopt.acceptable_tol": 1e-6,
            "ipopt.acceptable_iter": 5,
            "ipopt.max_iter": _MAX_ITER,
            "ipopt.mu_strategy": "adaptive",
            "ipopt.constr_viol_tol": 1e-9,
        }
        opts.update({k if "." in k else "ipopt." + k: val for k, val in (ipopt_options or {}).items()})
        opts["jac_g"] = self.jac_g = ca.Function(
            "nlp_jac_g", [w, par], [ca.vertcat(*gc_parts), jac_g], ["x", "p"], ["g", "jac_g_x"]
        )
        # no_nlp_grad: the compiled segment functions have no derivatives of their own (the final
        # multipliers of x and p, which need them, are not used)
        opts["no_nlp_grad"] = True
        self.solver = ca.nlpsol(
            "stpp", "ipopt", {"x": w, "f": obj, "g": ca.vertcat(*gc_parts), "p": par}, opts
        )
        self.eval_parts = ca.Function("parts", [w], [total, energy])

    @functools.cached_property
    def g_reference(self):
        """The constraints g(w) from the uncompiled segment functions on CasADi's virtual machine: the
        reference the compiled ones (``jac_g``'s g) are checked against (tests)."""
        parts = []
        for fun, n, Zm, Qm, nxt, inner in self._reference_parts:
            Y = fun.map(n)(Zm, Qm)
            parts.append(ca.vec(ca.vertcat(nxt - Y[:12, :], Y[inner, :])))
        return ca.Function("g_reference", [self._w], [ca.vertcat(*parts)])

    def bounds(self, start, target):
        lay, K = self.lay, self.K
        lbx = np.full(lay.size, -np.inf)
        ubx = np.full(lay.size, np.inf)
        lbx[0:K] = 0.0 if lay.ramp else _MIN_ARC_S / _T_SCALE
        ubx[0:K] = self.max_hold_s / _T_SCALE
        lbx[K : 7 * K], ubx[K : 7 * K] = -1.0, 1.0
        lbx[7 * K :] = np.tile(self.state_lower, lay.n_nodes)
        ubx[7 * K :] = np.tile(self.state_upper, lay.n_nodes)
        lbx[lay.node(0)] = ubx[lay.node(0)] = start
        lbx[lay.node(lay.n_nodes - 1)] = ubx[lay.node(lay.n_nodes - 1)] = target
        return lbx, ubx

    def point_times(self, durations):
        """Time [s] of each node for arc `durations`."""
        t, out = 0.0, [0.0]
        for d in durations:
            for _ in range(self.lay.ramp_seg):
                t += self.ramp_s / self.lay.ramp_seg
                out.append(t)
            h = (d - self.ramp_s) / self.lay.shoot
            for _ in range(self.lay.shoot):
                t += h
                out.append(t)
        return np.array(out)

    def pack(self, durations, controls, states):
        """Decision vector from arc durations [s], controls (K, 6) and node states at :meth:`point_times`."""
        K = self.K
        w = np.empty(self.lay.size)
        w[0:K] = np.maximum(np.asarray(durations, float) - self.ramp_s, 0.0) / _T_SCALE
        c = np.clip(np.asarray(controls, float), self.u_lo, self.u_hi)
        w[K : 7 * K] = (2 * (c - self.u_lo) / (self.u_hi - self.u_lo) - 1).ravel()
        w[7 * K :] = np.asarray(states, float).ravel()
        return w

    def unpack(self, w):
        K = self.K
        # IPOPT may relax the bound hold >= 0 by ~1e-8: every arc stays at least as long as the ramp
        lb = 0.0 if self.lay.ramp else _MIN_ARC_S
        durations = np.maximum(np.asarray(w[0:K]).ravel() * _T_SCALE, lb) + self.ramp_s
        v = np.asarray(w[K : 7 * K]).reshape(K, 6)
        # IPOPT may relax bounds by ~1e-8: keep the plan's controls inside the box exactly
        controls = np.clip(self.u_lo + (self.u_hi - self.u_lo) / 2 * (v + 1), self.u_lo, self.u_hi)
        return durations, controls

    def solve(self, w0, start, target):
        lbx, ubx = self.bounds(start, target)
        w0 = np.clip(w0, lbx, ubx)
        sol = self.solver(x0=w0, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
        st = self.solver.stats()
        w = np.array(sol["x"]).ravel()
        g = np.array(sol["g"]).ravel()
        viol = float(max(np.max(self.lbg - g, initial=0.0), np.max(g - self.ubg, initial=0.0)))
        return w, st.get("return_status", "unknown"), int(st.get("iter_count", 0)), viol


@functools.lru_cache(maxsize=16)
def _cached_transcription(params, K, ramp_s, mesh, lower, upper, energy_weight, ipopt_items):
    return _Transcription(
        params,
        K,
        ramp_s,
        mesh,
        None if lower is None else np.array(lower),
        None if upper is None else np.array(upper),
        energy_weight,
        dict(ipopt_items),
    )


def _transcription(params, K, ramp_s, mesh, lower=None, upper=None, energy_weight=0.0, ipopt_options=None):
    key = lambda b: None if b is None else tuple(float(v) for v in np.asarray(b, float))
    return _cached_transcription(
        params,
        K,
        float(ramp_s),
        tuple(mesh),
        key(lower),
        key(upper),
        float(energy_weight),
        tuple(sorted((ipopt_options or {}).items())),
    )


# ---------------------------------------------------------------------------------------------------------
# initial guesses


def _rest_time_estimate(params, distance, u_pos, u_neg, mass, d1, d3):
    """Bang-bang time for a 1-D rest-to-rest move of `distance` with drag (crude, for guesses) [s]."""
    distance = abs(distance)
    if distance < 1e-9:
        return 0.0
    f = max(u_pos, -u_neg)
    # terminal speed of the drag law, then cover the distance near that speed
    vt = np.roots([-d3, 0, -d1, -f])
    vt = float(max(r.real for r in vt if abs(r.imag) < 1e-9)) if len(vt) else 1.0
    t_acc = mass / (-d1) * 1.5
    return float(distance / max(vt, 1e-3) + t_acc)


def _guess_states(tr, durations, controls, start, target):
    """States at the transcription's point times for a guess: forward RK4 of the guessed arcs (NumPy),
    blended towards the straight line to the target (so a poor guess still ends near the target)."""
    pvec = tr.pvec
    times = tr.point_times(durations)
    total = times[-1]
    sig = arcs_control(durations, controls, tr.ramp_s)
    order = np.argsort(times, kind="stable")
    x = np.array(start, float)
    t = 0.0
    states = np.empty((times.size, 12))
    for idx in order:
        t1 = times[idx]
        n = int(math.ceil((t1 - t) / 0.5))
        if n > 0:
            h = (t1 - t) / n
            for i in range(n):
                ta = t + i * h
                u0, um, u1 = sig(ta), sig(ta + 0.5 * h), sig(ta + h)
                k1 = rhs(x, u0, pvec)
                k2 = rhs(x + 0.5 * h * k1, um, pvec)
                k3 = rhs(x + 0.5 * h * k2, um, pvec)
                k4 = rhs(x + h * k3, u1, pvec)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                x[4] = np.clip(x[4], -1.2, 1.2)
            t = t1
        states[idx] = x
    s = (times / total)[:, None]
    lin = np.asarray(start) + s * (np.asarray(target) - np.asarray(start))
    states = (1 - s) * states + s * lin
    states[-1] = target
    return np.clip(states, tr.state_lower, tr.state_upper)


def _simulated_states(tr, plan, params):
    """States at the transcription's point times from the DOP853 simulation of `plan` (end: the target)."""
    times = tr.point_times([a.duration_s for a in plan.arcs])
    order = np.argsort(times, kind="stable")
    ts = np.minimum(times[order], plan.final_time_s)
    res = simulate(plan.control_signal(), params, x0=plan.start, t_eval=ts)
    states = np.empty((times.size, 12))
    states[order] = res.x
    states[-1] = plan.target
    return np.clip(states, tr.state_lower, tr.state_upper)


def _line_guess(params, start, target, K, ramp_s, hold):
    """Accelerate with full force towards the target, then brake: the arcs of a 'line' motion."""
    lo, hi = (np.asarray(b, float) for b in params.control_bounds)
    d = np.asarray(target[:3], float) - np.asarray(start[:3], float)
    mi = params.m_kg + np.asarray(params.added_mass_kg)
    times = [
        _rest_time_estimate(
            params, d[i], hi[i] - hold[i], lo[i] - hold[i], mi[i], params.drag_lin[i], params.drag_cubic[i]
        )
        for i in range(3)
    ]
    T = max(max(times), 4.0 + K * ramp_s)
    acc = hold.copy()
    dec = hold.copy()
    for i in range(3):
        if abs(d[i]) > 1e-9:
            scale = times[i] / T
            acc[i] = hold[i] + np.sign(d[i]) * scale * ((hi[i] - hold[i]) if d[i] > 0 else (hold[i] - lo[i]))
            dec[i] = hold[i] - np.sign(d[i]) * scale * ((hold[i] - lo[i]) if d[i] > 0 else (hi[i] - hold[i]))
    frac_acc = 0.8
    n_acc = max(1, int(round(K * 0.6))) if K > 1 else 1
    if K == 1:
        return np.array([max(T, ramp_s + 0.2)]), np.array([acc])
    dur = np.concatenate(
        [np.full(n_acc, frac_acc * T / n_acc), np.full(K - n_acc, (1 - frac_acc) * T / (K - n_acc))]
    )
    dur = np.maximum(dur, ramp_s + 0.2)
    ctrl = np.array([acc] * n_acc + [dec] * (K - n_acc))
    return dur, ctrl


def _start_guesses(params, start, target, K, ramp_s, n, seed):
    """`n` deterministic initial guesses (durations, controls).

    Start 0 is the line motion (full force towards the target, then brake). The others alternate between
    perturbations of it and bang-bang guesses: translations at full force towards the target up to a
    random switch arc and full braking after it, torques at random box ends or holding, durations a
    random split of a shortened line-motion time.
    """
    lo, hi = (np.asarray(b, float) for b in params.control_bounds)
    hold = np.clip(holding_control(params, target), lo, hi)
    d0, c0 = _line_guess(params, start, target, K, ramp_s, hold)
    rng = np.random.default_rng(seed)
    out = [(d0, c0)]
    span = hi - lo
    toward = np.sign(np.asarray(target[:3], float) - np.asarray(start[:3], float))
    for j in range(1, n):
        if j % 2:
            amp = 0.15 + 0.6 * (j / max(n - 1, 1))
            c = np.clip(c0 + amp * span * rng.uniform(-0.5, 0.5, size=c0.shape), lo, hi)
            d = d0 * rng.uniform(0.6, 1.4, size=K)
        else:
            brake = rng.integers(1, K) if K > 1 else 1
            c = np.empty((K, 6))
            for k in range(K):
                sgn = toward if k < brake else -toward
                c[k, :3] = np.where(sgn > 0, hi[:3], np.where(sgn < 0, lo[:3], hold[:3]))
                c[k, :3] = np.where(rng.random(3) < 0.25, hold[:3], c[k, :3])
                c[k, 3:] = [(lo[i], hold[i], hi[i])[rng.integers(3)] for i in range(3, 6)]
            d = 0.7 * float(np.sum(d0)) * rng.dirichlet(np.full(K, 2.0))
        out.append((np.maximum(d, ramp_s + 0.2), c))
    return out


def _arcs_from_guess(guess, K, ramp_s):
    """(durations, controls) of K arcs from a Plan or ControlSignal: the best K-piece constant fit."""
    sig = guess.control_signal() if isinstance(guess, Plan) else guess
    if not isinstance(sig, ControlSignal):
        raise TypeError("`guess` must be a Plan or a ControlSignal")
    t = np.linspace(sig.t_start, sig.t_end, 401)
    tm = 0.5 * (t[1:] + t[:-1])
    u = sig(tm)
    n = tm.size
    scale = np.maximum(u.std(axis=0), 1e-9)
    z = u / scale
    c1 = np.vstack([np.zeros(6), np.cumsum(z, axis=0)])
    c2 = np.concatenate([[0.0], np.cumsum((z**2).sum(axis=1))])

    def costs(j, i0):  # within-segment squared deviation of samples i..j-1, for i = i0..j-1
        i = np.arange(i0, j)
        s = c1[j] - c1[i]
        return c2[j] - c2[i] - (s**2).sum(axis=1) / (j - i)

    # dynamic programme over contiguous segments
    best = np.full((K + 1, n + 1), np.inf)
    arg = np.zeros((K + 1, n + 1), dtype=int)
    best[0, 0] = 0.0
    for k in range(1, K + 1):
        for j in range(k, n + 1):
            vals = best[k - 1, k - 1 : j] + costs(j, k - 1)
            i = int(np.argmin(vals))
            best[k, j], arg[k, j] = vals[i], i + k - 1
    cuts = [n]
    for k in range(K, 0, -1):
        cuts.append(arg[k, cuts[-1]])
    cuts = cuts[::-1]
    edges = t[cuts]
    dur = np.maximum(np.diff(edges), max(ramp_s, _MIN_ARC_S))
    ctrl = np.array([u[cuts[k] : cuts[k + 1]].mean(axis=0) for k in range(K)])
    return dur, ctrl


# ---------------------------------------------------------------------------------------------------------


def _plan_of(durations, controls, ramp_s, params, start, target, switches):
    arcs = tuple(Arc(float(d), tuple(float(c) for c in ck)) for d, ck in zip(durations, controls))
    return Plan(
        method="stpp",
        start=tuple(map(float, start)),
        target=tuple(map(float, target)),
        arcs=arcs,
        ramp_s=float(ramp_s),
        switches=switches,
        params=params_record(params),
    )


def _check(plan, params):
    res = simulate(plan.control_signal(), params, x0=plan.start, t_eval=[0.0, plan.final_time_s])
    out = final_state_error(res.x_final, plan.target)
    out["integrator"] = "DOP853"
    return out


def solve_stpp(
    params,
    start,
    target,
    switches=4,
    ramp_s=0.9,
    starts=8,
    seed=0,
    state_lower=None,
    state_upper=None,
    energy_weight=0.0,
    guess=None,
    *,
    check_tol=1e-3,
    progress=False,
    ipopt_options=None,
    steps=None,
    workers=None,
):
    """Time-optimal plan with `switches` switchings of piecewise-constant controls (STPP_p).

    Parameters
    ----------
    params : VehicleParams
    start, target : array_like, shape (12,)
        Start state (at rest, usually) and target state (pose, velocities 0 for rest).
    switches : int, default 4
        Number of switchings p (p + 1 arcs), >= 0.
    ramp_s : float, default 0.9
        Ramp at each change of control [s] (0 for ideal jumps).
    starts : int, default 8
        Number of solves from deterministic initial guesses (all of them are run).
    seed : int, default 0
        Seed of the perturbed guesses.
    state_lower, state_upper : array_like, shape (12,), optional
        State bounds (odin_id.planning.constraints.state_bounds), enforced at every RK step.
    energy_weight : float, default 0
        w in ``T + w * integral(sum g_i^2) dt`` [s / (N^2 s)].
    guess : Plan or ControlSignal, optional
        A plan (e.g. the NLP solution) to start from: reduced to p + 1 arcs, it replaces start 0.
    check_tol : float, default 1e-3
        Largest accepted DOP853 final-state error [m, rad, m/s, rad/s].
    progress : bool, default False
        tqdm progress bar on stderr over the starts.
    ipopt_options : dict, optional
        Extra IPOPT options (e.g. ``{"max_iter": 50}``).
    steps : (int, int), optional
        RK4 steps per ramp and per hold of the multi-start solves (the hold steps are rounded up to
        shooting segments of 5 steps). Default: 2 per ramp and 1.25 per second of the longest guessed arc
        per hold, at least 10. Each step is at most 1.5 s long (explicit RK4 stability), which bounds each
        arc's duration; the polish doubles the steps until the DOP853 check passes.
    workers : int, optional
        Processes solving the starts (forked, each solves whole starts; the results do not depend on
        it). Default: 2 where the OS can fork and there are 2 cores, else 1 (in this process).

    Returns
    -------
    PlanResult
        With the multi-start record (``starts``, ``best_start``, ``start_times_s``, ``start_status``,
        ``iterations``, ``infeasibility``).

    Raises
    ------
    InfeasibleRequest
        Before any solve, for a start/target outside the bounds or a target pose that cannot be held.
    """
    t0 = time.perf_counter()
    p = int(switches)
    if p < 0:
        raise ValueError(f"`switches` must be >= 0, got {switches}")
    if not (np.isfinite(ramp_s) and ramp_s >= 0):
        raise ValueError(f"`ramp_s` must be >= 0 [s], got {ramp_s}")
    if int(starts) < 1:
        raise ValueError(f"`starts` must be >= 1, got {starts}")
    if workers is not None and int(workers) < 1:
        raise ValueError(f"`workers` must be >= 1, got {workers}")
    if not (np.isfinite(energy_weight) and energy_weight >= 0):
        raise ValueError(f"`energy_weight` must be >= 0, got {energy_weight}")
    start, target = check_request(params, start, target, state_lower, state_upper)
    K = p + 1
    guesses = _start_guesses(params, start, target, K, ramp_s, int(starts), seed)
    if guess is not None:
        guesses[0] = _arcs_from_guess(guess, K, ramp_s)
    build = functools.partial(
        _transcription,
        params,
        K,
        ramp_s,
        lower=state_lower,
        upper=state_upper,
        energy_weight=energy_weight,
        ipopt_options=ipopt_options,
    )
    if steps is None:
        longest = max(float(np.max(gs[0])) for gs in guesses)
        steps = (2, max(10, int(math.ceil(1.25 * longest))))  # about 0.8 s per step on the longest arc
    shoot = max(1, int(math.ceil(steps[1] / _STEPS_PER_SEGMENT)))
    mesh = (max(1, int(math.ceil(steps[0] / _RAMP_STEPS))), shoot)
    tr = build(mesh=mesh)
    results, iters, used = _solve_starts(tr, guesses, start, target, workers, progress, f"STPP_{p} starts")
    times = tuple(r[3] for r in results)
    stats = tuple(r[1] for r in results)
    ok = [j for j, r in enumerate(results) if _usable(r[1], r[2])]
    if not ok:
        jbest = int(np.argmin([r[2] for r in results]))
        msg = (
            f"STPP_{p}: IPOPT did not converge from any of the {len(results)} starts (best: "
            f"{results[jbest][1]}, best infeasibility {results[jbest][2]:.3g})"
        )
        return PlanResult(
            False,
            results[jbest][1],
            msg,
            wall_s=time.perf_counter() - t0,
            iterations=iters,
            starts=len(results),
            best_start=-1,
            start_times_s=times,
            start_status=stats,
            infeasibility=results[jbest][2],
        )
    # each usable start's local optimum, on the multi-start mesh (before the polish replaces `tr`)
    start_plans = tuple(
        _plan_of(*tr.unpack(r[0]), ramp_s, params, start, target, p) if j in ok else None
        for j, r in enumerate(results)
    )
    # best start by objective (time + energy term), then polish on finer meshes until the check passes
    jbest = min(ok, key=lambda j: _objective(tr, results[j][0], energy_weight))
    w = results[jbest][0]
    status, viol = results[jbest][1], results[jbest][2]
    durations, controls = tr.unpack(w)
    fine = mesh
    level = 0
    while True:
        plan = _plan_of(durations, controls, ramp_s, params, start, target, p)
        chk = _check(plan, params)
        done = chk["final_state_error"] <= check_tol and status in _OK_STATUS
        if done or level == _POLISH_LEVELS:
            break
        level += 1
        fine = (mesh[0] * 2**level, shoot * 2**level)
        trf = build(mesh=fine, ipopt_options={"max_iter": 3 * _MAX_ITER, **(ipopt_options or {})})
        states = _simulated_states(trf, plan, params)
        wf, st, it, vf = trf.solve(trf.pack(durations, controls, states), start, target)
        iters += it
        if st not in _OK_STATUS:
            status = st
            break
        w, status, viol, tr = wf, st, vf, trf
        durations, controls = tr.unpack(w)
    wall = time.perf_counter() - t0
    total, energy = (float(np.asarray(v).item()) for v in tr.eval_parts(w))
    good = chk["final_state_error"] <= check_tol and status in _OK_STATUS
    plan = plan.replace(
        solver={
            "starts": len(results),
            "best_start": jbest,
            "status": status,
            "seed": int(seed),
            "rk4_steps": {
                "ramp": fine[0] * _RAMP_STEPS if ramp_s > 0 else 0,
                "hold": fine[1] * _STEPS_PER_SEGMENT,
            },
            "iterations": iters,
            "wall_s": wall,
            "workers": used,
            "energy_weight": float(energy_weight),
            "energy_N2s": energy,
            "start_times_s": [None if math.isnan(v) else v for v in times],
        },
        check=chk,
    )
    msg = (
        f"STPP_{p}: {plan.final_time_s:.4f} s from start {jbest} of {len(results)} "
        f"({len(ok)} usable); DOP853 final-state error {chk['final_state_error']:.2g}"
    )
    if not good:
        msg += (
            f" exceeds check_tol = {check_tol:g}"
            if status in _OK_STATUS
            else f"; the polish with {fine[1] * _STEPS_PER_SEGMENT} RK4 steps per hold failed: {status}"
        )
    return PlanResult(
        good,
        status if good else "inaccurate",
        msg,
        final_time_s=plan.final_time_s,
        plan=plan,
        wall_s=wall,
        energy=energy,
        check=chk,
        iterations=iters,
        starts=len(results),
        best_start=jbest,
        start_times_s=times,
        start_status=stats,
        infeasibility=viol,
        start_plans=start_plans,
    )


_WORK = None  # (transcription, guesses, start, target) of the running multi-start, for forked workers


def _solve_start(j):
    """Solve start `j` of ``_WORK``: (w, IPOPT status, constraint violation, final time or nan, iterations)."""
    tr, guesses, start, target = _WORK
    d, c = guesses[j]
    states = _guess_states(tr, d, c, start, target)
    w, status, it, viol = tr.solve(tr.pack(d, c, states), start, target)
    T = float(np.asarray(tr.eval_parts(w)[0]).item()) if _usable(status, viol) else math.nan
    return w, status, viol, T, it


def _worker_count(workers, n):
    """Worker processes of a multi-start: `workers`, or (None) up to 2 where this process may fork
    (:func:`odin_id.parallel.fork_context`); 1 = in process."""
    if workers is None:
        can_fork = fork_context() is not None
        workers = min(2 if can_fork else 1, os.cpu_count() or 1)
    return min(int(workers), n)


def _no_workers(nw, reason):
    return RuntimeError(f"STPP: cannot start {nw} worker processes ({reason}); use workers=1")


def _solve_starts(tr, guesses, start, target, workers, progress, desc):
    """Every start solved (in `workers` forked processes, or in this one); results in start order.

    Each start's result depends only on its own guess, so it does not depend on the number of workers
    or on which worker ran it. Returns (list of (w, status, violation, T), total iterations, processes used).
    """
    global _WORK
    n = len(guesses)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc=desc, unit="start", leave=False, disable=None)
    _WORK = (tr, guesses, start, target)
    try:
        nw = _worker_count(workers, n)
        pool = None
        if nw > 1:
            ctx = fork_context()
            if ctx is None:
                if workers is not None:
                    raise _no_workers(nw, "this process does not fork (odin_id.parallel.fork_context)")
            else:
                try:
                    pool = ctx.Pool(nw)
                except (OSError, ValueError, AssertionError) as exc:  # no semaphores, a daemon
                    if workers is not None:
                        raise _no_workers(nw, exc) from exc
        # in this process when there is no pool (the default falls back to it)
        solved = map(_solve_start, range(n)) if pool is None else pool.imap(_solve_start, range(n))
        with pool or contextlib.nullcontext():
            out = []
            for r in solved:
                out.append(r)
                bar is not None and bar.update()
    finally:
        _WORK = None
        if bar is not None:
            bar.close()
    return [r[:4] for r in out], int(sum(r[4] for r in out)), (1 if pool is None else nw)


def _usable(status, violation):
    """A start's result may be polished: converged, or stopped by the iteration cap on a feasible point
    (the polish then has to converge for the plan to be accepted)."""
    return status in _OK_STATUS or (status == "Maximum_Iterations_Exceeded" and violation <= _FEASIBLE)


def _objective(tr, w, energy_weight):
    total, energy = (float(np.asarray(v).item()) for v in tr.eval_parts(w))
    return total + energy_weight * energy
