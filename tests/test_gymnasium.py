"""WLPS runs on any Gymnasium environment through the generic ask/tell loop."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from wlps import Identity, LinearGaussianPolicy
from wlps._validation import ParameterError, ParameterTypeError, ShapeError
from wlps.rollout import VectorEnvSampler, make_vector_env, rollout
from wlps.search.wlps import WLPS


def _segment_q(rewards, stops, beta):
    """Q^beta as the closed-form sum over each segment that ends at a stop (and at the batch's end):
    Q_i = sum_{j >= i in the segment} beta^(j - i) r_j."""
    out = []
    for seg in np.split(rewards, np.flatnonzero(stops[:-1]) + 1):
        k = np.arange(seg.size)
        out.append(np.triu(beta ** (k[None, :] - k[:, None].astype(float))) @ seg)
    return np.concatenate(out)


def test_wlps_on_pendulum_records_eq7_weights_and_solves_eq7():
    """Each iteration records the weights of eq. 7 on Pendulum's rewards plus the offset, with the
    sum restarting at every truncation (episodes of 100 steps in batches of 250), and its update
    is the weighted MLE on them: sum_i Q_i psi(x_i, u_i) = 0 at the new parameters."""
    env = gym.make("Pendulum-v1", max_episode_steps=100)
    model = LinearGaussianPolicy(Identity(d_x=3), variance=1.0)
    # Pendulum rewards lie in [-16.3, 0]: the offset makes every weight positive
    search = WLPS(model, model.initial_params(), beta=0.95, reward_offset=17.0, max_iter=4)
    rng = np.random.default_rng(0)
    state, seen = None, []

    def sample(params):
        nonlocal state
        batch, state = rollout(env, model.bind(params), 250, rng, state=state)
        seen.append(batch)
        return batch

    res = search.run(sample)
    assert res.stop_reason == "max_iter" and res.n_iter == 4
    path = res.params_path()
    for t, (b, h) in enumerate(zip(seen, res.history)):
        assert b.truncated.any() and not b.terminated.any()
        Q = _segment_q(b.rewards + 17.0, b.truncated, 0.95)
        assert (h.q_min, h.q_mean, h.n_negative) == (pytest.approx(Q.min(), rel=1e-12),
                                                      pytest.approx(Q.mean(), rel=1e-12), 0)
        terms = Q[:, None] * model.score(path[t + 1], b.X, b.U)
        assert np.linalg.norm(terms.sum(axis=0)) <= 1e-9 * np.abs(terms).sum(), (t, terms.sum(axis=0))
    env.close()


def test_seeded_gymnasium_runs_are_reproducible():
    def run(seed):
        env = gym.make("Pendulum-v1", max_episode_steps=50)
        model = LinearGaussianPolicy(Identity(d_x=3), variance=1.0)
        s = WLPS(model, model.initial_params(), beta=0.9, reward_offset=17.0, max_iter=2)
        rng = np.random.default_rng(seed)
        return s.run(lambda p: rollout(env, model.bind(p), 120, rng)[0]).params

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_baselines_run_on_a_gymnasium_env_with_any_model():
    """The batched methods take the policy model: GPOMDP (scores) and PGPE (parameter tables) on
    Pendulum with a 3-d state, through the samplers; the GPOMDP step is the formula itself."""
    from wlps.rollout import EnvSampler, GymEpisodeSampler
    from wlps.search.baselines import GPOMDP, PGPE
    from wlps.search.baselines.gradient import gpomdp_gradient

    env = gym.make("Pendulum-v1", max_episode_steps=50)
    model = LinearGaussianPolicy(Identity(d_x=3), variance=1.0)
    sampler = EnvSampler(env, model, 120, np.random.default_rng(5))
    s = GPOMDP(model, model.initial_params(), beta=0.9, learning_rate=0.01, max_iter=3)
    res = s.run(sampler)
    assert res.stop_reason == "max_iter"
    # replay the first step from its own sample
    env2 = gym.make("Pendulum-v1", max_episode_steps=50)
    b = EnvSampler(env2, model, 120, np.random.default_rng(5))(model.initial_params())
    psi = model.score(model.initial_params(), b.X, b.U)
    g = gpomdp_gradient(psi, b.rewards, 0.9, None, b.truncated if b.truncated.any() else None)
    np.testing.assert_allclose(res.history[0].new_params, model.initial_params() + 0.01 * g, rtol=1e-12)
    p = PGPE(model, model.initial_params(), rng=np.random.default_rng(6), pairs=2, max_iter=2)
    quiet = GymEpisodeSampler(env, model, 100, 25, np.random.default_rng(7), action_noise=False)
    assert p.run(quiet).stop_reason == "max_iter"
    env.close()
    env2.close()


# ----------------------------------------------------------------------------- vector envs


class _Clock(gym.Env):
    """Episodes of exactly ``length`` steps: the observation is the step within the episode
    (0 .. length - 1), the reward is that step + 1 (never 0), and the episode ends after
    ``length`` steps, terminated or (``truncate``) truncated."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), dtype=np.float64)
    action_space = gym.spaces.Box(-np.inf, np.inf, (1,), dtype=np.float64)

    def __init__(self, length, truncate=False):
        self.length, self.truncate = length, truncate

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.k = 0
        return np.array([0.0]), {}

    def step(self, action):
        self.k += 1
        end = self.k == self.length
        return np.array([float(self.k)]), float(self.k), end and not self.truncate, end and self.truncate, {}


def _clocks(mode, lengths=(3, 5), truncate=(False, True)):
    fns = [lambda L=L, tr=tr: _Clock(L, tr) for L, tr in zip(lengths, truncate)]
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)


