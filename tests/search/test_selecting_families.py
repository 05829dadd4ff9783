"""Algorithm 2 across feature families, and the softmax policy in the WLPS loop on CartPole-v1.

The selection problem has a known answer. States are uniform on [-1, 1]^2, one step per
episode, and the reward ``exp(-(u - f(x))^2 / (2 s^2))`` of a target mean action f. With
``beta = 0`` the weights are the rewards, and for a Gaussian policy of mean mu and variance
sigma^2 the reward-weighted conditional law of u is Gaussian with mean
``mu + sigma^2 / (sigma^2 + s^2) (f - mu)``: from mu = 0 the weighted fit aims at a multiple of
f, so a family that contains f is correctly specified. The IC (eq. 12) should pick the smallest
such family; the test requires it to do so more often than choosing at random would, by 3
standard errors of the count under random choice.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from wlps.features import RBF, Fourier, Identity, TotalDegreePolynomial, feature_families
from wlps.policies import LinearGaussianPolicy, SoftmaxPolicy
from wlps.rollout import Batch, rollout
from wlps.search.selecting import SelectingWLPS
from wlps.search.wlps import WLPS

FAMILIES = {"poly1": TotalDegreePolynomial(1, d_x=2), "poly2": TotalDegreePolynomial(2, d_x=2),
            "rbf": RBF.grid(2, 3, bandwidth=0.5), "fourier": Fourier.grid(2, 2)}
MODELS = [LinearGaussianPolicy(f, variance=0.5) for f in FAMILIES.values()]
NAMES = tuple(FAMILIES)
TARGETS = {  # each exactly representable by its family, and not by the others
    "poly1": lambda X: 1.5 * (0.5 + 1.5 * X[:, 0] - X[:, 1]),
    "rbf": lambda X: FAMILIES["rbf"].transform(X) @ (1.5 * np.array([0, 2, -2, 1.5, -1, 2.5, -2, 1, 2, -1.5])),
    "fourier": lambda X: FAMILIES["fourier"].transform(X) @ (1.5 * np.array([0.5, 0, 1, -1, 0.5, 0, -1, 0.5, 1])),
}
REPLICATES = 20
REWARD_WIDTH2 = 0.5  # s^2


def _bandit(target, n, rng):
    """A sampler for ``PolicySearch.run``: n one-step episodes of the contextual bandit."""
    def sample(policy):
        X = rng.uniform(-1.0, 1.0, size=(n, 2))
        U = policy.model.sample(policy.params, X, rng)
        r = np.exp(-((U[:, 0] - target(X)) ** 2) / (2.0 * REWARD_WIDTH2))
        ends = np.ones(n, dtype=bool)
        return Batch(X=X, U=U, rewards=r, terminated=ends, truncated=~ends, next_state=X[-1])
    return sample


def _final_winners(target, criterion, n=300, iterations=3):
    out = []
    for r in range(REPLICATES):
        rng = np.random.default_rng([2012, r])
        search = SelectingWLPS(MODELS, MODELS[0].initial_params(), beta=0.0, criterion=criterion,
                               names=NAMES, max_iter=iterations)
        res = search.run(_bandit(target, n, rng))
        assert res.stop_reason == "max_iter"
        out.append(res.model_index)
    return np.array(out)


def _beats_chance(correct: int) -> bool:
    """More correct picks than random choice among the families, by 3 SE of its Binomial count."""
    p0 = 1.0 / len(MODELS)
    return correct >= REPLICATES * p0 + 3.0 * np.sqrt(REPLICATES * p0 * (1.0 - p0))


@pytest.mark.parametrize("truth", list(TARGETS))
def test_the_ic_selects_the_family_of_the_target(truth):
    winners = _final_winners(TARGETS[truth], "ic")
    correct = int(np.sum(winners == NAMES.index(truth)))
    assert _beats_chance(correct), (truth, np.bincount(winners, minlength=len(MODELS)))


def test_without_the_penalty_a_larger_family_wins_a_linear_target():
    """The contrast: the weighted log-likelihood alone (wll) rarely keeps the linear family,
    which the IC chooses, because the larger families fit the sampling noise too."""
    winners = _final_winners(TARGETS["poly1"], "wll")
    assert not _beats_chance(int(np.sum(winners == NAMES.index("poly1"))))


# ----------------------------------------------------------------------------- CartPole-v1
def _cartpole_sampler(env, n, rng):
    state = None

    def sample(policy):
        nonlocal state
        batch, state = rollout(env, policy, n, rng, state=state)
        return batch
    return sample


def test_softmax_wlps_runs_on_cartpole():
    """Rewards are +1 at every step, so Q^beta > 0 without an offset (the paper's weights)."""
    env = gym.make("CartPole-v1")
    model = SoftmaxPolicy(Identity(d_x=4), n_actions=2)
    rng = np.random.default_rng(0)
    sample = _cartpole_sampler(env, 300, rng)
    res = WLPS(model, model.initial_params(), beta=0.95, max_iter=3).run(lambda p: sample(model.bind(p)))
    assert res.stop_reason == "max_iter" and res.n_iter == 3
    assert np.all(np.isfinite(res.params_path()))
    for h in res.history:
        assert h.n_negative == 0 and h.q_min > 0 and np.isfinite(h.n_eff) and h.n_eff > 1
        assert np.isfinite(h.info["llf"]) and np.isfinite(h.info["cond"])
        assert h.mean_reward == 1.0
    env.close()


def test_selecting_wlps_chooses_among_softmax_families_on_cartpole():
    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(1)
    first, _ = rollout(env, SoftmaxPolicy(Identity(d_x=4), 2).bind(np.zeros(5)), 300, rng)
    # families and sizes from one spec, standardized and fitted on a first batch
    fams = feature_families("poly:1-2,rbf:10,fourier:8", first.X, seed=3)
    models = [SoftmaxPolicy(f, 2) for _, f in fams]
    search = SelectingWLPS(models, models[0].initial_params(), beta=0.95, max_iter=2,
                           names=[nm for nm, _ in fams])
    res = search.run(_cartpole_sampler(env, 300, rng))
    assert res.stop_reason == "max_iter" and res.scores.shape == (2, 4)
    assert np.all(np.isfinite(res.scores)) and np.all(res.winners >= 0)
    assert np.all(np.isfinite(res.params)) and res.params.shape == (res.model.n_params,)
    env.close()
