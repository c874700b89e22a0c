"""The identification excitation's commands (odin_id.identification.excitation), checked against the nominal model."""

import numpy as np
import pytest

from odin_id.identification.excitation import IdentificationExcitation, volts_for_control
from odin_id.thrusters import control_from_volts


def test_null_shift_keeps_the_nominal_force_and_spreads_the_voltages(table2, rng):
    ex = IdentificationExcitation(table2, seed=3)
    hold = ex._hold_u
    for level in (0.3, 0.5):  # surge / sway / yaw demands the thrusters give unclipped
        u = hold.copy()
        u[:2] = rng.uniform(-1, 1, 2) * level * 8.0
        u[5] = rng.uniform(-0.3, 0.3)
        vol = volts_for_control(u, table2, hold)
        steps = (np.array([0.0]), np.array([[0.8]]))  # n = 0.8 x 0.35 x g_h along (1, 1, 1, 1)
        vh = ex._null_shift(vol[:4], steps, 0.5)
        shifted = np.r_[vh, vol[4:]]
        assert np.allclose(control_from_volts(shifted, table2), control_from_volts(vol, table2), atol=1e-9)
        g0 = np.array([np.interp(v, t.volts, t.newtons) for v, t in zip(vol[:4], table2.thrusters[:4])])
        g1 = np.array([np.interp(v, t.volts, t.newtons) for v, t in zip(vh, table2.thrusters[:4])])
        assert np.allclose(g1 - g0, 0.8 * 0.35 * ex.g_h)  # the thrust moved along the null vector
        assert np.ptp(np.abs(vh)) > 0.3  # no longer +-one voltage


@pytest.mark.slow
def test_first_phase_is_a_push_and_pushes_alternate_with_the_others(table2):
    ex = IdentificationExcitation(table2, seed=11)
    x = np.zeros(12)
    x[:3] = [12.5, 8.0, 2.0]
    for k in range(2, 1200):  # phases are drawn as time passes; the state stays put
        ex(k * 0.1, x)
    kinds = [k for _, k in ex.phases]
    assert kinds[0] == "push" and kinds[::2] == ["push"] * len(kinds[::2])
    assert set(kinds[1::2]) == {"spin", "tilt", "random", "rest"}
