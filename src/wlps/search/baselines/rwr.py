"""Step-based reward-weighted regression (RWR) as a configuration of WLPS."""

from __future__ import annotations

from ..._validation import check_kwargs
from ..weightings import ExponentialReturns
from ..wlps import WLPS

__all__ = ["RWR"]


class RWR(WLPS):
    """Reward-weighted regression with the exponential transformation (Peters & Schaal 2007).

    The EM policy search of Dayan & Hinton (1997) and Peters & Schaal (ICML 2007), step-based:
    each step's action is refitted by weighted least squares with the weight
    ``exp((Q_i - max Q) / tau)`` of its discounted reward-to-go, ``tau`` set every batch by an
    effective-sample-size (or KL) target, as in adaptive RWR/REPS. It is WLPS with the
    :class:`~wlps.search.weightings.ExponentialReturns` weighting, so it optimizes the EM bound
    of ``tau ln E[exp(Q / tau)]`` rather than the expected discounted reward.

    The variance stays that of the model (the paper's protocol fixes it at 0.5); the usual RWR
    also refits it, which is what makes the distribution collapse in MushroomRL.

    Parameters
    ----------
    model, start : as for :class:`~wlps.search.wlps.WLPS`.
    beta : float in [0, 1)
        Discount of the reward-to-go.
    rule : {"ess", "kl"}
        Temperature rule (see :class:`~wlps.search.weightings.ExponentialReturns`).
    target : float
        ESS fraction in (0, 1] for "ess", KL in nats for "kl".
    max_iter, tol : see :class:`~wlps.search.base.PolicySearch`.
    """

    def __init__(self, model, start, *, beta: float = 0.99, rule: str = "ess", target: float = 0.5,
                 max_iter: int = 200, tol: float = 0.0, **kwargs):
        check_kwargs("RWR", kwargs, [])
        super().__init__(model, start, weighting=ExponentialReturns(beta, rule, target),
                         negative_weights="raise", max_iter=max_iter, tol=tol)
