r"""The paper's theory as executable checks on its LQG (``wlps verify``).

Five pure functions return data; :func:`run_verify` runs them all and :func:`main_verify`
also writes ``verify.json``, ``verify.md``, plots and a manifest. Every target is closed-form
truth from :mod:`wlps.envs.lqg_truth`, never a stored number:

``lemma2_rate``
    At a fixed behaviour policy, the WLPS estimate :math:`\hat\theta_n` (eq. 7) tends to
    :math:`\bar\theta_n`, the root of the closed-form expected estimating function of a
    length-n sequence (``wlps_root(..., horizon=n)``); the log-log slope of the RMSE against n
    is about -1/2 (Lemmas 2-3).
``lemma3_coverage``
    Wald intervals from the default sandwich (Lemma 3) cover :math:`\bar\theta_n` at the nominal
    rate, within a binomial tolerance, and the sandwich sd matches the Monte Carlo sd.
``theorem1_emps``
    WLPS and EMPS (eq. 4) on the same samples, as beta -> 1 at large n (Theorem 1), including
    the normalised steps that make the comparison non-trivial.
``theorem2_laplace``
    The log marginal weighted likelihood (eq. 10), integrated numerically, against
    :math:`L(\hat\theta) - (m/2)\ln n` (Theorem 2), and two variants.
``monotone_improvement``
    Along WLPS iterations at large n, the analytic :math:`\eta(\theta_t)` rises: share of
    improving steps and its standard error, and the population map.

Randomness: replication r of setting j of check k uses the stream
``trial_rng(seed, (100 k + j) 10^6 + r)``, so every number depends only on (config, seed).
All replications of a setting are simulated at once (``LQGTask.rollout`` on a (B, 2n+1)
noise block) and fitted by batched weighted least squares.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from scipy.special import logsumexp
from scipy.stats import norm

from .._validation import Interval, ParameterError, check
from ..envs import lqg_truth
from ..envs.lqg import LQGTask
from ..estimation.covariance import (
    default_maxlags,
    long_run_variance,
    replicate_sd,
    sandwich,
)
from ..returns import discounted_returns
from ..search.batched import ChainSpec, run_lqg_chains, trial_noise

__all__ = [
    "CHECKS",
    "VerifyConfig",
    "lemma2_rate",
    "lemma3_coverage",
    "main_verify",
    "monotone_improvement",
    "run_verify",
    "theorem1_emps",
    "theorem2_laplace",
]

_STREAM = {"lemma2_rate": 1, "lemma3_coverage": 2, "theorem1_emps": 3, "theorem2_laplace": 4,
           "monotone_improvement": 5}
_MAX_REPS = 1_000_000


def _ints(name, values, low):
    vals = tuple(values)
    if not vals:
        raise ParameterError(f"{name} must hold at least one value; got none.")
    for v in vals:
        check(name, v, Interval(low, None, integer=True))
    return vals


@dataclass(frozen=True)
class VerifyConfig:
    """Everything a ``wlps verify`` run depends on (recorded in verify.json).

    Parameters
    ----------
    seed : int
        Root seed of every stream.
    reward_offset : float
        The constant c of ``r = c - x^2 - u^2`` (weights must stay positive: c = 10).
    beta : float
        Discount of Q^beta (paper: 0.99) for every check except ``theorem1_emps``.
    behaviour : tuple
        ``(theta_0, theta_1)`` of the fixed behaviour policy of the one-step checks. The
        sequences start from its stationary law, as the closed-form truth assumes.
    z : float
        Tolerance, in standard errors, of the Monte Carlo comparisons (3: a 0.3 % false alarm
        rate per comparison under normality).
    coverage_z : float
        Width of the binomial tolerance of a coverage rate, in binomial standard errors
        (2.576: a 99 % band).
    rate_ns, rate_replications
        Sequence lengths and replications per length of ``lemma2_rate``.
    coverage_n, coverage_extra_ns, coverage_replications, coverage_level, sd_tolerance
        ``lemma3_coverage``: the length at which the check is decided, further lengths that are
        only reported (the paper's n = 200), replications, nominal level, and the allowed
        relative gap between the sandwich sd and the Monte Carlo sd.
    coverage_contrast : (beta, c) or None
        A reported-only setting at ``coverage_n`` where the weights depend strongly on the
        action (short horizon, small offset), so the model-based ``"fisher"`` covariance fails
        while the sandwich does not.
    emps_betas, emps_n, emps_sequences, emps_truth_n
        ``theorem1_emps``: discounts, the length and number of the shared sequences, and the
        length at which the closed-form WLPS steps are compared with the natural gradient.
    laplace_ns, laplace_replications, laplace_orders, laplace_prior_sd, laplace_grid,
    laplace_grid_halfwidth, laplace_scales
        ``theorem2_laplace``: lengths, replications, polynomial orders (m = order + 1 <= 2),
        the sd of the N(0, s^2 I) prior, grid points per axis, grid half-width in posterior
        sds, and reward offsets c of the closed-form scale comparison.
    monotone_ns, monotone_trials, monotone_iterations, monotone_start
        ``monotone_improvement``: samples per iteration, independent chains, iterations, and
        the start (theta_0, theta_1).
    monotone_population_start, monotone_population_iterations
        Start and length of the untruncated population map run to its fixed point -K_beta
        (from the side where it crosses the average-reward optimum).
    chunk_elements : int
        Largest noise block simulated at once (memory bound; results do not depend on it).
    """

    seed: int = 0
    reward_offset: float = 10.0
    beta: float = 0.99
    behaviour: tuple = (0.0, -0.5)
    z: float = 3.0
    coverage_z: float = 2.576
    rate_ns: tuple = (100, 200, 500, 1000, 2000, 5000, 10000)
    rate_replications: int = 2000
    coverage_n: int = 1000
    coverage_extra_ns: tuple = (200,)
    coverage_replications: int = 4000
    coverage_level: float = 0.95
    sd_tolerance: float = 0.10
    coverage_contrast: tuple | None = (0.5, 6.0)
    emps_betas: tuple = (0.9, 0.99, 0.999)
    emps_n: int = 10000
    emps_sequences: int = 2000
    emps_truth_n: int = 100000
    laplace_ns: tuple = (100, 200, 500, 1000, 2000, 5000, 10000)
    laplace_replications: int = 200
    laplace_orders: tuple = (0, 1)
    laplace_prior_sd: float = 1.0
    laplace_grid: int = 121
    laplace_grid_halfwidth: float = 8.0
    laplace_scales: tuple = (10.0, 100.0, 1000.0)
    monotone_ns: tuple = (5000, 20000)
    monotone_trials: int = 200
    monotone_iterations: int = 100
    monotone_start: tuple = (0.0, -0.3)
    monotone_population_start: tuple = (0.0, -1.2)
    monotone_population_iterations: int = 3000
    chunk_elements: int = 4_000_000

    def __post_init__(self):
        check("seed", self.seed, Interval(0, None, integer=True))
        check("reward_offset", self.reward_offset, Interval(0.0, None, closed="neither"),
              "The weights must be positive; the paper's LQG needs c > 0 (e.g. 10).")
        check("beta", self.beta, Interval(0.0, 1.0, closed="left"))
        if len(self.behaviour) != 2 or not -2.0 < float(self.behaviour[1]) < 0.0:
            raise ParameterError(
                f"behaviour must be (theta_0, theta_1) with -2 < theta_1 < 0 (a stable policy); got "
                f"{self.behaviour!r}."
            )
        check("z", self.z, Interval(0.0, None, closed="neither"))
        check("coverage_z", self.coverage_z, Interval(0.0, None, closed="neither"))
        _ints("rate_ns", self.rate_ns, 10)
        if len(self.rate_ns) < 2:
            raise ParameterError(f"rate_ns must hold at least two lengths for a slope; got {self.rate_ns!r}.")
        for name in ("rate_replications", "coverage_replications", "emps_sequences",
                     "laplace_replications", "monotone_trials"):
            check(name, getattr(self, name), Interval(2, _MAX_REPS - 1, integer=True))
        check("coverage_n", self.coverage_n, Interval(10, None, integer=True))
        _ints("coverage_extra_ns", self.coverage_extra_ns or (10,), 10)
        check("coverage_level", self.coverage_level, Interval(0.0, 1.0, closed="neither"))
        check("sd_tolerance", self.sd_tolerance, Interval(0.0, None, closed="neither"))
        if self.coverage_contrast is not None:
            if len(self.coverage_contrast) != 2:
                raise ParameterError(f"coverage_contrast must be (beta, c) or None; got {self.coverage_contrast!r}.")
            check("coverage_contrast beta", self.coverage_contrast[0], Interval(0.0, 1.0, closed="left"))
            check("coverage_contrast c", self.coverage_contrast[1], Interval(0.0, None, closed="neither"))
        for b in self.emps_betas:
            check("emps_betas", b, Interval(0.0, 1.0, closed="left"))
        if len(self.emps_betas) < 2 or list(self.emps_betas) != sorted(self.emps_betas):
            raise ParameterError(f"emps_betas must be at least two increasing discounts; got {self.emps_betas!r}.")
        check("emps_n", self.emps_n, Interval(10, None, integer=True))
        check("emps_truth_n", self.emps_truth_n, Interval(1, None, integer=True))
        _ints("laplace_ns", self.laplace_ns, 10)
        for k in self.laplace_orders:
            check("laplace_orders", k, Interval(0, 1, integer=True),
                  "Theorem 2 is integrated numerically for m = order + 1 <= 2.")
        check("laplace_prior_sd", self.laplace_prior_sd, Interval(0.0, None, closed="neither"))
        check("laplace_grid", self.laplace_grid, Interval(11, 2001, integer=True))
        check("laplace_grid_halfwidth", self.laplace_grid_halfwidth, Interval(3.0, None))
        for c in self.laplace_scales:
            check("laplace_scales", c, Interval(0.0, None, closed="neither"))
        _ints("monotone_ns", self.monotone_ns, 10)
        check("monotone_iterations", self.monotone_iterations, Interval(1, None, integer=True))
        check("monotone_population_iterations", self.monotone_population_iterations,
              Interval(1, None, integer=True))
        for name in ("monotone_start", "monotone_population_start"):
            v = getattr(self, name)
            if len(v) != 2 or not -2.0 < float(v[1]) < 0.0:
                raise ParameterError(f"{name} must be (theta_0, theta_1) with -2 < theta_1 < 0; got {v!r}.")
        check("chunk_elements", self.chunk_elements, Interval(1000, None, integer=True))

    @classmethod
    def quick(cls, seed: int = 0, **overrides) -> VerifyConfig:
        """A small configuration for tests (a few seconds); the checks keep their meaning."""
        small = {
            "seed": seed,
            "rate_ns": (100, 300, 1000, 3000), "rate_replications": 400,
            "coverage_n": 1000, "coverage_extra_ns": (), "coverage_replications": 1000,
            "emps_betas": (0.9, 0.95, 0.99), "emps_n": 2000, "emps_sequences": 500, "emps_truth_n": 100000,
            "laplace_ns": (100, 1000, 10000), "laplace_replications": 40, "laplace_grid": 81,
            "monotone_ns": (5000, 20000), "monotone_trials": 100, "monotone_iterations": 20,
        }
        small.update(overrides)
        return cls(**small)

    def to_dict(self) -> dict:
        return asdict(self)


# ------------------------------------------------------------------------------ helpers
def _task(config: VerifyConfig) -> LQGTask:
    """The paper's LQG started from the stationary law of the behaviour policy."""
    b0, b1 = (float(v) for v in config.behaviour)
    mean, var = lqg_truth.stationary_state_moments(b0, b1)
    return LQGTask(reward_offset=float(config.reward_offset), initial_mean=float(mean),
                   initial_sd=math.sqrt(float(var)))


def _base_index(check_name: str, setting: int) -> int:
    return (100 * _STREAM[check_name] + setting) * _MAX_REPS


def _sequences(config: VerifyConfig, check_name: str, setting: int, n: int, reps: int):
    """Yield ``(X, U, R)`` blocks, each (b, n), of ``reps`` independent sequences of length n."""
    task = _task(config)
    coef = np.asarray(config.behaviour, dtype=float)
    base = _base_index(check_name, setting)
    block = max(1, min(reps, config.chunk_elements // (2 * n + 1)))
    sigma_u = math.sqrt(lqg_truth.SIGMA_U2)
    for lo in range(0, reps, block):
        hi = min(reps, lo + block)
        z = np.empty((hi - lo, 2 * n + 1))
        for r in range(lo, hi):
            trial_noise(config.seed, base + r, 1, n, out=z[r - lo : r - lo + 1])
        X, U, R, _, _, div = task.rollout(np.tile(coef, (hi - lo, 1)), z, sigma_u=sigma_u)
        if div.any():  # a stable behaviour policy never gets here
            raise RuntimeError(f"{int(div.sum())} sequences diverged from a stable behaviour policy.")
        yield X, U, R


def _design(X: np.ndarray, m: int) -> np.ndarray:
    """Polynomial features (1, x, ..., x^(m-1)), shape X.shape + (m,)."""
    return X[..., None] ** np.arange(m)


def _gram(Phi, W, U):
    """Per-sequence ``Phi^T W Phi`` (B, m, m) and ``Phi^T W u`` (B, m)."""
    WPhi = W[..., None] * Phi
    return np.swapaxes(WPhi, -1, -2) @ Phi, np.einsum("bni,bn->bi", WPhi, U)


def _solve(G, h):
    """Batched solve of symmetric positive definite systems after unit-diagonal scaling."""
    d = np.sqrt(np.diagonal(G, axis1=-2, axis2=-1))
    Gs = G / (d[..., :, None] * d[..., None, :])
    return np.linalg.solve(Gs, (h / d)[..., None])[..., 0] / d


def _slope(x, y, se_y):
    """OLS slope of y on x with its standard error from independent errors of y."""
    x, y, se_y = (np.asarray(a, dtype=float) for a in (x, y, se_y))
    c = (x - x.mean()) / np.sum((x - x.mean()) ** 2)
    return float(c @ y), float(np.sqrt(np.sum(c**2 * se_y**2)))


def _natural_gradient(theta, c, su2=lqg_truth.SIGMA_U2):
    r""":math:`\sigma^2 E_\mu[\phi\phi^\top]^{-1} \nabla\eta(\theta) / \eta(\theta)`, the natural gradient of ln eta."""
    t0, t1 = (float(v) for v in theta)
    h = 1e-6
    eta = float(lqg_truth.stationary_reward(t0, t1, c))
    g = np.array([
        (lqg_truth.stationary_reward(t0 + h, t1, c) - lqg_truth.stationary_reward(t0 - h, t1, c)) / (2 * h),
        (lqg_truth.stationary_reward(t0, t1 + h, c) - lqg_truth.stationary_reward(t0, t1 - h, c)) / (2 * h),
    ], dtype=float)
    mean, var = (float(v) for v in lqg_truth.stationary_state_moments(t0, t1))
    E_phiphi = np.array([[1.0, mean], [mean, var + mean**2]])
    return su2 * np.linalg.solve(E_phiphi, g) / eta


# ---------------------------------------------------------------------- lemma2_rate
def lemma2_rate(config: VerifyConfig) -> dict:
    r"""Consistency and rate of the WLPS estimate (Lemmas 2-3).

    For each n in ``config.rate_ns``, ``rate_replications`` independent length-n sequences of
    the behaviour policy (stationary start) are fitted by eq. (7) with raw ``Q^beta`` weights
    (truncated at n, as in the paper). The target is the closed-form
    :math:`\bar\theta_n = E[\sum_i Q_i \phi_i\phi_i^\top]^{-1} E[\sum_i Q_i u_i \phi_i]`
    (``lqg_truth.wlps_root(behaviour, beta, c, horizon=n)``).

    Returns
    -------
    dict
        ``passed`` iff the OLS slope of ln RMSE on ln n lies in [-0.6, -0.4]; ``slope`` and
        ``slope_se`` (from the delta-method SEs of ln RMSE), and per n: ``rmse``, its SE,
        ``sqrt_n_rmse``, ``bias`` and ``bias_se`` per component, ``target``.

    Weights
    -------
    Raw ``Q_i^beta`` of the rewards ``c - x^2 - u^2``; a rare negative ``Q_i`` near the end of
    a sequence is kept (the weighted Gram stays positive definite).
    """
    beta, c = config.beta, config.reward_offset
    rows = []
    for j, n in enumerate(config.rate_ns):
        target = lqg_truth.wlps_root(config.behaviour, beta, c, horizon=n)
        est = []
        for X, U, R in _sequences(config, "lemma2_rate", j, n, config.rate_replications):
            Q = discounted_returns(R, beta)
            G, h = _gram(_design(X, 2), Q, U)
            est.append(_solve(G, h))
        est = np.concatenate(est)
        err = est - target
        sq = np.sum(err**2, axis=1)
        mse, se_mse = float(sq.mean()), float(sq.std(ddof=1) / math.sqrt(sq.size))
        R_ = est.shape[0]
        rows.append({
            "n": n,
            "target": target.tolist(),
            "rmse": math.sqrt(mse),
            "rmse_se": se_mse / (2.0 * math.sqrt(mse)),
            "sqrt_n_rmse": math.sqrt(n * mse),
            "rmse_by_param": np.sqrt(np.mean(err**2, axis=0)).tolist(),
            "bias": err.mean(axis=0).tolist(),
            "bias_se": (err.std(axis=0, ddof=1) / math.sqrt(R_)).tolist(),
        })
    x = np.log([r["n"] for r in rows])
    y = np.log([r["rmse"] for r in rows])
    se_y = np.array([r["rmse_se"] / r["rmse"] for r in rows])
    slope, slope_se = _slope(x, y, se_y)
    big = np.asarray([r["n"] for r in rows]) >= 1000
    if big.sum() >= 2:
        slope_big, slope_big_se = _slope(x[big], y[big], se_y[big])
    else:
        slope_big, slope_big_se = float("nan"), float("nan")
    return {
        "passed": bool(-0.6 <= slope <= -0.4),
        "criterion": "OLS slope of ln RMSE(theta_hat_n - theta_bar_n) on ln n in [-0.6, -0.4]",
        "slope": slope,
        "slope_se": slope_se,
        "expected_slope": -0.5,
        "slope_n_ge_1000": slope_big,
        "slope_n_ge_1000_se": slope_big_se,
        "replications": config.rate_replications,
        "params": ["theta_0", "theta_1"],
        "by_n": rows,
    }


# ------------------------------------------------------------------ lemma3_coverage
def _coverage_at(config: VerifyConfig, j: int, n: int) -> dict:
    beta, c, su2 = config.beta, config.reward_offset, lqg_truth.SIGMA_U2
    target = lqg_truth.wlps_root(config.behaviour, beta, c, horizon=n)
    L = default_maxlags(n)
    est, se = [], {"sandwich": [], "hc0": [], "fisher": []}
    for X, U, R in _sequences(config, "lemma3_coverage", j, n, config.coverage_replications):
        Q = discounted_returns(R, beta)
        Phi = _design(X, 2)
        G, h = _gram(Phi, Q, U)
        th = _solve(G, h)
        E = U - np.einsum("bni,bi->bn", Phi, th)
        s = (Q * E / su2)[..., None] * Phi  # w_i psi_i at theta_hat
        A = -G / su2  # sum_i w_i K_i
        for name, L_ in (("sandwich", L), ("hc0", 0)):
            V = sandwich(A, long_run_variance(s, L_))
            se[name].append(np.sqrt(np.diagonal(V, axis1=-2, axis2=-1)))
        G2, _ = _gram(Phi, Q**2, U)
        V = sandwich(G / su2, G2 / su2)  # J^-1 (sum w^2 F) J^-1
        se["fisher"].append(np.sqrt(np.diagonal(V, axis1=-2, axis2=-1)))
        est.append(th)
    est = np.concatenate(est)
    R_ = est.shape[0]
    lvl = config.coverage_level
    zq = float(norm.ppf(0.5 + lvl / 2.0))
    tol = config.coverage_z * math.sqrt(lvl * (1.0 - lvl) / R_)
    mc_sd, mc_sd_se = replicate_sd(est)
    out = {"n": n, "maxlags": L, "target": target.tolist(), "mc_sd": mc_sd.tolist(),
           "mc_sd_se": mc_sd_se.tolist(), "coverage_tolerance": tol, "by_cov_type": {}}
    for name, vals in se.items():
        s_ = np.concatenate(vals)
        cover = np.mean(np.abs(est - target) <= zq * s_, axis=0)
        rms = np.sqrt(np.mean(s_**2, axis=0))
        ratio = rms / mc_sd
        out["by_cov_type"][name] = {
            "coverage": cover.tolist(),
            "coverage_ok": bool(np.all(np.abs(cover - lvl) <= tol)),
            "sd": rms.tolist(),
            "sd_ratio": ratio.tolist(),
            "sd_ratio_se": (ratio * mc_sd_se / mc_sd).tolist(),
        }
    out["bias"] = (est.mean(axis=0) - target).tolist()
    out["bias_over_sd"] = ((est.mean(axis=0) - target) / mc_sd).tolist()
    return out


def lemma3_coverage(config: VerifyConfig) -> dict:
    r"""Coverage of Lemma 3 intervals and the sandwich sd against the replicate (Monte Carlo) sd.

    At n = ``coverage_n`` (and, reported only, at ``coverage_extra_ns``), each of
    ``coverage_replications`` independent sequences gives :math:`\hat\theta_n` and its
    covariance by the default ``"sandwich"`` (Bartlett, bandwidth rule), ``"hc0"`` and
    ``"fisher"``, computed by :mod:`wlps.estimation.covariance` on the whole batch. The target
    is the closed-form :math:`\bar\theta_n`. The Monte Carlo sd is the replicate estimator
    (:func:`~wlps.estimation.covariance.replicate_sd`).

    Returns
    -------
    dict
        ``passed`` iff at ``coverage_n``, for both parameters, the default sandwich's coverage
        is within ``coverage_z`` binomial SEs of ``coverage_level`` and its RMS sd is within
        ``sd_tolerance`` of the Monte Carlo sd. ``by_n`` holds the figures of every n and
        covariance type; ``contrast`` the same figures at ``coverage_contrast`` (reported only).

    Weights
    -------
    Raw ``Q_i^beta``; the ``"fisher"`` column shows the model-based covariance, which is not
    justified under reward weights (it is reported, never used for ``passed``). At the paper's
    beta = 0.99, c = 10 the weights vary little and it happens to be close; ``contrast`` shows a
    setting where it is not.
    """
    ns = (config.coverage_n,) + tuple(n for n in config.coverage_extra_ns if n != config.coverage_n)
    by_n = [_coverage_at(config, j, n) for j, n in enumerate(ns)]
    contrast = None
    if config.coverage_contrast is not None:
        b, cc = (float(v) for v in config.coverage_contrast)
        contrast = _coverage_at(replace(config, beta=b, reward_offset=cc), len(ns), config.coverage_n)
        contrast.update(beta=b, reward_offset=cc)
    main = by_n[0]
    sw = main["by_cov_type"]["sandwich"]
    ratio_ok = bool(np.all(np.abs(np.asarray(sw["sd_ratio"]) - 1.0) <= config.sd_tolerance))
    return {
        "passed": bool(sw["coverage_ok"] and ratio_ok),
        "criterion": (f"at n={config.coverage_n}: coverage of {config.coverage_level:g} sandwich intervals "
                      f"within {config.coverage_z:g} binomial SEs, and |sandwich sd / MC sd - 1| <= "
                      f"{config.sd_tolerance:g}, for theta_0 and theta_1"),
        "n": config.coverage_n,
        "level": config.coverage_level,
        "replications": config.coverage_replications,
        "coverage": sw["coverage"],
        "coverage_tolerance": main["coverage_tolerance"],
        "sd_ratio": sw["sd_ratio"],
        "sd_ratio_se": sw["sd_ratio_se"],
        "params": ["theta_0", "theta_1"],
        "by_n": by_n,
        "contrast": contrast,
    }


# -------------------------------------------------------------------- theorem1_emps
def theorem1_emps(config: VerifyConfig) -> dict:
    r"""WLPS (eq. 7) and EMPS (eq. 4) on the same samples as beta -> 1 at large n (Theorem 1).

    *The same samples*: B = ``emps_sequences`` independent sequences of length n =
    ``emps_n`` from the behaviour policy (stationary start). On them the pooled estimating
    equations are solved with three weightings: WLPS, ``Q_i^beta`` per sequence (one fit per
    beta); EMPS, each sequence's average reward ``R_n``; and unit weights (plain MLE, whose
    limit is the behaviour :math:`\theta'` itself). With one sequence EMPS would *be* the plain
    MLE; eq. (4) is an expectation over sequences, which the B sequences estimate.

    Both updates are steps away from :math:`\theta'` that vanish in the limit: WLPS's is
    :math:`O(1-\beta)`, EMPS's :math:`O(1/n)`. So the literal distance
    :math:`\|\hat\theta_W(\beta) - \hat\theta_E\|` shrinks as beta -> 1 for the trivial reason
    that both approach :math:`\theta'`. The non-trivial content is that the *normalised* steps
    agree: :math:`(\bar\theta_W - \theta')/(1-\beta)` and :math:`n(\tilde\theta_E - \theta')`
    both tend to the natural gradient of :math:`\ln\eta`,
    :math:`g^* = \sigma^2 E_\mu[\phi\phi^\top]^{-1}\nabla\eta(\theta')/\eta(\theta')`, from closed
    form. Steps are estimated as paired differences to the plain MLE on the same samples
    (common random numbers), with standard errors from the per-sequence influence functions.

    Returns
    -------
    dict
        ``passed`` iff (a) the literal same-sample distance decreases along ``emps_betas``;
        (b) the closed-form normalised WLPS step at n = ``emps_truth_n`` approaches g*
        monotonically in beta; (c) the normalised EMPS step agrees with g* within ``z`` SEs;
        (d) the same-sample normalised WLPS steps agree with their closed form at n =
        ``emps_n`` within ``z`` SEs.
    """
    c, n, su2 = config.reward_offset, config.emps_n, lqg_truth.SIGMA_U2
    betas = tuple(float(b) for b in config.emps_betas)
    theta_p = np.asarray(config.behaviour, dtype=float)
    stats = {"mle": [], "emps": [], **{b: [] for b in betas}}
    for X, U, R in _sequences(config, "theorem1_emps", 0, n, config.emps_sequences):
        Phi = _design(X, 2)
        G1, h1 = _gram(Phi, np.ones_like(X), U)
        stats["mle"].append((G1, h1))
        Rn = R.mean(axis=1)
        stats["emps"].append((Rn[:, None, None] * G1, Rn[:, None] * h1))
        for b in betas:
            stats[b].append(_gram(Phi, discounted_returns(R, b), U))
    pooled, infl = {}, {}
    for key, parts in stats.items():
        G = np.concatenate([p[0] for p in parts])
        h = np.concatenate([p[1] for p in parts])
        A = G.sum(axis=0)
        th = np.linalg.solve(A, h.sum(axis=0))
        pooled[key] = th
        infl[key] = np.linalg.solve(A, (h - G @ th).T).T  # (B, 2): per-sequence influence

    def paired(key):
        diff = pooled[key] - pooled["mle"]
        se = np.sqrt(np.sum((infl[key] - infl["mle"]) ** 2, axis=0))
        return diff, se

    g_star = _natural_gradient(theta_p, c, su2)
    d_e, se_e = paired("emps")
    d_e, se_e = n * d_e, n * se_e
    rows = []
    for b in betas:
        step_w, se_w = paired(b)
        dist_vec = pooled[b] - pooled["emps"]
        se_dist = np.sqrt(np.sum((infl[b] - infl["emps"]) ** 2, axis=0))
        truth_n = (lqg_truth.wlps_root(theta_p, b, c, horizon=n) - theta_p) / (1.0 - b)
        truth_big = (lqg_truth.wlps_root(theta_p, b, c, horizon=config.emps_truth_n) - theta_p) / (1.0 - b)
        truth_inf = (lqg_truth.wlps_root(theta_p, b, c, horizon=None) - theta_p) / (1.0 - b)
        rows.append({
            "beta": b,
            "distance": float(np.linalg.norm(dist_vec)),
            "distance_vec": dist_vec.tolist(),
            "distance_se": se_dist.tolist(),
            "wlps_step": float(np.linalg.norm(step_w)),
            "emps_step": float(np.linalg.norm(d_e / n)),
            "step_ratio_emps_over_wlps": float(np.linalg.norm(d_e / n) / np.linalg.norm(step_w)),
            "predicted_step_ratio": float(np.linalg.norm(g_star) / (n * (1.0 - b) * np.linalg.norm(truth_n))),
            "wlps_normalized_step": (step_w / (1.0 - b)).tolist(),
            "wlps_normalized_step_se": (se_w / (1.0 - b)).tolist(),
            "wlps_normalized_step_truth_n": truth_n.tolist(),
            "wlps_normalized_step_truth_large_n": truth_big.tolist(),
            "wlps_normalized_step_truth_untruncated": truth_inf.tolist(),
            "wlps_truth_error_large_n": float(np.linalg.norm(truth_big - g_star)),
            "wlps_truth_error_n": float(np.linalg.norm(truth_n - g_star)),
            "wlps_sample_vs_truth_ok": bool(np.all(np.abs(step_w / (1.0 - b) - truth_n)
                                                   <= config.z * se_w / (1.0 - b))),
        })
    dist = [r["distance"] for r in rows]
    err_big = [r["wlps_truth_error_large_n"] for r in rows]
    a = bool(np.all(np.diff(dist) < 0))
    b_ = bool(np.all(np.diff(err_big) < 0))
    c_ = bool(np.all(np.abs(d_e - g_star) <= config.z * se_e))
    d_ = all(r["wlps_sample_vs_truth_ok"] for r in rows)
    return {
        "passed": bool(a and b_ and c_ and d_),
        "criterion": ("(a) same-sample distance |theta_W(beta) - theta_E| decreases in beta; (b) the closed-form "
                      "(theta_W - theta')/(1-beta) at large n approaches the natural gradient g* monotonically; "
                      "(c) n (theta_E - theta') = g* within z SEs; (d) same-sample WLPS steps match closed form"),
        "distance_decreasing": a,
        "wlps_direction_converges": b_,
        "emps_matches_natural_gradient": c_,
        "wlps_sample_matches_truth": d_,
        "n": n,
        "sequences": config.emps_sequences,
        "truth_n": config.emps_truth_n,
        "behaviour": theta_p.tolist(),
        "natural_gradient": g_star.tolist(),
        "emps_normalized_step": d_e.tolist(),
        "emps_normalized_step_se": se_e.tolist(),
        "mle_minus_behaviour": (pooled["mle"] - theta_p).tolist(),
        "by_beta": rows,
    }


# ----------------------------------------------------------------- theorem2_laplace
def _log_integral(H, th_hat, prior_sd, npts, halfwidth):
    r"""``log int exp(-(theta-th)^T H (theta-th)/2) N(theta; 0, s^2 I) dtheta`` on a grid, batched.

    The grid is laid out in whitened coordinates of the integrand's own curvature
    (``H + I/s^2``) around its mode, ``halfwidth`` sds each way, so it resolves the peak at
    any n; the integrand is evaluated exactly there and summed with log-sum-exp.
    """
    m = th_hat.shape[-1]
    P = H + np.eye(m) / prior_sd**2
    mode = np.linalg.solve(P, (H @ th_hat[..., None]))[..., 0]
    # whitening C with C C^T = P^-1: C = L^-T for P = L L^T (a triangular solve, no inverse)
    Lc = np.linalg.cholesky(P)
    C = np.linalg.solve(np.swapaxes(Lc, -1, -2), np.broadcast_to(np.eye(m), P.shape))
    t = np.linspace(-halfwidth, halfwidth, npts)
    dt = t[1] - t[0]
    T = np.stack(np.meshgrid(*([t] * m), indexing="ij"), axis=-1).reshape(-1, m)  # (K, m)
    theta = mode[:, None, :] + np.einsum("bij,kj->bki", C, T)  # (B, K, m)
    dev = theta - th_hat[:, None, :]
    quad = np.sum((dev @ H) * dev, axis=-1)
    log_prior = -0.5 * m * math.log(2 * math.pi * prior_sd**2) - 0.5 * np.sum(theta**2, axis=-1) / prior_sd**2
    log_vol = m * math.log(dt) + np.log(np.abs(np.linalg.det(C)))
    return logsumexp(-0.5 * quad + log_prior, axis=1) + log_vol


def _log_integral_exact(H, th_hat, prior_sd):
    """Closed form of :func:`_log_integral`: (m/2) ln 2 pi - ln|H|/2 + ln N(th; 0, s^2 I + H^-1)."""
    m = th_hat.shape[-1]
    # S = s^2 I + H^-1 = H^-1 (s^2 H + I): ln|S| = ln|s^2 H + I| - ln|H|, S^-1 = (s^2 H + I)^-1 H
    T = prior_sd**2 * H + np.eye(m)
    _, logdet_T = np.linalg.slogdet(T)
    _, logdet_H = np.linalg.slogdet(H)
    maha = np.einsum("bi,bi->b", th_hat, np.linalg.solve(T, (H @ th_hat[..., None]))[..., 0])
    # (m/2) ln 2 pi - ln|H|/2 + ln N(th; 0, S); the 2 pi factors cancel
    return -0.5 * logdet_H - 0.5 * (logdet_T - logdet_H) - 0.5 * maha


def _laplace_prediction(behaviour, beta, c, horizon, m, prior_sd, su2):
    r"""Limit of the difference ln Z - [L(theta_hat) - (m/2) ln n] predicted from closed form.

    With :math:`H \approx n M_n / \sigma^2`, :math:`M_n = \frac1n\sum_i E[Q_i\phi_i\phi_i^\top]`:
    raw: :math:`(m/2)\ln 2\pi - \tfrac12\ln|M_n/\sigma^2| + \ln N(\bar\theta_n; 0, s^2 I)`;
    ln(sum Q) and normalised weights: the same with :math:`M_n / E_n[Q]` in place of
    :math:`M_n`.
    """
    mom = lqg_truth.expected_moments(behaviour, beta, c, horizon=horizon, sigma_u2=su2)
    M = mom.q_phi_phi[:m, :m]
    tbar = np.linalg.solve(M, mom.q_u_phi[:m])
    log_prior = -0.5 * m * math.log(2 * math.pi * prior_sd**2) - 0.5 * float(tbar @ tbar) / prior_sd**2
    raw = 0.5 * m * math.log(2 * math.pi) - 0.5 * np.linalg.slogdet(M / su2)[1] + log_prior
    scaled = raw + 0.5 * m * math.log(M[0, 0])
    return {"raw": float(raw), "sum_q": float(scaled), "normalized": float(scaled)}


VARIANTS = ("raw", "sum_q", "normalized")


def theorem2_laplace(config: VerifyConfig) -> dict:
    r"""The log marginal weighted likelihood (eq. 10) against its Laplace form (Theorem 2).

    For each order k (m = k + 1 <= 2), n and replication, with the N(0, s^2 I) prior,
    :math:`\ln Z = \ln \int \prod_i \pi_\theta(u_i|x_i)^{w_i} p(\theta)\, d\theta` is integrated
    numerically (a grid and log-sum-exp around the integrand's peak; the transition factors
    of eq. 10 do not depend on theta or on the model and are left out of both sides). The
    integrand is evaluated exactly through the weighted sufficient statistics. Three
    differences are reported:

    - ``raw`` (the paper): :math:`D = \ln Z - [L(\hat\theta) - (m/2)\ln n]`, weights ``Q``;
    - ``sum_q``: :math:`\ln Z - [L(\hat\theta) - (m/2)\ln \sum_i Q_i]`, weights ``Q``;
    - ``normalized``: :math:`D` with weights :math:`n Q_i / \sum_j Q_j`.

    ``pi^Q`` is extremely peaked: its curvature is :math:`\sum_i Q_i \phi_i\phi_i^\top/\sigma^2`,
    of order :math:`\sum Q \approx n \bar Q` with :math:`\bar Q \approx 100\times` the reward,
    not n. So the raw difference tends to a constant that contains
    :math:`-(m/2)\ln \bar Q`: bounded in n for a fixed task, but not uniformly in the scale
    of the rewards (c) or in 1/(1 - beta). ``prediction`` gives the closed-form limit of each
    variant, and ``scale_limits`` its value for other reward offsets.

    Returns
    -------
    dict
        ``passed`` iff (a) the grid matches the closed-form Gaussian integral (max error <
        1e-6); (b) every variant's mean difference matches its prediction within ``z`` SEs +
        an allowance 5 m / n for the O(1/n) terms of the expansion (Jensen gaps of
        ln|H| and ln p(theta_hat), measured at about 3.5/n for m = 2); (c) every variant changes over the last decade
        of n by less than 10 % of the penalty change (m/2) ln 10, i.e. it stays bounded while
        L(theta_hat) grows; (d) ln|L| grows with slope in [0.9, 1.1] against ln n over the last
        decade.

    Weights
    -------
    The raw weighted likelihood treats ``Q_i`` as if they were frequency weights (row i
    counted ``Q_i`` times); that is why its marginal concentrates at the rate of sum Q.
    """
    beta, c, su2 = config.beta, config.reward_offset, lqg_truth.SIGMA_U2
    s, npts, hw = config.laplace_prior_sd, config.laplace_grid, config.laplace_grid_halfwidth
    ns = tuple(config.laplace_ns)
    orders = tuple(config.laplace_orders)
    res = {k: {v: [] for v in VARIANTS} for k in orders}
    llf = {k: [] for k in orders}
    quad_err = 0.0
    for j, n in enumerate(ns):
        acc = {k: {v: [] for v in VARIANTS} for k in orders}
        acc_l = {k: [] for k in orders}
        for X, U, R in _sequences(config, "theorem2_laplace", j, n, config.laplace_replications):
            Q = discounted_returns(R, beta)
            sumQ = Q.sum(axis=1)
            for k in orders:
                m = k + 1
                Phi = _design(X, m)
                for weights, kind in ((Q, "raw"), (n * Q / sumQ[:, None], "normalized")):
                    G, h = _gram(Phi, weights, U)
                    th = _solve(G, h)
                    H = G / su2
                    # L(theta_hat): the policy part of eq. 6 at the maximum
                    rss = np.sum(weights * U**2, axis=1) - np.einsum("bi,bi->b", h, th)
                    L_hat = -0.5 * weights.sum(axis=1) * math.log(2 * math.pi * su2) - 0.5 * rss / su2
                    log_int = _log_integral(H, th, s, npts, hw)  # ln Z - L(theta_hat)
                    quad_err = max(quad_err, float(np.max(np.abs(log_int - _log_integral_exact(H, th, s)))))
                    if kind == "raw":
                        acc[k]["raw"].append(log_int + 0.5 * m * math.log(n))
                        acc[k]["sum_q"].append(log_int + 0.5 * m * np.log(sumQ))
                        acc_l[k].append(L_hat)
                    else:
                        acc[k]["normalized"].append(log_int + 0.5 * m * math.log(n))
        for k in orders:
            for v in VARIANTS:
                d = np.concatenate(acc[k][v])
                res[k][v].append((float(d.mean()), float(d.std(ddof=1) / math.sqrt(d.size)), float(d.std(ddof=1))))
            L_ = np.concatenate(acc_l[k])
            llf[k].append((float(L_.mean()), float(L_.std(ddof=1) / math.sqrt(L_.size))))

    by_order = []
    ok_match, ok_bounded, ok_growth = True, True, True
    i_last = len(ns) - 1
    i_dec = int(np.argmin(np.abs(np.log(ns) - (math.log(ns[-1]) - math.log(10.0)))))
    for k in orders:
        m = k + 1
        preds = [_laplace_prediction(config.behaviour, beta, c, n, m, s, su2) for n in ns]
        limit = _laplace_prediction(config.behaviour, beta, c, None, m, s, su2)
        scale = {f"{cc:g}": _laplace_prediction(config.behaviour, beta, cc, None, m, s, su2)
                 for cc in config.laplace_scales}
        variants = {}
        for v in VARIANTS:
            mean = np.array([r[0] for r in res[k][v]])
            se = np.array([r[1] for r in res[k][v]])
            pred = np.array([p[v] for p in preds])
            allow = config.z * se + 5.0 * m / np.asarray(ns, dtype=float)
            match = bool(np.all(np.abs(mean - pred) <= allow))
            change = float(mean[i_last] - mean[i_dec]) if i_dec != i_last else 0.0
            bounded = bool(abs(change) < 0.1 * 0.5 * m * math.log(10.0)) if i_dec != i_last else True
            ok_match &= match
            ok_bounded &= bounded
            variants[v] = {
                "difference": mean.tolist(),
                "difference_se": se.tolist(),
                "difference_sd": [r[2] for r in res[k][v]],
                "prediction": pred.tolist(),
                "limit": limit[v],
                "matches_prediction": match,
                "change_last_decade": change,
                "bounded": bounded,
                "range": float(mean.max() - mean.min()),
            }
        Lm = np.array([r[0] for r in llf[k]])
        if i_dec != i_last:
            growth = float((math.log(-Lm[i_last]) - math.log(-Lm[i_dec])) / (math.log(ns[i_last]) - math.log(ns[i_dec])))
            ok_growth &= bool(0.9 <= growth <= 1.1)
        else:
            growth = float("nan")
        by_order.append({
            "order": k,
            "m": m,
            "variants": variants,
            "llf": Lm.tolist(),
            "llf_per_n": (Lm / np.asarray(ns)).tolist(),
            "llf_growth_exponent_last_decade": growth,
            "penalty_paper": [0.5 * m * math.log(n) for n in ns],
            "scale_limits": scale,
        })
    ok_quad = quad_err < 1e-6
    return {
        "passed": bool(ok_quad and ok_match and ok_bounded and ok_growth),
        "criterion": ("(a) grid quadrature matches the closed-form Gaussian integral; (b) each difference "
                      "matches its closed-form prediction within z SEs + 5m/n; (c) each changes over the last "
                      "decade of n by < 10% of (m/2) ln 10; (d) ln|L| grows like n"),
        "quadrature_max_error": quad_err,
        "quadrature_ok": ok_quad,
        "predictions_ok": ok_match,
        "bounded_ok": ok_bounded,
        "llf_growth_ok": ok_growth,
        "ns": list(ns),
        "replications": config.laplace_replications,
        "prior_sd": s,
        "variants": list(VARIANTS),
        "by_order": by_order,
    }


# ------------------------------------------------------------- monotone_improvement
def _band(beta):
    k_beta = -float(lqg_truth.optimal_params(beta)[1])
    k_avg = float(lqg_truth.average_reward_gain())
    return sorted((-k_avg, -k_beta))


def _population_map(start, beta, c, horizon, iterations):
    """Iterates of :math:`\theta_{t+1} = \bar\theta(\theta_t)` (``wlps_root``) from ``start``, and their eta.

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


def monotone_improvement(config: VerifyConfig) -> dict:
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
    dict
        ``passed`` iff for every n: the share of improving steps exceeds 1/2 by ``z`` SEs (SE
        across chains), the mean :math:`\eta` of the last iterate exceeds that of the start by
        ``z`` SEs, and every population step outside the band improves; and along the
        untruncated population map from ``monotone_population_start`` to its fixed point, every
        non-improving step lies inside the band.
    """
    beta, c = config.beta, config.reward_offset
    task = LQGTask(reward_offset=float(c))
    start = tuple(float(v) for v in config.monotone_start)
    band = _band(beta)
    rows = []
    ok = True
    for j, n in enumerate(config.monotone_ns):
        base = _base_index("monotone_improvement", j)
        # the kernel draws a trial's noise for all iterations at once: bound the chunk's memory
        chunk = max(2, min(256, 8 * config.chunk_elements // (config.monotone_iterations * (2 * n + 1))))
        rec = run_lqg_chains(task, [ChainSpec(start=start, orders=(1,))],
                             trials=range(base, base + config.monotone_trials),
                             n_iter=config.monotone_iterations, n_samples=n, beta=beta,
                             seed=config.seed, chunk_size=chunk)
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
        # population map from the same start
        pop, eta_pop = _population_map(start, beta, c, n, config.monotone_iterations)
        pop_imp = np.diff(eta_pop) > 0
        outside = ~_in_band(pop[1:, 1], band)
        pop_ok = bool(np.all(pop_imp | ~outside))
        share_ok = share - 0.5 > config.z * share_se
        rise_ok = float(d_eta.mean()) > config.z * float(d_eta.std(ddof=1) / math.sqrt(T))
        ok &= bool(share_ok and rise_ok and pop_ok)
        rows.append({
            "n": n,
            "trials_used": int(T),
            "trials_stopped": int((~good).sum()),
            "share_improving": share,
            "share_improving_se": share_se,
            "share_improving_first_quarter": float(imp[:, : max(1, imp.shape[1] // 4)].mean()),
            "share_improving_last_quarter": float(imp[:, -max(1, imp.shape[1] // 4):].mean()),
            "share_gain_part_improving": float(imp_gain.mean()),
            "eta_start": float(eta[:, 0].mean()),
            "eta_end_mean": float(eta[:, -1].mean()),
            "eta_rise_mean": float(d_eta.mean()),
            "eta_rise_se": float(d_eta.std(ddof=1) / math.sqrt(T)),
            "share_trials_eta_rose": float(np.mean(d_eta > 0)),
            "eta_mean_path": eta.mean(axis=0).tolist(),
            "theta1_median_end": float(np.median(th[:, -1, 1])),
            "population_eta_path": eta_pop.tolist(),
            "population_theta1_end": float(pop[-1, 1]),
            "population_share_improving": float(pop_imp.mean()),
            "population_ok": pop_ok,
            "share_ok": bool(share_ok),
            "rise_ok": bool(rise_ok),
        })
    # the untruncated population map to its fixed point, crossing the average-reward optimum
    pop, eta_pop = _population_map(config.monotone_population_start, beta, c, None,
                                   config.monotone_population_iterations)
    d_pop = np.diff(eta_pop)
    inside = _in_band(pop[1:, 1], band)
    worse = d_pop <= 0
    demo_ok = bool(np.all(~worse | inside))
    ok &= demo_ok
    first_bad = int(np.flatnonzero(worse)[0]) if worse.any() else None
    demo = {
        "start": pop[0].tolist(),
        "iterations": config.monotone_population_iterations,
        "theta1_end": float(pop[-1, 1]),
        "fixed_point_theta1": float(lqg_truth.optimal_params(beta)[1]),
        "share_improving": float(np.mean(~worse)),
        "non_improving_steps": int(worse.sum()),
        "non_improving_all_inside_band": demo_ok,
        "first_non_improving_step": first_bad,
        "theta1_at_first_non_improving": None if first_bad is None else float(pop[first_bad, 1]),
        "eta_loss_inside_band": float(-d_pop[worse].sum()) if worse.any() else 0.0,
        "eta_end": float(eta_pop[-1]),
    }
    diff = rows[-1]["share_improving"] - rows[0]["share_improving"]
    diff_se = math.hypot(rows[-1]["share_improving_se"], rows[0]["share_improving_se"])
    return {
        "passed": bool(ok),
        "criterion": ("for every n: share of improving steps > 1/2 by z SEs, mean eta rises from start to end "
                      "by z SEs, and every population step outside [-K_avg, -K_beta] improves (also along the "
                      "untruncated population map to its fixed point)"),
        "start": list(start),
        "iterations": config.monotone_iterations,
        "eta_optimum": float(lqg_truth.stationary_reward(0.0, -lqg_truth.average_reward_gain(), c)),
        "band_theta1": band,
        "share_gain_with_n": diff,
        "share_gain_with_n_se": diff_se,
        "population_to_fixed_point": demo,
        "by_n": rows,
    }


# ------------------------------------------------------------------------- driver
CHECKS = {
    "lemma2_rate": lemma2_rate,
    "lemma3_coverage": lemma3_coverage,
    "theorem1_emps": theorem1_emps,
    "theorem2_laplace": theorem2_laplace,
    "monotone_improvement": monotone_improvement,
}


def run_verify(config: VerifyConfig, progress=None) -> dict:
    """Run the five checks; return ``{"config", "checks": {name: {"passed", ...}}, "passed", "timings"}``.

    ``progress``, if given, is called with 1 after each check (e.g. a tqdm bar's ``update``).
    """
    if not isinstance(config, VerifyConfig):
        raise ParameterError(f"config must be a VerifyConfig; got {type(config).__name__}.")
    checks, timings = {}, {}
    t_all = time.perf_counter()
    for name, fn in CHECKS.items():
        t0 = time.perf_counter()
        checks[name] = fn(config)
        timings[name] = time.perf_counter() - t0
        if progress is not None:
            progress(1)
    return {
        "config": config.to_dict(),
        "checks": checks,
        "passed": all(v["passed"] for v in checks.values()),
        "timings": {"wall_s": time.perf_counter() - t_all, "by_check_s": timings},
    }


def main_verify(out_dir: Path, quick: bool = False, seed: int = 0, progress=None) -> dict:
    """``wlps verify --out DIR [--quick] [--seed S]``: run the checks and write DIR/verify.json,
    DIR/verify.md, the plots and DIR/manifest.json. Returns the data."""
    from ..store import manifest, write_json
    from .verify_report import write_verify_outputs

    check("seed", seed, Interval(0, None, integer=True))
    cfg = VerifyConfig.quick(seed=seed) if quick else VerifyConfig(seed=seed)
    out = Path(out_dir)
    t0 = time.perf_counter()
    data = run_verify(cfg, progress=progress)
    paths = write_verify_outputs(data, out)
    wall = time.perf_counter() - t0
    write_json(out / "manifest.json", manifest(command="verify", config=cfg.to_dict(), seed=seed,
                                               wall_time_s=wall, extra={"quick": bool(quick),
                                                                        "outputs": [p.name for p in paths]}))
    return data
