"""The time-optimal direct method against independent references (small grids, short motions).

References: the 1-D bang-bang surge time 42.09 s for 6 m (docs/model.md, an independent 1-D
integration); feasible pure-motion plans built here by shooting with the DOP853 simulator; the
DOP853 re-simulation of the NLP's own controls; Heun against RK4 as the grid is refined.
"""

import numpy as np
import pytest
from conftest import holding_control
from scipy.optimize import fsolve

from odin_id.controls import arcs_control
from odin_id.planning.nlp import SCHEMES, SOLVERS, _to_plan, solve_nlp
from odin_id.planning.plan import Plan, read_plan, write_plan
from odin_id.simulation import simulate

SHORT = np.r_[1.5, 1.0, 0.5, np.zeros(9)]  # a short 3-D motion: quick to solve
ZERO = np.zeros(12)


@pytest.fixture(scope="module")
def short_heun(table2):
    return {n: solve_nlp(table2, ZERO, SHORT, nodes=n) for n in (40, 80)}


def _surge_plan(params, distance):
    """Feasible two-arc pure surge plan (full thrust, then full reverse) found by shooting."""
    hold = holding_control(params)
    acc, dec = hold.copy(), hold.copy()
    acc[0], dec[0] = 8.0, -8.0

    def residual(d):
        d = np.abs(d) + 1e-3
        x = simulate(arcs_control(d, [acc, dec]), params, t_eval=[0.0, d.sum()], rtol=1e-11).x_final
        return [x[0] - distance, 10 * x[6]]

    raw = fsolve(residual, [14.0, 3.0], xtol=1e-12)
    assert np.max(np.abs(residual(raw))) < 1e-8
    d = np.abs(raw) + 1e-3
    from odin_id.planning.plan import Arc

    return Plan(
        method="pure",
        start=tuple(ZERO),
        target=tuple(np.r_[distance, np.zeros(11)]),
        arcs=(Arc(float(d[0]), tuple(acc)), Arc(float(d[1]), tuple(dec))),
    )


def test_pure_surge_matches_the_1d_bang_bang_reference(table2):
    # every control but the surge force pinned (to within 1e-6) at the one that holds ODIN level:
    # the motion is the 1-D surge problem, whose optimum is full thrust then full reverse, 42.09 s
    # for 6 m (independent 1-D integration). Heun's error in T is O(h^2): measured 0.08 s at N = 50
    # and 0.03 s at N = 80 (ratio 2.6 = (80/50)^2), so 0.3 % at N = 80 and a shrinking error.
    hold = holding_control(table2)
    lo, hi = hold - 1e-6, hold + 1e-6
    lo[0], hi[0] = -8.0, 8.0
    surge_only = table2.replace(control_min=tuple(lo), control_max=tuple(hi))
    target = np.r_[6.0, np.zeros(11)]
    coarse = solve_nlp(surge_only, ZERO, target, nodes=50)
    res = solve_nlp(surge_only, ZERO, target, nodes=80)
    assert res.success and coarse.success, res.message
    assert res.final_time_s == pytest.approx(42.09, rel=0.003)
    assert abs(res.final_time_s - 42.09) < abs(coarse.final_time_s - 42.09)
    k = res.t[:-1] < 0.85 * res.final_time_s
    assert np.all(res.u[k, 0] > 8.0 - 1e-4)  # bang-bang surge: full thrust, then reverse
    assert np.all(res.u[res.t[:-1] > 0.95 * res.final_time_s, 0] < -8.0 + 1e-4)
    assert res.switchings == 1


@pytest.mark.slow
def test_never_worse_than_a_feasible_guess(table2):
    plan = _surge_plan(table2, 2.0)
    res = solve_nlp(table2, ZERO, np.asarray(plan.target), nodes=60, guess=plan)
    assert res.success, res.message
    assert res.final_time_s <= plan.final_time_s
    # with the attitude free the optimum turns the hull to add the sway thrusters: much faster
    assert res.final_time_s < 0.9 * plan.final_time_s
    res_sig = solve_nlp(table2, ZERO, np.asarray(plan.target), nodes=60, guess=plan.control_signal())
    assert res_sig.final_time_s == pytest.approx(res.final_time_s, rel=1e-6)


