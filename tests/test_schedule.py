"""33 Hz schedules: columns, allocation/PL consistency, and the round trip to the plan's end state.

Tolerance of the round trip: the schedule holds the mean of the plan's control over each 30 ms interval,
so each interval's impulse is exact; what differs is where inside the interval the impulse acts. For a
jump of du at an unknown point of an interval of length h, the position differs by at most
|du| / m * h^2 / 8 per jump and the velocity by 0 after the interval (to first order); with
|du| <= 30 N (the heave range), m >= m + Mf = 196.55 kg and h = 30 ms that is 1.7e-5 m per change of
control, and a few changes (arc ends and ramp corners) give the bound of 2e-4 m used here; the attitude
and the velocities follow the same argument with the rotational inertia (tau jumps <= 6 N m, J >= 5.29 kg m^2:
1.3e-4 rad per change).
"""

import numpy as np
import pandas as pd
import pytest

from odin_id.params import default_params_path
from odin_id.planning.plan import read_plan
from odin_id.planning.schedule import (
    CONTROL_COLUMNS,
    LOOP_PERIOD_S,
    SCHEDULE_COLUMNS,
    THRUST_COLUMNS,
    VOLT_COLUMNS,
    plan_schedule,
    schedule_roundtrip,
)
from odin_id.runs import write_csv
from odin_id.thrusters import thrust_from_volts, thrusts_to_control

PLAN = default_params_path().parent.parent / "plans" / "stpp2_641.json"


def test_schedule_columns_and_consistency(table2, tmp_path):
    plan = read_plan(PLAN)
    s = plan_schedule(plan, table2)
    assert tuple(s.columns) == SCHEDULE_COLUMNS
    t = s["t_s"].to_numpy()
    np.testing.assert_allclose(np.diff(t), LOOP_PERIOD_S, atol=1e-12)
    assert t[0] == 0 and plan.final_time_s - LOOP_PERIOD_S <= t[-1] < plan.final_time_s
    u = s[list(CONTROL_COLUMNS)].to_numpy()
    g = s[list(THRUST_COLUMNS)].to_numpy()
    v = s[list(VOLT_COLUMNS)].to_numpy()
    np.testing.assert_allclose(thrusts_to_control(g, table2), u, atol=1e-9)
    np.testing.assert_allclose(thrust_from_volts(v, table2), g, atol=1e-9)
    # interval means: a mid-arc row equals the arc's control; the first row is the mean of the first ramp piece
    k = int(5.0 / LOOP_PERIOD_S)
    np.testing.assert_allclose(u[k], plan.arcs[0].control, atol=1e-9)
    np.testing.assert_allclose(
        u[0], np.array(plan.arcs[0].control) * (LOOP_PERIOD_S / 2) / plan.ramp_s, atol=1e-9
    )
    f = tmp_path / "sched.csv"
    write_csv(s, f)
    back = pd.read_csv(f)
    assert list(back.columns) == list(SCHEDULE_COLUMNS) and len(back) == len(s)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["volts", "control"])
def test_schedule_roundtrip_reaches_plan_end_state(table2, kind):
    plan = read_plan(PLAN)
    e = schedule_roundtrip(plan, table2, kind=kind)
    assert e["position_m"] < 2e-4 and e["attitude_rad"] < 2e-4
    assert e["velocity_mps"] < 2e-4 and e["rate_radps"] < 2e-4
    # and the plan itself ends at its target (the schedule inherits that)
    assert np.abs(np.array(e["plan_final"]) - np.array(plan.target)).max() < 1e-3


@pytest.mark.slow
def test_schedule_of_a_naive_start_sample_is_worse(table2):
    """Sampling at the interval start (instead of the mean) is what the mean avoids: check it matters."""
    from odin_id.controls import sampled_control
    from odin_id.simulation import simulate

    plan = read_plan(PLAN)
    sig = plan.control_signal()
    t = np.arange(int(np.ceil(plan.final_time_s / LOOP_PERIOD_S))) * LOOP_PERIOD_S
    naive = simulate(
        sampled_control(t, sig(t), t_end=plan.final_time_s),
        table2,
        x0=plan.start,
        t_eval=[0, plan.final_time_s],
    ).x_final
    good = schedule_roundtrip(plan, table2, kind="control")
    e_naive = np.abs(naive - np.array(good["plan_final"]))[:3].max()
    assert e_naive > 3 * good["position_m"]
