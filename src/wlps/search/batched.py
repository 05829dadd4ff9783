"""Many independent WLPS chains on the paper's LQG at once (the figure-scale main path).

A *trial* is one independent replication with its own random stream, spawned from one root
``SeedSequence``: trial ``i`` uses ``SeedSequence(seed, spawn_key=(i,))``, so its result
depends only on (config, i, seed), never on the batch size, chunking or thread count.
A trial may run several *chains* on the same noise (common random numbers): e.g. the IC-driven
and the WLL-driven arms of Algorithm 2, or one chain per candidate order.
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .._validation import Interval, OneOf, ParameterError, check, check_beta
from ..envs.lqg import LQGTask
from . import _fused

__all__ = ["ChainSpec", "ChainRecords", "run_lqg_chains", "trial_rng", "CRITERIA"]

CRITERIA = {
    "fixed": _fused.CRIT_FIXED,
    "ic-raw": _fused.CRIT_IC_RAW,
    "ic": _fused.CRIT_IC_NORM,
    "wll": _fused.CRIT_WLL,
}


NEGATIVE_WEIGHTS = {"stop": _fused.NEG_STOP, "allow": _fused.NEG_ALLOW, "solve": _fused.NEG_SOLVE}

#: Trials per kernel call, run as one group of interleaved lanes: their noise (2 x 200 x 401
#: doubles at the defaults, 1.3 MiB) stays in cache from draw to use. Results do not depend on it.
_BLOCK = _fused.LANE_TRIALS


def trial_rng(seed: int, index: int) -> np.random.Generator:
    """The random stream of trial ``index``: child ``index`` of ``SeedSequence(seed)``."""
    return np.random.Generator(np.random.SFC64(np.random.SeedSequence(seed, spawn_key=(index,))))


def trial_noise(seed: int, index: int, n_iter: int, n: int, out: np.ndarray | None = None):
    """All the standard normals trial ``index`` consumes, shape (n_iter, 2n+1).

    Drawing them at once gives the same numbers as drawing one block per iteration.
    """
    if out is None:
        out = np.empty((n_iter, 2 * n + 1))
    trial_rng(seed, index).standard_normal(out=out.reshape(-1))
    return out


@dataclass(frozen=True)
class ChainSpec:
    """One chain of every trial: its start, its candidate orders and what drives it.

    Parameters
    ----------
    start : sequence of float
        Initial coefficients ``(theta_0, theta_1, ...)``; padded with zeros.
    orders : sequence of int
        Candidate polynomial orders. One order = Algorithm 1; several = Algorithm 2 on the
        shared sample, driven by ``criterion``.
    criterion : {"fixed", "ic", "ic-raw", "wll"}
        "ic" is eq. 12 with normalised weights ``n Q / sum Q``; "ic-raw" is eq. 12 literally.
    """

    start: tuple
    orders: tuple
    criterion: str = "fixed"

    def __post_init__(self):
        check("criterion", self.criterion, OneOf(tuple(CRITERIA)))
        if len(self.orders) == 0:
            raise ParameterError("orders must hold at least one polynomial order; got none.")
        for k in self.orders:
            check("orders", k, Interval(0, 20, integer=True))
        if self.criterion == "fixed" and len(self.orders) != 1:
            raise ParameterError(
                f"criterion 'fixed' runs one model, but orders has {len(self.orders)}; pass one order "
                "or a selection criterion such as 'ic'."
            )


@dataclass(frozen=True)
class ChainRecords:
    """Per-iteration records of every chain of every trial (all arrays lead with trials).

    theta : (T, C, I+1, K+1)   parameters before each iteration and after the last
    chosen : (T, C, I)          order that drove the next sample (-1 after a stop)
    wll : (T, C, I, K+1)        raw weighted log-likelihood of each candidate order (0 if not one)
    qsum, rmean, qmin : (T, C, I)  sum of Q, mean reward and min Q of each sample (0 after a stop)
    nreset : (T, C, I)          restarts at the reset bound
    nfail : (T, C, I)           candidates without a maximiser on that sample (not selectable)
    status : (T, C)             0 ok, 1 diverged, 2 negative weights, 3 ill-conditioned
    stop_iter : (T, C)          iteration of the stop (n_iter if none)
    """

    theta: np.ndarray
    chosen: np.ndarray
    wll: np.ndarray
    qsum: np.ndarray
    rmean: np.ndarray
    qmin: np.ndarray
    nreset: np.ndarray
    nfail: np.ndarray
    status: np.ndarray
    stop_iter: np.ndarray
    n_samples: int
    trial_indices: np.ndarray = field(repr=False)

    @classmethod
    def concatenate(cls, parts):
        """Join records of consecutive trial ranges (every array field leads with trials)."""
        import dataclasses

        parts = list(parts)
        merged = {f.name: np.concatenate([getattr(p, f.name) for p in parts])
                  for f in dataclasses.fields(cls) if f.name != "n_samples"}
        return cls(n_samples=parts[0].n_samples, **merged)


def run_lqg_chains(
    task: LQGTask,
    chains: list[ChainSpec],
    *,
    trials: int | range,
    n_iter: int = 200,
    n_samples: int = 200,
    beta: float = 0.99,
    variance: float = 0.5,
    seed: int = 0,
    negative_weights: str = "allow",
    chunk_size: int = 256,
    n_threads: int | None = None,
    progress=None,
) -> ChainRecords:
    """Run Algorithm 1/2 chains for many trials with the fused kernel.

    Parameters
    ----------
    trials : int or range
        Number of trials (indices ``0..trials-1``) or the explicit index range to run (for
        chunked/distributed runs: the same index gives the same result anywhere).
    negative_weights : {"allow", "solve", "stop"}
        What a sample with some ``Q_i < 0`` does (the paper assumes r > 0, so it never says).
        "allow" solves eq. 7 while its weighted log-likelihood stays strictly concave (the
        weighted Gram is positive definite: the root is its maximum) and otherwise leaves that
        candidate out (a chain with no candidate left stops with status 2); "solve" takes the
        root of eq. 7 whenever it exists, even where it is a saddle of the weighted likelihood;
        "stop" stops the chain at the first negative weight. ``qmin`` records every sample's
        smallest weight either way.
    chunk_size : int
        Trials between two ``progress`` calls.
    n_threads : int or None
        Worker threads (default: up to 2). Each draws its trials' noise and runs the kernel on
        them; the result does not depend on it.
    progress : callable(n_done) or None
        Called after each chunk with the number of trials it finished.
    """
    idx = range(trials) if isinstance(trials, int) else trials
    if len(idx) < 1:
        raise ParameterError(f"trials must hold at least one trial; got {trials!r}.")
    check("n_iter", n_iter, Interval(1, None, integer=True))
    check("n_samples", n_samples, Interval(1, None, integer=True))
    check_beta(beta)
    check("variance", variance, Interval(0.0, None, closed="neither"))
    check("chunk_size", chunk_size, Interval(1, None, integer=True))
    check("negative_weights", negative_weights, OneOf(tuple(NEGATIVE_WEIGHTS)))
    if not chains:
        raise ParameterError("chains must hold at least one ChainSpec; got none.")
    K = max(max(c.orders) for c in chains)
    need = max(K + 1, 2)
    if n_samples < need:
        raise ParameterError(
            f"n_samples must be at least the number of parameters of the largest model ({need}); "
            f"got {n_samples}."
        )
    C = len(chains)
    theta0 = np.zeros((C, K + 1))
    cand = np.zeros((C, K + 1), dtype=np.bool_)
    crit = np.zeros(C, dtype=np.int64)
    for ci, ch in enumerate(chains):
        s = np.asarray(ch.start, dtype=float)
        if s.size > max(ch.orders) + 1:
            raise ParameterError(
                f"start of chain {ci} has {s.size} coefficients; its largest order {max(ch.orders)} "
                f"takes at most {max(ch.orders) + 1}."
            )
        theta0[ci, : s.size] = s
        cand[ci, list(ch.orders)] = True
        crit[ci] = CRITERIA[ch.criterion]
        if not np.all(np.isfinite(s)):
            raise ParameterError(f"start of chain {ci} must be finite; got {tuple(s)}.")

    workers = max(1, n_threads or min(2, os.cpu_count() or 1))
    indices = np.asarray(idx, dtype=np.int64)
    rec = _alloc(len(indices), C, n_iter, K, n_samples, indices)
    args = (theta0, cand, crit, n_samples, float(beta), float(task.reward_offset),
            math.sqrt(variance), float(task.sigma_w), float(task.initial_mean),
            float(task.initial_sd), bool(task.carry_over),
            float(task.reset_bound) if task.reset_bound is not None else -1.0,
            float(task.action_bound) if task.action_bound is not None else -1.0,
            float(task.divergence_bound), NEGATIVE_WEIGHTS[negative_weights])
    out_fields = ("theta", "chosen", "wll", "qsum", "rmean", "qmin", "nreset", "nfail", "status",
                  "stop_iter")
    local = threading.local()

    def run_block(lo: int, hi: int) -> None:
        # Each worker thread owns one small noise buffer, refilled per block: the noise of a
        # block stays in cache between its draw and its use, and no memory is page-faulted in
        # per chunk (a (256, 200, 401) buffer was 160 MiB).
        z = getattr(local, "z", None)
        if z is None:
            z = local.z = np.empty((_BLOCK, n_iter, 2 * n_samples + 1))
        zb = z[: hi - lo]
        for j in range(lo, hi):  # = trial_noise(seed, indices[j], ...), 2.7x faster
            _fused.draw_normals(trial_rng(seed, int(indices[j])), zb[j - lo].reshape(-1))
        _fused.run_chunk(zb, *args, *(getattr(rec, f)[lo:hi] for f in out_fields))

    # Python threads, not numba's prange: the kernel releases the GIL (nogil), so each thread
    # draws and runs its own blocks, and numba's global thread count is never touched.
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for lo in range(0, len(indices), chunk_size):
            hi = min(lo + chunk_size, len(indices))
            futures = [pool.submit(run_block, b, min(b + _BLOCK, hi)) for b in range(lo, hi, _BLOCK)]
            try:
                for f in futures:
                    f.result()
            except BaseException:  # an error or Ctrl-C: do not run the rest of the chunk
                for f in futures:
                    f.cancel()
                raise
            if progress is not None:
                progress(hi - lo)
    return rec


def _alloc(T, C, I, K, n, indices) -> ChainRecords:
    return ChainRecords(
        theta=np.zeros((T, C, I + 1, K + 1)),
        chosen=np.full((T, C, I), -1, dtype=np.int64),
        wll=np.zeros((T, C, I, K + 1)),
        qsum=np.zeros((T, C, I)),
        rmean=np.zeros((T, C, I)),
        qmin=np.zeros((T, C, I)),
        nreset=np.zeros((T, C, I), dtype=np.int64),
        nfail=np.zeros((T, C, I), dtype=np.int64),
        status=np.zeros((T, C), dtype=np.int64),
        stop_iter=np.full((T, C), I, dtype=np.int64),
        n_samples=n,
        trial_indices=indices,
    )
