"""Command line: argparse -> config -> library call -> store.

Every input error prints one line ``wlps <command>: error: ...`` and exits with code 2, before
any work or any write; an environment failure (file system, cluster) prints one line and exits
with 1; an interrupt exits with 130 and says how to resume. ``--debug`` (or ``WLPS_DEBUG=1``)
shows the traceback instead.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings
from pathlib import Path

from ._validation import Interval, OneOf, ParameterError, WlpsError, check

# (the wlps command sets OPENBLAS_NUM_THREADS=1 before numpy loads: see wlps.__main__)

ENVS = ("lqg",)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints the usage too by default)
        self.exit(2, f"{self.prog}: error: {message}\n")


def _floats(text: str) -> tuple:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if not vals or not all(map(math.isfinite, vals)):  # a nan start failed inside the first trial
        raise argparse.ArgumentTypeError(
            f"expected comma-separated finite numbers such as '0,-0.5'; got {text!r}")
    return vals


def _opt_float(text: str):
    if text.lower() in ("none", "off"):
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'none'; got {text!r}") from None


def _progress(total: int, desc: str, *, every_s: float = 30.0, clock=time.monotonic):
    """A tqdm bar on a terminal; elsewhere (CI logs, a file) one line every ``every_s`` seconds,
    so a short run prints nothing and a long one is never silent for minutes. Returns
    (callback, close)."""
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=total, desc=desc, unit="trial", leave=False)
        return bar.update, bar.close
    t0 = clock()
    state = {"done": 0, "last": t0}

    def update(n=1):
        state["done"] += n
        now = clock()
        if now - state["last"] >= every_s:
            state["last"] = now
            print(f"{desc}: {state['done']}/{total} done ({100 * state['done'] / total:.0f} %) "
                  f"after {now - t0:.0f} s", file=sys.stderr, flush=True)

    return update, lambda: None


def _add_task_args(p, *, reset_default, offset_default):
    p.add_argument("--env", default="lqg", help="environment (only the paper's LQG: 'lqg')")
    p.add_argument("--reward-offset", type=float, default=offset_default, metavar="C",
                   help=f"the constant c in r = c - x^2 - u^2 (default {offset_default})")
    p.add_argument("--reset-bound", type=_opt_float, default=reset_default, metavar="B",
                   help=f"restart at N(0,1) when |x| > B; 'none' = pure LQG (default {reset_default})")
    p.add_argument("--initial-state", type=_floats, default=(0.0, 1.0), metavar="MEAN,SD",
                   help="x_1 ~ N(MEAN, SD^2) (default 0,1)")
    p.add_argument("--no-carry-over", action="store_true",
                   help="restart every iteration from x_1 instead of continuing the chain")
    p.add_argument("--negative-weights", default="allow", choices=("allow", "solve", "stop"),
                   help="a sample with Q_i < 0: solve eq. 7 while concave (allow), whenever it has a "
                        "root (solve), or stop the trial")


def _add_scale_args(p, out_default):
    p.add_argument("--trials", type=int, default=1000, help="independent trials (default 1000)")
    p.add_argument("--iterations", type=int, default=200, help="WLPS iterations (default 200)")
    p.add_argument("--samples", type=int, default=200, help="samples per iteration n (default 200)")
    p.add_argument("--seed", type=int, default=0, help="root seed of all trials (default 0)")
    p.add_argument("--beta", type=float, default=0.99, help="discount beta in [0, 1) (default 0.99)")
    p.add_argument("--out", type=Path, default=Path(out_default), help=f"output folder (default {out_default})")
    p.add_argument("--chunk-size", type=int, default=250,
                   help="trials per stored chunk (default 250); results do not depend on it")
    p.add_argument("--resume", action="store_true",
                   help="reuse the valid chunks already in --out (the config must match)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the results in a non-empty --out (without it, or --resume, "
                        "such a folder is refused)")
    p.add_argument("--n-jobs", type=int, default=1,
                   help="parallel jobs; -1 = all cores; at most one per core (default 1)")
    p.add_argument("--backend", default="sequential",
                   help="joblib backend: sequential, loky, dask or ray (default sequential)")
    p.add_argument("--address", default=None,
                   help="an existing Dask scheduler or Ray cluster address (with --backend dask|ray)")


def _task(args):
    from .envs.lqg import LQGTask

    check("env", args.env, OneOf(ENVS))
    if len(args.initial_state) != 2:
        raise ParameterError(f"initial-state must be MEAN,SD; got {args.initial_state}.")
    return LQGTask(
        reward_offset=args.reward_offset, reset_bound=args.reset_bound,
        action_bound=getattr(args, "action_bound", None),
        initial_mean=args.initial_state[0], initial_sd=args.initial_state[1],
        carry_over=not args.no_carry_over,
    )


def _check_out(out: Path) -> None:
    """Refuse an --out that cannot be a folder (a file, or a path under a file) as bad input."""
    for q in (out, *out.parents):
        if q.exists():
            if not q.is_dir():
                where = "is a file" if q == out else f"is under the file {q}"
                raise ParameterError(f"out must be a folder; {out} {where}. Pass another --out.")
            return


def _results(args, out=None, *, resumable=True, trials=None, own=None):
    """The :class:`~wlps.store.ResultsFolder` of a command: locked, checked and given a fresh
    work folder before any work, swapped in whole only when every file is written. With
    ``trials``, the options of the chunked run are checked first (a missing backend package)."""
    from .store import ResultsFolder

    out = args.out if out is None else out
    _check_out(out)
    if trials is not None:
        from .experiments.runner import check_options

        check_options(trials, chunk_size=getattr(args, "chunk_size", 1), n_jobs=args.n_jobs,
                      backend=args.backend, address=args.address, resume=args.resume, out_dir=out)
    args.shown_out, args.resumable = out, resumable  # for the line of an interrupt
    return ResultsFolder(out, resume=getattr(args, "resume", False), overwrite=getattr(args, "overwrite", True),
                         resumable=resumable, command=f"wlps {args.command}", own=own)


def _check_lqg_memory(trials: int, iterations: int, samples: int, chains: int, per_iteration: int,
                      chunk: int, fix: str) -> None:
    """Refuse trials x iterations x samples of the LQG kernels that need more memory than the
    machine has, before any work: each trial of a chunk in flight holds ~16 bytes per sample
    and chain (measured: ~10 for figure1), and every trial keeps ``per_iteration`` floats per
    iteration."""
    from ._memory import check_memory

    need = 16.0 * min(chunk, trials) * samples * chains + 8.0 * trials * (iterations + 1) * per_iteration
    check_memory("samples" if min(chunk, trials) * samples * chains * 2 > trials * (iterations + 1) * per_iteration
                 else "trials", need, f"{trials:,} trials x {iterations:,} iterations x {samples:,} samples", fix)


def _execute(fn, cfg, args, desc, work):
    """Chunked, resumable, optionally parallel execution of an experiment's trials into the work
    folder ``work``, with a progress bar; returns the per-trial arrays."""
    from .experiments.runner import run_trials

    step, close = _progress(cfg.trials, desc)
    try:
        return run_trials(fn, cfg, cfg.trials, chunk_size=args.chunk_size, out_dir=work,
                          resume=args.resume, overwrite=args.overwrite, n_jobs=args.n_jobs,
                          backend=args.backend, address=args.address, progress=step,
                          report=lambda line: print(f"{desc}: {line}", file=sys.stderr))
    finally:
        close()


def cmd_learn(args) -> int:
    from .experiments.learn import LearnConfig, learn_trials, summarize_learn
    from .plotting import plot_learn
    from .store import manifest, write_json

    cfg = LearnConfig(
        trials=args.trials, iterations=args.iterations, samples=args.samples, beta=args.beta,
        order=args.order, start=args.start, seed=args.seed,
        negative_weights=args.negative_weights, task=_task(args),
    )
    if cfg.beta == 0:  # the library allows it; the comparison with the optimum does not
        check("beta", cfg.beta, Interval(0.0, 1.0, closed="neither"),
              "At beta = 0 the optimal gain is 0, on the edge of the stable gains, so wlps learn "
              "has no optimum to compare with; use e.g. --beta 0.5.")
    if len(cfg.start) > cfg.order + 1:
        raise ParameterError(f"start has {len(cfg.start)} coefficients; order {cfg.order} takes at most {cfg.order + 1}.")
    _check_lqg_memory(cfg.trials, cfg.iterations, cfg.samples, 1, 2, args.chunk_size,
                      "use fewer --samples, --trials or a smaller --chunk-size.")
    t0 = time.perf_counter()
    with _results(args, trials=cfg.trials) as work:
        data = summarize_learn(cfg, _execute(learn_trials, cfg, args, "wlps learn", work),
                               time.perf_counter() - t0)
        write_json(work / "learn.json", data)
        plot_learn(data, work / "learn.png")
        wall = time.perf_counter() - t0
        write_json(work / "manifest.json",
                   manifest(command="learn", config=cfg.to_dict(), seed=cfg.seed, wall_time_s=wall,
                            extra={"backend": args.backend, "n_jobs": args.n_jobs}))
    s = data["summary"]["theta1"]
    print(f"wlps learn: {cfg.trials} trials x {cfg.iterations} x {cfg.samples} in {wall:.1f} s "
          f"({data['timings']['env_steps_per_s'] / 1e6:.1f} M env steps/s)")
    print(f"  optimum theta1 = {data['optimum']['theta1']:.7f}; final theta1 median {s['q50']:.4f} "
          f"(5-95 %: {s['q05']:.3f} to {s['q95']:.3f}); stops: {data['summary']['stops']}")
    print(f"  wrote {args.out / 'learn.json'} and {args.out / 'learn.png'}")
    return 0


def _orders(text: str) -> tuple:
    """'1-5' -> (1, 2, 3, 4, 5); '1,3,5' -> (1, 3, 5) (the parser of --seeds too)."""
    from ._validation import parse_int_list

    try:
        return parse_int_list("orders", text, example="1-5", list_example="1,2,3")
    except ParameterError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("orders ").removeprefix("orders: ")) from None


def cmd_figure1(args) -> int:
    t_start = time.perf_counter()
    from .plotting import PlotHelper

    plots = PlotHelper()  # imports matplotlib in a helper process while this one computes
    from .experiments.figure1 import (
        RECOMMENDED_SELECTION,
        Figure1Config,
        figure1_trials,
        run_sensitivity,
        summarize_figure1,
    )
    from .store import manifest, write_json

    task = _task(args)
    every = args.select_every
    if every is None:
        every = RECOMMENDED_SELECTION["select_every"] if args.learner == "recommended" else 1
    cfg = Figure1Config(trials=args.trials, iterations=args.iterations, samples=args.samples,
                        beta=args.beta, orders=args.orders, start=args.start, reading=args.reading,
                        weights=args.weights, seed=args.seed, learner=args.learner,
                        select_every=every, negative_weights=args.negative_weights, task=task)
    _check_lqg_memory(cfg.trials, cfg.iterations, cfg.samples, 2 if cfg.reading == "a" else len(cfg.orders),
                      2 * (max(cfg.orders) + 2), args.chunk_size,
                      "use fewer --samples, --trials or a smaller --chunk-size.")
    t0 = time.perf_counter()
    with _results(args, trials=cfg.trials) as work:
        data = summarize_figure1(cfg, _execute(figure1_trials, cfg, args, "wlps figure1", work),
                                 time.perf_counter() - t0)
        marks = [t_start, t0, t0 + data["timings"]["wall_s"], time.perf_counter()]  # (wlps bench figure1)
        write_json(work / "figure1.json", data)
        marks.append(time.perf_counter())
        plots.draw([("figure1", work / "figure1.json", work / "figure1.png"),
                    ("selection", work / "figure1.json", work / "selection.png")])
        marks.append(time.perf_counter())
        files = ["figure1.json", "figure1.png", "selection.png", "manifest.json"]
        if args.sensitivity:
            from .experiments.figure1 import SENSITIVITY_ROWS
            from .store import write_text

            step, close = _progress(len(SENSITIVITY_ROWS), "sensitivity")
            try:
                rows = run_sensitivity(cfg, progress=step)
            finally:
                close()
            write_json(work / "sensitivity.json", {"base_config": cfg.to_dict(), "rows": rows})
            write_text(work / "sensitivity.md", sensitivity_markdown(rows, cfg))
            files += ["sensitivity.json", "sensitivity.md"]
        wall = time.perf_counter() - t0
        write_json(work / "manifest.json",
                   manifest(command="figure1", config=cfg.to_dict(), seed=cfg.seed, wall_time_s=wall,
                            extra={"files": files, "backend": args.backend, "n_jobs": args.n_jobs,
                                   "phases_s": dict(zip(("imports", "trials", "summary", "json", "plots"),
                                                        (b - a for a, b in zip(marks, marks[1:]))))}))
    for arm in ("ic", "wll"):
        a = data["arms"][arm]
        print(f"  {arm:>3s}: counts {a['counts']}, diverged {a['diverged']}, mode k={a['mode']}, "
              f"within 1 % of the optimal cost: {a['frac_within_1pct']:.3f}")
    print(f"wlps figure1: {cfg.trials} trials, both arms, in {wall:.1f} s "
          f"({data['timings']['env_steps_per_s'] / 1e6:.1f} M env steps/s); wrote {', '.join(files)} "
          f"to {args.out}")
    return 0


def sensitivity_markdown(rows, cfg) -> str:
    lines = [f"Sensitivity of Figure 1 ({cfg.trials} trials x {cfg.iterations} iterations x "
             f"{cfg.samples} samples, seed {cfg.seed}); shares are of all trials.", "",
             "| protocol | IC k=1 share | IC mode | IC diverged | WLL k=1 share | WLL mode | WLL diverged "
             "| samples with Q<0 |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        mode = lambda v: "-" if v is None else str(v)  # noqa: E731
        label = r["label"].replace("|", "\\|")  # a bare | in a label would split its cell
        lines.append(f"| {label} | {r['ic_k1_share']:.3f} | {mode(r['ic_mode'])} | "
                     f"{r['ic_diverged_rate']:.3f} | {r['wll_k1_share']:.3f} | {mode(r['wll_mode'])} | "
                     f"{r['wll_diverged_rate']:.3f} | {r['share_samples_with_negative_weights']:.4f} |")
    lines.append("")
    lines.append("Counts (k = 1..K) per row:")
    lines.append("")
    for r in rows:
        lines.append(f"- {r['label']}: IC {r['ic_counts']}, WLL {r['wll_counts']}")
    return "\n".join(lines) + "\n"


def cmd_verify(args) -> int:
    from .experiments.verify import CHECKS, VerifyConfig, run_verify
    from .store import manifest, read_json, write_json, write_text
    from .verify_report import summary_line, verdict_lines, verify_figures, verify_markdown

    check("seed", args.seed, Interval(0, None, integer=True))
    if args.mutations:
        return _verify_mutations(args)
    cfg = VerifyConfig.quick(seed=args.seed) if args.quick else VerifyConfig.default(seed=args.seed)
    with _results(args, resumable=False, own=("verify.json",)) as out:
        step, close = _progress(len(CHECKS), "wlps verify")
        t0 = time.perf_counter()
        try:
            data = run_verify(cfg, progress=step).to_dict()
        finally:
            close()
        paths = [write_json(out / "verify.json", data)]
        saved = read_json(paths[0])  # the report is drawn from the file, as any later one would be
        paths.append(write_text(out / "verify.md", verify_markdown(saved)))
        from .plotting import write_png

        for name, fig in verify_figures(saved).items():
            write_png(fig, out / name)  # atomic, like the other result files
            paths.append(out / name)
        write_json(out / "manifest.json",
                   manifest(command="verify", config=cfg.to_dict(), seed=args.seed,
                            wall_time_s=time.perf_counter() - t0,
                            extra={"quick": bool(args.quick), "outputs": [p.name for p in paths]}))
    for line in verdict_lines(saved):  # the library's part per check, then one verdict per claim
        print(line)
    print(f"wlps verify: {summary_line(saved)}; {time.perf_counter() - t0:.1f} s; "
          f"wrote verify.json, verify.md and plots to {args.out}")
    return 0 if saved["passed"] else 1  # a refuted claim is a finding, a wrong library part a failure


def _verify_mutations(args) -> int:
    """``wlps verify --mutations``: plant each bug of the list in a copy of the package, run the
    quick checks and the owning tests on it, print mutation | caught by | how (opt-in: ~10 min)."""
    from .experiments.verify import mutations as MU
    from .store import write_json, write_text

    with _results(args, resumable=False, own=("mutations.json",)) as out:
        step, close = _progress(len(MU.MUTATIONS), "wlps verify --mutations")
        t0 = time.perf_counter()
        try:
            results = MU.run_all(seed=args.seed, progress=step)
        finally:
            close()
        write_json(out / "mutations.json", [r.to_dict() for r in results])
        write_text(out / "mutations.md", MU.mutations_markdown(results))
    print("| mutation | caught by | how |")
    for row in MU.mutation_rows(results):
        print("| " + " | ".join(row) + " |")
    n_caught = sum(r.caught for r in results)
    print(f"wlps verify --mutations: {n_caught}/{len(results)} caught; {time.perf_counter() - t0:.0f} s; "
          f"wrote mutations.json and mutations.md to {args.out}")
    return 0 if n_caught == len(results) and not any(r.errors for r in results) else 1


#: The flags each ``wlps bench`` target takes, with their defaults; another target's flag is refused
#: rather than silently ignored.
BENCH_FLAGS = {
    "core": {"trials": 1000, "iterations": 200, "samples": 200, "baseline_trials": 100},
    "figure1": {"repeats": 5, "baseline_trials": 50, "trials": None, "iterations": None},
    "learning": {"seeds": 100, "out": None},
    "gym": {"env": None, "n_envs": 16, "steps": 100_000, "samples": None, "mode": "auto", "repeats": 3},
    "model-based": {"seeds": 100, "out": None},
}


def cmd_bench(args) -> int:
    takes = BENCH_FLAGS[args.what]
    ignored = sorted({k for flags in BENCH_FLAGS.values() for k in flags}
                     - set(takes) - {k for k in vars(args) if getattr(args, k) is None})
    if ignored:
        names = ", ".join("--" + k.replace("_", "-") for k in ignored)
        raise ParameterError(f"bench {args.what} does not take {names}; it takes "
                             f"{', '.join('--' + k.replace('_', '-') for k in takes)}.")
    for k, default in takes.items():
        if getattr(args, k) is None:
            setattr(args, k, default)
    if args.what == "core":
        for k in ("trials", "iterations", "samples", "baseline_trials"):
            check(k, getattr(args, k), Interval(1, None, integer=True),
                  f"Use --{k.replace('_', '-')} {BENCH_FLAGS['core'][k]} (the default), or another integer >= 1.")
        _check_lqg_memory(args.trials, args.iterations, args.samples, 1, 4, args.trials,
                          "use fewer --trials or --samples (the default is 1000 x 200 x 200).")
        from .experiments import bench  # the kernels take ~1 s to import: after the checks

        bench.run_core_benchmark(trials=args.trials, iterations=args.iterations, samples=args.samples,
                                 baseline_trials=args.baseline_trials, out=print)
    elif args.what == "gym":
        _bench_gym(args)
    elif args.what == "figure1":
        from .experiments import bench

        bench.run_figure1_benchmark(baseline_trials=args.baseline_trials, repeats=args.repeats,
                                    trials=args.trials, iterations=args.iterations, out=print)
    elif args.what == "model-based":
        _bench_model_based(args)
    else:
        check("seeds", args.seeds, Interval(1, None, integer=True))
        out = args.out or Path("results/bench-learning")
        with _results(args, out, resumable=False, own=("learning.json",)) as work:  # checked before it runs
            from .experiments import bench_learning as bl  # ~2 s to import: after the folder check

            step, close = _progress(args.seeds * len(bl.default_methods()), "wlps bench learning")
            t0 = time.perf_counter()
            try:
                data = bl.main_bench_learning(work, seeds=args.seeds, progress=step)
            finally:
                close()
        print(f"{'method':>12s} {'within 1 %':>10s} {'|dtheta1| med':>13s} {'excess med':>11s} "
              f"{'theta1 med':>10s} {'steps/s':>9s}")
        for name, m in data["methods"].items():
            print(f"{name:>12s} {m['frac_within_1pct']:10.2f} {m['abs_gain_error_median']:13.4f} "
                  f"{m['median_excess_cost']:11.3g} {m['theta1_median']:10.4f} {m['steps_per_s']:9.3g}")
        from .search.baselines.registry import METHODS

        for name in METHODS:
            if bl.missing_dependency(name):
                print(f"  {name} left out: it needs the {bl.missing_dependency(name)!r} package "
                      f"(pip install 'wlps[{bl.missing_dependency(name)}]')")
        print(f"wlps bench learning: {args.seeds} seeds in {time.perf_counter() - t0:.1f} s; wrote "
              f"learning.json, learning.md, learning.png to {out}")
    return 0


def _bench_model_based(args) -> None:
    """``wlps bench model-based``: model-free, model-based and hybrid WLPS (issue 11, docs/model_based.md)."""
    check("seeds", args.seeds, Interval(1, None, integer=True))
    out = args.out or Path("results/bench-model-based")
    n_jobs = min(2, os.cpu_count() or 1)
    with _results(args, out, resumable=False, own=("model_based.json",)) as work:  # checked before it runs
        from .experiments import bench_model_based as mb  # ~2 s to import: after the folder check

        step, close = _progress(mb.n_tasks(args.seeds), "wlps bench model-based")
        t0 = time.perf_counter()
        try:
            data = mb.main_bench_model_based(work, seeds=args.seeds, progress=step, n_jobs=n_jobs)
        finally:
            close()
    for line in mb.summary_lines(data):
        print(line)
    print(f"wlps bench model-based: {args.seeds} seeds x 3 learners x 2 cases in "
          f"{time.perf_counter() - t0:.1f} s on {n_jobs} processes; wrote model_based.json, "
          f"model_based.md, model_based.png to {out}")


def _gym_options(pairs) -> dict:
    """--option KEY=VALUE pairs as learner options, each value typed by its constraint."""
    from .training import OPTIONS

    out = {}
    for text in pairs or ():
        key, sep, value = text.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or key not in OPTIONS:
            raise ParameterError(f"option must be KEY=VALUE with KEY one of {', '.join(OPTIONS)}; got {text!r}.")
        default = OPTIONS[key].default
        try:
            if isinstance(default, bool):
                if value.lower() not in ("true", "false", "1", "0"):
                    raise ValueError
                out[key] = value.lower() in ("true", "1")
            elif isinstance(default, int):
                out[key] = int(value)
            elif isinstance(default, float):
                out[key] = float(value)
            else:
                out[key] = value
        except ValueError:
            raise ParameterError(f"option {key} must be a {type(default).__name__}; got {value!r}.") from None
    return out


def _env_kwargs(groups) -> dict:
    """--env-kwargs KEY=VALUE ... as keyword arguments of gymnasium.make: each value read as JSON
    when it parses (numbers, true/false, null, lists), else kept as a string."""
    import json

    out = {}
    for text in (t for group in groups or () for t in group):
        key, sep, value = text.partition("=")
        if not sep or not key.strip().isidentifier():
            raise ParameterError(f"env-kwargs must be KEY=VALUE with KEY a keyword of the env, e.g. g=9.81; "
                                 f"got {text!r}.")
        try:
            out[key.strip()] = json.loads(value)
        except ValueError:
            out[key.strip()] = value
    return out


def cmd_run(args) -> int:
    """``wlps run``: WLPS with model selection on a Gymnasium task (wlps.training)."""
    from . import training as gr
    from .store import manifest, write_json

    cfg = gr.GymRunConfig.for_task(
        args.env, policy=args.policy, features=args.features, criterion=args.criterion,
        learner=args.learner, iterations=args.iterations, samples=args.samples, seed=args.seed,
        beta=args.beta, n_envs=args.n_envs, eval_episodes=args.episodes, options=_gym_options(args.option),
        baseline=args.baseline, exploration=args.exploration, env_kwargs=_env_kwargs(args.env_kwargs))
    if args.steps is not None:  # the budget in env steps: whole iterations of the run's samples
        if args.iterations is not None:
            raise ParameterError("steps: give the budget as --steps or as --iterations, not both.")
        check("steps", args.steps, Interval(cfg.samples, None, integer=True),
              f"The budget must hold at least one iteration of {cfg.samples} samples.")
        import dataclasses

        cfg = dataclasses.replace(cfg, iterations=args.steps // cfg.samples)
    sweep = gr.SweepConfig(cfg, gr.parse_seeds(args.seeds)) if args.seeds is not None else None
    if sweep is not None and args.seed is not None:
        raise ParameterError(f"seed and seeds: --seeds {args.seeds} sets the seeds of the sweep; drop "
                             f"--seed {args.seed} (or --seeds for a single run).")
    if sweep is None:
        if args.resume:
            raise ParameterError("resume needs --seeds (a single run is not chunked); rerun it with --overwrite.")
        given = [f for f, v, default in (("--n-jobs", args.n_jobs, 1), ("--backend", args.backend, "sequential"),
                                         ("--address", args.address, None)) if v != default]
        if given:
            raise ParameterError(f"{given[0][2:]}: {', '.join(given)} {'applies' if len(given) == 1 else 'apply'} "
                                 f"to the seeds of a sweep, and a single run has one; add --seeds (e.g. "
                                 f"--seeds 0-3) or drop {' and '.join(given)}.")
    gr.check_task(cfg)
    out = args.out or Path(f"results/run-{cfg.env.replace('/', '-').replace(':', '-')}")
    t0 = time.perf_counter()
    if sweep is not None:
        with _results(args, out, trials=len(sweep.seeds)) as work:
            step, close = _progress(len(sweep.seeds), "wlps run")
            try:
                data, md = gr.run_sweep(sweep, work, resume=args.resume, overwrite=args.overwrite,
                                        n_jobs=args.n_jobs, backend=args.backend, address=args.address,
                                        progress=step,
                                        report=lambda line: print(f"wlps run: {line}", file=sys.stderr))
            finally:
                close()
            write_json(work / "manifest.json", manifest(command="run", config=sweep.to_dict(),
                                                        seed=sweep.seeds[0], wall_time_s=time.perf_counter() - t0,
                                                        extra={"backend": args.backend, "n_jobs": args.n_jobs}))
        print(md, end="")
        print(f"wlps run: {len(sweep.seeds)} seeds in {time.perf_counter() - t0:.1f} s; wrote "
              f"seed-*/run.json, policy.json, run.png and summary.json, summary.md to {out}")
        return 0
    with _results(args, out, resumable=False) as work:  # checked before the training, not after
        step, close = _progress(cfg.iterations, "wlps run")
        try:
            res = _train_single(cfg, step)
        finally:
            close()
        gr.write_run(res, work)
        write_json(work / "manifest.json", manifest(command="run", config=cfg.to_dict(), seed=cfg.seed,
                                                    wall_time_s=time.perf_counter() - t0))
    ev = res.evaluation
    print(f"wlps run: {cfg.env} seed {cfg.seed}: {ev.mean:.2f} ± {ev.std:.2f} over {ev.returns.size} "
          f"evaluation episodes ({ev.steps} evaluation steps, not counted); trained on {res.samples} "
          f"env steps in {res.wall_s:.1f} s; final model {res.model_name} ({res.stop_reason}); wrote "
          f"run.json, policy.json, run.png to {out}")
    return 0


def _train_single(cfg, progress):
    """One run of ``wlps run``: the :class:`wlps.Agent` of the config learns its budget and is
    evaluated (the same parameters and records as ``wlps.training.train``, bit for bit, in
    either exploration); a baseline, which the Agent does not train, is ``train`` itself."""
    import dataclasses

    from . import training as gr
    from .agent import Agent

    if cfg.baseline is not None:
        return gr.train(cfg, progress=progress)
    agent = Agent.from_config(cfg)
    try:
        agent.learn(cfg.iterations * cfg.samples, progress=progress)
        ev = agent.evaluate(episodes=cfg.eval_episodes, seed=cfg.eval_seed, stochastic=cfg.stochastic)
    finally:
        agent.close()
    return dataclasses.replace(agent.result_, evaluation=ev)


def cmd_eval(args) -> int:
    """``wlps eval``: a saved policy (policy.json of wlps run, or an Agent.save file) on seeded
    episodes; prints mean ± sd. Without --env, the env id (and env kwargs) the file records."""
    from .agent import AGENT_FORMAT
    from . import training as gr

    check("episodes", args.episodes, Interval(1, None, integer=True))
    check("seed", args.seed, Interval(0, None, integer=True))
    gr.check_eval_episodes(args.episodes)
    if not args.policy.is_file():
        raise ParameterError(f"policy: no file {args.policy}; pass the policy.json that wlps run wrote.")
    data = gr.read_policy_file(args.policy)
    if isinstance(data, dict) and data.get("format") == AGENT_FORMAT:  # an Agent.save file
        saved_env, saved_kwargs = data.get("env"), (data.get("config") or {}).get("env_kwargs") or {}
        policy = gr.policy_from_dict(data.get("policy"))
    else:
        policy = gr.policy_from_dict(data)
        saved_env = data.get("env") if isinstance(data, dict) else None
        saved_kwargs = (data.get("env_kwargs") or {}) if isinstance(data, dict) else {}
    env_id = args.env if args.env is not None else saved_env
    if not isinstance(env_id, str) or not env_id:
        raise ParameterError(f"env: {args.policy} records no env id (a policy trained on a gymnasium.Env "
                             "instance); pass --env ID.")
    env_kwargs = _env_kwargs(args.env_kwargs) if args.env_kwargs else (saved_kwargs if args.env is None else {})
    kind, _, _ = gr.check_task(gr.GymRunConfig(env=env_id, policy="softmax" if hasattr(policy.model, "n_actions")
                                                 else "gaussian", env_kwargs=env_kwargs))
    from .rollout import check_spaces
    import gymnasium as gym

    env = gym.make(gr.registered_id(env_id), **env_kwargs)
    try:
        check_spaces(env, policy.model, "wlps eval")
    finally:
        env.close()
    ev = gr.evaluate(policy, env_id, args.episodes, args.seed, stochastic=args.stochastic, env_kwargs=env_kwargs)
    print(f"{ev.mean:.2f} ± {ev.std:.2f}  ({env_id}, {ev.returns.size} episodes, seed {args.seed}, "
          f"{'stochastic' if args.stochastic else 'deterministic'} actions, {ev.steps} steps)")
    return 0


def _bench_gym(args) -> None:
    """``wlps bench gym``: training env steps/s beside raw env.step of the same vector env."""
    from .experiments.bench_gym import run_gym_benchmark

    step, close = _progress(args.repeats, "wlps bench gym")
    try:
        run_gym_benchmark(args.env, n_envs=args.n_envs, steps=args.steps, samples=args.samples,
                          mode=args.mode, repeats=args.repeats, out=print, progress=step)
    finally:
        close()


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="wlps", description="Weighted Likelihood Policy Search (Ueno et al., NIPS 2012)")
    p.add_argument("--debug", action="store_true", default=False,
                   help="show the traceback of an error (also WLPS_DEBUG=1)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    pl = sub.add_parser("learn", help="Algorithm 1 on the paper's LQG, many trials at once")
    _add_scale_args(pl, "results/learn")
    pl.add_argument("--order", type=int, default=1, help="polynomial order of the policy mean (default 1)")
    pl.add_argument("--start", type=_floats, default=(0.0, -0.5), metavar="T0,T1,...",
                    help="initial coefficients theta_0,theta_1,... (default 0,-0.5)")
    _add_task_args(pl, reset_default=None, offset_default=10.0)
    pl.set_defaults(func=cmd_learn)

    pf = sub.add_parser("figure1", help="the paper's Figure 1: orders selected by the IC and the WLL")
    _add_scale_args(pf, "results/figure1")
    pf.add_argument("--orders", type=_orders, default=(1, 2, 3, 4, 5), metavar="K",
                    help="candidate polynomial orders, e.g. 1-5 or 1,2,3 (default 1-5)")
    pf.add_argument("--start", type=_floats, default=(0.0, -0.5), metavar="T0,T1",
                    help="initial coefficients of every candidate (default 0,-0.5)")
    pf.add_argument("--reading", choices=("a", "b"), default="a",
                    help="Algorithm 2 on a shared sample (a, the paper's text) or independent chains (b)")
    pf.add_argument("--weights", choices=("normalized", "raw"), default="normalized",
                    help="IC weights: n Q / sum Q (normalized) or Q as in eq. 12 (raw)")
    pf.add_argument("--learner", choices=("paper", "recommended"), default="paper",
                    help="update of the selected model: its weighted MLE (paper) or ProximalWLPS "
                         "(recommended; slower: no fused kernel)")
    pf.add_argument("--select-every", type=int, default=None, metavar="K",
                    help="choose the model every K iterations by the criterion summed over the K "
                         "batches (default 1 with the paper's learner, 10 with the recommended one)")
    _add_task_args(pf, reset_default=5.0, offset_default=50.0)
    pf.add_argument("--action-bound", type=_opt_float, default=5.0, metavar="B",
                    help="saturate the applied |u| at B; 'none' = unbounded (default 5)")
    pf.add_argument("--sensitivity", action="store_true",
                    help="also run the sensitivity table (sensitivity.json, sensitivity.md)")
    pf.set_defaults(func=cmd_figure1)

    pv = sub.add_parser("verify", help="the paper's theory as executable checks (Lemmas 2-3, Theorems 1-2)")
    pv.add_argument("--out", type=Path, default=Path("results/verify"), help="output folder")
    pv.add_argument("--seed", type=int, default=0, help="root seed (default 0)")
    pv.add_argument("--quick", action="store_true", help="small, fast versions of the checks")
    pv.add_argument("--mutations", action="store_true",
                    help="instead: plant each listed bug in a copy of the library and report which check or "
                         "test catches it (about 10 minutes)")
    pv.set_defaults(func=cmd_verify)

    pb = sub.add_parser("bench", help="throughput benchmarks: wall time, env steps/s, peak RSS, ratios")
    pb.add_argument("what", choices=("core", "figure1", "learning", "gym", "model-based"), nargs="?", default="core",
                    help="core: Algorithm 1 at 1000 x 200 x 200; figure1: the default wlps figure1; "
                         "learning: every method against the analytic optimum at 40 000 samples; "
                         "model-based: model-free, model-based and hybrid WLPS, well and misspecified")
    pb.add_argument("--seeds", type=int, default=None,
                    help="seeds per method for 'learning' and 'model-based' (default 100)")
    pb.add_argument("--out", type=Path, default=None,
                    help="output folder for 'learning' (default results/bench-learning) and "
                         "'model-based' (default results/bench-model-based)")
    pb.add_argument("--env", default=None, metavar="ID",
                    help="Gymnasium id for 'gym' (required there), e.g. CartPole-v1")
    pb.add_argument("--n-envs", type=int, default=None, help="sub-environments for 'gym' (default 16)")
    pb.add_argument("--steps", type=int, default=None,
                    help="env steps per measurement for 'gym' (default 100000)")
    pb.add_argument("--mode", choices=("auto", "vector_entry_point", "sync", "async"), default=None,
                    help="vector env for 'gym': auto = the id's native vector env if it has one, else "
                         "sync (default auto)")
    pb.add_argument("--trials", type=int, default=None,
                    help="trials for 'core' (default 1000) and 'figure1' (default: wlps figure1's)")
    pb.add_argument("--iterations", type=int, default=None,
                    help="iterations for 'core' (default 200) and 'figure1' (default: wlps figure1's)")
    pb.add_argument("--samples", type=int, default=None,
                    help="samples per iteration for 'core' (default 200) and 'gym' (default 200 x --n-envs)")
    pb.add_argument("--repeats", type=int, default=None,
                    help="fresh wlps figure1 processes timed for 'figure1' (median; default 5), "
                         "interleaved raw and training runs for 'gym' (median; default 3)")
    pb.add_argument("--baseline-trials", type=int, default=None,
                    help="trials of the plain-numpy baseline run in the same process, for 'core' "
                         "(default 100) and 'figure1' (default 50)")
    pb.set_defaults(func=cmd_bench)
    pr = sub.add_parser("run", help="WLPS with model selection on a Gymnasium task (docs/gymnasium.md)")
    pr.add_argument("--env", required=True,
                    help="a Gymnasium id, e.g. CartPole-v1, or module:Id (imports module first, which registers Id)")
    pr.add_argument("--env-kwargs", action="append", nargs="+", metavar="KEY=VALUE",
                    help="keyword arguments of gymnasium.make, e.g. --env-kwargs g=9.81 (values read as JSON)")
    pr.add_argument("--policy", choices=("auto", "gaussian", "softmax"), default=None,
                    help="policy model (default: the task's, else auto from the action space)")
    pr.add_argument("--features", default=None, metavar="SPEC",
                    help="candidate feature families, e.g. poly:1-3,rbf:10-50,fourier:8-64 (default: the task's, "
                         "without a family of more parameters than a batch has samples)")
    pr.add_argument("--criterion", choices=("ic", "wll", "race"), default=None,
                    help="model selection: the paper's IC (eq. 12) or the WLL on each batch, or a race of the "
                         "candidates on their own returns (default: the task's)")
    pr.add_argument("--learner", choices=("paper", "recommended"), default=None,
                    help="update of the selected model: weighted MLE (paper) or ProximalWLPS (recommended)")
    pr.add_argument("--exploration", choices=("action", "parameter"), default=None,
                    help="explore by action noise (the paper's) or by a search distribution over the "
                         "controller's parameters, one per episode (ParameterWLPS; default: the task's)")
    pr.add_argument("--iterations", type=int, default=None, help="iterations (default: the task's)")
    pr.add_argument("--steps", type=int, default=None, metavar="N",
                    help="the training budget in env steps: N // samples iterations (instead of --iterations)")
    pr.add_argument("--samples", type=int, default=None, help="env steps per iteration (default: the task's)")
    pr.add_argument("--seed", type=int, default=None, help="training seed (default 0; not with --seeds)")
    pr.add_argument("--seeds", default=None, metavar="A-B",
                    help="several seeds as trials, e.g. 0-4: one sub-folder each and summary.json/.md")
    pr.add_argument("--beta", type=float, default=None, help="discount of Q^beta (default: the task's)")
    pr.add_argument("--n-envs", type=int, default=None,
                    help="sub-environments of the vector env (default: the task's, else 1)")
    pr.add_argument("--episodes", type=int, default=100, help="evaluation episodes (default 100)")
    pr.add_argument("--option", action="append", metavar="KEY=VALUE",
                    help="a learner option (repeatable), e.g. weighting=exp, kappa=2 (docs/gymnasium.md)")
    pr.add_argument("--baseline", default=None, metavar="METHOD",
                    help="train a method of wlps bench learning (e.g. ars, pgpe) instead of WLPS, through the "
                         "same sampling, budget and evaluation")
    pr.add_argument("--out", type=Path, default=None, help="output folder (default results/run-ENV)")
    pr.add_argument("--resume", action="store_true", help="with --seeds: reuse the seeds already done in --out")
    pr.add_argument("--overwrite", action="store_true", help="replace the results in a non-empty --out")
    pr.add_argument("--n-jobs", type=int, default=1, help="with --seeds: parallel jobs (default 1)")
    pr.add_argument("--backend", default="sequential", help="with --seeds: sequential, loky, dask or ray")
    pr.add_argument("--address", default=None, help="with --backend dask|ray: an existing cluster")
    pr.set_defaults(func=cmd_run)

    pe = sub.add_parser("eval", help="evaluate a saved policy.json on seeded episodes")
    pe.add_argument("--policy", type=Path, required=True, help="the policy.json of a wlps run")
    pe.add_argument("--env", default=None,
                    help="the Gymnasium id (or module:Id) to evaluate on (default: the one the file records)")
    pe.add_argument("--env-kwargs", action="append", nargs="+", metavar="KEY=VALUE",
                    help="keyword arguments of gymnasium.make (default: the ones the file records)")
    pe.add_argument("--episodes", type=int, default=100, help="episodes (default 100)")
    pe.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0, as wlps run's)")
    pe.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean / greedy one")
    pe.set_defaults(func=cmd_eval)
    for sp in sub.choices.values():  # also after the command; SUPPRESS keeps `wlps --debug cmd`
        sp.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="show the traceback of an error (also WLPS_DEBUG=1)")
    return p


def _one_line(e: BaseException) -> str:
    if isinstance(e, OSError) and e.strerror:
        where = f": {e.filename}" if e.filename else ""
        return f"{e.strerror}{where}"
    return " ".join(str(e).split()) or type(e).__name__


def _one_line_warning(name: str, show):
    """``warnings.showwarning`` that prints a wlps warning (:class:`~wlps._validation.WlpsWarning`)
    as one line, ``wlps run: warning: ...``, and leaves every other warning to ``show``."""
    from ._validation import WlpsWarning

    def showwarning(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, WlpsWarning):
            print(f"{name}: warning: {message}", file=sys.stderr)
        else:
            show(message, category, filename, lineno, file, line)

    return showwarning


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = args.debug or os.environ.get("WLPS_DEBUG", "") not in ("", "0")
    name = f"wlps {args.command}"
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warning(name, warnings.showwarning)
            code = args.func(args)
        sys.stdout.flush()  # a closed pipe fails here, not in the interpreter's exit-time flush
        return code
    except BrokenPipeError:  # `wlps learn | head -1`: the reader left; say nothing more
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # so the exit-time flush does not raise again
        except (OSError, ValueError):
            pass
        return 141  # 128 + SIGPIPE, as a process killed by the signal
    except WlpsError as e:
        if debug:
            raise
        print(f"{name}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if debug:
            raise
        out = getattr(args, "shown_out", None)
        if out is None:
            hint = ""
        elif getattr(args, "resumable", False):
            hint = f"; rerun the same command with --resume to reuse the finished chunks for {out}"
        else:
            hint = f"; {out} is as it was (a single run is not chunked: rerun it)"
        print(f"{name}: interrupted{hint}", file=sys.stderr)
        return 130
    except MemoryError:  # anywhere: one line, not a traceback from inside numpy
        if debug:
            raise
        print(f"{name}: error: out of memory; use smaller sizes (--samples, --features, --trials, "
              f"--episodes) or a machine with more memory (--debug shows the traceback)", file=sys.stderr)
        return 1
    except OSError as e:  # the file system or a cluster, not the input: exit 1
        if debug:
            raise
        print(f"{name}: error: {_one_line(e)} (--debug shows the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
