"""Time-optimal direct method: free final time, rest-to-rest, control box, optional state box.

The standard call::

    res = solve_nlp(params, start, target)                 # Heun, N = 1000, IPOPT
    res.final_time_s, res.switchings, res.singular_components
    res.plan                                               # odin_id.planning.plan.Plan, method "nlp"

The problem (Chyba et al. 2008, direct method): minimise T (+ w * integral of the sum of squared
thrusts) over the six DOF control u(t) in the box ``params.control_bounds``, subject to the ODIN
equations (``odin_id.model.odin_dynamics``, the one definition), x(0) = start, x(T) = target (both
at rest), and optionally ``state_lower <= x(t) <= state_upper``.

Transcription (built directly with ``casadi.nlpsol``, not Opti):

- normalised time s in [0, 1], t = T s, N intervals with u constant on each; one scheme step per
  interval (``SCHEMES``: "heun" as in the paper, "rk4");
- scaled unknowns: states x = S xs (S: 1 m, 1 rad, 0.1 m/s, 0.2 rad/s), controls u = c + r us
  with us in [-1, 1], final time T = T0 tau with T0 the guess's duration;
- the stage structure is kept: the variables run z_0 = (x_0, tau_0, u_0), z_1, ..., x_N and tau
  is carried as a 13th state with tau_{k+1} = tau_k, so the KKT matrix is banded and fatrop, the
  structure-exploiting interior-point OCP solver shipped with CasADi, can detect the stages;
- ``SOLVERS``: "ipopt" (default) maps one stage function over the grid and hands IPOPT the
  constraint Jacobian and the Lagrangian Hessian assembled from per-stage derivatives, compiled to
  C once per machine (cached) from N = 150 on: symbolic work of one stage, whatever N; "ipopt-sx"
  is the plain reference (the whole NLP on SX, differentiated by CasADi); "fatrop" uses that SX
  form too (its structure detection needs it);
- initial guess: a smooth straight-line motion (default), or a Plan / ControlSignal (e.g. an STPP
  solution) sampled on the grid and simulated with ``odin_id.simulation.simulate``;
- coarse to fine: for N > 250, or several starts, the starts (`starts`, `seed`: deterministic
  perturbations) are solved on N = 100 to a loose tolerance, and the best, interpolated with its
  multipliers, warm-starts the solve on N (about 40 iterations instead of 150).

After the solve the sampled controls are re-simulated with DOP853 and the final-state error is
recorded. A failed solve returns ``success=False`` with the solver status and the constraint
violation in `message`; it has no plan (:func:`_to_plan` refuses to make one from it).
"""

from __future__ import annotations

import dataclasses
import functools
import time

import casadi as ca
import numpy as np

from odin_id.controls import ControlSignal, sampled_control
from odin_id.model import NU, NX, STATE_NAMES, rhs_function
from odin_id.planning.codegen import ccs_sparsity as _ccs
from odin_id.planning.codegen import compiled
from odin_id.planning.plan import Plan
from odin_id.planning.result import PlanResult
from odin_id.planning.switching import count_switchings
from odin_id.schemes import SCHEMES
from odin_id.simulation import simulate
from odin_id.thrusters import thrust_effort_matrix

__all__ = ["solve_nlp", "SCHEMES", "SOLVERS", "STATE_SCALE", "default_time_guess"]

STATE_SCALE = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.2, 0.2, 0.2])
"""Scale S of the states in the NLP (x = S xs): [m, m, m, rad, rad, rad, m/s x3, rad/s x3]."""

_NZ = NX + 1  # NLP stage state: scaled x and tau
_NPAR = 27 + 2 * NU + 3 + NU * NU  # model p, control centre, half-range, dt0 = T0/N, w, 1/T0, W (6x6)
_TAU_BOUNDS = (0.05, 20.0)
_PITCH_BOX = 1.45  # default |theta| bound [rad], away from the Euler singularity at pi/2
_COARSE_NODES = 100  # grid of the multi-start and warm-start solves
_REFINE_ABOVE = 250  # finer grids are warm-started from a coarse solution
_REFINE_FACTOR = 1e9  # grid growth per refinement step (intermediate grids when < nodes / coarse)
_FINE_TOL = 1e-8  # IPOPT tolerance of the final solve
_COARSE_TOL = 1e-5  # IPOPT tolerance of coarse solves that only warm-start a finer one
_COMPILE_ABOVE = 150  # from this grid on the stage derivatives are compiled to C (cached)


