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
