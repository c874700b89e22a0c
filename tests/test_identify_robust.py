"""The output-error fit survives windows whose simulation diverges (no NaN reaches the solver)."""

from dataclasses import replace

import _idsim
import numpy as np
import pytest

from odin_id.identification import identify
from odin_id.identification.shooting import Shooter


@pytest.fixture(scope="module")
def run20():
    r = _idsim.make_run(20.0, 3)
    return r, _idsim.fit_run(r, "r20")


@pytest.mark.slow
def test_a_diverging_window_is_frozen_and_flagged_the_others_unchanged(run20, table2):
    _, run = run20
    sh = Shooter(run, table2, 5.0)
    p, nw = table2.to_vector(), np.concatenate(table2.thruster_newtons)
    X_ok = sh.simulate(sh.x0_guess, p, nw)
    assert not sh.diverged.any()
    x0 = sh.x0_guess.copy()
    x0[1, 9:12] = 1e3  # 1000 rad/s: RK4 overflows at once
    x0[2, 6] = np.nan
    with np.errstate(all="raise"):  # no floating-point warning escapes either
        X, S = sh.simulate(x0, p, nw, True, (np.arange(3), np.arange(0)))
    assert np.all(np.isfinite(X)) and np.all(np.isfinite(S))
    assert list(np.flatnonzero(sh.diverged)) == [1, 2]
    keep = np.ones(sh.W, bool)
    keep[[1, 2]] = False
    assert np.allclose(X[keep], X_ok[keep], rtol=0, atol=1e-12)
    assert np.all(S[1, 1:] == 0)


@pytest.mark.slow
def test_fit_survives_a_window_that_diverges(run20):
    r, run = run20
    st = run.state.copy()
    t = st.t_s.to_numpy()
    bad = (t > 7.0) & (t < 12.0)  # an absurd smoothed state (a lost heading in a spin)
    st.loc[bad, ["p_radps", "q_radps", "r_radps"]] = 500.0
    broken = replace(run, state=st)
    truth = r.truth_params
    start = truth.replace(cb_m=(0.0, 0.0, -0.006))
    res = identify([broken], start, free=["cb"], window_s=5.0)  # the 7-12 s states start windows
    w = res.windows["r20"]
    assert w["diverged"] >= 1 and w["left_out"] >= w["diverged"]
    tab = res.table.set_index("name")
    for name, tv in zip(("xB", "yB", "zB"), truth.cb_m):
        assert abs(tab.loc[name].value - tv) < 5e-4, (name, tab.loc[name].value, tv)
        assert np.isfinite(tab.loc[name].se)