SOLVERS = ("ipopt", "ipopt-sx", "fatrop")
"""NLP solvers: "ipopt" (MUMPS, stage-wise derivatives: the default), "ipopt-sx" (MUMPS, the whole
NLP differentiated by CasADi: the plain reference), "fatrop" (structure-exploiting, Riccati)."""

_STATUS_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
_OPTIONS = {"ipopt": {}, "ipopt-sx": {}, "fatrop": {}}  # extra solver options (benchmarks try variants)


def _to_plan(result, params):
    """The solution `result` of :func:`solve_nlp` as a :class:`odin_id.planning.plan.Plan` (method "nlp",
    sampled controls); :func:`solve_nlp` puts it in ``result.plan``.

    Raises
    ------
    RuntimeError
        If the solve failed: a failed solve never becomes a plan.
    """
    if not result.success:
        raise RuntimeError(f"the NLP solve failed ({result.status}): {result.message}; no plan")
    control = np.vstack([result.u, result.u[-1:]])  # formats.md: the last sample ends the plan
    source = params.source_path or params.name
    return Plan(
        method="nlp",
        start=tuple(map(float, result.start)),
        target=tuple(map(float, result.target)),
        arcs=(),
        ramp_s=0.0,
        switches=int(result.switchings),
        samples={"t_s": result.t.tolist(), "control": control.tolist()},
        params={"source": str(source), "sha256": params.sha256},
        solver={
            "name": result.solver,
            "scheme": result.scheme,
            "nodes": int(result.nodes),
            "iterations": int(result.iterations),
            "wall_s": round(float(result.wall_s), 3),
            "status": result.status,
            "starts": int(result.details.get("starts", 1)),
            "energy_weight": float(result.details.get("energy_weight", 0.0)),
            "energy_N2s": float(result.energy),
            "switch_times_s": [float(v) for v in result.switch_times],
            "singular_components": list(result.singular_components),
        },
        check=dict(result.check),
    )


# -- compiled stage derivatives -----------------------------------------------------------------
def _compiled(fun):
    """`fun` compiled to C once per machine (odin_id.planning.codegen.compiled, cache folder "nlp"), or
    `fun`."""
    return compiled(fun, "nlp")


# -- the transcription ------------------------------------------------------------------------------
@functools.cache
def _stage_functions(scheme):
    """Per-interval SX functions of z = (xs (12), tau, us (6)) and the parameter vector.

    phi: the next stage state (xs_{k+1}, tau_{k+1}) = (step(x, u, h) / S, tau), h = tau T0 / N;
    cost: the interval's energy term w / T0 * h * u^T W u; jac: d phi / d z (nonzeros);
    hess: upper triangle of the Hessian of lam_f cost - lam_g . phi (nonzeros).
    Parameters: model vector, control centre and half-range, dt0 = T0 / N, energy weight w, 1 / T0
    and the effort matrix W, so one build serves every vehicle, target and time scale.
    """
    f = rhs_function()
    S = ca.DM(STATE_SCALE)
    z = ca.SX.sym("z", _NZ + NU)
    par = ca.SX.sym("par", _NPAR)
    pm, uc, ur = par[:27], par[27:33], par[33:39]
    dt0, w_e, inv_t0 = par[39], par[40], par[41]
    W = ca.reshape(par[42 : 42 + NU * NU], NU, NU)
    xs, tau, us = z[:NX], z[NX], z[_NZ:]
    x, u, h = S * xs, uc + ur * us, tau * dt0
    phi = ca.vertcat(SCHEMES[scheme](f, x, u, pm, h) / S, tau)
    cost = w_e * inv_t0 * h * ca.bilin(W, u, u)
    lam_g, lam_f = ca.SX.sym("lam_g", _NZ), ca.SX.sym("lam_f")
    jac = ca.jacobian(phi, z)
    hess = ca.triu(ca.hessian(lam_f * cost - ca.dot(lam_g, phi), z)[0])
    return {
        "phi": ca.Function("stage_phi", [z, par], [phi]),
        "cost": ca.Function("stage_cost", [z, par], [cost]),
        "jac": ca.Function(f"stage_jac_{scheme}", [z, par], [ca.vertcat(*jac.nonzeros())]),
        "jac_sp": jac.sparsity(),
        "hess": ca.Function(f"stage_hess_{scheme}", [z, lam_g, lam_f, par], [ca.vertcat(*hess.nonzeros())]),
        "hess_sp": hess.sparsity(),
    }


