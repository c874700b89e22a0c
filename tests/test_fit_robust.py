"""The mismatch-robust covariance and the mismatch checks on small cases with a known answer.

The sandwich is checked against a direct Monte Carlo of a linear least-squares estimator (its spread
over many noise draws is the truth the sandwich estimates from one draw); the tests (Ljung-Box,
Cochran's Q) against their false-alarm rate on data drawn from their null hypothesis.
"""

import numpy as np
import pytest

from odin_id.identification.robust import (
    cochran_q,
    deleted_block_change,
    influence_covariance,
    lag1_autocorrelation,
    ljung_box,
    newey_west_meat,
)


def _ar1(rng, n, rho, scale):
    e = np.empty(n)
    w = rng.normal(0, 1, n) * scale
    e[0] = w[0] / np.sqrt(1 - rho**2)
    for k in range(1, n):
        e[k] = rho * e[k - 1] + w[k]
    return e


def _design(rng, n):
    """Slow (autocorrelated) regressors, as the sensitivities of a simulated output are."""
    t = np.arange(n)
    return np.column_stack([np.ones(n), np.sin(2 * np.pi * t / 400.0), _ar1(rng, n, 0.95, 0.3)])


def _ols_and_sandwich(X, y, block, lags):
    h_inv = np.linalg.inv(X.T @ X)
    beta = h_inv @ X.T @ y
    r = y - X @ beta
    nb = len(y) // block
    cols = np.arange(X.shape[1])
    deltas = []
    for b in range(nb):
        Xb, rb = X[b * block : (b + 1) * block], r[b * block : (b + 1) * block]
        deltas.append(deleted_block_change(h_inv, cols, Xb.T @ rb, Xb.T @ Xb))
    C = influence_covariance(np.array(deltas), np.zeros(nb, int), lags)
    model = h_inv * (r @ r) / (len(y) - X.shape[1])
    return beta, C, model


@pytest.mark.parametrize("rho", [0.0, 0.8])
def test_sandwich_matches_the_monte_carlo_spread_of_least_squares(rho):
    """Linear regression with heteroscedastic AR(1) errors: the mean robust variance (blocks' deletion
    changes, Newey-West) over the draws equals the estimator's Monte Carlo variance; with white errors it
    equals the model covariance too, with correlated errors the model covariance is far too small (the
    case the sandwich is for)."""
    rng = np.random.default_rng(3)
    n = 2000
    X = _design(rng, n)
    scale = 0.5 + np.abs(np.sin(np.arange(n) / 150.0))  # heteroscedastic
    betas, sand, model = [], [], []
    for _ in range(300):
        y = X @ np.array([1.0, -2.0, 0.5]) + scale * _ar1(rng, n, rho, np.sqrt(1 - rho**2))
        b, C, M = _ols_and_sandwich(X, y, block=40, lags=3)
        betas.append(b)
        sand.append(np.diag(C))
        model.append(np.diag(M))
    mc = np.var(np.array(betas), axis=0)
    ratio = np.mean(sand, axis=0) / mc
    assert np.all((ratio > 0.8) & (ratio < 1.2)), ratio
    model_ratio = np.mean(model, axis=0) / mc
    if rho == 0.0:
        assert np.all((model_ratio > 0.8) & (model_ratio < 1.25)), model_ratio
    else:
        assert np.all(model_ratio < 0.4), model_ratio


def test_deleted_block_change_is_the_refit_without_the_block():
    """Linear least squares: the Woodbury one-step change is the exact refit without the block's rows
    (only the block's columns of a block-sparse problem enter)."""
    rng = np.random.default_rng(2)
    X = rng.normal(size=(60, 5))
    X[:30, 3] = 0.0  # unknown 3 only in the second half, unknown 4 everywhere
    y = rng.normal(size=60)
    h_inv = np.linalg.inv(X.T @ X)
    beta = h_inv @ X.T @ y
    rows = np.arange(5, 15)
    cols = np.array([0, 1, 2, 4])  # the block's nonzero columns
    Xb, rb = X[rows][:, cols], (X @ beta - y)[rows]  # residual = model - data, as the fit's
    keep = np.setdiff1d(np.arange(60), rows)
    refit = np.linalg.lstsq(X[keep], y[keep], rcond=None)[0]
    np.testing.assert_allclose(
        beta + deleted_block_change(h_inv, cols, Xb.T @ rb, Xb.T @ Xb), refit, atol=1e-12
    )


def test_newey_west_has_no_cross_terms_between_groups():
    """Blocks of different runs are independent: the meat of two groups is the sum of their meats."""
    rng = np.random.default_rng(1)
    S1, S2 = rng.normal(size=(7, 3)), rng.normal(size=(5, 3))
    both = newey_west_meat(np.vstack([S1, S2]), np.r_[np.zeros(7, int), np.ones(5, int)], 2)
    sep = newey_west_meat(S1, np.zeros(7, int), 2) + newey_west_meat(S2, np.zeros(5, int), 2)
    np.testing.assert_allclose(both, sep, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(both) > -1e-12)  # Bartlett weights: positive semi-definite


