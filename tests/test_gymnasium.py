"""WLPS runs on any Gymnasium environment through the generic ask/tell loop."""

import gymnasium as gym
import numpy as np

from wlps import Identity, LinearGaussianPolicy
from wlps.rollout import rollout
from wlps.search.wlps import WLPS


def test_wlps_on_pendulum_runs_and_records():
    env = gym.make("Pendulum-v1", max_episode_steps=100)
    model = LinearGaussianPolicy(Identity(d_x=3), variance=1.0)
    # Pendulum rewards lie in [-16.3, 0]: the offset makes every weight positive
    search = WLPS(model, model.initial_params(), beta=0.95, reward_offset=17.0, max_iter=4)
    rng = np.random.default_rng(0)
    state = None

    def sample(params):
        nonlocal state
        batch, state = rollout(env, model.bind(params), 250, rng, state=state)
        return batch

    res = search.run(sample)
    assert res.stop_reason == "max_iter" and res.n_iter == 4
    assert np.all(np.isfinite(res.params_path()))
    # episodes of 100 steps: the weights restart at every truncation
    assert all(h.n_negative == 0 and h.q_min > 0 for h in res.history)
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
