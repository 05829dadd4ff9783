"""Tests of the weightings, the recommended WLPS and the baselines.

The math is checked against identities (GPOMDP without a baseline is the estimating function
of eq. 7; eNAC recovers an exact linear model; the proximal update is the weighted MLE of the
augmented sample and its metric is positive definite; advantages are offset-invariant), every
batched form against its per-trial class, and the learning against the closed-form LQG truth
(lqg_truth) with loose, seeded bounds.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wlps._validation import InvalidWeightsError, ParameterError
from wlps.envs import lqg_truth as lt
from wlps.envs.lqg import LQGEnv, LQGTask
from wlps.estimation.mle import weighted_mle
from wlps.experiments.bench_learning import _exploration_rngs, default_methods, run_batched
from wlps.features import Polynomial
from wlps.policies import LinearGaussianPolicy
from wlps.returns import discounted_returns
from wlps.rollout import Batch, GymEpisodeSampler, LQGEpisodeSampler, LQGSampler, lqg_episodes
from wlps.search.baselines import CMAES, ENAC, GPOMDP, PGPE, RWR, BatchedMethod, MissingDependencyError, PoWER
from wlps.search.baselines.gradient import enac_gradient, gpomdp_gradient
from wlps.search.baselines.pgpe import pgpe_update
from wlps.search.baselines.power import power_update
from wlps.search.baselines.registry import METHODS
from wlps.search.batched import trial_rng
from wlps.search.proximal import ProximalWLPS, proximal_direction, proximal_weight
from wlps.search.weightings import (
    Advantages,
    DiscountedReturns,
    ExponentialReturns,
    RankReturns,
    ShiftedReturns,
    ess_fraction,
    segment_time_to_go,
)
from wlps.search.wlps import WLPS

MODEL = LinearGaussianPolicy(Polynomial(order=1), variance=0.5)
TASK = LQGTask()  # the paper's protocol: c = 10, carried-over chain
OPT = lt.optimal_params(0.99)
OPT_COST = float(lt.mean_policy_cost(OPT[0], OPT[1]))


def cost(params):
    """Mean-policy cost, +inf when unstable."""
    return float(lt.excess_mean_policy_cost(params[0], params[1], 0.99)) + OPT_COST


def lqg_batch(n=200, seed=0, coef=(0.0, -0.5), c=10.0):
    z = np.random.default_rng(seed).standard_normal((1, 2 * n + 1))
    X, U, R, xn, _, _ = LQGTask(reward_offset=c).rollout(np.array([coef]), z)
    return Batch(X=X[0][:, None], U=U[0][:, None], rewards=R[0], terminated=np.zeros(n, bool),
                 truncated=np.zeros(n, bool), next_state=xn)


def explore_rng(i, seed=0):
    return trial_rng(seed, i).spawn(1)[0]


# ---------------------------------------------------------------------------- the weightings
def test_shifted_weights_are_nonnegative_with_a_zero():
    w = ShiftedReturns()(lqg_batch(c=0.0))
    assert w.min() == 0.0 and np.all(w >= 0)


@pytest.mark.parametrize("rule,target", [("ess", 0.3), ("ess", 0.8), ("kl", 0.5)])
def test_exponential_weights_meet_their_target(rule, target):
    wt = ExponentialReturns(rule=rule, target=target)
    w = wt(lqg_batch())
    assert np.all(w > 0) and w.max() == 1.0
    if rule == "ess":
        assert ess_fraction(w) == pytest.approx(target, abs=1e-8)
    else:
        p = w / w.sum()
        assert np.sum(p * np.log(p * p.size)) == pytest.approx(target, abs=1e-8)


def test_exponential_and_rank_weights_ignore_reward_offset_and_scale():
    b = lqg_batch(c=0.0)
    moved = Batch(b.X, b.U, 3.0 * b.rewards + 7.0, b.terminated, b.truncated, b.next_state)
    # with beta = 0 the weights see the rewards themselves: an affine map must not matter
    for wt in (ExponentialReturns(beta=0.0), RankReturns(beta=0.0), RankReturns(beta=0.0, kind="log")):
        np.testing.assert_allclose(wt(moved), wt(b), rtol=1e-9, atol=1e-12)
    assert np.all(RankReturns()(b) > 0)


def test_rank_log_weights_select_the_best_half():
    w = RankReturns(kind="log").transform(np.arange(10.0))
    assert np.all(w[:5] == 0) and np.all(np.diff(w[5:]) > 0)


def test_time_to_go_counts_rows_left_in_each_segment():
    trunc = np.zeros(7, bool)
    trunc[2] = True
    np.testing.assert_array_equal(segment_time_to_go(7, truncated=trunc), [3, 2, 1, 4, 3, 2, 1])


def test_advantages_remove_the_reward_offset_exactly():
    """c enters Q_i as c (1 - beta^h)/(1 - beta), which the value features span."""
    b0, b10 = lqg_batch(c=0.0, seed=3), lqg_batch(c=10.0, seed=3)
    for lam in (1.0, 0.9):
        np.testing.assert_allclose(Advantages(lam=lam)(b10), Advantages(lam=lam)(b0), atol=1e-8)


@settings(max_examples=25, deadline=None)
@given(scale=st.floats(0.1, 10.0), offset=st.floats(-20.0, 20.0), lam=st.sampled_from([1.0, 0.9, 0.5]))
def test_advantages_are_equivariant_to_an_affine_reward_change(scale, offset, lam):
    b = lqg_batch(c=0.0, seed=11)
    moved = Batch(b.X, b.U, scale * b.rewards + offset, b.terminated, b.truncated, b.next_state)
    np.testing.assert_allclose(Advantages(lam=lam)(moved), scale * Advantages(lam=lam)(b),
                               atol=1e-7 * scale * (1 + offset**2))


def test_advantages_at_lam_one_are_q_minus_the_fitted_value():
    b = lqg_batch(seed=4)
    adv = Advantages(lam=1.0)
    Q = discounted_returns(b.rewards, 0.99)
    F = adv.value_features(b.X, segment_time_to_go(b.n))
    V = F @ np.linalg.lstsq(F, Q, rcond=None)[0]
    np.testing.assert_allclose(adv(b), Q - V, atol=1e-7)
    # the GAE recursion telescopes to the same weights as lam -> 1
    np.testing.assert_allclose(Advantages(lam=1.0 - 1e-12)(b), adv(b), atol=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_plain_wlps_cannot_use_signed_advantages(seed):
    """Without a metric, signed weights summing to ~0 either stop WLPS or throw it far away."""
    search = WLPS(MODEL, [0.0, -0.5], weighting=Advantages(), max_iter=5)
    rec = search.tell(lqg_batch(seed=seed))
    assert rec.n_negative > 0
    assert search.stop_reason == "negative_weights" or np.abs(rec.new_params).max() > 100


# ---------------------------------------------------------------------- the recommended WLPS
def test_proximal_update_is_the_weighted_mle_of_the_augmented_sample():
    b, ref = lqg_batch(seed=6), lqg_batch(seed=7)
    theta = np.array([0.05, -0.55])
    A = Advantages()(b)
    Phi, Pref = MODEL.features.transform(b.X), MODEL.features.transform(ref.X)
    GA, Gref = (Phi * A[:, None]).T @ Phi, Pref.T @ Pref
    C = proximal_weight(GA, Gref, 7.0 * A.std())
    assert np.all(np.linalg.eigvalsh(GA + C * Gref) > 0)
    d = proximal_direction(Phi, b.U[:, 0] - Phi @ theta, A, Gref, C)
    fit = weighted_mle(MODEL, np.vstack([b.X, ref.X]), np.vstack([b.U, MODEL.mean(theta, ref.X)]),
                       np.concatenate([A, np.full(ref.n, C)]), negative_weights="allow")
    np.testing.assert_allclose(fit.params, theta + d, atol=1e-10)
    assert np.linalg.norm(fit.estimating_function()) < 1e-8  # eq. 7 on the augmented sample


def test_proximal_weight_restores_positive_definiteness():
    Gref = np.eye(2)
    GA = np.diag([-50.0, 3.0])  # strongly indefinite signed Gram
    C = proximal_weight(GA, Gref, 4.0)
    assert np.linalg.eigvalsh(GA + C * Gref).min() == pytest.approx(2.0)


def test_recommended_wlps_converges_on_a_short_budget():
    for i in range(4):
        r = ProximalWLPS(MODEL, [0.0, -0.5], max_iter=80).run(LQGSampler(TASK, MODEL, 200, trial_rng(1, i)))
        assert r.stop_reason == "max_iter"
        assert abs(r.params[1] - OPT[1]) < 0.06
        assert cost(r.params) < 1.03 * OPT_COST


def test_recommended_wlps_recovers_from_a_strong_gain():
    for i in range(2):
        r = ProximalWLPS(MODEL, [0.0, -1.5], max_iter=60).run(LQGSampler(TASK, MODEL, 200, trial_rng(2, i)))
        assert cost(r.params) < 0.5 * (cost([0.0, -1.5]) + OPT_COST)


def test_recommended_wlps_reports_the_average_and_samples_with_the_iterate():
    s = ProximalWLPS(MODEL, [0.0, -0.5], max_iter=8, average_from=0.5)
    r = s.run(LQGSampler(TASK, MODEL, 200, trial_rng(0, 0)))
    path = r.params_path()
    np.testing.assert_allclose(r.params, path[4:].mean(axis=0))
    np.testing.assert_allclose(s.ask(), path[-1])


def test_recommended_wlps_takes_a_learned_variance_and_refuses_a_bad_kl():
    s = ProximalWLPS(LinearGaussianPolicy(Polynomial(1), learn_variance=True), [0.0, -0.5, 0.5])
    b = lqg_batch(seed=3)
    new = s.tell(Batch(b.X, b.U, b.rewards, b.terminated, b.truncated, b.next_state)).new_params
    assert new.shape == (3,) and new[2] > 0
    with pytest.raises(ParameterError, match="kl"):
        ProximalWLPS(LinearGaussianPolicy(Polynomial(1)), [0.0, -0.5], kl=0.0)


# ------------------------------------------------------------------------- gradient methods
def test_gpomdp_without_baseline_is_the_estimating_function_of_eq7():
    b = lqg_batch(seed=8)
    theta = np.array([0.0, -0.5])
    psi = MODEL.score(theta, b.X, b.U)
    Q = discounted_returns(b.rewards, 0.99)
    z = np.array([sum(0.99 ** (t - s) * psi[s] for s in range(t + 1)) for t in range(b.n)])
    bk = (z**2 * b.rewards[:, None]).sum(0) / (z**2).sum(0)
    expected = (Q @ psi) / b.n - bk * z.sum(0) / b.n
    np.testing.assert_allclose(gpomdp_gradient(psi, b.rewards, 0.99), expected, rtol=1e-10)


def test_gpomdp_trace_restarts_at_segment_ends():
    rng = np.random.default_rng(0)
    psi, r = rng.standard_normal((10, 2)), rng.standard_normal(10)
    cut = np.zeros(10, bool)
    cut[4] = True
    g = gpomdp_gradient(psi, r, 0.9, truncated=cut)
    # the same as two separate records with the baseline pooled over both
    z = np.vstack([discounted_returns(psi[:5][::-1].T, 0.9).T[::-1],
                   discounted_returns(psi[5:][::-1].T, 0.9).T[::-1]])
    b = (z**2 * r[:, None]).sum(0) / (z**2).sum(0)
    np.testing.assert_allclose(g, (z * r[:, None]).sum(0) / 10 - b * z.sum(0) / 10, rtol=1e-10)


def test_enac_recovers_an_exact_compatible_model():
    rng = np.random.default_rng(1)
    psi = rng.standard_normal((12, 5, 2))
    disc = 0.9 ** np.arange(5)
    w, J = np.array([0.3, -1.2]), 4.0
    ret = np.einsum("mtp,t->mp", psi, disc) @ w + J
    rewards = np.zeros((12, 5))
    rewards[:, 0] = ret  # an episode's return carried by its first reward
    np.testing.assert_allclose(enac_gradient(psi, rewards, 0.9), w, atol=1e-10)


def test_pgpe_moves_the_mean_along_the_return_gradient():
    rng = np.random.default_rng(2)
    mu, sigma = np.zeros(2), np.full(2, 0.1)
    a = np.array([1.0, -2.0])
    eps = rng.standard_normal((2000, 2)) * sigma
    new_mu, _ = pgpe_update(mu, sigma, eps, (mu + eps) @ a, (mu - eps) @ a, 1.0, 0.0)
    cosine = new_mu @ a / (np.linalg.norm(new_mu) * np.linalg.norm(a))
    assert cosine > 0.99


def test_pgpe_widens_sigma_where_larger_perturbations_pay():
    """The sigma step is mean_k adv_k (eps_k^2 - sigma^2) / sigma, adv the sd-scaled return.

    With the return eps_0^2 (u = eps_0^2 / sigma^2 ~ chi2_1, adv = (u - 1)/sqrt 2) the
    expected step of component 0 is sqrt(2) sigma, with SE sigma sqrt(56 / 2 / P); component 1
    has expectation 0 and SE sigma sqrt(2 / P). Bounds: 4 SE.
    """
    rng = np.random.default_rng(3)
    P, sigma0 = 4000, 0.1
    mu, sigma = np.zeros(2), np.full(2, sigma0)
    eps = rng.standard_normal((P, 2)) * sigma
    ret = eps[:, 0] ** 2  # symmetric in eps: no mean step
    new_mu, new_sigma = pgpe_update(mu, sigma, eps, ret, ret, 1.0, 1.0)
    np.testing.assert_array_equal(new_mu, mu)
    step = new_sigma - sigma
    assert step[0] == pytest.approx(np.sqrt(2) * sigma0, abs=4 * sigma0 * np.sqrt(28 / P))
    assert abs(step[1]) < 4 * sigma0 * np.sqrt(2 / P)


def test_power_update_is_the_score_weighted_mean_of_the_best_episodes():
    theta = np.array([0.0, 0.0])
    P = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, 2.0]])
    new, mem_p, mem_s, ok = power_update(theta, np.zeros((0, 2)), np.zeros(0), P, np.array([1.0, 3.0, 0.5]), 2)
    assert ok
    np.testing.assert_allclose(new, (3.0 * P[1] + 1.0 * P[0]) / 4.0)
    np.testing.assert_array_equal(mem_s, [3.0, 1.0])
    # a better new episode displaces the worst kept one; the memory's old draws still count
    new2, _, mem_s2, _ = power_update(new, mem_p, mem_s, np.array([[5.0, 5.0]]), np.array([2.0]), 2)
    np.testing.assert_allclose(new2, (3.0 * P[1] + 2.0 * np.array([5.0, 5.0])) / 5.0)
    np.testing.assert_array_equal(mem_s2, [3.0, 2.0])
    # a kept score that is not positive makes the weighted mean undefined: no step
    stay, _, _, ok = power_update(theta, np.zeros((0, 2)), np.zeros(0), P, np.array([1.0, -3.0, -0.5]), 2)
    assert not ok
    np.testing.assert_array_equal(stay, theta)


# ----------------------------------------------------------------- batched forms = classes
def _generic(name, i, n_iter, start):
    """The per-trial form of a registered method and its sampler, on trial ``i``'s stream."""
    spec = default_methods()[name]
    return (spec.make_search(start, explore_rng(i), n_iter),
            spec.make_sampler(TASK, 200, trial_rng(0, i)))


