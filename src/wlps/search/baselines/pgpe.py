r"""PGPE: policy gradients with parameter-based exploration (Sehnke et al. 2010)."""

from __future__ import annotations

import numpy as np

from ..._validation import Interval, check, check_kwargs
from ..base import PolicySearch
from ._episodes import ParameterExploringSearch, episode_returns

__all__ = ["PGPE", "pgpe_update", "BatchedPGPE"]


def pgpe_update(mu, sigma, eps, ret_plus, ret_minus, lr_mu, lr_sigma, sigma_min=1e-3):
    r"""One symmetric-sampling PGPE step on the hyper-parameters ``(mu, sigma)``.

    With perturbations :math:`\epsilon_k \sim N(0, \mathrm{diag}\,\sigma^2)`, returns
    :math:`r_k^\pm` of the parameters :math:`\mu \pm \epsilon_k`, and :math:`s` the sd of all
    :math:`2P` returns (scale-free rewards),

    .. math::

        \Delta\mu = \alpha_\mu \frac1P \sum_k \epsilon_k \frac{r_k^+ - r_k^-}{2 s}, \qquad
        \Delta\sigma = \alpha_\sigma \frac1P \sum_k
            \frac{(r_k^+ + r_k^-)/2 - \bar r}{s} \, \frac{\epsilon_k^2 - \sigma^2}{\sigma},

    with :math:`\bar r` the mean return of the iteration (the baseline); ``sigma`` is kept
    above ``sigma_min``. Shapes: ``mu, sigma`` (..., p), ``eps`` (..., P, p), returns (..., P).
    """
    rp, rm = np.asarray(ret_plus, float), np.asarray(ret_minus, float)
    s = np.concatenate([rp, rm], axis=-1).std(axis=-1, keepdims=True)
    s = np.where(s > 0, s, 1.0)
    dmu = np.mean(eps * ((rp - rm) / (2 * s))[..., None], axis=-2)
    avg = (rp + rm) / 2
    adv = (avg - avg.mean(axis=-1, keepdims=True)) / s
    dsig = np.mean(adv[..., None] * (eps**2 - sigma[..., None, :] ** 2) / sigma[..., None, :], axis=-2)
    return mu + lr_mu * dmu, np.maximum(sigma + lr_sigma * dsig, sigma_min)


def _pairs(mu, eps):
    """Episode table ``mu + eps_1, mu - eps_1, mu + eps_2, ...``: (..., P, p) -> (..., 2P, p)."""
    return np.stack([mu[..., None, :] + eps, mu[..., None, :] - eps], axis=-2).reshape(
        *eps.shape[:-2], 2 * eps.shape[-2], eps.shape[-1])


class PGPE(ParameterExploringSearch, PolicySearch):
    """PGPE with symmetric sampling (Sehnke et al., Neural Networks 2010).

    Optimizes the expected discounted return of an episode of the deterministic policy with
    parameters drawn from ``N(mu, diag sigma^2)``, a likelihood-ratio gradient in parameter
    space (:func:`pgpe_update`). Each iteration acts with ``M = 2 * pairs`` parameter vectors,
    one episode each (``ask()`` returns the table); ``params`` is ``mu``.

    Parameters
    ----------
    model, start : the policy model and the initial ``mu``.
    rng : numpy.random.Generator
        Draws the perturbations.
    pairs : int
        Symmetric pairs per iteration (episodes = 2 * pairs).
    sigma0 : float > 0
        Initial exploration sd of every parameter.
    lr_mu, lr_sigma : float > 0
        Step sizes of the mean and of the sd.
    beta : float in [0, 1)
        Discount of the episode returns.
    max_iter, tol : see :class:`~wlps.search.base.PolicySearch`.
    """

    def __init__(self, model, start, *, rng: np.random.Generator, pairs: int = 5, sigma0: float = 0.1,
                 lr_mu: float = 0.5, lr_sigma: float = 0.1, beta: float = 0.99, max_iter: int = 200,
                 tol: float = 0.0, **kwargs):
        check_kwargs("PGPE", kwargs, [])
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        check("pairs", pairs, Interval(1, None, integer=True))
        check("sigma0", sigma0, Interval(0.0, None, closed="neither"))
        check("lr_mu", lr_mu, Interval(0.0, None, closed="neither"))
        check("lr_sigma", lr_sigma, Interval(0.0, None))
        check("beta", beta, Interval(0.0, 1.0, closed="left"))
        self.rng, self.pairs, self.beta = self._check_rng(rng), int(pairs), float(beta)
        self.lr_mu, self.lr_sigma = float(lr_mu), float(lr_sigma)
        self.sigma_ = np.full(self._params.size, float(sigma0))
        self._eps = None

    def _propose(self):
        self._eps = self.rng.standard_normal((self.pairs, self._params.size)) * self.sigma_
        return _pairs(self._params, self._eps)

    def update(self, params, batch):
        ret = self._episode_returns(batch, self.beta)
        mu, self.sigma_ = pgpe_update(params, self.sigma_, self._eps, ret[0::2], ret[1::2],
                                      self.lr_mu, self.lr_sigma)
        return mu, {"sigma": self.sigma_.copy(), "mean_return": float(ret.mean())}


class BatchedPGPE:
    """:class:`PGPE` on B LQG trials at once; trial b draws from ``rngs[b]`` as PGPE would."""

    action_noise = False

    def __init__(self, start, rngs, *, pairs=5, sigma0=0.1, lr_mu=0.5, lr_sigma=0.1, beta=0.99):
        self.theta = np.array(start, dtype=float)
        self.sigma = np.full(self.theta.shape, float(sigma0))
        self.rngs, self.pairs, self.episodes = rngs, pairs, 2 * pairs
        self.lr_mu, self.lr_sigma, self.beta = lr_mu, lr_sigma, beta

    def propose(self):
        p = self.theta.shape[1]
        z = np.stack([g.standard_normal((self.pairs, p)) for g in self.rngs])
        self._eps = z * self.sigma[:, None, :]
        return _pairs(self.theta, self._eps)

    def update(self, X, U, R, alive):
        B, n = R.shape
        ret = episode_returns(R.reshape(B, self.episodes, n // self.episodes), self.beta)
        mu, sig = pgpe_update(self.theta, self.sigma, self._eps, ret[:, 0::2], ret[:, 1::2],
                              self.lr_mu, self.lr_sigma)
        self.theta = np.where(alive[:, None], mu, self.theta)
        self.sigma = np.where(alive[:, None], sig, self.sigma)

    def estimate(self):
        return self.theta.copy()
