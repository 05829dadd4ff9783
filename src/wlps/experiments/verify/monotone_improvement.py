r"""``monotone_improvement``: does the analytic :math:`\eta(\theta_t)` rise along WLPS iterations?

The paper says WLPS increases the expected reward "monotonically at each iteration". Two
readings get a verdict each: in expectation (the population map
:math:`\theta_{t+1} = \bar\theta(\theta_t)`) and per sampled step (the share of improving steps
along chains at large n, with its standard error).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..._validation import Interval, check
from ...envs import lqg_truth
from ...envs.lqg import LQGTask
from ...search.batched import ChainSpec, run_lqg_chains
from .lemma2_rate import BIAS_ALLOWANCE
from .shared import (HOLDS, HOLDS_IN_PART, REFUTED, REPLICATIONS, Claim, Record, Setting, check_lengths, check_stable,
                     stream_index, vec)

__all__ = ["KernelFigures", "MonotoneConfig", "MonotoneResult", "MonotoneRow", "PopulationRun", "improvement_band",
           "population_map", "run"]

NAME = "monotone_improvement"
#: §3.1, after Algorithm 1, quoted: read per iteration and in expectation (the expected update).
STATEMENT_EXPECTED = r"It should be noted that WLPS guarantees to monotonically increase the expected reward $\eta(\theta)$"
#: The abstract, quoted: read for every sampled iteration.
STATEMENT_SAMPLED = ("WLPS is guaranteed to increase the expected reward monotonically at each iteration")


@dataclass(frozen=True)
class MonotoneConfig:
    """Sizes of ``monotone_improvement``.

    Parameters
    ----------
    monotone_ns : tuple of int >= 10
        Samples per iteration.
    monotone_trials : int in [2, 10^6)
        Independent chains per n.
    monotone_iterations : int >= 1
        Iterations of every chain.
    monotone_start : (theta_0, theta_1)
        Start of the chains (a stable policy).
    monotone_population_start : (theta_0, theta_1)
        Start of the untruncated population map run to its fixed point -K_beta (from the side
        where it crosses the average-reward optimum).
    monotone_population_iterations : int >= 1
        Length of that run.
    monotone_kernel_trials, monotone_kernel_n : int
        Chains and samples of the two kernel checks (:class:`KernelFigures`): one update from
        (0, -1.5) at beta = 0.9, where the expected update is 0.063 in theta_1, and 10
        iterations of Algorithm 2 (orders 0-2, IC with normalised weights) from (0, -0.5).
    """

    monotone_ns: tuple = (5000, 20000)
    monotone_trials: int = 200
    monotone_iterations: int = 100
    monotone_start: tuple = (0.0, -0.3)
    monotone_population_start: tuple = (0.0, -1.2)
    monotone_population_iterations: int = 3000
    monotone_kernel_trials: int = 200
    monotone_kernel_n: int = 2000

    def __post_init__(self):
        object.__setattr__(self, "monotone_ns", check_lengths("monotone_ns", self.monotone_ns))
        check("monotone_trials", self.monotone_trials, REPLICATIONS)
        check("monotone_iterations", self.monotone_iterations, Interval(1, None, integer=True))
        check("monotone_population_iterations", self.monotone_population_iterations,
              Interval(1, None, integer=True))
        check("monotone_kernel_trials", self.monotone_kernel_trials, REPLICATIONS)
        check("monotone_kernel_n", self.monotone_kernel_n, Interval(10, None, integer=True))
        for name in ("monotone_start", "monotone_population_start"):
            object.__setattr__(self, name, check_stable(name, getattr(self, name)))


@dataclass(frozen=True)
class MonotoneRow(Record):
    """The figures of one n (samples per iteration)."""

    n: int
    trials_used: int  #: chains that never stopped and stayed stable
    trials_stopped: int
    share_improving: float  #: mean over chains of the share of steps with eta(theta_t+1) > eta(theta_t)
    share_improving_se: float
    share_improving_first_quarter: float
    share_improving_last_quarter: float
    share_gain_part_improving: float  #: the same for the theta_1 part of eta alone
    eta_start: float
    eta_end_mean: float
    eta_rise_mean: float
    eta_rise_se: float
    share_trials_eta_rose: float
    eta_mean_path: tuple  #: mean eta(theta_t) over chains, per iteration
    theta1_median_end: float
    population_eta_path: tuple  #: eta along the population map with horizon n
    population_theta1_end: float
    population_share_improving: float
    population_ok: bool  #: every population step outside the band improves
    share_ok: bool
    rise_ok: bool
    first_step: tuple  #: mean over chains of theta_1 - theta_0 (the fused kernel's first update)
    first_step_se: tuple
    first_step_truth: tuple  #: wlps_root(start, horizon=n) - start (closed form)
    first_step_ok: bool  #: within z SE + 3/n for both parameters


@dataclass(frozen=True)
class KernelFigures(Record):
    """The fused kernel against the library's readable parts.

    ``step``: one WLPS update of every chain from ``start`` at ``beta`` (stationary start), whose
    mean must be the closed-form expected update ``wlps_root(start, beta, horizon=n) - start``
    within z SE + 3/n. ``ic``: along Algorithm 2 chains (orders 0-2, the normalised IC), the
    order the kernel chose must be the argmax of :func:`wlps.selection.criterion_from_llf` on the
    kernel's own recorded weighted log-likelihoods, every time.
    """

    beta: float
    start: tuple
    n: int
    trials: int
    step: tuple
    step_se: tuple
    step_truth: tuple
    step_ok: bool
    ic_decisions: int  #: iterations compared (every candidate fitted, chain running)
    ic_disagreements: int  #: of them, where the kernel's choice is not wlps.selection's
    ic_share_order: tuple  #: share of decisions per order 0, 1, 2 (by wlps.selection)
    ic_ok: bool


@dataclass(frozen=True)
class PopulationRun(Record):
    """The untruncated population map from ``monotone_population_start`` to its fixed point."""

    start: tuple
    iterations: int
    theta1_end: float
    fixed_point_theta1: float  #: -K_beta
    share_improving: float
    non_improving_steps: int
    non_improving_all_inside_band: bool
    first_non_improving_step: int | None
    theta1_at_first_non_improving: float | None
    eta_loss_inside_band: float
    eta_end: float


@dataclass(frozen=True)
class MonotoneResult(Record):
    """Outcome of ``monotone_improvement``: ``passed`` iff at every n the kernel's mean first step
    is the closed-form expected update; ``claims`` holds the verdicts on the expected-update
    reading and the sampled reading of the monotone-improvement statement."""

    passed: bool
    criterion: str
    claims: tuple  #: of Claim
    start: tuple
    iterations: int
    eta_optimum: float  #: eta at the average-reward optimum
    band_theta1: tuple  #: [-K_avg, -K_beta]
    share_gain_with_n: float  #: share_improving at the largest n minus that at the smallest
    share_gain_with_n_se: float
    population_to_fixed_point: PopulationRun
    by_n: tuple  #: of MonotoneRow
    kernel: KernelFigures


def improvement_band(beta) -> tuple[float, float]:
    """``(-K_avg, -K_beta)`` sorted: where WLPS's fixed point and eta's maximiser disagree."""
    k_beta = -float(lqg_truth.optimal_params(beta)[1])
    k_avg = float(lqg_truth.average_reward_gain())
    lo, hi = sorted((-k_avg, -k_beta))
    return lo, hi


def population_map(start, beta, c, horizon, iterations):
    r"""Iterates of :math:`\theta_{t+1} = \bar\theta(\theta_t)` (``wlps_root``) from ``start``, and their eta.

    Returns ``(pop, eta)``: shape (iterations + 1, 2) and (iterations + 1,).
    """
    p = np.array([float(v) for v in start])
    pop = [p]
    for _ in range(iterations):
        p = lqg_truth.wlps_root(p, beta, c, horizon=horizon)
        pop.append(p)
    pop = np.array(pop)
    return pop, lqg_truth.stationary_reward(pop[:, 0], pop[:, 1], c)


def _in_band(theta1, band):
    """Whether each theta_1 lies in ``band = [lo, hi]`` (with a 1e-12 margin)."""
    return (theta1 >= band[0] - 1e-12) & (theta1 <= band[1] + 1e-12)


#: Setting of the kernel's one-step check: far from the fixed point, with a short horizon.
KERNEL_BETA, KERNEL_START = 0.9, (0.0, -1.5)
#: Algorithm 2 chains of the kernel's IC check.
KERNEL_IC_START, KERNEL_IC_ORDERS, KERNEL_IC_ITERATIONS = (0.0, -0.5), (0, 1, 2), 10


def _kernel(setting: Setting, config: MonotoneConfig, index: int) -> KernelFigures:
    """:class:`KernelFigures`: the fused kernel's update and its IC choice against the library."""
    from ...selection import criterion_from_llf

    c, n, T = setting.reward_offset, config.monotone_kernel_n, config.monotone_kernel_trials
    mean, var = lqg_truth.stationary_state_moments(*KERNEL_START)
    task = LQGTask(reward_offset=float(c), initial_mean=float(mean), initial_sd=math.sqrt(float(var)))
    base = stream_index(NAME, index)
    rec = run_lqg_chains(task, [ChainSpec(start=KERNEL_START, orders=(1,))], trials=range(base, base + T),
                         n_iter=1, n_samples=n, beta=KERNEL_BETA, seed=setting.seed, chunk_size=64)
    ok_rows = rec.status[:, 0] == 0
    step = rec.theta[ok_rows, 0, 1, :2] - rec.theta[ok_rows, 0, 0, :2]
    s_mean, s_se = step.mean(axis=0), step.std(axis=0, ddof=1) / math.sqrt(step.shape[0])
    truth = lqg_truth.wlps_root(KERNEL_START, KERNEL_BETA, c, horizon=n) - np.asarray(KERNEL_START)
    step_ok = bool(ok_rows.all() and np.all(np.abs(s_mean - truth) <= setting.z * s_se + BIAS_ALLOWANCE / n))
    # Algorithm 2 on the shared sample: the kernel's choice against wlps.selection on its own wll
    base = stream_index(NAME, index + 1)
    sel = run_lqg_chains(LQGTask(reward_offset=float(c)),
                         [ChainSpec(start=KERNEL_IC_START, orders=KERNEL_IC_ORDERS, criterion="ic")],
                         trials=range(base, base + T), n_iter=KERNEL_IC_ITERATIONS, n_samples=n,
                         beta=setting.beta, seed=setting.seed, chunk_size=64)
    chosen, wll, qsum, nfail = sel.chosen[:, 0], sel.wll[:, 0], sel.qsum[:, 0], sel.nfail[:, 0]
    use = (chosen >= 0) & (nfail == 0)
    m = np.asarray(KERNEL_IC_ORDERS, dtype=float) + 1.0
    scores = criterion_from_llf("ic", wll[use][:, list(KERNEL_IC_ORDERS)], m, n, qsum[use][:, None],
                                weights="normalized")
    expected = np.asarray(KERNEL_IC_ORDERS)[np.argmax(scores, axis=1)]
    dis = int(np.sum(expected != chosen[use]))
    return KernelFigures(
        beta=KERNEL_BETA, start=KERNEL_START, n=n, trials=T, step=vec(s_mean), step_se=vec(s_se),
        step_truth=vec(truth), step_ok=step_ok, ic_decisions=int(use.sum()), ic_disagreements=dis,
        ic_share_order=tuple(float(np.mean(expected == k)) for k in KERNEL_IC_ORDERS),
        ic_ok=bool(use.sum() > 0 and dis == 0),
    )


