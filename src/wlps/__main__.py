"""The ``wlps`` command (the console script) and ``python -m wlps``.

wlps parallelises with its own threads (the kernel) and processes (joblib backends, the plot
helper), and its matrices are tiny: a BLAS thread pool only oversubscribes the cores, and its idle
threads spin after numpy loads (0.3-0.5 s of CPU of every run on 2 cores). So the command sets
``OPENBLAS_NUM_THREADS=1`` before numpy is imported (an explicit setting wins; the helper
processes inherit it). This is the command's doing, not an import's: ``import wlps`` and
``import wlps.cli`` leave the environment alone, and library callers get one BLAS thread in the
trainers through threadpoolctl instead.
"""

from __future__ import annotations

import atexit
import os
import sys


def main(argv=None) -> int:
    """Run ``wlps`` with ``argv`` (default ``sys.argv[1:]``); return the exit code."""
    if "numpy" not in sys.modules:  # later, the variable would no longer limit this process's pool
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from .cli import main as cli_main

    return cli_main(argv)


def run() -> None:
    """The console script: :func:`main`, then the exit handlers, then the process ends.

    The interpreter's own teardown after the exit handlers (freeing every module, numba's and
    LLVM's state included) took ~0.3 s of every ``wlps figure1`` with the kernel loaded (median of
    5, 1.78 -> 1.46 s for a 2 x 2 run at load 5.8) and does nothing a finished command needs:
    results are written atomically and fsynced before this point, the helper processes have
    ended, and the ``atexit`` handlers (weakref finalizers among them) still run here.
    """
    code = main()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: the command has reported it already
            pass
    os._exit(code)


if __name__ == "__main__":
    run()
