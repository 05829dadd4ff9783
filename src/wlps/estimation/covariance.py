r"""Covariance of the maximum weighted-likelihood estimator (Lemma 3) and its estimators.

The WLPS update :math:`\hat\theta_n` solves the estimating equation (7),
:math:`G_n(\theta) = \sum_i s_i(\theta) = 0` with :math:`s_i = w_i \psi_\theta(x_i, u_i)`.
Expanding it around its limit :math:`\bar\theta` gives eq. (9),
:math:`\hat\theta_n - \bar\theta \approx -A_n^{-1} \sum_i s_i(\bar\theta)`, hence the sandwich

.. math::

    \operatorname{Cov}(\hat\theta_n) \approx A_n^{-1}\, \Omega_n\, A_n^{-\top}, \qquad
    A_n = \sum_i w_i K_{\hat\theta}(x_i, u_i), \qquad
    \Omega_n = \operatorname{Var}\Big(\sum_i s_i\Big),

the finite-sample form of :math:`A^{-1}\Sigma A^{-\top}/n` in Lemma 3. ``A_n`` is the *bread*
(``model.hessian`` weighted and summed; for a Gaussian policy with fixed variance it is
:math:`-\Phi^\top W \Phi / \sigma^2`, so :math:`\sigma^2` cancels). :math:`\Omega_n` is the *meat*,
the long-run variance of the weighted scores. The weights :math:`Q_i^\beta` overlap across
:math:`i`, so the :math:`s_i` are serially correlated and Lemma 3's :math:`\Sigma` contains the
lagged terms :math:`\Gamma_i`; the meat is estimated with a kernel (Newey-West):

.. math::

    \hat\Omega = \hat\Gamma_0 + \sum_{l=1}^{L} k_l \left(\hat\Gamma_l + \hat\Gamma_l^\top\right),
    \qquad \hat\Gamma_l = \sum_{i > l} s_i s_{i-l}^\top,

with Bartlett weights :math:`k_l = 1 - l/(L+1)` (always positive semi-definite) and the
bandwidth rule :math:`L = \lfloor 4 (n/100)^{2/9} \rfloor` of Newey and West (1994), the default
of statsmodels' ``cov_hac`` (4 at n = 200, 6 at n = 1000, 11 at n = 10 000).

Conventions follow ``statsmodels.stats.sandwich_covariance`` (sums, not means; no small-sample
correction), but statsmodels is not a dependency. Every solve uses ``scipy.linalg`` on the
column-scaled bread, never an explicit inverse; a numerically singular bread raises
:class:`SingularBreadError`.

Weights
-------
The reward weights are *not* frequency weights: row i is one observation multiplied by
:math:`w_i`, and :math:`w_i` is random and depends on the action :math:`u_i` and the future of
the chain. The sandwich (``"sandwich"``, ``"hc0"``) makes no assumption about them. The
model-based ``"fisher"`` covariance is valid only for weights that are fixed or predictable
(functions of the past and of :math:`x_i`, not of :math:`u_i` and the future) *and* when the
policy model is the law of the actions at :math:`\hat\theta`; reward weights satisfy neither,
see :func:`cov_fisher` and ``docs/inference.md``.
"""

from __future__ import annotations

import math

import numpy as np

from .._validation import (
    Interval,
    OneOf,
    ParameterError,
    ParameterTypeError,
    RankDeficientError,
    ShapeError,
    check,
    check_finite,
)

__all__ = [
    "COV_TYPES",
    "KERNELS",
    "SingularBreadError",
    "bread",
    "check_maxlags",
    "cov_fisher",
    "cov_hc0",
    "cov_replicates",
    "cov_sandwich",
    "covariance",
    "default_maxlags",
    "describe_cov",
    "kernel_weights",
    "long_run_variance",
    "replicate_sd",
    "sandwich",
    "weighted_information",
    "weighted_scores",
]

#: The covariance estimators of a :class:`~wlps.estimation.WeightedFitResult`.
COV_TYPES = ("sandwich", "hc0", "fisher")
#: Lag kernels of :func:`long_run_variance`: Bartlett (Newey-West) and flat (truncated).
KERNELS = ("bartlett", "uniform")
#: Largest condition number of the column-scaled bread accepted as invertible.
MAX_COND = 1e12


class SingularBreadError(RankDeficientError):
    """The bread ``sum_i w_i K_theta(x_i, u_i)`` of the sandwich is (numerically) singular."""


