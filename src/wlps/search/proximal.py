r"""The recommended WLPS configuration: a proximal weighted MLE on baseline-subtracted weights.

The literal algorithm (:class:`~wlps.search.wlps.WLPS` with ``Q^beta`` weights) barely moves
on the paper's LQG: its step is a natural-gradient step of size ~(1 - beta)/(mean reward)
(~1e-3), while the term ``c sum_i psi_i`` of its estimating function adds noise ~0.05 and a
bias ~-0.008 per iteration (``docs/learning.md``). :class:`ProximalWLPS` keeps the update a
weighted maximum-likelihood fit and changes three things:

1. **Baseline-subtracted weights** (:class:`~wlps.search.weightings.Advantages`): ``Q_i``
   minus a value ``V(x_i, h_i)`` fitted on the batch, which removes the noise term and the
   reward offset c, optionally smoothed with a GAE parameter ``lam``.
2. **A positive-definite metric**: signed weights make ``sum_i A_i ln pi`` unbounded, so the
   fit adds pseudo-samples at reference states ``x'_j`` with the *current* mean action
   ``mu_theta(x'_j)`` and a common weight ``C``. Because ``ln pi_theta'(mu_theta(x)|x)`` is,
   up to a constant, ``-KL(pi_theta(.|x) || pi_theta'(.|x))``, the maximised function is

   .. math::

       L(\theta') = \sum_i A_i \ln \pi_{\theta'}(u_i \mid x_i)
                    - C \sum_j \mathrm{KL}\big(\pi_\theta(\cdot \mid x'_j) \,\|\, \pi_{\theta'}(\cdot \mid x'_j)\big),

   a weighted log-likelihood on the augmented sample whose root solves the estimating
   equation :math:`\sum_i A_i \psi_{\theta'}(x_i, u_i) + C \sum_j \psi_{\theta'}(x'_j, \mu_\theta(x'_j)) = 0`.
   For a Gaussian policy it is :math:`\theta' = \theta + M^{-1} \sum_i A_i \phi_i (u_i - \theta^\top \phi_i)`
   with :math:`M = \sum_i A_i \phi_i\phi_i^\top + C \sum_j \phi'_j \phi'^\top_j`: a
   natural-gradient step whose size ``1/C`` is set by the rule ``C = kappa * sd(A)``
   (scale-free), raised when needed so that ``M`` stays positive definite. The reference
   states are those of the *previous* batch: a metric built from the current states is
   correlated with the current estimating function, which biases the fixed point (the same
   Hurwicz-type ratio bias as the literal algorithm's).
3. **Iterate averaging** (Polyak-Ruppert): the estimate is the mean of the iterates from
   iteration ``average_from * max_iter`` on; sampling always uses the last iterate. Under
   model selection a switch carries the average into the new model with the policy
   (:meth:`ProximalWLPS.continue_average`).

Inference: each update is a weighted MLE on the augmented sample (the maximum exists because
``M`` is positive definite), so it is an M-estimator with weights ``(A, C)``. That is not yet
Lemma 3. Lemma 3 is about the root of eq. (7), which is consistent for the fixed point
``theta_bar``. The root here is a step from the current ``theta``: its limit is
``theta + M^{-1} E[sum_i A_i psi_i]``, not ``theta_bar``. ``C`` and ``V`` are also fitted on
the data (``C`` through ``lambda_min`` of the current ``GA``, ``V`` on the same batch). And
:meth:`result` reports the average of many dependent iterates, not one root. So a sandwich
with weights ``(A, C)`` is at most the covariance of *one step* given ``theta``, the reference
states and ``C``. It is not a standard error of ``result().params``. The IC (eq. 12) is not
defined for the signed ``A``. It can be computed on the same batch for models fitted with
:class:`~wlps.search.wlps.DiscountedReturns` weights, but then it scores those fits, not this
update.
"""

from __future__ import annotations


