"""What each policy-search method learns on the paper's LQG for the same 40 000 samples.

Every method gets 200 iterations x 200 samples on the paper's task (``LQGTask()``: reward
offset c = 10, the chain carried over, x_1 ~ N(0, 1)), the order-1 model
``u ~ N(theta_0 + theta_1 x, 0.5)`` and the start ``(0, -0.5)``. Trial ``i`` draws its
environment noise from ``trial_rng(seed, i)`` (the same numbers for every method: common
random numbers) and its exploration, if any, from that stream's first spawned child.
Episodic methods cut each iteration's 200 samples into 10 episodes of 20 steps of the same
chain (the optimum of a 20-step episode is theta_1 = -0.602, not -0.615).

"Within 1 %": the mean-policy cost (:func:`wlps.envs.lqg_truth.mean_policy_cost`) of the final
estimate is within 1 % of that of the discounted Riccati optimum (beta = 0.99).

Methods run vectorised over trials: each one is written once as a batched method
(:mod:`wlps.search.baselines.protocol`); its per-trial :class:`~wlps.search.base.PolicySearch`
form is the same code with one trial. The methods are those of
:data:`wlps.search.baselines.registry.METHODS`. Hyper-parameters were chosen on
the tuning trials 10000-10099 (:func:`run_tuning`), never on the benchmark's trials 0-99.
"""

from __future__ import annotations

import importlib.util
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._validation import Interval, ParameterError, check
from ..envs import lqg_truth
from ..envs.lqg import LQGTask
from ..features import Polynomial
from ..policies import LinearGaussianPolicy
from ..rollout import LQGEpisodeSampler, LQGSampler, lqg_episodes
from ..search.baselines.registry import METHODS, Settings
from ..search.batched import trial_noise, trial_rng
from ..search.proximal import RECOMMENDED

__all__ = ["MethodSpec", "default_methods", "run_batched", "run_learning_bench", "learning_table",
           "write_learning_outputs", "main_bench_learning", "run_tuning", "run_ablation",
           "frozen_step_statistics", "PROTOCOL", "TUNING_TRIALS", "TUNING_GRID", "ABLATION"]

#: The benchmark's protocol (recorded in learning.json).
PROTOCOL = {"n_iter": 200, "n_samples": 200, "start": (0.0, -0.5), "variance": 0.5, "beta": 0.99,
            "order": 1, "episode_length": 20, "seed": 0}
#: Trials used to choose hyper-parameters; the benchmark uses trials 0..seeds-1.
TUNING_TRIALS = range(10000, 10100)


@dataclass(frozen=True)
class MethodSpec:
    """A benchmarked method (an entry of :data:`wlps.search.baselines.registry.METHODS`) bound to
    the protocol's model, discount and episode length, and to its hyper-parameters.

    ``make(start (B, p), rngs, n_iter)`` builds its batched form (one exploration generator per
    trial), ``make_search(start (p,), rng, max_iter)`` its per-trial form and
    ``make_sampler(task, n, rng)`` the sampler that per-trial form runs on.
    """

    name: str
    description: str
    hyper: dict
    method: object = field(repr=False)
    model: object = field(repr=False)
    beta: float = 0.99
    episode_length: int = 20

    def _settings(self, n_iter):
        return Settings(self.beta, self.episode_length, n_iter, dict(self.hyper))

    def make(self, start, rngs, n_iter: int):
        return self.method.batched(self.model, start, rngs, self._settings(n_iter))

    def make_search(self, start, rng, max_iter: int):
        return self.method.per_trial(self.model, start, rng, self._settings(max_iter))

    def make_sampler(self, task, n: int, rng):
        if self.method.episodic:
            return LQGEpisodeSampler(task, self.model, n, self.episode_length, rng,
                                     action_noise=self.method.action_noise)
        return LQGSampler(task, self.model, n, rng)


def _exploration_rngs(seed, trials):
    return [trial_rng(seed, i).spawn(1)[0] for i in trials]


