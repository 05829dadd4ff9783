"""Discounted future rewards Q_i^beta, the weights of the WLPS likelihood (eq. 7).

    Q_i^beta = sum_{j=i}^{n} beta^(j-i) r(x_j, u_j)

computed backwards in O(n) with the recursion Q_i = r_i + beta Q_{i+1}.
"""

from __future__ import annotations

import numpy as np
from ._validation import Interval, ShapeError, as_real, check, check_finite, check_beta

__all__ = ["discounted_returns"]


def discounted_returns(
    rewards,
    beta: float,
    *,
    terminated=None,
    truncated=None,
    bootstrap=None,
) -> np.ndarray:
    """Discounted future rewards ``Q_i^beta`` (paper eq. 7) along the last axis.

    Parameters
    ----------
    rewards : array_like, shape (..., n)
        ``r(x_i, u_i)`` for one sequence ``(n,)`` or a batch of trials ``(B, n)``.
    beta : float in [0, 1)
        Discount factor.
    terminated, truncated : array_like of bool, shape like ``rewards``, optional
        Episode boundaries for episodic data. ``terminated[i]`` marks step i as the last step
        of an episode that *ended* (an absorbing state: the future reward is truly zero).
        ``truncated[i]`` marks step i as the last one *recorded* (time limit, end of the data):
        the episode went on but the sum stops here, so Q is biased low by
        ``beta^(k+1) V(x_{i+1})`` at k steps before the cut. Both stop the sum at that step.
        Without boundaries the whole last axis is one sequence that is truncated at its end,
        as in the paper (eq. 7 sums to n).
    bootstrap : array_like, shape like ``rewards``, optional
        A value estimate ``V(x_{i+1})`` added as ``beta * bootstrap[i]`` at truncated steps
        only (never at terminated ones), which removes the truncation bias when V is right.
        With no boundaries given, the last step of each sequence counts as truncated.

    Returns
    -------
    Q : ndarray, shape like ``rewards``
        A new array; the inputs are not modified.

    Notes
    -----
    Weights: Q_i^beta multiplies ln pi(u_i | x_i) in the weighted log-likelihood (eq. 6).
    Without boundaries this is a linear filter run backwards (``scipy.signal.lfilter``);
    with boundaries the same filter runs on every segment at once (below 32 sequences) or one
    vectorised backward sweep over time does (from 32 on), O(n) for the whole batch; both give
    the plain recursion's numbers to the last bit.
    """
    check_beta(beta)
    r = as_real("rewards", rewards)  # complex rewards are refused, not cut to their real part
    if r.ndim == 0:
        raise ShapeError("rewards must have at least one axis (time); got a scalar.")
    check_finite("rewards", r)
    stop_t = _as_mask("terminated", terminated, r.shape)
    stop_c = _as_mask("truncated", truncated, r.shape)
    boot = None
    if bootstrap is not None:
        boot = as_real("bootstrap", bootstrap)
        if boot.shape != r.shape:
            raise ShapeError(f"bootstrap must have the shape of rewards {r.shape}; got {boot.shape}.")
        check_finite("bootstrap", boot)

    if stop_t is None and stop_c is None:
        from scipy.signal import lfilter  # imported here: scipy.signal costs ~0.7 s to import

        q = lfilter([1.0], [1.0, -beta], r[..., ::-1], axis=-1)[..., ::-1]
        if boot is not None:
            n = r.shape[-1]
            q = q + beta * boot[..., -1:] * beta ** np.arange(n - 1, -1, -1)
        return np.ascontiguousarray(q)

    n = r.shape[-1]
    if stop_t is None:
        stop_t = np.zeros(r.shape, dtype=bool)
    if stop_c is None:
        stop_c = np.zeros(r.shape, dtype=bool)
    both = stop_t & stop_c
    if both.any():
        i = np.unravel_index(np.flatnonzero(both.ravel())[0], r.shape)
        raise ShapeError(
            f"terminated and truncated are both true at index {tuple(int(k) for k in i)}; "
            "a step either ends the episode or cuts the record, not both."
        )
    stop_c = stop_c.copy()
    stop_c[..., -1] |= ~stop_t[..., -1]  # the record always ends at n
    stop, tail = stop_t | stop_c, (None if boot is None else np.where(stop_c, boot, 0.0))
    rows = r.size // n
    if rows < _SWEEP_ROWS:
        return _segment_sweep(r, beta, stop, tail)
    cont = ~stop
    q = np.empty_like(r)
    nxt = np.zeros(r.shape[:-1])
    for t in range(n - 1, -1, -1):
        nxt = r[..., t] + beta * (np.where(cont[..., t], nxt, 0.0 if tail is None else tail[..., t]))
        q[..., t] = nxt
    return q


#: Below this many sequences the segments are filtered at once (:func:`_segment_sweep`), else
#: the loop over time steps runs (measured, load ~1: 0.07 against 0.42 ms by the former
#: steps-to-end sweep for one sequence of 3200 in ~33 segments; the loop over time 1.3-1.4 ms
#: against 3.8-7.3 ms for 1000 sequences of 200, 6.9 against 2.3 ms for 32 of 3200).
_SWEEP_ROWS = 32


def _segment_sweep(r, beta, stop, tail):
    """``Q_t = r_t + beta Q_{t+1}`` within segments that end at ``stop`` (where the next term
    is ``tail``, or 0), along the last axis, whose last entry must be a stop.

    Each segment, read backwards from its stop, is one row of a padded array filtered by one
    ``scipy.signal.lfilter`` call (the no-boundary path's filter, which takes the operations of
    the plain backward recursion, the loop above, so the result is the same to the last bit;
    ``tail`` enters as the filter's initial state ``beta * tail``). A row's padding comes after
    its segment and cannot reach it. When one long segment among many short ones would pad to
    more than 4n entries, the segments are filtered by classes of length within a factor 4.
    """
    from scipy.signal import lfilter

    shape = r.shape
    flat = r.reshape(-1)
    ends = np.flatnonzero(stop.reshape(-1))  # each segment's last entry, in order
    lengths = np.diff(ends, prepend=-1)
    z = beta * tail.reshape(-1)[ends] if tail is not None else np.zeros(ends.size)
    if lengths.size * lengths.max() <= 4 * flat.size:
        groups = (slice(None),)
    else:
        cls = np.frexp(lengths - 1)[1] // 2  # lengths (2^(2c-1), 2^(2c+1)] share class c
        groups = [np.flatnonzero(cls == c) for c in np.unique(cls)]
    q = np.empty_like(flat)
    for g in groups:
        e, ln = ends[g], lengths[g]
        k = np.arange(ln.max())
        idx = e[:, None] - k  # (segments, longest): entries from the stop backwards
        valid = k < ln[:, None]
        out, _ = lfilter([1.0], [1.0, -beta], flat.take(idx, mode="wrap"), axis=1, zi=z[g, None])
        q[idx[valid]] = out[valid]
    return q.reshape(shape)


def _as_mask(name, mask, shape):
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.shape != shape:
        raise ShapeError(f"{name} must have the shape of rewards {shape}; got {m.shape}.")
    if m.dtype != bool:
        if not np.isin(m, (0, 1)).all():
            raise ShapeError(f"{name} must be boolean (0/1); got values other than 0 and 1.")
        m = m.astype(bool)
    return m
