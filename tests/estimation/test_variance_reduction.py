"""Section 5.2: the minimum-variance member of a class of estimating functions with one root."""

import math

import numpy as np
import pytest

from wlps._validation import ShapeError
from wlps.envs import lqg_truth
from wlps.envs.lqg import LQGTask
from wlps.estimation import cov_sandwich, weighted_mle
from wlps.estimation.variance_reduction import baseline_coef, control_variate_fit, score_controls
from wlps.features import Polynomial
from wlps.features.maps import poly_features
from wlps.policies import LinearGaussianPolicy
from wlps.returns import discounted_returns
from wlps.rollout import Batch
from wlps.search.weightings import Advantages, segment_time_to_go

POLICY = LinearGaussianPolicy(Polynomial(1), variance=0.5)
THETA = np.array([0.0, -0.5])
BETA = 0.99


def _sequences(R, n, seed):
    m, v = lqg_truth.stationary_state_moments(*THETA)
    task = LQGTask(reward_offset=10.0, initial_mean=float(m), initial_sd=math.sqrt(float(v)), carry_over=False)
    z = np.random.Generator(np.random.SFC64(seed)).standard_normal((R, 2 * n + 1))
    X, U, Rw, *_ = task.rollout(np.tile(THETA, (R, 1)), z)
    return X, U, Rw


def _one(X, U, Rw, value_order=0):
    n = X.size
    Q = discounted_returns(Rw, BETA)
    fit = weighted_mle(POLICY, X, U, Q, negative_weights="allow")
    v = poly_features(X, value_order)                                   # the value features of Advantages:
    F = np.concatenate([v, BETA ** segment_time_to_go(n)[:, None] * v], axis=1)  # v(x), beta^h v(x)
    return fit, Q, F, score_controls(POLICY, THETA, X, U, F)


def test_optimal_control_variates_keep_the_root_and_reduce_the_variance():
    R, n = 300, 200
    X, U, Rw = _sequences(R, n, seed=7)
    plain, cv = [], []
    for r in range(R):
        fit, _, _, C = _one(X[r], U[r], Rw[r])
        res = control_variate_fit(fit, C)
        plain.append(res.params_plain)
        cv.append(res.params)
    plain, cv = np.array(plain), np.array(cv)
    # the same root: paired mean difference within 4 SE
    d = cv - plain
    assert np.all(np.abs(d.mean(axis=0)) < 4 * d.std(axis=0, ddof=1) / math.sqrt(R))
    # the measured variance reduction of each parameter is positive, by more than 4 of its SEs
    dp, dc = plain - plain.mean(axis=0), cv - cv.mean(axis=0)
    terms = dp**2 - dc**2
    reduction, se = terms.mean(axis=0), terms.std(axis=0, ddof=1) / math.sqrt(R)
    assert np.all(reduction > 4 * se), (reduction, se)
    assert np.all(np.std(cv, axis=0) < 0.5 * np.std(plain, axis=0))


def test_a_least_squares_baseline_is_the_advantages_member_of_the_class():
    X, U, Rw = _sequences(1, 200, seed=2)
    fit, Q, F, C = _one(X[0], U[0], Rw[0], value_order=2)
    beta_ls = np.linalg.lstsq(F, Q, rcond=None)[0]
    batch = Batch(X=X[0][:, None], U=U[0][:, None], rewards=Rw[0], terminated=np.zeros(200, bool),
                  truncated=np.zeros(200, bool), next_state=np.zeros(1))
    A = Advantages(BETA, 1.0, value_order=2)(batch)
    # sum_i A_i psi_theta'(x_i, u_i) = sum_i Q_i psi_theta' - Lambda_LS sum_i c_i
    lhs = A @ POLICY.score(THETA, X[0], U[0])
    rhs = Q @ POLICY.score(THETA, X[0], U[0]) - baseline_coef(beta_ls, 2) @ C.sum(axis=0)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-8, atol=1e-8 * np.abs(rhs).max())


def test_zero_coefficients_are_the_plain_fit_and_shapes_are_checked():
    X, U, Rw = _sequences(1, 200, seed=4)
    fit, _, _, C = _one(X[0], U[0], Rw[0])
    res = control_variate_fit(fit, C, np.zeros((2, C.shape[1])), maxlags=3)
    np.testing.assert_allclose(res.params, fit.params, rtol=0, atol=0)
    np.testing.assert_allclose(res.cov, cov_sandwich(fit, 3), rtol=1e-10)
    assert np.allclose(res.variance_reduction, 0.0, atol=1e-12 * np.abs(res.cov_plain).max())
    with pytest.raises(ShapeError, match="controls must have shape"):
        control_variate_fit(fit, C[:10])
    with pytest.raises(ShapeError, match="coef must have shape"):
        control_variate_fit(fit, C, np.zeros((3, C.shape[1])))


def test_optimal_baseline_minimises_the_trace_of_the_hc0_sandwich():
    from wlps.estimation.variance_reduction import optimal_baseline

    X, U, Rw = _sequences(1, 200, seed=9)
    fit, Q, F, C = _one(X[0], U[0], Rw[0], value_order=1)
    beta = optimal_baseline(fit, F, THETA)
    trace = lambda b: np.trace(control_variate_fit(fit, C, baseline_coef(b, 2), maxlags=0).cov)  # noqa: E731
    best = trace(beta)
    for j in range(beta.size):
        for eps in (-1e-3, 1e-3):
            step = np.zeros_like(beta)
            step[j] = eps * max(1.0, abs(beta[j]))
            assert trace(beta + step) > best
    assert best < trace(np.linalg.lstsq(F, Q, rcond=None)[0])
