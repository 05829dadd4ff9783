"""Maximum weighted log-likelihood estimation: the WLPS M-step (eq. 6-7)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import (
    Interval,
    InvalidWeightsError,
    NonFiniteError,
    OneOf,
    RankDeficientError,
    check,
    ParameterError,
    ShapeError,
    as_real,
    check_finite,
)
from ..features.maps import as_states
from . import covariance as _cov

__all__ = ["weighted_mle", "WeightedFitResult", "check_weights"]

WEIGHT_FIX = "raise reward_offset so that every reward is positive, or choose a non-negative weighting"


def check_weights(weights, n: int | None = None, name: str = "weights", allow_negative: bool = False) -> np.ndarray:
    """Validate reward weights for a weighted likelihood and return them as a float array.

    The weighted-likelihood maximisation is defined only for finite, non-negative weights that
    are not all zero. Errors say how many entries are bad, where the first one is, and the fix.
    """
    w = as_real(name, weights)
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
    peak = float(np.max(np.abs(w))) if w.size else 0.0
    if not (w > 0).any() or not (w / peak).sum() > 0:  # scaled: a sum of 1e308s is not inf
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
    cov_type : {"sandwich", "hc0", "fisher"}
        Default covariance estimator of ``bse``, ``cov_params()``, ``conf_int()`` and
        ``summary()`` (see :mod:`wlps.estimation.covariance`).
    maxlags : int or None
        Default bandwidth of the sandwich; None is the rule ``floor(4 (n/100)^(2/9))``.

    Weights
    -------
    ``w_i`` are the reward weights ``Q_i^beta`` (or a transformation of them). They are not
    frequency weights: ``llf`` scales with them, and so does any criterion built on it. The
    sandwich standard errors are valid under them and invariant to rescaling them; the
    model-based ``"fisher"`` ones assume fixed, predictable weights and a correct policy model,
    which reward weights are not (``docs/inference.md``).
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
    cov_type: str = "sandwich"
    maxlags: int | None = None

    def estimating_function(self, params=None) -> np.ndarray:
        """``G_n(theta) = sum_i w_i psi_theta(x_i, u_i)`` (eq. 7); ~0 at ``params``."""
        p = self.params if params is None else params
        return self.weights @ self.model.score(p, self.X, self.U)

    # ------------------------------------------------------------------ inference
    def _cov_choice(self, cov_type, maxlags):
        """The (cov_type, maxlags) to use: the result's defaults fill in what is None.

        The stored ``maxlags`` belongs to the stored ``cov_type``; it is inherited only when the
        requested ``cov_type`` is that one (another ``cov_type`` may not take a bandwidth).
        """
        ct = self.cov_type if cov_type is None else cov_type
        if maxlags is None and ct == self.cov_type:
            maxlags = self.maxlags
        return ct, maxlags

    def _wald(self, se: np.ndarray, alpha: float) -> np.ndarray:
        """``params -/+ z_{1-alpha/2} se``, shape (n_params, 2)."""
        from scipy.stats import norm

        z = float(norm.ppf(1.0 - alpha / 2.0))
        p = np.asarray(self.params)
        return np.column_stack([p - z * se, p + z * se])

    def cov_params(self, cov_type: str | None = None, maxlags=None) -> np.ndarray:
        """Covariance matrix of ``params`` (Lemma 3), shape (n_params, n_params).

        Parameters
        ----------
        cov_type : {"sandwich", "hc0", "fisher"} or None
            None uses the result's ``cov_type`` (``"sandwich"`` unless set at fit time).
            ``"sandwich"``: Lemma 3 with a Bartlett long-run variance of the weighted scores;
            ``"hc0"``: the same without lag terms; ``"fisher"``: model-based, valid only for
            fixed predictable weights and a correct model (not for reward weights).
        maxlags : int in [0, nobs-1] or None
            Bandwidth of the sandwich; None uses the result's ``maxlags`` when ``cov_type`` is the
            result's own (or None), and otherwise, or if that is None too, the rule
            ``floor(4 (n/100)^(2/9))``.

        Raises
        ------
        ParameterError
            Unknown ``cov_type`` (with a suggestion) or ``maxlags`` outside [0, nobs-1].
        SingularBreadError
            The bread ``sum_i w_i K_i`` is numerically singular.

        Weights
        -------
        The sandwich is invariant to rescaling the weights and valid for reward weights.
        """
        ct, L = self._cov_choice(cov_type, maxlags)
        return _cov.covariance(self, ct, L)

    @property
    def bse(self) -> np.ndarray:
        """Standard errors of ``params`` from the result's default ``cov_type``."""
        return np.sqrt(np.diag(self.cov_params()))

    def conf_int(self, alpha: float = 0.05, cov_type: str | None = None, maxlags=None) -> np.ndarray:
        """Normal (Wald) confidence intervals ``params -/+ z_{1-alpha/2} bse``, shape (n_params, 2).

        Parameters
        ----------
        alpha : float in (0, 1)
            1 - coverage; 0.05 gives 95 % intervals (z = 1.95996).
        cov_type, maxlags
            As in :meth:`cov_params`.

        Weights
        -------
        The interval covers the limit theta_bar of Lemma 2 (the population WLPS update from the
        behaviour policy), not the optimal policy.
        """
        check("alpha", alpha, Interval(0.0, 1.0, closed="neither"),
              "Use e.g. 0.05 for 95 % intervals.")
        return self._wald(np.sqrt(np.diag(self.cov_params(cov_type, maxlags))), alpha)

    def summary(self, alpha: float = 0.05) -> str:
        """A text table: the covariance used, then params, bse, z, P>|z| and the interval per parameter."""
        from scipy.stats import norm

        check("alpha", alpha, Interval(0.0, 1.0, closed="neither"),
              "Use e.g. 0.05 for 95 % intervals.")
        cov = self.cov_params()
        se = np.sqrt(np.diag(cov))
        p = np.asarray(self.params)
        with np.errstate(divide="ignore", invalid="ignore"):
            zval = p / se
        pval = 2.0 * norm.sf(np.abs(zval))
        ci = self._wald(se, alpha)
        names = list(self.model.param_names()) if hasattr(self.model, "param_names") else [
            f"theta{j}" for j in range(p.size)]
        lo, hi = f"[{alpha / 2:.3g}", f"{1 - alpha / 2:.3g}]"
        width = max(10, max(len(nm) for nm in names) + 2)
        rule = "=" * (width + 66)
        thin = "-" * (width + 66)
        head = (f"{'':<{width}}{'coef':>11}{'std err':>11}{'z':>9}{'P>|z|':>9}{lo:>13}{hi:>13}")
        rows = [
            f"{nm:<{width}}{p[j]:>11.5g}{se[j]:>11.4g}{zval[j]:>9.3f}{pval[j]:>9.3f}"
            f"{ci[j, 0]:>13.5g}{ci[j, 1]:>13.5g}"
            for j, nm in enumerate(names)
        ]
        model = type(self.model).__name__
        feats = getattr(self.model, "features", None)
        if feats is not None:
            model += f"({feats!r})"
        lines = [
            "Weighted likelihood fit (WLPS, eq. 7)".center(width + 66),
            rule,
            f"Model:        {model}",
            f"Covariance:   {_cov.describe_cov(self.cov_type, self.maxlags, self.nobs)}",
            f"nobs:         {self.nobs:<16d}n_eff:       {self.n_eff:<14.6g}n_params: {self.n_params}",
            f"llf:          {self.llf:<16.6g}weight_sum:  {self.weight_sum:<14.6g}cond:     {self.cond:.4g}",
            thin,
            head,
            thin,
            *rows,
            rule,
            "Weights are reward weights, not frequency weights: llf scales with them; the intervals",
            "cover the population update theta_bar of Lemma 2 (docs/inference.md).",
        ]
        return "\n".join(lines)


