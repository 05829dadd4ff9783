"""Tests of EMPS (eq. 4) as a weighting of the WLPS loop.

Expected values: hand-computed per-sequence means, the pooled weighted least-squares solution
written out, the invariances of eq. 4 (one sequence = plain MLE; rescaled rewards change
nothing), and a Monte Carlo check that the EMPS step is the natural gradient of ln eta with
size 1/n (closed form from lqg_truth), with a tolerance from the spread of independent batches.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wlps import LinearGaussianPolicy, Polynomial, weighted_mle
from wlps._validation import ParameterError, ParameterTypeError, ShapeError
from wlps.envs import lqg_truth
from wlps.returns import discounted_returns
from wlps.rollout import Batch
from wlps.search.emps import (
    EMPS,
    EpisodeAverageReward,
    concatenate_sequences,
    episode_average_rewards,
    sequence_ids,
)

SU2 = 0.5
MODEL = LinearGaussianPolicy(Polynomial(order=1), variance=SU2)


def _batch(X, U, R):
    n = len(X)
    return Batch(X=np.asarray(X, float)[:, None], U=np.asarray(U, float)[:, None], rewards=np.asarray(R, float),
                 terminated=np.zeros(n, bool), truncated=np.zeros(n, bool), next_state=np.zeros(1))


def simulate(rng, n_seq, n, theta=(0.0, -0.5), c=10.0):
    """Independent stationary sequences of the paper's LQG (stationary law N(0, 1) at theta = (0, -0.5))."""
    X = np.empty((n_seq, n))
    U = np.empty((n_seq, n))
    x = rng.standard_normal(n_seq)
    for i in range(n):
        u = theta[0] + theta[1] * x + math.sqrt(SU2) * rng.standard_normal(n_seq)
        X[:, i], U[:, i] = x, u
        x = x + u + 0.5 * rng.standard_normal(n_seq)
    return X, U, c - X**2 - U**2


def test_sequence_ids_start_a_new_sequence_after_each_boundary():
    te = np.array([0, 0, 1, 0, 0, 0, 0], bool)
    tr = np.array([0, 0, 0, 0, 1, 0, 1], bool)
    np.testing.assert_array_equal(sequence_ids(te, tr), [0, 0, 0, 1, 1, 2, 2])
    np.testing.assert_array_equal(sequence_ids(n=3), [0, 0, 0])


def test_episode_average_rewards_are_per_sequence_means():
    r = np.array([1.0, 3.0, 5.0, 2.0, 4.0])
    tr = np.array([0, 1, 0, 0, 0], bool)
    np.testing.assert_allclose(episode_average_rewards(r, truncated=tr), [2, 2, 11 / 3, 11 / 3, 11 / 3])
    np.testing.assert_allclose(episode_average_rewards(r, truncated=tr, offset=1.0), [3, 3, 14 / 3, 14 / 3, 14 / 3])
    R2 = np.array([[1.0, 2.0, 3.0], [10.0, 0.0, 2.0]])
    np.testing.assert_allclose(episode_average_rewards(R2), [[2, 2, 2], [4, 4, 4]])
    with pytest.raises(ShapeError, match="B sequences"):
        episode_average_rewards(R2, truncated=np.zeros(3, bool))
    with pytest.raises(ShapeError, match="n >= 1"):  # not a silent NaN mean of an empty row
        episode_average_rewards(np.zeros((3, 0)))
    with pytest.raises(ShapeError, match="one flag per row"):
        sequence_ids(True)


def test_emps_on_one_sequence_is_the_plain_mle():
    """R_n is one constant weight for a single sequence: eq. 4 is then the unweighted likelihood equation."""
    X, U, R = simulate(np.random.default_rng(1), 1, 300)
    emps = EMPS(MODEL, [0.0, -0.5], max_iter=1)
    rec = emps.tell(_batch(X[0], U[0], R[0]))
    plain = weighted_mle(MODEL, X[0], U[0], np.ones(300))
    np.testing.assert_allclose(rec.new_params, plain.params, rtol=1e-10, atol=1e-12)


