r"""Model-based and hybrid (doubly robust) WLPS (section 5.1), as configurations of ProximalWLPS.

Model-free WLPS solves the sample estimating equation (7), :math:`\sum_i w_i \psi_\theta(x_i, u_i) = 0`.
Model-based WLPS (eq. 14) replaces the sample by its expectation under a fitted transition model
:math:`p_{\hat\kappa}` (eq. 13, :mod:`wlps.models`). Here the expectation is taken over the
actions and the future given the visited states :math:`x_i`:

.. math::

    g_{\mathrm{MB}}(\theta) = \sum_i E_{u \sim \pi_{\theta'}(\cdot|x_i)}\big[\hat A(x_i, u)\, \psi_\theta(x_i, u)\big],
    \qquad \hat A(x, u) = \hat Q(x, u) - E_{u \sim \pi_{\theta'}}[\hat Q(x, u)],

with :math:`\hat Q` the action value of the behaviour policy :math:`\pi_{\theta'}` under the
fitted model. The hybrid is the doubly robust estimating function

.. math::

    g_{\mathrm{DR}}(\theta) = \sum_i \big(A_i - \hat A(x_i, u_i)\big)\, \psi_\theta(x_i, u_i)
        + \sum_i E_{u \sim \pi_{\theta'}}\big[\hat A(x_i, u)\, \psi_\theta(x_i, u)\big],

with :math:`A_i` the model-free weights (:class:`~wlps.search.weightings.Advantages`). Because
:math:`u_i \sim \pi_{\theta'}(\cdot|x_i)`, the two :math:`\hat A` terms have the same conditional
expectation for every :math:`\theta`: :math:`E[g_{\mathrm{DR}}] = E[g_{\mathrm{MF}}]` whatever
:math:`\hat Q` is (consistent when the model is wrong), and when :math:`\hat A` is the true
advantage the first term keeps only the noise of the returns (smaller variance). Using
advantages rather than :math:`Q` changes neither: :math:`E_u[b(x)\psi_{\theta'}] = 0`.

**Closed form.** The expectation over ``u`` is exact on :func:`action_nodes`: for a Gaussian
policy with diagonal covariance, the ``2 d_u`` points :math:`\mu(x) \pm \sqrt{d_u}\,\sigma_k e_k`
with weights :math:`1/(2 d_u)` integrate every polynomial of degree <= 3 in ``u`` exactly, and
:math:`\hat A \psi_\theta` has degree 3 when :math:`\hat Q` is quadratic in ``u`` (a linear-Gaussian
model with a quadratic reward: :func:`model_q`; for a :math:`\hat Q` of higher degree in ``u``,
e.g. a polynomial model through :func:`simulated_q`, the nodes are a degree-3 rule, no longer
exact). So the model term is a
weighted likelihood on pseudo-samples ``(x_i, node)`` with weights
:math:`\hat A(x_i, \mathrm{node}) / (2 d_u)`, and every estimator here is a weighted MLE on an
augmented sample: the step of :class:`~wlps.search.proximal.ProximalWLPS`
(:func:`~wlps.search.proximal.gaussian_proximal_step`), with the same proximal metric and
step-size rule ``C = kappa sd(A)`` (or its KL target ``kl``). The three learners differ only in their estimating function.

The literal eq. (14), with the states also drawn from the model, is :func:`eq14_root`
(vectorised simulated sequences).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._validation import (check_beta, 
    Interval,
    NonFiniteError,
    OneOf,
    ParameterError,
    ParameterTypeError,
    ShapeError,
    check,
    check_finite,
    check_kwargs,
)
from ..features.maps import Identity, Polynomial, as_states
from ..models.dynamics import DynamicsFitResult, GaussianDynamics, LinearDynamics, transitions
from ..returns import discounted_returns
from .proximal import RECOMMENDED, ProximalWLPS, gaussian_proximal_step, weight_scale

__all__ = ["QuadraticReward", "LQActionValue", "model_q", "simulated_q", "action_nodes",
           "ModelCritic", "ModelBasedWLPS", "ESTIMATORS", "eq14_root", "linear_policy", "augmented_sample"]

#: The estimating functions of :class:`ModelBasedWLPS`.
ESTIMATORS = ("model_free", "model_based", "hybrid")


@dataclass(frozen=True, eq=False)
class QuadraticReward:
    """The known reward ``r(x, u) = c - x^T Q x - u^T R u`` that eq. (14) integrates.

    ``Q`` (d_x, d_x) and ``R`` (d_u, d_u); scalars are 1 x 1. :meth:`from_task` reads it from an
    :class:`~wlps.envs.lqg.LQGTask` (an action bound there is ignored: the model assumes the
    action is applied as drawn) or an :class:`~wlps.envs.lqr.LQRTask`.
    """

    Q: np.ndarray = 1.0
    R: np.ndarray = 1.0
    c: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "Q", np.atleast_2d(np.asarray(self.Q, dtype=float)))
        object.__setattr__(self, "R", np.atleast_2d(np.asarray(self.R, dtype=float)))
        check("c", self.c, Interval(None, None))
        check_finite("Q", self.Q)
        check_finite("R", self.R)

    @classmethod
    def from_task(cls, task) -> "QuadraticReward":
        if hasattr(task, "Q") and hasattr(task, "R"):
            return cls(task.Q, task.R, float(task.reward_offset))
        return cls(1.0, 1.0, float(task.reward_offset))

    def __call__(self, X, U) -> np.ndarray:
        """``r(x_i, u_i)`` for ``X`` (..., d_x), ``U`` (..., d_u): shape (...)."""
        X = np.asarray(X, dtype=float)
        U = np.asarray(U, dtype=float)
        return (self.c - np.einsum("...i,ij,...j->...", X, self.Q, X)
                - np.einsum("...i,ij,...j->...", U, self.R, U))


def linear_policy(model, params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(K (d_u, d_x), k (d_u,), S (d_u, d_u))`` of a policy ``u ~ N(k + K x, S)``.

    ``model`` must be a :class:`~wlps.policies.LinearGaussianPolicy` on ``Identity(bias=True)``
    or ``Polynomial(order=1)`` features (mean affine in x).
    """
    f = model.features
    if not ((isinstance(f, Identity) and f.bias) or (isinstance(f, Polynomial) and f.order == 1)):
        raise ParameterTypeError(
            f"the closed form needs a policy mean affine in x (features Polynomial(1) or "
            f"Identity(bias=True)); got {f!r}. Use simulated_q for other policies.")
    Theta, var = model.split(params)
    return Theta[1:].T.copy(), Theta[0].copy(), np.diag(var)


