r"""``wlps bench model-based``: model-free, model-based and hybrid WLPS on the paper's LQG.

The three learners are :class:`~wlps.search.model_based.ModelBasedWLPS` with
``estimator="model_free"`` (exactly the recommended :class:`~wlps.search.proximal.ProximalWLPS`
with :class:`~wlps.search.weightings.Advantages`), ``"model_based"`` and ``"hybrid"``, each
driven through the ask/tell loop of :class:`~wlps.search.base.PolicySearch` (one search per
trial; the rollout of all trials is vectorised, :func:`wlps.rollout.lqg_episodes`, and trial
``i`` draws its environment noise from ``trial_rng(seed, i)``: common random numbers across
the learners). The model is always ``LinearDynamics()`` (``x' = a x + b u + c0 + w``) fitted by
eq. (13) on the last ``memory`` batches, with the closed-form ``Q_hat`` (:func:`model_q`).

Two cases:

- **well specified**: the paper's LQG (``LQGTask()``: c = 10, the chain carried over, no
  bounds). Reported: the samples each learner needs until its reported estimate stays within
  1 % of the optimal mean-policy cost (:func:`wlps.envs.lqg_truth.mean_policy_cost`, the
  discounted Riccati gain at beta = 0.99) for the rest of the run; ``inf`` if it never does.
- **misspecified**: ``x' = x + u + 0.1 x^3 + w`` (:class:`CubicLQGTask`) with the Figure 1
  protocol (reset to N(0, 1) when ``|x| > 5``, applied ``|u|`` saturated at 5, c = 50), still
  fitted with the linear model. Reported: the final ``|theta_1 - theta_1^best|``, with
  ``theta_1^best`` the best linear policy for the true dynamics: the maximiser of the
  stationary average reward of the learners' stochastic policy (variance 0.5) on the true
  dynamics, by simulation (:func:`best_linear_gain`: a grid of gains on common random
  numbers, a quadratic fit around the best grid point, a jackknife standard error over the
  independent chains).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._validation import Interval, OneOf, ParameterError, check
from ..envs import lqg_truth
from ..envs.lqg import LQGTask
from ..features import Polynomial
from ..policies import LinearGaussianPolicy
from ..rollout import Batch, lqg_episodes
from ..search.batched import trial_rng
from ..search.model_based import ESTIMATORS, ModelBasedWLPS, ModelCritic, QuadraticReward

__all__ = ["CubicLQGTask", "PROTOCOL", "best_linear_gain", "run_case", "samples_to_within", "n_tasks",
           "run_model_based_bench", "write_model_based_outputs", "main_bench_model_based", "summary_lines",
           "markdown", "variance_reduction_comparison"]

#: The benchmark's protocol (recorded in model_based.json).
PROTOCOL = {"seeds": 100, "n_iter": 200, "n_samples": 200, "start": (0.0, -0.5), "variance": 0.5,
            "beta": 0.99, "seed": 0, "memory": 10, "cubic": 0.1}


@dataclass(frozen=True)
class CubicLQGTask(LQGTask):
    """The LQG with a cubic drift: ``x' = x + a(u) + cubic x^3 + sigma_w w`` (the misspecified truth).

    Everything else (reward, reset bound, action bound, noise convention) is
    :class:`~wlps.envs.lqg.LQGTask`'s, so :func:`~wlps.rollout.lqg_episodes` and the samplers
    run it unchanged. Without a reset bound the cubic term sends the state to infinity from
    ``|x| > sqrt((1 + |theta_1|... )/cubic)``-ish excursions; use the Figure 1 bound (5).
    """

    cubic: float = 0.1

    def __post_init__(self):
        super().__post_init__()
        check("cubic", self.cubic, Interval(None, None))

    def transition(self, x, u, zw):
        xn = x + self.applied(u) + self.cubic * x**3 + self.sigma_w * zw
        if self.reset_bound is None:
            return xn, np.zeros(np.shape(xn), dtype=bool)
        reset = ~(np.abs(xn) <= self.reset_bound)  # an overflow (nan) restarts too
        return np.where(reset, zw, xn), reset


def _cases(cubic: float) -> dict:
    bx = bu = 5.0
    return {"well_specified": LQGTask(),
            "misspecified": CubicLQGTask(reward_offset=bx**2 + bu**2, reset_bound=bx, action_bound=bu,
                                         cubic=cubic)}


def best_linear_gain(task, *, gains=None, theta0: float = 0.0, variance: float = 0.5, chains: int = 40,
                     steps: int = 20000, burn_in: int = 500, window: float = 0.15, seed: int = 12345,
                     block: int = 1000) -> dict:
    r"""The gain ``theta_1`` maximising the stationary average reward of ``u ~ N(theta0 + theta_1 x, variance)``.

    Every gain of the grid runs the same ``chains`` independent chains (common random numbers,
    :meth:`LQGTask.rollout` in blocks of ``block`` steps, the state carried over, ``burn_in``
    steps dropped). A quadratic in ``theta_1`` is fitted by least squares to the mean rewards
    of the grid points within ``window`` of the best one; its vertex is the estimate, and the
    jackknife over the chains (each left out once, the whole fit redone) gives its standard
    error. ``theta0 = 0`` is exact for a task symmetric under ``x -> -x`` (the cubic LQG).

    Returns
    -------
    dict with ``theta1``, ``se``, ``grid``, ``mean_reward`` (per grid point), ``reward_se``,
    ``chains``, ``steps``, ``burn_in``.
    """
    gains = np.linspace(-1.2, -0.3, 46) if gains is None else np.asarray(gains, dtype=float)
    check("chains", chains, Interval(3, None, integer=True))
    check("steps", steps, Interval(1, None, integer=True))
    G, C = gains.size, chains
    coef = np.column_stack([np.full(G * C, float(theta0)), np.repeat(gains, C)])
    rng = np.random.Generator(np.random.SFC64(seed))
    total = np.zeros(G * C)
    x = None
    done = 0
    while done < burn_in + steps:
        m = min(block, burn_in + steps - done)
        z = np.tile(rng.standard_normal((C, 2 * m + 1)), (G, 1))  # the same noise for every gain
        X, U, R, x, _, div = task.rollout(coef, z, x, sigma_u=math.sqrt(variance))
        if div.any():
            raise ParameterError("gains: a chain diverged; use a reset bound or stable gains.")
        keep = slice(max(0, burn_in - done), m)
        total += R[:, keep].sum(axis=1)
        done += m
    per_chain = (total / steps).reshape(G, C)

    def vertex(curve):
        i = int(np.argmax(curve))
        near = np.abs(gains - gains[i]) <= window
        if near.sum() < 3:
            raise ParameterError("window must hold at least 3 grid points around the best gain.")
        c2, c1, _ = np.polyfit(gains[near], curve[near], 2)
        return -c1 / (2.0 * c2) if c2 < 0 else float(gains[i])

    est = vertex(per_chain.mean(axis=1))
    jack = np.array([vertex(np.delete(per_chain, j, axis=1).mean(axis=1)) for j in range(C)])
    se = math.sqrt((C - 1) / C * np.sum((jack - jack.mean()) ** 2))
    return {"theta1": float(est), "se": float(se), "grid": gains.tolist(),
            "mean_reward": per_chain.mean(axis=1).tolist(),
            "reward_se": (per_chain.std(axis=1, ddof=1) / math.sqrt(C)).tolist(),
            "chains": C, "steps": steps, "burn_in": burn_in, "theta0": float(theta0), "seed": seed}


def run_case(task, estimator: str, trials, *, seed: int = 0, n_iter: int = 200, n: int = 200,
             start=(0.0, -0.5), variance: float = 0.5, beta: float = 0.99, memory: int | None = 10,
             progress=None) -> dict:
    """One learner on ``trials`` of ``task``; every trial its own search, all rolled out at once.

    ``progress(1)`` is called after each iteration.

    Returns ``{"path": (n_iter + 1, B, 2) reported estimates after each iteration,
    "stop": list of stop reasons, "wall_s"}``. A stopped trial keeps its last estimate.
    """
    check("estimator", estimator, OneOf(ESTIMATORS))
    trials = list(trials)
    B = len(trials)
    model = LinearGaussianPolicy(Polynomial(1), variance=variance)
    critic = ModelCritic(QuadraticReward.from_task(task), beta, memory=memory)
    searches = [ModelBasedWLPS(model, start, critic=critic, estimator=estimator, beta=beta,
                               max_iter=n_iter) for _ in trials]
    rngs = [trial_rng(seed, i) for i in trials]
    path = np.empty((n_iter + 1, B, 2))
    path[0] = np.asarray(start, dtype=float)
    x = None
    z = np.empty((B, 2 * n + 1))
    t0 = time.perf_counter()
    for t in range(n_iter):
        for b, g in enumerate(rngs):  # block t of each trial's stream, as trial_noise draws it
            g.standard_normal(out=z[b])
        coef = np.stack([s.ask() for s in searches])[:, None, :]
        x0 = x if (task.carry_over and x is not None) else None
        X, U, R, x, div = lqg_episodes(task, coef, z, x0, math.sqrt(variance))
        for b, s in enumerate(searches):
            if s.done:
                path[t + 1, b] = path[t, b]
                continue
            if div[b]:
                s.stop_diverged("sampling diverged")
            else:
                s.tell(Batch(X=X[b][:, None], U=U[b][:, None], rewards=R[b], terminated=np.zeros(n, bool),
                             truncated=np.zeros(n, bool), next_state=np.array([x[b]])))
            est = s.averaged_params
            path[t + 1, b] = est if np.all(np.isfinite(est)) else path[t, b]
        x = np.where(np.isfinite(x), x, 0.0)
        if progress is not None:
            progress(1)
    return {"path": path, "stop": [s.stop_reason or "running" for s in searches],
            "wall_s": time.perf_counter() - t0}


def samples_to_within(excess_rel, n: int, tol: float = 0.01) -> np.ndarray:
    """Samples until the relative excess cost stays ``<= tol`` to the end; ``inf`` if it never does.

    ``excess_rel`` (n_iter + 1, B), row t after t iterations of ``n`` samples.
    """
    ok = np.asarray(excess_rel) <= tol
    stays = np.flip(np.logical_and.accumulate(np.flip(ok, 0), 0), 0)  # ok from t to the end
    first = np.argmax(stays, axis=0).astype(float)
    first[~stays.any(axis=0)] = np.inf
    return first * n


def _quantiles(a) -> dict:
    a = np.asarray(a, dtype=float)
    with np.errstate(invalid="ignore"):
        q = np.quantile(a, [0.25, 0.5, 0.75], method="higher" if np.isinf(a).any() else "linear")
    return {"q25": float(q[0]), "median": float(q[1]), "q75": float(q[2])}


def variance_reduction_comparison(replicates: int = 300, n: int = 200, *, theta=(0.0, -0.5), beta: float = 0.99,
                                  c: float = 10.0, seed: int = 7) -> dict:
    r"""Section 5.2 against :class:`~wlps.search.weightings.Advantages` on replicate sequences.

    ``replicates`` independent sequences of ``n`` steps of the paper's LQG (reward offset ``c``),
    each started from the stationary law of the behaviour policy ``theta``; on each, with the
    paper's weights ``Q_i^beta``:

    - ``plain``: the WLPS root (eq. 7);
    - ``optimal_h0`` / ``optimal_h2``: :func:`~wlps.estimation.variance_reduction.control_variate_fit`
      with the controls ``psi_theta (x) (v(x), beta^h v(x))``, ``v`` of degree 0 / 2;
    - ``optimal_baseline``: the shared baseline of minimum estimated variance
      (:func:`~wlps.estimation.variance_reduction.optimal_baseline`, degree-2 features);
    - ``advantages_ls``: the member ``Lambda = I (x) beta_LS`` of the least-squares baseline of
      ``Advantages(beta, lam=1)`` (its default value features, degree 2);
    - ``advantages_ls_crossfit``: the same baseline fitted on another sequence (``r + 1``), so
      that it does not depend on this sequence's actions;
    - ``advantages_gae``: only the direction ``sum_i A_i psi_theta(x_i, u_i) / n`` of the
      recommended weights (``lam = 0.9``), which are not a baseline (no root of this class).

    Returns, per member, the mean and sd of theta_1 over the replicates (with the sd's SE,
    :func:`~wlps.estimation.covariance.replicate_sd`) and of the direction at ``theta``.
    """
    from ..estimation import weighted_mle
    from ..estimation.covariance import replicate_sd
    from ..estimation.variance_reduction import (
        baseline_coef,
        control_variate_fit,
        optimal_baseline,
        score_controls,
    )
    from ..features.maps import poly_features
    from ..returns import discounted_returns
    from ..search.weightings import Advantages, segment_time_to_go

    theta = np.asarray(theta, dtype=float)
    m, v = lqg_truth.stationary_state_moments(theta[0], theta[1])
    task = LQGTask(reward_offset=c, initial_mean=float(m), initial_sd=math.sqrt(float(v)), carry_over=False)
    z = np.random.Generator(np.random.SFC64(seed)).standard_normal((replicates, 2 * n + 1))
    X, U, R, *_ = task.rollout(np.tile(theta, (replicates, 1)), z)
    model = LinearGaussianPolicy(Polynomial(1), variance=0.5)
    bh = beta ** segment_time_to_go(n)[:, None]
    gae = Advantages(beta, 0.9)
    roots = {k: [] for k in ("plain", "optimal_h0", "optimal_h2", "optimal_baseline", "advantages_ls",
                             "advantages_ls_crossfit")}
    dirs = {k: [] for k in (*roots, "advantages_gae")}
    for r in range(replicates):
        Q = discounted_returns(R[r], beta)
        fit = weighted_mle(model, X[r], U[r], Q, negative_weights="allow")
        psi = model.score(theta, X[r], U[r])
        g_plain = Q @ psi / n
        roots["plain"].append(fit.params)
        dirs["plain"].append(g_plain)
        o = (r + 1) % replicates  # another, independent sequence
        vo = poly_features(X[o], 2)
        F_other, Q_other = np.concatenate([vo, bh * vo], axis=1), discounted_returns(R[o], beta)
        for name, order in (("optimal_h0", 0), ("optimal_h2", 2), ("optimal_baseline", 2), ("advantages_ls", 2),
                            ("advantages_ls_crossfit", 2)):
            vx = poly_features(X[r], order)
            F = np.concatenate([vx, bh * vx], axis=1)
            C = score_controls(model, theta, X[r], U[r], F)
            coef = {"advantages_ls": lambda: baseline_coef(np.linalg.lstsq(F, Q, rcond=None)[0], 2),
                    "advantages_ls_crossfit": lambda: baseline_coef(
                        np.linalg.lstsq(F_other, Q_other, rcond=None)[0], 2),
                    "optimal_baseline": lambda: baseline_coef(optimal_baseline(fit, F, theta), 2)}.get(
                name, lambda: None)()
            cv = control_variate_fit(fit, C, coef)
            roots[name].append(cv.params)
            dirs[name].append(g_plain - cv.coef @ C.sum(axis=0) / n)
        batch = Batch(X=X[r][:, None], U=U[r][:, None], rewards=R[r], terminated=np.zeros(n, bool),
                      truncated=np.zeros(n, bool), next_state=np.zeros(1))
        dirs["advantages_gae"].append(gae(batch) @ psi / n)
    out = {"replicates": replicates, "n": n, "theta": theta.tolist(), "beta": beta, "c": c, "seed": seed,
           "population_root_theta1": float(lqg_truth.wlps_root(theta, beta, c, horizon=n)[1]),
           # E[Q psi] per sample at theta (the expected direction of every member of the class)
           "population_direction_theta1": float(lqg_truth.expected_estimating_function(
               theta, theta, beta, c, horizon=n)[1]), "members": {}}
    for name in dirs:
        d = np.array(dirs[name])
        row = {"direction_theta1_mean": float(d[:, 1].mean()),
               "direction_theta1_mean_se": float(d[:, 1].std(ddof=1) / math.sqrt(replicates)),
               "direction_theta1_sd": float(d[:, 1].std(ddof=1))}
        if name in roots:
            est = np.array(roots[name])
            sd, se = replicate_sd(est)
            row.update({"theta1_mean": float(est[:, 1].mean()), "theta1_sd": float(sd[1]),
                        "theta1_sd_se": float(se[1])})
        out["members"][name] = row
    return out


def n_tasks(seeds: int, chunk: int = 25) -> int:
    """Jobs of :func:`run_model_based_bench`: 2 cases x 3 learners x the chunks of seeds."""
    return 2 * len(ESTIMATORS) * math.ceil(seeds / chunk)


def run_model_based_bench(seeds: int = 100, *, seed: int = 0, n_iter: int = 200, n_samples: int = 200,
                          memory: int | None = 10, cubic: float = 0.1, progress=None, n_jobs: int = 1,
                          chunk: int = 25, best_kwargs: dict | None = None,
                          variance_kwargs: dict | None = None) -> dict:
    """Run the three learners in both cases on trials ``0 .. seeds - 1``; return the data.

    ``best_kwargs`` and ``variance_kwargs`` go to :func:`best_linear_gain` and
    :func:`variance_reduction_comparison`. The (case, learner, chunk of ``chunk`` seeds) jobs
    run on ``n_jobs`` processes (joblib);
    a trial's result depends only on its index and ``seed``, never on the chunking.
    ``progress(1)`` is called as each job finishes (:func:`n_tasks` of them).
    """
    check("seeds", seeds, Interval(1, None, integer=True))
    check("n_jobs", n_jobs, Interval(1, None, integer=True))
    check("chunk", chunk, Interval(1, None, integer=True))
    check("n_iter", n_iter, Interval(1, None, integer=True))
    check("n_samples", n_samples, Interval(10, None, integer=True))
    proto = dict(PROTOCOL, seeds=seeds, seed=seed, n_iter=n_iter, n_samples=n_samples, memory=memory,
                 cubic=cubic)
    beta, n = proto["beta"], n_samples
    cases = _cases(cubic)
    opt = lqg_truth.optimal_params(beta)
    sw2 = cases["well_specified"].sigma_w2
    opt_cost = float(lqg_truth.mean_policy_cost(opt[0], opt[1], sigma_w2=sw2))
    t0 = time.perf_counter()
    best = best_linear_gain(cases["misspecified"], variance=proto["variance"], **(best_kwargs or {}))
    best["wall_s"] = time.perf_counter() - t0
    out = {"protocol": proto, "tasks": {k: {**t.to_dict(), "type": type(t).__name__} for k, t in cases.items()},
           "optimum": {"theta1": float(opt[1]), "mean_policy_cost": opt_cost},
           "best_linear_misspecified": best, "well_specified": {}, "misspecified": {}, "curves": {}}
    from joblib import Parallel, delayed

    jobs = [(case, est, range(lo, min(seeds, lo + chunk))) for case in cases for est in ESTIMATORS
            for lo in range(0, seeds, chunk)]
    kw = dict(seed=seed, n_iter=n_iter, n=n, start=proto["start"], variance=proto["variance"], beta=beta,
              memory=memory)
    runs = {}
    results = Parallel(n_jobs=n_jobs, return_as="generator")(
        delayed(run_case)(cases[case], est, trials, **kw) for case, est, trials in jobs)
    for (case, est, _), r in zip(jobs, results):
        runs.setdefault((case, est), []).append(r)
        if progress is not None:
            progress(1)
    for case, task in cases.items():
        out["curves"][case] = {}
        for est in ESTIMATORS:
            parts = runs[(case, est)]
            run = {"path": np.concatenate([r["path"] for r in parts], axis=1),
                   "stop": [x for r in parts for x in r["stop"]], "wall_s": sum(r["wall_s"] for r in parts)}
            path = run["path"]
            t1 = path[..., 1]
            stops = {r: run["stop"].count(r) for r in sorted(set(run["stop"]))}
            if case == "well_specified":
                ex = lqg_truth.excess_mean_policy_cost(path[..., 0], t1, beta, sigma_w2=sw2) / opt_cost
                s2w = samples_to_within(ex, n)
                err = np.abs(t1 - opt[1])
                s = {"samples_to_1pct_median": _quantiles(s2w)["median"],
                     "samples_to_1pct": _quantiles(s2w),
                     "never_within_1pct": int(np.isinf(s2w).sum()),
                     "final_abs_gain_error_median": float(np.median(err[-1])),
                     "final_excess_cost_rel_median": float(np.median(ex[-1]))}
                curve = np.median(ex, axis=1)
            else:
                err = np.abs(t1 - best["theta1"])
                s = {"final_abs_gain_error_median": float(np.median(err[-1])),
                     "final_abs_gain_error": _quantiles(err[-1])}
                curve = np.median(err, axis=1)
            s.update({"theta1_median": float(np.median(t1[-1])), "theta1_sd": float(np.std(t1[-1], ddof=1)),
                      "theta0_abs_median": float(np.median(np.abs(path[-1, :, 0]))),
                      "stops": stops, "wall_s": run["wall_s"]})
            out[case][est] = s
            out["curves"][case][est] = {"samples": (np.arange(n_iter + 1) * n).tolist(),
                                        "median": curve.tolist(),
                                        "q25": np.quantile(ex if case == "well_specified" else err, 0.25,
                                                           axis=1).tolist(),
                                        "q75": np.quantile(ex if case == "well_specified" else err, 0.75,
                                                           axis=1).tolist()}
    out["variance_reduction"] = variance_reduction_comparison(**(variance_kwargs or {}))
    out["wall_s"] = time.perf_counter() - t0
    return out


def _verdicts(data: dict) -> list[str]:
    w, m = data["well_specified"], data["misspecified"]
    a, b = w["hybrid"]["samples_to_1pct_median"], w["model_free"]["samples_to_1pct_median"]
    lines = [f"- Well specified: the hybrid needs {a:g} samples (median) against {b:g} for model-free: "
             + ("no more, as required." if a <= b else "MORE than model-free.")]
    c, d = m["hybrid"]["final_abs_gain_error_median"], m["model_based"]["final_abs_gain_error_median"]
    lines.append(f"- Misspecified: the hybrid's final median |gain error| is {c:.4f} against {d:.4f} for "
                 "model-based: " + ("the hybrid beats model-based, as required." if c < d else
                                    "the hybrid does NOT beat model-based."))
    return lines


def summary_lines(data: dict) -> list[str]:
    """The console summary of a run: one line per case and learner, then the verdicts."""
    lines = [f"{'case':>15s} {'learner':>12s} {'samples to 1 %':>14s} {'final |dtheta1| med':>19s} "
             f"{'theta1 med':>10s}"]
    for case in ("well_specified", "misspecified"):
        for est, s in data[case].items():
            s2 = s.get("samples_to_1pct_median")
            lines.append(f"{case:>15s} {est:>12s} {'-' if s2 is None else format(s2, 'g'):>14s} "
                         f"{s['final_abs_gain_error_median']:19.4f} {s['theta1_median']:10.4f}")
    return lines + _verdicts(data)


def markdown(data: dict) -> str:
    p, best = data["protocol"], data["best_linear_misspecified"]
    lines = [
        "# Model-free, model-based and hybrid WLPS on the paper's LQG", "",
        f"{p['seeds']} seeds (trials 0..{p['seeds'] - 1}, root seed {p['seed']}), {p['n_iter']} iterations x "
        f"{p['n_samples']} samples, order-1 policy (variance {p['variance']}), start {tuple(p['start'])}, "
        f"beta {p['beta']}; model LinearDynamics fitted on the last {p['memory']} batches; every learner is "
        "ModelBasedWLPS (the recommended ProximalWLPS step) with its estimating function. Wall time "
        f"{data['wall_s']:.0f} s.", "",
        "## Well specified (x' = x + u + w, c = 10)", "",
        f"Optimum theta1* = {data['optimum']['theta1']:.4f} (mean-policy cost "
        f"{data['optimum']['mean_policy_cost']:.5f}). Samples until the reported estimate stays within 1 % "
        "of the optimal mean-policy cost.", "",
        "| learner | samples to 1 % (median) | q25 - q75 | never | final median abs(dtheta1) | theta1 sd | stops |",
        "|---|---|---|---|---|---|---|"]
    for est, s in data["well_specified"].items():
        q = s["samples_to_1pct"]
        lines.append(f"| {est} | {s['samples_to_1pct_median']:g} | {q['q25']:g} - {q['q75']:g} | "
                     f"{s['never_within_1pct']} | {s['final_abs_gain_error_median']:.4f} | {s['theta1_sd']:.4f} | "
                     f"{s['stops']} |")
    lines += ["", f"## Misspecified (x' = x + u + {p['cubic']:g} x^3 + w, reset at 5, |u| <= 5, c = 50)", "",
              f"Best linear policy for the true dynamics: theta1 = {best['theta1']:.4f} +- {best['se']:.4f} "
              f"(jackknife SE; {best['chains']} chains x {best['steps']} steps per gain on common random "
              f"numbers, theta0 = 0 by symmetry).", "",
              "| learner | final median abs(theta1 - best) | q25 - q75 | theta1 median | theta1 sd | stops |",
              "|---|---|---|---|---|---|"]
    for est, s in data["misspecified"].items():
        q = s["final_abs_gain_error"]
        lines.append(f"| {est} | {s['final_abs_gain_error_median']:.4f} | {q['q25']:.4f} - {q['q75']:.4f} | "
                     f"{s['theta1_median']:.4f} | {s['theta1_sd']:.4f} | {s['stops']} |")
    vr = data.get("variance_reduction")
    if vr is not None:
        lines += ["", "## Section 5.2: members of one class of estimating functions", "",
                  f"{vr['replicates']} independent sequences of n = {vr['n']} at theta' = {tuple(vr['theta'])}, "
                  f"c = {vr['c']:g}, Q^beta weights (seed {vr['seed']}); population root theta1 = "
                  f"{vr['population_root_theta1']:.5f}. Direction: sum_i w_i psi_theta'(x_i, u_i) / n "
                  f"(theta1 component; population value {vr['population_direction_theta1']:.4f}).", "",
                  "| member | theta1 mean | theta1 sd (SE) | direction mean (SE) | direction sd |",
                  "|---|---|---|---|---|"]
        for name, r in vr["members"].items():
            root = (f"{r['theta1_mean']:.5f} | {r['theta1_sd']:.5f} ({r['theta1_sd_se']:.5f})"
                    if "theta1_mean" in r else "- | -")
            lines.append(f"| {name} | {root} | {r['direction_theta1_mean']:.4f} "
                         f"({r['direction_theta1_mean_se']:.4f}) | {r['direction_theta1_sd']:.4f} |")
    lines += ["", "## Verdicts", "", *_verdicts(data)]
    return "\n".join(lines) + "\n"


def _plot(data: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    labels = {"well_specified": "excess mean-policy cost / optimum",
              "misspecified": "abs(theta1 - best linear theta1)"}
    for ax, (case, curves) in zip(axes, data["curves"].items()):
        for est, c in curves.items():
            x = np.asarray(c["samples"][1:], dtype=float)
            med = np.clip(np.asarray(c["median"][1:], dtype=float), 1e-6, None)
            ax.plot(x, med, label=est)
            ax.fill_between(x, np.clip(c["q25"][1:], 1e-6, None), np.clip(c["q75"][1:], 1e-6, None), alpha=0.15)
        if case == "well_specified":
            ax.axhline(0.01, color="k", ls="--", lw=0.8, label="1 %")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("samples")
        ax.set_ylabel(labels[case])
        ax.set_title(case.replace("_", " ") + " (median, IQR)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    from ..plotting import write_png

    write_png(fig, path, dpi=110)
    plt.close(fig)
    return path


def write_model_based_outputs(data: dict, out_dir) -> dict:
    """Write ``model_based.json``, ``model_based.md`` and ``model_based.png`` into ``out_dir``."""
    from ..store import write_json, write_text

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return {"json": write_json(out_dir / "model_based.json", data),
            "md": write_text(out_dir / "model_based.md", markdown(data)),
            "png": _plot(data, out_dir / "model_based.png")}


def main_bench_model_based(out_dir, seeds: int = 100, progress=None, **kwargs) -> dict:
    """``wlps bench model-based --out DIR``: run the benchmark and write its three files."""
    from ..store import manifest

    t0 = time.perf_counter()
    data = run_model_based_bench(seeds=seeds, progress=progress, **kwargs)
    data["manifest"] = manifest(command="bench model-based", config=data["protocol"],
                                seed=data["protocol"]["seed"], wall_time_s=time.perf_counter() - t0)
    write_model_based_outputs(data, out_dir)
    return data