def _model(d_x=1):
    return LinearGaussianPolicy(Identity(d_x=d_x), variance=1.0)


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_autoreset_steps_never_enter_the_sample(mode):
    """Sub-env 0 terminates every 3 steps, sub-env 1 is truncated every 5: in every autoreset
    mode each segment is the clock 0, 1, .., L-1, 0, ... with reward x + 1 (the reset step of
    NEXT_STEP would show x = L or reward 0), flagged where the episode ends, the segment end
    truncated; the second call continues the clocks."""
    envs = _clocks(mode)
    s = VectorEnvSampler(envs, _model(), 12, np.random.default_rng(0))
    H = 6
    for call in range(2):
        b = s(np.zeros(2))
        # episodes of 1 + 2 + 3 and 1 + .. + 5 (one carried over the calls), in the order they end
        assert s.episode_returns == [6.0, 15.0, 6.0]
        for i, L in enumerate((3, 5)):
            rows = slice(i * H, (i + 1) * H)
            x = b.X[rows, 0]
            start = x[0]
            np.testing.assert_array_equal(x, (start + np.arange(H)) % L)
            np.testing.assert_array_equal(b.rewards[rows], x + 1)
            end = x == L - 1
            if i == 0:  # terminated episodes, and the segment cut truncated unless it ended there
                np.testing.assert_array_equal(b.terminated[rows], end)
                np.testing.assert_array_equal(b.truncated[rows], np.r_[np.zeros(H - 1, bool), not end[-1]])
            else:  # the env's truncation and the segment cut, never terminated
                assert not b.terminated[rows].any()
                np.testing.assert_array_equal(b.truncated[rows], end | (np.arange(H) == H - 1))
        assert not (b.terminated & b.truncated).any()
        if call == 0:
            np.testing.assert_array_equal(b.X[[0, H], 0], [0, 0])
    # the clocks continue across calls: sub-env 0 (L=3) at 12 transitions, sub-env 1 (L=5) at 12
    np.testing.assert_array_equal(b.X[[0, H], 0], [0, 1])
    # every step counted: 2 calls x 6 vector steps x 2 sub-envs, and with NEXT_STEP the reset
    # steps too: call 1 takes 7 vector steps (sub-env 0 resets once inside its 6 rows, sub-env 1
    # once), call 2 takes 8 (sub-env 0 starts with the reset of its call-1 end, then resets once)
    assert s.env_steps == (2 * (7 + 8) if mode == AutoresetMode.NEXT_STEP else 2 * 2 * 6)
    envs.close()