def test_emps_on_several_sequences_solves_the_pooled_equation():
    X, U, R = simulate(np.random.default_rng(2), 5, 40)
    batch = concatenate_sequences([_batch(X[b], U[b], R[b]) for b in range(5)])
    new, _ = EMPS(MODEL, [0.0, -0.5]).update(np.array([0.0, -0.5]), batch)
    # sum_b R_b sum_i (u_i - theta^T phi_i) phi_i = 0, written out
    G = np.zeros((2, 2))
    h = np.zeros(2)
    for b in range(5):
        Phi = np.column_stack([np.ones(40), X[b]])
        G += R[b].mean() * Phi.T @ Phi
        h += R[b].mean() * Phi.T @ U[b]
    np.testing.assert_allclose(new, np.linalg.solve(G, h), rtol=1e-10)


@settings(max_examples=20, deadline=None)
@given(k=st.floats(0.01, 100.0))
def test_emps_update_is_invariant_to_rescaling_the_rewards(k):
    X, U, R = simulate(np.random.default_rng(3), 4, 30)
    parts = [_batch(X[b], U[b], R[b]) for b in range(4)]
    scaled = [_batch(X[b], U[b], k * R[b]) for b in range(4)]
    a, _ = EMPS(MODEL, [0.0, -0.5]).update(np.array([0.0, -0.5]), concatenate_sequences(parts))
    b, _ = EMPS(MODEL, [0.0, -0.5]).update(np.array([0.0, -0.5]), concatenate_sequences(scaled))
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_concatenated_sequences_keep_their_discounted_returns_apart():
    rng = np.random.default_rng(4)
    parts = [_batch(rng.standard_normal(6), rng.standard_normal(6), rng.random(6) + 1) for _ in range(3)]
    batch = concatenate_sequences(parts)
    q = discounted_returns(batch.rewards, 0.9, truncated=batch.truncated)
    np.testing.assert_allclose(q, np.concatenate([discounted_returns(p.rewards, 0.9) for p in parts]))
    np.testing.assert_array_equal(np.flatnonzero(batch.truncated), [5, 11, 17])


def test_emps_step_is_the_natural_gradient_of_ln_eta_with_size_one_over_n():
    """n (theta_E - theta_MLE) -> sigma^2 E[phi phi^T]^-1 grad eta / eta on the same samples.

    At theta' = (0, -0.5): eta = 8.25, d eta / d theta_1 = -2/3, E[phi phi^T] = I, so
    g* = (0, 0.5 * (-2/3) / 8.25) = (0, -4/99). The tolerance is 4 standard errors from the
    spread over independent batches.
    """
    n, n_seq, n_batches = 400, 150, 12
    rng = np.random.default_rng(5)
    steps = []
    for _ in range(n_batches):
        X, U, R = simulate(rng, n_seq, n)
        batch = concatenate_sequences([_batch(X[b], U[b], R[b]) for b in range(n_seq)])
        emps, _ = EMPS(MODEL, [0.0, -0.5]).update(np.array([0.0, -0.5]), batch)
        mle = weighted_mle(MODEL, batch.X, batch.U, np.ones(batch.n)).params
        steps.append(n * (emps - mle))
    steps = np.array(steps)
    g_star = np.array([0.0, -4.0 / 99.0])
    eta = lqg_truth.stationary_reward(0.0, -0.5, 10.0)
    assert eta == pytest.approx(8.25)
    se = steps.std(axis=0, ddof=1) / math.sqrt(n_batches)
    assert np.all(np.abs(steps.mean(axis=0) - g_star) <= 4 * se), (steps.mean(axis=0), se)
    assert steps.mean(axis=0)[1] < -2 * se[1]  # the step is resolved, not just noise around 0


def test_emps_loop_runs_and_stops_on_negative_average_rewards():
    rng = np.random.default_rng(6)

    def sampler(params):
        X, U, R = simulate(rng, 4, 50, theta=params)
        return concatenate_sequences([_batch(X[b], U[b], R[b]) for b in range(4)])

    res = EMPS(MODEL, [0.0, -0.5], max_iter=3).run(sampler)
    assert res.stop_reason == "max_iter" and res.n_iter == 3
    assert np.all(np.isfinite(res.params))
    bad = EMPS(MODEL, [0.0, -0.5], reward_offset=-50.0, negative_weights="raise", max_iter=3).run(sampler)
    assert bad.stop_reason == "negative_weights" and bad.n_iter == 1


def test_bad_arguments():
    with pytest.raises(ParameterTypeError, match="unexpected keyword argument 'beta'"):
        EMPS(MODEL, [0.0, -0.5], beta=0.9)
    with pytest.raises(ParameterError, match="offset must be"):
        EpisodeAverageReward(offset=float("nan"))
    with pytest.raises(ParameterError, match="at least one Batch"):
        concatenate_sequences([])
