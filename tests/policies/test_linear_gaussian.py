"""Tests of the linear-Gaussian policy's math: log-density, score, Hessian and Fisher.

References: scipy's normal log-density, central finite differences, and Monte Carlo means
over actions drawn from the policy (tolerances are 4 standard errors of the MC mean).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from wlps._validation import ParameterError, ParameterTypeError, ShapeError
from wlps.features import Identity, Polynomial
from wlps.policies import BoundPolicy, LinearGaussianPolicy
from _numdiff import central_diff  # tests/policies/_numdiff.py

# (d_x, d_u, learn_variance) with polynomial order 2
CASES = list(itertools.product([1, 2], [1, 2], [False, True]))


def _model(d_x, d_u, learn):
    return LinearGaussianPolicy(Polynomial(order=2, d_x=d_x), variance=0.7, learn_variance=learn, d_u=d_u)


def _data(model, d_x, n=15, seed=0):
    rng = np.random.default_rng(seed)
    coef = rng.normal(0.0, 0.5, size=model.n_features * model.d_u)
    params = model.initial_params(coef)
    if model.learn_variance:
        params[-model.d_u:] = rng.uniform(0.4, 1.5, size=model.d_u)
    X = rng.normal(size=(n, d_x))
    U = model.sample(params, X, rng)
    return params, X, U



# ----------------------------------------------------------------------------- layout
def test_param_layout():
    model = LinearGaussianPolicy(Polynomial(order=2), d_u=2, learn_variance=True, variance=0.3)
    assert model.n_features == 3 and model.n_params == 8
    p = model.initial_params(np.arange(6.0))
    np.testing.assert_array_equal(p, [0, 1, 2, 3, 4, 5, 0.3, 0.3])
    Theta, var = model.split(p)
    # action 0's coefficients come first, then action 1's: mean_k(x) = Theta[0,k] + Theta[1,k] x + Theta[2,k] x^2
    np.testing.assert_array_equal(Theta, [[0, 3], [1, 4], [2, 5]])
    np.testing.assert_array_equal(var, [0.3, 0.3])
    X = np.array([[0.0], [1.0], [2.0]])
    np.testing.assert_allclose(model.mean(p, X), [[0, 3], [3, 12], [10, 31]])
    assert len(model.param_names()) == model.n_params


def test_fixed_variance_layout():
    model = LinearGaussianPolicy(Polynomial(order=1), variance=0.5)
    assert model.n_params == 2
    np.testing.assert_array_equal(model.initial_params(), [0.0, 0.0])
    _, var = model.split(np.array([1.0, 2.0]))
    np.testing.assert_array_equal(var, [0.5])


def test_initial_params_copies_coef():
    model = LinearGaussianPolicy(Polynomial(order=1))
    coef = np.array([1.0, 2.0])
    p = model.initial_params(coef)
    p[0] = 99.0
    assert coef[0] == 1.0


# ----------------------------------------------------------------------------- log density
@pytest.mark.parametrize("d_x,d_u,learn", CASES)
def test_log_prob_is_the_normal_log_density(d_x, d_u, learn):
    model = _model(d_x, d_u, learn)
    params, X, U = _data(model, d_x)
    Theta, var = model.split(params)
    Phi = model.features.transform(X)
    expected = stats.norm.logpdf(U, loc=Phi @ Theta, scale=np.sqrt(var)).sum(axis=1)
    np.testing.assert_allclose(model.log_prob(params, X, U), expected, rtol=1e-12, atol=1e-12)


def test_log_prob_by_hand_order_one():
    model = LinearGaussianPolicy(Identity(), variance=0.5)
    lp = model.log_prob([1.0, -0.5], np.array([2.0]), np.array([0.3]))
    e = 0.3 - (1.0 - 0.5 * 2.0)
    np.testing.assert_allclose(lp, [-0.5 * np.log(2 * np.pi * 0.5) - e**2 / (2 * 0.5)], rtol=1e-14)


def test_log_prob_accepts_one_dimensional_states_and_actions():
    model = LinearGaussianPolicy(Polynomial(order=2))
    rng = np.random.default_rng(1)
    x, u = rng.normal(size=8), rng.normal(size=8)
    p = np.array([0.1, -0.4, 0.05])
    np.testing.assert_array_equal(model.log_prob(p, x, u), model.log_prob(p, x[:, None], u[:, None]))


# ----------------------------------------------------------------------------- derivatives
@pytest.mark.parametrize("d_x,d_u,learn", CASES)
def test_score_is_gradient_of_log_prob(d_x, d_u, learn):
    model = _model(d_x, d_u, learn)
    params, X, U = _data(model, d_x, seed=2)
    fd = central_diff(lambda p: model.log_prob(p, X, U), params, h=1e-5)
    S = model.score(params, X, U)
    assert S.shape == (X.shape[0], model.n_params)
    # central-difference error ~ h^2 * third derivative ~ 1e-10 here
    np.testing.assert_allclose(S, fd, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("d_x,d_u,learn", CASES)
def test_hessian_is_jacobian_of_score(d_x, d_u, learn):
    model = _model(d_x, d_u, learn)
    params, X, U = _data(model, d_x, seed=3)
    fd = central_diff(lambda p: model.score(p, X, U), params, h=1e-5)  # (n, p, p): d score_a / d theta_b
    H = model.hessian(params, X, U)
    assert H.shape == (X.shape[0], model.n_params, model.n_params)
    np.testing.assert_allclose(H, fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(H, np.swapaxes(H, 1, 2), rtol=0, atol=0)


def test_score_and_hessian_order_one_by_hand():
    model = LinearGaussianPolicy(Polynomial(order=1), variance=0.5)
    x, u, th = 1.5, 0.2, np.array([0.1, -0.6])
    e = u - (th[0] + th[1] * x)
    np.testing.assert_allclose(model.score(th, [x], [u]), [[e / 0.5, e * x / 0.5]], rtol=1e-14)
    np.testing.assert_allclose(model.hessian(th, [x], [u]), [[[-2.0, -2 * x], [-2 * x, -2 * x * x]]], rtol=1e-14)


# ----------------------------------------------------------------------------- Fisher
@pytest.mark.parametrize("d_x,d_u,learn", CASES)
def test_fisher_is_mean_negative_hessian(d_x, d_u, learn):
    """F = sum_i E_u[-K(x_i, u)]: Monte Carlo over M action draws per state, 4 SE tolerance."""
    model = _model(d_x, d_u, learn)
    params, X, _ = _data(model, d_x, n=6, seed=4)
    rng = np.random.default_rng(5)
    M = 4000
    draws = np.empty((M, model.n_params, model.n_params))
    Xrep = np.repeat(X, M, axis=0)
    U = model.sample(params, Xrep, rng)
    negH = -model.hessian(params, Xrep, U).reshape(X.shape[0], M, model.n_params, model.n_params)
    draws = negH.sum(axis=0)  # (M, p, p): one draw of sum_i -K_i
    mc = draws.mean(axis=0)
    se = draws.std(axis=0, ddof=1) / np.sqrt(M)
    F = model.fisher(params, X)
    assert np.all(np.abs(F - mc) <= 4 * se + 1e-10)
    if not learn:  # -K does not depend on u: the MC mean is exact
        np.testing.assert_allclose(F, mc, rtol=1e-10)


@pytest.mark.parametrize("d_x,d_u,learn", CASES)
def test_fisher_is_covariance_of_score(d_x, d_u, learn):
    """Information identity: F = sum_i E_u[psi psi^T]; Monte Carlo with 4 SE tolerance."""
    model = _model(d_x, d_u, learn)
    params, X, _ = _data(model, d_x, n=6, seed=6)
    rng = np.random.default_rng(7)
    M = 20000
    U = model.sample(params, np.repeat(X, M, axis=0), rng)
    S = model.score(params, np.repeat(X, M, axis=0), U).reshape(X.shape[0], M, -1)
    outer = np.einsum("imp,imq->mpq", S, S)  # one draw of sum_i psi_i psi_i^T
    mc = outer.mean(axis=0)
    se = outer.std(axis=0, ddof=1) / np.sqrt(M)
    assert np.all(np.abs(model.fisher(params, X) - mc) <= 4 * se + 1e-10)


def test_fisher_analytic_blocks():
    model = LinearGaussianPolicy(Polynomial(order=2), d_u=2, learn_variance=True)
    rng = np.random.default_rng(8)
    X = rng.normal(size=9)
    p = model.initial_params(rng.normal(size=6))
    p[-2:] = [0.4, 2.0]
    Phi = np.stack([np.ones(9), X, X**2], axis=1)
    expected = np.zeros((8, 8))
    expected[:3, :3] = Phi.T @ Phi / 0.4
    expected[3:6, 3:6] = Phi.T @ Phi / 2.0
    expected[6, 6] = 9 / (2 * 0.4**2)
    expected[7, 7] = 9 / (2 * 2.0**2)
    np.testing.assert_allclose(model.fisher(p, X), expected, rtol=1e-12)


# ----------------------------------------------------------------------------- sampling
@pytest.mark.parametrize("d_u", [1, 2])
def test_sample_moments(d_u):
    model = LinearGaussianPolicy(Polynomial(order=2), variance=0.5, d_u=d_u)
    p = model.initial_params(np.linspace(-0.5, 0.5, 3 * d_u))
    x = np.full(40000, 0.7)
    U = model.sample(p, x, np.random.default_rng(9))
    mu = model.mean(p, x[:1])[0]
    # SE of the mean sqrt(var/N); SE of the sample variance ~ var sqrt(2/N)
    N = x.size
    assert np.all(np.abs(U.mean(axis=0) - mu) < 4 * np.sqrt(0.5 / N))
    assert np.all(np.abs(U.var(axis=0) - 0.5) < 4 * 0.5 * np.sqrt(2 / N))


def test_sample_uses_only_the_given_generator():
    model = LinearGaussianPolicy(Polynomial(order=1))
    X = np.linspace(-1, 1, 5)
    a = model.sample([0.0, -0.5], X, np.random.default_rng(10))
    np.random.seed(0)
    b = model.sample([0.0, -0.5], X, np.random.default_rng(10))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (5, 1)


def test_bind_acts_with_fixed_parameters():
    model = LinearGaussianPolicy(Polynomial(order=1), variance=0.5)
    coef = np.array([0.2, -0.6])
    pol = model.bind(coef)
    assert isinstance(pol, BoundPolicy)
    coef[0] = 5.0  # the bound policy holds a copy
    np.testing.assert_array_equal(pol.params, [0.2, -0.6])
    with pytest.raises(ValueError):
        pol.params[0] = 1.0  # read-only
    a = pol.act(np.array([1.0]), np.random.default_rng(11))
    b = model.sample([0.2, -0.6], np.array([[1.0]]), np.random.default_rng(11))[0]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(pol.mean([1.0]), [[-0.4]], rtol=1e-15)
    np.testing.assert_array_equal(pol.log_prob([1.0], [0.1]), model.log_prob([0.2, -0.6], [1.0], [0.1]))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), shift=st.floats(-5, 5))
def test_log_prob_depends_only_on_the_residual(seed, shift):
    # Shifting the bias and the action by the same amount changes nothing.
    model = LinearGaussianPolicy(Polynomial(order=2), variance=0.8)
    rng = np.random.default_rng(seed)
    p = rng.normal(size=3)
    X, U = rng.normal(size=7), rng.normal(size=7)
    q = p.copy()
    q[0] += shift
    np.testing.assert_allclose(model.log_prob(q, X, U + shift), model.log_prob(p, X, U), rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize("variance", [0.0, -0.5, float("nan"), float("inf")])
def test_bad_variance(variance):
    with pytest.raises(ParameterError) as e:
        LinearGaussianPolicy(Polynomial(order=1), variance=variance)
    assert "variance" in str(e.value) and "\n" not in str(e.value)


def test_bad_variance_type():
    with pytest.raises(ParameterTypeError):
        LinearGaussianPolicy(Polynomial(order=1), variance="0.5")


def test_bad_features():
    with pytest.raises(ParameterError):
        LinearGaussianPolicy("poly")


@pytest.mark.parametrize("d_u", [0, -1])
def test_bad_action_dimension(d_u):
    with pytest.raises(ParameterError):
        LinearGaussianPolicy(Polynomial(order=1), d_u=d_u)


def test_learned_variance_must_be_positive_in_params():
    model = LinearGaussianPolicy(Polynomial(order=1), learn_variance=True)
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ParameterError) as e:
            model.log_prob([0.0, 1.0, bad], [0.0], [0.0])
        assert "\n" not in str(e.value)


def test_shape_errors():
    model = LinearGaussianPolicy(Polynomial(order=1), d_u=2)
    with pytest.raises(ShapeError):
        model.split(np.zeros(3))
    with pytest.raises(ShapeError):
        model.log_prob(np.zeros(4), np.zeros(5), np.zeros((4, 2)))
    with pytest.raises(ShapeError):
        model.initial_params(np.zeros(3))
    with pytest.raises(ShapeError):
        LinearGaussianPolicy(Polynomial(order=1, d_x=2)).log_prob(np.zeros(2), np.zeros((3, 3)), np.zeros(3))


def test_bind_refuses_non_finite_params():
    with pytest.raises(ParameterError, match="finite"):
        LinearGaussianPolicy(Polynomial(1)).bind([0.0, np.nan])


# ----------------------------------------------------------------------------- action bounds
class _RecordingEnv:
    """A one-step-per-row env with a bounded Box action that keeps every action it receives."""

    def __new__(cls):
        import gymnasium as gym

        class Env(gym.Env):
            observation_space = gym.spaces.Box(-1.0, 1.0, (1,))
            action_space = gym.spaces.Box(-1.0, 1.0, (1,))

            def __init__(self):
                self.received = []

            def reset(self, *, seed=None, options=None):
                super().reset(seed=seed)
                return np.zeros(1, dtype=np.float32), {}

            def step(self, u):
                self.received.append(np.array(u, dtype=float))
                return np.zeros(1, dtype=np.float32), 0.0, False, False, {}

        return Env()


def test_bounded_actions_are_clipped_outside_the_likelihood():
    """The sample keeps the Gaussian draw (its MLE recovers a mean beyond the bound, as the
    clipped actions could not), and the env receives exactly its clip to the bounds."""
    from wlps.rollout import rollout

    model = LinearGaussianPolicy(Polynomial(order=0), variance=1.0, learn_variance=True)
    params = model.initial_params([1.5])  # mean 1.5, above the bound 1
    env = _RecordingEnv()
    b, _ = rollout(env, model.bind(params), 4000, np.random.default_rng(0))
    np.testing.assert_array_equal(np.array(env.received).reshape(-1, 1), np.clip(b.U, -1.0, 1.0))
    assert (b.U > 1.0).mean() > 0.5
    np.testing.assert_allclose(model.log_prob(params, b.X, b.U), stats.norm.logpdf(b.U[:, 0], 1.5, 1.0))
    fit, _ = model.fit_weighted(b.X, b.U, np.ones(b.n))
    se = 1.0 / np.sqrt(b.n)
    assert abs(fit[0] - 1.5) < 4 * se and abs(fit[1] - 1.0) < 4 * np.sqrt(2.0) * se



def test_complex_input_is_refused_at_every_entry_point_not_cut_to_its_real_part():
    from wlps._validation import ParameterTypeError
    from wlps.policies.softmax import SoftmaxPolicy

    X = np.linspace(-1.0, 1.0, 6)
    for model, U in ((LinearGaussianPolicy(Polynomial(order=1)), 0.3 * X),
                     (SoftmaxPolicy(Polynomial(order=1), n_actions=2), (X > 0).astype(int))):
        p = np.zeros(model.n_params)
        calls = {
            "params": lambda: model.bind(p + 1e-3j),
            "coef": lambda: model.initial_params(p + 1j),
            "weights": lambda: model.fit_weighted(X, U, np.ones(6) + 1j),
        }
        if isinstance(model, LinearGaussianPolicy):
            calls["U"] = lambda: model.log_prob(p, X, U + 1j)
        for name, call in calls.items():
            with pytest.raises(ParameterTypeError, match=f"{name} must be real"):
                call()


def test_a_learned_variance_may_not_start_below_its_floor():
    """Not a start the first fit would silently lift to the floor."""
    with pytest.raises(ParameterError, match="variance_floor"):
        LinearGaussianPolicy(Polynomial(1), variance=0.01, learn_variance=True, variance_floor=0.1)
    LinearGaussianPolicy(Polynomial(1), variance=0.01, variance_floor=0.1)  # a fixed variance has no floor
    LinearGaussianPolicy(Polynomial(1), variance=0.1, learn_variance=True, variance_floor=0.1)