@pytest.mark.parametrize("name", list(default_methods()))
def test_batched_form_reproduces_the_per_trial_class(name):
    spec = default_methods()[name]
    i, n_iter, start = 7, 5, [0.0, -0.5]
    search, sampler = _generic(name, i, n_iter, start)
    res = search.run(sampler)
    assert res.stop_reason == "max_iter"
    batched = run_batched(spec.make(np.array([start]), _exploration_rngs(0, [i]), n_iter), TASK, [i],
                          n_iter=n_iter)
    np.testing.assert_allclose(batched["path"][-1, 0], res.params, atol=1e-10)


def test_every_registered_method_is_benchmarked():
    import importlib.util

    have = {m for m, e in METHODS.items() if e.requires is None or importlib.util.find_spec(e.requires)}
    assert list(default_methods()) == [m for m in METHODS if m in have]
    assert {"wlps", "wlps-paper", "rwr", "emps", "power", "gpomdp", "enac", "pgpe"} <= have


def _one_iteration(method, z, x0=None):
    coef = method.propose()
    X, U, R, xn, div = lqg_episodes(TASK, coef, z, x0, np.sqrt(0.5) if method.action_noise else 0.0)
    assert not div.any()
    return coef, method.update(X, U, R, np.ones(len(z), bool))


