"""count_switchings on constructed controls whose switchings are known by construction."""

import numpy as np
import pytest

from odin_id.planning.switching import count_switchings

LO = np.array([-8.0, -8.0, -5.0, -3.0, -3.0, -1.0])
HI = np.array([8.0, 8.0, 25.0, 3.0, 3.0, 1.0])


def _signal(T=20.0, n=1000, pieces=None, default=None):
    """Grid and piecewise-constant control: pieces = {component: [(t_from, value), ...]}."""
    t = np.linspace(0.0, T, n + 1)
    mid = 0.5 * (t[:-1] + t[1:])
    u = np.tile(np.zeros(6) if default is None else default, (n, 1)).astype(float)
    for j, segs in (pieces or {}).items():
        for t0, v in segs:
            u[mid >= t0, j] = v
    return t, u


def test_bang_bang_jumps_and_simultaneous_switches():
    # surge +8 -> -8 at 12 s; sway +8 -> -8 at 5 s and back at 12 s (simultaneous with surge);
    # heave +25 throughout (no switching); others at a bound throughout
    t, u = _signal(
        pieces={
            0: [(0, 8), (12, -8)],
            1: [(0, 8), (5, -8), (12, 8)],
            2: [(0, 25)],
            3: [(0, -3)],
            4: [(0, 3)],
            5: [(0, 1)],
        }
    )
    rep = count_switchings(t, u, LO, HI)
    assert rep.count == 2
    np.testing.assert_allclose(rep.times, [5.0, 12.0], atol=0.03)
    assert rep.singular_components == ()
    assert [a.label for a in rep.arcs["phi_nu2"]] == ["upper", "lower", "upper"]


def test_singular_arc_entry_and_exit_count():
    # tau3 at +1, then interior (0.3, a singular arc) from 8 to 15 s, then -1: two switchings
    t, u = _signal(pieces={5: [(0, 1), (8, 0.3), (15, -1)]}, default=HI)
    rep = count_switchings(t, u, LO, HI)
    assert rep.count == 2
    np.testing.assert_allclose(rep.times, [8.0, 15.0], atol=0.03)
    assert rep.singular_components == ("tau3",)
    assert [a.label for a in rep.arcs["tau3"]] == ["upper", "singular", "lower"]


def test_discretised_jump_through_the_interior_is_one_switching():
    # a jump that takes two grid intervals through intermediate values, as a direct method gives
    t, u = _signal(pieces={0: [(0, 8), (10.0, 3.0), (10.04, -4.0), (10.08, -8)]}, default=HI)
    rep = count_switchings(t, u, LO, HI)
    assert rep.count == 1
    assert rep.times[0] == pytest.approx(10.04, abs=0.05)
    assert rep.singular_components == ()


def test_noise_and_blips_are_not_switchings(rng):
    t, u = _signal(pieces={0: [(0, 8), (12, -8)]}, default=HI)
    u = np.clip(
        u - np.abs(rng.normal(0, 0.002, u.shape)) * (HI - LO) * np.sign(u), LO, HI
    )  # below the tolerance
    u[300, 1] = -8.0  # one-interval blip
    rep = count_switchings(t, u, LO, HI)
    assert rep.count == 1
    assert rep.times[0] == pytest.approx(12.0, abs=0.03)


def test_chattering_between_bounds_is_a_singular_arc():
    # tau3 chatters +1/-1 every interval from 6 to 14 s (how a discretised solution approximates a
    # singular arc), at +1 before and -1 after
    t, u = _signal(pieces={5: [(0, 1), (14, -1)]}, default=HI)
    mid = 0.5 * (t[:-1] + t[1:])
    chat = (mid >= 6) & (mid < 14)
    u[chat, 5] = np.where(np.arange(chat.sum()) % 2 == 0, 1.0, -1.0)
    rep = count_switchings(t, u, LO, HI)
    assert rep.singular_components == ("tau3",)
    assert rep.count == 2
    np.testing.assert_allclose(rep.times, [6.0, 14.0], atol=0.15)


def test_plan_samples_with_the_extra_last_row_are_accepted():
    t, u = _signal(pieces={0: [(0, 8), (12, -8)]}, default=HI)
    rep = count_switchings(t, np.vstack([u, u[-1:]]), LO, HI)
    assert rep.count == 1


def test_bad_input_is_refused():
    t, u = _signal()
    with pytest.raises(ValueError, match="`u` must have shape"):
        count_switchings(t, u[:10], LO, HI)
    with pytest.raises(ValueError, match="strictly increasing"):
        count_switchings(t[::-1], u, LO, HI)
    with pytest.raises(ValueError, match="upper bound"):
        count_switchings(t, u, HI, LO)
