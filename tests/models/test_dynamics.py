"""Transition models fitted by eq. 13: against the OLS closed form and the textbook covariances."""

import numpy as np
import pytest
from scipy import stats

from wlps._validation import ParameterTypeError, RankDeficientError, ShapeError
from wlps.envs.lqr import LQRTask
from wlps.models import LinearDynamics, PolynomialDynamics, transitions
from wlps.rollout import Batch


def _linear_data(n, d_x, d_u, seed):
    g = np.random.Generator(np.random.SFC64(seed))
    A = np.eye(d_x) + 0.1 * g.standard_normal((d_x, d_x))
    B = g.standard_normal((d_x, d_u))
    b = g.standard_normal(d_x)
    L = np.tril(0.3 * g.standard_normal((d_x, d_x))) + 0.5 * np.eye(d_x)
    X, U = g.standard_normal((n, d_x)), g.standard_normal((n, d_u))
    Xn = X @ A.T + U @ B.T + b + g.standard_normal((n, d_x)) @ L.T
    return X, U, Xn, (A, B, b, L @ L.T)


@pytest.mark.parametrize("d_x,d_u", [(1, 1), (2, 2), (3, 1)])
def test_linear_mle_is_ols_with_textbook_covariance(d_x, d_u):
    X, U, Xn, _ = _linear_data(300, d_x, d_u, seed=d_x * 10 + d_u)
    fit = LinearDynamics(d_x, d_u).fit(X, U, Xn)
    Z = np.column_stack([np.ones(len(X)), X, U])
    C = np.linalg.lstsq(Z, Xn, rcond=None)[0]                      # OLS per state dimension
    np.testing.assert_allclose(fit.coef, C, rtol=1e-10, atol=1e-12)
    E = Xn - Z @ C
    np.testing.assert_allclose(fit.noise_cov, E.T @ E / len(X), rtol=1e-10)
    # textbook: se(C[:, k]) = sqrt(s_k^2 diag((Z'Z)^-1)), s_k^2 = RSS_k / (n - f)
    s2 = (E**2).sum(axis=0) / (len(X) - Z.shape[1])
    se = np.sqrt(s2[:, None] * np.diag(np.linalg.inv(Z.T @ Z))[None, :]).ravel()
    np.testing.assert_allclose(fit.bse, se, rtol=1e-9)
    # the log-likelihood at the MLE is the Gaussian log-density summed
    llf = stats.multivariate_normal(np.zeros(d_x), fit.noise_cov).logpdf(E).sum()
    assert fit.llf == pytest.approx(float(llf), rel=1e-10)
    assert np.max(np.abs(fit.estimating_function())) < 1e-8 * len(X)   # eq. 13 holds at the root
    A, B, b = fit.linear_system()
    np.testing.assert_allclose(np.column_stack([b, A, B]), C.T, rtol=1e-12)


def test_hc0_is_white_and_polynomial_recovers_a_cubic():
    g = np.random.Generator(np.random.SFC64(3))
    n = 400
    X, U = g.uniform(-2, 2, n), g.standard_normal(n)
    Xn = X + U + 0.1 * X**3 + 0.5 * g.standard_normal(n)
    fit = PolynomialDynamics(3).fit(X, U, Xn)
    assert fit.model.param_names() == ["1", "x", "x^2", "x^3", "u", "u^2", "u^3"]
    Z = fit.Z
    G = np.linalg.inv(Z.T @ Z)
    white = G @ (Z.T * fit.resid[:, 0] ** 2) @ Z @ G
    np.testing.assert_allclose(fit.cov_params("hc0"), white, rtol=1e-9)
    truth = np.array([0, 1, 0, 0.1, 1, 0, 0])
    assert np.all(np.abs(fit.params - truth) < 4 * fit.bse)           # 4 textbook SEs, fixed seed


def test_multidimensional_lqr_fit_recovers_its_system():
    task = LQRTask(A=[[1.0, 0.1], [0.0, 0.9]], B=[[0.0], [1.0]], noise_cov=0.25 * np.eye(2))
    g = np.random.Generator(np.random.SFC64(5))
    n = 2000
    X, U = g.standard_normal((n, 2)), g.standard_normal((n, 1))
    Xn = task.transition(X, U, g.standard_normal((n, 2)))
    fit = LinearDynamics(2, 1).fit(X, U, Xn)
    A, B, b = fit.linear_system()
    se = fit.bse.reshape(2, 4)                                         # per output: 1, x0, x1, u
    assert np.all(np.abs(A - task.A) < 4 * se[:, 1:3])
    assert np.all(np.abs(B - task.B) < 4 * se[:, 3:])
    assert np.all(np.abs(b) < 4 * se[:, 0])


def test_transitions_skip_episode_ends_and_bad_input_is_one_line():
    X = np.arange(6.0)[:, None]
    trunc = np.array([0, 0, 1, 0, 0, 0], bool)
    b = Batch(X=X, U=np.zeros((6, 1)), rewards=np.zeros(6), terminated=np.zeros(6, bool), truncated=trunc,
              next_state=np.array([6.0]))
    Xs, Us, Xn = transitions([b, b])
    assert Xs.shape == (10, 1)
    np.testing.assert_array_equal(Xn[:5, 0], [1, 2, 4, 5, 6])           # row 2 ends an episode
    with pytest.raises(RankDeficientError, match="transitions"):
        LinearDynamics().fit(X[:3], np.zeros(3), X[:3])
    with pytest.raises(ShapeError, match="U must have shape"):
        LinearDynamics().fit(X, np.zeros((6, 2)), X)
    with pytest.raises(ParameterTypeError, match="LinearDynamics"):
        PolynomialDynamics(2).fit(*_linear_data(50, 1, 1, 0)[:3]).linear_system()