def default_methods(*, beta: float = 0.99, episode_length: int = 20, n: int = 200,
                    variance: float = 0.5, hyper: dict | None = None) -> dict:
    """The registered methods with their tuned hyper-parameters (override with ``hyper``).

    The hyper-parameters were chosen by :func:`run_tuning` on :data:`TUNING_TRIALS` (max share
    within 1 %, then min median |dtheta1|); docs/learning.md lists every setting tried. A method
    whose optional dependency is missing (CMA-ES without ``cma``) is left out.
    """
    M = n // episode_length
    model = LinearGaussianPolicy(Polynomial(order=PROTOCOL["order"]), variance=variance)
    out = {}
    for name, m in METHODS.items():
        if missing_dependency(name) is not None:
            continue
        h = {**m.tuned(M, episode_length), **(hyper or {}).get(name, {})}
        out[name] = MethodSpec(name, m.description.format(**h), h, m, model, beta, episode_length)
    return out


def missing_dependency(name: str) -> str | None:
    """The optional package that registered method ``name`` needs and that is not installed."""
    req = METHODS[name].requires
    return req if req is not None and importlib.util.find_spec(req) is None else None


def _benign_record(n: int):
    """A fixed, well-conditioned record that stands in for a stopped trial's data."""
    g = np.random.Generator(np.random.SFC64(12345))
    X = g.standard_normal(n)
    U = -0.5 * X + math.sqrt(0.5) * g.standard_normal(n)
    return X, U, 10.0 - X**2 - U**2


def run_batched(method, task: LQGTask, trials, *, seed: int = 0, n_iter: int = 200, n: int = 200,
                variance: float = 0.5) -> dict:
    """Drive a batched method for ``n_iter`` iterations on every trial at once.

    Returns ``{"path": (n_iter + 1, B, p) estimates after each iteration, "stopped": (B,) bool,
    "wall_s": float}``. A trial whose chain diverges (or whose data or parameters stop being
    finite) is frozen from then on and flagged in ``stopped``.
    """
    trials = list(trials)
    B = len(trials)
    t0 = time.perf_counter()
    Z = np.empty((B, n_iter, 2 * n + 1))
    for b, i in enumerate(trials):
        trial_noise(seed, i, n_iter, n, out=Z[b])
    bx, bu, br = _benign_record(n)
    alive = np.ones(B, dtype=bool)
    est = method.estimate()
    path = np.empty((n_iter + 1,) + est.shape)
    path[0] = est
    x = None
    sig = math.sqrt(variance) if method.action_noise else 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(n_iter):
            coef = method.propose()
            x0 = x if (task.carry_over and x is not None) else None
            X, U, R, xn, div = lqg_episodes(task, coef, Z[:, t], x0, sig)
            ok = ~div & np.isfinite(X).all(1) & np.isfinite(U).all(1) & np.isfinite(R).all(1)
            alive &= ok & np.all(np.isfinite(coef), axis=(1, 2))
            if not alive.all():
                X[~alive], U[~alive], R[~alive] = bx, bu, br
                xn = np.where(alive, xn, 0.0)
            alive &= method.update(X, U, R, alive)  # False where the update was undefined
            est = method.estimate()
            finite = np.all(np.isfinite(est), axis=1)
            alive &= finite
            path[t + 1] = np.where(finite[:, None], est, path[t])  # a failed trial keeps its last estimate
            x = xn
    return {"path": path, "stopped": ~alive, "wall_s": time.perf_counter() - t0}


def _quantile(a, q, axis=None):
    """``np.quantile`` that gives +inf, not NaN (with a warning), between two infinite costs."""
    a = np.asarray(a, dtype=float)
    with np.errstate(invalid="ignore"):
        out = np.quantile(a, q, axis=axis)
    if np.isnan(out).any() and np.isinf(a).any():
        out = np.where(np.isnan(out), np.quantile(a, q, axis=axis, method="higher"), out)
    return out


