r"""Minimum-variance estimating functions within a class with the same root (section 5.2).

The WLPS update solves :math:`G_n(\theta) = \sum_i s_i(\theta) = 0`, :math:`s_i = w_i \psi_\theta(x_i, u_i)`
(eq. 7). Any family of *control variates* :math:`c_i \in \mathbb{R}^q` with :math:`E[c_i] = 0`
that do not depend on :math:`\theta` gives the class

.. math::

    G_n^\Lambda(\theta) = \sum_i s_i(\theta) - \Lambda \sum_i c_i, \qquad \Lambda \in \mathbb{R}^{p \times q},

whose members all have the population root of eq. (7). Expanding at the plain root
:math:`\hat\theta` (:math:`\sum_i s_i(\hat\theta) = 0`) gives
:math:`\hat\theta_\Lambda = \hat\theta + A_n^{-1} \Lambda \sum_i c_i` (exact for a Gaussian policy
linear in features, whose estimating function is affine in :math:`\theta`), with the sandwich
of Lemma 3

.. math::

    \operatorname{Cov}(\hat\theta_\Lambda) \approx A_n^{-1} \big(\Omega_{ss} - \Lambda\Omega_{cs}
        - \Omega_{sc}\Lambda^\top + \Lambda \Omega_{cc} \Lambda^\top\big) A_n^{-\top},

:math:`\Omega` the long-run covariance of :math:`(s_i, c_i)`
(:func:`~wlps.estimation.covariance.long_run_variance`). It is minimised, in the positive
semi-definite order and for every bread :math:`A_n`, by the long-run regression coefficient

.. math::

    \Lambda^* = \Omega_{sc} \Omega_{cc}^{-1}, \qquad
    \operatorname{Cov}(\hat\theta_{\Lambda^*}) \approx A_n^{-1} \big(\Omega_{ss} - \Omega_{sc}\Omega_{cc}^{-1}\Omega_{cs}\big) A_n^{-\top}:

the estimating-function method's optimal member of the class, chosen by the variance of the
*parameter*, not of a moment.

**Baselines are control variates.** Under the behaviour policy :math:`\pi_{\theta'}`,
:math:`E[\psi_{\theta'}(x, u) \mid x] = 0`, so :math:`c_i = \psi_{\theta'}(x_i, u_i) \otimes F_i`
has mean zero for any features :math:`F_i` of the state and of the time left (not of
:math:`u_i` or the future): :func:`score_controls`. A baseline :math:`b(x, h) = F^\top \beta`
subtracted from the weights, as :class:`~wlps.search.weightings.Advantages` does with the
least-squares :math:`\beta` of ``Q`` on its value features, is the member
:math:`\Lambda = I_p \otimes \beta^\top` (:func:`baseline_coef`) at :math:`\theta = \theta'`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import ShapeError, check_finite
from . import covariance as _cov

__all__ = ["score_controls", "baseline_coef", "optimal_baseline", "ControlVariateFit", "control_variate_fit"]


def score_controls(model, params, X, U, F) -> np.ndarray:
    r"""Control variates :math:`c_i = \psi_{\theta'}(x_i, u_i) \otimes F_i`, shape (n, p q).

    ``params`` must be the behaviour parameters :math:`\theta'` that drew the actions, and
    ``F`` (n, q) functions of the states and of known quantities (e.g. the time left in the
    sequence), never of the actions or the future: then every column has mean zero. Column
    ``k q + j`` is ``psi_k F_j``.
    """
    psi = model.score(params, X, U)
    F = np.asarray(F, dtype=float)
    if F.ndim != 2 or F.shape[0] != psi.shape[0]:
        raise ShapeError(f"F must have shape ({psi.shape[0]}, q); got {F.shape}.")
    check_finite("F", F)
    return (psi[:, :, None] * F[:, None, :]).reshape(psi.shape[0], -1)


def baseline_coef(beta_coef, n_params: int) -> np.ndarray:
    r"""The :math:`\Lambda = I_p \otimes \beta^\top` (p, p q) of a baseline :math:`b = F^\top \beta`
    shared by every parameter, for the controls of :func:`score_controls`."""
    b = np.asarray(beta_coef, dtype=float).ravel()
    return np.kron(np.eye(n_params), b[None, :])


def optimal_baseline(fit, F, behaviour) -> np.ndarray:
    r"""The baseline :math:`b = F^\top \beta` of minimum estimated variance (§5.2, baselines only).

    Within the members :math:`\Lambda = I_p \otimes \beta^\top` (one baseline shared by every
    parameter, as :class:`~wlps.search.weightings.Advantages` subtracts), the HC0 sandwich
    of :math:`\hat\theta_\Lambda` has trace
    :math:`\sum_i \| A_n^{-1} (w_i \psi_{\hat\theta, i} - F_i^\top \beta\, \psi_{\theta', i}) \|^2`,
    a least-squares problem in :math:`\beta` (rows ``(i, k)``), solved by
    :func:`wlps.linalg.weighted_solve`. When :math:`\hat\theta \approx \theta'` it is the
    regression of :math:`w_i` on :math:`F_i` weighted by :math:`\|A_n^{-1}\psi_i\|^2`, against
    the unweighted regression of ``Advantages``.

    Parameters
    ----------
    fit : WeightedFitResult
    F : (n, q)
        Baseline features of the states and known quantities (not of the actions).
    behaviour : (p,)
        The parameters that drew the actions.

    Returns
    -------
    beta : (q,)
    """
    from ..linalg import weighted_solve

    F = np.asarray(F, dtype=float)
    n = fit.nobs
    if F.ndim != 2 or F.shape[0] != n:
        raise ShapeError(f"F must have shape ({n}, q); got {F.shape}.")
    check_finite("F", F)
    A = _cov.bread(fit)
    a = np.linalg.solve(A, _cov.weighted_scores(fit).T).T                    # (n, p)
    d = np.linalg.solve(A, fit.model.score(behaviour, fit.X, fit.U).T).T     # (n, p)
    D = (d[:, :, None] * F[:, None, :]).reshape(-1, F.shape[1])
    beta, ok, cond = weighted_solve(D, a.ravel(), np.ones(D.shape[0]))
    if not ok:
        from .._validation import RankDeficientError

        raise RankDeficientError(f"the baseline features are collinear (condition number {float(cond):.3g}); "
                                 "use fewer features.")
    return beta


@dataclass(frozen=True)
class ControlVariateFit:
    """The estimate of one member of the control-variate class and its sandwich covariance.

    Attributes
    ----------
    params : ndarray (p,)
        :math:`\\hat\\theta_\\Lambda = \\hat\\theta + A_n^{-1} \\Lambda \\sum_i c_i`.
    params_plain : ndarray (p,)
        The plain root :math:`\\hat\\theta` (``fit.params``).
    coef : ndarray (p, q)
        :math:`\\Lambda` (the optimal :math:`\\Lambda^*` unless one was given).
    cov : ndarray (p, p)
        Its sandwich covariance.
    cov_plain : ndarray (p, p)
        The sandwich of the plain root with the same bandwidth.
    maxlags : int
    """

    params: np.ndarray
    params_plain: np.ndarray
    coef: np.ndarray
    cov: np.ndarray
    cov_plain: np.ndarray
    maxlags: int
    omega: np.ndarray = field(repr=False)

    def cov_params(self) -> np.ndarray:
        return self.cov

    @property
    def bse(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))

    @property
    def variance_reduction(self) -> np.ndarray:
        """``diag(cov_plain - cov)``: the estimated reduction of each parameter's variance."""
        return np.diag(self.cov_plain) - np.diag(self.cov)


