"""Tests of the Gymnasium LQG environment and of ``rollout``.

The environment is checked against Gymnasium's own checker and against the task's equations
``x' = x + u + sigma_w z``, ``r = c - x^2 - u^2``, with ``z`` reproduced from Gymnasium's
seeding (``reset(seed=s)`` -> ``np_random`` = ``gymnasium.utils.seeding.np_random(s)``).
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import TimeLimit

from wlps._validation import NonFiniteError, ParameterError, ShapeError
from wlps.envs.lqg import LQGEnv, LQGTask
from wlps.features import Polynomial
from wlps.policies import LinearGaussianPolicy
from wlps.returns import discounted_returns
from wlps.rollout import Batch, rollout


def _policy(coef=(0.0, -0.6)):
    return LinearGaussianPolicy(Polynomial(order=1), variance=0.5).bind(np.array(coef))


# ----------------------------------------------------------------------------- LQGEnv
@pytest.mark.parametrize("task", [LQGTask(), LQGTask(reset_bound=3.0, reward_offset=5.0)])
def test_passes_gymnasium_env_checker(task):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded Box spaces only warn
        check_env(LQGEnv(task), skip_render_check=True)


def test_step_follows_the_task_equations():
    task = LQGTask(reward_offset=7.0, initial_mean=0.3, initial_sd=2.0)
    env = LQGEnv(task)
    obs, info = env.reset(seed=123)
    rng, _ = seeding.np_random(123)  # the env's generator, reproduced
    x = 0.3 + 2.0 * rng.standard_normal()
    assert obs.shape == (1,) and obs.dtype == np.float64
    assert obs[0] == pytest.approx(x, rel=1e-15)
    for u in (0.5, -1.2, 0.0, 2.0):
        obs, r, te, tr, info = env.step(np.array([u]))
        assert r == pytest.approx(7.0 - x * x - u * u, rel=1e-14)
        x = x + u + 0.5 * rng.standard_normal()
        assert obs[0] == pytest.approx(x, rel=1e-14, abs=1e-14)
        assert te is False and tr is False and info["reset"] is False


def test_reset_seed_is_reproducible():
    def trace(seed):
        env = LQGEnv(LQGTask())
        obs = [env.reset(seed=seed)[0]]
        for u in np.linspace(-1, 1, 10):
            obs.append(env.step(np.array([u]))[0])
        return np.concatenate(obs)

    np.testing.assert_array_equal(trace(5), trace(5))
    assert not np.array_equal(trace(5), trace(6))


def test_reset_bound_restarts_at_the_transition_noise():
    task = LQGTask(reset_bound=2.0)
    env = LQGEnv(task)
    env.reset(seed=9)
    rng, _ = seeding.np_random(9)
    rng.standard_normal()  # the initial state
    obs, r, te, tr, info = env.step(np.array([50.0]))  # |x'| > 2: restart at x' = z ~ N(0, 1)
    z = rng.standard_normal()
    assert info["reset"] is True and te is False and tr is False
    assert obs[0] == z
    obs2, _, _, _, info2 = env.step(np.array([-obs[0]]))  # x + u = 0: stays inside the bound
    assert info2["reset"] is False
    assert obs2[0] == pytest.approx(0.5 * rng.standard_normal(), abs=1e-15)


def test_divergence_truncates_without_inf():
    env = LQGEnv(LQGTask(divergence_bound=100.0))
    env.reset(seed=0)
    obs, r, te, tr, info = env.step(np.array([1e4]))
    assert tr is True and te is False and info["diverged"] is True
    assert np.isfinite(obs).all() and abs(obs[0]) <= 100.0


def test_never_terminates():
    env = LQGEnv(LQGTask())
    env.reset(seed=1)
    assert not any(env.step(np.array([0.0]))[2] for _ in range(50))


def test_env_takes_task_keywords():
    env = LQGEnv(reward_offset=3.0, reset_bound=4.0)
    assert env.task == LQGTask(reward_offset=3.0, reset_bound=4.0)
    with pytest.raises(ParameterError):
        LQGEnv(sigma_w=-1.0)
    with pytest.raises(ParameterError):
        LQGTask(reset_bound=10.0, divergence_bound=5.0)


# ----------------------------------------------------------------------------- rollout
def test_rollout_shapes_and_rewards():
    task = LQGTask(reward_offset=10.0)
    batch, state = rollout(LQGEnv(task), _policy(), 25, np.random.default_rng(0))
    assert isinstance(batch, Batch) and batch.n == 25
    assert batch.X.shape == (25, 1) and batch.U.shape == (25, 1)
    assert batch.rewards.shape == (25,) and batch.terminated.shape == (25,) and batch.truncated.shape == (25,)
    assert batch.terminated.dtype == bool and batch.truncated.dtype == bool
    assert not batch.terminated.any() and not batch.truncated.any()
    np.testing.assert_allclose(batch.rewards, 10.0 - batch.X[:, 0] ** 2 - batch.U[:, 0] ** 2, rtol=1e-13)
    np.testing.assert_array_equal(batch.next_state, np.asarray(state).ravel())


def test_rollout_transitions_and_action_noise():
    # x_{i+1} - x_i - u_i = sigma_w z and u_i - mean(x_i) = sigma_u z: check both residual
    # standard deviations (SE of a sample sd ~ sd / sqrt(2n)); 4 SE tolerance.
    n = 4000
    pol = _policy((0.1, -0.6))
    batch, _ = rollout(LQGEnv(LQGTask()), pol, n, np.random.default_rng(1))
    x, u = batch.X[:, 0], batch.U[:, 0]
    w = x[1:] - x[:-1] - u[:-1]
    e = u - (0.1 - 0.6 * x)
    assert abs(w.std() - 0.5) < 4 * 0.5 / np.sqrt(2 * n)
    assert abs(e.std() - np.sqrt(0.5)) < 4 * np.sqrt(0.5) / np.sqrt(2 * n)
    assert abs(e.mean()) < 4 * np.sqrt(0.5 / n)


def test_rollout_is_reproducible_from_the_generator():
    env = LQGEnv(LQGTask())
    a, _ = rollout(env, _policy(), 30, np.random.default_rng(2))
    b, _ = rollout(env, _policy(), 30, np.random.default_rng(2))
    for name in ("X", "U", "rewards", "terminated", "truncated", "next_state"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_rollout_continues_from_the_returned_state():
    env = LQGEnv(LQGTask())
    rng = np.random.default_rng(3)
    a, state = rollout(env, _policy(), 10, rng)
    b, _ = rollout(env, _policy(), 10, rng, state=state)
    np.testing.assert_array_equal(b.X[0], a.next_state)


def test_time_limit_truncation_marks_every_episode_end():
    # initial_sd = 0: every reset starts at exactly 3.0, so the reset after each cut is visible.
    task = LQGTask(initial_mean=3.0, initial_sd=0.0, reward_offset=10.0)
    env = TimeLimit(LQGEnv(task), max_episode_steps=7)
    n = 30
    batch, state = rollout(env, _policy(), n, np.random.default_rng(4))
    expected = (np.arange(n) % 7) == 6
    np.testing.assert_array_equal(batch.truncated, expected)
    assert not batch.terminated.any()
    starts = np.flatnonzero(np.r_[True, expected[:-1]])  # steps 0, 7, 14, 21, 28
    np.testing.assert_array_equal(batch.X[starts, 0], 3.0)
    others = np.setdiff1d(np.arange(n), starts)
    assert np.all(batch.X[others, 0] != 3.0)
    # the weights of each episode stop at its cut
    Q = discounted_returns(batch.rewards, 0.9, truncated=batch.truncated)
    np.testing.assert_allclose(Q[6], batch.rewards[6], rtol=1e-15)
    np.testing.assert_allclose(Q[:7], discounted_returns(batch.rewards[:7], 0.9), rtol=1e-13)


def test_divergence_inside_rollout_is_a_truncation():
    env = LQGEnv(LQGTask(divergence_bound=50.0, initial_mean=0.0, initial_sd=0.0))
    batch, _ = rollout(env, _policy((0.0, 1.0)), 60, np.random.default_rng(5))  # x' ~ 2x: unstable
    assert batch.truncated.any() and not batch.terminated.any()
    first = int(np.flatnonzero(batch.truncated)[0])
    assert batch.X[first + 1, 0] == 0.0  # restarted at the initial state
    assert np.isfinite(batch.X).all()


def test_rollout_bad_n():
    env = LQGEnv(LQGTask())
    for n in (0, -3):
        with pytest.raises(ParameterError):
            rollout(env, _policy(), n, np.random.default_rng(0))


# ----------------------------------------------------------------------------- Batch
def _batch(n=5, **over):
    fields = dict(X=np.zeros((n, 1)), U=np.zeros((n, 1)), rewards=np.zeros(n), terminated=np.zeros(n, bool),
                  truncated=np.zeros(n, bool), next_state=np.zeros(1))
    fields.update(over)
    return Batch(**fields)


@pytest.mark.parametrize("name", ["U", "rewards", "terminated", "truncated"])
def test_batch_rows_must_match(name):
    arr = {"U": np.zeros((4, 1)), "rewards": np.zeros(4), "terminated": np.zeros(4, bool),
           "truncated": np.zeros(4, bool)}[name]
    with pytest.raises(ShapeError) as e:
        _batch(**{name: arr})
    assert name in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("name", ["X", "U", "rewards"])
def test_batch_rejects_non_finite(name):
    arr = _batch().__getattribute__(name).copy()
    arr.reshape(-1)[2] = np.nan
    with pytest.raises(NonFiniteError):
        _batch(**{name: arr})


def test_batch_is_frozen():
    b = _batch()
    with pytest.raises(Exception):
        b.X = np.ones((5, 1))


def test_gym_make_compatible_spaces():
    env = LQGEnv(LQGTask())
    assert isinstance(env.observation_space, gym.spaces.Box) and env.observation_space.shape == (1,)
    assert isinstance(env.action_space, gym.spaces.Box) and env.action_space.shape == (1,)


# ----------------------------------------------------------------------------- reference rollout
@pytest.mark.parametrize("task", [
    LQGTask(reward_offset=4.0, initial_mean=0.5, initial_sd=2.0),
    LQGTask(reward_offset=4.0, reset_bound=1.5),
    LQGTask(reward_offset=4.0, reset_bound=1.5, action_bound=0.8),
])
def test_reference_rollout_follows_the_noise_convention(task):
    """``LQGTask.rollout`` against the module's stated convention, one step at a time."""
    rng = np.random.default_rng(6)
    B, n, su = 3, 40, 0.7
    coef = rng.normal(0.0, [0.3, 0.2, 0.03], size=(B, 3))
    coef[:, 1] -= 0.8  # stable closed loop near x = 0
    z = rng.standard_normal((B, 2 * n + 1))
    X, U, R, x_next, resets, div = task.rollout(coef, z, sigma_u=su)
    bound = task.action_bound
    for b in range(B):
        x = task.initial_mean + task.initial_sd * z[b, 0]
        count = 0
        for i in range(n):
            assert X[b, i] == pytest.approx(x, rel=1e-13, abs=1e-13)
            u = coef[b, 0] + coef[b, 1] * x + coef[b, 2] * x * x + su * z[b, 1 + i]
            assert U[b, i] == pytest.approx(u, rel=1e-12, abs=1e-12)
            a = u if bound is None else min(max(u, -bound), bound)
            assert R[b, i] == pytest.approx(4.0 - x * x - a * a, rel=1e-12, abs=1e-12)
            x = x + a + 0.5 * z[b, 1 + n + i]
            if task.reset_bound is not None and abs(x) > task.reset_bound:
                x = z[b, 1 + n + i]
                count += 1
        assert x_next[b] == pytest.approx(x, rel=1e-12, abs=1e-12)
        assert resets[b] == count and not div[b]
    if task.reset_bound is not None:
        assert resets.sum() > 0


