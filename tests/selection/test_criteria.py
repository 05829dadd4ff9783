"""Criteria (eq. 12) and select_model against hand computations and known-order data."""

import functools
import math

import numpy as np
import pytest

from wlps import LinearGaussianPolicy, ParameterError, Polynomial, weighted_mle
from wlps.selection import aic, criterion_from_llf, ic, select_model, wll


def _norm_logpdf(u, mu, var):
    return -0.5 * (math.log(2 * math.pi * var) + (u - mu) ** 2 / var)


def test_ic_hand_computed():
    # three points, order-0 model (a constant mean), fixed variance 0.5
    X = np.array([0.0, 1.0, 2.0])
    U = np.array([1.0, 2.0, 4.0])
    w = np.array([1.0, 2.0, 1.0])
    model = LinearGaussianPolicy(Polynomial(0), variance=0.5)
    fit = weighted_mle(model, X, U, w)
    mu = (1 * 1 + 2 * 2 + 1 * 4) / 4.0  # weighted mean = 2.25
    assert fit.params[0] == pytest.approx(mu)
    llf = sum(wi * _norm_logpdf(ui, mu, 0.5) for wi, ui in zip(w, U))
    n, m = 3, 1
    assert wll(fit) == pytest.approx(llf)
    assert ic(fit, weights="raw") == pytest.approx(llf - 0.5 * m * math.log(n))
    # normalized: w' = n w / sum w = (0.75, 1.5, 0.75)
    llf_norm = sum(0.75 * wi * _norm_logpdf(ui, mu, 0.5) for wi, ui in zip(w, U))
    assert ic(fit) == pytest.approx(llf_norm - 0.5 * m * math.log(n))
    assert aic(fit) == pytest.approx(llf_norm - m)


def test_criterion_counts_learned_variance():
    rng = np.random.default_rng(0)
    X = rng.normal(size=50)
    U = 0.3 * X + rng.normal(size=50)
    w = np.ones(50)
    fixed = weighted_mle(LinearGaussianPolicy(Polynomial(1)), X, U, w)
    learned = weighted_mle(LinearGaussianPolicy(Polynomial(1), learn_variance=True), X, U, w)
    assert fixed.n_params == 2 and learned.n_params == 3
    assert wll(learned) - ic(learned) == pytest.approx(1.5 * math.log(50))


def test_normalized_ic_invariant_to_reward_scale_raw_is_not():
    rng = np.random.default_rng(1)
    X = rng.normal(size=200)
    U = -0.6 * X + np.sqrt(0.5) * rng.normal(size=200)
    Q = rng.uniform(50, 150, size=200)
    models = [LinearGaussianPolicy(Polynomial(k)) for k in (1, 2, 3)]
    a = select_model(models, X, U, Q, "ic")
    b = select_model(models, X, U, 7.5 * Q, "ic")
    np.testing.assert_allclose(a.scores, b.scores, rtol=1e-12)
    raw = functools.partial(ic, weights="raw")
    ra = select_model(models, X, U, Q, raw).scores
    rb = select_model(models, X, U, 7.5 * Q, raw).scores
    # the raw fit term scales with Q; its penalty does not
    assert not np.allclose(ra, rb, rtol=1e-3)


def test_ic_recovers_known_order_and_wll_overfits():
    """Known order-2 policy, uniform weights, n = 200, 200 seeded replicates.

    BIC-type consistency: each unneeded parameter passes the (1/2) ln 200 = 2.65 penalty with
    probability P(chi2_1 > ln 200) ~ 0.021, so P(k=2) >= ~0.93 and the binomial SE over 200
    replicates is ~0.018: the 0.90 floor is ~1.7 SE below the expectation.
    """
    models = [LinearGaussianPolicy(Polynomial(k)) for k in (1, 2, 3, 4, 5)]
    ic_pick, wll_pick = [], []
    for seed in range(200):
        rng = np.random.default_rng(1000 + seed)
        X = rng.normal(size=200)
        U = 0.1 - 0.6 * X + 0.4 * X**2 + np.sqrt(0.5) * rng.normal(size=200)
        w = np.ones(200)
        ic_pick.append(select_model(models, X, U, w, "ic").best + 1)
        wll_pick.append(select_model(models, X, U, w, "wll").best + 1)
    ic_pick = np.array(ic_pick)
    assert np.mean(ic_pick == 2) >= 0.90
    assert np.all(np.array(wll_pick) == 5)  # nested models: the WLL can only grow


def test_select_model_table_and_errors():
    rng = np.random.default_rng(2)
    X = rng.normal(size=100)
    U = -0.5 * X + rng.normal(size=100)
    models = [LinearGaussianPolicy(Polynomial(k)) for k in (1, 2)]
    t = select_model(models, X, U, np.ones(100), "ic")
    assert t.names == ("order 1", "order 2")
    assert t.best_fit is t.fits[t.best]
    assert "best" in str(t)
    with pytest.raises(ParameterError, match="Did you mean 'ic'"):
        select_model(models, X, U, np.ones(100), "icc")
    with pytest.raises(ParameterError, match="at least one candidate"):
        select_model([], X, U, np.ones(100))
    with pytest.raises(ParameterError, match="weights must be one of"):
        criterion_from_llf("ic", 1.0, 2, 10, 10.0, weights="scaled")


def test_select_model_names_must_match_the_models():
    from wlps import LinearGaussianPolicy, Polynomial, select_model
    from wlps._validation import ParameterError

    X = np.linspace(-1, 1, 50)
    with pytest.raises(ParameterError, match="one entry per model"):
        select_model([LinearGaussianPolicy(Polynomial(k)) for k in (1, 2)], X, -0.5 * X, np.ones(50),
                     names=["only one"])
