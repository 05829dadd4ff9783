"""What a run will need in memory, checked against what the machine has, before any work.

A size that drives memory (samples, features, episodes, trials) is refused in one line that
names the argument, the estimate and the fix, instead of a ``MemoryError`` traceback or the
kernel's out-of-memory killer (which on a shared host may pick another job).
"""

from __future__ import annotations

import os
from pathlib import Path

from ._validation import ParameterError

__all__ = ["available_bytes", "check_memory", "gib"]


def available_bytes() -> int | None:
    """The memory this process may still use: ``MemAvailable`` of /proc/meminfo, or the free
    part of a cgroup v2 limit if lower; elsewhere the free physical pages; None if unknown."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            avail = None
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
        if limit != "max":
            free = max(0, int(limit) - used)
            avail = free if avail is None else min(avail, free)
    except (OSError, ValueError):
        pass
    return avail


def gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**27 else f"{n / 2**20:.0f} MiB"


def check_memory(name: str, need: float, what: str, fix: str, available: int | None = None) -> None:
    """Raise a ParameterError naming ``name`` if ``need`` bytes are more than the machine has."""
    avail = available_bytes() if available is None else available
    if avail is not None and need > avail:
        raise ParameterError(f"{name}: {what} needs about {gib(need)} of memory, more than the "
                             f"{gib(avail)} available on this machine; {fix}")