@functools.lru_cache(maxsize=16)
def _build(nodes, scheme, solver, max_iter, verbose, options=(), warm=False, tol=1e-8):
    """The NLP solver for `nodes` intervals (cached per process).

    Variables, stage-wise: z_k = (xs_k (12), tau_k, us_k (6)) for k < N, then (xs_N, tau_N).
    Constraints, stage-wise: g_k = (xs_{k+1}, tau_{k+1}) - phi(z_k).

    "ipopt": the stage functions are mapped over the grid (MX) and IPOPT gets the constraint
    Jacobian and the Lagrangian Hessian assembled from the per-stage derivatives (block-banded and
    block-diagonal), so the symbolic work is one stage, whatever N. "ipopt-sx" and "fatrop": the
    whole NLP expanded on SX and differentiated by CasADi (fatrop needs that form to detect the
    stage structure).
    """
    fs = _stage_functions(scheme)
    nz, nw, ng = _NZ + NU, nodes * (_NZ + NU) + _NZ, nodes * _NZ
    if solver == "ipopt":
        w = ca.MX.sym("x", nw)
        par = ca.MX.sym("p", _NPAR)
        zk = ca.reshape(w[: nodes * nz], nz, nodes)
        znext = ca.horzcat(zk[:_NZ, 1:], w[nodes * nz :])
        g = ca.vec(znext - fs["phi"].map(nodes)(zk, par))
        cost = ca.sum2(fs["cost"].map(nodes)(zk, par)) + w[-1]
        jr, jc = fs["jac_sp"].get_triplet()
        k = np.repeat(np.arange(nodes), len(jr))
        rows = np.r_[np.tile(jr, nodes) + _NZ * k, np.arange(ng)]
        cols = np.r_[np.tile(jc, nodes) + nz * k, (np.arange(ng) // _NZ + 1) * nz + np.arange(ng) % _NZ]
        sp_j, order_j = _ccs(ng, nw, rows, cols)
        cc = _compiled if nodes >= _COMPILE_ABOVE else (lambda fun: fun)
        jvals = ca.vertcat(-ca.vec(cc(fs["jac"]).map(nodes)(zk, par)), ca.DM.ones(ng))
        jac = ca.MX(sp_j, jvals[order_j.tolist()])
        hr, hc = fs["hess_sp"].get_triplet()
        k = np.repeat(np.arange(nodes), len(hr))
        sp_h, order_h = _ccs(nw, nw, np.tile(hr, nodes) + nz * k, np.tile(hc, nodes) + nz * k)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
        hvals = ca.vec(cc(fs["hess"]).map(nodes)(zk, ca.reshape(lam_g, _NZ, nodes), lam_f, par))
        hess = ca.MX(sp_h, hvals[order_h.tolist()])
        jac_fun = ca.Function("nlp_jac_g", [w, par], [g, jac], ["x", "p"], ["g", "jac_g_x"])
        hess_fun = ca.Function(
            "nlp_hess_l",
            [w, par, lam_f, lam_g],
            [hess],
            ["x", "p", "lam_f", "lam_g"],
            ["triu_hess_gamma_x_x"],
        )
        nlp = {"x": w, "f": cost, "g": g, "p": par}
        opts = {"jac_g": jac_fun, "hess_lag": hess_fun}
    else:
        par = ca.SX.sym("par", _NPAR)
        z = [ca.SX.sym(f"z{k}", nz) for k in range(nodes)] + [ca.SX.sym(f"z{nodes}", _NZ)]
        g, cost = [], z[nodes][NX]
        for k in range(nodes):
            g.append(z[k + 1][:_NZ] - fs["phi"](z[k], par))
            cost = cost + fs["cost"](z[k], par)
        nlp = {"x": ca.vertcat(*z), "f": cost, "g": ca.vertcat(*g), "p": par}
        opts = {}
    opts.update({"print_time": False, "error_on_fail": False})
    if solver.startswith("ipopt"):
        opts.update(
            {
                "ipopt.print_level": 5 if verbose else 0,
                "ipopt.sb": "yes",
                "ipopt.max_iter": int(max_iter),
                "ipopt.tol": tol,
                "ipopt.acceptable_tol": max(1e-6, 10 * tol),
                "ipopt.acceptable_iter": 10,
                "ipopt.mumps_pivot_order": 0,
            }
        )
    else:
        opts.update(
            {
                "structure_detection": "auto",
                "equality": [True] * ng,
                "fatrop.print_level": 5 if verbose else 0,
                "fatrop.max_iter": int(max_iter),
                "fatrop.tol": tol,
            }
        )
    if warm and solver.startswith("ipopt"):
        opts.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.mu_init": 1e-6,
                "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6,
                "ipopt.warm_start_bound_frac": 1e-6,
                "ipopt.warm_start_slack_bound_push": 1e-6,
            }
        )
    elif warm:
        opts.update({"fatrop.mu_init": 1e-5, "fatrop.bound_push": 1e-6})
    opts.update(dict(options))
    return ca.nlpsol(f"odin_nlp_{scheme}_{solver.replace('-', '_')}_{nodes}", solver.split("-")[0], nlp, opts)


