"""STPP_p against the published and independently measured figures (docs/model.md), plus solver behaviour.

References: an independent 8-start STPP_4 without ramps reaches 27.18 s for (6, 4, 1, 0, 0, 0) (the paper
28.02 s); STPP_1 with 0.9 s ramps 42.55 s (paper, pool runs).
"""

import json

import numpy as np
import pytest

from odin_id.controls import arcs_control
from odin_id.planning.plan import plan_from_dict, plan_to_json
from odin_id.planning.stpp import _arcs_from_guess, _start_guesses, solve_stpp
from odin_id.simulation import simulate

TARGET = np.array([6, 4, 1, 0, 0, 0] + [0] * 6, float)


def _within_1mm(plan, params, method="DOP853"):
    x = simulate(
        plan.control_signal(), params, x0=plan.start, t_eval=[0, plan.final_time_s], method=method
    ).x_final
    e = np.abs(x - plan.target)
    assert e[:3].max() < 1e-3 and e[3:6].max() < 1e-3 and e[6:9].max() < 1e-3 and e[9:].max() < 1e-3, e
    return e


def test_stpp4_no_ramps_reaches_independent_optimum(table2):
    res = solve_stpp(table2, np.zeros(12), TARGET, switches=4, ramp_s=0.0, starts=1)
    assert res.success, res.message
    print(res.message)
    assert res.final_time_s <= 27.3  # independent 8-start STPP_4: 27.18 s; paper 28.02 s
    assert len(res.plan.arcs) == 5 and res.plan.switches == 4
    _within_1mm(res.plan, table2, "cvodes")  # a second, independent integrator
    assert res.plan.check["final_state_error"] < 1e-3 and res.plan.check["integrator"] == "DOP853"


def test_stpp1_with_ramps_matches_pool_run(table2):
    res = solve_stpp(table2, np.zeros(12), TARGET, switches=1, ramp_s=0.9, starts=1)
    assert res.success, res.message
    assert res.final_time_s == pytest.approx(42.55, rel=0.01)
    assert all(a.duration_s >= 0.9 for a in res.plan.arcs)
    # the ramps are in the executed signal: the DOP853 run of arcs_control reaches the target
    _within_1mm(res.plan, table2)
    d = json.loads(plan_to_json(res.plan))
    assert plan_from_dict(d).final_time_s == pytest.approx(res.final_time_s)


def test_deterministic_under_seed_and_starts_differ(table2):
    tgt = [1.0, 0.5, 0.3, 0, 0, 0] + [0] * 6
    a = solve_stpp(table2, np.zeros(12), tgt, switches=2, ramp_s=0.9, starts=2, seed=3)
    b = solve_stpp(table2, np.zeros(12), tgt, switches=2, ramp_s=0.9, starts=2, seed=3)
    assert a.success and b.success
    assert [x.duration_s for x in a.plan.arcs] == [x.duration_s for x in b.plan.arcs]
    assert [x.control for x in a.plan.arcs] == [x.control for x in b.plan.arcs]
    g1 = _start_guesses(table2, np.zeros(12), np.array(tgt), 3, 0.9, 3, seed=3)
    g2 = _start_guesses(table2, np.zeros(12), np.array(tgt), 3, 0.9, 3, seed=4)
    assert np.array_equal(
        g1[1][1], _start_guesses(table2, np.zeros(12), np.array(tgt), 3, 0.9, 3, seed=3)[1][1]
    )
    assert not np.array_equal(g1[1][1], g2[1][1])


def test_solver_failure_gives_no_plan(table2):
    res = solve_stpp(
        table2,
        np.zeros(12),
        [1, 1, 0.5, 0, 0, 0] + [0] * 6,
        switches=2,
        starts=1,
        ipopt_options={"max_iter": 1},
    )
    assert not res.success and res.plan is None
    assert "Maximum_Iterations_Exceeded" in res.message and "infeasibility" in res.message


def test_guess_reduced_to_arcs_recovers_piecewise_constant_plan():
    durations = [5.0, 2.0, 3.0]
    controls = np.array([[8, 8, 25, 0, 0, 1], [-8, 8, -5, 1, 0, 0], [-8, -8, 5, 0, -1, -1]], float)
    sig = arcs_control(durations, controls, 0.0)
    d, c = _arcs_from_guess(sig, 3, 0.0)
    np.testing.assert_allclose(d, durations, atol=10.0 / 400)  # one sample of the 400-sample fit
    np.testing.assert_allclose(c, controls, atol=0.5)


