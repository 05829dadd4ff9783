r"""Likelihood-ratio policy gradients: GPOMDP with the optimal baseline, and eNAC.

Both keep the model's Gaussian action noise for exploration and take a gradient step of a
fixed learning rate. Each is written once, as a batched method (:class:`BatchedGPOMDP`,
:class:`BatchedENAC`, the protocol of :mod:`wlps.search.baselines.protocol`); the per-trial
classes :class:`GPOMDP` and :class:`ENAC` are that method with one trial.
"""

from __future__ import annotations

import numpy as np

from ..._validation import Interval, check, check_kwargs, check_beta
from ...returns import discounted_returns
from ...rollout import episode_shape
from ..weightings import _lstsq_rows, segment_ends
from .protocol import BatchedSearch, IterateState, trial_scores

__all__ = ["GPOMDP", "ENAC", "gpomdp_gradient", "enac_gradient", "BatchedGPOMDP", "BatchedENAC"]


def _segment_starts(n, terminated=None, truncated=None):
    end = segment_ends(n, terminated, truncated)
    start = np.zeros(n, dtype=bool)
    start[1:] = end[:-1]
    return start


def gpomdp_gradient(psi, rewards, beta, terminated=None, truncated=None) -> np.ndarray:
    r"""GPOMDP estimate of the discounted-reward gradient with the optimal constant baseline.

    .. math::

        z_t = \beta z_{t-1} + \psi_t, \qquad
        \hat g_k = \frac1n \sum_t z_{t,k} (r_t - b_k), \qquad
        b_k = \frac{\sum_t z_{t,k}^2 r_t}{\sum_t z_{t,k}^2},

    (Baxter & Bartlett 2001; the variance-minimising baseline per component of Greensmith,
    Bartlett & Baxter 2004 and Peters & Schaal 2008). Without a baseline it equals
    ``(1/n) sum_t Q_t psi_t``, the estimating function of eq. (7) at the current parameters.
    The trace restarts after every ``terminated``/``truncated`` row.

    Parameters
    ----------
    psi : ndarray (..., n, p)
        Scores ``psi_theta(x_t, u_t)``.
    rewards : ndarray (..., n)
    beta : float in [0, 1)
    terminated, truncated : bool arrays (n,), optional
        Segment boundaries shared by all leading rows.

    Returns
    -------
    ndarray (..., p)
    """
    psi = np.asarray(psi, dtype=float)
    r = np.asarray(rewards, dtype=float)
    n = r.shape[-1]
    # z_t = sum_{s<=t} beta^(t-s) psi_s: a discounted sum run backwards in reversed time,
    # where a segment's first row becomes its last.
    start = _segment_starts(n, terminated, truncated)
    rev = np.moveaxis(psi, -1, -2)[..., ::-1]
    cut = np.broadcast_to(start[::-1], rev.shape) if start.any() else None
    z = np.moveaxis(discounted_returns(rev, beta, truncated=cut)[..., ::-1], -2, -1)
    z2 = z * z
    den = z2.sum(axis=-2)
    b = np.einsum("...tk,...t->...k", z2, r) / np.where(den > 0, den, 1.0)
    return np.einsum("...tk,...t->...k", z, r) / n - b * z.sum(axis=-2) / n


def enac_gradient(psi, rewards, beta) -> np.ndarray:
    r"""Episodic natural actor-critic estimate of the natural gradient (Peters & Schaal 2008).

    Regresses each episode's discounted return on its discounted score sum and a constant,

    .. math::

        \sum_t \beta^t r_{k,t} \approx \Big(\sum_t \beta^t \psi_{k,t}\Big)^\top w + J,

    by least squares over the ``M`` episodes; ``w`` is the natural gradient (compatible
    function approximation).

    Parameters
    ----------
    psi : ndarray (..., M, H, p)
    rewards : ndarray (..., M, H)
    beta : float in [0, 1)

    Returns
    -------
    w : ndarray (..., p)
    """
    psi = np.asarray(psi, dtype=float)
    r = np.asarray(rewards, dtype=float)
    disc = beta ** np.arange(r.shape[-1])
    Psi = np.einsum("...mtp,t->...mp", psi, disc)
    ret = r @ disc
    F = np.concatenate([Psi, np.ones(Psi.shape[:-1] + (1,))], axis=-1)
    return _lstsq_rows(F, ret)[..., :-1]


