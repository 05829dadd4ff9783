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

from ...features.maps import poly_features
from ...linalg import weighted_solve
from ..wlps import DiscountedReturns
from ._episodes import _episode_flags

__all__ = ["batched_weighted_fit", "batched_weights", "poly_features", "BatchedWLPS"]


def batched_weighted_fit(Phi, U, w):
    """The M-step of eq. (7) for every trial: :func:`wlps.linalg.weighted_solve`.

    ``Phi`` (B, n, f), ``U`` (B, n), ``w`` (B, n) -> ``(coef (B, f), ok (B,))``; ``ok`` is False
    where the per-trial fit would refuse (coef is NaN there).
    """
    coef, ok, _ = weighted_solve(Phi, U, w)
    return coef, ok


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
