"""Issue 22, the results folder: replaced whole or not at all, one writer at a time.

Each case runs ``wlps run`` (tiny CartPole runs) over a previous folder and checks one line on
stderr, the exit code and the previous folder byte for byte (bytes, inodes, mtimes). A full disk
is faked (ENOSPC at each file in turn) and real (a full tmpfs, where one can be mounted); a kill
is a real SIGKILL of a child process at each file and at the swap; two writers are two real
processes. ``WLPS_FAILURE_TABLE=path`` records each case (see tests/test_failures.py).
"""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from test_cli import run
from test_failures import _fill, _record, _run_case as _case, _snapshot, tmpfs  # noqa: F401 (a fixture)

TINY = ["run", "--env", "CartPole-v1", "--features", "poly:1", "--iterations", "2", "--samples", "200",
        "--episodes", "2"]
SINGLE_FILES = ["manifest.json", "policy.json", "run.json", "run.png"]


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    """A finished single run (seed 0)."""
    src = tmp_path_factory.mktemp("single") / "X"
    assert run(TINY + ["--out", str(src)], _NoCapture())[0] == 0
    assert sorted(p.name for p in src.iterdir()) == SINGLE_FILES
    return src


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """A finished sweep (seeds 0-1)."""
    src = tmp_path_factory.mktemp("sweep") / "S"
    assert run(TINY + ["--seeds", "0-1", "--out", str(src)], _NoCapture())[0] == 0
    return src


class _NoCapture:
    def readouterr(self):
        class R:
            out = err = ""
        return R()


@pytest.fixture
def X(single, tmp_path):
    dst = tmp_path / "X"
    shutil.copytree(single, dst)
    return dst


# ------------------------------------------------------------------ a full disk, faked at each file
@pytest.mark.parametrize("name", SINGLE_FILES)
def test_a_full_disk_at_any_file_leaves_the_old_folder(name, X, monkeypatch, capsys):
    """The issue's case: --seed 3 --overwrite over a seed-0 run, ENOSPC at one file; it used to
    leave run.json and policy.json of seed 3 beside run.png and manifest.json of seed 0."""
    import wlps.store

    real = wlps.store._atomic_write_bytes

    def full(path, data):
        if path.name == name:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, data)

    monkeypatch.setattr(wlps.store, "_atomic_write_bytes", full)
    _case(f"a full disk at {name} (faked ENOSPC), --seed 3 --overwrite over a seed-0 run",
          TINY + ["--seed", "3", "--overwrite", "--out", str(X)], X, capsys, 1, "No space left on device")
    assert sorted(p.name for p in X.parent.iterdir()) == [".X.lock", "X"]  # no work folder left


def test_a_real_full_disk_while_writing_run_png_leaves_the_old_folder(tmpfs, single, monkeypatch, capsys):
    import wlps.plotting

    X = tmpfs / "X"
    shutil.copytree(single, X)
    real = wlps.plotting.plot_gym_run

    def fill_then_plot(*a, **k):
        _fill(tmpfs)
        return real(*a, **k)

    monkeypatch.setattr(wlps.plotting, "plot_gym_run", fill_then_plot)
    _case("a real full disk (tmpfs) while writing run.png, --seed 3 --overwrite",
          TINY + ["--seed", "3", "--overwrite", "--out", str(X)], X, capsys, 1, "No space left on device",
          names=[(tmpfs, "TMPFS")])
    assert sorted(p.name for p in tmpfs.iterdir()) == [".X.lock", "X", "filler"]