import math

import numpy as np

from .._validation import (
    Interval,
    InvalidWeightsError,
    NonFiniteError,
    OneOf,
    ParameterError,
    RankDeficientError,
    check,
    check_finite,
    check_kwargs,
)
from ..features.maps import as_states, poly_features
from ..linalg import weighted_moments, weighted_solve
from .base import PolicySearch, SearchResult
from .baselines.protocol import IterateState
from .weightings import Advantages, ess_fraction

__all__ = ["ProximalWLPS", "proximal_weight", "proximal_direction", "proximal_update",
           "weight_scale", "averaging_start", "BatchedProximalWLPS", "RECOMMENDED",
           "softmax_proximal_update", "softmax_kl"]

#: The recommended settings (chosen on tuning trials 10000-10099, never on the bench's 0-99).
RECOMMENDED = {"lam": 0.9, "kappa": 3.5, "average_from": 0.1, "reference": "previous"}


def proximal_weight(GA, Gref, c0):
    r"""Weight ``C`` of the proximal pseudo-samples: ``max(c0, c0/2 - lambda_min(GA; Gref))``.

    ``lambda_min(GA; Gref)`` is the smallest generalised eigenvalue of the signed weighted
    Gram ``GA = sum_i A_i phi_i phi_i^T`` relative to the reference Gram ``Gref``, so that
    ``M = GA + C Gref`` has all generalised eigenvalues ``>= c0 / 2``: positive definite.
    Vectorised over leading axes: ``GA, Gref`` (..., f, f), ``c0`` (...,).
    """
    GA = np.asarray(GA, dtype=float)
    Gref = np.asarray(Gref, dtype=float)
    c0 = np.asarray(c0, dtype=float)
    L = np.linalg.cholesky(Gref)
    Li = np.linalg.inv(L)
    S = Li @ GA @ np.swapaxes(Li, -1, -2)
    lmin = np.linalg.eigvalsh(0.5 * (S + np.swapaxes(S, -1, -2)))[..., 0]
    return np.maximum(c0, 0.5 * c0 - lmin)


def proximal_direction(Phi, E, A, Gref, C):
    r"""The closed-form proximal step ``M^{-1} sum_i A_i phi_i e_i`` for one action.

    ``Phi`` (..., n, f) features, ``E`` (..., n) residuals ``u_i - theta^T phi_i``, ``A``
    (..., n) weights, ``Gref`` (..., f, f) and ``C`` (...,) as in :func:`proximal_weight`.
    :func:`proximal_update` gets the same step from the weighted MLE of the augmented sample;
    this closed form is its test oracle.
    """
    g = np.einsum("...n,...ni,...n->...i", A, Phi, E)
    GA = np.einsum("...n,...ni,...nj->...ij", A, Phi, Phi)
    M = GA + np.asarray(C)[..., None, None] * Gref
    return np.linalg.solve(M, g[..., None])[..., 0]


def proximal_update(Phi, U, A, Pref, mean_ref, scale, kappa):
    r"""One proximal WLPS step on arrays: the weighted MLE of the augmented sample.

    Maximises ``sum_i A_i ln pi(u_i|x_i) + w_ref sum_j ln pi(mu_theta(x'_j)|x'_j)`` (the module
    docstring's :math:`L(\theta')`) by :func:`wlps.linalg.weighted_solve`, with
    ``C = proximal_weight(GA, Gref, kappa * scale)`` and ``w_ref = C n / n_ref``.

    Parameters
    ----------
    Phi : (..., n, f) features of the batch; U : (..., n, d_u) its actions; A : (..., n) weights.
    Pref : (..., n_ref, f) features of the reference states; mean_ref : (..., n_ref, d_u) the
        current mean actions there.
    scale : (...,) the weights' scale (their sd); kappa : float, the proximal strength.

    Returns
    -------
    theta : (..., f, d_u) (NaN where not ok), ok : (...,), cond : (...,), C : (...,)
    """
    n, nref = Phi.shape[-2], Pref.shape[-2]
    GA, _ = weighted_moments(Phi, U, A)
    Gref, _ = weighted_moments(Pref, mean_ref, np.ones(Pref.shape[:-1]))
    C = proximal_weight(GA, (n / nref) * Gref, kappa * np.asarray(scale, dtype=float))
    w_ref = np.broadcast_to((C * n / nref)[..., None], Pref.shape[:-1])
    theta, ok, cond = weighted_solve(np.concatenate([Phi, Pref], axis=-2),
                                     np.concatenate([U, mean_ref], axis=-2),
                                     np.concatenate([A, w_ref], axis=-1), negative="allow")
    return theta, ok, cond, C


