r"""``lemma2_rate``: consistency and rate of the WLPS estimate (Lemmas 2-3).

At a fixed behaviour policy, the WLPS estimate :math:`\hat\theta_n` (eq. 7) tends to
:math:`\bar\theta_n`, the root of the closed-form expected estimating function of a length-n
sequence (``wlps_root(..., horizon=n)``); the log-log slope of the RMSE against n is about -1/2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..._validation import Interval, ParameterError, check
from ...envs import lqg_truth
from ...features.maps import poly_features
from ...returns import discounted_returns
from .shared import (HOLDS, HOLDS_IN_PART, LENGTH, REFUTED, REPLICATIONS, Claim, Record, Setting, check_lengths,
                     check_stable, ols_slope, sequences, solve_sequences, vec)

__all__ = ["FarBlock", "Lemma2Config", "Lemma2Result", "RateRow", "run"]

NAME = "lemma2_rate"
#: Lemma 2, quoted.
STATEMENT_CONSISTENCY = (r"If Assumptions 1-7 are satisfied, then estimator $\hat{\theta}_n$ given by estimating "
                         r"equation (7) shows consistency, i.e., estimator $\hat{\theta}_n$ converges to parameter "
                         r"$\bar{\theta}$ in probability.")
#: The rate stated before Lemma 3, quoted.
STATEMENT_RATE = r"Lemma 3 shows that the estimator converges at the rate $O_p(n^{-1/2})$."
#: Allowance for the O(1/n) finite-sample bias of a ratio estimator, times 1/n (measured: <= 1/n).
BIAS_ALLOWANCE = 3.0


@dataclass(frozen=True)
class Lemma2Config:
    """Sizes of ``lemma2_rate``.

    Parameters
    ----------
    rate_ns : tuple of int >= 10
        Sequence lengths n (at least two, for a slope).
    rate_replications : int in [2, 10^6)
        Independent sequences per length.
    rate_far_beta, rate_far_behaviour, rate_far_n, rate_far_replications
        A behaviour policy far from the WLPS fixed point, where :math:`\bar\theta` and
        :math:`\theta'` are many standard errors apart (0.063 in theta_1 at the defaults): the
        estimate must land on :math:`\bar\theta`, not on :math:`\theta'` (where an unweighted
        MLE lands).
    """

    rate_ns: tuple = (100, 200, 500, 1000, 2000, 5000, 10000)
    rate_replications: int = 2000
    rate_far_beta: float = 0.9
    rate_far_behaviour: tuple = (0.0, -1.5)
    rate_far_n: int = 2000
    rate_far_replications: int = 1000

    def __post_init__(self):
        object.__setattr__(self, "rate_ns", check_lengths("rate_ns", self.rate_ns))
        if len(self.rate_ns) < 2:
            raise ParameterError(f"rate_ns must hold at least two lengths for a slope; got {self.rate_ns!r}.")
        check("rate_replications", self.rate_replications, REPLICATIONS)
        check("rate_far_beta", self.rate_far_beta, Interval(0.0, 1.0, closed="left"))
        object.__setattr__(self, "rate_far_behaviour",
                           check_stable("rate_far_behaviour", self.rate_far_behaviour, " (a stable policy)"))
        check("rate_far_n", self.rate_far_n, LENGTH)
        check("rate_far_replications", self.rate_far_replications, REPLICATIONS)


@dataclass(frozen=True)
class RateRow(Record):
    """The figures of one length n."""

    n: int
    target: tuple  #: theta_bar_n (closed form)
    rmse: float  #: sqrt(E |theta_hat_n - theta_bar_n|^2)
    rmse_se: float  #: delta-method SE of rmse
    sqrt_n_rmse: float
    rmse_by_param: tuple
    bias: tuple  #: mean of theta_hat_n - theta_bar_n, per parameter
    bias_se: tuple


@dataclass(frozen=True)
class FarBlock(Record):
    """Bias of the WLPS estimate against theta_bar and against theta', far from the fixed point.

    ``unit_weights_*`` are the same figures for the unweighted MLE (all weights 1) on the same
    sequences: it estimates theta', so a check that it passed would not tell the two apart.
    """

    beta: float
    behaviour: tuple  #: theta'
    n: int
    replications: int
    target: tuple  #: theta_bar_n
    step: tuple  #: theta_bar_n - theta'
    bias_vs_theta_bar: tuple  #: mean of theta_hat - theta_bar_n
    bias_vs_theta_prime: tuple  #: mean of theta_hat - theta'
    bias_se: tuple
    allowance: tuple  #: z SE + 3/n, per parameter
    on_theta_bar: bool  #: |bias_vs_theta_bar| <= allowance for every parameter
    off_theta_prime: bool  #: |bias_vs_theta_prime| > allowance for some parameter
    unit_weights_bias_vs_theta_bar: tuple
    unit_weights_bias_vs_theta_prime: tuple
    unit_weights_on_theta_bar: bool


@dataclass(frozen=True)
class Lemma2Result(Record):
    """Outcome of ``lemma2_rate``: ``passed`` iff ``slope`` lies in [-0.6, -0.4] and, far from the
    fixed point, the estimate lands on theta_bar and off theta'; ``claims`` holds the verdicts on
    Lemma 2 (consistency for theta_bar) and on the rate of Lemma 3."""

    passed: bool
    criterion: str
    claims: tuple  #: of Claim
    slope: float  #: OLS slope of ln RMSE on ln n
    slope_se: float
    expected_slope: float
    slope_n_ge_1000: float  #: the same over n >= 1000 (NaN with fewer than two such n)
    slope_n_ge_1000_se: float
    replications: int
    params: tuple
    by_n: tuple  #: of RateRow
    far: FarBlock


def _far(setting: Setting, config: Lemma2Config) -> FarBlock:
    """The estimate at ``rate_far_*`` against theta_bar and theta', with the unit-weight control."""
    from dataclasses import replace

    beta, n = config.rate_far_beta, config.rate_far_n
    far = replace(setting, beta=beta, behaviour=config.rate_far_behaviour)
    theta_p = np.asarray(config.rate_far_behaviour)
    target = lqg_truth.wlps_root(theta_p, beta, setting.reward_offset, horizon=n)
    est, unit = [], []
    index = len(config.rate_ns)  # a stream of its own, after those of rate_ns
    for X, U, R in sequences(far, NAME, index, n, config.rate_far_replications):
        Phi = poly_features(X, 1)
        est.append(solve_sequences(Phi, U, discounted_returns(R, beta)))
        unit.append(solve_sequences(Phi, U, np.ones_like(U)))
    est, unit = np.concatenate(est), np.concatenate(unit)
    se = est.std(axis=0, ddof=1) / math.sqrt(est.shape[0])
    allow = setting.z * se + BIAS_ALLOWANCE / n
    b_bar, b_prime = est.mean(axis=0) - target, est.mean(axis=0) - theta_p
    u_bar, u_prime = unit.mean(axis=0) - target, unit.mean(axis=0) - theta_p
    return FarBlock(
        beta=beta, behaviour=vec(theta_p), n=n, replications=config.rate_far_replications, target=vec(target),
        step=vec(target - theta_p), bias_vs_theta_bar=vec(b_bar), bias_vs_theta_prime=vec(b_prime),
        bias_se=vec(se), allowance=vec(allow),
        on_theta_bar=bool(np.all(np.abs(b_bar) <= allow)), off_theta_prime=bool(np.any(np.abs(b_prime) > allow)),
        unit_weights_bias_vs_theta_bar=vec(u_bar), unit_weights_bias_vs_theta_prime=vec(u_prime),
        unit_weights_on_theta_bar=bool(np.all(np.abs(u_bar) <= allow)),
    )


