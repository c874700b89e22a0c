"""Pure motions from rest to 6 m surge, 4 m sway, 1 m heave against the 1-D reference values.

Reference (docs/model.md): an independent 1-D integration with g = 9.80 gives 42.09 s (surge),
29.59 s (sway) and 8.12 s (heave) with full accelerate-then-decelerate thrust; the paper's totals
are 42.13, 29.63 and 8.16 s. Here the full 12-state model is used, with the roll/pitch torques
(and the heave force) that hold the attitude against the CB offset and the net weight.
"""

import numpy as np
import pytest
from conftest import holding_control
from scipy.optimize import fsolve

from odin_id.controls import arcs_control
from odin_id.simulation import simulate


def _pure_motion_time(params, axis, distance, u_acc, u_dec):
    hold = holding_control(params)
    ca, cd = hold.copy(), hold.copy()
    ca[axis], cd[axis] = (
        u_acc,
        u_dec,
    )  # for heave this replaces the weight-holding force: G acts as on the vehicle

    def residual(d):
        d = np.abs(d) + 1e-3
        res = simulate(arcs_control(d, [ca, cd]), params, t_eval=[0.0, d.sum()], rtol=1e-11, atol=1e-12)
        return [res.x_final[axis] - distance, res.x_final[6 + axis] * 10]

    guess = {0: [38.0, 4.0], 1: [26.0, 3.7], 2: [3.0, 5.0]}[axis]
    d, info, ier, msg = fsolve(residual, guess, full_output=True, xtol=1e-12)
    assert ier == 1, msg
    d = np.abs(d) + 1e-3
    res = simulate(arcs_control(d, [ca, cd]), params)
    others = [i for i in range(12) if i not in (axis, 6 + axis)]
    assert np.abs(res.x[:, others]).max() < 1e-9  # the motion stays pure in the full model
    return d.sum()


@pytest.mark.parametrize(
    "axis, distance, u_acc, u_dec, reference",
    [
        (0, 6.0, 8.0, -8.0, 42.09),
        (1, 4.0, 8.0, -8.0, 29.59),
        (2, 1.0, 25.0, -5.0, 8.12),
    ],
)
def test_pure_motion_times(table2, axis, distance, u_acc, u_dec, reference):
    T = _pure_motion_time(table2, axis, distance, u_acc, u_dec)
    print(f"pure motion axis {axis}: {T:.3f} s (reference {reference} s)")
    assert T == pytest.approx(reference, rel=0.005)
