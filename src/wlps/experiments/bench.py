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

__all__ = ["run_core_benchmark", "run_figure1_benchmark", "numpy_chains_batch", "numpy_wlps_batch",
           "peak_rss_mb"]


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, in MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def numpy_chains_batch(task: LQGTask, start, orders, criterion, trials, n_iter, n, beta, seed,
                       variance=0.5):
    """Plain-numpy Algorithm 1 (one order) or 2 (several) over a batch of trials.

    The same work as the fused kernel, vectorised across trials with numpy: rollout, Q by
    ``discounted_returns``, nested Hankel Gram matrices from weighted moments, batched solves
    of the column-scaled systems, and the criterion. Returns the final coefficients (B, K+1).
    """
    from ..selection.criteria import criterion_from_llf

    orders = tuple(orders)
    K = max(orders)
    B = len(trials)
    coef = np.zeros((B, K + 1))
    coef[:, : len(start)] = start
    z_all = np.stack([trial_noise(seed, i, n_iter, n) for i in trials])
    x = None
    log2pi_s2 = math.log(2 * math.pi * variance)
    for t in range(n_iter):
        X, U, R, xn, _, _ = task.rollout(coef, z_all[:, t], x if task.carry_over else None,
                                         sigma_u=math.sqrt(variance))
        x = xn
        Q = discounted_returns(R, beta)
        P = X[:, :, None] ** np.arange(2 * K + 1)  # (B, n, 2K+1)
        M = np.einsum("bn,bnp->bp", Q, P)
        bvec = np.einsum("bn,bnp,bn->bp", Q, P[:, :, : K + 1], U)
        suu = np.einsum("bn,bn,bn->b", Q, U, U)
        idx = np.arange(K + 1)
        G = M[:, idx[:, None] + idx[None, :]]
        best, best_score = np.zeros_like(coef), np.full(B, -np.inf)
        for k in orders:
            Gk, bk = G[:, : k + 1, : k + 1], bvec[:, : k + 1]
            d = np.sqrt(np.einsum("bii->bi", Gk))
            th = np.linalg.solve(Gk / (d[:, :, None] * d[:, None, :]), (bk / d)[..., None])[..., 0] / d
            llf = -0.5 * (M[:, 0] * log2pi_s2 + (suu - np.einsum("bi,bi->b", th, bk)) / variance)
            name = "wll" if criterion in ("fixed", "wll") else "ic"
            score = criterion_from_llf(name, llf, k + 1, n, M[:, 0],
                                       "raw" if criterion in ("ic-raw", "fixed", "wll") else "normalized")
            better = score > best_score
            best_score = np.where(better, score, best_score)
            best[better] = 0.0
            best[better, : k + 1] = th[better]
        coef = best
    return coef


def numpy_wlps_batch(task: LQGTask, start, trials, n_iter, n, beta, seed, variance=0.5):
    """Plain-numpy Algorithm 1 with the order-1 model; final params (B, 2)."""
    return numpy_chains_batch(task, start, (1,), "fixed", trials, n_iter, n, beta, seed, variance)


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


def run_figure1_benchmark(baseline_trials=50, out=print) -> dict:
    """Benchmark the full default ``wlps figure1`` work (both arms) against plain numpy."""
    from .figure1 import Figure1Config, _chains, run_figure1

    cfg = Figure1Config()
    run_figure1(Figure1Config(trials=2, iterations=2))  # compile outside the timing
    data, dt = _time(lambda: run_figure1(cfg))
    steps = data["timings"]["env_steps"]
    rss = peak_rss_mb()
    bt = baseline_trials

    def baseline():
        for ch in _chains(cfg):
            numpy_chains_batch(cfg.task, cfg.start, ch.orders, ch.criterion, range(bt),
                               cfg.iterations, cfg.samples, cfg.beta, cfg.seed)

    _, dtn = _time(baseline)
    nsteps = bt * cfg.iterations * cfg.samples * len(_chains(cfg))
    rows = [("fused kernel, both arms", cfg.trials, dt, steps / dt, rss),
            ("numpy, vectorised over trials", bt, dtn, nsteps / dtn, peak_rss_mb())]
    out(f"wlps figure1 at its defaults: {cfg.trials} trials x {cfg.iterations} iterations x "
        f"{cfg.samples} samples, orders {cfg.orders}, both arms (fits of every candidate included)")
    out(f"{'path':34s} {'trials':>7s} {'wall s':>8s} {'M steps/s':>10s} {'x slower':>9s} {'peak RSS MiB':>13s}")
    for name, tr, w, sps, r in rows:
        out(f"{name:34s} {tr:7d} {w:8.2f} {sps / 1e6:10.2f} {rows[0][3] / sps:9.1f} {r:13.0f}")
    out(f"numpy at full scale would take ~{dtn * cfg.trials / bt:.0f} s")
    return {"rows": [dict(zip(("path", "trials", "wall_s", "steps_per_s", "peak_rss_mb"), r)) for r in rows]}
