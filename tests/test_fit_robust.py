"""The mismatch-robust covariance and the mismatch checks on small cases with a known answer.

The sandwich is checked against a direct Monte Carlo of a linear least-squares estimator (its spread
over many noise draws is the truth the sandwich estimates from one draw); the tests (Ljung-Box,
Cochran's Q) against their false-alarm rate on data drawn from their null hypothesis.
"""

import numpy as np
import pytest

from odin_id.identification.robust import (
    cochran_q,
    lag1_autocorrelation,
    ljung_box,
    newey_west_meat,
    sandwich_covariance,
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
    S = np.array([X[b * block : (b + 1) * block].T @ r[b * block : (b + 1) * block] for b in range(nb)])
    C = sandwich_covariance(h_inv, S, np.zeros(nb, int), lags)
    model = h_inv * (r @ r) / (len(y) - X.shape[1])
    return beta, C, model


@pytest.mark.parametrize("rho", [0.0, 0.8])
def test_sandwich_matches_the_monte_carlo_spread_of_least_squares(rho):
    """Linear regression with heteroscedastic AR(1) errors: the mean sandwich variance over the draws
    equals the estimator's Monte Carlo variance; with white errors it equals the model covariance too,
    with correlated errors the model covariance is far too small (the case the sandwich is for)."""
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
