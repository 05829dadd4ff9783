"""Every benchmarked policy-search method, once: its batched form, its per-trial form, its settings.

:data:`METHODS` is the one list that ``wlps bench learning``
(:func:`wlps.experiments.bench_learning.default_methods`), the tuning code
(:func:`~wlps.experiments.bench_learning.run_tuning`) and the tests read. Adding a baseline is
one file (its batched class, the protocol of :mod:`wlps.search.baselines.protocol`, and its
per-trial :class:`~wlps.search.baselines.protocol.BatchedSearch` class) plus one
:func:`register` call here.

Every factory is called as ``factory(model, start, rng, c)``: ``model`` the policy model,
``start`` (B, p) for ``batched`` and (p,) for ``per_trial``, ``rng`` a list of B exploration
generators (``batched``) or one generator (``per_trial``), and ``c`` a :class:`Settings`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from ..emps import EMPS, EpisodeAverageReward
from ..proximal import RECOMMENDED, BatchedProximalWLPS, ProximalWLPS
from ..weightings import ExponentialReturns, RankReturns, ShiftedReturns
from ..wlps import WLPS, DiscountedReturns
from ._batched import BatchedWLPS
from .ars import ARS, BatchedARS
from .cmaes import CMAES, BatchedCMAES
from .gradient import ENAC, GPOMDP, BatchedENAC, BatchedGPOMDP
from .pgpe import PGPE, BatchedPGPE
from .power import BatchedPoWER, PoWER
from .rwr import RWR

__all__ = ["METHODS", "RegisteredMethod", "Settings", "register"]


@dataclass(frozen=True)
class Settings:
    """What every factory gets: the discount, the episode length, the iterations and the
    method's hyper-parameters."""

    beta: float
    episode_length: int
    n_iter: int
    hyper: dict


@dataclass(frozen=True)
class RegisteredMethod:
    """One policy-search method in both forms.

    Attributes
    ----------
    name : str
    description : str
        May name hyper-parameters in braces, filled by ``description.format(**hyper)``.
    batched : callable(model, start (B, p), rngs, Settings) -> BatchedMethod
    per_trial : callable(model, start (p,), rng, Settings) -> PolicySearch
    tuned : callable(M, H) -> dict
        The hyper-parameters chosen on the benchmark's tuning trials, for ``M`` episodes of
        ``H`` steps per iteration.
    episodic : bool
        Samples ``M`` consecutive episodes per iteration (``LQGEpisodeSampler``), else one chain.
    action_noise : bool
        Acts with the model's action noise (False: with the mean policy).
    requires : str or None
        An optional module the method needs (it is left out of the benchmark without it).
    discrete : bool
        Also acts with a :class:`~wlps.policies.softmax.SoftmaxPolicy` (Discrete actions), so
        ``wlps run --baseline`` accepts such tasks; the others act with Gaussian policies only.
    """

    name: str
    description: str
    batched: Callable = field(repr=False)
    per_trial: Callable = field(repr=False)
    tuned: Callable = field(repr=False, default=lambda M, H: {})
    episodic: bool = False
    action_noise: bool = True
    requires: str | None = None
    discrete: bool = False


#: name -> RegisteredMethod, in the benchmark's order.
METHODS: dict = {}


def register(method: RegisteredMethod) -> RegisteredMethod:
    """Add ``method`` to :data:`METHODS` (a name may be registered once)."""
    if method.name in METHODS:
        raise ValueError(f"a method named {method.name!r} is already registered.")
    METHODS[method.name] = method
    return method


def _wlps(weighting):
    """The WLPS configuration with ``weighting(c)``, in both forms."""
    return dict(batched=lambda m, s, g, c: BatchedWLPS(m, s, weighting(c)),
                per_trial=lambda m, s, g, c: WLPS(m, s, weighting=weighting(c), max_iter=c.n_iter))


register(RegisteredMethod(
    "wlps", "recommended: proximal weighted MLE on GAE advantages, averaged (ProximalWLPS)",
    batched=lambda m, s, g, c: BatchedProximalWLPS(s, n_iter=c.n_iter, beta=c.beta, **c.hyper),
    per_trial=lambda m, s, g, c: ProximalWLPS(m, s, beta=c.beta, max_iter=c.n_iter, **c.hyper),
    tuned=lambda M, H: dict(RECOMMENDED)))
register(RegisteredMethod(
    "wlps-paper", "Algorithm 1 as written: Q^beta weights, c = 10 (WLPS)",
    **_wlps(lambda c: DiscountedReturns(c.beta, c.hyper["offset"])), tuned=lambda M, H: {"offset": 0.0}))
