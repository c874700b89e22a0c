"""Planning for ODIN: time-optimal plans and what makes them executable in a pool.

Modules (import the one you need; this package imports nothing heavy by itself):

- ``planning.plan``        plan.json (odin-plan/1): Plan, Arc, read_plan, write_plan
- ``planning.methods``     solve_plan(method, ...): one entry point for "stpp", "nlp", "pure"
- ``planning.stpp``        STPP_p: p switchings of piecewise-constant controls, ramps in the dynamics
- ``planning.nlp``         the time-optimal direct method (free final time)
- ``planning.pure``        concatenated pure motions (the paper's baseline)
- ``planning.constraints`` pool/attitude boxes, holding controls, refusal of infeasible requests
- ``planning.schedule``    the 33 Hz on-board schedule (six DOF controls, thrusts, voltages)
- ``planning.energy``      the time/energy front over the energy weight
- ``planning.bench``       Table 1 of the paper side by side, STPP speed

See docs/planning.md.
"""