def _pendulum_sampler(seed, n_envs=3, n=240, **kw):
    envs = make_vector_env("Pendulum-v1", n_envs, max_episode_steps=50)
    return envs, VectorEnvSampler(envs, _model(3), n, np.random.default_rng(seed), **kw)


def test_vector_runs_are_bit_identical_for_a_seed():
    """Two runs from the same seed: the same batches, bit for bit (sync SAME_STEP Pendulum and
    CartPole's native NEXT_STEP vector env); another seed differs."""
    from wlps.features import Identity as Id
    from wlps.policies import SoftmaxPolicy

    p = np.array([0.0, -1.0, 0.5, -0.2])

    def pendulum(seed):
        envs, s = _pendulum_sampler(seed)
        out = [s(p), s(p)]
        envs.close()
        return out

    def cartpole(seed):
        envs = make_vector_env("CartPole-v1", 4)
        assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        m = SoftmaxPolicy(Id(d_x=4), n_actions=2)
        s = VectorEnvSampler(envs, m, 400, np.random.default_rng(seed))
        return [s(np.array([0.0, 0.5, 1.0, 2.0, 1.0])) for _ in range(2)]

    for run in (pendulum, cartpole):
        a, b, c = run(7), run(7), run(8)
        for x, y in zip(a, b):
            for f in ("X", "U", "rewards", "terminated", "truncated", "next_state"):
                np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
        assert not np.array_equal(a[0].U, c[0].U)


def test_each_segment_is_its_sub_envs_own_stream():
    """Brute force: replaying sub-env i's recorded actions in a fresh single Pendulum-v1 reset
    with the vector env's seed + i (and, after each episode end, reset from its own generator,
    as the autoreset does) reproduces its segment's states, rewards and flags exactly."""
    envs, s = _pendulum_sampler(11, n_envs=3, n=3 * 80)
    seed = int(np.random.default_rng(11).integers(2**31))  # the sampler's first draw
    b = s(np.array([0.0, -1.0, 0.5, -0.2]))
    for i in range(3):
        env = gym.make("Pendulum-v1", max_episode_steps=50)
        obs, _ = env.reset(seed=seed + i)
        rows = range(80 * i, 80 * (i + 1))
        for j in rows:
            np.testing.assert_array_equal(b.X[j], obs)
            obs, r, te, tr, _ = env.step(b.U[j])
            assert b.rewards[j] == r and b.terminated[j] == te
            assert b.truncated[j] == (tr or j == rows[-1])
            if te or tr:
                obs, _ = env.reset()
        assert b.truncated[80 * i + 49]  # the time limit inside the segment
        env.close()
    envs.close()


def test_vector_sample_matches_the_stationary_reward_of_the_lqg():
    """On 8 endless 1-D LQG chains (wlps.envs.lqr.LQREnv, the paper's task with c = 0) the
    policy u ~ N(-0.6 x, 0.5) has the stationary mean reward of lqr_truth (after a burn-in
    call); 4 standard errors from 40 block means of 100 steps."""
    from wlps.envs import lqr_truth as rt
    from wlps.envs.lqr import LQREnv
    from wlps.features import Polynomial

    envs = gym.vector.SyncVectorEnv([LQREnv] * 8, autoreset_mode=AutoresetMode.SAME_STEP)
    model = LinearGaussianPolicy(Polynomial(order=1), variance=0.5)
    s = VectorEnvSampler(envs, model, 8 * 500, np.random.default_rng(3))
    s(np.array([0.0, -0.6]))
    b = s(np.array([0.0, -0.6]))
    blocks = b.rewards.reshape(40, 100).mean(axis=1)
    se = blocks.std(ddof=1) / np.sqrt(40)
    one = np.eye(1)
    truth = rt.stationary_reward(one, one, one, one, np.array([[-0.6]]), None, 0.5 * one, 0.25 * one)
    assert abs(blocks.mean() - truth) < 4 * se, (blocks.mean(), truth, se)
    other = rt.stationary_reward(one, one, one, one, np.array([[-0.3]]), None, 0.5 * one, 0.25 * one)
    assert abs(other - truth) > 8 * se  # the band separates policies: the test can fail
    envs.close()


