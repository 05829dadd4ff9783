r"""PoWER: policy learning by weighting exploration with the returns (Kober & Peters 2009)."""

from __future__ import annotations

import numpy as np

from ..._validation import Interval, check, check_kwargs, check_beta
from ...returns import discounted_returns
from .protocol import BatchedSearch, IterateState, check_rng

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


class BatchedPoWER(IterateState):
    """PoWER on ``B`` trials at once; trial b draws its exploration from ``rngs[b]``.

    Each iteration acts with ``theta + sigma * eps`` (``eps ~ N(0, I)``) in each of ``episodes``
    episodes and moves to :func:`power_update` of the ``keep`` best explored parameters so far.

    Parameters
    ----------
    start : array_like (B, p)
    rngs : sequence of B numpy.random.Generator
    episodes, sigma, keep, beta : see :class:`PoWER`.
    """

    action_noise = False
    failure = "negative_weights"

    def __init__(self, start, rngs, *, episodes: int = 10, sigma: float = 0.1, keep: int = 10,
                 beta: float = 0.99):
        check("episodes", episodes, Interval(1, None, integer=True))
        check("sigma", sigma, Interval(0.0, None, closed="neither"))
        check("keep", keep, Interval(1, None, integer=True))
        check_beta(beta)
        self._init_state(start)
        self.rngs = [check_rng(g) for g in rngs]
        self.episodes, self.sigma, self.keep, self.beta = int(episodes), float(sigma), int(keep), float(beta)
        B, p = self.theta.shape
        self.mem_p = np.zeros((B, 0, p))
        self.mem_s = np.zeros((B, 0))

    def propose(self):
        p = self.theta.shape[1]
        z = np.stack([g.standard_normal((self.episodes, p)) for g in self.rngs])
        self._table = self.theta[:, None, :] + self.sigma * z
        return self._table

    def update(self, X, U, R, alive, *, terminated=None, truncated=None):
        B, n = R.shape
        s = power_scores(R.reshape(B, self.episodes, n // self.episodes), self.beta)
        s = np.where(alive[:, None], s, 1.0)  # a stopped trial's placeholder data must not fail
        new, mp, ms, valid = power_update(self.theta, self.mem_p, self.mem_s, self._table, s, self.keep)
        ok = self._accept(new, alive, valid)
        if self.mem_p.shape[1] == mp.shape[1]:
            self.mem_p = np.where(ok[:, None, None], mp, self.mem_p)
            self.mem_s = np.where(ok[:, None], ms, self.mem_s)
        else:  # the memory is still filling up: every trial grows it
            self.mem_p, self.mem_s = mp, ms
        self.info = {"best_score": self.mem_s[:, 0]}
        return ok


class PoWER(BatchedSearch):
    """PoWER with parameter exploration constant over each episode (Kober & Peters, NIPS 2008/MLJ 2011).

    An EM method like WLPS, in parameter space: each episode acts with ``theta + eps``,
    ``eps ~ N(0, sigma^2 I)``, and the new parameters are the return-weighted mean of the
    ``keep`` best explored parameters so far (:func:`power_update`). It optimizes the EM bound
    on the expected (positive) return of an episode. The update is :class:`BatchedPoWER` with
    one trial; ``ask()`` returns the table of one parameter vector per episode.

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

    hints = {"negative_weights": (
        "PoWER weights (sum of Q over an episode) must be positive; add a reward offset "
        "such as the paper's c so that the rewards are positive, or explore less.")}

    def __init__(self, model, start, *, rng: np.random.Generator, episodes: int = 10,
                 sigma: float = 0.1, keep: int = 10, beta: float = 0.99, max_iter: int = 200,
                 tol: float = 0.0, **kwargs):
        check_kwargs("PoWER", kwargs, [])
        self._settings = {"episodes": episodes, "sigma": sigma, "keep": keep, "beta": beta}
        self.rng = check_rng(rng)
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        m = self._method
        self.episodes, self.sigma, self.keep, self.beta = m.episodes, m.sigma, m.keep, m.beta

    def _make_method(self, start):
        return BatchedPoWER(start, [self.rng], **self._settings)