@pytest.mark.parametrize("name", list(default_methods()))
def test_set_params_moves_the_iterate_and_nothing_else(name):
    """A method moved to theta by set_params acts and updates as one started at theta.

    Before any update the rest of the state (step sizes, memories, covariances) is the same for
    both, so the proposals and the updates on the same data must agree exactly: a method that
    ignored set_params (CMA-ES keeping its mean in the strategy) would act around its start.
    """
    spec = default_methods()[name]
    theta = np.array([[0.05, -0.6], [-0.02, -0.7]])
    moved = spec.make(np.tile([0.0, -0.5], (2, 1)), _exploration_rngs(0, [1, 2]), 5)
    moved.set_params(theta)
    np.testing.assert_array_equal(moved.params, theta)
    fresh = spec.make(theta.copy(), _exploration_rngs(0, [1, 2]), 5)
    z = np.random.default_rng(3).standard_normal((2, 401))
    pm, ok_m = _one_iteration(moved, z)
    pf, ok_f = _one_iteration(fresh, z)
    np.testing.assert_allclose(pm, pf, atol=1e-12)
    assert ok_m.all() and ok_f.all()
    np.testing.assert_allclose(moved.params, fresh.params, atol=1e-12)
    assert not np.allclose(moved.params, theta)  # it did take a step


