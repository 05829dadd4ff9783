"""Run records (run.json, the folder of one run), sweeps over seeds as trials of
:func:`wlps.experiments.runner.run_trials` (resumable chunks, any joblib backend), and the
summary across seeds (mean, interquartile mean, bootstrap interval)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._validation import Interval, ParameterError, check
from .config import GymRunConfig
from .evaluation import Evaluation
from .learners import candidate_models, controller_models
from .options import _option
from .policy_files import save_policy
from .task import check_task
from .trainer import GymRunResult, train


def method_label(config: dict) -> str:
    """What a run's config trains, in words (run.json's ``method``, the plot's title, the summary)."""
    if config.get("baseline"):
        return f"baseline {config['baseline']} (no selection: the first family)"
    if config.get("exploration") == "parameter":
        how = "race of the candidates on their own returns" if config.get("criterion") == "race" else "one model"
        return f"parameter-space WLPS (ours), {config['learner']} learner, {how}"
    if config.get("criterion") == "race":
        return f"learner {config['learner']}, race of the candidates on their own returns (ours)"
    return f"learner {config['learner']}, criterion {config['criterion']}"


def run_record(res: GymRunResult) -> dict:
    """The run.json data of one run."""
    sel = [res.names[w] if w >= 0 else None for w in res.winners]
    counts = {nm: int(np.sum(res.winners == i)) for i, nm in enumerate(res.names)}
    return {
        "env": res.config.env,
        "method": method_label(res.config.to_dict()),
        "config": res.config.to_dict(),
        "evaluation": res.evaluation.to_dict(),
        "samples": res.samples,
        "evaluation_steps": res.evaluation.steps,
        "final_model": res.model_name,
        "final_n_params": res.n_params[res.model_index],
        "stop_reason": res.stop_reason,
        "candidates": [{"name": nm, "n_params": m} for nm, m in zip(res.names, res.n_params)],
        "selected_counts": counts,
        "iterations": [{"iteration": t, "env_steps": int(s), "mean_episode_return": r,
                        "selected": nm} for t, (s, r, nm) in enumerate(zip(res.env_steps, res.returns, sel))],
        "wall_s": res.wall_s,
        **({"race": res.race.to_dict()} if res.race is not None else {}),
    }


@dataclass(frozen=True)
class SweepConfig:
    """A run at several seeds, one trial per seed (``wlps run --seeds``)."""

    run: GymRunConfig
    seeds: tuple

    def __post_init__(self):
        if not self.seeds:
            raise ParameterError("seeds must list at least one seed, e.g. 0-4.")
        for s in self.seeds:
            check("seed", s, Interval(0, None, integer=True))
        if len(set(self.seeds)) != len(self.seeds):
            raise ParameterError(f"seeds must be distinct; got {list(self.seeds)}.")

    def to_dict(self) -> dict:
        return {"run": self.run.to_dict(), "seeds": list(self.seeds)}


_STOPS = ("max_iter", "converged", "diverged", "negative_weights", "ill_conditioned", "running")


def gym_trials(config: SweepConfig, trials: range, *, n_threads=None) -> dict:
    """Per-trial arrays of the seeds ``config.seeds[i]``, ``i`` in ``trials`` (for
    :func:`~wlps.experiments.runner.run_trials`). Fixed shapes across seeds: iterations padded
    (NaN returns, winner -1, steps -1), parameters padded with NaN to the largest candidate
    with every feature column kept (how many a family keeps depends on the seed's first batch)."""
    out = []
    kind, _, act = check_task(config.run)
    for i in trials:
        res = train(config.run.with_seed(config.seeds[i]))
        I = config.run.iterations
        P = max(m.n_params for m in candidate_models(res.config, res.first_states, kind, act, keep_all=True)[1])
        pad = lambda a, v, dt: np.concatenate([a, np.full(I - a.size, v, dtype=dt)]).astype(dt)  # noqa: E731
        out.append({
            "trial": np.int64(i), "seed": np.int64(config.seeds[i]),
            "returns": pad(res.returns, np.nan, float), "winners": pad(res.winners, -1, np.int64),
            "env_steps": pad(res.env_steps, -1, np.int64),
            "params": np.concatenate([res.params, np.full(P - res.params.size, np.nan)]),
            "model_index": np.int64(res.model_index), "first_states": res.first_states,
            "stop": np.int64(_STOPS.index(res.stop_reason)), "wall_s": np.float64(res.wall_s),
            "eval_returns": res.evaluation.returns, "eval_steps": np.int64(res.evaluation.steps),
            **(_race_arrays(res.race, I) if res.race is not None else {}),
        })
    return {k: np.stack([o[k] for o in out]) for k in out[0]}