# ------------------------------------------------------------------ a kill at any file, or at the swap
_KILLER = """
import os, signal, sys
import wlps.store as st
where = sys.argv[1]
real_write, real_exchange = st._atomic_write_bytes, st._exchange
def write(path, data):
    if path.name == where:
        os.kill(os.getpid(), signal.SIGKILL)
    return real_write(path, data)
def exchange(a, b):
    if where == "swap":
        os.kill(os.getpid(), signal.SIGKILL)
    done = real_exchange(a, b)
    if where == "after-swap":
        os.kill(os.getpid(), signal.SIGKILL)
    return done
st._atomic_write_bytes, st._exchange = write, exchange
from wlps.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("where", SINGLE_FILES + ["swap", "after-swap"])
def test_a_kill_at_any_file_leaves_the_old_folder_or_the_new_one(where, X, tmp_path):
    before = _snapshot(X)
    argv = TINY + ["--seed", "3", "--overwrite", "--out", str(X)]
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", _KILLER, where] + argv, capture_output=True, text=True,
                       timeout=120)
    seconds = time.perf_counter() - t0
    assert p.returncode == -signal.SIGKILL, p.stderr
    after = _snapshot(X)
    if where == "after-swap":  # the new folder, whole: seed 3's four files
        assert sorted(str(k) for k in after) == SINGLE_FILES
        assert json.loads((X / "run.json").read_text())["config"]["seed"] == 3
    else:
        assert after == before
    _record(f"kill -9 at {where}", argv, p.returncode, p.stderr, "new folder, whole" if where == "after-swap"
            else after == before, [(X, "X"), (tmp_path, "TMP")], seconds)
    # the next run cleans up what the killed one left, and succeeds
    code, _, err = run(TINY + ["--seed", "4", "--overwrite", "--out", str(X)], _NoCapture())
    assert code == 0
    assert json.loads((X / "run.json").read_text())["config"]["seed"] == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == [".X.lock", "X"]


# ------------------------------------------------------------------ one writer per folder
def _cli(argv, **kw):
    return subprocess.Popen([sys.executable, "-m", "wlps.cli"] + argv, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def test_two_writers_one_runs_and_the_other_is_refused_naming_the_first(sweep, tmp_path):
    """Two --overwrite sweeps into one folder, the second started while the first runs: both
    used to exit 0 and print "wrote ...", with only the second's results on disk."""
    S = tmp_path / "S"
    shutil.copytree(sweep, S)
    first = _cli(TINY[:-4] + ["--iterations", "40", "--samples", "400", "--episodes", "2",
                              "--seeds", "0-1", "--overwrite", "--out", str(S)])
    lock = tmp_path / ".S.lock"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and f"pid {first.pid}" not in (lock.read_text() if lock.exists() else ""):
        time.sleep(0.02)
    assert first.poll() is None, "the first writer ended before the second started"
    before = _snapshot(S)
    argv = TINY + ["--seeds", "0-1", "--overwrite", "--out", str(S)]
    t0 = time.perf_counter()
    second = subprocess.run([sys.executable, "-m", "wlps.cli"] + argv, capture_output=True, text=True,
                            timeout=60)
    seconds = time.perf_counter() - t0
    untouched = _snapshot(S) == before  # the first writes into its work folder until it ends
    still_running = first.poll() is None
    out, err = first.communicate(timeout=300)
    lines = second.stderr.strip().splitlines()
    _record("a second writer while the first runs (two real processes)", argv, second.returncode,
            second.stderr, untouched if still_running else None, [(S, "S"), (tmp_path, "TMP")], seconds)
    assert untouched
    assert (second.returncode, len(lines), second.stdout) == (2, 1, ""), second.stderr
    assert f"is being written by another process (pid {first.pid}, wlps run" in lines[0]
    assert still_running and first.returncode == 0, err
    # what the first printed is on disk: its 40-iteration runs
    assert f"to {S}" in out
    for s in (0, 1):
        assert json.loads((S / f"seed-{s}" / "run.json").read_text())["config"]["iterations"] == 40


def test_the_lock_of_a_killed_writer_is_taken_over(X, tmp_path, capsys):
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\n"
                               "from wlps.store import ResultsFolder\n"
                               "with ResultsFolder(sys.argv[1], overwrite=True):\n"
                               "    print('held', flush=True); time.sleep(600)\n", str(X)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        code, _, err = run(TINY + ["--overwrite", "--out", str(X)], capsys)
        assert code == 2 and f"pid {holder.pid}" in err  # held: refused
    finally:
        holder.kill()
        holder.wait()
    code, _, err = run(TINY + ["--seed", "5", "--overwrite", "--out", str(X)], capsys)
    assert code == 0, err  # the dead process's lock file is still there; its lock is not
    assert json.loads((X / "run.json").read_text())["config"]["seed"] == 5


# ------------------------------------------------------------------ --overwrite replaces the folder whole
def test_a_single_run_over_a_sweep_replaces_the_whole_folder(sweep, tmp_path, capsys):
    S = tmp_path / "S"
    shutil.copytree(sweep, S)
    code, _, err = run(TINY + ["--overwrite", "--out", str(S)], capsys)
    assert code == 0, err
    assert sorted(p.name for p in S.iterdir()) == SINGLE_FILES  # no seed-*, chunks or summary left
    code, _, err = run(TINY + ["--seeds", "0-1", "--overwrite", "--out", str(S)], capsys)
    assert code == 0, err
    assert "policy.json" not in {p.name for p in S.iterdir()}  # no single run's policy beside the sweep


