"""Episodes for the methods that explore in parameter space or need several sequences.

One iteration still draws ``n`` samples; an episodic method cuts them into ``M = n / H``
consecutive episodes of ``H`` steps and may act with different parameters in each (PGPE,
CMA-ES, PoWER) or estimate from the episodes' returns (eNAC). The last row of every episode
is marked ``truncated`` in the :class:`~wlps.rollout.Batch`, so returns stop there.

On the paper's LQG the chain still carries over from episode to episode (and between
iterations, as the task says): an episode starts where the previous one ended.
"""

from __future__ import annotations

import math

import numpy as np

from ..._validation import Interval, ParameterError, ShapeError, check
from ...rollout import Batch, rollout

__all__ = ["lqg_episodes", "LQGEpisodeSampler", "GymEpisodeSampler", "episode_shape",
           "episode_returns"]


def episode_shape(n: int, episode_length: int) -> int:
    """Number of episodes ``M = n / H``; raises unless ``H`` divides ``n``."""
    check("episode_length", episode_length, Interval(1, None, integer=True))
    if n % episode_length:
        raise ParameterError(
            f"episode_length must divide the samples per iteration ({n}); got {episode_length}. "
            f"Use a divisor such as {max(d for d in range(1, episode_length + 1) if n % d == 0)}."
        )
    return n // episode_length


def episode_returns(rewards, beta: float) -> np.ndarray:
    """Discounted return of each episode from its start, ``sum_t beta^t r_t``: (..., M, H) -> (..., M)."""
    r = np.asarray(rewards, dtype=float)
    return r @ (beta ** np.arange(r.shape[-1]))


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


def _episode_flags(n: int, H: int) -> np.ndarray:
    t = np.zeros(n, dtype=bool)
    t[H - 1::H] = True
    return t


def _episode_params(params, M: int, n_params: int) -> np.ndarray:
    """One parameter vector per episode, (M, n_params): a single vector is shared by all."""
    p = np.asarray(params, dtype=float)
    if p.ndim == 1:
        p = np.broadcast_to(p, (M, p.size))
    if p.shape != (M, n_params):
        raise ShapeError(f"params must be ({n_params},) or ({M}, {n_params}); got {p.shape}.")
    return p


class LQGEpisodeSampler:
    """Episodic sample sequences of one LQG trial for the generic ask/tell loop.

    ``sampler(params)`` takes one parameter vector (every episode acts with it) or a table
    ``(M, n_params)`` of one vector per episode, draws one block of the trial's stream (the
    noise convention of :class:`~wlps.envs.lqg.LQGSampler`, so ``M = 1`` reproduces it) and
    returns a :class:`~wlps.rollout.Batch` whose episode ends are ``truncated``, or None if the
    chain diverged.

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
        check("n", n, Interval(1, None, integer=True))
        self.M = episode_shape(n, episode_length)
        if model.learn_variance or model.d_u != 1:
            raise ParameterError("model must be a fixed-variance, one-action LinearGaussianPolicy for the LQG.")
        self.task, self.model, self.n, self.H, self.rng = task, model, n, episode_length, rng
        self.sigma_u = math.sqrt(model.variance) if action_noise else 0.0
        self._x = None

    def __call__(self, params):
        p = _episode_params(params, self.M, self.model.n_params)
        z = self.rng.standard_normal(2 * self.n + 1)
        x0 = None if (self._x is None or not self.task.carry_over) else np.array([self._x])
        X, U, R, xn, div = lqg_episodes(self.task, p[None], z[None], x0, self.sigma_u)
        if div[0]:
            return None
        self._x = float(xn[0])
        return Batch(X=X[0][:, None], U=U[0][:, None], rewards=R[0],
                     terminated=np.zeros(self.n, bool), truncated=_episode_flags(self.n, self.H),
                     next_state=np.array([self._x]))


class _MeanPolicy:
    def __init__(self, bound):
        self.bound = bound

    def act(self, x, rng):
        return self.bound.mean(np.asarray(x, dtype=float).reshape(1, -1))[0]


class GymEpisodeSampler:
    """Episodic sample sequences from any Gymnasium environment (the same contract as above).

    Each of the ``M`` episodes continues from the state the previous one left (a true episode
    end of the environment resets it, as :func:`wlps.rollout.rollout` does) and is marked
    ``truncated`` at its last row.
    """

    def __init__(self, env, model, n: int, episode_length: int, rng: np.random.Generator, *,
                 action_noise: bool = True):
        check("n", n, Interval(1, None, integer=True))
        self.M = episode_shape(n, episode_length)
        self.env, self.model, self.n, self.H, self.rng = env, model, n, episode_length, rng
        self.action_noise = action_noise
        self._state = None

    def __call__(self, params):
        p = _episode_params(params, self.M, self.model.n_params)
        parts = []
        for k in range(self.M):
            bound = self.model.bind(p[k])
            policy = bound if self.action_noise else _MeanPolicy(bound)
            b, self._state = rollout(self.env, policy, self.H, self.rng, state=self._state)
            parts.append(b)
        trunc = np.concatenate([b.truncated for b in parts]) | _episode_flags(self.n, self.H)
        term = np.concatenate([b.terminated for b in parts])
        trunc &= ~term
        return Batch(X=np.concatenate([b.X for b in parts]), U=np.concatenate([b.U for b in parts]),
                     rewards=np.concatenate([b.rewards for b in parts]), terminated=term,
                     truncated=trunc, next_state=parts[-1].next_state)


class ParameterExploringSearch:
    """Mixin for :class:`~wlps.search.base.PolicySearch` methods that explore in parameter space.

    ``ask()`` returns a table ``(M, n_params)``, one parameter vector per episode, drawn once
    per iteration by ``_propose()`` (asking again before ``tell`` returns the same table);
    ``update`` reads it from ``self._pending``. Use with a sampler that accepts such a table,
    e.g. :class:`LQGEpisodeSampler` with ``action_noise=False``.
    """

    _pending = None

    @staticmethod
    def _check_rng(rng) -> np.random.Generator:
        """The exploration generator, or a TypeError: randomness is passed, never fetched."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator; got {type(rng).__name__}.")
        return rng

    def _propose(self) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def ask(self) -> np.ndarray:
        if self._pending is None:
            self._pending = np.asarray(self._propose(), dtype=float)
        return self._pending.copy()

    def tell(self, batch):
        if self._pending is None:
            raise RuntimeError("tell() needs the table of the last ask(); sample with ask() first.")
        try:
            return super().tell(batch)
        finally:
            self._pending = None

    def _episode_returns(self, batch, beta: float) -> np.ndarray:
        M = self._pending.shape[0]
        H = batch.n // M
        if episode_shape(batch.n, H) != M:
            raise ShapeError(f"the batch must hold one episode per parameter vector ({M}); got {batch.n} rows.")
        return episode_returns(batch.rewards.reshape(M, H), beta)