@pytest.mark.parametrize("kind", ["gaussian", "softmax"])
def test_policy_is_evaluated_once_per_vector_step(monkeypatch, kind):
    """The features are computed once per vector step, on the (n_envs, d_x) observations
    (Polynomial features: an Identity policy acts on the record's design rows instead, below)."""
    from wlps.features import Polynomial
    from wlps.policies import SoftmaxPolicy

    calls = []
    transform = Polynomial.transform

    def counting(self, X):
        calls.append(np.shape(X))
        return transform(self, X)

    monkeypatch.setattr(Polynomial, "transform", counting)
    if kind == "gaussian":
        envs = make_vector_env("Pendulum-v1", 4, max_episode_steps=50)
        s = VectorEnvSampler(envs, LinearGaussianPolicy(Polynomial(order=1, d_x=3), variance=1.0), 4 * 30,
                             np.random.default_rng(0))
        s(np.zeros(4))
        assert calls == [(4, 3)] * 30
    else:  # CartPole's native env: NEXT_STEP, one evaluation per vector step, reset steps too
        envs = make_vector_env("CartPole-v1", 4)
        s = VectorEnvSampler(envs, SoftmaxPolicy(Polynomial(order=1, d_x=4), n_actions=2), 4 * 30,
                             np.random.default_rng(0))
        s(np.zeros(5))
        assert calls == [(4, 4)] * (s.env_steps // 4) and s.env_steps > 4 * 30
    envs.close()


@pytest.mark.parametrize("kind", ["gaussian", "softmax", "gaussian-mean", "softmax-mean"])
def test_identity_design_rows_act_as_the_transform_bit_for_bit(kind):
    """An Identity policy acts on the record's (1, x) rows without Identity.transform; its
    batches equal those of the same policy on Polynomial(order=1) features (the same design
    columns, built by a transform per step), bit for bit, with bias and without."""
    from wlps.features import Identity as Id
    from wlps.features import Polynomial
    from wlps.policies import SoftmaxPolicy

    gaussian = kind.startswith("gaussian")
    env_id, d_x = ("Pendulum-v1", 3) if gaussian else ("CartPole-v1", 4)
    rng = np.random.default_rng(11)
    make = ((lambda f: LinearGaussianPolicy(f, variance=0.3)) if gaussian
            else (lambda f: SoftmaxPolicy(f, n_actions=2)))

    def batches(features, p):
        envs = make_vector_env(env_id, 3, max_episode_steps=40)
        s = VectorEnvSampler(envs, make(features), 3 * 50, np.random.default_rng(4),
                             action_noise=not kind.endswith("mean"))
        out = [s(p), s(p)]  # the second continues the chains: reset steps inside a call
        envs.close()
        return out

    p = rng.normal(size=make(Polynomial(order=1, d_x=d_x)).n_params)
    for a, b in zip(batches(Id(d_x=d_x), p), batches(Polynomial(order=1, d_x=d_x), p)):
        for f in ("X", "U", "rewards", "terminated", "truncated"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    if not gaussian:  # without bias the rows are x itself: Polynomial's bias column, weight 0, adds 0.0
        W = p.reshape(d_x + 1, -1)[1:]
        for a, b in zip(batches(Id(d_x=d_x, bias=False), W.ravel()),
                        batches(Polynomial(order=1, d_x=d_x), np.vstack([np.zeros((1, W.shape[1])), W]).ravel())):
            np.testing.assert_array_equal(a.U, b.U)


def test_gaussian_actions_are_model_sample_bit_for_bit():
    """The block of normals drawn per call is what one LinearGaussianPolicy.sample per vector
    step draws from the same generator: the actions are equal to the last bit."""
    envs, s = _pendulum_sampler(5, n_envs=3, n=3 * 60)
    model, p = _model(3), np.array([0.2, -1.0, 0.5, -0.3])
    b = s(p)
    rng = np.random.default_rng(5)
    rng.integers(2**31)  # the reset seed
    X, U = b.X.reshape(3, 60, 3), b.U.reshape(3, 60, 1)
    for t in range(60):
        np.testing.assert_array_equal(model.sample(p, X[:, t], rng), U[:, t])
    envs.close()


class _Still(gym.Env):
    """A state that never moves (``x`` fixed at construction) and never ends; 3 actions."""

    action_space = gym.spaces.Discrete(3)
    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), dtype=np.float64)

    def __init__(self, x):
        self.x = np.array(x, dtype=float)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.x.copy(), {}

    def step(self, action):
        return self.x.copy(), float(action), False, False, {}