# ------------------------------------------------------------------------------ bandwidth
def default_maxlags(nobs: int) -> int:
    r"""Newey-West bandwidth :math:`L = \lfloor 4 (n/100)^{2/9} \rfloor`, capped at ``nobs - 1``.

    Parameters
    ----------
    nobs : int >= 1
        Number of rows n of the sequence.

    Returns
    -------
    int
        4 at n = 200, 6 at n = 1000, 11 at n = 10 000 (statsmodels' default for ``cov_hac``).
    """
    check("nobs", nobs, Interval(1, None, integer=True))
    return int(min(math.floor(4.0 * (nobs / 100.0) ** (2.0 / 9.0)), nobs - 1))


def check_maxlags(maxlags, nobs: int) -> int:
    """Return ``maxlags`` (or the default bandwidth if None) after checking ``0 <= maxlags < nobs``."""
    if maxlags is None:
        return default_maxlags(nobs)
    return int(check("maxlags", maxlags, Interval(0, nobs - 1, integer=True),
                     f"A lag must be shorter than the sequence ({nobs} rows); use None for the "
                     "bandwidth rule floor(4 (n/100)^(2/9))."))


def kernel_weights(maxlags: int, kernel: str = "bartlett") -> np.ndarray:
    r"""Lag weights :math:`k_0, \dots, k_L` of the long-run variance.

    ``"bartlett"``: :math:`k_l = 1 - l/(L+1)` (Newey-West; the estimate is positive
    semi-definite). ``"uniform"``: :math:`k_l = 1` (truncated kernel; at full bandwidth
    ``L = n - 1`` the meat is :math:`(\sum_i s_i)(\sum_i s_i)^\top`, which is 0 at the root).
    """
    check("maxlags", maxlags, Interval(0, None, integer=True))
    check("kernel", kernel, OneOf(KERNELS))
    lags = np.arange(maxlags + 1, dtype=float)
    if kernel == "bartlett":
        return 1.0 - lags / (maxlags + 1.0)
    return np.ones(maxlags + 1)


# --------------------------------------------------------------------------- the meat
def long_run_variance(scores, maxlags=None, *, kernel: str = "bartlett", groups=None) -> np.ndarray:
    r"""Kernel (HAC) estimate of :math:`\operatorname{Var}(\sum_i s_i)`: the meat of Lemma 3.

    .. math::

        \hat\Omega = \sum_{l=0}^{L} k_l \left(\hat\Gamma_l + [l > 0]\,\hat\Gamma_l^\top\right),
        \qquad \hat\Gamma_l = \sum_{i=l+1}^{n} s_i s_{i-l}^\top .

    Parameters
    ----------
    scores : array_like, shape (n, p) or (..., n, p)
        Weighted scores :math:`s_i = w_i \psi_{\hat\theta}(x_i, u_i)` of one sequence, or of a
        batch of independent sequences (leading axes).
    maxlags : int in [0, n-1] or None
        Bandwidth L; None uses :func:`default_maxlags`. ``0`` gives the HC0 meat
        :math:`\sum_i s_i s_i^\top`.
    kernel : {"bartlett", "uniform"}
        Lag weights, see :func:`kernel_weights`.
    groups : array_like of int, shape (n,), optional
        Labels of independent sequences stacked in one array (e.g. from
        :func:`wlps.search.emps.sequence_ids`): lag products are taken only within a sequence.

    Returns
    -------
    ndarray, shape (p, p) or (..., p, p)
        Symmetric; a sum over rows (not a mean), as in statsmodels' ``S_hac_simple``.

    Weights
    -------
    The reward weights enter through the scores. Because :math:`Q_i^\beta` and
    :math:`Q_{i+l}^\beta` share all rewards after :math:`i + l`, the :math:`s_i` are serially
    correlated; that is what the lag terms are for.
    """
    s = np.asarray(scores, dtype=float)
    if s.ndim < 2:
        raise ShapeError(f"scores must have shape (n, p) or (..., n, p); got {s.shape}.")
    check_finite("scores", s)
    n = s.shape[-2]
    L = check_maxlags(maxlags, n)
    k = kernel_weights(L, kernel)
    g = None
    if groups is not None:
        g = np.asarray(groups)
        if g.shape != (n,):
            raise ShapeError(f"groups must have one label per row ({n},); got {g.shape}.")
    omega = np.einsum("...ni,...nj->...ij", s, s)
    for lag in range(1, L + 1):
        lead, lagged = s[..., lag:, :], s[..., : n - lag, :]
        if g is not None:
            same = (g[lag:] == g[: n - lag]).astype(float)
            lead = lead * same[:, None]
        gam = np.einsum("...ni,...nj->...ij", lead, lagged)
        omega = omega + k[lag] * (gam + np.swapaxes(gam, -1, -2))
    return omega