#: How many times :func:`softmax_proximal_update` raises C (x4 each) when Newton leaves the
#: region where the signed-weight objective is concave.
_RAISES = 4


def _kl_kappa(gap) -> float:
    """The proximal strength ``kappa`` in [1e-3, 1e6] of a KL-target step: the root of
    ``gap(ln kappa)`` (the step's KL minus the target, falling as ``kappa`` grows) by
    :func:`scipy.optimize.brentq`, or a bound when the target lies outside."""
    from scipy import optimize

    lo, hi = math.log(1e-3), math.log(1e6)
    if gap(hi) >= 0:
        return math.exp(hi)
    if gap(lo) <= 0:
        return math.exp(lo)
    return math.exp(optimize.brentq(gap, lo, hi, xtol=1e-3))


def softmax_proximal_update(model, params, X, U, A, Xref, scale, kappa, kl=None):
    r"""The proximal WLPS step for a softmax policy: the weighted MLE of the augmented sample.

    The Gaussian pseudo-sample ``(x'_j, mu_theta(x'_j))`` becomes, for discrete actions, one
    pseudo-row per action ``a`` at each reference state with weight ``w_ref pi_theta(a|x'_j)``:
    :math:`\sum_a \pi_\theta(a|x') \ln \pi_{\theta'}(a|x') = -\mathrm{KL}(\pi_\theta(\cdot|x') \|
    \pi_{\theta'}(\cdot|x')) - H(\pi_\theta(\cdot|x'))`, so the maximised function is the module
    docstring's :math:`L(\theta')`, solved by the model's weighted Newton/IRLS
    (:meth:`~wlps.policies.softmax.SoftmaxPolicy.fit_weighted`). The Hessian of ``ln pi`` does
    not depend on the action, so ``C = proximal_weight(GA, Gref, kappa * scale)`` on the
    information matrices at ``theta`` (``GA = sum_i A_i I(x_i)``, ``Gref = (n / n_ref) sum_j
    I(x'_j)``) makes :math:`L` strictly concave at ``theta``; ``w_ref = C n / n_ref``.

    If Newton leaves the region where :math:`L` is concave (signed weights), ``C`` is raised
    4-fold and the step redone, at most ``_RAISES`` times (a shorter step, closer to ``theta``).

    With a target ``kl > 0`` (nats) the strength is instead set per batch so that the step's
    mean :func:`softmax_kl` over the reference states equals ``kl``, as in
    :func:`gaussian_proximal_step`: a root in ``ln kappa`` by :func:`scipy.optimize.brentq` over
    ``kappa`` in [1e-3, 1e6] (``C = proximal_weight(GA, Gref, kappa * scale)``, so ``L`` stays
    concave at ``theta``; a ``kappa`` whose Newton path leaves the concave region counts as too
    large a step; a bound is taken when the target lies outside). Ours, not the paper's.

    Returns ``(theta' (n_params,), cond, C, kl_of_step)`` with the ``C`` used; raises a wlps
    error (the search stops with its reason) when even the largest ``C`` has no maximum.
    """
    Xa, Xr = as_states(X), as_states(Xref)
    n, nref, K = Xa.shape[0], Xr.shape[0], model.n_actions
    GA = model.fisher(params, Xa, weights=A)
    Gref = (n / nref) * model.fisher(params, Xr)
    P = model.mean(params, Xr)                                        # (n_ref, K)
    Xaug = np.concatenate([Xa, np.tile(Xr, (K, 1))])
    Uaug = np.concatenate([np.asarray(U, dtype=float).ravel(), np.repeat(np.arange(K), nref)])

    def weight(k):
        try:
            return float(proximal_weight(GA, Gref, k * float(scale)))
        except np.linalg.LinAlgError:
            raise RankDeficientError(
                "the reference states do not determine the softmax policy (their information is "
                "singular: saturated probabilities or collinear features); use fewer features.") from None

    def fit(C):  # Newton from theta, where L is strictly concave by the choice of C
        new, cond = model.fit_weighted(
            Xaug, Uaug, np.concatenate([np.asarray(A, dtype=float), (C * n / nref) * P.T.ravel()]),
            negative="allow", start=params)
        return new, cond, C, softmax_kl(P, model.mean(new, Xr))

    if kl is not None:
        def gap(log_k):
            try:
                return fit(weight(math.exp(log_k)))[3] - kl
            except (InvalidWeightsError, NonFiniteError):
                return 1e6  # the Newton path left the concave region: too large a step
        kappa = _kl_kappa(gap)
    C = weight(kappa)
    for attempt in range(_RAISES + 1):
        try:
            return fit(C)
        except (InvalidWeightsError, NonFiniteError):
            # L is concave at theta but not on the whole Newton path: a larger C keeps the
            # step closer to theta, where it is (at most _RAISES times, then the error stands)
            if attempt == _RAISES:
                raise
            C *= 4.0


