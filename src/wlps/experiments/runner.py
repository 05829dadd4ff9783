"""Run the trials of an experiment in chunks: in parallel through joblib, resumable on disk.

Tasks are chunks of vectorised trials; workers compute and return per-trial arrays, and the
parent alone writes them (atomically, through :class:`wlps.store.ChunkStore`). A trial depends
only on (config, index, seed), so results are identical across backends, job counts and chunk
sizes. Backends are joblib's: ``sequential``, ``loky`` (local processes), ``dask`` (a
``distributed`` cluster: local, or an existing scheduler at ``address``) and ``ray``.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from pathlib import Path

from .._validation import Interval, OneOf, ParameterError, check

__all__ = ["run_trials", "chunk_store", "check_options", "BACKENDS"]

BACKENDS = ("sequential", "loky", "dask", "ray")


def _task(fn, config, lo, hi, n_threads):
    return fn(config, range(lo, hi), n_threads=n_threads)


_WATCHING = False


def _end_with_parent(parent: int, every_s: float = 0.5) -> None:
    """In a worker process that ``parent`` started (loky's), end this process soon after the
    parent is gone: killed with -9, the parent cannot shut its workers down, and loky's idle
    ones otherwise lived on for 5 minutes (their idle timeout). In the parent itself, or in a
    worker of another process (a dask nanny's), do nothing."""
    global _WATCHING
    if _WATCHING or os.getpid() == parent or os.getppid() != parent:
        return
    _WATCHING = True

    def watch():
        while os.getppid() == parent:  # an orphan is adopted by another process
            time.sleep(every_s)
        os._exit(1)

    threading.Thread(target=watch, name="wlps-parent-watch", daemon=True).start()


#: What each cluster backend needs installed: (package, extra).
_NEEDS = {"dask": ("dask[distributed]", "dask"), "ray": ("ray", "ray")}


def _missing(backend: str) -> ParameterError:
    """The one error for a cluster backend whose package is not installed."""
    pkg, extra = _NEEDS[backend]
    return ParameterError(f"backend {backend!r} needs {pkg}; pip install 'wlps[{extra}]'.")


@contextlib.contextmanager
def _backend(backend: str, n_jobs: int, address: str | None):
    """Enter a joblib backend; for dask/ray connect to ``address`` or start a local cluster."""
    from joblib import parallel_config

    if backend == "dask":
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise _missing("dask") from None
        if address:
            try:
                client, cluster = Client(address, timeout="10s"), None
            except (OSError, TimeoutError) as e:  # an environment failure: exit 1, not a traceback
                raise ConnectionError(f"cannot reach the Dask scheduler at {address}: "
                                      f"{' '.join(str(e).split())}") from e
        else:
            cluster = LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        try:
            with parallel_config(backend="dask", n_jobs=-1 if address else n_jobs):
                yield
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    elif backend == "ray":
        try:
            import ray
            from ray.util.joblib import register_ray
        except ImportError:
            raise _missing("ray") from None
        started = False
        if not ray.is_initialized():
            ray.init(address=address or None, num_cpus=None if address else n_jobs,
                     include_dashboard=False, log_to_driver=False)
            started = True
        register_ray()
        try:
            with parallel_config(backend="ray", n_jobs=n_jobs):
                yield
        finally:
            if started:
                ray.shutdown()
    else:
        try:
            with parallel_config(backend=backend, n_jobs=n_jobs):
                yield
        finally:
            if backend == "loky":  # else the process waited out the idle workers' 300 s timeout at exit
                from joblib.externals.loky import get_reusable_executor

                get_reusable_executor().shutdown(wait=True, kill_workers=True)


def _check_backend(backend: str, address: str | None) -> None:
    """Refuse a backend whose package is missing or an address that is not one, before any
    results folder is touched."""
    if backend == "dask":
        try:
            from distributed.comm import parse_address, parse_host_port
        except ImportError:
            raise _missing("dask") from None
        if address:
            try:
                scheme, loc = parse_address(address)
                if scheme in ("tcp", "tls"):
                    parse_host_port(loc)
            except (ValueError, TypeError):
                raise ParameterError(f"address must be a Dask scheduler address such as "
                                     f"'tcp://host:8786'; got {address!r}.") from None
    elif backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise _missing("ray") from None


def run_trials(fn, config, n_trials: int, *, chunk_size: int = 250, out_dir: Path | None = None,
               resume: bool = False, overwrite: bool = False, n_jobs: int = 1,
               backend: str = "sequential", address: str | None = None, progress=None,
               report=None) -> dict:
    """Run ``fn(config, range, n_threads=...) -> per-trial arrays`` over all trials.

    Parameters
    ----------
    fn : callable
        A module-level function (workers import it), e.g.
        :func:`wlps.experiments.figure1.figure1_trials`.
    out_dir : Path or None
        Where completed chunks are stored (``out_dir/chunks``). None keeps them in memory.
    resume : bool
        Reuse the valid chunks already in ``out_dir`` (the config must match).
    overwrite : bool
        Replace the run in a non-empty ``out_dir``; without it (or ``resume``) such a folder is
        refused. Every check, and the connection to a cluster, happens before the folder is
        touched, so a refused run leaves the previous results intact; a run that fails later has
        replaced its chunks in place, unless ``out_dir`` is the work folder of a
        :class:`wlps.store.ResultsFolder` (as in the CLI: the old folder stays until the swap).
    n_jobs, backend, address
        joblib parallelism; ``n_jobs=-1`` means all cores. A local backend gets at most one job
        per core and per chunk (more is capped, with a line to ``report``). With more than one
        job, each worker's kernel runs on one thread.
    progress : callable(n_trials_done) or None
    report : callable(str) or None
        Gets one line on resume: ``"resumed 3 chunks, redid 1: chunk 2: <why>"``.

    A chunk is reused only if it passes every check of :class:`wlps.store.ChunkStore`,
    including the schema and value ranges of :mod:`wlps.experiments.chunk_checks`. A trial does
    not depend on how many trials there are, so a resume with more (or fewer) ``n_trials`` and
    the same ``chunk_size`` reuses the chunks whose trial range is unchanged.

    Returns
    -------
    dict of per-trial arrays for trials ``0..n_trials-1``, in order.
    """
    check_options(n_trials, chunk_size=chunk_size, n_jobs=n_jobs, backend=backend, address=address,
                  resume=resume, out_dir=out_dir)
    n_jobs = _bounded_jobs(n_jobs, backend, address, -(-n_trials // chunk_size), report)
    store = None
    if out_dir is not None:
        store = chunk_store(fn, config, out_dir, n_trials, chunk_size)
        store.check_start(resume, overwrite)
    with contextlib.ExitStack() as stack:
        if backend != "sequential":  # connect (or fail) before the folder is touched
            stack.enter_context(_backend(backend, n_jobs, address))
        return _run_chunks(store, fn, config, n_trials, chunk_size, resume, n_jobs, backend, progress,
                           report)


def check_options(n_trials: int, *, chunk_size: int = 250, n_jobs: int = 1, backend: str = "sequential",
                  address: str | None = None, resume: bool = False, out_dir=None) -> None:
    """The checks :func:`run_trials` makes of its options, before anything runs or any folder
    is touched (a missing backend package, an address that is not one)."""
    check("n_trials", n_trials, Interval(1, None, integer=True))
    check("chunk_size", chunk_size, Interval(1, None, integer=True))
    if n_jobs != -1 and not Interval(1, None, integer=True).accepts(n_jobs):
        raise ParameterError(f"n_jobs must be -1 (all cores) or an integer >= 1; got {n_jobs!r}.")
    check("backend", backend, OneOf(BACKENDS))
    if address and backend not in ("dask", "ray"):
        raise ParameterError(f"address is only for the dask or ray backends; got backend {backend!r}.")
    if resume and out_dir is None:
        raise ParameterError("resume needs an output folder (--out) holding the earlier chunks.")
    _check_backend(backend, address)


def chunk_store(fn, config, out_dir, n_trials: int, chunk_size: int):
    """The :class:`wlps.store.ChunkStore` of ``fn`` on ``config`` in ``out_dir``, with the chunk
    checks of :mod:`wlps.experiments.chunk_checks`. Its config hash leaves out ``trials``: a
    trial depends only on (config, index, seed), not on how many trials there are."""
    from ..store import ChunkStore
    from .chunk_checks import chunk_rules

    schema, values = chunk_rules(fn, config)
    trial_cfg = {k: v for k, v in config.to_dict().items() if k != "trials"}
    return ChunkStore(out_dir, trial_cfg, n_trials, chunk_size, schema=schema, check_values=values)


def _bounded_jobs(n_jobs: int, backend: str, address, n_chunks: int, report) -> int:
    """-1 -> all cores; a local backend gets at most one worker per core and per chunk (1000 jobs
    on 2 cores forked ~180 workers that never finished)."""
    cores = os.cpu_count() or 1
    if n_jobs == -1:
        n_jobs = cores
    if address:  # a remote cluster: its cores are not ours to count
        return min(n_jobs, n_chunks)
    bounded = max(1, min(n_jobs, cores, n_chunks))
    if bounded < n_jobs and report is not None and backend != "sequential":
        why = f"the {cores} cores" if bounded == cores else f"the {n_chunks} chunks"
        report(f"n_jobs {n_jobs} is more than {why}; using {bounded}")
    return bounded


def _run_chunks(store, fn, config, n_trials, chunk_size, resume, n_jobs, backend, progress, report):
    from ..store import concat_chunks

    done: dict[int, dict] = {}
    if store is not None:
        store.start(resume)
        if resume:
            done = store.done()
            if report is not None:
                report(_resume_line(len(done), store.rejected))
        ranges = store.ranges()
    else:
        ranges = [(lo, min(lo + chunk_size, n_trials)) for lo in range(0, n_trials, chunk_size)]
    if progress is not None and done:
        progress(sum(ranges[i][1] - ranges[i][0] for i in done))
    todo = [i for i in range(len(ranges)) if i not in done]
    threads = 1 if (n_jobs > 1 or backend not in ("sequential",)) else None
    for i, arrays in _run(todo, fn, config, ranges, threads, backend, n_jobs):
        if store is not None:
            store.write(i, arrays)
        done[i] = arrays
        if store is not None:
            store.write_chunk_map(set(done))
        if progress is not None:
            progress(ranges[i][1] - ranges[i][0])
    if store is not None and not todo:
        store.write_chunk_map(set(done))
    return concat_chunks([done[i] for i in range(len(ranges))])


def _resume_line(n_done: int, rejected: dict) -> str:
    line = f"resumed {n_done} chunk{'' if n_done == 1 else 's'}"
    if rejected:
        first = min(rejected)
        more = f" (and {len(rejected) - 1} more)" if len(rejected) > 1 else ""
        line += f", redid {len(rejected)}: chunk {first}: {rejected[first]}{more}"
    return line


def _run(todo, fn, config, ranges, threads, backend, n_jobs):
    """Yield ``(index, arrays)`` as chunks finish, inside the backend :func:`run_trials` entered.
    The sequential backend runs them in this process without joblib (whose import alone costs
    ~0.1 s of every CLI run)."""
    if not todo:
        return
    if backend == "sequential":
        for i in todo:
            yield _indexed(i, fn, config, *ranges[i], threads)
        return
    from joblib import delayed

    parent = os.getpid()
    yield from _completed(
        todo, lambda i: delayed(_indexed)(i, fn, config, *ranges[i], threads, parent), n_jobs)


def _completed(todo, make_task, n_jobs):
    """Yield ``(index, arrays)`` as chunks finish. Backends that cannot stream results (ray's
    joblib backend) get the tasks in waves of ``n_jobs``, so the parent still stores each wave
    as soon as it is done."""
    import warnings

    from joblib import Parallel

    try:
        with warnings.catch_warnings():  # an interrupt is one line (cli), not joblib's advice too
            warnings.filterwarnings(  # joblib's note on the tasks it dropped (_warn_exit_early)
                "ignore", r".*(tasks have been successfully executed|tasks which were still being)",
                UserWarning)
            yield from Parallel(return_as="generator_unordered")(make_task(i) for i in todo)
        return
    except ValueError as e:
        if "return_as" not in str(e):
            raise
    for lo in range(0, len(todo), n_jobs):
        yield from Parallel()(make_task(i) for i in todo[lo : lo + n_jobs])


def _indexed(i, fn, config, lo, hi, n_threads, parent=None):
    if parent is not None:
        _end_with_parent(parent)
    return i, _task(fn, config, lo, hi, n_threads)