@pytest.mark.parametrize("name", list(default_methods()))
def test_every_method_follows_the_protocol(name):
    """Declared members, shapes, ``ok`` always returned, a stopped trial left untouched."""
    spec = default_methods()[name]
    method = spec.make(np.tile([0.0, -0.5], (3, 1)), _exploration_rngs(0, [4, 5, 6]), 5)
    assert isinstance(method, BatchedMethod)
    assert method.action_noise == METHODS[name].action_noise
    coef = method.propose()
    assert coef.shape == (3, method.episodes, 2)
    z = np.random.default_rng(4).standard_normal((3, 401))
    X, U, R, _, _ = lqg_episodes(TASK, coef, z, None, np.sqrt(0.5) if method.action_noise else 0.0)
    before = method.params
    ok = method.update(X, U, R, np.array([True, False, True]))
    assert ok.dtype == bool and ok.shape == (3,) and list(ok) == [True, False, True]
    np.testing.assert_array_equal(method.params[1], before[1])
    assert method.estimate().shape == (3, 2) and list(method.reason) == ["", "", ""]


@pytest.mark.parametrize("name", ["cmaes", "pgpe"])
def test_frozen_step_is_one_update_from_theta(name):
    """With burn_in = 1 the recorded step is one update from theta made by a method that has
    already updated once (and was moved back): not the two-iteration drift of a free chain,
    which is what CMA-ES reported while its mean lived only in the strategy."""
    if name == "cmaes":
        pytest.importorskip("cma")
    from wlps.experiments.bench_learning import frozen_step_statistics
    from wlps.search.batched import trial_noise

    theta, trials = np.array([0.0, -1.2]), [10000, 10001, 10002]
    out = frozen_step_statistics(name, theta, trials=trials, n_iter=2, burn_in=1)
    spec = default_methods()[name]
    frozen = spec.make(np.tile(theta, (3, 1)), _exploration_rngs(0, trials), 2)
    free = spec.make(np.tile(theta, (3, 1)), _exploration_rngs(0, trials), 2)
    Z = np.stack([trial_noise(0, i, 2, 200) for i in trials])
    xf = xr = None
    for t in range(2):
        frozen.set_params(np.tile(theta, (3, 1)))
        X, U, R, xf, _ = lqg_episodes(TASK, frozen.propose(), Z[:, t], xf, 0.0)
        frozen.update(X, U, R, np.ones(3, bool))
        X, U, R, xr, _ = lqg_episodes(TASK, free.propose(), Z[:, t], xr, 0.0)
        free.update(X, U, R, np.ones(3, bool))
    step = frozen.params - theta
    np.testing.assert_allclose(out["mean"], step.mean(axis=0), atol=1e-12)
    assert not np.allclose(out["mean"], (free.params - theta).mean(axis=0), atol=1e-6)


