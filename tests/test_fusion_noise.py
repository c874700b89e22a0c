"""Noise estimation of the fusion: the likelihood against dense references, the estimates against truth."""

import json
from dataclasses import replace

import _idsim
import numpy as np
import pytest
from scipy.optimize import minimize

from odin_id.fusion import FusionNoise, fuse, noise_from_config, transition
from odin_id.fusion.noise import _events, _filter_pass, estimate_noise, profile_loglik
from odin_id.stages.fuse import fuse_run, truth_errors

_DEG = np.pi / 180


def _one_channel_events(t, z):
    return _events([(t, z[:, None], np.ones(t.size), False, np.zeros(t.size, int))], [(t[0], t[-1])])


def _kf_loglik(ev, q, r):
    """Absolute diffuse log-likelihood of the unit-scale filter at jerk q, measurement variance r."""
    nis, lS, n, _, _ = _filter_pass(ev, (np.array([[[q / r, q / r]]]), np.ones((1, 1, 2))))
    return float(-0.5 * (nis[0, 0] / r + lS[0, 0] + n[0] * np.log(2 * np.pi * r))), int(n[0])


def _dense_loglik(t, z, q, r):
    """What the estimator's filter computes, densely: log p(z_4..N | z_1..3) for the white-jerk model.

    x(t0) ~ N([z_1, 0, 0], r diag(1e6, 1e8, 1e8)) (the filter's vague start, scaled with r as the
    scale is concentrated), position a white-jerk process with Cov(a_i, a_j) =
    q int_0^min (a_i-u)^2 (a_j-u)^2 / 4 du, plus white noise of variance r.
    """
    a = t - t[0]
    A, Bm = np.meshgrid(a, a, indexing="ij")
    m = np.minimum(A, Bm)
    K = np.zeros_like(A)  # int_0^m (A-u)^2 (B-u)^2 du, term by term in powers of u
    for p, c in (
        (0, A * A * Bm * Bm),
        (1, -2 * A * Bm * (A + Bm)),
        (2, A * A + 4 * A * Bm + Bm * Bm),
        (3, -2 * (A + Bm)),
        (4, np.ones_like(A)),
    ):
        K += c * m ** (p + 1) / (p + 1)
    X = np.column_stack([np.ones(a.size), a, a * a / 2])
    C = X @ (r * np.diag([1e6, 1e8, 1e8])) @ X.T + q * K / 4 + r * np.eye(a.size)
    e = z - z[0]

    def ll(idx):
        L = np.linalg.cholesky(C[np.ix_(idx, idx)])
        w = np.linalg.solve(L, e[idx])
        return -0.5 * (w @ w + 2 * np.sum(np.log(np.diag(L))) + idx.size * np.log(2 * np.pi))

    return ll(np.arange(a.size)) - ll(np.arange(3))


def _white_jerk_data(rng, n, q, r, t_end=8.0):
    t = np.sort(rng.choice(np.arange(0.0, t_end, 0.02), n, replace=False))  # irregular, steps >= 20 ms
    t -= t[0]
    x = np.array([0.3, 0.2, -0.1])
    out = []

    for k in range(n):
        if k:
            F, Q = transition(t[k] - t[k - 1])
            x = F @ x + np.linalg.cholesky(q * Q) @ rng.normal(size=3)
        out.append(x[0])
    return t, np.array(out) + rng.normal(0, np.sqrt(r), n)


def test_no_process_noise_gives_the_unbiased_quadratic_fit_variance(rng):
    # q -> 0: the state is a quadratic in t; the diffuse ML scale is RSS / (N - 3) (irregular times, a gap)
    t = np.sort(np.concatenate([rng.uniform(0, 4, 70), rng.uniform(6, 9, 50)]))
    z = 0.4 - 0.7 * t + 0.25 * t**2 + rng.normal(0, 0.3, t.size)
    nis, lS, n, _, _ = _filter_pass(
        _one_channel_events(t, z), (np.full((1, 1, 2), 1e-14), np.ones((1, 1, 2)))
    )
    _, s2 = profile_loglik(nis, lS, n)
    rss = np.sum((z - np.polyval(np.polyfit(t, z, 2), t)) ** 2)
    assert n[0] == t.size - 3
    assert s2[0, 0] == pytest.approx(rss / (t.size - 3), rel=1e-5)  # the finite diffuse prior: ~1e-6


