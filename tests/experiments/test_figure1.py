"""Algorithm 2 and the Figure 1 experiment: the fused path against select_model, invariances."""

import numpy as np
import pytest

from wlps import LinearGaussianPolicy, Polynomial
from wlps.envs.lqg import LQGTask
from wlps.experiments.figure1 import Figure1Config, _apply, run_figure1
from wlps.returns import discounted_returns
from wlps.search.batched import ChainSpec, run_lqg_chains, trial_noise
from wlps.selection import select_model


def small(**kw):
    base = dict(trials=24, iterations=15, samples=100)
    base.update(kw)
    return Figure1Config(**base)


def test_hundred_trial_figure_has_ic_mode_at_k1():
    d = run_figure1(Figure1Config(trials=100))
    for arm in ("ic", "wll"):
        a = d["arms"][arm]
        assert sum(a["counts"].values()) + a["diverged"] == 100
    ic = d["arms"]["ic"]["counts"]
    assert max(ic, key=ic.get) == "1"
    assert d["arms"]["ic"]["mode"] == 1
    # shared sample, positive weights: nested models can only raise the WLL
    assert d["arms"]["wll"]["counts"]["5"] == 100 - d["arms"]["wll"]["diverged"]


@pytest.mark.parametrize("reading", ["a", "b"])
def test_identical_across_chunkings_and_trial_splits(reading):
    cfg = small(reading=reading)
    full = run_figure1(cfg)
    chunked = run_figure1(cfg, chunk_size=5)
    assert full["arms"] == chunked["arms"]
    a = run_figure1(cfg, trials=range(0, 10))
    b = run_figure1(cfg, trials=range(10, 24))
    for arm in ("ic", "wll"):
        for k in full["arms"][arm]["counts"]:
            assert a["arms"][arm]["counts"][k] + b["arms"][arm]["counts"][k] == full["arms"][arm]["counts"][k]


def test_fused_selection_equals_select_model_on_the_shared_sample():
    task = LQGTask(reward_offset=50.0, reset_bound=5.0, action_bound=5.0)
    n, orders, seed = 150, (1, 2, 3, 4, 5), 3
    chains = [ChainSpec(start=(0.0, -0.5), orders=orders, criterion="ic"),
              ChainSpec(start=(0.0, -0.5), orders=orders, criterion="wll")]
    rec = run_lqg_chains(task, chains, trials=range(4), n_iter=1, n_samples=n, seed=seed)
    models = [LinearGaussianPolicy(Polynomial(k)) for k in orders]
    for i in range(4):
        z = trial_noise(seed, i, 1, n)[0]
        X, U, R, *_ = task.rollout(np.array([[0.0, -0.5]]), z[None, :])
        Q = discounted_returns(R[0], 0.99)
        t_ic = select_model(models, X[0], U[0], Q, "ic")
        t_wll = select_model(models, X[0], U[0], Q, "wll")
        assert rec.chosen[i, 0, 0] == orders[t_ic.best]
        assert rec.chosen[i, 1, 0] == orders[t_wll.best]
        np.testing.assert_allclose(rec.wll[i, 0, 0, 1:], [f.llf for f in t_ic.fits], rtol=1e-9)
        np.testing.assert_allclose(rec.theta[i, 0, 1, : orders[t_ic.best] + 1], t_ic.best_fit.params,
                                   rtol=1e-8, atol=1e-10)


def test_reading_b_scores_each_chain_on_its_own_sample():
    # at the first iteration every chain starts at the same parameters on the same noise, so its
    # sample is the shared one and reading (b)'s choice equals reading (a)'s
    cfg_a, cfg_b = small(reading="a", iterations=1), small(reading="b", iterations=1)
    da, db = run_figure1(cfg_a), run_figure1(cfg_b)
    assert da["arms"]["ic"]["counts"] == db["arms"]["ic"]["counts"]
    assert da["arms"]["wll"]["counts"] == db["arms"]["wll"]["counts"]


def test_raw_ic_behaves_like_wll_on_a_shared_sample():
    # with raw Q (~100 x the reward) the (m/2) ln n penalty is negligible: eq. 12 literally
    d = run_figure1(small(weights="raw"))
    assert d["arms"]["ic"]["counts"] == d["arms"]["wll"]["counts"]


def test_protocol_is_recorded_and_sensitivity_changes_apply():
    cfg = _apply(small(), {"reading": "b", "task.reset_bound": None})
    assert cfg.reading == "b" and cfg.task.reset_bound is None and cfg.task.action_bound == 5.0
    d = run_figure1(small(trials=3, iterations=2))
    c = d["config"]
    for key in ("reading", "weights", "orders", "start", "beta", "seed", "negative_weights"):
        assert key in c
    for key in ("reward_offset", "reset_bound", "action_bound", "carry_over", "initial_mean", "initial_sd"):
        assert key in c["task"]


