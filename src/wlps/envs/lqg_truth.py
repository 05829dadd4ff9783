r"""Closed-form truth of the paper's one-dimensional LQG task.

The task of Ueno et al. (NIPS 2012, section 4, "Empirical Example") is

.. math::

    x' = x + u + w, \quad w \sim N(0, \sigma_w^2), \qquad r(x, u) = c - x^2 - u^2,

controlled by the order-1 linear Gaussian policy

.. math::

    u \sim \pi_\theta(\cdot \mid x) = N(\theta_0 + \theta_1 x, \sigma_u^2),
    \qquad \phi(x) = (1, x),

with :math:`\sigma_w^2 = 0.25` and :math:`\sigma_u^2 = 0.5`.  Parameter vectors are ordered
``(theta0, theta1)`` (bias first) everywhere in this module.  Under the policy the state is
the AR(1) chain :math:`x' = a x + \theta_0 + \varepsilon + w` with :math:`a = 1 + \theta_1`
and :math:`\varepsilon \sim N(0, \sigma_u^2)`; it has a stationary distribution iff
:math:`|a| < 1`, i.e. :math:`-2 < \theta_1 < 0`.

Everything here is a pure function of floats (or arrays, where stated): the Riccati
solution of the discounted problem, stationary moments, the stationary reward of the
stochastic policy, the cost of the mean (noise-free) policy, and the expected WLPS
estimating function :math:`G(\theta; \theta')` of eq. (8) together with its root and its
fixed point.  They are the reference the estimators and learners are tested against.

Notes
-----
Derivations (all exact, checked by Monte Carlo in ``tests/envs/test_lqg_truth.py``):

* Stationary moments: :math:`m = a m + \theta_0 \Rightarrow m = -\theta_0/\theta_1`,
  :math:`v = a^2 v + s^2 \Rightarrow v = s^2/(1-a^2)`, :math:`s^2 = \sigma_u^2 + \sigma_w^2`.
* Because :math:`\theta_0 + \theta_1 m = 0`, the mean action is zero under stationarity, so
  :math:`E[u^2] = \sigma_u^2 + \theta_1^2 v` and :math:`E[x^2] = v + m^2`.  Hence the
  ``(theta0/theta1)**2`` term of the stationary reward is exact (it is :math:`m^2`).
* The discounted value of the behaviour policy is the quadratic
  :math:`V(x) = \alpha x^2 + \gamma x + \delta` (see :func:`policy_value_coefficients`),
  the action value is :math:`Q(x, u) = r(x, u) + \beta E[V(x + u + w)]`, and the expected
  estimating function is a Gaussian moment of degree 4 in :math:`(x, u)`, evaluated exactly.
"""

from __future__ import annotations

import math
import numbers
import operator
from typing import NamedTuple

import numpy as np

from .._validation import Interval, ParameterError, check

__all__ = [
    "SIGMA_U2",
    "SIGMA_W2",
    "ExpectedMoments",
    "discounted_riccati",
    "riccati_residual",
    "average_reward_gain",
    "optimal_params",
    "is_stable",
    "stationary_state_moments",
    "stationary_reward",
    "mean_policy_cost",
    "excess_mean_policy_cost",
    "excess_mean_policy_cost_mc",
    "policy_value_coefficients",
    "expected_moments",
    "expected_estimating_function",
    "wlps_root",
    "wlps_fixed_point",
]

#: Exploration variance of the paper's policy, :math:`\sigma_u^2`.
SIGMA_U2 = 0.5
#: Transition noise variance of the paper's task, :math:`\sigma_w^2 = 0.5^2`.
SIGMA_W2 = 0.25

# Probabilists' Gauss-Hermite rule with 4 nodes: exact for E[p(xi)], xi ~ N(0, 1), for every
# polynomial p of degree <= 7.  The integrands below have degree <= 4 in each coordinate.
_GH_NODES, _GH_WEIGHTS = np.polynomial.hermite_e.hermegauss(4)
_GH_WEIGHTS = _GH_WEIGHTS / math.sqrt(2.0 * math.pi)


# --------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------
def _real(name: str, value, *, low=None, high=None, low_open=False, high_open=False) -> float:
    """Return ``value`` as a float, or raise the library's one-line error naming ``name``."""
    closed = {(False, False): "both", (True, False): "right", (False, True): "left",
              (True, True): "neither"}[(bool(low_open), bool(high_open))]
    return float(check(name, value, Interval(low, high, closed=closed)))


def _beta(beta) -> float:
    return _real("beta", beta, low=0.0, high=1.0, high_open=True)


def _sigma_u2(sigma_u2) -> float:
    return _real("sigma_u2", sigma_u2, low=0.0, low_open=True)


def _sigma_w2(sigma_w2) -> float:
    return _real("sigma_w2", sigma_w2, low=0.0)


