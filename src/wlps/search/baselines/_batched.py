"""The WLPS-shaped methods (Algorithm 1 with any weighting: WLPS, RWR, EMPS, ...) on B trials at once.

:class:`BatchedWLPS` is the batched method (protocol of :mod:`wlps.search.baselines.protocol`)
of :class:`~wlps.search.wlps.WLPS` with a weighting: the weights come from the weighting's own
array form (:func:`batched_weights`) and the M-step is :func:`wlps.linalg.weighted_solve`, the
solver behind :func:`~wlps.estimation.weighted_mle`, so both paths compute the same numbers.
"""

from __future__ import annotations

import numpy as np

from ..._validation import ParameterError
from ...linalg import weighted_solve
from ...returns import discounted_returns
from ...rollout import episode_flags
from ..emps import EpisodeAverageReward, episode_average_rewards
from ..weightings import segment_ends
from ..wlps import DiscountedReturns
from .protocol import IterateState, trial_arrays

__all__ = ["BatchedWLPS", "batched_weights"]


def batched_weights(weighting, X, R, episodes: int = 1, truncated=None) -> np.ndarray:
    """The weights a weighting gives each trial's record: ``X`` (B, n, d_x), ``R`` (B, n) -> (B, n).

    Uses the weighting's own array form: :class:`~wlps.search.wlps.DiscountedReturns` (Q of the
    rewards plus the offset, eq. 7), ``from_arrays`` (:class:`~wlps.search.weightings.Advantages`,
    :class:`~wlps.search.emps.EpisodeAverageReward`) or ``transform`` of ``Q`` (the other
    weightings of :mod:`wlps.search.weightings`). The records are cut at ``truncated`` (n,), or,
    without it, into ``episodes`` equal episodes.
    """
    n = R.shape[1]
    trunc = truncated
    if trunc is None and episodes > 1:
        trunc = episode_flags(n, n // episodes)
    full = None if trunc is None else np.broadcast_to(trunc, R.shape)
    if isinstance(weighting, DiscountedReturns):
        return discounted_returns(R + weighting.offset, weighting.beta, truncated=full)
    if isinstance(weighting, EpisodeAverageReward) and truncated is None:
        # EMPS (eq. 4) with equal episodes: one row per episode
        B, M = R.shape[0], episodes
        return episode_average_rewards(R.reshape(B * M, n // M), offset=weighting.offset).reshape(B, n)
    if hasattr(weighting, "from_arrays"):
        return weighting.from_arrays(X, R, truncated=trunc)
    if hasattr(weighting, "transform"):
        return weighting.transform(discounted_returns(R, weighting.beta, truncated=full))
    raise TypeError(f"no array form (from_arrays or transform) for the weighting {type(weighting).__name__}.")


class BatchedWLPS(IterateState):
    """:class:`~wlps.search.wlps.WLPS` with any weighting, on B trials at once.

    Each iteration solves eq. (7), ``sum_i w_i psi_theta(x_i, u_i) = 0``, per trial; a trial
    whose weighted fit is undefined (:func:`~wlps.linalg.weighted_solve` ``ok`` False) keeps
    its parameters and reports "negative_weights" (a weight < 0 or a sum <= 0) or
    "ill_conditioned".

    Parameters
    ----------
    model : LinearGaussianPolicy
        Fixed variance; any feature map and action dimension.
    start : array_like (B, p)
    weighting : a weighting with an array form (see :func:`batched_weights`)
    episodes : int
        Episodes per iteration: the weights restart at each of the ``episodes`` equal parts.
    """

    action_noise = True

    def __init__(self, model, start, weighting, *, episodes: int = 1):
        if getattr(model, "learn_variance", False):
            raise ParameterError("model must have a fixed variance for BatchedWLPS; "
                                 "use learn_variance=False.")
        self._init_state(start)
        self.model, self.weighting, self.episodes = model, weighting, int(episodes)

    def propose(self):
        return np.repeat(self.theta[:, None, :], self.episodes, axis=1)

    def update(self, X, U, R, alive, *, terminated=None, truncated=None):
        ends = None
        if terminated is not None or truncated is not None:
            ends = segment_ends(np.shape(R)[1], terminated, truncated)
        X3, U3 = trial_arrays(X, U)
        w = batched_weights(self.weighting, X3, R, self.episodes, ends)
        B, n, d_x = X3.shape
        Phi = self.model.features.transform(X3.reshape(B * n, d_x)).reshape(B, n, -1)
        Theta, solved, cond = weighted_solve(Phi, U3, w)
        new = np.swapaxes(Theta, -1, -2).reshape(B, -1)
        bad_w = np.any(w < 0, axis=1) | ~(w.sum(axis=1) > 0)
        self.info = {"q_mean": w.mean(axis=1), "q_min": w.min(axis=1), "cond": cond}
        return self._accept(new, alive, solved, np.where(bad_w, "negative_weights", "ill_conditioned"))