def test_reference_rollout_continues_from_x_start():
    task = LQGTask()
    z = np.random.default_rng(7).standard_normal((2, 11))
    X, *_ = task.rollout(np.array([[0.0, -0.5], [0.0, -0.5]]), z, x_start=np.array([1.0, -2.0]))
    np.testing.assert_array_equal(X[:, 0], [1.0, -2.0])


# ----------------------------------------------------------------------------- one transition
@pytest.mark.parametrize("task", [LQGTask(), LQGTask(reset_bound=1.5, action_bound=0.8)])
def test_transition_is_the_stated_equation(task):
    rng = np.random.default_rng(8)
    x, u, zw = rng.normal(0, 2, 500), rng.normal(0, 2, 500), rng.standard_normal(500)
    xn, reset = task.transition(x, u, zw)
    a = u if task.action_bound is None else np.clip(u, -0.8, 0.8)
    free = x + a + 0.5 * zw
    expect_reset = np.zeros(500, bool) if task.reset_bound is None else np.abs(free) > 1.5
    np.testing.assert_array_equal(reset, expect_reset)
    np.testing.assert_allclose(xn, np.where(expect_reset, zw, free), rtol=1e-15)
    if task.reset_bound is not None:
        assert 0 < reset.sum() < 500


def test_env_step_and_reference_rollout_take_the_same_transition():
    """LQGEnv.step and LQGTask.rollout both call LQGTask.transition: one noise, one chain."""
    task = LQGTask(reset_bound=2.0, action_bound=1.0)
    env = LQGEnv(task)
    obs, _ = env.reset(seed=11)
    rng, _ = seeding.np_random(11)
    rng.standard_normal()  # the initial state
    us = np.linspace(-3, 3, 40)
    xs, zw = [obs[0]], []
    for u in us:
        obs, *_ = env.step(np.array([u]))
        xs.append(obs[0])
        zw.append(rng.standard_normal())
    # the same steps through the reference rollout: mean u_i = coef_0, no action noise
    x = xs[0]
    for i, u in enumerate(us):
        z = np.concatenate([[0.0], [0.0], [zw[i]]])[None]
        _, _, _, x_next, _, _ = task.rollout(np.array([[u]]), z, np.array([x]), sigma_u=0.0)
        assert x_next[0] == xs[i + 1]
        x = x_next[0]


