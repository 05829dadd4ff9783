"""Tests of the weighted maximum-likelihood M-step (paper eq. 6-7).

References: a general numerical maximiser of the weighted log-likelihood (scipy BFGS on
``-sum_i w_i ln N(u_i; Theta^T phi_i, var)``, written here from scipy's normal density), the
estimating equation (7) at the estimate, Kish's formula, and the invariances of a weighted
likelihood (rescaling, integer weights = repeated rows, zero weight = dropped row).
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
import scipy.linalg
from scipy import optimize, stats

from wlps._validation import (
    InvalidWeightsError,
    NonFiniteError,
    ParameterError,
    RankDeficientError,
    ShapeError,
)
from wlps.estimation import WeightedFitResult, weighted_mle
from wlps.features import Polynomial
from wlps.policies import LinearGaussianPolicy


def _data(n=60, d_x=1, d_u=1, order=2, seed=0, learn=False):
    rng = np.random.default_rng(seed)
    model = LinearGaussianPolicy(Polynomial(order=order, d_x=d_x), variance=0.5, learn_variance=learn, d_u=d_u)
    X = rng.normal(size=(n, d_x))
    Phi = model.features.transform(X)
    Theta = rng.normal(0, 0.7, size=(model.n_features, d_u))
    U = Phi @ Theta + rng.normal(0, 0.8, size=(n, d_u))
    w = rng.gamma(2.0, 5.0, size=n)  # positive, uneven, like Q weights
    return model, X, U, w


def _neg_wll(model, X, U, w):
    """-sum_i w_i ln pi(u_i|x_i) from scipy's normal density; log-variances for positivity."""
    Phi = model.features.transform(X)
    f, d_u = model.n_features, model.d_u

    def unpack(z):
        Theta = z[: f * d_u].reshape(d_u, f).T
        var = np.exp(z[f * d_u:]) if model.learn_variance else np.full(d_u, model.variance)
        return Theta, var

    def fun(z):
        Theta, var = unpack(z)
        return -np.sum(w[:, None] * stats.norm.logpdf(U, Phi @ Theta, np.sqrt(var)))

    def jac(z):  # d/dTheta and d/dlog(var) of the Gaussian log-density, derived by hand
        Theta, var = unpack(z)
        E = U - Phi @ Theta
        g = [-(Phi.T @ (w * E[:, k])) / var[k] for k in range(d_u)]
        if model.learn_variance:
            g.append(-(0.5 * (w @ (E**2)) / var - 0.5 * w.sum()))
        return np.concatenate(g)

    def params(z):
        Theta, var = unpack(z)
        return np.concatenate([Theta.T.ravel(), var if model.learn_variance else []])

    return fun, jac, params


# ----------------------------------------------------------------------------- the M-step
@pytest.mark.parametrize("d_x,d_u,order,learn",
                         [(1, 1, 1, False), (1, 1, 3, False), (1, 1, 2, True), (2, 2, 2, False), (2, 2, 2, True)])
def test_closed_form_equals_numerical_maximiser(d_x, d_u, order, learn):
    model, X, U, w = _data(d_x=d_x, d_u=d_u, order=order, learn=learn, seed=1)
    fit = weighted_mle(model, X, U, w)
    fun, jac, params = _neg_wll(model, X, U, w)
    z0 = np.zeros(model.n_features * d_u + (d_u if learn else 0))
    opt = optimize.minimize(fun, z0, jac=jac, method="BFGS", options={"gtol": 1e-10 * w.sum(), "maxiter": 10000})
    np.testing.assert_allclose(fit.params, params(opt.x), rtol=1e-6, atol=1e-6)
    # and the closed form is at least as good as the optimiser's point
    assert -fit.llf <= opt.fun + 1e-9 * abs(opt.fun)


