"""CMA-ES on the episode return, through the ``cma`` package (optional extra ``wlps[cma]``)."""

from __future__ import annotations

import numpy as np

from ..._validation import Interval, WlpsError, check, check_kwargs, check_beta
from .protocol import BatchedSearch, IterateState, check_rng, episode_ends, episode_returns

__all__ = ["CMAES", "MissingDependencyError", "import_cma", "BatchedCMAES"]


class MissingDependencyError(WlpsError, ImportError):
    """An optional dependency of the requested method is not installed."""


def import_cma():
    """The ``cma`` module, or a :class:`MissingDependencyError` that says how to install it."""
    try:
        import cma
    except ImportError:
        raise MissingDependencyError(
            "CMAES needs the optional package 'cma', which is not installed; run "
            "`pip install wlps[cma]` (or `pip install cma`)."
        ) from None
    return cma


def _strategy(start, sigma0, popsize, rng):
    cma = import_cma()
    opts = {
        "popsize": int(popsize),
        # randomness is passed, never fetched: cma then never touches np.random's global state
        "randn": lambda lam, dim: rng.standard_normal((lam, dim)),
        "verbose": -9, "verb_log": 0, "verb_disp": 0,
        # a noisy objective: never stop on flat fitness or small steps, the loop decides
        "tolfun": 0.0, "tolfunhist": 0.0, "tolx": 0.0, "tolstagnation": 10**9,
        "tolflatfitness": 10**9, "maxiter": np.inf, "maxfevals": np.inf,
    }
    return cma.CMAEvolutionStrategy(np.asarray(start, dtype=float).tolist(), float(sigma0), opts)


class BatchedCMAES(IterateState):
    """CMA-ES on ``B`` trials: one ``cma`` strategy per trial, the rollouts batched.

    The iterate of a trial (:attr:`params`) is its strategy's mean; :meth:`set_params` moves
    that mean (the step size and covariance stay), so the next candidates are drawn around it.

    Parameters
    ----------
    start : array_like (B, p)
        Initial means.
    rngs : sequence of B numpy.random.Generator
        Feed each strategy's normal samples.
    popsize, sigma0, beta : see :class:`CMAES`.
    """

    action_noise = False

    def __init__(self, start, rngs, *, popsize: int = 10, sigma0: float = 0.1, beta: float = 0.99):
        check("popsize", popsize, Interval(2, None, integer=True))
        check("sigma0", sigma0, Interval(0.0, None, closed="neither"))
        check_beta(beta)
        self._init_state(start)
        self.es = [_strategy(s, sigma0, popsize, check_rng(g)) for s, g in zip(self.theta, rngs)]
        self.episodes, self.beta = int(popsize), float(beta)

    def set_params(self, params) -> None:
        super().set_params(params)
        for e, m in zip(self.es, self.theta):
            e.mean = np.array(m, dtype=float)

    def propose(self):
        self._table = np.stack([np.array(e.ask()) for e in self.es])
        return self._table

    def update(self, X, U, R, alive, *, terminated=None, truncated=None):
        B, n = R.shape
        ret = episode_returns(R.reshape(B, self.episodes, n // self.episodes), self.beta,
                              episode_ends(n, self.episodes, terminated, truncated))
        told = alive & np.all(np.isfinite(ret), axis=1)
        new = self.theta.copy()
        for b in np.flatnonzero(told):
            self.es[b].tell(list(self._table[b]), (-ret[b]).tolist())
            new[b] = self.es[b].mean
        self.info = {"sigma": np.array([e.sigma for e in self.es], dtype=float)}
        return self._accept(new, told)


class CMAES(BatchedSearch):
    """CMA-ES (Hansen & Ostermeier 2001) minimising minus the discounted episode return.

    A black-box evolution strategy on the parameters of the deterministic policy: each
    iteration evaluates ``popsize`` candidates, one episode each (``ask()`` returns the
    table), and ``params`` is the distribution mean. It optimizes the expected return of
    an episode, with no use of the actions' likelihood. Needs the optional ``cma`` package.
    The update is :class:`BatchedCMAES` with one trial.

    Parameters
    ----------
    model, start : the policy model and the initial mean.
    rng : numpy.random.Generator
        Feeds cma's normal samples (option ``randn``).
    popsize : int
        Candidates (episodes) per iteration.
    sigma0 : float > 0
        Initial step size.
    beta : float in [0, 1)
        Discount of the episode returns.
    max_iter, tol : see :class:`~wlps.search.base.PolicySearch`.
    """

    def __init__(self, model, start, *, rng: np.random.Generator, popsize: int = 10,
                 sigma0: float = 0.1, beta: float = 0.99, max_iter: int = 200, tol: float = 0.0,
                 **kwargs):
        check_kwargs("CMAES", kwargs, [])
        self._settings = {"popsize": popsize, "sigma0": sigma0, "beta": beta}
        self.rng = check_rng(rng)
        super().__init__(model, start, max_iter=max_iter, tol=tol)
        self.beta = self._method.beta

    def _make_method(self, start):
        return BatchedCMAES(start, [self.rng], **self._settings)

    @property
    def es(self):
        """The trial's ``cma.CMAEvolutionStrategy``."""
        return self._method.es[0]