def test_filter_likelihood_equals_the_dense_gaussian_likelihood(rng):
    t, z = _white_jerk_data(rng, 90, 0.5, 0.04, t_end=3.0)
    ev = _one_channel_events(t, z)
    for q, r in [(0.5, 0.04), (0.05, 0.09), (5.0, 0.01), (0.5, 0.02)]:
        kf, n = _kf_loglik(ev, q, r)
        assert n == t.size - 3
        assert kf == pytest.approx(_dense_loglik(t, z, q, r), abs=1e-3)  # the dense solve: ~1e-5


@pytest.mark.slow
def test_estimate_is_the_maximum_of_the_dense_likelihood(rng):
    q_true, r_true = 0.5, 0.04
    t, z = _white_jerk_data(rng, 240, q_true, r_true, t_end=6.0)
    nll = lambda p: -_dense_loglik(t, z, np.exp(p[0]), np.exp(p[1]))
    starts = [(a, b) for a in np.log([0.01, 0.1, 1.0, 10.0]) for b in np.log([0.01, 0.04, 0.1])]
    x0 = np.array(min(starts, key=nll))
    ml = minimize(
        nll,
        x0,
        method="Nelder-Mead",
        options={"xatol": 1e-6, "fatol": 1e-9, "initial_simplex": [x0, x0 + [0.5, 0], x0 + [0, 0.5]]},
    )
    q_ml, r_ml = np.exp(ml.x)
    # defaults 20x off (q) and 10x off (sd): the search starts there
    est = estimate_noise([(0, t, z, np.full(t.size, 0.02), False, "pos")], [10.0, 1, 1, 1, 1, 1])
    assert est.success and not est.kept_default
    # the grid refinement: the estimate sits within 1 % (sd) and 5 % (q) of the exact maximum
    assert est.channel_sd["pos"] == pytest.approx(np.sqrt(r_ml), rel=0.01)
    assert est.jerk[0] == pytest.approx(q_ml, rel=0.05)
    assert -nll(np.log([est.jerk[0], est.channel_sd["pos"] ** 2])) >= -ml.fun - 0.01
    assert est.default_sd["pos"] == 0.02 and est.default_jerk[0] == 10.0
    # and the truth is within the sampling error of 240 samples (sd of sd ~ 5 %, q much wider)
    assert np.sqrt(r_ml) == pytest.approx(np.sqrt(r_true), rel=0.15)


def test_two_regimes_of_process_noise(rng):
    # jerk 100x larger in the middle third: the fast regime gets its own estimate
    t = np.arange(0, 30, 0.03)
    fast = (t > 10) & (t < 20)

    x, xs = np.zeros(3), []
    for k in range(t.size):
        if k:
            F, Q = transition(0.03)
            x = F @ x + np.linalg.cholesky((20.0 if fast[k] else 0.2) * Q) @ rng.normal(size=3)
        xs.append(x[0])
    z = np.array(xs) + rng.normal(0, 0.01, t.size)
    est = estimate_noise(
        [(5, t, z, np.full(t.size, 0.02), False, "yaw")],
        [1.0] * 6,
        regimes={5: lambda tt: (tt > 10) & (tt < 20)},
    )
    assert est.jerk_fast["yaw"] == pytest.approx(20.0, rel=0.5)
    assert est.jerk[5] == pytest.approx(0.2, rel=0.5)
    assert est.channel_sd["yaw"] == pytest.approx(0.01, rel=0.08)


