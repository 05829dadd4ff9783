"""ParameterWLPS: WLPS on a search distribution over a controller's parameters.

Oracles: the paper learner's update is the weighted mean and weighted variance of the drawn
controllers (numpy's ``average``, written out independently); the recommended learner's step
meets its KL target by the closed-form KL of two diagonal Gaussians; the episode returns are
the discounted segment sums; on a noisy quadratic bandit both learners close most of the gap to the optimum (fixed seeds).
"""

from __future__ import annotations

import numpy as np
import pytest

from wlps._validation import ParameterError, ShapeError
from wlps.features import Identity
from wlps.policies.linear_gaussian import LinearGaussianPolicy
from wlps.rollout import Batch
from wlps.search.parameter import ParameterWLPS, search_distribution
from wlps.search.weightings import RankReturns

CTRL = LinearGaussianPolicy(Identity(d_x=2), variance=1.0, d_u=1)  # P = 3 parameters


def _batch(R, H=1):
    """A batch of len(R) segments of H rows, segment e's rewards R[e] / H each (returns R)."""
    R = np.asarray(R, dtype=float)
    n = R.size * H
    return Batch(X=np.zeros((n, 2)), U=np.zeros((n, 1)), rewards=np.repeat(R / H, H),
                 terminated=np.zeros(n, bool), truncated=np.zeros(n, bool), next_state=np.zeros(2))


def _kl(m0, v0, m1, v1):
    """KL(N(m0, diag v0) || N(m1, diag v1)), written out."""
    return 0.5 * np.sum(np.log(v1 / v0) + (v0 + (m0 - m1) ** 2) / v1 - 1.0)


def test_the_paper_learner_is_the_weighted_mean_and_variance_of_the_controllers():
    s = ParameterWLPS(CTRL, [0.5, -1.0, 2.0], episodes=12, rng=np.random.default_rng(0), variance=0.04,
                      learner="paper", variance_floor=1e-8)
    T = s.ask()
    assert T.shape == (12, 3)
    R = np.random.default_rng(1).uniform(0.5, 3.0, 12)  # positive: the paper's Q_e = R_e
    s.tell(_batch(R))
    mu = np.average(T, axis=0, weights=R)
    var = np.average((T - mu) ** 2, axis=0, weights=R)
    np.testing.assert_allclose(s.mean_, mu, rtol=1e-12)
    np.testing.assert_allclose(s.variance_, var, rtol=1e-10)
    np.testing.assert_allclose(s.result().params, mu, rtol=1e-12)


def test_the_draws_follow_the_search_distribution():
    """ask() draws N(mu, diag s^2): sample means within 4 SE, variances within 4 SE."""
    M = 4000
    s = ParameterWLPS(CTRL, [1.0, 0.0, -2.0], episodes=M, rng=np.random.default_rng(2), variance=0.25)
    T = s.ask()
    np.testing.assert_array_equal(T, s.ask())  # the same table until tell()
    se_mean = np.sqrt(0.25 / M)
    assert np.all(np.abs(T.mean(axis=0) - [1.0, 0.0, -2.0]) < 4 * se_mean)
    se_var = 0.25 * np.sqrt(2.0 / (M - 1))
    assert np.all(np.abs(T.var(axis=0, ddof=1) - 0.25) < 4 * se_var)


def test_the_episode_returns_are_discounted_segment_sums():
    s = ParameterWLPS(CTRL, episodes=3, rng=np.random.default_rng(3), beta=0.9)
    s.ask()
    rng = np.random.default_rng(4)
    r = rng.normal(size=15)
    b = Batch(X=np.zeros((15, 2)), U=np.zeros((15, 1)), rewards=r, terminated=np.zeros(15, bool),
              truncated=np.zeros(15, bool), next_state=np.zeros(2))
    s.tell(b)
    want = [sum(0.9 ** t * r[5 * e + t] for t in range(5)) for e in range(3)]
    np.testing.assert_allclose(s.episode_returns, want, rtol=1e-12)


@pytest.mark.parametrize("kl", [0.05, 0.5])
def test_the_recommended_step_meets_its_kl_target(kl):
    s = ParameterWLPS(CTRL, [0.2, 0.1, -0.3], episodes=30, rng=np.random.default_rng(5), variance=0.09, kl=kl)
    m0, v0 = s.mean_, s.variance_
    T = s.ask()
    R = -np.sum((T - [1.0, -1.0, 0.5]) ** 2, axis=1)  # any sign
    rec = s.tell(_batch(R))
    got = _kl(m0, v0, s.mean_, s.variance_)
    assert got == pytest.approx(rec.info["step_kl"], rel=1e-9)
    # brentq's xtol 1e-3 on ln kappa, and the KL of a small step ~ kappa^-2: within 0.2 % of
    # its target (seeds 5-9 at kl .01-1: at most 0.07 %)
    assert got == pytest.approx(kl, rel=2e-3)
    # the step moves the mean towards the better controllers
    assert np.linalg.norm(s.mean_ - [1.0, -1.0, 0.5]) < np.linalg.norm(m0 - [1.0, -1.0, 0.5])