def softmax_kl(P_old, P_new) -> float:
    r"""Mean over rows of :math:`\mathrm{KL}(p \,\|\, p') = \sum_a p_a \ln(p_a / p'_a)` of action
    probabilities ``P_old``, ``P_new`` (n, K) (:func:`scipy.special.rel_entr`: 0 where p_a = 0)."""
    from scipy.special import rel_entr

    return float(np.mean(np.sum(rel_entr(np.asarray(P_old, dtype=float), np.asarray(P_new, dtype=float)),
                                axis=1)))


def weight_scale(A) -> np.ndarray:
    """The scale of the weights along the last axis: their sd, or 1 where they are constant."""
    sd = np.std(A, axis=-1)
    return np.where(sd > 0, sd, 1.0)


def averaging_start(max_iter: int, average_from: float) -> int:
    """First averaged iterate: ``theta_k`` (after k updates) for ``k >= averaging_start``."""
    return min(max_iter, max(1, int(round(average_from * max_iter))))


def gaussian_kl(mean_old, var_old, mean_new, var_new) -> float:
    r"""Mean over rows of :math:`\mathrm{KL}(N(\mu, \mathrm{diag}\,s) \,\|\, N(\mu', \mathrm{diag}\,s'))`.

    ``mean_old``, ``mean_new`` (n, d_u); ``var_old``, ``var_new`` (d_u,).
    """
    r = np.asarray(var_old, dtype=float) / np.asarray(var_new, dtype=float)
    D = np.asarray(mean_old, dtype=float) - np.asarray(mean_new, dtype=float)
    return float(np.mean(np.sum(D**2 / (2.0 * np.asarray(var_new, dtype=float)), axis=1))
                 + 0.5 * np.sum(r - 1.0 - np.log(r)))