# ----------------------------------------------------------------------------- divergence, every path
UNSTABLE = (0.0, 0.5)  # x' = 1.5 x + w: leaves |x| <= 1e6 within ~40 steps


def _diverging_search():
    from wlps.search.wlps import WLPS

    model = LinearGaussianPolicy(Polynomial(order=1), variance=0.5)
    return model, WLPS(model, list(UNSTABLE), max_iter=5)


def test_rollout_keeps_the_envs_divergence_flag():
    batch, _ = rollout(LQGEnv(LQGTask()), _policy(UNSTABLE), 200, np.random.default_rng(9))
    first = int(np.flatnonzero(batch.diverged)[0])
    assert batch.truncated[first] and batch.diverged.sum() >= 1
    assert abs(batch.X[first, 0]) > 1e5  # the step that crossed the bound
    assert not batch.diverged[:first].any()


def test_every_sampling_path_stops_a_diverging_search_as_diverged():
    """From theta_1 = +0.5 the LQG sampler, the env sampler and rollout in a lambda all stop
    the search with "diverged" before it is updated on the exploded sample (rollout used to drop
    the env's info, and the search trained on it and stopped with "negative_weights")."""
    from wlps.rollout import EnvSampler, GymEpisodeSampler, LQGEpisodeSampler, LQGSampler
    from wlps.search.batched import trial_rng

    model, _ = _diverging_search()
    env = LQGEnv(LQGTask())
    rng = np.random.default_rng(10)
    samplers = {
        "LQGSampler": LQGSampler(LQGTask(), model, 200, trial_rng(0, 0)),
        "LQGEpisodeSampler": LQGEpisodeSampler(LQGTask(), model, 200, 20, trial_rng(0, 0)),
        "EnvSampler": EnvSampler(env, model, 200, rng),
        "GymEpisodeSampler": GymEpisodeSampler(env, model, 200, 20, rng),
        "rollout": lambda p: rollout(env, model.bind(p), 200, rng)[0],
    }
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    from wlps.rollout import VectorEnvSampler

    for mode in AutoresetMode:  # the step info, also under SAME_STEP's final_info
        venv = SyncVectorEnv([lambda: LQGEnv(LQGTask())] * 2, autoreset_mode=mode)
        samplers[f"VectorEnvSampler {mode.value}"] = VectorEnvSampler(venv, model, 200, rng)
    for name, sampler in samplers.items():
        _, search = _diverging_search()
        res = search.run(sampler)
        assert res.stop_reason == "diverged" and res.n_iter == 0, name
        np.testing.assert_array_equal(res.params, UNSTABLE)