@pytest.mark.parametrize("learner, opts", [("recommended", {"kl": 0.05, "average_from": 0.9}),
                                            ("paper", {"weighting": RankReturns(0.0), "variance_floor": 1e-3})])
def test_both_learners_climb_a_noisy_quadratic_bandit(learner, opts):
    """R(theta) = -|theta - theta*|^2 + N(0, 0.01), 20 controllers per iteration, 80 iterations:
    the final mean closes at least 80 % of the start's gap (|theta*|^2 = 2.33) and the search
    distribution has shrunk. Not "converges": both shrink their variance before the mean
    arrives (largest coordinate error 0.04-0.44 over seeds 6, 8, 9; docs/gymnasium.md)."""
    star = np.array([0.8, -0.5, 1.2])
    rng = np.random.default_rng(6)
    s = ParameterWLPS(CTRL, episodes=20, rng=np.random.default_rng(7), variance=0.1, learner=learner,
                      max_iter=80, **opts)
    while not s.done:
        T = s.ask()
        s.tell(_batch(-np.sum((T - star) ** 2, axis=1) + 0.1 * rng.standard_normal(20)))
    gap = np.sum((s.result().params - star) ** 2)
    assert gap < 0.2 * np.sum(star**2), gap
    assert np.all(s.variance_ < 0.1)
    assert s.stop_reason == "max_iter" and len(s.result().history) == 80


def test_bad_input_gets_typed_errors():
    rng = np.random.default_rng(0)
    with pytest.raises(ParameterError, match="learn_variance=False"):
        ParameterWLPS(LinearGaussianPolicy(Identity(d_x=2), learn_variance=True), episodes=4, rng=rng)
    with pytest.raises(ParameterError, match="episodes"):
        ParameterWLPS(CTRL, episodes=1, rng=rng)
    with pytest.raises(ParameterError, match="weighting"):
        ParameterWLPS(CTRL, episodes=4, rng=rng, weighting=RankReturns(0.0))
    with pytest.raises(ShapeError):
        ParameterWLPS(CTRL, [1.0, 2.0], episodes=4, rng=rng)
    with pytest.raises(TypeError, match="Generator"):
        ParameterWLPS(CTRL, episodes=4, rng=0)
    s = ParameterWLPS(CTRL, episodes=4, rng=rng)
    with pytest.raises(RuntimeError, match="ask"):
        s.tell(_batch(np.ones(4)))
    s.ask()
    with pytest.raises(ShapeError, match="4 equal segments"):
        s.tell(_batch(np.ones(6)))


def test_the_search_distribution_is_a_gaussian_policy_on_a_constant_state():
    h = search_distribution(5, 0.3, 1e-4)
    assert h.n_params == 10 and h.learn_variance and h.d_u == 5
    Theta, var = h.split(h.initial_params(np.arange(5.0)))
    np.testing.assert_array_equal(Theta[0], np.arange(5.0))
    np.testing.assert_array_equal(var, np.full(5, 0.3))