class BatchedGPOMDP(IterateState):
    """GPOMDP on ``B`` trials at once: ``theta <- theta + learning_rate * g`` (:func:`gpomdp_gradient`).

    Parameters
    ----------
    model : LinearGaussianPolicy
        The policy model; its scores enter the gradient.
    start : array_like (B, p)
    beta : float in [0, 1)
    learning_rate : float > 0
    """

    episodes = 1
    action_noise = True

    def __init__(self, model, start, *, beta: float = 0.99, learning_rate: float = 0.05):
        check_beta(beta)
        check("learning_rate", learning_rate, Interval(0.0, None, closed="neither"))
        self.model, self.beta, self.learning_rate = model, float(beta), float(learning_rate)
        self._init_state(start)

    def propose(self):
        return np.repeat(self.theta[:, None, :], self.episodes, axis=1)

    def _gradient(self, psi, R, terminated, truncated):
        return gpomdp_gradient(psi, R, self.beta, terminated, truncated)

    def update(self, X, U, R, alive, *, terminated=None, truncated=None):
        psi = trial_scores(self.model, self.theta, X, U)
        g = self._gradient(psi, np.asarray(R, dtype=float), terminated, truncated)
        self.info = {"grad_norm": np.linalg.norm(g, axis=-1)}
        return self._accept(self.theta + self.learning_rate * g, alive)


class BatchedENAC(BatchedGPOMDP):
    """eNAC on ``B`` trials at once: the natural gradient :func:`enac_gradient` of the
    ``n / episode_length`` consecutive episodes of each sample."""

    def __init__(self, model, start, *, beta: float = 0.99, learning_rate: float = 0.05,
                 episode_length: int = 20):
        check("episode_length", episode_length, Interval(1, None, integer=True))
        super().__init__(model, start, beta=beta, learning_rate=learning_rate)
        self.episode_length = int(episode_length)

    def _gradient(self, psi, R, terminated, truncated):
        B, n = R.shape
        H = self.episode_length
        M = episode_shape(n, H)
        return enac_gradient(psi.reshape(B, M, H, -1), R.reshape(B, M, H), self.beta)


class GPOMDP(BatchedSearch):
    """GPOMDP (Baxter & Bartlett 2001) with the optimal baseline, plain gradient ascent.

    Optimizes the expected discounted reward (the fixed point of WLPS, the Riccati gain on the
    paper's LQG) by ``theta <- theta + learning_rate * g`` with :func:`gpomdp_gradient` of the
    current sample, a continuing chain as in Algorithm 1. The update is :class:`BatchedGPOMDP`
    with one trial.

    Parameters
    ----------
    model, start : the policy model and its initial parameters.
    beta : float in [0, 1)
    learning_rate : float > 0
    max_iter, tol : see :class:`~wlps.search.base.PolicySearch`.
    """

    def __init__(self, model, start, *, beta: float = 0.99, learning_rate: float = 0.05,
                 max_iter: int = 200, tol: float = 0.0, **kwargs):
        check_kwargs("GPOMDP", kwargs, [])
        self._settings = {"beta": beta, "learning_rate": learning_rate}
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        self.beta, self.learning_rate = self._method.beta, self._method.learning_rate

    def _make_method(self, start):
        return BatchedGPOMDP(self.model, start, **self._settings)


class ENAC(BatchedSearch):
    """Episodic natural actor-critic (Peters & Schaal, Neurocomputing 2008).

    Optimizes the expected discounted return of an ``episode_length``-step episode (on the
    LQG: episodes of a carried-over chain, whose optimum is a slightly weaker gain than the
    Riccati one for short episodes) by ``theta <- theta + learning_rate * w`` with the natural
    gradient ``w`` of :func:`enac_gradient`. Each batch is read as ``n / episode_length``
    consecutive episodes (e.g. from :class:`~wlps.rollout.LQGEpisodeSampler`). The update is
    :class:`BatchedENAC` with one trial.

    Parameters
    ----------
    model, start : the policy model and its initial parameters.
    beta : float in [0, 1)
    learning_rate : float > 0
    episode_length : int
    max_iter, tol : see :class:`~wlps.search.base.PolicySearch`.
    """

    def __init__(self, model, start, *, beta: float = 0.99, learning_rate: float = 0.05,
                 episode_length: int = 20, max_iter: int = 200, tol: float = 0.0, **kwargs):
        check_kwargs("ENAC", kwargs, [])
        self._settings = {"beta": beta, "learning_rate": learning_rate, "episode_length": episode_length}
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        m = self._method
        self.beta, self.learning_rate, self.episode_length = m.beta, m.learning_rate, m.episode_length

    def _make_method(self, start):
        return BatchedENAC(self.model, start, **self._settings)
