r"""WLPS in parameter space: Algorithm 1 on a search distribution over a controller's parameters.

The paper's WLPS explores in *action* space: every step draws ``u ~ pi_theta(.|x)`` and the
weighted MLE refits ``theta`` on those actions. On tasks whose return depends on a long,
coordinated sequence of actions (MuJoCo's Swimmer), per-step action noise averages out over
an episode and a linear mean saturates the action bounds, where clipped noise carries no
signal (docs/gymnasium.md). :class:`ParameterWLPS` moves the exploration one level up, as
PGPE (Sehnke et al. 2010) and PoWER (Kober and Peters 2009) do, and keeps WLPS's update:

- the controller is the *deterministic* mean action of a policy model (``u = Theta^T phi(x)``,
  clipped by the sampler to the action bounds), with parameters ``theta`` (P,);
- the searched "policy" is the search distribution ``p(theta) = N(mu, diag(s^2))``: a
  :class:`~wlps.policies.linear_gaussian.LinearGaussianPolicy` of ``d_u = P`` "actions" on a
  constant state (``Polynomial(order=0)``) with a learned diagonal variance;
- each iteration's sample is ``M`` episodes, episode ``e`` acting with ``theta_e ~ p``: one row
  ``(x = 0, u = theta_e, r = R_e)`` each, ``R_e`` the mean return, discounted by ``beta`` from
  each episode's start, of the whole episodes controller ``e`` played in its segment
  (:func:`~wlps.search.baselines.protocol.mean_episode_return`: the first, and every later one
  that ends inside the segment, so the steps of a task whose episodes end early are used, not
  only counted; :meth:`ParameterWLPS.tell`), every row
  ``terminated``. Eq. (7) on this sample has ``Q_e = R_e``: Algorithm 1 in the bandit whose
  action is a whole controller, that is, reward-weighted maximum likelihood of the search
  distribution;
- the refit is the inner learner, unchanged: ``learner="paper"`` is
  :class:`~wlps.search.wlps.WLPS` (the weighted MLE of mean and variance, ``weighting`` of
  ``R_e``; the paper's own ``Q_e = R_e`` needs positive returns), ``learner="recommended"`` is
  :class:`~wlps.search.proximal.ProximalWLPS` on ``A_e = R_e - mean(R)`` (a constant value:
  the state is constant) with a KL target ``kl`` per step between successive search
  distributions, and iterate averaging.

This is *our* variant: the paper explores in action space only, and its model selection
(Algorithm 2) does not carry over (candidate controllers of different sizes have search
distributions on different spaces, so their weighted likelihoods of one sample of ``theta``
do not compare); :func:`wlps.training.trainer.train` races them instead, one
:class:`ParameterWLPS` per candidate on its own episodes (``criterion="race"``,
:mod:`wlps.search.race`), and refuses several candidates with the IC. The reported parameters are the search distribution's mean (its
iterate average with the recommended learner), the controller that evaluation runs.
"""

from __future__ import annotations

import numpy as np

from .._validation import (check_beta, Interval, OneOf, ParameterError, ShapeError, as_real, check,
                           check_finite)
from ..features.maps import Polynomial
from ..policies.linear_gaussian import LinearGaussianPolicy
from ..rollout import Batch
from .base import SearchResult
from .baselines.protocol import check_rng, episode_ends, episode_returns, mean_episode_return

__all__ = ["ParameterWLPS", "search_distribution"]


def search_distribution(n_params: int, variance: float, variance_floor: float) -> LinearGaussianPolicy:
    """The model of ``N(mu, diag(s^2))`` over ``n_params`` parameters: a Gaussian policy of
    ``n_params`` actions on a constant state, with a learned diagonal variance."""
    check("n_params", n_params, Interval(1, None, integer=True))
    return LinearGaussianPolicy(Polynomial(order=0), variance=variance, learn_variance=True,
                                d_u=int(n_params), variance_floor=variance_floor)


