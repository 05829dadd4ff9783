"""``wlps bench gym``: the training loop's env steps/s beside raw ``env.step`` of the same vector env.

Both paths run in this process on two copies of one vector env
(:func:`wlps.rollout.make_vector_env`: the id's native vector implementation when it has one,
else a ``SyncVectorEnv``), interleaved iteration by iteration, so that a change of machine load
hits both alike:

- raw: ``envs.step`` on actions drawn beforehand from the action space, nothing else, as many
  steps before each training iteration as that iteration samples;
- training: the real ask/tell loop, :class:`~wlps.search.wlps.WLPS` with a linear policy
  (:class:`~wlps.policies.softmax.SoftmaxPolicy` for Discrete actions,
  :class:`~wlps.policies.linear_gaussian.LinearGaussianPolicy` for Box ones, on the raw
  observation plus a bias) and :class:`~wlps.search.weightings.ShiftedReturns` weights (of any
  reward sign), sampling through :class:`~wlps.rollout.VectorEnvSampler`: every env step the
  sampler takes is counted (autoreset steps too), and the time includes each update.

The ratio is training steps/s over raw steps/s, the median over the repeats (each a whole
interleaved run).

:func:`compare_vector_modes` pairs two vector forms of one id instead (e.g. ``SyncVectorEnv``
against ``AsyncVectorEnv``): round by round, in alternating order, each takes the same raw
steps and one sampler call.
"""

from __future__ import annotations

import resource
import statistics
import time

import numpy as np

from .._validation import Interval, ParameterError, check

__all__ = ["run_gym_benchmark", "compare_vector_modes", "linear_model", "race_overhead"]


def linear_model(envs):
    """The linear policy of the bench for a vector env's single spaces: softmax or Gaussian."""
    from gymnasium import spaces

    from ..features.maps import Identity
    from ..policies.linear_gaussian import LinearGaussianPolicy
    from ..policies.softmax import SoftmaxPolicy

    obs, act = envs.single_observation_space, envs.single_action_space
    d_x = int(np.prod(obs.shape))
    if isinstance(act, spaces.Discrete):
        return SoftmaxPolicy(Identity(d_x=d_x), n_actions=int(act.n))
    return LinearGaussianPolicy(Identity(d_x=d_x), variance=1.0, d_u=int(np.prod(act.shape)))


