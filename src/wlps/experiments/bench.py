"""Throughput benchmarks: wall time, env steps/s (fits included), peak RSS, and ratios against
baselines run in the same process on the same protocol.

Baselines:
- ``numpy``: the same Algorithm 1 vectorised across trials in plain numpy
  (``LQGTask.rollout`` -> ``discounted_returns`` -> batched column-scaled normal equations);
- ``generic``: the per-trial ask/tell loop (``WLPS`` + ``LQGSampler`` + ``weighted_mle``), the
  path any Gymnasium environment takes.
"""

from __future__ import annotations

import math
import resource
import time

import numpy as np

from ..envs.lqg import LQGSampler, LQGTask
from ..returns import discounted_returns
from ..search.batched import ChainSpec, run_lqg_chains, trial_noise, trial_rng

__all__ = ["run_core_benchmark", "numpy_wlps_batch", "peak_rss_mb"]


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, in MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def numpy_wlps_batch(task: LQGTask, start, trials, n_iter, n, beta, seed, variance=0.5):
    """Plain-numpy Algorithm 1 (order 1) over a batch of trials; returns final params (B, 2)."""
    B = len(trials)
    coef = np.tile(np.asarray(start, dtype=float), (B, 1))
    z_all = np.stack([trial_noise(seed, i, n_iter, n) for i in trials])
    x = None
    for t in range(n_iter):
        X, U, R, xn, _, _ = task.rollout(coef, z_all[:, t], x if task.carry_over else None,
                                         sigma_u=math.sqrt(variance))
        x = xn
        Q = discounted_returns(R, beta)
        Phi = np.stack([np.ones_like(X), X], axis=-1)  # (B, n, 2)
        G = np.einsum("bn,bni,bnj->bij", Q, Phi, Phi)
        b = np.einsum("bn,bni,bn->bi", Q, Phi, U)
        d = np.sqrt(np.einsum("bii->bi", G))
        sol = np.linalg.solve(G / (d[:, :, None] * d[:, None, :]), (b / d)[..., None])[..., 0]
        coef = sol / d
    return coef


def _time(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def run_core_benchmark(trials=1000, iterations=200, samples=200, baseline_trials=100,
                       generic_trials=2, out=print) -> dict:
    """Benchmark Algorithm 1 at ``trials x iterations x samples`` and print a table."""
    task = LQGTask(reward_offset=10.0)
    spec = [ChainSpec(start=(0.0, -0.5), orders=(1,))]
    # compile outside the timing
    run_lqg_chains(task, spec, trials=2, n_iter=2, n_samples=samples)
    rows = []

    rec, dt = _time(lambda: run_lqg_chains(task, spec, trials=trials, n_iter=iterations,
                                           n_samples=samples))
    steps = trials * iterations * samples
    rows.append(("fused (numba, 2 threads)", trials, dt, steps / dt, peak_rss_mb()))

    bt = min(baseline_trials, trials)
    _, dtn = _time(lambda: numpy_wlps_batch(task, (0.0, -0.5), range(bt), iterations, samples, 0.99, 0))
    rows.append(("numpy, vectorised over trials", bt, dtn, bt * iterations * samples / dtn, peak_rss_mb()))

    from ..features import Polynomial
    from ..policies import LinearGaussianPolicy
    from ..search.wlps import WLPS

    model = LinearGaussianPolicy(Polynomial(1))

    def generic():
        for i in range(generic_trials):
            s = WLPS(model, model.initial_params([0.0, -0.5]), beta=0.99, max_iter=iterations)
            s.run(LQGSampler(task, model, samples, trial_rng(0, i)))

    _, dtg = _time(generic)
    rows.append(("generic ask/tell loop, per trial", generic_trials, dtg,
                 generic_trials * iterations * samples / dtg, peak_rss_mb()))

    base = rows[0][3]
    out(f"Algorithm 1 on the paper's LQG: {iterations} iterations x {samples} samples per trial "
        f"(fits included)")
    out(f"{'path':34s} {'trials':>7s} {'wall s':>8s} {'M steps/s':>10s} {'x slower':>9s} {'peak RSS MiB':>13s}")
    for name, tr, w, sps, rss in rows:
        out(f"{name:34s} {tr:7d} {w:8.2f} {sps / 1e6:10.2f} {base / sps:9.1f} {rss:13.0f}")
    return {"rows": [dict(zip(("path", "trials", "wall_s", "steps_per_s", "peak_rss_mb"), r)) for r in rows],
            "status_counts": np.bincount(rec.status.ravel(), minlength=4).tolist()}