def _claims(setting: Setting, rows, demo: PopulationRun, band) -> tuple:
    """The two readings of "monotonically", each with its verdict."""
    z = setting.z
    # in expectation: the population map theta_t+1 = theta_bar(theta_t)
    pop_all = all(r.population_share_improving == 1.0 for r in rows) and demo.non_improving_steps == 0
    pop_out = all(r.population_ok for r in rows) and demo.non_improving_all_inside_band
    if pop_all:
        v_e, c_e = HOLDS, "every step of the expected update raises eta, also across the average-reward optimum"
    elif pop_out:
        v_e = HOLDS_IN_PART
        c_e = (f"for theta_1 outside [{band[0]:.4f}, {band[1]:.4f}] = [-K_avg, -K_beta]: inside, WLPS's fixed point "
               f"-K_beta is not eta's maximiser -K_avg and the expected update lowers eta "
               f"({demo.non_improving_steps} of {demo.iterations} steps of the untruncated map, eta lost "
               f"{demo.eta_loss_inside_band:.2g} in all)")
    else:
        v_e, c_e = REFUTED, "the expected update lowers eta outside the band between the two optima"
    expected = Claim(claim="monotone_expected", statement=STATEMENT_EXPECTED, section="§3.1, after Algorithm 1",
                     verdict=v_e, condition=c_e,
                     figure="share of expected-update steps (untruncated population map) that raise eta",
                     value=demo.share_improving, se=float("nan"),
                     target="1 (every step), or < 1 only inside [-K_avg, -K_beta]")
    # per sampled iteration: every step must raise eta
    worst = min(rows, key=lambda r: r.share_improving)
    best = max(rows, key=lambda r: r.share_improving)
    if 1.0 - worst.share_improving <= z * worst.share_improving_se:
        v_s, c_s = HOLDS, f"every sampled step raises eta within {z:g} SEs"
    else:
        v_s = REFUTED
        c_s = (f"{100 * (1 - worst.share_improving):.0f} % of sampled steps lower eta at n = {worst.n} "
               f"({100 * (1 - best.share_improving):.0f} % at n = {best.n}); only the mean over chains rises "
               f"(eta {worst.eta_start:.4g} -> {worst.eta_end_mean:.4g}, +-{worst.eta_rise_se:.2g})")
    sampled = Claim(claim="monotone_sampled", statement=STATEMENT_SAMPLED, section="Abstract (also §1, §5)",
                    verdict=v_s, condition=c_s, figure=f"share of sampled steps that raise eta, n = {worst.n}",
                    value=worst.share_improving, se=worst.share_improving_se, target=f"1 within {z:g} SE")
    return expected, sampled