def _interleaved(envs, twin, model, iterations: int, samples: int, seed: int):
    """One paired measurement: WLPS through VectorEnvSampler on ``envs``, with, before each of
    its iterations, as many raw ``twin.step`` calls (pre-drawn actions) as one iteration's
    sample takes, so that both paths see the same machine load.

    Returns ``(raw steps, raw seconds, training env steps, training seconds, stop reason)``.
    """
    from ..rollout import VectorEnvSampler
    from ..search.weightings import ShiftedReturns
    from ..search.wlps import WLPS

    N = envs.num_envs
    twin.action_space.seed(seed)
    actions = [twin.action_space.sample() for _ in range(samples // N)]
    twin.reset(seed=seed)
    raw = {"s": 0.0, "steps": 0}
    sampler = VectorEnvSampler(envs, model, samples, np.random.default_rng(seed))

    def sample_after_raw(params):
        t = time.perf_counter()
        for a in actions:
            twin.step(a)
        raw["s"] += time.perf_counter() - t
        raw["steps"] += len(actions) * N
        return sampler(params)

    search = WLPS(model, model.initial_params(), weighting=ShiftedReturns(beta=0.99), max_iter=iterations)
    t0 = time.perf_counter()
    res = search.run(sample_after_raw)
    wall = time.perf_counter() - t0
    return raw["steps"], raw["s"], sampler.env_steps, wall - raw["s"], res.stop_reason


def run_gym_benchmark(env_id: str, *, n_envs: int = 16, steps: int = 100_000, samples: int | None = None,
                      mode: str = "auto", repeats: int = 3, seed: int = 0, out=print, progress=None) -> dict:
    """Measure and print training and raw env steps/s of ``env_id``; return the numbers.

    Parameters
    ----------
    env_id : str
        A registered Gymnasium id.
    n_envs : int
        Sub-environments of the vector env.
    steps : int
        Env steps per measurement (each of raw and training), rounded to whole iterations.
    samples : int or None
        Samples per WLPS iteration, a multiple of ``n_envs``; None: ``200 n_envs``.
    mode : {"auto", "vector_entry_point", "sync", "async"}
        See :func:`wlps.rollout.make_vector_env`.
    repeats : int
        Interleaved runs; medians are reported.
    seed : int
        Seeds the actions of both paths and the resets.
    """
    from ..rollout import make_vector_env

    check("n_envs", n_envs, Interval(1, None, integer=True))
    check("repeats", repeats, Interval(1, None, integer=True))
    samples = 200 * n_envs if samples is None else samples
    check("samples", samples, Interval(n_envs, None, integer=True),
          f"Use a multiple of --n-envs ({n_envs}), e.g. {200 * n_envs}.")
    if samples % n_envs:
        raise ParameterError(f"samples must be a multiple of n_envs ({n_envs}); got {samples}. "
                             f"Use {samples - samples % n_envs or n_envs}.")
    check("steps", steps, Interval(samples, None, integer=True),
          f"Take at least one iteration of {samples} samples.")
    if env_id is None:
        raise ParameterError("env is required: name a Gymnasium id, e.g. --env CartPole-v1.")
    envs = make_vector_env(env_id, n_envs, mode=mode)  # an unknown id: a one-line ParameterError
    twin = make_vector_env(env_id, n_envs, mode=mode)  # the raw path's copy, stepped in between
    try:
        model = linear_model(envs)
        iterations = steps // samples
        raw, train, stops = [], [], set()
        for r in range(repeats):
            n_raw, s_raw, n_train, s_train, stop = _interleaved(envs, twin, model, iterations, samples, seed + r)
            raw.append((n_raw, s_raw))
            train.append((n_train, s_train))
            stops.add(stop)
            if progress:
                progress()
        kind = type(envs).__name__
        autoreset = getattr(envs, "metadata", {}).get("autoreset_mode")
    finally:
        envs.close()
        twin.close()
    raw_rate = [n / w for n, w in raw]
    train_rate = [n / w for n, w in train]
    ratios = [t / r for t, r in zip(train_rate, raw_rate)]
    data = {
        "env": env_id, "n_envs": n_envs, "vector_env": kind,
        "autoreset_mode": getattr(autoreset, "value", str(autoreset)), "model": type(model).__name__,
        "samples_per_iteration": samples, "iterations": iterations, "repeats": repeats, "seed": seed,
        "raw_steps_per_s": statistics.median(raw_rate), "raw_wall_s": statistics.median(w for _, w in raw),
        "training_steps_per_s": statistics.median(train_rate),
        "training_wall_s": statistics.median(w for _, w in train),
        "training_env_steps": statistics.median(n for n, _ in train),
        "ratio": statistics.median(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios),
        "stop_reasons": sorted(stops),
        # peak resident set of this process (Linux reports KiB)
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }
    out(f"wlps bench gym: {env_id}, {n_envs} sub-envs ({kind}, autoreset {data['autoreset_mode']}), "
        f"{iterations} iterations x {samples} samples, interleaved with raw steps, median of {repeats} runs")
    out(f"{'path':44s} {'env steps/s':>12s} {'wall s':>8s}")
    out(f"{'raw envs.step (pre-drawn actions)':44s} {data['raw_steps_per_s']:12,.0f} {data['raw_wall_s']:8.3f}")
    out(f"{'training: WLPS, ' + data['model'] + ', VectorEnvSampler':44s} "
        f"{data['training_steps_per_s']:12,.0f} {data['training_wall_s']:8.3f}")
    out(f"ratio training / raw: {data['ratio']:.2f} (repeats {data['ratio_min']:.2f}-{data['ratio_max']:.2f}); "
        f"peak RSS {data['peak_rss_mb']:.0f} MiB; search stopped by {', '.join(data['stop_reasons'])}")
    return data


def compare_vector_modes(env_id: str, *, n_envs: int = 8, modes=("sync", "async"), rounds: int = 15,
                         block: int = 100, seed: int = 0, out=print) -> dict:
    """Paired steps/s of two vector forms of ``env_id`` (:func:`wlps.rollout.make_vector_env` modes).

    Each of ``rounds`` rounds times, on each form and in alternating order (so a change of
    machine load hits both alike), ``block`` vector steps of raw ``envs.step`` on pre-drawn
    actions and one :class:`~wlps.rollout.VectorEnvSampler` call of ``block`` steps per
    sub-env with the bench's linear policy at zero parameters (the update is the same for
    both forms, so it is left out). Wall time: an async env's work runs in other processes.
    Prints and returns the median steps/s of each and of the second over the first, with the
    range over the rounds.
    """
    from ..rollout import VectorEnvSampler, make_vector_env

    check("n_envs", n_envs, Interval(1, None, integer=True))
    check("rounds", rounds, Interval(1, None, integer=True))
    check("block", block, Interval(1, None, integer=True))
    if len(modes) != 2:
        raise ParameterError(f"modes must name two vector forms, e.g. ('sync', 'async'); got {modes!r}.")
    envs, twins = {}, {}
    try:
        for m in modes:
            envs[m] = make_vector_env(env_id, n_envs, mode=m)
            twins[m] = make_vector_env(env_id, n_envs, mode=m)
        model = linear_model(envs[modes[0]])
        samplers = {m: VectorEnvSampler(envs[m], model, block * n_envs, np.random.default_rng(seed)) for m in modes}
        twins[modes[0]].action_space.seed(seed)
        actions = [twins[modes[0]].action_space.sample() for _ in range(block)]
        params = model.initial_params()
        for m in modes:  # the first reset (and an async env's process start) is not timed
            twins[m].reset(seed=seed)
            samplers[m](params)
        raw, train = {m: [] for m in modes}, {m: [] for m in modes}
        for r in range(rounds):
            for m in (modes if r % 2 == 0 else modes[::-1]):
                t = time.perf_counter()
                for a in actions:
                    twins[m].step(a)
                raw[m].append(block * n_envs / (time.perf_counter() - t))
                n0 = samplers[m].env_steps
                t = time.perf_counter()
                samplers[m](params)
                train[m].append((samplers[m].env_steps - n0) / (time.perf_counter() - t))
        kinds = [type(envs[m]).__name__ for m in modes]
    finally:
        for e in (*envs.values(), *twins.values()):
            e.close()
    a, b = modes
    data = {"env": env_id, "n_envs": n_envs, "modes": list(modes), "vector_envs": kinds, "rounds": rounds,
            "block": block, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    out(f"wlps bench gym: {env_id}, {n_envs} sub-envs, {kinds[0]} ({a}) against {kinds[1]} ({b}), "
        f"{rounds} paired rounds of {block} vector steps, wall time")
    out(f"{'path':34s} {a + ' steps/s':>14s} {b + ' steps/s':>14s} {b + '/' + a:>10s} {'range':>11s}")
    for name, d in (("raw envs.step (pre-drawn actions)", raw), ("sampler (rollout, no update)", train)):
        ratio = [y / x for x, y in zip(d[a], d[b])]
        key = "raw" if d is raw else "sampler"
        data[key] = {a: statistics.median(d[a]), b: statistics.median(d[b]), "ratio": statistics.median(ratio),
                     "ratio_min": min(ratio), "ratio_max": max(ratio)}
        out(f"{name:34s} {data[key][a]:14,.0f} {data[key][b]:14,.0f} {data[key]['ratio']:10.2f} "
            f"{min(ratio):5.2f}-{max(ratio):.2f}")
    out(f"peak RSS of this process {data['peak_rss_mb']:.0f} MiB (an async env's workers not included)")
    return data


def race_overhead(env_id: str, features: str, *, iterations: int = 20, samples: int = 2000, n_envs: int = 4,
                  seed: int = 0, repeats: int = 3, out=print) -> dict:
    """Wall time per env step of a race (``criterion="race"`` over ``features``) against the
    same candidates trained alone, in this process, interleaved repeat by repeat.

    Each candidate ``k`` alone, for as many batches as it had in the race, gives its wall time per
    env step ``t_k`` (``train(...).wall_s`` over its samples, evaluation excluded; its CPU time
    too); the race's expected time is
    ``sum_k steps_k t_k`` over the env steps each candidate took in the race (the shared first
    batch at the first candidate's rate), and the ratio is the race's training wall time over
    that: what racing adds per env step beyond the candidates' own sampling and updates
    (separate samplers, the race's bookkeeping). Medians over ``repeats``.
    """
    from ..training import GymRunConfig, train

    check("repeats", repeats, Interval(1, None, integer=True))
    base = dict(iterations=iterations, samples=samples, n_envs=n_envs, seed=seed, eval_episodes=1)
    race_cfg = GymRunConfig.for_task(env_id, features=features, criterion="race", **base)
    train(GymRunConfig.for_task(env_id, features=features, criterion="race",  # warm-up: imports, caches
                                **{**base, "iterations": 2 * len(features.split(",")) + 1}))
    names = None
    ratios, cpu_ratios, rows = [], [], []

    def timed(cfg):
        c0 = time.process_time()
        res = train(cfg)
        return res, time.process_time() - c0  # CPU of this process: less moved by other jobs

    for rep in range(repeats):
        race, race_cpu = timed(race_cfg)
        names = race.names
        rec = race.race
        alone, alone_cpu = {}, {}
        cand = rec.steps[-1]
        for k, nm in enumerate(names):
            # alone for as many batches as it had in the race (the shared one and its own), so
            # that its cost per step is taken over the same stretch of learning: early updates
            # cost more per step than late ones
            its = 1 + int(round(int(cand[k]) / samples))
            r, cpu = timed(GymRunConfig.for_task(env_id, features=nm, criterion="ic", **{**base, "iterations": its}))
            alone[nm], alone_cpu[nm] = r.wall_s / r.samples, cpu / r.samples
        first = race.samples - int(cand.sum())
        weigh = lambda t: first * t[names[0]] + sum(int(cand[k]) * t[nm] for k, nm in enumerate(names))  # noqa: E731
        expected, expected_cpu = weigh(alone), weigh(alone_cpu)
        ratios.append(race.wall_s / expected)
        cpu_ratios.append(race_cpu / expected_cpu)
        rows.append({"race_wall_s": race.wall_s, "expected_s": expected, "race_cpu_s": race_cpu,
                     "expected_cpu_s": expected_cpu, "samples": race.samples, "first_batch_steps": first,
                     "candidate_steps": {nm: int(cand[k]) for k, nm in enumerate(names)},
                     "per_step_us": {nm: 1e6 * t for nm, t in alone.items()}})
        out(f"repeat {rep}: race {race.wall_s:.2f} s wall, {race_cpu:.2f} s cpu for {race.samples} env steps "
            f"({race.samples / race.wall_s:.0f} steps/s); the same steps at the candidates' own rates "
            f"{expected:.2f} s wall, {expected_cpu:.2f} s cpu; ratio {ratios[-1]:.3f} wall, {cpu_ratios[-1]:.3f} cpu")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    med = statistics.median(ratios)
    med_cpu = statistics.median(cpu_ratios)
    out(f"race / candidates alone, per env step: median {med:.3f} wall, {med_cpu:.3f} cpu over {repeats} "
        f"repeats (peak RSS {peak:.0f} MiB; the evaluation, not timed, excluded from both)")
    return {"ratio": med, "cpu_ratio": med_cpu, "ratios": ratios, "cpu_ratios": cpu_ratios, "rows": rows,
            "peak_rss_mib": peak}
