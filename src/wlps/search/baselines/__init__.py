"""Baselines on the one ask/tell loop: RWR, PoWER, GPOMDP, eNAC, PGPE and CMA-ES.

=========  ===============================================  ===============================
method     what it optimizes                                form
=========  ===============================================  ===============================
RWR        EM bound of tau ln E[exp(Q/tau)]                  WLPS + ExponentialReturns
PoWER      EM bound of the (positive) episode return        parameter-space EM, best-k memory
GPOMDP     discounted reward (plain gradient)                PolicySearch.update
ENAC       discounted episode return (natural gradient)     PolicySearch.update
PGPE       episode return, parameter-space exploration      PolicySearch.update + ask table
CMAES      episode return, black box (needs ``cma``)         PolicySearch.update + ask table
=========  ===============================================  ===============================

EMPS (eq. 4) lives in :mod:`wlps.search.emps`; the recommended WLPS in
:mod:`wlps.search.proximal`. Every ``Batched*`` class is the same method on many LQG trials at
once (the benchmarks' path; see :mod:`wlps.search.baselines._batched`).
"""

from ._batched import BatchedWLPS, batched_weighted_fit, batched_weights
from ._episodes import GymEpisodeSampler, LQGEpisodeSampler, episode_returns, lqg_episodes
from .cmaes import CMAES, BatchedCMAES, MissingDependencyError
from .gradient import ENAC, GPOMDP, BatchedENAC, BatchedGPOMDP, enac_gradient, gpomdp_gradient
from .pgpe import PGPE, BatchedPGPE, pgpe_update
from .power import PoWER, BatchedPoWER, power_update
from .rwr import RWR

__all__ = [
    "RWR", "PoWER", "GPOMDP", "ENAC", "PGPE", "CMAES", "MissingDependencyError",
    "LQGEpisodeSampler", "GymEpisodeSampler", "lqg_episodes", "episode_returns",
    "gpomdp_gradient", "enac_gradient", "pgpe_update", "power_update",
    "BatchedWLPS", "BatchedGPOMDP", "BatchedENAC", "BatchedPGPE", "BatchedPoWER", "BatchedCMAES",
    "batched_weighted_fit", "batched_weights",
]