# --------------------------------------------------------------- learning from a poor start
BASELINES = ["rwr", "power", "gpomdp", "enac", "pgpe", "cmaes", "wlps"]


@pytest.mark.parametrize("name", BASELINES)
def test_every_baseline_improves_from_a_poor_start(name):
    if name == "cmaes":
        pytest.importorskip("cma")
    """From theta_1 = -1.5 (mean-policy cost 1.08 vs 0.40) every method cuts the excess cost.

    The bound: the median over 5 seeds of the final cost is below the start cost by more than
    10 % of the start's excess, far beyond the seed-to-seed spread of a method that does not
    learn (its final cost stays near the start's).
    """
    start = [0.0, -1.5]
    c0 = cost(start)
    finals = []
    for i in range(5):
        search, sampler = _generic(name, 100 + i, 30, start)
        finals.append(cost(search.run(sampler).params))
    assert np.median(finals) < c0 - 0.1 * (c0 - OPT_COST)


# -------------------------------------------------------------------- reproducibility, errors
@pytest.mark.parametrize("cls", [PGPE, PoWER, CMAES])
def test_seeded_parameter_exploration_is_reproducible(cls):
    if cls is CMAES:
        pytest.importorskip("cma")
    def once(global_seed):
        np.random.seed(global_seed)  # the global state must not matter
        s = cls(MODEL, [0.0, -0.5], rng=explore_rng(0), max_iter=4)
        return s.run(LQGEpisodeSampler(TASK, MODEL, 200, 20, trial_rng(0, 0), action_noise=False)).params

    np.testing.assert_array_equal(once(1), once(2))