def test_samplers_act_with_a_bound_policys_own_model():
    """A BoundPolicy brings its model: an order-2 policy through samplers built for order 1."""
    from wlps.rollout import EnvSampler, LQGEpisodeSampler, LQGSampler

    m1 = LinearGaussianPolicy(Polynomial(order=1), variance=0.5)
    m2 = LinearGaussianPolicy(Polynomial(order=2), variance=0.5)
    bound = m2.bind(np.array([0.1, -0.6, 0.05]))
    b = LQGEpisodeSampler(LQGTask(), m1, 40, 10, np.random.default_rng(0), action_noise=False)(bound)
    x = b.X[:, 0]
    np.testing.assert_allclose(b.U[:, 0], 0.1 - 0.6 * x + 0.05 * x**2, rtol=1e-12)
    # the plain LQG sampler with a vector of the other model refuses its shape
    with pytest.raises(ShapeError):
        LQGSampler(LQGTask(), m1, 40, np.random.default_rng(0))(np.array([0.1, -0.6, 0.05]))
    # with action noise: the residual from the order-2 mean is N(0, 0.5) (4 SE bounds)
    for sampler in (LQGSampler(LQGTask(), m1, 4000, np.random.default_rng(1)),
                    EnvSampler(LQGEnv(LQGTask()), m1, 4000, np.random.default_rng(1))):
        b = sampler(bound)
        x, u = b.X[:, 0], b.U[:, 0]
        e = u - (0.1 - 0.6 * x + 0.05 * x**2)
        assert abs(e.mean()) < 4 * np.sqrt(0.5 / 4000)
        assert abs(e.std() - np.sqrt(0.5)) < 4 * np.sqrt(0.5 / 8000)


