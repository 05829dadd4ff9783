"""Figure 1 of the paper: which polynomial order do the IC (eq. 12) and the WLL select?

Two readings of Algorithm 2 are implemented (see docs/figure1.md):

- ``reading="a"`` (shared sample, the paper's text): every iteration fits all candidate orders
  to the one current sample; the criterion's winner generates the next sample. The IC arm and
  the WLL arm are two chains driven by different criteria, on common random numbers.
- ``reading="b"`` (independent chains): each order runs its own Algorithm 1 (on common random
  numbers); at each iteration the criteria compare the chains, each scored on its own sample.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from .._validation import Interval, OneOf, ParameterError, check, check_beta
from ..envs.lqg import STATUS, LQGTask
from ..search.batched import ChainSpec, run_lqg_chains
from ..search.selecting import chain_scores, chain_winner

__all__ = ["Figure1Config", "run_figure1", "figure1_trials", "summarize_figure1", "run_sensitivity",
           "SENSITIVITY_ROWS"]


#: Update rules of the selected model: the paper's (its weighted MLE) or ProximalWLPS.
LEARNERS = ("paper", "recommended")
#: The selection rule used with ``learner="recommended"`` (chosen on tuning trials 10000-10999,
#: never on the reported trials 0-999; docs/figure1.md has the table).
RECOMMENDED_SELECTION = {"select_every": 10}

#: State and action bounds of the default protocol; c = B_x^2 + B_u^2 keeps every reward in
#: [0, c], as the paper's Assumptions (r >= 0, bounded) require.
DEFAULT_BOUNDS = (5.0, 5.0)


def _default_task() -> LQGTask:
    bx, bu = DEFAULT_BOUNDS
    return LQGTask(reward_offset=bx**2 + bu**2, reset_bound=bx, action_bound=bu)


@dataclass(frozen=True)
class Figure1Config:
    """The protocol of a Figure 1 run; every field is recorded in figure1.json.

    Defaults are the paper's scale (1000 trials, 200 iterations of 200 samples, beta 0.99,
    orders 1-5) and, where the paper is silent, these choices:

    - reading "a": the paper's own description of Algorithm 2;
    - weights "normalized": the raw IC's penalty is ~1 % of its fit term (see criteria.py);
    - reset bound 5 on |x| and saturation at 5 on the applied |u|, with c = 5^2 + 5^2 = 50:
      every reward then lies in [0, 50], which is what the paper assumes (r >= 0 and bounded,
      Assumption 2). Without the bounds, polynomial policies of order >= 2 send x or u far
      out, rewards and weights turn negative and most chains fail (docs/figure1.md measures
      it). c does not move the WLPS fixed point; it only scales the step;
    - start (0, -0.5) for every order, state carried over, x_1 ~ N(0, 1);
    - learner "paper": the winner's weighted MLE is the next policy (Algorithm 2 as written).
      "recommended" updates the selected model by :class:`~wlps.search.proximal.ProximalWLPS`
      (the criterion still scores the ``Q^beta`` fits); ``select_every`` chooses the model every
      k iterations by the criterion summed over the k batches (1: every batch, the paper).
      ``RECOMMENDED_SELECTION`` holds the value chosen on tuning trials for that learner.
    """

    trials: int = 1000
    iterations: int = 200
    samples: int = 200
    beta: float = 0.99
    orders: tuple = (1, 2, 3, 4, 5)
    start: tuple = (0.0, -0.5)
    reading: str = "a"
    weights: str = "normalized"
    variance: float = 0.5
    seed: int = 0
    negative_weights: str = "allow"
    learner: str = "paper"
    select_every: int = 1
    task: LQGTask = field(default_factory=_default_task)

    def __post_init__(self):
        check("trials", self.trials, Interval(1, None, integer=True))
        check("iterations", self.iterations, Interval(1, None, integer=True))
        check("samples", self.samples, Interval(2, None, integer=True))
        check_beta(self.beta)
        check("reading", self.reading, OneOf(("a", "b")))
        check("weights", self.weights, OneOf(("raw", "normalized")))
        check("seed", self.seed, Interval(0, None, integer=True))
        check("learner", self.learner, OneOf(LEARNERS))
        check("select_every", self.select_every, Interval(1, None, integer=True),
              "Choose the model every k iterations by the criterion summed over the k batches.")
        if len(self.orders) == 0:
            raise ParameterError("orders must list at least one polynomial order, e.g. 1-5; got none.")
        for k in self.orders:
            check("orders", k, Interval(1, 12, integer=True), "Polynomial orders start at 1 (e.g. --orders 1-5).")
        if sorted(set(self.orders)) != list(self.orders):
            raise ParameterError(f"orders must be increasing and distinct; got {self.orders}.")
        if len(self.start) > min(self.orders) + 1:
            raise ParameterError(
                f"start has {len(self.start)} coefficients but the smallest order ({min(self.orders)}) "
                f"takes {min(self.orders) + 1}."
            )
        if self.samples <= max(self.orders) + 1:
            raise ParameterError(
                f"samples must exceed the parameters of the largest order ({max(self.orders) + 1}); "
                f"got {self.samples}."
            )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["task"] = self.task.to_dict()
        return d


def _chains(cfg: Figure1Config) -> list[ChainSpec]:
    start = tuple(cfg.start)
    if cfg.reading == "a":
        ic = "ic" if cfg.weights == "normalized" else "ic-raw"
        return [ChainSpec(start=start, orders=tuple(cfg.orders), criterion=ic),
                ChainSpec(start=start, orders=tuple(cfg.orders), criterion="wll")]
    return [ChainSpec(start=start, orders=(k,)) for k in cfg.orders]


def _selected(cfg: Figure1Config, rec) -> dict:
    """Selected order per (trial, iteration) for each arm; -1 where the trial has stopped."""
    orders = np.asarray(cfg.orders)
    n = cfg.samples
    if cfg.reading == "a":
        out = {}
        for arm, ci in (("ic", 0), ("wll", 1)):
            out[arm] = rec.chosen[:, ci, :]
        failed = {"ic": rec.status[:, 0] != 0, "wll": rec.status[:, 1] != 0}
        stop = {"ic": rec.stop_iter[:, 0], "wll": rec.stop_iter[:, 1]}
        return out, failed, stop
    # reading b: chain j runs order orders[j]; score each chain on its own sample
    llf = np.stack([rec.wll[:, j, :, k] for j, k in enumerate(orders)], axis=-1)  # (T, I, C)
    qsum = np.moveaxis(rec.qsum, 1, -1)  # (T, I, C)
    alive = np.moveaxis(rec.chosen, 1, -1) >= 0  # (T, I, C)
    out = {}
    for arm in ("ic", "wll"):
        win = chain_winner(chain_scores(llf, orders + 1, n, qsum, alive, arm, cfg.weights))
        out[arm] = np.where(win >= 0, orders[np.maximum(win, 0)], -1)
    # a trial whose candidate set lost a chain is counted as diverged: the comparison would no
    # longer be over all candidates
    failed_any = (rec.status != 0).any(axis=1)
    stop_any = rec.stop_iter.min(axis=1)
    return out, {"ic": failed_any, "wll": failed_any}, {"ic": stop_any, "wll": stop_any}


def figure1_trials(cfg: Figure1Config, trials: range, *, chunk_size: int = 256,
                   n_threads: int | None = None, progress=None) -> dict:
    """Per-trial results of the trials in ``trials`` (arrays leading with the trial axis).

    Each trial depends only on (cfg, its index, cfg.seed), so any split of the index range,
    run anywhere, concatenates to the same arrays. The paper's learner choosing every
    iteration runs on the fused kernel; every other configuration on
    :class:`~wlps.search.selecting.BatchedSelectingWLPS` (the same noise either way).
    """
    if cfg.learner != "paper" or cfg.select_every != 1:
        idx = list(trials)
        parts = []
        for lo in range(0, len(idx), chunk_size):
            parts.append(_batched_trials(cfg, idx[lo: lo + chunk_size]))
            if progress is not None:
                progress(len(parts[-1]["trial"]))
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    rec = run_lqg_chains(
        cfg.task, _chains(cfg), trials=trials, n_iter=cfg.iterations, n_samples=cfg.samples,
        beta=cfg.beta, variance=cfg.variance, seed=cfg.seed,
        negative_weights=cfg.negative_weights, progress=progress, chunk_size=chunk_size,
        n_threads=n_threads,
    )
    sel, failed, stop = _selected(cfg, rec)
    alive = rec.chosen >= 0
    final = rec.theta[:, :, -1, :]
    return _per_trial(cfg, rec.trial_indices, sel, failed, stop, rec.status, final,
                      neg_samples=(alive & (rec.qmin < 0)).sum(axis=(1, 2)),
                      alive_samples=alive.sum(axis=(1, 2)), resets=rec.nreset.sum(axis=(1, 2)))


def _per_trial(cfg, trial, sel, failed, stop, status, final, **counts) -> dict:
    """The per-trial arrays of both paths. ``final`` (T, C, K+1): each chain's final policy."""
    out = {"trial": np.asarray(trial, dtype=np.int64), **counts}
    out["theta1_final"] = final[:, :, 1].copy()  # a copy: a view would keep all of theta alive
    for arm in ("ic", "wll"):
        ci = 0 if (cfg.reading == "b" or arm == "ic") else 1
        st = status if cfg.reading == "b" else status[:, [ci]]
        out[f"sel_{arm}"] = sel[arm].astype(np.int8)
        out[f"failed_{arm}"] = failed[arm]
        out[f"stop_{arm}"] = stop[arm].astype(np.int64)
        out[f"stopped_by_{arm}"] = np.stack([(st == s).any(axis=1) for s in (1, 2, 3)], axis=1)
        if cfg.reading == "a":
            out[f"final_{arm}"] = final[:, ci, :].copy()
        else:  # the arm's policy is its last winner's chain
            win = np.searchsorted(np.asarray(cfg.orders), np.maximum(sel[arm][:, -1], cfg.orders[0]))
            out[f"final_{arm}"] = final[np.arange(final.shape[0]), win, :].copy()
    return out