def _horizon(horizon) -> int | None:
    if horizon is None:
        return None
    if isinstance(horizon, bool):
        raise ParameterError(f"horizon must be None or an integer >= 1; got {horizon!r}")
    try:
        h = operator.index(horizon)
    except TypeError:
        raise ParameterError(f"horizon must be None or an integer >= 1; got {horizon!r}") from None
    if h < 1:
        raise ParameterError(f"horizon must be None or an integer >= 1; got {h!r}")
    return h


def _params(name: str, value, *, stable: bool) -> np.ndarray:
    """A length-2 finite parameter vector ``(theta0, theta1)``; optionally a stable one."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(
            f"{name} must be a length-2 array (theta0, theta1); got {value!r}"
        ) from None
    if arr.shape != (2,):
        raise ParameterError(f"{name} must be a length-2 array (theta0, theta1); got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite; got {arr.tolist()}")
    if stable and not -2.0 < arr[1] < 0.0:
        raise ParameterError(
            f"{name}[1] (theta1) must be in (-2, 0) for the closed loop to be stable; "
            f"got {arr[1]!r}"
        )
    return arr


def _float_array(name: str, value) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a real number or array; got {value!r}") from None
    if np.any(np.isnan(arr)):
        raise ParameterError(f"{name} must not contain NaN; got {value!r}")
    return arr


def _out(arr: np.ndarray):
    """Return a Python float for 0-d results, the array otherwise."""
    return float(arr) if np.ndim(arr) == 0 else arr


# --------------------------------------------------------------------------------------
# Riccati / optimal control
# --------------------------------------------------------------------------------------
def _riccati(beta: float, a: float, b: float, q: float, r: float) -> tuple[float, float]:
    # beta b^2 P^2 + (r - beta q b^2 - beta a^2 r) P - q r = 0, positive (stabilising) root.
    A = beta * b * b
    B = r - beta * q * b * b - beta * a * a * r
    C = q * r
    if A == 0.0:
        if B <= 0.0:
            raise ParameterError(
                "the discounted LQR problem has no finite solution: with beta*b**2 == 0 "
                f"it needs beta*a**2 < 1; got beta={beta!r}, a={a!r}, b={b!r}"
            )
        P = C / B
    else:
        disc = math.sqrt(B * B + 4.0 * A * C)
        P = 2.0 * C / (B + disc) if B > 0.0 else (disc - B) / (2.0 * A)
    K = beta * a * b * P / (r + beta * b * b * P)
    return P, K


def discounted_riccati(beta, a=1.0, b=1.0, q=1.0, r=1.0) -> tuple[float, float]:
    r"""Solve the scalar discounted LQR Riccati equation.

    For :math:`x' = a x + b u + w` and cost :math:`\sum_t \beta^t (q x_t^2 + r u_t^2)`, the
    value is :math:`P x^2` (+ const) and the optimal control is :math:`u = -K x`, where
    :math:`P > 0` solves

    .. math::

        P = q + \beta a^2 P - \frac{(\beta a b P)^2}{r + \beta b^2 P},
        \qquad K = \frac{\beta a b P}{r + \beta b^2 P}.

    Equivalently :math:`\beta b^2 P^2 + (r - \beta q b^2 - \beta a^2 r) P - q r = 0`;
    for the paper's task (``a = b = q = r = 1``): :math:`\beta P^2 + (1 - 2\beta) P - 1 = 0`.
    This is ``scipy.linalg.solve_discrete_are(sqrt(beta)*a, sqrt(beta)*b, q, r)``. The
    additive noise does not change :math:`P` or :math:`K`.

    Parameters
    ----------
    beta : float
        Discount factor in ``[0, 1)``.
    a, b : float
        Scalar dynamics ``x' = a x + b u + w``.
    q, r : float
        Positive state and control cost weights.

    Returns
    -------
    P : float
        The positive (stabilising) solution.
    K : float
        The optimal gain; the optimal control is ``u = -K x``. For ``beta = 0.99`` and the
        paper's task ``K = 0.6152512``.

    Raises
    ------
    ValueError
        If an argument is out of its domain, or the problem has no finite solution.
    """
    beta = _beta(beta)
    a = _real("a", a)
    b = _real("b", b)
    q = _real("q", q, low=0.0, low_open=True)
    r = _real("r", r, low=0.0, low_open=True)
    return _riccati(beta, a, b, q, r)


def riccati_residual(P, beta, a=1.0, b=1.0, q=1.0, r=1.0):
    r"""Residual of the discounted Riccati equation of :func:`discounted_riccati`.

    .. math::

        \mathrm{res}(P) = q + \beta a^2 P - \frac{(\beta a b P)^2}{r + \beta b^2 P} - P.

    Parameters
    ----------
    P : float or array_like
        Candidate solution(s); ``r + beta b^2 P`` must not vanish.
    beta, a, b, q, r : float
        As in :func:`discounted_riccati`. ``beta = 1`` is accepted here (the average-cost
        equation).

    Returns
    -------
    float or ndarray
        The residual, zero at a solution.
    """
    beta = _real("beta", beta, low=0.0, high=1.0)
    a = _real("a", a)
    b = _real("b", b)
    q = _real("q", q, low=0.0, low_open=True)
    r = _real("r", r, low=0.0, low_open=True)
    P = _float_array("P", P)
    res = q + beta * a * a * P - (beta * a * b * P) ** 2 / (r + beta * b * b * P) - P
    return _out(res)


def average_reward_gain() -> float:
    r"""Gain maximising the stationary average reward of the paper's task (``beta -> 1``).

    The stationary cost of :math:`u \sim N(\theta_1 x, \sigma_u^2)` is
    :math:`\sigma_u^2 + s^2 (1 + k^2)/(2k - k^2)` with :math:`k = -\theta_1`; setting its
    derivative to zero gives :math:`k^2 + k - 1 = 0`, the ``beta = 1`` Riccati equation
    :math:`P^2 - P - 1 = 0`, :math:`K = P/(1+P)`. So

    .. math::

        K = \frac{\sqrt 5 - 1}{2} = 0.6180340\ldots

    and the optimal average-reward policy is ``(theta0, theta1) = (0, -K)``, independent of
    :math:`\sigma_u^2` and :math:`\sigma_w^2`.

    Returns
    -------
    float
        :math:`K = (\sqrt5 - 1)/2`.
    """
    return _riccati(1.0, 1.0, 1.0, 1.0, 1.0)[1]


def optimal_params(beta) -> np.ndarray:
    r"""Optimal parameters ``(theta0, theta1) = (0, -K_beta)`` of the discounted task.

    :math:`K_\beta` solves the discounted Riccati equation of :func:`discounted_riccati` with
    ``a = b = q = r = 1``. The exploration noise of a linear Gaussian policy does not change the
    optimal mean, so this is optimal for the stochastic policy too.

    Parameters
    ----------
    beta : float
        Discount factor in ``[0, 1)``.

    Returns
    -------
    ndarray, shape (2,)
        ``[0.0, -K_beta]``.
    """
    _, K = discounted_riccati(beta)
    return np.array([0.0, -K])


def is_stable(theta1):
    r"""Whether the closed loop :math:`x' = (1 + \theta_1) x + \ldots` is stable.

    Stability means :math:`|1 + \theta_1| < 1`, i.e. :math:`-2 < \theta_1 < 0`.

    Parameters
    ----------
    theta1 : float or array_like
        Slope(s) of the policy mean.

    Returns
    -------
    bool or ndarray of bool
    """
    t = _float_array("theta1", theta1)
    out = (t > -2.0) & (t < 0.0)
    return bool(out) if out.ndim == 0 else out


# --------------------------------------------------------------------------------------
# stationary quantities
# --------------------------------------------------------------------------------------
def _moments(theta0, theta1, s2):
    t0 = _float_array("theta0", theta0)
    t1 = _float_array("theta1", theta1)
    if not np.all(np.isfinite(t0)):
        raise ParameterError(f"theta0 must be finite; got {theta0!r}")
    if not np.all((t1 > -2.0) & (t1 < 0.0)):
        raise ParameterError(
            "theta1 must be in (-2, 0) for the closed loop to have a stationary distribution; "
            f"got {theta1!r}"
        )
    a = 1.0 + t1
    mean = -t0 / t1
    var = s2 / (1.0 - a * a)
    return mean, var


def stationary_state_moments(theta0, theta1, sigma_u2=SIGMA_U2, sigma_w2=SIGMA_W2):
    r"""Mean and variance of the stationary state under the stochastic policy.

    The state follows :math:`x' = a x + \theta_0 + \varepsilon + w`, :math:`a = 1 + \theta_1`,
    so its stationary law is Gaussian with

    .. math::

        m = -\theta_0 / \theta_1, \qquad v = \frac{\sigma_u^2 + \sigma_w^2}{1 - a^2}.

    Parameters
    ----------
    theta0, theta1 : float or array_like
        Policy mean parameters (broadcast together).
    sigma_u2, sigma_w2 : float
        Exploration and transition noise variances.

    Returns
    -------
    mean, var : float or ndarray

    Raises
    ------
    ValueError
        If some ``theta1`` is outside ``(-2, 0)`` (no stationary distribution).
    """
    s2 = _sigma_u2(sigma_u2) + _sigma_w2(sigma_w2)
    mean, var = _moments(theta0, theta1, s2)
    mean, var = np.broadcast_arrays(mean, var)
    return _out(mean), _out(var)


def stationary_reward(theta0, theta1, c, sigma_u2=SIGMA_U2, sigma_w2=SIGMA_W2):
    r"""Stationary average reward :math:`\eta(\theta)` of the stochastic policy.

    .. math::

        \eta(\theta) = c - E[x^2] - E[u^2]
        = c - \sigma_u^2 - s^2 \frac{1 + \theta_1^2}{1 - a^2} - \left(\frac{\theta_0}{\theta_1}\right)^2,

    with :math:`s^2 = \sigma_u^2 + \sigma_w^2`, :math:`a = 1 + \theta_1`. This is exact for any
    :math:`\theta_0`: :math:`E[x^2] = v + m^2` with :math:`m = -\theta_0/\theta_1`, and the
    stationary mean action :math:`\theta_0 + \theta_1 m` is zero, so
    :math:`E[u^2] = \sigma_u^2 + \theta_1^2 v`. The maximum is at ``(0, -0.618034)`` where
    :math:`\eta^* = c - 1.713525` (for the default variances).

    Parameters
    ----------
    theta0, theta1 : float or array_like
        Policy mean parameters (broadcast together).
    c : float
        Reward offset.
    sigma_u2, sigma_w2 : float
        Exploration and transition noise variances.

    Returns
    -------
    float or ndarray

    Raises
    ------
    ValueError
        If some ``theta1`` is outside ``(-2, 0)``.
    """
    c = _real("c", c)
    su2 = _sigma_u2(sigma_u2)
    s2 = su2 + _sigma_w2(sigma_w2)
    mean, var = _moments(theta0, theta1, s2)
    t1 = np.asarray(theta1, dtype=float)
    return _out(c - su2 - (1.0 + t1 * t1) * var - mean * mean)


def mean_policy_cost(theta0, theta1, sigma_w2=SIGMA_W2):
    r"""Stationary cost :math:`E[x^2 + u^2]` of the mean policy :math:`u = \theta_0 + \theta_1 x`.

    With no exploration noise the chain is :math:`x' = a x + \theta_0 + w`, so

    .. math::

        E[x^2 + u^2] = \sigma_w^2 \frac{1 + \theta_1^2}{1 - a^2} + \left(\frac{\theta_0}{\theta_1}\right)^2,

    exact for any :math:`\theta_0` (the mean action is zero at stationarity, the mean state is
    :math:`-\theta_0/\theta_1`). The minimum is 0.40451 at :math:`\theta_1 = -0.618034`,
    :math:`\theta_0 = 0`.

    Parameters
    ----------
    theta0, theta1 : float or array_like
        Policy mean parameters (broadcast together).
    sigma_w2 : float
        Transition noise variance.

    Returns
    -------
    float or ndarray

    Raises
    ------
    ValueError
        If some ``theta1`` is outside ``(-2, 0)``; see :func:`excess_mean_policy_cost` for a
        version that returns ``inf`` instead.
    """
    s2 = _sigma_w2(sigma_w2)
    mean, var = _moments(theta0, theta1, s2)
    t1 = np.asarray(theta1, dtype=float)
    return _out((1.0 + t1 * t1) * var + mean * mean)


def excess_mean_policy_cost(theta0, theta1, beta, sigma_w2=SIGMA_W2):
    r"""Excess stationary cost of the mean policy over that of :func:`optimal_params`.

    .. math::

        \Delta(\theta) = C(\theta_0, \theta_1) - C(0, -K_\beta),

    with :math:`C` the :func:`mean_policy_cost`. Vectorised over ``theta0`` and ``theta1``
    (broadcast together). An unstable policy (``theta1`` outside ``(-2, 0)``) has infinite
    cost, so it gets ``+inf`` rather than NaN or an error (so does a non-finite ``theta0``).
    Because :math:`K_\beta` is the discounted gain, :math:`\Delta` can be slightly negative
    near :math:`\theta_1 = -0.618` (the average-cost optimum) when ``beta < 1``.

    Parameters
    ----------
    theta0, theta1 : float or array_like
        Policy mean parameters.
    beta : float
        Discount factor in ``[0, 1)`` defining the reference policy.
    sigma_w2 : float
        Transition noise variance.

    Returns
    -------
    float or ndarray
    """
    beta = _beta(beta)
    s2 = _sigma_w2(sigma_w2)
    t0 = _float_array("theta0", theta0)
    t1 = _float_array("theta1", theta1)
    t0, t1 = np.broadcast_arrays(t0, t1)
    stable = (t1 > -2.0) & (t1 < 0.0) & np.isfinite(t0)
    t1s = np.where(stable, t1, -1.0)
    t0s = np.where(stable, t0, 0.0)
    a = 1.0 + t1s
    cost = s2 * (1.0 + t1s * t1s) / (1.0 - a * a) + (t0s / t1s) ** 2
    opt = optimal_params(beta)
    a_opt = 1.0 + opt[1]
    ref = s2 * (1.0 + opt[1] ** 2) / (1.0 - a_opt * a_opt)
    return _out(np.where(stable, cost - ref, np.inf))


def excess_mean_policy_cost_mc(coef, beta, *, n_steps: int = 20000, burn_in: int = 500,
                               seed: int = 0, sigma_w2=SIGMA_W2, bound: float = 1e6):
    r"""Monte Carlo excess cost of polynomial mean policies over the optimal linear one.

    For policies ``u = sum_j coef_j x^j`` of any order on the pure LQG ``x' = x + u + w`` (no
    bounds, no exploration), the average of ``x^2 + u^2`` over ``n_steps`` steps after
    ``burn_in``, minus that of :func:`optimal_params` on the *same* noise (common random
    numbers: the difference of two near-equal policies has a far smaller error than either
    cost). A chain that overflows, or ends beyond ``|x| > bound``, has infinite cost. For linear policies the
    analytic :func:`excess_mean_policy_cost` is exact and should be preferred.

    Parameters
    ----------
    coef : array_like (B, k+1)
        Mean-action coefficients ``theta_0..theta_k`` of each policy.
    beta : float
        Discount of the reference policy (the Riccati gain).

    Returns
    -------
    excess : ndarray (B,)
    se : ndarray (B,)
        Batch-means standard error of the difference (20 batches).
    """
    from .._validation import Interval, check

    beta = _beta(beta)
    s2 = _sigma_w2(sigma_w2)
    check("n_steps", n_steps, Interval(20, None, integer=True))
    check("burn_in", burn_in, Interval(0, None, integer=True))
    coef = _float_array("coef", coef)
    if coef.ndim != 2:
        coef = np.atleast_2d(coef)
    opt = optimal_params(beta)
    ref = np.zeros((1, coef.shape[1])) if coef.shape[1] >= 2 else np.zeros((1, 2))
    ref[0, :2] = opt
    C = np.vstack([np.pad(coef, ((0, 0), (0, max(0, 2 - coef.shape[1])))), ref])
    w = np.sqrt(s2) * np.random.Generator(np.random.SFC64(seed)).standard_normal(burn_in + n_steps)
    B = C.shape[0]
    x, u, xx = np.zeros(B), np.empty(B), np.empty(B)
    cost = np.zeros((20, B))
    per = n_steps // 20
    cols = [np.ascontiguousarray(C[:, j]) for j in range(C.shape[1])]
    # in place, no masks: a diverging chain overflows to inf/nan and is flagged at the end
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(burn_in + 20 * per):
            np.copyto(u, cols[-1])  # Horner: the mean action sum_j coef_j x^j
            for c in cols[-2::-1]:
                u *= x
                u += c
            if t >= burn_in:
                acc = cost[(t - burn_in) // per]
                np.multiply(x, x, out=xx)
                acc += xx
                np.multiply(u, u, out=xx)
                acc += xx
            x += u
            x += w[t]
    alive = np.isfinite(x) & (np.abs(x) <= bound) & np.all(np.isfinite(cost), axis=0)
    cost /= per
    diff = cost[:, :-1] - cost[:, -1:]
    with np.errstate(invalid="ignore"):
        excess = np.where(alive[:-1], diff.mean(axis=0), np.inf)
        se = np.where(alive[:-1], diff.std(axis=0, ddof=1) / np.sqrt(20), np.inf)
    return excess, se


# --------------------------------------------------------------------------------------
# value function and the expected estimating function
# --------------------------------------------------------------------------------------
def _value_step(coef, beta, b0, b1, c, su2, s2):
    """One policy-evaluation backup V_h = E_u[r] + beta E[V_{h-1}(x')]."""
    alpha, gamma, delta = coef
    a = 1.0 + b1
    new_alpha = -(1.0 + b1 * b1) + beta * alpha * a * a
    new_gamma = -2.0 * b0 * b1 + beta * (2.0 * alpha * a * b0 + gamma * a)
    new_delta = c - su2 - b0 * b0 + beta * (alpha * (b0 * b0 + s2) + gamma * b0 + delta)
    return new_alpha, new_gamma, new_delta


def policy_value_coefficients(
    behaviour, beta, c, horizon=None, sigma_u2=SIGMA_U2, sigma_w2=SIGMA_W2
):
    r"""Coefficients of the quadratic value function of a linear Gaussian policy.

    For the policy :math:`u \sim N(b_0 + b_1 x, \sigma_u^2)` the expected discounted return
    from state :math:`x`, :math:`V(x) = E[\sum_{j \ge 1} \beta^{j-1} r_j \mid x_1 = x]`, is
    :math:`V(x) = \alpha x^2 + \gamma x + \delta`. Policy evaluation
    :math:`V = E_u[r] + \beta E[V(x')]`, with :math:`x' \sim N(a x + b_0, s^2)`,
    :math:`a = 1 + b_1`, :math:`E_u[r] = c - \sigma_u^2 - b_0^2 - 2 b_0 b_1 x - (1 + b_1^2) x^2`,
    gives by matching coefficients

    .. math::

        \alpha = \frac{-(1 + b_1^2)}{1 - \beta a^2}, \quad
        \gamma = \frac{2 b_0 (\beta \alpha a - b_1)}{1 - \beta a}, \quad
        \delta = \frac{c - \sigma_u^2 - b_0^2 + \beta(\alpha (b_0^2 + s^2) + \gamma b_0)}{1 - \beta}.

    With ``horizon = h`` the value of the ``h`` remaining rewards, :math:`V_h`, is obtained by
    the same backup iterated ``h`` times from :math:`V_0 = 0`.

    Parameters
    ----------
    behaviour : array_like, shape (2,)
        ``(b0, b1)``; ``b1`` must be in ``(-2, 0)``.
    beta : float
        Discount factor in ``[0, 1)``.
    c : float
        Reward offset.
    horizon : int or None
        ``None`` for the infinite-horizon value, else the number of rewards summed.
    sigma_u2, sigma_w2 : float
        Noise variances.

    Returns
    -------
    tuple of float
        ``(alpha, gamma, delta)``.
    """
    b0, b1 = _params("behaviour", behaviour, stable=True)
    beta = _beta(beta)
    c = _real("c", c)
    su2 = _sigma_u2(sigma_u2)
    s2 = su2 + _sigma_w2(sigma_w2)
    horizon = _horizon(horizon)
    if horizon is None:
        a = 1.0 + b1
        alpha = -(1.0 + b1 * b1) / (1.0 - beta * a * a)
        gamma = 2.0 * b0 * (beta * alpha * a - b1) / (1.0 - beta * a)
        delta = (c - su2 - b0 * b0 + beta * (alpha * (b0 * b0 + s2) + gamma * b0)) / (1.0 - beta)
        return float(alpha), float(gamma), float(delta)
    coef = (0.0, 0.0, 0.0)
    for _ in range(horizon):
        coef = _value_step(coef, beta, b0, b1, c, su2, s2)
    return tuple(float(v) for v in coef)


class ExpectedMoments(NamedTuple):
    r"""The two moments that make up the expected estimating function.

    ``G(theta) = (q_u_phi - q_phi_phi @ theta) / sigma_u2``.
    """

    #: :math:`E[Q \phi \phi^\top]`, shape (2, 2).
    q_phi_phi: np.ndarray
    #: :math:`E[Q u \phi]`, shape (2,).
    q_u_phi: np.ndarray


def _averaged_value_coefficients(b0, b1, beta, c, horizon, su2, s2):
    """(alpha, gamma, delta) of V (infinite horizon) or of (1/n) sum_{h=0}^{n-1} V_h."""
    if horizon is None:
        a = 1.0 + b1
        alpha = -(1.0 + b1 * b1) / (1.0 - beta * a * a)
        gamma = 2.0 * b0 * (beta * alpha * a - b1) / (1.0 - beta * a)
        delta = (c - su2 - b0 * b0 + beta * (alpha * (b0 * b0 + s2) + gamma * b0)) / (1.0 - beta)
        return alpha, gamma, delta
    coef = (0.0, 0.0, 0.0)
    total = np.zeros(3)
    for _ in range(horizon):
        total += coef  # V_0, ..., V_{n-1}
        coef = _value_step(coef, beta, b0, b1, c, su2, s2)
    return tuple(total / horizon)


def expected_moments(behaviour, beta, c, horizon=None, sigma_u2=SIGMA_U2, sigma_w2=SIGMA_W2):
    r"""Exact :math:`E[Q \phi\phi^\top]` and :math:`E[Q u \phi]` under the behaviour policy.

    The expectation is over :math:`x \sim \mu_{\theta'}` (the stationary law of
    :func:`stationary_state_moments`), :math:`u \sim \pi_{\theta'}(\cdot\mid x)` and the
    future of the chain, with :math:`\phi(x) = (1, x)`. Conditioning on :math:`(x, u)`,

    .. math::

        E[Q \mid x, u] = Q(x, u) = c - x^2 - u^2
            + \beta\left(\alpha ((x + u)^2 + \sigma_w^2) + \gamma (x + u) + \delta\right),

    with :math:`(\alpha, \gamma, \delta)` from :func:`policy_value_coefficients`. The moments
    are then Gaussian expectations of degree-4 polynomials in :math:`(x, u)`, computed exactly
    with a tensor Gauss-Hermite rule (4 nodes per coordinate, exact up to degree 7).

    With ``horizon = n``, the sequence :math:`x_{1:n}` starts from stationarity and
    :math:`Q_i = \sum_{j=i}^n \beta^{j-i} r_j` holds the :math:`n - i + 1` remaining rewards;
    the moments returned are the averages :math:`\frac1n \sum_{i=1}^n E[Q_i \phi_i\phi_i^\top]`
    and :math:`\frac1n \sum_{i=1}^n E[Q_i u_i \phi_i]`, i.e. the expectation of the sample
    estimating equation (7) divided by :math:`n`. Since each :math:`E[Q_i \cdot]` is linear in
    the value coefficients of :math:`V_{n-i}`, they are averaged first.

    Parameters
    ----------
    behaviour : array_like, shape (2,)
        Behaviour parameters ``(theta0', theta1')``; ``theta1'`` in ``(-2, 0)``.
    beta : float
        Discount factor in ``[0, 1)``.
    c : float
        Reward offset.
    horizon : int or None
        Sequence length ``n``; ``None`` for untruncated :math:`Q` (eq. 8).
    sigma_u2, sigma_w2 : float
        Noise variances.

    Returns
    -------
    ExpectedMoments
        ``(q_phi_phi, q_u_phi)``.
    """
    b0, b1 = _params("behaviour", behaviour, stable=True)
    beta = _beta(beta)
    c = _real("c", c)
    su2 = _sigma_u2(sigma_u2)
    sw2 = _sigma_w2(sigma_w2)
    s2 = su2 + sw2
    horizon = _horizon(horizon)
    alpha, gamma, delta = _averaged_value_coefficients(b0, b1, beta, c, horizon, su2, s2)

    mean, var = _moments(b0, b1, s2)
    x = float(mean) + math.sqrt(float(var)) * _GH_NODES[:, None]
    u = b0 + b1 * x + math.sqrt(su2) * _GH_NODES[None, :]
    w = _GH_WEIGHTS[:, None] * _GH_WEIGHTS[None, :]
    y = x + u
    q = c - x * x - u * u + beta * (alpha * (y * y + sw2) + gamma * y + delta)
    e = lambda f: float(np.sum(w * f))  # noqa: E731
    eq, eqx, eqxx = e(q), e(q * x), e(q * x * x)
    equ, equx = e(q * u), e(q * u * x)
    q_phi_phi = np.array([[eq, eqx], [eqx, eqxx]])
    q_u_phi = np.array([equ, equx])
    return ExpectedMoments(q_phi_phi, q_u_phi)


def expected_estimating_function(
    theta, behaviour, beta, c, horizon=None, sigma_u2=SIGMA_U2, sigma_w2=SIGMA_W2
) -> np.ndarray:
    r"""Expected WLPS estimating function :math:`G(\theta; \theta')` (eq. 8 of the paper).

    .. math::

        G(\theta; \theta') = E^{\pi_{\theta'}}_{x_1 \sim \mu_{\theta'}}
            \left[ Q_1^\beta \, \psi_\theta(x_1, u_1) \right],
        \qquad \psi_\theta(x, u) = \frac{(u - \theta^\top \phi(x))\, \phi(x)}{\sigma_u^2},

    with :math:`Q_1^\beta = \sum_{j \ge 1} \beta^{j-1} r_j` along the behaviour chain. It is
    affine in :math:`\theta`:

    .. math::

        G(\theta; \theta') = \left(E[Q u \phi] - E[Q \phi\phi^\top]\, \theta\right) / \sigma_u^2,

    with the moments of :func:`expected_moments`. With ``horizon = n`` it is
    :math:`\frac1n \sum_{i=1}^n E[Q_i \psi_\theta(x_i, u_i)]` for a length-``n`` sequence
    started from stationarity. At :math:`\theta = \theta'` the score has mean zero, so
    :math:`G(\theta'; \theta')` does not depend on ``c``.

    Parameters
    ----------
    theta : array_like, shape (2,) or (..., 2)
        Parameters ``(theta0, theta1)`` at which the score is evaluated.
    behaviour : array_like, shape (2,)
        Behaviour parameters ``(theta0', theta1')`` generating the data; ``theta1'`` in ``(-2, 0)``.
    beta : float
        Discount factor in ``[0, 1)``.
    c : float
        Reward offset.
    horizon : int or None
        Sequence length; ``None`` for untruncated :math:`Q`.
    sigma_u2, sigma_w2 : float
        Noise variances.

    Returns
    -------
    ndarray, shape like ``theta``
        Components in the order ``(theta0, theta1)``.
    """
    th = _float_array("theta", theta)
    if th.ndim == 0 or th.shape[-1] != 2:
        raise ParameterError(
            f"theta must have shape (2,) or (..., 2) as (theta0, theta1); got shape {th.shape}"
        )
    if not np.all(np.isfinite(th)):
        raise ParameterError(f"theta must be finite; got {theta!r}")
    su2 = _sigma_u2(sigma_u2)
    m = expected_moments(behaviour, beta, c, horizon, su2, sigma_w2)
    return (m.q_u_phi - th @ m.q_phi_phi.T) / su2


def wlps_root(behaviour, beta, c, horizon=None, sigma_u2=SIGMA_U2, sigma_w2=SIGMA_W2) -> np.ndarray:
    r"""The population WLPS update :math:`\bar\theta` solving :math:`G(\bar\theta; \theta') = 0`.

    .. math::

        \bar\theta = E[Q \phi\phi^\top]^{-1} E[Q u \phi].

    This is the limit in probability of one WLPS iteration from the behaviour parameters
    (Lemma 2). It depends on ``c``; it is the maximiser of the expected weighted
    log-likelihood only when :math:`E[Q\phi\phi^\top]` is positive definite (``c`` large enough
    that the weights are positive).

    Parameters
    ----------
    behaviour : array_like, shape (2,)
        Behaviour parameters ``(theta0', theta1')``; ``theta1'`` in ``(-2, 0)``.
    beta, c, horizon, sigma_u2, sigma_w2
        As in :func:`expected_estimating_function`.

    Returns
    -------
    ndarray, shape (2,)

    Raises
    ------
    ValueError
        If :math:`E[Q\phi\phi^\top]` is singular (e.g. ``c`` such that :math:`Q` averages to 0).
    """
    m = expected_moments(behaviour, beta, c, horizon, sigma_u2, sigma_w2)
    A = m.q_phi_phi
    if np.linalg.cond(A) > 1e12:
        raise ParameterError(
            f"E[Q phi phi^T] is singular for c={c!r}, behaviour={np.asarray(behaviour).tolist()}; "
            "choose c so that the weights Q are bounded away from zero"
        )
    return np.linalg.solve(A, m.q_u_phi)


def wlps_fixed_point(beta, c=0.0, horizon=None, sigma_u2=SIGMA_U2, sigma_w2=SIGMA_W2) -> np.ndarray:
    r"""Fixed point of the population WLPS map: :math:`G(\theta^\dagger; \theta^\dagger) = 0`.

    Equivalently ``wlps_root(theta) == theta`` wherever :math:`E[Q\phi\phi^\top]` is
    invertible. Since :math:`E_{\pi_\theta}[\psi_\theta \mid x] = 0`, adding a constant to the
    reward does not change :math:`G(\theta;\theta)`: the fixed point does not depend on ``c``.
    By the symmetry :math:`x \to -x` the fixed point has :math:`\theta_0 = 0`, and
    :math:`\theta_1` solves the scalar equation
    :math:`E[Q\,(u - \theta_1 x)\, x] = \sigma_u^2 E[x\, \partial_u Q(x, u)] = 0` (Stein's
    lemma), found here by Brent's method on ``(-2, 0)``.

    For infinite horizon :math:`E[x\,\partial_u Q] \propto -\theta_1 + \beta\alpha(1 + \theta_1)`,
    whose root satisfies the Riccati equation: :math:`\theta^\dagger = (0, -K_\beta)` exactly
    (policy iteration's fixed point). With ``horizon = 200`` and ``beta = 0.99`` it moves to
    about ``(0, -0.61386)``.

    Parameters
    ----------
    beta : float
        Discount factor in ``[0, 1)``.
    c : float
        Reward offset (accepted for symmetry with the other functions; it has no effect).
    horizon : int or None
        Sequence length; ``None`` for untruncated :math:`Q`.
    sigma_u2, sigma_w2 : float
        Noise variances.

    Returns
    -------
    ndarray, shape (2,)
        ``[0.0, theta1_dagger]``.

    Raises
    ------
    RuntimeError
        If no sign change of the scalar equation is found on ``(-2, 0)``.
    """
    beta = _beta(beta)
    c = _real("c", c)
    horizon = _horizon(horizon)
    su2 = _sigma_u2(sigma_u2)
    sw2 = _sigma_w2(sigma_w2)

    def g(t1: float) -> float:
        th = np.array([0.0, t1])
        return float(expected_estimating_function(th, th, beta, c, horizon, su2, sw2)[1])

    grid = np.linspace(-1.995, -0.005, 399)
    vals = np.array([g(t) for t in grid])
    # The policy-gradient-like G is positive for too-strong gains and negative for too-weak
    # ones; take the + to - sign change (the attracting root).
    idx = np.flatnonzero((vals[:-1] > 0.0) & (vals[1:] <= 0.0))
    if idx.size == 0:
        raise RuntimeError(
            "wlps_fixed_point: no sign change of G(theta; theta) on theta1 in (-2, 0)"
        )
    i = idx[np.argmin(np.abs(grid[idx] + 0.6))] if idx.size > 1 else idx[0]
    from scipy import optimize  # here, not at import: scipy.optimize costs 0.25 s of every CLI run

    t1 = optimize.brentq(
        g, grid[i], grid[i + 1], xtol=1e-14, rtol=4 * np.finfo(float).eps, maxiter=200
    )
    return np.array([0.0, t1])