def test_softmax_actions_have_the_policys_law():
    """The Gumbel-max draw of the vector sampler has SoftmaxPolicy's probabilities: the action
    counts at three fixed states over 3 x 4000 draws are within 4 binomial standard errors of
    n pi(a|x) (model.mean), and a policy with other parameters is outside that band."""
    from wlps.features import Identity as Id
    from wlps.policies import SoftmaxPolicy

    states = [[0.0, 0.0], [1.0, -0.5], [-2.0, 1.5]]
    envs = gym.vector.SyncVectorEnv([lambda x=x: _Still(x) for x in states], autoreset_mode=AutoresetMode.SAME_STEP)
    model = SoftmaxPolicy(Id(d_x=2), n_actions=3)
    p = np.array([0.3, -0.8, 0.5, -0.2, 0.4, 0.9])
    H = 4000
    b = VectorEnvSampler(envs, model, 3 * H, np.random.default_rng(2))(p)
    P = model.mean(p, np.array(states))
    counts = np.stack([np.bincount(b.U[i * H:(i + 1) * H, 0].astype(int), minlength=3) for i in range(3)])
    se = np.sqrt(H * P * (1 - P))
    assert np.all(np.abs(counts - H * P) < 4 * se), (counts, H * P)
    other = model.mean(0.8 * p, np.array(states))
    assert np.any(np.abs(counts - H * other) > 4 * se)
    envs.close()


def test_a_softmax_parameter_table_draws_each_sub_envs_law():
    """A table (n_envs, n_params) of softmax parameters with action noise (with as many features
    as actions it ran, otherwise it raised: one Gumbel per feature instead of per action):
    sub-env i's action counts over 3000 draws are within 4 binomial standard errors of row i's
    probabilities, and not of row 0's."""
    from wlps.features import Identity as Id
    from wlps.policies import SoftmaxPolicy

    state = [0.5, -1.0]
    envs = gym.vector.SyncVectorEnv([lambda: _Still(state)] * 3, autoreset_mode=AutoresetMode.SAME_STEP)
    model = SoftmaxPolicy(Id(d_x=2, bias=False), n_actions=3)  # 2 features, 3 actions
    table = np.array([[0.3, -0.8, 0.5, 0.2], [-1.0, 0.0, 0.0, 1.0], [1.0, 2.0, 0.4, -0.5]])
    H = 3000
    b = VectorEnvSampler(envs, model, 3 * H, np.random.default_rng(5))(table)
    P = np.concatenate([model.mean(row, np.array([state])) for row in table])  # (3, K): sub-env i's law
    counts = np.stack([np.bincount(b.U[i * H:(i + 1) * H, 0].astype(int), minlength=3) for i in range(3)])
    se = np.sqrt(H * P * (1 - P))
    assert np.all(np.abs(counts - H * P) < 4 * se), (counts, H * P)
    assert np.all(np.any(np.abs(counts[1:] - H * P[0]) > 4 * se[1:], axis=1))
    envs.close()