# ---------------------------------------------------------------------- the sandwich
def sandwich(bread_matrix, meat) -> np.ndarray:
    r""":math:`A^{-1} \Omega A^{-\top}` for a symmetric bread ``A`` (Lemma 3), batched.

    The bread is scaled to unit diagonal, :math:`A = D A_s D`, and the two solves are done on
    :math:`A_s` (``scipy.linalg.solve`` for one matrix, stacked LAPACK ``gesv`` for a batch);
    the inverse is never formed.

    Parameters
    ----------
    bread_matrix : array_like, shape (p, p) or (..., p, p)
        :math:`A = \sum_i w_i K_{\hat\theta}(x_i, u_i)` (negative definite at a maximum).
    meat : array_like, same shape
        :math:`\Omega`, e.g. from :func:`long_run_variance`.

    Returns
    -------
    ndarray, same shape
        The covariance, symmetrised.

    Raises
    ------
    SingularBreadError
        If a bread has a zero diagonal entry or a condition number above 1e12 after scaling.
    """
    A = np.asarray(bread_matrix, dtype=float)
    M = np.asarray(meat, dtype=float)
    if A.ndim < 2 or A.shape[-1] != A.shape[-2]:
        raise ShapeError(f"bread must be square (p, p) or (..., p, p); got {A.shape}.")
    if M.shape != A.shape:
        raise ShapeError(f"meat must have the shape of bread {A.shape}; got {M.shape}.")
    check_finite("bread", A, "The fit is not finite; check the weights and the design.")
    check_finite("meat", M)
    d = np.sqrt(np.abs(np.diagonal(A, axis1=-2, axis2=-1)))
    dd = d[..., :, None] * d[..., None, :]
    zero = ~(d > 0).all(axis=-1)
    if np.any(zero):
        where = "" if A.ndim == 2 else f" at batch index {_first(zero)}"
        raise SingularBreadError(
            f"bread sum_i w_i K_i is singular{where}: a parameter has zero curvature (a feature is zero "
            "on every row with non-zero weight). Use fewer features or more varied samples."
        )
    As = A / dd
    Ms = M / dd
    cond = np.linalg.cond(As)
    bad = ~(cond < MAX_COND)
    if np.any(bad):
        where = "" if A.ndim == 2 else f" at batch index {_first(bad)}"
        c = float(np.max(np.where(np.isfinite(cond), cond, np.inf)))
        raise SingularBreadError(
            f"bread sum_i w_i K_i is numerically singular{where} (condition number {c:.3g} after "
            "column scaling); the weighted design is rank deficient. Use fewer features, more samples, "
            "or a state bound that keeps the features well scaled."
        )
    if A.ndim == 2:
        import scipy.linalg  # here, not at import: it costs 0.15 s of every CLI run

        left = scipy.linalg.solve(As, Ms, assume_a="sym")
        C = scipy.linalg.solve(As, left.T, assume_a="sym").T
    else:
        left = np.linalg.solve(As, Ms)
        C = np.swapaxes(np.linalg.solve(As, np.swapaxes(left, -1, -2)), -1, -2)
    C = 0.5 * (C + np.swapaxes(C, -1, -2))
    return C / dd


def _first(mask) -> tuple | int:
    idx = np.unravel_index(int(np.flatnonzero(np.ravel(mask))[0]), np.shape(mask))
    return int(idx[0]) if len(idx) == 1 else tuple(int(i) for i in idx)


# ------------------------------------------------------------- pieces of a fit result
def weighted_scores(fit, params=None) -> np.ndarray:
    r"""Rows :math:`s_i = w_i \psi_\theta(x_i, u_i)` of the estimating function (7), shape (n, p).

    Weights
    -------
    Multiplied by the fit's reward weights; their column sums are ``fit.estimating_function()``.
    """
    p = fit.params if params is None else np.asarray(params, dtype=float)
    return fit.weights[:, None] * fit.model.score(p, fit.X, fit.U)


def bread(fit, params=None) -> np.ndarray:
    r"""Bread :math:`A_n = \sum_i w_i K_\theta(x_i, u_i)` from ``model.hessian``, shape (p, p).

    For a Gaussian policy with fixed variance it equals :math:`-\Phi^\top W \Phi / \sigma^2`.

    Weights
    -------
    The curvature of the weighted log-likelihood (6): it scales with the weights.
    """
    p = fit.params if params is None else np.asarray(params, dtype=float)
    return np.einsum("i,ijk->jk", fit.weights, fit.model.hessian(p, fit.X, fit.U))


