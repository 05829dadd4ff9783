"""The paper's one-dimensional LQG (§4, "Empirical Example"), as a protocol and as a Gymnasium env.

    x' = x + u + w,   w ~ N(0, sigma_w^2 = 0.5^2)
    r(x, u) = c - x^2 - u^2

The paper leaves the initial state, the constant c, and whether the state carries over between
iterations unspecified; :class:`LQGTask` exposes each of them (and an optional reset bound) so
that every result records them.

Noise convention (shared by the numpy reference rollout and the fused kernel, so both give the
same numbers from the same stream): one iteration of one trial consumes a block ``z`` of
``2 n + 1`` standard normals:

- ``z[0]``: the initial state ``x_1 = initial_mean + initial_sd z[0]`` (used when the state
  does not carry over, or at the first iteration);
- ``z[1 : n+1]``: action noise, ``u_i = mean_theta(x_i) + sigma_u z[i]``;
- ``z[n+1 : 2n+1]``: transition noise, ``x_{i+1} = x_i + u_i + sigma_w z[n+i]``. When a reset
  bound is set and ``|x_{i+1}|`` exceeds it, the chain restarts at ``x_{i+1} = z[n+i] ~ N(0, 1)``
  (the discarded excursion is never acted in; the number of restarts is recorded).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import gymnasium as gym
import numpy as np

from .._validation import Interval, check

__all__ = ["LQGTask", "LQGEnv", "STATUS"]  # LQGSampler: see wlps.rollout

#: Stop codes of a chain; 0 means still running / finished normally.
STATUS = {
    0: "ok",
    1: "diverged",  # |x| passed divergence_bound (or overflowed)
    2: "negative_weights",  # a weight Q_i < 0: the weighted likelihood is undefined
    3: "ill_conditioned",  # the weighted design is numerically singular
}


@dataclass(frozen=True)
class LQGTask:
    """Protocol of the paper's LQG; every field is recorded with each result.

    Parameters
    ----------
    reward_offset : float
        The constant c in ``r = c - x^2 - u^2``. The paper only says c > 0 keeps rewards
        positive. It does not move the WLPS fixed point, but it sets the step size and, when too
        small, makes weights negative (see docs).
    sigma_w : float > 0
        Transition noise standard deviation (paper: 0.5).
    initial_mean, initial_sd : float
        ``x_1 ~ N(initial_mean, initial_sd^2)`` (not given by the paper; default N(0, 1)).
    carry_over : bool
        If True, iteration t+1 starts where iteration t ended (one long chain, matching the
        stationary analysis of the paper); if False every iteration restarts from ``x_1``.
    reset_bound : float or None
        If set, restart at N(0, 1) whenever ``|x|`` exceeds it. Off (None) is the pure LQG.
    action_bound : float or None
        If set, the applied action saturates: ``x' = x + clip(u) + w`` and
        ``r = c - x^2 - clip(u)^2``, while the policy's likelihood uses the sampled u (an
        actuator limit). With a reset bound B_x and an action bound B_u, every reward lies in
        ``[c - B_x^2 - B_u^2, c]``: bounded (the paper's Assumption 2) and, for
        ``c >= B_x^2 + B_u^2``, non-negative, as the paper requires of r.
    divergence_bound : float
        ``|x|`` beyond this flags the chain as diverged and stops it (no NaN or inf is passed on).
    """

    reward_offset: float = 10.0
    sigma_w: float = 0.5
    initial_mean: float = 0.0
    initial_sd: float = 1.0
    carry_over: bool = True
    reset_bound: float | None = None
    action_bound: float | None = None
    divergence_bound: float = 1e6

    def __post_init__(self):
        check("reward_offset", self.reward_offset, Interval(None, None),
              "Pass a finite number such as 10.")
        check("sigma_w", self.sigma_w, Interval(0.0, None, closed="neither"))
        check("initial_mean", self.initial_mean, Interval(None, None))
        check("initial_sd", self.initial_sd, Interval(0.0, None))
        if self.reset_bound is not None:
            check("reset_bound", self.reset_bound, Interval(0.0, None, closed="neither"),
                  "Use None for no bound.")
        if self.action_bound is not None:
            check("action_bound", self.action_bound, Interval(0.0, None, closed="neither"),
                  "Use None for no bound.")
        check("divergence_bound", self.divergence_bound,
              Interval(0.0, None, closed="neither", allow_inf=True))
        if self.reset_bound is not None and self.reset_bound >= self.divergence_bound:
            from .._validation import ParameterError

            raise ParameterError(
                f"reset_bound must be below divergence_bound ({self.divergence_bound:g}); "
                f"got {self.reset_bound:g}."
            )

    @property
    def sigma_w2(self) -> float:
        return self.sigma_w**2

    def to_dict(self) -> dict:
        return asdict(self)

    def applied(self, u):
        """The action the plant receives: ``clip(u, -action_bound, action_bound)`` or u."""
        if self.action_bound is None:
            return u
        return np.clip(u, -self.action_bound, self.action_bound)

    def reward(self, x, u):
        """``r(x, u) = c - x^2 - a(u)^2`` with ``a`` the applied (possibly saturated) action."""
        return self.reward_offset - np.square(x) - np.square(self.applied(u))

    def transition(self, x, u, zw):
        """One step of the chain on arrays of any (common) shape: ``(x_next, reset)``.

        ``x' = x + a(u) + sigma_w zw`` with ``a`` the applied action and ``zw`` a standard
        normal; with a reset bound, where ``|x'|`` exceeds it the chain restarts at
        ``x' = zw ~ N(0, 1)`` (``reset`` True there).
        """
        xn = x + self.applied(u) + self.sigma_w * zw
        if self.reset_bound is None:
            return xn, np.zeros(np.shape(xn), dtype=bool)
        reset = np.abs(xn) > self.reset_bound
        return np.where(reset, zw, xn), reset

    def is_diverged(self, x):
        """``|x| > divergence_bound`` or not finite: where the chain is stopped as diverged."""
        return ~(np.abs(x) <= self.divergence_bound)

    def rollout(self, coef, z, x_start=None, sigma_u: float = math.sqrt(0.5)):
        """Vectorised numpy reference rollout of a batch of polynomial policies.

        Parameters
        ----------
        coef : ndarray (B, k+1)
            Polynomial coefficients ``theta_0..theta_k`` of each trial's mean action.
        z : ndarray (B, 2n+1)
            Standard normals in the module's noise convention.
        x_start : ndarray (B,) or None
            Carried-over states; None draws ``x_1`` from the initial distribution.

        Returns
        -------
        X, U, R : ndarray (B, n)
        x_next : ndarray (B,)
        n_resets : ndarray (B,) int
        diverged : ndarray (B,) bool
        """
        coef = np.asarray(coef, dtype=float)
        z = np.asarray(z, dtype=float)
        B = coef.shape[0]
        n = (z.shape[1] - 1) // 2
        X = np.empty((B, n))
        U = np.empty((B, n))
        if x_start is None:
            x = self.initial_mean + self.initial_sd * z[:, 0]
        else:
            x = np.asarray(x_start, dtype=float).copy()
        resets = np.zeros(B, dtype=np.int64)
        diverged = np.zeros(B, dtype=bool)
        with np.errstate(over="ignore", invalid="ignore"):
            for i in range(n):
                mu = coef[:, -1].copy()
                for j in range(coef.shape[1] - 2, -1, -1):
                    mu = mu * x + coef[:, j]
                u = mu + sigma_u * z[:, 1 + i]
                X[:, i] = x
                U[:, i] = u
                x, reset = self.transition(x, u, z[:, 1 + n + i])
                resets += reset
                diverged |= self.is_diverged(x)
            R = self.reward(X, U)
        return X, U, R, x, resets, diverged


class LQGEnv(gym.Env):
    """Gymnasium environment of the paper's LQG (one chain; never terminates).

    Observation and action are 1-D float64 boxes. ``step`` returns the usual 5-tuple: the
    reward of the current (x, u), ``terminated=False`` (the LQG has no absorbing state), and
    ``truncated=True`` only when the state passes ``divergence_bound`` (``info["diverged"]``).
    With a reset bound, ``info["reset"]`` says when the chain restarted at N(0, 1).
    """

    metadata = {"render_modes": []}

    def __init__(self, task: LQGTask | None = None, **task_kwargs):
        self.task = task if task is not None else LQGTask(**task_kwargs)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float64)
        self._x = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        t = self.task
        self._x = float(t.initial_mean + t.initial_sd * self.np_random.standard_normal())
        return np.array([self._x]), {}

    def step(self, action):
        u = float(np.asarray(action, dtype=float).reshape(-1)[0])
        t = self.task
        x = self._x
        reward = float(t.reward(x, u))
        xn, reset = t.transition(x, u, float(self.np_random.standard_normal()))
        xn = float(xn)
        info = {"reset": bool(reset), "diverged": bool(t.is_diverged(xn))}
        truncated = info["diverged"]
        if truncated:  # report the divergence, pass on no inf or NaN
            xn = float(np.clip(np.nan_to_num(xn, nan=0.0), -t.divergence_bound, t.divergence_bound))
        self._x = xn
        return np.array([xn]), reward, False, truncated, info


def __getattr__(name):
    # the samplers live in wlps.rollout (between envs and search); the old path still works
    if name == "LQGSampler":
        from ..rollout import LQGSampler

        return LQGSampler
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