def proximal_variance(A, E, var, D, w_ref, floor) -> np.ndarray:
    r"""The variances that maximise :math:`L(\theta')` given the new means (learned variance).

    The pseudo-samples are taken in expectation, ``u ~ pi_theta(.|x'_j)``, so that their term is
    exactly ``-w_ref sum_j KL(pi_theta(.|x'_j) || pi_theta'(.|x'_j))`` up to a constant, also in
    the variances. For action k, with ``E`` (n, d_u) the residuals of the batch under the new
    means and ``D`` (n_ref, d_u) the moves of the mean at the reference states,

    .. math::

        s'_k = \frac{\sum_i A_i E_{ik}^2 + w_{ref} \sum_j (s_k + D_{jk}^2)}
                    {\sum_i A_i + w_{ref}\, n_{ref}},

    the weighted-MLE variance of the augmented sample (with non-negative ``A`` and
    ``w_ref = 0``: the paper's weighted variance). Floored at ``floor``, which is also the
    supremum when the numerator is not positive (the likelihood then grows as ``s' -> 0``).
    The denominator is positive whenever the features hold a constant (then
    ``M = GA + C Gref`` positive definite implies it); otherwise the variance is left as it is.
    """
    A = np.asarray(A, dtype=float)
    num = A @ (np.asarray(E, dtype=float) ** 2) + w_ref * np.sum(var + np.asarray(D, dtype=float) ** 2, axis=0)
    den = A.sum() + w_ref * np.shape(D)[0]
    if not den > 0:
        return np.asarray(var, dtype=float).copy()
    return np.maximum(np.where(num > 0, num / den, floor), floor)


def gaussian_proximal_step(model, params, Phi, U, A, Pref, scale, kappa, kl=None):
    r"""The proximal WLPS step of a Gaussian policy, with its variance if the model learns it.

    The means by :func:`proximal_update`, the variances by :func:`proximal_variance`. Where
    the reference states leave the metric singular (features collinear on the states the
    environment visits), the proximal term gains a ridge toward the current coefficients of
    1e-6 of its mean diagonal, so that directions the data do not determine stay put. With
    ``kl`` None the proximal weight is ``C = proximal_weight(GA, Gref, kappa * scale)``. With a
    target ``kl > 0`` (nats) the strength is instead set per batch so that the step's mean
    :func:`gaussian_kl` over the reference states equals ``kl``: a root in ``ln C`` by
    :func:`scipy.optimize.brentq` over ``C / scale`` in [1e-3, 1e6] (the KL falls as ``C``
    grows; a bound is taken when the target lies outside). This is the normalised step of
    natural policy gradient / TRPO (Kakade 2002; Schulman et al. 2015) on the weighted
    likelihood's pseudo-sample metric; ``kappa`` is then unused.

    Returns ``(new_params, cond, C, kl_of_step)``.
    """
    Theta0, var = model.split(params)
    mean_ref = Pref @ Theta0
    n, nref = Phi.shape[0], Pref.shape[0]
    floor = float(getattr(model, "variance_floor", 0.0))
    # the fallback of a singular metric: f pseudo-rows s e_j with the current "mean" s Theta0_j,
    # a ridge s^2 |theta' - theta|^2 in the proximal term (s^2 = 1e-6 of the mean diagonal)
    s = math.sqrt(1e-6 * max(float(np.mean(np.sum(Pref**2, axis=0))), 1e-300))
    Pr = np.concatenate([Pref, s * np.eye(Pref.shape[1])])
    Mr = np.concatenate([mean_ref, s * Theta0])

    def step(k):
        try:
            Theta, ok, cond, C = proximal_update(Phi, U, A, Pref, mean_ref, scale, k)
        except np.linalg.LinAlgError:  # a singular reference Gram: Cholesky in proximal_weight
            ok = False
        if not ok:  # collinear features on the states (cos^2 + sin^2 = 1 of Pendulum's poly:2)
            Theta, ok, cond, C = proximal_update(Phi, U, A, Pr, Mr, scale, k)
        if not ok:
            return None
        D = mean_ref - Pref @ Theta
        v = (proximal_variance(A, U - Phi @ Theta, var, D, float(C) * n / nref, floor)
             if model.learn_variance else var)
        return Theta, v, float(cond), float(C), gaussian_kl(mean_ref, var, Pref @ Theta, v)

    if kl is None:
        out = step(kappa)
    else:
        def gap(log_k):
            o = step(math.exp(log_k))
            return math.inf if o is None or not np.isfinite(o[4]) else o[4] - kl
        out = step(_kl_kappa(gap))
    if out is None:
        raise RankDeficientError(
            "the proximal fit has no solution (the weighted design is singular); use fewer "
            "features or more samples.")
    Theta, v, cond, C, step_kl = out
    new = Theta.T.ravel()
    return (np.concatenate([new, v]) if model.learn_variance else new), cond, C, step_kl


