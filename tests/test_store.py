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
from wlps.experiments.runner import chunk_store, run_trials
from wlps.store import ConfigMismatchError, write_json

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
    store = chunk_store(figure1_trials, CFG, out, CFG.trials, 7)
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
    work = tmp_path / ".cut.partial"  # the run writes there; cut appears whole, at the end
    deadline = time.time() + 120
    while time.time() < deadline and len(list((work / "chunks").glob("chunk-*.npz"))) < 3 \
            if (work / "chunks").exists() else time.time() < deadline:
        time.sleep(0.005)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert not cut.exists(), "the run finished before it could be killed, or left a partial folder"
    n_before = len(list((work / "chunks").glob("chunk-*.npz")))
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


def _tamper(path, change, *, fix_sha):
    """Rewrite chunk ``path`` with ``change(arrays)`` applied (valid zip CRCs, the same config
    hash and range); with ``fix_sha`` also record the new SHA-256 in chunks.json, as a careful
    editor would."""
    import hashlib
    import io

    import inspect

    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    m = json.loads((path.parent.parent / "chunks.json").read_text())
    changed = change(arrays, m) if len(inspect.signature(change).parameters) == 2 else change(arrays)
    buf = io.BytesIO()
    np.savez_compressed(buf, **changed)  # deflated, so an oversized member stays a small file
    path.write_bytes(buf.getvalue())
    if fix_sha:
        entry = next(c for c in m["chunks"] if c["file"] == path.name)
        entry["sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
        (path.parent.parent / "chunks.json").write_text(json.dumps(m))


def _edit_values(a):
    a = dict(a)
    a["sel_ic"] = np.where(a["sel_ic"] == 1, 3, a["sel_ic"])  # counts moved from k=1 to k=3
    return a


def _drop_array(a):
    return {k: v for k, v in a.items() if k != "sel_ic"}


def _wrong_shape(a):
    return dict(a, sel_ic=a["sel_ic"][..., :1])


def _oversized(a):
    return dict(a, sel_ic=np.zeros((a["sel_ic"].shape[0], 2_000_000), a["sel_ic"].dtype))


def _impossible_order(a):
    return dict(a, sel_ic=np.where(a["sel_ic"] == 1, 9, a["sel_ic"]))  # the order 9


def _counts_do_not_add_up(a):
    failed = a["failed_ic"].copy()
    failed[0] = True  # counted as diverged, yet it still has an order at the last iteration
    return dict(a, failed_ic=failed)


def _nan_policy(a):
    final = a["final_wll"].copy()
    final[1, 1] = np.nan  # a trial that did not stop has a policy
    return dict(a, final_wll=final)


def _drop_array_and_its_schema(a, chunk_map):
    chunk_map["schema"].pop("sel_ic")  # the schema to check against comes from the code, not here
    return _drop_array(a)


CHUNK_CFG = Figure1Config(trials=8, iterations=3, samples=40)


@pytest.mark.parametrize("change, fix_sha, why", [
    (_edit_values, False, "SHA-256"),
    (_drop_array, False, "SHA-256"),
    (_drop_array, True, "it lacks the array 'sel_ic'"),
    (_drop_array_and_its_schema, True, "it lacks the array 'sel_ic'"),
    (_wrong_shape, True, "'sel_ic' is"),
    (_oversized, True, "more than its shape allows"),
    (_impossible_order, True, "sel_ic holds the order 9, not one of the candidates"),
    (_counts_do_not_add_up, True, "do not add up to the 4 trials"),
    (_nan_policy, True, "final_wll holds NaN"),
])
def test_a_tampered_chunk_is_redone_and_reported(change, fix_sha, why, tmp_path):
    ref = run_trials(figure1_trials, CHUNK_CFG, 8, chunk_size=4, out_dir=tmp_path)
    _tamper(tmp_path / "chunks" / "chunk-00001.npz", change, fix_sha=fix_sha)
    store = chunk_store(figure1_trials, CHUNK_CFG, tmp_path, 8, 4)
    assert set(store.done()) == {0}
    assert why in store.rejected[1]
    reports = []
    _same(ref, run_trials(figure1_trials, CHUNK_CFG, 8, chunk_size=4, out_dir=tmp_path, resume=True,
                          report=reports.append))
    assert reports == [f"resumed 1 chunk, redid 1: chunk 1: {store.rejected[1]}"]
    assert set(chunk_store(figure1_trials, CHUNK_CFG, tmp_path, 8, 4).done()) == {0, 1}


def test_git_commit_comes_from_the_install_record_not_the_surrounding_repo(tmp_path):
    from pathlib import Path

    from wlps.store import _git_commit

    repo = Path(__file__).resolve().parent.parent
    assert _git_commit({"url": "https://x/y.git", "vcs_info": {"vcs": "git", "commit_id": "abc123"}}) == "abc123"
    # a wheel, or a plain directory install, has no checkout to ask, wherever it was unpacked
    assert _git_commit({"url": "file:///somewhere/wlps.whl", "archive_info": {}}) is None
    assert _git_commit({"url": "file:///not/editable", "dir_info": {}}) is None
    editable = {"url": repo.as_uri(), "dir_info": {"editable": True}}
    assert _git_commit(editable, source=tmp_path / "wlps" / "store.py") is None  # not that checkout's file
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True)
    if head.returncode == 0:
        assert _git_commit(editable, source=repo / "src" / "wlps" / "store.py") == head.stdout.strip()