def _race_arrays(rec, I: int) -> dict:
    """A :class:`~wlps.search.race.RaceRecord` as fixed-shape arrays of one trial (rounds
    padded to ``I`` with NaN, -1)."""
    from ..search.race import DROP_REASONS

    R = rec.leader.size
    pad = lambda a, v, dt: np.concatenate([a, np.full((I - R,) + a.shape[1:], v, dtype=dt)]).astype(dt)  # noqa: E731
    return {"race_mean": pad(rec.mean, np.nan, float), "race_se": pad(rec.se, np.nan, float),
            "race_n": pad(rec.n, -1, np.int64), "race_steps": pad(rec.steps, -1, np.int64),
            "race_batch_return": pad(rec.batch_return, np.nan, float),
            "race_leader": pad(rec.leader, -1, np.int64), "race_dropped_round": rec.dropped_round,
            "race_dropped_reason": np.array([DROP_REASONS.index(w) for w in rec.dropped_reason], dtype=np.int64),
            "race_dropped_steps": rec.dropped_steps, "race_decided": np.int64(rec.decided_steps),
            "race_winner": np.int64(rec.winner), "race_z": np.float64(rec.z), "race_delta": np.float64(rec.delta),
            **_probe_arrays(rec)}


def _probe_arrays(rec) -> dict:
    """The deadline probe's part of a race record (``race_probed`` False: none ran)."""
    K, probed = len(rec.names), rec.probe_mean is not None
    return {"race_probed": np.bool_(probed),
            "race_probe_mean": rec.probe_mean if probed else np.full(K, np.nan),
            "race_probe_se": rec.probe_se if probed else np.full(K, np.nan),
            "race_probe_n": rec.probe_n if probed else np.zeros(K, dtype=np.int64),
            "race_probe_steps": np.int64(rec.probe_steps), "race_probe_batches": np.int64(rec.probe_batches)}


def _race_from_arrays(names, a: dict, i: int, rule: str):
    from ..search.race import DROP_REASONS, RaceRecord

    R = int(np.sum(a["race_leader"][i] >= 0))
    return RaceRecord(tuple(names), a["race_mean"][i][:R], a["race_se"][i][:R], a["race_n"][i][:R],
                      a["race_steps"][i][:R], a["race_batch_return"][i][:R], a["race_leader"][i][:R],
                      np.asarray(a["race_dropped_round"][i]),
                      tuple(DROP_REASONS[int(c)] for c in a["race_dropped_reason"][i]),
                      np.asarray(a["race_dropped_steps"][i]), int(a["race_decided"][i]), int(a["race_winner"][i]),
                      float(a["race_z"][i]), float(a["race_delta"][i]), rule,
                      *((np.asarray(a["race_probe_mean"][i], dtype=float), np.asarray(a["race_probe_se"][i], dtype=float),
                         np.asarray(a["race_probe_n"][i], dtype=np.int64)) if bool(a["race_probed"][i])
                        else (None, None, None)),
                      int(a["race_probe_steps"][i]), int(a["race_probe_batches"][i]))


