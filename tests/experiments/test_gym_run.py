"""The Gymnasium driver (wlps run / wlps eval): reproducibility, saved policies, sweeps, bad input,
and the softmax pieces it needs (the proximal step, carrying a policy between models).

References: scipy.optimize on the proximal objective written out from the features; exact
equality for seeded runs and saved policies; evaluation-SE margins with fixed seeds.
"""

from __future__ import annotations

import dataclasses
import json
import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.special import logsumexp

from wlps.cli import main
from wlps import training as gr
from wlps.features import Fourier, Identity, RBF, Standardized, TotalDegreePolynomial
from wlps.policies import SoftmaxPolicy
from wlps.policies.linear_gaussian import LinearGaussianPolicy
from wlps.search.proximal import proximal_weight, softmax_kl, softmax_proximal_update
from wlps.search.selecting import transfer_params
from wlps._validation import ParameterError
from wlps.store import to_jsonable

SMALL = dict(features="poly:1,rbf:8", criterion="ic", iterations=3, samples=400, eval_episodes=3)


def _cli(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


def _strip(record):
    return {k: v for k, v in record.items() if k != "wall_s"}


# ------------------------------------------------------------------ the softmax pieces
def _states(n, seed):
    return np.random.default_rng(seed).normal(size=(n, 3))


def test_softmax_proximal_step_maximises_the_kl_penalised_objective():
    """The step is the maximiser of sum_i A_i ln pi'(u_i|x_i) - w_ref sum_j KL(pi(.|x'_j) || pi'(.|x'_j)),
    written here from the features and maximised by BFGS."""
    model = SoftmaxPolicy(Identity(d_x=3), 3)
    rng = np.random.default_rng(1)
    theta = rng.normal(0, 0.5, model.n_params)
    X, Xref = _states(300, 2), _states(200, 3)
    U = model.sample(theta, X, rng)
    A = rng.normal(size=300)
    new, _, C, _ = softmax_proximal_update(model, theta, X, U, A, Xref, A.std(), 3.5)
    Phi, Pr = Identity(d_x=3).transform(X), Identity(d_x=3).transform(Xref)
    P = model.mean(theta, Xref)
    w_ref = C * 300 / 200

    def logits(t):
        T = np.zeros((4, 3))
        T[:, 1:] = t.reshape(2, 4).T
        return T

    def neg(t):
        e, er = Phi @ logits(t), Pr @ logits(t)
        lp, lpr = e - logsumexp(e, axis=1, keepdims=True), er - logsumexp(er, axis=1, keepdims=True)
        return -(A @ lp[np.arange(300), U] + w_ref * np.sum(P * lpr))

    ref = minimize(neg, theta, method="BFGS", options={"gtol": 1e-9}).x
    np.testing.assert_allclose(new, ref, atol=1e-5)
    # C is the rule of the Gaussian step on the information matrices at theta
    GA, Gref = model.fisher(theta, X, A), (300 / 200) * model.fisher(theta, Xref)
    assert C == pytest.approx(float(proximal_weight(GA, Gref, 3.5 * A.std())))


def test_softmax_proximal_step_shrinks_as_kappa_grows():
    model = SoftmaxPolicy(Identity(d_x=3), 2)
    rng = np.random.default_rng(4)
    theta = rng.normal(0, 0.3, model.n_params)
    X = _states(400, 5)
    U = model.sample(theta, X, rng)
    A = rng.normal(size=400) + (U == 1)
    steps = [np.linalg.norm(softmax_proximal_update(model, theta, X, U, A, X, A.std(), k)[0] - theta)
             for k in (2.0, 8.0, 32.0)]
    assert steps[0] > steps[1] > steps[2] > 0


def test_softmax_kl_is_the_kl_of_the_logits():
    """softmax_kl against sum_a p_a (ln p_a - ln p'_a) written from the logits by logsumexp."""
    rng = np.random.default_rng(11)
    e0, e1 = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    l0, l1 = e0 - logsumexp(e0, axis=1, keepdims=True), e1 - logsumexp(e1, axis=1, keepdims=True)
    ref = np.mean(np.sum(np.exp(l0) * (l0 - l1), axis=1))
    assert softmax_kl(np.exp(l0), np.exp(l1)) == pytest.approx(ref, rel=1e-12)
    assert softmax_kl(np.exp(l0), np.exp(l0)) == 0.0


def test_softmax_kl_target_sets_the_step_kl_and_reaches_the_learner():
    model = SoftmaxPolicy(Identity(d_x=3), 3)
    rng = np.random.default_rng(12)
    theta = rng.normal(0, 0.5, model.n_params)
    X, Xref = _states(300, 13), _states(200, 14)
    U = model.sample(theta, X, rng)
    A = rng.normal(size=300) + (U == 2)
    steps = []
    for target in (0.003, 0.03):
        new, _, _, kl = softmax_proximal_update(model, theta, X, U, A, Xref, A.std(), 3.5, kl=target)
        assert kl == pytest.approx(target, rel=1e-2)
        assert softmax_kl(model.mean(theta, Xref), model.mean(new, Xref)) == pytest.approx(kl, rel=1e-12)
        steps.append(np.linalg.norm(new - theta))
    assert steps[1] > steps[0] > 0
    from wlps.rollout import Batch
    from wlps.search.proximal import ProximalWLPS

    b = Batch(X, U[:, None].astype(float), A, np.zeros(300, bool), np.zeros(300, bool), X[-1])
    rec = ProximalWLPS(model, theta, weighting=lambda batch: A, kl=0.03, reference="current").tell(b)
    assert rec.info["step_kl"] == pytest.approx(0.03, rel=1e-2)


def test_the_kl_end_option_reaches_the_learner():
    from wlps.training import GymRunConfig
    from wlps.training.learners import _learner
    from wlps.policies import LinearGaussianPolicy

    cfg = GymRunConfig(env="Pendulum-v1", learner="recommended", options={"kl": 0.02, "kl_end": 0.002})
    model = LinearGaussianPolicy(Identity(d_x=3))
    learner = _learner(cfg)(model, model.initial_params(), max_iter=5)
    assert (learner.kl, learner.kl_end) == (0.02, 0.002)


def test_fit_from_a_start_reaches_the_same_unique_maximum():
    model = SoftmaxPolicy(Identity(d_x=3), 3)
    rng = np.random.default_rng(6)
    X = _states(200, 7)
    U = model.sample(rng.normal(size=model.n_params), X, rng)
    w = rng.uniform(0.1, 2, 200)
    a, _ = model.fit_weighted(X, U, w)
    b, _ = model.fit_weighted(X, U, w, start=rng.normal(size=model.n_params))
    np.testing.assert_allclose(a, b, atol=1e-8)


def test_transfer_params_carries_a_softmax_policy_into_a_larger_model():
    X = _states(100, 8)
    small = SoftmaxPolicy(Standardized.fit(TotalDegreePolynomial(1, d_x=3), X), 3)
    big = SoftmaxPolicy(Standardized.fit(TotalDegreePolynomial(2, d_x=3), X), 3, reference=2)
    p = np.random.default_rng(9).normal(size=small.n_params)
    q = transfer_params(small, p, big, X)
    Xnew = _states(50, 10)  # the degree-1 logits lie in the degree-2 span: the same policy anywhere
    np.testing.assert_allclose(big.mean(q, Xnew), small.mean(p, Xnew), atol=1e-10)
    with pytest.raises(ParameterError, match="one action space"):
        transfer_params(small, p, LinearGaussianPolicy(Identity(d_x=3)), X)


def test_episode_sampler_without_action_noise_acts_greedily_for_softmax():
    from wlps.rollout import GymEpisodeSampler

    env = gym.make("CartPole-v1")
    model = SoftmaxPolicy(Identity(d_x=4), 2)
    p = np.array([0.0, 0.3, 1.0, 2.0, 0.5])
    b = GymEpisodeSampler(env, model, 60, 30, np.random.default_rng(0), action_noise=False)(p)
    np.testing.assert_array_equal(b.U[:, 0], model.bind(p).greedy(b.X))
    env.close()


# ------------------------------------------------------------------ the driver
@pytest.mark.parametrize("learner", ["paper", "recommended"])
def test_two_seeded_runs_are_identical_and_another_seed_differs(learner):
    cfg = gr.GymRunConfig.for_task("CartPole-v1", seed=3, learner=learner, **SMALL)
    a, b = gr.train(cfg), gr.train(cfg)
    np.testing.assert_array_equal(a.params, b.params)
    assert _strip(gr.run_record(a)) == _strip(gr.run_record(b))
    c = gr.train(cfg.with_seed(4))
    assert not np.array_equal(c.first_states, a.first_states)
    # every training step counted, evaluation apart; one selection per iteration
    assert a.samples == a.env_steps[-1] >= cfg.iterations * cfg.samples
    assert a.winners.shape == (cfg.iterations,) and set(a.winners) <= {0, 1}
    assert a.evaluation.steps == a.evaluation.returns.sum()  # CartPole: reward 1 per step
    assert a.stop_reason == "max_iter"


@pytest.mark.parametrize("make", [
    lambda X: SoftmaxPolicy(Standardized.fit(RBF.random(4, 6, np.random.default_rng(0)), X), 2),
    lambda X: LinearGaussianPolicy(Standardized.fit(Fourier.random(4, 5, np.random.default_rng(1)), X),
                                   variance=0.3, learn_variance=True, d_u=2),
])
def test_policy_json_round_trips_to_the_same_actions(make, tmp_path):
    X = np.random.default_rng(2).normal(size=(40, 4))
    model = make(X)
    p = np.random.default_rng(3).normal(size=model.n_params)
    if isinstance(model, LinearGaussianPolicy):
        p[-2:] = [0.4, 0.7]
    gr.save_policy(tmp_path / "policy.json", model, p, env="x")
    loaded = gr.load_policy(tmp_path / "policy.json")
    assert loaded.model == model
    np.testing.assert_array_equal(loaded.params, p)
    Xn = np.random.default_rng(4).normal(size=(30, 4))
    np.testing.assert_array_equal(loaded.mean(Xn), model.bind(p).mean(Xn))
    np.testing.assert_array_equal(loaded.model.sample(p, Xn, np.random.default_rng(5)),
                                  model.sample(p, Xn, np.random.default_rng(5)))


def test_a_policy_file_of_another_format_is_refused(tmp_path):
    (tmp_path / "p.json").write_text(json.dumps({"format": "x"}))
    with pytest.raises(ParameterError, match="not a wlps policy file"):
        gr.load_policy(tmp_path / "p.json")


def test_a_short_cartpole_run_beats_its_start_by_many_standard_errors():
    """Start: the zero policy (uniform actions; evaluated stochastically, since its greedy action
    is a constant). After 6 x 1000 steps the greedy policy's mean return must exceed the start's
    by 5 standard errors of the difference (both means over 20 seeded episodes)."""
    cfg = gr.GymRunConfig.for_task("CartPole-v1", seed=11, features="poly:1", iterations=6, samples=1000,
                                   eval_episodes=20)
    res = gr.train(cfg)
    zero = SoftmaxPolicy(Identity(d_x=4), 2)
    start = gr.evaluate(zero.bind(zero.initial_params()), "CartPole-v1", 20, 0, stochastic=True)
    se = math.hypot(start.std / math.sqrt(20), res.evaluation.std / math.sqrt(20))
    assert res.evaluation.mean - start.mean > 5 * se, (res.evaluation.mean, start.mean, se)


# ------------------------------------------------------------------ the command line
def test_run_writes_its_files_and_eval_reproduces_the_evaluation(tmp_path, capsys):
    out = tmp_path / "r"
    code, text, err = _cli(["run", "--env", "CartPole-v1", "--features", "poly:1", "--iterations", "3",
                            "--samples", "400", "--episodes", "5", "--seed", "2", "--out", str(out)], capsys)
    assert code == 0, err
    run = json.loads((out / "run.json").read_text())
    assert {"mean_return", "std_return", "episodes"} <= set(run["evaluation"])
    assert len(run["iterations"]) == 3 and run["samples"] >= 1200
    assert run["config"]["seed"] == 2 and (out / "run.png").stat().st_size > 0
    code, text, err = _cli(["eval", "--policy", str(out / "policy.json"), "--env", "CartPole-v1",
                            "--episodes", "5"], capsys)
    assert code == 0, err
    e = run["evaluation"]
    assert text.startswith(f"{e['mean_return']:.2f} ± {e['std_return']:.2f}")


@pytest.mark.parametrize("argv, needle", [
    (["run", "--env", "NoSuchEnv-v0"], "unknown Gymnasium id"),
    (["run", "--env", "Blackjack-v1"], "FlattenObservation"),
    (["run", "--env", "CartPole-v1", "--policy", "gaussian"], "softmax"),
    (["run", "--env", "CartPole-v1", "--features", "rbf:x"], "features"),
    (["run", "--env", "CartPole-v1", "--features", "spline:3"], "family"),
    (["run", "--env", "CartPole-v1", "--iterations", "0"], "iterations"),
    (["run", "--env", "CartPole-v1", "--samples", "-5"], "samples"),
    (["run", "--env", "CartPole-v1", "--beta", "1"], "beta"),
    (["run", "--env", "CartPole-v1", "--seed", "-1"], "seed"),
    (["run", "--env", "CartPole-v1", "--seeds", "3-1"], "empty"),
    (["run", "--env", "CartPole-v1", "--option", "kappa=-1"], "kappa"),
    (["run", "--env", "CartPole-v1", "--option", "nope=1"], "KEY=VALUE"),
    (["run", "--env", "Pendulum-v1", "--option", "kl=0", "--option", "kl_end=0.01"], "kl_end"),
    (["run", "--env", "CartPole-v1", "--samples", "7", "--n-envs", "2"], "multiple"),
    (["run", "--env", "Pendulum-v1", "--exploration", "parameter", "--features", "poly:1-2", "--criterion", "ic"],
     "add --criterion race"),
    (["run", "--env", "Pendulum-v1", "--exploration", "parameter", "--baseline", "pgpe"], "baseline"),
    (["run", "--env", "Pendulum-v1", "--exploration", "parameter", "--samples", "1000", "--n-envs", "4"],
     "--samples 800 for --n-envs 4, or --n-envs 5 --samples 1000"),
    (["run", "--env", "Pendulum-v1", "--exploration", "parameter", "--beta", "1.5"], "beta"),
    (["eval", "--policy", "missing.json", "--env", "CartPole-v1"], "no file"),
    (["eval", "--policy", "missing.json", "--env", "CartPole-v1", "--episodes", "0"], "episodes"),
])
def test_bad_input_is_one_line_and_exit_2_before_any_work(argv, needle, tmp_path, capsys):
    out = tmp_path / "out"
    code, text, err = _cli(argv + (["--out", str(out)] if argv[0] == "run" else []), capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"wlps {argv[0]}: error:") and needle in lines[0], err
    assert not out.exists()


def test_seeds_run_as_trials_with_one_folder_each_and_a_summary(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["run", "--env", "CartPole-v1", "--features", "poly:1", "--iterations", "2", "--samples", "300",
            "--episodes", "3", "--seeds", "5-6", "--out", str(out)]
    code, text, err = _cli(argv, capsys)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [5, 6] and "| 5 |" in (out / "summary.md").read_text()
    for s in (5, 6):
        for f in ("run.json", "policy.json", "run.png"):
            assert (out / f"seed-{s}" / f).stat().st_size > 0
    # a seed of the sweep is the single run of that seed
    cfg = gr.GymRunConfig.for_task("CartPole-v1", features="poly:1", iterations=2, samples=300,
                                   eval_episodes=3, seed=6)
    single = gr.run_record(gr.train(cfg))
    assert _strip(json.loads((out / "seed-6" / "run.json").read_text())) == _strip(to_jsonable(single))
    code, text, err = _cli(argv + ["--resume"], capsys)
    assert code == 0 and "resumed 2 chunks" in err, err


def test_a_baseline_runs_through_the_driver_at_the_same_budget():
    """PGPE (episodic: one parameter vector per 999-step episode) on MountainCarContinuous: the
    zero-policy batch is its first iteration, every env step is counted as for WLPS."""
    kw = dict(features="poly:1", iterations=2, samples=1998, n_envs=2, eval_episodes=1)  # WLPS: parameter space
    b = gr.train(gr.GymRunConfig.for_task("MountainCarContinuous-v0", seed=1, baseline="pgpe", **kw))
    w = gr.train(gr.GymRunConfig.for_task("MountainCarContinuous-v0", seed=1, **kw))
    assert b.samples == w.samples == 2 * 1998
    assert b.returns[0] == 0.0  # the mean action of the zero policy is 0: no cost, no goal
    assert b.names == ("poly:1",) and b.params.shape == (3,) and not np.allclose(b.params, 0)
    with pytest.raises(ParameterError, match="baseline"):
        gr.GymRunConfig.for_task("MountainCarContinuous-v0", baseline="nope")


def test_a_baseline_ignores_the_tasks_learned_variance():
    """Swimmer's defaults learn the Gaussian variance (WLPS's); PGPE searches the mean only: its
    parameter perturbations would otherwise make variances negative (a crash, before the fix)."""
    kw = dict(features="poly:1", iterations=2, samples=400, eval_episodes=1,
              options={"learn_variance": True, "variance": 0.3, "variance_floor": 0.2})
    b = gr.train(gr.GymRunConfig.for_task("Pendulum-v1", seed=3, baseline="pgpe", **kw))
    assert not b.model.learn_variance and b.params.shape == (b.model.n_features,) == (4,)
    assert np.all(np.isfinite(b.params)) and not np.allclose(b.params, 0)
    # a task whose default explores in parameter space (Swimmer) still runs a baseline by its rule
    assert gr.GymRunConfig.for_task("Swimmer-v5").exploration == "parameter"
    assert gr.GymRunConfig.for_task("Swimmer-v5", baseline="pgpe").exploration == "action"
    # the sweep's summary names the baseline, not the WLPS learner it did not run
    assert gr.summary_table([to_jsonable(gr.run_record(b))])[1].splitlines()[2].startswith("baseline pgpe")


@pytest.mark.parametrize("env_id, options", [("CartPole-v1", {}), ("MountainCarContinuous-v0", {"variance": 2.0})])
def test_the_zero_policy_batch_is_the_first_ask_of_every_candidate(env_id, options):
    """The first batch (sampled before the candidates exist) is what each candidate at zero
    parameters would have sampled from the same stream: the same states and actions."""
    from wlps.rollout import VectorEnvSampler, make_vector_env

    cfg = gr.GymRunConfig.for_task(env_id, samples=200, options=options, exploration="action")
    kind, obs, act = gr.check_task(cfg)

    def first(model):
        envs = make_vector_env(env_id, 1)
        b = VectorEnvSampler(envs, model, 200, np.random.default_rng(cfg.seed))(model.bind(model.initial_params()))
        envs.close()
        return b

    b0 = first(gr.learners._zero_model(cfg, kind, obs, act))
    for model in gr.candidate_models(cfg, b0.X, kind, act)[1]:
        b = first(model)
        np.testing.assert_array_equal(b.X, b0.X)
        np.testing.assert_array_equal(b.U, b0.U)


def test_evaluation_clips_box_actions_as_training_does():
    """A mean action of 50 on MountainCarContinuous: handed to the env clipped to 1, it costs
    0.1 per step (the env charges 0.1 u^2 on the action it gets), not 250."""
    model = LinearGaussianPolicy(Identity(d_x=2))
    p = np.array([50.0, 0.0, 0.0])
    ev = gr.evaluate(model.bind(p), "MountainCarContinuous-v0", 1, 0)
    r = ev.returns[0]
    assert r >= -0.1 * ev.steps - 1e-9 and (r > 0 or ev.steps == 999)


def test_a_tasks_sub_env_count_is_part_of_its_defaults_and_a_flag_overrides_it():
    # the continuous tasks were tuned on 4 (Swimmer 8) sub-envs; at 1, InvertedPendulum's
    # seeds 0-1 ended near 90 instead of 1000, so the count belongs to the task's defaults
    from wlps.training.defaults import TASK_DEFAULTS, TaskDefaults

    settings = [f.name for f in dataclasses.fields(TaskDefaults) if f.name not in ("tuning_seeds", "note")]
    for env_id, d in TASK_DEFAULTS.items():
        cfg = gr.GymRunConfig.for_task(env_id)
        assert cfg.n_envs == d.n_envs and cfg.samples % cfg.n_envs == 0
        for name in settings:  # every setting of the entry reaches the config
            assert getattr(cfg, name) == getattr(d, name), (env_id, name)
    assert TASK_DEFAULTS["InvertedPendulum-v5"].n_envs == 4
    assert gr.GymRunConfig.for_task("InvertedPendulum-v5", n_envs=2).n_envs == 2
    # a Discrete task without an entry: parameter space, one episode per sub-env (Acrobot's 500
    # steps), or in action space (an Agent's runs, a baseline) the action-space softmax defaults
    from wlps.training.defaults import GENERIC_SOFTMAX, GENERIC_SOFTMAX_ACTION

    acrobot = gr.GymRunConfig.for_task("Acrobot-v1")
    assert (acrobot.exploration, acrobot.n_envs, acrobot.samples) == ("parameter", GENERIC_SOFTMAX.n_envs, 4 * 500)
    assert acrobot.options == GENERIC_SOFTMAX.options and acrobot.beta == GENERIC_SOFTMAX.beta
    assert gr.GymRunConfig.for_task("MountainCar-v0").samples == 4 * 200
    assert gr.GymRunConfig.for_task("Acrobot-v1", n_envs=2).samples == 2 * 500
    for given in ({"exploration": "action"}, {"baseline": "ars"}):
        cfg = gr.GymRunConfig.for_task("Acrobot-v1", **given)
        assert (cfg.exploration, cfg.n_envs, cfg.samples, cfg.options) == (
            "action", GENERIC_SOFTMAX_ACTION.n_envs, GENERIC_SOFTMAX_ACTION.samples, GENERIC_SOFTMAX_ACTION.options)


def test_a_parameter_space_run_is_reproducible_counts_every_step_and_saves_its_controller(tmp_path):
    """exploration="parameter": one controller per sub-environment and episode (Pendulum: 200
    steps), the zero-policy batch first; two seeded runs are identical, the saved policy is the
    search distribution's mean and acts as it does."""
    kw = dict(features="poly:1", iterations=3, samples=600, n_envs=3, eval_episodes=2, exploration="parameter",
              options={"kl": 0.2, "average_from": 1.0})
    a = gr.train(gr.GymRunConfig.for_task("Pendulum-v1", seed=2, **kw))
    b = gr.train(gr.GymRunConfig.for_task("Pendulum-v1", seed=2, **kw))
    np.testing.assert_array_equal(a.params, b.params)
    assert a.evaluation.mean == b.evaluation.mean
    assert a.samples == 3 * 600 and a.names == ("poly:1",) and not a.model.learn_variance
    assert a.params.shape == (a.model.n_params,) and not np.allclose(a.params, 0)
    rec = to_jsonable(gr.run_record(a))
    assert rec["method"].startswith("parameter-space WLPS (ours), recommended learner")
    gr.write_run(a, tmp_path)
    loaded = gr.load_policy(tmp_path / "policy.json")
    X = a.first_states[:7]
    np.testing.assert_array_equal(loaded.mean(X), a.policy().mean(X))
    c = gr.train(gr.GymRunConfig.for_task("Pendulum-v1", seed=3, **kw))
    assert not np.array_equal(c.params, a.params)


def test_mirrored_controllers_need_an_even_number_of_sub_environments():
    """param_mirrored pairs the sub-environments' controllers: an odd n_envs is refused by name
    before any env is made, and an even one reaches ParameterWLPS."""
    kw = dict(features="poly:1", exploration="parameter", options={"param_mirrored": True})
    with pytest.raises(ParameterError, match="n_envs.*even"):
        gr.GymRunConfig.for_task("Pendulum-v1", n_envs=3, samples=600, **kw)
    run = dict(n_envs=4, samples=800, iterations=2, eval_episodes=1, features="poly:1", exploration="parameter")
    a = gr.train(gr.GymRunConfig.for_task("Pendulum-v1", options={"param_mirrored": True}, **run))
    b = gr.train(gr.GymRunConfig.for_task("Pendulum-v1", **run))
    assert a.samples == b.samples == 2 * 800
    assert not np.array_equal(a.params, b.params)  # the option reached the draws


def test_a_parameter_space_run_may_take_undiscounted_returns(monkeypatch):
    """beta is the discount of each episode's return there, so 1 (undiscounted) is allowed: the
    search is then weighted by each episode's plain sum of rewards; an action-space run's
    Q^beta needs beta < 1."""
    import wlps.search.parameter as P

    seen = []

    def spy(rewards, beta, ends=None):
        seen.append((np.array(rewards), beta, ends, P_returns(rewards, beta, ends)))
        return seen[-1][-1]

    P_returns = P.episode_returns
    monkeypatch.setattr(P, "episode_returns", spy)
    cfg = gr.GymRunConfig.for_task("Pendulum-v1", exploration="parameter", features="poly:1", beta=1.0,
                                   n_envs=4, samples=800, iterations=2, eval_episodes=1)
    gr.train(cfg)
    assert seen and all(beta == 1.0 for _, beta, _, _ in seen)
    for rewards, _, ends, R in seen:  # Pendulum's episodes (200 steps) fill their segments
        assert ends is None or not ends[:, :-1].any()
        np.testing.assert_allclose(R, rewards.sum(axis=1), rtol=1e-12)
    with pytest.raises(ParameterError, match="beta"):
        gr.GymRunConfig.for_task("Pendulum-v1", features="poly:1", beta=1.0)


@pytest.mark.parametrize("env, given, match", [
    ("Pendulum-v1", {"options": {"param_mirrored": True}}, "param_mirrored.*--exploration parameter"),
    ("Pendulum-v1", {"exploration": "parameter", "features": "poly:1", "options": {"weighting": "rank"}},
     "weighting.*--learner paper"),
    ("Swimmer-v5", {"options": {"lam": 0.5}}, "lam: unused"),
    ("CartPole-v1", {"options": {"kl": 0.1}}, "kl: unused.*--learner recommended"),
    ("Swimmer-v5", {"learner": "paper", "options": {"average_from": 0.5}}, "average_from: unused"),
    ("Pendulum-v1", {"options": {"ess_target": 0.3}}, "ess_target.*weighting=exp"),
    ("Swimmer-v5", {"options": {"param_variance": 1e-5}}, "param_variance.*at least its floor"),
    ("Pendulum-v1", {"options": {"learn_variance": True, "variance": 0.01, "variance_floor": 0.2}},
     "variance: the start"),
])
def test_an_option_the_run_would_ignore_or_lift_is_refused_by_name(env, given, match):
    with pytest.raises(ParameterError, match=match):
        gr.GymRunConfig.for_task(env, **given)


def test_a_task_default_option_of_another_mode_is_not_refused():
    """CartPole's defaults carry the paper learner's weighting; a parameter-space recommended run
    of it does not read it, and is not refused for it (only the user's own options are)."""
    cfg = gr.GymRunConfig.for_task("CartPole-v1", exploration="parameter", learner="recommended",
                                   features="poly:1")
    assert cfg.options["weighting"] == "exp"


def test_a_run_keeps_blas_on_one_thread_and_restores_the_callers_limit(monkeypatch):
    """Library callers get what the CLI's OPENBLAS_NUM_THREADS=1 gives: BLAS on one thread while
    the run works (its thread pool only spins beside the env: twice the CPU time on Pendulum-v1,
    docs/gymnasium.md), and their own limit back afterwards."""
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads():
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    seen, real = [], gr.evaluate
    monkeypatch.setattr(gr.trainer, "evaluate", lambda *a, **k: seen.append(blas_threads()) or real(*a, **k))
    cfg = gr.GymRunConfig.for_task("Pendulum-v1", features="poly:1", iterations=2, samples=400, n_envs=2,
                                   eval_episodes=1)
    with threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        if not before or max(before) < 2:
            pytest.skip(f"this BLAS cannot run 2 threads here ({before}), so the limit is not observable")
        gr.train(cfg)
        gr.train(dataclasses.replace(cfg, exploration="parameter"))
        after = blas_threads()
    assert seen == [{1}, {1}]
    assert after == before


@pytest.mark.parametrize("given", [dict(baseline="ars", samples=800, iterations=2),
                                   dict(exploration="parameter", criterion="race", features="poly:1,rbf:8",
                                        samples=800, n_envs=4, iterations=3, learner="recommended",
                                        options={"kl": 0.4})])
def test_baseline_and_parameter_runs_evaluate_on_the_env_of_their_kwargs(given):
    """A baseline's and a parameter-space run's evaluation makes the env with the run's
    ``env_kwargs`` (it used to make the default env): its returns are those of the final
    policy on Pendulum-v1(g=2), not on g=9.81's."""
    cfg = gr.GymRunConfig.for_task("Pendulum-v1", env_kwargs={"g": 2.0}, eval_episodes=3, **given)
    res = gr.train(cfg)
    policy = res.model.bind(res.params)
    on_g2 = gr.evaluate(policy, "Pendulum-v1", 3, cfg.eval_seed, env_kwargs={"g": 2.0})
    default = gr.evaluate(policy, "Pendulum-v1", 3, cfg.eval_seed)
    np.testing.assert_array_equal(res.evaluation.returns, on_g2.returns)
    assert not np.array_equal(on_g2.returns, default.returns)


@pytest.mark.parametrize("given", [dict(exploration="parameter", samples=800, n_envs=4, iterations=3),
                                   dict(baseline="ars", samples=800, iterations=2)])
def test_a_sweep_rebuilds_the_controller_its_runs_trained(given, tmp_path):
    """Pendulum's entry learns the action variance (WLPS's), which a parameter-space search and a
    baseline switch off: a ``--seeds`` sweep's run.json and policy.json name the controller the
    single run trained (4 parameters, not 5 with a variance) and its parameters bit for bit."""
    cfg = gr.GymRunConfig.for_task("Pendulum-v1", eval_episodes=2, **given)
    assert cfg.options["learn_variance"] is True
    single = gr.train(cfg)
    gr.run_sweep(gr.SweepConfig(cfg, (0,)), tmp_path / "s", backend="sequential")
    run = json.loads((tmp_path / "s" / "seed-0" / "run.json").read_text())
    assert run["final_n_params"] == single.model.n_params == 4
    policy = gr.load_policy(tmp_path / "s" / "seed-0" / "policy.json")
    np.testing.assert_array_equal(policy.params, single.params)
