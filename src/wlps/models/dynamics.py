r"""Transition models ``p_kappa(x' | x, u)`` fitted by maximum likelihood (eq. 13 of the paper).

Every model here is Gaussian with a mean linear in features of the joint ``(x, u)``:

.. math::

    x' \sim N\big(C^\top z(x, u),\ \Sigma\big), \qquad z = \text{features of } (x, u),

with ``C`` (f, d_x) the coefficients and ``Sigma`` (d_x, d_x) the noise covariance, so
``kappa = (C, Sigma)``. The likelihood equation (13), :math:`\sum_i \xi_\kappa(x_i, u_i, x_{i+1}) = 0`,
has the closed-form root

.. math::

    \hat C = (Z^\top Z)^{-1} Z^\top X', \qquad \hat\Sigma = \frac1n (X' - Z\hat C)^\top (X' - Z\hat C),

ordinary least squares per state dimension (solved by :func:`wlps.linalg.weighted_solve` with
unit weights: QR of the column-scaled design, never the normal equations) and the residual
covariance. Two families:

- :class:`LinearDynamics`: ``z = (1, x, u)``, so ``x' = A x + B u + b + w``: the LQG's family
  in any dimension (:mod:`wlps.envs.lqr`), with :meth:`DynamicsFitResult.linear_system`;
- :class:`PolynomialDynamics`: ``z`` = powers of every coordinate of ``(x, u)`` up to ``order``
  (optionally every monomial of total degree <= ``order``), e.g. the cubic
  ``x' = x + u + 0.1 x^3 + w`` at ``order = 3``.

The result object follows :class:`~wlps.estimation.mle.WeightedFitResult` (statsmodels'
vocabulary): ``params``, ``bse``, ``cov_params(cov_type)``, ``llf``, ``nobs``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._validation import Interval, OneOf, RankDeficientError, ShapeError, check, check_finite
from ..features.maps import FeatureMap, Identity, Polynomial, TotalDegreePolynomial, as_states
from ..linalg import weighted_solve

__all__ = ["GaussianDynamics", "LinearDynamics", "PolynomialDynamics", "DynamicsFitResult",
           "transitions", "DYNAMICS_COV_TYPES"]

#: Covariance estimators of :meth:`DynamicsFitResult.cov_params`.
DYNAMICS_COV_TYPES = ("nonrobust", "hc0")

_LOG_2PI = math.log(2.0 * math.pi)


def transitions(batches) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The observed transitions ``(x_i, u_i, x_{i+1})`` of one or more :class:`~wlps.rollout.Batch`.

    Row ``i`` is followed by ``X[i+1]`` (the last row by ``batch.next_state``) unless it is the
    last row of an episode (``terminated`` or ``truncated``): then the next state is not the
    transition's (a reset follows), and the row is left out.

    Returns
    -------
    X : (m, d_x), U : (m, d_u), X_next : (m, d_x)
    """
    if hasattr(batches, "X"):
        batches = [batches]
    parts = []
    for b in batches:
        X = as_states(b.X)
        U = np.asarray(b.U, dtype=float).reshape(X.shape[0], -1)
        Xn = np.concatenate([X[1:], np.asarray(b.next_state, dtype=float).reshape(1, -1)])
        keep = ~(np.asarray(b.terminated, bool) | np.asarray(b.truncated, bool))
        parts.append((X[keep], U[keep], Xn[keep]))
    if not parts:
        raise ShapeError("batches must hold at least one Batch; got none.")
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))