def _batched_trials(cfg: Figure1Config, trials) -> dict:
    """``figure1_trials`` on :class:`BatchedSelectingWLPS` chains: every chain of a trial on the
    trial's noise (common random numbers), sampled by :meth:`LQGTask.rollout` as in the kernel."""
    from ..search.batched import trial_noise
    from ..search.selecting import BatchedSelectingWLPS

    T, I, n = len(trials), cfg.iterations, cfg.samples
    K = max(cfg.orders)
    learner = None if cfg.learner == "paper" else "proximal"
    start = np.tile(np.asarray(cfg.start, dtype=float), (T, 1))
    kw = dict(n_iter=I, beta=cfg.beta, variance=cfg.variance, weights=cfg.weights,
              negative_weights=cfg.negative_weights, learner=learner, select_every=cfg.select_every)
    if cfg.reading == "a":
        chains = [BatchedSelectingWLPS(start, cfg.orders, criterion=c, **kw) for c in ("ic", "wll")]
    else:
        chains = [BatchedSelectingWLPS(np.pad(start, ((0, 0), (0, max(0, k + 1 - start.shape[1])))),
                                       (k,), criterion="ic", **kw) for k in cfg.orders]
    C = len(chains)
    Z = np.empty((T, I, 2 * n + 1))
    for b, i in enumerate(trials):
        trial_noise(cfg.seed, i, I, n, out=Z[b])
    alive = np.ones((C, T), dtype=bool)
    status = np.zeros((T, C), dtype=np.int64)
    stop_iter = np.full((T, C), I, dtype=np.int64)
    chosen = np.full((T, C, I), -1, dtype=np.int64)
    qmin = np.zeros((T, C, I))
    resets = np.zeros(T, dtype=np.int64)
    x = [None] * C
    sigma_u = float(np.sqrt(cfg.variance))
    for t in range(I):
        for c, m in enumerate(chains):
            x0 = x[c] if (cfg.task.carry_over and t > 0) else None
            X, U, R, xn, nres, div = cfg.task.rollout(m.propose()[:, 0], Z[:, t], x0, sigma_u=sigma_u)
            now = alive[c].copy()
            newly = now & div
            status[newly, c], stop_iter[newly, c] = 1, t
            now &= ~div
            X, U, R = (np.where(now[:, None], a, 0.0) for a in (X, U, R))
            # a stopped trial gets a benign record (zero states, unit rewards) that is never used
            ok = m.update(X, U, R + np.where(now, 0.0, 1.0)[:, None], now)
            failed = now & ~ok
            qm = m.qmin[-1]
            status[failed, c] = np.where(qm[failed] < 0, 2, 3)
            stop_iter[failed, c] = t
            alive[c] = ok
            chosen[ok, c, t] = np.asarray(m.orders)[m.cur[ok]]
            qmin[:, c, t] = np.where(now, qm, 0.0)
            resets += np.where(now, nres, 0)
            x[c] = np.where(ok, xn, 0.0)
    final = np.zeros((T, C, K + 1))
    for c, m in enumerate(chains):
        est = m.estimate()
        final[:, c, : est.shape[1]] = est
    if cfg.reading == "a":
        sel = {"ic": chosen[:, 0, :], "wll": chosen[:, 1, :]}
        failed = {"ic": status[:, 0] != 0, "wll": status[:, 1] != 0}
        stop = {"ic": stop_iter[:, 0], "wll": stop_iter[:, 1]}
    else:
        orders = np.asarray(cfg.orders)
        llf = np.stack([np.stack(m.llf, axis=1) for m in chains], axis=-1)  # (T, I, C)
        qsum = np.stack([np.stack(m.qsum, axis=1) for m in chains], axis=-1)
        ok = np.moveaxis(chosen, 1, -1) >= 0
        sel = {}
        for arm in ("ic", "wll"):
            sc = chain_scores(llf, orders + 1, n, qsum, ok, arm, cfg.weights)
            sc = _window_sums(sc, cfg.select_every)
            win = chain_winner(sc)
            sel[arm] = np.where(win >= 0, orders[np.maximum(win, 0)], -1)
        any_failed = (status != 0).any(axis=1)
        failed = {"ic": any_failed, "wll": any_failed}
        stop = {"ic": stop_iter.min(axis=1), "wll": stop_iter.min(axis=1)}
    alive_s = chosen >= 0
    return _per_trial(cfg, trials, sel, failed, stop, status, final,
                      neg_samples=(alive_s & (qmin < 0)).sum(axis=(1, 2)),
                      alive_samples=alive_s.sum(axis=(1, 2)), resets=resets)