def result_from_arrays(cfg: GymRunConfig, a: dict, i: int) -> GymRunResult:
    """Trial ``i`` of :func:`gym_trials` arrays as a :class:`GymRunResult` (the candidates
    rebuilt from its first states, exactly as :func:`train` built them)."""
    kind, _, act = check_task(cfg)
    names, models = candidate_models(cfg, a["first_states"][i], kind, act)
    if cfg.exploration == "parameter" or cfg.baseline is not None:
        models = controller_models(models)  # as train_parameter and train_baseline act
    k = int(a["model_index"][i])
    n = int(np.sum(a["env_steps"][i] >= 0))
    ev = Evaluation(np.asarray(a["eval_returns"][i], dtype=float), int(a["eval_steps"][i]),
                    cfg.eval_seed, cfg.stochastic)
    return GymRunResult(cfg, names, tuple(m.n_params for m in models), k, models[k],
                        np.asarray(a["params"][i][: models[k].n_params], dtype=float),
                        np.asarray(a["returns"][i][:n], dtype=float), np.asarray(a["winners"][i][:n]),
                        np.asarray(a["env_steps"][i][:n]), np.asarray(a["first_states"][i]),
                        _STOPS[int(a["stop"][i])], ev, float(a["wall_s"][i]),
                        race=_race_from_arrays(names, a, i, _option(cfg, "race_rule")) if "race_leader" in a else None)


def seed_statistics(means, *, confidence: float = 0.95, seed: int = 0) -> dict:
    """Across-seed statistics of per-seed mean returns: the mean, the interquartile mean (the
    mean of the middle 50 %, ``scipy.stats.trim_mean(x, 0.25)``, rliable's IQM) and a
    percentile-bootstrap confidence interval of the mean (``scipy.stats.bootstrap``, 9999
    resamples from ``default_rng(seed)``; None with fewer than 2 seeds)."""
    from scipy import stats

    x = np.asarray(means, dtype=float)
    out = {"mean": float(x.mean()), "iqm": float(stats.trim_mean(x, 0.25)), "min": float(x.min()),
           "max": float(x.max()), "n_seeds": int(x.size), "confidence": confidence, "ci": None}
    if x.size >= 2 and np.ptp(x) > 0:
        ci = stats.bootstrap((x,), np.mean, confidence_level=confidence, n_resamples=9999, method="percentile",
                             rng=np.random.default_rng(seed)).confidence_interval
        out["ci"] = [float(ci.low), float(ci.high)]
    elif x.size >= 2:
        out["ci"] = [float(x[0]), float(x[0])]
    return out


