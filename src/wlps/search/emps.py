r"""EMPS (eq. 4) as a weighting of the one WLPS loop: every row is weighted by its sequence's R_n.

The EMPS update solves the sample version of eq. (4),

.. math::

    \sum_{b=1}^{B} R_n^{(b)} \sum_{i=1}^{n} \psi_{\tilde\theta}(x_i^{(b)}, u_i^{(b)}) = 0,
    \qquad R_n^{(b)} = \frac{1}{n} \sum_{i=1}^{n} r(x_i^{(b)}, u_i^{(b)}),

over B independent sequences of the current policy: a weighted MLE whose weight is the same
for all rows of a sequence. It is :class:`~wlps.search.wlps.WLPS` with the weighting
:class:`EpisodeAverageReward` in place of :class:`~wlps.search.wlps.DiscountedReturns`.

What "the same samples" means (Theorem 1)
-----------------------------------------
With one sequence per iteration, :math:`R_n` is one constant and EMPS is the plain
(unweighted) MLE of the behaviour policy: the update is :math:`\theta'` plus sampling noise,
and nothing is learned. Eq. (4) is an expectation over sequences; its sample version needs
several independent sequences per update, and each sequence's rows get their own
:math:`R_n`. The population EMPS step is small: since :math:`E[\psi_{\theta'}] = 0`,
:math:`E[R_n \sum_i \psi_{\theta'}] = \operatorname{Cov}(R_n, \sum_i \psi_{\theta'}) \approx \nabla\eta`,
while the curvature grows like :math:`n\,\eta`, so

.. math::

    n\,(\tilde\theta_n - \theta') \to \sigma^2 E_\mu[\phi\phi^\top]^{-1} \nabla\eta(\theta') / \eta(\theta'),

a natural-gradient step on :math:`\ln\eta` of size :math:`1/n`. WLPS takes the same step with
size :math:`1 - \beta` (see ``docs/inference.md`` and :func:`wlps.experiments.verify.theorem1_emps`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import (
    Interval,
    ParameterError,
    ShapeError,
    check,
    check_finite,
    check_kwargs,
)
from ..rollout import Batch
from .wlps import WLPS

__all__ = [
    "EMPS",
    "EpisodeAverageReward",
    "concatenate_sequences",
    "episode_average_rewards",
    "sequence_ids",
]


def _mask(name, mask, n):
    if mask is None:
        return np.zeros(n, dtype=bool)
    m = np.asarray(mask)
    if m.shape != (n,):
        raise ShapeError(f"{name} must have one entry per row ({n},); got {m.shape}.")
    return m.astype(bool)


def sequence_ids(terminated=None, truncated=None, n: int | None = None) -> np.ndarray:
    """Label of the sequence (episode) each row belongs to, shape (n,): 0, 0, ..., 1, 1, ...

    A new sequence starts after every row that is ``terminated`` or ``truncated`` (the
    convention of :class:`~wlps.rollout.Batch` and :func:`wlps.returns.discounted_returns`).
    """
    if n is None:
        if terminated is None and truncated is None:
            raise ParameterError("sequence_ids needs terminated, truncated or n; got none of them.")
        shape = np.shape(terminated if terminated is not None else truncated)
        if len(shape) != 1:
            raise ShapeError(f"terminated/truncated must be one flag per row (n,); got shape {shape}.")
        n = shape[0]
    end = _mask("terminated", terminated, n) | _mask("truncated", truncated, n)
    ids = np.zeros(n, dtype=np.int64)
    ids[1:] = np.cumsum(end[:-1])
    return ids


def episode_average_rewards(rewards, terminated=None, truncated=None, *, offset: float = 0.0) -> np.ndarray:
    r"""EMPS weights (eq. 4): each row gets the average reward :math:`R_n` of its own sequence.

    Parameters
    ----------
    rewards : array_like, shape (n,) or (B, n)
        One record of stacked sequences, or B sequences as rows (then each row is one sequence
        and the flags are not used).
    terminated, truncated : array_like of bool, shape (n,), optional
        Sequence boundaries of a 1-D record (a new sequence starts after a flagged row).
        Without them the whole record is one sequence.
    offset : float
        Added to every reward first (the paper's c for environments that do not add it).

    Returns
    -------
    ndarray, shape like ``rewards``
        :math:`w_i = R_n^{(b(i))} = \frac{1}{n_b} \sum_{j \in b(i)} (r_j + \text{offset})`.

    Weights
    -------
    Constant within a sequence, so with a single sequence EMPS is the unweighted MLE. The
    weighted likelihood needs them positive: choose the offset so that every sequence's
    average reward is positive (the paper's assumption r > 0).
    """
    check("offset", offset, Interval(None, None))
    r = np.asarray(rewards, dtype=float)
    check_finite("rewards", r)
    if r.ndim == 2:
        if r.shape[1] == 0:
            raise ShapeError(f"rewards of shape (B, n) need n >= 1 rewards per sequence; got {r.shape}.")
        if terminated is not None or truncated is not None:
            raise ShapeError("rewards of shape (B, n) are B sequences; do not pass terminated/truncated.")
        return np.broadcast_to((r + offset).mean(axis=1, keepdims=True), r.shape).copy()
    if r.ndim != 1 or r.size == 0:
        raise ShapeError(f"rewards must have shape (n,) or (B, n) with n >= 1; got {r.shape}.")
    ids = sequence_ids(terminated, truncated, n=r.shape[0])
    sums = np.bincount(ids, weights=r + offset)
    counts = np.bincount(ids)
    return (sums / counts)[ids]


@dataclass(frozen=True)
class EpisodeAverageReward:
    """The EMPS weighting (eq. 4): ``w_i = R_n`` of the row's sequence, rewards plus ``offset``.

    Objective implied: the EM lower bound (3) on ``ln eta_n`` with the path posterior
    ``q* ∝ p_theta' R_n`` (Lemma 1). Sequences are delimited by the batch's
    ``terminated``/``truncated`` flags.
    """

    offset: float = 0.0

    def __post_init__(self):
        check("offset", self.offset, Interval(None, None))

    def from_arrays(self, X, rewards, terminated=None, truncated=None) -> np.ndarray:
        """The weights of records ``rewards`` (..., n) whose sequences end at the flags (n,)
        shared by all leading rows (``X`` (..., n, d_x) is not used: the weights see rewards only)."""
        r = np.asarray(rewards, dtype=float)
        rows = [episode_average_rewards(row, terminated, truncated, offset=self.offset)
                for row in r.reshape(-1, r.shape[-1])]
        return np.stack(rows).reshape(r.shape)

    def __call__(self, batch: Batch) -> np.ndarray:
        return self.from_arrays(batch.X, batch.rewards, batch.terminated, batch.truncated)


class EMPS(WLPS):
    """EM policy search (eq. 4) on the WLPS loop: weighted MLE with weights ``R_n`` per sequence.

    Parameters
    ----------
    model : LinearGaussianPolicy
    start : array_like
        Initial parameters.
    reward_offset : float
        Added to every reward before averaging.
    negative_weights : {"allow", "raise"}
        See :func:`wlps.estimation.weighted_mle`.
    max_iter, tol : see :class:`~wlps.search.base.PolicySearch`.

    Notes
    -----
    Each batch passed to :meth:`tell` should hold several independent sequences, marked by
    ``truncated`` (or ``terminated``) at their last rows, e.g. built with
    :func:`concatenate_sequences`. With a single sequence the update is the plain MLE of the
    behaviour policy (R_n is a constant weight).
    """

    def __init__(self, model, start, *, reward_offset: float = 0.0, negative_weights: str = "allow",
                 max_iter: int = 200, tol: float = 0.0, **kwargs):
        check_kwargs("EMPS", kwargs, [])
        super().__init__(model, start, weighting=EpisodeAverageReward(reward_offset),
                         negative_weights=negative_weights, max_iter=max_iter, tol=tol)


def concatenate_sequences(batches) -> Batch:
    """Stack independent sequences into one :class:`~wlps.rollout.Batch`, ending each one.

    The last row of every sequence is marked ``truncated`` (unless it is already
    ``terminated``), so :func:`wlps.returns.discounted_returns` and :class:`EpisodeAverageReward`
    treat the sequences separately. ``next_state`` is that of the last batch.
    """
    parts = list(batches)
    if not parts:
        raise ParameterError("batches must hold at least one Batch; got none.")
    trunc = []
    for b in parts:
        t = np.asarray(b.truncated, dtype=bool).copy()
        if not b.terminated[-1]:
            t[-1] = True
        trunc.append(t)
    return Batch(
        X=np.concatenate([b.X for b in parts]),
        U=np.concatenate([b.U for b in parts]),
        rewards=np.concatenate([b.rewards for b in parts]),
        terminated=np.concatenate([np.asarray(b.terminated, dtype=bool) for b in parts]),
        truncated=np.concatenate(trunc),
        next_state=np.asarray(parts[-1].next_state, dtype=float),
    )
