"""Tests of the generic ask/tell loop and of WLPS (Algorithm 1).

The update is checked against the estimating equation (7) with Q computed from its definition;
the stop reasons against constructed failures; and the direction of one step on the paper's
LQG against the closed-form truth (lqg-facts.md), with a tolerance from the replicate SE.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from wlps._validation import ParameterError, ParameterTypeError, ShapeError
from wlps.envs.lqg import LQGEnv, LQGSampler, LQGTask
from wlps.features import Polynomial
from wlps.policies import LinearGaussianPolicy
from wlps.rollout import Batch, rollout
from wlps.search.base import STOP_REASONS, PolicySearch
from wlps.search.batched import ChainSpec, run_lqg_chains
from wlps.search.wlps import WLPS, DiscountedReturns

MODEL = LinearGaussianPolicy(Polynomial(order=1), variance=0.5)


def naive_q(r, beta):
    n = len(r)
    return np.array([sum(beta ** (j - i) * r[j] for j in range(i, n)) for i in range(n)])


def _lqg_batch(n=200, seed=0, c=10.0, coef=(0.0, -0.5)):
    task = LQGTask(reward_offset=c)
    z = np.random.default_rng(seed).standard_normal((1, 2 * n + 1))
    X, U, R, xn, _, _ = task.rollout(np.array([coef]), z)
    return Batch(X=X[0][:, None], U=U[0][:, None], rewards=R[0], terminated=np.zeros(n, bool),
                 truncated=np.zeros(n, bool), next_state=xn)


class _Replay:
    """A sampler that returns prepared batches in turn (and None when told to)."""

    def __init__(self, batches):
        self.batches = list(batches)
        self.calls = []

    def __call__(self, params):
        self.calls.append(np.array(params))
        return self.batches[len(self.calls) - 1]


# ----------------------------------------------------------------------------- the update
@pytest.mark.parametrize("offset", [0.0, 5.0])
def test_update_solves_estimating_equation_with_q_weights(offset):
    batch = _lqg_batch(seed=1)
    beta = 0.95
    search = WLPS(MODEL, [0.0, -0.5], beta=beta, reward_offset=offset, max_iter=1)
    rec = search.tell(batch)
    Q = naive_q(batch.rewards + offset, beta)
    S = MODEL.score(rec.new_params, batch.X, batch.U)
    G = Q @ S
    assert np.all(np.abs(G) <= 1e-9 * np.abs(Q[:, None] * S).sum(axis=0))
    np.testing.assert_allclose(rec.q_mean, Q.mean(), rtol=1e-12)
    np.testing.assert_allclose(rec.q_min, Q.min(), rtol=1e-12)
    np.testing.assert_allclose(rec.mean_reward, batch.rewards.mean(), rtol=1e-12)
    np.testing.assert_allclose(rec.n_eff, Q.sum() ** 2 / (Q @ Q), rtol=1e-12)
    assert rec.n_negative == int((Q < 0).sum())
    np.testing.assert_array_equal(rec.params, [0.0, -0.5])


def test_weighting_respects_episode_boundaries():
    batch = _lqg_batch(n=20, seed=2)
    term = np.zeros(20, bool)
    term[6] = True
    trunc = np.zeros(20, bool)
    trunc[13] = True
    b = Batch(X=batch.X, U=batch.U, rewards=batch.rewards, terminated=term, truncated=trunc,
              next_state=batch.next_state)
    w = DiscountedReturns(beta=0.9, offset=1.0)(b)
    r = batch.rewards + 1.0
    expected = np.concatenate([naive_q(r[:7], 0.9), naive_q(r[7:14], 0.9), naive_q(r[14:], 0.9)])
    np.testing.assert_allclose(w, expected, rtol=1e-12)


def test_custom_weighting_is_used():
    batch = _lqg_batch(seed=3)
    w = np.random.default_rng(0).uniform(1, 2, size=batch.n)
    rec = WLPS(MODEL, [0.0, -0.5], weighting=lambda b: w, max_iter=1).tell(batch)
    S = MODEL.score(rec.new_params, batch.X, batch.U)
    assert np.all(np.abs(w @ S) <= 1e-9 * np.abs(w[:, None] * S).sum(axis=0))


def test_reward_scale_does_not_change_the_update():
    # Q is linear in r, and the M-step depends only on weight ratios.
    batch = _lqg_batch(seed=4)
    scaled = Batch(X=batch.X, U=batch.U, rewards=7.0 * batch.rewards, terminated=batch.terminated,
                   truncated=batch.truncated, next_state=batch.next_state)
    a = WLPS(MODEL, [0.0, -0.5], max_iter=1).tell(batch).new_params
    b = WLPS(MODEL, [0.0, -0.5], max_iter=1).tell(scaled).new_params
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)


# ----------------------------------------------------------------------------- loop mechanics
def test_run_stops_at_max_iter_and_records_the_path():
    task = LQGTask(reward_offset=10.0)
    search = WLPS(MODEL, [0.0, -0.5], max_iter=4)
    res = search.run(LQGSampler(task, MODEL, 100, np.random.default_rng(5)))
    assert res.stop_reason == "max_iter" and res.n_iter == 4 and len(res.history) == 4
    P = res.params_path()
    assert P.shape == (5, 2)
    np.testing.assert_array_equal(P[0], [0.0, -0.5])
    for t, h in enumerate(res.history):
        assert h.iteration == t
        np.testing.assert_array_equal(h.params, P[t])
        np.testing.assert_array_equal(h.new_params, P[t + 1])
    np.testing.assert_array_equal(res.params, P[-1])
    assert res.stop_reason in STOP_REASONS


def test_each_sample_uses_the_current_parameters():
    batches = [_lqg_batch(seed=s) for s in range(3)]
    sampler = _Replay(batches)
    res = WLPS(MODEL, [0.0, -0.5], max_iter=3).run(sampler)
    P = res.params_path()
    for t in range(3):
        np.testing.assert_array_equal(sampler.calls[t], P[t])


def test_ask_returns_a_copy():
    search = WLPS(MODEL, [0.0, -0.5])
    p = search.ask()
    p[:] = 9.0
    np.testing.assert_array_equal(search.ask(), [0.0, -0.5])


def test_start_is_copied():
    start = np.array([0.0, -0.5])
    search = WLPS(MODEL, start)
    start[1] = 3.0
    np.testing.assert_array_equal(search.ask(), [0.0, -0.5])


def test_converged_with_tolerance():
    batch = _lqg_batch(seed=6)
    search = WLPS(MODEL, [0.0, -0.5], max_iter=50, tol=10.0)
    search.tell(batch)
    assert search.done and search.stop_reason == "converged"


def test_tell_after_stop_raises():
    search = WLPS(MODEL, [0.0, -0.5], max_iter=1)
    search.tell(_lqg_batch(seed=7))
    with pytest.raises(RuntimeError):
        search.tell(_lqg_batch(seed=8))


def test_negative_weights_stop_when_raising():
    batch = _lqg_batch(seed=9, c=-1.0)  # every reward < 0
    search = WLPS(MODEL, [0.0, -0.5], negative_weights="raise", max_iter=10)
    rec = search.tell(batch)
    assert search.stop_reason == "negative_weights"
    np.testing.assert_array_equal(rec.new_params, rec.params)
    assert "reward_offset" in rec.info["error"]
    # the record still says what the iteration saw, although the update failed
    assert rec.n_negative == batch.n
    np.testing.assert_allclose(rec.q_min, naive_q(batch.rewards, 0.99).min(), rtol=1e-12)


def test_negative_weights_allowed_solve_eq_7_while_concave():
    batch = _lqg_batch(seed=10, c=3.0)
    Q = naive_q(batch.rewards, 0.99)
    assert (Q < 0).any()
    Phi = MODEL.features.transform(batch.X)
    assert np.all(np.linalg.eigvalsh((Phi * Q[:, None]).T @ Phi) > 0)
    rec = WLPS(MODEL, [0.0, -0.5], max_iter=1).tell(batch)
    S = MODEL.score(rec.new_params, batch.X, batch.U)
    assert np.all(np.abs(Q @ S) <= 1e-9 * np.abs(Q[:, None] * S).sum(axis=0))


def test_all_negative_q_stops_even_when_allowed():
    search = WLPS(MODEL, [0.0, -0.5], max_iter=10)
    search.tell(_lqg_batch(seed=11, c=-1.0))
    assert search.stop_reason == "negative_weights"


def test_degenerate_states_stop_as_ill_conditioned():
    n = 10
    b = Batch(X=np.zeros((n, 1)), U=np.random.default_rng(0).normal(size=(n, 1)), rewards=np.ones(n),
              terminated=np.zeros(n, bool), truncated=np.zeros(n, bool), next_state=np.zeros(1))
    search = WLPS(MODEL, [0.0, -0.5], max_iter=10)
    rec = search.tell(b)
    assert search.stop_reason == "ill_conditioned"
    np.testing.assert_array_equal(rec.new_params, [0.0, -0.5])


def test_too_few_informative_samples_stop_the_search():
    # One sample with positive weight cannot identify a line: the update is undefined, so the
    # search must stop with a reason (the batched kernel reports status 3), not raise.
    batch = _lqg_batch(n=10, seed=15)
    w = np.zeros(10)
    w[3] = 1.0
    search = WLPS(MODEL, [0.0, -0.5], weighting=lambda b: w, max_iter=10)
    rec = search.tell(batch)
    assert search.stop_reason == "ill_conditioned"
    np.testing.assert_array_equal(rec.new_params, [0.0, -0.5])


def test_sampler_divergence_stops_the_search():
    first = _lqg_batch(seed=12)
    res = WLPS(MODEL, [0.0, -0.5], max_iter=10).run(_Replay([first, None]))
    assert res.stop_reason == "diverged" and res.n_iter == 1
    assert res.params_path().shape == (2, 2)


def test_non_finite_update_is_a_divergence():
    class Bad(PolicySearch):
        def update(self, params, batch):
            return np.array([np.nan, 0.0]), {}

    search = Bad(MODEL, [0.0, -0.5], max_iter=5)
    rec = search.tell(_lqg_batch(seed=13))
    assert search.stop_reason == "diverged"
    np.testing.assert_array_equal(rec.new_params, [0.0, -0.5])


def test_generic_loop_on_a_gymnasium_env():
    env = LQGEnv(LQGTask(reward_offset=10.0))
    rng = np.random.default_rng(14)
    search = WLPS(MODEL, [0.0, -0.5], max_iter=3)
    state = None
    while not search.done:
        batch, state = rollout(env, MODEL.bind(search.ask()), 100, rng, state=state)
        search.tell(batch)
    assert search.stop_reason == "max_iter" and np.isfinite(search.result().params).all()


# ----------------------------------------------------------------------------- bad input
def test_unknown_keyword():
    with pytest.raises(ParameterTypeError) as e:
        WLPS(MODEL, [0.0, -0.5], betta=0.9)
    assert "betta" in str(e.value)
    assert isinstance(e.value, TypeError)


@pytest.mark.parametrize("kw", [dict(beta=1.0), dict(beta=-0.1), dict(max_iter=0), dict(tol=-1.0),
                                dict(negative_weights="ignore"), dict(reward_offset=float("nan"))])
def test_bad_settings(kw):
    with pytest.raises(ParameterError) as e:
        WLPS(MODEL, [0.0, -0.5], **kw)
    assert "\n" not in str(e.value)


def test_bad_start_shape():
    with pytest.raises(ShapeError):
        WLPS(MODEL, [0.0, -0.5, 0.1])


# ----------------------------------------------------------------------------- direction on the LQG
@pytest.mark.parametrize("theta1,expected_sign,R", [(-0.3, -1, 2000), (-1.0, +1, 16000)])
def test_one_step_moves_towards_the_optimum(theta1, expected_sign, R):
    """One WLPS step from a stationary start moves theta_1 towards -K = -0.615.

    The expected step is (1 - beta) G / (E[Q] F) ~ natural gradient / (c - cost): at n = 2000,
    c = 10 it is about -0.0016 at theta_1 = -0.3 and +0.0013 at -1.0 (lqg_truth.wlps_root),
    against a per-replicate sd ~0.5/sqrt(n) ~ 0.013 and ~0.019. R replicates make the mean
    change > ~5 SE from zero; the test asserts |mean| > 3 SE (SE measured across replicates)
    and the sign. c = 10 keeps Q >= 0 in ~98% of samples; c = 30 would shrink the step 3.5x
    and need ~12x the replicates. The kernel equals the generic loop (tests/search/test_batched.py).
    """
    n = 2000
    sd = math.sqrt(0.75 / (1 - (1 + theta1) ** 2))  # stationary sd of x under theta
    task = LQGTask(reward_offset=10.0, initial_mean=0.0, initial_sd=sd)
    rec = run_lqg_chains(task, [ChainSpec((0.0, theta1), (1,))], trials=R, n_iter=1, n_samples=n,
                         seed=20120)
    assert np.all(rec.status == 0)
    d1 = rec.theta[:, 0, 1, 1] - theta1
    se1 = d1.std(ddof=1) / math.sqrt(R)
    assert np.sign(d1.mean()) == expected_sign
    assert abs(d1.mean()) > 3 * se1
    # theta_0 = 0 is a symmetry of the LQG (x -> -x): its mean change is 0 within 4 SE
    d0 = rec.theta[:, 0, 1, 0]
    assert abs(d0.mean()) < 4 * d0.std(ddof=1) / math.sqrt(R)


# ----------------------------------------------------------------------------- softmax: warm start
def _softmax_batch(n=400, seed=0):
    """A softmax policy's actions on Gaussian states, rewards of either sign (so Q^beta is)."""
    from wlps.features import Identity
    from wlps.policies import SoftmaxPolicy

    model = SoftmaxPolicy(Identity(d_x=2), 3)
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, 2))
    U = model.sample(rng.normal(0.0, 0.8, model.n_params), X, rng).astype(float)[:, None]
    term = rng.random(n) < 0.05
    batch = Batch(X=X, U=U, rewards=rng.normal(0.3, 1.0, n), terminated=term, truncated=np.zeros(n, bool),
                  next_state=X[-1])
    return model, batch


