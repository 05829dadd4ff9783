"""Result files: written atomically (temp file, fsync, rename), with a manifest.

A crash never leaves a half-written result: a file either has its old content or its new one.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ._validation import ParameterError

__all__ = ["write_json", "write_text", "write_bytes", "read_json", "manifest", "to_jsonable", "ChunkStore",
           "ResultsFolder", "FolderLockedError",
           "ConfigMismatchError", "config_hash", "concat_chunks"]


def to_jsonable(obj):
    """Convert numpy scalars/arrays and tuples so ``json`` can write them; non-finite -> None."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if np.isfinite(v) else None
    return obj


def _umask() -> int:
    mask = os.umask(0)  # the only portable way to read it is to set it
    os.umask(mask)
    return mask


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        if hasattr(os, "fchmod"):  # POSIX: mkstemp makes 0600; results are ordinary files
            os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.filename is None:  # ENOSPC from write(): say which file
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise
    _fsync_dir(path.parent)  # make the rename itself durable


def write_json(path, obj) -> Path:
    """Write ``obj`` as JSON atomically; NaN/inf become null (never written as NaN)."""
    data = json.dumps(to_jsonable(obj), indent=1, allow_nan=False).encode()
    _atomic_write_bytes(Path(path), data + b"\n")
    return Path(path)


def write_text(path, text: str) -> Path:
    _atomic_write_bytes(Path(path), text.encode())
    return Path(path)


def write_bytes(path, data: bytes) -> Path:
    """Write ``data`` atomically (a PNG, for example), with the mode of the other result files."""
    _atomic_write_bytes(Path(path), bytes(data))
    return Path(path)


def _check_writable(folder: Path) -> None:
    """Raise the OSError a write into ``folder`` would raise (read-only, immutable, full of
    inodes...), by creating and removing a temporary file: as root, permission bits say nothing."""
    try:
        with tempfile.TemporaryFile(dir=folder, prefix=".wlps-probe."):
            pass
    except OSError as e:
        raise OSError(e.errno, f"cannot write into the results folder ({e.strerror})", str(folder)) from e


def _shown(folder: Path) -> Path:
    """The results folder a user named, for the work folder ``.NAME.partial`` of
    :class:`ResultsFolder` that a run writes into."""
    name = Path(folder).name
    if name.startswith(".") and name.endswith(".partial") and len(name) > len("..partial"):
        return Path(folder).parent / name[1:-len(".partial")]
    return Path(folder)


def read_json(path):
    with open(path, "rb") as f:
        return json.loads(f.read())


def _checkout(direct_url: dict, source: Path | None = None) -> Path | None:
    """The local checkout of an editable install (PEP 610) if this very file lies in it."""
    url = str(direct_url.get("url", ""))
    if not (direct_url.get("dir_info") or {}).get("editable") or not url.startswith("file://"):
        return None  # a wheel or sdist: no checkout to ask
    from urllib.parse import unquote, urlparse

    checkout = Path(unquote(urlparse(url).path)).resolve()
    return checkout if checkout in (source or Path(__file__)).resolve().parents else None


def _git(checkout: Path, *args) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=checkout, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def _git_commit(direct_url: dict | None = None, source: Path | None = None) -> str | None:
    """The commit wlps was installed from, per its PEP 610 ``direct_url.json``: the recorded
    ``vcs_info.commit_id`` of a VCS install, or the HEAD of the local checkout of an editable
    install that this very file lies in. Never the commit of whatever repository an installed
    copy happens to sit in."""
    if direct_url is None:
        direct_url = _install_record()[1]
    if not isinstance(direct_url, dict):
        return None
    vcs = direct_url.get("vcs_info")
    if isinstance(vcs, dict) and vcs.get("commit_id"):
        return str(vcs["commit_id"])
    checkout = _checkout(direct_url, source)
    head = _git(checkout, "rev-parse", "HEAD") if checkout is not None else None
    return head.strip() or None if head else None


