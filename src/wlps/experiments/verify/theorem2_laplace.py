r"""``theorem2_laplace``: the log marginal weighted likelihood (eq. 10) against its Laplace form.

The marginal is integrated numerically and compared with :math:`L(\hat\theta) - (m/2)\ln n`
(Theorem 2) and two variants, each against its closed-form limit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from ..._validation import Interval, ParameterError, check
from ...envs import lqg_truth
from ...features.maps import poly_features
from ...linalg import weighted_moments
from ...returns import discounted_returns
from .shared import (HOLDS, HOLDS_IN_PART, REFUTED, REPLICATIONS, Claim, Record, Setting, check_lengths, frozen_map,
                     sequences, solve_sequences)

__all__ = ["LearnedVarianceFigures", "OrderFigures", "Theorem2Config", "Theorem2Result", "VARIANTS", "VariantFigures",
           "laplace_prediction", "log_integral", "log_integral_exact", "run"]

NAME = "theorem2_laplace"
#: Theorem 2's conclusion, quoted.
STATEMENT = (r"the log marginal weighted likelihood can be calculated as $\ln \hat{p}_{\theta'}(x_{2:n}, u_{1:n}|x_1) "
             r"= L_n^{\theta'}(\hat{\theta}_n) - \frac{1}{2} m \ln n + O_p(1)$")
#: Rounding bounds (relative) of the two exact identities: eq. 7's recursion by the library's Q
#: (measured 1e-16), and eq. 12 by ``wlps.selection.ic`` (measured 4e-15); the bugs they guard
#: against move them by 1e-3 or more.
RETURNS_TOL, IC_TOL = 1e-10, 1e-9
#: The three differences: the paper's (``raw``), ln(sum Q) in the penalty, normalised weights.
VARIANTS = ("raw", "sum_q", "normalized")


@dataclass(frozen=True)
class Theorem2Config:
    """Sizes of ``theorem2_laplace``.

    Parameters
    ----------
    laplace_ns : tuple of int >= 10
        Sequence lengths n.
    laplace_replications : int in [2, 10^6)
        Independent sequences per length.
    laplace_orders : tuple of int in {0, 1}
        Polynomial orders (m = order + 1 <= 2: the marginal is integrated on a grid).
    laplace_prior_sd : float > 0
        The sd s of the N(0, s^2 I) prior.
    laplace_grid : int in [11, 2001]
        Grid points per axis.
    laplace_grid_halfwidth : float >= 3
        Grid half-width in posterior sds.
    laplace_scales : tuple of float > 0
        Reward offsets c of the closed-form scale comparison.
    laplace_variance : bool
        Also run the learned-variance model (:class:`LearnedVarianceFigures`): the library's
        ``weighted_mle`` and ``wlps.selection.ic`` against the numerical ln Z, a model for which
        the Laplace approximation is not exact.
    laplace_variance_grid : int in [21, 20001]
        Grid points in ln(sigma^2) of that integral.
    """

    laplace_ns: tuple = (100, 200, 500, 1000, 2000, 5000, 10000)
    laplace_replications: int = 200
    laplace_orders: tuple = (0, 1)
    laplace_prior_sd: float = 1.0
    laplace_grid: int = 121
    laplace_grid_halfwidth: float = 8.0
    laplace_scales: tuple = (10.0, 100.0, 1000.0)
    laplace_variance: bool = True
    laplace_variance_grid: int = 201

    def __post_init__(self):
        object.__setattr__(self, "laplace_ns", check_lengths("laplace_ns", self.laplace_ns))
        check("laplace_replications", self.laplace_replications, REPLICATIONS)
        orders = tuple(self.laplace_orders)
        for k in orders:
            check("laplace_orders", k, Interval(0, 1, integer=True),
                  "Theorem 2 is integrated numerically for m = order + 1 <= 2.")
        object.__setattr__(self, "laplace_orders", orders)
        check("laplace_prior_sd", self.laplace_prior_sd, Interval(0.0, None, closed="neither"))
        check("laplace_grid", self.laplace_grid, Interval(11, 2001, integer=True))
        check("laplace_grid_halfwidth", self.laplace_grid_halfwidth, Interval(3.0, None))
        scales = tuple(self.laplace_scales)
        for c in scales:
            check("laplace_scales", c, Interval(0.0, None, closed="neither"))
        object.__setattr__(self, "laplace_scales", scales)
        if not isinstance(self.laplace_variance, bool):
            raise ParameterError(f"laplace_variance must be True or False; got {self.laplace_variance!r}.")
        check("laplace_variance_grid", self.laplace_variance_grid, Interval(21, 20001, integer=True))


@dataclass(frozen=True)
class VariantFigures(Record):
    """One variant of the difference ln Z - [L(theta_hat) - penalty], per n."""

    difference: tuple  #: mean over replications
    difference_se: tuple
    difference_sd: tuple
    prediction: tuple  #: closed-form limit at each n
    limit: float  #: closed-form limit as n -> inf
    matches_prediction: bool
    change_last_decade: float
    bounded: bool
    range: float


@dataclass(frozen=True)
class OrderFigures(Record):
    """The figures of one polynomial order."""

    order: int
    m: int
    variants: Mapping  #: variant name -> VariantFigures
    llf: tuple  #: mean L(theta_hat) per n
    llf_per_n: tuple
    llf_growth_exponent_last_decade: float
    penalty_paper: tuple  #: (m/2) ln n
    scale_limits: Mapping  #: reward offset (as text) -> {variant: limit}


@dataclass(frozen=True)
class Theorem2Result(Record):
    """Outcome of ``theorem2_laplace``: ``passed`` iff (a)-(d) of :func:`run` hold."""

    passed: bool
    criterion: str
    claims: tuple  #: of Claim
    quadrature_max_error: float
    quadrature_ok: bool  #: (a)
    returns_residual_max: float  #: of eq. 7's recursion by the library's Q (:func:`returns_residual`)
    returns_ok: bool  #: (f)
    predictions_ok: bool  #: (b)
    bounded_ok: bool  #: (c)
    llf_growth_ok: bool  #: (d)
    ns: tuple
    replications: int
    prior_sd: float
    variants: tuple
    by_order: tuple  #: of OrderFigures
    learned_variance: LearnedVarianceFigures | None


@dataclass(frozen=True)
class LearnedVarianceFigures(Record):
    """Order-1 policy with a learned variance (m = 3), per n: the numerical ln Z of eq. 10 against
    the library's fit (``weighted_mle``) and criterion (``wlps.selection.ic``).

    Prior: N(0, s^2 I) on the mean coefficients, ln sigma^2 ~ N(ln 0.5, 1). ln Z is integrated
    in closed form over the coefficients and on a grid in ln sigma^2, where the integrand is not
    Gaussian (the Laplace approximation is not exact).
    """

    m: int
    llf_error_max: float  #: max relative |fit.llf - the weighted log-likelihood at fit.params|
    ic_error_max: float  #: max relative |ic(fit, w) - [L_w(fit.params) - (m/2) ln n]|, w raw and normalised
    ic_ok: bool  #: ic_error_max < IC_TOL (eq. 12 by wlps.selection.ic)
    laplace_error: tuple  #: mean of ln Z - Laplace(fit), per n
    laplace_error_se: tuple
    laplace_ok: bool  #: at the largest n within z SEs + 5 m / n of 0
    ic_raw_difference: tuple  #: mean of ln Z - ic(fit, "raw"), per n
    ic_raw_difference_se: tuple
    ic_normalized_difference: tuple  #: mean of ln Z(normalised weights) - ic(fit, "normalized")
    ic_normalized_difference_se: tuple
    change_last_decade_raw: float
    change_last_decade_normalized: float


# ------------------------------------------------------------------ the integral
def log_integral(H, th_hat, prior_sd, npts, halfwidth):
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


def log_integral_exact(H, th_hat, prior_sd):
    """Closed form of :func:`log_integral`: (m/2) ln 2 pi - ln|H|/2 + ln N(th; 0, s^2 I + H^-1)."""
    m = th_hat.shape[-1]
    # S = s^2 I + H^-1 = H^-1 (s^2 H + I): ln|S| = ln|s^2 H + I| - ln|H|, S^-1 = (s^2 H + I)^-1 H
    T = prior_sd**2 * H + np.eye(m)
    _, logdet_T = np.linalg.slogdet(T)
    _, logdet_H = np.linalg.slogdet(H)
    maha = np.einsum("bi,bi->b", th_hat, np.linalg.solve(T, (H @ th_hat[..., None]))[..., 0])
    # (m/2) ln 2 pi - ln|H|/2 + ln N(th; 0, S); the 2 pi factors cancel
    return -0.5 * logdet_H - 0.5 * (logdet_T - logdet_H) - 0.5 * maha


def laplace_prediction(behaviour, beta, c, horizon, m, prior_sd, su2):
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



# ------------------------------------------------------------- the learned variance
#: Prior of ln sigma^2 of the learned-variance model: N(LOGVAR_MEAN, LOGVAR_SD^2).
LOGVAR_MEAN, LOGVAR_SD = math.log(0.5), 1.0


def _log_prior_logvar(ell):
    return -0.5 * math.log(2 * math.pi * LOGVAR_SD**2) - 0.5 * (ell - LOGVAR_MEAN) ** 2 / LOGVAR_SD**2


def log_evidence_learned_variance(G, h, suu, W, prior_sd, npts, halfwidth=10.0):
    r"""ln Z of eq. 10 for ``N(u; theta^T phi, v)`` with theta and v free, batched over sequences.

    ``ln Z = ln \int\int exp(L(theta, v)) N(theta; 0, s^2 I) p(ln v) dtheta d ln v`` with
    ``L = -W/2 ln(2 pi v) - (S_uu - 2 theta^T h + theta^T G theta) / (2 v)`` from the weighted
    sufficient statistics (G = sum w phi phi^T, h = sum w u phi, S_uu = sum w u^2, W = sum w).
    theta is integrated in closed form; ln v on a grid of ``npts`` points, ``halfwidth``
    posterior sds (sqrt(2 / W)) around the mode, summed with log-sum-exp.
    """
    B, m = h.shape
    rss = suu - np.einsum("bi,bi->b", h, np.linalg.solve(G, h[..., None])[..., 0])
    mode = np.log(rss / W)
    t = np.linspace(-halfwidth, halfwidth, npts)
    ell = mode[:, None] + np.sqrt(2.0 / W)[:, None] * t[None, :]  # (B, K)
    v = np.exp(ell)
    P = G[:, None] / v[..., None, None] + np.eye(m) / prior_sd**2  # (B, K, m, m)
    b = h[:, None] / v[..., None]
    quad = np.einsum("bki,bki->bk", b, np.linalg.solve(P, b[..., None])[..., 0])
    logdet = np.linalg.slogdet(P)[1]
    # int exp(b^T theta - theta^T P theta / 2) N(theta; 0, s^2 I) dtheta = s^-m |P|^-1/2 exp(b^T P^-1 b / 2)
    f = (-0.5 * W[:, None] * np.log(2 * math.pi * v) - 0.5 * suu[:, None] / v
         - m * math.log(prior_sd) - 0.5 * logdet + 0.5 * quad + _log_prior_logvar(ell))
    dl = np.sqrt(2.0 / W) * (t[1] - t[0])
    return logsumexp(f, axis=1) + np.log(dl)


def laplace_learned_variance(params, llf, G, W, prior_sd):
    """The Laplace form of :func:`log_evidence_learned_variance` at a fit ``(theta, v)``:
    ``llf + ln p(theta, v) + (m/2) ln 2 pi - ln|H|/2`` with ``H = diag(G / v, W / (2 v^2))``,
    the curvature of the weighted log-likelihood at its maximum (in the library's (theta, v))."""
    theta, v = params[:, :-1], params[:, -1]
    k = theta.shape[1]
    m = k + 1
    log_prior = (-0.5 * k * math.log(2 * math.pi * prior_sd**2) - 0.5 * np.sum(theta**2, axis=1) / prior_sd**2
                 + _log_prior_logvar(np.log(v)) - np.log(v))  # p(v) = p(ln v) / v
    logdet = np.linalg.slogdet(G / v[:, None, None])[1] + np.log(W / (2 * v**2))
    return llf + log_prior + 0.5 * m * math.log(2 * math.pi) - 0.5 * logdet


def _learned_variance_stats(X, U, Q, config):
    """Per sequence: library fit and criteria, and ln Z with raw and with normalised weights."""
    from ...estimation import weighted_mle
    from ...features.maps import Polynomial
    from ...policies.linear_gaussian import LinearGaussianPolicy
    from ...selection import ic

    model = LinearGaussianPolicy(Polynomial(order=1), variance=lqg_truth.SIGMA_U2, learn_variance=True)
    n = U.shape[1]
    out = {k: [] for k in ("llf_err", "ic_err", "laplace", "ic_raw", "ic_norm")}
    Phi = poly_features(X, 1)
    penalty = 0.5 * 3 * math.log(n)  # (m/2) ln n of eq. 12, m = 3 (two coefficients and the variance)
    fits = [weighted_mle(model, x, u, q, negative_weights="allow") for x, u, q in zip(X, U, Q)]
    params = np.array([f.params for f in fits])
    th, v = params[:, :-1], params[:, -1]
    for weights, kind in ((Q, "raw"), (n * Q / Q.sum(axis=1, keepdims=True), "normalized")):
        G, h = weighted_moments(Phi, U, weights)
        suu, W = np.sum(weights * U**2, axis=1), weights.sum(axis=1)
        lnZ = log_evidence_learned_variance(G, h, suu, W, config.laplace_prior_sd, config.laplace_variance_grid)
        # the weighted log-likelihood at the library's estimate, from these weights' sufficient
        # statistics (the estimate does not change when the weights are rescaled)
        quad = suu - 2 * np.einsum("bi,bi->b", th, h) + np.einsum("bi,bij,bj->b", th, G, th)
        mine = -0.5 * W * np.log(2 * math.pi * v) - 0.5 * quad / v
        crit = np.array([ic(f, weights=kind) for f in fits])
        # eq. 12 on these weights: a wrong penalty (by one parameter: 0.5 ln n) or weight
        # normalisation moves it far beyond rounding
        out["ic_err"].append(np.abs(crit - (mine - penalty)) / np.maximum(1.0, np.abs(mine)))
        if kind == "raw":
            llf = np.array([f.llf for f in fits])
            out["llf_err"].append(np.abs(llf - mine) / np.maximum(1.0, np.abs(mine)))
            out["laplace"].append(lnZ - laplace_learned_variance(params, llf, G, W, config.laplace_prior_sd))
            out["ic_raw"].append(lnZ - crit)
        else:
            out["ic_norm"].append(lnZ - crit)
    return out


def _learned_variance_figures(setting, ns, per_n, i_dec, i_last) -> LearnedVarianceFigures:
    def mse(key):
        d = [np.concatenate(p[key]) for p in per_n]
        return (tuple(float(x.mean()) for x in d), tuple(float(x.std(ddof=1) / math.sqrt(x.size)) for x in d))

    lap, lap_se = mse("laplace")
    raw, raw_se = mse("ic_raw")
    norm, norm_se = mse("ic_norm")
    m = 3
    return LearnedVarianceFigures(
        m=m,
        llf_error_max=float(max(np.max(np.concatenate(p["llf_err"])) for p in per_n)),
        ic_error_max=(ic_err := float(max(np.max(np.concatenate(p["ic_err"])) for p in per_n))),
        ic_ok=bool(ic_err < IC_TOL),
        laplace_error=lap,
        laplace_error_se=lap_se,
        laplace_ok=bool(abs(lap[-1]) <= setting.z * lap_se[-1] + 5.0 * m / ns[-1]),
        ic_raw_difference=raw,
        ic_raw_difference_se=raw_se,
        ic_normalized_difference=norm,
        ic_normalized_difference_se=norm_se,
        change_last_decade_raw=float(raw[i_last] - raw[i_dec]) if i_dec != i_last else 0.0,
        change_last_decade_normalized=float(norm[i_last] - norm[i_dec]) if i_dec != i_last else 0.0,
    )


# ------------------------------------------------------------------------ the check
def _differences(setting: Setting, config: Theorem2Config, j: int, n: int):
    """Per order: the differences of every variant and L(theta_hat), one entry per replication."""
    beta, su2 = setting.beta, lqg_truth.SIGMA_U2
    s, npts, hw = config.laplace_prior_sd, config.laplace_grid, config.laplace_grid_halfwidth
    diff = {k: {v: [] for v in VARIANTS} for k in config.laplace_orders}
    llf = {k: [] for k in config.laplace_orders}
    quad_err = 0.0
    lv = {"llf_err": [], "ic_err": [], "laplace": [], "ic_raw": [], "ic_norm": []}
    q_err = 0.0
    for X, U, R in sequences(setting, NAME, j, n, config.laplace_replications):
        Q = discounted_returns(R, beta)
        q_err = max(q_err, returns_residual(Q, R, beta))
        sumQ = Q.sum(axis=1)
        if config.laplace_variance:
            for key, vals in _learned_variance_stats(X, U, Q, config).items():
                lv[key] += vals
        for k in config.laplace_orders:
            m = k + 1
            Phi = poly_features(X, k)
            for weights, kind in ((Q, "raw"), (n * Q / sumQ[:, None], "normalized")):
                th = solve_sequences(Phi, U, weights)
                G, h = weighted_moments(Phi, U, weights)
                H = G / su2
                # L(theta_hat): the policy part of eq. 6 at the maximum
                rss = np.sum(weights * U**2, axis=1) - np.einsum("bi,bi->b", h, th)
                L_hat = -0.5 * weights.sum(axis=1) * math.log(2 * math.pi * su2) - 0.5 * rss / su2
                log_int = log_integral(H, th, s, npts, hw)  # ln Z - L(theta_hat)
                quad_err = max(quad_err, float(np.max(np.abs(log_int - log_integral_exact(H, th, s)))))
                if kind == "raw":
                    diff[k]["raw"].append(log_int + 0.5 * m * math.log(n))
                    diff[k]["sum_q"].append(log_int + 0.5 * m * np.log(sumQ))
                    llf[k].append(L_hat)
                else:
                    diff[k]["normalized"].append(log_int + 0.5 * m * math.log(n))
    cat = {k: {v: np.concatenate(d) for v, d in by_v.items()} for k, by_v in diff.items()}
    return cat, {k: np.concatenate(v) for k, v in llf.items()}, quad_err, lv, q_err


def returns_residual(Q, R, beta) -> float:
    r"""Largest residual of eq. 7's recursion :math:`Q_i = r_i + \beta Q_{i+1}`, :math:`Q_n = r_n`,
    relative to max(1, max |Q|): the weights of the marginal likelihood (eq. 10) are the
    discounted future rewards, so another discount, a shifted or a past sum fails it."""
    res = np.concatenate([Q[..., :-1] - beta * Q[..., 1:] - R[..., :-1], Q[..., -1:] - R[..., -1:]], axis=-1)
    return float(np.max(np.abs(res)) / max(1.0, float(np.max(np.abs(Q)))))


def _mean_se_sd(d) -> tuple[float, float, float]:
    sd = float(d.std(ddof=1))
    return float(d.mean()), sd / math.sqrt(d.size), sd


def _claim(setting, by_order, ns, i_dec, i_last, res) -> Claim:
    """The verdict on Theorem 2 for the paper's difference (``raw``) at the largest m: bounded
    over the last decade of n, and whether its limit depends on the reward scale."""
    o = by_order[-1]
    m = o.m
    v = o.variants["raw"]
    se = math.hypot(res[o.order]["raw"][i_last][1], res[o.order]["raw"][i_dec][1])
    allowed = 0.1 * 0.5 * m * math.log(10.0)
    scales = [lim["raw"] for lim in o.scale_limits.values()]
    spread = float(max(scales) - min(scales)) if scales else 0.0
    if i_dec == i_last:
        verdict, cond = HOLDS_IN_PART, "a single decade of n is not covered; boundedness is not tested"
    elif not abs(v.change_last_decade) < allowed:
        verdict = REFUTED
        cond = f"the difference moves by {v.change_last_decade:.3f} over the last decade of n (allowed {allowed:.3f})"
    elif spread > allowed:
        verdict = HOLDS_IN_PART
        cond = (f"bounded in n for a fixed task, but the O_p(1) term contains -(m/2) ln E[Q]: its limit moves by "
                f"{spread:.2f} between reward offsets c = {', '.join(o.scale_limits)} (the penalty (m/2) ln(sum Q) "
                f"or normalised weights remove it)")
    else:
        verdict, cond = HOLDS, "bounded in n and in the reward scale"
    return Claim(claim="theorem2_laplace", statement=STATEMENT, section="§4, Theorem 2", verdict=verdict,
                 condition=cond, figure=f"change of ln Z - [L(theta_hat) - (m/2) ln n] over the last decade of n, "
                 f"m = {m}, n = {ns[i_dec]} -> {ns[i_last]}", value=v.change_last_decade, se=se,
                 target=f"|change| < 0.1 (m/2) ln 10 = {allowed:.3f} (bounded)")


def _claim_learned_variance(setting, lvf: LearnedVarianceFigures, ns, i_dec, i_last) -> Claim:
    """Theorem 2 for the learned-variance model through the library's IC: is ln Z - IC bounded in
    n, with the raw weights of eq. 12 and with normalised ones?"""
    m = lvf.m
    allowed = 0.1 * 0.5 * m * math.log(10.0)
    se = math.hypot(lvf.ic_raw_difference_se[i_last], lvf.ic_raw_difference_se[i_dec])
    raw_b = abs(lvf.change_last_decade_raw) < allowed
    norm_b = abs(lvf.change_last_decade_normalized) < allowed
    gap = lvf.ic_raw_difference[i_last] - lvf.ic_normalized_difference[i_last]
    if i_dec == i_last:
        verdict, cond = HOLDS_IN_PART, "a single decade of n is not covered; boundedness is not tested"
    elif raw_b and norm_b:
        verdict = HOLDS_IN_PART
        cond = (f"bounded in n with either weights (changes {lvf.change_last_decade_raw:.3f} raw, "
                f"{lvf.change_last_decade_normalized:.3f} normalised), but with the raw weights of eq. 12 the "
                f"O_p(1) term is {lvf.ic_raw_difference[i_last]:.2f} against {lvf.ic_normalized_difference[i_last]:.2f} "
                f"normalised: it carries -(m/2) ln E[Q] (gap {gap:.2f}), so it is not uniform in the reward scale")
    elif norm_b:
        verdict = HOLDS_IN_PART
        cond = (f"with normalised weights only: the raw difference moves by {lvf.change_last_decade_raw:.3f} over "
                f"the last decade")
    else:
        verdict = REFUTED
        cond = (f"ln Z - IC moves by {lvf.change_last_decade_raw:.3f} (raw) and "
                f"{lvf.change_last_decade_normalized:.3f} (normalised) over the last decade of n")
    return Claim(claim="theorem2_ic_learned_variance", statement=STATEMENT, section="§4, Theorem 2 and eq. (12)",
                 verdict=verdict, condition=cond,
                 figure=f"change of ln Z - wlps.selection.ic(fit, 'raw') over the last decade of n, order-1 policy with "
                 f"a learned variance (m = {m}), n = {ns[i_dec]} -> {ns[i_last]}",
                 value=lvf.change_last_decade_raw, se=se,
                 target=f"|change| < 0.1 (m/2) ln 10 = {allowed:.3f} (bounded)")


def run(setting: Setting, config: Theorem2Config) -> Theorem2Result:
    r"""The log marginal weighted likelihood (eq. 10) against its Laplace form (Theorem 2).

    For each order k (m = k + 1 <= 2), n and replication, with the N(0, s^2 I) prior,
    :math:`\ln Z = \ln \int \prod_i \pi_\theta(u_i|x_i)^{w_i} p(\theta)\, d\theta` is integrated
    numerically (a grid and log-sum-exp around the integrand's peak; the transition factors
    of eq. 10 do not depend on theta or on the model and are left out of both sides). The
    integrand is evaluated exactly through the weighted sufficient statistics
    (:func:`wlps.linalg.weighted_moments`) at the estimate of :func:`wlps.linalg.weighted_solve`.
    Three differences are reported:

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
    Theorem2Result
        ``passed`` iff (a) the grid matches the closed-form Gaussian integral (max error <
        1e-6); (e) for the learned-variance model, ``fit.llf`` of ``weighted_mle`` is the
        weighted log-likelihood at ``fit.params`` (relative 1e-10), ``wlps.selection.ic`` is eq.
        12 on it with raw and with normalised weights (relative :data:`IC_TOL`: a penalty off by
        one parameter or another normalisation fails it), and the numerical ln Z is
        its Laplace form at the fit within ``z`` SEs + 5 m / n (a wrong estimate or curvature
        moves it by O(sum Q)); (f) the library's Q satisfies eq. 7's recursion (relative
        :data:`RETURNS_TOL`: another discount fails it); (b) every variant's mean difference matches its prediction within ``z`` SEs +
        an allowance 5 m / n for the O(1/n) terms of the expansion (Jensen gaps of
        ln|H| and ln p(theta_hat), measured at about 3.5/n for m = 2); (c) every variant changes
        over the last decade of n by less than 10 % of the penalty change (m/2) ln 10, i.e. it
        stays bounded while L(theta_hat) grows; (d) ln|L| grows with slope in [0.9, 1.1]
        against ln n over the last decade.

    Weights
    -------
    The raw weighted likelihood treats ``Q_i`` as if they were frequency weights (row i
    counted ``Q_i`` times); that is why its marginal concentrates at the rate of sum Q.
    """
    beta, c, su2 = setting.beta, setting.reward_offset, lqg_truth.SIGMA_U2
    s = config.laplace_prior_sd
    ns = config.laplace_ns
    orders = config.laplace_orders
    res = {k: {v: [] for v in VARIANTS} for k in orders}
    llf = {k: [] for k in orders}
    quad_err = q_err = 0.0
    lv_per_n = []
    for j, n in enumerate(ns):
        diff, L_, err, lv, qe = _differences(setting, config, j, n)
        lv_per_n.append(lv)
        quad_err, q_err = max(quad_err, err), max(q_err, qe)
        for k in orders:
            for v in VARIANTS:
                res[k][v].append(_mean_se_sd(diff[k][v]))
            llf[k].append(_mean_se_sd(L_[k])[:2])

    by_order = []
    ok_match, ok_bounded, ok_growth = True, True, True
    i_last = len(ns) - 1
    i_dec = int(np.argmin(np.abs(np.log(ns) - (math.log(ns[-1]) - math.log(10.0)))))
    for k in orders:
        m = k + 1
        preds = [laplace_prediction(setting.behaviour, beta, c, n, m, s, su2) for n in ns]
        limit = laplace_prediction(setting.behaviour, beta, c, None, m, s, su2)
        scale = {f"{cc:g}": frozen_map(laplace_prediction(setting.behaviour, beta, cc, None, m, s, su2))
                 for cc in config.laplace_scales}
        variants = {}
        for v in VARIANTS:
            mean = np.array([r[0] for r in res[k][v]])
            se = np.array([r[1] for r in res[k][v]])
            pred = np.array([p[v] for p in preds])
            allow = setting.z * se + 5.0 * m / np.asarray(ns, dtype=float)
            match = bool(np.all(np.abs(mean - pred) <= allow))
            change = float(mean[i_last] - mean[i_dec]) if i_dec != i_last else 0.0
            bounded = bool(abs(change) < 0.1 * 0.5 * m * math.log(10.0)) if i_dec != i_last else True
            ok_match &= match
            ok_bounded &= bounded
            variants[v] = VariantFigures(
                difference=tuple(mean.tolist()),
                difference_se=tuple(se.tolist()),
                difference_sd=tuple(r[2] for r in res[k][v]),
                prediction=tuple(pred.tolist()),
                limit=limit[v],
                matches_prediction=match,
                change_last_decade=change,
                bounded=bounded,
                range=float(mean.max() - mean.min()),
            )
        Lm = np.array([r[0] for r in llf[k]])
        if i_dec != i_last:
            growth = float((math.log(-Lm[i_last]) - math.log(-Lm[i_dec])) / (math.log(ns[i_last]) - math.log(ns[i_dec])))
            ok_growth &= bool(0.9 <= growth <= 1.1)
        else:
            growth = float("nan")
        by_order.append(OrderFigures(
            order=k,
            m=m,
            variants=frozen_map(variants),
            llf=tuple(Lm.tolist()),
            llf_per_n=tuple((Lm / np.asarray(ns)).tolist()),
            llf_growth_exponent_last_decade=growth,
            penalty_paper=tuple(0.5 * m * math.log(n) for n in ns),
            scale_limits=frozen_map(scale),
        ))
    ok_quad = quad_err < 1e-6
    ok_q = q_err < RETURNS_TOL
    lvf = _learned_variance_figures(setting, ns, lv_per_n, i_dec, i_last) if config.laplace_variance else None
    ok_lv = lvf is None or (lvf.llf_error_max < 1e-10 and lvf.ic_ok and lvf.laplace_ok)
    claims = (_claim(setting, by_order, ns, i_dec, i_last, res),)
    if lvf is not None:
        claims += (_claim_learned_variance(setting, lvf, ns, i_dec, i_last),)
    return Theorem2Result(
        passed=bool(ok_quad and ok_match and ok_bounded and ok_growth and ok_lv and ok_q),
        claims=claims,
        learned_variance=lvf,
        criterion=("(a) grid quadrature matches the closed-form Gaussian integral; (b) each difference "
                   "matches its closed-form prediction within z SEs + 5m/n; (c) each changes over the last "
                   "decade of n by < 10% of (m/2) ln 10; (d) ln|L| grows like n; (e) learned variance: "
                   "weighted_mle's llf and estimate give the numerical ln Z by Laplace within z SEs + 5m/n, and "
                   "wlps.selection.ic is L_w(theta_hat) - (m/2) ln n with raw and normalised weights (relative "
                   f"{IC_TOL:g}); (f) the weights Q satisfy eq. 7's recursion (relative {RETURNS_TOL:g})"),
        quadrature_max_error=quad_err,
        quadrature_ok=ok_quad,
        returns_residual_max=q_err,
        returns_ok=ok_q,
        predictions_ok=ok_match,
        bounded_ok=ok_bounded,
        llf_growth_ok=ok_growth,
        ns=ns,
        replications=config.laplace_replications,
        prior_sd=s,
        variants=VARIANTS,
        by_order=tuple(by_order),
    )