@pytest.mark.slow
def test_bounds_and_resimulation(table2, short_heun):
    lo, hi = table2.control_bounds
    errors = {}
    for n, res in short_heun.items():
        assert res.success, res.message
        assert res.u.shape == (n, 6) and res.x.shape == (n + 1, 12) and res.t.shape == (n + 1,)
        assert np.all(res.u >= lo - 1e-9) and np.all(res.u <= hi + 1e-9)
        np.testing.assert_allclose(res.x[0], ZERO, atol=1e-9)
        np.testing.assert_allclose(res.x[-1], SHORT, atol=1e-7)
        assert res.check["integrator"] == "DOP853"
        errors[n] = res.check["final_state_error"]
    # the DOP853 re-simulation of the sampled controls ends near the target, with Heun's O(h^2)
    # global error: doubling N divides it by about 4 (at least 2.5 asked)
    assert errors[80] < 0.02
    assert errors[80] < errors[40] / 2.5


@pytest.mark.slow
def test_heun_and_rk4_agree_as_the_grid_is_refined(table2, short_heun):
    gaps = []
    for n in (40, 80):
        rk4 = solve_nlp(table2, ZERO, SHORT, nodes=n, scheme="rk4")
        assert rk4.success, rk4.message
        gaps.append(abs(short_heun[n].final_time_s - rk4.final_time_s))
        # RK4 is 4th order: its own re-simulation error is far below Heun's
        assert rk4.check["final_state_error"] < short_heun[n].check["final_state_error"] / 5
    assert gaps[1] < gaps[0] / 2
    assert gaps[1] / short_heun[80].final_time_s < 2e-3


def test_infeasible_request_is_refused(table2):
    upper = np.full(12, np.inf)
    upper[0] = 1.0  # a pool wall before the target at b1 = 1.5
    res = solve_nlp(table2, ZERO, SHORT, nodes=40, state_upper=upper)
    assert not res.success
    assert res.status == "infeasible_request"
    assert "b1" in res.message and "outside the state box" in res.message
    assert res.plan is None
    with pytest.raises(RuntimeError, match="no plan"):
        _to_plan(res, table2)


def test_solver_failure_is_reported(table2):
    res = solve_nlp(table2, ZERO, SHORT, nodes=40, max_iter=3)
    assert not res.success
    assert res.status == "Maximum_Iterations_Exceeded"
    assert "constraint violation" in res.message
    assert res.plan is None
    with pytest.raises(RuntimeError, match="failed"):
        _to_plan(res, table2)


@pytest.mark.slow
def test_multistart_is_deterministic_under_a_seed(table2):
    a = solve_nlp(table2, ZERO, SHORT, nodes=40, starts=3, seed=7)
    b = solve_nlp(table2, ZERO, SHORT, nodes=40, starts=3, seed=7)
    assert a.success and b.success
    assert a.final_time_s == b.final_time_s
    np.testing.assert_array_equal(a.u, b.u)
    assert [e["T_s"] for e in a.details["solves"]] == [e["T_s"] for e in b.details["solves"]]
    single = solve_nlp(table2, ZERO, SHORT, nodes=40)
    assert a.final_time_s <= single.final_time_s + 1e-9  # the first start is the single-start guess


@pytest.mark.slow
def test_plan_round_trip_and_energy_trade_off(table2, short_heun, tmp_path):
    res = short_heun[40]
    plan = res.plan
    assert plan == _to_plan(res, table2)
    assert plan.method == "nlp" and plan.arcs == () and plan.switches == res.switchings
    assert plan.final_time_s == pytest.approx(res.final_time_s)
    assert plan.params["sha256"] == table2.sha256
    write_plan(plan, tmp_path / "plan.json")
    back = read_plan(tmp_path / "plan.json")
    x_end = simulate(back.control_signal(), table2).x_final
    assert np.max(np.abs(x_end - SHORT)) == pytest.approx(res.check["final_state_error"], rel=1e-6, abs=1e-9)
    # an energy weight trades time for effort
    eco = solve_nlp(table2, ZERO, SHORT, nodes=40, energy_weight=2e-3)
    assert eco.success, eco.message
    assert eco.energy < 0.8 * res.energy and eco.final_time_s > res.final_time_s


