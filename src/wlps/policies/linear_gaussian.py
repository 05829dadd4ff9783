"""Gaussian policies linear in features: ``u ~ N(Theta^T phi(x), diag(sigma^2))``.

The model is a specification; parameters are plain vectors passed to every method, so all
candidate models can score one batch without copying objects. ``model.bind(params)`` gives
an object that acts.

Parameter layout (``n_params`` entries): the ``n_features`` coefficients of action 0, then
those of action 1, ...; with ``learn_variance=True`` the ``d_u`` variances follow.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import (
    Interval,
    as_real,
    InvalidWeightsError,
    NonFiniteError,
    ParameterError,
    RankDeficientError,
    ShapeError,
    check,
)
from ..linalg import MAX_COND, weighted_solve
from ..features.maps import FeatureMap, as_states

__all__ = ["LinearGaussianPolicy", "BoundPolicy", "gaussian_log_prob"]

_LOG_2PI = float(np.log(2.0 * np.pi))


def check_variance_start(variance, floor, name: str = "variance", floor_name: str = "variance_floor",
                         prefix: str = "") -> None:
    """A ParameterError, naming both, if a learned variance would start below its floor (the
    first fit would lift it there silently); ``prefix`` goes before the name (e.g. "option ")."""
    if not variance >= floor:
        raise ParameterError(f"{prefix}{name}: the start of a learned variance must be at least its floor "
                             f"{floor_name} = {floor:g}; got {variance:g}. Raise {name} or lower {floor_name}.")


def gaussian_log_prob(E, var) -> np.ndarray:
    """``ln N(e; 0, diag(var))`` of residuals ``E`` (..., n, d_u), summed over actions: (..., n)."""
    return -0.5 * np.sum(_LOG_2PI + np.log(var) + E**2 / var, axis=-1)


@dataclass(frozen=True)
class LinearGaussianPolicy:
    """Exponential-family policy ``pi_theta(u|x) = N(u; Theta^T phi(x), diag(variance))``.

    Parameters
    ----------
    features : FeatureMap
        ``phi``; e.g. ``Polynomial(order=k)`` for the paper's order-k model.
    variance : float > 0
        The action noise variance sigma'^2 (the paper fixes 0.5). With ``learn_variance`` it
        is only the default starting value.
    learn_variance : bool
        Estimate the variance too (weighted MLE, floored at ``variance_floor``); it then
        counts as a parameter (``n_params`` grows by ``d_u``), e.g. in the IC penalty.
    d_u : int >= 1
        Action dimension.
    variance_floor : float > 0
        Lower bound of a learned variance, so exploration never collapses to zero.

    Notes
    -----
    Action bounds (a Box action space with finite ``low``/``high``) are handled by *clipping
    outside the likelihood*: the policy draws the unbounded Gaussian action ``u``, the samplers
    of :mod:`wlps.rollout` record ``u`` (the sample every likelihood, fit and IC uses) and hand
    the environment ``clip(u, low, high)`` (:func:`wlps.rollout.action_clip`). The clip is then
    part of the environment, so ``log_prob`` is the exact density of what was sampled and the
    weighted MLE stays the closed form; a mean outside the bounds simply acts at the bound,
    and the deterministic action is the clipped mean. The learned variance is the
    diagonal of the covariance, one entry per action (weighted MLE: the weighted mean of the
    squared residuals, :meth:`fit_weighted`; the proximal learner's update:
    :func:`wlps.search.proximal.proximal_variance`).
    """

    features: FeatureMap
    variance: float = 0.5
    learn_variance: bool = False
    d_u: int = 1
    variance_floor: float = 1e-6

    def __post_init__(self):
        if not isinstance(self.features, FeatureMap):
            raise ParameterError(
                f"features must be a wlps.features.FeatureMap such as Polynomial(order=1); "
                f"got {type(self.features).__name__}."
            )
        check("variance", self.variance, Interval(0.0, None, closed="neither"),
              "The action noise variance must be positive.")
        check("d_u", self.d_u, Interval(1, None, integer=True))
        check("variance_floor", self.variance_floor, Interval(0.0, None, closed="neither"))
        if self.learn_variance:
            check_variance_start(self.variance, self.variance_floor)

    # ----------------------------------------------------------------- layout
    @property
    def n_features(self) -> int:
        return self.features.n_features

    @property
    def n_params(self) -> int:
        """Number of free parameters m (the IC penalty counts these)."""
        return self.n_features * self.d_u + (self.d_u if self.learn_variance else 0)

    def param_names(self) -> list[str]:
        f = self.features.names()
        names = [(n if self.d_u == 1 else f"u{k}:{n}") for k in range(self.d_u) for n in f]
        if self.learn_variance:
            names += ["sigma^2" if self.d_u == 1 else f"sigma^2[u{k}]" for k in range(self.d_u)]
        return names

    def initial_params(self, coef=None) -> np.ndarray:
        """A parameter vector from coefficients (zeros by default) and the set variance."""
        m = self.n_features * self.d_u
        theta = np.zeros(m) if coef is None else as_real("coef", coef).ravel().copy()
        if theta.size != m:
            raise ShapeError(f"coef must have {m} entries (n_features x d_u); got {theta.size}.")
        if self.learn_variance:
            theta = np.concatenate([theta, np.full(self.d_u, float(self.variance))])
        return theta

    def split(self, params) -> tuple[np.ndarray, np.ndarray]:
        """``(Theta (n_features, d_u), variances (d_u,))`` from a parameter vector."""
        p = as_real("params", params)
        if p.shape != (self.n_params,):
            raise ShapeError(f"params must have shape ({self.n_params},); got {p.shape}.")
        m = self.n_features * self.d_u
        Theta = p[:m].reshape(self.d_u, self.n_features).T
        if self.learn_variance:
            var = p[m:]
            if np.any(var <= 0) or not np.all(np.isfinite(var)):
                raise ParameterError(f"variance entries of params must be finite and > 0; got {var}.")
        else:
            var = np.full(self.d_u, float(self.variance))
        return Theta, var

    def _actions(self, U, n) -> np.ndarray:
        U = as_real("U", U)
        if U.ndim == 1:
            U = U[:, None]
        if U.shape != (n, self.d_u):
            raise ShapeError(f"U must have shape ({n}, {self.d_u}) to match X; got {np.shape(U)}.")
        return U

    def _design(self, X) -> np.ndarray:
        return self.features.transform(as_states(X, getattr(self.features, "d_x", None)))

    # ------------------------------------------------------------------ math
    def mean(self, params, X) -> np.ndarray:
        """Action means ``Theta^T phi(x)``, shape (n, d_u)."""
        Theta, _ = self.split(params)
        return self._design(X) @ Theta

    def log_prob(self, params, X, U) -> np.ndarray:
        """``ln pi_theta(u_i | x_i)`` per sample, shape (n,)."""
        Theta, var = self.split(params)
        Phi = self._design(X)
        return gaussian_log_prob(self._actions(U, Phi.shape[0]) - Phi @ Theta, var)

    def score(self, params, X, U) -> np.ndarray:
        """``psi_theta(x_i, u_i) = d/dtheta ln pi_theta(u_i|x_i)`` per sample, shape (n, n_params)."""
        Theta, var = self.split(params)
        Phi = self._design(X)
        E = self._actions(U, Phi.shape[0]) - Phi @ Theta
        parts = [(E[:, k] / var[k])[:, None] * Phi for k in range(self.d_u)]
        if self.learn_variance:
            parts.append((E**2 / var - 1.0) / (2.0 * var))
        return np.concatenate(parts, axis=1)

    def hessian(self, params, X, U) -> np.ndarray:
        """``K_theta(x_i, u_i) = d^2/dtheta dtheta^T ln pi`` per sample, shape (n, p, p)."""
        Theta, var = self.split(params)
        Phi = self._design(X)
        n, f = Phi.shape
        E = self._actions(U, n) - Phi @ Theta
        H = np.zeros((n, self.n_params, self.n_params))
        outer = Phi[:, :, None] * Phi[:, None, :]
        m = f * self.d_u
        for k in range(self.d_u):
            s = slice(k * f, (k + 1) * f)
            H[:, s, s] = -outer / var[k]
            if self.learn_variance:
                j = m + k
                cross = -(E[:, k] / var[k] ** 2)[:, None] * Phi
                H[:, s, j] = cross
                H[:, j, s] = cross
                H[:, j, j] = 0.5 / var[k] ** 2 - E[:, k] ** 2 / var[k] ** 3
        return H

    def fisher(self, params, X, weights=None) -> np.ndarray:
        """Fisher information summed over the states, ``sum_i w_i E_u[-K_theta(x_i, u)]``.

        Per row: ``phi_i phi_i^T / sigma_k^2`` per action k, and ``1 / (2 sigma_k^4)`` for a
        learned variance (the cross terms have mean zero). ``weights`` None means unit weights.
        """
        _, var = self.split(params)
        Phi = self._design(X)
        n, f = Phi.shape
        w = np.ones(n) if weights is None else as_real("weights", weights)
        if w.shape != (n,):
            raise ShapeError(f"weights must have one entry per row ({n},); got {w.shape}.")
        F = np.zeros((self.n_params, self.n_params))
        G = (Phi * w[:, None]).T @ Phi
        for k in range(self.d_u):
            s = slice(k * f, (k + 1) * f)
            F[s, s] = G / var[k]
            if self.learn_variance:
                j = f * self.d_u + k
                F[j, j] = w.sum() * 0.5 / var[k] ** 2
        return F

    def fit_weighted(self, X, U, weights, negative: str = "allow") -> tuple[np.ndarray, float]:
        """Closed-form weighted M-step: the root of ``sum_i w_i psi_theta(x_i,u_i) = 0`` (eq. 7).

        Weighted least squares of U on phi(X) by :func:`wlps.linalg.weighted_solve`
        (QR of the column-scaled ``sqrt(w) * Phi``, never a normal-equation inverse).

        Weights
        -------
        ``w_i >= 0``, e.g. ``Q_i^beta``. Only their ratios matter: scaling all weights by a
        positive constant gives the same parameters. A zero weight drops the row. Negative
        entries are accepted only while ``sum_i w_i phi_i phi_i^T`` is positive definite (then the
        weighted log-likelihood is still strictly concave), or, with ``negative="solve"``,
        whenever eq. 7 has a root.

        Returns
        -------
        params : ndarray (n_params,)
        cond : float
            Condition number of the column-scaled weighted design.

        Raises
        ------
        RankDeficientError
            If the weighted design (rows with w_i > 0) has rank < n_features.
        InvalidWeightsError
            Negative weights that leave the weighted likelihood without a maximum.
        """
        Phi = self._design(X)
        n, f = Phi.shape
        U = self._actions(U, n)
        w = as_real("weights", weights)
        with np.errstate(over="ignore", invalid="ignore"):
            big = ~np.isfinite(np.sqrt(np.abs(w))[:, None] * np.concatenate([Phi, U], axis=1))
        if big.any():
            i = int(np.flatnonzero(big.any(axis=1))[0])
            raise NonFiniteError(
                f"the weighted design overflows: {int(big.any(axis=1).sum())} of {n} rows of sqrt(w) * "
                f"[phi(x), u] are not finite (first at index {i}). Bound the states, rescale the "
                "features or the rewards."
            )
        Theta, ok, cond = weighted_solve(Phi, U, w, negative=negative)
        cond = float(cond)
        if not ok:
            self._raise_unsolved(Phi, w, cond, negative)
        params = Theta.T.ravel()
        if self.learn_variance:
            E = U - Phi @ Theta
            var = (w @ E**2) / w.sum()
            params = np.concatenate([params, np.maximum(var, self.variance_floor)])
        return params, cond

    def _raise_unsolved(self, Phi, w, cond, negative):
        """The typed error that says why :func:`weighted_solve` returned ``ok = False``."""
        scale = np.linalg.norm(np.sqrt(np.abs(w))[:, None] * Phi, axis=0)
        if np.any(~(scale > 0)):
            j = int(np.flatnonzero(~(scale > 0))[0])
            raise RankDeficientError(
                f"the weighted design is rank deficient: feature {self.features.names()[j]!r} is zero "
                "on every row with positive weight. Use fewer features or more varied states."
            )
        if not cond < MAX_COND:
            raise RankDeficientError(
                f"the weighted design is rank deficient (condition number {cond:.3g} after column "
                "scaling). Use fewer features, more samples, or a state bound that keeps the "
                "features well scaled."
            )
        if np.any(w < 0) or not w.sum() > 0:
            what = ("is not positive definite" if negative == "allow" else "is singular")
            raise InvalidWeightsError(
                f"weights with negative entries make the weighted likelihood unbounded (sum w phi phi^T "
                f"{what}); raise reward_offset or choose a non-negative weighting."
            )
        raise NonFiniteError("the weighted fit is not finite; bound the states or rescale the features.")

    def sample(self, params, X, rng: np.random.Generator) -> np.ndarray:
        """Draw ``u_i ~ pi_theta(.|x_i)``, shape (n, d_u), from the given generator."""
        Theta, var = self.split(params)
        mu = self._design(X) @ Theta
        return mu + np.sqrt(var) * rng.standard_normal(mu.shape)

    def bind(self, params) -> "BoundPolicy":
        """A policy that acts with fixed parameters."""
        p = np.array(as_real("params", params))  # a copy: the bound policy owns it
        self.split(p)
        if not np.isfinite(p).all():  # a nan gain would act with nan actions, silently
            bad = np.flatnonzero(~np.isfinite(p))
            raise NonFiniteError(f"params must be finite; {bad.size} of {p.size} are nan or inf "
                                 f"(first at index {bad[0]}).")
        p.setflags(write=False)
        return BoundPolicy(self, p)


@dataclass(frozen=True)
class BoundPolicy:
    """A model together with parameter values: ``act(x, rng)``, ``mean(x)``, ``log_prob(x, u)``."""

    model: LinearGaussianPolicy
    params: np.ndarray

    def act(self, x, rng: np.random.Generator) -> np.ndarray:
        x = as_real("x", x).reshape(1, -1)
        return self.model.sample(self.params, x, rng)[0]

    def mean(self, X) -> np.ndarray:
        return self.model.mean(self.params, X)

    def log_prob(self, X, U) -> np.ndarray:
        return self.model.log_prob(self.params, X, U)
