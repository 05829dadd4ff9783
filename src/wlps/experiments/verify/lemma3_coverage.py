r"""``lemma3_coverage``: Wald intervals of Lemma 3 against the Monte Carlo truth.

Wald intervals from the default sandwich (Lemma 3) cover :math:`\bar\theta_n` at the nominal
rate, within a binomial tolerance, and the sandwich sd matches the Monte Carlo sd. Every standard
error comes from the fit results of :func:`wlps.estimation.weighted_mle` (``cov_params`` for each
``cov_type``), so the check tests the library's inference, not a copy of it.

On the paper's LQG the lag terms :math:`\Gamma_i` of Lemma 3's :math:`\Sigma` are a few per cent
of :math:`\Gamma` (HC0, without them, covers too), so they are tested in a second task where they
are not (:func:`lag_task`, see *Where the lag terms matter* in ``docs/inference.md``): the
one-dimensional LQR :math:`x' = a x + u` with :math:`a = -0.5`, cost :math:`x^2` and the
order-0 policy :math:`u \sim N(\theta_0, \sigma_u^2)`. There the sandwich covers and HC0 does not.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import norm

from ..._validation import Interval, ParameterError, WlpsError, check
from ...envs import lqg_truth, lqr_truth
from ...envs.lqr import LQRTask
from ...estimation import COV_TYPES, default_maxlags, replicate_sd, weighted_mle
from ...features.maps import Polynomial
from ...policies.linear_gaussian import LinearGaussianPolicy
from ...returns import discounted_returns
from ...search.batched import trial_rng
from .shared import (HOLDS, HOLDS_IN_PART, LENGTH, REFUTED, REPLICATIONS, Claim, Record, Setting, check_lengths,
                     frozen_map, sequences, stream_index, vec)

__all__ = ["CovTypeFigures", "CoverageBlock", "ContrastBlock", "LagBlock", "Lemma3Config", "Lemma3Result",
           "lag_sequences", "lag_task", "run"]

NAME = "lemma3_coverage"
#: Lemma 3's second sentence, quoted.
STATEMENT = (r"Furthermore, the right hand side of Eq. (9) converges to a Gaussian distribution whose mean and "
             r"covariance are, respectively, zero and $\mathbf{A}^{-1}\Sigma(\mathbf{A}^{-1})^\top$")
#: The definition of Sigma in Lemma 3, quoted: the lag terms Gamma_i are part of it.
LAG_STATEMENT = (r"where $\Sigma := \Sigma(\bar{\theta}) = \Gamma(\bar{\theta}) + \sum_{i=2}^{\infty} "
                 r"\Gamma_i(\bar{\theta}) + \sum_{j=2}^{\infty} \Gamma_j(\bar{\theta})^\top$")
#: Setting index of the lag task's streams (``stream_index(NAME, LAG_STREAM)``): clear of the
#: lengths (0, 1, ...) and the contrast (their count) of the LQG blocks.
LAG_STREAM = 99


@dataclass(frozen=True)
class Lemma3Config:
    """Sizes and tolerances of ``lemma3_coverage``.

    Parameters
    ----------
    coverage_n : int >= 10
        The length at which the check is decided.
    coverage_extra_ns : tuple of int >= 10
        Further lengths that are only reported (the paper's n = 200).
    coverage_replications : int in [2, 10^6)
        Independent sequences per length.
    coverage_level : float in (0, 1)
        Nominal level of the intervals.
    coverage_z : float > 0
        Width of the binomial tolerance of a coverage rate, in binomial standard errors
        (2.576: a 99 % band).
    sd_tolerance : float > 0
        Allowed relative gap between the sandwich sd and the Monte Carlo sd.
    coverage_contrast : (beta, c) or None
        A reported-only setting at ``coverage_n`` where the weights depend strongly on the
        action (short horizon, small offset), so the model-based ``"fisher"`` covariance fails
        while the sandwich does not.
    lag_setting : (a, beta, c) or None
        The task where the lag terms of Sigma matter (:func:`lag_task`): transition ``a`` in
        (-1, 1), discount ``beta``, reward offset ``c``. It decides ``passed`` (the sandwich must
        cover there, within ``coverage_z`` binomial SEs, with its sd within ``z`` SEs of the Monte
        Carlo sd) and the claim ``lemma3_lag_terms`` (HC0 must not). None leaves it out.
    lag_n : int >= 10
        Sequence length of the lag task.
    lag_replications : int in [2, 10^6)
        Independent sequences of the lag task.
    """

    coverage_n: int = 1000
    coverage_extra_ns: tuple = (200,)
    coverage_replications: int = 4000
    coverage_level: float = 0.95
    coverage_z: float = 2.576
    sd_tolerance: float = 0.10
    coverage_contrast: tuple | None = (0.5, 6.0)
    lag_setting: tuple | None = (-0.5, 0.8, 2.0)
    lag_n: int = 2000
    lag_replications: int = 4000

    def __post_init__(self):
        check("coverage_n", self.coverage_n, LENGTH)
        extra = tuple(self.coverage_extra_ns)
        if extra:
            check_lengths("coverage_extra_ns", extra)
        if len(extra) >= LAG_STREAM - 1:
            raise ParameterError(f"coverage_extra_ns must hold fewer than {LAG_STREAM - 1} lengths; got {len(extra)}.")
        object.__setattr__(self, "coverage_extra_ns", extra)
        check("coverage_replications", self.coverage_replications, REPLICATIONS)
        check("coverage_level", self.coverage_level, Interval(0.0, 1.0, closed="neither"))
        check("coverage_z", self.coverage_z, Interval(0.0, None, closed="neither"))
        check("sd_tolerance", self.sd_tolerance, Interval(0.0, None, closed="neither"))
        if self.coverage_contrast is not None:
            if len(self.coverage_contrast) != 2:
                raise ParameterError(f"coverage_contrast must be (beta, c) or None; got {self.coverage_contrast!r}.")
            check("coverage_contrast beta", self.coverage_contrast[0], Interval(0.0, 1.0, closed="left"))
            check("coverage_contrast c", self.coverage_contrast[1], Interval(0.0, None, closed="neither"))
            object.__setattr__(self, "coverage_contrast", tuple(float(v) for v in self.coverage_contrast))
        if self.lag_setting is not None:
            if len(self.lag_setting) != 3:
                raise ParameterError(f"lag_setting must be (a, beta, c) or None; got {self.lag_setting!r}.")
            check("lag_setting a", self.lag_setting[0], Interval(-1.0, 1.0, closed="neither"),
                  "The state x' = a x + u must be stationary.")
            check("lag_setting beta", self.lag_setting[1], Interval(0.0, 1.0, closed="left"))
            check("lag_setting c", self.lag_setting[2], Interval(0.0, None, closed="neither"))
            object.__setattr__(self, "lag_setting", tuple(float(v) for v in self.lag_setting))
        check("lag_n", self.lag_n, LENGTH)
        check("lag_replications", self.lag_replications, REPLICATIONS)

    @property
    def ns(self) -> tuple:
        """``coverage_n`` first, then the reported-only lengths."""
        return (self.coverage_n,) + tuple(n for n in self.coverage_extra_ns if n != self.coverage_n)


@dataclass(frozen=True)
class CovTypeFigures(Record):
    """Coverage and size of the intervals of one covariance type at one n."""

    coverage: tuple  #: share of replications whose interval covers theta_bar_n, per parameter
    coverage_ok: bool  #: within the binomial tolerance of the level, for every parameter, and no failed fit
    sd: tuple  #: RMS of the standard errors over the replications (those the library gave)
    sd_ratio: tuple  #: sd / Monte Carlo sd
    sd_ratio_se: tuple
    failed: int  #: replications whose cov_params raised (counted as not covering)
    failure: str  #: the first such error, or ""


@dataclass(frozen=True)
class CoverageBlock(Record):
    """The figures of one length n, for every covariance type."""

    n: int
    maxlags: int  #: bandwidth of the default sandwich
    target: tuple  #: theta_bar_n (closed form)
    mc_sd: tuple  #: replicate sd of theta_hat_n
    mc_sd_se: tuple
    coverage_tolerance: float  #: coverage_z binomial SEs
    by_cov_type: Mapping  #: cov_type -> CovTypeFigures
    by_maxlags: Mapping  #: sandwich bandwidth (as text) -> CovTypeFigures; at coverage_n only
    bias: tuple
    bias_over_sd: tuple


@dataclass(frozen=True)
class ContrastBlock(CoverageBlock):
    """A :class:`CoverageBlock` at another discount and reward offset (reported only)."""

    beta: float
    reward_offset: float


@dataclass(frozen=True)
class LagBlock(CoverageBlock):
    """A :class:`CoverageBlock` of the lag task (:func:`lag_task`), where the scores are serially
    correlated; its target is 0 (by symmetry, see :func:`lag_task`)."""

    a: float
    beta: float
    reward_offset: float
    negative_weight_share: float  #: share of the weights Q_i below 0 (kept, as everywhere here)
    sd_ok: bool  #: |sandwich sd / MC sd - 1| <= z SE


@dataclass(frozen=True)
class Lemma3Result(Record):
    """Outcome of ``lemma3_coverage``; the headline figures are those of the default sandwich at
    ``coverage_n``."""

    passed: bool
    criterion: str
    claims: tuple  #: of Claim
    n: int
    level: float
    replications: int
    coverage: tuple
    coverage_tolerance: float
    sd_ratio: tuple
    sd_ratio_se: tuple
    params: tuple
    by_n: tuple  #: of CoverageBlock, ``coverage_n`` first
    contrast: ContrastBlock | None
    lag: LagBlock | None


def bandwidth_alternatives(n: int) -> tuple:
    """Sandwich bandwidths compared with the rule at ``coverage_n``: none (HC0), the rule, twice
    it, and n/10 (large bandwidths bias the sd downward: the scores sum to zero at the root)."""
    rule = default_maxlags(n)
    return tuple(sorted({0, rule, 2 * rule, max(1, n // 10)}))


def _block(rows, model, target, n: int, config: Lemma3Config, bandwidths: tuple = ()) -> dict:
    """The fields of a :class:`CoverageBlock` from ``rows``, an iterable of one ``(x, u, q)`` per
    replication: one weighted fit and its intervals per replication (and, for each of
    ``bandwidths``, the sandwich's at that bandwidth).

    A replication whose ``cov_params`` raises one of the library's errors, or gives a variance
    that is not positive, has no interval: it is counted in ``failed`` and as not covering, so a
    broken covariance shows as a figure (a coverage off its level), and the first error is kept.
    """
    target = np.asarray(target, dtype=float)
    lvl = config.coverage_level
    alpha = 1.0 - lvl
    z = float(norm.ppf(1.0 - alpha / 2.0))
    # bandwidth 0 is "hc0" and the rule is "sandwich": computed once
    extra = [L for L in bandwidths if L not in (0, default_maxlags(n))]
    keys = list(COV_TYPES) + [("sandwich", L) for L in extra]
    est, covered, se = [], {k: [] for k in keys}, {k: [] for k in keys}
    failed = {k: [] for k in keys}
    for x, u, q in rows:
        fit = weighted_mle(model, x, u, q, negative_weights="allow")
        est.append(fit.params)
        for key in keys:
            ct, L = (key, None) if isinstance(key, str) else key
            try:
                var = np.diag(fit.cov_params(ct, maxlags=L))
                if not np.all(var > 0):  # NaN included
                    failed[key].append(f"cov_params({ct!r}) gave the variances {var.tolist()}")
            except WlpsError as e:
                failed[key].append(f"{type(e).__name__}: {e}")
                var = np.full(fit.params.shape, np.nan)
            bse = np.sqrt(np.where(var > 0, var, np.nan))
            # the interval of fit.conf_int(alpha, cov_type=ct), params -/+ z bse, without
            # its per-call z quantile (a tenth of the check's time); no interval never covers
            covered[key].append(np.abs(fit.params - target) <= z * bse)
            se[key].append(bse)
    est = np.asarray(est)
    R_ = est.shape[0]
    tol = config.coverage_z * math.sqrt(lvl * (1.0 - lvl) / R_)
    mc_sd, mc_sd_se = replicate_sd(est)
    figures = {}
    for key in keys:
        cover = np.mean(covered[key], axis=0)
        s_ = np.asarray(se[key])
        given = np.all(np.isfinite(s_), axis=1)
        rms = np.sqrt(np.mean(np.square(s_[given]), axis=0)) if given.any() else np.full(est.shape[1], np.nan)
        ratio = rms / mc_sd
        figures[key] = CovTypeFigures(
            coverage=vec(cover),
            coverage_ok=bool(np.all(np.abs(cover - lvl) <= tol)) and not failed[key],
            sd=vec(rms),
            sd_ratio=vec(ratio),
            sd_ratio_se=vec(ratio * mc_sd_se / mc_sd),
            failed=len(failed[key]),
            failure=failed[key][0][:300] if failed[key] else "",
        )
    bias = est.mean(axis=0) - target
    return dict(n=n, maxlags=default_maxlags(n), target=vec(target), mc_sd=vec(mc_sd), mc_sd_se=vec(mc_sd_se),
                coverage_tolerance=tol, by_cov_type=frozen_map((ct, figures[ct]) for ct in COV_TYPES),
                by_maxlags=frozen_map((str(L), figures["hc0" if L == 0 else "sandwich" if L == default_maxlags(n)
                                               else ("sandwich", L)]) for L in bandwidths),
                bias=vec(bias), bias_over_sd=vec(bias / mc_sd))


def _coverage_at(setting: Setting, config: Lemma3Config, j: int, n: int, bandwidths: tuple = ()) -> dict:
    """:func:`_block` on the paper's LQG: setting ``j`` of the check's streams, the order-1
    policy, target the closed-form truncated root ``wlps_root(..., horizon=n)``."""
    beta, c = setting.beta, setting.reward_offset
    target = lqg_truth.wlps_root(setting.behaviour, beta, c, horizon=n)
    model = LinearGaussianPolicy(Polynomial(order=1), variance=lqg_truth.SIGMA_U2)
    rows = ((x, u, q) for X, U, R in sequences(setting, NAME, j, n, config.coverage_replications)
            for x, u, q in zip(X, U, discounted_returns(R, beta)))
    return _block(rows, model, target, n, config, bandwidths)


# ------------------------------------------------------------------------ the lag task
def lag_task(a: float, c: float) -> LQRTask:
    r"""The task where the lag terms of Lemma 3's :math:`\Sigma` matter.

    The one-dimensional :class:`~wlps.envs.lqr.LQRTask` :math:`x' = a x + u` (no transition
    noise), reward :math:`r = c - x^2` (no action cost), acted on by the order-0 policy
    :math:`u \sim N(0, \sigma_u^2)`, :math:`\sigma_u^2 = 0.5`, from its stationary law
    :math:`N(0, \sigma_u^2/(1 - a^2))` (:func:`wlps.envs.lqr_truth.stationary_state_moments`).

    Why the lag terms show here: the conditional mean of the score given the state,
    :math:`g(x) = E[Q\,e \mid x] = \sigma_u^2 \partial_u Q(x, u)`, is linear in x with slope
    :math:`2 \beta V_2 a` (:math:`V_2 < 0` the value's quadratic coefficient), and the order-0
    policy cannot absorb it. The action noise at step i moves :math:`x_{i+l}` by
    :math:`a^{l-1}`, so :math:`\sum_l \Gamma_l` has the sign of :math:`-V_2 a/(1-a)`: negative
    (HC0 too wide) for a > 0, positive (HC0 too narrow) for a < 0, and largest near
    :math:`a = -1/2` relative to the size of the weights.

    The target :math:`\bar\theta_n` is 0 exactly, for every n and beta: the law of the
    sequence is unchanged by :math:`(x, u) \to (-x, -u)` and the reward is even, so
    :math:`E[\sum_i Q_i u_i] = 0`.
    """
    S = np.array([[lqg_truth.SIGMA_U2]])
    moments = lqr_truth.stationary_state_moments([[a]], [[1.0]], [[0.0]], None, S, [[0.0]])
    return LQRTask(A=[[a]], B=[[1.0]], Q=[[1.0]], R=[[0.0]], noise_cov=[[0.0]], reward_offset=c,
                   initial_mean=moments.mean, initial_cov=moments.cov)


def lag_sequences(setting: Setting, config: Lemma3Config):
    """Yield ``(X, U, R)`` blocks, each (b, n), of ``lag_replications`` sequences of
    :func:`lag_task` at ``lag_setting``, replication r from stream
    ``stream_index("lemma3_coverage", LAG_STREAM) + r`` (n + 1 standard normals: the initial
    state, then the action noise)."""
    a, _, c = config.lag_setting
    task = lag_task(a, c)
    n, reps = config.lag_n, config.lag_replications
    base = stream_index(NAME, LAG_STREAM)
    block = max(1, min(reps, setting.chunk_elements // (n + 1)))
    sigma_u = math.sqrt(lqg_truth.SIGMA_U2)
    for lo in range(0, reps, block):
        hi = min(reps, lo + block)
        z = np.empty((hi - lo, n + 1))
        for r in range(lo, hi):
            trial_rng(setting.seed, base + r).standard_normal(out=z[r - lo])
        U = sigma_u * z[:, 1:]
        X = np.empty_like(U)
        x, still = task.initial_state(z[:, :1]), np.zeros((hi - lo, 1))
        for i in range(n):
            X[:, i] = x[:, 0]
            x = task.transition(x, U[:, i : i + 1], still)
        yield X, U, task.reward(X[..., None], U[..., None])


def _lag_at(setting: Setting, config: Lemma3Config) -> LagBlock:
    """The :class:`LagBlock`: the order-0 fit of each lag-task sequence, target 0."""
    a, beta, c = config.lag_setting
    n = config.lag_n
    model = LinearGaussianPolicy(Polynomial(order=0), variance=lqg_truth.SIGMA_U2)
    neg = [0, 0]

    def rows():
        for X, U, R in lag_sequences(setting, config):
            Q = discounted_returns(R, beta)
            neg[0] += int(np.sum(Q < 0))
            neg[1] += Q.size
            yield from zip(X, U, Q)

    rule = default_maxlags(n)  # the rule against none and twice it (n/10 is costly at this n; see by_n[0])
    fig = _block(rows(), model, np.zeros(1), n, config, (0, rule, 2 * rule))
    sw = fig["by_cov_type"]["sandwich"]
    sd_ok = bool(np.all(np.abs(np.asarray(sw.sd_ratio) - 1.0) <= setting.z * np.asarray(sw.sd_ratio_se)))
    return LagBlock(**fig, a=a, beta=beta, reward_offset=c, negative_weight_share=neg[0] / neg[1], sd_ok=sd_ok)


def _lag_ok(fig: CovTypeFigures, z: float) -> bool:
    """Coverage within its binomial tolerance and sd within z SEs of the Monte Carlo sd."""
    r, se = np.asarray(fig.sd_ratio), np.asarray(fig.sd_ratio_se)
    return fig.coverage_ok and bool(np.all(np.abs(r - 1.0) <= z * se))


def _lag_claim(setting: Setting, config: Lemma3Config, lag: LagBlock) -> Claim:
    """The verdict on the lag terms of Sigma: the sandwich (with them) covers in the lag task and
    HC0 (Gamma alone) does not."""
    sw, hc0 = lag.by_cov_type["sandwich"], lag.by_cov_type["hc0"]
    tol, R = lag.coverage_tolerance, config.lag_replications
    where = (f"x' = {lag.a:g} x + u, r = {lag.reward_offset:g} - x^2, beta = {lag.beta:g}, order-0 policy, "
             f"n = {lag.n}")
    figs = (f"the sandwich (L = {lag.maxlags}) covers {_fmt(sw.coverage)} with sd ratio {_fmt(sw.sd_ratio)}; "
            f"HC0 covers {_fmt(hc0.coverage)} with sd ratio {_fmt(hc0.sd_ratio)} (tolerance +-{tol:.4f}, "
            f"sd ratio SE {_fmt(sw.sd_ratio_se)})")
    if _lag_ok(sw, setting.z) and not _lag_ok(hc0, setting.z):
        verdict, cond = HOLDS, f"where the scores are serially correlated ({where}): {figs}"
    elif _lag_ok(sw, setting.z):
        verdict, cond = HOLDS_IN_PART, f"the lag terms do not show at {where}: {figs}"
    else:
        verdict, cond = REFUTED, f"at {where} the sandwich misses: {figs}"
    cover = sw.coverage[0]
    return Claim(claim="lemma3_lag_terms", statement=LAG_STATEMENT, section="§3.2, Lemma 3", verdict=verdict,
                 condition=cond, figure=f"coverage of WeightedFitResult.conf_int (sandwich) in the lag task "
                 f"({where})", value=cover, se=math.sqrt(cover * (1.0 - cover) / R),
                 target=f"{config.coverage_level:g} within {config.coverage_z:g} binomial SEs, and HC0 "
                 f"(without the lag terms) outside it or its sd ratio beyond {setting.z:g} SEs of 1")


def _claim(setting: Setting, config: Lemma3Config, by_n) -> Claim:
    """The verdict on Lemma 3's normal limit with the sandwich covariance, from the default
    sandwich's coverage and sd ratio at ``coverage_n`` and at the other lengths."""
    z, lvl, R = setting.z, config.coverage_level, config.coverage_replications
    main = by_n[0]
    sw = main.by_cov_type["sandwich"]
    ratio, ratio_se = np.asarray(sw.sd_ratio), np.asarray(sw.sd_ratio_se)
    main_ok = sw.coverage_ok and bool(np.all(np.abs(ratio - 1.0) <= z * ratio_se))
    short = [b for b in by_n[1:] if not b.by_cov_type["sandwich"].coverage_ok]
    hc0 = np.asarray(main.by_cov_type["hc0"].sd_ratio)
    lag_note = (f"; the lag terms of Sigma are small on this LQG (HC0, without them, has sd ratio "
                f"{_fmt(hc0)} at n = {main.n}): lemma3_lag_terms tests them in a task where they are not"
                if config.lag_setting is not None else
                f"; the lag terms of Sigma are small on this LQG (HC0, without them, has sd ratio "
                f"{_fmt(hc0)} at n = {main.n}), so this does not test them")
    if main_ok and not short:
        verdict = HOLDS
        cond = f"coverage within {config.coverage_z:g} binomial SEs and sd ratio within {z:g} SEs of 1" + lag_note
    elif main_ok:
        verdict = HOLDS_IN_PART
        cond = (f"at n = {main.n}; at n = " + ", ".join(
            f"{b.n} the sandwich intervals cover {_fmt(b.by_cov_type['sandwich'].coverage)} "
            f"(tolerance +-{b.coverage_tolerance:.3f}, sd ratio {_fmt(b.by_cov_type['sandwich'].sd_ratio)})"
            for b in short) + lag_note)
    else:
        verdict = REFUTED
        cond = f"at n = {main.n} the sandwich's coverage {_fmt(sw.coverage)} or sd ratio {_fmt(ratio)} misses"
    k = int(np.argmax(np.abs(np.asarray(sw.coverage) - lvl)))
    cover = sw.coverage[k]
    return Claim(claim="lemma3_normality", statement=STATEMENT, section="§3.2, Lemma 3", verdict=verdict,
                 condition=cond, figure=f"coverage of WeightedFitResult.conf_int (sandwich), "
                 f"{('theta_0', 'theta_1')[k]}, n = {main.n}",
                 value=cover, se=math.sqrt(cover * (1.0 - cover) / R),
                 target=f"{lvl:g} within {config.coverage_z:g} binomial SEs")


def _fmt(v) -> str:
    return "(" + ", ".join(f"{x:.3f}" for x in v) + ")"


def run(setting: Setting, config: Lemma3Config) -> Lemma3Result:
    r"""Coverage of Lemma 3 intervals and the sandwich sd against the replicate (Monte Carlo) sd.

    At n = ``coverage_n`` (and, reported only, at ``coverage_extra_ns``), each of
    ``coverage_replications`` independent sequences is fitted by
    :func:`~wlps.estimation.weighted_mle`; its ``cov_params`` gives the standard errors of every
    ``cov_type``: the default ``"sandwich"`` (Bartlett, bandwidth rule), ``"hc0"`` and
    ``"fisher"``, and the Wald interval of ``conf_int``, ``params -/+ z bse``, is checked for
    covering; at ``coverage_n`` also the sandwich at the bandwidths of
    :func:`bandwidth_alternatives` (``cov_params(maxlags=L)``). The target is the
    closed-form :math:`\bar\theta_n`. The Monte Carlo sd is the replicate estimator
    (:func:`~wlps.estimation.replicate_sd`).

    The lag task (:func:`lag_task` at ``lag_setting``; ``lag_replications`` sequences of length
    ``lag_n``, order-0 fits, target 0) is where the lag terms of Sigma matter: there the sandwich
    must cover and HC0 must not for the claim ``lemma3_lag_terms`` to hold, and the bandwidth
    rule is compared with its alternatives again.

    Returns
    -------
    Lemma3Result
        ``passed`` iff at ``coverage_n``, for both parameters, the default sandwich's coverage
        is within ``coverage_z`` binomial SEs of ``coverage_level`` and its RMS sd is within
        ``sd_tolerance`` of the Monte Carlo sd, and (with a lag task) in the lag task its
        coverage is within ``coverage_z`` binomial SEs and its sd within ``z`` SEs of the Monte
        Carlo sd. ``by_n`` holds the figures of every n and covariance type; ``contrast`` the
        same figures at ``coverage_contrast`` (reported only); ``lag`` those of the lag task.

    Weights
    -------
    Raw ``Q_i^beta`` (``negative_weights="allow"``: a rare negative ``Q_i`` is kept while the
    weighted likelihood stays concave); the ``"fisher"`` column shows the model-based
    covariance, which is not justified under reward weights (it is reported, never used for
    ``passed``). At the paper's beta = 0.99, c = 10 the weights vary little and it happens to be
    close; ``contrast`` shows a setting where it is not.
    """
    ns = config.ns
    by_n = tuple(CoverageBlock(**_coverage_at(setting, config, j, n, bandwidth_alternatives(n) if j == 0 else ()))
                 for j, n in enumerate(ns))
    contrast = None
    if config.coverage_contrast is not None:
        b, cc = config.coverage_contrast
        fig = _coverage_at(replace(setting, beta=b, reward_offset=cc), config, len(ns), config.coverage_n)
        contrast = ContrastBlock(**fig, beta=b, reward_offset=cc)
    lag = _lag_at(setting, config) if config.lag_setting is not None else None
    main = by_n[0]
    sw = main.by_cov_type["sandwich"]
    ratio_ok = bool(np.all(np.abs(np.asarray(sw.sd_ratio) - 1.0) <= config.sd_tolerance))
    lag_ok = lag is None or _lag_ok(lag.by_cov_type["sandwich"], setting.z)
    criterion = (f"at n={config.coverage_n}: coverage of {config.coverage_level:g} sandwich intervals "
                 f"within {config.coverage_z:g} binomial SEs, and |sandwich sd / MC sd - 1| <= "
                 f"{config.sd_tolerance:g}, for theta_0 and theta_1")
    if lag is not None:
        criterion += (f"; in the lag task (n={lag.n}), coverage within {config.coverage_z:g} binomial SEs and "
                      f"sandwich sd within {setting.z:g} SEs of the MC sd")
    return Lemma3Result(
        passed=bool(sw.coverage_ok and ratio_ok and lag_ok),
        claims=(_claim(setting, config, by_n),) + ((_lag_claim(setting, config, lag),) if lag is not None else ()),
        criterion=criterion,
        n=config.coverage_n,
        level=config.coverage_level,
        replications=config.coverage_replications,
        coverage=sw.coverage,
        coverage_tolerance=main.coverage_tolerance,
        sd_ratio=sw.sd_ratio,
        sd_ratio_se=sw.sd_ratio_se,
        params=("theta_0", "theta_1"),
        by_n=by_n,
        contrast=contrast,
        lag=lag,
    )
