"""Parallel execution gives identical results across backends, job counts and chunk sizes."""

import numpy as np
import pytest

from wlps import ParameterError
from wlps.experiments.figure1 import Figure1Config, figure1_trials
from wlps.experiments.learn import LearnConfig, learn_trials
from wlps.experiments.runner import run_trials

FIG = Figure1Config(trials=30, iterations=5, samples=60)


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.fixture(scope="module")
def reference():
    return run_trials(figure1_trials, FIG, FIG.trials, chunk_size=FIG.trials)


def test_sequential_chunk_sizes(reference):
    for cs in (1, 7, 29):
        _same(reference, run_trials(figure1_trials, FIG, FIG.trials, chunk_size=cs))


def test_loky_two_jobs(reference):
    _same(reference, run_trials(figure1_trials, FIG, FIG.trials, chunk_size=8, n_jobs=2, backend="loky"))


def test_dask_local_cluster(reference):
    pytest.importorskip("dask.distributed")
    _same(reference, run_trials(figure1_trials, FIG, FIG.trials, chunk_size=6, n_jobs=2, backend="dask"))


def test_learn_trials_split_anywhere():
    cfg = LearnConfig(trials=12, iterations=4, samples=50)
    whole = learn_trials(cfg, range(12))
    parts = [learn_trials(cfg, range(0, 5)), learn_trials(cfg, range(5, 12))]
    _same(whole, {k: np.concatenate([p[k] for p in parts]) for k in whole})


@pytest.mark.parametrize("kw, match", [
    ({"backend": "spark"}, "Did you mean"),
    ({"n_jobs": 0}, "n_jobs"),
    ({"address": "tcp://x:1"}, "address is only for"),
    ({"resume": True}, "resume needs"),
    ({"chunk_size": 0}, "chunk_size"),
])
def test_bad_runner_arguments(kw, match):
    with pytest.raises(ParameterError, match=match):
        run_trials(figure1_trials, FIG, FIG.trials, **kw)


def test_ray_local(reference):
    pytest.importorskip("ray")  # optional extra wlps[ray]; not installed by the test command
    _same(reference, run_trials(figure1_trials, FIG, FIG.trials, chunk_size=6, n_jobs=2, backend="ray"))


def test_a_non_empty_folder_is_refused_without_resume_or_overwrite(tmp_path):
    cfg = Figure1Config(trials=4, iterations=2, samples=40)
    first = run_trials(figure1_trials, cfg, 4, chunk_size=2, out_dir=tmp_path)
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    with pytest.raises(ParameterError, match="already holds results"):
        run_trials(figure1_trials, cfg, 4, chunk_size=2, out_dir=tmp_path)
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before
    _same(first, run_trials(figure1_trials, cfg, 4, chunk_size=2, out_dir=tmp_path, overwrite=True))


def test_n_jobs_minus_one_is_all_cores_and_too_many_jobs_are_capped(reference):
    import os

    notes = []
    _same(reference, run_trials(figure1_trials, FIG, FIG.trials, chunk_size=8, n_jobs=1000,
                                backend="loky", report=notes.append))
    cores = os.cpu_count()
    assert notes == [f"n_jobs 1000 is more than the {cores} cores; using {cores}"] if cores <= 4 else \
        notes == ["n_jobs 1000 is more than the 4 chunks; using 4"]
    _same(reference, run_trials(figure1_trials, FIG, FIG.trials, chunk_size=8, n_jobs=-1, backend="loky"))


def _children(pid):
    from pathlib import Path

    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _running(pid):
    from pathlib import Path

    try:  # a zombie (state Z) has ended; whether anyone reaps it is not ours to test
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in "ZX"
    except OSError:
        return False


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/task"), reason="reads /proc")
@pytest.mark.parametrize("signame", ["SIGINT", "SIGKILL"])
def test_no_loky_worker_is_left_5_s_after_the_parent_is_interrupted_or_killed(signame, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    out = tmp_path / "run"
    with open(tmp_path / "err", "w") as err:  # not a pipe: an orphaned worker would hold it open
        p = subprocess.Popen([sys.executable, "-m", "wlps.cli", "learn", "--trials", "4000",
                              "--iterations", "10", "--samples", "40", "--chunk-size", "8",
                              "--backend", "loky", "--n-jobs", "2", "--out", str(out)],
                             stdout=subprocess.DEVNULL, stderr=err)
    try:
        deadline = time.monotonic() + 120
        work = tmp_path / ".run.partial"  # the run writes there until every file is written
        while time.monotonic() < deadline and not list(work.glob("chunks/chunk-*.npz")):
            time.sleep(0.02)  # the workers have started and finished a chunk
        workers = [c for c in _children(p.pid)
                   if b"loky" in Path(f"/proc/{c}/cmdline").read_bytes()]
        assert len(workers) >= 2, "no loky worker found"
        os.kill(p.pid, getattr(signal, signame))
        code = p.wait(timeout=30)
        gone = time.monotonic() + 5
        while time.monotonic() < gone and any(map(_running, workers)):
            time.sleep(0.05)
        assert [w for w in workers if _running(w)] == []
    finally:
        if p.poll() is None:
            p.kill()
    if signame == "SIGINT":
        lines = (tmp_path / "err").read_text().strip().splitlines()
        assert (code, len(lines)) == (130, 1) and "--resume" in lines[0], lines


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/task"), reason="reads /proc")
def test_a_loky_run_leaves_no_idle_worker_behind(reference):
    """The loky workers that ran a sweep are shut down when it returns (else loky keeps them
    idle for 300 s, and the process waits them out at exit: 303 s for 5 s of work): a thread
    records this process's loky workers while the sweep runs; 5 s after it returned none of
    them is running (loky's resource tracker lives as long as this process, and is not one)."""
    import os
    import threading
    import time
    from pathlib import Path

    seen, stop = set(), threading.Event()

    def watch():
        while not stop.is_set():
            for c in _children(os.getpid()):
                try:
                    if b"LokyProcess" in Path(f"/proc/{c}/cmdline").read_bytes():  # a worker, not the
                        seen.add(c)                                                   # resource tracker
                except OSError:
                    pass
            time.sleep(0.01)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    try:
        _same(reference, run_trials(figure1_trials, FIG, FIG.trials, chunk_size=8, n_jobs=2, backend="loky"))
    finally:
        stop.set()
        t.join()
    assert len(seen) >= 2, "no loky worker seen"
    gone = time.monotonic() + 5
    while time.monotonic() < gone and any(map(_running, seen)):
        time.sleep(0.05)
    assert [w for w in seen if _running(w)] == []