# ----------------------------------------------------------------------------- unsupported spaces
class _SpacesEnv(gym.Env):
    """An env with the given spaces that fails loudly if anything samples from it."""

    def __init__(self, observation_space, action_space):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        raise AssertionError("reset called: the space check must come before any sampling")

    def step(self, action):
        raise AssertionError("step called: the space check must come before any sampling")


_BOX1 = gym.spaces.Box(-1.0, 1.0, shape=(1,))
_S = gym.spaces
_OBS_CASES = {  # space -> (the fix the message names)
    "Dict": (_S.Dict({"x": _S.Box(-1, 1, (1,)), "k": _S.Discrete(3)}), "FlattenObservation"),
    "Tuple": (_S.Tuple((_S.Box(-1, 1, (1,)), _S.Box(-1, 1, (2,)))), "FlattenObservation"),
    "MultiDiscrete": (_S.MultiDiscrete([3, 4]), "FlattenObservation"),
    "Discrete": (_S.Discrete(5), "FlattenObservation"),
    "Text": (_S.Text(max_length=8), "ObservationWrapper"),
    "Graph": (_S.Graph(node_space=_S.Box(-1, 1, (2,)), edge_space=None), "ObservationWrapper"),
    "Sequence": (_S.Sequence(_S.Box(-1, 1, (1,))), "ObservationWrapper"),
    "Dict of Text": (_S.Dict({"t": _S.Text(max_length=4)}), "ObservationWrapper"),
}
_ACT_CASES = {
    "Discrete": (_S.Discrete(2), "softmax policy"),
    "MultiDiscrete": (_S.MultiDiscrete([2, 2]), "TransformAction"),
    "MultiBinary": (_S.MultiBinary(2), "TransformAction"),
    "Dict": (_S.Dict({"a": _S.Box(-1, 1, (1,))}), "TransformAction"),
    "Tuple": (_S.Tuple((_S.Box(-1, 1, (1,)),)), "TransformAction"),
    "Text": (_S.Text(max_length=3), "TransformAction"),
}


