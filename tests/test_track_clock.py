"""odin_id.video.clock on a generated run without video (logs and truth only): the "track" is truth.csv seen
by a camera whose frame 0 is at a known vehicle time, with 5 mm of noise; the estimate must find that time."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from odin_id.params import load_params
from odin_id.runs import read_depth, read_experiment, read_thrusters
from odin_id.video.clock import estimate_video_start

PLAN = Path(__file__).resolve().parents[1] / "data" / "plans" / "surge_6m.json"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from odin_id.stages.synth import SynthConfig, generate_run

    out = tmp_path_factory.mktemp("clock") / "run"
    generate_run(
        out,
        SynthConfig(plan_path=str(PLAN), seconds=20.0, video=False, seed=8, progress=False, pre_roll_s=1.0),
    )
    return out


def _logs(run):
    """The run's thruster and depth logs and its vehicle model, as track_run reads them for the estimate."""
    exp = read_experiment(run)
    return read_thrusters(exp), read_depth(exp), load_params(exp.params_path)


def _seen_from(run, start, rng, fps=30.0, seconds=18.5):
    tr = pd.read_csv(run / "truth.csv")
    tv = np.arange(0.0, seconds, 1 / fps)
    xy = np.column_stack(
        [np.interp(tv + start, tr["t_s"], tr["x_m"]), np.interp(tv + start, tr["t_s"], tr["y_m"])]
    )
    return tv, xy + rng.normal(0.0, 0.005, xy.shape)


@pytest.mark.slow
@pytest.mark.parametrize("start", [0.37, -0.6])
def test_offset_found_from_the_logs(run, start, rng):
    tv, xy = _seen_from(run, start, rng)
    ok = np.ones(len(tv), bool)
    ok[200:230] = False  # a lost second does not matter
    xy[~ok] = np.nan
    est = estimate_video_start(tv, xy, ok, *_logs(run))
    assert est.success and est.method == "auto"
    assert abs(est.video_start_s - start) < 0.06
    assert 0.0 <= est.details["uncertainty_s"] < 0.1
    # the crude onset rule alone is much worse: the path fit is what makes the estimate
    assert abs(est.details["onset_estimate_s"] - start) > abs(est.video_start_s - start)


@pytest.mark.slow
def test_model_paths_are_the_ones_the_estimate_uses(run, rng, monkeypatch):
    """model_paths (made by track_run's last forked part after its frames) leaves the estimate no simulation
    of its own once remember_paths has them, and the estimate is the same as from scratch."""
    import odin_id.video.clock as clock

    exp = read_experiment(run)
    thr, depth = read_thrusters(exp, as_frame=False), read_depth(exp, as_frame=False)
    params = load_params(exp.params_path)
    tv, xy = _seen_from(run, 0.37, rng)
    ok = np.ones(len(tv), bool)
    clock._PATH_CACHE.clear()
    fresh = estimate_video_start(tv, xy, ok, thr, depth, params)
    clock._PATH_CACHE.clear()
    paths = clock.model_paths(thr, params, depth)
    assert len(paths) == 4
    clock._PATH_CACHE.clear()  # as in the parent process: only what remember_paths gives
    clock.remember_paths(paths)

    def no_new_path(*args, **kwargs):
        raise AssertionError("the estimate simulated a model path that model_paths did not make")

    monkeypatch.setattr(clock, "predicted_path", no_new_path)
    again = estimate_video_start(tv, xy, ok, thr, depth, params)
    assert again.video_start_s == fresh.video_start_s and again.details == fresh.details


def test_no_motion_no_estimate(run, rng):
    tv = np.arange(0.0, 10.0, 1 / 30)
    xy = np.full((len(tv), 2), 3.0) + rng.normal(0.0, 0.002, (len(tv), 2))
    est = estimate_video_start(tv, xy, np.ones(len(tv), bool), *_logs(run))
    assert not est.success and "never moves" in est.message


@pytest.fixture(scope="module")
def excite_run(tmp_path_factory):
    """A log-only identification-excitation run (heave and tilt steps, pushes, spins)."""
    from odin_id.stages.synth import SynthConfig, generate_run

    out = tmp_path_factory.mktemp("clock_excite") / "run"
    generate_run(out, SynthConfig(excite=True, seconds=30.0, video=False, seed=7, progress=False))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("start", [0.63, -0.4])
def test_offset_found_on_an_excitation_run(excite_run, start, rng):
    # the speed correlation over the whole run alone finds the offset (what a run that starts with heave
    # relies on: the path fit needs horizontal motion after the first command; the excitation used to
    # start with 10 s of heave, and the onset rule then was 14 s off); the automatic estimate refines it
    tv, xy = _seen_from(excite_run, start, rng, fps=15.0, seconds=27.0)
    logs, ok = _logs(excite_run), np.ones(len(tv), bool)
    sp = estimate_video_start(tv, xy, ok, *logs, method="speed")
    assert sp.success and sp.method == "speed"
    assert abs(sp.video_start_s - start) < 0.1
    assert 0.0 < sp.details["uncertainty_s"] < 0.15
    est = estimate_video_start(tv, xy, ok, *logs)
    assert est.success and est.method in ("speed", "auto")
    assert abs(est.video_start_s - start) < 0.06
    assert 0.0 < est.details["uncertainty_s"] < 0.1
    assert abs(est.details["onset_estimate_s"] - start) > 5 * abs(est.video_start_s - start)


def test_rk4_model_path_matches_dop853(run):
    """The clock's fixed-step RK4 path of the logged commands against the adaptive DOP853 simulation."""
    from odin_id.params import load_params
    from odin_id.runs import read_thrusters
    from odin_id.video.clock import predicted_path

    exp = read_experiment(run)
    thr = read_thrusters(exp)
    p = load_params(exp.params_path)
    t_a, a = predicted_path(thr, p, 0.0, 15.0, 0.6)
    t_b, b = predicted_path(thr, p, 0.0, 15.0, 0.6, method="DOP853")
    np.testing.assert_array_equal(t_a, t_b)
    assert np.abs(b).max() > 1.0  # the vehicle travels metres
    assert np.abs(a - b).max() < 1e-3
    with pytest.raises(ValueError, match="unknown path method"):
        predicted_path(thr, p, 0.0, 15.0, method="euler")


def test_savgol_slope_matches_scipy(rng):
    from scipy.signal import savgol_filter

    from odin_id.video.clock import _savgol_slope

    z = rng.normal(size=300) + 1j * rng.normal(size=300)
    for w in (5, 31):
        ref = savgol_filter(z.real, w, 2, deriv=1, delta=0.04) + 1j * savgol_filter(
            z.imag, w, 2, deriv=1, delta=0.04
        )
        np.testing.assert_allclose(_savgol_slope(z, w, 0.04), ref, atol=1e-9)
