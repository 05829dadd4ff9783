"""Tests of the batched LQG path (``run_lqg_chains`` and its fused kernel).

The kernel is checked against the generic path it replaces: ``WLPS(...).run(LQGSampler(...))``
for Algorithm 1, and, iteration by iteration, ``LQGTask.rollout -> discounted_returns ->
weighted_mle -> criterion`` for the records and for Algorithm 2. Reproducibility is checked
as bit-identity across trial ranges, chunk sizes and thread counts.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from wlps._validation import InvalidWeightsError, ParameterError, ParameterTypeError, RankDeficientError
from wlps.envs.lqg import STATUS, LQGSampler, LQGTask
from wlps.estimation import weighted_mle
from wlps.features import Polynomial
from wlps.policies import LinearGaussianPolicy
from wlps.returns import discounted_returns
from wlps.search.batched import ChainRecords, ChainSpec, run_lqg_chains, trial_noise, trial_rng
from wlps.search.wlps import WLPS

SEED = 11
REASON_CODE = {"max_iter": 0, "diverged": 1, "negative_weights": 2, "ill_conditioned": 3}
FIELDS = ("theta", "chosen", "wll", "qsum", "rmean", "qmin", "nreset", "nfail", "status", "stop_iter",
          "trial_indices")


def _model(k):
    return LinearGaussianPolicy(Polynomial(order=k), variance=0.5)


def _generic(task, start, order, n, n_iter, trial, seed=SEED, beta=0.99, variance=0.5):
    model = LinearGaussianPolicy(Polynomial(order=order), variance=variance)
    s = np.zeros(order + 1)
    s[: len(start)] = start
    return WLPS(model, s, beta=beta, max_iter=n_iter).run(LQGSampler(task, model, n, trial_rng(seed, trial)))


# ----------------------------------------------------------------------------- kernel == generic loop
CASES = [
    # (task, start, order, variance): normal runs, a negative-weight stop, divergences, and a
    # degenerate design (x ~ 1e-150, so x^2 and higher powers underflow to zero columns)
    (LQGTask(reward_offset=20.0, reset_bound=5.0), (0.0, -0.5), 1, 0.5),
    (LQGTask(reward_offset=20.0, reset_bound=5.0), (0.05, -0.5, 0.05, -0.02), 3, 0.5),
    (LQGTask(reward_offset=20.0, reset_bound=5.0, carry_over=False), (0.0, -0.9, 0.0, 0.01), 3, 0.5),
    (LQGTask(reward_offset=0.5, reset_bound=5.0), (0.0, -0.5), 1, 0.5),
    (LQGTask(reward_offset=20.0), (0.0, 0.5), 1, 0.5),
    (LQGTask(reward_offset=20.0), (0.0, -0.5, 0.3, 0.1), 3, 0.5),
    (LQGTask(reward_offset=10.0, sigma_w=1e-300, initial_sd=0.0), (0.0, -1.0), 3, 1e-300),
    (LQGTask(reward_offset=20.0, reset_bound=5.0, action_bound=1.0), (0.3, -1.5), 1, 0.5),
]


@pytest.mark.parametrize("task,start,order,variance", CASES)
def test_kernel_equals_generic_loop(task, start, order, variance):
    n, n_iter, trials = 200, 25, range(0, 3)
    rec = run_lqg_chains(task, [ChainSpec(tuple(start), (order,))], trials=trials, n_iter=n_iter, n_samples=n,
                         seed=SEED, variance=variance)
    for j, i in enumerate(trials):
        res = _generic(task, start, order, n, n_iter, i, variance=variance)
        P = res.params_path()
        np.testing.assert_allclose(rec.theta[j, 0, : P.shape[0]], P, rtol=0, atol=1e-9)
        assert rec.status[j, 0] == REASON_CODE[res.stop_reason], (i, res.stop_reason)
        assert STATUS[int(rec.status[j, 0])] == ("ok" if res.stop_reason == "max_iter" else res.stop_reason)
        if res.stop_reason == "diverged":
            assert rec.stop_iter[j, 0] == res.n_iter  # the sample that diverged was never told
        elif res.stop_reason != "max_iter":
            assert rec.stop_iter[j, 0] == res.n_iter - 1  # the failing update is the last record
        else:
            assert rec.stop_iter[j, 0] == n_iter
        # after a stop the history is frozen at the last valid parameters
        tail = rec.theta[j, 0, P.shape[0] - 1:]
        np.testing.assert_array_equal(tail, np.broadcast_to(tail[0], tail.shape))


def test_cases_cover_every_stop_reason():
    seen = set()
    for task, start, order, variance in CASES:
        rec = run_lqg_chains(task, [ChainSpec(tuple(start), (order,))], trials=3, n_iter=25, n_samples=200,
                             seed=SEED, variance=variance)
        seen |= set(int(s) for s in rec.status[:, 0])
    assert seen == {0, 1, 2, 3}


# ----------------------------------------------------------------------------- records == generic pieces
def _reference_samples(task, theta_path, z, beta):
    """Walk the chain with the numpy reference rollout; yield (X, U, R, Q, resets) per iteration."""
    x = None
    for t in range(z.shape[0]):
        X, U, R, xn, resets, div = task.rollout(theta_path[t][None, :], z[t][None, :],
                                                x if task.carry_over else None)
        assert not div[0]
        x = xn
        yield X[0], U[0], R[0], discounted_returns(R[0], beta), int(resets[0])


@pytest.mark.parametrize("carry_over", [True, False])
def test_records_equal_the_generic_pieces(carry_over):
    task = LQGTask(reward_offset=15.0, reset_bound=2.0, carry_over=carry_over, initial_mean=0.5, initial_sd=1.5)
    n, n_iter, beta, trial = 150, 6, 0.95, 4
    rec = run_lqg_chains(task, [ChainSpec((0.0, -0.6), (2,))], trials=range(trial, trial + 1), n_iter=n_iter,
                         n_samples=n, seed=SEED, beta=beta)
    assert np.all(rec.status == 0)
    z = trial_noise(SEED, trial, n_iter, n)
    th = rec.theta[0, 0]
    samples = list(_reference_samples(task, th, z, beta))
    assert sum(s[4] for s in samples) > 0  # the reset bound was exercised
    for t, (X, U, R, Q, resets) in enumerate(samples):
        if not carry_over or t == 0:
            assert X[0] == 0.5 + 1.5 * z[t, 0]
        np.testing.assert_allclose(rec.qsum[0, 0, t], Q.sum(), rtol=1e-12)
        np.testing.assert_allclose(rec.rmean[0, 0, t], R.mean(), rtol=1e-12)
        np.testing.assert_allclose(rec.qmin[0, 0, t], Q.min(), rtol=1e-12)
        assert rec.nreset[0, 0, t] == resets
        fit = weighted_mle(_model(2), X, U, Q)
        np.testing.assert_allclose(rec.wll[0, 0, t, 2], fit.llf, rtol=1e-9)
        np.testing.assert_array_equal(rec.wll[0, 0, t, :2], 0.0)  # not a candidate
        np.testing.assert_allclose(th[t + 1], fit.params, rtol=0, atol=1e-9)
        assert rec.chosen[0, 0, t] == 2


def _criterion(name, llf, qsum, n, k):
    m = k + 1
    return {"wll": llf, "ic-raw": llf - 0.5 * m * math.log(n), "ic": llf * n / qsum - 0.5 * m * math.log(n)}[name]


@pytest.mark.parametrize("criterion,beta,c", [("ic", 0.99, 10.0), ("ic-raw", 0.99, 10.0), ("wll", 0.99, 10.0),
                                              ("ic-raw", 0.0, 30.0)])
def test_algorithm_2_selects_the_best_candidate_on_the_shared_sample(criterion, beta, c):
    """Each iteration fits every candidate to the one sample and follows the argmax (eq. 12).

    With beta = 0 the raw weights are the rewards, O(c), so the raw IC's penalty matters too.
    """
    task = LQGTask(reward_offset=c, reset_bound=5.0)
    orders = (1, 2, 3)
    n, n_iter, trials = 200, 20, range(0, 2)
    rec = run_lqg_chains(task, [ChainSpec((0.0, -0.5), orders, criterion)], trials=trials,
                         n_iter=n_iter, n_samples=n, seed=SEED, beta=beta)
    assert np.all(rec.status == 0)
    gaps, n_failed = [], 0
    for j, trial in enumerate(trials):
        z = trial_noise(SEED, trial, n_iter, n)
        th = rec.theta[j, 0]
        for t, (X, U, R, Q, _) in enumerate(_reference_samples(task, th, z, beta)):
            # a candidate without a maximiser on this sample (indefinite Gram when some Q < 0)
            # cannot be selected
            fits, failed = {}, 0
            for k in orders:
                try:
                    fits[k] = weighted_mle(_model(k), X, U, Q, negative_weights="allow")
                except (InvalidWeightsError, RankDeficientError):
                    failed += 1
            assert rec.nfail[j, 0, t] == failed
            n_failed += failed
            scores = {k: _criterion(criterion, fits[k].llf, Q.sum(), n, k) for k in fits}
            best = max(scores, key=scores.get)
            assert rec.chosen[j, 0, t] == best, (trial, t, scores)
            if len(scores) > 1:
                gaps.append(sorted(scores.values())[-1] - sorted(scores.values())[-2])
            for k in fits:
                np.testing.assert_allclose(rec.wll[j, 0, t, k], fits[k].llf, rtol=1e-9)
            expected = np.zeros(4)
            expected[: best + 1] = fits[best].params
            np.testing.assert_allclose(th[t + 1], expected, rtol=0, atol=1e-9)
    if criterion != "ic" and beta > 0:  # the skip rule was exercised (c = 10 gives some Q < 0 at the sequence ends)
        assert n_failed > 0
    if criterion == "wll":  # nested models on one sample: the largest fitted one always wins
        assert all(rec.chosen[j, 0, t] == max(k for k in orders if rec.wll[j, 0, t, k] != 0)
                   for j in range(2) for t in range(n_iter))
    else:  # the test has power: some decisions are closer than one parameter's penalty
        assert min(gaps) < 0.5 * math.log(n)
        if criterion == "ic" or beta == 0:
            assert len(np.unique(rec.chosen[:, 0])) > 1


def test_chains_of_one_trial_share_the_noise():
    # Common random numbers: a chain's result does not depend on the other chains of its trial.
    task = LQGTask(reward_offset=10.0, reset_bound=5.0)
    a = ChainSpec((0.0, -0.5), (1, 2, 3), "ic")
    b = ChainSpec((0.0, -0.8), (2,))
    both = run_lqg_chains(task, [a, b], trials=3, n_iter=10, n_samples=100, seed=SEED)
    alone_a = run_lqg_chains(task, [a], trials=3, n_iter=10, n_samples=100, seed=SEED)
    alone_b = run_lqg_chains(task, [b], trials=3, n_iter=10, n_samples=100, seed=SEED)
    np.testing.assert_array_equal(both.theta[:, 0], alone_a.theta[:, 0])
    np.testing.assert_array_equal(both.chosen[:, 0], alone_a.chosen[:, 0])
    np.testing.assert_array_equal(both.theta[:, 1, :, :3], alone_b.theta[:, 0])
    np.testing.assert_array_equal(both.qsum[:, 1], alone_b.qsum[:, 0])


def test_stop_on_negative_weights_option():
    task = LQGTask(reward_offset=2.0, reset_bound=5.0)
    rec = run_lqg_chains(task, [ChainSpec((0.0, -0.5), (1,))], trials=4, n_iter=5, n_samples=200, seed=SEED,
                         negative_weights="stop")
    for j in range(4):
        t = int(rec.stop_iter[j, 0])
        assert rec.status[j, 0] == 2 and t < 5
        assert rec.qmin[j, 0, t] < 0 and np.all(rec.qmin[j, 0, :t] >= 0)
        np.testing.assert_array_equal(rec.chosen[j, 0, t:], -1)
        np.testing.assert_array_equal(rec.theta[j, 0, t + 1], rec.theta[j, 0, t])


# ----------------------------------------------------------------------------- reproducibility
def _assert_records_equal(a: ChainRecords, b: ChainRecords, rows_a=slice(None), rows_b=slice(None)):
    for name in FIELDS:
        assert np.array_equal(getattr(a, name)[rows_a], getattr(b, name)[rows_b]), name


@pytest.mark.parametrize("chains", [
    [ChainSpec((0.0, -0.5), (1,))],
    [ChainSpec((0.0, -0.5), (1, 2, 3), "ic"), ChainSpec((0.0, -0.5), (1, 2, 3), "wll")],
])
def test_trials_are_bit_identical_across_batching(chains):
    task = LQGTask(reward_offset=10.0, reset_bound=5.0)
    kw = dict(n_iter=15, n_samples=100, seed=SEED)
    full = run_lqg_chains(task, chains, trials=range(0, 12), **kw)
    np.testing.assert_array_equal(full.trial_indices, np.arange(12))
    one = run_lqg_chains(task, chains, trials=range(5, 6), **kw)
    _assert_records_equal(full, one, slice(5, 6))
    chunked = run_lqg_chains(task, chains, trials=12, chunk_size=5, **kw)
    _assert_records_equal(full, chunked)
    two = run_lqg_chains(task, chains, trials=12, n_threads=2, **kw)
    _assert_records_equal(full, two)
    try:
        single = run_lqg_chains(task, chains, trials=12, n_threads=1, chunk_size=7, **kw)
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)  # n_threads sets numba's global
    _assert_records_equal(full, single)
    # and different seeds give different trials
    other = run_lqg_chains(task, chains, trials=range(0, 12), n_iter=15, n_samples=100, seed=SEED + 1)
    assert not np.array_equal(full.theta, other.theta)
    assert not np.array_equal(full.theta[0], full.theta[1])


def test_trial_noise_equals_block_by_block_draws():
    n_iter, n = 7, 13
    z = trial_noise(SEED, 3, n_iter, n)
    assert z.shape == (n_iter, 2 * n + 1)
    rng = trial_rng(SEED, 3)
    blocks = np.stack([rng.standard_normal(2 * n + 1) for _ in range(n_iter)])
    np.testing.assert_array_equal(z, blocks)
    out = np.empty((n_iter, 2 * n + 1))
    assert trial_noise(SEED, 3, n_iter, n, out=out) is out
    np.testing.assert_array_equal(out, blocks)


def test_trial_rng_depends_on_seed_and_index_only():
    a = trial_rng(SEED, 2).standard_normal(5)
    np.testing.assert_array_equal(a, trial_rng(SEED, 2).standard_normal(5))
    assert not np.array_equal(a, trial_rng(SEED, 3).standard_normal(5))
    assert not np.array_equal(a, trial_rng(SEED + 1, 2).standard_normal(5))


def test_progress_is_called_per_chunk():
    done = []
    run_lqg_chains(LQGTask(), [ChainSpec((0.0, -0.5), (1,))], trials=7, n_iter=2, n_samples=50, chunk_size=3,
                   progress=done.append)
    assert done == [3, 3, 1]


# ----------------------------------------------------------------------------- bad input
def test_unknown_criterion_suggests():
    with pytest.raises(ParameterError) as e:
        ChainSpec((0.0, -0.5), (1, 2), "icc")
    assert "Did you mean 'ic'" in str(e.value) and "\n" not in str(e.value)


def test_empty_orders():
    with pytest.raises(ParameterError) as e:
        ChainSpec((0.0, -0.5), ())
    assert "\n" not in str(e.value)


def test_fixed_criterion_needs_one_order():
    with pytest.raises(ParameterError) as e:
        ChainSpec((0.0, -0.5), (1, 2), "fixed")
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("orders,exc", [((-1,), ParameterError), ((21,), ParameterError),
                                        ((1.5,), ParameterTypeError)])
def test_bad_orders(orders, exc):
    with pytest.raises(exc):
        ChainSpec((0.0, -0.5), orders)


@pytest.mark.parametrize("kw", [
    dict(n_samples=3),  # order 3 has 4 parameters
    dict(beta=1.0), dict(beta=-0.01), dict(beta=float("nan")),
    dict(n_iter=0), dict(chunk_size=0), dict(variance=0.0), dict(negative_weights="raise"),
])
def test_bad_run_arguments(kw):
    args = dict(trials=2, n_iter=2, n_samples=50)
    args.update(kw)
    with pytest.raises(ParameterError) as e:
        run_lqg_chains(LQGTask(), [ChainSpec((0.0, -0.5), (3,))], **args)
    assert "\n" not in str(e.value)


def test_bad_chains():
    with pytest.raises(ParameterError):
        run_lqg_chains(LQGTask(), [], trials=2)
    with pytest.raises(ParameterError):
        run_lqg_chains(LQGTask(), [ChainSpec((0.0, -0.5, 0.1), (1,))], trials=2)  # start longer than order
    with pytest.raises(ParameterError):
        run_lqg_chains(LQGTask(), [ChainSpec((0.0, float("nan")), (1,))], trials=2)


def test_start_must_fit_the_chains_own_orders():
    # A start with an x^2 term for an order-1 chain: the first sample would come from a model
    # that is not a candidate of the chain, and whether it is accepted would depend on the
    # other chains of the run (alone it is rejected).
    bad = ChainSpec((0.0, -0.5, 0.1), (1,))
    with pytest.raises(ParameterError):
        run_lqg_chains(LQGTask(), [bad], trials=1, n_iter=2, n_samples=50)
    with pytest.raises(ParameterError):
        run_lqg_chains(LQGTask(), [bad, ChainSpec((0.0, -0.5), (3,))], trials=1, n_iter=2, n_samples=50)


@pytest.mark.parametrize("trials", [0, range(0), range(5, 5)])
def test_zero_trials_is_a_one_line_parameter_error(trials):
    with pytest.raises(ParameterError, match=r"^trials must hold at least one trial; got .*\.$") as e:
        run_lqg_chains(LQGTask(), [ChainSpec((0.0, -0.5), (1,))], trials=trials, n_iter=2, n_samples=50)
    assert "\n" not in str(e.value)
