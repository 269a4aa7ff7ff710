"""Process helpers that any part of the suite may use: whether a process lives, an orphan watchdog, and one
thread for torch and BLAS.

A leaf module (it imports nothing of the suite), so that the optimum solver's second process
(:mod:`mpcbench.baselines.optimum.background`) and the sweep's workers (:mod:`mpcbench.worker`) share these
without the solver reaching the results store.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any

__all__ = ["alive", "limit_threads", "watch_parent"]

# one thread for torch and BLAS in a worker: the sweep's parallelism is the jobs
_ONE_THREAD = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, killed but not yet reaped, counts as dead)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[-1].split()[0] != b"Z"
    except OSError:
        return True


_WATCHING: set[int] = set()


def watch_parent(pid: int, name: str = "mpcbench-parent-watch", stop: Any = None) -> None:
    """End this process (exit status 1) within half a second once process ``pid`` is gone, or at once when the
    event ``stop`` (a ``multiprocessing`` Event) is set (once per pid)."""
    if pid in _WATCHING:
        return
    _WATCHING.add(pid)

    def watch() -> None:
        while True:
            if stop is None:
                time.sleep(0.5)
            elif stop.wait(0.5):
                os._exit(1)
            if not alive(pid):
                os._exit(1)

    threading.Thread(target=watch, name=name, daemon=True).start()


def limit_threads(force: bool) -> None:
    """One thread for torch and BLAS in this process (``force``: also over values already set)."""
    for var, value in _ONE_THREAD.items():
        if force:
            os.environ[var] = value
        else:
            os.environ.setdefault(var, value)
    os.environ.setdefault("MPCBENCH_TORCH_THREADS", "1")