def _install_record(source: Path | None = None) -> tuple[str | None, dict | None]:
    """(version, direct_url) of the installed distribution ``wlps`` if the code running is that
    distribution's (not, say, a source tree put first on sys.path), else (None, None)."""
    from importlib.metadata import PackageNotFoundError, distribution

    source = (source or Path(__file__)).resolve()
    try:
        dist = distribution("wlps")
        direct = json.loads(dist.read_text("direct_url.json") or "null")
    except (PackageNotFoundError, ValueError, OSError):
        return None, None
    direct = direct if isinstance(direct, dict) else None
    if direct is not None and _checkout(direct, source) is not None:
        return dist.version, direct  # editable: the checkout holds this file
    mine = [f for f in dist.files or () if str(f).replace("\\", "/") == "wlps/" + source.name]
    if not mine or Path(dist.locate_file(mine[0])).resolve() != source:
        return None, None
    return dist.version, direct


def _provenance() -> dict:
    """The installed distribution's version, how it was installed, and its commit (PEP 610);
    for an editable checkout also whether its tracked files differ from that commit."""
    version, direct = _install_record()
    kind = None
    if direct is not None:
        kind = ("vcs" if "vcs_info" in direct else "archive" if "archive_info" in direct else
                "editable" if (direct.get("dir_info") or {}).get("editable") else "directory")
    elif version is not None:
        kind = "index"  # from a package index: no direct_url.json
    url = str(direct.get("url", "")) if direct else ""
    rec = {"wlps_distribution_version": version, "install": kind,
           "install_url": url if url and not url.startswith("file:") else None,  # no local paths
           "git_commit": _git_commit(direct) if direct else None}
    checkout = _checkout(direct) if direct else None
    if checkout is not None and rec["git_commit"]:
        status = _git(checkout, "status", "--porcelain", "--untracked-files=no")
        rec["git_dirty"] = None if status is None else bool(status.strip())
    return rec


def _dist_version(name: str) -> str | None:
    """Installed version of a dependency, without importing it (importing scipy to read its
    version took 0.3 s of every run)."""
    mod = sys.modules.get(name)
    if mod is not None:
        return getattr(mod, "__version__", None)
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None


def manifest(*, command: str, config: dict, seed: int, wall_time_s: float, extra=None) -> dict:
    """Provenance of a run: the version of the code that ran and of the installed distribution,
    its commit (PEP 610, see :func:`_git_commit`), seed, wall time, platform, dependency versions."""
    from . import __version__

    m = {
        "command": command,
        "wlps_version": __version__,
        **_provenance(),
        "seed": seed,
        "wall_time_s": wall_time_s,
        "config": config,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "scipy": _dist_version("scipy"),
        "numba": _dist_version("numba"),
    }
    if extra:
        m.update(extra)
    return m


# ----------------------------------------------------------------------------- chunk store
import hashlib  # noqa: E402
import io  # noqa: E402
import zipfile  # noqa: E402