class ProximalWLPS(PolicySearch):
    """Recommended WLPS: proximal weighted MLE on baseline-subtracted weights, with averaging.

    Optimizes the discounted reward of Algorithm 1 (the same fixed point, the Riccati gain on
    the paper's LQG, when ``lam = 1``); see the module docstring for the update. References:
    Ueno et al. (NIPS 2012) for the weighted-likelihood update; Schulman et al. (ICLR 2016)
    for the GAE weights; Polyak & Juditsky (1992) for the averaging.

    Parameters
    ----------
    model : LinearGaussianPolicy or SoftmaxPolicy
        A Gaussian model, with a fixed or a learned diagonal variance (``learn_variance=True``:
        the pseudo-samples are then taken in expectation under the current policy, so that
        their term is the KL in the variances too, :func:`proximal_variance`), or a softmax
        model of discrete actions (:func:`softmax_proximal_update`).
    start : array_like
        Initial parameters.
    weighting : callable(batch) -> weights, optional
        Default ``Advantages(beta, lam)``. Any weighting works; signed ones need this metric.
    beta : float in [0, 1)
        Discount of the default weighting (paper: 0.99).
    lam : float in [0, 1]
        GAE parameter of the default weighting (1: ``Q - V`` exactly).
    kappa : float > 0
        Proximal strength in units of the weights' sd: ``C = kappa * sd(A)`` (of the previous
        batch's weights with ``reference="previous"``). The step is about ``1 / kappa`` of a
        natural-gradient step on the advantage scale.
    reference : {"previous", "current"}
        States of the pseudo-samples: the previous batch (default; independent of the current
        noise) or the current one.
    average_from : float in [0, 1]
        Average the iterates from iteration ``average_from * max_iter`` on; 1 keeps only the last.
    kl : float > 0 or None
        Set the proximal strength per batch so that the step moves the policy by this mean KL
        (nats) over the reference states (Gaussian: :func:`gaussian_proximal_step`; softmax:
        :func:`softmax_proximal_update`; a trust-region step) instead of by the ``kappa`` rule.
        Ours, not the paper's; it is what the Gymnasium tasks of ``docs/gymnasium.md`` train
        with (``kappa`` is then unused).
    kl_end : float > 0 or None
        With ``kl``: the KL target of the run's last update; the target of update ``k`` (0 to
        ``max_iter - 1``) is ``kl (kl_end / kl)^(k / (max_iter - 1))``, a geometric decrease (a
        decreasing step size, so that the last iterate settles instead of moving by ``kl`` to
        the end). None: ``kl`` throughout. Across a model switch the schedule is the run's
        (:meth:`continue_average`).
    max_iter, tol : see :class:`~wlps.search.base.PolicySearch`.

    Attributes
    ----------
    averaged_params : ndarray
        The running Polyak-Ruppert average (the current iterate before averaging starts);
        :meth:`result` reports it as ``params``.
    n_averaged : int
        How many iterates it holds.
    """

    def __init__(self, model, start, *, weighting=None, beta: float = 0.99,
                 lam: float = RECOMMENDED["lam"], kappa: float = RECOMMENDED["kappa"],
                 reference: str = RECOMMENDED["reference"],
                 average_from: float = RECOMMENDED["average_from"], kl: float | None = None,
                 kl_end: float | None = None, max_iter: int = 200, tol: float = 0.0, **kwargs):
        check_kwargs("ProximalWLPS", kwargs, [])
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        check("kappa", kappa, Interval(0.0, None, closed="neither"), "Use e.g. 7.")
        if kl is not None:
            check("kl", kl, Interval(0.0, None, closed="neither"), "Use e.g. 0.01 nats, or None for kappa.")
        self._kl = None if kl is None else float(kl)
        if kl_end is not None:
            if kl is None:
                raise ParameterError("kl_end needs a kl target to decrease from; pass kl too, or kl_end=None.")
            check("kl_end", kl_end, Interval(0.0, None, closed="neither"), "Use e.g. kl / 10, or None.")
        self.kl_end = None if kl_end is None else float(kl_end)
        self._done = 0  # updates of the run before this learner (a model switch)
        check("reference", reference, OneOf(("previous", "current")))
        check("average_from", average_from, Interval(0.0, 1.0), "Use 1 for no averaging.")
        self.weighting = weighting if weighting is not None else Advantages(beta, lam)
        self.kappa = float(kappa)
        self.reference = reference
        self.average_from = float(average_from)
        self._avg_start = averaging_start(max_iter, self.average_from)
        self._ref_X = None
        self._ref_scale = None
        self._avg_sum = np.zeros_like(self._params)
        self._avg_count = 0

    def update(self, params, batch):
        X = as_states(batch.X)
        A = np.asarray(self.weighting(batch), dtype=float)
        if A.shape != (batch.n,):
            raise ParameterError(f"the weighting must return {batch.n} weights; got shape {A.shape}.")
        check_finite("weights", A)
        use_prev = self.reference == "previous" and self._ref_X is not None
        Xref = self._ref_X if use_prev else X
        if hasattr(self.model, "n_actions"):  # a softmax policy: soft-label pseudo-samples
            new, cond, C, step_kl = softmax_proximal_update(
                self.model, params, X, batch.U, A, Xref,
                self._ref_scale if use_prev else weight_scale(A), self.kappa, self.kl)
            new, stats = self._accepted(X, A, new, cond, C)
            return new, {**stats, "step_kl": step_kl}
        new, cond, C, step_kl = gaussian_proximal_step(
            self.model, params, self.model.features.transform(X),
            np.asarray(batch.U, dtype=float).reshape(batch.n, -1), A, self.model.features.transform(Xref),
            self._ref_scale if use_prev else weight_scale(A), self.kappa, self.kl)
        new, stats = self._accepted(X, A, new, cond, C)
        return new, {**stats, "step_kl": step_kl}

    def _accepted(self, X, A, new, cond, C):
        """Book-keeping of an update: the next reference states, the average, the stats."""
        self._ref_X = X.copy()
        self._ref_scale = weight_scale(A)
        # a non-finite step stops the search in tell(); it must not poison the reported average
        if len(self._history) + 1 >= self._avg_start and np.all(np.isfinite(new)):
            self._avg_sum = self._avg_sum + new
            self._avg_count += 1
        return new, {
            "q_mean": float(A.mean()), "q_min": float(A.min()), "n_negative": int((A < 0).sum()),
            "n_eff": float(ess_fraction(A) * A.size) if A.sum() != 0 else float("nan"),
            "proximal_weight": float(C), "cond": float(cond),
        }

    @property
    def averaged_params(self) -> np.ndarray:
        if self._avg_count == 0:
            return self._params.copy()
        return self._avg_sum / self._avg_count

    @property
    def kl(self) -> float | None:
        """The KL target of the next update (None: the ``kappa`` rule); see ``kl_end``."""
        if self._kl is None or self.kl_end is None:
            return self._kl
        k, last = self._done + len(self._history), self._done + self.max_iter - 1
        return self._kl * (self.kl_end / self._kl) ** (min(k, last) / max(last, 1))

    @property
    def n_averaged(self) -> int:
        return self._avg_count

    def continue_average(self, average, count: int, done: int) -> None:
        """Continue the iterate average of the learner this one replaces, ``done`` iterations in.

        :class:`~wlps.search.selecting.SelectingWLPS` calls it when the selection changes model:
        ``average`` is the previous learner's :attr:`averaged_params` carried into this model
        (by :func:`~wlps.search.selecting.transfer_params`, linear in the parameters: the
        average of the carried iterates) and ``count`` its :attr:`n_averaged`. The averaging
        window stays that of the whole run: the iterates from ``averaging_start(done +
        max_iter, average_from)`` on, counted from the run's start (this learner's
        ``max_iter`` is what remains of the run's), and so does the ``kl_end`` schedule.
        """
        check("count", count, Interval(0, None, integer=True))
        check("done", done, Interval(0, None, integer=True))
        average = np.asarray(average, dtype=float)
        if average.shape != self._params.shape:
            raise ParameterError(f"average must have this model's {self._params.size} parameters; "
                                 f"got shape {average.shape}.")
        self._avg_start = averaging_start(done + self.max_iter, self.average_from) - done
        self._done = int(done)
        self._avg_sum = count * average
        self._avg_count = int(count)

    def result(self) -> SearchResult:
        r = super().result()
        return SearchResult(self.averaged_params, r.history, r.stop_reason, r.n_iter)


