r"""``theorem1_emps``: WLPS and EMPS (eq. 4) on the same samples as beta -> 1 (Theorem 1).

Both updates are steps away from the behaviour policy that vanish in the limit, so the check
compares their *normalised* steps with the natural gradient of :math:`\ln\eta`, from closed form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..._validation import Interval, ParameterError, check
from ...envs import lqg_truth
from ...features.maps import poly_features
from ...linalg import weighted_moments
from ...returns import discounted_returns
from .shared import HOLDS_IN_PART, LENGTH, REFUTED, REPLICATIONS, Claim, Record, Setting, sequences, vec

__all__ = ["EmpsRow", "Theorem1Config", "Theorem1Result", "natural_gradient", "run"]

NAME = "theorem1_emps"
#: Theorem 1, quoted.
STATEMENT = (r"If $\beta$ approaches to 1 from below, WLPS leads to the same solution with EMPS given by "
             r"Eq. (4) as $n \rightarrow \infty$")
#: Relative distance of the normalised WLPS step from g* at the largest beta that counts as "the same".
DIRECTION_TOLERANCE = 0.05


@dataclass(frozen=True)
class Theorem1Config:
    """Sizes of ``theorem1_emps``.

    Parameters
    ----------
    emps_betas : tuple of float in [0, 1)
        Increasing discounts (at least two).
    emps_n : int >= 10
        Length of the shared sequences.
    emps_sequences : int in [2, 10^6)
        Number of shared sequences.
    emps_truth_n : int >= 1
        Length at which the closed-form WLPS steps are compared with the natural gradient.
    """

    emps_betas: tuple = (0.9, 0.99, 0.999)
    emps_n: int = 10000
    emps_sequences: int = 2000
    emps_truth_n: int = 100000

    def __post_init__(self):
        betas = tuple(self.emps_betas)
        for b in betas:
            check("emps_betas", b, Interval(0.0, 1.0, closed="left"))
        if len(betas) < 2 or list(betas) != sorted(betas):
            raise ParameterError(f"emps_betas must be at least two increasing discounts; got {self.emps_betas!r}.")
        object.__setattr__(self, "emps_betas", tuple(float(b) for b in betas))
        check("emps_n", self.emps_n, LENGTH)
        check("emps_sequences", self.emps_sequences, REPLICATIONS)
        check("emps_truth_n", self.emps_truth_n, Interval(1, None, integer=True))


@dataclass(frozen=True)
class EmpsRow(Record):
    """The figures of one discount beta."""

    beta: float
    distance: float  #: |theta_W(beta) - theta_E| on the same samples
    distance_vec: tuple
    distance_se: tuple
    wlps_step: float  #: |theta_W - theta'|
    emps_step: float  #: |theta_E - theta'|
    step_ratio_emps_over_wlps: float
    predicted_step_ratio: float  #: |g*| / (n (1 - beta) |theta_bar_W - theta'| / (1 - beta))
    wlps_normalized_step: tuple  #: (theta_W - theta') / (1 - beta), same samples
    wlps_normalized_step_se: tuple
    wlps_normalized_step_truth_n: tuple  #: closed form at n = emps_n
    wlps_normalized_step_truth_large_n: tuple  #: closed form at n = emps_truth_n
    wlps_normalized_step_truth_untruncated: tuple  #: closed form without truncation
    wlps_truth_error_large_n: float
    wlps_truth_error_n: float
    wlps_sample_vs_truth_ok: bool


@dataclass(frozen=True)
class Theorem1Result(Record):
    """Outcome of ``theorem1_emps``: ``passed`` iff (a)-(d) of :func:`run` hold."""

    passed: bool
    criterion: str
    claims: tuple  #: of Claim
    distance_decreasing: bool  #: (a)
    wlps_direction_converges: bool  #: (b)
    emps_matches_natural_gradient: bool  #: (c)
    wlps_sample_matches_truth: bool  #: (d)
    n: int
    sequences: int
    truth_n: int
    behaviour: tuple
    natural_gradient: tuple  #: g*
    emps_normalized_step: tuple  #: n (theta_E - theta')
    emps_normalized_step_se: tuple
    mle_minus_behaviour: tuple
    by_beta: tuple  #: of EmpsRow


def natural_gradient(theta, c, su2=lqg_truth.SIGMA_U2) -> np.ndarray:
    r""":math:`g^* = \sigma^2 E_\mu[\phi\phi^\top]^{-1} \nabla\eta(\theta) / \eta(\theta)`, the natural
    gradient of :math:`\ln\eta` (central differences of ``lqg_truth.stationary_reward``)."""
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


def run(setting: Setting, config: Theorem1Config) -> Theorem1Result:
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
    Theorem1Result
        ``passed`` iff (a) the literal same-sample distance decreases along ``emps_betas``;
        (b) the closed-form normalised WLPS step at n = ``emps_truth_n`` approaches g*
        monotonically in beta; (c) the normalised EMPS step agrees with g* within ``z`` SEs;
        (d) the same-sample normalised WLPS steps agree with their closed form at n =
        ``emps_n`` within ``z`` SEs.

    Weights
    -------
    ``Q_i^beta`` (WLPS), the sequence's average reward (EMPS), or 1 (plain MLE), pooled over the
    sequences: the per-sequence moments of :func:`wlps.linalg.weighted_moments` are summed, so
    the pooled estimating equation of each weighting is a 2 x 2 system.
    """
    c, n, su2 = setting.reward_offset, config.emps_n, lqg_truth.SIGMA_U2
    betas = config.emps_betas
    theta_p = np.asarray(setting.behaviour, dtype=float)
    stats = {"mle": [], "emps": [], **{b: [] for b in betas}}
    for X, U, R in sequences(setting, NAME, 0, n, config.emps_sequences):
        Phi = poly_features(X, 1)
        G1, h1 = weighted_moments(Phi, U, np.ones_like(X))
        stats["mle"].append((G1, h1))
        Rn = R.mean(axis=1)
        stats["emps"].append((Rn[:, None, None] * G1, Rn[:, None] * h1))
        for b in betas:
            stats[b].append(weighted_moments(Phi, U, discounted_returns(R, b)))
    pooled, infl = {}, {}
    for key, parts in stats.items():
        G = np.concatenate([p[0] for p in parts])
        h = np.concatenate([p[1] for p in parts])
        A = G.sum(axis=0)
        # only the per-sequence moments are kept across chunks: the pooled root solves their sum
        th = np.linalg.solve(A, h.sum(axis=0))
        pooled[key] = th
        infl[key] = np.linalg.solve(A, (h - G @ th).T).T  # (B, 2): per-sequence influence

    def paired(key):
        diff = pooled[key] - pooled["mle"]
        se = np.sqrt(np.sum((infl[key] - infl["mle"]) ** 2, axis=0))
        return diff, se

    g_star = natural_gradient(theta_p, c, su2)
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
        rows.append(EmpsRow(
            beta=b,
            distance=float(np.linalg.norm(dist_vec)),
            distance_vec=vec(dist_vec),
            distance_se=vec(se_dist),
            wlps_step=float(np.linalg.norm(step_w)),
            emps_step=float(np.linalg.norm(d_e / n)),
            step_ratio_emps_over_wlps=float(np.linalg.norm(d_e / n) / np.linalg.norm(step_w)),
            predicted_step_ratio=float(np.linalg.norm(g_star) / (n * (1.0 - b) * np.linalg.norm(truth_n))),
            wlps_normalized_step=vec(step_w / (1.0 - b)),
            wlps_normalized_step_se=vec(se_w / (1.0 - b)),
            wlps_normalized_step_truth_n=vec(truth_n),
            wlps_normalized_step_truth_large_n=vec(truth_big),
            wlps_normalized_step_truth_untruncated=vec(truth_inf),
            wlps_truth_error_large_n=float(np.linalg.norm(truth_big - g_star)),
            wlps_truth_error_n=float(np.linalg.norm(truth_n - g_star)),
            wlps_sample_vs_truth_ok=bool(np.all(np.abs(step_w / (1.0 - b) - truth_n)
                                                <= setting.z * se_w / (1.0 - b))),
        ))
    dist = [r.distance for r in rows]
    err_big = [r.wlps_truth_error_large_n for r in rows]
    a = bool(np.all(np.diff(dist) < 0))
    b_ = bool(np.all(np.diff(err_big) < 0))
    c_ = bool(np.all(np.abs(d_e - g_star) <= setting.z * se_e))
    d_ = all(r.wlps_sample_vs_truth_ok for r in rows)
    # the verdict: no beta -> 1 limit of the unnormalised steps is informative (both are theta'),
    # so "the same solution" can only hold for the normalised steps, i.e. in part
    rel = rows[-1].wlps_truth_error_large_n / float(np.linalg.norm(g_star))
    if b_ and c_ and rel <= DIRECTION_TOLERANCE:
        verdict = HOLDS_IN_PART
        cond = (f"only for the normalised steps: as beta -> 1 both updates tend to theta' itself (WLPS's step is "
                f"O(1-beta), EMPS's O(1/n)), so the literal limits coincide trivially; the non-trivial part holds: "
                f"(theta_bar_W - theta')/(1-beta) tends to g* = n(theta_E - theta') (relative gap {rel:.3f} at "
                f"beta = {rows[-1].beta:g}, falling in beta), EMPS's within {setting.z:g} SEs of g*")
    else:
        verdict = REFUTED
        cond = (f"the normalised WLPS step does not approach EMPS's natural gradient g* (relative gap {rel:.3f} at "
                f"beta = {rows[-1].beta:g}, falling in beta: {b_}; EMPS = g* within {setting.z:g} SEs: {c_})")
    claim = Claim(claim="theorem1_emps_limit", statement=STATEMENT, section="§3.2, Theorem 1", verdict=verdict,
                  condition=cond, figure=f"|(theta_bar_W - theta')/(1-beta) - g*| / |g*| at beta = {rows[-1].beta:g}, "
                  f"n = {config.emps_truth_n}", value=rel, se=float("nan"),
                  target=f"falling in beta, <= {DIRECTION_TOLERANCE:g} at the largest beta")
    return Theorem1Result(
        passed=bool(a and b_ and c_ and d_),
        claims=(claim,),
        criterion=("(a) same-sample distance |theta_W(beta) - theta_E| decreases in beta; (b) the closed-form "
                   "(theta_W - theta')/(1-beta) at large n approaches the natural gradient g* monotonically; "
                   "(c) n (theta_E - theta') = g* within z SEs; (d) same-sample WLPS steps match closed form"),
        distance_decreasing=a,
        wlps_direction_converges=b_,
        emps_matches_natural_gradient=c_,
        wlps_sample_matches_truth=d_,
        n=n,
        sequences=config.emps_sequences,
        truth_n=config.emps_truth_n,
        behaviour=vec(theta_p),
        natural_gradient=vec(g_star),
        emps_normalized_step=vec(d_e),
        emps_normalized_step_se=vec(se_e),
        mle_minus_behaviour=vec(pooled["mle"] - theta_p),
        by_beta=tuple(rows),
    )
