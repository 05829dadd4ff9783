r"""Reward weightings for WLPS: small callables ``weighting(batch) -> weights``, shape (n,).

WLPS (Algorithm 1) maximises ``sum_i w_i ln pi_theta(u_i | x_i)``; the paper's weights are
``w_i = Q_i^beta`` of rewards made positive by a constant c (eq. 7). Each weighting here is
another choice of ``w``. It is passed as ``WLPS(model, start, weighting=...)``; the
:class:`~wlps.search.proximal.ProximalWLPS` update also accepts the signed :class:`Advantages`.

Every weighting also has ``transform(Q)`` (or, for :class:`Advantages`, ``from_arrays``),
which works on arrays with leading trial axes ``(..., n)``: the batched benchmarks call it on
many trials at once, and the callable is that function applied to one
:class:`~wlps.rollout.Batch`, so both paths compute the same numbers.

What each weighting implies, in short (details in each docstring and in ``docs/learning.md``):

===================== ============================== ===================== ==================
weighting             expected fixed point           weights               IC (eq. 12)
===================== ============================== ===================== ==================
DiscountedReturns     the Riccati gain (any c)       >= 0 if c large       applies
ShiftedReturns        the Riccati gain, O(1/n) bias  >= 0 always           on a shared sample
ExponentialReturns    not the Riccati gain           > 0 always            to exp(Q/tau) only
RankReturns           not the Riccati gain           >= 0 always           to the ranks only
Advantages            the Riccati gain (lam = 1)     signed (mean ~0)      no (needs a metric)
===================== ============================== ===================== ==================
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize
from scipy.stats import rankdata

from .._validation import Interval, OneOf, ParameterError, ParameterTypeError, ShapeError, check, check_finite, check_beta
from ..features.maps import FeatureMap, Polynomial, as_states
from ..returns import discounted_returns
from ..rollout import Batch
from .wlps import DiscountedReturns

__all__ = [
    "DiscountedReturns",
    "ShiftedReturns",
    "ExponentialReturns",
    "RankReturns",
    "Advantages",
    "batch_returns",
    "segment_ends",
    "segment_time_to_go",
    "ess_fraction",
]


def _boundaries(batch: Batch):
    te = batch.terminated if batch.terminated.any() else None
    tr = batch.truncated if batch.truncated.any() else None
    return te, tr


def batch_returns(batch: Batch, beta: float) -> np.ndarray:
    """``Q_i^beta`` of a batch's rewards (eq. 7), cut at its ``terminated``/``truncated`` rows."""
    te, tr = _boundaries(batch)
    return discounted_returns(batch.rewards, beta, terminated=te, truncated=tr)


def segment_ends(n: int, terminated=None, truncated=None) -> np.ndarray:
    """Rows flagged ``terminated`` or ``truncated`` (the last rows of segments), shape (n,)."""
    end = np.zeros(n, dtype=bool)
    for m in (terminated, truncated):
        if m is not None:
            end |= np.asarray(m, dtype=bool)
    return end


def segment_time_to_go(n: int, terminated=None, truncated=None) -> np.ndarray:
    """Rows left in each row's segment, itself included: ``h_i = end(i) - i + 1``, shape (n,).

    A segment ends at a ``terminated`` or ``truncated`` row and at row ``n - 1``. ``h`` is the
    number of rewards that the truncated sum ``Q_i^beta`` holds.
    """
    end = segment_ends(n, terminated, truncated)
    end[-1] = True
    idx = np.arange(n)
    # index of the next segment end at or after i
    nxt = np.minimum.accumulate(np.where(end, idx, n)[::-1])[::-1]
    return nxt - idx + 1


def ess_fraction(w, axis=-1) -> np.ndarray:
    """Kish effective sample size over n, ``(sum w)^2 / (n sum w^2)``, in ``(0, 1]``."""
    w = np.asarray(w, dtype=float)
    return np.sum(w, axis=axis) ** 2 / (w.shape[axis] * np.sum(w * w, axis=axis))


