"""A linear-quadratic-Gaussian task in any dimension, as a protocol and as a Gymnasium env.

    x' = A x + B u + w,   w ~ N(0, W)
    r(x, u) = c - x'Q x - u'R u

The paper's LQG (:mod:`wlps.envs.lqg`) is the case ``A = B = Q = R = 1``, ``W = 0.25``. The
analytic truth (discounted Riccati gain, stationary reward of a linear Gaussian policy, cost of
the mean policy, value function) is in :mod:`wlps.envs.lqr_truth`.

Noise convention: a step consumes ``d_x`` standard normals ``zw`` and adds ``L zw`` with
``L L' = W`` (the symmetric square root, so a singular ``W`` is allowed); the initial state is
``initial_mean + L0 z`` with ``L0 L0' = initial_cov``. :meth:`LQRTask.transition` and
:meth:`LQRTask.reward` act on arrays with any leading axes, so the env and a vectorised rollout
of many chains share them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from .._validation import Interval, ParameterError, ShapeError, check
from .lqr_truth import _matrix, _psd, _vector

__all__ = ["LQRTask", "LQREnv"]


def _sqrtm_psd(M: np.ndarray) -> np.ndarray:
    """The symmetric square root ``L`` with ``L L' = M`` of a positive semi-definite ``M``."""
    vals, vecs = np.linalg.eigh(M)
    return (vecs * np.sqrt(np.clip(vals, 0.0, None))) @ vecs.T


def _frozen(M: np.ndarray) -> np.ndarray:
    M = np.array(M, dtype=float)
    M.setflags(write=False)
    return M


@dataclass(frozen=True, eq=False)
class LQRTask:
    """Protocol of a linear-quadratic-Gaussian task; every field is recorded with each result.

    Parameters
    ----------
    A : array_like (d_x, d_x)
        State transition; a scalar is a 1 x 1 matrix.
    B : array_like (d_x, d_u)
        Action input.
    Q : array_like (d_x, d_x)
        State cost, symmetric positive semi-definite. Default: identity.
    R : array_like (d_u, d_u)
        Action cost, symmetric positive semi-definite. Default: identity.
    noise_cov : array_like (d_x, d_x)
        ``W``, covariance of the transition noise, symmetric positive semi-definite.
        Default: ``0.25 I`` (the paper's sigma_w = 0.5).
    reward_offset : float
        The constant ``c``. Default 0: the reward is minus the cost, every reward <= 0.
    initial_mean : array_like (d_x,) or None
        Mean of ``x_1``; None is zero.
    initial_cov : array_like (d_x, d_x) or None
        Covariance of ``x_1``; None is the identity.
    divergence_bound : float
        A state with ``max |x_j|`` beyond this (or not finite) flags the chain as diverged.

    The defaults are the paper's 1-D task with ``c = 0``.
    """

    A: np.ndarray = 1.0
    B: np.ndarray = 1.0
    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    noise_cov: np.ndarray | None = None
    reward_offset: float = 0.0
    initial_mean: np.ndarray | None = None
    initial_cov: np.ndarray | None = None
    divergence_bound: float = 1e6
    _noise_sd: np.ndarray = field(init=False, repr=False)
    _initial_sd: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        A = _matrix("A", self.A, (None, None))
        if A.shape[0] != A.shape[1]:
            raise ShapeError(f"A must be square (d_x x d_x); got shape {A.shape}.")
        d_x = A.shape[0]
        B = _matrix("B", self.B, (d_x, None))
        d_u = B.shape[1]
        Q = np.eye(d_x) if self.Q is None else _psd("Q", _matrix("Q", self.Q, (d_x, d_x)))
        R = np.eye(d_u) if self.R is None else _psd("R", _matrix("R", self.R, (d_u, d_u)))
        W = 0.25 * np.eye(d_x) if self.noise_cov is None else _psd(
            "noise_cov", _matrix("noise_cov", self.noise_cov, (d_x, d_x)))
        m0 = _vector("initial_mean", self.initial_mean, d_x)
        C0 = np.eye(d_x) if self.initial_cov is None else _psd(
            "initial_cov", _matrix("initial_cov", self.initial_cov, (d_x, d_x)))
        check("reward_offset", self.reward_offset, Interval(None, None))
        check("divergence_bound", self.divergence_bound,
              Interval(0.0, None, closed="neither", allow_inf=True))
        for name, value in (("A", A), ("B", B), ("Q", Q), ("R", R), ("noise_cov", W),
                            ("initial_mean", m0), ("initial_cov", C0),
                            ("_noise_sd", _sqrtm_psd(W)), ("_initial_sd", _sqrtm_psd(C0))):
            object.__setattr__(self, name, _frozen(value))
        object.__setattr__(self, "reward_offset", float(self.reward_offset))

    @property
    def d_x(self) -> int:
        return self.A.shape[0]

    @property
    def d_u(self) -> int:
        return self.B.shape[1]

    def to_dict(self) -> dict:
        return {"A": self.A.tolist(), "B": self.B.tolist(), "Q": self.Q.tolist(), "R": self.R.tolist(),
                "noise_cov": self.noise_cov.tolist(), "reward_offset": self.reward_offset,
                "initial_mean": self.initial_mean.tolist(), "initial_cov": self.initial_cov.tolist(),
                "divergence_bound": self.divergence_bound}

    def initial_state(self, z) -> np.ndarray:
        """``x_1 = initial_mean + L0 z`` for standard normals ``z`` (..., d_x)."""
        return self.initial_mean + np.asarray(z, dtype=float) @ self._initial_sd.T

    def reward(self, x, u) -> np.ndarray:
        """``r(x, u) = c - x'Qx - u'Ru`` for ``x`` (..., d_x), ``u`` (..., d_u): shape (...)."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        return (self.reward_offset - np.einsum("...i,ij,...j->...", x, self.Q, x)
                - np.einsum("...i,ij,...j->...", u, self.R, u))

    def transition(self, x, u, zw) -> np.ndarray:
        """One step on arrays with common leading axes: ``x' = A x + B u + L zw``.

        ``x`` (..., d_x), ``u`` (..., d_u), ``zw`` (..., d_x) standard normals.
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        return x @ self.A.T + u @ self.B.T + np.asarray(zw, dtype=float) @ self._noise_sd.T

    def is_diverged(self, x) -> np.ndarray:
        """``max_j |x_j| > divergence_bound`` or not finite, over the last axis."""
        return ~np.all(np.abs(np.asarray(x, dtype=float)) <= self.divergence_bound, axis=-1)


