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
    """The contrast: the weighted log-likelihood alone (wll) never keeps the linear family, which
    the IC chooses: poly2 nests poly1, so on every sample its fit's likelihood is at least as
    large (ties have probability zero). The IC keeps poly1 more often by 3 SEs of the difference."""
    wll = _final_winners(TARGETS["poly1"], "wll")
    ic = _final_winners(TARGETS["poly1"], "ic")
    k = NAMES.index("poly1")
    assert np.sum(wll == k) == 0, np.bincount(wll, minlength=len(MODELS))
    p_ic = np.mean(ic == k)
    assert p_ic > 3 * np.sqrt(p_ic * (1 - p_ic) / REPLICATES), np.bincount(ic, minlength=len(MODELS))


# ----------------------------------------------------------------------------- CartPole-v1
def _cartpole_sampler(env, n, rng, seen):
    """A sampler on one CartPole-v1 run that keeps each batch in ``seen``."""
    state = None

    def sample(policy):
        nonlocal state
        batch, state = rollout(env, policy, n, rng, state=state)
        seen.append(batch)
        return batch
    return sample


def _q_reference(batch, beta):
    """Q_i = r_i + beta Q_{i+1} within an episode, Q_i = r_i at an episode's (or the batch's) last
    step: eq. 7 written as the plain recursion, independent of wlps.returns."""
    r, stop = batch.rewards, batch.terminated | batch.truncated
    q = np.empty_like(r)
    nxt = 0.0
    for i in range(r.size - 1, -1, -1):
        nxt = r[i] + (0.0 if (stop[i] or i == r.size - 1) else beta * nxt)
        q[i] = nxt
    return q


def test_softmax_wlps_solves_eq7_on_each_cartpole_batch():
    """Every update is the root of the estimating equation (7), sum_i Q_i psi(x_i, u_i) = 0, on the
    batch that the previous policy generated, with Q from episode boundaries; rewards are +1 at
    every step, so Q^beta > 0 without an offset (the paper's weights)."""
    env = gym.make("CartPole-v1")
    model = SoftmaxPolicy(Identity(d_x=4), n_actions=2)
    seen = []
    sample = _cartpole_sampler(env, 300, np.random.default_rng(0), seen)
    res = WLPS(model, model.initial_params(), beta=0.95, max_iter=3).run(lambda p: sample(model.bind(p)))
    assert res.stop_reason == "max_iter" and res.n_iter == 3 == len(seen)
    path = res.params_path()
    assert any(b.terminated.any() for b in seen)  # the boundaries matter on these batches
    for t, (b, h) in enumerate(zip(seen, res.history)):
        assert h.n_negative == 0 and h.q_min > 0
        Q = _q_reference(b, 0.95)
        terms = Q[:, None] * model.score(path[t + 1], b.X, b.U)
        # at the root the terms cancel to the Newton tolerance; off it, to nowhere near
        assert np.linalg.norm(terms.sum(axis=0)) <= 1e-6 * np.abs(terms).sum(), (t, terms.sum(axis=0))
        assert not np.allclose(path[t + 1], path[t])
    env.close()


def test_selecting_wlps_chooses_among_softmax_families_on_cartpole():
    """At every iteration each family's score is eq. 12 (normalised weights) of its weighted fit
    on the batch, and the winner, whose parameters the next batch is sampled with, is the argmax."""
    from wlps.estimation import weighted_mle
    from wlps.selection import ic

    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(1)
    first, _ = rollout(env, SoftmaxPolicy(Identity(d_x=4), 2).bind(np.zeros(5)), 300, rng)
    # families and sizes from one spec, standardized and fitted on a first batch
    # the smallest family last: a search that kept its first candidate would fail below
    fams = feature_families("fourier:8,rbf:10,poly:1-2", first.X, seed=3)
    models = [SoftmaxPolicy(f, 2) for _, f in fams]
    search = SelectingWLPS(models, models[0].initial_params(), beta=0.95, max_iter=2,
                           names=[nm for nm, _ in fams])
    seen = []
    res = search.run(_cartpole_sampler(env, 300, rng, seen))
    assert res.stop_reason == "max_iter" and res.scores.shape == (2, 4)
    for t, b in enumerate(seen):
        Q = _q_reference(b, 0.95)
        fits = [weighted_mle(m, b.X, b.U, Q) for m in models]
        np.testing.assert_allclose(res.scores[t], [ic(f, weights="normalized") for f in fits], rtol=1e-6)
        assert res.winners[t] == np.argmax(res.scores[t]) != 0
    best = fits[res.winners[-1]]
    np.testing.assert_allclose(res.params, best.params, rtol=1e-5, atol=1e-6)
    env.close()
