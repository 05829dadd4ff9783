"""Model-based and hybrid WLPS (section 5.1) against closed forms and Monte Carlo."""

import math

import numpy as np
import pytest

from wlps._validation import ParameterTypeError
from wlps.envs import lqg_truth
from wlps.envs.lqg import LQGTask
from wlps.features import Identity, Polynomial
from wlps.models import DynamicsFitResult, LinearDynamics
from wlps.policies import LinearGaussianPolicy
from wlps.rollout import LQGSampler
from wlps.search.model_based import (
    ModelBasedWLPS,
    ModelCritic,
    QuadraticReward,
    action_nodes,
    augmented_sample,
    eq14_root,
    model_q,
    simulated_q,
)
from wlps.search.proximal import ProximalWLPS

POLICY = LinearGaussianPolicy(Polynomial(1), variance=0.5)


def _fit(A, B, b, W):
    """A DynamicsFitResult with given (A, B, b, W): the model itself, no estimation."""
    A, B, b, W = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, b, W))
    d_x, d_u = B.shape
    m = LinearDynamics(d_x, d_u)
    C = np.vstack([b.reshape(1, d_x), A.T, B.T])
    return DynamicsFitResult(model=m, params=C.T.ravel(), noise_cov=W, nobs=10, cond=1.0, llf=0.0,
                             Z=np.zeros((10, C.shape[0])), resid=np.zeros((10, d_x)))


def test_closed_form_q_is_the_lqg_truth_in_1d():
    p = np.array([0.1, -0.5])
    q = model_q(_fit(1.0, 1.0, 0.0, 0.25), QuadraticReward(c=10.0), POLICY, p, 0.99)
    al, ga, de = lqg_truth.policy_value_coefficients(p, 0.99, 10.0)
    x, u = np.array([[0.3], [-1.0], [2.0]]), np.array([[0.2], [0.5], [-1.0]])
    y = (x + u)[:, 0]
    want = 10 - x[:, 0] ** 2 - u[:, 0] ** 2 + 0.99 * (al * (y * y + 0.25) + ga * y + de)
    np.testing.assert_allclose(q(x, u), want, rtol=1e-12)


def test_closed_form_q_matches_vectorised_simulation_in_2d():
    A = np.array([[0.9, 0.2], [-0.1, 0.8]])
    B = np.array([[1.0], [0.5]])
    fit = _fit(A, B, [0.1, -0.2], [[0.2, 0.05], [0.05, 0.1]])
    policy = LinearGaussianPolicy(Identity(d_x=2), variance=0.3)
    p = np.array([0.05, -0.4, -0.2])                                    # k, K (1 x 2)
    reward = QuadraticReward(np.diag([1.0, 0.5]), 0.7, c=2.0)
    beta = 0.9
    X = np.array([[0.5, -0.3], [-1.0, 1.0], [0.0, 0.0]])
    U = np.array([[0.2], [-0.4], [1.0]])
    closed = model_q(fit, reward, policy, p, beta)(X, U)
    mc, se = simulated_q(fit, reward, policy, p, beta, X, U, horizon=250, n_rollouts=1500,
                         rng=np.random.Generator(np.random.SFC64(11)))
    trunc = beta**251 / (1 - beta) * 50                                 # generous bound on the tail
    assert np.all(np.abs(closed - mc) < 4 * se + trunc), (closed, mc, se)


def test_action_nodes_integrate_cubics_exactly():
    policy = LinearGaussianPolicy(Identity(d_x=1), variance=0.4, d_u=2)
    p = np.array([0.3, -0.5, -0.1, 0.2])
    X = np.array([[0.7], [-1.2]])
    nodes, w = action_nodes(policy, p, X)
    mu = policy.mean(p, X)
    s2 = 0.4
    for i in range(2):
        u = nodes[i]
        e = u - mu[i]
        np.testing.assert_allclose(w @ u, mu[i], atol=1e-12)
        np.testing.assert_allclose((w[:, None, None] * e[:, :, None] * e[:, None, :]).sum(0), s2 * np.eye(2),
                                   atol=1e-12)
        assert abs(w @ (e[:, 0] ** 3)) < 1e-12 and abs(w @ (e[:, 0] ** 2 * e[:, 1])) < 1e-12