def test_ljung_box_false_alarm_rate_is_its_level_and_it_sees_correlation():
    """White Gaussian noise in three segments: p < 0.05 in about 5 % of the series (binomial band);
    AR(1) noise with rho 0.2 is found almost always."""
    rng = np.random.default_rng(7)
    p_white, p_ar = [], []
    for _ in range(400):
        e = rng.normal(size=900)
        p_white.append(ljung_box([e[:300], e[300:650], e[650:]], 20)[1])
        p_ar.append(ljung_box([_ar1(rng, 900, 0.2, 1.0)], 20)[1])
    rate = np.mean(np.array(p_white) < 0.05)
    assert 0.025 < rate < 0.08, rate
    assert np.mean(np.array(p_ar) < 0.05) > 0.95
    e = _ar1(rng, 5000, 0.6, 1.0)
    assert abs(lag1_autocorrelation([e]) - 0.6) < 0.05


def test_cochran_q_false_alarm_rate():
    """Three independent estimates of one value with known, unequal variances: p < 0.05 in ~5 %."""
    rng = np.random.default_rng(11)
    v = np.array([1.0, 4.0, 0.25])
    p = [cochran_q(2.0 + rng.normal(size=3) * np.sqrt(v), v)[1] for _ in range(2000)]
    assert 0.035 < np.mean(np.array(p) < 0.05) < 0.065
    assert cochran_q([0.0, 10.0, 0.0], [1.0, 1.0, 1.0])[1] < 1e-10


def test_larger_covariance_has_the_larger_variances_and_stays_positive_definite():
    """The "larger" choice: diagonal max(model, robust) per parameter, the model's correlations."""
    from odin_id.identification.fit import _chosen_covariance

    rng = np.random.default_rng(5)
    A = rng.normal(size=(4, 4))
    model = A @ A.T + 0.1 * np.eye(4)
    B = rng.normal(size=(4, 2))
    robust = B @ B.T  # a sandwich from few blocks: rank-deficient
    C, used = _chosen_covariance(model, robust, "larger")
    assert used == "larger"
    np.testing.assert_allclose(np.diag(C), np.maximum(np.diag(model), np.diag(robust)), rtol=1e-12)
    d, dm = np.sqrt(np.diag(C)), np.sqrt(np.diag(model))
    np.testing.assert_allclose(C / np.outer(d, d), model / np.outer(dm, dm), rtol=1e-12)
    assert np.linalg.eigvalsh(C).min() > 0
    assert _chosen_covariance(model, robust, "robust")[1] == "robust"
    assert _chosen_covariance(model, None, "larger") == (model, "model")  # no stage 2: the model one


def test_covariance_choice_is_checked_and_the_cli_offers_the_same(table2):
    from odin_id.cli.main import main
    from odin_id.identification import identify
    from odin_id.identification.fit import COVARIANCE_CHOICES

    with pytest.raises(ValueError, match="covariance must be one of larger, model, robust, got 'wide'"):
        identify([object()], table2, covariance="wide")
    with pytest.raises(SystemExit) as exc:
        main(["fit", "RUN", "--covariance", "wide"])
    assert exc.value.code == 2
    import argparse

    from odin_id.cli import fit as cli_fit

    sub = argparse.ArgumentParser().add_subparsers()
    cli_fit.register(sub)
    (act,) = [a for a in sub.choices["fit"]._actions if a.dest == "covariance"]
    assert tuple(act.choices) == COVARIANCE_CHOICES and act.default == "larger"


def test_mismatch_warning_text_names_channels_spans_parts_and_cause():
    """The warning from the checks' record: what is structured where, which parameters disagree, the
    likely cause and what to do; no warning when nothing is found."""
    from odin_id.stage_warnings import CODES
    from odin_id.stages.fit import fit_warnings

    diag = {
        "mismatch": True,
        "structured_channels": ["depth"],
        "whiteness": {
            "depth": {"lag1_autocorrelation": 0.84, "spans": [{"run": 0, "t0_s": 15.0, "t1_s": 60.0}]}
        },
        "consistency": {"groups": 3, "disagree": ["zB", "drag_lin_3"]},
        "likely_cause": {"probe": "v2", "tau_s": 0.27, "share": 0.4},
    }
    from odin_id.identification.robust import mismatch_message

    msg = mismatch_message(diag, ["r1"])
    for part in ("depth", "0.84", "15-60 s", "zB, drag_lin_3", "0.27 s", "v2", "robust intervals"):
        assert part in msg, part
    (w,) = fit_warnings({"mismatch": {"detected": True, "message": msg}})
    assert w["code"] == "model-mismatch" and "model-mismatch" in CODES
    assert fit_warnings({"mismatch": {"detected": False, "message": None}}) == []
    assert mismatch_message(dict(diag, mismatch=False)) is None