def _pack(xs, tau, us):
    """Stage-wise NLP vector from scaled states (N+1, 12), tau (N+1,) and scaled controls (N, 6)."""
    n = us.shape[0]
    head = np.hstack([xs[:n], tau[:n, None], us]).ravel()
    return np.concatenate([head, xs[n], [tau[n]]])


def _unpack(w, n):
    head = np.asarray(w, dtype=float).ravel()[: n * (_NZ + NU)].reshape(n, _NZ + NU)
    tail = np.asarray(w, dtype=float).ravel()[n * (_NZ + NU) :]
    xs = np.vstack([head[:, :NX], tail[None, :NX]])
    tau = np.r_[head[:, NX], tail[NX]]
    return xs, tau, head[:, _NZ:]


# -- guesses ----------------------------------------------------------------------------------------
def default_time_guess(params, start, target):
    """A duration [s] for the straight-line guess: each axis's distance at its terminal speed, + 5 s.

    Terminal speed per body axis: the root v of -D_nu(v) = the larger force bound; attitude
    changes at 0.2 rad/s. Only a scale for the NLP (T is free): 42.5 s for (6, 4, 1, 0, 0, 0),
    whose optimum is 27 s.
    """
    lo, hi = params.control_bounds
    d = np.abs(np.asarray(target, float)[:6] - np.asarray(start, float)[:6])
    times = [float(np.max(d[3:])) / 0.2]
    for i in range(3):
        fmax = max(abs(lo[i]), abs(hi[i]))
        a3, a1 = -params.drag_cubic[i], -params.drag_lin[i]
        v = max(r.real for r in np.roots([a3, 0.0, a1, -fmax]) if abs(r.imag) < 1e-9)
        times.append(d[i] / v)
    return float(np.clip(max(times) + 5.0, 5.0, 600.0))


def _straight_line_guess(params, start, target, nodes, T):
    """States moving along the straight line with a smooth (3s^2 - 2s^3) profile; holding controls."""
    s = np.linspace(0.0, 1.0, nodes + 1)
    prof, dprof = 3 * s**2 - 2 * s**3, (6 * s - 6 * s**2) / T
    x = np.zeros((nodes + 1, NX))
    d = target[:6] - start[:6]
    x[:, :6] = start[:6] + np.outer(prof, d)
    # body velocities from the earth-frame velocity of the line (attitude near zero on the line)
    x[:, 6:9] = np.outer(dprof, d[:3])
    x[:, 9:12] = np.outer(dprof, d[3:6])
    xb, yb, _ = params.cb_m
    hold = np.array([0.0, 0.0, -params.net_weight_N, params.rho_g_V_N * yb, -params.rho_g_V_N * xb, 0.0])
    u = np.tile(hold, (nodes, 1))
    return x, u


def _guess_from_signal(params, start, sig, nodes):
    """Sample a ControlSignal at the interval midpoints and simulate it (DOP853) for the states."""
    T = sig.t_end - sig.t_start
    t = sig.t_start + np.linspace(0.0, T, nodes + 1)
    u = sig(0.5 * (t[:-1] + t[1:]))
    res = simulate(sig, params, x0=start, t_eval=t)
    x = res.x if res.success and res.x.shape == (nodes + 1, NX) else None
    if x is None or not np.all(np.isfinite(x)):
        raise ValueError(f"`guess`: simulating the guessed control failed ({res.message})")
    return T, x, u


def _perturbed(x, u, T, rng, lo, hi):
    """A start of the multi-start family: the base guess with random attitude bumps and time scale.

    The yaw bump (up to +-1.2 rad) lets the solver find the rotations that combine the surge and
    sway thrusters; roll and pitch bumps (up to +-0.35 rad) those that tilt the heave thrust.
    """
    n = u.shape[0]
    s = np.linspace(0.0, 1.0, n + 1)
    bump = np.sin(np.pi * s)
    x = x.copy()
    x[:, 3] += rng.uniform(-0.35, 0.35) * bump
    x[:, 4] += rng.uniform(-0.35, 0.35) * bump
    x[:, 5] += rng.uniform(-1.2, 1.2) * bump
    T = T * rng.uniform(0.8, 1.25)
    u = np.clip(u + rng.normal(0.0, 0.15, u.shape) * (hi - lo), lo, hi)
    return x, u, T