def weighted_information(model, params, X, weights) -> np.ndarray:
    r"""Weighted Fisher information :math:`\sum_i w_i\, E_{u \sim \pi_\theta(\cdot|x_i)}[-K_\theta(x_i, u)]`.

    For :class:`~wlps.policies.LinearGaussianPolicy` the per-row information is
    :math:`\phi_i \phi_i^\top / \sigma_k^2` per action k, and :math:`1 / (2 \sigma_k^4)` for a
    learned variance (the cross terms have mean zero). With unit weights this is
    ``model.fisher(params, X)``.

    Parameters
    ----------
    model : LinearGaussianPolicy
    params : array_like (n_params,)
    X : array_like (n, d_x) or (n,)
    weights : array_like (n,)

    Returns
    -------
    ndarray, shape (p, p)
    """
    if not callable(getattr(model, "fisher", None)):
        raise ParameterTypeError(
            f"cov_type 'fisher' needs the model's Fisher information (a fisher(params, X, weights) "
            f"method); {type(model).__name__} has none. Use cov_type 'sandwich', which needs only "
            "score and hessian."
        )
    return model.fisher(params, X, weights)


# --------------------------------------------------------------- covariance estimators
def cov_sandwich(fit, maxlags=None, *, kernel: str = "bartlett") -> np.ndarray:
    r"""Lemma 3 sandwich :math:`A_n^{-1} \hat\Omega A_n^{-\top}` with a kernel long-run variance.

    Parameters
    ----------
    fit : WeightedFitResult
    maxlags : int in [0, nobs-1] or None
        Bandwidth; None is the rule :math:`\lfloor 4 (n/100)^{2/9} \rfloor` (:func:`default_maxlags`).
    kernel : {"bartlett", "uniform"}

    Returns
    -------
    ndarray, shape (p, p)

    Weights
    -------
    Valid for reward weights: the meat is the empirical variance of the weighted scores
    including their serial correlation, so neither the frequency-weight reading nor a correct
    policy model is assumed. It is invariant to rescaling the weights.
    """
    L = check_maxlags(maxlags, fit.nobs)
    meat = long_run_variance(weighted_scores(fit), L, kernel=kernel)
    return sandwich(bread(fit), meat)


def cov_hc0(fit) -> np.ndarray:
    r"""Weighted HC0 sandwich (``maxlags = 0``): the meat is :math:`\sum_i s_i s_i^\top` (Lemma 3
    without the lag terms :math:`\Gamma_i`).

    Weights
    -------
    Valid for reward weights only if the weighted scores are serially uncorrelated; on the LQG
    the lag terms are small, so HC0 is close to the sandwich (see ``docs/inference.md``).
    """
    return cov_sandwich(fit, 0)


def cov_fisher(fit) -> np.ndarray:
    r"""Model-based covariance of a weighted M-estimator with weights treated as known constants.

    .. math::

        V_F = J^{-1} \Big(\sum_i w_i^2 F_i\Big) J^{-1}, \qquad J = \sum_i w_i F_i, \qquad
        F_i = E_{u \sim \pi_{\hat\theta}(\cdot|x_i)}\left[-K_{\hat\theta}(x_i, u)\right].

    This is the sandwich with the meat replaced by its model expectation: if the weights are
    fixed or predictable (functions of the past and of :math:`x_i` only) and the policy model
    is the law of the actions, the :math:`s_i = w_i \psi_i` are martingale differences with
    :math:`E[s_i s_i^\top \mid \text{past}] = w_i^2 F_i`. With unit weights it is the inverse
    Fisher information, :math:`\sigma^2 (\Phi^\top\Phi)^{-1}` for a fixed-variance Gaussian
    policy (the OLS covariance). It is invariant to rescaling the weights; with nearly constant
    weights it is about :math:`J^{-1} \sum_i w_i^2 / \sum_i w_i`.

    Weights
    -------
    Not valid under reward weights in general. :math:`Q_i^\beta` depends on :math:`u_i` and on
    the future of the chain, so :math:`E[Q_i^2 \psi_i \psi_i^\top] \neq E[Q_i^2] F_i`, the
    :math:`s_i` are serially correlated, and at :math:`\bar\theta \neq \theta'` the policy model
    is not the law of the actions. It is close to the sandwich on the paper's LQG with c = 10
    only because the weights vary little there (see ``docs/inference.md``). The frequency-weight
    reading :math:`J^{-1}` (treating row i as :math:`w_i` independent observations; the
    curvature the marginal weighted likelihood (10) uses) is wrong by the scale of the weights
    and is not offered.
    """
    J = weighted_information(fit.model, fit.params, fit.X, fit.weights)
    I2 = weighted_information(fit.model, fit.params, fit.X, fit.weights**2)
    return sandwich(J, I2)


