"""Tests of the Lemma 3 covariance estimators and the inference API of WeightedFitResult.

Expected values come from independent routes: hand-written formulas on tiny cases, the OLS
covariance, finite differences of the estimating equation, an algebraic identity (the flat
kernel at full bandwidth is (sum s)(sum s)^T, zero at the root), and Monte Carlo over
independent sequences with tolerances from the standard error of a standard deviation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wlps import LinearGaussianPolicy, Polynomial, weighted_mle
from wlps._validation import ParameterError, ParameterTypeError, RankDeficientError
from wlps.envs import lqg_truth
from wlps.estimation import (
    SingularBreadError,
    cov_replicates,
    default_maxlags,
    long_run_variance,
    replicate_sd,
    sandwich,
)
from wlps.estimation.covariance import (
    bread,
    cov_fisher,
    cov_sandwich,
    weighted_information,
    weighted_scores,
)
from wlps.returns import discounted_returns

SU2 = 0.5
BETA = 0.99
C = 10.0
BEHAVIOUR = np.array([0.0, -0.5])  # its stationary state law is N(0, 1)


def simulate(rng, n_seq, n, theta=BEHAVIOUR, c=C):
    """Independent sequences of the paper's LQG from the stationary law, written from its definition."""
    X = np.empty((n_seq, n))
    U = np.empty((n_seq, n))
    x = rng.standard_normal(n_seq)  # stationary for theta = (0, -0.5): v = 0.75 / (1 - 0.25) = 1
    for i in range(n):
        u = theta[0] + theta[1] * x + math.sqrt(SU2) * rng.standard_normal(n_seq)
        X[:, i], U[:, i] = x, u
        x = x + u + 0.5 * rng.standard_normal(n_seq)
    return X, U, c - X**2 - U**2


MODEL = LinearGaussianPolicy(Polynomial(order=1), variance=SU2)


@pytest.fixture(scope="module")
def fit200():
    X, U, R = simulate(np.random.default_rng(11), 1, 200)
    return weighted_mle(MODEL, X[0], U[0], discounted_returns(R[0], BETA))


# ------------------------------------------------------------------ Monte Carlo truth
def test_sandwich_sd_matches_monte_carlo_sd_over_independent_sequences():
    """Lemma 3: the RMS sandwich bse equals the sd of theta_hat across independent sequences."""
    rng = np.random.default_rng(2024)
    n, R = 1000, 800
    X, U, Rw = simulate(rng, R, n)
    Q = discounted_returns(Rw, BETA)
    # a single last reward can be negative: WLPS allows it while the weighted Gram is positive definite
    fits = [weighted_mle(MODEL, X[r], U[r], Q[r], negative_weights="allow") for r in range(R)]
    bse = np.array([f.bse for f in fits])
    sd, se_sd = replicate_sd(fits)
    ratio = np.sqrt(np.mean(bse**2, axis=0)) / sd
    # 4 SEs of the Monte Carlo sd, plus 2 % for the known downward bias of a kernel estimate
    assert np.all(np.abs(ratio - 1.0) <= 4 * se_sd / sd + 0.02), (ratio, se_sd / sd)
    # and the intervals cover the closed-form limit theta_bar_n (Lemma 2) at ~95 %
    target = lqg_truth.wlps_root(BEHAVIOUR, BETA, C, horizon=n)
    ci = np.array([f.conf_int(0.05) for f in fits])
    cover = np.mean((ci[..., 0] <= target) & (target <= ci[..., 1]), axis=0)
    tol = 4 * math.sqrt(0.95 * 0.05 / R)
    assert np.all(np.abs(cover - 0.95) <= tol), cover


def test_replicate_sd_standard_error_is_sd_over_sqrt_2R_for_normal_draws():
    rng = np.random.default_rng(5)
    est = rng.normal([1.0, -2.0], [0.3, 2.0], size=(4000, 2))
    sd, se = replicate_sd(est)
    np.testing.assert_allclose(sd, [0.3, 2.0], rtol=4 / math.sqrt(2 * 4000))
    np.testing.assert_allclose(se, sd / math.sqrt(2 * 4000), rtol=0.1)
    np.testing.assert_allclose(cov_replicates(est), np.cov(est, rowvar=False), rtol=1e-12)