def _stationary_sequences(theta, R, n, seed, c=10.0):
    m, v = lqg_truth.stationary_state_moments(theta[0], theta[1])
    task = LQGTask(reward_offset=c, initial_mean=float(m), initial_sd=math.sqrt(float(v)), carry_over=False)
    z = np.random.Generator(np.random.SFC64(seed)).standard_normal((R, 2 * n + 1))
    X, U, Rw, *_ = task.rollout(np.tile(theta, (R, 1)), z)
    return X, U, Rw


def test_hybrid_root_equals_model_free_root_in_expectation_even_with_a_wrong_model():
    from wlps.returns import discounted_returns

    theta = np.array([0.0, -0.5])
    R, n = 300, 400
    X, U, Rw = _stationary_sequences(theta, R, n, seed=21)
    reward = QuadraticReward(c=10.0)
    right = model_q(_fit(1.0, 1.0, 0.0, 0.25), reward, POLICY, theta, 0.99)
    wrong = model_q(_fit(0.7, 1.3, 0.2, 0.5), reward, POLICY, theta, 0.99)    # a misspecified Q_hat
    roots = {"free": [], "right": [], "wrong": []}
    for r in range(R):
        Q = discounted_returns(Rw[r], 0.99)
        roots["free"].append(POLICY.fit_weighted(X[r], U[r], Q, negative="solve")[0])
        for name, q in (("right", right), ("wrong", wrong)):
            Xa, Ua, wa = augmented_sample(POLICY, theta, X[r], U[r], Q, q, "hybrid", center=False)
            roots[name].append(POLICY.fit_weighted(Xa, Ua, wa, negative="solve")[0])
    free = np.array(roots["free"])
    for name in ("right", "wrong"):
        d = np.array(roots[name]) - free                                   # paired differences
        se = d.std(axis=0, ddof=1) / math.sqrt(R)
        assert np.all(np.abs(d.mean(axis=0)) < 4 * se), (name, d.mean(axis=0), se)
    # with the right model the hybrid removes most of the noise of the model-free root
    assert np.std(np.array(roots["right"])[:, 1]) < 0.5 * np.std(free[:, 1])


def test_model_based_estimating_function_is_steins_lemma():
    theta = np.array([0.1, -0.6])
    X, U, _ = _stationary_sequences(theta, 1, 50, seed=3)
    X, U = X[0][:, None], U[0][:, None]
    q = model_q(_fit(1.0, 1.0, 0.0, 0.25), QuadraticReward(c=10.0), POLICY, theta, 0.99)
    Xa, Ua, wa = augmented_sample(POLICY, theta, X, U, None, q, "model_based")
    g = wa @ POLICY.score(theta, Xa, Ua)
    al, ga, _ = lqg_truth.policy_value_coefficients(theta, 0.99, 10.0)
    mu = POLICY.mean(theta, X)[:, 0]
    dq = -2 * mu + 0.99 * (2 * al * (X[:, 0] + mu) + ga)                 # d/du Q(x, u) at u = mu
    # E_u[A_hat psi] = E_u[A_hat (u - mu)] phi / s2 = dQ/du(x, mu) phi  (Stein; Q quadratic in u)
    want = (dq[:, None] * POLICY.features.transform(X)).sum(axis=0)
    np.testing.assert_allclose(g, want, rtol=1e-10)