def _count_logliks(monkeypatch):
    from wlps.policies import softmax

    calls = []
    orig = softmax._Newton.loglik
    monkeypatch.setattr(softmax._Newton, "loglik", lambda self, t: calls.append(1) or orig(self, t))
    return calls


def test_softmax_update_starts_newton_at_the_current_policy(monkeypatch):
    """With non-negative weights the update's Newton starts at the parameters that generated the
    batch: fewer log-likelihood evaluations than from the uniform policy, the same maximum (to
    the fit's tolerance: half the decrement <= 1e-10 before a last full step), and eq. 7 at
    rounding level."""
    from wlps.estimation.mle import weighted_mle
    from wlps.search.weightings import ShiftedReturns

    model, batch = _softmax_batch()
    weighting = ShiftedReturns(0.99)
    w = weighting(batch)
    cold = weighted_mle(model, batch.X, batch.U, w, negative_weights="allow")
    near = np.asarray(cold.params) + 0.05  # a policy near the batch's fit, as after a few iterations
    calls = _count_logliks(monkeypatch)
    new, info = WLPS(model, near, weighting=weighting).update(near, batch)
    n_warm = len(calls)
    weighted_mle(model, batch.X, batch.U, w, negative_weights="allow")
    assert n_warm < len(calls) - n_warm
    np.testing.assert_allclose(new, cold.params, rtol=0, atol=1e-8)
    assert np.max(np.abs(w @ model.score(new, batch.X, batch.U))) <= 1e-9 * w.sum()
    assert info["cond"] == cold.cond