def run(setting: Setting, config: MonotoneConfig) -> MonotoneResult:
    r"""Does the analytic :math:`\eta(\theta_t)` rise along WLPS iterations (§3, "monotonically")?

    For each n in ``monotone_ns``, ``monotone_trials`` independent WLPS chains (Algorithm 1,
    raw ``Q^beta``, state carried over, the fused kernel) run ``monotone_iterations``
    iterations from ``monotone_start``; :math:`\eta(\theta_t)` is
    ``lqg_truth.stationary_reward``. A step improves if :math:`\eta(\theta_{t+1}) > \eta(\theta_t)`.
    Beside it, the *population* map :math:`\theta_{t+1} = \bar\theta(\theta_t)` (``wlps_root``
    with horizon n), whose steps all improve except, possibly, between the discounted optimum
    :math:`-K_\beta` and the average-reward optimum, where WLPS's fixed point is not
    :math:`\eta`'s maximiser.

    Returns
    -------
    MonotoneResult
        ``passed`` (the library's part) iff for every n the chains' mean first update matches
        the closed-form expected update ``wlps_root(start, horizon=n) - start`` within ``z``
        SEs + 3/n (its finite-sample bias). ``claims``: ``monotone_expected``, the statement
        read per iteration in expectation (the population map raises eta at every step:
        holds, or holds in part if it fails only inside [-K_avg, -K_beta]), and
        ``monotone_sampled``, read per sampled step (holds only if the share of improving
        steps is 1 within ``z`` SEs). The share, the rise of the mean eta and the population
        figures are reported per n.
    """
    beta, c = setting.beta, setting.reward_offset
    task = LQGTask(reward_offset=float(c))
    start = config.monotone_start
    band = improvement_band(beta)
    rows = []
    ok = True
    for j, n in enumerate(config.monotone_ns):
        base = stream_index(NAME, j)
        # the kernel draws a trial's noise for all iterations at once: bound the chunk's memory
        chunk = max(2, min(256, 8 * setting.chunk_elements // (config.monotone_iterations * (2 * n + 1))))
        rec = run_lqg_chains(task, [ChainSpec(start=start, orders=(1,))],
                             trials=range(base, base + config.monotone_trials),
                             n_iter=config.monotone_iterations, n_samples=n, beta=beta,
                             seed=setting.seed, chunk_size=chunk)
        theta = rec.theta[:, 0]
        good = (rec.status[:, 0] == 0) & np.all((theta[..., 1] > -2) & (theta[..., 1] < 0), axis=1)
        th = theta[good]
        eta = lqg_truth.stationary_reward(th[..., 0], th[..., 1], c)
        imp = np.diff(eta, axis=1) > 0
        share_t = imp.mean(axis=1)
        T = share_t.size
        share, share_se = float(share_t.mean()), float(share_t.std(ddof=1) / math.sqrt(T))
        eta_gain = lqg_truth.stationary_reward(np.zeros_like(th[..., 1]), th[..., 1], c)
        imp_gain = np.diff(eta_gain, axis=1) > 0
        d_eta = eta[:, -1] - eta[:, 0]
        rise_se = float(d_eta.std(ddof=1) / math.sqrt(T))
        # population map from the same start
        pop, eta_pop = population_map(start, beta, c, n, config.monotone_iterations)
        pop_imp = np.diff(eta_pop) > 0
        outside = ~_in_band(pop[1:, 1], band)
        pop_ok = bool(np.all(pop_imp | ~outside))
        share_ok = share - 0.5 > setting.z * share_se
        rise_ok = float(d_eta.mean()) > setting.z * rise_se
        # the library's part: the kernel's first update from the common start is, on average,
        # the closed-form expected update theta_bar_n(start) (Lemma 2), up to its O(1/n) bias
        step = th[:, 1] - th[:, 0]
        step_mean, step_se = step.mean(axis=0), step.std(axis=0, ddof=1) / math.sqrt(T)
        step_truth = lqg_truth.wlps_root(start, beta, c, horizon=n) - np.asarray(start)
        step_ok = bool(np.all(np.abs(step_mean - step_truth) <= setting.z * step_se + BIAS_ALLOWANCE / n))
        ok &= step_ok
        quarter = max(1, imp.shape[1] // 4)
        rows.append(MonotoneRow(
            n=n,
            trials_used=int(T),
            trials_stopped=int((~good).sum()),
            share_improving=share,
            share_improving_se=share_se,
            share_improving_first_quarter=float(imp[:, :quarter].mean()),
            share_improving_last_quarter=float(imp[:, -quarter:].mean()),
            share_gain_part_improving=float(imp_gain.mean()),
            eta_start=float(eta[:, 0].mean()),
            eta_end_mean=float(eta[:, -1].mean()),
            eta_rise_mean=float(d_eta.mean()),
            eta_rise_se=rise_se,
            share_trials_eta_rose=float(np.mean(d_eta > 0)),
            eta_mean_path=tuple(eta.mean(axis=0).tolist()),
            theta1_median_end=float(np.median(th[:, -1, 1])),
            population_eta_path=tuple(eta_pop.tolist()),
            population_theta1_end=float(pop[-1, 1]),
            population_share_improving=float(pop_imp.mean()),
            population_ok=pop_ok,
            share_ok=bool(share_ok),
            rise_ok=bool(rise_ok),
            first_step=vec(step_mean),
            first_step_se=vec(step_se),
            first_step_truth=vec(step_truth),
            first_step_ok=step_ok,
        ))
    # the untruncated population map to its fixed point, crossing the average-reward optimum
    pop, eta_pop = population_map(config.monotone_population_start, beta, c, None,
                                  config.monotone_population_iterations)
    d_pop = np.diff(eta_pop)
    inside = _in_band(pop[1:, 1], band)
    worse = d_pop <= 0
    demo_ok = bool(np.all(~worse | inside))
    first_bad = int(np.flatnonzero(worse)[0]) if worse.any() else None
    demo = PopulationRun(
        start=tuple(pop[0].tolist()),
        iterations=config.monotone_population_iterations,
        theta1_end=float(pop[-1, 1]),
        fixed_point_theta1=float(lqg_truth.optimal_params(beta)[1]),
        share_improving=float(np.mean(~worse)),
        non_improving_steps=int(worse.sum()),
        non_improving_all_inside_band=demo_ok,
        first_non_improving_step=first_bad,
        theta1_at_first_non_improving=None if first_bad is None else float(pop[first_bad, 1]),
        eta_loss_inside_band=float(-d_pop[worse].sum()) if worse.any() else 0.0,
        eta_end=float(eta_pop[-1]),
    )
    claims = _claims(setting, rows, demo, band)
    kernel = _kernel(setting, config, len(config.monotone_ns))
    return MonotoneResult(
        passed=bool(ok and kernel.step_ok and kernel.ic_ok),
        kernel=kernel,
        criterion=("for every n: the mean first update of the fused kernel is the closed-form expected update "
                   "wlps_root(start, horizon=n) - start within z SE + 3/n; the same from (0, -1.5) at beta = 0.9 "
                   "(a step of 0.063); and the kernel's IC choice (orders 0-2) is wlps.selection's on its own "
                   "weighted log-likelihoods"),
        claims=claims,
        start=start,
        iterations=config.monotone_iterations,
        eta_optimum=float(lqg_truth.stationary_reward(0.0, -lqg_truth.average_reward_gain(), c)),
        band_theta1=band,
        share_gain_with_n=rows[-1].share_improving - rows[0].share_improving,
        share_gain_with_n_se=math.hypot(rows[-1].share_improving_se, rows[0].share_improving_se),
        population_to_fixed_point=demo,
        by_n=tuple(rows),
    )
