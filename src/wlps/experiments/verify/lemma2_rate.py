r"""``lemma2_rate``: consistency and rate of the WLPS estimate (Lemmas 2-3).

At a fixed behaviour policy, the WLPS estimate :math:`\hat\theta_n` (eq. 7) tends to
:math:`\bar\theta_n`, the root of the closed-form expected estimating function of a length-n
sequence (``wlps_root(..., horizon=n)``); the log-log slope of the RMSE against n is about -1/2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..._validation import ParameterError, check
from ...envs import lqg_truth
from ...features.maps import poly_features
from ...returns import discounted_returns
from .shared import REPLICATIONS, Record, Setting, check_lengths, ols_slope, sequences, solve_sequences, vec

__all__ = ["Lemma2Config", "Lemma2Result", "RateRow", "run"]

NAME = "lemma2_rate"


@dataclass(frozen=True)
class Lemma2Config:
    """Sizes of ``lemma2_rate``.

    Parameters
    ----------
    rate_ns : tuple of int >= 10
        Sequence lengths n (at least two, for a slope).
    rate_replications : int in [2, 10^6)
        Independent sequences per length.
    """

    rate_ns: tuple = (100, 200, 500, 1000, 2000, 5000, 10000)
    rate_replications: int = 2000

    def __post_init__(self):
        object.__setattr__(self, "rate_ns", check_lengths("rate_ns", self.rate_ns))
        if len(self.rate_ns) < 2:
            raise ParameterError(f"rate_ns must hold at least two lengths for a slope; got {self.rate_ns!r}.")
        check("rate_replications", self.rate_replications, REPLICATIONS)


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
class Lemma2Result(Record):
    """Outcome of ``lemma2_rate``: ``passed`` iff ``slope`` lies in [-0.6, -0.4]."""

    passed: bool
    criterion: str
    slope: float  #: OLS slope of ln RMSE on ln n
    slope_se: float
    expected_slope: float
    slope_n_ge_1000: float  #: the same over n >= 1000 (NaN with fewer than two such n)
    slope_n_ge_1000_se: float
    replications: int
    params: tuple
    by_n: tuple  #: of RateRow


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
    return Lemma2Result(
        passed=bool(-0.6 <= slope <= -0.4),
        criterion="OLS slope of ln RMSE(theta_hat_n - theta_bar_n) on ln n in [-0.6, -0.4]",
        slope=slope,
        slope_se=slope_se,
        expected_slope=-0.5,
        slope_n_ge_1000=slope_big,
        slope_n_ge_1000_se=slope_big_se,
        replications=config.rate_replications,
        params=("theta_0", "theta_1"),
        by_n=tuple(rows),
    )