def _window_sums(scores, w: int):
    """Scores summed over the last ``w`` iterations (axis -2), as SelectingWLPS does."""
    if w == 1:
        return scores
    c = np.cumsum(np.where(np.isfinite(scores), scores, -np.inf), axis=-2)
    out = c.copy()
    out[..., w:, :] = c[..., w:, :] - c[..., :-w, :]
    return out


def summarize_figure1(cfg: Figure1Config, per_trial: dict, wall_s: float) -> dict:
    """The figure1.json data from per-trial arrays (of all trials, in index order)."""
    T = per_trial["trial"].shape[0]
    arms = {}
    for arm in ("ic", "wll"):
        sel, failed, stop = per_trial[f"sel_{arm}"], per_trial[f"failed_{arm}"], per_trial[f"stop_{arm}"]
        last = sel[:, -1]
        counts = {str(k): int(((last == k) & ~failed).sum()) for k in cfg.orders}
        arms[arm] = {
            "counts": counts,
            "diverged": int(failed.sum()),
            "k1_share": counts.get("1", 0) / T,
            "mode": (int(max(cfg.orders, key=lambda k: counts[str(k)]))
                     if sum(counts.values()) else None),
            "frequency_by_iteration": [{str(k): float(np.mean(sel[:, t] == k)) for k in cfg.orders}
                                       for t in range(cfg.iterations)],
            "diverged_by_iteration": [int(((stop <= t) & failed).sum()) for t in range(cfg.iterations)],
            "stopped_by": {STATUS[s]: int(per_trial[f"stopped_by_{arm}"][:, s - 1].sum()) for s in (1, 2, 3)},
            "frac_within_1pct": _frac_within_1pct(cfg, per_trial[f"final_{arm}"], failed),
        }
    n_chains = per_trial["theta1_final"].shape[1]
    steps = T * cfg.iterations * cfg.samples * n_chains
    alive = int(per_trial["alive_samples"].sum())
    ci_wll = 1 if cfg.reading == "a" else 0
    return {
        "config": cfg.to_dict(),
        "arms": arms,
        "diverged_rate": max(arms["ic"]["diverged"], arms["wll"]["diverged"]) / T,
        "share_samples_with_negative_weights": int(per_trial["neg_samples"].sum()) / alive if alive else 0.0,
        "resets_per_sample": float(per_trial["resets"].sum() / (T * n_chains * cfg.iterations)),
        "final_theta1_median": {"ic": float(np.median(per_trial["theta1_final"][:, 0])),
                                "wll": float(np.median(per_trial["theta1_final"][:, ci_wll]))},
        "timings": {"wall_s": wall_s, "env_steps": steps, "env_steps_per_s": steps / wall_s},
    }