@dataclass(frozen=True, eq=False)
class LQActionValue:
    r"""The action value :math:`\hat Q(x, u) = r(x, u) + \beta E[V(x')]` of a linear policy under a
    linear-Gaussian model ``x' = A x + B u + b + w``, ``w ~ N(0, W)``; quadratic in ``(x, u)``.

    ``V(x) = x^T V_2 x + v_1^T x + v_0`` is the policy's discounted value under the model
    (:func:`wlps.envs.lqr_truth.policy_value`), so
    :math:`E[V(x')] = m^\top V_2 m + v_1^\top m + v_0 + \operatorname{tr}(V_2 W)`, :math:`m = A x + B u + b`.
    """

    A: np.ndarray
    B: np.ndarray
    b: np.ndarray
    W: np.ndarray
    V2: np.ndarray
    v1: np.ndarray
    v0: float
    reward: QuadraticReward
    beta: float

    def value(self, X) -> np.ndarray:
        """``V(x)`` for ``X`` (..., d_x)."""
        X = np.asarray(X, dtype=float)
        return np.einsum("...i,ij,...j->...", X, self.V2, X) + X @ self.v1 + self.v0

    def __call__(self, X, U) -> np.ndarray:
        """``Q_hat(x_i, u_i)`` for ``X`` (..., d_x), ``U`` (..., d_u): shape (...)."""
        X = np.asarray(X, dtype=float)
        U = np.asarray(U, dtype=float)
        m = X @ self.A.T + U @ self.B.T + self.b
        EV = self.value(m) + float(np.trace(self.V2 @ self.W))
        return self.reward(X, U) + self.beta * EV