class GaussianDynamics:
    """Base of the Gaussian transition models ``x' ~ N(C^T z(x, u), Sigma)``.

    Subclasses set ``d_x``, ``d_u`` and the feature map ``features`` of the joint state-action
    vector ``(x, u)`` (``d_x + d_u`` columns). Parameters are plain arrays: ``params`` is
    ``C`` output-major (the ``f`` coefficients of ``x'_0``, then those of ``x'_1``, ...), as the
    policies lay out theirs.
    """

    d_x: int
    d_u: int

    @property
    def features(self) -> FeatureMap:  # pragma: no cover - interface
        raise NotImplementedError

    @property
    def n_features(self) -> int:
        return self.features.n_features

    @property
    def n_params(self) -> int:
        """Number of mean coefficients ``f d_x`` (``Sigma`` is reported apart)."""
        return self.n_features * self.d_x

    def param_names(self) -> list[str]:
        names = self.features.names()
        x = ["x"] if self.d_x == 1 else [f"x{j}" for j in range(self.d_x)]
        u = ["u"] if self.d_u == 1 else [f"u{j}" for j in range(self.d_u)]
        joint = x + u
        # the feature maps name the columns of (x, u) x0, x1, ...: rename them x.., u..
        raw = [f"x{j}" for j in range(self.d_x + self.d_u)]
        rename = lambda s: "*".join(_rename(t, raw, joint) for t in s.split("*"))  # noqa: E731
        out = [rename(n) for n in names]
        return [(n if self.d_x == 1 else f"{x[k]}':{n}") for k in range(self.d_x) for n in out]

    # ------------------------------------------------------------------ arrays
    def _joint(self, X, U) -> np.ndarray:
        X = as_states(X, self.d_x)
        U = np.asarray(U, dtype=float)
        if U.ndim == 1:
            U = U[:, None]
        if U.shape != (X.shape[0], self.d_u):
            raise ShapeError(f"U must have shape ({X.shape[0]}, {self.d_u}) to match X; got {U.shape}.")
        return np.concatenate([X, U], axis=1)

    def design(self, X, U) -> np.ndarray:
        """``Z`` (n, f): the features ``z(x_i, u_i)``."""
        return self.features.transform(self._joint(X, U))

    def coef(self, params) -> np.ndarray:
        """``C`` (f, d_x) from a parameter vector."""
        p = np.asarray(params, dtype=float)
        if p.shape != (self.n_params,):
            raise ShapeError(f"params must have shape ({self.n_params},); got {p.shape}.")
        return p.reshape(self.d_x, self.n_features).T

    def mean(self, params, X, U) -> np.ndarray:
        """``E[x' | x, u] = C^T z(x, u)``, shape (n, d_x)."""
        return self.design(X, U) @ self.coef(params)

    def log_prob(self, params, noise_cov, X, U, X_next) -> np.ndarray:
        """``ln p_kappa(x'_i | x_i, u_i)`` per transition, shape (n,)."""
        E = as_states(X_next, self.d_x) - self.mean(params, X, U)
        S = np.asarray(noise_cov, dtype=float).reshape(self.d_x, self.d_x)
        sign, logdet = np.linalg.slogdet(S)
        if not sign > 0:
            raise RankDeficientError("noise_cov must be positive definite; its determinant is <= 0.")
        maha = np.einsum("ni,ni->n", E, np.linalg.solve(S, E.T).T)
        return -0.5 * (self.d_x * _LOG_2PI + logdet + maha)

    def score(self, params, noise_cov, X, U, X_next) -> np.ndarray:
        r""":math:`\xi_\kappa` of eq. (13) for the coefficients: ``Sigma^{-1} e_i (x) z_i``, (n, f d_x)."""
        Z = self.design(X, U)
        E = as_states(X_next, self.d_x) - Z @ self.coef(params)
        S = np.asarray(noise_cov, dtype=float).reshape(self.d_x, self.d_x)
        G = np.linalg.solve(S, E.T).T  # (n, d_x)
        return (G[:, :, None] * Z[:, None, :]).reshape(Z.shape[0], -1)

    def sample(self, params, noise_cov, X, U, rng: np.random.Generator) -> np.ndarray:
        """Draw ``x'_i ~ p_kappa(. | x_i, u_i)``, shape (n, d_x), from the given generator."""
        mu = self.mean(params, X, U)
        L = np.linalg.cholesky(np.asarray(noise_cov, dtype=float).reshape(self.d_x, self.d_x))
        return mu + rng.standard_normal(mu.shape) @ L.T

    # ------------------------------------------------------------------ eq. 13
    def fit(self, X, U, X_next) -> "DynamicsFitResult":
        """Maximum likelihood (eq. 13) on transitions ``(x_i, u_i, x'_i)``; see the module docstring.

        Parameters
        ----------
        X : (n, d_x) or (n,); U : (n, d_u) or (n,); X_next : (n, d_x) or (n,)
            E.g. :func:`transitions` of the batches seen so far.

        Raises
        ------
        RankDeficientError
            Fewer transitions than features, or collinear features (e.g. an action that is
            a linear function of the state: add exploration noise).
        """
        X = as_states(X, self.d_x)
        Xn = as_states(X_next, self.d_x)
        n = X.shape[0]
        if Xn.shape[0] != n:
            raise ShapeError(f"X_next must have one row per state ({n}); got {Xn.shape[0]}.")
        Z = self.design(X, U)
        check_finite("X", X)
        check_finite("U", Z)
        check_finite("X_next", Xn)
        f = Z.shape[1]
        if n <= f:
            raise RankDeficientError(
                f"the dynamics have {f} features per state dimension but only {n} transitions; "
                "collect more samples or use a smaller model.")
        C, ok, cond = weighted_solve(Z, Xn, np.ones(n))
        if not ok:
            raise RankDeficientError(
                f"the transition design is rank deficient (condition number {float(cond):.3g}); "
                "use fewer features or more varied states and actions.")
        E = Xn - Z @ C
        Sigma = E.T @ E / n
        sign, logdet = np.linalg.slogdet(Sigma)
        if not sign > 0:
            raise RankDeficientError(
                "the residual covariance is singular (the next states are an exact function of the "
                "features); the model has no noise to fit.")
        d = self.d_x
        # at the MLE, sum_i e_i' Sigma^-1 e_i = tr(Sigma^-1 E'E) = n d exactly
        llf = -0.5 * n * (d * _LOG_2PI + logdet + d)
        return DynamicsFitResult(model=self, params=_readonly(C.T.ravel()), noise_cov=_readonly(Sigma),
                                 nobs=n, cond=float(cond), Z=_readonly(Z), resid=_readonly(E),
                                 llf=float(llf))


