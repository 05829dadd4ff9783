r"""What the five checks share: the task setting, the random streams, the batched fits, and the
results' ``to_dict``.

Randomness: replication r of setting j of check k uses the stream
``trial_rng(seed, (100 k + j) 10^6 + r)`` (:func:`stream_index`), so every number depends only on
(config, seed), never on how many sequences are simulated at once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, is_dataclass
from types import MappingProxyType

import numpy as np

from ..._validation import Interval, ParameterError, check, check_beta
from ...envs import lqg_truth
from ...envs.lqg import LQGTask
from ...linalg import weighted_solve
from ...search.batched import trial_noise

__all__ = [
    "HOLDS",
    "HOLDS_IN_PART",
    "REFUTED",
    "VERDICTS",
    "Claim",
    "LENGTH",
    "MAX_REPS",
    "REPLICATIONS",
    "STREAMS",
    "Record",
    "Setting",
    "check_lengths",
    "check_stable",
    "frozen_map",
    "ols_slope",
    "sequences",
    "solve_sequences",
    "stream_index",
    "vec",
]

#: Stream number k of each check (``stream_index``); fixed, so adding a check moves no stream.
STREAMS = {"lemma2_rate": 1, "lemma3_coverage": 2, "theorem1_emps": 3, "theorem2_laplace": 4,
           "monotone_improvement": 5}
#: Replications per setting are below this, so the streams of two settings never overlap.
MAX_REPS = 1_000_000
#: Replications of one setting: at least two (for a standard error), fewer than ``MAX_REPS``.
REPLICATIONS = Interval(2, MAX_REPS - 1, integer=True)
#: A sequence length n.
LENGTH = Interval(10, None, integer=True)
#: Rows per call of :func:`~wlps.linalg.weighted_solve` in :func:`solve_sequences`.
SOLVE_ROWS = 1 << 17


# ------------------------------------------------------------------------- validation
def check_lengths(name: str, values) -> tuple:
    """``values`` as a tuple of sequence lengths (:data:`LENGTH`); at least one."""
    vals = tuple(values)
    if not vals:
        raise ParameterError(f"{name} must hold at least one value; got none.")
    for v in vals:
        check(name, v, LENGTH)
    return vals


def check_stable(name: str, value, why: str = "") -> tuple:
    """``value`` as a ``(theta_0, theta_1)`` tuple of floats with -2 < theta_1 < 0 (a stable policy)."""
    vals = tuple(value)
    if len(vals) != 2 or not -2.0 < float(vals[1]) < 0.0:
        raise ParameterError(f"{name} must be (theta_0, theta_1) with -2 < theta_1 < 0{why}; got {value!r}.")
    return tuple(float(v) for v in vals)


@dataclass(frozen=True)
class Setting:
    """The task and the randomness every check shares (recorded in ``verify.json``).

    Parameters
    ----------
    seed : int
        Root seed of every stream.
    reward_offset : float
        The constant c of ``r = c - x^2 - u^2`` (weights must stay positive: c = 10).
    beta : float
        Discount of Q^beta (paper: 0.99) for every check except ``theorem1_emps``.
    behaviour : (float, float)
        ``(theta_0, theta_1)`` of the fixed behaviour policy of the one-step checks. The
        sequences start from its stationary law, as the closed-form truth assumes.
    z : float
        Tolerance, in standard errors, of the Monte Carlo comparisons (3: a 0.3 % false alarm
        rate per comparison under normality).
    chunk_elements : int
        Largest noise block simulated at once (memory bound; results do not depend on it).
    """

    seed: int = 0
    reward_offset: float = 10.0
    beta: float = 0.99
    behaviour: tuple = (0.0, -0.5)
    z: float = 3.0
    chunk_elements: int = 4_000_000

    def __post_init__(self):
        check("seed", self.seed, Interval(0, None, integer=True))
        check("reward_offset", self.reward_offset, Interval(0.0, None, closed="neither"),
              "The weights must be positive; the paper's LQG needs c > 0 (e.g. 10).")
        check_beta(self.beta)
        object.__setattr__(self, "behaviour", check_stable("behaviour", self.behaviour, " (a stable policy)"))
        check("z", self.z, Interval(0.0, None, closed="neither"))
        check("chunk_elements", self.chunk_elements, Interval(1000, None, integer=True))

    def task(self) -> LQGTask:
        """The paper's LQG started from the stationary law of the behaviour policy."""
        b0, b1 = self.behaviour
        mean, var = lqg_truth.stationary_state_moments(b0, b1)
        return LQGTask(reward_offset=float(self.reward_offset), initial_mean=float(mean),
                       initial_sd=math.sqrt(float(var)))


# ----------------------------------------------------------------------------- streams
def stream_index(check_name: str, setting: int) -> int:
    """Index of replication 0 of setting ``setting`` of check ``check_name``."""
    return (100 * STREAMS[check_name] + setting) * MAX_REPS