def test_bad_arguments_name_the_options(table2):
    with pytest.raises(ValueError, match="heun"):
        solve_nlp(table2, ZERO, SHORT, scheme="euler")
    with pytest.raises(ValueError, match="fatrop"):
        solve_nlp(table2, ZERO, SHORT, solver="snopt")
    with pytest.raises(ValueError, match="rest-to-rest"):
        solve_nlp(table2, ZERO, np.r_[SHORT[:6], 0.1, np.zeros(5)])
    assert set(SCHEMES) >= {"heun", "rk4"} and "ipopt" in SOLVERS


@pytest.mark.slow
def test_stagewise_derivatives_match_casadi_ad(table2):
    # "ipopt" assembles the Jacobian and Hessian from per-stage derivatives; "ipopt-sx" lets CasADi
    # differentiate the whole NLP: the same iterates, so the same solution
    a = solve_nlp(table2, ZERO, SHORT, nodes=30, solver="ipopt")
    b = solve_nlp(table2, ZERO, SHORT, nodes=30, solver="ipopt-sx")
    assert a.success and b.success
    assert a.final_time_s == pytest.approx(b.final_time_s, rel=1e-8)
    assert a.iterations == b.iterations


def test_compiled_stage_function_matches_the_sx_one(tmp_path, monkeypatch, rng):
    import shutil

    import odin_id.planning.nlp as nlp
    from odin_id.planning.codegen import compiled

    if not (shutil.which("gcc") or shutil.which("cc")):
        pytest.skip("no C compiler")
    monkeypatch.setenv("ODIN_CACHE_DIR", str(tmp_path))
    fun = nlp._stage_functions("heun")["jac"]
    compiled.cache_clear()
    comp = nlp._compiled(fun)
    assert comp.class_name() == "External"
    assert list((tmp_path / "nlp").glob("stage_jac_heun_*.so"))
    z, p = rng.uniform(-1, 1, 19), rng.uniform(0.5, 1.5, fun.size1_in(1))
    np.testing.assert_allclose(np.asarray(comp(z, p)), np.asarray(fun(z, p)), rtol=1e-12, atol=1e-12)
    compiled.cache_clear()


def test_compiled_library_is_found_by_its_key_without_recompiling(tmp_path, monkeypatch):
    import shutil

    import casadi as ca

    import odin_id._cc as _cc
    import odin_id.planning.codegen as cg

    if not (shutil.which("gcc") or shutil.which("cc")):
        pytest.skip("no C compiler")
    monkeypatch.setenv("ODIN_CACHE_DIR", str(tmp_path))
    x = ca.SX.sym("x", 2)
    fun = ca.Function("odin_test_square", [x], [x * x])
    cg.compiled.cache_clear()
    first = cg.compiled(fun, "test", "square v1")
    assert first.class_name() == "External"
    np.testing.assert_allclose(np.asarray(first([2.0, -3.0])).ravel(), [4.0, 9.0])
    cg.compiled.cache_clear()
    builds = []

    def failing_compiler(*a, **k):
        builds.append(a)
        raise _cc.CompileError("simulated failure")

    monkeypatch.setattr(_cc, "compile_shared", failing_compiler)
    again = cg.compiled(fun, "test", "square v1")  # same key: loaded from the cache
    assert again.class_name() == "External" and builds == []
    cg.compiled.cache_clear()
    assert cg.compiled(fun, "test", "square v2") is fun  # new key, compiler failing: the SX function
    assert len(builds) == 1
    assert len(list((tmp_path / "test").glob("odin_test_square_*.so"))) == 1
    cg.compiled.cache_clear()


def test_state_box_is_respected(table2, short_heun):
    # unconstrained, the motion dives below the target depth (it tilts the 25 N heave thrust into
    # the travel direction); a pool floor just below the target forbids that and costs time
    free = short_heun[40]
    assert free.x[:, 2].max() > SHORT[2] + 0.015
    upper = np.full(12, np.inf)
    upper[2] = SHORT[2] + 0.005
    res = solve_nlp(table2, ZERO, SHORT, nodes=40, state_upper=upper)
    assert res.success, res.message
    assert res.x[:, 2].max() <= upper[2] + 1e-8
    assert res.final_time_s >= free.final_time_s - 1e-9