@dataclass(frozen=True)
class ShiftedReturns:
    r"""``w_i = Q_i - min_j Q_j``: the per-batch shift that makes the smallest weight 0.

    Objective implied: the weighted log-likelihood (6) with the offset c chosen per batch as
    the smallest one that keeps every weight non-negative. Since
    :math:`E[\psi_\theta] = 0`, a constant shift has no expected effect on the estimating
    function (7), so the fixed point is still the Riccati gain, up to an O(1/n) bias from the
    shift being estimated on the same sample. The step is that of the paper with the smallest
    admissible c, so larger than with a fixed c; but on a carried-over chain the truncated
    ``Q_i`` follow the time-to-go profile ``(1 - beta^h)/(1 - beta)``, which the shift does not
    remove.

    IC (eq. 12): the weights are non-negative, so the weighted likelihood and the IC are
    defined; candidate models fitted on one shared sample see the same weights and can be
    compared (reading (a) of Algorithm 2). Across different samples the shift differs, so
    compare only with normalised weights.
    """

    beta: float = 0.99

    def __post_init__(self):
        check_beta(self.beta)

    def transform(self, q) -> np.ndarray:
        """Weights from ``Q`` of shape (..., n), shifted along the last axis."""
        q = np.asarray(q, dtype=float)
        return q - q.min(axis=-1, keepdims=True)

    def __call__(self, batch: Batch) -> np.ndarray:
        return self.transform(batch_returns(batch, self.beta))


@dataclass(frozen=True)
class ExponentialReturns:
    r"""``w_i = exp((Q_i - max_j Q_j) / tau)``, the temperature ``tau`` set by a rule per batch.

    This is the exponential transformation of reward-weighted regression (Peters & Schaal,
    ICML 2007; Dayan & Hinton 1997), with the temperature chosen as in adaptive RWR / REPS
    (Peters, Muelling & Altun, AAAI 2010): ``rule="ess"`` solves
    ``ESS(w) / n = target`` and ``rule="kl"`` solves ``KL(p || uniform) = target`` (nats) for
    ``p = w / sum w``, both with :func:`scipy.optimize.brentq` on ``log tau``. The rules
    make the weights invariant to adding a constant to or rescaling the rewards.

    Objective implied: for a fixed ``tau`` the weighted log-likelihood with ``exp(Q/tau)``
    is the EM lower bound of ``tau ln E[exp(Q / tau)]`` (a risk-seeking utility), not of the
    expected reward; its fixed point is not the Riccati gain, and with an adaptive ``tau`` the
    objective moves every iteration. On a carried-over chain the truncated ``Q_i`` of the last
    rows are small (positive rewards) or large (negative rewards), so the largest weights go
    to one end of the batch.

    IC (eq. 12): the weights are positive, so the IC is defined, but it scores models by the
    transformed objective; the penalty has the scale of weights whose ESS is ``target * n``,
    so use it with normalised weights.
    """

    beta: float = 0.99
    rule: str = "ess"
    target: float = 0.5

    def __post_init__(self):
        check_beta(self.beta)
        check("rule", self.rule, OneOf(("ess", "kl")))
        if self.rule == "ess":
            check("target", self.target, Interval(0.0, 1.0, closed="right"),
                  "With rule='ess' the target is the ESS fraction, e.g. 0.5.")
        else:
            check("target", self.target, Interval(0.0, None, closed="neither"),
                  "With rule='kl' the target is a KL divergence in nats, e.g. 1.0.")

    def _gap(self, z: np.ndarray, tau: float) -> float:
        w = np.exp(z / tau)
        if self.rule == "ess":
            return float(ess_fraction(w)) - self.target
        p = w / w.sum()
        nz = p > 0
        kl = float(np.sum(p[nz] * np.log(p[nz] * p.size)))
        return self.target - kl  # KL falls as tau grows

    def temperature(self, q) -> float:
        """The temperature of one sequence ``Q`` (shape (n,)) that meets the rule's target."""
        q = np.asarray(q, dtype=float)
        if q.ndim != 1:
            raise ShapeError(f"temperature takes one sequence Q of shape (n,); got {q.shape}.")
        check_finite("Q", q)
        z = q - q.max()
        spread = float(-z.min())
        if not spread > 0:
            return math.inf  # all Q equal: uniform weights whatever tau is
        if self.rule == "kl" and self.target >= math.log(q.size):
            raise ParameterError(
                f"target must be below ln(n) = {math.log(q.size):.3g} nats for rule='kl' (the KL of "
                f"one-hot weights); got {self.target:g}. Lower the target."
            )
        lo, hi = math.log(spread * 1e-6), math.log(spread * 1e6)
        f = lambda s: self._gap(z, math.exp(s))  # noqa: E731
        if f(lo) >= 0:
            return math.exp(lo)
        if f(hi) <= 0:
            return math.exp(hi)
        return math.exp(optimize.brentq(f, lo, hi, xtol=1e-10))

    def transform(self, q) -> np.ndarray:
        """Weights from ``Q`` of shape (..., n): one temperature per sequence (last axis)."""
        q = np.asarray(q, dtype=float)
        flat = q.reshape(-1, q.shape[-1])
        out = np.empty_like(flat)
        for b, row in enumerate(flat):
            tau = self.temperature(row)
            out[b] = 1.0 if math.isinf(tau) else np.exp((row - row.max()) / tau)
        return out.reshape(q.shape)

    def __call__(self, batch: Batch) -> np.ndarray:
        return self.transform(batch_returns(batch, self.beta))


