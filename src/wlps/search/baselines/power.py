r"""PoWER: policy learning by weighting exploration with the returns (Kober & Peters 2009)."""

from __future__ import annotations

import numpy as np

from ..._validation import Interval, InvalidWeightsError, check, check_kwargs
from ...returns import discounted_returns
from ..base import PolicySearch
from ._episodes import ParameterExploringSearch

__all__ = ["PoWER", "power_scores", "power_update", "BatchedPoWER"]


def power_scores(rewards, beta) -> np.ndarray:
    """``sum_t Q_t`` of each episode: the PoWER weight of its (constant) exploration, (..., M, H) -> (..., M)."""
    return discounted_returns(np.asarray(rewards, float), beta).sum(axis=-1)


def power_update(theta, mem_params, mem_scores, new_params, new_scores, keep: int):
    r"""Merge the new episodes into the memory of the ``keep`` best and take the PoWER step.

    With exploration constant within an episode (``W = I`` in Kober & Peters), the update is

    .. math::

        \theta' = \theta + \frac{\sum_j (\theta_j - \theta) \, s_j}{\sum_j s_j}
                = \frac{\sum_j s_j \theta_j}{\sum_j s_j},

    over the ``keep`` best episodes ``j`` seen so far (their "importance sampling"), with
    ``s_j = sum_t Q_{j,t}`` (:func:`power_scores`). The scores must be positive (rewards with
    an offset, as the paper's c). Shapes: ``theta`` (..., p), memory (..., K, p) / (..., K)
    (scores ``-inf`` for empty slots), new (..., M, p) / (..., M).

    Returns
    -------
    theta', mem_params', mem_scores', ok
        ``ok`` (...,) is False where a kept score is not positive (then ``theta'`` is ``theta``).
    """
    P = np.concatenate([mem_params, new_params], axis=-2)
    S = np.concatenate([mem_scores, new_scores], axis=-1)
    order = np.argsort(-S, axis=-1, kind="stable")[..., :keep]
    S = np.take_along_axis(S, order, axis=-1)
    P = np.take_along_axis(P, order[..., None], axis=-2)
    used = np.isfinite(S)
    ok = ~np.any(used & ~(S > 0), axis=-1)
    w = np.where(used & ok[..., None], S, 0.0)
    tot = w.sum(axis=-1, keepdims=True)
    new_theta = np.einsum("...k,...kp->...p", w, P) / np.where(tot > 0, tot, 1.0)
    return np.where(ok[..., None], new_theta, theta), P, S, ok


class PoWER(ParameterExploringSearch, PolicySearch):
    """PoWER with parameter exploration constant over each episode (Kober & Peters, NIPS 2008/MLJ 2011).

    An EM method like WLPS, in parameter space: each episode acts with ``theta + eps``,
    ``eps ~ N(0, sigma^2 I)``, and the new parameters are the return-weighted mean of the
    ``keep`` best explored parameters so far (:func:`power_update`). It optimizes the EM bound
    on the expected (positive) return of an episode.

    Parameters
    ----------
    model, start : the policy model and its initial parameters.
    rng : numpy.random.Generator
        Draws the exploration.
    episodes : int
        Episodes (parameter draws) per iteration.
    sigma : float > 0
        Exploration sd of every parameter.
    keep : int
        Size of the memory of best episodes.
    beta : float in [0, 1)
    max_iter, tol : see :class:`~wlps.search.base.PolicySearch`.
    """

    def __init__(self, model, start, *, rng: np.random.Generator, episodes: int = 10,
                 sigma: float = 0.1, keep: int = 10, beta: float = 0.99, max_iter: int = 200,
                 tol: float = 0.0, **kwargs):
        check_kwargs("PoWER", kwargs, [])
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        check("episodes", episodes, Interval(1, None, integer=True))
        check("sigma", sigma, Interval(0.0, None, closed="neither"))
        check("keep", keep, Interval(1, None, integer=True))
        check("beta", beta, Interval(0.0, 1.0, closed="left"))
        self.rng, self.episodes, self.sigma = self._check_rng(rng), int(episodes), float(sigma)
        self.keep, self.beta = int(keep), float(beta)
        p = self._params.size
        self._mem_params = np.zeros((0, p))
        self._mem_scores = np.zeros(0)

    def _propose(self):
        return self._params + self.sigma * self.rng.standard_normal((self.episodes, self._params.size))

    def update(self, params, batch):
        M = self._pending.shape[0]
        s = power_scores(batch.rewards.reshape(M, batch.n // M), self.beta)
        new, mem_p, mem_s, ok = power_update(params, self._mem_params, self._mem_scores,
                                             self._pending, s, self.keep)
        if not ok:
            raise InvalidWeightsError(
                "PoWER weights (sum of Q over an episode) must be positive; add a reward offset "
                "such as the paper's c so that the rewards are positive, or explore less."
            )
        self._mem_params, self._mem_scores = mem_p, mem_s
        return new, {"best_score": float(self._mem_scores[0])}


class BatchedPoWER:
    """:class:`PoWER` on B LQG trials at once; trial b draws from ``rngs[b]``."""

    action_noise = False

    def __init__(self, start, rngs, *, episodes=10, sigma=0.1, keep=10, beta=0.99):
        self.theta = np.array(start, dtype=float)
        self.rngs, self.episodes, self.sigma, self.keep, self.beta = rngs, episodes, sigma, keep, beta
        B, p = self.theta.shape
        self.mem_p = np.zeros((B, 0, p))
        self.mem_s = np.zeros((B, 0))

    def propose(self):
        p = self.theta.shape[1]
        z = np.stack([g.standard_normal((self.episodes, p)) for g in self.rngs])
        self._table = self.theta[:, None, :] + self.sigma * z
        return self._table

    def update(self, X, U, R, alive):
        B, n = R.shape
        s = power_scores(R.reshape(B, self.episodes, n // self.episodes), self.beta)
        s = np.where(alive[:, None], s, 1.0)
        new, mp, ms, ok = power_update(self.theta, self.mem_p, self.mem_s, self._table, s, self.keep)
        keep = (alive & ok)[:, None]
        self.theta = np.where(keep, new, self.theta)
        if self.mem_p.shape[1] == mp.shape[1]:
            self.mem_p = np.where(keep[..., None], mp, self.mem_p)
            self.mem_s = np.where(keep, ms, self.mem_s)
        else:
            self.mem_p, self.mem_s = mp, ms
        return alive & ok

    def estimate(self):
        return self.theta.copy()
