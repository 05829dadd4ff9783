"""Tests of the closed-form LQG truth against independent mathematics.

Every expected value here comes from an independent route: scipy's Riccati solver, a
numerical optimiser, a Monte Carlo simulation of the chain written from the task's
definition, an algebraic identity, or a constant quoted in the spec (lqg-facts.md).
Monte Carlo tolerances are 4 standard errors, computed across independent chains (so they
account for the autocorrelation within a chain).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize

from wlps.envs import lqg_truth as lt

SU2 = 0.5  # sigma_u^2 of the paper
SW2 = 0.25  # sigma_w^2 = 0.5^2 of the paper


# ----------------------------------------------------------------------------------------
# Monte Carlo helpers, written from the task definition only
# ----------------------------------------------------------------------------------------
def _burn_in(theta, n_chains, rng, steps=300, su2=SU2, sw2=SW2):
    """States of ``n_chains`` independent chains after ``steps`` steps from x = 0."""
    x = np.zeros(n_chains)
    for _ in range(steps):
        u = theta[0] + theta[1] * x + math.sqrt(su2) * rng.standard_normal(n_chains)
        x = x + u + math.sqrt(sw2) * rng.standard_normal(n_chains)
    return x


def _chain_averages(theta, n_chains, n_steps, rng, su2=SU2, sw2=SW2):
    """Per-chain time averages of x, x^2 and x^2 + u^2 after burn-in, shape (n_chains,) each."""
    x = _burn_in(theta, n_chains, rng, su2=su2, sw2=sw2)
    sx = np.zeros(n_chains)
    sxx = np.zeros(n_chains)
    cost = np.zeros(n_chains)
    for _ in range(n_steps):
        u = theta[0] + theta[1] * x + math.sqrt(su2) * rng.standard_normal(n_chains)
        sx += x
        sxx += x * x
        cost += x * x + u * u
        x = x + u + math.sqrt(sw2) * rng.standard_normal(n_chains)
    return sx / n_steps, sxx / n_steps, cost / n_steps


def _mean_se(samples):
    samples = np.asarray(samples)
    return samples.mean(axis=0), samples.std(axis=0, ddof=1) / math.sqrt(samples.shape[0])


def _mc_G_infinite(theta, behaviour, beta, c, n_chains, n_terms, tail, rng):
    """Per-chain estimates of E[Q_i psi_theta(x_i, u_i)], i = 1..n_terms, stationary start.

    Q_i sums beta^(j-i) r_j for j = i..n_terms+tail, so it is truncated at least ``tail``
    steps ahead. Streaming identity: sum_i Q_i psi_i = sum_j r_j z_j with the trace
    z_j = beta z_{j-1} + psi_j 1[j <= n_terms].
    """
    x = _burn_in(behaviour, n_chains, rng)
    z = np.zeros((2, n_chains))
    acc = np.zeros((2, n_chains))
    for j in range(n_terms + tail):
        u = behaviour[0] + behaviour[1] * x + math.sqrt(SU2) * rng.standard_normal(n_chains)
        r = c - x * x - u * u
        z *= beta
        if j < n_terms:
            e = (u - theta[0] - theta[1] * x) / SU2
            z[0] += e
            z[1] += e * x
        acc += r * z
        x = x + u + math.sqrt(SW2) * rng.standard_normal(n_chains)
    return (acc / n_terms).T  # (n_chains, 2)


def _mc_G_horizon(theta, behaviour, beta, c, n_seq, horizon, rng):
    """Per-sequence (1/n) sum_i Q_i psi_i for independent length-n sequences from stationarity."""
    x = _burn_in(behaviour, n_seq, rng)
    X = np.empty((horizon, n_seq))
    U = np.empty((horizon, n_seq))
    for t in range(horizon):
        u = behaviour[0] + behaviour[1] * x + math.sqrt(SU2) * rng.standard_normal(n_seq)
        X[t], U[t] = x, u
        x = x + u + math.sqrt(SW2) * rng.standard_normal(n_seq)
    R = c - X * X - U * U
    Q = np.empty_like(R)
    q = np.zeros(n_seq)
    for t in range(horizon - 1, -1, -1):
        q = R[t] + beta * q
        Q[t] = q
    E = (U - theta[0] - theta[1] * X) / SU2
    return np.stack([(Q * E).mean(axis=0), (Q * E * X).mean(axis=0)], axis=1)


# ----------------------------------------------------------------------------------------
# Riccati and optimal gains
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("beta", [0.0, 0.3, 0.5, 0.9, 0.99, 0.999])
def test_riccati_residual_is_zero(beta):
    P, K = lt.discounted_riccati(beta)
    assert P > 0
    assert abs(lt.riccati_residual(P, beta)) < 1e-12 * max(1.0, P)
    # the quadratic form quoted in lqg-facts: beta P^2 + (1 - 2 beta) P - 1 = 0
    assert abs(beta * P * P + (1 - 2 * beta) * P - 1) < 1e-12 * max(1.0, P * P)
    assert K == pytest.approx(beta * P / (1 + beta * P), abs=1e-14)


@pytest.mark.parametrize(
    "beta,a,b,q,r",
    [
        (0.99, 1, 1, 1, 1),
        (0.5, 1, 1, 1, 1),
        (0.9, 1.3, 0.7, 2.0, 0.5),
        (0.95, -0.8, 2.0, 0.3, 3.0),
        (0.2, 0.5, -1.0, 1, 1),
    ],
)
def test_riccati_matches_scipy_dare(beta, a, b, q, r):
    sb = math.sqrt(beta)
    P_ref = scipy.linalg.solve_discrete_are(
        np.array([[sb * a]]), np.array([[sb * b]]), np.array([[q]]), np.array([[r]])
    )[0, 0]
    K_ref = beta * b * P_ref * a / (r + beta * b * b * P_ref)  # (R + B'PB)^-1 B'PA, discounted
    P, K = lt.discounted_riccati(beta, a, b, q, r)
    assert P == pytest.approx(P_ref, rel=1e-10, abs=1e-10)
    assert K == pytest.approx(K_ref, abs=1e-10)


@settings(max_examples=50, deadline=None)
@given(
    beta=st.floats(0.0, 0.999),
    a=st.floats(-3.0, 3.0),
    b=st.floats(0.05, 3.0),
    q=st.floats(0.01, 10.0),
    r=st.floats(0.01, 10.0),
)
def test_riccati_residual_property(beta, a, b, q, r):
    P, _ = lt.discounted_riccati(beta, a, b, q, r)
    assert P > 0
    assert abs(lt.riccati_residual(P, beta, a, b, q, r)) <= 1e-10 * max(1.0, P)


def test_gain_at_099_is_spec_constant():
    _, K = lt.discounted_riccati(0.99)
    assert abs(K - 0.6152512) < 1e-7
    np.testing.assert_allclose(lt.optimal_params(0.99), [0.0, -0.6152512], atol=1e-7)


def test_average_reward_gain_is_golden_and_argmax_of_stationary_reward():
    K = lt.average_reward_gain()
    assert abs(K - (math.sqrt(5) - 1) / 2) < 1e-15
    res = optimize.minimize_scalar(
        lambda t: -lt.stationary_reward(0.0, t, 3.0),
        bounds=(-1.99, -0.01),
        method="bounded",
        options={"xatol": 1e-10},
    )
    assert abs(res.x + K) < 1e-6
    # the discounted gain tends to it as beta -> 1
    assert abs(lt.discounted_riccati(0.999999)[1] - K) < 1e-5
    # theta0 = 0 is optimal: moving the bias off zero only lowers the reward
    assert lt.stationary_reward(0.1, -K, 3.0) < lt.stationary_reward(0.0, -K, 3.0)


def test_is_stable():
    assert lt.is_stable(-1.0) and lt.is_stable(-0.01) and lt.is_stable(-1.99)
    assert not lt.is_stable(0.0) and not lt.is_stable(-2.0) and not lt.is_stable(0.5)
    np.testing.assert_array_equal(lt.is_stable([-2.5, -1.0, 0.1]), [False, True, False])


# ----------------------------------------------------------------------------------------
# stationary reward and mean-policy cost
# ----------------------------------------------------------------------------------------
def test_stationary_reward_spec_values():
    c = 7.0
    golden = -(math.sqrt(5) - 1) / 2
    assert lt.stationary_reward(0.0, golden, c) == pytest.approx(c - 1.713525, abs=1e-6)
    assert lt.stationary_reward(0.0, -1.0, c) == pytest.approx(c - 2.0, abs=1e-12)
    assert lt.stationary_reward(0.0, -0.3, c) == pytest.approx(c - 2.1029, abs=1e-4)
    assert lt.mean_policy_cost(0.0, -(math.sqrt(5) - 1) / 2) == pytest.approx(0.40451, abs=1e-5)


@pytest.mark.parametrize("theta", [(0.0, -0.618), (0.4, -0.3), (-0.5, -1.3)])
def test_stationary_reward_and_moments_vs_monte_carlo(theta):
    rng = np.random.default_rng(20120101)
    c = 2.0
    mx, mxx, cost = _chain_averages(theta, 2000, 1000, rng)
    mean, var = lt.stationary_state_moments(*theta)
    m_hat, m_se = _mean_se(mx)
    assert abs(m_hat - mean) < 4 * m_se
    xx_hat, xx_se = _mean_se(mxx)
    assert abs(xx_hat - (var + mean**2)) < 4 * xx_se
    eta_hat, eta_se = _mean_se(c - cost)
    eta = lt.stationary_reward(*theta, c)
    assert abs(eta_hat - eta) < 4 * eta_se
    if theta[0] != 0:
        # the (theta0/theta1)^2 term is resolved by the simulation
        assert (theta[0] / theta[1]) ** 2 > 10 * eta_se


@pytest.mark.parametrize("theta", [(0.0, -0.618), (0.4, -0.3), (-0.5, -1.3)])
def test_mean_policy_cost_vs_monte_carlo(theta):
    rng = np.random.default_rng(7)
    _, _, cost = _chain_averages(theta, 2000, 1000, rng, su2=0.0)
    hat, se = _mean_se(cost)
    assert abs(hat - lt.mean_policy_cost(*theta)) < 4 * se


def test_excess_mean_policy_cost():
    opt = lt.optimal_params(0.99)
    assert lt.excess_mean_policy_cost(opt[0], opt[1], 0.99) == pytest.approx(0.0, abs=1e-14)
    t1 = np.array([-2.5, -2.0, -1.0, -0.618, 0.0, 0.3, np.inf])
    out = lt.excess_mean_policy_cost(0.0, t1, 0.99)
    assert out.shape == t1.shape
    assert np.all(np.isposinf(out[[0, 1, 4, 5, 6]]))
    ref = lt.mean_policy_cost(0.0, opt[1])
    assert out[2] == pytest.approx(lt.mean_policy_cost(0.0, -1.0) - ref, abs=1e-14)
    assert out[3] == pytest.approx(lt.mean_policy_cost(0.0, -0.618) - ref, abs=1e-14)
    grid = lt.excess_mean_policy_cost(np.array([[0.0], [0.2]]), np.array([-0.5, -0.7]), 0.99)
    assert grid.shape == (2, 2) and np.all(np.isfinite(grid)) and np.all(grid[1] > grid[0])
    assert not np.any(np.isnan(lt.excess_mean_policy_cost(np.inf, -0.5, 0.99)))


# ----------------------------------------------------------------------------------------
# expected estimating function, root and fixed point
# ----------------------------------------------------------------------------------------
def test_G_spec_example_values():
    # lqg-facts quotes (theta_1, theta_0) order; ours is (theta_0, theta_1)
    th = np.array([0.0, -0.3])
    G = lt.expected_estimating_function(th, th, 0.99, 0.0)
    np.testing.assert_allclose(G, [0.0, -3.4324], atol=1e-4)
    th = np.array([0.1, -0.9])
    G = lt.expected_estimating_function(th, th, 0.99, 0.0)
    np.testing.assert_allclose(G, [-0.2442, 1.0623], atol=1e-4)


@pytest.mark.parametrize(
    "theta,behaviour",
    [
        ((0.0, -0.3), (0.0, -0.3)),
        ((0.1, -0.9), (0.1, -0.9)),
        ((0.3, -0.5), (0.1, -0.9)),
        ((-0.2, -1.2), (0.2, -0.6)),
    ],
)
def test_G_infinite_horizon_vs_monte_carlo_beta09(theta, behaviour):
    # beta = 0.9: truncation 0.9^300 ~ 2e-14; the closed form is the same for every beta
    rng = np.random.default_rng(int(1000 * (theta[1] + 3 * behaviour[1])) % 2**32)
    theta, behaviour = np.array(theta), np.array(behaviour)
    c = 1.5
    per = _mc_G_infinite(theta, behaviour, 0.9, c, n_chains=3000, n_terms=200, tail=300, rng=rng)
    hat, se = _mean_se(per)
    exact = lt.expected_estimating_function(theta, behaviour, 0.9, c)
    assert np.all(np.abs(hat - exact) < 4 * se), (hat, se, exact)


@pytest.mark.parametrize(
    "theta,behaviour", [((0.1, -0.9), (0.1, -0.9)), ((0.3, -0.5), (0.1, -0.9))]
)
def test_G_infinite_horizon_vs_monte_carlo_beta099(theta, behaviour):
    # beta = 0.99: truncation 0.99^1500 ~ 3e-7 of Q, negligible against the standard error
    rng = np.random.default_rng(99)
    theta, behaviour = np.array(theta), np.array(behaviour)
    # c centres the rewards: it reduces the variance and (at theta = behaviour) leaves G unchanged
    c = 1.7
    per = _mc_G_infinite(theta, behaviour, 0.99, c, n_chains=10000, n_terms=200, tail=1500, rng=rng)
    hat, se = _mean_se(per)
    exact = lt.expected_estimating_function(theta, behaviour, 0.99, c)
    assert np.all(np.abs(hat - exact) < 4 * se), (hat, se, exact)


@pytest.mark.parametrize(
    "theta,behaviour,resolved",
    [((0.0, -0.3), (0.0, -0.3), False), ((0.3, -0.5), (0.1, -0.9), True)],
)
def test_G_horizon_vs_monte_carlo(theta, behaviour, resolved):
    rng = np.random.default_rng(200)
    theta, behaviour = np.array(theta), np.array(behaviour)
    c = 1.7
    per = _mc_G_horizon(theta, behaviour, 0.99, c, n_seq=20000, horizon=200, rng=rng)
    hat, se = _mean_se(per)
    exact = lt.expected_estimating_function(theta, behaviour, 0.99, c, horizon=200)
    assert np.all(np.abs(hat - exact) < 4 * se), (hat, se, exact)
    if resolved:
        # off-policy, the truncation effect is resolved: the infinite-horizon value is rejected
        inf = lt.expected_estimating_function(theta, behaviour, 0.99, c)
        assert np.max(np.abs(inf - exact) / se) > 4


def test_horizon_moments_tend_to_infinite_horizon():
    # the truncation bias of the average over i = 1..n is O(1 / (n (1 - beta)))
    beh = [0.1, -0.8]
    inf = lt.expected_moments(beh, 0.5, 2.0)
    d = []
    for n in (1000, 2000, 4000):
        m = lt.expected_moments(beh, 0.5, 2.0, horizon=n)
        d.append(
            np.max(np.abs(m.q_phi_phi - inf.q_phi_phi)) + np.max(np.abs(m.q_u_phi - inf.q_u_phi))
        )
    assert d[2] < 1e-2
    assert d[0] / d[1] == pytest.approx(2.0, rel=1e-2)
    assert d[1] / d[2] == pytest.approx(2.0, rel=1e-2)
    # horizon = 1: Q_1 = r_1, so E[Q phi phi^T] = E[r phi phi^T]; check E[r] = stationary reward
    m1 = lt.expected_moments(beh, 0.5, 2.0, horizon=1)
    assert m1.q_phi_phi[0, 0] == pytest.approx(lt.stationary_reward(*beh, 2.0), rel=1e-12)


def test_policy_value_coefficients():
    b0, b1, beta, c = 0.3, -0.7, 0.9, 2.0
    # one reward: V_1(x) = E_u[c - x^2 - u^2] = c - su2 - (b0 + b1 x)^2 - x^2
    alpha, gamma, delta = lt.policy_value_coefficients([b0, b1], beta, c, horizon=1)
    assert alpha == pytest.approx(-(1 + b1**2)) and gamma == pytest.approx(-2 * b0 * b1)
    assert delta == pytest.approx(c - SU2 - b0**2)
    # finite-horizon values converge geometrically to the infinite-horizon closed form
    inf = np.array(lt.policy_value_coefficients([b0, b1], beta, c))
    fin = np.array(lt.policy_value_coefficients([b0, b1], beta, c, horizon=400))
    np.testing.assert_allclose(fin, inf, rtol=1e-12)
    # Bellman equation V(x) = E_u[r] + beta E[V(x')], x' ~ N((1 + b1) x + b0, su2 + sw2), at 3 states
    for x in (-1.5, 0.0, 2.0):
        m, s2 = (1 + b1) * x + b0, SU2 + SW2
        ev = inf[0] * (m * m + s2) + inf[1] * m + inf[2]
        lhs = inf[0] * x * x + inf[1] * x + inf[2]
        assert lhs == pytest.approx(c - SU2 - (b0 + b1 * x) ** 2 - x * x + beta * ev, rel=1e-12)


def test_G_is_affine_in_theta_with_moments():
    beh = np.array([0.1, -0.9])
    m = lt.expected_moments(beh, 0.99, 4.0)
    for th in ([0.0, 0.0], [0.3, -0.2], [-1.0, 2.0]):
        G = lt.expected_estimating_function(np.array(th), beh, 0.99, 4.0)
        np.testing.assert_allclose(G, (m.q_u_phi - m.q_phi_phi @ th) / SU2, rtol=1e-12, atol=1e-9)
    ths = np.array([[0.0, 0.0], [0.3, -0.2]])
    assert lt.expected_estimating_function(ths, beh, 0.99, 4.0).shape == (2, 2)
    root = lt.wlps_root(beh, 0.99, 4.0)
    G = lt.expected_estimating_function(root, beh, 0.99, 4.0)
    np.testing.assert_allclose(G, 0.0, atol=1e-10)


@pytest.mark.parametrize("horizon", [None, 200])
def test_G_at_behaviour_does_not_depend_on_c(horizon):
    th = np.array([0.2, -0.7])
    g0 = lt.expected_estimating_function(th, th, 0.99, 0.0, horizon=horizon)
    for c in (1.0, 10.0, -5.0):
        g = lt.expected_estimating_function(th, th, 0.99, c, horizon=horizon)
        np.testing.assert_allclose(g, g0, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("c", [0.0, 10.0])
def test_fixed_point_is_discounted_optimum(c):
    fp = lt.wlps_fixed_point(0.99, c)
    np.testing.assert_allclose(fp, lt.optimal_params(0.99), atol=1e-6)
    # it is a fixed point of the WLPS map, whatever c (as long as E[Q phi phi^T] is invertible)
    np.testing.assert_allclose(lt.wlps_root(fp, 0.99, c), fp, atol=1e-6)


def test_fixed_point_other_betas_and_joint_root():
    for beta in (0.5, 0.9):
        np.testing.assert_allclose(lt.wlps_fixed_point(beta), lt.optimal_params(beta), atol=1e-8)
    # solving G(theta; theta) = 0 jointly from theta0 != 0 gives theta0 = 0 (the symmetry claim)
    sol = optimize.root(
        lambda th: lt.expected_estimating_function(th, th, 0.99, 0.0), x0=[0.3, -0.4], tol=1e-12
    )
    assert sol.success
    np.testing.assert_allclose(sol.x, lt.optimal_params(0.99), atol=1e-6)


def test_fixed_point_horizon_200_spec_value():
    fp = lt.wlps_fixed_point(0.99, 10.0, horizon=200)
    assert fp[0] == 0.0
    assert abs(fp[1] - (-0.61386)) < 1e-4
    np.testing.assert_allclose(lt.wlps_fixed_point(0.99, 0.0, horizon=200), fp, atol=1e-9)
    th = np.array([0.0, fp[1]])
    G = lt.expected_estimating_function(th, th, 0.99, 10.0, horizon=200)
    np.testing.assert_allclose(G, 0.0, atol=1e-8)


@pytest.mark.parametrize("horizon", [None, 200])
def test_root_moves_towards_optimum(horizon):
    c = 10.0  # positive weights
    weak = lt.wlps_root([0.0, -0.3], 0.99, c, horizon=horizon)
    strong = lt.wlps_root([0.0, -1.0], 0.99, c, horizon=horizon)
    assert weak[1] < -0.3
    assert strong[1] > -1.0
    assert abs(weak[0]) < 1e-12 and abs(strong[0]) < 1e-12
    # a bias is shrunk toward 0
    biased = lt.wlps_root([0.5, -0.6], 0.99, c, horizon=horizon)
    assert 0.0 < biased[0] < 0.5


# ----------------------------------------------------------------------------------------
# input validation
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "call,name",
    [
        (lambda: lt.discounted_riccati(1.5), "beta"),
        (lambda: lt.discounted_riccati(1.0), "beta"),
        (lambda: lt.discounted_riccati(-0.1), "beta"),
        (lambda: lt.discounted_riccati(float("nan")), "beta"),
        (lambda: lt.discounted_riccati("0.9"), "beta"),
        (lambda: lt.discounted_riccati(0.9, q=0.0), "q"),
        (lambda: lt.discounted_riccati(0.9, r=-1.0), "r"),
        (lambda: lt.optimal_params(2.0), "beta"),
        (lambda: lt.stationary_state_moments(0.0, 0.5), "theta1"),
        (lambda: lt.stationary_state_moments(0.0, -1.0, sigma_u2=0.0), "sigma_u2"),
        (lambda: lt.stationary_reward(0.0, -2.5, 1.0), "theta1"),
        (lambda: lt.stationary_reward(0.0, -0.5, float("inf")), "c"),
        (lambda: lt.mean_policy_cost(0.0, 0.0), "theta1"),
        (lambda: lt.mean_policy_cost(0.0, -0.5, sigma_w2=-1.0), "sigma_w2"),
        (lambda: lt.excess_mean_policy_cost(0.0, -0.5, 1.0), "beta"),
        (lambda: lt.expected_estimating_function([0, -0.5], [0, 0.5], 0.99, 1.0), "behaviour"),
        (lambda: lt.expected_estimating_function([0, -0.5, 1], [0, -0.5], 0.99, 1.0), "theta"),
        (lambda: lt.expected_estimating_function([0, -0.5], [0, -0.5, 0], 0.99, 1.0), "behaviour"),
        (lambda: lt.expected_moments([0, -0.5], 0.99, 1.0, horizon=0), "horizon"),
        (lambda: lt.expected_moments([0, -0.5], 0.99, 1.0, horizon=2.5), "horizon"),
        (lambda: lt.wlps_root([0, -0.5], 1.2, 1.0), "beta"),
        (lambda: lt.wlps_fixed_point(0.99, horizon=-3), "horizon"),
        (lambda: lt.expected_moments([np.nan, -0.5], 0.99, 1.0), "behaviour"),
    ],
)
def test_bad_input_raises_value_error_naming_argument(call, name):
    # a value out of its domain is a ValueError, a wrong type (e.g. a string) a TypeError; both
    # are wlps errors whose message starts with the argument's name
    with pytest.raises((ValueError, TypeError), match=rf"^{name}\b"):
        call()


def test_error_message_format():
    with pytest.raises(ValueError, match=r"^beta must be a finite number in \[0, 1\); got 1\.5\.$"):
        lt.discounted_riccati(1.5)