def _summary(final, stopped, opt, opt_cost, beta, sw2):
    ex = lqg_truth.excess_mean_policy_cost(final[:, 0], final[:, 1], beta, sigma_w2=sw2)
    t1 = final[:, 1]
    fin = np.isfinite(t1)
    return {
        "frac_within_1pct": float(np.mean(ex <= 0.01 * opt_cost)),
        "abs_gain_error_median": float(_quantile(np.abs(np.where(fin, t1, np.inf) - opt[1]), 0.5)),
        "median_excess_cost": float(_quantile(ex, 0.5)),
        "median_excess_cost_rel": float(_quantile(ex, 0.5) / opt_cost),
        "theta1_median": float(_quantile(np.where(fin, t1, np.inf), 0.5)),
        "theta1_q05": float(np.quantile(t1[fin], 0.05)) if fin.any() else None,
        "theta1_q95": float(np.quantile(t1[fin], 0.95)) if fin.any() else None,
        "theta1_sd": float(np.std(t1[fin], ddof=1)) if fin.sum() > 1 else None,
        "theta0_abs_median": float(_quantile(np.abs(np.where(fin, final[:, 0], np.inf)), 0.5)),
        "n_stopped": int(stopped.sum()),
    }


def _curve(path, opt_cost, beta, sw2, n, every=1):
    rel = lqg_truth.excess_mean_policy_cost(path[..., 0], path[..., 1], beta, sigma_w2=sw2) / opt_cost
    its = np.arange(0, path.shape[0], every)
    if its[-1] != path.shape[0] - 1:
        its = np.append(its, path.shape[0] - 1)
    q = _quantile(rel[its], [0.25, 0.5, 0.75], axis=1)
    return {"samples": (its * n).tolist(), "excess_rel_q25": q[0].tolist(),
            "excess_rel_median": q[1].tolist(), "excess_rel_q75": q[2].tolist()}


def run_learning_bench(seeds: int = 100, out_dir=None, methods=None, progress=None, *,
                       seed: int = 0, first_trial: int = 0, n_iter: int = 200, n_samples: int = 200,
                       hyper: dict | None = None, chunk: int = 250) -> dict:
    """Run every method on trials ``first_trial .. first_trial + seeds - 1``; return the data.

    Parameters
    ----------
    seeds : int
        Number of trials (independent seeds).
    out_dir : path or None
        If given, also write learning.json / .md / .png there (:func:`write_learning_outputs`).
    methods : sequence of str or None
        Subset of :func:`default_methods` (default: all available).
    progress : callable(n) or None
        Called after each method with the number of trials it finished.
    seed : int
        Root seed of :func:`~wlps.search.batched.trial_rng`.
    first_trial : int
        First trial index (the tuning range starts at 10000).
    n_iter, n_samples : int
        Iterations and samples per iteration (the benchmark: 200 x 200).
    hyper : dict or None
        ``{method: {name: value}}`` overrides of the hyper-parameters.
    chunk : int
        Trials run at once (memory: about 0.64 MB of noise per trial at 200 x 200).

    Returns
    -------
    dict
        ``{"protocol", "task", "optimum", "methods": {name: summary}, "curves": {name: curve}}``;
        every summary has ``frac_within_1pct``, ``abs_gain_error_median``, ``median_excess_cost``,
        ``theta1_median``, ``steps_per_s``, ``wall_s`` and the hyper-parameters.
    """
    check("seeds", seeds, Interval(1, None, integer=True))
    check("n_iter", n_iter, Interval(1, None, integer=True))
    check("n_samples", n_samples, Interval(2, None, integer=True))
    check("first_trial", first_trial, Interval(0, None, integer=True))
    check("chunk", chunk, Interval(1, None, integer=True))
    proto = dict(PROTOCOL, n_iter=n_iter, n_samples=n_samples, seed=seed)
    H = proto["episode_length"]
    if n_samples % H:
        raise ParameterError(f"n_samples must be a multiple of the episode length {H}; got {n_samples}.")
    specs = default_methods(beta=proto["beta"], episode_length=H, n=n_samples,
                            variance=proto["variance"], hyper=hyper)
    names = list(specs) if methods is None else list(methods)
    for m in names:
        if m not in specs:
            raise ParameterError(f"methods must be among {', '.join(specs)}; got {m!r}.")
    task = LQGTask()
    beta, sw2 = proto["beta"], task.sigma_w2
    opt = lqg_truth.optimal_params(beta)
    opt_cost = float(lqg_truth.mean_policy_cost(opt[0], opt[1], sigma_w2=sw2))
    trials = range(first_trial, first_trial + seeds)
    start = np.tile(np.asarray(proto["start"], dtype=float), (seeds, 1))
    out = {"protocol": proto, "task": task.to_dict(), "trials": [trials.start, trials.stop],
           "optimum": {"theta0": float(opt[0]), "theta1": float(opt[1]), "mean_policy_cost": opt_cost},
           "methods": {}, "curves": {}}
    for name in names:
        spec = specs[name]
        parts = []
        for lo in range(0, seeds, chunk):
            part = trials[lo:lo + chunk]
            method = spec.make(start[lo:lo + chunk].copy(), _exploration_rngs(seed, part), n_iter)
            parts.append(run_batched(method, task, part, seed=seed, n_iter=n_iter, n=n_samples,
                                     variance=proto["variance"]))
        run = {"path": np.concatenate([p["path"] for p in parts], axis=1),
               "stopped": np.concatenate([p["stopped"] for p in parts]),
               "wall_s": sum(p["wall_s"] for p in parts)}
        s = _summary(run["path"][-1], run["stopped"], opt, opt_cost, beta, sw2)
        s.update({"steps_per_s": seeds * n_iter * n_samples / run["wall_s"], "wall_s": run["wall_s"],
                  "description": spec.description, "hyper": spec.hyper})
        out["methods"][name] = s
        out["curves"][name] = _curve(run["path"], opt_cost, beta, sw2, n_samples)
        if progress is not None:
            progress(seeds)
    if out_dir is not None:
        write_learning_outputs(out, out_dir)
    return out