def test_outliers_are_gated_and_long_runs_windowed(rng):
    t = np.arange(0, 60, 0.03)

    F, Q = transition(0.03)
    L = np.linalg.cholesky(0.05 * Q)
    x, xs = np.zeros(3), []
    for k in range(t.size):
        if k:
            x = F @ x + L @ rng.normal(size=3)
        xs.append(x[0])
    z = np.array(xs) + rng.normal(0, 0.01, t.size)
    bad = rng.choice(np.arange(10, t.size), 20, replace=False)
    z[bad] += rng.choice([-1, 1], bad.size) * rng.uniform(0.2, 0.5, bad.size)  # 20 to 50 sd
    chan = [(0, t, z, np.full(t.size, 0.01), False, "video_x")]
    est = estimate_noise(chan, [0.02] * 6)
    assert est.rejected["video_x"] == bad.size
    assert est.channel_sd["video_x"] == pytest.approx(0.01, rel=0.08)
    # a run longer than max_data_s: n_windows windows spread over it, each started afresh
    win = estimate_noise(chan, [0.02] * 6, max_data_s=24.0, n_windows=4)
    assert (
        len(win.windows_s) == 4
        and win.windows_s[0][0] == 0.0
        and win.windows_s[-1][1] == pytest.approx(t[-1])
    )
    assert all(b - a == pytest.approx(6.0) for a, b in win.windows_s)
    assert 4 * (200 - 3) - 20 <= win.samples["video_x"] <= 4 * (201 - 3)
    assert win.channel_sd["video_x"] == pytest.approx(0.01, rel=0.12)


def test_constant_or_scarce_data_keeps_the_defaults():
    t = np.arange(0, 10, 0.03)
    est = estimate_noise(
        [
            (2, t, np.full(t.size, 1.5), np.full(t.size, 0.004), False, "depth"),
            (0, t[:30], np.zeros(30), np.full(30, 0.01), False, "video_x"),
        ],
        [0.02] * 6,
    )
    assert not est.success and "too few samples" in est.kept_default["x"]
    assert "degenerate" in est.kept_default["z"]
    assert est.channel_sd == est.default_sd and np.array_equal(est.jerk, est.default_jerk)


# ----- on the project's generator (odin_id.stages.synth, default sensor specs) -----

# the generator's true noise (odin_id.synthesis.sensors.SensorSpec, tests/_idsim.track_from_truth)
_TRUE_SD = {
    "video_x": 0.01,
    "video_y": 0.01,
    "depth": np.hypot(0.003, 0.002 / np.sqrt(12)),  # + quantisation
    "imu_roll": 0.1 * _DEG,
    "imu_pitch": 0.1 * _DEG,
    "imu_yaw": 0.2 * _DEG,
    "video_heading": 2.0 * _DEG,
}


@pytest.fixture(scope="module")
def gen_run(tmp_path_factory):
    from odin_id.runs import read_truth, write_csv
    from odin_id.stage_outputs import record_outputs
    from odin_id.stages.synth import SynthConfig, generate_run

    d = tmp_path_factory.mktemp("gen") / "run"
    generate_run(
        d,
        SynthConfig(excite=True, seed=1, seconds=45.0, video=False, tether_N_s_per_m=0.0, progress=False),
        force=True,
    )
    write_csv(_idsim.track_from_truth(read_truth(d), 1), d / "derived" / "track.csv")
    record_outputs(d / "derived", "track", ["track.csv"])
    return d


@pytest.fixture(scope="module")
def gen_fused(gen_run):
    return fuse_run(gen_run, write=False), fuse_run(gen_run, FusionNoise(estimate_noise=True), write=False)


@pytest.mark.slow
def test_estimated_noise_matches_the_generator(gen_fused):
    ne = gen_fused[1].summary["noise_estimate"]
    assert ne["success"] and not ne["kept_default"]
    for name, true in _TRUE_SD.items():
        c = ne["channels"][name]
        k = _DEG if c["unit"] == "deg" else 1.0
        # 10 %: an ML sd from N ~ 1000-1200 white samples scatters by 1/sqrt(2N) ~ 2 %; the generator's
        # motion is not a white-jerk process (a few % more; benchmarks/RESULTS.md)
        assert c["sd"] * k == pytest.approx(true, rel=0.10), name
        assert c["samples"] > 900
    # the defaults they replace are reported beside them
    assert ne["channels"]["imu_roll"]["default_sd"] == pytest.approx(0.15)
    assert ne["process"]["yaw"]["jerk_fast"] > ne["process"]["yaw"]["jerk"]


