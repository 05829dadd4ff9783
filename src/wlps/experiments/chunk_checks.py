"""What a stored chunk of an experiment can hold: its arrays' schema and their value ranges.

A chunk whose SHA-256 matches chunks.json may still have been edited (with chunks.json edited
to match). :class:`wlps.store.ChunkStore` therefore also checks each chunk against the schema
derived here from the config (names, dtypes, per-trial shapes; also the limit on each member's
size before anything is decompressed) and against the values no run can produce: an order
outside the candidates, counts that do not add up to the trials, a stop code that does not
exist, NaN where a trial that did not stop has a policy. An edit that keeps every value
possible (moving trials from k=1 to k=3) is not detectable without recomputing the trials.

The rules mirror the arrays built by :func:`wlps.experiments.figure1.figure1_trials`,
:func:`wlps.experiments.learn.learn_trials` and :func:`wlps.training.sweeps.gym_trials` (a
seed of ``wlps run --seeds``: its model index, winners and stop code in range, its parameters
finite for exactly the final model's size); tests/test_store.py and tests/test_failures.py run
them on real output.
"""

from __future__ import annotations

import numpy as np

__all__ = ["chunk_rules"]

_I8, _F8, _B1, _INT8 = (np.dtype(t).str for t in (np.int64, np.float64, np.bool_, np.int8))


def chunk_rules(fn, config):
    """``(schema, check_values)`` for the chunks of ``fn`` run on ``config``, or ``(None, None)``
    for a trial function without rules (then the schema recorded in chunks.json is used).

    ``schema`` maps each array name to ``[dtype string, per-trial shape]``; ``check_values``
    takes the arrays of one chunk and returns why they are impossible, or None.
    """
    rules = _RULES.get(f"{fn.__module__}.{fn.__qualname__}")
    if rules is None:
        return None, None
    schema, values = rules
    return (None if schema is None else schema(config)), (lambda arrays: values(config, arrays))


def _figure1_schema(cfg) -> dict:
    n_chains = 2 if cfg.reading == "a" else len(cfg.orders)
    s = {"trial": [_I8, []], "neg_samples": [_I8, []], "alive_samples": [_I8, []],
         "resets": [_I8, []], "theta1_final": [_F8, [n_chains]]}
    for arm in ("ic", "wll"):
        s.update({f"sel_{arm}": [_INT8, [cfg.iterations]], f"failed_{arm}": [_B1, []],
                  f"stop_{arm}": [_I8, []], f"stopped_by_{arm}": [_B1, [3]],
                  f"final_{arm}": [_F8, [max(cfg.orders) + 1]]})
    return s


def _stops(name, stop, stopped, n_iter) -> str | None:
    """A trial that did not stop ran every iteration; one that did stopped before the last."""
    if np.any(stop[~stopped] != n_iter):
        return f"{name}: a trial that did not stop has a stop iteration other than {n_iter}"
    if np.any((stop[stopped] < 0) | (stop[stopped] >= n_iter)):
        return f"{name}: a stopped trial has a stop iteration outside [0, {n_iter})"
    return None


def _figure1_values(cfg, a) -> str | None:
    orders = np.asarray(cfg.orders)
    n_chains = a["theta1_final"].shape[1]
    for arm in ("ic", "wll"):
        sel, failed = a[f"sel_{arm}"], a[f"failed_{arm}"]
        bad = ~np.isin(sel, orders) & (sel != -1)
        if bad.any():
            return (f"sel_{arm} holds the order {int(sel[bad][0])}, not one of the candidates "
                    f"{cfg.orders} (or -1 after a stop)")
        # every trial is counted once: under its last order, or as diverged
        if np.any(sel[~failed] == -1) or np.any(sel[failed, -1] != -1):
            return (f"sel_{arm} and failed_{arm} disagree: the counts and the diverged trials do "
                    f"not add up to the {len(failed)} trials")
        if why := _stops(f"stop_{arm}", a[f"stop_{arm}"], failed, cfg.iterations):
            return why
        by = a[f"stopped_by_{arm}"]
        if np.any(by[~failed]) or not np.all(by[failed].any(axis=1)):
            return f"stopped_by_{arm} and failed_{arm} disagree"
        if not np.all(np.isfinite(a[f"final_{arm}"][~failed])):
            return f"final_{arm} holds NaN or inf for a trial that did not stop"
    ok = ~(a["failed_ic"] | a["failed_wll"])
    if not np.all(np.isfinite(a["theta1_final"][ok])):
        return "theta1_final holds NaN or inf for a trial that did not stop"
    neg, alive = a["neg_samples"], a["alive_samples"]
    if np.any(neg < 0) or np.any(neg > alive) or np.any(alive > n_chains * cfg.iterations) \
            or np.any(a["resets"] < 0):
        return "neg_samples, alive_samples or resets are outside 0 <= neg <= alive <= chains x iterations"
    return None