def _resample(t_old, x_old, u_old, nodes):
    """Interpolate a solution on a new grid of `nodes` intervals over the same normalised time."""
    s_old = (t_old - t_old[0]) / (t_old[-1] - t_old[0])
    s = np.linspace(0.0, 1.0, nodes + 1)
    x = np.column_stack([np.interp(s, s_old, x_old[:, i]) for i in range(NX)])
    mid = 0.5 * (s[:-1] + s[1:])
    k = np.clip(np.searchsorted(s_old, mid, side="right") - 1, 0, u_old.shape[0] - 1)
    return x, u_old[k]


def _resample_multipliers(r, nodes):
    """Multipliers of solve `r` carried to a grid of `nodes` intervals (for a warm start).

    Dynamics multipliers approximate the costate and are interpolated in normalised time; bound
    multipliers of the controls and of the interior states carry the interval length h and are
    rescaled by N_old / N_new; the objective is 1 / T0 times T, so all scale with T0_old / T0_new.
    """
    n0 = r["nodes"]
    scale = r["T_guess"] / r["T"]
    s_old = np.arange(1, n0 + 1) / n0
    s_new = np.arange(1, nodes + 1) / nodes
    lg = r["lam_g"].reshape(n0, _NZ)
    lam_g = np.column_stack([np.interp(s_new, s_old, lg[:, i]) for i in range(_NZ)]).ravel() * scale
    lx_head = r["lam_x"][: n0 * (_NZ + NU)].reshape(n0, _NZ + NU)
    lx_tail = r["lam_x"][n0 * (_NZ + NU) :]
    mid_old, mid_new = (np.arange(n0) + 0.5) / n0, (np.arange(nodes) + 0.5) / nodes
    k = np.clip(np.searchsorted(mid_old, mid_new), 0, n0 - 1)
    head = lx_head[k] * (n0 / nodes)
    head[0, :_NZ] = lx_head[0, :_NZ]
    head[:, NX] = 0.0
    return {"lam_g": lam_g, "lam_x": np.concatenate([head.ravel(), lx_tail]) * scale}


# -- one solve ------------------------------------------------------------------------------------
def _solve_once(
    params,
    start,
    target,
    x_guess,
    u_guess,
    T_guess,
    nodes,
    scheme,
    solver,
    lbx_state,
    ubx_state,
    energy_weight,
    max_iter,
    verbose,
    warm=None,
    tol=1e-8,
):
    """One NLP solve on `nodes` intervals from a guess in physical units; a dict of the results."""
    lo, hi = params.control_bounds
    uc, ur = (hi + lo) / 2, (hi - lo) / 2
    W = thrust_effort_matrix(params)
    par = np.concatenate(
        [params.to_vector(), uc, ur, [T_guess / nodes, energy_weight, 1.0 / T_guess], W.ravel(order="F")]
    )
    S = STATE_SCALE
    tb = time.perf_counter()
    nlp = _build(
        nodes,
        scheme,
        solver,
        int(max_iter),
        bool(verbose),
        tuple(sorted(_OPTIONS[solver].items())),
        warm is not None,
        tol,
    )
    build_s = time.perf_counter() - tb
    xs0 = np.clip(x_guess, lbx_state, ubx_state) / S
    xs0[0], xs0[-1] = start / S, target / S
    us0 = np.clip((u_guess - uc) / ur, -1.0, 1.0)
    w0 = _pack(xs0, np.ones(nodes + 1), us0)
    lbxs = np.tile(lbx_state / S, (nodes + 1, 1))
    ubxs = np.tile(ubx_state / S, (nodes + 1, 1))
    lbxs[0] = ubxs[0] = start / S
    lbxs[-1] = ubxs[-1] = target / S
    tau_lo = np.full(nodes + 1, _TAU_BOUNDS[0])
    tau_hi = np.full(nodes + 1, _TAU_BOUNDS[1])
    lbx = _pack(lbxs, tau_lo, -np.ones((nodes, NU)))
    ubx = _pack(ubxs, tau_hi, np.ones((nodes, NU)))
    t0 = time.perf_counter()
    args = {"x0": w0, "lbx": lbx, "ubx": ubx, "lbg": 0.0, "ubg": 0.0, "p": par}
    if warm is not None:
        args["lam_g0"], args["lam_x0"] = warm["lam_g"], warm["lam_x"]
    sol = nlp(**args)
    wall = time.perf_counter() - t0
    st = nlp.stats()
    status = str(st.get("return_status", "unknown"))
    xs, tau, us = _unpack(sol["x"], nodes)
    T = float(np.mean(tau) * T_guess)
    x, u = xs * S, uc + ur * us
    gviol = float(np.max(np.abs(np.asarray(sol["g"]).ravel()))) if nodes else 0.0
    iters = int(st.get("iter_count", 0) or 0)
    ok = bool(st.get("success", False)) or status in _STATUS_OK
    ok = ok and np.all(np.isfinite(x)) and np.isfinite(T) and gviol < 1e-5
    return {
        "ok": ok,
        "status": status,
        "T": T,
        "t": np.linspace(0.0, T, nodes + 1),
        "x": x,
        "u": u,
        "iterations": iters,
        "wall_s": wall,
        "build_s": build_s,
        "violation": gviol,
        "nodes": nodes,
        "solver": solver,
        "cost": float(sol["f"]) * T_guess,
        "T_guess": T_guess,
        "lam_g": np.asarray(sol["lam_g"]).ravel(),
        "lam_x": np.asarray(sol["lam_x"]).ravel(),
    }