class ParameterWLPS:
    """WLPS over a search distribution of a deterministic controller's parameters.

    See the module docstring for the method. The ask/tell contract is that of the
    parameter-exploring baselines (:class:`~wlps.search.baselines.protocol.BatchedSearch`):
    ``ask()`` returns the table ``(episodes, P)`` of one controller per episode (drawn once per
    iteration), to be sampled without action noise (e.g. :class:`~wlps.rollout.VectorEnvSampler`
    with ``action_noise=False`` on ``episodes`` sub-environments); ``tell(batch)`` takes the
    batch of those ``episodes`` segments of equal length, sub-environment after sub-environment.

    Parameters
    ----------
    model : policy model
        The controller (e.g. :class:`~wlps.policies.linear_gaussian.LinearGaussianPolicy`);
        only its mean action is used, so a learned variance is refused.
    start : array_like (P,) or None
        The search distribution's initial mean (None: ``model.initial_params()``, zeros).
    episodes : int >= 2
        Episodes (controllers) per iteration.
    rng : numpy.random.Generator
        Draws the controllers.
    variance : float > 0
        Initial variance of every parameter.
    variance_floor : float > 0
        Lower bound of the learned variances.
    learner : {"recommended", "paper"}
        The inner learner (module docstring).
    weighting : callable(batch) -> weights, optional
        ``learner="paper"``: the weights of the episode returns (default the paper's
        ``Q_e = R_e``, :class:`~wlps.search.wlps.DiscountedReturns`); e.g.
        :class:`~wlps.search.weightings.RankReturns` for returns of any sign.
    beta : float in [0, 1]
        Discount of the episode returns (1: undiscounted).
    kl, kl_end, kappa, average_from :
        ``learner="recommended"``: of :class:`~wlps.search.proximal.ProximalWLPS` (``kl`` the
        mean KL of each step between successive search distributions, nats).
    mirrored : bool
        Draw the controllers in antithetic pairs ``mu + s * eps`` and ``mu - s * eps`` (rows
        ``2j`` and ``2j + 1``; ``episodes`` must be even), as PGPE's symmetric sampling
        (Sehnke et al. 2010) and ARS (Mania et al. 2018) do: each controller is still a draw of
        ``N(mu, diag s^2)``, and within a pair the returns' common part cancels from the mean's
        update. False (default): independent draws.
    max_iter : int >= 1

    Attributes
    ----------
    hyper : LinearGaussianPolicy
        The search distribution's model (:func:`search_distribution`).
    search : WLPS or ProximalWLPS
        The inner learner on ``hyper``; its history holds the search distributions.
    """

    action_noise = False

    def __init__(self, model, start=None, *, episodes: int, rng: np.random.Generator, variance: float = 0.01,
                 variance_floor: float = 1e-4, learner: str = "recommended", weighting=None, beta: float = 1.0,
                 kl: float | None = 0.2, kl_end: float | None = None, kappa: float = 3.5,
                 average_from: float = 0.9, mirrored: bool = False, max_iter: int = 200):
        from .proximal import ProximalWLPS
        from .weightings import Advantages
        from .wlps import WLPS, DiscountedReturns

        if getattr(model, "learn_variance", False):
            raise ParameterError("model: a parameter-space search acts with the controller's mean action, so "
                                 "its variance is not searched; use learn_variance=False.")
        check("episodes", episodes, Interval(2, None, integer=True),
              "The weights need at least 2 episodes per iteration.")
        check("learner", learner, OneOf(("recommended", "paper")))
        check("mirrored", mirrored, OneOf((False, True)))
        if mirrored and episodes % 2:
            raise ParameterError(f"episodes: mirrored draws come in pairs, so episodes must be even; got "
                                 f"{episodes}. Use {episodes + 1} episodes or mirrored=False.")
        check_beta(beta, episodic=True)
        self.rng = check_rng(rng)
        self.model, self.episodes, self.beta = model, int(episodes), float(beta)
        mu = model.initial_params() if start is None else check_finite("start", as_real("start", start))
        model.split(mu)  # a typed error for a wrong shape
        self.hyper = search_distribution(mu.size, variance, variance_floor)
        h0 = self.hyper.initial_params(mu)
        if learner == "paper":
            self.search = WLPS(self.hyper, h0, weighting=weighting if weighting is not None
                               else DiscountedReturns(beta=0.0), max_iter=max_iter)
        else:
            if weighting is not None:
                raise ParameterError("weighting: the recommended learner weighs by the returns minus their "
                                     "mean; pass a weighting with learner='paper' only.")
            # A_e = R_e - mean(R): the value on a constant state is a constant
            adv = Advantages(beta=0.0, lam=1.0, value_order=0, horizon_terms=False)
            self.search = ProximalWLPS(self.hyper, h0, weighting=adv, kappa=kappa, kl=kl, kl_end=kl_end,
                                       average_from=average_from, max_iter=max_iter)
        self.learner, self.mirrored = learner, bool(mirrored)
        self._X = np.zeros((self.episodes, 1))  # the constant state of the search distribution
        self._pending = None
        #: the episode returns of the last ``tell`` (M,)
        self.episode_returns = np.empty(0)

    # ------------------------------------------------------------------ the search distribution
    def _split(self, hparams):
        Theta, var = self.hyper.split(hparams)
        return Theta[0].copy(), var.copy()

    @property
    def mean_(self) -> np.ndarray:
        """The current search distribution's mean (P,)."""
        return self._split(self.search.ask())[0]

    @property
    def variance_(self) -> np.ndarray:
        """The current search distribution's variances (P,)."""
        return self._split(self.search.ask())[1]

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> np.ndarray:
        """The controllers of this iteration's episodes, ``(episodes, P)`` (the same until ``tell``)."""
        if self._pending is None:
            h = self.search.ask()
            if self.mirrored:  # rows 2j and 2j + 1: mu + s eps_j and mu - s eps_j
                half = self.hyper.sample(h, self._X[: self.episodes // 2], self.rng)
                table = np.empty((self.episodes, half.shape[1]))
                table[0::2] = half
                table[1::2] = 2.0 * self._split(h)[0] - half
                self._pending = table
            else:
                self._pending = self.hyper.sample(h, self._X, self.rng)
        return self._pending.copy()

    def tell(self, batch: Batch):
        """Update the search distribution on the ``episodes`` equal segments of ``batch``.

        Segment ``e`` must start at an episode start; ``R_e`` is the mean return of its whole
        episodes: the first (its rows up to the first one marked ``terminated`` or
        ``truncated``) and each later one that ends before the segment's last row (e.g. the
        autoreset episodes after a dropped CartPole pole, played by the same controller;
        :func:`~wlps.search.baselines.protocol.mean_episode_return`)."""
        if self._pending is None:
            raise RuntimeError("tell() needs the controllers of the last ask(); sample with ask() first.")
        M = self.episodes
        if batch.n % M:
            raise ShapeError(f"batch must hold {M} equal segments (one per episode of ask()); got {batch.n} rows.")
        shape = (M, batch.n // M)
        ended = episode_ends(batch.n, M, batch.terminated, batch.truncated)
        rewards = np.asarray(batch.rewards, dtype=float).reshape(shape)
        R = episode_returns(rewards, self.beta, ended)  # the first episode of each segment
        if ended is not None:  # segments that played more whole episodes: their mean
            more = ended[:, :-1].any(axis=1)
            if more.any():
                R[more] = mean_episode_return(rewards[more], self.beta, ended[more])
        hb = Batch(X=self._X, U=self._pending, rewards=R, terminated=np.ones(M, dtype=bool),
                   truncated=np.zeros(M, dtype=bool), next_state=np.zeros(1))
        self._pending = None
        self.episode_returns = R
        return self.search.tell(hb)

    @property
    def done(self) -> bool:
        return self.search.done

    @property
    def stop_reason(self):
        return self.search.stop_reason

    def stop_diverged(self, why: str) -> None:
        self.search.stop_diverged(why)

    def result(self) -> SearchResult:
        """The controller: the search distribution's mean (averaged by the recommended learner);
        ``history`` holds the search distributions' parameters (``hyper``)."""
        r = self.search.result()
        return SearchResult(self._split(r.params)[0], r.history, r.stop_reason, r.n_iter)
