r"""Softmax (multinomial logistic) policies for Discrete actions.

.. math::

    \pi_\theta(a \mid x) = \frac{\exp(\theta_a^\top \phi(x))}{\sum_{b=0}^{K-1} \exp(\theta_b^\top \phi(x))},
    \qquad \theta_{\text{ref}} = 0 .

Fixing the reference action's coefficients at 0 makes the model identifiable: with a full-rank
weighted design and non-negative weights the weighted log-likelihood (eq. 6) is strictly
concave, and its maximum, the root of eq. 7, is found by weighted Newton steps (IRLS).

The model is a specification with the interface of
:class:`~wlps.policies.linear_gaussian.LinearGaussianPolicy` (``log_prob``, ``score``,
``hessian``, ``fisher``, ``fit_weighted``, ``sample``, ``bind``), so ``weighted_mle``, the sandwich
covariance, ``select_model`` and the searches use it unchanged. Actions are the integers
``0..K-1``; arrays of actions may hold them as floats (a :class:`~wlps.rollout.Batch` does).

Parameter layout (``n_params = n_features (K - 1)`` entries): the ``n_features`` coefficients of
the first non-reference action, then those of the next, ... in increasing action order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import (
    Interval,
    as_real,
    InvalidWeightsError,
    NonFiniteError,
    OneOf,
    ParameterError,
    RankDeficientError,
    ShapeError,
    check,
    check_finite,
)
from ..features.maps import FeatureMap, as_states
from ..linalg import MAX_COND
from .linear_gaussian import BoundPolicy

__all__ = ["SoftmaxPolicy", "BoundSoftmaxPolicy", "NotConvergedError", "log_softmax",
           "softmax_information"]

#: A direction in which the curvature at the fit is below this fraction of the curvature at
#: uniform probabilities is numerically flat: the maximum is at infinity there.
FLAT = 1e-8


class NotConvergedError(NonFiniteError):
    """The weighted likelihood has no finite maximiser (the features separate the actions, or an
    action has no positive weight), or Newton did not reach the tolerance.

    A :class:`~wlps.NonFiniteError`: a search stops with reason "diverged" and ``select_model``
    with ``on_error="skip"`` drops the candidate.
    """


def log_softmax(eta, axis: int = -1) -> np.ndarray:
    r""":math:`\eta_a - \log \sum_b \exp \eta_b` along ``axis`` (the last by default), without
    overflow (the maximum is subtracted first).

    The actions are put first in a contiguous copy, so that the maximum and the sum run
    across whole rows: along the short last axis of an (n, K) array numpy reduces row by row,
    ~4-5x slower at K = 2-4 (timeit on 3200 rows); the result is a view with ``axis`` back in
    place. Beyond 16 actions the reductions run in place along ``axis``.
    """
    e = np.asarray(eta, dtype=float)
    axis = range(e.ndim)[axis]                        # an IndexError for an axis e does not have
    if axis and e.shape[axis] > 16:  # a long axis reduces well in place (measured: equal at 33)
        z = e - np.max(e, axis=axis, keepdims=True)
        z -= np.log(np.sum(np.exp(z), axis=axis, keepdims=True))
        return z
    if axis:
        e = np.ascontiguousarray(np.moveaxis(e, axis, 0))  # a strided view reduces as slowly
    z = e - np.max(e, axis=0)
    z -= np.log(np.sum(np.exp(z), axis=0))
    return np.moveaxis(z, 0, axis) if axis else z


def softmax_information(P, Phi, w) -> np.ndarray:
    r"""Weighted information :math:`\sum_i w_i (\operatorname{diag} p_i - p_i p_i^\top) \otimes \phi_i \phi_i^\top`.

    Minus the summed Hessian of the log-likelihood (it does not depend on the action). ``P``
    (n, k): probabilities of the k free (non-reference) actions; ``Phi`` (n, f); ``w`` (n,).
    Returns (k f, k f) in the parameter layout (action-major).
    """
    return _information(np.asarray(P).T, np.ascontiguousarray(np.asarray(Phi).T), w)


def _information(PT, PhiT, w) -> np.ndarray:
    """:func:`softmax_information` from ``PT`` (k, n) and ``PhiT`` (f, n): each block is
    ``(PhiT * c) @ PhiT.T``, the weights ``c`` scaling contiguous rows (~1/3 less time than on
    the (n, f) layout at 3200 x 5)."""
    k, f = PT.shape[0], PhiT.shape[0]
    out = np.empty((k, f, k, f))
    for a in range(k):
        for b in range(a, k):
            c = w * ((PT[a] if a == b else 0.0) - PT[a] * PT[b])
            blk = (PhiT * c) @ PhiT.T
            out[a, :, b, :] = blk
            out[b, :, a, :] = blk.T
    return out.reshape(k * f, k * f)


def _scaled(M) -> tuple[np.ndarray, np.ndarray, bool]:
    """``M`` scaled to unit diagonal, ``M = D Ms D`` with ``D = diag(safe)``: ``(Ms, safe,
    positive)``; ``safe`` is ``sqrt|diag M|`` with 1 where that is 0, ``positive`` whether no
    diagonal entry is 0. (Array methods and a broadcast product, the outer product's numbers:
    at 5 x 5 numpy's function wrappers cost more than the arithmetic.)"""
    d = np.sqrt(np.abs(M.diagonal()))
    positive = bool((d > 0).all())
    safe = d if positive else np.where(d > 0, d, 1.0)
    return M / (safe[:, None] * safe), safe, positive


class _Newton:
    """The arrays of one weighted fit, fixed across its Newton steps, action-major: the logits
    of a step are one (K, n) array (one matmul), whose log-softmax, pick of the taken actions,
    and gradient run along whole rows, and the information is :func:`softmax_information`.

    ``loglik(theta)`` gives ``(L, logp)``; ``gradient`` and ``information`` take the free
    actions' ``probs(logp)``, so a step evaluates the logits once, and a rejected line-search
    point computes neither gradient nor information.
    """

    def __init__(self, model, Phi, a, v):
        n = a.size
        self.K, self.f, self.v, self.Phi = model.n_actions, Phi.shape[1], v, Phi
        self.PhiT = np.ascontiguousarray(Phi.T)               # (f, n)
        self.free = np.array(model.free_actions)
        self.pick = a * n + np.arange(n)                      # (a_i, i) in a raveled (K, n) array
        self.Yv = (a == self.free[:, None]) * v               # (k, n): v_i 1[a_i = b], b free

    def loglik(self, theta):
        eta = np.zeros((self.K, self.v.size))
        eta[self.free] = theta.reshape(-1, self.f) @ self.PhiT
        logp = log_softmax(eta, axis=0)                       # C-contiguous (K, n)
        return float(self.v @ logp.ravel().take(self.pick)), logp

    def probs(self, logp):
        """``p_ib`` of the free actions, (k, n)."""
        return np.exp(logp[self.free])

    def gradient(self, P):
        """``sum_i v_i (1[u_i = b] - p_ib) phi_i`` for each free action b, in the parameter layout."""
        return ((self.Yv - self.v * P) @ self.Phi).ravel()

    def information(self, P):
        return _information(P, self.PhiT, self.v)


@dataclass(frozen=True)
class SoftmaxPolicy:
    r"""Multinomial logistic policy :math:`\pi_\theta(a|x) \propto \exp(\theta_a^\top \phi(x))`.

    Parameters
    ----------
    features : FeatureMap
        ``phi``, e.g. ``Identity(d_x=4)`` for CartPole.
    n_actions : int >= 2
        K, the size of the Discrete action space.
    reference : int in [0, K-1]
        The action whose coefficients are fixed at 0.
    tol : float > 0
        Newton stops when half the Newton decrement, :math:`g^\top (-H)^{-1} g / 2` of the
        log-likelihood with weights divided by ``sum_i |w_i|``, is at most ``tol``: the weighted
        log-likelihood per unit weight is then within about ``tol`` of its maximum.
    max_iter : int >= 1
        Newton iterations before :class:`NotConvergedError`.
    """

    features: FeatureMap
    n_actions: int
    reference: int = 0
    tol: float = 1e-10
    max_iter: int = 100

    def __post_init__(self):
        if not isinstance(self.features, FeatureMap):
            raise ParameterError(
                f"features must be a wlps.features.FeatureMap such as Identity(d_x=4); got "
                f"{type(self.features).__name__}."
            )
        check("n_actions", self.n_actions, Interval(2, None, integer=True),
              "A softmax policy needs at least two actions.")
        check("reference", self.reference, Interval(0, self.n_actions - 1, integer=True))
        check("tol", self.tol, Interval(0.0, None, closed="neither"))
        check("max_iter", self.max_iter, Interval(1, None, integer=True))

    # ----------------------------------------------------------------- layout
    @property
    def n_features(self) -> int:
        return self.features.n_features

    @property
    def d_u(self) -> int:
        """Action columns: 1 (the action index)."""
        return 1

    @property
    def free_actions(self) -> tuple:
        """The actions with free coefficients, in parameter order (all but ``reference``)."""
        return tuple(a for a in range(self.n_actions) if a != self.reference)

    @property
    def n_params(self) -> int:
        """Number of free parameters m (the IC penalty counts these): ``n_features (K - 1)``."""
        return self.n_features * (self.n_actions - 1)

    def param_names(self) -> list[str]:
        return [f"a{a}:{nm}" for a in self.free_actions for nm in self.features.names()]

    def initial_params(self, coef=None) -> np.ndarray:
        """A parameter vector from coefficients (zeros, the uniform policy, by default)."""
        theta = np.zeros(self.n_params) if coef is None else as_real("coef", coef).ravel().copy()
        if theta.size != self.n_params:
            raise ShapeError(f"coef must have {self.n_params} entries (n_features x (n_actions - 1)); "
                             f"got {theta.size}.")
        return theta

    def split(self, params) -> np.ndarray:
        """``Theta`` (n_features, n_actions) from a parameter vector; the reference column is 0."""
        p = as_real("params", params)
        if p.shape != (self.n_params,):
            raise ShapeError(f"params must have shape ({self.n_params},); got {p.shape}.")
        Theta = np.zeros((self.n_features, self.n_actions))
        Theta[:, list(self.free_actions)] = p.reshape(self.n_actions - 1, self.n_features).T
        return Theta

    def _design(self, X) -> np.ndarray:
        return self.features.transform(as_states(X, getattr(self.features, "d_x", None)))

    def _actions(self, U, n) -> np.ndarray:
        """Integer actions (n,) from ``U`` (n,) or (n, 1), checked to lie in 0..K-1."""
        U = np.asarray(U)
        if U.ndim == 2 and U.shape[1] == 1:
            U = U[:, 0]
        if U.shape != (n,):
            raise ShapeError(f"U must have shape ({n},) or ({n}, 1) (one action index per state); "
                             f"got {np.shape(U)}.")
        with np.errstate(invalid="ignore"):
            a = U.astype(np.int64) if np.all(np.isfinite(U)) else np.full(n, -1)
        bad = (a != U) | (a < 0) | (a >= self.n_actions)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ParameterError(
                f"U must hold action indices 0..{self.n_actions - 1}; {int(bad.sum())} of {n} are not "
                f"(first at index {i}, value {U[i]!r}). Pass the Discrete actions as integers."
            )
        return a

    def _free(self, P) -> np.ndarray:
        return P[:, list(self.free_actions)]

    # ------------------------------------------------------------------ math
    def mean(self, params, X) -> np.ndarray:
        """Action probabilities ``pi_theta(a | x_i)``, shape (n, n_actions)."""
        return np.exp(log_softmax(self._design(X) @ self.split(params)))

    def log_prob(self, params, X, U) -> np.ndarray:
        """``ln pi_theta(u_i | x_i)`` per sample, shape (n,)."""
        Phi = self._design(X)
        a = self._actions(U, Phi.shape[0])
        return log_softmax(Phi @ self.split(params))[np.arange(a.size), a]

    def score(self, params, X, U) -> np.ndarray:
        r"""``psi_theta(x_i, u_i)``: :math:`(1[u_i = a] - \pi_\theta(a|x_i))\, \phi(x_i)` for each free
        action a, shape (n, n_params)."""
        Phi = self._design(X)
        n = Phi.shape[0]
        a = self._actions(U, n)
        R = -np.exp(log_softmax(Phi @ self.split(params)))
        R[np.arange(n), a] += 1.0
        return (self._free(R)[:, :, None] * Phi[:, None, :]).reshape(n, self.n_params)

    def hessian(self, params, X, U) -> np.ndarray:
        r"""``K_theta(x_i, u_i) = -(diag p_i - p_i p_i^T) (x) phi_i phi_i^T`` over the free actions,
        shape (n, p, p); it does not depend on ``u_i``."""
        Phi = self._design(X)
        n, f = Phi.shape
        self._actions(U, n)
        P = self._free(np.exp(log_softmax(Phi @ self.split(params))))
        A = -P[:, :, None] * P[:, None, :]
        k = P.shape[1]
        A[:, np.arange(k), np.arange(k)] += P
        outer = Phi[:, :, None] * Phi[:, None, :]  # exactly symmetric, and so is the product
        return -np.einsum("nab,nij->naibj", A, outer).reshape(n, self.n_params, self.n_params)

    def fisher(self, params, X, weights=None) -> np.ndarray:
        """Fisher information summed over the states, ``sum_i w_i E_u[-K_theta(x_i, u)]``, which is
        ``-sum_i w_i K_theta(x_i, .)`` here (the Hessian does not depend on u). ``weights`` None
        means unit weights."""
        Phi = self._design(X)
        n = Phi.shape[0]
        w = np.ones(n) if weights is None else as_real("weights", weights)
        if w.shape != (n,):
            raise ShapeError(f"weights must have one entry per row ({n},); got {w.shape}.")
        P = self._free(np.exp(log_softmax(Phi @ self.split(params))))
        return softmax_information(P, Phi, w)

    # ------------------------------------------------------------------ the M-step
    def _check_design(self, Phi, v) -> float:
        """Condition number of the column-scaled ``sqrt|w| Phi``; raises if rank deficient.

        From the eigenvalues of the column-scaled weighted Gram ``Phi' |W| Phi`` (5 x 5 at
        CartPole's features) while its condition number is below ``1e8``: the square root is
        then the design's to ~1e-8 relative (the eigenvalues' error is ~eps times the largest;
        at the bench's designs, cond 4-11, ~1e-14). Beyond, the singular values of the
        scaled design itself (an SVD of the (n, f) array, ~5x the time at 3200 x 5), which
        resolve conditions up to ``MAX_COND``.
        """
        PhiT = Phi.T
        G = (PhiT * np.abs(v)) @ Phi
        scale = np.sqrt(np.diag(G))
        if np.any(~(scale > 0)):
            j = int(np.flatnonzero(~(scale > 0))[0])
            raise RankDeficientError(
                f"the weighted design is rank deficient: feature {self.features.names()[j]!r} is zero "
                "on every row with non-zero weight. Use fewer features or more varied states."
            )
        ev = np.linalg.eigvalsh(G / np.outer(scale, scale))
        if ev[0] > 1e-8 * ev[-1]:
            return float(np.sqrt(ev[-1] / ev[0]))
        A = np.sqrt(np.abs(v))[:, None] * Phi
        sv = np.linalg.svd(A / np.linalg.norm(A, axis=0), compute_uv=False)
        cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
        if not cond < MAX_COND:
            raise RankDeficientError(
                f"the weighted design is rank deficient (condition number {cond:.3g} after column "
                "scaling). Use fewer features, more samples, or a state bound that keeps the "
                "features well scaled."
            )
        return cond

    def fit_weighted(self, X, U, weights, negative: str = "allow", start=None) -> tuple[np.ndarray, float]:
        r"""Weighted M-step: the root of ``sum_i w_i psi_theta(x_i, u_i) = 0`` (eq. 7) by Newton/IRLS.

        Each step solves :math:`I(\theta)\, d = g(\theta)` with the weighted information
        :math:`I = \sum_i w_i (\operatorname{diag} p_i - p_i p_i^\top) \otimes \phi_i \phi_i^\top`
        (Cholesky of its unit-diagonal scaling) and backtracks until the Armijo condition
        :math:`L(\theta + s d) \ge L(\theta) + 10^{-4} s\, g^\top d` holds; it starts at ``start``
        (default the uniform policy :math:`\theta = 0`) and stops when :math:`g^\top d / 2 \le` ``tol``, after that last
        full step (Newton's quadratic convergence then leaves the estimating equation at rounding
        level).

        Weights
        -------
        ``w_i >= 0``, e.g. ``Q_i^beta``. Only their ratios matter (the fit divides them by
        ``sum_i |w_i|``): scaling all weights gives the same parameters, integer weights the fit
        of repeated rows, a zero weight drops the row. With negative entries the weighted
        likelihood is not concave everywhere: ``negative="allow"`` accepts the Newton limit only if the information
        stays positive definite along the way (a strict local maximum), ``negative="solve"``
        takes any root of eq. 7 that Newton reaches on ``|g|^2``, even a saddle.

        A ``start`` inside the region where the weighted likelihood is concave (e.g. the current
        policy of a proximal step, :func:`~wlps.search.proximal.softmax_proximal_update`) keeps
        Newton there with signed weights; with non-negative weights the maximum is unique and
        the start only changes the path.

        Returns
        -------
        params : ndarray (n_params,)
        cond : float
            Condition number of the column-scaled weighted design ``sqrt|w| Phi``.

        Raises
        ------
        RankDeficientError
            The weighted design has rank < n_features.
        InvalidWeightsError
            Negative weights that leave the weighted likelihood without a maximum (or, with
            ``"solve"``, Newton at a singular point).
        NotConvergedError
            No finite maximum (separable actions, an action without positive weight) or no
            convergence within ``max_iter``.
        """
        check("negative", negative, OneOf(("allow", "solve")))
        Phi = self._design(X)
        n = Phi.shape[0]
        a = self._actions(U, n)
        w = as_real("weights", weights)
        if w.shape != (n,):
            raise ShapeError(f"weights must have one entry per row ({n},); got {w.shape}.")
        check_finite("weights", w)
        check_finite("phi(X)", Phi, "The features overflow; bound the states or rescale the features.")
        total = float(np.abs(w).sum())
        if not total > 0 or not w.sum() > 0:
            raise InvalidWeightsError("weights are all zero or sum to <= 0, so no sample carries "
                                      "information; raise reward_offset or choose a non-negative weighting.")
        v = w / total                                     # only the ratios matter
        cond = self._check_design(Phi, v)
        has_neg = bool(np.any(v < 0))
        mass = np.bincount(a, weights=np.maximum(v, 0.0), minlength=self.n_actions)
        if np.any(mass <= 0):
            k = int(np.flatnonzero(mass <= 0)[0])
            raise NotConvergedError(
                f"action {k} has no positive weight on the batch, so its probability has no finite "
                "maximum-likelihood estimate (it goes to 0). Collect more samples or raise the weights "
                "of the rows that take it."
            )
        mode = "solve" if (negative == "solve" and has_neg) else "allow"
        q = np.full((n, self.n_actions - 1), 1.0 / self.n_actions)
        I0 = softmax_information(q, Phi, np.abs(v))      # curvature at uniform probabilities
        theta = np.zeros(self.n_params) if start is None else self.initial_params(start)
        check_finite("start", theta)
        nt = _Newton(self, Phi, a, v)
        L, logp = nt.loglik(theta)
        P = nt.probs(logp)
        g, info = nt.gradient(P), nt.information(P)
        for _ in range(self.max_iter):
            d, dec = self._direction(g, info, mode, has_neg)
            if dec / 2.0 <= self.tol:
                # inside the quadratic region the full step squares the error: take it
                theta = theta + d
                info = nt.information(nt.probs(nt.loglik(theta)[1]))  # the curvature check's, at the fit
                break
            theta, L, g, info = self._line_search(theta, d, L, g, nt, mode)
        else:
            if has_neg:
                raise InvalidWeightsError(
                    f"Newton did not converge in {self.max_iter} iterations with negative weights: the "
                    "weighted likelihood keeps increasing, so it has no maximum; raise reward_offset or "
                    "choose a non-negative weighting."
                )
            raise NotConvergedError(
                f"Newton did not converge in {self.max_iter} iterations (half decrement {dec / 2:.3g} > "
                f"tol {self.tol:g}): the weighted likelihood may have no finite maximum (separable "
                "actions). Use fewer features or more samples, or raise max_iter."
            )
        self._check_curvature(info, I0, mode, has_neg)
        check_finite("params", theta, "The fit overflowed; bound the states or rescale the features.")
        return theta, cond

    def _direction(self, g, info, mode, has_neg):
        """Newton direction ``d = I^{-1} g`` and the decrement ``|g^T d|``: one Cholesky of the
        unit-diagonal scaling of ``I`` both checks it is positive definite and solves
        (``allow``); ``solve`` checks the condition number and solves by LU.

        The Cholesky is LAPACK's ``potrf``/``potrs``, called as ``scipy.linalg.cho_factor`` /
        ``cho_solve`` call them (the same numbers) without their wrappers' checks, which took
        ~3/4 of a step's solve at 5 x 5."""
        from scipy.linalg.lapack import dpotrf, dpotrs

        Ms, safe, positive = _scaled(info)
        gs = g / safe
        if mode == "allow":
            factor, fail = dpotrf(Ms, lower=1, clean=0) if positive else (None, 1)
            if fail or not np.isfinite(factor).all():
                if has_neg:
                    raise InvalidWeightsError(
                        "weights with negative entries make the weighted likelihood non-concave on the "
                        "way to its root (the weighted information is not positive definite), so it has "
                        "no maximum there; raise reward_offset or choose a non-negative weighting."
                    )
                raise NotConvergedError(
                    "the weighted information became singular during Newton: the features separate "
                    "the actions, so the weighted likelihood has no finite maximum. Use fewer "
                    "features or more samples."
                )
            ds, _ = dpotrs(factor, gs, lower=1)
        else:
            c = np.linalg.cond(Ms)
            if not c < MAX_COND:
                raise InvalidWeightsError(
                    f"the weighted information is singular (condition number {c:.3g}) on the way to a root "
                    "of eq. 7 with negative weights; raise reward_offset or choose a non-negative weighting."
                )
            ds = np.linalg.solve(Ms, gs)
        d = ds / safe
        return d, abs(float(g @ d))

    def _line_search(self, theta, d, L, g, nt, mode):
        """Backtracking: Armijo on the log-likelihood (``allow``) or on ``|g|^2`` (``solve``)."""
        slope = float(g @ d)
        gg = float(g @ g)
        s = 1.0
        for _ in range(60):
            t = theta + s * d
            with np.errstate(over="ignore", invalid="ignore"):
                Lt, logp = nt.loglik(t)
            if np.isfinite(Lt):
                if mode == "allow":
                    if Lt >= L + 1e-4 * s * slope:
                        P = nt.probs(logp)
                        return t, Lt, nt.gradient(P), nt.information(P)
                else:
                    P = nt.probs(logp)
                    gt = nt.gradient(P)
                    if float(gt @ gt) <= (1.0 - 1e-4 * s) * gg:
                        return t, Lt, gt, nt.information(P)
            s *= 0.5
        if mode == "solve":
            raise NotConvergedError(
                "Newton found no step that reduces |sum_i w_i psi_i|^2: eq. 7 may have no root with "
                "these negative weights; raise reward_offset or choose a non-negative weighting."
            )
        raise NotConvergedError(
            "the Newton line search found no ascent step (the weighted likelihood is flat or not "
            "finite along the Newton direction); rescale the features or use fewer of them."
        )

    def _check_curvature(self, info, I0, mode, has_neg):
        """At the fit, the curvature relative to that at uniform probabilities must not vanish in
        any direction: where it does, the likelihood is numerically flat and the maximum is at
        infinity (the features separate the actions)."""
        L0 = np.linalg.cholesky(I0)
        M = np.linalg.solve(L0, np.linalg.solve(L0, info).T)
        ev = np.linalg.eigvalsh(0.5 * (M + M.T))
        low = ev[0] if mode == "allow" else np.min(np.abs(ev))
        if not low > FLAT:
            if mode == "allow" and has_neg and ev[0] < 0:
                raise InvalidWeightsError(
                    "weights with negative entries leave the weighted likelihood without a maximum "
                    "at the root of eq. 7; raise reward_offset or choose a non-negative weighting."
                )
            raise NotConvergedError(
                f"the weighted likelihood is flat at the fit in some direction (relative curvature "
                f"{low:.2g}): its maximum is at infinity because the features separate the actions. "
                "Use fewer features or more samples."
            )

    # ------------------------------------------------------------------ acting
    def sample(self, params, X, rng: np.random.Generator) -> np.ndarray:
        """Draw actions ``u_i ~ pi_theta(.|x_i)``, integer array (n,), from the given generator
        (one uniform per state, inverted through the cumulative probabilities)."""
        P = self.mean(params, X)
        u = rng.random(P.shape[0])
        return np.sum(np.cumsum(P, axis=1)[:, :-1] < u[:, None], axis=1).astype(np.int64)

    def bind(self, params) -> "BoundSoftmaxPolicy":
        """A policy that acts with fixed parameters."""
        p = np.array(as_real("params", params))  # a copy: the bound policy owns it
        self.split(p)
        if not np.isfinite(p).all():  # nan scores would act on no number, silently (as Gaussian's)
            bad = np.flatnonzero(~np.isfinite(p))
            raise NonFiniteError(f"params must be finite; {bad.size} of {p.size} are nan or inf "
                                 f"(first at index {bad[0]}).")
        p.setflags(write=False)
        return BoundSoftmaxPolicy(self, p)


@dataclass(frozen=True)
class BoundSoftmaxPolicy(BoundPolicy):
    """A softmax model with parameter values: ``act(x, rng) -> int``, ``mean(X)`` (action
    probabilities), ``greedy(X)`` (the most probable actions), ``log_prob(X, U)``."""

    def act(self, x, rng: np.random.Generator) -> int:
        x = as_real("x", x).reshape(1, -1)
        return int(self.model.sample(self.params, x, rng)[0])

    def greedy(self, X) -> np.ndarray:
        """``argmax_a pi(a | x_i)``, integer array (n,)."""
        return np.argmax(self.model.mean(self.params, X), axis=1)
