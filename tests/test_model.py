import casadi as ca
import numpy as np
import pytest

from odin_id import model
from odin_id.controls import arcs_control
from odin_id.simulation import simulate


def _random_state(rng):
    x = rng.normal(size=12) * np.r_[1, 1, 1, 0.3, 0.3, 1, 0.2, 0.2, 0.2, 0.1, 0.1, 0.1]
    return x


def test_numeric_rhs_matches_casadi_function(table2, rng):
    f = model.rhs_function()
    for _ in range(20):
        x, u = _random_state(rng), rng.normal(size=6) * 5
        ref = np.array(f(x, u, table2.to_vector())).ravel()
        np.testing.assert_allclose(model.rhs(x, u, table2), ref, rtol=1e-14, atol=1e-14)
    X = np.array([_random_state(rng) for _ in range(7)])
    U = rng.normal(size=(7, 6))
    ref = np.array([np.array(f(x, u, table2.to_vector())).ravel() for x, u in zip(X, U)])
    np.testing.assert_allclose(model.rhs_batch(X, U, table2), ref, rtol=1e-13, atol=1e-14)


def test_equations_at_rest_match_hand_computation(table2):
    # at rest, level: nu3_dot = G / m3 and the CB moments (docs/model.md)
    xd = model.rhs(np.zeros(12), np.zeros(6), table2)
    m3 = table2.m_kg + 70.0
    assert xd[8] == pytest.approx(table2.net_weight_N / m3, rel=1e-14)
    assert xd[9] == pytest.approx(-1241.2 * 0.0002 / 5.46, rel=1e-12)
    assert xd[10] == pytest.approx(1241.2 * 0.0009 / 5.29, rel=1e-12)
    assert xd[11] == 0.0
    # surge drag at 0.2 m/s
    x = np.zeros(12)
    x[6] = 0.2
    assert model.rhs(x, np.zeros(6), table2)[6] == pytest.approx(
        (-27.03 * 0.2 - 897.66 * 0.008) / (126.55 + 70), rel=1e-13
    )


def test_jacobians_match_finite_differences(table2, rng):
    for _ in range(5):
        x, u = _random_state(rng), rng.normal(size=6) * 5
        A, B = model.jacobians(x, u, table2)
        h = 1e-6
        A_fd = np.column_stack(
            [
                (model.rhs(x + h * e, u, table2) - model.rhs(x - h * e, u, table2)) / (2 * h)
                for e in np.eye(12)
            ]
        )
        B_fd = np.column_stack(
            [(model.rhs(x, u + h * e, table2) - model.rhs(x, u - h * e, table2)) / (2 * h) for e in np.eye(6)]
        )
        np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-9)
    # parameter Jacobian (identification uses it)
    x, u = _random_state(rng), rng.normal(size=6)
    P = np.array(model.jacobian_function()(x, u, table2.to_vector())[2])
    p0 = table2.to_vector()
    for j in range(p0.size):
        h = 1e-6 * max(1.0, abs(p0[j]))
        e = np.zeros_like(p0)
        e[j] = h
        fd = (model.rhs(x, u, p0 + e) - model.rhs(x, u, p0 - e)) / (2 * h)
        np.testing.assert_allclose(P[:, j], fd, rtol=1e-5, atol=1e-8)


def test_pitch_singularity_is_refused(table2):
    x = np.zeros(12)
    x[4] = np.pi / 2
    with pytest.raises(ValueError, match="theta = \\+-pi/2"):
        model.rhs(x, np.zeros(6), table2)
    with pytest.raises(ValueError, match="theta"):
        simulate(arcs_control([1.0], [np.zeros(6)]), table2, x0=x)


def test_kinetic_energy_never_increases_without_forcing(table2, rng):
    # no control, no restoring moment (CB at CG) and no gravity offset (weight = buoyancy)
    p = table2.replace(
        cb_m=(0.0, 0.0, 0.0),
        rho_g_V_N=table2.m_kg * table2.g_mps2,
        added_mass_kg=(70.0, 60.0, 90.0),
        added_inertia_kgm2=(0.5, 1.0, 0.2),
    )
    x0 = np.r_[0, 0, 0, 0.2, -0.3, 0.5, 0.3, -0.2, 0.25, 0.4, -0.3, 0.5]
    res = simulate(arcs_control([20.0], [np.zeros(6)]), p, x0=x0)
    E = model.kinetic_energy(res.x, p)
    assert E[0] > 0 and E[-1] < 0.05 * E[0]
    assert np.all(np.diff(E) <= 1e-12 * E[0])
    # without drag it is conserved (the coupling terms do no work)
    p0 = p.replace(
        drag_lin=(0.0,) * 3, drag_cubic=(0.0,) * 3, rot_drag_lin=(0.0,) * 3, rot_drag_cubic=(0.0,) * 3
    )
    E0 = model.kinetic_energy(simulate(arcs_control([10.0], [np.zeros(6)]), p0, x0=x0).x, p0)
    np.testing.assert_allclose(E0, E0[0], rtol=1e-8)


def test_mirror_symmetric_inputs_give_mirrored_trajectories(table2):
    # reflection y -> -y: flips b2, phi, psi, nu2, Omega1, Omega3 and phi_nu2, tau1, tau3 (needs yB = 0)
    p = table2.replace(cb_m=(0.0009, 0.0, -0.007))
    S = np.diag([1, -1, 1, -1, 1, -1, 1, -1, 1, -1, 1, -1.0])
    Su = np.diag([1, -1, 1, -1, 1, -1.0])
    c = np.array([[6.0, 5.0, 20.0, 1.0, -0.5, 0.4], [-4.0, 2.0, -3.0, -1.5, 1.0, -0.8]])
    a = simulate(arcs_control([8.0, 6.0], c, 0.9), p)
    b = simulate(arcs_control([8.0, 6.0], c @ Su, 0.9), p)
    np.testing.assert_allclose(b.x, a.x @ S, atol=1e-9)
    assert np.abs(a.x[:, 1]).max() > 0.5  # the test is not trivially zero


def test_volts_function_matches_numpy_thruster_path(table2, rng):
    from odin_id.thrusters import control_from_volts

    f = model.rhs_volts_function(table2)
    nw = np.concatenate(table2.thruster_newtons)
    for _ in range(5):
        x, v = _random_state(rng), rng.uniform(-6, 6, size=8)
        ref = model.rhs(x, control_from_volts(v, table2), table2)
        np.testing.assert_allclose(
            np.array(f(x, v, table2.to_vector(), nw)).ravel(), ref, rtol=1e-12, atol=1e-13
        )
    assert isinstance(f, ca.Function)