def sequences(setting: Setting, check_name: str, index: int, n: int, reps: int):
    """Yield ``(X, U, R)`` blocks, each (b, n), of ``reps`` independent length-n sequences of the
    behaviour policy, replication r drawn from stream ``stream_index(check_name, index) + r``."""
    task = setting.task()
    coef = np.asarray(setting.behaviour, dtype=float)
    base = stream_index(check_name, index)
    block = max(1, min(reps, setting.chunk_elements // (2 * n + 1)))
    sigma_u = math.sqrt(lqg_truth.SIGMA_U2)
    for lo in range(0, reps, block):
        hi = min(reps, lo + block)
        z = np.empty((hi - lo, 2 * n + 1))
        for r in range(lo, hi):
            trial_noise(setting.seed, base + r, 1, n, out=z[r - lo : r - lo + 1])
        X, U, R, _, _, div = task.rollout(np.tile(coef, (hi - lo, 1)), z, sigma_u=sigma_u)
        if div.any():  # a stable behaviour policy never gets here
            raise RuntimeError(f"{int(div.sum())} sequences diverged from a stable behaviour policy.")
        yield X, U, R


# ------------------------------------------------------------------------------ fits
def solve_sequences(Phi, U, w) -> np.ndarray:
    """The WLPS estimate (eq. 7) of every sequence: :func:`wlps.linalg.weighted_solve` along the
    leading axis, shape (B, f).

    The solve runs on about ``SOLVE_ROWS`` rows at a time: its temporaries then stay in cache
    (about five times faster at n = 10^4 than one call on a whole simulated chunk).

    Weights
    -------
    Raw or normalised ``Q_i^beta``; a rare negative weight is kept while the weighted Gram stays
    positive definite (``negative="allow"``). A sequence whose design fails that raises: the
    checks never pass on a NaN.
    """
    B, n = U.shape
    step = max(1, SOLVE_ROWS // n)
    theta = np.concatenate([weighted_solve(Phi[lo : lo + step], U[lo : lo + step], w[lo : lo + step])[0]
                            for lo in range(0, B, step)])
    bad = ~np.all(np.isfinite(theta), axis=-1)
    if bad.any():
        raise RuntimeError(
            f"the weighted design of {int(bad.sum())} of {B} sequences is singular or not positive "
            f"definite (first at index {int(np.flatnonzero(bad)[0])}); raise reward_offset."
        )
    return theta


def ols_slope(x, y, se_y) -> tuple[float, float]:
    """OLS slope of y on x with its standard error from independent errors of y."""
    x, y, se_y = (np.asarray(a, dtype=float) for a in (x, y, se_y))
    c = (x - x.mean()) / np.sum((x - x.mean()) ** 2)
    return float(c @ y), float(np.sqrt(np.sum(c**2 * se_y**2)))


# --------------------------------------------------------------------------- results
def vec(a) -> tuple:
    """A 1-D array (or a scalar sequence) as a tuple of Python floats."""
    return tuple(float(v) for v in np.ravel(np.asarray(a, dtype=float)))


def frozen_map(items) -> Mapping:
    """A read-only mapping (result entries keyed by data, e.g. covariance type or variant)."""
    return MappingProxyType(dict(items))


def _plain(obj):
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, Mapping):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [_plain(v) for v in obj]
    return obj


class Record:
    """Base of the frozen result objects: ``to_dict()`` is their JSON-able form in ``verify.json``
    (field names are the keys; nested results become dicts, tuples become lists)."""

    def to_dict(self) -> dict:
        return _plain(self)


# --------------------------------------------------------------------------- verdicts
HOLDS = "holds"
HOLDS_IN_PART = "holds in part"
REFUTED = "refuted"
#: The verdicts a :class:`Claim` can carry.
VERDICTS = (HOLDS, HOLDS_IN_PART, REFUTED)


@dataclass(frozen=True)
class Claim(Record):
    """What the paper states, and what the check's own figure says of it.

    A check's ``passed`` says only that the library computes its part correctly (a closed-form
    target is met within its standard error); a :class:`Claim` is the verdict on the paper's
    statement, which may be refuted while the library is right.

    Attributes
    ----------
    claim : str
        Short name, e.g. ``"lemma2_consistency"``.
    statement : str
        The paper's words, quoted.
    section : str
        Where they stand, e.g. ``"§3.2, Lemma 2"``.
    verdict : {"holds", "holds in part", "refuted"}
    condition : str
        For "holds in part", the condition under which it holds (and where it does not); for
        the others, the one-line reason read off the figure.
    figure : str
        What ``value`` measures.
    value, se : float
        The figure and its standard error (NaN if it has none, e.g. a closed-form figure).
    target : str
        What the statement predicts for the figure, with the tolerance used.
    """

    claim: str
    statement: str
    section: str
    verdict: str
    condition: str
    figure: str
    value: float
    se: float
    target: str

    def __post_init__(self):
        if self.verdict not in VERDICTS:
            raise ParameterError(f"verdict must be one of {VERDICTS}; got {self.verdict!r}.")
        object.__setattr__(self, "value", float(self.value))
        object.__setattr__(self, "se", float(self.se))