def test_rwr_weights_are_positive():
    s = RWR(MODEL, [0.0, -0.5], max_iter=3)
    r = s.run(LQGSampler(LQGTask(reward_offset=-50.0), MODEL, 200, trial_rng(0, 0)))
    assert r.stop_reason == "max_iter"
    assert all(h.q_min > 0 and h.n_negative == 0 for h in r.history)


def test_gym_episode_sampler_cuts_episodes_and_acts_with_each_row():
    sampler = GymEpisodeSampler(LQGEnv(), MODEL, 40, 10, np.random.default_rng(0), action_noise=False)
    table = np.array([[0.0, -0.5], [0.1, -0.6], [0.2, -0.7], [0.3, -0.8]])
    b = sampler(table)
    assert b.n == 40 and list(np.flatnonzero(b.truncated)) == [9, 19, 29, 39]
    k = np.repeat(np.arange(4), 10)
    np.testing.assert_allclose(b.U[:, 0], table[k, 0] + table[k, 1] * b.X[:, 0])
    s = PGPE(MODEL, [0.0, -0.5], rng=explore_rng(0), pairs=2, max_iter=3)
    assert s.run(sampler).stop_reason == "max_iter"


def test_tell_without_ask_is_refused():
    s = PGPE(MODEL, [0.0, -0.5], rng=explore_rng(0))
    with pytest.raises(RuntimeError, match="ask"):
        s.tell(lqg_batch())


