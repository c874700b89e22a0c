import numpy as np
import pytest

from odin_id.controls import arcs_control, sampled_control, thruster_voltage_control
from odin_id.simulation import output_times, simulate
from odin_id.thrusters import control_from_volts


def _random_arcs(rng, params, n=6, total=30.0):
    lo, hi = params.control_bounds
    d = rng.dirichlet(np.ones(n)) * (total - n * 0.9) + 0.9
    c = rng.uniform(lo, hi, size=(n, 6)) * 0.6
    return d, c


def test_two_integrators_agree_on_random_arc_plan(table2, rng):
    d, c = _random_arcs(rng, table2)
    sig = arcs_control(d, c, ramp_s=0.9)
    a = simulate(sig, table2)
    b = simulate(sig, table2, method="cvodes", rtol=1e-12, atol=1e-12)
    assert a.t[-1] == pytest.approx(30.0)
    assert np.abs(a.x - b.x).max() < 1e-7
    assert np.abs(a.x).max() > 0.5  # a real trajectory


def test_ramp_semantics(table2):
    c = np.array([[8.0, 0, 0, 0, 0, 0], [-8.0, 2.0, 0, 0, 0, 0]])
    sig = arcs_control([5.0, 3.0], c, ramp_s=0.9)
    np.testing.assert_allclose(sig(0.0), 0.0)
    np.testing.assert_allclose(sig(0.45), 0.5 * c[0])
    np.testing.assert_allclose(sig(0.9), c[0])
    np.testing.assert_allclose(sig(5.0), c[0])
    np.testing.assert_allclose(sig(5.45), 0.5 * (c[0] + c[1]))
    np.testing.assert_allclose(sig(7.99), c[1])
    assert sig.t_end == 8.0
    with pytest.raises(ValueError, match="shorter than the ramp"):
        arcs_control([0.5, 3.0], c, ramp_s=0.9)
    with pytest.raises(ValueError, match="NaN"):
        arcs_control([1.0, 3.0], [[np.nan] * 6, [0] * 6])


@pytest.mark.slow
def test_ramped_plan_equals_fine_samples(table2):
    # an independent rendering of the ramp semantics: fine zero-order-hold samples of the ramp
    c = np.array([[8.0, -4.0, 20.0, 1.0, 0.0, 0.5], [-8.0, 4.0, -5.0, 0.0, 1.0, -0.5]])
    sig = arcs_control([2.5, 1.5], c, ramp_s=0.9)
    t = np.arange(0.0, 4.0 + 1e-9, 2e-3)
    mid = 0.5 * (t[1:] + t[:-1])
    samp = sampled_control(t, np.vstack([sig(mid), np.zeros((1, 6))]))
    a = simulate(sig, table2, t_eval=[0, 4.0])
    b = simulate(samp, table2, t_eval=[0, 4.0], rtol=1e-9, atol=1e-10)
    assert np.abs(a.x_final - b.x_final).max() < 2e-6


def test_thruster_voltage_signal(table2, rng):
    t = np.arange(0, 5.0, 1 / 33)
    v = rng.uniform(-5, 5, size=(t.size, 8))
    sig = thruster_voltage_control(t, v, table2, t_end=5.0)
    np.testing.assert_allclose(sig(t[3] + 0.01), control_from_volts(v[3], table2))
    res = simulate(sig, table2)
    assert res.success and res.t[-1] == 5.0


def test_output_grid_and_errors(table2):
    np.testing.assert_allclose(output_times(0.0, 0.035), [0, 0.01, 0.02, 0.03, 0.035])
    sig = arcs_control([1.0], [np.zeros(6)])
    with pytest.raises(ValueError, match="unknown integration method 'euler'"):
        simulate(sig, table2, method="euler")
    with pytest.raises(ValueError, match="within the signal's span"):
        simulate(sig, table2, t_eval=[0, 2.0])
    with pytest.raises(ValueError, match="NaN"):
        simulate(sig, table2, x0=[np.nan] + [0] * 11)
    with pytest.raises(ValueError, match="strictly increasing"):
        sampled_control([0, 1, 1, 2], np.zeros((4, 6)))


def test_package_simulate_is_the_function():
    # README's `from odin_id import simulate`, also after the simulation module was imported
    from odin_id import simulate as from_package

    assert from_package is simulate  # this file's `from odin_id.simulation import simulate`