# -- the public entry point -----------------------------------------------------------------------
def solve_nlp(
    params,
    start,
    target,
    *,
    nodes=1000,
    scheme="heun",
    guess=None,
    starts=1,
    seed=0,
    state_lower=None,
    state_upper=None,
    energy_weight=0.0,
    solver="ipopt",
    max_iter=3000,
    verbose=False,
    coarse_nodes=None,
):
    """Time-optimal (or time + energy) rest-to-rest motion by the direct method.

    Parameters
    ----------
    params : VehicleParams
        Model parameters and the control box ``params.control_bounds``.
    start, target : array_like, shape (12,)
        Start and target states; the velocities (entries 6..11) must be zero (rest-to-rest).
    nodes : int, default 1000
        Number of intervals N of the grid (the control is constant on each).
    scheme : str, default "heun"
        Integration scheme per interval, one of ``SCHEMES`` ("heun" as in the paper, "rk4").
    guess : Plan or ControlSignal, optional
        Initial guess: sampled on the grid and simulated from `start` for the states (e.g. an STPP
        or pure-motion plan). Default: a smooth straight-line motion with holding controls.
    starts : int, default 1
        Number of starts: the guess and ``starts - 1`` seeded perturbations of it (random attitude
        bumps, time scale and control noise), each solved on a 100-interval grid; the best is
        refined on the full grid.
    seed : int, default 0
        Seed of the perturbations (the result is deterministic for a given seed).
    state_lower, state_upper : array_like, shape (12,), optional
        Box on the state along the motion (pool walls, surface, floor, attitude); +-inf allowed.
        Pitch is always kept within +-1.45 rad (Euler-angle singularity at pi/2).
    energy_weight : float, default 0.0
        w in T + w * integral of sum g_i^2 dt [s / (N^2 s)], thrusts from the min-norm allocation.
    solver : str, default "ipopt"
        One of ``SOLVERS``: "ipopt" (stage-wise derivatives, MUMPS), "ipopt-sx" (plain reference) or
        "fatrop" (Riccati-based; its CasADi build is slow for large N).
    max_iter : int, default 3000
        Iteration limit of each solve.
    verbose : bool, default False
        Print the solver's iteration log.
    coarse_nodes : int, optional
        Grid of the starts when it differs from `nodes` (their best solution, interpolated with its
        multipliers, warm-starts the solve on `nodes`). Default: 100 when ``nodes > 250`` or
        ``starts > 1``, else `nodes`. 0 solves every start directly on `nodes` (the plain method).

    Returns
    -------
    PlanResult
        With the grid (``t``, ``x``, ``u``), ``switchings``, ``switch_times``, ``singular_components``,
        ``scheme``, ``nodes``, ``solver``, ``start``, ``target``, ``details``; ``plan`` on success.
        ``success=False`` with the solver status and the constraint violation in `message` when
        the solve fails, or with status "infeasible_request" when the request is refused before
        solving (start or target outside the state box).

    Raises
    ------
    ValueError
        For malformed arguments (unknown scheme or solver, wrong shapes, moving start/target).
    """
    t_call = time.perf_counter()
    if scheme not in SCHEMES:
        raise ValueError(f"`scheme` must be one of {sorted(SCHEMES)}, got {scheme!r}")
    if solver not in SOLVERS:
        raise ValueError(f"`solver` must be one of {list(SOLVERS)}, got {solver!r}")
    if not isinstance(nodes, (int, np.integer)) or nodes < 4:
        raise ValueError(f"`nodes` must be an integer >= 4, got {nodes!r}")
    if not isinstance(starts, (int, np.integer)) or starts < 1:
        raise ValueError(f"`starts` must be an integer >= 1, got {starts!r}")
    if not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"`max_iter` must be an integer >= 1, got {max_iter!r}")
    if not (np.isfinite(energy_weight) and energy_weight >= 0):
        raise ValueError(f"`energy_weight` must be a finite number >= 0, got {energy_weight!r}")
    start, target = _rest_state(start, "start"), _rest_state(target, "target")
    lower, upper = _state_box(state_lower, state_upper)
    nodes, starts = int(nodes), int(starts)
    lo, hi = params.control_bounds

    refused = _outside_box(start, target, lower, upper)
    if refused:
        return _failure(
            "infeasible_request", refused, nodes, scheme, solver, start, target, t_call, [], starts
        )

    # base guess on the grid of the first solves
    if coarse_nodes is None:
        coarse = min(nodes, _COARSE_NODES) if (starts > 1 or nodes > _REFINE_ABOVE) else nodes
    elif isinstance(coarse_nodes, (int, np.integer)) and (coarse_nodes == 0 or 4 <= coarse_nodes <= nodes):
        coarse = int(coarse_nodes) or nodes
    else:
        raise ValueError(
            f"`coarse_nodes` must be 0 or an integer in [4, nodes = {nodes}], got {coarse_nodes!r}"
        )
    if guess is None:
        T0 = default_time_guess(params, start, target)
        x0, u0 = _straight_line_guess(params, start, target, coarse, T0)
    else:
        sig = _guess_signal(guess)
        T0, x0, u0 = _guess_from_signal(params, start, sig, coarse)
        u0 = np.clip(u0, lo, hi)
    rng = np.random.default_rng(seed)
    log, best = [], None
    for i in range(starts):
        xg, ug, Tg = (x0, u0, T0) if i == 0 else _perturbed(x0, u0, T0, rng, lo, hi)
        r = _solve_once(
            params,
            start,
            target,
            xg,
            ug,
            Tg,
            coarse,
            scheme,
            solver,
            lower,
            upper,
            float(energy_weight),
            max_iter,
            verbose,
            tol=_COARSE_TOL if coarse < nodes else _FINE_TOL,
        )
        log.append(_log_entry(r, i))
        if best is None or _better(r, best):
            best = r
    grid = coarse
    while best["ok"] and grid < nodes:
        grid = nodes if grid * _REFINE_FACTOR * 1.5 > nodes else int(grid * _REFINE_FACTOR)
        xg, ug = _resample(best["t"], best["x"], best["u"], grid)
        r = _solve_once(
            params,
            start,
            target,
            xg,
            ug,
            best["T"],
            grid,
            scheme,
            solver,
            lower,
            upper,
            float(energy_weight),
            max_iter,
            verbose,
            warm=_resample_multipliers(best, grid),
            tol=_FINE_TOL if grid == nodes else _COARSE_TOL,
        )
        log.append(_log_entry(r, "refine"))
        best = r
    if not best["ok"]:
        msg = (
            f"{solver} did not converge: status {best['status']} after {best['iterations']} iterations, "
            f"largest constraint violation {best['violation']:.3g} (scaled units)"
        )
        return _failure(best["status"], msg, nodes, scheme, solver, start, target, t_call, log, starts)
    return _finish(params, best, start, target, scheme, solver, float(energy_weight), t_call, log, starts)


