"""Planning for ODIN: time-optimal plans and what makes them executable in a pool.

The public names are importable from the package (``from odin_id.planning import solve_plan``); each is
imported from its module on first use, so importing the package loads nothing heavy. Modules:

- ``odin_id.planning.plan``        plan.json (odin-plan/1): Plan, Arc, read_plan, write_plan
- ``odin_id.planning.methods``     solve_plan(method, ...): one entry point for "stpp", "nlp", "pure"
- ``odin_id.planning.stpp``        STPP_p: p switchings of piecewise-constant controls, ramps in the dynamics
- ``odin_id.planning.nlp``         the time-optimal direct method (free final time)
- ``odin_id.planning.pure``        concatenated pure motions (the paper's baseline)
- ``odin_id.planning.constraints`` pool/attitude boxes, holding controls, refusal of infeasible requests
- ``odin_id.planning.schedule``    the 33 Hz on-board schedule (six DOF controls, thrusts, voltages)
- ``odin_id.planning.energy``      the time/energy front over the energy weight
- ``odin_id.planning.bench``       Table 1 of the paper side by side, STPP speed

See docs/planning.md.
"""

from odin_id._exports import lazy_exports

_NAMES = {
    "solve_plan": "methods",
    "METHODS": "methods",
    "METHOD_OPTIONS": "methods",
    "PlanResult": "result",
    "Plan": "plan",
    "Arc": "plan",
    "read_plan": "plan",
    "write_plan": "plan",
    "PLAN_FORMAT": "plan",
    "solve_stpp": "stpp",
    "solve_nlp": "nlp",
    "solve_pure": "pure",
    "PoolBox": "constraints",
    "InfeasibleRequest": "constraints",
    "check_request": "constraints",
    "holding_control": "constraints",
    "state_bounds": "constraints",
    "plan_schedule": "schedule",
    "schedule_signal": "schedule",
    "schedule_roundtrip": "schedule",
    "LOOP_PERIOD_S": "schedule",
    "pareto_front": "energy",
    "front_figure": "energy",
    "count_switchings": "switching",
    "table1": "bench",
    "format_table1": "bench",
}
__getattr__, __dir__, __all__ = lazy_exports(__name__, _NAMES)