@pytest.mark.slow
def test_estimated_noise_fuses_no_worse_than_the_defaults(gen_fused, gen_run):
    from odin_id.runs import read_truth

    default, est = gen_fused
    truth = read_truth(gen_run)
    e0, e1 = truth_errors(default.state, truth), truth_errors(est.state, truth)
    for key in ("horizontal_position_m", "depth_m", "roll_deg", "pitch_deg", "yaw_deg"):
        # margin 5 % + a hair: the estimate maximises the likelihood, not this run's RMSE
        assert e1[key] <= 1.05 * e0[key] + 1e-5, key
    assert max(e1["body_velocity_mps"]) <= 1.05 * max(e0["body_velocity_mps"])


# ----- run folders, configuration and the CLI -----


@pytest.fixture(scope="module")
def run20():
    return _idsim.make_run(20.0, 3)


@pytest.mark.slow
def test_config_key_and_cli(tmp_path, run20, capsys):
    from odin_id.cli.main import main

    d = _idsim.write_run(run20, tmp_path / "r")
    assert main(["fuse", str(d), "--estimate-noise"]) == 0
    out = capsys.readouterr().out
    assert "noise estimated from the data" in out and "video_x" in out and "default" in out
    info = json.loads((d / "derived" / "fusion.json").read_text())
    assert set(info["noise_estimate"]["channels"]) >= {"video_x", "depth", "imu_roll", "video_heading"}
    assert info["noise_estimate"]["channels"]["video_x"]["default_sd"] == 0.01
    # experiment.toml asks for it; --no-estimate-noise overrides
    exp = d / "experiment.toml"
    exp.write_text(exp.read_text() + "\n[fusion]\nestimate_noise = true\n")
    assert "noise_estimate" in fuse_run(d, write=False).summary
    assert main(["fuse", str(d), "--no-estimate-noise", "--json"]) == 0
    assert "noise_estimate" not in json.loads(capsys.readouterr().out)
    with pytest.raises(ValueError, match="estimate_noise.*true or false"):
        noise_from_config({"estimate_noise": "yes"})
    assert noise_from_config({"estimate_noise": False}) == FusionNoise()
    # only some axes: the others keep their documented noise
    assert main(["fuse", str(d), "--estimate-noise", "--estimate-axes", "z,roll", "--json"]) == 0
    ne = json.loads(capsys.readouterr().out)["noise_estimate"]
    assert set(ne["channels"]) == {"depth", "imu_roll"}
    assert ne["process"]["z"]["estimated"] and not ne["process"]["x"]["estimated"]
    assert ne["process"]["x"]["jerk"] == FusionNoise().jerk_xy
    with pytest.raises(ValueError, match="estimate_axes.*got 'z,q'"):
        noise_from_config({"estimate_axes": "z,q"})
    assert main(["fuse", str(d), "--estimate-axes", "z"]) == 2
    assert "needs --estimate-noise" in capsys.readouterr().err


def test_estimation_failure_is_one_line_and_writes_nothing(tmp_path, run20, capsys):
    from odin_id.cli.main import main

    short = replace(
        run20,
        **{
            k: getattr(run20, k)[getattr(run20, k).t_s < 1.4].reset_index(drop=True)
            for k in ("track", "imu", "depth")
        },
    )
    with pytest.raises(ValueError, match="noise estimation failed.*too few samples"):
        fuse(short.track, short.depth, short.imu, estimate_noise=True)
    d = _idsim.write_run(short, tmp_path / "short")
    assert main(["fuse", str(d), "--estimate-noise"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "noise estimation failed" in err[0]
    assert not (d / "derived" / "state.csv").exists() and not (d / "derived" / "fusion.json").exists()
    # without estimation the same short run fuses
    assert main(["fuse", str(d)]) == 0