# --------------------------------------------------------------- hand-written formulas
def _tiny():
    X = np.array([0.3, -1.2, 0.7, 2.0, -0.4, 1.1])
    U = np.array([0.1, 0.9, -0.5, -1.0, 0.6, -0.2])
    w = np.array([2.0, 0.5, 1.5, 1.0, 3.0, 0.8])
    return X, U, w


def test_hc0_equals_hand_written_weighted_sandwich():
    X, U, w = _tiny()
    f = weighted_mle(MODEL, X, U, w)
    Phi = np.column_stack([np.ones_like(X), X])
    e = U - Phi @ f.params
    G = Phi.T @ (w[:, None] * Phi)
    meat = (Phi * (w * e)[:, None]).T @ (Phi * (w * e)[:, None])
    hand = np.linalg.inv(G) @ meat @ np.linalg.inv(G)  # sigma^2 cancels
    np.testing.assert_allclose(f.cov_params("hc0"), hand, rtol=1e-10)
    # Bartlett with maxlags = 1 adds half of the first-order autocovariance and its transpose
    s = Phi * (w * e / SU2)[:, None]
    g1 = s[1:].T @ s[:-1]
    meat1 = s.T @ s + 0.5 * (g1 + g1.T)
    Ginv = np.linalg.inv(G / SU2)
    np.testing.assert_allclose(f.cov_params("sandwich", maxlags=1), Ginv @ meat1 @ Ginv, rtol=1e-10)


def test_bread_is_the_jacobian_of_the_estimating_function(fit200):
    """A_n = d G_n / d theta, checked by central differences of G_n (eq. 7)."""
    h = 1e-5
    J = np.column_stack([
        (fit200.estimating_function(fit200.params + h * e) - fit200.estimating_function(fit200.params - h * e)) / (2 * h)
        for e in np.eye(2)
    ])
    np.testing.assert_allclose(bread(fit200), J, rtol=1e-6)
    Phi = np.column_stack([np.ones(200), fit200.X[:, 0]])
    np.testing.assert_allclose(bread(fit200), -(Phi.T * fit200.weights) @ Phi / SU2, rtol=1e-12)


def test_uniform_kernel_at_full_bandwidth_gives_zero_meat_at_the_root(fit200):
    """With k_l = 1 for all lags the meat is (sum s)(sum s)^T, and sum s = 0 at theta_hat."""
    s = weighted_scores(fit200)
    full = long_run_variance(s, fit200.nobs - 1, kernel="uniform")
    hc0 = long_run_variance(s, 0)
    assert np.max(np.abs(full)) <= 1e-12 * np.max(np.abs(hc0))
    # away from the root it is (sum s)(sum s)^T, not zero
    s_off = weighted_scores(fit200, fit200.params + np.array([0.0, 0.05]))
    g = s_off.sum(axis=0)
    np.testing.assert_allclose(long_run_variance(s_off, fit200.nobs - 1, kernel="uniform"), np.outer(g, g),
                               rtol=1e-9)


def test_fisher_with_unit_weights_is_the_ols_covariance():
    rng = np.random.default_rng(3)
    X, U, _ = simulate(rng, 1, 300)
    f = weighted_mle(MODEL, X[0], U[0], np.ones(300))
    Phi = np.column_stack([np.ones(300), X[0]])
    np.testing.assert_allclose(f.cov_params("fisher"), SU2 * np.linalg.inv(Phi.T @ Phi), rtol=1e-10)
    # a learned variance: the information matches the model's own Fisher information
    mv = LinearGaussianPolicy(Polynomial(order=1), learn_variance=True)
    fv = weighted_mle(mv, X[0], U[0], np.ones(300))
    np.testing.assert_allclose(weighted_information(mv, fv.params, fv.X, np.ones(300)),
                               mv.fisher(fv.params, fv.X), rtol=1e-12)
    np.testing.assert_allclose(cov_fisher(fv), np.linalg.inv(mv.fisher(fv.params, fv.X)), rtol=1e-9)


