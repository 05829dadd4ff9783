r"""Likelihood-ratio policy gradients: GPOMDP with the optimal baseline, and eNAC.

Both keep the model's Gaussian action noise for exploration and take a gradient step of a
fixed learning rate; they are :class:`~wlps.search.base.PolicySearch` subclasses with their
own ``update``. The math is written once, on arrays with leading trial axes, and shared by
the per-trial classes and their batched forms.
"""

from __future__ import annotations

import numpy as np

from ..._validation import Interval, check, check_kwargs
from ...features.maps import as_states
from ...returns import discounted_returns
from ..base import PolicySearch
from ..weightings import _boundaries, _lstsq_rows, segment_ends
from ...features.maps import poly_features
from ._episodes import episode_shape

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


class GPOMDP(PolicySearch):
    """GPOMDP (Baxter & Bartlett 2001) with the optimal baseline, plain gradient ascent.

    Optimizes the expected discounted reward (the fixed point of WLPS, the Riccati gain on the
    paper's LQG) by ``theta <- theta + learning_rate * g`` with :func:`gpomdp_gradient` of the
    current sample, a continuing chain as in Algorithm 1.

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
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        check("beta", beta, Interval(0.0, 1.0, closed="left"))
        check("learning_rate", learning_rate, Interval(0.0, None, closed="neither"))
        self.beta, self.learning_rate = float(beta), float(learning_rate)

    def update(self, params, batch):
        psi = self.model.score(params, as_states(batch.X), batch.U)
        g = gpomdp_gradient(psi, batch.rewards, self.beta, *_boundaries(batch))
        return params + self.learning_rate * g, {"grad_norm": float(np.linalg.norm(g))}


class ENAC(PolicySearch):
    """Episodic natural actor-critic (Peters & Schaal, Neurocomputing 2008).

    Optimizes the expected discounted return of an ``episode_length``-step episode (on the
    LQG: episodes of a carried-over chain, whose optimum is a slightly weaker gain than the
    Riccati one for short episodes) by ``theta <- theta + learning_rate * w`` with the natural
    gradient ``w`` of :func:`enac_gradient`. Each batch is read as ``n / episode_length``
    consecutive episodes (e.g. from :class:`~wlps.search.baselines.LQGEpisodeSampler`).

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
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        check("beta", beta, Interval(0.0, 1.0, closed="left"))
        check("learning_rate", learning_rate, Interval(0.0, None, closed="neither"))
        check("episode_length", episode_length, Interval(1, None, integer=True))
        self.beta, self.learning_rate = float(beta), float(learning_rate)
        self.episode_length = int(episode_length)

    def update(self, params, batch):
        M = episode_shape(batch.n, self.episode_length)
        psi = self.model.score(params, as_states(batch.X), batch.U)
        w = enac_gradient(psi.reshape(M, self.episode_length, -1),
                          batch.rewards.reshape(M, self.episode_length), self.beta)
        return params + self.learning_rate * w, {"grad_norm": float(np.linalg.norm(w))}


def _scores(theta, X, U, variance):
    Phi = poly_features(X, theta.shape[-1] - 1)
    E = U - np.einsum("bni,bi->bn", Phi, theta)
    return (E / variance)[..., None] * Phi


class BatchedGPOMDP:
    """:class:`GPOMDP` on B LQG trials at once (see :mod:`wlps.search.baselines._batched`)."""

    episodes = 1
    action_noise = True

    def __init__(self, start, *, beta=0.99, learning_rate=0.05, variance=0.5):
        self.theta = np.array(start, dtype=float)
        self.beta, self.lr, self.variance = beta, learning_rate, variance

    def propose(self):
        return self.theta[:, None, :]

    def update(self, X, U, R, alive):
        g = gpomdp_gradient(_scores(self.theta, X, U, self.variance), R, self.beta)
        self.theta = np.where(alive[:, None], self.theta + self.lr * g, self.theta)

    def estimate(self):
        return self.theta.copy()


class BatchedENAC(BatchedGPOMDP):
    """:class:`ENAC` on B LQG trials at once."""

    def __init__(self, start, *, beta=0.99, learning_rate=0.05, variance=0.5, episode_length=20):
        super().__init__(start, beta=beta, learning_rate=learning_rate, variance=variance)
        self.H = episode_length

    def update(self, X, U, R, alive):
        B, n = X.shape
        M = episode_shape(n, self.H)
        psi = _scores(self.theta, X, U, self.variance).reshape(B, M, self.H, -1)
        w = enac_gradient(psi, R.reshape(B, M, self.H), self.beta)
        self.theta = np.where(alive[:, None], self.theta + self.lr * w, self.theta)