def _kish(w: np.ndarray) -> float:
    """Kish effective sample size ``(sum w)^2 / sum w^2``, computed scale-free (no overflow)."""
    v = w / np.max(np.abs(w))
    return float(v.sum() ** 2 / (v @ v))


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def weighted_mle(model, X, U, weights, *, negative_weights: str = "raise", cov_type: str = "sandwich",
                 maxlags=None, start=None) -> WeightedFitResult:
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
    negative_weights : {"raise", "allow", "solve"}
        The paper assumes positive rewards, so its weights are positive. "allow" solves eq. 7
        with some negative weights as long as the weighted log-likelihood stays strictly
        concave (positive definite weighted Gram), and raises otherwise; "solve" takes the root
        of eq. 7 whenever it exists, even at a saddle of the weighted likelihood.
    cov_type : {"sandwich", "hc0", "fisher"}
        Default covariance of the result's ``bse``, ``conf_int`` and ``summary``
        (:mod:`wlps.estimation.covariance`). Only stored; nothing is computed at fit time.
    maxlags : int in [0, n-1] or None
        Default sandwich bandwidth; None is the rule ``floor(4 (n/100)^(2/9))``.
    start : array_like (n_params,) or None
        Where an iterative fit starts (``model.fit_weighted(..., start=)``, e.g. the Newton of
        :class:`~wlps.policies.softmax.SoftmaxPolicy`); None: the model's own start. With
        non-negative weights the maximum is unique and the start changes only the path.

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
    Xa = as_states(as_real("X", X))
    n = Xa.shape[0]
    check_finite("X", Xa)
    Ua = as_real("U", U)
    if Ua.shape[0:1] != (n,):
        raise ShapeError(f"U must have one row per state ({n}); got shape {Ua.shape}.")
    check_finite("U", Ua)
    check("negative_weights", negative_weights, OneOf(("raise", "allow", "solve")))
    check("cov_type", cov_type, OneOf(_cov.COV_TYPES))
    if maxlags is not None:
        _cov.check_maxlags(maxlags, n)
        if cov_type != "sandwich" and not (cov_type == "hc0" and maxlags == 0):
            raise ParameterError(
                f"maxlags applies only to cov_type 'sandwich'; got maxlags={maxlags!r} with cov_type "
                f"{cov_type!r}. Drop maxlags or use cov_type='sandwich'."
            )
        maxlags = int(maxlags)
    w = check_weights(weights, n, allow_negative=negative_weights != "raise")
    m = model.n_params
    n_pos = int((w != 0).sum())
    need = model.n_features + int(getattr(model, "learn_variance", False))
    if n_pos < need:
        raise RankDeficientError(
            f"n must be at least the number of parameters per action ({need}); got {n_pos} samples "
            "with non-zero weight. Collect more samples or use a smaller model."
        )
    # only the ratios of the weights matter for params: fit on w / 4^e ~ w / max|w|, so weights
    # near the float limit (1e306 and up once squared sums are formed) are not misread as a rank-0
    # design. An even power of two changes no rounding (sqrt(w) scales by exactly 2^e): the fit
    # is bit for bit the one on w whenever that one does not overflow.
    peak = float(np.max(np.abs(w)))
    e = int(np.frexp(peak)[1]) // 2 * 2
    v = np.ldexp(w, -e)
    kw = {} if start is None else {"start": start}
    params, cond = (model.fit_weighted(Xa, Ua, v, **kw) if negative_weights == "raise" else
                    model.fit_weighted(Xa, Ua, v, negative=negative_weights, **kw))
    check_finite("params", params, "The fit overflowed; bound the states or rescale the features.")
    with np.errstate(over="ignore", invalid="ignore"):
        llf = float(np.ldexp(v @ model.log_prob(params, Xa, Ua), e))
        wsum = float(np.ldexp(v.sum(), e))
    if not np.isfinite(wsum) or not np.isfinite(llf):
        what = "sum of the weights" if not np.isfinite(wsum) else "weighted log-likelihood"
        raise NonFiniteError(
            f"the {what} exceeds the float range (weights up to {peak:.3g}, or residuals too "
            "large); only the ratios of the weights matter for the parameters, so divide the "
            "weights by their maximum, or bound the states."
        )
    return WeightedFitResult(
        model=model,
        params=_readonly(params),
        llf=llf,
        nobs=n,
        n_params=m,
        n_eff=_kish(w),
        cond=cond,
        weight_sum=wsum,
        X=_readonly(Xa),
        U=_readonly(Ua),
        weights=_readonly(w),
        cov_type=cov_type,
        maxlags=maxlags,
    )