@pytest.mark.parametrize("learn", [False, True])
@pytest.mark.parametrize("d_u", [1, 2])
def test_estimating_equation_is_zero_at_the_estimate(learn, d_u):
    model, X, U, w = _data(d_u=d_u, learn=learn, order=3, seed=2)
    fit = weighted_mle(model, X, U, w)
    S = model.score(fit.params, X, U)
    G = fit.estimating_function()
    np.testing.assert_allclose(G, w @ S, rtol=1e-12, atol=1e-12)
    # relative to the scale of the score sums sum_i |w_i psi_i|
    scale = np.abs(w[:, None] * S).sum(axis=0)
    assert np.all(np.abs(G) <= 1e-10 * scale)
    # away from the estimate it is not zero
    off = fit.params + 0.1
    assert np.all(np.abs(fit.estimating_function(off)[: model.n_features]) > 1e-3 * scale[: model.n_features])


def test_llf_and_summaries():
    model, X, U, w = _data(seed=3)
    fit = weighted_mle(model, X, U, w)
    assert isinstance(fit, WeightedFitResult)
    Theta, var = model.split(fit.params)
    Phi = model.features.transform(X)
    expected_llf = np.sum(w * stats.norm.logpdf(U[:, 0], Phi @ Theta[:, 0], np.sqrt(var[0])))
    np.testing.assert_allclose(fit.llf, expected_llf, rtol=1e-12)
    np.testing.assert_allclose(fit.llf, w @ model.log_prob(fit.params, X, U), rtol=1e-12)
    np.testing.assert_allclose(fit.n_eff, w.sum() ** 2 / np.sum(w**2), rtol=1e-12)
    np.testing.assert_allclose(fit.weight_sum, w.sum(), rtol=1e-12)
    assert fit.nobs == X.shape[0] and fit.n_params == model.n_params
    assert 1.0 <= fit.n_eff <= fit.nobs


def test_n_eff_extremes():
    model, X, U, _ = _data(n=20, seed=4)
    assert weighted_mle(model, X, U, np.full(20, 3.0)).n_eff == pytest.approx(20, rel=1e-12)
    w = np.zeros(20)
    w[:5] = 1.0  # five equal weights, the rest dropped
    assert weighted_mle(model, X, U, w).n_eff == pytest.approx(5, rel=1e-12)


def test_cond_is_that_of_the_column_scaled_weighted_design():
    model, X, U, w = _data(order=3, seed=5)
    A = np.sqrt(w)[:, None] * model.features.transform(X)
    A = A / np.linalg.norm(A, axis=0)
    np.testing.assert_allclose(weighted_mle(model, X, U, w).cond, np.linalg.cond(A), rtol=1e-8)


def _offset_monomials(order, seed):
    # monomials of x in [0.5, 1.5] are strongly collinear: cond(design) grows ~10x per order
    rng = np.random.default_rng(seed)
    model = LinearGaussianPolicy(Polynomial(order=order))
    return model, rng.uniform(0.5, 1.5, size=200), rng.normal(size=200), rng.uniform(1, 2, size=200)


def test_cond_is_continuous_across_the_negative_weight_solver():
    # A weight of -1e-15 instead of 0 is the same problem to 15 digits, so the reported
    # condition number of the column-scaled weighted design must be the same.
    model, X, U, w = _offset_monomials(5, seed=0)
    w0, wneg = w.copy(), w.copy()
    w0[0], wneg[0] = 0.0, -1e-15
    c0 = weighted_mle(model, X, U, w0).cond
    cneg = weighted_mle(model, X, U, wneg, negative_weights="allow").cond
    assert cneg == pytest.approx(c0, rel=1e-3)


