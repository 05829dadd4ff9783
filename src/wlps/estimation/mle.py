"""Maximum weighted log-likelihood estimation: the WLPS M-step (eq. 6-7)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import (
    InvalidWeightsError,
    OneOf,
    check,
    ParameterError,
    ShapeError,
    check_finite,
)
from ..features.maps import as_states

__all__ = ["weighted_mle", "WeightedFitResult", "check_weights"]

WEIGHT_FIX = "raise reward_offset so that every reward is positive, or choose a non-negative weighting"


def check_weights(weights, n: int | None = None, name: str = "weights", allow_negative: bool = False) -> np.ndarray:
    """Validate reward weights for a weighted likelihood and return them as a float array.

    The weighted-likelihood maximisation is defined only for finite, non-negative weights that
    are not all zero. Errors say how many entries are bad, where the first one is, and the fix.
    """
    w = np.asarray(weights, dtype=float)
    if w.ndim != 1:
        raise ShapeError(f"{name} must be one-dimensional (n,); got shape {w.shape}.")
    if n is not None and w.shape[0] != n:
        raise ShapeError(f"{name} must have one entry per sample ({n}); got {w.shape[0]}.")
    check_finite(name, w)
    neg = w < 0
    if neg.any() and not allow_negative:
        raise InvalidWeightsError(
            f"{name} must be non-negative for a weighted likelihood; {int(neg.sum())} of {w.size} are "
            f"negative (first at index {int(np.flatnonzero(neg)[0])}, value {w[neg][0]:.4g}); {WEIGHT_FIX}."
        )
    if not w.sum() > 0 or not (w > 0).any():
        raise InvalidWeightsError(
            f"{name} are all zero or sum to <= 0, so no sample carries information; {WEIGHT_FIX}."
        )
    return w


@dataclass(frozen=True)
class WeightedFitResult:
    """The maximum weighted-likelihood estimate of a policy model on one batch.

    Attributes
    ----------
    params : ndarray (n_params,)
        theta_hat_n, the root of the estimating equation (7).
    llf : float
        The weighted log-likelihood ``sum_i w_i ln pi_theta_hat(u_i | x_i)`` (the policy part
        of eq. 6).
    nobs : int
        Number of samples n.
    n_params : int
        Number of free parameters m.
    n_eff : float
        Kish effective sample size ``(sum w)^2 / sum w^2``: how many equally weighted samples
        the weights are worth.
    cond : float
        Condition number of the column-scaled weighted design.
    weight_sum : float
        ``sum_i w_i``.

    Weights
    -------
    ``w_i`` are the reward weights ``Q_i^beta`` (or a transformation of them). They are not
    frequency weights: ``llf`` scales with them, and so does any criterion built on it.
    """

    model: object = field(repr=False)
    params: np.ndarray
    llf: float
    nobs: int
    n_params: int
    n_eff: float
    cond: float
    weight_sum: float
    X: np.ndarray = field(repr=False)
    U: np.ndarray = field(repr=False)
    weights: np.ndarray = field(repr=False)

    def estimating_function(self, params=None) -> np.ndarray:
        """``G_n(theta) = sum_i w_i psi_theta(x_i, u_i)`` (eq. 7); ~0 at ``params``."""
        p = self.params if params is None else params
        return self.weights @ self.model.score(p, self.X, self.U)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def weighted_mle(model, X, U, weights, *, negative_weights: str = "raise") -> WeightedFitResult:
    """Fit ``model`` by maximising ``sum_i w_i ln pi_theta(u_i | x_i)`` (paper eq. 6-7).

    Parameters
    ----------
    model : LinearGaussianPolicy
        The policy specification.
    X : array_like (n, d_x) or (n,)
        States x_i.
    U : array_like (n, d_u) or (n,)
        Actions u_i.
    weights : array_like (n,)
        Reward weights ``w_i >= 0``, e.g. ``Q_i^beta`` from :func:`wlps.returns.discounted_returns`.
    negative_weights : {"raise", "allow"}
        The paper assumes positive rewards, so its weights are positive. "allow" solves eq. 7
        with some negative weights as long as the weighted log-likelihood stays strictly
        concave (positive definite weighted Gram), and raises otherwise.

    Returns
    -------
    WeightedFitResult

    Raises
    ------
    InvalidWeightsError
        Negative, non-finite or all-zero weights.
    NonFiniteError, ShapeError
        Non-finite or mismatched X / U.
    RankDeficientError
        Too few informative samples, or collinear features.

    Weights
    -------
    Only the ratios of the weights matter for ``params``; ``llf`` scales with them. Integer
    weights give the same fit as repeating rows; a zero weight is a dropped row.
    """
    Xa = as_states(X)
    n = Xa.shape[0]
    check_finite("X", Xa)
    Ua = np.asarray(U, dtype=float)
    if Ua.shape[0:1] != (n,):
        raise ShapeError(f"U must have one row per state ({n}); got shape {Ua.shape}.")
    check_finite("U", Ua)
    check("negative_weights", negative_weights, OneOf(("raise", "allow")))
    w = check_weights(weights, n, allow_negative=negative_weights == "allow")
    m = model.n_params
    n_pos = int((w > 0).sum())
    if n_pos < model.n_features:
        raise ParameterError(
            f"n must be at least the number of parameters ({model.n_features} coefficients); got "
            f"{n_pos} samples with positive weight. Collect more samples or use a smaller model."
        )
    params, cond = model.fit_weighted(Xa, Ua, w)
    check_finite("params", params, "The fit overflowed; bound the states or rescale the features.")
    llf = float(w @ model.log_prob(params, Xa, Ua))
    wsum = float(w.sum())
    return WeightedFitResult(
        model=model,
        params=_readonly(params),
        llf=llf,
        nobs=n,
        n_params=m,
        n_eff=float(wsum**2 / (w @ w)),
        cond=cond,
        weight_sum=wsum,
        X=_readonly(Xa),
        U=_readonly(Ua),
        weights=_readonly(w),
    )