class LQREnv(gym.Env):
    """Gymnasium environment of an :class:`LQRTask` (one chain; never terminates).

    Observation and action are float64 boxes of shapes ``(d_x,)`` and ``(d_u,)``. ``step``
    returns the reward of the current ``(x, u)``, ``terminated=False`` (no absorbing state)
    and ``truncated=True`` only when the state passes ``divergence_bound``
    (``info["diverged"]``), as :class:`~wlps.envs.lqg.LQGEnv` does.

    Parameters
    ----------
    task : LQRTask or None
        The task; or pass its fields as keyword arguments (``LQREnv(A=..., B=...)``, which is
        what ``gymnasium.make("wlps/LQR-v0", A=..., B=...)`` does).
    """

    metadata = {"render_modes": []}

    def __init__(self, task: LQRTask | None = None, **task_kwargs):
        if task is not None and task_kwargs:
            raise ParameterError(
                f"pass either task or its fields, not both; got task and {sorted(task_kwargs)}."
            )
        self.task = task if task is not None else LQRTask(**task_kwargs)
        t = self.task
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(t.d_x,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-np.inf, np.inf, shape=(t.d_u,), dtype=np.float64)
        self._x = np.zeros(t.d_x)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._x = self.task.initial_state(self.np_random.standard_normal(self.task.d_x))
        return self._x.copy(), {}

    def step(self, action):
        t = self.task
        u = np.asarray(action, dtype=float).reshape(t.d_u)
        reward = float(t.reward(self._x, u))
        xn = t.transition(self._x, u, self.np_random.standard_normal(t.d_x))
        diverged = bool(t.is_diverged(xn))
        if diverged:  # report the divergence, pass on no inf or NaN
            xn = np.clip(np.nan_to_num(xn, nan=0.0), -t.divergence_bound, t.divergence_bound)
        self._x = xn
        return xn.copy(), reward, False, diverged, {"diverged": diverged}
