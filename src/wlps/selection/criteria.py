"""Model-selection criteria on a weighted fit (larger is better).

``IC = sum_i w_i ln pi_theta_hat(u_i | x_i) - (m / 2) ln n``      (paper eq. 12)

with ``w_i = Q_i^beta``. As written, the first term scales with the rewards (Q is ~100 times
the reward at beta = 0.99) while the penalty does not, so the penalty vanishes next to the fit
term and the raw IC ranks models like the plain weighted log-likelihood. With normalised
weights ``w_i = n Q_i / sum_j Q_j`` (mean weight 1, as for an unweighted likelihood of n
samples) the IC is invariant to rescaling the reward, exactly as the WLPS update already is,
and the (m/2) ln n penalty is on the scale of the fit gains that Theorem 2's Laplace argument
compares it with. ``weights="raw"`` is the paper's literal formula; ``"normalized"`` is the
scale-free reading. Both are always available.
"""

from __future__ import annotations

import math

import numpy as np

from .._validation import Interval, NonFiniteError, OneOf, ParameterError, check

__all__ = ["criterion_from_llf", "ic", "wll", "aic", "CRITERIA", "get_criterion"]

WEIGHTS = ("raw", "normalized")


def _scale(weights: str, n, weight_sum):
    check("weights", weights, OneOf(WEIGHTS))
    if weights == "raw":
        return 1.0
    ws = np.asarray(weight_sum, dtype=float)
    if not np.all(np.isfinite(ws) & (ws > 0)):
        raise ParameterError(
            "weight_sum must be finite and > 0 to normalise the weights; got "
            f"{ws if ws.ndim == 0 else ws[~(np.isfinite(ws) & (ws > 0))][0]}. Use weights='raw' or "
            "positive reward weights."
        )
    return np.asarray(n, dtype=float) / ws


def criterion_from_llf(name: str, llf, m, n, weight_sum, weights: str = "normalized"):
    """A criterion from the raw weighted log-likelihood; vectorised over arrays.

    Parameters
    ----------
    name : {"ic", "wll", "aic"}
    llf : float or ndarray
        ``sum_i Q_i ln pi(u_i|x_i)`` with the raw weights.
    m : int or ndarray
        Number of free parameters of each candidate.
    n : int
        Number of samples.
    weight_sum : float or ndarray
        ``sum_i Q_i``; rescales llf to normalised weights ``n Q / sum Q``.
    weights : {"raw", "normalized"}

    Weights
    -------
    With "normalized" the fit term is that of weights with mean 1. For candidates fitted on one
    sample, "wll" ranks them the same either way; "ic" and "aic" differ between the two
    whenever the penalty matters.
    """
    check("criterion", name, OneOf(tuple(CRITERIA)))
    check("n", n, Interval(1, None, integer=True))
    llf = np.asarray(llf, dtype=float)
    if not np.all(np.isfinite(llf)):
        raise NonFiniteError("llf must be finite; the fit it comes from is not usable.")
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        fit = llf * _scale(weights, n, weight_sum)
    m = np.asarray(m, dtype=float)
    if name == "ic":
        out = fit - 0.5 * m * math.log(n)
    elif name == "aic":
        out = fit - m
    else:
        out = fit
    if not np.all(np.isfinite(out)):
        raise NonFiniteError(
            f"the {weights} criterion {name!r} is not finite (weight_sum too small for llf); "
            "use weights='raw' or rescale the rewards."
        )
    return out if np.ndim(out) else float(out)


def _from_fit(name, fit, weights):
    return criterion_from_llf(name, fit.llf, fit.n_params, fit.nobs, fit.weight_sum, weights)


def ic(fit, weights: str = "normalized") -> float:
    """The paper's information criterion (eq. 12): ``llf - (m/2) ln n``.

    ``weights="raw"`` is eq. 12 literally with ``w_i = Q_i``; ``"normalized"`` uses
    ``w_i = n Q_i / sum Q`` (see the module docstring). ``m`` counts every free parameter of
    the candidate (a learned variance included).
    """
    return _from_fit("ic", fit, weights)


def wll(fit, weights: str = "raw") -> float:
    """The weighted log-likelihood (the policy part of eq. 6): the paper's naive criterion."""
    return _from_fit("wll", fit, weights)


def aic(fit, weights: str = "normalized") -> float:
    """An AIC-type criterion ``llf - m`` on the same weights (not in the paper; for comparison)."""
    return _from_fit("aic", fit, weights)


CRITERIA = {"ic": ic, "wll": wll, "aic": aic}


def get_criterion(criterion):
    """A criterion callable from a name in :data:`CRITERIA` or a callable ``f(fit) -> float``."""
    if callable(criterion):
        return criterion
    check("criterion", criterion, OneOf(tuple(CRITERIA)))
    return CRITERIA[criterion]