def test_the_chunk_checks_accept_what_each_code_path_produces():
    """The schema and value rules must hold for real output (else every resume redoes all)."""
    from wlps.envs.lqg import LQGTask
    from wlps.experiments.chunk_checks import chunk_rules
    from wlps.experiments.learn import LearnConfig, learn_trials
    from wlps.store import _schema_mismatch

    unstable = LQGTask(reward_offset=5.0, reset_bound=5.0, action_bound=5.0)
    cases = [(figure1_trials, Figure1Config(trials=6, iterations=4, samples=40)),
             (figure1_trials, Figure1Config(trials=6, iterations=4, samples=30, reading="b", orders=(2, 4))),
             (figure1_trials, Figure1Config(trials=4, iterations=4, samples=30, learner="recommended")),
             (figure1_trials, Figure1Config(trials=12, iterations=6, samples=40, start=(0.0, -0.1),
                                            negative_weights="stop", task=unstable)),
             (figure1_trials, Figure1Config(trials=6, iterations=4, samples=30, start=(0.0, -0.1),
                                            negative_weights="stop", task=unstable, learner="recommended",
                                            select_every=2)),
             (learn_trials, LearnConfig(trials=6, iterations=4, samples=30)),
             (learn_trials, LearnConfig(trials=12, iterations=6, samples=20, negative_weights="stop",
                                        task=LQGTask(reward_offset=0.0)))]
    stopped = []
    for fn, cfg in cases:
        arrays = fn(cfg, range(cfg.trials))
        schema, values = chunk_rules(fn, cfg)
        assert _schema_mismatch(arrays, schema, cfg.trials) is None
        assert values(arrays) is None
        stopped.append(int(np.sum(arrays["failed_ic"] if "failed_ic" in arrays else arrays["status"] != 0)))
    assert stopped[3] > 0 and stopped[4] > 0 and stopped[6] > 0, stopped  # the stop rules ran on both paths


def test_more_trials_on_resume_reuse_the_chunks_with_the_same_range(tmp_path):
    small, big = Figure1Config(trials=10, iterations=3, samples=40), Figure1Config(trials=16, iterations=3, samples=40)
    run_trials(figure1_trials, small, 10, chunk_size=4, out_dir=tmp_path)
    kept = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted((tmp_path / "chunks").glob("*.npz"))[:2]}
    reports, seen = [], []
    got = run_trials(figure1_trials, big, 16, chunk_size=4, out_dir=tmp_path, resume=True,
                     report=reports.append, progress=seen.append)
    _same(run_trials(figure1_trials, big, 16, chunk_size=16), got)
    assert reports == ["resumed 2 chunks, redid 1: chunk 2: it holds trials [8, 10), not [8, 12)"]
    assert seen[0] == 8  # chunks 0 and 1 reused, untouched
    assert {n: (p.read_bytes(), p.stat().st_mtime_ns) for n, p in
            ((n, tmp_path / "chunks" / n) for n in kept)} == kept


def test_the_manifest_describes_the_installed_distribution_only_if_it_is_the_code_that_runs(tmp_path):
    from importlib.metadata import version
    from pathlib import Path

    import wlps.store as st

    installed = version("wlps")
    assert st._install_record()[0] == installed
    assert st._install_record(source=tmp_path / "wlps" / "store.py") == (None, None)  # a copy elsewhere
    m = st.manifest(command="x", config={}, seed=0, wall_time_s=0.0, extra={"backend": "loky"})
    assert m["wlps_distribution_version"] == installed and m["backend"] == "loky"
    assert m["install"] in ("editable", "vcs", "archive", "directory", "index")
    for dep in ("numpy", "scipy", "numba"):
        assert m[dep] == version(dep)
    if m["install"] == "editable" and m["git_commit"]:  # this checkout: HEAD, and whether it differs
        repo = Path(st.__file__).resolve().parents[2]
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True)
        assert m["git_commit"] == head.stdout.strip() and isinstance(m["git_dirty"], bool)


def test_a_run_recorded_with_its_trial_count_in_the_hash_resumes_and_redoes_its_chunks(tmp_path):
    """run.json of a wlps that hashed the whole config (trials included): the same run, so
    --resume is not refused, but none of its chunks carries this hash, so all are redone."""
    from wlps.store import config_hash

    cfg = Figure1Config(trials=4, iterations=2, samples=40)
    ref = run_trials(figure1_trials, cfg, 4, chunk_size=2, out_dir=tmp_path)
    run = json.loads((tmp_path / "run.json").read_text())
    old = dict(run["config"], trials=4)
    write_json(tmp_path / "run.json", dict(run, config=old, config_hash=config_hash(old)))
    m = json.loads((tmp_path / "chunks.json").read_text())
    write_json(tmp_path / "chunks.json", dict(m, config_hash=config_hash(old)))
    reports = []
    _same(ref, run_trials(figure1_trials, cfg, 4, chunk_size=2, out_dir=tmp_path, resume=True,
                          report=reports.append))
    assert reports == ["resumed 0 chunks, redid 2: chunk 0: chunks.json records no SHA-256 for it "
                       "(and 1 more)"]