def config_hash(config: dict) -> str:
    """A stable hash of a config (canonical JSON)."""
    blob = json.dumps(to_jsonable(config), sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


class ConfigMismatchError(ParameterError):
    """``--resume`` found a run with a different config in the output folder."""


class ChunkStore:
    """Completed chunks of trials, each an atomic ``.npz`` file that carries its own identity.

    A chunk file holds the per-trial arrays of trials ``[lo, hi)`` plus ``__config_hash__``
    and ``__range__``. On resume, a chunk counts as done only if its SHA-256 is the one
    chunks.json records, no member would decompress beyond its recorded shape, every array
    passes the zip CRC, hash, range, trial indices, names, dtypes and shapes match, and
    ``check_values(arrays)`` (the value ranges of the experiment) finds nothing wrong; anything
    else is redone. So a kill -9 at any moment loses at most the chunks in flight. ``schema``
    (name -> ``[dtype string, per-trial shape]``, from the experiment's code) is what every chunk
    must hold; without it, the schema chunks.json records is used.

    ``config`` describes one trial (the number of trials is ``n_trials``, not part of its
    hash), so a run extended to more trials with the same chunk size keeps its chunks.
    """

    def __init__(self, directory, config: dict, n_trials: int, chunk_size: int, *, schema=None,
                 check_values=None):
        self.dir = Path(directory)
        self.config = to_jsonable(config)
        self.hash = config_hash(config)
        self.n_trials = n_trials
        self.chunk_size = chunk_size
        self.check_values = check_values  # callable(arrays) -> why they are impossible, or None
        self.chunk_dir = self.dir / "chunks"
        self._sha: dict[int, str] = {}  # SHA-256 of each chunk file this run wrote or accepted
        self.expected = schema  # what the experiment's code says a chunk holds
        self.schema: dict | None = schema  # name -> [dtype, per-trial shape] of the arrays
        self.rejected: dict[int, str] = {}  # chunk index -> why it was not reused

    def ranges(self) -> list[tuple[int, int]]:
        return [(lo, min(lo + self.chunk_size, self.n_trials)) for lo in range(0, self.n_trials, self.chunk_size)]

    def path(self, i: int) -> Path:
        return self.chunk_dir / f"chunk-{i:05d}.npz"

    def check_resume(self) -> None:
        """Raise :class:`ConfigMismatchError` if the folder holds a run of another config."""
        run = self.dir / "run.json"
        if not run.exists():
            return
        try:
            old = read_json(run)
        except (OSError, ValueError):
            return  # unreadable: treat as absent, the chunks are checked one by one
        if not isinstance(old, dict):
            return
        if "config_hash" not in old and "evaluation" in old:  # the run.json of a single wlps run
            raise ConfigMismatchError(
                f"--resume found a single run in {_shown(self.dir)} (wlps run without --seeds), which is "
                f"not chunked and cannot be resumed; pass --overwrite to replace it, or a new --out.")
        # run.json of a wlps that hashed the number of trials too: the same run if only that differs
        cfg = old.get("config") if isinstance(old.get("config"), dict) else {}
        legacy = {k: v for k, v in cfg.items() if k != "trials"}
        same = old.get("config_hash") == self.hash or config_hash(legacy) == self.hash
        if not same or old.get("chunk_size") != self.chunk_size:
            diffs = _diff(legacy, self.config)
            if old.get("chunk_size") != self.chunk_size:
                diffs.append(f"chunk_size: {old.get('chunk_size')} vs {self.chunk_size}")
            what = "; ".join(diffs[:3]) or "config hash differs"
            raise ConfigMismatchError(
                f"--resume found a different run in {_shown(self.dir)} ({what}); use a new --out or drop --resume."
            )

    def check_start(self, resume: bool, overwrite: bool = False) -> None:
        """Refuse, without touching the folder, a resume of another run or a new run into a
        folder that holds results (unless ``overwrite``)."""
        if self.dir.exists() and not self.dir.is_dir():
            raise ParameterError(f"out must be a folder; {self.dir} is a file. Pass a new --out.")
        if resume:
            self.check_resume()
        elif not overwrite and self.dir.is_dir() and any(self.dir.iterdir()):
            raise ParameterError(
                f"{self.dir} already holds results; pass --resume to continue that run, "
                f"--overwrite to replace it, or a new --out.")
        for folder in (self.dir, self.chunk_dir):  # fail here, not after deleting the old chunks
            if folder.is_dir():
                _check_writable(folder)

    def start(self, resume: bool) -> None:
        """Open the folder: keep the chunks (resume) or delete them, and record this run. Call
        :meth:`check_start` first."""
        self.chunk_dir.mkdir(parents=True, exist_ok=True)
        if resume:
            self.check_resume()
        else:
            for f in self.chunk_dir.glob("chunk-*.npz"):
                f.unlink()
        write_json(self.dir / "run.json", {"config": self.config, "config_hash": self.hash,
                                           "n_trials": self.n_trials, "chunk_size": self.chunk_size})

    def _recorded(self) -> tuple[dict[int, str], dict | None]:
        """The SHA-256 of each chunk and the array schema that chunks.json of this run records."""
        try:
            m = read_json(self.dir / "chunks.json")
            if m.get("config_hash") != self.hash or m.get("chunk_size") != self.chunk_size:
                return {}, None
            return {int(c["index"]): str(c["sha256"]) for c in m.get("chunks", [])
                    if c.get("sha256")}, _valid_schema(m.get("schema"))
        except (OSError, ValueError, TypeError, KeyError, AttributeError):
            return {}, None

    def load(self, i: int, recorded=None):
        """The arrays of chunk i, or None if absent, edited, partial, corrupted, of another run
        or of another schema (the reason is kept in ``rejected[i]``)."""
        self.rejected.pop(i, None)
        p = self.path(i)
        if not p.exists():
            return None
        sha, schema = recorded if recorded is not None else self._recorded()
        if self.expected is not None:
            schema = self.expected
        lo, hi = self.ranges()[i]

        def reject(why):
            self.rejected[i] = why
            return None

        try:
            raw = p.read_bytes()
        except OSError as e:
            return reject(f"unreadable ({e.strerror})")
        digest = hashlib.sha256(raw).hexdigest()
        if i not in sha:  # killed between the chunk and the map, or written by an older wlps
            return reject("chunks.json records no SHA-256 for it")
        if sha[i] != digest:  # an edit, even one that keeps the zip CRCs valid
            return reject("its SHA-256 is not the one recorded in chunks.json")
        if not isinstance(schema, dict):
            return reject("chunks.json records no array schema")
        try:
            with zipfile.ZipFile(io.BytesIO(raw)) as zf:
                if why := _oversized(zf, schema, hi - lo):
                    return reject(why)  # checked before anything is decompressed
                if zf.testzip() is not None:  # reads every member and checks its CRC-32
                    return reject("a member fails its CRC-32")
            with np.load(io.BytesIO(raw), allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as e:
            return reject(f"unreadable ({type(e).__name__})")
        if str(data.pop("__config_hash__", "")) != self.hash:
            return reject("of another config")
        rng = data.pop("__range__", None)
        if rng is None or rng.shape != (2,) or tuple(int(v) for v in rng) != (lo, hi):
            return reject(f"it is not of trials [{lo}, {hi})" if rng is None or rng.shape != (2,) else
                          f"it holds trials [{int(rng[0])}, {int(rng[1])}), not [{lo}, {hi})")
        t = data.get("trial")
        if t is None or not np.array_equal(t, np.arange(lo, hi)):
            return reject("its trial indices do not match")
        if why := _schema_mismatch(data, schema, hi - lo):
            return reject(why)
        if self.check_values is not None and (why := self.check_values(data)):
            return reject(why)  # values no run can produce: an edit that kept the schema
        self._sha[i] = digest
        if self.schema is None:
            self.schema = schema
        return data

    def done(self) -> dict[int, dict]:
        recorded = self._recorded()
        out = {}
        for i in range(len(self.ranges())):
            d = self.load(i, recorded)
            if d is not None:
                out[i] = d
        return out

    def write(self, i: int, arrays: dict) -> None:
        lo, hi = self.ranges()[i]
        buf = io.BytesIO()
        np.savez(buf, __config_hash__=np.array(self.hash), __range__=np.array([lo, hi]), **arrays)
        raw = buf.getvalue()
        _atomic_write_bytes(self.path(i), raw)
        self._sha[i] = hashlib.sha256(raw).hexdigest()
        if self.schema is None:
            self.schema = {k: [np.asarray(v).dtype.str, list(np.shape(v)[1:])] for k, v in arrays.items()}

    def write_chunk_map(self, done: set, extra=None) -> None:
        m = {"config_hash": self.hash, "n_trials": self.n_trials, "chunk_size": self.chunk_size,
             "schema": self.schema,
             "chunks": [{"index": i, "trials": list(r), "file": self.path(i).name, "done": i in done,
                         "sha256": self._sha.get(i) if i in done else None}
                        for i, r in enumerate(self.ranges())]}
        if extra:
            m.update(extra)
        write_json(self.dir / "chunks.json", m)


def _oversized(zf, schema: dict, n: int) -> str | None:
    """Why a member would decompress to more than its array can hold, or None."""
    for info in zf.infolist():
        name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        if name in ("__config_hash__", "__range__"):  # 16 hex digits, two integers
            limit = 1024
        elif name in schema:
            dtype, shape = schema[name]
            limit = n * int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
        else:
            return f"an unexpected member {info.filename!r}"
        if info.file_size > limit + 1024:  # + the .npy header
            return f"member {name!r} holds {info.file_size} bytes, more than its shape allows"
    return None


def _valid_schema(schema) -> dict | None:
    """``schema`` if it maps names to ``[dtype string, list of sizes]``, else None."""
    try:
        for dtype, shape in schema.values():
            np.dtype(dtype)
            if not all(isinstance(v, int) and v >= 0 for v in shape):
                return None
    except (AttributeError, TypeError, ValueError):
        return None
    return schema


def _schema_mismatch(data: dict, schema: dict, n: int) -> str | None:
    """Why the arrays of a chunk differ from the recorded names, dtypes and shapes, or None."""
    if missing := sorted(set(schema) - set(data)):
        return f"it lacks the array{'s' if len(missing) > 1 else ''} {', '.join(map(repr, missing))}"
    if extra := sorted(set(data) - set(schema)):
        return f"it holds the unexpected array{'s' if len(extra) > 1 else ''} {', '.join(map(repr, extra))}"
    for k, (dtype, shape) in schema.items():
        v = data[k]
        if v.dtype.str != dtype or list(v.shape) != [n, *shape]:
            return f"{k!r} is {v.dtype.str} {list(v.shape)}, not {dtype} {[n, *shape]}"
    return None


def _diff(a: dict, b: dict, prefix="") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _diff(va, vb, prefix + k + ".")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} vs {vb!r}")
    return out


def concat_chunks(parts: list[dict]) -> dict:
    """Concatenate per-trial arrays of chunks given in index order."""
    keys = parts[0].keys()
    return {k: np.concatenate([p[k] for p in parts]) for k in keys}


# ----------------------------------------------------------------------------- results folders
#: Files only wlps writes: a folder holding one of them is a results folder that --overwrite may
#: replace whole; a non-empty folder holding none of them is refused (``--out ~`` must not be).
RESULT_MARKS = ("manifest.json", "run.json", "chunks.json", "summary.json", "learning.json",
                "model_based.json", "verify.json", "mutations.json")


class FolderLockedError(ParameterError):
    """Another process is writing the same results folder."""


def _exchange(a: Path, b: Path) -> bool:
    """Swap the directory entries ``a`` and ``b`` in one step (Linux ``renameat2`` with
    ``RENAME_EXCHANGE``); False where the system or file system has no such call."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes
    import errno as _errno

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    AT_FDCWD, RENAME_EXCHANGE = -100, 2
    if renameat2(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (_errno.ENOSYS, _errno.EINVAL, _errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _fsync_dir(folder: Path) -> None:
    """fsync a folder, so the renames in it are durable (where the system allows it)."""
    try:
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


class ResultsFolder:
    """A results folder that is written by one process at a time and replaced whole.

    ``with ResultsFolder(out, ...) as work:`` takes an advisory lock (``fcntl.flock`` on
    ``.<name>.lock`` beside ``out``, held until the block ends and released by the kernel when
    the process dies, so a dead writer's lock is simply taken over), makes a fresh sibling folder
    ``work`` (``.<name>.partial``) and yields it: every file of the run is written there. Only
    when the block ends without an error is ``work`` swapped with ``out`` in one step
    (``renameat2(RENAME_EXCHANGE)`` on Linux; elsewhere two renames) and the old folder removed.
    A failure, a full disk or a kill at any point therefore leaves ``out`` as it was, byte for
    byte; a reader never sees a mix of an old and a new run.

    ``resume`` continues in the ``work`` folder of an interrupted run if there is one (its
    chunks), else in a copy of ``out`` made of hard links (the old files are replaced by new
    ones, never written in place, so the links leave ``out`` unchanged). Without ``resume`` or
    ``overwrite``, a folder that holds results (or an interrupted run) is refused, as is a
    non-empty folder that holds no wlps results at all. After a failure, ``work`` is kept only
    if it holds chunks to resume from (``resumable``).

    Every check (and the lock) happens in ``__enter__``, before any work: a folder that cannot
    be written, a mount point, a folder held by another writer.
    """

    def __init__(self, out, *, resume: bool = False, overwrite: bool = False, resumable: bool = True,
                 command: str = "wlps", own=None):
        self.out = Path(out)
        self.resume, self.overwrite, self.resumable, self.command = resume, overwrite, resumable, command
        self.own = tuple(own) if own else None  # files of the command itself: without them, not replaced
        # a symlinked --out: the folder it points to is the one replaced; messages name --out
        self.target = self.out.resolve()
        parent, name = self.target.parent, self.target.name
        self.parent = parent
        self.lock_path = parent / f".{name}.lock"
        self.work = parent / f".{name}.partial"
        self.trash = parent / f".{name}.old"
        self._fd = None
        self._inherited = False
        self._map0 = None

    # -- the lock
    def _lock(self) -> None:
        import fcntl

        self.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 512, 0).decode(errors="replace").strip()
            finally:
                os.close(fd)
            raise FolderLockedError(
                f"out {self.out} is being written by another process ({holder or 'pid unknown'}); "
                f"wait for it to end, or pass another --out.") from None
        except BaseException:
            os.close(fd)
            raise
        import datetime

        since = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}, {self.command}, since {since}\n".encode(), 0)
        self._fd = fd

    def _unlock(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # releases the flock; the file stays (unlinking it would race)
            self._fd = None

    # -- the checks
    def _check(self) -> None:
        out = self.target
        if out.exists() and not out.is_dir():
            raise ParameterError(f"out must be a folder; {self.out} is a file. Pass another --out.")
        if out.is_dir() and os.path.ismount(out):
            raise ParameterError(f"out {self.out} is a mount point, which wlps cannot replace whole; pass a "
                                 f"folder inside it as --out.")
        names = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
        partial = (self.work / "chunks").is_dir() and any((self.work / "chunks").iterdir())
        if names and not any(n in RESULT_MARKS for n in names) and not (out / "chunks").is_dir():
            shown = ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")
            raise ParameterError(f"out {self.out} holds files wlps did not write ({shown}); wlps replaces a "
                                 f"results folder whole, so pass a new or empty --out.")
        if names and self.own and not any(n in self.own for n in names):  # a command with no --overwrite
            theirs = next((n for n in names if n in RESULT_MARKS), names[0])
            raise ParameterError(f"out {self.out} holds the results of another command ({theirs}), which "
                                 f"{self.command} would replace whole; pass another --out.")
        if not self.resume and not self.overwrite and (names or partial):
            what = "already holds results" if names else "holds an interrupted run"
            raise ParameterError(f"{self.out} {what}; pass --resume to continue that run, "
                                 f"--overwrite to replace it, or a new --out.")
        _check_writable(self.parent)
        if out.is_dir():
            _check_writable(out)  # the swap renames it and removes its files

    # -- the work folder
    def _prepare(self) -> None:
        import shutil

        if self.trash.exists():
            if self.target.exists():
                shutil.rmtree(self.trash)  # a swap that was killed while removing the old folder
            else:
                os.replace(self.trash, self.target)  # killed between the two renames of the fallback
        if self.resume and self.work.is_dir() and any(self.work.iterdir()):
            self._inherited = True  # the chunks of an interrupted run
        else:
            if self.work.exists():
                shutil.rmtree(self.work)
            if self.resume and self.target.is_dir():
                def link(src, dst):
                    try:
                        os.link(src, dst)
                    except OSError:
                        shutil.copy2(src, dst)

                shutil.copytree(self.target, self.work, copy_function=link, symlinks=True)
            else:
                self.work.mkdir()
        m = self.work / "chunks.json"
        self._map0 = (m.stat().st_ino, m.stat().st_mtime_ns) if m.exists() else None

    def _worth_keeping(self) -> bool:
        if not self.resumable or not (self.work / "chunks").is_dir():
            return False
        m = self.work / "chunks.json"
        wrote = m.exists() and (m.stat().st_ino, m.stat().st_mtime_ns) != self._map0
        return self._inherited or wrote

    def commit(self) -> None:
        """Swap the work folder in (the old folder is removed only after the swap)."""
        import shutil

        if self.target.exists():
            if _exchange(self.work, self.target):
                os.replace(self.work, self.trash)
            else:
                os.replace(self.target, self.trash)
                os.replace(self.work, self.target)
            _fsync_dir(self.parent)
            shutil.rmtree(self.trash, ignore_errors=True)
        else:
            os.replace(self.work, self.target)
        _fsync_dir(self.parent)

    def __enter__(self) -> Path:
        if self.target == self.target.parent:  # before the lock, which lives beside --out
            raise ParameterError(f"out {self.out} is the root of the file system, which wlps cannot replace "
                                 f"whole; pass a folder inside it as --out.")
        self._lock()
        try:
            self._check()
            self._prepare()
        except BaseException:
            self._unlock()
            raise
        return self.work

    def __exit__(self, kind, exc, tb) -> bool:
        import shutil

        try:
            if kind is None:
                self.commit()
            elif self.work.exists() and not self._worth_keeping():
                shutil.rmtree(self.work, ignore_errors=True)
        finally:
            self._unlock()
        return False