@pytest.mark.parametrize("kw, match", [
    ({"orders": (0, 1)}, "orders must be"),
    ({"orders": ()}, "at least one"),
    ({"orders": (3, 1)}, "increasing"),
    ({"reading": "c"}, "reading must be one of"),
    ({"weights": "unit"}, "weights must be one of"),
    ({"start": (0.0, -0.5, 0.1), "orders": (1, 2)}, "start has 3"),
    ({"samples": 5}, "samples must exceed"),
])
def test_bad_config(kw, match):
    from wlps import ParameterError

    with pytest.raises(ParameterError, match=match):
        small(**kw)


# ----------------------------------------------------------------------------- --learner
@pytest.mark.parametrize("reading", ["a", "b"])
def test_the_batched_path_with_the_paper_learner_is_the_kernel_path(reading):
    """figure1_trials on BatchedSelectingWLPS chains (learner 'paper', select_every 1) gives the
    kernel's selections, stops and final policies. The runs are short: an order-5 chain near the
    bounds amplifies rounding ~10x per iteration (tests/search/test_selecting.py compares whole
    runs step by step), so after 12 iterations the two differ by ~1e-9."""
    from wlps.experiments.figure1 import _batched_trials, figure1_trials

    cfg = Figure1Config(trials=8, iterations=12, reading=reading)
    kernel = figure1_trials(cfg, range(8))
    batched = _batched_trials(cfg, list(range(8)))
    assert kernel.keys() == batched.keys()
    for k in kernel:
        if k.startswith("final_") or k == "theta1_final":
            np.testing.assert_allclose(batched[k], kernel[k], rtol=0, atol=1e-7)
        else:
            np.testing.assert_array_equal(batched[k], kernel[k], err_msg=k)


def test_recommended_learner_is_recorded_and_scored():
    """The recommended learner's IC arm ends within 1 % of the optimal cost far more often than
    the paper's learner at the same budget (by more than 3 binomial SEs of the difference), and
    its score is the share of trials whose final linear policy is within 1 % by the closed form."""
    from wlps.envs import lqg_truth
    from wlps.experiments.figure1 import figure1_trials, summarize_figure1

    T = 12
    cfg = Figure1Config(trials=T, iterations=40, learner="recommended", select_every=10)
    per_trial = figure1_trials(cfg, range(T))
    d = summarize_figure1(cfg, per_trial, 1.0)
    assert d["config"]["learner"] == "recommended" and d["config"]["select_every"] == 10
    rec = d["arms"]["ic"]["frac_within_1pct"]
    # the score, recomputed from the final policies (every IC trial ends on order 1 here)
    final = per_trial["final_ic"]
    assert d["arms"]["ic"]["counts"]["1"] == T and np.all(final[:, 2:] == 0.0)
    opt = lqg_truth.optimal_params(cfg.beta)
    excess = lqg_truth.excess_mean_policy_cost(final[:, 0], final[:, 1], cfg.beta)
    assert rec == np.mean(excess <= 0.01 * lqg_truth.mean_policy_cost(opt[0], opt[1]))
    paper = run_figure1(Figure1Config(trials=T, iterations=40))["arms"]["ic"]["frac_within_1pct"]
    se = np.sqrt(rec * (1 - rec) / T + paper * (1 - paper) / T)
    assert rec - paper > 3 * se, (rec, paper, se)
    # the WLL arm ends on order 5 (nested fits on one sample), whose cost is estimated by Monte Carlo
    assert d["arms"]["wll"]["counts"]["5"] == T


@pytest.mark.parametrize("kw,err", [({"learner": "proximal"}, "ParameterError"),
                                    ({"select_every": 0}, "ParameterError"),
                                    ({"select_every": 1.5}, "ParameterTypeError")])
def test_learner_options_are_checked(kw, err):
    import wlps._validation as v

    with pytest.raises(getattr(v, err), match=next(iter(kw))):
        Figure1Config(**kw)


def test_cli_learner_flag_records_the_rule(tmp_path, capsys):
    import json

    from wlps.cli import main

    out = tmp_path / "f1"
    assert main(["figure1", "--learner", "recommended", "--trials", "2", "--iterations", "20",
                 "--out", str(out)]) == 0
    d = json.loads((out / "figure1.json").read_text())
    assert d["config"]["learner"] == "recommended" and d["config"]["select_every"] == 10
    assert "within 1 % of the optimal cost" in capsys.readouterr().out
    assert main(["figure1", "--select-every", "0", "--trials", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "select_every" in err[0]


def test_cli_accepts_the_documented_negative_weights_policies(tmp_path):
    """docs/figure1.md documents allow|solve|stop; the CLI takes all three."""
    import json

    from wlps.cli import main

    for policy in ("allow", "solve", "stop"):
        out = tmp_path / policy
        assert main(["figure1", "--negative-weights", policy, "--reward-offset", "5", "--trials", "2",
                     "--iterations", "5", "--out", str(out)]) == 0
        assert json.loads((out / "figure1.json").read_text())["config"]["negative_weights"] == policy
