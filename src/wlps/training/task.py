"""The task: a Gymnasium id (``module:Id`` imports the module first), made with a one-line error
for a missing extra, its spaces checked, and the sizes a run needs bounded before any env step."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .._validation import ParameterError

if TYPE_CHECKING:  # annotations only
    from .config import GymRunConfig


def _probe_spaces(env_id, env_kwargs=None):
    """``(observation_space, action_space)`` of one env of ``env_id`` (no step is taken), or
    None if it cannot be made here (then :func:`check_task` says why, in one line)."""
    if not isinstance(env_id, str):
        return None
    try:
        import warnings

        import gymnasium as gym

        from ..envs import register_envs

        register_envs()
        with warnings.catch_warnings():  # a probe: make_env shows the env's warnings when check_task makes it
            warnings.simplefilter("ignore")
            env = gym.make(registered_id(env_id), **(env_kwargs or {}))
        try:
            return env.observation_space, env.action_space
        finally:
            env.close()
    except Exception:  # noqa: BLE001 - any failure is reported by check_task, where it has its line
        return None


def _kind_of(act) -> str:
    """"softmax" for a Discrete action space, "gaussian" otherwise."""
    from gymnasium import spaces

    return "softmax" if isinstance(act, spaces.Discrete) else "gaussian"


def identified_split(spec: str, obs, act, kind: str, samples: int) -> tuple:
    """``(kept, left_out)`` of :func:`~wlps.features.maps.identified_candidates` for a policy of
    ``kind`` on these spaces: a Gaussian's mean has ``n_features x d_u`` free parameters, a
    softmax over ``K`` actions ``n_features x (K - 1)`` (the probabilities sum to one)."""
    from ..features.maps import identified_candidates

    d_x, per_feature = _dims(obs, act, kind)
    return identified_candidates(spec, d_x, per_feature - (kind == "softmax"), samples)


def identified_default(spec: str, obs, act, kind: str, samples: int) -> tuple:
    """``(spec, left_out)``: the default candidate set ``spec`` without the candidates whose
    mean a batch of ``samples`` cannot identify (more free parameters than samples, as the
    policy counts them, ``n_params``:
    :func:`~wlps.features.maps.identified_candidates`), and ``((name, n_params), ...)`` of
    those left out; ``spec`` unchanged when none is. A one-line ParameterError if none is left."""
    kept, left = identified_split(spec, obs, act, kind, samples)
    if not left:
        return spec, ()
    if not kept:
        fewest = min(p for _, p in left)
        raise ParameterError(f"samples: every default candidate ({spec}) has more parameters than the "
                             f"{samples:,} samples of a batch, so no weighted MLE is identified; use --samples "
                             f"{int(fewest)} or more, or name --features of fewer parameters.")
    return ",".join(kept), left


def registered_id(env: str) -> str:
    """The Gymnasium id of ``env``, importing its module first when ``env`` is ``"module:Id"``
    (as ``gymnasium.make`` does: the module registers ``Id`` when imported)."""
    import importlib

    module, sep, name = env.rpartition(":")
    if not sep:
        return env
    try:
        importlib.import_module(module)
    except ImportError as e:
        raise ParameterError(f"env: cannot import the module {module!r} of {env!r} ({e}); put it on "
                             "PYTHONPATH, or pass a registered id such as 'CartPole-v1'.") from None
    return name


def check_task(cfg: GymRunConfig, env=None, horizon: int | None = None):
    """Raise a one-line typed error if ``cfg.env`` (or ``env``) is not a task wlps can act in.

    Returns ``(kind, observation_space, action_space)`` with ``kind`` "softmax" or "gaussian".
    Without ``env``, builds one env of the id ``cfg.env`` (with ``cfg.env_kwargs``) to read its
    spaces (no step is taken); with ``env`` (a ``gymnasium.Env`` or a
    ``gymnasium.vector.VectorEnv``, the single-env spaces of the latter), reads them from it.
    ``horizon``: the time limit of a parameter-space run's episodes when the env is not made from
    an id (default: the id's, :func:`episode_length`).
    """
    import gymnasium as gym
    from gymnasium import spaces

    from ..envs import register_envs
    from ..envs.spaces import check_action_space, check_observation_space

    if env is not None:
        vector = hasattr(env, "single_action_space")
        obs = env.single_observation_space if vector else env.observation_space
        act = env.single_action_space if vector else env.action_space
    else:
        register_envs()
        env_id = registered_id(cfg.env)
        try:
            gym.spec(env_id)
        except gym.error.Error as e:
            raise ParameterError(f"env: unknown Gymnasium id {cfg.env!r} ({' '.join(str(e).split())}). "
                                 "Use a registered id such as 'CartPole-v1'.") from None
        made = make_env(env_id, **cfg.env_kwargs)
        try:
            obs, act = made.observation_space, made.action_space
        finally:
            made.close()
    check_observation_space(obs, "env")
    kind = cfg.policy
    if kind == "auto":
        kind = "softmax" if isinstance(act, spaces.Discrete) else "gaussian"
    check_action_space(act, gaussian=kind == "gaussian", where="env")
    _check_sizes(cfg, obs, act, kind)
    check_eval_episodes(cfg.eval_episodes)  # before the training, not after it
    if cfg.exploration == "parameter":  # one controller per sub-environment, one episode each
        H = int(horizon) if horizon is not None else episode_length(cfg.env, cfg.env_kwargs)
        if cfg.n_envs < 2 or cfg.samples != cfg.n_envs * H:
            M = max(2, cfg.samples // H)
            fix = (f"--samples {cfg.n_envs * H} for --n-envs {cfg.n_envs}, or " if cfg.n_envs >= 2 else "") + \
                f"--n-envs {M} --samples {M * H}"
            raise ParameterError(f"samples: a parameter-space run takes one episode of {cfg.env}'s {H} steps "
                                 f"per sub-environment and per iteration, so samples = n_envs x {H}; got "
                                 f"samples {cfg.samples} with n_envs {cfg.n_envs}. Use e.g. {fix}.")
    return kind, obs, act


def make_env(env_id: str, **kwargs):
    """``gymnasium.make(env_id)``, with a one-line ParameterError naming the ``pip install``
    that fixes an id whose extra is missing (Box2D, jax, shimmy, the mujoco-py ``-v2`` ids)."""
    import warnings

    import gymnasium as gym

    try:
        with warnings.catch_warnings(record=True) as caught:  # shown if the env is made
            warnings.simplefilter("always")
            env = gym.make(env_id, **kwargs)
        for w in caught:  # a failed make's "-v2 is out of date" would be a second line
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return env
    except (gym.error.DependencyNotInstalled, ImportError) as e:
        msg = " ".join(str(e).split()).rstrip(".")
        if isinstance(e, ModuleNotFoundError) and e.name:
            msg += f"; pip install {e.name.split('.')[0]}"
        elif "pip install" not in msg and "gymnasium-robotics" in msg:
            msg += "; pip install gymnasium-robotics, or use the id's -v5 version"
        elif "pip install" not in msg:
            msg += f"; install the package that {env_id} needs (see its Gymnasium page)"
        raise ParameterError(f"env: {env_id} needs a package that is not installed: {msg}.") from None


def _dims(obs, act, kind) -> tuple:
    """``(d_x, per_feature)``: the flat state dimension, and the parameters of the mean per
    feature (the actions of a Gaussian, the classes of a softmax)."""
    d_x = int(np.prod(obs.shape)) if getattr(obs, "shape", None) else 1
    return d_x, int(act.n) if kind == "softmax" else int(np.prod(act.shape))


def _check_sizes(cfg, obs, act, kind) -> None:
    """Refuse, before any env step, features above the stated limits on the real state
    dimension and a run whose batches need more memory than the machine has.

    The estimate (8-byte floats): a batch holds ``samples`` rows of the state, action, reward,
    return and flags, and the first batch is kept; each candidate is fitted with its
    ``samples x features`` design matrix and ``samples x n_params`` scores (three such arrays
    at once, with the fit's workspace) and an ``n_params^2`` information matrix (four)."""
    from .._memory import check_memory
    from ..features.maps import family_sizes

    d_x, per_feature = _dims(obs, act, kind)
    try:
        sizes = family_sizes(cfg.features, d_x)
    except ParameterError as e:
        raise type(e)(f"features: {e} (spec {cfg.features!r})") from None
    n = cfg.samples
    largest = max(m * per_feature for _, m in sizes)
    batch = 8.0 * (n * (3 * d_x + 2 * per_feature + 8) + 3 * n * largest + 4 * largest**2)
    record = 24.0 * cfg.iterations  # a return, a winner and a step count per iteration
    name = max(sizes, key=lambda t: t[1])[0]
    if record > batch:
        check_memory("iterations", batch + record, f"a record of {cfg.iterations:,} iterations",
                     "use fewer --iterations.")
    check_memory("samples", batch + record, f"a batch of {n:,} samples fitted with the candidate {name} "
                 f"({largest:,} parameters)", "use fewer --samples or smaller --features.")


def check_eval_episodes(episodes: int) -> None:
    """Refuse, before any env is made, more evaluation episodes than memory holds (a seed and a
    return per episode, 12 bytes: ``--episodes 10000000000`` needs 112 GiB)."""
    from .._memory import check_memory

    check_memory("episodes", 12.0 * episodes, f"{episodes:,} evaluation episodes (a seed and a return each)",
                 "use fewer --episodes (100 is the default).")


def episode_length(env_id: str, env_kwargs: dict | None = None) -> int:
    """The time limit of ``env_id``'s episodes: ``env_kwargs["max_episode_steps"]`` (which
    ``gymnasium.make`` applies) if given, else its registered ``max_episode_steps``."""
    import gymnasium as gym

    H = (env_kwargs or {}).get("max_episode_steps") or gym.spec(registered_id(env_id)).max_episode_steps
    if not H:
        raise ParameterError(f"env: {env_id} has no time limit (max_episode_steps), which the episodic "
                             "baselines need; register it with one.")
    return int(H)