def run(setting: Setting, config: Lemma2Config) -> Lemma2Result:
    r"""Consistency and rate of the WLPS estimate (Lemmas 2-3).

    For each n in ``config.rate_ns``, ``rate_replications`` independent length-n sequences of
    the behaviour policy (stationary start) are fitted by eq. (7) with raw ``Q^beta`` weights
    (truncated at n, as in the paper). The target is the closed-form
    :math:`\bar\theta_n = E[\sum_i Q_i \phi_i\phi_i^\top]^{-1} E[\sum_i Q_i u_i \phi_i]`
    (``lqg_truth.wlps_root(behaviour, beta, c, horizon=n)``).

    Returns
    -------
    Lemma2Result
        ``passed`` iff the OLS slope of ln RMSE on ln n lies in [-0.6, -0.4]; ``slope`` and
        ``slope_se`` (from the delta-method SEs of ln RMSE), and per n (``by_n``): ``rmse``, its
        SE, ``sqrt_n_rmse``, ``bias`` and ``bias_se`` per component, ``target``.

    Weights
    -------
    Raw ``Q_i^beta`` of the rewards ``c - x^2 - u^2``; a rare negative ``Q_i`` near the end of
    a sequence is kept (the weighted Gram stays positive definite).
    """
    beta, c = setting.beta, setting.reward_offset
    rows = []
    for j, n in enumerate(config.rate_ns):
        target = lqg_truth.wlps_root(setting.behaviour, beta, c, horizon=n)
        est = np.concatenate([solve_sequences(poly_features(X, 1), U, discounted_returns(R, beta))
                              for X, U, R in sequences(setting, NAME, j, n, config.rate_replications)])
        err = est - target
        sq = np.sum(err**2, axis=1)
        mse, se_mse = float(sq.mean()), float(sq.std(ddof=1) / math.sqrt(sq.size))
        rows.append(RateRow(
            n=n,
            target=vec(target),
            rmse=math.sqrt(mse),
            rmse_se=se_mse / (2.0 * math.sqrt(mse)),
            sqrt_n_rmse=math.sqrt(n * mse),
            rmse_by_param=vec(np.sqrt(np.mean(err**2, axis=0))),
            bias=vec(err.mean(axis=0)),
            bias_se=vec(err.std(axis=0, ddof=1) / math.sqrt(est.shape[0])),
        ))
    x = np.log([r.n for r in rows])
    y = np.log([r.rmse for r in rows])
    se_y = np.array([r.rmse_se / r.rmse for r in rows])
    slope, slope_se = ols_slope(x, y, se_y)
    big = np.asarray([r.n for r in rows]) >= 1000
    if big.sum() >= 2:
        slope_big, slope_big_se = ols_slope(x[big], y[big], se_y[big])
    else:
        slope_big, slope_big_se = float("nan"), float("nan")
    far = _far(setting, config)
    slope_ok = bool(-0.6 <= slope <= -0.4)
    z = setting.z
    # the rate: the asymptotic slope is -1/2 exactly; the late slope (n >= 1000) decides if it has one
    s_fig, s_se = (slope_big, slope_big_se) if np.isfinite(slope_big) else (slope, slope_se)
    if abs(s_fig + 0.5) <= z * s_se:
        rate_v, rate_c = HOLDS, f"slope within {z:g} SEs of -1/2"
    elif slope_ok:
        rate_v = HOLDS_IN_PART
        rate_c = f"slope in [-0.6, -0.4] but {abs(s_fig + 0.5) / s_se:.1f} SEs from -1/2 at these n"
    else:
        rate_v, rate_c = REFUTED, "slope outside [-0.6, -0.4]"
    rmse_falls = bool(np.all(np.diff([r.rmse for r in rows]) < 0))
    k = int(np.argmax(np.abs(far.step)))
    if far.on_theta_bar and far.off_theta_prime and rmse_falls:
        cons_v = HOLDS
        cons_c = (f"RMSE falls with n, and at theta' = {far.behaviour} (beta = {far.beta:g}) the mean estimate is on "
                  f"theta_bar within {z:g} SEs + 3/n and {abs(far.bias_vs_theta_prime[k]) / far.bias_se[k]:.0f} SEs "
                  "from theta'")
    elif far.on_theta_bar and rmse_falls:
        cons_v = HOLDS_IN_PART
        cons_c = "on theta_bar, but theta_bar and theta' are not told apart at this size"
    else:
        cons_v, cons_c = REFUTED, "the mean estimate misses theta_bar by more than its tolerance, or RMSE does not fall"
    claims = (
        Claim(claim="lemma2_consistency", statement=STATEMENT_CONSISTENCY, section="§3.2, Lemma 2", verdict=cons_v,
              condition=cons_c, figure=f"mean(theta_hat) - theta_bar, {('theta_0', 'theta_1')[k]}, far from the "
              "fixed point", value=far.bias_vs_theta_bar[k], se=far.bias_se[k],
              target=f"0 within {z:g} SE + 3/n; theta_bar - theta' = {far.step[k]:.4g}"),
        Claim(claim="lemma3_rate", statement=STATEMENT_RATE, section="§3.2, before Lemma 3", verdict=rate_v,
              condition=rate_c, figure="slope of ln RMSE on ln n" + (" (n >= 1000)" if np.isfinite(slope_big) else ""),
              value=s_fig, se=s_se, target=f"-0.5 within {z:g} SE"),
    )
    return Lemma2Result(
        passed=bool(slope_ok and far.on_theta_bar and far.off_theta_prime),
        criterion=("OLS slope of ln RMSE(theta_hat_n - theta_bar_n) on ln n in [-0.6, -0.4], and far from the fixed "
                   "point the mean estimate is within z SE + 3/n of theta_bar and farther than that from theta'"),
        claims=claims,
        slope=slope,
        slope_se=slope_se,
        expected_slope=-0.5,
        slope_n_ge_1000=slope_big,
        slope_n_ge_1000_se=slope_big_se,
        replications=config.rate_replications,
        params=("theta_0", "theta_1"),
        by_n=tuple(rows),
        far=far,
    )
