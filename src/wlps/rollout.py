"""Samplers: the data that flows from an environment into the search, in one place.

A *sampler* is a callable ``sampler(params) -> Batch | None`` for
:meth:`wlps.search.base.PolicySearch.run`: it acts with ``params`` (a parameter vector of its
model, a :class:`~wlps.policies.linear_gaussian.BoundPolicy`, whose own model is then used, or,
for the episode samplers, a table of one vector per episode) and returns the next sample
sequence, or None when the environment diverged. Every path reports divergence the same way:
the search stops with reason "diverged" and is never updated on a diverged sample.

- :func:`rollout`: ``n`` steps of any Gymnasium environment; the environment's
  ``info["diverged"]`` is kept in :attr:`Batch.diverged`.
- :class:`EnvSampler`: a carried-over chain of any Gymnasium environment (e.g.
  :class:`~wlps.envs.lqg.LQGEnv`) through :func:`rollout`.
- :class:`LQGSampler`: the paper's LQG in the noise convention of :mod:`wlps.envs.lqg`, which
  reproduces the fused kernel.
- :func:`lqg_episodes`, :class:`LQGEpisodeSampler`, :class:`GymEpisodeSampler`: ``M``
  consecutive episodes per iteration, each marked ``truncated`` at its last row, for the
  episodic and parameter-exploring methods.
- :class:`VectorEnvSampler`: ``n`` steps of a ``gymnasium.vector`` env (its ``n_envs``
  sub-environments stepped together, the policy evaluated once per vector step), in the
  contract of :class:`GymEpisodeSampler`; :func:`make_vector_env` builds the fastest vector
  form of a registered id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._validation import Interval, ParameterError, ShapeError, check, check_finite

__all__ = ["Batch", "rollout", "check_spaces", "EnvSampler", "LQGSampler", "LQGEpisodeSampler", "GymEpisodeSampler",
           "VectorEnvSampler", "make_vector_env", "lqg_episodes", "episode_shape", "episode_flags"]


@dataclass(frozen=True)
class Batch:
    """One sample sequence ``{x_{1:n}, u_{1:n}}`` with its rewards.

    Attributes
    ----------
    X : (n, d_x)   states x_i
    U : (n, d_u)   actions u_i
    rewards : (n,) r(x_i, u_i)
    terminated, truncated : (n,) bool
        Episode boundaries (see :func:`wlps.returns.discounted_returns`).
    next_state : (d_x,)
        The state after the last step, where a carried-over chain continues.
    diverged : (n,) bool
        Steps after which the environment reported divergence (``info["diverged"]``); all
        False by default. A sample with a diverged step is not fit to learn from:
        :meth:`~wlps.search.base.PolicySearch.run` stops with reason "diverged".
    episode_returns : (k,) or None
        Undiscounted returns of the episodes that ended while this batch was drawn (as the
        sampler counts them, across calls; :class:`VectorEnvSampler` sets it), None if the
        sampler does not say.
    env_steps : int or None
        Env steps the sampler took for this batch (dropped autoreset rows included), None if
        the sampler does not say (then ``n``).
    """

    X: np.ndarray
    U: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    next_state: np.ndarray
    diverged: np.ndarray = field(default=None)
    episode_returns: np.ndarray | None = field(default=None)
    env_steps: int | None = field(default=None)

    def __post_init__(self):
        n = self.X.shape[0]
        if self.diverged is None:
            object.__setattr__(self, "diverged", np.zeros(n, dtype=bool))
        for name in ("U", "rewards", "terminated", "truncated", "diverged"):
            if getattr(self, name).shape[0] != n:
                raise ShapeError(f"{name} must have {n} rows like X; got {getattr(self, name).shape}.")
        check_finite("X", self.X, "The environment produced non-finite states.")
        check_finite("U", self.U)
        check_finite("rewards", self.rewards, "The environment produced non-finite rewards.")

    @property
    def n(self) -> int:
        return self.X.shape[0]


def action_clip(space):
    """``u -> clip(u, low, high)`` for a Box action space with finite bounds, else None.

    The samplers record the action the policy drew (its likelihood is that of the unclipped
    draw) and hand the environment the clipped one: the environment the policy acts in is
    ``env(clip(u))``, so the weighted likelihood and the IC stay those of the Gaussian.
    """
    low, high = getattr(space, "low", None), getattr(space, "high", None)
    if low is None or getattr(space, "n", None) is not None:
        return None
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    if not (np.isfinite(low).any() or np.isfinite(high).any()):
        return None
    return lambda u: np.minimum(np.maximum(u, low), high)  # np.clip's values, 2/3 of its time here


def _bound(model, params):
    """``params`` as a policy that acts: a BoundPolicy as it is, a vector bound to ``model``."""
    return params if hasattr(params, "model") else model.bind(params)


def _is_gaussian(model) -> bool | None:
    """True for a Gaussian policy model, False for one of discrete actions (it has
    ``n_actions``, as :class:`~wlps.policies.softmax.SoftmaxPolicy`), None when unknown."""
    if model is None:
        return None
    if hasattr(model, "n_actions"):
        return False
    from .policies.linear_gaussian import LinearGaussianPolicy

    return True if isinstance(model, LinearGaussianPolicy) else None


def check_spaces(env, model, where: str = "rollout") -> None:
    """Raise a typed one-line error, before any sampling, if ``model`` cannot act in ``env``.

    The observation space must be a real vector and the action space one the policy draws
    (:mod:`wlps.envs.spaces`: :class:`~wlps.envs.spaces.UnsupportedSpaceError` names the space
    and the wrapper that fixes it). With a Box action space a Gaussian policy's ``d_u`` must be
    its size, with a Discrete one a softmax policy's ``n_actions`` its ``n``, and with a Box
    observation the features' ``d_x`` its flat size (else :class:`ShapeError`).
    ``model`` None, or an env without declared spaces, skips what cannot be checked.
    """
    from gymnasium import spaces

    from .envs.spaces import check_action_space, check_observation_space, env_spaces

    obs, act = env_spaces(env)
    check_observation_space(obs, where)
    gaussian = _is_gaussian(model)
    check_action_space(act, gaussian=gaussian, where=where)
    if gaussian and isinstance(act, spaces.Box) and model.d_u != int(np.prod(act.shape)):
        raise ShapeError(
            f"{where}: the policy draws d_u = {model.d_u} actions but the action space {act} takes "
            f"{int(np.prod(act.shape))}. Build the policy with d_u={int(np.prod(act.shape))}."
        )
    if gaussian is False and isinstance(act, spaces.Discrete) and model.n_actions != int(act.n):
        raise ShapeError(
            f"{where}: the policy draws one of n_actions = {model.n_actions} actions but the action "
            f"space {act} has {int(act.n)}. Build the policy with n_actions={int(act.n)}."
        )
    d_x = getattr(getattr(model, "features", None), "d_x", None)
    if d_x is not None and isinstance(obs, (spaces.Box, spaces.MultiBinary)) and d_x != int(np.prod(obs.shape)):
        raise ShapeError(
            f"{where}: the features take d_x = {d_x} state coordinates but the observation space "
            f"{obs} has {int(np.prod(obs.shape))}. Build the features with d_x={int(np.prod(obs.shape))}."
        )


def _policy_model(policy):
    """The model of a policy that acts (a BoundPolicy, or the mean-action wrapper), or None."""
    model = getattr(policy, "model", None)
    return model if model is not None else getattr(getattr(policy, "bound", None), "model", None)


def rollout(env, policy, n: int, rng: np.random.Generator, *, state=None) -> tuple[Batch, object]:
    """Run ``policy`` for ``n`` steps on a Gymnasium ``env``.

    Parameters
    ----------
    env : gymnasium.Env
        With a Box observation; the action is reshaped to the env's action shape.
    policy : BoundPolicy
        ``policy.act(x, rng)`` draws an action.
    rng : numpy.random.Generator
        Draws the actions and the seeds of every ``env.reset``.
    state : object or None
        The observation to continue from (returned by the previous call); None resets.

    Returns
    -------
    batch : Batch
        With ``terminated``/``truncated`` marking episode ends and ``diverged`` the steps whose
        ``info["diverged"]`` was set (the env is reset after them, like after any episode end).
    state : the observation to continue from, or None after a final episode end.

    Raises
    ------
    UnsupportedSpaceError
        Before any step, if the env's spaces are not ones the policy can act in (see
        :func:`check_spaces`).
    """
    check("n", n, Interval(1, None, integer=True))
    check_spaces(env, _policy_model(policy), "rollout")
    if state is None:
        state, _ = env.reset(seed=int(rng.integers(2**31)))
    xs, us, rs, term, trunc, div = [], [], [], [], [], []
    shape = getattr(env.action_space, "shape", None)
    clip = action_clip(env.action_space)
    from .envs.spaces import discrete_start

    start = discrete_start(env.action_space)  # the policy's action a is the env's start + a
    for _ in range(n):
        x = np.asarray(state, dtype=float).ravel()
        u = np.asarray(policy.act(x, rng), dtype=float).ravel()
        obs, r, te, tr, info = env.step((clip(u.reshape(shape)) if clip else u.reshape(shape)) if shape else (
            int(u[0]) + start if hasattr(env.action_space, "n") and u.size == 1 else u))
        xs.append(x)
        us.append(u)
        rs.append(float(r))
        term.append(bool(te))
        trunc.append(bool(tr))
        div.append(bool(info.get("diverged", False)) if isinstance(info, dict) else False)
        state = obs
        if te or tr:
            state, _ = env.reset(seed=int(rng.integers(2**31)))
    batch = Batch(
        X=np.array(xs), U=np.array(us), rewards=np.array(rs),
        terminated=np.array(term), truncated=np.array(trunc),
        next_state=np.asarray(state, dtype=float).ravel(), diverged=np.array(div),
    )
    return batch, state


class EnvSampler:
    """A carried-over chain of a Gymnasium environment, ``n`` steps per call, for ``PolicySearch.run``.

    ``sampler(params)`` acts with ``params`` (a vector of ``model`` or a BoundPolicy) through
    :func:`rollout`, continuing from where the previous call ended, and returns the
    :class:`Batch`, or None if the environment reported ``info["diverged"]`` at any step.
    """

    def __init__(self, env, model, n: int, rng: np.random.Generator):
        check("n", n, Interval(1, None, integer=True))
        check_spaces(env, model, "EnvSampler")
        self.env, self.model, self.n, self.rng = env, model, n, rng
        self._state = None

    def __call__(self, params):
        batch, self._state = rollout(self.env, _bound(self.model, params), self.n, self.rng,
                                     state=self._state)
        return None if batch.diverged.any() else batch


# ----------------------------------------------------------------------------- the paper's LQG
def episode_shape(n: int, episode_length: int) -> int:
    """Number of episodes ``M = n / H``; raises unless ``H`` divides ``n``."""
    check("episode_length", episode_length, Interval(1, None, integer=True))
    if n % episode_length:
        raise ParameterError(
            f"episode_length must divide the samples per iteration ({n}); got {episode_length}. "
            f"Use a divisor such as {max(d for d in range(1, episode_length + 1) if n % d == 0)}."
        )
    return n // episode_length


def episode_flags(n: int, H: int) -> np.ndarray:
    """The ``truncated`` rows (n,) of consecutive episodes of ``H`` steps: every H-th row."""
    t = np.zeros(n, dtype=bool)
    t[H - 1::H] = True
    return t


def lqg_episodes(task, coef, z, x_start=None, sigma_u: float = math.sqrt(0.5)):
    """Roll out ``M`` consecutive episodes per trial on the LQG, episode ``k`` with ``coef[:, k]``.

    Parameters
    ----------
    task : LQGTask
    coef : ndarray (B, M, k+1)
        Polynomial coefficients of the mean action of each trial and episode.
    z : ndarray (B, 2n+1)
        One iteration's standard normals in the noise convention of :mod:`wlps.envs.lqg`;
        episode ``k`` uses the action and transition noise of its rows ``kH .. (k+1)H - 1``,
        so with ``M = 1`` this is exactly :meth:`LQGTask.rollout`.
    x_start : ndarray (B,) or None
        Carried-over states; None draws ``x_1`` from ``z[:, 0]``.
    sigma_u : float >= 0
        Action noise sd; 0 acts with the mean (deterministic) policy.

    Returns
    -------
    X, U, R : ndarray (B, n)
    x_next : ndarray (B,)
    diverged : ndarray (B,) bool
    """
    coef = np.asarray(coef, dtype=float)
    z = np.asarray(z, dtype=float)
    if coef.ndim != 3 or z.ndim != 2 or coef.shape[0] != z.shape[0]:
        raise ShapeError(f"coef must be (B, M, k+1) and z (B, 2n+1) with the same B; got {coef.shape}, {z.shape}.")
    B, M = coef.shape[:2]
    n = (z.shape[1] - 1) // 2
    if n % M:
        raise ShapeError(f"the {M} episodes of coef must split the {n} samples of z evenly.")
    H = n // M
    X, U, R = (np.empty((B, n)) for _ in range(3))
    diverged = np.zeros(B, dtype=bool)
    x = x_start
    for k in range(M):
        rows = slice(1 + k * H, 1 + (k + 1) * H)
        trans = slice(1 + n + k * H, 1 + n + (k + 1) * H)
        zk = np.concatenate([z[:, :1], z[:, rows], z[:, trans]], axis=1)
        Xk, Uk, Rk, x, _, dk = task.rollout(coef[:, k], zk, x, sigma_u=sigma_u)
        X[:, k * H:(k + 1) * H], U[:, k * H:(k + 1) * H], R[:, k * H:(k + 1) * H] = Xk, Uk, Rk
        diverged |= dk
    return X, U, R, x, diverged


def _episode_params(params, M: int, n_params: int) -> np.ndarray:
    """One parameter vector per episode, (M, n_params): a single vector is shared by all."""
    p = np.asarray(params, dtype=float)
    if p.ndim == 1:
        p = np.broadcast_to(p, (M, p.size))
    if p.shape != (M, n_params):
        raise ShapeError(f"params must be ({n_params},) or ({M}, {n_params}); got {p.shape}.")
    return p


def _one_action(model):
    if model.d_u != 1:
        raise ParameterError(f"the LQG has one action; got a model with d_u = {model.d_u}.")
    return model


class _LQGChain:
    """One LQG trial's carried-over chain: block t of the trial's stream at call t."""

    def __init__(self, task, model, n: int, rng: np.random.Generator):
        check("n", n, Interval(1, None, integer=True))
        self.task, self.model, self.n, self.rng = task, _one_action(model), n, rng
        self._x = None

    def _sample(self, coef, sigma_u: float, truncated) -> Batch | None:
        z = self.rng.standard_normal(2 * self.n + 1)
        x0 = None if (self._x is None or not self.task.carry_over) else np.array([self._x])
        X, U, R, xn, div = lqg_episodes(self.task, coef[None], z[None], x0, sigma_u)
        if div[0]:
            return None
        self._x = float(xn[0])
        return Batch(X=X[0][:, None], U=U[0][:, None], rewards=R[0], terminated=np.zeros(self.n, bool),
                     truncated=truncated, next_state=np.array([self._x]))


class LQGSampler(_LQGChain):
    """Sample sequences of one LQG trial for ``PolicySearch.run``, in the noise convention of
    :mod:`wlps.envs.lqg`.

    ``sampler(params)`` returns the next :class:`Batch` (or None if the chain diverged),
    drawing block t of the trial's stream at iteration t and carrying the state over if the
    task says so. With the same stream it reproduces the fused kernel. ``params`` may also be
    a :class:`~wlps.policies.linear_gaussian.BoundPolicy` (what a selecting search asks with):
    its own polynomial model is used, whatever its order. The action noise is the policy's
    variance (a learned one too).
    """

    def __init__(self, task, model, n: int, rng: np.random.Generator):
        super().__init__(task, model, n, rng)
        self.t = 0

    def __call__(self, params):
        model = _one_action(getattr(params, "model", self.model))
        Theta, var = model.split(getattr(params, "params", params))
        self.t += 1
        return self._sample(Theta.T, math.sqrt(var[0]), np.zeros(self.n, bool))


class LQGEpisodeSampler(_LQGChain):
    """Sample sequences of one LQG trial, cut into ``M = n / H`` episodes, for ``PolicySearch.run``.

    ``sampler(params)`` takes one parameter vector or BoundPolicy (every episode acts with it)
    or a table ``(M, n_params)`` of one vector per episode, draws one block of the trial's
    stream (the noise convention of :class:`LQGSampler`, so ``M = 1`` reproduces it) and
    returns a :class:`Batch` whose episode ends are ``truncated``, or None if the chain diverged.

    Parameters
    ----------
    task : LQGTask
    model : LinearGaussianPolicy
        Fixed-variance polynomial model (its variance is the action noise).
    n : int
        Samples per iteration.
    episode_length : int
        ``H``; must divide ``n``.
    rng : numpy.random.Generator
        The trial's stream.
    action_noise : bool
        False acts with the mean policy (parameter-exploring methods such as PGPE, CMA-ES).
    """

    def __init__(self, task, model, n: int, episode_length: int, rng: np.random.Generator, *,
                 action_noise: bool = True):
        super().__init__(task, self._fixed(model), n, rng)
        self.M, self.H = episode_shape(n, episode_length), episode_length
        self.action_noise = action_noise

    @staticmethod
    def _fixed(model):
        if model.learn_variance:
            raise ParameterError("model must have a fixed variance for the episode sampler (its "
                                 "variance is the action noise); use learn_variance=False.")
        return _one_action(model)

    def __call__(self, params):
        model = self._fixed(getattr(params, "model", self.model))
        p = _episode_params(getattr(params, "params", params), self.M, model.n_params)
        sigma_u = math.sqrt(model.variance) if self.action_noise else 0.0
        return self._sample(p, sigma_u, episode_flags(self.n, self.H))


class _MeanPolicy:
    """Acts with the mean action, or for a policy of discrete actions the most probable one
    (a softmax's ``mean`` is its action probabilities, not an action)."""

    def __init__(self, bound):
        self.bound = bound

    def act(self, x, rng):
        x = np.asarray(x, dtype=float).reshape(1, -1)
        return self.bound.greedy(x)[0] if hasattr(self.bound, "greedy") else self.bound.mean(x)[0]


class GymEpisodeSampler:
    """Episodic sample sequences from any Gymnasium environment (the contract of
    :class:`LQGEpisodeSampler`).

    Each of the ``M`` episodes continues from the state the previous one left (a true episode
    end of the environment resets it, as :func:`rollout` does) and is marked ``truncated`` at
    its last row. Returns None if the environment reported ``info["diverged"]``.
    """

    def __init__(self, env, model, n: int, episode_length: int, rng: np.random.Generator, *,
                 action_noise: bool = True):
        check("n", n, Interval(1, None, integer=True))
        check_spaces(env, model, "GymEpisodeSampler")
        self.M = episode_shape(n, episode_length)
        self.env, self.model, self.n, self.H, self.rng = env, model, n, episode_length, rng
        self.action_noise = action_noise
        self._state = None

    def __call__(self, params):
        model = getattr(params, "model", self.model)
        p = _episode_params(getattr(params, "params", params), self.M, model.n_params)
        parts = []
        for k in range(self.M):
            bound = model.bind(p[k])
            policy = bound if self.action_noise else _MeanPolicy(bound)
            b, self._state = rollout(self.env, policy, self.H, self.rng, state=self._state)
            parts.append(b)
        if any(b.diverged.any() for b in parts):
            return None
        trunc = np.concatenate([b.truncated for b in parts]) | episode_flags(self.n, self.H)
        term = np.concatenate([b.terminated for b in parts])
        trunc &= ~term
        return Batch(X=np.concatenate([b.X for b in parts]), U=np.concatenate([b.U for b in parts]),
                     rewards=np.concatenate([b.rewards for b in parts]), terminated=term,
                     truncated=trunc, next_state=parts[-1].next_state)


# ----------------------------------------------------------------------------- vector envs
def make_vector_env(env_id: str, n_envs: int, *, mode: str = "auto", **kwargs):
    """A ``gymnasium.vector`` env of ``n_envs`` copies of ``env_id``, in the form that steps fastest.

    Parameters
    ----------
    env_id : str
        A registered Gymnasium id.
    n_envs : int >= 1
    mode : {"auto", "vector_entry_point", "sync", "async"}
        "auto" takes the id's native vector implementation when it has one (e.g. CartPole-v1's
        ``CartPoleVectorEnv``, one numpy step for all sub-environments) and else a
        ``SyncVectorEnv``; "async" steps each sub-environment in its own process (it pays only
        when one ``env.step`` costs much more than the inter-process round trip, see
        docs/benchmarks.md).
    **kwargs
        Passed to ``gymnasium.make`` (e.g. ``max_episode_steps``).

    Sync and async envs are built with ``autoreset_mode=SAME_STEP`` (every step is a
    transition; the reset observation replaces the final one) and without copying
    observations; a native vector env keeps its own mode (CartPole's is NEXT_STEP), which
    :class:`VectorEnvSampler` handles too.
    """
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    from ._validation import OneOf

    check("n_envs", n_envs, Interval(1, None, integer=True))
    check("mode", mode, OneOf(("auto", "vector_entry_point", "sync", "async")))
    if not isinstance(env_id, str) or not env_id:
        raise ParameterError(f"env_id must be a Gymnasium id such as 'CartPole-v1'; got {env_id!r}.")
    try:
        spec = gym.spec(env_id)
    except gym.error.Error as e:
        raise ParameterError(f"env_id {env_id!r} is not a registered Gymnasium id ({' '.join(str(e).split())}); "
                             "e.g. CartPole-v1 or Pendulum-v1.") from None
    if mode == "auto":
        mode = "vector_entry_point" if spec.vector_entry_point is not None else "sync"
    if mode == "vector_entry_point":
        if spec.vector_entry_point is None:
            raise ParameterError(f"mode='vector_entry_point': {env_id} has no native vector implementation; "
                                 "use mode='sync' or 'auto'.")
        vector_kwargs = None
    else:
        vector_kwargs = {"autoreset_mode": AutoresetMode.SAME_STEP, "copy": False}
    try:
        return gym.make_vec(env_id, num_envs=n_envs, vectorization_mode=mode, vector_kwargs=vector_kwargs, **kwargs)
    except gym.error.DependencyNotInstalled as e:
        raise ParameterError(f"env_id {env_id!r} needs a package that is not installed: "
                             f"{' '.join(str(e).split())}") from None


def _autoreset_mode(envs):
    """The vector env's autoreset mode (gymnasium >= 1.0 writes it into ``metadata``)."""
    from gymnasium.vector import AutoresetMode

    mode = getattr(envs, "metadata", {}).get("autoreset_mode", AutoresetMode.NEXT_STEP)
    return AutoresetMode(mode)


def _diverged(info, n_envs: int, done, same_step: bool) -> bool:
    """Whether a sub-environment's step set ``info["diverged"]`` (a vector info: values and
    their ``"_diverged"`` mask). With SAME_STEP the info of a sub-environment whose episode
    ended is its reset's, and its step's info is under ``"final_info"``."""

    def flags(d):
        v = d.get("diverged") if isinstance(d, dict) else None
        if v is None:
            return np.zeros(n_envs, dtype=bool)
        return np.asarray(v, dtype=bool).reshape(n_envs) & np.asarray(d.get("_diverged", True), dtype=bool)

    div = flags(info)
    if same_step and done.any():
        div = np.where(done, flags(info.get("final_info", {})), div)
    return bool(div.any())


class VectorEnvSampler:
    """Sample sequences from a ``gymnasium.vector`` env, in the contract of :class:`GymEpisodeSampler`.

    ``sampler(params)`` acts with ``params`` (a vector of ``model``, a BoundPolicy, or a table
    ``(n_envs, n_params)`` of one vector per sub-environment, as the parameter-exploring
    methods ask with: sub-environment ``i``'s segment is then episode ``i``) in all
    ``n_envs = envs.num_envs`` sub-environments at once, ``H = n / n_envs`` transitions each,
    and returns one :class:`Batch` of ``n`` rows: sub-environment 0's ``H`` steps, then
    sub-environment 1's, ... Each sub-environment's segment is marked ``truncated`` at its
    last row (unless it terminated there), so Q^beta never runs from one sub-environment into
    the next; the env's own episode ends keep their ``terminated`` / ``truncated`` flags.
    Each call continues every sub-environment from where the previous call left it (so the
    sampler owns ``envs``: evaluate on another env, since a step or reset between calls would
    move the chain under it). Returns None if a sub-environment reported ``info["diverged"]``.

    The policy is evaluated once per vector step on the ``(n_envs, d_x)`` observations (see
    :class:`_BatchActor` for how each model draws; with ``action_noise=False`` the mean
    action, or for a policy of discrete actions the most probable one). With a Box action
    space of finite bounds the env is handed ``clip(u)`` (:func:`action_clip`) and the sample
    keeps the policy's draw ``u``, whose likelihood the fit uses.

    Autoreset (``envs.metadata["autoreset_mode"]``, gymnasium >= 1.0):

    - SAME_STEP: every step is a transition; the reset observation of an ended episode is the
      next state of that sub-environment.
    - NEXT_STEP (gymnasium's default, and CartPole's native vector env): the step after an
      episode end only resets that sub-environment (its action is ignored, its reward is 0);
      that row never enters the sample. The sampler steps until every sub-environment has
      ``H`` transitions, so a sub-environment with fewer reset steps than another takes a few
      steps whose rows are dropped (counted in :attr:`env_steps`).
    - DISABLED: the sampler resets each ended sub-environment itself
      (``reset(options={"reset_mask": ...})``).

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        E.g. from :func:`make_vector_env`. Its single spaces are checked before any sampling
        (:func:`check_spaces`).
    model : policy model
        :class:`~wlps.policies.linear_gaussian.LinearGaussianPolicy` (Box actions) or
        :class:`~wlps.policies.softmax.SoftmaxPolicy` (Discrete actions).
    n : int
        Samples per call; a multiple of ``n_envs``.
    rng : numpy.random.Generator
        Draws the actions and the seed of the first ``envs.reset`` (sub-environment ``i`` gets
        ``seed + i``; later resets continue each sub-environment's own generator), so a run is
        bit-identical for a given ``rng`` state.
    action_noise : bool
        False acts with the mean (or most probable) action.
    episodic : bool
        Start every call at fresh episodes, as the parameter-exploring methods need (sub-env
        ``i``'s segment is then an episode of controller ``i`` from its reset): if a
        sub-environment's last step did not end an episode, the call first resets all of them
        (``envs.reset()`` without a seed: each continues its own generator); the unfinished
        episodes cut off are not reported. When every segment ended at an episode end (a task
        whose episodes are exactly ``H`` steps) nothing is reset, and the stream is that of
        ``episodic=False``. Steps after an episode end inside a segment are still taken and
        counted.

    Attributes
    ----------
    env_steps : int
        Sub-environment steps taken so far, every one counted (autoreset steps and dropped
        rows included); ``n`` per call with SAME_STEP and DISABLED.
    episode_returns : list of float
        Undiscounted returns of the episodes that ended during the last call (summed over the
        calls they spanned), in the order they ended.
    """

    def __init__(self, envs, model, n: int, rng: np.random.Generator, *, action_noise: bool = True,
                 episodic: bool = False):
        from ._validation import ParameterTypeError

        check("n", n, Interval(1, None, integer=True))
        n_envs = getattr(envs, "num_envs", None)
        if not isinstance(n_envs, int) or not hasattr(envs, "single_action_space"):
            raise ParameterTypeError(
                f"envs must be a gymnasium.vector.VectorEnv; got {type(envs).__name__}. Use "
                "gymnasium.make_vec(id, num_envs) or wlps.rollout.make_vector_env, or EnvSampler for one env."
            )
        check_spaces(envs, model, "VectorEnvSampler")
        if n % n_envs:
            raise ParameterError(
                f"n must be a multiple of the {n_envs} sub-environments; got {n}. Use n={max(n_envs, n - n % n_envs)}."
            )
        self.envs, self.model, self.n, self.rng = envs, model, n, rng
        self.n_envs, self.H = n_envs, n // n_envs
        self.action_noise = action_noise
        self.episodic = bool(episodic)
        self._fresh = None  # per sub-env: its last step ended an episode (or was a reset step)
        self.mode = _autoreset_mode(envs)
        act = envs.single_action_space
        self._discrete = hasattr(act, "n") and not getattr(act, "shape", None)
        from .envs.spaces import discrete_start

        self._start = discrete_start(act)  # Discrete(n, start): the env's action is start + a
        self._clip = None if self._discrete else action_clip(act)
        self._act_shape = (n_envs,) + tuple(getattr(act, "shape", None) or ())
        self._d_x = int(np.prod(envs.single_observation_space.shape or (1,)))
        self._obs = None
        self._resetting = np.zeros(n_envs, dtype=bool)  # NEXT_STEP: the next step only resets
        self._ep_return = np.zeros(n_envs)
        self.env_steps = 0
        self.episode_returns: list[float] = []

    def _env_action(self, u):
        if self._discrete:
            u = u if u.dtype == np.int64 and u.shape == (self.n_envs,) else u.reshape(self.n_envs).astype(np.int64)
            return u + self._start if self._start else u
        u = u if u.shape == self._act_shape else u.reshape(self._act_shape)
        return self._clip(u) if self._clip else u  # the sample keeps the unclipped draw

    def __call__(self, params):
        from gymnasium.vector import AutoresetMode

        model = getattr(params, "model", self.model)
        p = np.asarray(getattr(params, "params", params), dtype=float)
        if p.ndim == 2:
            p = _episode_params(p, self.n_envs, model.n_params)
        actor = _BatchActor(model, p, self.action_noise)
        envs, N, H, rng = self.envs, self.n_envs, self.H, self.rng
        if self._obs is None:
            self._obs, _ = envs.reset(seed=int(rng.integers(2**31)))
            self._resetting[:] = False
        elif self.episodic and not self._fresh.all():  # segments start at fresh episodes
            self._obs, _ = envs.reset()
            self._resetting[:] = False
            self._ep_return[:] = 0.0
        next_step = self.mode is AutoresetMode.NEXT_STEP
        same_step = self.mode is AutoresetMode.SAME_STEP
        # one row per vector step; with NEXT_STEP the reset steps are recorded too, marked in
        # `real`, and dropped below (the sampler steps until each sub-env has H real rows)
        disabled = not (next_step or same_step)
        rec = _Record(H + (H // 4 + 2 if next_step else 0), N, self._d_x, actor.d_u, bias=actor.bias)
        obs, resetting, t, diverged = self._obs, self._resetting, 0, False
        step, act = envs.step, actor.step
        # a softmax's index is the env's action (shifted by a Discrete's start)
        to_env = (self._env_action if self._start else None) if actor.flat else self._env_action
        # (N, d_x) observations are written as they come (no reshape per step)
        direct = type(obs) is np.ndarray and obs.shape == (N, self._d_x)
        need = H
        while need > 0 and not diverged:
            rec.reserve(t + need)
            Z = actor.noise(rng, need, N)
            X, R, TE, TR = rec.X, rec.R, rec.TE, rec.TR
            # the actor's input: the record's design rows (1, x) when it holds them, else x
            A = rec.Phi if actor.design else X
            U = rec.U[:, :, 0] if actor.flat else rec.U  # a view: (cap, N) for (N,) actions
            t0 = t
            for j in range(need):
                if direct:
                    X[t] = obs
                else:
                    X[t] = obs.reshape(N, -1) if type(obs) is np.ndarray else np.reshape(obs, (N, -1))
                U[t] = u = act(A[t], None if Z is None else Z[j], rng)
                obs, R[t], TE[t], TR[t], info = step(u if to_env is None else to_env(u))
                t += 1
                if info or disabled:
                    done = TE[t - 1] | TR[t - 1]
                    if info and _diverged(info, N, done, same_step):
                        diverged = True
                        break
                    if disabled and done.any():  # DISABLED: reset the ended sub-envs here
                        obs, _ = envs.reset(options={"reset_mask": done})
            if next_step:  # the step after an episode end only resets: not a transition
                rec.real[t0] = ~resetting
                rec.real[t0 + 1:t] = ~(TE[t0:t - 1] | TR[t0:t - 1])
                resetting = TE[t - 1] | TR[t - 1]
            need = H - int(rec.real[:t].sum(axis=0).min())
        self.env_steps += t * N
        self._obs, self._resetting = obs, resetting
        self._fresh = rec.TE[t - 1] | rec.TR[t - 1] | ~rec.real[t - 1]
        self.episode_returns = rec.episode_returns(t, self._ep_return)
        if diverged:
            return None
        X, U, R, TE, TR = rec.segments(t, H)
        TR[H - 1::H] = True  # each sub-env's segment ends truncated, unless it terminated there
        TR &= ~TE
        return Batch(X=X, U=U, rewards=R, terminated=TE, truncated=TR,
                     next_state=np.asarray(obs, dtype=float).reshape(N, -1)[-1].copy(),
                     episode_returns=np.array(self.episode_returns, dtype=float), env_steps=t * N)


class _Record:
    """The rows of ``n_envs`` sub-environments, one per vector step (``X[t, i]``: contiguous
    writes in the loop), grown on demand; :meth:`segments` puts them in the sample's order.

    With ``bias`` the observations are stored as design rows ``Phi[t, i] = (1, x)`` (``X`` is
    the view of their ``x``), so that an :class:`~wlps.features.maps.Identity` policy acts on
    ``Phi[t]`` without building it per step: the same numbers as ``Identity.transform``."""

    _FIELDS = ("Phi", "U", "R", "TE", "TR", "real")

    def __init__(self, cap, n_envs, d_x, d_u, bias: bool = False):
        self.N, self._bias = n_envs, int(bias)
        self.Phi, self.U, self.R = np.empty((cap, n_envs, d_x + self._bias)), np.empty((cap, n_envs, d_u)), np.empty((cap, n_envs))
        self.TE, self.TR = np.empty((cap, n_envs), dtype=bool), np.empty((cap, n_envs), dtype=bool)
        self.real = np.ones((cap, n_envs), dtype=bool)  # NEXT_STEP writes its reset steps False
        self._design()

    def _design(self):
        if self._bias:
            self.Phi[:, :, 0] = 1.0
        self.X = self.Phi[:, :, self._bias:]

    def reserve(self, steps):
        cap = self.Phi.shape[0]
        if steps > cap:
            grow = max(steps, 2 * cap) - cap
            for name in self._FIELDS:
                a = getattr(self, name)
                more = (np.ones if name == "real" else np.empty)((grow,) + a.shape[1:], a.dtype)
                setattr(self, name, np.concatenate([a, more]))
            self._design()

    def segments(self, t, H):
        """Each sub-env's first ``H`` real rows, concatenated sub-env after sub-env: (N H, ...)."""
        fields = ("X", "U", "R", "TE", "TR")
        real = self.real[:t]
        if t == H and real.all():
            return tuple(np.swapaxes(getattr(self, f)[:H], 0, 1).reshape((self.N * H,) + getattr(self, f).shape[2:])
                         for f in fields)
        keep = np.flatnonzero((real & (np.cumsum(real, axis=0) <= H)).T)  # sub-env-major
        return tuple(np.swapaxes(getattr(self, f)[:t], 0, 1).reshape((self.N * t,) + getattr(self, f).shape[2:])
                     .take(keep, axis=0) for f in fields)

    def episode_returns(self, t, running) -> list[float]:
        """Undiscounted returns of the episodes that ended in steps ``:t`` (every real row, the
        dropped ones too), in the order they ended (sub-envs in order within a step);
        ``running`` (N,) carries each sub-env's unfinished sum over calls, updated in place."""
        if t == 0:
            return []
        real = self.real[:t].T
        r = np.where(real, self.R[:t].T, 0.0)  # (N, t), sub-env-major
        r[:, 0] += running
        done = ((self.TE[:t] | self.TR[:t]).T & real).ravel()
        last = np.zeros((self.N, t), dtype=bool)
        last[:, -1] = True
        cut = np.flatnonzero(done | last.ravel())
        sums = np.diff(np.cumsum(r.ravel())[cut], prepend=0.0)
        ended, at_last = done[cut], last.ravel()[cut]
        running[:] = np.where(ended[at_last], 0.0, sums[at_last])
        env, step = np.divmod(cut[ended], t)
        return sums[ended][np.lexsort((env, step))].tolist()


class _BatchActor:
    """A policy's actions for the ``(n_envs, d_x)`` observations of one vector step.

    The parameters are split once per call, and the random numbers of a chunk of steps are
    drawn in one block, which is what keeps the rollout's overhead small against
    ``env.step``:

    - :class:`~wlps.policies.linear_gaussian.LinearGaussianPolicy`: ``mean + sd * z`` with
      the block of standard normals a ``model.sample`` per step would draw, in its order (a
      Generator fills a block as it fills the rows one by one), so the actions equal
      ``model.sample``'s bit for bit;
    - :class:`~wlps.policies.softmax.SoftmaxPolicy`: the Gumbel-max draw
      ``argmax_a (theta_a' phi(x) + g_a)``, ``g_a`` i.i.d. standard Gumbel, which has exactly
      the softmax law (one ``argmax`` per step instead of the normalisation and the inverse
      cdf of ``model.sample``: 3x or more cheaper, docs/benchmarks.md;
      ``tests/test_gymnasium.py`` checks the frequencies against ``model.mean``);
    - any other model: its own ``sample`` once per step.

    With a table of parameters (one row per sub-environment) the means are one ``einsum``
    per step; another model's ``sample`` is then called per row. With ``action_noise=False``: the mean action, or for a policy of discrete actions the
    most probable one (``greedy``).
    """

    def __init__(self, model, params, action_noise: bool):
        from .features.maps import Identity
        from .policies.linear_gaussian import LinearGaussianPolicy
        from .policies.softmax import SoftmaxPolicy

        bound = [model.bind(p) for p in params] if params.ndim == 2 else model.bind(params)  # validated
        table = params.ndim == 2  # one parameter vector per sub-environment
        self.d_u = model.d_u
        self.transform = model.features.transform
        self.kind = ("gaussian" if type(model) is LinearGaussianPolicy else
                     "softmax" if type(model) is SoftmaxPolicy else "other")
        if self.kind == "gaussian":
            parts = [model.split(p) for p in (params if table else [params])]
            self.Theta = np.stack([T for T, _ in parts]) if table else parts[0][0]
            self.sd = np.sqrt(np.stack([v for _, v in parts]) if table else parts[0][1])
        elif self.kind == "softmax":
            self.Theta = np.stack([model.split(p) for p in params]) if table else model.split(params)
        self._table = table
        if not action_noise:
            if self.kind == "other":
                rows = bound if table else None
                self._act = ((lambda X: np.concatenate([getattr(b, "greedy", b.mean)(X[i:i + 1]) for i, b in enumerate(rows)]))
                             if table else (getattr(bound, "greedy", None) or bound.mean))
            self.kind += "-mean"
        elif self.kind == "other":
            self._act = ((lambda X, rng: np.concatenate([model.sample(p, X[i:i + 1], rng) for i, p in enumerate(params)]))
                         if table else (lambda X, rng: model.sample(params, X, rng)))
        #: a linear policy of Identity features acts on the record's design rows ((1, x), or
        #: x without bias), so that ``step`` skips the transform
        self.design = self.kind not in ("other", "other-mean") and type(model.features) is Identity
        self.bias = self.design and model.features.bias
        #: the actions come as the env takes them, (n_envs,) int64 (a softmax's argmax)
        self.flat = self.kind in ("softmax", "softmax-mean")
        self.step = self._stepper()

    def noise(self, rng, T: int, N: int):
        """The random numbers of ``T`` vector steps, (T, N, ...), or None when the model draws
        its own: a Gaussian's ``sd * z`` (scaled in one block), a softmax's Gumbels."""
        if self.kind == "gaussian":  # scaled here: sd * z, the product each step would form
            return self.sd * rng.standard_normal((T, N, self.d_u))
        if self.kind == "softmax":
            g = rng.standard_exponential(size=(T, N, self.Theta.shape[-1]))  # one per action
            return -np.log(g, out=g)  # standard Gumbel: -log Exp(1)
        return None

    def _lin(self, Phi):
        """``phi(x)' Theta`` per row: one matmul, or with a table one einsum (row i's Theta)."""
        return np.einsum("nf,nfk->nk", Phi, self.Theta) if self._table else Phi @ self.Theta

    def _stepper(self):
        """``step(X, z, rng) -> actions`` of this kind, its attributes bound once: the per-step
        work is the features (none with ``design``: ``X`` is then phi(x)), one matmul, the noise
        added in place and (softmax) one argmax."""
        kind, transform, Theta = self.kind, self.transform, getattr(self, "Theta", None)
        # ndarray.dot: the product of Phi @ Theta bit for bit, at half its call cost on (16, 5)
        lin = self._lin if self._table else (lambda Phi: Phi.dot(Theta))
        # phi(x)' Theta; with `design` the input already is phi(x): the record's design rows
        mean = lin if self.design else (lambda X: lin(transform(X)))
        if kind == "gaussian":  # LinearGaussianPolicy.sample: mean + sd * N(0, 1), sd * z by noise()
            def step(X, z, rng):
                u = mean(X)
                u += z
                return u
        elif kind == "softmax":  # Gumbel-max: the softmax law
            def step(X, z, rng):
                eta = mean(X)
                eta += z
                return eta.argmax(axis=1)
        elif kind == "gaussian-mean":
            def step(X, z, rng):
                return mean(X)
        elif kind == "softmax-mean":  # the most probable action
            def step(X, z, rng):
                return mean(X).argmax(axis=1)
        elif kind == "other-mean":
            def step(X, z, rng):
                return np.asarray(self._act(X), dtype=float).reshape(X.shape[0], -1)
        else:
            def step(X, z, rng):
                return np.asarray(self._act(X, rng), dtype=float).reshape(X.shape[0], -1)
        return step
