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

__all__ = ["write_json", "write_text", "read_json", "manifest", "to_jsonable"]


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


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def write_json(path, obj) -> Path:
    """Write ``obj`` as JSON atomically; NaN/inf become null (never written as NaN)."""
    data = json.dumps(to_jsonable(obj), indent=1, allow_nan=False).encode()
    _atomic_write_bytes(Path(path), data + b"\n")
    return Path(path)


def write_text(path, text: str) -> Path:
    _atomic_write_bytes(Path(path), text.encode())
    return Path(path)


def read_json(path):
    with open(path, "rb") as f:
        return json.loads(f.read())


def _git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=5)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def manifest(*, command: str, config: dict, seed: int, wall_time_s: float, extra=None) -> dict:
    """Provenance of a run: version, git commit (if any), seed, wall time, platform."""
    from . import __version__

    import numba
    import scipy

    m = {
        "command": command,
        "wlps_version": __version__,
        "git_commit": _git_commit(),
        "seed": seed,
        "wall_time_s": wall_time_s,
        "config": config,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
    }
    if extra:
        m.update(extra)
    return m
