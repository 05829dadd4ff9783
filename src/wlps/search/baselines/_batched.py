"""Batched (vectorised over trials) forms of the WLPS-shaped methods, for the benchmarks.

A *batched method* runs one method on ``B`` independent trials at once on the paper's LQG
(polynomial mean, one action). It has ``episodes`` (M per iteration), ``action_noise``,
``propose() -> coef (B, M, k+1)``, ``update(X, U, R, alive)`` with arrays (B, n) and
``estimate() -> (B, k+1)``; :func:`wlps.experiments.bench_learning.run_batched` drives it.
Each one computes what its per-trial :class:`~wlps.search.base.PolicySearch` counterpart
computes (the tests check this on single trials).
"""

from __future__ import annotations

import numpy as np

from ..wlps import DiscountedReturns
from ._episodes import _episode_flags

__all__ = ["batched_weighted_fit", "batched_weights", "poly_features", "BatchedWLPS"]


def batched_weighted_fit(Phi, U, w):
    """Weighted least squares of ``U`` on ``Phi`` for every trial: the M-step of eq. (7).

    ``Phi`` (B, n, f), ``U`` (B, n), ``w`` (B, n) -> ``(coef (B, f), ok (B,))``. Column-scaled
    normal equations (the per-trial :meth:`LinearGaussianPolicy.fit_weighted` uses lstsq on
    ``sqrt(w) Phi``; both solve the same well-conditioned f x f system for f = 2). ``ok`` is
    False where the per-trial fit would refuse: weights that sum to <= 0, or, with negative
    weights, a weighted Gram that is not positive definite (an unbounded likelihood).
    """
    from ...policies.linear_gaussian import MAX_COND

    G = np.einsum("bn,bni,bnj->bij", w, Phi, Phi)
    b = np.einsum("bn,bni,bn->bi", w, Phi, U)
    d = np.sqrt(np.abs(np.einsum("bii->bi", G)))
    d = np.where(d > 0, d, 1.0)
    Gs = G / (d[:, :, None] * d[:, None, :])
    ok = w.sum(axis=1) > 0
    neg = (w < 0).any(axis=1)
    if neg.any():
        ev = np.linalg.eigvalsh(Gs[neg])
        ok[neg] &= (ev[:, 0] > 0) & (ev[:, -1] < MAX_COND * np.maximum(ev[:, 0], 1e-300))
    Gs = np.where(ok[:, None, None], Gs, np.eye(G.shape[1]))
    sol = np.linalg.solve(Gs, (b / d)[..., None])[..., 0]
    return sol / d, ok


def poly_features(X, order: int) -> np.ndarray:
    """``(1, x, ..., x^k)`` of scalar states: ``X`` (..., n) -> (..., n, k+1)."""
    return np.asarray(X, dtype=float)[..., None] ** np.arange(order + 1)


def _batch_flags(n: int, M: int):
    """The ``truncated`` rows of ``M`` equal episodes, or None for one episode."""
    return None if M == 1 else _episode_flags(n, n // M)


def batched_weights(weighting, X, R, episodes: int = 1) -> np.ndarray:
    """The weights a weighting gives each trial's record, ``R`` (B, n) -> (B, n).

    Handles :class:`~wlps.search.wlps.DiscountedReturns`, the weightings of
    :mod:`wlps.search.weightings` (``transform`` of ``Q``, or ``from_arrays``) and any weighting
    with a ``batched(X, R, truncated)`` method; ``episodes`` cuts every record into equal
    episodes marked ``truncated`` at their ends.
    """
    from ...returns import discounted_returns
    from ..emps import EpisodeAverageReward, episode_average_rewards

    n = R.shape[1]
    trunc = _batch_flags(n, episodes)
    full = None if trunc is None else np.broadcast_to(trunc, R.shape)
    if isinstance(weighting, DiscountedReturns):
        return discounted_returns(R + weighting.offset, weighting.beta, truncated=full)
    if isinstance(weighting, EpisodeAverageReward):  # EMPS (eq. 4): one row per episode
        B, M = R.shape[0], episodes
        return episode_average_rewards(R.reshape(B * M, n // M), offset=weighting.offset).reshape(B, n)
    if hasattr(weighting, "from_arrays"):
        return weighting.from_arrays(X[..., None], R, truncated=trunc)
    if hasattr(weighting, "transform"):
        return weighting.transform(discounted_returns(R, weighting.beta, truncated=full))
    if hasattr(weighting, "batched"):
        return weighting.batched(X, R, trunc)
    raise TypeError(f"no batched form for the weighting {type(weighting).__name__}.")


class BatchedWLPS:
    """:class:`~wlps.search.wlps.WLPS` with any weighting, on B trials at once."""

    action_noise = True

    def __init__(self, start, weighting, *, episodes: int = 1):
        self.theta = np.array(start, dtype=float)
        self.weighting = weighting
        self.episodes = episodes

    def propose(self):
        return np.repeat(self.theta[:, None, :], self.episodes, axis=1)

    def update(self, X, U, R, alive):
        Phi = poly_features(X, self.theta.shape[1] - 1)
        w = batched_weights(self.weighting, X, R, self.episodes)
        new, ok = batched_weighted_fit(Phi, U, w)
        ok &= alive & np.all(np.isfinite(new), axis=1)
        self.theta = np.where(ok[:, None], new, self.theta)
        return ok

    def estimate(self):
        return self.theta.copy()