@pytest.mark.parametrize("autoreset", ["SAME_STEP", "NEXT_STEP"])
def test_the_whole_episodes_of_a_segment_are_the_controllers_return(autoreset):
    """CartPole: each sub-environment's segment of H = 500 rows starts at a reset; a controller
    that drops the pole after k < H steps plays the autoreset episodes after it too, and its
    return is the mean of its whole episodes, each discounted from its own start (the first,
    and each later one that ends before the segment's last row), not the undiscounted sum of
    the segment (500 for every controller, a reward of 1 per row) nor its first episode alone.
    Oracle: each controller stepped on its own env from the sub-environment's seed (gymnasium's
    sync vector env seeds sub-environment i with seed + i, and resets continue its generator),
    acting greedily for 500 transitions; the table's row e is sub-env e's, in both autoreset
    modes (NEXT_STEP's reset rows are dropped by the sampler)."""
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    from wlps.policies.softmax import SoftmaxPolicy
    from wlps.rollout import VectorEnvSampler

    M, beta, H = 3, 0.97, 500
    model = SoftmaxPolicy(Identity(d_x=4), n_actions=2)
    s = ParameterWLPS(model, episodes=M, rng=np.random.default_rng(8), variance=1.0, beta=beta)
    T = s.ask()
    envs = gym.make_vec("CartPole-v1", M, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": AutoresetMode[autoreset]})
    try:
        batch = VectorEnvSampler(envs, model, M * H, np.random.default_rng(9), action_noise=False)(T)
    finally:
        envs.close()
    s.tell(batch)
    seed = int(np.random.default_rng(9).integers(2**31))  # the sampler's first draw: its reset seed
    want, first, counts = [], [], []
    for e in range(M):
        env = gym.make("CartPole-v1")
        x, _ = env.reset(seed=seed + e)
        rets, ret, k = [], 0.0, 0
        for t in range(H):
            x, r, term, trunc, _ = env.step(int(model.bind(T[e]).greedy(x[None])[0]))
            ret, k = ret + beta**k * r, k + 1
            if term or trunc or t == H - 1:
                if not rets or (t < H - 1):  # the first always; a later one if it ended inside
                    rets.append(ret)
                ret, k = 0.0, 0
                if term or trunc:
                    x, _ = env.reset()
        env.close()
        want.append(np.mean(rets))
        first.append(rets[0])
        counts.append(len(rets))
    assert max(counts) > 1  # some controller drops the pole and plays more whole episodes
    np.testing.assert_allclose(s.episode_returns, want, rtol=1e-12)
    assert not np.allclose(s.episode_returns, first)  # the first episode alone would differ


def test_the_recommended_result_is_the_average_of_the_late_means():
    """average_from 0.5 of 4 iterations: the reported controller is the mean of the search
    distribution's means after updates 2, 3 and 4 (ProximalWLPS's averaging_start), not the
    last mean, nor an average that includes the variances."""
    s = ParameterWLPS(CTRL, episodes=8, rng=np.random.default_rng(10), variance=0.04, kl=0.1,
                      average_from=0.5, max_iter=4)
    means = []
    while not s.done:
        T = s.ask()
        s.tell(_batch(-np.sum((T - 1.0) ** 2, axis=1)))
        means.append(s.mean_)
    np.testing.assert_allclose(s.result().params, np.mean(means[1:], axis=0), rtol=1e-12)
    assert not np.allclose(s.result().params, means[-1], rtol=1e-3)


def test_a_bad_start_or_weighting_is_refused_by_name_at_construction():
    """Not a NaN "U" error at the first tell, nor numpy's float cast or "'str' object is not
    callable" from inside WLPS's update."""
    from wlps._validation import NonFiniteError, ParameterTypeError

    rng = np.random.default_rng(0)
    with pytest.raises(NonFiniteError, match="start"):
        ParameterWLPS(CTRL, [np.nan, 0.0, 0.0], episodes=4, rng=rng)
    with pytest.raises(ParameterTypeError, match="start"):
        ParameterWLPS(CTRL, ["a", "b", "c"], episodes=4, rng=rng)
    with pytest.raises(ParameterTypeError, match="weighting.*RankReturns"):
        ParameterWLPS(CTRL, episodes=4, rng=rng, learner="paper", weighting="rank")


def test_mirrored_draws_are_antithetic_pairs_of_the_search_distribution():
    """mirrored=True: rows 2j and 2j+1 sum to 2 mu, and each half is a draw of N(mu, diag s^2)
    (means and variances within 4 SE)."""
    M, mu = 4000, np.array([1.0, 0.0, -2.0])
    s = ParameterWLPS(CTRL, mu, episodes=M, rng=np.random.default_rng(12), variance=0.25, mirrored=True)
    T = s.ask()
    np.testing.assert_array_equal(T, s.ask())  # the same table until tell()
    np.testing.assert_allclose(T[0::2] + T[1::2], np.broadcast_to(2 * mu, (M // 2, 3)), rtol=0, atol=1e-14)
    se_mean, se_var = np.sqrt(0.25 / (M // 2)), 0.25 * np.sqrt(2.0 / (M // 2 - 1))
    for half in (T[0::2], T[1::2]):
        assert np.all(np.abs(half.mean(axis=0) - mu) < 4 * se_mean)
        assert np.all(np.abs(half.var(axis=0, ddof=1) - 0.25) < 4 * se_var)


@pytest.mark.parametrize("mirrored", [True, False])
def test_mirrored_draws_cancel_the_even_part_of_the_returns_from_the_mean_step(mirrored):
    """The recommended learner's mean step is along sum_e A_e (theta_e - mu), A_e = R_e - mean(R).
    On mirrored pairs the returns' even part in (theta - mu) cancels from it, so a quadratic
    return steps the mean in the same direction as its linear part g (theta - mu) alone; with
    independent draws the curvature term changes the direction (the check can fail)."""
    mu, g = np.array([0.2, 0.1, -0.3]), np.array([1.0, -2.0, 0.5])
    H = np.array([[-3.0, 0.5, 0.0], [0.5, -1.0, 0.2], [0.0, 0.2, -2.0]])
    steps = []
    for quadratic in (True, False):
        s = ParameterWLPS(CTRL, mu, episodes=10, rng=np.random.default_rng(13), variance=0.5, kl=0.05,
                          mirrored=mirrored)
        D = s.ask() - mu
        R = D @ g + (0.5 * np.einsum("ei,ij,ej->e", D, H, D) if quadratic else 0.0)
        s.tell(_batch(R))
        steps.append(s.mean_ - mu)
    cos = steps[0] @ steps[1] / np.linalg.norm(steps[0]) / np.linalg.norm(steps[1])
    if mirrored:
        assert cos == pytest.approx(1.0, abs=1e-12)
    else:
        assert cos < 0.999


def test_mirrored_needs_an_even_number_of_episodes():
    with pytest.raises(ParameterError, match="even"):
        ParameterWLPS(CTRL, episodes=5, rng=np.random.default_rng(0), mirrored=True)
    with pytest.raises(ParameterError, match="mirrored"):
        ParameterWLPS(CTRL, episodes=4, rng=np.random.default_rng(0), mirrored="yes")