class BatchedProximalWLPS(IterateState):
    """:class:`ProximalWLPS` on ``B`` independent trials at once (order-k LQG, one action).

    The batched path of the benchmarks (see :func:`wlps.experiments.bench_learning.run_batched`),
    on the batched-method protocol (:class:`~wlps.search.baselines.protocol.BatchedMethod`):
    the same weights (:meth:`Advantages.from_arrays`) and the same step
    (:func:`proximal_update`) as the per-trial search.
    """

    failure = "ill_conditioned"

    episodes = 1
    action_noise = True

    def __init__(self, start, *, n_iter: int, variance: float = 0.5, beta: float = 0.99,
                 lam: float = RECOMMENDED["lam"], kappa: float = RECOMMENDED["kappa"],
                 reference: str = RECOMMENDED["reference"],
                 average_from: float = RECOMMENDED["average_from"], weighting=None):
        self._init_state(start)
        self.weighting = weighting if weighting is not None else Advantages(beta, lam)
        self.kappa, self.reference = float(kappa), reference
        self.avg_start = averaging_start(n_iter, average_from)
        self.t = 0
        self._ref_Phi = None
        self._ref_scale = None
        self._avg_sum = np.zeros_like(self.theta)
        self._avg_count = 0

    def propose(self):
        return self.theta[:, None, :]

    def update(self, X, U, R, alive, *, terminated=None, truncated=None):
        Phi = poly_features(X, self.theta.shape[1] - 1)
        A = self.weighting.from_arrays(X[..., None], R, terminated, truncated)
        use_prev = self.reference == "previous" and self._ref_Phi is not None
        Pref = self._ref_Phi if use_prev else Phi
        mean_ref = (Pref @ self.theta[:, :, None])
        new, ok, _, _ = proximal_update(Phi, U[..., None], A, Pref, mean_ref,
                                        self._ref_scale if use_prev else weight_scale(A), self.kappa)
        ok = self._accept(new[..., 0], alive, valid=ok)
        self._ref_Phi, self._ref_scale = Phi, weight_scale(A)
        self.t += 1
        if self.t >= self.avg_start:
            self._avg_sum = self._avg_sum + self.theta
            self._avg_count += 1
        return ok

    def estimate(self):
        return self.theta.copy() if self._avg_count == 0 else self._avg_sum / self._avg_count
