"""Algorithm 1 (WLPS) at the paper's scale on its LQG: learning curves against the analytic optimum."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .._validation import Interval, check, check_beta
from ..envs import lqg_truth
from ..envs.lqg import STATUS, LQGTask
from ..search.batched import ChainSpec, run_lqg_chains

__all__ = ["LearnConfig", "run_learn", "learn_trials", "summarize_learn"]


@dataclass(frozen=True)
class LearnConfig:
    """Everything a ``wlps learn`` run depends on (recorded in its JSON).

    ``start`` is the initial (theta_0, theta_1, ...): the paper does not give one; -0.5 is a
    stabilising gain away from the optimum (-0.615), so learning has somewhere to go.
    """

    trials: int = 1000
    iterations: int = 200
    samples: int = 200
    beta: float = 0.99
    order: int = 1
    start: tuple = (0.0, -0.5)
    variance: float = 0.5
    seed: int = 0
    negative_weights: str = "allow"
    task: LQGTask = field(default_factory=LQGTask)

    def __post_init__(self):
        check("trials", self.trials, Interval(1, None, integer=True))
        check("iterations", self.iterations, Interval(1, None, integer=True))
        check("samples", self.samples, Interval(2, None, integer=True))
        check_beta(self.beta)
        check("order", self.order, Interval(1, 10, integer=True))
        check("seed", self.seed, Interval(0, None, integer=True))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["task"] = self.task.to_dict()
        return d


def _quantiles(a, qs=(0.05, 0.25, 0.5, 0.75, 0.95)):
    return {f"q{int(q * 100):02d}": float(np.quantile(a, q)) for q in qs}


def learn_trials(config: LearnConfig, trials: range, *, chunk_size: int = 256,
                 n_threads: int | None = None, progress=None) -> dict:
    """Per-trial arrays of the trials in ``trials`` (any split concatenates to the same)."""
    rec = run_lqg_chains(
        config.task,
        [ChainSpec(start=tuple(config.start), orders=(config.order,))],
        trials=trials, n_iter=config.iterations, n_samples=config.samples,
        beta=config.beta, variance=config.variance, seed=config.seed,
        negative_weights=config.negative_weights, progress=progress, chunk_size=chunk_size,
        n_threads=n_threads,
    )
    return {
        "trial": np.asarray(rec.trial_indices, dtype=np.int64),
        "theta": rec.theta[:, 0, :, :2].copy(),  # (T, I+1, 2): theta_0, theta_1
        "status": rec.status[:, 0],
        "stop_iter": rec.stop_iter[:, 0],
        "neg_samples": (rec.qmin[:, 0] < 0).sum(axis=1),
        "resets": rec.nreset[:, 0].sum(axis=1),
    }


def summarize_learn(config: LearnConfig, per_trial: dict, wall: float) -> dict:
    """The learn.json data from the per-trial arrays of all trials."""
    theta = per_trial["theta"]
    status = per_trial["status"]
    opt = lqg_truth.optimal_params(config.beta)
    c = config.task.reward_offset
    su2, sw2 = config.variance, config.task.sigma_w2
    opt_cost = float(lqg_truth.mean_policy_cost(opt[0], opt[1], sigma_w2=sw2))
    excess = lqg_truth.excess_mean_policy_cost(theta[..., 0], theta[..., 1], config.beta, sigma_w2=sw2)
    curve = []
    for it in range(theta.shape[1]):
        t1 = theta[:, it, 1]
        curve.append({
            "iteration": it,
            "theta1_median": float(np.median(t1)),
            "theta1_q25": float(np.quantile(t1, 0.25)),
            "theta1_q75": float(np.quantile(t1, 0.75)),
            "theta0_median": float(np.median(theta[:, it, 0])),
            "excess_cost_median": float(np.median(excess[:, it])),
            "excess_cost_q25": float(np.quantile(excess[:, it], 0.25)),
            "excess_cost_q75": float(np.quantile(excess[:, it], 0.75)),
            "unstable_share": float(np.mean(~np.isfinite(excess[:, it]))),
        })
    final1 = theta[:, -1, 1]
    ok = status == 0
    T = theta.shape[0]
    steps = T * config.iterations * config.samples
    return {
        "config": config.to_dict(),
        "optimum": {
            "theta0": float(opt[0]),
            "theta1": float(opt[1]),
            "eta": float(lqg_truth.stationary_reward(opt[0], opt[1], c, sigma_u2=su2, sigma_w2=sw2)),
            "mean_policy_cost": opt_cost,
            "gain_K": float(-opt[1]),
        },
        "final": {
            "theta0": theta[:, -1, 0].tolist(),
            "theta1": final1.tolist(),
            "status": [STATUS[int(s)] for s in status],
            "stop_iter": per_trial["stop_iter"].tolist(),
        },
        "summary": {
            "theta1": _quantiles(final1),
            "theta1_ok_trials": _quantiles(final1[ok]) if ok.any() else None,
            "abs_gain_error_median": float(np.median(np.abs(final1 - opt[1]))),
            "frac_within_1pct": float(np.mean(excess[:, -1] <= 0.01 * opt_cost)),
            "stops": {STATUS[k]: int((status == k).sum()) for k in STATUS},
            "share_samples_with_negative_weights": float(per_trial["neg_samples"].sum() / (T * config.iterations)),
            "resets_per_sample": float(per_trial["resets"].sum() / (T * config.iterations)),
        },
        "curve": curve,
        "timings": {
            "wall_s": wall,
            "env_steps": steps,
            "env_steps_per_s": steps / wall,
        },
    }


def run_learn(config: LearnConfig, progress=None) -> dict:
    """Run ``config.trials`` independent WLPS chains; return the learn.json data."""
    t0 = time.perf_counter()
    per_trial = learn_trials(config, range(config.trials), progress=progress)
    return summarize_learn(config, per_trial, time.perf_counter() - t0)
