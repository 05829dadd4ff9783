"""Baselines: RWR, PoWER, GPOMDP, eNAC, PGPE, CMA-ES and ARS, each written once as a batched method.

=========  ===============================================  ===============================
method     what it optimizes                                form
=========  ===============================================  ===============================
RWR        EM bound of tau ln E[exp(Q/tau)]                  WLPS + ExponentialReturns
PoWER      EM bound of the (positive) episode return        parameter-space EM, best-k memory
GPOMDP     discounted reward (plain gradient)                likelihood-ratio gradient
ENAC       discounted episode return (natural gradient)     likelihood-ratio natural gradient
PGPE       episode return, parameter-space exploration      parameter-space gradient
CMAES      episode return, black box (needs ``cma``)         evolution strategy
ARS        episode return, normalized linear policy (V2-t)   parameter-space random search
=========  ===============================================  ===============================

Each method is one batched class (``B`` trials at once, the protocol
:class:`~wlps.search.baselines.protocol.BatchedMethod`), and the per-trial class named here
is that class with one trial on the ask/tell loop
(:class:`~wlps.search.baselines.protocol.BatchedSearch`). :mod:`wlps.search.baselines.registry`
lists every benchmarked method once. EMPS (eq. 4) lives in :mod:`wlps.search.emps`; the
recommended WLPS in :mod:`wlps.search.proximal`; the samplers in :mod:`wlps.rollout`.
"""

from .ars import ARS
from .cmaes import CMAES, MissingDependencyError
from .gradient import ENAC, GPOMDP
from .pgpe import PGPE
from .power import PoWER
from .protocol import BatchedMethod
from .rwr import RWR

__all__ = ["RWR", "PoWER", "GPOMDP", "ENAC", "PGPE", "CMAES", "ARS", "BatchedMethod", "MissingDependencyError"]
