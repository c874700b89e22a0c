import casadi as ca
import numpy as np
import pytest

from odin_id.thrusters import (
    AllocationError,
    allocate,
    pl_basis,
    thrust_effort_matrix,
    thrust_from_volts,
    thrusts_to_control,
    volts_from_thrust,
)


def test_tcm_matches_model_md(table2):
    # unit thrust on h1 gives (phi_nu1, phi_nu2, tau3) = first TCM_h column; on v3 the third TCM_v column
    g = np.zeros(8)
    g[0] = 1.0
    np.testing.assert_allclose(thrusts_to_control(g, table2), [-0.707, 0.707, 0, 0, 0, 0.48160])
    g = np.zeros(8)
    g[6] = 1.0
    np.testing.assert_allclose(thrusts_to_control(g, table2), [0, 0, -1.0, 0.26989, -0.26989, 0])


def test_allocation_reproduces_feasible_controls(table2, rng):
    lo, hi = table2.control_bounds
    corners = np.array(
        [
            [s1 * 8, s2 * 8, h, s3 * 3, s4 * 3, s5 * 1]
            for s1 in (-1, 1)
            for s2 in (-1, 1)
            for h in (-5, 25)
            for s3 in (-1, 1)
            for s4 in (-1, 1)
            for s5 in (-1, 1)
        ]
    )
    U = np.vstack([rng.uniform(lo, hi, size=(200, 6)), corners])
    G = allocate(U, table2)
    np.testing.assert_allclose(thrusts_to_control(G, table2), U, atol=1e-10)
    gmin = np.array([t.gmin for t in table2.thrusters])
    gmax = np.array([t.gmax for t in table2.thrusters])
    assert np.all(G >= gmin - 1e-12) and np.all(G <= gmax + 1e-12)


def test_allocation_is_minimum_norm_when_unconstrained(table2, rng):
    u = rng.uniform(-1, 1, size=6)
    g = allocate(u, table2)
    th, tv = np.array(table2.tcm_h), np.array(table2.tcm_v)
    np.testing.assert_allclose(g[:4], np.linalg.pinv(th) @ u[[0, 1, 5]], atol=1e-12)
    np.testing.assert_allclose(g[4:], np.linalg.pinv(tv) @ u[[2, 3, 4]], atol=1e-12)


def test_infeasible_control_is_reported(table2):
    with pytest.raises(AllocationError, match="horizontal.*outside what the thrusters can give|outside what"):
        allocate([30.0, 0, 0, 0, 0, 0], table2)
    with pytest.raises(AllocationError, match="vertical"):
        allocate([0, 0, 80.0, 0, 0, 0], table2)


def test_pl_map_and_inverse_round_trip(table2, rng):
    v = rng.uniform(-5, 5, size=(300, 8))
    g = thrust_from_volts(v, table2)
    v2 = volts_from_thrust(g, table2)
    dead = np.abs(v) <= 0.5  # the dead band maps to zero thrust, inverted to its middle
    np.testing.assert_allclose(v2[~dead], v[~dead], atol=1e-12)
    np.testing.assert_allclose(v2[dead], 0.0)
    np.testing.assert_allclose(thrust_from_volts(v2, table2), g, atol=1e-12)
    with pytest.raises(ValueError, match="outside its range"):
        volts_from_thrust(np.full(8, 50.0), table2)


def test_pl_basis_matches_interp_and_casadi(table2, rng):
    t = table2.thrusters[5]
    v = np.linspace(-7, 7, 301)
    B = np.array(pl_basis(v, t.volts))
    np.testing.assert_allclose(B.sum(axis=0), 1.0)
    np.testing.assert_allclose(np.array(t.newtons) @ B, np.interp(v, t.volts, t.newtons), atol=1e-12)
    s = ca.SX.sym("v")
    fb = ca.Function("b", [s], [ca.vertcat(*pl_basis(s, t.volts, ca.fmin, ca.fmax))])
    for vi in v[::17]:
        np.testing.assert_allclose(np.array(fb(vi)).ravel(), np.array(pl_basis(vi, t.volts)), atol=1e-14)


def test_effort_matrix_is_sum_of_squared_thrusts(table2, rng):
    W = thrust_effort_matrix(table2)
    for u in rng.uniform(-1, 1, size=(10, 6)) * [8, 8, 10, 3, 3, 1]:
        g = allocate(u, table2)
        assert u @ W @ u == pytest.approx(np.sum(g**2), rel=1e-10)