_COLUMNS = [("frac_within_1pct", "within 1 %", "{:.2f}"), ("abs_gain_error_median", "median abs(dtheta1)", "{:.4f}"),
            ("median_excess_cost", "median excess cost", "{:.2e}"), ("theta1_median", "theta1 median", "{:.4f}"),
            ("theta1_sd", "theta1 sd", "{:.4f}"), ("n_stopped", "stopped", "{}"),
            ("steps_per_s", "steps/s", "{:.3g}")]


def learning_table(data: dict) -> str:
    """The Markdown table of a :func:`run_learning_bench` result."""
    head = "| method | " + " | ".join(c[1] for c in _COLUMNS) + " |"
    rows = [head, "|" + "---|" * (len(_COLUMNS) + 1)]
    for name, s in data["methods"].items():
        cells = ["-" if s.get(k) is None else f.format(s[k]) for k, _, f in _COLUMNS]
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def write_learning_outputs(data: dict, out_dir) -> dict:
    """Write ``learning.json``, ``learning.md`` and ``learning.png`` into ``out_dir``."""
    from ..store import write_json, write_text

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"json": write_json(out_dir / "learning.json", data)}
    p = data["protocol"]
    opt = data["optimum"]
    lines = [
        "# Learning on the paper's LQG",
        "",
        f"{p['n_iter']} iterations x {p['n_samples']} samples, order-{p['order']} model "
        f"(variance {p['variance']}), start {tuple(p['start'])}, beta {p['beta']}, reward offset "
        f"c = {data['task']['reward_offset']:g}, trials {data['trials'][0]}..{data['trials'][1] - 1} "
        f"(root seed {p['seed']}). Optimum theta1* = {opt['theta1']:.4f}, mean-policy cost "
        f"{opt['mean_policy_cost']:.5f}; 'within 1 %' compares the final estimate's mean-policy cost.",
        "",
        learning_table(data),
        "",
    ]
    for name, s in data["methods"].items():
        lines.append(f"- `{name}`: {s['description']}; {s['hyper']}")
    paths["md"] = write_text(out_dir / "learning.md", "\n".join(lines) + "\n")
    paths["png"] = _plot(data, out_dir / "learning.png")
    return paths