def test_episode_length_must_divide_the_batch():
    with pytest.raises(ParameterError, match="episode_length must divide"):
        LQGEpisodeSampler(TASK, MODEL, 200, 30, trial_rng(0, 0))


def test_ask_returns_one_table_until_tell():
    s = PGPE(MODEL, [0.0, -0.5], rng=explore_rng(0), pairs=3)
    a, b = s.ask(), s.ask()
    np.testing.assert_array_equal(a, b)
    assert a.shape == (6, 2)
    np.testing.assert_allclose(a[0::2] + a[1::2], np.tile([0.0, -1.0], (3, 1)))


def test_cmaes_without_cma_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "cma", None)
    with pytest.raises(MissingDependencyError, match=r"pip install wlps\[cma\]"):
        CMAES(MODEL, [0.0, -0.5], rng=explore_rng(0))
    with pytest.raises(ImportError):  # it is also an ImportError
        CMAES(MODEL, [0.0, -0.5], rng=explore_rng(0))


def test_unknown_keyword_arguments_raise():
    with pytest.raises(TypeError, match="learning_rte"):
        GPOMDP(MODEL, [0.0, -0.5], learning_rte=0.1)


def test_batched_wlps_stops_where_the_per_trial_fit_refuses_negative_weights():
    """Trial 289 of the benchmark's stream draws an unbounded weighted likelihood at iteration 43."""
    search = WLPS(MODEL, [0.0, -0.5])
    res = search.run(LQGSampler(TASK, MODEL, 200, trial_rng(0, 289)))
    assert res.stop_reason == "negative_weights" and res.n_iter == 43
    spec = default_methods()["wlps-paper"]
    out = run_batched(spec.make(np.array([[0.0, -0.5]]), None, 50), TASK, [289], n_iter=50)
    assert out["stopped"][0]
    np.testing.assert_allclose(out["path"][-1, 0], res.params, atol=1e-10)


def test_batched_wlps_reports_why_a_trial_failed():
    """Per trial: a fine fit, negative weights that leave the fit undefined, a singular design."""
    from wlps.search.baselines._batched import BatchedWLPS

    method = BatchedWLPS(MODEL, np.tile([0.0, -0.5], (3, 1)), DiscountedReturns(0.99, 0.0))
    b = lqg_batch(seed=5)
    X = np.stack([b.X[:, 0], b.X[:, 0], np.zeros(b.n)])
    U = np.stack([b.U[:, 0], b.U[:, 0], b.U[:, 0]])
    R = np.stack([b.rewards, b.rewards - 100.0, b.rewards])  # all weights < 0 in trial 1
    ok = method.update(X, U, R, np.ones(3, bool))
    assert list(ok) == [True, False, False]
    assert list(method.reason) == ["", "negative_weights", "ill_conditioned"]
    np.testing.assert_array_equal(method.params[1:], [[0.0, -0.5], [0.0, -0.5]])
    # trial 0 is the per-trial WLPS update on the same batch
    np.testing.assert_allclose(method.params[0], WLPS(MODEL, [0.0, -0.5]).tell(b).new_params, atol=1e-12)