def _frac_within_1pct(cfg: Figure1Config, final, failed) -> float:
    """Share of all trials whose final policy's mean-policy cost on the pure LQG is within 1 % of
    the optimum: analytic for a linear policy, Monte Carlo for higher orders (5000 steps seeded
    by ``cfg.seed``, common random numbers with the optimum: its standard error is ~5e-5 for a
    near-optimal policy and ~2e-3 at the 1 % line, 0.004); a stopped trial is not within."""
    from ..envs import lqg_truth

    opt = lqg_truth.optimal_params(cfg.beta)
    tol = 0.01 * lqg_truth.mean_policy_cost(opt[0], opt[1])
    linear = np.all(final[:, 2:] == 0.0, axis=1)
    ex = np.full(final.shape[0], np.inf)
    ex[linear] = lqg_truth.excess_mean_policy_cost(final[linear, 0], final[linear, 1], cfg.beta)
    if (~linear).any():
        ex[~linear] = lqg_truth.excess_mean_policy_cost_mc(final[~linear], cfg.beta, n_steps=5000,
                                                           burn_in=200, seed=cfg.seed)[0]
    return float(np.mean((ex <= tol) & ~failed))


def run_figure1(cfg: Figure1Config, progress=None, *, trials: range | None = None,
                chunk_size: int = 256) -> dict:
    """Run both arms; return the figure1.json data (counts, per-iteration frequencies, config).

    ``trials`` (default: all ``cfg.trials``) and ``chunk_size`` change how the work is cut,
    never the result of a trial.
    """
    t0 = time.perf_counter()
    idx = trials if trials is not None else range(cfg.trials)
    per_trial = figure1_trials(cfg, idx, chunk_size=chunk_size, progress=progress)
    return summarize_figure1(cfg, per_trial, time.perf_counter() - t0)