class _SpacesVectorEnv(gym.vector.VectorEnv):
    """A vector env of two sub-environments with the given single spaces; sampling fails loudly."""

    def __init__(self, observation_space, action_space):
        self.num_envs = 2
        self.single_observation_space, self.single_action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        raise AssertionError("reset called: the space check must come before any sampling")

    def step(self, actions):
        raise AssertionError("step called: the space check must come before any sampling")


def _samplers(env):
    """Each sampler's entry point on ``env`` (the vector sampler on a vector env of its spaces),
    with a 1-D Gaussian order-1 policy."""
    from wlps.rollout import EnvSampler, GymEpisodeSampler, VectorEnvSampler

    model = LinearGaussianPolicy(Polynomial(order=1), variance=0.5)
    venv = _SpacesVectorEnv(env.observation_space, env.action_space)
    return {
        "rollout": lambda: rollout(env, model.bind(np.zeros(2)), 10, np.random.default_rng(0)),
        "EnvSampler": lambda: EnvSampler(env, model, 10, np.random.default_rng(0)),
        "GymEpisodeSampler": lambda: GymEpisodeSampler(env, model, 10, 5, np.random.default_rng(0)),
        "VectorEnvSampler": lambda: VectorEnvSampler(venv, model, 10, np.random.default_rng(0)),
    }


def _assert_typed_one_line(call, where, kind, fix):
    from wlps._validation import WlpsError
    from wlps.envs.spaces import UnsupportedSpaceError

    with pytest.raises(UnsupportedSpaceError) as e:
        call()
    msg = str(e.value)
    assert isinstance(e.value, (WlpsError, ValueError))
    assert "\n" not in msg and msg.startswith(where + ":"), msg
    assert kind.split()[0] in msg and fix in msg, msg


@pytest.mark.parametrize("case", list(_OBS_CASES))
def test_unsupported_observation_space_gives_a_typed_error_before_sampling(case):
    space, fix = _OBS_CASES[case]
    for where, call in _samplers(_SpacesEnv(space, _BOX1)).items():
        _assert_typed_one_line(call, where, type(space).__name__, fix)


@pytest.mark.parametrize("case", list(_ACT_CASES))
def test_unsupported_action_space_gives_a_typed_error_before_sampling(case):
    space, fix = _ACT_CASES[case]
    for where, call in _samplers(_SpacesEnv(_BOX1, space)).items():
        _assert_typed_one_line(call, where, type(space).__name__, fix)


def test_the_named_fix_works():
    """FlattenObservation, the fix named for a Dict observation, gives a space that passes."""
    from gymnasium.wrappers import FlattenObservation

    from wlps.rollout import check_spaces

    env = _SpacesEnv(_S.Dict({"x": _S.Box(-1, 1, (1,))}), _BOX1)
    check_spaces(FlattenObservation(env), LinearGaussianPolicy(Polynomial(order=1)))
    # MultiBinary observations are real vectors already
    check_spaces(_SpacesEnv(_S.MultiBinary(1), _BOX1), LinearGaussianPolicy(Polynomial(order=1)))