def test_a_failed_batched_update_is_the_per_trial_stop_reason_with_its_hint():
    neg = LQGTask(reward_offset=-5.0)
    s = PoWER(MODEL, [0.0, -0.5], rng=explore_rng(0), max_iter=3)
    r = s.run(LQGEpisodeSampler(neg, MODEL, 200, 20, trial_rng(0, 0), action_noise=False))
    assert r.stop_reason == "negative_weights" and r.n_iter == 1
    assert "reward offset" in r.history[0].info["error"]
    np.testing.assert_array_equal(r.params, [0.0, -0.5])


@pytest.mark.parametrize("weighting", [DiscountedReturns(0.95, 10.0), ShiftedReturns(), Advantages()])
def test_batched_wlps_with_episode_flags_is_the_per_trial_update(weighting):
    """Uneven episode ends passed as ``truncated``: the weights restart there in both forms."""
    from wlps.search.baselines._batched import BatchedWLPS
    from wlps.search.emps import EMPS, EpisodeAverageReward

    b = lqg_batch(seed=9)
    trunc = np.zeros(b.n, bool)
    trunc[[36, 119, b.n - 1]] = True
    cut = Batch(b.X, b.U, b.rewards, b.terminated, trunc, b.next_state)
    for per_trial, wt in ((WLPS(MODEL, [0.0, -0.5], weighting=weighting), weighting),
                          (EMPS(MODEL, [0.0, -0.5], reward_offset=10.0), EpisodeAverageReward(10.0))):
        method = BatchedWLPS(MODEL, np.array([[0.0, -0.5]]), wt)
        assert method.update(b.X.T, b.U.T, b.rewards[None], np.ones(1, bool), truncated=trunc)[0]
        np.testing.assert_allclose(method.params[0], per_trial.tell(cut).new_params, atol=1e-12)


def test_an_episode_return_stops_at_its_first_end():
    """episode_returns with ends: each row's discounted sum up to and with its first end, the
    rows after it (an autoreset's next episode) left out; without ends the whole row."""
    from wlps.search.baselines.protocol import episode_ends, episode_returns

    rng = np.random.default_rng(0)
    r = rng.normal(size=(3, 6))
    te = np.zeros(18, bool)
    te[[2, 4, 8]] = True  # row 0 ends at 2 (and 4), row 1 at 2, row 2 never
    ends = episode_ends(18, 3, terminated=te)
    want = [sum(0.9**t * r[0, t] for t in range(3)), sum(0.9**t * r[1, t] for t in range(3)),
            sum(0.9**t * r[2, t] for t in range(6))]
    np.testing.assert_allclose(episode_returns(r, 0.9, ends), want, rtol=1e-12)
    np.testing.assert_allclose(episode_returns(r, 0.9), r @ 0.9 ** np.arange(6), rtol=1e-12)
    assert episode_ends(18, 3) is None


def test_pgpe_scores_each_perturbation_by_its_first_episode():
    """A batch whose segments hold an early episode end: PGPE's returns are the first episodes'."""
    model = LinearGaussianPolicy(Polynomial(order=1), variance=0.5)
    s = PGPE(model, np.zeros(2), rng=np.random.default_rng(1), pairs=2, beta=0.95)
    s.ask()
    rng = np.random.default_rng(2)
    r = rng.uniform(0.5, 1.5, 4 * 5)
    te = np.zeros(20, bool)
    te[[1, 7]] = True  # segments 0 and 1 end early; 2 and 3 run their 5 rows
    tr = np.zeros(20, bool)
    tr[4::5] = True
    b = Batch(X=np.zeros((20, 1)), U=np.zeros((20, 1)), rewards=r, terminated=te, truncated=tr & ~te,
              next_state=np.zeros(1))
    rec = s.tell(b)
    seg = r.reshape(4, 5)
    lengths = [2, 3, 5, 5]
    want = np.mean([sum(0.95**t * seg[e, t] for t in range(lengths[e])) for e in range(4)])
    assert rec.info["mean_return"] == pytest.approx(want, rel=1e-12)