#: The sensitivity table of docs/figure1.md: (label, changes to the default config).
SENSITIVITY_ROWS = (
    ("default: reading (a), normalized IC, |x| <= 5, |u| <= 5, c = 50", {}),
    ("raw IC (eq. 12 literally)", {"weights": "raw"}),
    ("reading (b): independent chains", {"reading": "b"}),
    ("reading (b), raw IC", {"reading": "b", "weights": "raw"}),
    ("no reset bound (action bound kept)", {"task.reset_bound": None}),
    ("no action bound (reset bound kept)", {"task.action_bound": None}),
    ("no bounds: the pure LQG", {"task.reset_bound": None, "task.action_bound": None}),
    ("reading (b), no bounds", {"reading": "b", "task.reset_bound": None, "task.action_bound": None}),
    ("reading (b), reset bound only, c = 10", {"reading": "b", "task.action_bound": None,
                                               "task.reward_offset": 10.0}),
    ("c = 5", {"task.reward_offset": 5.0}),
    ("c = 20", {"task.reward_offset": 20.0}),
    ("c = 100", {"task.reward_offset": 100.0}),
)


def _apply(cfg: Figure1Config, changes: dict) -> Figure1Config:
    task_changes = {k[5:]: v for k, v in changes.items() if k.startswith("task.")}
    top = {k: v for k, v in changes.items() if not k.startswith("task.")}
    return replace(cfg, task=replace(cfg.task, **task_changes), **top)


def run_sensitivity(base: Figure1Config, rows=SENSITIVITY_ROWS, progress=None) -> list[dict]:
    """One Figure 1 run per row; each row gives the IC's and WLL's k = 1 share and divergence."""
    out = []
    for label, changes in rows:
        cfg = _apply(base, changes)
        d = run_figure1(cfg)
        out.append({
            "label": label,
            "changes": changes,
            "ic_k1_share": d["arms"]["ic"]["k1_share"],
            "wll_k1_share": d["arms"]["wll"]["k1_share"],
            "ic_mode": d["arms"]["ic"]["mode"],
            "wll_mode": d["arms"]["wll"]["mode"],
            "ic_counts": d["arms"]["ic"]["counts"],
            "wll_counts": d["arms"]["wll"]["counts"],
            "diverged_rate": d["diverged_rate"],
            "ic_diverged_rate": d["arms"]["ic"]["diverged"] / cfg.trials,
            "wll_diverged_rate": d["arms"]["wll"]["diverged"] / cfg.trials,
            "share_samples_with_negative_weights": d["share_samples_with_negative_weights"],
            "wall_s": d["timings"]["wall_s"],
        })
        if progress is not None:
            progress(1)
    return out