def _better(r, best):
    """A converged solve beats a failed one; among converged ones the lower cost, else the lower violation."""
    if r["ok"] != best["ok"]:
        return r["ok"]
    return r["cost"] < best["cost"] - 1e-9 if r["ok"] else r["violation"] < best["violation"]


def _rest_state(v, name):
    try:
        a = np.asarray(v, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ValueError(
            f"`{name}` must be 12 numbers (b1 b2 b3 phi theta psi, then 6 zero velocities)"
        ) from None
    if a.shape != (NX,):
        raise ValueError(f"`{name}` must have 12 entries ({' '.join(STATE_NAMES)}), got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"`{name}` contains NaN or infinite values")
    if np.any(np.abs(a[6:]) > 1e-12):
        raise ValueError(
            f"`{name}`: the NLP plans rest-to-rest motions, the velocities (entries 7..12) "
            f"must be zero, got {a[6:].tolist()}"
        )
    if abs(a[4]) >= _PITCH_BOX:
        raise ValueError(
            f"`{name}`: pitch theta = {a[4]} rad is too close to the Euler-angle singularity "
            f"(|theta| must be < {_PITCH_BOX})"
        )
    return a


def _state_box(lower, upper):
    lo = np.full(NX, -np.inf) if lower is None else np.asarray(lower, dtype=float).ravel()
    hi = np.full(NX, np.inf) if upper is None else np.asarray(upper, dtype=float).ravel()
    for name, a in (("state_lower", lo), ("state_upper", hi)):
        if a.shape != (NX,):
            raise ValueError(f"`{name}` must have 12 entries ({' '.join(STATE_NAMES)}), got {a.size}")
        if np.any(np.isnan(a)):
            raise ValueError(f"`{name}` contains NaN (use +-inf for no bound)")
    if np.any(lo > hi):
        k = int(np.argmax(lo > hi))
        raise ValueError(
            f"state box: lower bound of {STATE_NAMES[k]} ({lo[k]}) exceeds its upper bound ({hi[k]})"
        )
    lo, hi = lo.copy(), hi.copy()
    lo[4], hi[4] = max(lo[4], -_PITCH_BOX), min(hi[4], _PITCH_BOX)
    return lo, hi


def _outside_box(start, target, lower, upper):
    for name, v in (("start", start), ("target", target)):
        bad = np.flatnonzero((v < lower) | (v > upper))
        if bad.size:
            k = int(bad[0])
            return (
                f"the {name} has {STATE_NAMES[k]} = {v[k]:g}, outside the state box "
                f"[{lower[k]:g}, {upper[k]:g}]: no motion inside the box can reach it"
            )
    return ""


def _guess_signal(guess):
    if isinstance(guess, ControlSignal):
        return guess
    if hasattr(guess, "control_signal"):
        return guess.control_signal()
    raise ValueError(f"`guess` must be a Plan or a ControlSignal, got {type(guess).__name__}")


def _log_entry(r, which):
    it = max(r["iterations"], 1)
    return {
        "grid": r["nodes"],
        "start": which,
        "status": r["status"],
        "iterations": r["iterations"],
        "solve_s": round(r["wall_s"], 3),
        "build_s": round(r["build_s"], 3),
        "s_per_iter": round(r["wall_s"] / it, 4),
        "T_s": r["T"],
        "violation": r["violation"],
        "ok": bool(r["ok"]),
    }


def _failure(status, message, nodes, scheme, solver, start, target, t_call, log, starts):
    nan = float("nan")
    return PlanResult(
        success=False,
        status=str(status),
        message=message,
        final_time_s=nan,
        t=np.zeros(0),
        x=np.zeros((0, NX)),
        u=np.zeros((0, NU)),
        switchings=0,
        switch_times=np.zeros(0),
        singular_components=(),
        iterations=int(sum(e["iterations"] for e in log)),
        wall_s=time.perf_counter() - t_call,
        scheme=scheme,
        nodes=nodes,
        solver=solver,
        energy=nan,
        start=start,
        target=target,
        details={"solves": log, "starts": starts},
    )


def _finish(params, r, start, target, scheme, solver, energy_weight, t_call, log, starts):
    lo, hi = params.control_bounds
    t, x, u = r["t"], r["x"], np.clip(r["u"], lo, hi)
    rep = count_switchings(t, u, lo, hi)
    W = thrust_effort_matrix(params)
    energy = float(np.sum(np.diff(t) * np.einsum("ki,ij,kj->k", u, W, u)))
    sim = simulate(sampled_control(t, np.vstack([u, u[-1:]])), params, x0=start, t_eval=[0.0, t[-1]])
    err = np.abs(sim.x_final - target) if sim.success else np.full(NX, np.inf)
    check = {
        "final_state_error": float(np.max(err)),
        "integrator": "DOP853",
        "final_state_error_by_state": {n: float(e) for n, e in zip(STATE_NAMES, err)},
    }
    msg = (
        f"{solver} {r['status']}: T = {r['T']:.4f} s on {r['nodes']} intervals ({scheme}), "
        f"{rep.count} switchings, DOP853 final-state error {check['final_state_error']:.2e}"
    )
    res = PlanResult(
        success=True,
        status=r["status"],
        message=msg,
        final_time_s=r["T"],
        t=t,
        x=x,
        u=u,
        switchings=rep.count,
        switch_times=rep.times,
        singular_components=rep.singular_components,
        iterations=int(sum(e["iterations"] for e in log)),
        wall_s=time.perf_counter() - t_call,
        scheme=scheme,
        nodes=r["nodes"],
        solver=solver,
        energy=energy,
        start=start,
        target=target,
        check=check,
        details={
            "solves": log,
            "starts": starts,
            "energy_weight": energy_weight,
            "switching_thresholds": rep.thresholds,
        },
    )
    return dataclasses.replace(res, plan=_to_plan(res, params))
