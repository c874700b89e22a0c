"""The one result type of every planning method (solve_plan, solve_stpp, solve_nlp, solve_pure).

The standard use::

    res = solve_plan("stpp", params, start, target, switches=2)
    if res.success:
        write_plan(res.plan, "plan.json")
    res.final_time_s, res.wall_s, res.energy, res.check["final_state_error"]

The first fields are common to every method; the later ones are filled by the methods that have them
(their defaults otherwise): STPP's multi-start record, the pure motions, the direct method's grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["PlanResult"]


@dataclass(frozen=True)
class PlanResult:
    """Outcome of a planning method.

    Attributes
    ----------
    success : bool
        A plan was found and passed its DOP853 check (pure motions: the durations converged).
    status : str
        The solver's status ("Solve_Succeeded", "Maximum_Iterations_Exceeded", ...), or the method's
        ("solved", "approximate", "inaccurate", "no_convergence", "infeasible_request").
    message : str
    final_time_s : float
        Duration of the plan [s] (nan without one).
    plan : Plan or None
        The plan (``solve_plan`` gives None on failure; ``solve_stpp`` keeps an inaccurate one).
    wall_s : float
        Wall time of the whole call [s].
    energy : float
        Integral of the sum of squared thrusts [N^2 s] (min-norm allocation); nan for pure motions.
    check : dict
        DOP853 re-simulation: ``final_state_error`` (max abs over the 12 states), its components,
        the integrator.
    iterations : int
        Solver iterations over every start and refinement (STPP, NLP).
    starts : int
        STPP: starts solved.
    best_start : int
        STPP: index of the start that gave the plan (-1 if none converged).
    start_times_s : tuple of float
        STPP: final time reached by each start (nan where IPOPT did not converge).
    start_status : tuple of str
        STPP: IPOPT status of each start.
    start_plans : tuple of Plan or None
        STPP: each start's local optimum on the multi-start mesh, unpolished (None where the start did
        not converge); the distinct ones are the other local optima (odin_id.planning.robustness).
    infeasibility : float
        STPP: constraint violation of the best start [m, rad, m/s, rad/s].
    motions : tuple
        Pure motions: (axis, displacement, accelerate s, decelerate s) per motion.
    t : ndarray, shape (N + 1,), or None
        NLP: grid times [s].
    x : ndarray, shape (N + 1, 12), or None
        NLP: states at the grid times.
    u : ndarray, shape (N, 6), or None
        NLP: control on each interval [t[k], t[k+1]) [N, N m].
    switchings : int
        NLP: switchings of the sampled control (``odin_id.planning.switching.count_switchings``).
    switch_times : ndarray or None
        NLP: [s].
    singular_components : tuple of str
        NLP.
    scheme, nodes, solver : str, int, str
        NLP: integration scheme, grid intervals, NLP solver.
    start, target : ndarray, shape (12,), or None
        NLP: the request.
    details : dict
        NLP: per-solve log (grid, start index, iterations, time per iteration, status, T).
    """

    success: bool
    status: str
    message: str
    final_time_s: float = math.nan
    plan: object = None
    wall_s: float = 0.0
    energy: float = math.nan
    check: dict = field(default_factory=dict)
    iterations: int = 0
    # STPP's multi-start
    starts: int = 0
    best_start: int = -1
    start_times_s: tuple = ()
    start_status: tuple = ()
    infeasibility: float = math.nan
    start_plans: tuple = ()
    # pure motions
    motions: tuple = ()
    # the direct method's grid
    t: np.ndarray = None
    x: np.ndarray = None
    u: np.ndarray = None
    switchings: int = 0
    switch_times: np.ndarray = None
    singular_components: tuple = ()
    scheme: str = ""
    nodes: int = 0
    solver: str = ""
    start: np.ndarray = None
    target: np.ndarray = None
    details: dict = field(default_factory=dict)