def _estimates_array(estimates) -> np.ndarray:
    try:
        if isinstance(estimates, np.ndarray):
            est = np.asarray(estimates, dtype=float)
        else:
            items = list(estimates)
            if items and hasattr(items[0], "params"):
                est = np.array([np.asarray(f.params, dtype=float) for f in items])
            else:
                est = np.asarray(items, dtype=float)
    except (TypeError, ValueError):
        raise ShapeError(
            "estimates must be a list of fit results of one model or a numeric (R, p) array of estimates "
            f"with the same p in every row; got a {type(estimates).__name__} that is not (ragged or not numeric)."
        ) from None
    if est.ndim != 2:
        raise ShapeError(
            f"estimates must be a list of fit results or an (R, p) array of estimates; got shape {est.shape}."
        )
    if est.shape[0] < 2:
        raise ParameterError(
            f"estimates must hold at least 2 independent replicates; got {est.shape[0]}. "
            "Fit the model on more independent sequences."
        )
    check_finite("estimates", est)
    return est


def cov_replicates(estimates, ddof: int = 1) -> np.ndarray:
    r"""Covariance of one estimate from independent replicate sequences.

    .. math::

        \hat V = \frac{1}{R - \text{ddof}} \sum_{r=1}^{R} (\hat\theta^{(r)} - \bar\theta)(\hat\theta^{(r)} - \bar\theta)^\top .

    Parameters
    ----------
    estimates : list of WeightedFitResult, or array_like (R, p)
        Fits of the same model on R independent sequences of the same length from the same
        behaviour policy.
    ddof : int
        1 (default) for the unbiased sample covariance.

    Returns
    -------
    ndarray, shape (p, p)
        Needs no model and no assumption about the weights: the reference the other
        estimators are validated against.
    """
    est = _estimates_array(estimates)
    check("ddof", ddof, Interval(0, est.shape[0] - 1, integer=True))
    return np.atleast_2d(np.cov(est, rowvar=False, ddof=ddof))


def replicate_sd(estimates) -> tuple[np.ndarray, np.ndarray]:
    r"""Monte Carlo standard deviation of each parameter and its standard error.

    The standard error of a sample sd is :math:`\sqrt{(m_4 - s^4)/(4 s^2 R)}` (delta method,
    :math:`m_4` the fourth central moment), which is :math:`s/\sqrt{2R}` for normal estimates.

    Returns
    -------
    sd, se : ndarray (p,)
        ``se`` is 0 for a parameter that does not vary across the replicates.
    """
    est = _estimates_array(estimates)
    R = est.shape[0]
    dev = est - est.mean(axis=0)
    s2 = (dev**2).sum(axis=0) / (R - 1)
    m4 = (dev**4).mean(axis=0)
    sd = np.sqrt(s2)
    # a parameter that is identical in every replicate has sd 0 and, by continuity, se 0 (not 0/0)
    num = np.maximum(m4 - s2**2, 0.0)
    se = np.sqrt(np.divide(num, 4.0 * s2 * R, out=np.zeros_like(num), where=s2 > 0))
    return sd, se


def covariance(fit, cov_type: str = "sandwich", maxlags=None) -> np.ndarray:
    """Dispatch on ``cov_type`` (one of :data:`COV_TYPES`); see the ``cov_*`` functions."""
    check("cov_type", cov_type, OneOf(COV_TYPES))
    if cov_type == "sandwich":
        return cov_sandwich(fit, maxlags)
    if maxlags is not None and not (cov_type == "hc0" and maxlags == 0):
        raise ParameterError(
            f"maxlags applies only to cov_type 'sandwich'; got maxlags={maxlags!r} with cov_type "
            f"{cov_type!r}. Drop maxlags or use cov_type='sandwich'."
        )
    if cov_type == "hc0":
        return cov_hc0(fit)
    return cov_fisher(fit)


def describe_cov(cov_type: str, maxlags, nobs: int) -> str:
    """One line naming a covariance estimator, e.g. for ``summary()``."""
    if cov_type == "sandwich":
        L = check_maxlags(maxlags, nobs)
        rule = " by the rule floor(4 (n/100)^(2/9))" if maxlags is None else ""
        return f"sandwich (Lemma 3; Bartlett kernel, maxlags={L}{rule})"
    if cov_type == "hc0":
        return "hc0 (Lemma 3 sandwich without lag terms)"
    return "fisher (model-based; not valid under reward weights)"