def test_mean_action_sampler_acts_with_the_mean():
    envs, s = _pendulum_sampler(0, n_envs=2, n=40, action_noise=False)
    p = np.array([0.1, -1.0, 0.5, -0.2])
    b = s(p)
    np.testing.assert_allclose(b.U[:, 0], 0.1 + b.X @ p[1:], rtol=1e-13)
    envs.close()


def _needs_a_package(**kwargs):
    raise gym.error.DependencyNotInstalled("foo is not installed, run `pip install foo`")


def test_vector_sampler_refuses_bad_input_before_sampling():
    with pytest.raises(ParameterTypeError, match="^envs must be a gymnasium.vector.VectorEnv.*make_vec"):
        VectorEnvSampler(gym.make("Pendulum-v1"), _model(3), 10, np.random.default_rng(0))
    envs = make_vector_env("Pendulum-v1", 3)
    with pytest.raises(ParameterError, match=r"^n must be a multiple of the 3 sub-environments; got 10\. Use n=9"):
        VectorEnvSampler(envs, _model(3), 10, np.random.default_rng(0))
    with pytest.raises(ParameterError, match="mode"):
        make_vector_env("Pendulum-v1", 2, mode="threads")
    with pytest.raises(ParameterError, match="no native vector"):
        make_vector_env("Pendulum-v1", 2, mode="vector_entry_point")
    with pytest.raises(ParameterError, match=r"^env_id 'Nope-v0' is not a registered Gymnasium id .*CartPole-v1"):
        make_vector_env("Nope-v0", 2)
    if "wlps-test/NeedsPackage-v0" not in gym.registry:
        gym.register("wlps-test/NeedsPackage-v0", entry_point=_needs_a_package)
    with pytest.raises(ParameterError, match=r"^env_id 'wlps-test/NeedsPackage-v0' needs a package .*pip install foo"):
        make_vector_env("wlps-test/NeedsPackage-v0", 2)
    envs.close()


# ----------------------------------------------------------------------------- wlps bench gym
@pytest.mark.parametrize("argv, says", [
    (["bench", "gym"], "env is required"),
    (["bench", "gym", "--env", "Nope-v0"], "not a registered Gymnasium id"),
    (["bench", "core", "--env", "CartPole-v1"], "bench core does not take --env"),
    (["bench", "gym", "--env", "CartPole-v1", "--n-envs", "0"], "n_envs must be an integer >= 1"),
    (["bench", "gym", "--env", "CartPole-v1", "--samples", "100"], "samples must be a multiple of n_envs (16)"),
    (["bench", "gym", "--env", "CartPole-v1", "--steps", "10"], "steps must be an integer >= 3200"),
])
def test_bench_gym_refuses_bad_input_in_one_line(argv, says, capsys):
    from wlps.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("wlps bench: error: ") and says in err and err.count("\n") == 1, err


def test_bench_gym_prints_both_rates_and_their_ratio(capsys):
    from wlps.experiments.bench_gym import run_gym_benchmark

    lines = []
    data = run_gym_benchmark("Pendulum-v1", n_envs=2, steps=800, samples=400, repeats=1, out=lines.append)
    assert data["iterations"] == 2 and data["stop_reasons"] == ["max_iter"]
    assert data["training_env_steps"] == 800  # SAME_STEP: every step a transition, all counted
    assert data["ratio"] == pytest.approx(data["training_steps_per_s"] / data["raw_steps_per_s"])
    assert "raw envs.step" in lines[2] and "training: WLPS, LinearGaussianPolicy" in lines[3]
    assert lines[4].startswith(f"ratio training / raw: {data['ratio']:.2f}")


def test_compare_vector_modes_pairs_two_forms_of_one_id():
    from wlps.experiments.bench_gym import compare_vector_modes

    lines = []
    data = compare_vector_modes("CartPole-v1", n_envs=2, modes=("auto", "sync"), rounds=3, block=5, out=lines.append)
    assert data["vector_envs"] == ["CartPoleVectorEnv", "SyncVectorEnv"]
    for key in ("raw", "sampler"):
        d = data[key]
        assert d["auto"] > 0 and d["sync"] > 0 and d["ratio_min"] <= d["ratio"] <= d["ratio_max"]
    assert "CartPoleVectorEnv (auto) against SyncVectorEnv (sync)" in lines[0] and len(lines) == 5
    with pytest.raises(ParameterError, match="modes must name two vector forms"):
        compare_vector_modes("CartPole-v1", modes=("sync",))
    with pytest.raises(ParameterError, match="rounds"):
        compare_vector_modes("CartPole-v1", rounds=0)