def control_variate_fit(fit, controls, coef=None, *, maxlags=0) -> ControlVariateFit:
    r"""§5.2: the minimum-variance member of the class :math:`G_n - \Lambda \sum_i c_i` (or a given one).

    Parameters
    ----------
    fit : WeightedFitResult
        The plain WLPS fit (eq. 7) on one sequence.
    controls : array_like (n, q)
        Mean-zero control variates, e.g. :func:`score_controls` at the behaviour parameters.
    coef : array_like (p, q) or None
        None: :math:`\Lambda^* = \Omega_{sc}\Omega_{cc}^{-1}` (least squares, so collinear
        controls are allowed); otherwise the member to evaluate (e.g. :func:`baseline_coef`).
    maxlags : int or None
        Bandwidth of the long-run covariance that chooses and reports :math:`\Lambda` (None: the
        rule of :func:`~wlps.estimation.covariance.default_maxlags`). The default 0 (the HC0
        meat) chose the better :math:`\Lambda` on the paper's LQG: over 200 replicate sequences
        of n = 200 at theta' = (0, -0.5) with the controls ``psi (x) (1, beta^h)``, the sd of
        theta_1 was 0.0036 at 0, 0.0098 at the rule's 4 and 0.024 at 20 (plain root: 0.050);
        larger bandwidths estimate :math:`\Omega_{cc}` worse (docs/model_based.md).

    Returns
    -------
    ControlVariateFit

    Weights
    -------
    The reward weights enter through :math:`s_i = w_i \psi_i`; the controls carry none. The
    sandwich makes no assumption about the weights, so :math:`\Lambda^*` is optimal under
    reward weights too (up to the estimation of :math:`\Omega`, which makes the reported
    covariance slightly optimistic for many controls on a short sequence).
    """
    C = np.asarray(controls, dtype=float)
    s = _cov.weighted_scores(fit)
    n, p = s.shape
    if C.ndim != 2 or C.shape[0] != n:
        raise ShapeError(f"controls must have shape ({n}, q); got {C.shape}.")
    check_finite("controls", C)
    L = _cov.check_maxlags(maxlags, n)
    omega = _cov.long_run_variance(np.concatenate([s, C], axis=1), L)
    Oss, Osc, Occ = omega[:p, :p], omega[:p, p:], omega[p:, p:]
    if coef is None:
        Lam = np.linalg.lstsq(Occ, Osc.T, rcond=None)[0].T  # Omega_sc Omega_cc^+, Occ symmetric
    else:
        Lam = np.asarray(coef, dtype=float)
        if Lam.shape != (p, C.shape[1]):
            raise ShapeError(f"coef must have shape ({p}, {C.shape[1]}); got {Lam.shape}.")
    meat = Oss - Lam @ Osc.T - Osc @ Lam.T + Lam @ Occ @ Lam.T
    A = _cov.bread(fit)
    cov = _cov.sandwich(A, 0.5 * (meat + meat.T))
    cov_plain = _cov.sandwich(A, Oss)
    step = np.linalg.solve(A, Lam @ C.sum(axis=0))
    return ControlVariateFit(params=np.asarray(fit.params) + step, params_plain=np.array(fit.params),
                             coef=Lam, cov=cov, cov_plain=cov_plain, maxlags=L, omega=omega)