def test_cartpole_with_a_gaussian_policy_says_use_softmax():
    """The issue's reproducer: CartPole-v1 with LinearGaussianPolicy(Identity(d_x=4)) used to end
    in gymnasium's bare AssertionError from inside cartpole.py."""
    from wlps.envs.spaces import UnsupportedSpaceError
    from wlps.features import Identity

    env = gym.make("CartPole-v1")
    model = LinearGaussianPolicy(Identity(d_x=4))
    with pytest.raises(UnsupportedSpaceError, match=r"^rollout: the action space Discrete\(2\).*softmax"):
        rollout(env, model.bind(model.initial_params()), 20, np.random.default_rng(0))
    # a vector env is checked on one sub-environment's spaces
    from wlps.rollout import check_spaces

    venv = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)
    with pytest.raises(UnsupportedSpaceError, match="softmax"):
        check_spaces(venv, model, "vector")
    # a softmax policy of as many actions is accepted, in the env and in the vector env
    from wlps.policies import SoftmaxPolicy

    softmax = SoftmaxPolicy(Identity(d_x=4), n_actions=2)
    check_spaces(env, softmax)
    check_spaces(venv, softmax)
    with pytest.raises(ShapeError, match="n_actions = 3 .* has 2.*n_actions=2"):
        check_spaces(env, SoftmaxPolicy(Identity(d_x=4), n_actions=3))
    # and refused where the actions are real
    with pytest.raises(UnsupportedSpaceError, match=r"Box.*Gaussian policy.*DiscretizeAction"):
        check_spaces(gym.make("Pendulum-v1"), SoftmaxPolicy(Identity(d_x=3), n_actions=2))
    check_spaces(env, None)  # a policy of unknown kind is not refused
    env.close()
    venv.close()


def test_mismatched_sizes_are_shape_errors_before_sampling():
    from wlps.features import Identity
    from wlps.rollout import EnvSampler

    env = _SpacesEnv(_S.Box(-1, 1, (3,)), _S.Box(-1, 1, (2,)))
    with pytest.raises(ShapeError, match="d_u = 1 .* takes 2.*d_u=2"):
        EnvSampler(env, LinearGaussianPolicy(Identity(d_x=3)), 10, np.random.default_rng(0))
    with pytest.raises(ShapeError, match="d_x = 2 .* has 3.*d_x=3"):
        EnvSampler(env, LinearGaussianPolicy(Identity(d_x=2), d_u=2), 10, np.random.default_rng(0))
    EnvSampler(env, LinearGaussianPolicy(Identity(d_x=3), d_u=2), 10, np.random.default_rng(0))


@pytest.mark.parametrize("mode", ["auto", "sync"])  # CartPole's native NEXT_STEP env; SAME_STEP sync
def test_an_episodic_sampler_starts_every_segment_at_a_fresh_episode(mode):
    """CartPole's random policy drops the pole in ~20 steps, so 50-step segments end mid-episode;
    with episodic=True each later call starts every sub-env from a reset, whose states are
    uniform in [-0.05, 0.05]^4 (gymnasium's CartPole), which a carried-over state leaves."""
    from wlps.policies.softmax import SoftmaxPolicy
    from wlps.features import Identity
    from wlps.rollout import VectorEnvSampler, make_vector_env

    model = SoftmaxPolicy(Identity(d_x=4), 2)
    starts = {}
    for episodic in (False, True):
        envs = make_vector_env("CartPole-v1", 4, mode=mode)
        s = VectorEnvSampler(envs, model, 4 * 50, np.random.default_rng(0), episodic=episodic)
        firsts = []
        for _ in range(4):
            b = s(model.initial_params())
            firsts.append(b.X[::50])  # each sub-env's first row
        envs.close()
        starts[episodic] = np.concatenate(firsts[1:])  # the first call starts from reset anyway
    assert np.all(np.abs(starts[True]) <= 0.05)
    assert np.any(np.abs(starts[False]) > 0.05)  # the check can fail: carried-over states do


def test_an_episodic_sampler_takes_the_same_stream_when_episodes_fill_the_segments():
    """Pendulum's episodes are exactly 200 steps: 200-step segments end at episode ends, so
    episodic=True resets nothing and draws what episodic=False draws."""
    from wlps.features import Identity
    from wlps.rollout import VectorEnvSampler, make_vector_env

    model = LinearGaussianPolicy(Identity(d_x=3), variance=0.5)
    out = {}
    for episodic in (False, True):
        envs = make_vector_env("Pendulum-v1", 3)
        s = VectorEnvSampler(envs, model, 3 * 200, np.random.default_rng(5), episodic=episodic)
        out[episodic] = [s(model.initial_params()) for _ in range(3)]
        envs.close()
    for a, b in zip(out[False], out[True]):
        np.testing.assert_array_equal(a.X, b.X)
        np.testing.assert_array_equal(a.U, b.U)
        np.testing.assert_array_equal(a.rewards, b.rewards)
