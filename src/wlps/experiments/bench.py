"""Throughput benchmarks: wall time, env steps/s (fits included), peak RSS, and ratios against
baselines run in the same process on the same protocol.

Baselines:
- ``numpy``: the same Algorithm 1/2 vectorised across trials in plain numpy, on the library's
  array primitives (``LQGTask.rollout`` -> ``discounted_returns`` -> ``poly_features`` ->
  ``nested_weighted_solve`` -> ``criterion_from_llf``);
- ``generic``: the per-trial ask/tell loop (``WLPS`` + ``LQGSampler`` + ``weighted_mle``), the
  path any Gymnasium environment takes.
"""

from __future__ import annotations

import json
import math
import resource
import statistics
import subprocess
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

    The same work as the fused kernel, vectorised across trials with the library's own array
    primitives, so each piece of math is written once: the rollout ``LQGTask.rollout``, Q by
    ``discounted_returns`` (eq. 7's weights), the basis by ``poly_features``, every candidate's
    weighted fit (eq. 7) by one ``nested_weighted_solve``, its weighted log-likelihood by
    ``gaussian_log_prob`` and the criterion (eq. 12) by ``criterion_from_llf``. A candidate
    without a fit on a sample is not selectable, as in the kernel. Returns the final
    coefficients (B, K+1).
    """
    from ..features.maps import poly_features
    from ..linalg import nested_weighted_solve
    from ..policies.linear_gaussian import gaussian_log_prob
    from ..selection.criteria import criterion_from_llf

    orders = tuple(orders)
    K = max(orders)
    B = len(trials)
    coef = np.zeros((B, K + 1))
    coef[:, : len(start)] = start
    z_all = np.stack([trial_noise(seed, i, n_iter, n) for i in trials])
    name = "wll" if criterion in ("fixed", "wll") else "ic"
    weights = "normalized" if criterion == "ic" else "raw"
    x = None
    for t in range(n_iter):
        X, U, R, xn, _, _ = task.rollout(coef, z_all[:, t], x if task.carry_over else None,
                                         sigma_u=math.sqrt(variance))
        x = xn
        Q = discounted_returns(R, beta)
        Phi = poly_features(X, K)  # (B, n, K+1); order k uses the first k+1 columns
        fits = nested_weighted_solve(Phi, U, Q, [k + 1 for k in orders])
        best, best_score = np.zeros_like(coef), np.full(B, -np.inf)
        for k, (th, ok, _) in zip(orders, fits):
            th = np.where(ok[:, None], th, 0.0)
            E = U - np.einsum("bnf,bf->bn", Phi[..., : k + 1], th)
            llf = np.sum(Q * gaussian_log_prob(E[..., None], variance), axis=-1)
            score = criterion_from_llf(name, np.where(ok, llf, 0.0), k + 1, n, Q.sum(axis=-1), weights)
            score = np.where(ok, score, -np.inf)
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


#: Import-time attribution groups (top-level package -> group) for the fixed-cost breakdown.
IMPORT_GROUPS = {
    "numba": ("numba", "llvmlite"),
    "matplotlib": ("matplotlib", "PIL", "mpl_toolkits", "pyparsing", "kiwisolver", "cycler",
                   "fontTools", "dateutil", "contourpy"),
    "scipy": ("scipy",),
    "numpy": ("numpy",),
    "gymnasium": ("gymnasium", "cloudpickle", "farama_notifications"),
    "wlps": ("wlps",),
}

# run in a fresh interpreter: the import of the figure1 code, then its first (tiny) kernel call,
# which loads the kernel's cached machine code
_FIRST_CALL = """
import json, time
t0 = time.perf_counter()
from wlps.experiments.figure1 import Figure1Config, figure1_trials
t1 = time.perf_counter()
figure1_trials(Figure1Config(trials=2, iterations=2), range(2))
print(json.dumps({"import_s": t1 - t0, "first_call_s": time.perf_counter() - t1}))
"""

#: The phases ``wlps figure1`` times itself (``phases_s`` of its manifest.json), in order.
PHASES = ("imports", "trials", "summary", "json", "plots")


def _fresh(argv_of, repeats):
    """Wall and CPU times of ``repeats`` fresh processes, the i-th running ``argv_of(i)``, and
    the last one's completed process. A process that fails raises ``RuntimeError`` with its
    last line of stderr (the benchmark measures working runs only)."""
    walls, cpus = [], []
    for i in range(repeats):
        argv = argv_of(i)
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        done = subprocess.run(argv, capture_output=True, text=True)
        walls.append(time.perf_counter() - t)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or ["no output"])[-1]
            raise RuntimeError(f"the benchmarked command {' '.join(argv[1:])} exited with {done.returncode}: {last}")
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return walls, cpus, done


def import_breakdown(stderr: str) -> dict:
    """Self import time (s) per group of ``IMPORT_GROUPS`` from ``python -X importtime`` output."""
    group_of = {pkg: g for g, pkgs in IMPORT_GROUPS.items() for pkg in pkgs}
    out = dict.fromkeys((*IMPORT_GROUPS, "other"), 0.0)
    for line in stderr.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        self_us, _, name = line[len("import time:"):].split("|")
        out[group_of.get(name.strip().split(".")[0], "other")] += int(self_us) / 1e6
    return out


def figure1_process_costs(repeats: int = 5, trials: int | None = None, iterations: int | None = None) -> dict:
    """Where the time of a whole ``wlps figure1`` process goes (medians of fresh runs, each
    into its own folder).

    - ``whole_s``: the command (``python -m wlps figure1``, as the console script runs it),
      interpreter start to exit; ``phases_s``: the phases the command times itself (imports of
      its code, the trials, summary, figure1.json, waiting for the plots), and ``startup_s``
      the rest of the wall time (interpreter start, ``import wlps.cli``, parsing, exit);
    - ``fixed_s``: the same command at 2 trials x 2 iterations: every cost that does not scale
      with the work; ``whole - fixed`` is the kernel's share;
    - ``imports_s``: self import time per package group of the fixed run (``-X importtime``);
    - ``figure1_import_s`` / ``first_call_s``: importing the figure-1 code, then its first
      kernel call (the cached machine code is loaded there), in a fresh interpreter: the
      kernel load of the split.
    """
    import os
    import sys
    import tempfile

    from ..store import read_json

    cli = [sys.executable, "-m", "wlps", "figure1"]
    scale = [*([] if trials is None else ["--trials", str(trials)]),
             *([] if iterations is None else ["--iterations", str(iterations)])]
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="wlps-bench-") as tmp:
        walls, cpus, _ = _fresh(lambda i: [*cli, *scale, "--out", f"{tmp}/whole-{i}"], repeats)
        phases = [read_json(f"{tmp}/whole-{i}/manifest.json")["phases_s"] for i in range(repeats)]
        tiny = ["--trials", "2", "--iterations", "2"]
        fixed, fixed_cpu, _ = _fresh(lambda i: [*cli, *tiny, "--out", f"{tmp}/tiny-{i}"], repeats)
        _, _, traced = _fresh(lambda i: [sys.executable, "-X", "importtime", *cli[1:], *tiny, "--out",
                                         f"{tmp}/traced"], 1)
        _, _, first = _fresh(lambda i: [sys.executable, "-c", _FIRST_CALL], 1)
    med = statistics.median
    by_phase = {k: med(p[k] for p in phases) for k in PHASES}
    startup = med(w - sum(p[k] for k in PHASES if k != "imports") - p["imports"] for w, p in zip(walls, phases))
    return {"repeats": repeats, "load_average_before": load,
            "whole_s": med(walls), "whole_cpu_s": med(cpus), "whole_runs_s": walls,
            "phases_s": by_phase, "startup_s": startup,
            "fixed_s": med(fixed), "fixed_cpu_s": med(fixed_cpu), "kernel_share_s": med(walls) - med(fixed),
            "imports_s": import_breakdown(traced.stderr),
            **{k: v for k, v in json.loads(first.stdout.strip().splitlines()[-1]).items()},
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0}


def _noise_only(cfg, workers: int) -> float:
    """Wall time to draw every trial's noise on ``workers`` threads (the kernel's floor)."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from ..search._fused import draw_normals

    local = threading.local()

    def draw(i):  # as the kernel's driver draws them
        z = getattr(local, "z", None)
        if z is None:
            z = local.z = np.empty(cfg.iterations * (2 * cfg.samples + 1))
        draw_normals(trial_rng(cfg.seed, i), z)

    t = time.perf_counter()
    with ThreadPoolExecutor(max_workers=workers) as pool:
        list(pool.map(draw, range(cfg.trials)))
    return time.perf_counter() - t