def test_an_overwrite_that_fails_on_its_first_trial_keeps_the_old_chunks(sweep, tmp_path, monkeypatch, capsys):
    import wlps.training as gr

    S = tmp_path / "S"
    shutil.copytree(sweep, S)

    def broken(*a, **k):
        raise OSError(errno.EIO, os.strerror(errno.EIO), "a sub-environment")

    monkeypatch.setattr(gr.sweeps, "train", broken)
    _case("an --overwrite sweep that fails on its first trial", TINY + ["--seeds", "0-1", "--overwrite",
          "--out", str(S)], S, capsys, 1, "Input/output error")
    monkeypatch.undo()
    code, _, err = run(TINY + ["--seeds", "0-1", "--resume", "--out", str(S)], capsys)
    assert (code, err.strip()) == (0, "wlps run: resumed 2 chunks"), err


def test_a_non_results_folder_is_never_replaced(tmp_path, capsys):
    home = tmp_path / "home"
    home.mkdir()
    (home / "notes.txt").write_text("mine")
    _case("--overwrite of a folder wlps did not write", TINY + ["--overwrite", "--out", str(home)], home,
          capsys, 2, "holds files wlps did not write (notes.txt)")


# ------------------------------------------------------------------ resume, interrupts, output paths first
def test_resume_of_a_single_run_folder_says_so(X, capsys):
    _case("--seeds --resume into a single-run folder", TINY + ["--seeds", "0-1", "--resume", "--out", str(X)],
          X, capsys, 2, "found a single run")


def test_an_interrupted_single_run_does_not_suggest_resume(X, monkeypatch, capsys):
    import wlps.training as gr

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(gr.TrainingRun, "advance", interrupted)  # in the middle of the training
    line, _ = _case("Ctrl-C of a single run", TINY + ["--overwrite", "--out", str(X)], X, capsys, 130,
                    "is as it was")
    assert "--resume" not in line


def test_an_interrupt_with_the_default_out_names_it(tmp_path, monkeypatch, capsys):
    import wlps.training as gr

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(gr.sweeps, "gym_trials", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    code, _, err = run(TINY + ["--seeds", "0-1"], capsys)
    assert code == 130 and "for results/run-CartPole-v1" in err and "None" not in err, err


@pytest.mark.parametrize("case, argv, code, needle", [
    ("run --out under /proc (checked before training)", TINY + ["--out", "/proc/wlps-no-such/out"], 1,
     "/proc/wlps-no-such"),
    ("bench learning --out under /proc (before the benchmark)",
     ["bench", "learning", "--seeds", "1", "--out", "/proc/wlps-no-such/out"], 1, "/proc/wlps-no-such"),
    ("bench model-based --out under /proc (before the benchmark)",
     ["bench", "model-based", "--seeds", "1", "--out", "/proc/wlps-no-such/out"], 1, "/proc/wlps-no-such"),
])
def test_the_output_path_is_checked_before_any_work(case, argv, code, needle, X, capsys):
    _, seconds = _case(case, argv, X, capsys, code, needle)
    assert seconds < 2


def test_a_second_run_does_not_wait_for_its_check(X, capsys):
    """A lock is refused at once (no wait), and a non-empty folder without --overwrite too."""
    _, seconds = _case("a new run into a non-empty folder", TINY + ["--out", str(X)], X, capsys, 2,
                       "--overwrite")
    assert seconds < 2


def test_a_symlinked_out_replaces_the_folder_it_points_to(single, tmp_path, capsys):
    real = tmp_path / "real"
    shutil.copytree(single, real)
    link = tmp_path / "link"
    link.symlink_to(real)
    code, _, err = run(TINY + ["--seed", "3", "--overwrite", "--out", str(link)], capsys)
    assert code == 0, err
    assert link.is_symlink() and json.loads((real / "run.json").read_text())["config"]["seed"] == 3


@pytest.mark.parametrize("case, argv, needle", [
    ("verify --out a folder of another command's results", ["verify", "--quick"],
     "holds the results of another command"),
    ("bench learning --out a folder of another command's results", ["bench", "learning", "--seeds", "1"],
     "holds the results of another command"),
])
def test_a_command_without_overwrite_never_replaces_another_commands_results(case, argv, needle, X, capsys):
    _, seconds = _case(case, argv + ["--out", str(X)], X, capsys, 2, needle)
    assert seconds < 2


def test_the_root_of_the_file_system_is_refused(capsys):
    code, _, err = run(TINY + ["--overwrite", "--out", "/"], capsys)
    assert code == 2 and "root of the file system" in err and not os.path.exists("/..lock"), err


def test_what_a_killed_single_run_left_does_not_block_the_next_run(tmp_path, capsys):
    """A single run has no chunks to resume: its work folder is garbage, cleared by the next run."""
    (tmp_path / ".new.partial").mkdir()
    (tmp_path / ".new.partial" / "run.json").write_text("{}")
    code, _, err = run(TINY + ["--out", str(tmp_path / "new")], capsys)
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == [".new.lock", "new"]