@settings(max_examples=25, deadline=None)
@given(k=st.floats(1e-3, 1e3), L=st.integers(0, 10))
def test_covariances_are_invariant_to_rescaling_the_weights(fit200, k, L):
    g = weighted_mle(MODEL, fit200.X, fit200.U, k * fit200.weights)
    np.testing.assert_allclose(g.cov_params("sandwich", L), fit200.cov_params("sandwich", L), rtol=1e-8)
    np.testing.assert_allclose(g.cov_params("fisher"), fit200.cov_params("fisher"), rtol=1e-8)


def test_learned_variance_sandwich_is_positive_definite(fit200):
    mv = LinearGaussianPolicy(Polynomial(order=1), learn_variance=True)
    f = weighted_mle(mv, fit200.X, fit200.U, fit200.weights)
    V = f.cov_params()
    assert V.shape == (3, 3)
    assert np.all(np.linalg.eigvalsh(V) > 0)


# ------------------------------------------------------------------ batched and grouped
def test_batched_long_run_variance_and_sandwich_equal_per_sequence_calls():
    rng = np.random.default_rng(8)
    s = rng.standard_normal((4, 50, 2))
    A = -np.eye(2) * 3.0 + 0.5
    batched = sandwich(np.broadcast_to(A, (4, 2, 2)), long_run_variance(s, 3))
    for b in range(4):
        np.testing.assert_allclose(batched[b], sandwich(A, long_run_variance(s[b], 3)), rtol=1e-12)


def test_groups_restrict_lags_to_each_sequence():
    rng = np.random.default_rng(9)
    a, b = rng.standard_normal((30, 2)), rng.standard_normal((20, 2))
    both = np.vstack([a, b])
    groups = np.r_[np.zeros(30, int), np.ones(20, int)]
    np.testing.assert_allclose(long_run_variance(both, 4, groups=groups),
                               long_run_variance(a, 4) + long_run_variance(b, 4), rtol=1e-12)


@given(n=st.integers(1, 200000))
def test_default_bandwidth_rule(n):
    assert default_maxlags(n) == min(math.floor(4 * (n / 100) ** (2 / 9)), n - 1)


def test_replicate_sd_of_a_constant_parameter_is_zero_with_zero_se():
    est = np.column_stack([np.full(10, 0.5), np.arange(10.0)])
    sd, se = replicate_sd(est)
    assert sd[0] == 0.0 and se[0] == 0.0
    assert sd[1] == pytest.approx(np.std(np.arange(10.0), ddof=1)) and se[1] > 0


def test_default_bandwidth_at_documented_points():
    assert [default_maxlags(n) for n in (200, 1000, 10000)] == [4, 6, 11]


# --------------------------------------------------------------------------- the API
def test_bse_uses_the_cov_type_and_maxlags_set_at_fit_time(fit200):
    f = weighted_mle(MODEL, fit200.X, fit200.U, fit200.weights, cov_type="hc0")
    np.testing.assert_allclose(f.bse, np.sqrt(np.diag(fit200.cov_params("hc0"))))
    g = weighted_mle(MODEL, fit200.X, fit200.U, fit200.weights, maxlags=2)
    np.testing.assert_allclose(g.bse, np.sqrt(np.diag(cov_sandwich(fit200, 2))))
    np.testing.assert_allclose(fit200.bse, np.sqrt(np.diag(cov_sandwich(fit200, default_maxlags(200)))))
    # naming the stored cov_type keeps the stored bandwidth; another cov_type does not inherit it
    np.testing.assert_allclose(g.cov_params("sandwich"), cov_sandwich(fit200, 2), rtol=1e-12)
    np.testing.assert_allclose(g.conf_int(cov_type="sandwich"), g.conf_int(), rtol=1e-12)
    np.testing.assert_allclose(g.cov_params("fisher"), cov_fisher(fit200), rtol=1e-12)
    # the existing fields are unchanged
    assert fit200.cov_type == "sandwich" and fit200.maxlags is None and fit200.nobs == 200


