r"""PGPE: policy gradients with parameter-based exploration (Sehnke et al. 2010)."""

from __future__ import annotations

import numpy as np

from ..._validation import Interval, check, check_kwargs, check_beta
from .protocol import BatchedSearch, IterateState, check_rng, episode_ends, episode_returns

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


class BatchedPGPE(IterateState):
    """PGPE on ``B`` trials at once; trial b draws its perturbations from ``rngs[b]``.

    The state of a trial is the mean ``mu`` (:attr:`params`, the iterate) and the sd ``sigma``
    (B, p) of its parameter distribution; each iteration acts with ``mu + eps_1, mu - eps_1,
    mu + eps_2, ...`` (one episode each) and takes the step :func:`pgpe_update`.

    Parameters
    ----------
    start : array_like (B, p)
        Initial ``mu``.
    rngs : sequence of B numpy.random.Generator
    pairs, sigma0, lr_mu, lr_sigma, beta : see :class:`PGPE`.
    """

    action_noise = False

    def __init__(self, start, rngs, *, pairs: int = 5, sigma0: float = 0.1, lr_mu: float = 0.5,
                 lr_sigma: float = 0.1, beta: float = 0.99):
        check("pairs", pairs, Interval(1, None, integer=True))
        check("sigma0", sigma0, Interval(0.0, None, closed="neither"))
        check("lr_mu", lr_mu, Interval(0.0, None, closed="neither"))
        check("lr_sigma", lr_sigma, Interval(0.0, None))
        check_beta(beta)
        self._init_state(start)
        self.sigma = np.full(self.theta.shape, float(sigma0))
        self.rngs = [check_rng(g) for g in rngs]
        self.pairs, self.episodes = int(pairs), 2 * int(pairs)
        self.lr_mu, self.lr_sigma, self.beta = float(lr_mu), float(lr_sigma), float(beta)

    def propose(self):
        p = self.theta.shape[1]
        z = np.stack([g.standard_normal((self.pairs, p)) for g in self.rngs])
        self._eps = z * self.sigma[:, None, :]
        return _pairs(self.theta, self._eps)

    def update(self, X, U, R, alive, *, terminated=None, truncated=None):
        B, n = R.shape
        ret = episode_returns(R.reshape(B, self.episodes, n // self.episodes), self.beta,
                              episode_ends(n, self.episodes, terminated, truncated))
        mu, sig = pgpe_update(self.theta, self.sigma, self._eps, ret[:, 0::2], ret[:, 1::2],
                              self.lr_mu, self.lr_sigma)
        ok = self._accept(mu, alive)
        self.sigma = np.where(ok[:, None], sig, self.sigma)
        self.info = {"sigma": self.sigma.copy(), "mean_return": ret.mean(axis=1)}
        return ok


class PGPE(BatchedSearch):
    """PGPE with symmetric sampling (Sehnke et al., Neural Networks 2010).

    Optimizes the expected discounted return of an episode of the deterministic policy with
    parameters drawn from ``N(mu, diag sigma^2)``, a likelihood-ratio gradient in parameter
    space (:func:`pgpe_update`). Each iteration acts with ``M = 2 * pairs`` parameter vectors,
    one episode each (``ask()`` returns the table); ``params`` is ``mu``. The update is
    :class:`BatchedPGPE` with one trial.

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

    Attributes
    ----------
    sigma_ : ndarray (p,)
        The current exploration sd.
    """

    def __init__(self, model, start, *, rng: np.random.Generator, pairs: int = 5, sigma0: float = 0.1,
                 lr_mu: float = 0.5, lr_sigma: float = 0.1, beta: float = 0.99, max_iter: int = 200,
                 tol: float = 0.0, **kwargs):
        check_kwargs("PGPE", kwargs, [])
        self._settings = {"pairs": pairs, "sigma0": sigma0, "lr_mu": lr_mu, "lr_sigma": lr_sigma,
                          "beta": beta}
        self.rng = check_rng(rng)
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        m = self._method
        self.pairs, self.beta, self.lr_mu, self.lr_sigma = m.pairs, m.beta, m.lr_mu, m.lr_sigma

    def _make_method(self, start):
        return BatchedPGPE(start, [self.rng], **self._settings)

    @property
    def sigma_(self) -> np.ndarray:
        return self._method.sigma[0].copy()
