"""One entry point for every planning method: ``solve_plan(method, ...)`` (the CLI and the benchmarks call it).

The standard call::

    res = solve_plan("stpp", params, start, target, switches=4, ramp_s=0.9, starts=8)
    if res.success:
        write_plan(res.plan, "plan.json")

Methods (``METHODS``): "stpp" (odin_id.planning.stpp.solve_stpp), "pure" (odin_id.planning.pure.solve_pure),
"nlp" (odin_id.planning.nlp.solve_nlp, the time-optimal direct method). Every request is checked first by
odin_id.planning.constraints.check_request, so infeasible requests are refused before any solve, with the
reason.
"""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np

from odin_id.planning.constraints import check_request

__all__ = ["solve_plan", "METHODS", "METHOD_OPTIONS"]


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
):
    from odin_id.planning.stpp import solve_stpp  # deferred (CasADi): METHOD_OPTIONS reads only signatures

    opts = {"max_iter": int(max_iter)} if max_iter is not None else None
    return solve_stpp(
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


def _pure(params, start, target, *, ramp_s=0.9, state_lower=None, state_upper=None):
    from odin_id.planning.pure import solve_pure  # deferred: see _stpp

    return solve_pure(params, start, target, ramp_s=ramp_s, state_lower=state_lower, state_upper=state_upper)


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
):
    from odin_id.planning.nlp import solve_nlp  # deferred: see _stpp

    kw = {"max_iter": int(max_iter)} if max_iter is not None else {}
    return solve_nlp(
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


METHODS = {"stpp": _stpp, "pure": _pure, "nlp": _nlp}
METHOD_OPTIONS = {
    name: tuple(p for p in inspect.signature(f).parameters if p not in ("params", "start", "target"))
    for name, f in METHODS.items()
}
"""The options each method takes (keyword arguments of :func:`solve_plan`)."""


def solve_plan(method, params, start, target, **options):
    """Plan from `start` to `target` with `method` (one of ``METHODS``).

    Parameters
    ----------
    method : str
        "stpp", "pure" or "nlp".
    params : VehicleParams
    start, target : array_like, shape (12,)
    **options
        Passed to the method; each is taken by the methods in brackets, and ignored by the others (so
        one set of options serves every method): switches [stpp], ramp_s [stpp, pure], starts [stpp,
        nlp], seed [stpp, nlp], nodes [nlp], scheme [nlp], state_lower, state_upper [all],
        energy_weight [stpp, nlp], guess [stpp, nlp], progress [stpp], max_iter (IPOPT iteration
        limit) [stpp, nlp], workers (processes solving the starts) [stpp]. ``METHOD_OPTIONS`` lists
        them by method.

    Returns
    -------
    PlanResult
        ``plan`` is None unless ``success``.

    Raises
    ------
    InfeasibleRequest
        Before any solve (odin_id.planning.constraints.check_request).
    ValueError
        For an unknown method (the message lists the valid ones).
    TypeError
        For an option no method takes (a misspelt name: the message names it and lists the options).
    """
    if method not in METHODS:
        raise ValueError(f"unknown planning method {method!r}; choose one of {', '.join(METHODS)}")
    known = {o for opts in METHOD_OPTIONS.values() for o in opts}
    unknown = sorted(set(options) - known)
    if unknown:
        raise TypeError(
            f"solve_plan() got an unknown option {unknown[0]!r}: no planning method takes it "
            f"(options: {', '.join(sorted(known))})"
        )
    options = {k: v for k, v in options.items() if k in METHOD_OPTIONS[method]}
    start, target = check_request(
        params, start, target, options.get("state_lower"), options.get("state_upper")
    )
    res = METHODS[method](params, np.asarray(start, float), np.asarray(target, float), **options)
    return res if res.success or res.plan is None else dataclasses.replace(res, plan=None)