def _rename(token: str, raw: list, joint: list) -> str:
    base, _, power = token.partition("^")
    if base in raw:
        base = joint[raw.index(base)]
    elif base == "x" and len(joint) == 1:  # pragma: no cover - a joint vector has >= 2 columns
        base = joint[0]
    return base + (f"^{power}" if power not in ("", "1") else "")


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class LinearDynamics(GaussianDynamics):
    """``x' = A x + B u + b + w``, ``w ~ N(0, Sigma)``: linear-Gaussian in ``(x, u)``, any dimension.

    Parameters
    ----------
    d_x, d_u : int >= 1
        State and action dimensions.
    intercept : bool
        Include ``b`` (the feature 1).
    """

    d_x: int = 1
    d_u: int = 1
    intercept: bool = True

    def __post_init__(self):
        check("d_x", self.d_x, Interval(1, None, integer=True))
        check("d_u", self.d_u, Interval(1, None, integer=True))

    @property
    def features(self) -> FeatureMap:
        return Identity(d_x=self.d_x + self.d_u, bias=self.intercept)


@dataclass(frozen=True)
class PolynomialDynamics(GaussianDynamics):
    """``x' = C^T z(x, u) + w`` with polynomial features ``z`` of ``(x, u)``.

    Parameters
    ----------
    order : int >= 1
        Highest power. ``order = 1`` is :class:`LinearDynamics`.
    d_x, d_u : int >= 1
    interactions : bool
        False: the powers of each coordinate (``1, x_j^k, u_j^k``;
        :class:`~wlps.features.Polynomial`); True: every monomial of total degree <= ``order``
        (:class:`~wlps.features.TotalDegreePolynomial`).
    """

    order: int = 3
    d_x: int = 1
    d_u: int = 1
    interactions: bool = False

    def __post_init__(self):
        check("order", self.order, Interval(1, None, integer=True))
        check("d_x", self.d_x, Interval(1, None, integer=True))
        check("d_u", self.d_u, Interval(1, None, integer=True))

    @property
    def features(self) -> FeatureMap:
        d = self.d_x + self.d_u
        return (TotalDegreePolynomial(self.order, d) if self.interactions else Polynomial(self.order, d))