def test_negative_weight_solution_is_as_accurate_as_the_problem_allows():
    # Reference: Householder QR of sqrt(w) Phi (backward stable). The exact first-order effect
    # of changing w_0 from 0 to -1e-15 is -1e-15 e_0 (Phi^T W Phi)^-1 phi_0, checked below to be
    # < 1e-15 relative. So both fits must match the reference to the accuracy of a stable
    # solver on a design with cond ~4e6 (observed ~1e-11); 1e-7 is a loose bound. Solving the
    # normal equations instead has error ~cond^2 * eps ~ 1e-3 and does not meet it.
    model, X, U, w = _offset_monomials(7, seed=1)
    w0, wneg = w.copy(), w.copy()
    w0[0], wneg[0] = 0.0, -1e-15
    Phi = model.features.transform(X)
    Q, R = np.linalg.qr(np.sqrt(w0)[:, None] * Phi)
    ref = scipy.linalg.solve_triangular(R, Q.T @ (np.sqrt(w0) * U))
    g = scipy.linalg.solve_triangular(R, scipy.linalg.solve_triangular(R.T, Phi[0], lower=True))
    assert np.abs(1e-15 * (U[0] - Phi[0] @ ref) * g).max() < 1e-15 * np.abs(ref).max()
    tol = 1e-7 * np.abs(ref).max()
    a = weighted_mle(model, X, U, w0)
    assert a.cond < 1e7
    np.testing.assert_allclose(a.params, ref, rtol=0, atol=tol)
    b = weighted_mle(model, X, U, wneg, negative_weights="allow")
    np.testing.assert_allclose(b.params, ref, rtol=0, atol=tol)


def test_learned_variance_is_weighted_mean_squared_residual():
    model, X, U, w = _data(d_u=2, d_x=2, learn=True, seed=6)
    fit = weighted_mle(model, X, U, w)
    Theta, var = model.split(fit.params)
    E = U - model.features.transform(X) @ Theta
    np.testing.assert_allclose(var, (w @ E**2) / w.sum(), rtol=1e-12)


def test_unit_weights_are_ordinary_least_squares():
    model, X, U, _ = _data(order=2, seed=7)
    Phi = model.features.transform(X)
    ols = np.linalg.lstsq(Phi, U[:, 0], rcond=None)[0]
    np.testing.assert_allclose(weighted_mle(model, X, U, np.ones(len(X))).params, ols, rtol=1e-10, atol=1e-12)


def test_inputs_not_modified():
    model, X, U, w = _data(seed=8)
    copies = [a.copy() for a in (X, U, w)]
    for a in (X, U, w):
        a.setflags(write=False)
    fit = weighted_mle(model, X, U, w)
    for a, c in zip((X, U, w), copies):
        np.testing.assert_array_equal(a, c)
    # and the result holds its own read-only copies
    assert not np.shares_memory(fit.weights, w) and not np.shares_memory(fit.X, X)
    with pytest.raises(ValueError):
        fit.params[0] = 0.0


# ----------------------------------------------------------------------------- invariances
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), c=st.floats(1e-3, 1e3), learn=st.booleans())
def test_rescaling_weights(seed, c, learn):
    model, X, U, w = _data(n=25, order=2, seed=seed, learn=learn)
    a, b = weighted_mle(model, X, U, w), weighted_mle(model, X, U, c * w)
    np.testing.assert_allclose(b.params, a.params, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(b.llf, c * a.llf, rtol=1e-9, atol=1e-9 * c * abs(a.llf))
    np.testing.assert_allclose(b.n_eff, a.n_eff, rtol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), counts=st.lists(st.integers(0, 4), min_size=12, max_size=12),
       learn=st.booleans())
def test_integer_weights_are_repeated_rows(seed, counts, learn):
    k = np.array(counts)
    model, X, U, _ = _data(n=12, order=1, seed=seed, learn=learn)
    if np.count_nonzero(k) < 4:  # keep the design identified
        k[:4] += 1
    a = weighted_mle(model, X, U, k.astype(float))
    b = weighted_mle(model, np.repeat(X, k, axis=0), np.repeat(U, k, axis=0), np.ones(k.sum()))
    np.testing.assert_allclose(a.params, b.params, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.llf, b.llf, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.weight_sum, b.weight_sum, rtol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), drop=st.lists(st.integers(0, 19), min_size=1, max_size=8, unique=True))