def run_figure1_benchmark(baseline_trials=50, repeats=5, trials=None, iterations=None, out=print) -> dict:
    """Benchmark ``wlps figure1`` (at its defaults, or at ``trials`` x ``iterations``): the whole
    process split into its phases, then the kernel against plain numpy doing the same work on
    ``baseline_trials`` trials in this process (the ratio is of env steps per second)."""
    import dataclasses
    import os
    import tempfile

    from .._validation import Interval, check
    from ..plotting import plot_figure1, plot_selection
    from ..store import write_json
    from .figure1 import Figure1Config, _chains, figure1_trials, summarize_figure1

    check("repeats", repeats, Interval(1, None, integer=True))
    check("baseline_trials", baseline_trials, Interval(1, None, integer=True))
    cfg = Figure1Config()
    cfg = dataclasses.replace(cfg, trials=cfg.trials if trials is None else trials,
                              iterations=cfg.iterations if iterations is None else iterations)  # checked there
    proc = figure1_process_costs(repeats, trials, iterations)

    figure1_trials(Figure1Config(trials=2, iterations=2), range(2))  # load the kernel first
    c0 = time.process_time()
    per_trial, dt = _time(lambda: figure1_trials(cfg, range(cfg.trials)))
    cpu = time.process_time() - c0
    noise = _noise_only(cfg, min(2, os.cpu_count() or 1))
    data, dts = _time(lambda: summarize_figure1(cfg, per_trial, dt))
    with tempfile.TemporaryDirectory(prefix="wlps-bench-") as tmp:
        _, dtp = _time(lambda: (plot_figure1(data, f"{tmp}/f.png"), plot_selection(data, f"{tmp}/s.png")))
        _, dtw = _time(lambda: write_json(f"{tmp}/figure1.json", data))
    steps = data["timings"]["env_steps"]
    rss = peak_rss_mb()
    bt = min(baseline_trials, cfg.trials)

    def baseline():
        for ch in _chains(cfg):
            numpy_chains_batch(cfg.task, cfg.start, ch.orders, ch.criterion, range(bt),
                               cfg.iterations, cfg.samples, cfg.beta, cfg.seed)

    _, dtn = _time(baseline)
    nsteps = bt * cfg.iterations * cfg.samples * len(_chains(cfg))
    rows = [("fused kernel, both arms", cfg.trials, dt, steps / dt, rss),
            ("numpy, vectorised over trials", bt, dtn, nsteps / dtn, peak_rss_mb())]
    ratio = rows[0][3] / rows[1][3]
    numpy_full = dtn * cfg.trials / bt
    ph = proc["phases_s"]
    load_s = min(proc["first_call_s"], ph["trials"])
    split = {"start-up (interpreter, import wlps.cli, parsing, exit)": proc["startup_s"],
             "imports of the figure-1 code": ph["imports"], "kernel load (first call, cached code)": load_s,
             "kernel (trials - kernel load)": ph["trials"] - load_s, "summary": ph["summary"],
             "writing figure1.json": ph["json"], "plotting (waiting for the plot helper)": ph["plots"]}
    out(f"wlps figure1: {cfg.trials} trials x {cfg.iterations} iterations x "
        f"{cfg.samples} samples, orders {cfg.orders}, both arms (fits of every candidate included)")
    out(f"whole process, median of {repeats} fresh runs (1-min load average before: "
        f"{proc['load_average_before']:.2f}; {os.cpu_count()} cores): {proc['whole_s']:.2f} s wall, "
        f"{proc['whole_cpu_s']:.2f} s cpu, peak RSS {proc['peak_rss_mb']:.0f} MiB; runs "
        + ", ".join(f"{w:.2f}" for w in proc["whole_runs_s"]) + " s")
    out("split of the wall time (medians of the phases the command times itself):")
    for name, v in split.items():
        out(f"  {name:56s} {v:6.2f} s")
    out(f"  {'fixed cost (the command at 2 x 2)':56s} {proc['fixed_s']:6.2f} s wall, "
        f"{proc['fixed_cpu_s']:.2f} s cpu")
    imp = proc["imports_s"]
    out("  imports of the fixed run (self time, -X importtime; matplotlib is imported by the plot "
        "helper process, in parallel): "
        + ", ".join(f"{k} {v:.2f}" for k, v in sorted(imp.items(), key=lambda kv: -kv[1]))
        + f" (total {sum(imp.values()):.2f} s)")
    out(f"in this process (warm): kernel {dt:.2f} s wall, {cpu:.2f} s cpu, of which drawing the "
        f"{cfg.trials * cfg.iterations * (2 * cfg.samples + 1):.2g} normals alone takes {noise:.2f} s "
        f"wall; summary {dts:.2f} s, two PNGs {dtp:.2f} s (with this process's matplotlib import), "
        f"figure1.json {dtw:.2f} s")
    out(f"{'path':34s} {'trials':>7s} {'wall s':>8s} {'M steps/s':>10s} {'x slower':>9s} {'peak RSS MiB':>13s}")
    for name, tr, w, sps, r in rows:
        out(f"{name:34s} {tr:7d} {w:8.2f} {sps / 1e6:10.2f} {rows[0][3] / sps:9.1f} {r:13.0f}")
    out(f"ratio: the whole wlps figure1 process takes {proc['whole_s']:.2f} s against ~{numpy_full:.1f} s for "
        f"the numpy reference's kernel alone at {cfg.trials} trials ({numpy_full / proc['whole_s']:.1f}x); "
        f"kernel against kernel {ratio:.1f}x")
    return {"process": proc, "split_s": split, "numpy_full_scale_s": numpy_full,
            "whole_vs_numpy": numpy_full / proc["whole_s"], "kernel_vs_numpy": ratio,
            "in_process": {"kernel_s": dt, "kernel_cpu_s": cpu, "noise_s": noise, "summary_s": dts,
                           "plots_s": dtp, "json_s": dtw},
            "rows": [dict(zip(("path", "trials", "wall_s", "steps_per_s", "peak_rss_mb"), r)) for r in rows]}