def model_q(fit: DynamicsFitResult, reward: QuadraticReward, policy, params, beta: float) -> LQActionValue:
    r"""Closed-form :math:`\hat Q` of the behaviour policy under a fitted linear-Gaussian model.

    The intercept ``b`` of the model is folded into an augmented state ``(x, 1)`` so that
    :func:`wlps.envs.lqr_truth.policy_value` (Lyapunov equation of the discounted closed loop)
    gives the value; the constant coordinate has eigenvalue 1, which the discount makes stable.

    Raises
    ------
    NonFiniteError
        If ``sqrt(beta) (A + B K)`` of the fitted model is not stable: the policy's discounted
        value under the model is infinite (a search stops with "diverged").
    """
    from ..envs import lqr_truth

    check_beta(beta)
    A, B, b = fit.linear_system()
    K, k, S = linear_policy(policy, params)
    d_x, d_u = B.shape
    if K.shape != (d_u, d_x):
        raise ShapeError(f"the policy acts on {K.shape[1]} states and {K.shape[0]} actions; the model "
                         f"has d_x = {d_x}, d_u = {d_u}.")
    W = fit.noise_cov
    Aa = np.block([[A, b[:, None]], [np.zeros((1, d_x)), np.ones((1, 1))]])
    Ba = np.vstack([B, np.zeros((1, d_u))])
    Qa = np.zeros((d_x + 1, d_x + 1))
    Qa[:d_x, :d_x] = reward.Q
    Wa = np.zeros((d_x + 1, d_x + 1))
    Wa[:d_x, :d_x] = W
    rho = lqr_truth.spectral_radius(math.sqrt(beta) * (A + B @ K))
    if not rho < 1.0:
        raise NonFiniteError(
            f"the policy's discounted value under the fitted model is infinite (spectral radius of "
            f"sqrt(beta)(A + B K) is {rho:.4g}); the model or the policy is unstable.")
    V = lqr_truth.policy_value(Aa, Ba, Qa, reward.R, np.hstack([K, k[:, None]]), np.zeros(d_u), S, Wa,
                               beta, reward.c)
    V2 = V.quadratic[:d_x, :d_x]
    v1 = 2.0 * V.quadratic[:d_x, d_x] + V.linear[:d_x]
    v0 = float(V.quadratic[d_x, d_x] + V.linear[d_x] + V.constant)
    return LQActionValue(A, B, b, W, V2, v1, v0, reward, float(beta))


