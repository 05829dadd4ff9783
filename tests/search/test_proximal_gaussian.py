"""The proximal WLPS step of a Gaussian policy with a learned diagonal variance, and its KL target.

References: the closed-form weighted MLE of a diagonal Gaussian (weighted least squares and
weighted residual variances); a brute-force maximisation (scipy.optimize) of the proximal
objective ``sum_i A_i ln pi'(u_i|x_i) - w_ref sum_j KL(pi(.|x'_j) || pi'(.|x'_j))``; the KL of
two diagonal Gaussians by Monte Carlo (tolerance 4 standard errors). A short seeded
InvertedPendulum run must improve on its start by more than 4 standard errors of the
evaluation returns.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize, stats

from wlps._validation import ParameterError
from wlps.features import Identity, Polynomial
from wlps.policies import LinearGaussianPolicy
from wlps.search.proximal import (
    ProximalWLPS,
    gaussian_kl,
    gaussian_proximal_step,
    proximal_variance,
    proximal_weight,
)
from wlps.search.weightings import Advantages


def _problem(seed=0, n=60, nref=40, d_u=2, signed=True):
    rng = np.random.default_rng(seed)
    model = LinearGaussianPolicy(Identity(d_x=2), variance=0.6, learn_variance=True, d_u=d_u,
                                 variance_floor=1e-4)
    params = model.initial_params(rng.normal(0, 0.5, model.n_features * d_u))
    params[-d_u:] = rng.uniform(0.3, 1.2, d_u)
    X, Xref = rng.normal(size=(n, 2)), rng.normal(size=(nref, 2))
    U = model.sample(params, X, rng)
    A = rng.normal(size=n) if signed else rng.exponential(size=n)
    return model, params, X, U, A, Xref


def _objective(model, params, X, U, A, Xref, w_ref):
    """``L(theta')`` of the module docstring of wlps.search.proximal, in closed form."""
    Theta0, var0 = model.split(params)
    mu0 = model.mean(params, Xref)

    def L(p):
        _, var = model.split(p)
        kl = 0.5 * np.sum(np.log(var / var0) + (var0 + (mu0 - model.mean(p, Xref)) ** 2) / var - 1.0)
        return A @ model.log_prob(p, X, U) - w_ref * kl
    return L


def test_learned_variance_fit_is_the_weighted_mean_and_variance():
    """Weighted MLE of a diagonal Gaussian: weighted least squares, then weighted variances."""
    rng = np.random.default_rng(1)
    model = LinearGaussianPolicy(Polynomial(order=1), learn_variance=True, d_u=2)
    X = rng.normal(size=50)
    U = np.column_stack([1.0 + 2.0 * X, -X]) + rng.normal(0, [0.5, 1.5], size=(50, 2))
    w = rng.exponential(size=50)
    p, _ = model.fit_weighted(X, U, w)
    Phi = np.column_stack([np.ones(50), X])
    W = np.diag(w)
    coef = np.linalg.solve(Phi.T @ W @ Phi, Phi.T @ W @ U)
    var = w @ (U - Phi @ coef) ** 2 / w.sum()
    np.testing.assert_allclose(p, np.concatenate([coef.T.ravel(), var]), rtol=1e-10)
    # and it is the maximiser of the weighted log-likelihood (brute force over log-variances)
    f = lambda q: -w @ model.log_prob(np.concatenate([q[:4], np.exp(q[4:])]), X, U)  # noqa: E731
    q = optimize.minimize(f, np.zeros(6), method="BFGS", options={"gtol": 1e-10}).x
    np.testing.assert_allclose(np.concatenate([q[:4], np.exp(q[4:])]), p, rtol=1e-5, atol=1e-6)


def test_proximal_variance_with_no_pseudo_samples_is_the_weighted_variance():
    rng = np.random.default_rng(2)
    A, E = rng.exponential(size=30), rng.normal(size=(30, 2))
    v = proximal_variance(A, E, np.array([1.0, 2.0]), np.zeros((5, 2)), 0.0, 1e-6)
    np.testing.assert_allclose(v, A @ E**2 / A.sum(), rtol=1e-12)


@pytest.mark.parametrize("signed", [True, False])
def test_proximal_step_maximises_the_proximal_objective(signed):
    """Means and learned variances of the step against scipy's maximiser of L(theta')."""
    model, params, X, U, A, Xref = _problem(seed=3, signed=signed)
    f = model.features
    new, _, C, _ = gaussian_proximal_step(model, params, f.transform(X), U, A, f.transform(Xref),
                                          float(np.std(A)), 2.0)
    w_ref = C * X.shape[0] / Xref.shape[0]
    L = _objective(model, params, X, U, A, Xref, w_ref)
    m = model.n_features * model.d_u
    g = lambda q: -L(np.concatenate([q[:m], np.exp(q[m:])]))  # noqa: E731
    q0 = np.concatenate([params[:m], np.log(params[m:])])
    q = optimize.minimize(g, q0, method="BFGS", options={"gtol": 1e-9}).x
    np.testing.assert_allclose(new, np.concatenate([q[:m], np.exp(q[m:])]), rtol=1e-5, atol=1e-6)
    assert L(new) >= L(params)


def test_fixed_variance_step_is_unchanged_by_the_variance_code():
    """A fixed-variance model: only the means move, by the kappa rule of proximal_weight."""
    model, params, X, U, A, Xref = _problem(seed=4)
    fixed = LinearGaussianPolicy(Identity(d_x=2), variance=0.6, d_u=2)
    p = params[:fixed.n_params]
    f = fixed.features
    new, _, C, _ = gaussian_proximal_step(fixed, p, f.transform(X), U, A, f.transform(Xref), 1.0, 2.0)
    Phi, Pref = f.transform(X), f.transform(Xref)
    n, nref = len(X), len(Xref)
    GA, Gref = (Phi * A[:, None]).T @ Phi, (n / nref) * Pref.T @ Pref
    assert C == pytest.approx(float(proximal_weight(GA, Gref, 2.0)))
    Theta0, _ = fixed.split(p)
    M = GA + C * Gref
    step = np.linalg.solve(M, (Phi * A[:, None]).T @ (U - Phi @ Theta0))
    np.testing.assert_allclose(new, (Theta0 + step).T.ravel(), rtol=1e-9)


def test_gaussian_kl_is_the_monte_carlo_kl():
    rng = np.random.default_rng(5)
    mu0, mu1 = rng.normal(size=(3, 2)), rng.normal(size=(3, 2))
    v0, v1 = np.array([0.5, 1.3]), np.array([0.8, 0.9])
    u = mu0 + np.sqrt(v0) * rng.standard_normal((40000, 3, 2))
    lr = (stats.norm.logpdf(u, mu0, np.sqrt(v0)) - stats.norm.logpdf(u, mu1, np.sqrt(v1))).sum(-1)
    per_row = lr.mean(axis=0)
    se = lr.std(axis=0).mean() / math.sqrt(lr.shape[0])
    assert abs(gaussian_kl(mu0, v0, mu1, v1) - per_row.mean()) < 4 * se


def test_kl_target_sets_the_step_kl():
    model, params, X, U, A, Xref = _problem(seed=6)
    f = model.features
    for target in (0.003, 0.03):
        new, _, _, kl = gaussian_proximal_step(model, params, f.transform(X), U, A, f.transform(Xref),
                                               1.0, 1.0, kl=target)
        Theta, var = model.split(new)
        assert kl == pytest.approx(target, rel=1e-2)
        assert gaussian_kl(model.mean(params, Xref), model.split(params)[1],
                           model.mean(new, Xref), var) == pytest.approx(kl, rel=1e-12)


def test_proximal_wlps_learns_the_variance_and_keeps_the_floor():
    model, params, X, U, A, Xref = _problem(seed=7)
    from wlps.rollout import Batch

    b = Batch(X, U, A, np.zeros(len(X), bool), np.zeros(len(X), bool), X[-1])
    s = ProximalWLPS(model, params, weighting=lambda batch: A, kl=0.5, reference="current")
    rec = s.tell(b)
    _, var = model.split(rec.new_params)
    assert np.all(var >= model.variance_floor) and not np.allclose(var, model.split(params)[1])
    assert rec.info["step_kl"] == pytest.approx(0.5, rel=1e-2)


def test_kl_end_decreases_the_step_kl_geometrically_over_the_run():
    """With kl_end, update k of a T-update run moves the policy by kl (kl_end / kl)^(k / (T - 1)):
    each recorded step KL against that closed form (to the root finder's 1 %), also for a learner
    that takes over after a model switch (continue_average, done=2)."""
    from wlps.rollout import Batch

    model, params, X, U, A, Xref = _problem(seed=7)
    b = Batch(X, U, A, np.zeros(len(X), bool), np.zeros(len(X), bool), X[-1])
    T, kl, kl_end = 4, 0.2, 0.002
    want = kl * (kl_end / kl) ** (np.arange(T) / (T - 1))
    s = ProximalWLPS(model, params, weighting=lambda batch: A, kl=kl, kl_end=kl_end,
                     reference="current", average_from=1.0, max_iter=T)
    np.testing.assert_allclose([s.tell(b).info["step_kl"] for _ in range(T)], want, rtol=1e-2)
    late = ProximalWLPS(model, params, weighting=lambda batch: A, kl=kl, kl_end=kl_end,
                        reference="current", average_from=1.0, max_iter=T - 2)
    late.continue_average(params, 0, done=2)
    np.testing.assert_allclose([late.tell(b).info["step_kl"] for _ in range(T - 2)], want[2:], rtol=1e-2)
    with pytest.raises(ParameterError, match="kl_end"):
        ProximalWLPS(model, params, kl_end=kl_end)


def test_inverted_pendulum_short_run_improves_by_more_than_its_evaluation_se():
    pytest.importorskip("mujoco", reason="InvertedPendulum-v5 needs the mujoco extra: pip install 'wlps[mujoco]'")
    from wlps.training import evaluate
    from wlps.rollout import VectorEnvSampler, make_vector_env

    model = LinearGaussianPolicy(Identity(d_x=4), variance=0.5, learn_variance=True, variance_floor=1e-3)
    start = model.initial_params()
    envs = make_vector_env("InvertedPendulum-v5", 2)
    try:
        sampler = VectorEnvSampler(envs, model, 1000, np.random.default_rng(7))
        search = ProximalWLPS(model, start, weighting=Advantages(0.995, 0.95), kl=0.01,
                              average_from=1.0, max_iter=12)
        res = search.run(sampler)
    finally:
        envs.close()
    assert res.stop_reason == "max_iter"
    before = evaluate(model.bind(start), "InvertedPendulum-v5", 20, seed=3)
    after = evaluate(model.bind(res.params), "InvertedPendulum-v5", 20, seed=3)
    se = math.hypot(before.std, after.std) / math.sqrt(20)
    assert after.mean - before.mean > 4 * se, (before.mean, after.mean, se)


def test_value_horizon_is_the_time_to_a_truncation_not_to_a_termination():
    """Constant states, reward 1, episodes that terminate after 3, 7, 12, ... steps: Q is the
    time to failure, so a value of the time to the *termination* would fit it exactly (A = 0).
    The value must be the least-squares fit of Q on (1, beta^h) with h the rows to the next
    truncation (here the end of the batch), computed independently below."""
    from wlps.returns import discounted_returns
    from wlps.search.weightings import segment_time_to_go

    beta, lens = 0.9, [3, 7, 12, 5, 9, 4]
    n = sum(lens)
    term = np.zeros(n, bool)
    term[np.cumsum(lens) - 1] = True
    term[-1] = False  # the last episode is cut by the end of the batch
    trunc = np.zeros(n, bool)
    trunc[-1] = True
    X, r = np.zeros((n, 1)), np.ones(n)
    A = Advantages(beta, 1.0, value_order=0).from_arrays(X, r, term, trunc)
    q = discounted_returns(r, beta, terminated=term, truncated=trunc)
    F = np.column_stack([np.ones(n), beta ** segment_time_to_go(n, None, trunc).astype(float)])
    expected = q - F @ np.linalg.lstsq(F, q, rcond=None)[0]
    np.testing.assert_allclose(A, expected, atol=1e-12)
    assert np.std(A) > 0.3 * np.std(q)


def test_advantages_at_round_off_are_zero_and_the_kl_step_does_not_move():
    """Reward 1 and no termination (InvertedPendulum once it balances): the value fits Q exactly,
    so the advantages are 0, not round-off that a KL-normalised step would blow up."""
    from wlps.rollout import Batch

    rng = np.random.default_rng(8)
    n = 400
    trunc = np.zeros(n, bool)
    trunc[99::100] = True
    model = LinearGaussianPolicy(Identity(d_x=2), variance=0.3, learn_variance=True)
    params = model.initial_params([0.1, -0.2, 0.3])
    X = rng.normal(size=(n, 2))
    b = Batch(X, model.sample(params, X, rng), np.ones(n), np.zeros(n, bool), trunc, X[-1])
    adv = Advantages(0.99, 0.95)
    assert np.all(adv(b) == 0.0)
    rec = ProximalWLPS(model, params, weighting=adv, kl=0.01, reference="current").tell(b)
    np.testing.assert_allclose(rec.new_params, params, atol=1e-12)


def test_a_model_switch_carries_the_learned_variance():
    from wlps.search.selecting import transfer_params

    lin = LinearGaussianPolicy(Polynomial(order=1), variance=1.0, learn_variance=True, d_u=2)
    quad = LinearGaussianPolicy(Polynomial(order=2), variance=1.0, learn_variance=True, d_u=2)
    p = lin.initial_params([0.5, -1.0, 0.2, 0.3])
    p[-2:] = [0.2, 0.05]
    X = np.linspace(-1.0, 1.0, 9)
    q = transfer_params(lin, p, quad, X)
    np.testing.assert_allclose(quad.mean(q, X), lin.mean(p, X), atol=1e-12)
    np.testing.assert_array_equal(quad.split(q)[1], [0.2, 0.05])
    fixed = LinearGaussianPolicy(Polynomial(order=2), variance=1.0, d_u=2)
    np.testing.assert_array_equal(fixed.split(transfer_params(lin, p, fixed, X))[1], [1.0, 1.0])