@dataclass(frozen=True)
class RankReturns:
    r"""Weights from the ranks of ``Q_i`` in the batch, as in CMA-ES / NES fitness shaping.

    ``kind="linear"``: ``w_i = rank_i / n`` (1/n for the smallest Q, 1 for the largest; ties
    share their mean rank). ``kind="log"``: the CMA-ES recombination weights
    ``max(0, ln((n + 1) / 2) - ln(n + 1 - rank_i))``, which give weight only to the best half.

    Objective implied: the weighted log-likelihood of a utility that depends on the rewards
    only through their order (invariant to any increasing transformation of the rewards,
    including c and the reward scale). Its fixed point is the root of
    ``E[F(Q) psi_theta] = 0`` with F the within-batch distribution function, which is not
    the Riccati gain in general; on a carried-over chain the ranks also follow the
    time-to-go profile of the truncated Q.

    IC (eq. 12): weights are bounded and non-negative, so the IC is defined and its penalty
    has a fixed scale (mean weight about 1/2 for "linear"); it then compares models by the
    rank utility, not by the expected reward.
    """

    beta: float = 0.99
    kind: str = "linear"

    def __post_init__(self):
        check_beta(self.beta)
        check("kind", self.kind, OneOf(("linear", "log")))

    def transform(self, q) -> np.ndarray:
        """Weights from ``Q`` of shape (..., n), ranked along the last axis."""
        q = np.asarray(q, dtype=float)
        n = q.shape[-1]
        rank = rankdata(q, axis=-1)
        if self.kind == "linear":
            return rank / n
        return np.maximum(0.0, math.log((n + 1) / 2) - np.log(n + 1 - rank))

    def __call__(self, batch: Batch) -> np.ndarray:
        return self.transform(batch_returns(batch, self.beta))


