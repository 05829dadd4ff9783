r"""``lemma3_coverage``: Wald intervals of Lemma 3 against the Monte Carlo truth.

Wald intervals from the default sandwich (Lemma 3) cover :math:`\bar\theta_n` at the nominal
rate, within a binomial tolerance, and the sandwich sd matches the Monte Carlo sd. Every standard
error comes from the fit results of :func:`wlps.estimation.weighted_mle` (``cov_params`` for each
``cov_type``), so the check tests the library's inference, not a copy of it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
from scipy.stats import norm

from ..._validation import Interval, ParameterError, check
from ...envs import lqg_truth
from ...estimation import COV_TYPES, default_maxlags, replicate_sd, weighted_mle
from ...features.maps import Polynomial
from ...policies.linear_gaussian import LinearGaussianPolicy
from ...returns import discounted_returns
from .shared import (HOLDS, HOLDS_IN_PART, LENGTH, REFUTED, REPLICATIONS, Claim, Record, Setting, check_lengths,
                     frozen_map, sequences, vec)

__all__ = ["CovTypeFigures", "CoverageBlock", "ContrastBlock", "Lemma3Config", "Lemma3Result", "run"]

NAME = "lemma3_coverage"
#: Lemma 3's second sentence, quoted.
STATEMENT = (r"Furthermore, the right hand side of Eq. (9) converges to a Gaussian distribution whose mean and "
             r"covariance are, respectively, zero and $\mathbf{A}^{-1}\Sigma(\mathbf{A}^{-1})^\top$")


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
    """

    coverage_n: int = 1000
    coverage_extra_ns: tuple = (200,)
    coverage_replications: int = 4000
    coverage_level: float = 0.95
    coverage_z: float = 2.576
    sd_tolerance: float = 0.10
    coverage_contrast: tuple | None = (0.5, 6.0)

    def __post_init__(self):
        check("coverage_n", self.coverage_n, LENGTH)
        extra = tuple(self.coverage_extra_ns)
        if extra:
            check_lengths("coverage_extra_ns", extra)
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

    @property
    def ns(self) -> tuple:
        """``coverage_n`` first, then the reported-only lengths."""
        return (self.coverage_n,) + tuple(n for n in self.coverage_extra_ns if n != self.coverage_n)


@dataclass(frozen=True)
class CovTypeFigures(Record):
    """Coverage and size of the intervals of one covariance type at one n."""

    coverage: tuple  #: share of replications whose interval covers theta_bar_n, per parameter
    coverage_ok: bool  #: within the binomial tolerance of the level, for every parameter
    sd: tuple  #: RMS of the standard errors over the replications
    sd_ratio: tuple  #: sd / Monte Carlo sd
    sd_ratio_se: tuple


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


def bandwidth_alternatives(n: int) -> tuple:
    """Sandwich bandwidths compared with the rule at ``coverage_n``: none (HC0), the rule, twice
    it, and n/10 (large bandwidths bias the sd downward: the scores sum to zero at the root)."""
    rule = default_maxlags(n)
    return tuple(sorted({0, rule, 2 * rule, max(1, n // 10)}))


def _coverage_at(setting: Setting, config: Lemma3Config, j: int, n: int, bandwidths: tuple = ()) -> dict:
    """The fields of a :class:`CoverageBlock`: one weighted fit and its intervals per replication
    (and, for each of ``bandwidths``, the sandwich's at that bandwidth)."""
    beta, c = setting.beta, setting.reward_offset
    target = lqg_truth.wlps_root(setting.behaviour, beta, c, horizon=n)
    model = LinearGaussianPolicy(Polynomial(order=1), variance=lqg_truth.SIGMA_U2)
    lvl = config.coverage_level
    alpha = 1.0 - lvl
    z = float(norm.ppf(1.0 - alpha / 2.0))
    # bandwidth 0 is "hc0" and the rule is "sandwich": computed once
    extra = [L for L in bandwidths if L not in (0, default_maxlags(n))]
    keys = list(COV_TYPES) + [("sandwich", L) for L in extra]
    est, covered, se = [], {k: [] for k in keys}, {k: [] for k in keys}
    for X, U, R in sequences(setting, NAME, j, n, config.coverage_replications):
        Q = discounted_returns(R, beta)
        for x, u, q in zip(X, U, Q):
            fit = weighted_mle(model, x, u, q, negative_weights="allow")
            est.append(fit.params)
            for key in keys:
                ct, L = (key, None) if isinstance(key, str) else key
                bse = np.sqrt(np.diag(fit.cov_params(ct, maxlags=L)))
                # the interval of fit.conf_int(alpha, cov_type=ct), params -/+ z bse, without
                # its per-call z quantile (a tenth of the check's time)
                covered[key].append(np.abs(fit.params - target) <= z * bse)
                se[key].append(bse)
    est = np.asarray(est)
    R_ = est.shape[0]
    tol = config.coverage_z * math.sqrt(lvl * (1.0 - lvl) / R_)
    mc_sd, mc_sd_se = replicate_sd(est)
    figures = {}
    for key in keys:
        cover = np.mean(covered[key], axis=0)
        rms = np.sqrt(np.mean(np.square(se[key]), axis=0))
        ratio = rms / mc_sd
        figures[key] = CovTypeFigures(
            coverage=vec(cover),
            coverage_ok=bool(np.all(np.abs(cover - lvl) <= tol)),
            sd=vec(rms),
            sd_ratio=vec(ratio),
            sd_ratio_se=vec(ratio * mc_sd_se / mc_sd),
        )
    bias = est.mean(axis=0) - target
    return dict(n=n, maxlags=default_maxlags(n), target=vec(target), mc_sd=vec(mc_sd), mc_sd_se=vec(mc_sd_se),
                coverage_tolerance=tol, by_cov_type=frozen_map((ct, figures[ct]) for ct in COV_TYPES),
                by_maxlags=frozen_map((str(L), figures["hc0" if L == 0 else "sandwich" if L == default_maxlags(n)
                                               else ("sandwich", L)]) for L in bandwidths),
                bias=vec(bias), bias_over_sd=vec(bias / mc_sd))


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

    Returns
    -------
    Lemma3Result
        ``passed`` iff at ``coverage_n``, for both parameters, the default sandwich's coverage
        is within ``coverage_z`` binomial SEs of ``coverage_level`` and its RMS sd is within
        ``sd_tolerance`` of the Monte Carlo sd. ``by_n`` holds the figures of every n and
        covariance type; ``contrast`` the same figures at ``coverage_contrast`` (reported only).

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
    main = by_n[0]
    sw = main.by_cov_type["sandwich"]
    ratio_ok = bool(np.all(np.abs(np.asarray(sw.sd_ratio) - 1.0) <= config.sd_tolerance))
    return Lemma3Result(
        passed=bool(sw.coverage_ok and ratio_ok),
        claims=(_claim(setting, config, by_n),),
        criterion=(f"at n={config.coverage_n}: coverage of {config.coverage_level:g} sandwich intervals "
                   f"within {config.coverage_z:g} binomial SEs, and |sandwich sd / MC sd - 1| <= "
                   f"{config.sd_tolerance:g}, for theta_0 and theta_1"),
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
    )
