"""The video clock (odin_id.video.clock) on a battery of synthetic runs made without video.

Truth: tests/_clocksim.py (the foundation simulator driven by the identification excitation; sensors from
odin_id.synthesis.sensors). Which is which: the estimator always predicts with Table 2; the truth vehicle is
Table 2 itself (a self-consistency case) or a DIFFERENT vehicle (each drag coefficient and thrust map value
scaled by U(0.8, 1.2)), with and without heave. The "track" is the truth at each frame's own time: 1 cm of
noise, 2 % of the frames dropped, lost stretches, a variable frame rate in every other case, the video
starting U(-30, 30) s out of step with the logs (the vehicle moving at frame 0 in about half). The fast
tests check the uniform-grid resampling and the lattice correlation against direct evaluations and an
analytic case, and the warning's text.
"""

import _clocksim
import numpy as np
import pytest

from odin_id.video.clock import ClockEstimate, _lattice_ncc, _to_grid, clock_warnings


def test_non_uniform_frames_resampled_onto_the_grid():
    # an analytic signal at jittered frame times with a dropped stretch: the grid values are the signal
    # (to the linear interpolation's error) and the stretch is masked, not bridged
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.7, 1.3, 400) / 30.0)
    y = np.sin(2.0 * t)
    valid = np.ones(t.size, bool)
    valid[100:130] = False
    h = 1 / 30
    g, yg, m = _to_grid(t, y, valid, h, 2.5 * h)
    np.testing.assert_allclose(np.diff(g), h, rtol=1e-9)
    assert np.abs(yg[m] - np.sin(2.0 * g[m])).max() < 2e-3
    gap = (g > t[100] + h) & (g < t[129] - h)
    assert gap.any() and not m[gap].any()


@pytest.mark.parametrize("cplx", [False, True])
def test_lattice_correlation_matches_direct_sums(cplx):
    rng = np.random.default_rng(5)
    n, L = 200, 150
    a = rng.normal(size=n) + (1j * rng.normal(size=n) if cplx else 0)
    B = rng.normal(size=n + L - 1) + (1j * rng.normal(size=n + L - 1) if cplx else 0)
    ma, mb = rng.uniform(size=n) > 0.2, rng.uniform(size=n + L - 1) > 0.1
    got = _lattice_ncc(a, ma, B, mb, 10)
    ref = np.empty(L)
    for lag in range(L):
        m = ma & mb[lag : lag + n]
        x, y = a[m] - a[m].mean(), B[lag : lag + n][m] - B[lag : lag + n][m].mean()
        c = np.sum(np.conj(x) * y) / np.sqrt(np.sum(np.abs(x) ** 2) * np.sum(np.abs(y) ** 2))
        ref[lag] = abs(c) if cplx else c.real
    np.testing.assert_allclose(got, ref, atol=1e-9)


def test_warning_names_the_option_and_the_disagreeing_evidence():
    sure = ClockEstimate(True, 0, "", 2.4, "auto", 1.0, {"uncertainty_s": 0.01, "disagreeing": []})
    assert clock_warnings(sure) == []
    unsure = ClockEstimate(
        True,
        0,
        "",
        -15.1,
        "auto",
        1.0,
        {
            "uncertainty_s": 0.02,
            "disagreeing": ["heading"],
            "evidence": {"heading": {"offset_s": 2.4, "uncertainty_s": 0.01}},
            "ambiguous": True,
            "second_peak_s": 2.4,
            "second_score": 0.9,
            "best_score": 1.0,
        },
    )
    (w,) = clock_warnings(unsure)
    assert w["code"] == "clock-uncertain"
    for part in ("--video-start S", "video.start_s", "heading says 2.400 s", "second peak at 2.400 s"):
        assert part in w["message"]
    wide = ClockEstimate(True, 0, "", 1.0, "auto", 1.0, {"uncertainty_s": 0.3, "disagreeing": []})
    assert "+-0.30 s" in clock_warnings(wide)[0]["message"]


@pytest.fixture(scope="module")
def battery():
    return _clocksim.battery(n_truths=3, per_truth=4, seed=1)


@pytest.mark.slow
def test_battery_no_silent_miss(battery):
    """No estimate is off by more than 30 ms without a warning at the uncertainty threshold that target
    needs (0.05 s), and none is off by more than a second without one at the default 0.1 s."""
    good, silent, _, _ = _clocksim.battery_figures(battery, max_uncertainty_s=0.05)
    assert silent == 0
    for r in battery:
        gross = not r["est"].success or abs(r["est"].video_start_s - r["start"]) > 1.0
        assert not gross or clock_warnings(r["est"]) or not r["est"].success
    # the whole range is searched: the estimate is within a second in most runs, either direction
    near = [abs(r["est"].video_start_s - r["start"]) < 1.0 for r in battery if r["est"].success]
    assert np.mean(near) >= 0.75


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="the model-based evidence alone is not good to 30 ms (issue #16)")
def test_battery_false_alarms_at_most_one_in_ten(battery):
    good, silent, false_alarm, _ = _clocksim.battery_figures(battery, max_uncertainty_s=0.05)
    assert silent == 0 and false_alarm <= 0.10