def summary_table(records: list[dict]) -> tuple[dict, str]:
    """summary.json data and summary.md text across the seeds' run records: the per-seed
    table, then the mean, IQM and a bootstrap interval of the mean across seeds
    (:func:`seed_statistics`); for a race, how often each candidate won and the env steps the
    race spent before one was left."""
    rows = []
    for r in records:
        e = r["evaluation"]
        race = r.get("race")
        rows.append({"seed": r["config"]["seed"], "mean_return": e["mean_return"], "std_return": e["std_return"],
                     "episodes": e["episodes"], "samples": r["samples"], "final_model": r["final_model"],
                     "selected_counts": r["selected_counts"], "stop_reason": r["stop_reason"],
                     "wall_s": r["wall_s"],
                     **({"race_decided_at_env_steps": race["decided_at_env_steps"]} if race else {})})
    means = np.array([r["mean_return"] for r in rows])
    stat = seed_statistics(means)
    data = {"env": records[0]["env"], "config": {**records[0]["config"], "seed": None},
            "seeds": [r["seed"] for r in rows], "rows": rows,
            "across_seeds": {"mean_of_means": stat["mean"], "iqm": stat["iqm"], "bootstrap_ci": stat["ci"],
                             "confidence": stat["confidence"], "min_mean": stat["min"], "max_mean": stat["max"],
                             "max_samples": max(r["samples"] for r in rows)}}
    c = records[0]["config"]
    lines = [f"# {data['env']}: {len(rows)} seeds", "",
             f"{method_label(c)}, features `{c['features']}`, "
             f"{c['iterations']} iterations x {c['samples']} samples, beta {c['beta']}, options {c['options']}; "
             f"evaluation: {rows[0]['episodes']} seeded episodes (eval seed {c['eval_seed']}, "
             f"{'stochastic' if c['stochastic'] else 'deterministic'} actions).", "",
             "| seed | mean ± sd | env steps | final model | selected (iterations) | stop | train s |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        sel = ", ".join(f"{k} x{v}" for k, v in r["selected_counts"].items() if v)
        lines.append(f"| {r['seed']} | {r['mean_return']:.1f} ± {r['std_return']:.1f} | {r['samples']} | "
                     f"{r['final_model']} | {sel} | {r['stop_reason']} | {r['wall_s']:.1f} |")
    a = data["across_seeds"]
    ci = (f"; {100 * a['confidence']:.0f} % bootstrap interval of the mean {a['bootstrap_ci'][0]:.1f} to "
          f"{a['bootstrap_ci'][1]:.1f}" if a["bootstrap_ci"] else "")
    lines += ["", f"Across seeds: mean of means {a['mean_of_means']:.1f}, IQM {a['iqm']:.1f}{ci}; lowest "
              f"{a['min_mean']:.1f}, highest {a['max_mean']:.1f}; at most {a['max_samples']} env steps.", ""]
    races = [r.get("race") for r in records]
    if all(races):
        won = {}
        for rc in races:
            won[rc["winner"]] = won.get(rc["winner"], 0) + 1
        spent = [rc["decided_at_env_steps"] for rc in races]
        data["race"] = {"winners": won, "decided_at_env_steps": spent}
        lines += [f"Race: won by {', '.join(f'{k} ({v} of {len(races)})' for k, v in won.items())}; one candidate "
                  f"left after {', '.join(str(v) if v >= 0 else 'never' for v in spent)} env steps.", ""]
    return data, "\n".join(lines)


#: The most seeds of one sweep (``wlps run --seeds``).
MAX_SEEDS = 100_000


def parse_seeds(text: str) -> tuple:
    """'0-4' -> (0, 1, 2, 3, 4); '0,3,7' -> (0, 3, 7) (:func:`wlps._validation.parse_int_list`,
    at most ``MAX_SEEDS``: each is a whole run)."""
    from .._validation import parse_int_list

    return parse_int_list("seeds", text, example="0-4", list_example="0,3,7", limit=MAX_SEEDS,
                          limit_why=" for a sweep (each is a whole run)")


def write_run(res: GymRunResult, folder) -> list:
    """Write run.json, policy.json and run.png of one run into ``folder``; return the paths.
    The figure is drawn from the saved run.json."""
    from ..plotting import plot_gym_run
    from ..store import read_json, write_json

    folder = Path(folder)
    run = write_json(folder / "run.json", run_record(res))
    pol = save_policy(folder / "policy.json", res.model, res.params, env=res.config.env,
                      model_name=res.model_name, evaluation=res.evaluation.to_dict() | {"returns": None},
                      **({"env_kwargs": res.config.env_kwargs} if res.config.env_kwargs else {}))
    plot_gym_run(read_json(run), folder / "run.png")
    return [run, pol, folder / "run.png"]


def run_sweep(sweep: SweepConfig, out, *, resume=False, overwrite=False, n_jobs=1, backend="sequential",
              address=None, progress=None, report=None) -> tuple[dict, str]:
    """All seeds of ``sweep`` as trials of :func:`~wlps.experiments.runner.run_trials` (one chunk
    per seed: resumable, any joblib backend), then one folder ``out/seed-S`` per seed and
    summary.json / summary.md across seeds. Returns the summary (data, markdown)."""
    from ..experiments.runner import run_trials
    from ..store import write_json, write_text

    out = Path(out)
    arrays = run_trials(gym_trials, sweep, len(sweep.seeds), chunk_size=1, out_dir=out, resume=resume,
                        overwrite=overwrite, n_jobs=n_jobs, backend=backend, address=address,
                        progress=progress, report=report)
    records = []
    for i, s in enumerate(sweep.seeds):
        res = result_from_arrays(sweep.run.with_seed(s), arrays, i)
        write_run(res, out / f"seed-{s}")
        records.append(run_record(res))
    data, md = summary_table(records)
    write_json(out / "summary.json", data)
    write_text(out / "summary.md", md)
    return data, md