register(RegisteredMethod(
    "wlps-shift", "WLPS, weights Q - min Q (ShiftedReturns)", **_wlps(lambda c: ShiftedReturns(c.beta))))
register(RegisteredMethod(
    "wlps-rank", "WLPS, rank weights of Q (RankReturns)", **_wlps(lambda c: RankReturns(c.beta, **c.hyper)),
    tuned=lambda M, H: {"kind": "linear"}))
register(RegisteredMethod(
    "rwr", "step-based RWR, exp(Q/tau) with an ESS target (RWR)",
    batched=lambda m, s, g, c: BatchedWLPS(m, s, ExponentialReturns(c.beta, **c.hyper)),
    per_trial=lambda m, s, g, c: RWR(m, s, beta=c.beta, max_iter=c.n_iter, **c.hyper),
    tuned=lambda M, H: {"rule": "ess", "target": 0.5}))
register(RegisteredMethod(
    "emps", "EMPS (eq. 4): weights R_n of each 20-step episode (EMPS)",
    batched=lambda m, s, g, c: BatchedWLPS(m, s, EpisodeAverageReward(), episodes=c.hyper["episodes"]),
    per_trial=lambda m, s, g, c: EMPS(m, s, max_iter=c.n_iter),  # its episodes are the batch's
    tuned=lambda M, H: {"episodes": M}, episodic=True))
register(RegisteredMethod(
    "power", "PoWER, parameter exploration, best-{keep} memory (PoWER)",
    batched=lambda m, s, g, c: BatchedPoWER(s, g, beta=c.beta, **c.hyper),
    per_trial=lambda m, s, g, c: PoWER(m, s, rng=g, beta=c.beta, max_iter=c.n_iter, **c.hyper),
    tuned=lambda M, H: {"sigma": 0.2, "keep": 5, "episodes": M}, episodic=True, action_noise=False))
register(RegisteredMethod(
    "gpomdp", "GPOMDP with the optimal baseline (GPOMDP)",
    batched=lambda m, s, g, c: BatchedGPOMDP(m, s, beta=c.beta, **c.hyper),
    per_trial=lambda m, s, g, c: GPOMDP(m, s, beta=c.beta, max_iter=c.n_iter, **c.hyper),
    tuned=lambda M, H: {"learning_rate": 0.005}))
register(RegisteredMethod(
    "enac", "episodic natural actor-critic (ENAC)",
    batched=lambda m, s, g, c: BatchedENAC(m, s, beta=c.beta, **c.hyper),
    per_trial=lambda m, s, g, c: ENAC(m, s, beta=c.beta, max_iter=c.n_iter, **c.hyper),
    tuned=lambda M, H: {"learning_rate": 0.005, "episode_length": H}, episodic=True))
register(RegisteredMethod(
    "pgpe", "PGPE, symmetric sampling (PGPE)",
    batched=lambda m, s, g, c: BatchedPGPE(s, g, beta=c.beta, **c.hyper),
    per_trial=lambda m, s, g, c: PGPE(m, s, rng=g, beta=c.beta, max_iter=c.n_iter, **c.hyper),
    tuned=lambda M, H: {"pairs": M // 2, "sigma0": 0.15, "lr_mu": 0.05, "lr_sigma": 0.01},
    episodic=True, action_noise=False))
register(RegisteredMethod(
    "cmaes", "CMA-ES on the episode return (CMAES, needs cma)",
    batched=lambda m, s, g, c: BatchedCMAES(s, g, beta=c.beta, **c.hyper),
    per_trial=lambda m, s, g, c: CMAES(m, s, rng=g, beta=c.beta, max_iter=c.n_iter, **c.hyper),
    tuned=lambda M, H: {"popsize": M, "sigma0": 0.3}, episodic=True, action_noise=False, requires="cma"))
register(RegisteredMethod(
    "ars", "ARS V2-t: {directions} directions, top {top}, normalized inputs (ARS)",
    batched=lambda m, s, g, c: BatchedARS(m, s, g, **c.hyper),
    per_trial=lambda m, s, g, c: ARS(m, s, rng=g, max_iter=c.n_iter, **c.hyper),
    # sb3-contrib's defaults (RL Zoo's linear-policy entries use them), N = M // 2 directions so
    # that the 2N episodes fill the iteration; undiscounted returns as in the paper
    tuned=lambda M, H: {"directions": M // 2, "top": M // 2, "step_size": 0.02, "noise": 0.05,
                        "beta": 1.0},
    episodic=True, action_noise=False, discrete=True))