def test_conf_int_contains_params_and_has_normal_width(fit200):
    ci = fit200.conf_int()
    assert np.all((ci[:, 0] < fit200.params) & (fit200.params < ci[:, 1]))
    np.testing.assert_allclose(ci[:, 1] - ci[:, 0], 2 * 1.959963984540054 * fit200.bse, rtol=1e-12)
    ci90 = fit200.conf_int(alpha=0.10, cov_type="fisher")
    se_f = np.sqrt(np.diag(fit200.cov_params("fisher")))
    np.testing.assert_allclose(ci90[:, 1] - ci90[:, 0], 2 * 1.6448536269514722 * se_f, rtol=1e-12)


def test_summary_names_the_covariance_and_the_parameters(fit200):
    text = fit200.summary()
    assert "sandwich (Lemma 3; Bartlett kernel, maxlags=4" in text
    rows = {line.split()[0]: line.split() for line in text.splitlines() if line.split()[:1] in (["1"], ["x"])}
    assert set(rows) == {"1", "x"}
    np.testing.assert_allclose(float(rows["x"][1]), fit200.params[1], rtol=1e-4)
    np.testing.assert_allclose(float(rows["x"][2]), fit200.bse[1], rtol=1e-3)
    for key in ("nobs:", "n_eff:", "llf:", "cond:"):
        assert key in text
    f = weighted_mle(MODEL, fit200.X, fit200.U, fit200.weights, cov_type="fisher")
    assert "fisher (model-based; not valid under reward weights)" in f.summary()


@pytest.mark.parametrize("alpha", [0.0, 1.0, -0.1, 1.5, float("nan")])
def test_alpha_outside_unit_interval_is_rejected(fit200, alpha):
    with pytest.raises(ParameterError, match="alpha must be .*in \\(0, 1\\)"):
        fit200.conf_int(alpha)


def test_bad_inputs_give_one_line_typed_errors(fit200):
    errors = []
    for call, exc, msg in [
        (lambda: fit200.conf_int("0.05"), ParameterTypeError, "alpha must be"),
        (lambda: fit200.cov_params(maxlags=-1), ParameterError, "maxlags must be an integer in \\[0, 199\\]"),
        (lambda: fit200.cov_params(maxlags=200), ParameterError, "maxlags must be an integer in \\[0, 199\\]"),
        (lambda: fit200.cov_params(maxlags=2.5), ParameterTypeError, "maxlags must be an integer"),
        (lambda: fit200.cov_params("sandwhich"), ParameterError, "Did you mean 'sandwich'"),
        (lambda: fit200.cov_params("fisher", maxlags=3), ParameterError, "maxlags applies only"),
        (lambda: weighted_mle(MODEL, fit200.X, fit200.U, fit200.weights, cov_type="hac"), ParameterError,
         "cov_type must be one of"),
        (lambda: weighted_mle(MODEL, fit200.X, fit200.U, fit200.weights, maxlags=500), ParameterError,
         "maxlags must be"),
        (lambda: cov_replicates(np.zeros((1, 2))), ParameterError, "at least 2 independent replicates"),
        (lambda: cov_replicates([[1.0, 2.0], [3.0]]), ParameterError, "same p in every row"),
        (lambda: replicate_sd([["a", "b"], ["c", "d"]]), ParameterError, "numeric"),
        (lambda: long_run_variance(np.zeros((5, 2)), 2, kernel="parzen"), ParameterError, "Did you mean"),
    ]:
        with pytest.raises(exc, match=msg) as info:
            call()
        errors.append(str(info.value))
    assert all("\n" not in e for e in errors)


def test_singular_bread_raises_a_rank_deficient_error():
    with pytest.raises(SingularBreadError, match="numerically singular"):
        sandwich(np.array([[1.0, 1.0], [1.0, 1.0]]), np.eye(2))
    with pytest.raises(RankDeficientError, match="zero curvature"):
        sandwich(np.array([[0.0, 0.0], [0.0, -1.0]]), np.eye(2))
    with pytest.raises(SingularBreadError, match="batch index 1"):
        sandwich(np.stack([-np.eye(2), np.ones((2, 2))]), np.stack([np.eye(2)] * 2))
