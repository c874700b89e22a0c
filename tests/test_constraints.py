"""planning.constraints: holding controls against the equations, boxes, refusal before solving."""

import numpy as np
import pytest
from conftest import holding_control as level_hold

from odin_id.planning import constraints as C
from odin_id.planning.constraints import (
    InfeasibleRequest,
    check_request,
    holding_control,
    pool_box_from_args,
    state_bounds,
)


def test_holding_control_level_matches_closed_form(table2):
    np.testing.assert_allclose(holding_control(table2, np.zeros(6)), level_hold(table2), atol=1e-12)


def test_holding_control_rolled_matches_closed_form(table2):
    # docs/model.md at rest, theta = 0: tau1 = rho g V (yB cos(phi) - zB sin(phi)), phi_nu2 = -G sin(phi)
    phi = 0.25
    xb, yb, zb = table2.cb_m
    rgv, G = table2.rho_g_V_N, table2.net_weight_N
    u = holding_control(table2, [0, 0, 0, phi, 0, 0])
    assert u[3] == pytest.approx(rgv * (yb * np.cos(phi) - zb * np.sin(phi)), rel=1e-12)
    assert u[1] == pytest.approx(-G * np.sin(phi), rel=1e-12)
    assert u[2] == pytest.approx(-G * np.cos(phi), rel=1e-12)
    assert u[4] == pytest.approx(-rgv * xb * np.cos(phi), rel=1e-12)


def test_roll_beyond_torque_box_is_refused_with_reason(table2):
    with pytest.raises(InfeasibleRequest, match=r"cannot be held at rest.*tau1 = 3\.6.*\[-3, 3\]"):
        check_request(table2, np.zeros(12), [1, 0, 0, 0.4, 0, 0] + [0] * 6)
    check_request(table2, np.zeros(12), [1, 0, 0, 0.3, 0, 0] + [0] * 6)  # 0.3 rad can be held


def test_box_and_singular_pitch_refused(table2):
    lo, hi = state_bounds(pool_box_from_args([-1, 10, -1, 10, 0, 4]), attitude_max_rad=(0.5, None, None))
    assert lo[2] == 0 and hi[2] == 4 and hi[3] == 0.5 and np.isinf(hi[5]) and hi[4] < np.pi / 2
    with pytest.raises(InfeasibleRequest, match=r"target is outside the pool box: b3 = 5"):
        check_request(table2, np.zeros(12), [1, 1, 5, 0, 0, 0] + [0] * 6, lo, hi)
    with pytest.raises(InfeasibleRequest, match=r"start is outside the pool box: b1 = -3"):
        check_request(table2, [-3] + [0] * 11, [1, 1, 1, 0, 0, 0] + [0] * 6, lo, hi)
    with pytest.raises(InfeasibleRequest, match="singularity"):
        check_request(table2, np.zeros(12), [1, 1, 1, 0, np.pi / 2, 0] + [0] * 6)
    with pytest.raises(ValueError, match="xmin = 3.0 must be below xmax = 1.0"):
        pool_box_from_args([3, 1, 0, 1, 0, 1])


def test_infeasible_request_refused_before_any_solve(table2, monkeypatch):
    from odin_id.planning import stpp

    def boom(*a, **k):
        raise AssertionError("a solver was built for an infeasible request")

    monkeypatch.setattr(stpp, "_transcription", boom)
    with pytest.raises(InfeasibleRequest, match="cannot be held"):
        stpp.solve_stpp(table2, np.zeros(12), [0, 0, 0, 0.6, 0, 0] + [0] * 6, switches=2, starts=1)
    assert C.HOLD_TOL < 1e-3


def test_target_equal_to_start_refused(table2):
    with pytest.raises(InfeasibleRequest, match="nothing to plan"):
        check_request(table2, np.zeros(12), np.zeros(12))