def _lstsq_rows(F: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares ``F[b] c[b] ~ y[b]`` for every leading index, by QR with column scaling."""
    scale = np.linalg.norm(F, axis=-2)
    scale = np.where(scale > 0, scale, 1.0)
    Fs = F / scale[..., None, :]
    Qm, R = np.linalg.qr(Fs)
    diag = np.abs(np.diagonal(R, axis1=-2, axis2=-1))
    ok = diag.min(axis=-1) > 1e-10 * diag.max(axis=-1)
    rhs = np.einsum("...ni,...n->...i", Qm, y)
    coef = np.empty(F.shape[:-2] + F.shape[-1:])
    if ok.all():
        coef[...] = np.linalg.solve(R, rhs[..., None])[..., 0]
    else:  # collinear value features in some rows (e.g. constant states): minimum-norm solution
        flatF, flaty = Fs.reshape(-1, *Fs.shape[-2:]), y.reshape(-1, y.shape[-1])
        out = coef.reshape(-1, F.shape[-1])
        for b in range(flatF.shape[0]):
            out[b] = np.linalg.lstsq(flatF[b], flaty[b], rcond=None)[0]
    return coef / scale


@dataclass(frozen=True)
class Advantages:
    r"""Baseline-subtracted weights ``A_i``: ``Q_i^beta`` minus a value fitted on the batch.

    The value is a least-squares fit of ``Q_i`` on features of the state and of the time left
    in the segment, ``h_i`` (the number of rewards that the truncated ``Q_i`` holds):

    .. math::

        V(x, h) = v(x)^\top (a + \beta^h b), \qquad v(x) = (1, x, x^2, \dots, x^k),

    so a constant reward offset c, whose share of ``Q_i`` is ``c (1 - beta^h)/(1 - beta)``, is
    removed exactly. With ``lam = 1`` the weights are ``A_i = Q_i - V(x_i, h_i)``; with
    ``lam < 1`` they are the generalised advantage estimate (Schulman et al. 2016)
    ``A_i = sum_k (beta lam)^k delta_{i+k}``, ``delta_i = r_i + beta V(x_{i+1}, h_i - 1) - V(x_i, h_i)``
    (``V = 0`` after a segment's last row), which equals ``Q_i - V`` at ``lam = 1``.

    Objective implied: any function of the state has zero expected product with the score
    (:math:`E[\psi_\theta \mid x] = 0`), so ``lam = 1`` keeps the expected estimating function
    of eq. (7) at the current parameters, and so its fixed point (the Riccati gain), while
    removing the term ``b sum_i psi_i`` that dominates its noise. ``lam < 1`` trades a bias,
    which vanishes when V is the exact value, for a variance smaller by up to
    ``(1 - beta^2)^{-1}``; on the paper's LQG the value is exactly quadratic and ``lam = 0.9``
    moves the measured fixed point by less than 0.005 (``docs/learning.md``).

    IC (eq. 12): the weights are signed with mean about 0, so ``sum_i A_i phi_i phi_i^T`` is
    indefinite or nearly singular: plain WLPS either stops with "negative_weights" or takes an
    absurdly large step. They need the positive definite metric of
    :class:`~wlps.search.proximal.ProximalWLPS`; the IC does not apply to them (compute it on
    the same batch with :class:`DiscountedReturns` weights instead).

    Parameters
    ----------
    beta : float in [0, 1)
        Discount of ``Q^beta`` (paper: 0.99).
    lam : float in [0, 1]
        GAE parameter; 1 gives ``Q - V`` exactly.
    value_order : int >= 0
        Degree ``k`` of the polynomial ``v(x)`` (2: the value of a linear policy on an LQG).
    horizon_terms : bool
        Include the ``beta^h v(x)`` features for the truncation of ``Q`` at segment ends.
    value_map : FeatureMap or None
        ``v(x)`` itself (e.g. the policy's RBF features, which must include a constant) in
        place of the polynomial of degree ``value_order``: a value that a quadratic cannot
        fit (Pendulum's swing-up) needs it.
    """

    beta: float = 0.99
    lam: float = 1.0
    value_order: int = 2
    horizon_terms: bool = True
    value_map: object = None

    def __post_init__(self):
        check_beta(self.beta)
        check("lam", self.lam, Interval(0.0, 1.0), "Use 1 for Q - V or e.g. 0.9 for a GAE.")
        check("value_order", self.value_order, Interval(0, 10, integer=True))
        if self.value_map is not None and not isinstance(self.value_map, FeatureMap):
            raise ParameterTypeError(
                f"value_map must be a wlps.features.FeatureMap or None; got "
                f"{type(self.value_map).__name__}.")

    def value_features(self, X, h) -> np.ndarray:
        """``(v(x), beta^h v(x))`` of states ``X`` (..., n, d_x) and time-to-go ``h`` (..., n)."""
        X = np.asarray(X, dtype=float)
        lead = X.shape[:-1]
        vmap = self.value_map if self.value_map is not None else Polynomial(
            self.value_order, d_x=X.shape[-1])
        v = vmap.transform(X.reshape(-1, X.shape[-1]))
        v = v.reshape(*lead, -1)
        if not self.horizon_terms:
            return v
        bh = self.beta ** np.asarray(h, dtype=float)
        return np.concatenate([v, np.broadcast_to(bh, lead)[..., None] * v], axis=-1)

    def from_arrays(self, X, rewards, terminated=None, truncated=None) -> np.ndarray:
        """Advantages of arrays: ``X`` (..., n, d_x), ``rewards`` (..., n); flags of shape (n,).

        The boundary flags are shared by all leading rows (the batched benchmarks cut every
        trial's record at the same rows). Returns ``A`` with the shape of ``rewards``.
        """
        r = np.asarray(rewards, dtype=float)
        X = np.asarray(X, dtype=float)
        if X.shape[:-1] != r.shape:
            raise ShapeError(f"X must have shape rewards.shape + (d_x,) = {r.shape} + (d_x,); got {X.shape}.")
        check_finite("rewards", r)
        check_finite("X", X)
        n = r.shape[-1]
        full = lambda m: None if m is None else np.broadcast_to(np.asarray(m, bool), r.shape)  # noqa: E731
        te, tr = full(terminated), full(truncated)
        q = discounted_returns(r, self.beta, terminated=te, truncated=tr)
        # the horizon feature counts the rows to the next *truncation* (a time limit or the end
        # of the batch, known when the row is sampled), never to a termination: the time until
        # the episode terminates depends on the actions, and a value fitted on it absorbs the
        # return itself (with reward 1 per step, Q = (1 - beta^h)/(1 - beta) exactly) and
        # leaves advantages of about zero
        h = segment_time_to_go(n, None, truncated)
        last = segment_ends(n, terminated, truncated)  # nothing follows these rows in Q
        last[-1] = True
        F = self.value_features(X, h)
        if F.shape[-1] > n:
            raise ParameterError(
                f"the value fit has {F.shape[-1]} features but the batch only {n} rows; lower "
                "value_order or set horizon_terms=False."
            )
        V = np.einsum("...ni,...i->...n", F, _lstsq_rows(F, q))
        if self.lam == 1.0:
            A = q - V
        else:
            V_next = np.where(last, 0.0, np.roll(V, -1, axis=-1))
            delta = r + self.beta * V_next - V
            A = discounted_returns(delta, self.beta * self.lam, truncated=np.broadcast_to(last, r.shape))
        # where the value fits Q exactly (InvertedPendulum once no episode fails: every reward is
        # 1 and Q a function of the time to the truncation) the advantages are round-off; a
        # scale-free step (kappa * sd(A), or a KL target) would blow that noise up into a full
        # step in a random direction, so advantages within 1e-9 of the returns' scale are 0
        tiny = 1e-9 * np.max(np.abs(q), axis=-1, keepdims=True)
        return np.where(np.abs(A) <= tiny, 0.0, A)

    def __call__(self, batch: Batch) -> np.ndarray:
        te, tr = _boundaries(batch)
        return self.from_arrays(as_states(batch.X), batch.rewards, te, tr)