@dataclass(frozen=True)
class DynamicsFitResult:
    """The maximum-likelihood fit (eq. 13) of a :class:`GaussianDynamics` model.

    Attributes
    ----------
    params : ndarray (f d_x,)
        ``C`` output-major (see :class:`GaussianDynamics`).
    noise_cov : ndarray (d_x, d_x)
        The MLE ``Sigma = E^T E / n`` (divisor n, not n - f).
    llf : float
        ``sum_i ln p_kappa(x'_i | x_i, u_i)`` at ``(params, noise_cov)``.
    nobs : int
        Transitions n.
    cond : float
        Condition number of the column-scaled design.
    """

    model: object = field(repr=False)
    params: np.ndarray
    noise_cov: np.ndarray
    nobs: int
    cond: float
    llf: float
    Z: np.ndarray = field(repr=False)
    resid: np.ndarray = field(repr=False)

    @property
    def n_params(self) -> int:
        return self.params.size

    @property
    def df_resid(self) -> int:
        """``n - f``: the degrees of freedom of each state dimension's residuals."""
        return self.nobs - self.Z.shape[1]

    @property
    def coef(self) -> np.ndarray:
        """``C`` (f, d_x)."""
        return self.model.coef(self.params)

    def estimating_function(self) -> np.ndarray:
        """``sum_i xi_kappa(x_i, u_i, x'_i)`` (eq. 13) at the fit: ~0."""
        G = np.linalg.solve(self.noise_cov, self.resid.T).T
        return (G[:, :, None] * self.Z[:, None, :]).sum(axis=0).ravel()

    def cov_params(self, cov_type: str = "nonrobust") -> np.ndarray:
        r"""Covariance of ``params``, (f d_x, f d_x).

        ``"nonrobust"``: the textbook OLS covariance :math:`s^2 \otimes (Z^\top Z)^{-1}` with
        :math:`s^2 = E^\top E / (n - f)` (statsmodels' ``OLS.bse`` convention per state
        dimension), the inverse Fisher information up to the degrees-of-freedom correction.
        ``"hc0"``: White's heteroskedasticity-robust sandwich
        :math:`(I \otimes G)^{-1} \big(\sum_i (e_i e_i^\top) \otimes (z_i z_i^\top)\big) (I \otimes G)^{-1}`,
        :math:`G = Z^\top Z`, through :func:`wlps.estimation.covariance.sandwich` (right
        when the noise variance depends on ``(x, u)``, e.g. a misspecified model).
        """
        from ..estimation.covariance import long_run_variance, sandwich

        check("cov_type", cov_type, OneOf(DYNAMICS_COV_TYPES))
        G = self.Z.T @ self.Z
        if cov_type == "nonrobust":
            s2 = self.resid.T @ self.resid / self.df_resid
            return np.kron(s2, sandwich(G, G))  # sandwich(G, G) = G^{-1}, solved, not inverted
        scores = (self.resid[:, :, None] * self.Z[:, None, :]).reshape(self.nobs, -1)
        return sandwich(np.kron(np.eye(self.model.d_x), G), long_run_variance(scores, 0))

    @property
    def bse(self) -> np.ndarray:
        """Standard errors of ``params`` (``"nonrobust"``)."""
        return np.sqrt(np.diag(self.cov_params()))

    def linear_system(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A (d_x, d_x), B (d_x, d_u), b (d_x,))`` of a :class:`LinearDynamics` fit."""
        m = self.model
        if not isinstance(m, LinearDynamics):
            from .._validation import ParameterTypeError

            raise ParameterTypeError(
                f"linear_system needs a LinearDynamics fit; got {type(m).__name__}. Fit "
                "LinearDynamics(d_x, d_u) for a linear-Gaussian model.")
        C = self.coef
        off = int(m.intercept)
        b = C[0] if m.intercept else np.zeros(m.d_x)
        return C[off:off + m.d_x].T.copy(), C[off + m.d_x:].T.copy(), np.array(b, dtype=float)

    def mean(self, X, U) -> np.ndarray:
        """``E[x' | x, u]`` under the fit, (n, d_x)."""
        return self.model.mean(self.params, X, U)

    def sample(self, X, U, rng: np.random.Generator) -> np.ndarray:
        """``x' ~ p_kappa_hat(. | x, u)``, (n, d_x)."""
        return self.model.sample(self.params, self.noise_cov, X, U, rng)
