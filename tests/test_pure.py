"""Pure motions against the 1-D reference of docs/model.md (79.80 s to (6, 4, 1, 0, 0, 0) with g = 9.80)."""

import numpy as np
import pytest

from odin_id.planning.constraints import InfeasibleRequest
from odin_id.planning.methods import METHOD_OPTIONS, solve_plan
from odin_id.planning.pure import solve_pure
from odin_id.planning.result import PlanResult
from odin_id.simulation import simulate


@pytest.mark.slow
def test_pure_motions_to_641_match_reference(table2):
    res = solve_pure(table2, np.zeros(12), [6, 4, 1, 0, 0, 0] + [0] * 6, ramp_s=0.0)
    assert res.success and res.status == "solved"
    assert res.final_time_s == pytest.approx(79.80, rel=0.002)  # paper 79.92 s
    per_axis = {m[0]: m[2] + m[3] for m in res.motions}
    assert per_axis["surge"] == pytest.approx(42.09, rel=0.005)
    assert per_axis["sway"] == pytest.approx(29.59, rel=0.005)
    assert per_axis["heave"] == pytest.approx(8.12, rel=0.005)
    assert res.check["final_state_error"] < 1e-6
    # pure: during the surge motion only b1 and nu1 move
    t_surge = per_axis["surge"]
    x = simulate(res.plan.control_signal(), table2, t_eval=np.linspace(0, t_surge, 200)).x
    others = [i for i in range(12) if i not in (0, 6)]
    assert np.abs(x[:, others]).max() < 1e-9


@pytest.mark.slow
def test_pure_yaw_is_exact_and_ramps_add_settle_arcs(table2):
    res = solve_pure(table2, np.zeros(12), [1, 0, 0, 0, 0, 0.5] + [0] * 6, ramp_s=0.9)
    assert res.success
    names = [m[0] for m in res.motions]
    assert names == ["surge", "yaw"]
    d = [a.duration_s for a in res.plan.arcs]
    assert len(d) == 5 and d[2] == pytest.approx(0.9)  # accelerate, decelerate, settle, then the yaw
    assert (
        abs(simulate(res.plan.control_signal(), table2, t_eval=[0, res.final_time_s]).x_final[5] - 0.5) < 1e-3
    )


def test_pure_refuses_moving_or_tilted_start(table2):
    with pytest.raises(InfeasibleRequest, match="rest to rest"):
        solve_pure(table2, [0] * 6 + [0.1] + [0] * 5, [1, 0, 0, 0, 0, 0] + [0] * 6)
    with pytest.raises(InfeasibleRequest, match="level start"):
        solve_pure(table2, [0, 0, 0, 0.1, 0, 0] + [0] * 6, [0, 0, 0, 0.1, 0, 0.4] + [0] * 6)


def test_solve_plan_refuses_an_option_no_method_takes(table2):
    target = [1, 0, 0, 0, 0, 0] + [0] * 6
    with pytest.raises(TypeError, match=r"unknown option 'swiches': no planning method takes it"):
        solve_plan("pure", table2, np.zeros(12), target, swiches=2)
    with pytest.raises(TypeError, match=r"'nodez'.*options: .*nodes"):
        solve_plan("nlp", table2, np.zeros(12), target, nodez=50)
    # an option of another method is left to that method: one set of options serves them all
    assert "switches" in METHOD_OPTIONS["stpp"] and "switches" not in METHOD_OPTIONS["pure"]
    assert "nodes" in METHOD_OPTIONS["nlp"] and "nodes" not in METHOD_OPTIONS["stpp"]
    res = solve_plan("pure", table2, np.zeros(12), target, ramp_s=0.0, switches=2, nodes=50, workers=1)
    direct = solve_pure(table2, np.zeros(12), target, ramp_s=0.0)
    assert isinstance(res, PlanResult) and isinstance(direct, PlanResult)
    assert res.final_time_s == direct.final_time_s and res.motions == direct.motions
    assert np.isnan(res.energy)