def test_eq14_root_with_the_true_model_is_the_population_wlps_root():
    theta, beta, c, n = np.array([0.2, -0.5]), 0.9, 10.0, 40
    fit = _fit(1.0, 1.0, 0.0, 0.25)
    m, v = lqg_truth.stationary_state_moments(theta[0], theta[1])
    g = np.random.Generator(np.random.SFC64(8))
    roots = []
    for _ in range(20):                                                 # 20 batches for the SE
        x1 = m + math.sqrt(v) * g.standard_normal((1000, 1))
        roots.append(eq14_root(fit, QuadraticReward(c=c), POLICY, theta, beta, x1, n=n, n_sequences=1000,
                               rng=g)[0])
    roots = np.array(roots)
    want = lqg_truth.wlps_root(theta, beta, c, horizon=n)
    se = roots.std(axis=0, ddof=1) / math.sqrt(len(roots))
    assert np.all(np.abs(roots.mean(axis=0) - want) < 4 * se), (roots.mean(axis=0), want, se)


def test_model_free_configuration_is_proximal_wlps_and_model_based_learns():
    task = LQGTask()
    critic = ModelCritic(QuadraticReward.from_task(task), memory=5)
    runs = {}
    for name, make in (("proximal", lambda: ProximalWLPS(POLICY, [0, -0.5], max_iter=15)),
                       ("model_free", lambda: ModelBasedWLPS(POLICY, [0, -0.5], critic=critic,
                                                             estimator="model_free", max_iter=15)),
                       ("model_based", lambda: ModelBasedWLPS(POLICY, [0, -0.5], critic=critic,
                                                              estimator="model_based", max_iter=15))):
        runs[name] = make().run(LQGSampler(task, POLICY, 200, np.random.Generator(np.random.SFC64(4))))
    np.testing.assert_array_equal(runs["proximal"].params_path(), runs["model_free"].params_path())
    assert runs["model_based"].stop_reason == "max_iter"
    with pytest.raises(ParameterTypeError, match="critic must be a ModelCritic"):
        ModelBasedWLPS(POLICY, [0, -0.5], estimator="hybrid")


def test_hybrid_starts_model_free_and_runs_on_a_simulated_polynomial_critic():
    from wlps.models import PolynomialDynamics

    task = LQGTask()
    critic = ModelCritic(QuadraticReward.from_task(task), dynamics=PolynomialDynamics(2), method="simulated",
                         horizon=30, n_rollouts=4)
    runs = {}
    for est in ("model_free", "hybrid"):
        s = ModelBasedWLPS(POLICY, [0, -0.5], critic=critic, estimator=est, max_iter=3,
                           rng=np.random.Generator(np.random.SFC64(1)))
        runs[est] = (s, s.run(LQGSampler(task, POLICY, 200, np.random.Generator(np.random.SFC64(2)))))
    free, hyb = runs["model_free"][1], runs["hybrid"][1]
    # no earlier batch at the first iteration: no model, and the hybrid step is the model-free one
    np.testing.assert_array_equal(free.history[0].new_params, hyb.history[0].new_params)
    assert hyb.stop_reason == "max_iter" and not np.array_equal(free.params_path(), hyb.params_path())
    assert runs["hybrid"][0].model_fit_.model == PolynomialDynamics(2)


def test_the_closed_form_critic_refuses_a_non_affine_policy_at_construction():
    critic = ModelCritic(QuadraticReward(c=10.0))
    quadratic = LinearGaussianPolicy(Polynomial(2), variance=0.5)
    with pytest.raises(ParameterTypeError, match="affine in x"):
        ModelBasedWLPS(quadratic, [0, -0.5, 0], critic=critic, estimator="hybrid")
    ModelBasedWLPS(quadratic, [0, -0.5, 0], critic=critic, estimator="model_free")  # needs no model
    learned = LinearGaussianPolicy(Polynomial(1), variance=0.5, learn_variance=True)
    with pytest.raises(ValueError, match="fixed variance"):
        ModelBasedWLPS(learned, [0, -0.5, 0.5], critic=critic, estimator="model_based")