def simulated_q(fit: DynamicsFitResult, reward, policy, params, beta: float, X, U, *, horizon: int = 300,
                n_rollouts: int = 32, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    r"""Monte Carlo :math:`\hat Q(x_i, u_i) = r(x_i, u_i) + E[\sum_{j \ge 1} \beta^j r_j]` under any fitted model.

    From every pair ``(x_i, u_i)``, ``n_rollouts`` futures of ``horizon`` steps are simulated
    at once (vectorised over pairs and rollouts) with the fitted model (:meth:`DynamicsFitResult.sample`)
    and the behaviour policy ``policy.bind(params)``; the truncation leaves out
    :math:`\beta^{\mathrm{horizon}+1}`-discounted rewards.

    Parameters
    ----------
    X : (n, d_x), U : (n, d_u)
    horizon : int >= 1
    n_rollouts : int >= 2
    rng : numpy.random.Generator

    Returns
    -------
    q : (n,) the Monte Carlo means, se : (n,) their standard errors.
    """
    check_beta(beta)
    check("horizon", horizon, Interval(1, None, integer=True))
    check("n_rollouts", n_rollouts, Interval(2, None, integer=True))
    X = as_states(X, fit.model.d_x)
    U = np.asarray(U, dtype=float).reshape(X.shape[0], -1)
    n, R = X.shape[0], n_rollouts
    x = np.repeat(X, R, axis=0)
    u = np.repeat(U, R, axis=0)
    total = np.zeros(n * R)
    disc = 1.0
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(horizon):
            x = fit.sample(x, u, rng)
            u = policy.sample(params, x, rng)
            disc *= beta
            total += disc * reward(x, u)
    total = total.reshape(n, R)
    check_finite("simulated returns", total, "The fitted model diverges under this policy.")
    return reward(X, U) + total.mean(axis=1), total.std(axis=1, ddof=1) / math.sqrt(R)


def action_nodes(policy, params, X) -> tuple[np.ndarray, np.ndarray]:
    r"""Cubature nodes of :math:`u \sim \pi_\theta(\cdot|x_i)` exact for polynomials of degree <= 3.

    For :math:`u \sim N(\mu(x), \mathrm{diag}(\sigma^2))`: the ``2 d_u`` points
    :math:`\mu(x) \pm \sqrt{d_u}\, \sigma_k e_k`, each with weight :math:`1/(2 d_u)`.

    Returns
    -------
    nodes : (n, 2 d_u, d_u), weights : (2 d_u,)
    """
    mu = policy.mean(params, X)
    _, var = policy.split(params)
    d_u = mu.shape[1]
    offsets = np.concatenate([np.diag(np.sqrt(d_u * var)), -np.diag(np.sqrt(d_u * var))])  # (2d_u, d_u)
    return mu[:, None, :] + offsets[None], np.full(2 * d_u, 1.0 / (2 * d_u))


@dataclass(frozen=True)
class ModelCritic:
    r"""Fits the transition model (eq. 13) on the recent batches and returns :math:`\hat Q` of the
    behaviour policy under it.

    Parameters
    ----------
    reward : QuadraticReward
        The known reward of the task.
    beta : float in [0, 1)
    dynamics : GaussianDynamics
        Default ``LinearDynamics()`` (1-D).
    memory : int >= 1 or None
        Fit on the last ``memory`` batches (None: all of them).
    method : {"closed_form", "simulated"}
        :func:`model_q` (linear dynamics, affine policy) or :func:`simulated_q` (any model;
        slower).
    horizon, n_rollouts : int
        Of :func:`simulated_q`.
    """

    reward: QuadraticReward
    beta: float = 0.99
    dynamics: GaussianDynamics = LinearDynamics()
    memory: int | None = None
    method: str = "closed_form"
    horizon: int = 300
    n_rollouts: int = 32

    def __post_init__(self):
        check_beta(self.beta)
        check("method", self.method, OneOf(("closed_form", "simulated")))
        if self.memory is not None:
            check("memory", self.memory, Interval(1, None, integer=True), "Use None for all batches.")
        if not isinstance(self.dynamics, GaussianDynamics):
            raise ParameterTypeError(
                f"dynamics must be a wlps.models.GaussianDynamics such as LinearDynamics(); got "
                f"{type(self.dynamics).__name__}.")
        if self.method == "closed_form" and not isinstance(self.dynamics, LinearDynamics):
            raise ParameterError("method 'closed_form' needs LinearDynamics; use method='simulated' "
                                 f"for {type(self.dynamics).__name__}.")

    def fit(self, batches) -> DynamicsFitResult:
        """The model fitted on the last ``memory`` of ``batches`` (Batches, or the
        ``(X, U, X_next)`` triples of :func:`~wlps.models.transitions`)."""
        keep = list(batches)[-self.memory:] if self.memory is not None else list(batches)
        parts = [b if isinstance(b, tuple) else transitions(b) for b in keep]
        return self.dynamics.fit(*(np.concatenate([p[k] for p in parts]) for k in range(3)))

    def q(self, fit: DynamicsFitResult, policy, params, rng=None):
        """``Q_hat`` as a callable ``(X (..., d_x), U (..., d_u)) -> (...)``."""
        if self.method == "closed_form":
            return model_q(fit, self.reward, policy, params, self.beta)
        if rng is None:
            raise ParameterError("rng must be a numpy Generator for method 'simulated'.")

        def q(X, U):
            X = np.asarray(X, dtype=float)
            lead = X.shape[:-1]
            vals, _ = simulated_q(fit, self.reward, policy, params, self.beta,
                                  X.reshape(-1, X.shape[-1]), np.asarray(U).reshape(-1, fit.model.d_u),
                                  horizon=self.horizon, n_rollouts=self.n_rollouts, rng=rng)
            return vals.reshape(lead)

        return q


def _pseudo_sample(policy, params, X, U, q, center: bool = True):
    """The model part of the estimating functions on arrays.

    Returns ``(nodes (n, m, d_u), node_weights (n, m), q_hat (n,))``: the cubature nodes of
    :func:`action_nodes` with the weights ``A_hat(x_i, node) / m`` and ``A_hat(x_i, u_i)`` at the
    observed actions, ``A_hat = Q_hat - E_u Q_hat`` (``center=False``: ``Q_hat`` itself).
    """
    nodes, w = action_nodes(policy, params, X)
    n, m, d_u = nodes.shape
    Xr = np.broadcast_to(X[:, None, :], (n, m, X.shape[1]))
    both = q(np.concatenate([Xr, X[:, None, :]], axis=1),
             np.concatenate([nodes, U[:, None, :]], axis=1))  # one call: (n, m + 1)
    check_finite("Q_hat", both, "The fitted model's action value is not finite.")
    v = both[:, :m] @ w if center else np.zeros(n)  # E_u[Q_hat(x_i, u)], exact for Q_hat quadratic in u
    return nodes, (both[:, :m] - v[:, None]) * w, both[:, m] - v


def augmented_sample(policy, params, X, U, weights, q, estimator: str = "hybrid", *, center: bool = True):
    r"""The sample whose weighted likelihood has the model-based or the hybrid estimating function.

    Parameters
    ----------
    policy : LinearGaussianPolicy
    params : the behaviour parameters :math:`	heta'` that drew ``U``.
    X : (n, d_x), U : (n, d_u)
    weights : (n,) or None
        The model-free weights ``w_i`` (``Q_i^beta`` or advantages); unused by "model_based".
    q : callable(X (..., d_x), U (..., d_u)) -> (...)
        :math:`\hat Q`, e.g. :func:`model_q`; it must not depend on ``U`` (fit it on other data)
        for the hybrid to be exactly unbiased.
    estimator : {"model_based", "hybrid"}
    center : bool
        Use :math:`\hat A = \hat Q - E_u \hat Q` (True) or :math:`\hat Q` (False, the issue's form
        for ``Q`` weights); both give the same expected estimating function.

    Returns
    -------
    X_aug (N, d_x), U_aug (N, d_u), w_aug (N,)
        :math:`\sum_j w_j \psi_	heta(x_j, u_j)` over these rows is the model-based sum
        :math:`\sum_i E_u[\hat A \psi_	heta]` ("model_based") or the doubly robust
        :math:`\sum_i (w_i - \hat A_i) \psi_	heta(x_i, u_i) + \sum_i E_u[\hat A \psi_	heta]`
        ("hybrid"), for every :math:`	heta`.
    """
    check("estimator", estimator, OneOf(("model_based", "hybrid")))
    X = as_states(X)
    U = np.asarray(U, dtype=float).reshape(X.shape[0], -1)
    nodes, wn, a_hat = _pseudo_sample(policy, params, X, U, q, center)
    n, m, d_u = nodes.shape
    Xn = np.repeat(X, m, axis=0)
    if estimator == "model_based":
        return Xn, nodes.reshape(-1, d_u), wn.ravel()
    w = np.asarray(weights, dtype=float)
    if w.shape != (n,):
        raise ShapeError(f"weights must have one entry per row ({n},); got {w.shape}.")
    return (np.concatenate([X, Xn]), np.concatenate([U, nodes.reshape(-1, d_u)]),
            np.concatenate([w - a_hat, wn.ravel()]))


class ModelBasedWLPS(ProximalWLPS):
    """ProximalWLPS with a model-free, model-based or hybrid (doubly robust) estimating function.

    The update is :func:`~wlps.search.proximal.gaussian_proximal_step` (the recommended learner's
    step) on an augmented sample (module docstring):

    - ``"model_free"``: rows ``(x_i, u_i)`` with weights ``A_i``: :class:`ProximalWLPS`'s own
      update (any policy it takes);
    - ``"model_based"``: rows ``(x_i, node)`` with weights ``A_hat(x_i, node) / m``;
    - ``"hybrid"``: both, the real rows with weights ``A_i - A_hat(x_i, u_i)``, with ``Q_hat``
      from a model fitted on the *earlier* batches only (cross-fitting: ``Q_hat`` does not
      depend on the current actions, so the estimating function is exactly unbiased); at the
      first iteration there is no model and the step is the model-free one.

    The model-based learner fits its model on the last ``critic.memory`` batches including the
    current one.

    The proximal strength is the rule of :class:`ProximalWLPS`, ``C = kappa sd(A)`` with ``A``
    the model-free weights, spread over the augmented rows, for all three: they differ only in
    their estimating function (the model-based one uses the returns for nothing else). Scaling
    the model-based step by the sd of its own ``A_hat`` instead (which carries no return noise,
    so the steps are larger) was tried: on a 2-D LQR with a marginally stable mode it jumped to
    an offset of 86 at the third iteration.

    Parameters
    ----------
    model : LinearGaussianPolicy
        Fixed variance.
    start : array_like
    critic : ModelCritic
        Fits the transition model and gives ``Q_hat`` (not used by ``"model_free"``).
    estimator : {"model_free", "model_based", "hybrid"}
    rng : numpy.random.Generator, optional
        For a critic with ``method="simulated"``.
    weighting, beta, lam, kappa, reference, average_from, kl, max_iter, tol
        As in :class:`~wlps.search.proximal.ProximalWLPS`.
    """

    def __init__(self, model, start, *, critic: ModelCritic | None = None, estimator: str = "hybrid",
                 rng=None, weighting=None, beta: float = 0.99, lam: float = RECOMMENDED["lam"],
                 kappa: float = RECOMMENDED["kappa"], reference: str = RECOMMENDED["reference"],
                 average_from: float = RECOMMENDED["average_from"], kl: float | None = None,
                 max_iter: int = 200, tol: float = 0.0, **kwargs):
        check_kwargs("ModelBasedWLPS", kwargs, [])
        super().__init__(model, start, weighting=weighting, beta=beta, lam=lam, kappa=kappa,
                         reference=reference, average_from=average_from, kl=kl, max_iter=max_iter,
                         tol=tol)
        check("estimator", estimator, OneOf(ESTIMATORS))
        if estimator != "model_free" and getattr(model, "learn_variance", False):
            raise ParameterError(
                f"estimator {estimator!r} needs a policy with a fixed variance (its variance update on "
                "the pseudo-actions is not derived); use learn_variance=False or estimator='model_free'.")
        if estimator != "model_free" and hasattr(model, "n_actions"):
            raise ParameterTypeError(
                f"estimator {estimator!r} integrates a Gaussian policy's actions; got "
                f"{type(model).__name__}. Use a LinearGaussianPolicy or estimator='model_free'.")
        if estimator != "model_free" and not isinstance(critic, ModelCritic):
            raise ParameterTypeError(
                f"critic must be a ModelCritic for estimator {estimator!r}; got "
                f"{type(critic).__name__}. Pass critic=ModelCritic(QuadraticReward.from_task(task)).")
        if estimator != "model_free" and critic.method == "closed_form":
            linear_policy(model, self._params)  # the closed form needs a mean affine in x: say so now
        self.critic = critic
        self.estimator = estimator
        self.rng = rng
        self._batches: list = []
        self.model_fit_: DynamicsFitResult | None = None

    def _weights(self, batch) -> np.ndarray:
        A = np.asarray(self.weighting(batch), dtype=float)
        if A.shape != (batch.n,):
            raise ParameterError(f"the weighting must return {batch.n} weights; got shape {A.shape}.")
        return check_finite("weights", A)

    def augmented_sample(self, params, batch):
        """``(X (N, d_x), U (N, d_u), weights (N,), A (n,))`` of this iteration's estimating function.

        ``A`` (the model-free weights) sets the step size ``C = kappa sd(A)`` of every estimator.
        """
        X = as_states(batch.X)
        U = np.asarray(batch.U, dtype=float).reshape(batch.n, -1)
        if self.estimator == "model_free":  # ProximalWLPS's sample
            A = self._weights(batch)
            return X, U, A, A
        earlier = list(self._batches)
        self._batches.append(transitions(batch))
        if self.critic.memory is not None:
            del self._batches[:-self.critic.memory]
        A = self._weights(batch)
        if self.estimator == "model_based":  # the model of the current batch too
            self.model_fit_ = fit = self.critic.fit(self._batches)
            q = self.critic.q(fit, self.model, params, self.rng)
            return (*augmented_sample(self.model, params, X, U, None, q, "model_based"), A)
        if not earlier:  # no model yet: Q_hat = 0 and the hybrid is the model-free step
            return X, U, A, A
        # cross-fitting: Q_hat from the earlier batches only, so that it does not depend on this
        # batch's actions and the doubly robust estimating function is exactly unbiased
        self.model_fit_ = fit = self.critic.fit(earlier)
        q = self.critic.q(fit, self.model, params, self.rng)
        return (*augmented_sample(self.model, params, X, U, A, q, "hybrid"), A)

    def update(self, params, batch):
        if self.estimator == "model_free":
            return super().update(params, batch)
        X = as_states(batch.X)
        Xa, Ua, w, A = self.augmented_sample(params, batch)
        use_prev = self.reference == "previous" and self._ref_X is not None
        Xref = self._ref_X if use_prev else X
        scale = self._ref_scale if use_prev else weight_scale(A)
        # ProximalWLPS's step on the augmented sample; the proximal strength C n of the plain
        # sample is spread over its N rows
        new, cond, C, step_kl = gaussian_proximal_step(
            self.model, params, self.model.features.transform(Xa), Ua, w,
            self.model.features.transform(Xref), scale * (batch.n / w.size), self.kappa, self.kl)
        new, stats = self._accepted(X, A, new, cond, C * (batch.n / w.size))
        return new, {**stats, "step_kl": step_kl}


def eq14_root(fit: DynamicsFitResult, reward, policy, params, beta: float, x1, *, n: int, n_sequences: int,
              rng: np.random.Generator):
    r"""The literal eq. (14): the root of the WLPS estimating equation in expectation under the model.

    ``n_sequences`` sequences of ``n`` steps are simulated at once from the start states ``x1``
    with the fitted model and the behaviour policy ``params``; ``Q_i^beta`` is computed on each
    (:func:`~wlps.returns.discounted_returns`), and the pooled weighted least squares
    :math:`(\sum Q \phi\phi^\top)^{-1} \sum Q \phi u^\top` (eq. 7 on the simulated sample,
    through ``policy.fit_weighted``) is the Monte Carlo root of eq. (14).

    Parameters
    ----------
    x1 : (n_sequences, d_x) or (d_x,)
        Start states (one per sequence, or one for all).

    Returns
    -------
    root : (n_params,), (X, U, Q) : the simulated sample, (n_sequences, n, d_x), (.., d_u), (n_sequences, n)
    """
    check("n", n, Interval(1, None, integer=True))
    check("n_sequences", n_sequences, Interval(1, None, integer=True))
    d_x = fit.model.d_x
    x = np.broadcast_to(np.asarray(x1, dtype=float).reshape(-1, d_x), (n_sequences, d_x)).copy()
    Xs, Us = [], []
    for _ in range(n):
        u = policy.sample(params, x, rng)
        Xs.append(x)
        Us.append(u)
        x = fit.sample(x, u, rng)
    X = np.stack(Xs, axis=1)
    U = np.stack(Us, axis=1)
    check_finite("simulated states", X, "The fitted model diverges under this policy.")
    Q = discounted_returns(reward(X, U), beta)
    root, _ = policy.fit_weighted(X.reshape(-1, d_x), U.reshape(-1, U.shape[-1]), Q.ravel())
    return root, (X, U, Q)