def _learn_schema(cfg) -> dict:
    return {"trial": [_I8, []], "theta": [_F8, [cfg.iterations + 1, 2]], "status": [_I8, []],
            "stop_iter": [_I8, []], "neg_samples": [_I8, []], "resets": [_I8, []]}


def _learn_values(cfg, a) -> str | None:
    from ..envs.lqg import STATUS

    status = a["status"]
    if not np.all(np.isin(status, list(STATUS))):
        return f"status holds {int(status[~np.isin(status, list(STATUS))][0])}, not a stop code {sorted(STATUS)}"
    stopped = status != 0
    if why := _stops("stop_iter", a["stop_iter"], stopped, cfg.iterations):
        return why
    if not np.all(np.isfinite(a["theta"][~stopped])):
        return "theta holds NaN or inf for a trial that did not stop"
    if np.any((a["neg_samples"] < 0) | (a["neg_samples"] > cfg.iterations)) or np.any(a["resets"] < 0):
        return f"neg_samples is outside [0, {cfg.iterations}] or resets is negative"
    return None


def _gym_values(sweep, a) -> str | None:
    """The values no seed of :func:`~wlps.training.sweeps.gym_trials` can hold (its
    shapes depend on the first batch, so the recorded schema is checked, not one derived)."""
    from ..features.maps import family_sizes
    from .. import training as gr

    run = sweep.run
    n_cand = len(family_sizes(run.features, None))
    I = run.iterations
    for name in ("trial", "seed", "model_index", "stop", "winners", "env_steps", "params", "returns",
                 "first_states", "eval_returns", "eval_steps", "wall_s"):
        if name not in a:
            return f"it lacks the array {name!r}"
    for j, t in enumerate(a["trial"]):
        i, k = int(t), int(a["model_index"][j])
        if not 0 <= i < len(sweep.seeds) or int(a["seed"][j]) != sweep.seeds[i]:
            return f"seed holds {int(a['seed'][j])}, not the seed {sweep.seeds[i] if 0 <= i < len(sweep.seeds) else '?'} of trial {i}"
        if not 0 <= k < n_cand:
            return f"model_index holds {k}, not one of the {n_cand} candidates"
        if not 0 <= int(a["stop"][j]) < len(gr.sweeps._STOPS):
            return f"stop holds {int(a['stop'][j])}, not a stop code in [0, {len(gr.sweeps._STOPS)})"
        w, steps = np.asarray(a["winners"][j]), np.asarray(a["env_steps"][j])
        if w.shape != (I,) or np.any((w < -1) | (w >= n_cand)):
            return f"winners holds a model outside [-1, {n_cand})"
        done = steps >= 0
        n = int(done.sum())
        if n < 1 or not done[:n].all() or np.any(steps[n:] != -1) or np.any(np.diff(steps[:n]) < 0):
            return "env_steps is not a non-decreasing count followed by the -1 padding"
        if np.any(np.isinf(a["returns"][j])) or not np.all(np.isnan(a["returns"][j][n:])):
            return "returns holds inf, or a number in the padding"
        if not np.all(np.isfinite(a["first_states"][j])):
            return "first_states holds NaN or inf"
        if not np.all(np.isfinite(a["eval_returns"][j])) or int(a["eval_steps"][j]) < a["eval_returns"][j].size:
            return "eval_returns holds NaN or inf, or eval_steps is fewer than the episodes"
        if not (np.isfinite(a["wall_s"][j]) and a["wall_s"][j] >= 0):
            return "wall_s is not a finite time"
        p = np.asarray(a["params"][j], dtype=float)
        if j == 0:
            kind, _, act = gr.check_task(run)  # builds one env to read its spaces
        cfg = run.with_seed(sweep.seeds[i])
        m = gr.candidate_models(cfg, a["first_states"][j], kind, act)[1][k].n_params
        if p.size < m or not np.all(np.isfinite(p[:m])) or not np.all(np.isnan(p[m:])):
            return (f"params is not {m} finite values (the final model's) followed by the NaN padding; "
                    f"{int(np.sum(~np.isfinite(p[:m])))} of the {m} are NaN or inf")
    return None


_RULES = {
    "wlps.training.sweeps.gym_trials": (None, _gym_values),
    "wlps.experiments.figure1.figure1_trials": (_figure1_schema, _figure1_values),
    "wlps.experiments.learn.learn_trials": (_learn_schema, _learn_values),
}
