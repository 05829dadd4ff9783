"""The experiment store: atomic chunks, resume after kill -9, corruption detection."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from wlps.experiments.figure1 import Figure1Config, figure1_trials
from wlps.experiments.runner import run_trials
from wlps.store import ChunkStore, ConfigMismatchError, write_json

CFG = Figure1Config(trials=40, iterations=6, samples=60)


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_write_json_is_atomic_and_rejects_nan(tmp_path):
    p = tmp_path / "x.json"
    write_json(p, {"a": 1.0, "b": float("inf"), "c": np.float64("nan"), "d": np.arange(3)})
    d = json.loads(p.read_text())
    assert d == {"a": 1.0, "b": None, "c": None, "d": [0, 1, 2]}
    assert not list(tmp_path.glob(".*tmp"))


def _payload_offset(path, member):
    """Offset of the array bytes of ``member`` (after its zip local header and npy header)."""
    import struct
    import zipfile

    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
    raw = path.read_bytes()
    n, m = struct.unpack("<HH", raw[info.header_offset + 26: info.header_offset + 30])
    start = info.header_offset + 30 + n + m
    return start + info.file_size - 8  # inside the last 8 bytes of the array data


def test_resume_redoes_missing_corrupted_and_foreign_chunks(tmp_path):
    ref = run_trials(figure1_trials, CFG, CFG.trials, chunk_size=7)
    out = tmp_path / "run"
    first = run_trials(figure1_trials, CFG, CFG.trials, chunk_size=7, out_dir=out)
    _same(ref, first)
    store = ChunkStore(out, CFG.to_dict(), CFG.trials, 7)
    files = sorted((out / "chunks").glob("chunk-*.npz"))
    assert len(files) == 6
    files[0].unlink()  # missing
    data = files[1].read_bytes()
    files[1].write_bytes(data[: len(data) // 2])  # partial write
    b = bytearray(files[2].read_bytes())
    b[_payload_offset(files[2], "sel_ic.npy") + 3] ^= 0xFF  # a flipped data byte: the CRC catches it
    files[2].write_bytes(bytes(b))
    (out / "chunks" / ".chunk-00003.npz.123.tmp").write_bytes(b"junk")  # a crash mid-write
    assert set(store.done()) == {3, 4, 5}
    seen = []
    resumed = run_trials(figure1_trials, CFG, CFG.trials, chunk_size=7, out_dir=out, resume=True,
                         progress=seen.append)
    _same(ref, resumed)
    assert seen[0] == 7 + 7 + 40 - 35  # the three valid chunks were reused, the rest redone
    assert set(store.done()) == set(range(6))


def test_resume_with_another_config_is_refused(tmp_path):
    run_trials(figure1_trials, CFG, CFG.trials, chunk_size=10, out_dir=tmp_path)
    other = Figure1Config(trials=40, iterations=6, samples=60, reading="b")
    with pytest.raises(ConfigMismatchError, match="reading: 'a' vs 'b'"):
        run_trials(figure1_trials, other, other.trials, chunk_size=10, out_dir=tmp_path, resume=True)
    with pytest.raises(ConfigMismatchError, match="chunk_size"):
        run_trials(figure1_trials, CFG, CFG.trials, chunk_size=5, out_dir=tmp_path, resume=True)


def _cli(args, **kw):
    env = dict(os.environ)
    src = os.path.join(os.path.dirname(__file__), os.pardir, "src")
    env["PYTHONPATH"] = os.path.abspath(src) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen([sys.executable, "-m", "wlps.cli", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def test_kill_9_then_resume_equals_an_uninterrupted_run(tmp_path):
    args = ["figure1", "--trials", "600", "--iterations", "60", "--samples", "100", "--chunk-size", "10"]
    full, cut = tmp_path / "full", tmp_path / "cut"
    p = _cli(args + ["--out", str(full)])
    assert p.wait(timeout=300) == 0, p.stderr.read()
    p = _cli(args + ["--out", str(cut)])
    deadline = time.time() + 120
    while time.time() < deadline and len(list((cut / "chunks").glob("chunk-*.npz"))) < 3 \
            if (cut / "chunks").exists() else time.time() < deadline:
        time.sleep(0.005)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert not (cut / "figure1.json").exists(), "the run finished before it could be killed"
    n_before = len(list((cut / "chunks").glob("chunk-*.npz")))
    assert 3 <= n_before < 60
    p = _cli(args + ["--out", str(cut), "--resume"])
    assert p.wait(timeout=300) == 0, p.stderr.read()
    a = json.loads((full / "figure1.json").read_text())
    b = json.loads((cut / "figure1.json").read_text())
    a.pop("timings"), b.pop("timings")
    assert a == b


def test_result_files_get_the_permissions_of_an_ordinary_file(tmp_path):
    old = os.umask(0o022)
    try:
        p = write_json(tmp_path / "r.json", {"a": 1})
        ordinary = tmp_path / "plain"
        ordinary.write_text("x")
    finally:
        os.umask(old)
    assert p.stat().st_mode & 0o777 == ordinary.stat().st_mode & 0o777 == 0o644
