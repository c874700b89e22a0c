"""One entry point for every planning method: ``solve_plan(method, ...)`` (the CLI and the benchmarks call it).

The standard call::

    res = solve_plan("stpp", params, start, target, switches=4, ramp_s=0.9, starts=8)
    if res.success:
        write_plan(res.plan, "plan.json")

Methods (``METHODS``): "stpp" (planning.stpp.solve_stpp), "pure" (planning.pure.solve_pure), "nlp"
(planning.nlp.solve_nlp, the time-optimal direct method). Every request is checked first by
planning.constraints.check_request, so infeasible requests are refused before any solve, with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from odin_id.planning.constraints import check_request

__all__ = ["solve_plan", "PlanResult", "METHODS"]


@dataclass(frozen=True)
class PlanResult:
    """Outcome of :func:`solve_plan`: ``success``, ``status``, ``message``, ``plan`` (None on failure),
    ``final_time_s``, ``wall_s``, ``energy`` [N^2 s], and ``raw`` (the method's own result object)."""

    success: bool
    status: str
    message: str
    plan: object = None
    final_time_s: float = float("nan")
    wall_s: float = 0.0
    energy: float = float("nan")
    raw: object = field(default=None, repr=False)


def _stpp(
    params,
    start,
    target,
    *,
    switches=4,
    ramp_s=0.9,
    starts=8,
    seed=0,
    state_lower=None,
    state_upper=None,
    energy_weight=0.0,
    guess=None,
    progress=False,
    max_iter=None,
    workers=None,
    **_,
):
    from odin_id.planning.stpp import solve_stpp

    opts = {"max_iter": int(max_iter)} if max_iter is not None else None
    r = solve_stpp(
        params,
        start,
        target,
        switches=switches,
        ramp_s=ramp_s,
        starts=starts,
        seed=seed,
        state_lower=state_lower,
        state_upper=state_upper,
        energy_weight=energy_weight,
        guess=guess,
        progress=progress,
        ipopt_options=opts,
        workers=workers,
    )
    return PlanResult(
        r.success, r.status, r.message, r.plan if r.success else None, r.final_time_s, r.wall_s, r.energy, r
    )


def _pure(params, start, target, *, ramp_s=0.9, state_lower=None, state_upper=None, **_):
    from odin_id.planning.pure import solve_pure

    r = solve_pure(params, start, target, ramp_s=ramp_s, state_lower=state_lower, state_upper=state_upper)
    return PlanResult(
        r.success,
        r.status,
        r.message,
        r.plan if r.success else None,
        r.final_time_s,
        r.wall_s,
        float("nan"),
        r,
    )


def _nlp(
    params,
    start,
    target,
    *,
    nodes=1000,
    scheme="heun",
    starts=1,
    seed=0,
    state_lower=None,
    state_upper=None,
    energy_weight=0.0,
    guess=None,
    max_iter=None,
    **_,
):
    from odin_id.planning.nlp import solve_nlp

    kw = {"max_iter": int(max_iter)} if max_iter is not None else {}
    r = solve_nlp(
        params,
        start,
        target,
        nodes=nodes,
        scheme=scheme,
        guess=guess,
        starts=starts,
        seed=seed,
        state_lower=state_lower,
        state_upper=state_upper,
        energy_weight=energy_weight,
        **kw,
    )
    plan = r.to_plan(params) if r.success else None
    return PlanResult(r.success, r.status, r.message, plan, r.final_time_s, r.wall_s, r.energy, r)


METHODS = {"stpp": _stpp, "pure": _pure, "nlp": _nlp}


def solve_plan(method, params, start, target, **options):
    """Plan from `start` to `target` with `method` (one of ``METHODS``).

    Parameters
    ----------
    method : str
        "stpp", "pure" or "nlp".
    params : VehicleParams
    start, target : array_like, shape (12,)
    **options
        Passed to the method: switches, ramp_s, starts, seed, nodes, scheme, state_lower, state_upper,
        energy_weight, guess, progress, max_iter (IPOPT iteration limit), workers (STPP: processes
        solving the starts). Options a method does not use
        are ignored.

    Returns
    -------
    PlanResult

    Raises
    ------
    InfeasibleRequest
        Before any solve (planning.constraints.check_request).
    ValueError
        For an unknown method (the message lists the valid ones).
    """
    if method not in METHODS:
        raise ValueError(f"unknown planning method {method!r}; choose one of {', '.join(METHODS)}")
    start, target = check_request(
        params, start, target, options.get("state_lower"), options.get("state_upper")
    )
    return METHODS[method](params, np.asarray(start, float), np.asarray(target, float), **options)