def test_zero_weight_is_a_dropped_row(seed, drop):
    model, X, U, w = _data(n=20, order=2, seed=seed, learn=True)
    w = w.copy()
    w[drop] = 0.0
    keep = np.setdiff1d(np.arange(20), drop)
    a = weighted_mle(model, X, U, w)
    b = weighted_mle(model, X[keep], U[keep], w[keep])
    np.testing.assert_allclose(a.params, b.params, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.llf, b.llf, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.n_eff, b.n_eff, rtol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_row_order_does_not_matter(seed):
    model, X, U, w = _data(n=20, order=2, seed=seed)
    perm = np.random.default_rng(seed).permutation(20)
    a, b = weighted_mle(model, X, U, w), weighted_mle(model, X[perm], U[perm], w[perm])
    np.testing.assert_allclose(a.params, b.params, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.llf, b.llf, rtol=1e-9)


# ----------------------------------------------------------------------------- negative weights
def test_negative_weights_raise_by_default():
    model, X, U, w = _data(n=50, seed=9)
    w = w.copy()
    w[[17, 30, 41]] = -1.0
    with pytest.raises(InvalidWeightsError) as e:
        weighted_mle(model, X, U, w)
    msg = str(e.value)
    assert "3 of 50" in msg and "index 17" in msg and "reward_offset" in msg and "\n" not in msg


def test_negative_weights_allowed_solve_eq_7():
    model, X, U, w = _data(n=80, order=2, seed=10)
    w = w.copy()
    w[[3, 11]] = -0.5
    Phi = model.features.transform(X)
    assert np.all(np.linalg.eigvalsh((Phi * w[:, None]).T @ Phi) > 0)  # positive definite weighted Gram
    fit = weighted_mle(model, X, U, w, negative_weights="allow")
    scale = np.abs(w[:, None] * model.score(fit.params, X, U)).sum(axis=0)
    assert np.all(np.abs(fit.estimating_function()) <= 1e-10 * scale)
    # the root is the maximiser of the (still concave) weighted log-likelihood
    fun, jac, params = _neg_wll(model, X, U, w)
    opt = optimize.minimize(fun, np.zeros(3), jac=jac, method="BFGS", options={"gtol": 1e-10 * w.sum()})
    np.testing.assert_allclose(fit.params, params(opt.x), rtol=1e-6, atol=1e-6)


def test_negative_weights_with_indefinite_gram():
    model, X, U, w = _data(n=30, order=1, seed=11)
    w = -w
    w[0] = 1e-3
    w[1] = 2 * np.abs(w).sum()  # positive sum, but sum w phi phi^T is indefinite
    Phi = model.features.transform(X)
    assert np.linalg.eigvalsh((Phi * w[:, None]).T @ Phi).min() < 0
    with pytest.raises(InvalidWeightsError) as e:
        weighted_mle(model, X, U, w, negative_weights="allow")
    assert "reward_offset" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("option", ["allow", "raise"])
def test_all_zero_weights(option):
    model, X, U, _ = _data(n=10, seed=12)
    with pytest.raises(InvalidWeightsError) as e:
        weighted_mle(model, X, U, np.zeros(10), negative_weights=option)
    assert "\n" not in str(e.value)


def test_negative_sum_with_allow():
    model, X, U, w = _data(n=10, seed=13)
    with pytest.raises(InvalidWeightsError):
        weighted_mle(model, X, U, -w, negative_weights="allow")


def test_unknown_negative_weights_option():
    model, X, U, w = _data(n=10, seed=14)
    with pytest.raises(ParameterError) as e:
        weighted_mle(model, X, U, w, negative_weights="alow")
    assert "Did you mean 'allow'" in str(e.value)


# ----------------------------------------------------------------------------- input errors
@pytest.mark.parametrize("which", ["X", "U", "w"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_inputs(which, bad):
    model, X, U, w = _data(n=20, seed=15)
    arrays = {"X": X.copy(), "U": U.copy(), "w": w.copy()}
    arrays[which][7] = bad
    with pytest.raises(NonFiniteError) as e:
        weighted_mle(model, arrays["X"], arrays["U"], arrays["w"])
    msg = str(e.value)
    assert re.search(r"index \(?7\b", msg) and "\n" not in msg


def test_shape_mismatch():
    model, X, U, w = _data(n=20, seed=16)
    for args in [(X, U[:-1], w), (X, U, w[:-1]), (X, U, np.stack([w, w])), (X[:, [0, 0]], U, w)]:
        with pytest.raises(ShapeError) as e:
            weighted_mle(model, *args)
        assert "\n" not in str(e.value)


def test_action_dimension_mismatch():
    model, X, U, w = _data(n=20, d_u=2, seed=17)
    with pytest.raises(ShapeError):
        weighted_mle(model, X, U[:, :1], w)


@pytest.mark.parametrize("x_value", [0.0, 1.3])
def test_rank_deficient_identical_states(x_value):
    model = LinearGaussianPolicy(Polynomial(order=1))
    rng = np.random.default_rng(18)
    with pytest.raises(RankDeficientError) as e:
        weighted_mle(model, np.full(30, x_value), rng.normal(size=30), rng.uniform(1, 2, size=30))
    assert "\n" not in str(e.value)


def test_rank_deficient_two_distinct_states_for_a_cubic():
    model = LinearGaussianPolicy(Polynomial(order=3))
    rng = np.random.default_rng(19)
    X = np.tile([-1.0, 2.0], 20)
    with pytest.raises(RankDeficientError) as e:
        weighted_mle(model, X, rng.normal(size=40), rng.uniform(1, 2, size=40))
    assert "\n" not in str(e.value)


def test_rank_deficient_on_the_positive_weight_rows():
    # Distinct states exist, but every row with positive weight has the same state.
    model = LinearGaussianPolicy(Polynomial(order=1))
    rng = np.random.default_rng(20)
    X = rng.normal(size=20)
    X[:10] = 0.5
    w = np.zeros(20)
    w[:10] = 1.0
    with pytest.raises(RankDeficientError):
        weighted_mle(model, X, rng.normal(size=20), w)


def test_rank_deficient_with_negative_weights_allowed():
    model = LinearGaussianPolicy(Polynomial(order=3))
    rng = np.random.default_rng(21)
    X = np.tile([-1.0, 2.0], 20)
    w = rng.uniform(1, 2, size=40)
    w[0] = -0.1
    with pytest.raises((RankDeficientError, InvalidWeightsError)):
        weighted_mle(model, X, rng.normal(size=40), w, negative_weights="allow")


def test_fewer_positive_weight_samples_than_parameters():
    model = LinearGaussianPolicy(Polynomial(order=2))
    rng = np.random.default_rng(22)
    w = np.zeros(20)
    w[[2, 9]] = 1.0  # 2 informative samples, 3 parameters
    with pytest.raises(ParameterError) as e:
        weighted_mle(model, rng.normal(size=20), rng.normal(size=20), w)
    assert "\n" not in str(e.value)


def test_fewer_samples_than_parameters_with_learned_variance():
    # order 1 with a learned variance has 3 parameters; 2 samples fit the line exactly and
    # leave nothing to estimate the variance from.
    model = LinearGaussianPolicy(Polynomial(order=1), learn_variance=True)
    assert model.n_params == 3
    rng = np.random.default_rng(23)
    with pytest.raises(ParameterError) as e:
        weighted_mle(model, rng.normal(size=2), rng.normal(size=2), np.ones(2))
    assert "\n" not in str(e.value)
