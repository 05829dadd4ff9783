"""Sample sequences: the data that flows from an environment into the estimators."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validation import Interval, ShapeError, check, check_finite

__all__ = ["Batch", "rollout"]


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
    """

    X: np.ndarray
    U: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    next_state: np.ndarray

    def __post_init__(self):
        n = self.X.shape[0]
        for name in ("U", "rewards", "terminated", "truncated"):
            if getattr(self, name).shape[0] != n:
                raise ShapeError(f"{name} must have {n} rows like X; got {getattr(self, name).shape}.")
        check_finite("X", self.X, "The environment produced non-finite states.")
        check_finite("U", self.U)
        check_finite("rewards", self.rewards, "The environment produced non-finite rewards.")

    @property
    def n(self) -> int:
        return self.X.shape[0]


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
        With ``terminated``/``truncated`` marking episode ends.
    state : the observation to continue from, or None after a final episode end.
    """
    check("n", n, Interval(1, None, integer=True))
    if state is None:
        state, _ = env.reset(seed=int(rng.integers(2**31)))
    xs, us, rs, term, trunc = [], [], [], [], []
    shape = getattr(env.action_space, "shape", None)
    for _ in range(n):
        x = np.asarray(state, dtype=float).ravel()
        u = np.asarray(policy.act(x, rng), dtype=float).ravel()
        obs, r, te, tr, _info = env.step(u.reshape(shape) if shape else u)
        xs.append(x)
        us.append(u)
        rs.append(float(r))
        term.append(bool(te))
        trunc.append(bool(tr))
        state = obs
        if te or tr:
            state, _ = env.reset(seed=int(rng.integers(2**31)))
    batch = Batch(
        X=np.array(xs), U=np.array(us), rewards=np.array(rs),
        terminated=np.array(term), truncated=np.array(trunc),
        next_state=np.asarray(state, dtype=float).ravel(),
    )
    return batch, state
