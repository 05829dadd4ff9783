"""Every failing case of issue 13, run through the CLI: one line on stderr, the stated exit code,
and a previous results folder left untouched (same files, bytes, inodes and mtimes); every
tampered chunk redone and reported.

Real conditions where this machine allows them (as root: an immutable folder by ``chattr +i``, a
read-only bind mount, a full tmpfs); each case says what it fakes otherwise.
``WLPS_FAILURE_TABLE=path pytest tests/test_failures.py`` also appends each case's outcome to
``path`` (JSON lines); ``python tests/test_failures.py path`` prints them as a table.
"""

import contextlib
import errno
import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from test_cli import FIG_SMALL, LEARN_SMALL, run
from wlps.cli import main


def _snapshot(folder):
    """Each file's bytes, inode and mtime: an atomic rewrite with the same bytes still shows."""
    return {p.relative_to(folder): (p.read_bytes(), p.stat().st_ino, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def previous(tmp_path_factory):
    src = tmp_path_factory.mktemp("previous") / "X"
    assert main(FIG_SMALL + ["--out", str(src)]) == 0
    assert len(list((src / "chunks").glob("chunk-*.npz"))) == 4
    return src


@pytest.fixture
def X(previous, tmp_path):
    """A fresh copy of the previous run (4 chunks, figure1.json, PNGs, manifest)."""
    dst = tmp_path / "X"
    shutil.copytree(previous, dst)
    return dst


def _record(case, argv, code, err, untouched, names=(), seconds=None):
    """Append the outcome to $WLPS_FAILURE_TABLE, with each (path, name) of ``names`` shortened."""
    path = os.environ.get("WLPS_FAILURE_TABLE")
    if path:
        command, err = "wlps " + " ".join(argv), err.strip()
        for long, short in sorted(names, key=lambda n: -len(str(n[0]))):
            command, err = command.replace(str(long), short), err.replace(str(long), short)
        with open(path, "a") as f:
            f.write(json.dumps({"case": case, "command": command, "code": code, "stderr": err,
                                "untouched": untouched, "seconds": seconds}) + "\n")


def _run_case(case, argv, X, capsys, code, needle, *, names=()):
    """Run ``argv``: one line on stderr holding ``needle``, exit ``code``, ``X`` byte for byte as
    it was. Returns (the line, seconds)."""
    before = _snapshot(X)
    t0 = time.perf_counter()
    got, _, err = run(argv, capsys)
    seconds = time.perf_counter() - t0
    lines = err.strip().splitlines()
    untouched = _snapshot(X) == before
    _record(case, argv, got, err, untouched, [(X, "X"), (X.parent, "TMP"), *names], seconds)
    assert (got, len(lines)) == (code, 1), err
    assert needle in lines[0] and "Traceback" not in err, lines[0]
    assert untouched
    return lines[0], seconds


# ------------------------------------------------------------------ the environment, faked or real
def _no_dask(monkeypatch):
    for name in ("distributed", "distributed.comm", "dask.distributed"):
        monkeypatch.setitem(sys.modules, name, None)  # import of these now raises ImportError


def _no_ray(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)


def _needs_dask(monkeypatch):
    pytest.importorskip("distributed")


def _unreachable_scheduler(monkeypatch):
    dd = pytest.importorskip("dask.distributed")

    def client(*a, **k):  # what Client raises after its 10 s timeout, without waiting for it
        raise OSError("Timed out trying to connect to tcp://127.0.0.1:1 after 10 s")

    monkeypatch.setattr(dd, "Client", client)


def _interrupt(monkeypatch):
    import wlps.experiments.figure1

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(wlps.experiments.figure1, "figure1_trials", interrupted)


@contextlib.contextmanager
def _immutable(folder):
    """chattr +i on the folder and everything in it: not even root may change them."""
    if subprocess.run(["chattr", "-R", "+i", str(folder)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not available here")
    try:
        yield
    finally:
        subprocess.run(["chattr", "-R", "-i", str(folder)], check=True)


@contextlib.contextmanager
def _read_only(folder):
    """A read-only bind mount over the folder: EROFS for every write, root included."""
    ok = subprocess.run(["mount", "--bind", str(folder), str(folder)], capture_output=True).returncode == 0
    if not ok:
        pytest.skip("cannot bind-mount here (needs root and CAP_SYS_ADMIN)")
    try:
        subprocess.run(["mount", "-o", "remount,bind,ro", str(folder)], check=True, capture_output=True)
        yield
    finally:
        subprocess.run(["umount", str(folder)], check=True)


# ------------------------------------------------------------------ the cases of the issue
FAILS = [  # case, extra argv (X = the previous results folder), setup, exit code, needle
    ("--out an existing file", ["--out", "X/figure1.json"], None, 2, "is a file"),
    ("--out a path under a file", ["--out", "X/figure1.json/sub"], None, 2, "under the file"),
    ("--out under /proc", ["--out", "/proc/wlps-no-such/out"], None, 1, "/proc/wlps-no-such"),
    ("an immutable folder (chattr -R +i)", ["--out", "X", "--overwrite"], _immutable, 1,
     "cannot write into the results folder (Operation not permitted)"),
    ("an immutable folder, --resume", ["--out", "X", "--resume"], _immutable, 1,
     "cannot write into the results folder (Operation not permitted)"),
    ("a read-only folder (ro bind mount)", ["--out", "X", "--overwrite"], _read_only, 1,
     "cannot write into the results folder (Read-only file system)"),
    ("a new run into a non-empty folder", ["--out", "X", "--seed", "7"], None, 2, "--overwrite"),
    ("--resume of another run", ["--out", "X", "--seed", "7", "--resume"], None, 2, "different run"),
    ("--backend dask without dask", ["--out", "X", "--seed", "7", "--backend", "dask"], _no_dask, 2,
     "needs dask"),
    ("... and with --overwrite", ["--out", "X", "--seed", "7", "--backend", "dask", "--overwrite"],
     _no_dask, 2, "needs dask"),
    ("--backend dask --address tcp://127.0.0.1:1 without dask",
     ["--out", "X", "--backend", "dask", "--address", "tcp://127.0.0.1:1", "--overwrite"], _no_dask, 2,
     "needs dask"),
    ("--backend ray without ray", ["--out", "X", "--seed", "7", "--backend", "ray", "--overwrite"],
     _no_ray, 2, "needs ray"),
    ("--address notaurl", ["--out", "X", "--backend", "dask", "--address", "notaurl", "--overwrite"],
     _needs_dask, 2, "address must be"),
    ("an unreachable scheduler (Client's timeout faked)",
     ["--out", "X", "--backend", "dask", "--address", "tcp://127.0.0.1:1", "--resume"],
     _unreachable_scheduler, 1, "cannot reach the Dask scheduler"),
    ("--chunk-size 0", ["--out", "X", "--chunk-size", "0", "--overwrite"], None, 2, "chunk_size"),
    ("--n-jobs 0", ["--out", "X", "--n-jobs", "0", "--overwrite"], None, 2, "n_jobs"),
    ("--address without a cluster backend", ["--out", "X", "--address", "tcp://x:1", "--overwrite"],
     None, 2, "address is only for"),
    ("an interrupt (KeyboardInterrupt raised in the trials)", ["--out", "NEW"], _interrupt, 130,
     "--resume"),
]


@pytest.mark.parametrize("case, extra, setup, code, needle", FAILS, ids=[c[0] for c in FAILS])
def test_figure1_failure_is_one_line_and_leaves_the_previous_results_untouched(
        case, extra, setup, code, needle, X, monkeypatch, capsys):
    monkeypatch.delenv("WLPS_DEBUG", raising=False)
    paths = {"X": str(X), "NEW": str(X.parent / "new")}
    argv = FIG_SMALL + [paths.get(a) or (a.replace("X", str(X), 1) if a.startswith("X/") else a)
                        for a in extra]
    with contextlib.ExitStack() as stack:
        if setup in (_immutable, _read_only):
            stack.enter_context(setup(X))
        elif setup is not None:
            setup(monkeypatch)
        _run_case(case, argv, X, capsys, code, needle)


@pytest.mark.parametrize("case, argv, code, needle", [
    ("learn --beta 0 (refused before running)", LEARN_SMALL + ["--beta", "0", "--overwrite"], 2, "beta"),
    ("bench figure1 --samples", ["bench", "figure1", "--samples", "5"], 2, "does not take --samples"),
    ("bench figure1 --repeats 0", ["bench", "figure1", "--repeats", "0"], 2, "repeats must be an integer >= 1"),
])
def test_bad_input_elsewhere_is_one_line_before_any_write(case, argv, code, needle, X, capsys):
    _run_case(case, argv + (["--out", str(X)] if argv[0] == "learn" else []), X, capsys, code, needle)


def test_a_full_disk_faked_is_one_line_exit_1(X, monkeypatch, capsys):
    """Where no tmpfs can be mounted (see the real case below): every result write fails with
    ENOSPC, as the first one on a full disk does; the refused-before-any-write previous folder
    is not the one written to."""
    import wlps.store

    def full(path, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(wlps.store, "_atomic_write_bytes", full)
    _run_case("a full disk (faked: every write fails with ENOSPC)",
              LEARN_SMALL + ["--out", str(X.parent / "new")], X, capsys, 1, "No space left on device")


def test_a_closed_pipe_ends_silently(tmp_path):
    """`wlps learn | head -1`: the reader is gone; exit 141 (128 + SIGPIPE) and nothing on stderr."""
    r, w = os.pipe()
    os.close(r)
    argv = LEARN_SMALL + ["--out", str(tmp_path / "o")]
    try:
        p = subprocess.run([sys.executable, "-m", "wlps.cli"] + argv, stdout=w, stderr=subprocess.PIPE,
                           text=True, timeout=120)
    finally:
        os.close(w)
    _record("wlps learn | head -1 (closed pipe)", argv + ["| head -1"], p.returncode, p.stderr, None,
            [(tmp_path, "TMP")])
    assert (p.returncode, p.stderr) == (141, "")


# ------------------------------------------------------------------ a full disk while writing the PNG
def _fill(folder):
    """Fill the file system of ``folder``: the next write gets ENOSPC from the kernel."""
    fd = os.open(folder / "filler", os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    try:
        for size in (1 << 20, 4096, 1):  # down to the last byte of the last block
            try:
                while os.write(fd, b"\0" * size):
                    pass
            except OSError as e:
                assert e.errno == errno.ENOSPC
    finally:
        os.close(fd)


@pytest.fixture
def tmpfs(tmp_path):
    mnt = tmp_path / "small-disk"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root and CAP_SYS_ADMIN)")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


def test_a_full_disk_while_writing_the_png_is_one_line_and_leaves_no_partial_file(tmpfs, previous,
                                                                                   monkeypatch, capsys):
    """A real ENOSPC: the tmpfs is filled when the plots are drawn (in the helper process, then
    again in this one), after the chunks and figure1.json were written."""
    import wlps.plotting

    X = tmpfs / "X"
    shutil.copytree(previous, X)
    new = tmpfs / "new"
    draw = wlps.plotting.PlotHelper.draw

    def full_then_draw(self, jobs):
        _fill(tmpfs)
        return draw(self, jobs)

    monkeypatch.setattr(wlps.plotting.PlotHelper, "draw", full_then_draw)
    before = _snapshot(X)
    argv = FIG_SMALL + ["--out", str(new)]
    code, _, err = run(argv, capsys)
    lines = err.strip().splitlines()
    _record("a full disk while writing the PNG (real ENOSPC on a tmpfs)", argv, code, err,
            _snapshot(X) == before, [(tmpfs, "TMPFS")])
    assert (code, len(lines)) == (1, 1), err
    assert "No space left on device" in lines[0] and "Traceback" not in err
    assert _snapshot(X) == before
    assert not new.exists()  # the folder appears whole or not at all
    left = sorted(p.name for p in (tmpfs / ".new.partial").iterdir())  # kept: it holds the chunks
    assert "figure1.png" not in left and not [n for n in left if n.endswith(".tmp")], left
    (tmpfs / "filler").unlink()
    monkeypatch.setattr(wlps.plotting.PlotHelper, "draw", draw)
    code, _, err = run(FIG_SMALL + ["--out", str(new), "--resume"], capsys)
    assert (code, err.strip()) == (0, "wlps figure1: resumed 4 chunks"), err
    assert (new / "figure1.png").read_bytes()[:4] == b"\x89PNG"


def test_a_png_write_that_fails_leaves_the_old_png(tmp_path, monkeypatch):
    """Faked where no tmpfs can be mounted: fsync of the PNG's temp file fails with ENOSPC (as
    on a full disk with delayed allocation). The old file stays, no temp file is left."""
    import wlps.store
    from wlps.plotting import new_figure, save_figure

    png = tmp_path / "a.png"
    png.write_bytes(b"old")
    real = os.fsync

    def fsync(fd):
        if os.path.basename(os.readlink(f"/proc/self/fd/{fd}")).startswith(".a.png."):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    if not os.path.exists("/proc/self/fd"):
        pytest.skip("reads /proc/self/fd")
    monkeypatch.setattr(wlps.store.os, "fsync", fsync)
    fig = new_figure((2, 2))
    fig.subplots().plot([0, 1])
    with pytest.raises(OSError, match="No space left"):
        save_figure(fig, png)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"] and png.read_bytes() == b"old"


def test_pngs_get_the_mode_of_the_other_result_files(tmp_path):
    from wlps.plotting import new_figure, save_figure
    from wlps.store import write_json

    old = os.umask(0o027)
    try:
        fig = new_figure((2, 2))
        fig.subplots().plot([0, 1])
        save_figure(fig, tmp_path / "a.png")
        write_json(tmp_path / "a.json", {})
    finally:
        os.umask(old)
    assert (tmp_path / "a.png").stat().st_mode & 0o777 == (tmp_path / "a.json").stat().st_mode & 0o777 == 0o640


# ------------------------------------------------------------------ tampered chunks: redone, reported
def _tamper_cases():
    """The issue's four cases and an impossible value, through the CLI (every value rule is
    tested on the library in tests/test_store.py)."""
    import test_store as ts

    return [("edited values (SHA-256 not updated)", ts._edit_values, False, "SHA-256"),
            ("an impossible order 9 (SHA-256 updated)", ts._impossible_order, True, "order 9"),
            ("a missing array (SHA-256 updated)", ts._drop_array, True, "lacks the array 'sel_ic'"),
            ("a wrong shape (SHA-256 updated)", ts._wrong_shape, True, "'sel_ic' is"),
            ("an oversized member (SHA-256 updated)", ts._oversized, True, "more than its shape allows")]


@pytest.mark.parametrize("case, change, fix_sha, why", _tamper_cases(), ids=[c[0] for c in _tamper_cases()])
def test_a_tampered_chunk_is_redone_and_reported_by_the_cli(case, change, fix_sha, why, X, capsys):
    from test_store import _tamper

    def result(folder):
        d = json.loads((folder / "figure1.json").read_text())
        d.pop("timings")
        return d

    expected = result(X)
    _tamper(X / "chunks" / "chunk-00001.npz", change, fix_sha=fix_sha)
    argv = FIG_SMALL + ["--out", str(X), "--resume"]
    code, _, err = run(argv, capsys)
    _record(f"tampered chunk: {case}", argv, code, err, "redone; figure1.json as before",
            [(X, "X")])
    assert (code, len(err.strip().splitlines())) == (0, 1), err
    assert err.strip().startswith("wlps figure1: resumed 3 chunks, redid 1: chunk 1: ") and why in err
    assert result(X) == expected


def _table(path) -> str:
    rows = [json.loads(line) for line in open(path)]
    out = ["| case | command | exit code | stderr line | folder untouched | s |", "|---|---|---|---|---|---|"]
    for r in rows:
        cell = lambda s: str(s).replace("|", "\\|")  # noqa: E731
        untouched = {True: "yes", False: "NO", None: "n/a"}.get(r["untouched"], r["untouched"])
        sec = "" if r.get("seconds") is None else f"{r['seconds']:.2f}"
        out.append(f"| {cell(r['case'])} | `{cell(r['command'])}` | {r['code']} | "
                   f"{cell(r['stderr']) or '(none)'} | {untouched} | {sec} |")
    return "\n".join(out)


if __name__ == "__main__":
    print(_table(sys.argv[1]))
