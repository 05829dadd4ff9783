"""Tests of the softmax (multinomial logistic) policy: its math and its weighted Newton M-step.

References: the log-softmax written out with scipy's logsumexp, central finite differences,
exact sums over the actions (the Fisher identity), scipy.optimize.minimize on the same weighted
objective, and Monte Carlo frequencies with tolerances of 4 standard errors.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize
from scipy.special import logsumexp

from wlps._validation import InvalidWeightsError, ParameterError, RankDeficientError, ShapeError
from wlps.estimation.mle import weighted_mle
from wlps.features import Identity, Polynomial, TotalDegreePolynomial
from wlps.policies import BoundPolicy, NotConvergedError, SoftmaxPolicy
from wlps.policies.softmax import log_softmax
from wlps.selection import select_model
from _numdiff import central_diff  # tests/policies/_numdiff.py

# (features, n_actions, reference)
CASES = [(Identity(d_x=1), 2, 0), (Identity(d_x=2), 3, 0), (TotalDegreePolynomial(2, d_x=2), 3, 1),
         (Polynomial(2), 4, 3)]


def _data(model, n=40, seed=0, scale=0.7):
    rng = np.random.default_rng(seed)
    params = rng.normal(0.0, scale, size=model.n_params)
    X = rng.normal(size=(n, model.features.d_x))
    U = model.sample(params, X, rng)
    w = rng.uniform(0.2, 2.0, size=n)
    return params, X, U, w



def _objective(model, X, U, w):
    """-sum_i w_i ln pi(u_i|x_i) / sum w, written out from the features (not through the model)."""
    Phi = model.features.transform(X)
    free = list(model.free_actions)
    a = np.asarray(U, dtype=int)

    def f(theta):
        Theta = np.zeros((model.n_features, model.n_actions))
        Theta[:, free] = theta.reshape(len(free), -1).T
        eta = Phi @ Theta
        return -(w @ (eta[np.arange(a.size), a] - logsumexp(eta, axis=1))) / w.sum()

    return f


# ----------------------------------------------------------------------------- layout
def test_param_layout_and_reference():
    model = SoftmaxPolicy(Identity(d_x=2), 3, reference=1)
    assert model.n_features == 3 and model.n_params == 6 and model.free_actions == (0, 2)
    Theta = model.split(np.arange(6.0))
    # action 0's coefficients first, then action 2's; the reference column is 0
    np.testing.assert_array_equal(Theta, [[0, 0, 3], [1, 0, 4], [2, 0, 5]])
    assert model.param_names() == ["a0:1", "a0:x0", "a0:x1", "a2:1", "a2:x0", "a2:x1"]
    np.testing.assert_array_equal(model.initial_params(), np.zeros(6))
    with pytest.raises(ShapeError):
        model.split(np.zeros(4))


@pytest.mark.parametrize("kw", [{"n_actions": 1}, {"n_actions": 3, "reference": 3},
                                {"n_actions": 2, "tol": 0.0}, {"n_actions": 2, "max_iter": 0}])
def test_invalid_settings_raise(kw):
    with pytest.raises(ParameterError):
        SoftmaxPolicy(Identity(), **kw)


def test_log_prob_by_hand():
    model = SoftmaxPolicy(Identity(), 3)
    p = np.array([0.5, -1.0, 0.2, 0.3])  # action 1: 0.5 - x; action 2: 0.2 + 0.3 x
    x = np.array([2.0])
    eta = np.array([0.0, 0.5 - 2.0, 0.2 + 0.6])
    want = eta - np.log(np.exp(eta).sum())
    for a in range(3):
        np.testing.assert_allclose(model.log_prob(p, x, [a]), [want[a]], rtol=1e-14)
    np.testing.assert_allclose(model.mean(p, x), [np.exp(want)], rtol=1e-14)


def test_log_softmax_does_not_overflow():
    out = log_softmax(np.array([[1000.0, 0.0], [-1000.0, -1001.0]]))
    np.testing.assert_allclose(out, [[0.0, -1000.0], [-np.log1p(np.exp(-1.0)), -1.0 - np.log1p(np.exp(-1.0))]])


@pytest.mark.parametrize("shape", [(50, 2), (50, 3), (4, 5, 3), (30, 40), (3, 20, 17)])
def test_log_softmax_along_any_axis_is_scipys(shape):
    """Short axes (a contiguous copy, actions first) and long ones (in place) alike."""
    from scipy.special import log_softmax as scipy_log_softmax

    x = np.random.default_rng(1).normal(scale=30.0, size=shape)
    for axis in range(-len(shape), len(shape)):
        np.testing.assert_allclose(log_softmax(x, axis=axis), scipy_log_softmax(x, axis=axis), rtol=1e-13, atol=1e-12)


def test_actions_are_checked():
    model = SoftmaxPolicy(Identity(), 3)
    X = np.zeros(3)
    p = model.initial_params()
    np.testing.assert_array_equal(model.log_prob(p, X, [0, 2, 1]), model.log_prob(p, X, [[0.0], [2.0], [1.0]]))
    for bad in ([0, 3, 1], [0, 1.5, 1], [0, -1, 1], [0, np.nan, 1]):
        with pytest.raises(ParameterError, match="action indices 0..2"):
            model.log_prob(p, X, bad)
    with pytest.raises(ShapeError):
        model.log_prob(p, X, [0, 1])


# ----------------------------------------------------------------------------- derivatives
@pytest.mark.parametrize("features,K,ref", CASES)
def test_score_is_gradient_of_log_prob(features, K, ref):
    model = SoftmaxPolicy(features, K, reference=ref)
    params, X, U, _ = _data(model, n=12, seed=2)
    fd = central_diff(lambda p: model.log_prob(p, X, U), params, h=1e-5)
    S = model.score(params, X, U)
    assert S.shape == (12, model.n_params)
    np.testing.assert_allclose(S, fd, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("features,K,ref", CASES)
def test_hessian_is_jacobian_of_score(features, K, ref):
    model = SoftmaxPolicy(features, K, reference=ref)
    params, X, U, _ = _data(model, n=12, seed=3)
    fd = central_diff(lambda p: model.score(p, X, U), params, h=1e-5)
    H = model.hessian(params, X, U)
    assert H.shape == (12, model.n_params, model.n_params)
    np.testing.assert_allclose(H, fd, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(H, np.swapaxes(H, 1, 2))


@pytest.mark.parametrize("features,K,ref", CASES)
def test_fisher_identity_by_exact_sums_over_actions(features, K, ref):
    """F = sum_i w_i E_u[psi psi^T] = -sum_i w_i K_i, with E_u an exact sum over the K actions."""
    model = SoftmaxPolicy(features, K, reference=ref)
    params, X, _, w = _data(model, n=7, seed=4)
    P = model.mean(params, X)
    n = X.shape[0]
    outer = np.zeros((model.n_params, model.n_params))
    for a in range(K):
        S = model.score(params, X, np.full(n, a))
        outer += np.einsum("i,i,ip,iq->pq", w, P[:, a], S, S)
    F = model.fisher(params, X, w)
    np.testing.assert_allclose(F, outer, rtol=1e-10, atol=1e-12)
    negH = -np.einsum("i,ipq->pq", w, model.hessian(params, X, np.zeros(n)))
    np.testing.assert_allclose(F, negH, rtol=1e-10, atol=1e-12)


# ----------------------------------------------------------------------------- the M-step
@pytest.mark.parametrize("features,K,ref", CASES)
def test_fit_matches_scipy_and_solves_the_estimating_equation(features, K, ref):
    model = SoftmaxPolicy(features, K, reference=ref)
    _, X, U, w = _data(model, n=150, seed=5)
    fit = weighted_mle(model, X, U, w)
    f = _objective(model, X, U, w)
    ref_fit = minimize(f, np.zeros(model.n_params), method="BFGS",
                       jac=lambda t: -(w @ model.score(t, X, U)) / w.sum(), options={"gtol": 1e-9})
    # BFGS stops at "precision loss" near the optimum; what counts is its gradient there
    assert np.max(np.abs(ref_fit.jac)) < 1e-7
    np.testing.assert_allclose(fit.params, ref_fit.x, rtol=0, atol=1e-5)
    assert f(np.asarray(fit.params)) <= ref_fit.fun + 1e-13  # Newton's maximum is at least as high
    np.testing.assert_allclose(fit.llf, -ref_fit.fun * w.sum(), rtol=1e-9)
    # eq. 7 at rounding level, relative to the weight mass
    assert np.max(np.abs(fit.estimating_function())) <= 1e-10 * w.sum()
    # a strict maximum: the bread is negative definite, and the sandwich is a covariance
    assert np.linalg.eigvalsh(-np.einsum("i,ipq->pq", w, model.hessian(fit.params, X, U)))[0] > 0
    cov = fit.cov_params()
    assert np.all(np.isfinite(cov)) and np.linalg.eigvalsh(cov)[0] > 0


def test_reference_action_does_not_change_the_fitted_policy():
    X = np.random.default_rng(6).normal(size=(120, 2))
    gen = SoftmaxPolicy(Identity(d_x=2), 3)
    rng = np.random.default_rng(7)
    U = gen.sample(rng.normal(size=gen.n_params), X, rng)
    w = rng.uniform(0.5, 1.5, 120)
    probs = [SoftmaxPolicy(Identity(d_x=2), 3, reference=r).bind(
        weighted_mle(SoftmaxPolicy(Identity(d_x=2), 3, reference=r), X, U, w).params).mean(X)
        for r in range(3)]
    np.testing.assert_allclose(probs[1], probs[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(probs[2], probs[0], rtol=1e-9, atol=1e-12)


MODEL = SoftmaxPolicy(Identity(d_x=2), 3)
_, X0, U0, W0 = _data(MODEL, n=60, seed=8)
FIT0 = MODEL.fit_weighted(X0, U0, W0)[0]


@settings(max_examples=25, deadline=None)
@given(st.floats(1e-6, 1e6))
def test_weight_scaling_changes_nothing(c):
    np.testing.assert_allclose(MODEL.fit_weighted(X0, U0, c * W0)[0], FIT0, rtol=1e-8, atol=1e-10)


@settings(max_examples=20, deadline=None)
@given(st.lists(st.integers(0, 3), min_size=60, max_size=60).filter(lambda r: sum(r) >= 20))
def test_integer_weights_are_repeated_rows(reps):
    reps = np.array(reps)
    idx = np.repeat(np.arange(60), reps)
    try:
        a = MODEL.fit_weighted(X0, U0, reps.astype(float))[0]
    except (NotConvergedError, RankDeficientError):  # a tiny subsample may be separable
        with pytest.raises((NotConvergedError, RankDeficientError)):
            MODEL.fit_weighted(X0[idx], U0[idx], np.ones(idx.size))
        return
    b = MODEL.fit_weighted(X0[idx], U0[idx], np.ones(idx.size))[0]
    np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-9)


def test_unit_weights_are_the_unweighted_mle_and_zero_weights_drop_rows():
    a = MODEL.fit_weighted(X0, U0, np.ones(60))[0]
    b = MODEL.fit_weighted(X0, U0, np.full(60, 3.0))[0]
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    w = W0.copy()
    w[::3] = 0.0
    keep = w > 0
    np.testing.assert_allclose(MODEL.fit_weighted(X0, U0, w)[0],
                               MODEL.fit_weighted(X0[keep], U0[keep], W0[keep])[0], rtol=1e-9, atol=1e-11)


# ----------------------------------------------------------------------------- typed errors
def test_separable_actions_have_no_finite_maximum():
    X = np.linspace(-1, 1, 30)
    U = (X > 0).astype(int)
    with pytest.raises(NotConvergedError, match="separate the actions"):
        weighted_mle(SoftmaxPolicy(Identity(), 2), X, U, np.ones(30))


def test_an_action_without_weight_has_no_finite_maximum():
    X = np.random.default_rng(9).normal(size=20)
    U = np.array([0, 1] * 10)
    w = np.where(U == 1, 0.0, 1.0)
    with pytest.raises(NotConvergedError, match="action 1 has no positive weight"):
        SoftmaxPolicy(Identity(), 3).fit_weighted(X, np.where(U == 1, 2, U), np.ones(20))
    with pytest.raises(NotConvergedError, match="action 1 has no positive weight"):
        SoftmaxPolicy(Identity(), 2).fit_weighted(X, U, w)


def test_too_few_iterations_raise():
    with pytest.raises(NotConvergedError, match="did not converge in 1 iterations"):
        SoftmaxPolicy(Identity(d_x=2), 3, max_iter=1).fit_weighted(X0, U0, W0)


@pytest.mark.parametrize("eps", [1.0, 1e-2, 1e-5, 1e-6])
def test_fit_reports_the_scaled_designs_condition_number(eps):
    """cond is that of the column-scaled sqrt|w| Phi, by numpy's SVD here, to 1e-8 whether the fit
    takes it from the weighted Gram (eps 1, 1e-2: cond ~2, ~180) or from the design's own
    singular values (eps 1e-5, 1e-6: cond ~2e5, ~2e6, where the Gram keeps too few digits)."""
    rng = np.random.default_rng(11)
    X = rng.normal(size=(300, 2))
    X[:, 1] = X[:, 0] + eps * rng.normal(size=300)
    model = SoftmaxPolicy(Identity(d_x=2), 2)
    U = model.sample(np.array([0.2, 0.5, -0.3]), X, rng)
    w = rng.uniform(0.0, 2.0, 300)
    A = np.sqrt(w)[:, None] * model.features.transform(X)
    want = np.linalg.cond(A / np.linalg.norm(A, axis=0))
    np.testing.assert_allclose(model.fit_weighted(X, U, w)[1], want, rtol=1e-8)


def test_rank_deficient_design_raises():
    X = np.column_stack([np.random.default_rng(10).normal(size=30)] * 2)  # two equal state columns
    U = np.arange(30) % 2
    with pytest.raises(RankDeficientError, match="rank deficient"):
        SoftmaxPolicy(Identity(d_x=2), 2).fit_weighted(X, U, np.ones(30))
    with pytest.raises(RankDeficientError, match="feature 'x' is zero"):
        SoftmaxPolicy(Identity(), 2).fit_weighted(np.zeros(30), U, np.ones(30))


def test_negative_weights():
    w = W0.copy()
    w[0] = -0.05  # small: the weighted likelihood keeps its maximum
    with pytest.raises(InvalidWeightsError, match="non-negative"):
        weighted_mle(MODEL, X0, U0, w)  # the default refuses negative weights
    fit = weighted_mle(MODEL, X0, U0, w, negative_weights="allow")
    assert np.max(np.abs(fit.estimating_function())) <= 1e-10 * np.abs(w).sum()
    f = _objective(MODEL, X0, U0, w)
    ref = minimize(f, np.zeros(MODEL.n_params), method="BFGS", options={"gtol": 1e-9},
                   jac=lambda t: -(w @ MODEL.score(t, X0, U0)) / w.sum())
    assert np.max(np.abs(ref.jac)) < 1e-7
    np.testing.assert_allclose(fit.params, ref.x, atol=1e-5)
    np.testing.assert_allclose(weighted_mle(MODEL, X0, U0, w, negative_weights="solve").params,
                               fit.params, atol=1e-9)
    big = W0.copy()
    big[:10] = -5.0  # the weighted likelihood is unbounded: no maximum
    assert big.sum() > 0
    with pytest.raises(InvalidWeightsError, match="no maximum|non-concave"):
        weighted_mle(MODEL, X0, U0, big, negative_weights="allow")
    with pytest.raises(InvalidWeightsError, match="sum to <= 0"):
        MODEL.fit_weighted(X0, U0, -W0)


# ----------------------------------------------------------------------------- acting
def test_sample_frequencies_are_the_probabilities():
    model = SoftmaxPolicy(Identity(), 3)
    p = np.array([0.4, -0.3, -0.6, 0.8])
    x = np.full(30000, 0.5)
    U = model.sample(p, x, np.random.default_rng(11))
    assert U.dtype.kind == "i" and U.min() >= 0 and U.max() <= 2
    probs = model.mean(p, x[:1])[0]
    freq = np.bincount(U, minlength=3) / U.size
    assert np.all(np.abs(freq - probs) <= 4 * np.sqrt(probs * (1 - probs) / U.size))
    np.testing.assert_array_equal(U, model.sample(p, x, np.random.default_rng(11)))


def test_bound_policy_acts_with_integers():
    model = SoftmaxPolicy(Identity(d_x=4), 2)
    bound = model.bind(np.array([0.0, 0.0, 0.0, 5.0, 5.0]))
    assert isinstance(bound, BoundPolicy) and not bound.params.flags.writeable
    a = bound.act(np.array([0.1, 0.0, 0.2, 0.3]), np.random.default_rng(0))
    assert type(a) is int and a in (0, 1)
    np.testing.assert_array_equal(bound.greedy(np.array([[0, 0, 1.0, 1.0], [0, 0, -1.0, -1.0]])), [1, 0])


def test_select_model_scores_softmax_candidates_by_their_parameter_count():
    """The IC penalty counts n_features (K - 1); the true (linear) model beats a larger one."""
    truth = SoftmaxPolicy(Identity(d_x=2), 3)
    rng = np.random.default_rng(12)
    X = rng.normal(size=(400, 2))
    U = truth.sample(np.array([0.5, 1.5, 0.0, -0.5, 0.0, 1.5]), X, rng)
    cands = [truth, SoftmaxPolicy(TotalDegreePolynomial(3, d_x=2), 3)]
    table = select_model(cands, X, U, np.ones(400))
    assert table.n_params == (6, 20) and table.best == 0
    wll = select_model(cands, X, U, np.ones(400), criterion="wll")
    assert wll.best == 1  # the naive criterion prefers the larger model


def test_sandwich_standard_errors_match_the_spread_of_replicate_fits():
    """With unit weights and independent rows the HC0 sandwich sd (score and hessian only) is the
    sd of the estimate over independent replicates; tolerance 4 SE of the replicate sd."""
    from wlps.estimation.covariance import replicate_sd

    model = SoftmaxPolicy(Identity(), 3)
    truth = np.array([0.3, 0.8, -0.2, -0.6])
    rng = np.random.default_rng(13)
    fits = []
    for _ in range(200):
        X = rng.normal(size=300)
        fits.append(weighted_mle(model, X, model.sample(truth, X, rng), np.ones(300), cov_type="hc0"))
    sd, se = replicate_sd(fits)
    bse = np.mean([f.bse for f in fits], axis=0)
    assert np.all(np.abs(bse - sd) <= 4 * se), (bse, sd, se)