@pytest.mark.slow
def test_energy_weight_trades_time_for_effort(table2):
    tgt = [1.0, 0.0, 0.0, 0, 0, 0] + [0] * 6
    fast = solve_stpp(table2, np.zeros(12), tgt, switches=1, ramp_s=0.0, starts=1)
    eco = solve_stpp(table2, np.zeros(12), tgt, switches=1, ramp_s=0.0, starts=1, energy_weight=0.05)
    assert fast.success and eco.success
    assert eco.final_time_s > fast.final_time_s + 1.0 and eco.energy < 0.8 * fast.energy
    # the reported effort is the integral of the sum of squared allocated thrusts (exact inside the bounds)
    from odin_id.thrusters import allocate

    t = np.linspace(0, fast.final_time_s, 4001)
    g = allocate(fast.plan.control_signal()(t[:-1] + 0.5 * np.diff(t)), table2)
    assert fast.energy == pytest.approx(((g**2).sum(axis=1) * np.diff(t)).sum(), rel=1e-3)


def test_pool_box_keeps_the_trajectory_inside(table2):
    from odin_id.planning.constraints import PoolBox, state_bounds

    tgt = np.array([2.0, 1.0, 0.0, 0, 0, 0] + [0] * 6)
    free = solve_stpp(table2, np.zeros(12), tgt, switches=2, ramp_s=0.0, starts=1)
    x = simulate(free.plan.control_signal(), table2, x0=free.plan.start).x
    assert free.success and (x[:, 2].min() < -0.02 or x[:, 2].max() > 0.02)  # the free motion leaves z = 0
    lo, hi = state_bounds(PoolBox((-1, -1, -0.01), (3, 2, 0.01)))
    boxed = solve_stpp(
        table2, np.zeros(12), tgt, switches=2, ramp_s=0.0, starts=1, state_lower=lo, state_upper=hi
    )
    assert boxed.success, boxed.message
    xb = simulate(boxed.plan.control_signal(), table2, x0=boxed.plan.start).x
    assert np.all(xb[:, 2] > -0.0105) and np.all(xb[:, 2] < 0.0105)
    assert boxed.final_time_s >= free.final_time_s - 1e-6


def test_results_do_not_depend_on_worker_processes(table2):
    tgt = [1.0, 0.5, 0.3, 0, 0, 0] + [0] * 6
    a = solve_stpp(table2, np.zeros(12), tgt, switches=2, ramp_s=0.9, starts=3, seed=1, workers=1)
    b = solve_stpp(table2, np.zeros(12), tgt, switches=2, ramp_s=0.9, starts=3, seed=1, workers=2)
    assert a.success and b.success
    assert b.plan.solver["workers"] == 2 and a.plan.solver["workers"] == 1
    assert np.array_equal(np.array(a.start_times_s), np.array(b.start_times_s), equal_nan=True)
    assert [x.duration_s for x in a.plan.arcs] == [x.duration_s for x in b.plan.arcs]
    assert [x.control for x in a.plan.arcs] == [x.control for x in b.plan.arcs]
    with pytest.raises(ValueError, match="workers"):
        solve_stpp(table2, np.zeros(12), tgt, switches=2, starts=2, workers=0)


@pytest.mark.parametrize("ramp", [0.0, 0.9])
def test_assembled_constraint_jacobian_matches_finite_differences(table2, rng, ramp):
    # the Jacobian handed to IPOPT is assembled from compiled per-segment Jacobians through the map from the
    # decision vector to the segment inputs; central differences of the constraints (on CasADi's VM) check it
    from odin_id.planning.constraints import PoolBox, state_bounds
    from odin_id.planning.stpp import _Transcription

    lo, hi = state_bounds(PoolBox((-5, -5, -1), (5, 5, 3)))
    tr = _Transcription(table2, 3, ramp, (2, 2), lo, hi, 0.0, None)
    w = np.concatenate(
        [rng.uniform(0.1, 0.5, 3), rng.uniform(-0.9, 0.9, 18), rng.uniform(-0.2, 0.2, tr.lay.size - 21)]
    )
    g, J = (np.asarray(_dense(v)) for v in tr.jac_g(w, []))
    g_ref = np.asarray(tr.g_reference(w)).ravel()
    np.testing.assert_allclose(g.ravel(), g_ref, rtol=1e-12, atol=1e-12)
    assert J.shape == (g_ref.size, tr.lay.size) and g_ref.size > 12 * (
        tr.lay.n_nodes - 1
    )  # inner-state rows too
    h = 1e-6
    fd = np.empty_like(J)
    for i in range(w.size):
        e = np.zeros_like(w)
        e[i] = h
        fd[:, i] = (np.asarray(tr.g_reference(w + e)).ravel() - np.asarray(tr.g_reference(w - e)).ravel()) / (
            2 * h
        )
    np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-6 * max(1.0, np.abs(fd).max()))


def _dense(v):
    import casadi as ca

    return ca.DM(v).full()
