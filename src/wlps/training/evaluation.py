"""Seeded evaluation episodes of a policy (the same episodes for every policy and every call),
and the uniformly random policy on them."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._validation import Interval, NonFiniteError, ParameterError, check
from .task import check_eval_episodes, make_env, registered_id

#: The stream of the evaluation episodes (apart from any training stream).
_EVAL_STREAM = 0x6576616C
#: The stream of the race's deadline probe (apart from the evaluation's and the training's).
PROBE_STREAM = 0x70726F62


@dataclass(frozen=True)
class Evaluation:
    """Undiscounted returns of seeded evaluation episodes, and the env steps they took."""

    returns: np.ndarray
    steps: int
    seed: int
    stochastic: bool

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns, ddof=1)) if self.returns.size > 1 else 0.0

    def to_dict(self) -> dict:
        return {"mean_return": self.mean, "std_return": self.std, "episodes": int(self.returns.size),
                "se_return": self.std / math.sqrt(self.returns.size), "steps": self.steps,
                "seed": self.seed, "stochastic": self.stochastic, "returns": self.returns.tolist()}


def evaluate(policy, env_id, episodes: int = 100, seed: int = 0, *, stochastic: bool = False,
             max_steps: int | None = None, env_kwargs: dict | None = None, stream: int = _EVAL_STREAM) -> Evaluation:
    """Run ``episodes`` seeded episodes of ``policy`` (a bound model) on ``env_id``.

    ``env_id`` is a Gymnasium id (``"module:Id"`` imports the module first; the env is made
    with ``env_kwargs``) or a ``gymnasium.Env``, which is reset and stepped but not closed.

    Episode ``k`` starts from ``reset(seed=s_k)``, ``s_k`` the k-th word of
    ``SeedSequence([EVAL, seed])``: the same episodes for every policy and every call.
    Deterministic by default (the mean action of a Gaussian policy, the most probable action of
    a softmax one); ``stochastic=True`` samples the policy from ``default_rng([EVAL, seed, 1])``.
    A Box action is clipped to the action space's finite bounds before ``env.step``, as the
    training samplers do (:func:`~wlps.rollout.action_clip`). An episode ends at the env's own
    termination or truncation (its ``TimeLimit``), or after ``max_steps`` if given. An env with
    no time limit (:func:`time_limit` None) and no ``max_steps`` may end its own episodes; one
    that runs :data:`UNLIMITED_EPISODE_STEPS` steps without ending raises a ParameterError
    naming the fix, rather than running forever. ``stream`` replaces ``EVAL`` for episodes
    apart from the evaluation's (the race's deadline probe: :data:`PROBE_STREAM`).
    """
    from ..envs import register_envs
    from ..rollout import action_clip

    check("episodes", episodes, Interval(1, None, integer=True))
    check("seed", seed, Interval(0, None, integer=True))
    check_eval_episodes(episodes)
    register_envs()
    if max_steps is not None:
        check("max_steps", max_steps, Interval(1, None, integer=True))
    given = not isinstance(env_id, str)
    env = env_id if given else make_env(registered_id(env_id), **(env_kwargs or {}))
    # an env with no step limit may still end its own episodes; one that does not is stopped
    # at UNLIMITED_EPISODE_STEPS, with an error rather than a number
    unbounded = max_steps is None and time_limit(env) is None
    limit = UNLIMITED_EPISODE_STEPS if unbounded else max_steps
    check("stream", stream, Interval(0, None, integer=True))
    seeds = np.random.SeedSequence([stream, seed]).generate_state(episodes)
    rng = np.random.default_rng([stream, seed, 1])
    model, p = policy.model, policy.params
    discrete = hasattr(model, "n_actions")
    start = int(getattr(env.action_space, "start", 0)) if discrete else 0  # Discrete(n, start)

    def act(x):
        with np.errstate(over="raise", invalid="raise"):  # an overflow is an error, not a warning
            try:
                scores = model.mean(p, x)  # the action mean, or the probabilities
                # deterministic: the mean, or the most probable action (policy.greedy's)
                u = model.sample(p, x, rng)[0] if stochastic else (
                    np.argmax(scores, axis=1)[0] if discrete else scores[0])
            except FloatingPointError:
                scores = np.array([math.inf])
        if not np.all(np.isfinite(scores)):
            raise NonFiniteError(f"policy: its action {'probabilities overflow' if discrete else 'mean overflows'} "
                                 f"at a state of the evaluation (largest |parameter| {np.max(np.abs(p)):.3g}); "
                                 f"the parameters are not ones a run produces.")
        return u

    shape = getattr(env.action_space, "shape", None)
    clip = None if discrete else action_clip(env.action_space)  # the env of training: env(clip(u))
    returns, steps = np.empty(episodes), 0
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=int(seeds[k]))
            total, t, done = 0.0, 0, False
            while not done:
                u = act(np.asarray(obs, dtype=float).reshape(1, -1))
                if not discrete:
                    u = np.asarray(u, dtype=float).reshape(shape)
                    u = clip(u) if clip else u
                obs, r, te, tr, _ = env.step(int(u) + start if discrete else u)
                total += float(r)
                t += 1
                done = te or tr or (limit is not None and t >= limit)
            if unbounded and not (te or tr):
                raise ParameterError(
                    f"env: evaluation episode {k} ran {limit:,} steps and the env did not end it; it has no time "
                    "limit (no TimeLimit wrapper, no max_episode_steps): pass max_steps=N, wrap it in "
                    "gymnasium.wrappers.TimeLimit(env, N), or on the command line --env-kwargs max_episode_steps=N.")
            returns[k] = total
            steps += t
    finally:
        if not given:
            env.close()
    return Evaluation(returns, steps, int(seed), bool(stochastic))


#: The longest evaluation episode of an env with no time limit of its own (an error, not a score).
UNLIMITED_EPISODE_STEPS = 100_000


def time_limit(env) -> int | None:
    """The step limit of an episode of ``env``: its outermost ``TimeLimit`` wrapper's, else its
    spec's ``max_episode_steps``; None if it has neither (an episode ends only if the env ends it)."""
    from gymnasium.wrappers import TimeLimit

    e = env
    while e is not None:
        if isinstance(e, TimeLimit):
            return int(e._max_episode_steps)
        e = getattr(e, "env", None)
    return getattr(getattr(env, "spec", None), "max_episode_steps", None)


def random_evaluation(env_id: str, episodes: int = 100, seed: int = 0) -> Evaluation:
    """The uniformly random policy (``action_space.sample()``, seeded) on the evaluation episodes
    of :func:`evaluate`: the floor a learned policy is compared with."""
    import gymnasium as gym

    from ..envs import register_envs

    register_envs()
    env = gym.make(env_id)
    env.action_space.seed(int(np.random.SeedSequence([_EVAL_STREAM, seed, 2]).generate_state(1)[0]))
    seeds = np.random.SeedSequence([_EVAL_STREAM, seed]).generate_state(episodes)
    returns, steps = np.empty(episodes), 0
    try:
        for k in range(episodes):
            env.reset(seed=int(seeds[k]))
            total, done = 0.0, False
            while not done:
                _, r, te, tr, _ = env.step(env.action_space.sample())
                total += float(r)
                steps += 1
                done = te or tr
            returns[k] = total
    finally:
        env.close()
    return Evaluation(returns, steps, int(seed), True)
