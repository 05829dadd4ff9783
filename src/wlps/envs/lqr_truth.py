r"""Closed-form truth of the multi-dimensional linear-quadratic-Gaussian task of :mod:`wlps.envs.lqr`.

The task is

.. math::

    x' = A x + B u + w, \quad w \sim N(0, W), \qquad r(x, u) = c - x^\top Q x - u^\top R u,

with ``x`` of dimension ``d_x`` and ``u`` of dimension ``d_u``, controlled by the linear
Gaussian policy

.. math::

    u \sim N(k + K x, S),

``K`` the gain (``d_u x d_x``), ``k`` the offset (``d_u``) and ``S`` the exploration covariance
(``S = 0`` is the mean policy). The closed loop is :math:`x' = F x + B k + B \varepsilon + w`
with :math:`F = A + B K`; it has a stationary law iff the spectral radius of ``F`` is below 1.

In one dimension with ``A = B = Q = R = 1``, ``W = sigma_w^2``, ``S = sigma_u^2``,
``K = theta_1`` and ``k = theta_0`` every function here equals its closed form in
:mod:`wlps.envs.lqg_truth` (tested in ``tests/envs/test_lqr.py``).

scipy.linalg is imported inside the functions that solve a matrix equation, so importing this
module costs only numpy.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .._validation import Interval, ParameterError, ShapeError, check, check_beta

__all__ = [
    "QuadraticValue",
    "StateMoments",
    "discounted_lqr",
    "riccati_residual",
    "closed_loop",
    "spectral_radius",
    "stationary_state_moments",
    "stationary_reward",
    "mean_policy_cost",
    "policy_value",
]


# --------------------------------------------------------------------------------------
# validation: every message names the matrix
# --------------------------------------------------------------------------------------
def _matrix(name: str, value, shape: tuple[int | None, int | None]) -> np.ndarray:
    """``value`` as a finite 2-D float array of ``shape`` (None: any); scalars become 1 x 1."""
    try:
        M = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a real matrix; got {value!r}.") from None
    if M.ndim == 0:
        M = M.reshape(1, 1)
    if M.ndim != 2 or any(s is not None and s != m for s, m in zip(shape, M.shape)):
        want = " x ".join("?" if s is None else str(s) for s in shape)
        raise ShapeError(f"{name} must be a {want} matrix; got shape {M.shape}.")
    if not np.all(np.isfinite(M)):
        raise ParameterError(f"{name} must be finite; got {M.tolist()}.")
    return M


def _vector(name: str, value, size: int) -> np.ndarray:
    v = np.zeros(size) if value is None else np.array(value, dtype=float).reshape(-1)
    if v.shape != (size,):
        raise ShapeError(f"{name} must have {size} entries; got shape {np.shape(value)}.")
    if not np.all(np.isfinite(v)):
        raise ParameterError(f"{name} must be finite; got {v.tolist()}.")
    return v


def _psd(name: str, M: np.ndarray, *, definite: bool = False) -> np.ndarray:
    """Check that ``M`` is symmetric positive (semi-)definite; return it symmetrised."""
    scale = max(1.0, float(np.max(np.abs(M))))
    if not np.allclose(M, M.T, rtol=1e-10, atol=1e-12 * scale):
        raise ParameterError(f"{name} must be symmetric; got {M.tolist()}.")
    M = 0.5 * (M + M.T)
    low = float(np.linalg.eigvalsh(M)[0])
    if low < -1e-12 * scale or (definite and low <= 1e-14 * scale):
        kind = "positive definite" if definite else "positive semi-definite"
        raise ParameterError(f"{name} must be {kind}; its smallest eigenvalue is {low:.3g}.")
    return M


def _beta(beta) -> float:
    return float(check_beta(beta))


def _system(A, B):
    A = _matrix("A", A, (None, None))
    if A.shape[0] != A.shape[1]:
        raise ShapeError(f"A must be square (d_x x d_x); got shape {A.shape}.")
    B = _matrix("B", B, (A.shape[0], None))
    return A, B


def _costs(A, B, Q, R, *, r_definite: bool = False):
    d_x, d_u = B.shape
    Q = _psd("Q", _matrix("Q", Q, (d_x, d_x)))
    R = _psd("R", _matrix("R", R, (d_u, d_u)), definite=r_definite)
    return Q, R


def _policy(B, gain, offset, policy_cov):
    d_x, d_u = B.shape
    K = _matrix("gain", gain, (d_u, d_x))
    k = _vector("offset", offset, d_u)
    if policy_cov is None:
        S = np.zeros((d_u, d_u))
    else:
        S = _psd("policy_cov", _matrix("policy_cov", policy_cov, (d_u, d_u)))
    return K, k, S


def _noise(A, noise_cov):
    d_x = A.shape[0]
    return _psd("noise_cov", _matrix("noise_cov", noise_cov, (d_x, d_x)))


# --------------------------------------------------------------------------------------
# the discounted Riccati equation
# --------------------------------------------------------------------------------------
def discounted_lqr(A, B, Q, R, beta) -> tuple[np.ndarray, np.ndarray]:
    r"""Solve the discounted LQR problem: the cost matrix ``P`` and the optimal gain.

    For :math:`x' = A x + B u + w` and cost :math:`E \sum_t \beta^t (x_t^\top Q x_t + u_t^\top
    R u_t)` the optimal cost-to-go is :math:`x^\top P x` (+ a constant from the noise), where
    ``P`` is the stabilising solution of the discounted algebraic Riccati equation

    .. math::

        P = Q + \beta A^\top P A - \beta^2 A^\top P B (R + \beta B^\top P B)^{-1} B^\top P A,

    i.e. the standard DARE for :math:`(\sqrt\beta A, \sqrt\beta B)`, solved by
    ``scipy.linalg.solve_discrete_are``. The optimal control is :math:`u = K^* x` with

    .. math::

        K^* = -\beta (R + \beta B^\top P B)^{-1} B^\top P A.

    The sign is that of the policy :math:`u = k + K x` (``lqg_truth`` writes ``theta_1 = -K``):
    in one dimension ``K^* = -0.6152512`` for the paper's task at ``beta = 0.99``. Neither the
    noise ``W`` nor the exploration covariance changes ``P`` or ``K^*``.

    Parameters
    ----------
    A : array_like (d_x, d_x)
    B : array_like (d_x, d_u)
    Q : array_like (d_x, d_x)
        Symmetric positive semi-definite state cost.
    R : array_like (d_u, d_u)
        Symmetric positive definite action cost.
    beta : float in [0, 1)
        Discount factor.

    Returns
    -------
    P : ndarray (d_x, d_x)
        Symmetric positive semi-definite cost matrix.
    gain : ndarray (d_u, d_x)
        ``K^*``; the optimal policy mean is ``gain @ x``.

    Raises
    ------
    ParameterError
        If an argument is out of its domain, or the DARE has no stabilising solution (e.g.
        ``(sqrt(beta) A, sqrt(beta) B)`` is not stabilisable).
    """
    A, B = _system(A, B)
    Q, R = _costs(A, B, Q, R, r_definite=True)
    beta = _beta(beta)
    from scipy import linalg  # here, not at import: scipy.linalg is not on every path

    sb = math.sqrt(beta)
    try:
        P = linalg.solve_discrete_are(sb * A, sb * B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as e:
        raise ParameterError(
            f"the discounted Riccati equation has no stabilising solution for beta={beta!r}: {e}"
        ) from None
    P = 0.5 * (P + P.T)
    gain = -beta * np.linalg.solve(R + beta * B.T @ P @ B, B.T @ P @ A)
    return P, gain


def riccati_residual(P, A, B, Q, R, beta) -> np.ndarray:
    r"""Residual of the discounted Riccati equation of :func:`discounted_lqr`.

    .. math::

        \mathrm{res}(P) = Q + \beta A^\top P A
            - \beta^2 A^\top P B (R + \beta B^\top P B)^{-1} B^\top P A - P.

    Returns
    -------
    ndarray (d_x, d_x)
        Zero at a solution.
    """
    A, B = _system(A, B)
    Q, R = _costs(A, B, Q, R)
    P = _matrix("P", P, A.shape)
    beta = float(check_beta(beta, episodic=True))
    G = R + beta * B.T @ P @ B
    return Q + beta * A.T @ P @ A - beta**2 * A.T @ P @ B @ np.linalg.solve(G, B.T @ P @ A) - P


# --------------------------------------------------------------------------------------
# a linear Gaussian policy: its closed loop and stationary law
# --------------------------------------------------------------------------------------
def closed_loop(A, B, gain) -> np.ndarray:
    r"""The closed-loop matrix :math:`F = A + B K` of the policy mean :math:`k + K x`."""
    A, B = _system(A, B)
    K = _matrix("gain", gain, (B.shape[1], A.shape[0]))
    return A + B @ K


def spectral_radius(M) -> float:
    """Largest eigenvalue modulus; the closed loop is stable iff it is below 1."""
    return float(np.max(np.abs(np.linalg.eigvals(np.asarray(M, dtype=float)))))


def _stable_loop(A, B, K) -> np.ndarray:
    F = A + B @ K
    rho = spectral_radius(F)
    if not rho < 1.0:
        raise ParameterError(
            f"the closed loop A + B gain must be stable (spectral radius < 1) for a stationary "
            f"law; its spectral radius is {rho:.6g}. Pass a stabilising gain such as "
            "discounted_lqr(A, B, Q, R, beta)[1]."
        )
    return F


class StateMoments(NamedTuple):
    """Stationary mean and covariance of the state under a linear Gaussian policy."""

    mean: np.ndarray
    cov: np.ndarray


def stationary_state_moments(A, B, gain, offset, policy_cov, noise_cov) -> StateMoments:
    r"""Mean and covariance of the stationary state under :math:`u \sim N(k + K x, S)`.

    The chain :math:`x' = F x + B k + B\varepsilon + w`, :math:`F = A + B K`, is Gaussian at
    stationarity with

    .. math::

        m = (I - F)^{-1} B k, \qquad \Sigma = F \Sigma F^\top + B S B^\top + W,

    the discrete Lyapunov equation, solved by ``scipy.linalg.solve_discrete_lyapunov``.
    In one dimension: :math:`m = -\theta_0/\theta_1`, :math:`\Sigma = s^2 / (1 - a^2)`.

    Parameters
    ----------
    A, B : array_like
        Dynamics, (d_x, d_x) and (d_x, d_u).
    gain : array_like (d_u, d_x)
    offset : array_like (d_u,) or None
        None is zero.
    policy_cov : array_like (d_u, d_u) or None
        Exploration covariance ``S``; None or 0 is the mean policy.
    noise_cov : array_like (d_x, d_x)
        Transition noise covariance ``W``.

    Returns
    -------
    StateMoments
        ``(mean (d_x,), cov (d_x, d_x))``.

    Raises
    ------
    ParameterError
        If the closed loop is not stable.
    """
    A, B = _system(A, B)
    K, k, S = _policy(B, gain, offset, policy_cov)
    W = _noise(A, noise_cov)
    F = _stable_loop(A, B, K)
    from scipy import linalg

    mean = np.linalg.solve(np.eye(A.shape[0]) - F, B @ k)
    cov = linalg.solve_discrete_lyapunov(F, B @ S @ B.T + W)
    return StateMoments(mean, 0.5 * (cov + cov.T))


def _stationary_cost(A, B, Q, R, gain, offset, policy_cov, noise_cov) -> float:
    A, B = _system(A, B)
    Q, R = _costs(A, B, Q, R)
    K, k, S = _policy(B, gain, offset, policy_cov)
    m, Sigma = stationary_state_moments(A, B, K, k, S, noise_cov)
    u_mean = k + K @ m
    state = np.trace(Q @ Sigma) + m @ Q @ m
    action = np.trace(R @ (S + K @ Sigma @ K.T)) + u_mean @ R @ u_mean
    return float(state + action)


def stationary_reward(A, B, Q, R, gain, offset, policy_cov, noise_cov, c=0.0) -> float:
    r"""Stationary average reward :math:`\eta` of the policy :math:`u \sim N(k + K x, S)`.

    .. math::

        \eta = c - \operatorname{tr}(Q\Sigma) - m^\top Q m
            - \operatorname{tr}\!\left(R (S + K \Sigma K^\top)\right) - \bar u^\top R \bar u,
        \qquad \bar u = k + K m,

    with :math:`(m, \Sigma)` from :func:`stationary_state_moments`. In one dimension this is
    ``lqg_truth.stationary_reward``: :math:`c - \sigma_u^2 - s^2 (1 + \theta_1^2)/(1 - a^2)
    - (\theta_0/\theta_1)^2`.

    Parameters
    ----------
    A, B, gain, offset, policy_cov, noise_cov
        As in :func:`stationary_state_moments`.
    Q, R : array_like
        Reward matrices, symmetric positive semi-definite.
    c : float
        Reward offset.

    Returns
    -------
    float
    """
    c = float(check("c", c, Interval(None, None)))
    return c - _stationary_cost(A, B, Q, R, gain, offset, policy_cov, noise_cov)


def mean_policy_cost(A, B, Q, R, gain, offset, noise_cov) -> float:
    r"""Stationary cost :math:`E[x^\top Q x + u^\top R u]` of the mean policy :math:`u = k + K x`.

    :func:`stationary_reward` with ``S = 0`` and ``c = 0``, sign flipped: the state covariance
    solves :math:`\Sigma_0 = F \Sigma_0 F^\top + W`. In one dimension this is
    ``lqg_truth.mean_policy_cost``, :math:`\sigma_w^2 (1 + \theta_1^2)/(1 - a^2) +
    (\theta_0/\theta_1)^2`, whose minimum is 0.40451.

    Returns
    -------
    float
    """
    return _stationary_cost(A, B, Q, R, gain, offset, None, noise_cov)


# --------------------------------------------------------------------------------------
# the discounted value of a linear Gaussian policy
# --------------------------------------------------------------------------------------
class QuadraticValue(NamedTuple):
    r"""The value :math:`V(x) = x^\top V_2 x + v_1^\top x + v_0` of a policy."""

    #: :math:`V_2`, (d_x, d_x).
    quadratic: np.ndarray
    #: :math:`v_1`, (d_x,).
    linear: np.ndarray
    #: :math:`v_0`.
    constant: float

    def __call__(self, x) -> np.ndarray:
        """``V(x)`` for states ``x`` (..., d_x)."""
        x = np.asarray(x, dtype=float)
        return np.einsum("...i,ij,...j->...", x, self.quadratic, x) + x @ self.linear + self.constant


def policy_value(A, B, Q, R, gain, offset, policy_cov, noise_cov, beta, c=0.0) -> QuadraticValue:
    r"""Discounted value :math:`V(x) = E[\sum_{j \ge 1} \beta^{j-1} r_j \mid x_1 = x]` of
    :math:`u \sim N(k + K x, S)`.

    Policy evaluation :math:`V = E_u[r] + \beta E[V(x')]` with
    :math:`x' \sim N(F x + g, \Xi)`, :math:`g = B k`, :math:`\Xi = B S B^\top + W`, and the
    cost-to-go :math:`J(x) = x^\top P x + 2 p^\top x + p_0` (so :math:`V = c/(1-\beta) - J`)
    gives by matching coefficients

    .. math::

        P &= Q + K^\top R K + \beta F^\top P F
            \quad\text{(Lyapunov, for } \sqrt\beta F^\top\text{)}, \\
        p &= (I - \beta F^\top)^{-1} \left(K^\top R k + \beta F^\top P g\right), \\
        p_0 &= \frac{k^\top R k + \operatorname{tr}(R S)
            + \beta\left(g^\top P g + \operatorname{tr}(P \Xi) + 2 p^\top g\right)}{1 - \beta}.

    At the optimal gain of :func:`discounted_lqr` (``k = 0``) ``P`` is the Riccati solution. In
    one dimension ``(V_2, v_1, v_0)`` is ``lqg_truth.policy_value_coefficients``'s
    ``(alpha, gamma, delta)``.

    Parameters
    ----------
    A, B, Q, R, gain, offset, policy_cov, noise_cov
        As in :func:`stationary_reward`.
    beta : float in [0, 1)
    c : float
        Reward offset.

    Returns
    -------
    QuadraticValue
        ``(quadratic = -P, linear = -2 p, constant = c/(1-beta) - p_0)``, callable on states.

    Raises
    ------
    ParameterError
        If :math:`\sqrt\beta F` is not stable (the discounted value is infinite).
    """
    A, B = _system(A, B)
    Q, R = _costs(A, B, Q, R)
    K, k, S = _policy(B, gain, offset, policy_cov)
    W = _noise(A, noise_cov)
    beta = _beta(beta)
    c = float(check("c", c, Interval(None, None)))
    F = A + B @ K
    rho = spectral_radius(math.sqrt(beta) * F)
    if not rho < 1.0:
        raise ParameterError(
            f"sqrt(beta) (A + B gain) must be stable for a finite discounted value; its spectral "
            f"radius is {rho:.6g}."
        )
    from scipy import linalg

    P = linalg.solve_discrete_lyapunov(math.sqrt(beta) * F.T, Q + K.T @ R @ K)
    P = 0.5 * (P + P.T)
    g = B @ k
    Xi = B @ S @ B.T + W
    p = np.linalg.solve(np.eye(A.shape[0]) - beta * F.T, K.T @ R @ k + beta * F.T @ P @ g)
    p0 = (k @ R @ k + np.trace(R @ S) + beta * (g @ P @ g + np.trace(P @ Xi) + 2.0 * p @ g)) / (1.0 - beta)
    return QuadraticValue(-P, -2.0 * p, float(c / (1.0 - beta) - p0))
