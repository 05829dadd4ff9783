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

from .._validation import Interval, OneOf, ParameterError, check
from ..envs.lqg import STATUS, LQGTask
from ..search.batched import ChainSpec, run_lqg_chains
from ..search.selecting import chain_scores, chain_winner

__all__ = ["Figure1Config", "run_figure1", "figure1_trials", "summarize_figure1", "run_sensitivity",
           "SENSITIVITY_ROWS"]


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
    - start (0, -0.5) for every order, state carried over, x_1 ~ N(0, 1).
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
    task: LQGTask = field(default_factory=_default_task)

    def __post_init__(self):
        check("trials", self.trials, Interval(1, None, integer=True))
        check("iterations", self.iterations, Interval(1, None, integer=True))
        check("samples", self.samples, Interval(2, None, integer=True))
        check("beta", self.beta, Interval(0.0, 1.0, closed="left"))
        check("reading", self.reading, OneOf(("a", "b")))
        check("weights", self.weights, OneOf(("raw", "normalized")))
        check("seed", self.seed, Interval(0, None, integer=True))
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
    run anywhere, concatenates to the same arrays.
    """
    rec = run_lqg_chains(
        cfg.task, _chains(cfg), trials=trials, n_iter=cfg.iterations, n_samples=cfg.samples,
        beta=cfg.beta, variance=cfg.variance, seed=cfg.seed,
        negative_weights=cfg.negative_weights, progress=progress, chunk_size=chunk_size,
        n_threads=n_threads,
    )
    sel, failed, stop = _selected(cfg, rec)
    out = {"trial": np.asarray(rec.trial_indices, dtype=np.int64)}
    alive = rec.chosen >= 0
    out["neg_samples"] = (alive & (rec.qmin < 0)).sum(axis=(1, 2))
    out["alive_samples"] = alive.sum(axis=(1, 2))
    out["resets"] = rec.nreset.sum(axis=(1, 2))
    out["theta1_final"] = rec.theta[:, :, -1, 1].copy()  # a copy: a view would keep all of theta alive
    for arm in ("ic", "wll"):
        ci = 0 if (cfg.reading == "b" or arm == "ic") else 1
        st = rec.status if cfg.reading == "b" else rec.status[:, [ci]]
        out[f"sel_{arm}"] = sel[arm].astype(np.int8)
        out[f"failed_{arm}"] = failed[arm]
        out[f"stop_{arm}"] = stop[arm].astype(np.int64)
        out[f"stopped_by_{arm}"] = np.stack([(st == s).any(axis=1) for s in (1, 2, 3)], axis=1)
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