def test_softmax_update_falls_back_to_the_uniform_start():
    """Newton from a saturated policy (probabilities exactly 0 or 1: zero information) fails;
    the update is then the fit from the model's own start, bit for bit, not a stopped search."""
    from wlps.estimation.mle import weighted_mle
    from wlps.policies import NotConvergedError
    from wlps.search.weightings import ShiftedReturns

    model, batch = _softmax_batch(seed=1)
    w = ShiftedReturns(0.99)(batch)
    far = np.full(model.n_params, 1e4)
    with pytest.raises(NotConvergedError):
        weighted_mle(model, batch.X, batch.U, w, negative_weights="allow", start=far)
    search = WLPS(model, far, weighting=ShiftedReturns(0.99), max_iter=1)
    rec = search.tell(batch)
    assert search.stop_reason == "max_iter"
    np.testing.assert_array_equal(rec.new_params, weighted_mle(model, batch.X, batch.U, w, negative_weights="allow").params)


def test_softmax_update_with_signed_weights_keeps_the_uniform_start():
    """Signed Q^beta: the weighted likelihood need not be concave, so where Newton starts can
    change which root it reaches; the update keeps the model's start (bit for bit its fit)."""
    from wlps.estimation.mle import weighted_mle

    model, batch = _softmax_batch(seed=2)
    q = DiscountedReturns(0.99)(batch)
    assert (q < 0).any() and q.sum() > 0
    start = np.full(model.n_params, 0.1)
    new, _ = WLPS(model, start).update(start, batch)
    np.testing.assert_array_equal(new, weighted_mle(model, batch.X, batch.U, q, negative_weights="allow").params)


def test_a_weighting_that_is_not_callable_is_refused_at_construction():
    """Not "'str' object is not callable" from inside the first update."""
    with pytest.raises(ParameterTypeError, match="weighting.*RankReturns"):
        WLPS(LinearGaussianPolicy(Polynomial(1)), np.zeros(2), weighting="rank")
