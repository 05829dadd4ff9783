"""Algorithm 2 (``SelectingWLPS``, ``compare_chains``): the readable search, and the fused kernel
proven to be the same computation over whole runs.

The kernel (``run_lqg_chains``) is the accelerator of one configuration of ``SelectingWLPS``:
polynomial models on the paper's LQG, ``Q^beta`` weights, the paper's learner. Every test here
runs both for all iterations, for both readings, every criterion, every negative-weights policy
and the bound flags.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from wlps._validation import ParameterError, ParameterTypeError
from wlps.envs.lqg import STATUS, LQGSampler, LQGTask
from wlps.experiments.figure1 import Figure1Config, figure1_trials
from wlps.features import Identity, Polynomial
from wlps.policies import LinearGaussianPolicy
from wlps.search.batched import ChainSpec, run_lqg_chains, trial_rng
from wlps.search.proximal import ProximalWLPS
from wlps.search.selecting import (
    BatchedSelectingWLPS,
    SelectingWLPS,
    chain_scores,
    chain_winner,
    compare_chains,
    transfer_params,
)
from wlps.selection import ic, select_model

SEED = 3
ORDERS = (1, 2, 3, 4, 5)
MODELS = [LinearGaussianPolicy(Polynomial(k), variance=0.5) for k in ORDERS]
BOUNDED = LQGTask(reward_offset=50.0, reset_bound=5.0, action_bound=5.0)
REASON = {"max_iter": "ok", "diverged": "diverged", "negative_weights": "negative_weights",
          "ill_conditioned": "ill_conditioned"}
KERNEL_CRITERION = {("ic", "normalized"): "ic", ("ic", "raw"): "ic-raw", ("wll", "raw"): "wll"}


def _selecting(task, trial, *, criterion="ic", weights="normalized", negative_weights="allow",
               n_iter=200, n=200, models=MODELS, start=(0.0, -0.5), seed=SEED):
    search = SelectingWLPS(models, start, criterion=criterion, weights=weights,
                           negative_weights=negative_weights, max_iter=n_iter)
    return search.run(LQGSampler(task, models[0], n, trial_rng(seed, trial)))


def _padded(params, K=max(ORDERS)):
    """Coefficients padded with zeros to order K (the kernel's layout)."""
    out = np.zeros(K + 1)
    out[: len(params)] = params
    return out


def _assert_same_run(rec, j, res):
    """One kernel chain (record row j, chain 0) equals one readable run, iteration by iteration."""
    path = np.array([_padded(p) for p in res.params_path()])
    np.testing.assert_allclose(rec.theta[j, 0, : len(path)], path, rtol=0, atol=1e-8)
    ok = res.winners >= 0
    np.testing.assert_array_equal(rec.chosen[j, 0, : ok.sum()], np.asarray(ORDERS)[res.winners[ok]])
    assert STATUS[int(rec.status[j, 0])] == REASON[res.stop_reason]


CASES = [
    # (task, criterion, weights, negative_weights)
    (BOUNDED, "ic", "normalized", "allow"),  # the Figure 1 default
    (BOUNDED, "ic", "raw", "allow"),
    (BOUNDED, "wll", "raw", "allow"),
    (LQGTask(reward_offset=50.0, reset_bound=5.0), "ic", "normalized", "allow"),  # no action bound
    (LQGTask(reward_offset=50.0, action_bound=5.0), "ic", "normalized", "allow"),  # no reset bound
    (LQGTask(reward_offset=8.0, reset_bound=5.0, action_bound=5.0), "ic", "normalized", "allow"),
    (LQGTask(reward_offset=8.0, reset_bound=5.0, action_bound=5.0), "ic", "normalized", "solve"),
    (LQGTask(reward_offset=8.0, reset_bound=5.0, action_bound=5.0), "ic", "normalized", "stop"),
]


def _kernel(task, trials, criterion="ic", weights="normalized", negative_weights="allow", n_iter=200):
    return run_lqg_chains(task, [ChainSpec((0.0, -0.5), ORDERS, KERNEL_CRITERION[criterion, weights])],
                          trials=trials, n_iter=n_iter, n_samples=200, seed=SEED,
                          negative_weights=negative_weights)


def _replay(task, rec, j, c, models, *, seed=SEED, trial=None, **kw):
    """Run the readable update along kernel chain ``c`` of record row ``j``: at every iteration
    the kernel's policy generates the sample (same stream), the readable search takes one step
    from it, and its step must be the kernel's next policy and winner. Returns the readable
    iteration records, up to and including a stop."""
    orders = [m.features.order for m in models]
    sampler = LQGSampler(task, models[0], 200, trial_rng(seed, j if trial is None else trial))
    current, records = 0, []
    for t in range(rec.chosen.shape[2]):
        step = SelectingWLPS(models, rec.theta[j, c, t, : orders[current] + 1], initial=current,
                             max_iter=1, **kw)
        r = step.tell(sampler(step.ask()))
        records.append(r)
        if rec.chosen[j, c, t] < 0:  # the kernel stopped here: so does the readable update
            assert STATUS[int(rec.status[j, c])] == step.stop_reason
            assert rec.stop_iter[j, c] == t
            return records, step.stop_reason
        current = orders.index(int(rec.chosen[j, c, t]))
        assert r.info["winner"] == current, t
        nxt = rec.theta[j, c, t + 1]
        np.testing.assert_allclose(_padded(r.new_params), nxt, rtol=0,
                                   atol=1e-10 * max(1.0, np.abs(nxt).max()))
    assert rec.status[j, c] == 0
    return records, "max_iter"


@pytest.mark.parametrize("task,criterion,weights,negative_weights", CASES)
def test_reading_a_equals_the_fused_kernel_at_every_iteration(task, criterion, weights, negative_weights):
    """Along the kernel's whole run, the readable update maps each iteration's policy and sample to
    the kernel's next policy and winner, and stops where and why the kernel stops.

    (Free-running chains are compared in the next test: a higher-order chain near the bounds
    amplifies rounding by up to ~100 per iteration, so two correct implementations part ways.)
    """
    trials = range(2 if task is BOUNDED and criterion == "ic" else 1)
    rec = _kernel(task, trials, criterion, weights, negative_weights)
    for j in trials:
        _replay(task, rec, j, 0, MODELS, criterion=criterion, weights=weights,
                negative_weights=negative_weights)


def test_reading_a_free_running_equals_the_kernel_where_rounding_is_not_amplified():
    """Whole free-running runs agree to 1e-8 on every trial whose readable run is stable to its
    own rounding (a 1e-13 change of the start moves it by < 1e-9); on the others the kernel is no
    farther from the readable run than that perturbed run is."""
    trials = range(3)
    rec = _kernel(BOUNDED, trials)
    stable = 0
    for j, i in enumerate(trials):
        res = _selecting(BOUNDED, i)
        twin = _selecting(BOUNDED, i, start=(0.0, -0.5 + 1e-13))
        path = np.array([_padded(p) for p in res.params_path()])
        self_gap = np.abs(np.array([_padded(p) for p in twin.params_path()]) - path).max()
        gap = np.abs(rec.theta[j, 0, : len(path)] - path).max()
        if self_gap < 1e-9:
            stable += 1
            _assert_same_run(rec, j, res)
        else:
            assert gap <= 10 * self_gap + 1e-8
    assert stable >= 1


def test_the_cases_reach_negative_weights_and_higher_orders():
    """The cases above are not all the same easy run: some samples have Q < 0 and higher orders win."""
    low_c = CASES[-1][0]
    stop = _selecting(low_c, 0, negative_weights="stop", n_iter=200)
    allow = _selecting(low_c, 0, negative_weights="allow", n_iter=200)
    assert stop.stop_reason == "negative_weights"
    assert any(h.n_negative > 0 for h in allow.history)
    wll = _selecting(BOUNDED, 0, criterion="wll", weights="raw", n_iter=30)
    assert (wll.winners == len(ORDERS) - 1).any()


def test_reading_b_equals_the_kernel_figure1():
    """compare_chains over one single-model search per order = Figure 1's reading (b) selection
    (each chain replayed along the kernel's, as in reading (a))."""
    from wlps.experiments.figure1 import _chains
    from wlps.search.selecting import SelectionResult

    cfg = Figure1Config(trials=2, iterations=60, reading="b")
    kernel = figure1_trials(cfg, range(2))
    rec = run_lqg_chains(cfg.task, _chains(cfg), trials=range(2), n_iter=cfg.iterations,
                         n_samples=cfg.samples, seed=cfg.seed)
    for i in range(2):
        runs = []
        for c, m in enumerate(MODELS):
            records, reason = _replay(cfg.task, rec, i, c, [m], seed=cfg.seed)
            runs.append(SelectionResult(records[-1].new_params, tuple(records), reason, len(records),
                                        model=m))
        for arm in ("ic", "wll"):
            cmp = compare_chains(runs, arm, cfg.weights)
            got = np.where(cmp.winners >= 0, np.asarray(ORDERS)[cmp.winners], -1)
            np.testing.assert_array_equal(got, kernel[f"sel_{arm}"][i])


# ----------------------------------------------------------------------------- the readable update
def test_update_scores_every_candidate_with_select_model():
    res = _selecting(BOUNDED, 0, n_iter=3)
    rec = res.history[1]
    # the sample of iteration 1, refitted from scratch, gives the recorded scores and winner
    sampler = LQGSampler(BOUNDED, MODELS[0], 200, trial_rng(SEED, 0))
    sampler(MODELS[0].bind(res.history[0].params))
    batch = sampler(MODELS[res.winners[0]].bind(rec.params))
    from wlps.search.wlps import DiscountedReturns

    table = select_model(MODELS, batch.X, batch.U, DiscountedReturns(0.99)(batch), "ic")
    np.testing.assert_allclose(rec.info["scores"], table.scores, rtol=1e-12)
    assert rec.info["winner"] == table.best == res.winners[1]
    np.testing.assert_allclose(rec.new_params, table.best_fit.params, rtol=1e-12)


def test_any_candidate_models_and_a_callable_criterion():
    """Candidates need not be nested polynomials; a criterion may be any callable of a fit."""
    models = [LinearGaussianPolicy(Identity(d_x=1, bias=False)), LinearGaussianPolicy(Identity(d_x=1)),
              LinearGaussianPolicy(Polynomial(3))]
    crit = functools.partial(ic, weights="raw")
    search = SelectingWLPS(models, [-0.5], criterion=crit, max_iter=5)
    res = search.run(LQGSampler(BOUNDED, models[0], 200, trial_rng(0, 0)))
    assert res.stop_reason == "max_iter" and res.scores.shape == (5, 3)
    assert res.model is models[res.model_index]
    assert res.params.shape == (res.model.n_params,)


def test_transfer_params_is_exact_for_nested_models_and_projects_otherwise():
    X = np.linspace(-2, 2, 50)
    p = transfer_params(MODELS[0], np.array([0.1, -0.6]), MODELS[2], X)
    np.testing.assert_allclose(p, [0.1, -0.6, 0, 0], atol=1e-12)
    back = transfer_params(MODELS[1], np.array([0.0, -0.6, 0.2]), MODELS[0], X)
    Phi = np.column_stack([np.ones_like(X), X])
    want = np.linalg.lstsq(Phi, -0.6 * X + 0.2 * X**2, rcond=None)[0]
    np.testing.assert_allclose(back, want, atol=1e-12)


def test_learner_updates_the_selected_model_by_its_own_rule():
    """With one candidate, SelectingWLPS(learner=ProximalWLPS) is ProximalWLPS itself."""
    n_iter = 40
    alone = ProximalWLPS(MODELS[0], [0.0, -0.5], max_iter=n_iter).run(
        LQGSampler(BOUNDED, MODELS[0], 200, trial_rng(SEED, 0)))
    sel = SelectingWLPS([MODELS[0]], [0.0, -0.5], learner=ProximalWLPS, max_iter=n_iter).run(
        LQGSampler(BOUNDED, MODELS[0], 200, trial_rng(SEED, 0)))
    np.testing.assert_array_equal(sel.params, alone.params)
    np.testing.assert_array_equal(np.vstack(sel.params_path()), alone.params_path())


def test_a_model_switch_carries_the_iterate_average_by_the_transfer():
    """With ProximalWLPS as the learner a switch continues the run's Polyak average: the reported
    parameters are the mean of the iterates from round(average_from * max_iter) on, each carried
    into the final model by the switches after it, here by np.linalg.lstsq of its mean actions
    on the polynomial design of each switch's batch (the independent computation)."""
    n_iter, average_from = 60, 0.1
    search = SelectingWLPS(MODELS, [0.0, -0.5], max_iter=n_iter,
                           learner=functools.partial(ProximalWLPS, average_from=average_from))
    sample = LQGSampler(BOUNDED, MODELS[0], 200, trial_rng(SEED, 0))
    states = []
    while not search.done:
        batch = sample(search.ask())
        states.append(np.ravel(batch.X))
        search.tell(batch)
    res = search.result()
    w = res.winners
    switches = [j for j in range(1, n_iter) if w[j] != w[j - 1]]
    first = round(average_from * n_iter)  # theta_k (after k updates) for k >= first
    assert res.stop_reason == "max_iter" and sum(j > first for j in switches) >= 3

    def carried(i):  # iterate i (history index) carried through the later switches
        theta = res.history[i].new_params
        for j in (j for j in switches if j > i):
            V = lambda k: np.vander(states[j], ORDERS[w[k]] + 1, increasing=True)  # noqa: E731
            theta = np.linalg.lstsq(V(j), V(j - 1) @ theta, rcond=None)[0]
        return theta

    want = np.mean([carried(i) for i in range(first - 1, n_iter)], axis=0)
    np.testing.assert_allclose(res.params, want, rtol=0, atol=1e-9)
    # the former rule, the average restarted at the last switch, is another estimate
    restarted = np.mean([h.new_params for h in res.history[switches[-1]:]], axis=0)
    assert np.max(np.abs(restarted - want)) > 1e-3


@pytest.mark.parametrize("average,count", [([0.0, -0.5, 0.1], 3), ([0.0, -0.5], -1)])
def test_continue_average_refuses_a_wrong_size_or_count(average, count):
    with pytest.raises(ParameterError) as e:
        ProximalWLPS(MODELS[0], [0.0, -0.5], max_iter=10).continue_average(average, count, done=2)
    assert "\n" not in str(e.value)


def test_select_every_chooses_by_the_criterion_summed_over_the_window():
    w = 4
    res = SelectingWLPS(MODELS, [0.0, -0.5], select_every=w, max_iter=9).run(
        LQGSampler(BOUNDED, MODELS[0], 200, trial_rng(0, 1)))
    assert np.isfinite(res.scores).all()  # every candidate is scored on every batch
    for t in range(9):
        if (t + 1) % w:
            assert res.winners[t] == (res.winners[t - 1] if t else 0)
        else:
            assert res.winners[t] == np.argmax(res.scores[t + 1 - w: t + 1].sum(axis=0))


def test_chain_scores_mark_stopped_chains():
    llf = np.array([[-10.0, -9.0], [-10.0, -9.0]])
    alive = np.array([[True, True], [True, False]])
    s = chain_scores(llf, [2, 3], 200, np.full((2, 2), 100.0), alive, "wll", "raw")
    np.testing.assert_array_equal(chain_winner(s), [1, -1])


@pytest.mark.parametrize("kwargs,err", [
    ({"models": []}, ParameterError),
    ({"criterion": "bic"}, ParameterError),
    ({"weights": "scaled"}, ParameterError),
    ({"negative_weights": "ignore"}, ParameterError),
    ({"select_every": 0}, ParameterError),
    ({"initial": 7}, ParameterError),
    ({"learner": "proximal"}, ParameterError),
    ({"beta_": 0.9}, ParameterTypeError),
])
def test_bad_arguments_get_typed_errors(kwargs, err):
    args = {"models": MODELS, "start": [0.0, -0.5], **kwargs}
    with pytest.raises(err) as e:
        SelectingWLPS(args.pop("models"), args.pop("start"), **args)
    assert "\n" not in str(e.value)


# ----------------------------------------------------------------------------- the batched accelerator
def _drive_batched(method, task, trials, n_iter, seed=SEED, n=200):
    """Sample every trial's chain with LQGTask.rollout on the trial's stream (as LQGSampler)."""
    from wlps.search.batched import trial_noise

    Z = np.stack([trial_noise(seed, i, n_iter, n) for i in trials])
    x = None
    for t in range(n_iter):
        X, U, R, xn, _, div = task.rollout(method.propose()[:, 0], Z[:, t], x, sigma_u=np.sqrt(0.5))
        assert not div.any()
        assert method.update(X, U, R, np.ones(len(trials), bool)).all()
        x = xn
    return method


@pytest.mark.parametrize("learner,select_every", [(None, 1), (None, 7), ("proximal", 1), ("proximal", 7)])
def test_batched_selecting_equals_the_readable_search_over_whole_runs(learner, select_every):
    """BatchedSelectingWLPS is SelectingWLPS (with ProximalWLPS as the learner, or the paper's)
    vectorised over trials: the same winners and estimates, free-running, for 60 iterations."""
    trials, n_iter = range(3), 60
    B = len(trials)
    batched = _drive_batched(
        BatchedSelectingWLPS(np.tile([0.0, -0.5], (B, 1)), ORDERS, n_iter=n_iter, learner=learner,
                             select_every=select_every), BOUNDED, trials, n_iter)
    for b, i in enumerate(trials):
        res = SelectingWLPS(MODELS, [0.0, -0.5], max_iter=n_iter, select_every=select_every,
                            learner=None if learner is None else ProximalWLPS).run(
            LQGSampler(BOUNDED, MODELS[0], 200, trial_rng(SEED, i)))
        np.testing.assert_array_equal([w[b] for w in batched.winners], res.winners)
        np.testing.assert_allclose(batched.estimate()[b], _padded(res.params), rtol=0, atol=1e-12)
    switched = [len(set(w)) > 1 for w in np.array(batched.winners).T]
    if select_every == 1:  # these runs change model, so the transfer and the learner reset are exercised
        assert all(switched)