def test_a_parameter_table_acts_with_one_row_per_sub_env():
    """(n_envs, n_params): sub-env i's segment acts with row i, with or without action noise;
    with noise the actions are model.sample's of each row (the same normals, in order)."""
    P = np.array([[0.1, -1.0, 0.5, -0.2], [-0.3, 0.4, 0.0, 0.7], [0.0, 0.0, -1.5, 0.2]])
    envs, s = _pendulum_sampler(4, n_envs=3, n=3 * 20, action_noise=False)
    b = s(P)
    for i in range(3):
        rows = slice(20 * i, 20 * (i + 1))
        np.testing.assert_allclose(b.U[rows, 0], P[i, 0] + b.X[rows] @ P[i, 1:], rtol=1e-13, atol=1e-15)
    envs.close()
    envs, s = _pendulum_sampler(4, n_envs=3, n=3 * 20)
    b = s(P)
    rng = np.random.default_rng(4)
    rng.integers(2**31)
    X, U, model = b.X.reshape(3, 20, 3), b.U.reshape(3, 20, 1), _model(3)
    for t in range(20):
        want = np.concatenate([model.sample(P[i], X[i, t:t + 1], rng) for i in range(3)])
        np.testing.assert_allclose(U[:, t], want, rtol=1e-13, atol=1e-15)
    with pytest.raises(ShapeError, match=r"params must be \(4,\) or \(3, 4\)"):
        s(P[:2])
    envs.close()


def test_pgpe_runs_on_a_vector_env_one_episode_per_sub_env():
    from wlps.search.baselines import PGPE

    envs, s = _pendulum_sampler(6, n_envs=4, n=4 * 25, action_noise=False)
    model = _model(3)
    res = PGPE(model, model.initial_params(), rng=np.random.default_rng(1), pairs=2, max_iter=2).run(s)
    assert res.stop_reason == "max_iter" and np.all(np.isfinite(res.params))
    envs.close()


class _Recorder(gym.Env):
    """Box(-1, 1) actions; records what it is handed; the observation is constant."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), dtype=np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float64)

    def __init__(self):
        self.got = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.array([1.0]), {}

    def step(self, action):
        self.got.append(np.array(action, dtype=float))
        return np.array([1.0]), 0.0, False, False, {}


def test_the_env_gets_the_clipped_action_the_sample_keeps_the_draw():
    """Box bounds: the sample records the policy's Gaussian draw (whose likelihood the fit uses),
    the env is handed clip(u, low, high)."""
    subs = [_Recorder(), _Recorder()]
    envs = gym.vector.SyncVectorEnv([lambda e=e: e for e in subs], autoreset_mode=AutoresetMode.SAME_STEP)
    b = VectorEnvSampler(envs, _model(1), 2 * 200, np.random.default_rng(0))(np.array([0.5, 0.5]))
    assert (np.abs(b.U) > 1).mean() > 0.2  # N(1, 1) draws: many outside [-1, 1]
    for i, e in enumerate(subs):
        np.testing.assert_array_equal(np.concatenate(e.got), np.clip(b.U[200 * i:200 * (i + 1), 0], -1, 1))
    envs.close()


def test_bench_gym_through_the_cli(capsys):
    from wlps.cli import main

    assert main(["bench", "gym", "--env", "CartPole-v1", "--n-envs", "2", "--steps", "400",
                 "--samples", "400", "--repeats", "1"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("wlps bench gym: CartPole-v1, 2 sub-envs (CartPoleVectorEnv, autoreset NextStep)")
    assert out[-1].startswith("ratio training / raw: ") and "SoftmaxPolicy" in out[3]