def _plot(data: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    floor = 1e-6
    colors = plt.get_cmap("tab20").colors
    start = None
    for k, (name, c) in enumerate(data["curves"].items()):
        x = np.asarray(c["samples"], dtype=float)[1:]  # after each iteration; the start is a line
        start = c["excess_rel_median"][0]
        med, lo, hi = (np.clip(np.asarray(c[q], dtype=float)[1:], floor, None)
                       for q in ("excess_rel_median", "excess_rel_q25", "excess_rel_q75"))
        color = "k" if name == "wlps" else colors[(2 * k) % 20 if k < 10 else (2 * k + 1) % 20]
        ax.plot(x, med, label=name, color=color, lw=2.2 if name == "wlps" else 1.2)
        ax.fill_between(x, lo, hi, color=color, alpha=0.12)
    if start is not None:
        ax.axhline(max(start, floor), color="grey", ls=":", lw=0.8, label="start")
    ax.axhline(0.01, color="k", ls="--", lw=0.8, label="1 %")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("samples")
    ax.set_ylabel("excess mean-policy cost / optimal cost")
    ax.set_title("median and IQR over trials")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    from ..plotting import write_png

    write_png(fig, path, dpi=120)
    plt.close(fig)
    return path


def main_bench_learning(out_dir: Path, seeds: int = 100, progress=None) -> dict:
    """``wlps bench learning --seeds N --out DIR``: run the benchmark and write its three files."""
    from ..store import manifest

    t0 = time.perf_counter()
    data = run_learning_bench(seeds=seeds, progress=progress)
    data["manifest"] = manifest(command="bench learning", config=data["protocol"], seed=data["protocol"]["seed"],
                                wall_time_s=time.perf_counter() - t0)
    write_learning_outputs(data, out_dir)
    return data


#: Hyper-parameter grids searched on :data:`TUNING_TRIALS` (see docs/learning.md).
TUNING_GRID = {
    "wlps": [{"lam": lam, "kappa": k, "average_from": a}
             for lam in (1.0, 0.95, 0.9) for k in (3.5, 7.0, 14.0) for a in (0.1, 0.25, 0.5)],
    "wlps-rank": [{"kind": k} for k in ("linear", "log")],
    "rwr": [{"target": t} for t in (0.1, 0.3, 0.5, 0.8)],
    "power": [{"sigma": s, "keep": k} for s in (0.02, 0.05, 0.1, 0.2) for k in (3, 5, 10, 20)],
    "gpomdp": [{"learning_rate": a} for a in (0.003, 0.004, 0.005, 0.006, 0.008, 0.01, 0.015, 0.02, 0.03, 0.1)],
    "enac": [{"learning_rate": a} for a in (0.001, 0.002, 0.003, 0.005, 0.01, 0.02, 0.03, 0.1, 0.3)],
    "pgpe": [{"sigma0": s, "lr_mu": a, "lr_sigma": a / 5}
             for s in (0.05, 0.1, 0.15, 0.2, 0.3, 0.5) for a in (0.03, 0.05, 0.1, 0.3, 1.0)],
    "cmaes": [{"sigma0": s, "popsize": p} for s in (0.03, 0.1, 0.3, 0.5, 1.0) for p in (4, 10, 20)],
}


def best_setting(rows: list) -> dict:
    """The tuning rule: the largest share within 1 %, ties broken by the smallest median |dtheta1|."""
    return min(rows, key=lambda r: (-r["frac_within_1pct"], r["abs_gain_error_median"]))


def run_tuning(grid: dict | None = None, *, trials=TUNING_TRIALS, seed: int = 0, progress=None) -> dict:
    """Score every hyper-parameter setting of ``grid`` on the tuning trials.

    Returns ``{method: [{"hyper": h, "frac_within_1pct": .., "abs_gain_error_median": ..}, ...]}``.
    """
    grid = TUNING_GRID if grid is None else grid
    out = {}
    for name, settings in grid.items():
        rows = []
        for h in settings:
            d = run_learning_bench(seeds=len(trials), methods=[name], seed=seed, first_trial=trials.start,
                                   hyper={name: h})
            s = d["methods"][name]
            rows.append({"hyper": h, **{k: s[k] for k in ("frac_within_1pct", "abs_gain_error_median",
                                                         "median_excess_cost", "theta1_median")}})
            if progress is not None:
                progress(1)
        out[name] = rows
    return out


#: Steps from the literal algorithm to the recommended one (hyper-parameters of "wlps"),
#: measured on the tuning trials by :func:`run_ablation` (docs/learning.md).
ABLATION = [
    ("Q - V(x) weights (no time-to-go terms), current-batch metric, last iterate",
     {"lam": 1.0, "reference": "current", "average_from": 1.0, "horizon_terms": False}),
    ("Q - V(x, h) weights, current-batch metric, last iterate",
     {"lam": 1.0, "reference": "current", "average_from": 1.0}),
    ("+ previous-batch metric", {"lam": 1.0, "average_from": 1.0}),
    ("+ iterate averaging (from 10 %)", {"lam": 1.0}),
    ("+ GAE lam = 0.9 (= recommended)", {}),
    ("recommended with lam = 0.95", {"lam": 0.95}),
    ("recommended with lam = 0.8", {"lam": 0.8}),
    ("recommended, current-batch metric", {"reference": "current"}),
    ("recommended, last iterate (no averaging)", {"average_from": 1.0}),
    ("recommended, averaging from 50 %", {"average_from": 0.5}),
    ("recommended, larger steps (kappa = 1.75)", {"kappa": 1.75}),
    ("recommended, smaller steps (kappa = 7)", {"kappa": 7.0}),
    ("recommended, smaller steps (kappa = 14)", {"kappa": 14.0}),
]


def run_ablation(*, trials=TUNING_TRIALS, seed: int = 0, steps=ABLATION) -> list:
    """Score each step of :data:`ABLATION` on the tuning trials; rows for docs/learning.md."""
    from ..search.weightings import Advantages

    rows = []
    for label, h in steps:
        h = {**RECOMMENDED, **h}
        horizon = h.pop("horizon_terms", True)
        lam = h.get("lam", RECOMMENDED["lam"])
        h["weighting"] = Advantages(PROTOCOL["beta"], lam, horizon_terms=horizon)
        d = run_learning_bench(seeds=len(trials), methods=["wlps"], seed=seed, first_trial=trials.start,
                               hyper={"wlps": h})
        s = d["methods"]["wlps"]
        rows.append({"step": label, **{k: s[k] for k in ("frac_within_1pct", "abs_gain_error_median",
                                                          "median_excess_cost", "theta1_median",
                                                          "theta1_sd")}})
    return rows


def frozen_step_statistics(name: str, theta, *, trials=TUNING_TRIALS, seed: int = 0, n_iter: int = 100,
                           burn_in: int = 10, n: int = 200) -> dict:
    """Mean and sd of one update ``theta' - theta`` of a method held at fixed parameters.

    Every iteration moves the method's iterate back to ``theta`` (``set_params``; the rest of
    its state, e.g. a CMA-ES covariance or a PGPE sigma, evolves, and the chain still carries
    over), so the ``(n_iter - burn_in) * len(trials)`` steps are draws of the one-step change
    at ``theta``: their mean is the expected step plus its finite-sample bias, their sd the
    sampling noise (docs/learning.md). ``name`` is a key of :func:`default_methods`.
    """
    spec = default_methods(n=n)[name]
    trials = list(trials)
    B = len(trials)
    theta = np.tile(np.asarray(theta, dtype=float), (B, 1))
    method = spec.make(theta.copy(), _exploration_rngs(seed, trials), n_iter)
    task = LQGTask()
    Z = np.stack([trial_noise(seed, i, n_iter, n) for i in trials])
    steps, x = [], None
    alive = np.ones(B, dtype=bool)
    for t in range(n_iter):
        method.set_params(theta)
        X, U, R, x, _ = lqg_episodes(task, method.propose(), Z[:, t], x,
                                     math.sqrt(PROTOCOL["variance"]) if method.action_noise else 0.0)
        method.update(X, U, R, alive)
        if t >= burn_in:
            steps.append(method.params - theta)
    d = np.concatenate(steps)
    return {"theta": theta[0].tolist(), "mean": d.mean(axis=0).tolist(), "sd": d.std(axis=0, ddof=1).tolist(),
            "se": (d.std(axis=0, ddof=1) / math.sqrt(d.shape[0])).tolist(), "n_steps": int(d.shape[0])}
