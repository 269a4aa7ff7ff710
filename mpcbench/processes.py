"""Process helpers that any part of the suite may use: whether a process lives, an orphan watchdog, children that
leave Ctrl-C to the main process, and one thread for torch and BLAS.

A leaf module (it imports nothing of the suite), so that the optimum solver's second process
(:mod:`mpcbench.baselines.optimum.background`) and the sweep's workers (:mod:`mpcbench.worker`) share these
without the solver reaching the results store.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator
from multiprocessing import resource_tracker
from typing import Any

__all__ = ["SEND_GRACE_S", "alive", "limit_threads", "sigint_ignored_by_children", "watch_parent"]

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


SEND_GRACE_S = 0.2  # how long a stopped process that is not busy waits before it ends: a result being sent


def watch_parent(
    pid: int, name: str = "mpcbench-parent-watch", stop: Any = None, busy: threading.Event | None = None
) -> None:
    """End this process (exit status 1) within half a second once process ``pid`` is gone, or when the event
    ``stop`` (a ``multiprocessing`` Event) is set: at once while ``busy`` is set (in the middle of a job), else
    after :data:`SEND_GRACE_S`, the time to finish sending a result (a pool worker ended in the middle of one would
    leave its pool's reader waiting for the rest for ever). Once per pid."""
    if pid in _WATCHING:
        return
    _WATCHING.add(pid)

    def watch() -> None:
        while True:
            if stop is None:
                time.sleep(0.5)
            elif stop.wait(0.5):
                if busy is None or not busy.is_set():
                    time.sleep(SEND_GRACE_S)
                os._exit(1)
            if not alive(pid):
                os._exit(1)

    threading.Thread(target=watch, name=name, daemon=True).start()


@contextlib.contextmanager
def sigint_ignored_by_children() -> Iterator[None]:
    """Processes started in the block ignore SIGINT. Ctrl-C is for the command's main process, which stops its
    children; a child of its own would print a traceback (``Process ...:``), even from its start-up. An ignored
    signal stays ignored across ``exec`` (and Python leaves it so), so this holds for ``spawn`` children from their
    first instruction on. A Ctrl-C of these instants that the kernel gives the main thread waits, blocked, until
    the block ends (the resource tracker is started before it, since its start unblocks SIGINT); one it gives
    another thread of the process (a library's) is ignored, and lost: the instants are kept short (starting the
    processes, nothing else). Only the main thread may set a handler: elsewhere nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    # multiprocessing's resource tracker, started on a pool's first lock, blocks SIGINT around its own start and
    # then *unblocks* it: inside the block that would leave SIGINT ignored and unblocked, and a Ctrl-C lost
    resource_tracker.ensure_running()
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def limit_threads(force: bool) -> None:
    """One thread for torch and BLAS in this process (``force``: also over values already set)."""
    for var, value in _ONE_THREAD.items():
        if force:
            os.environ[var] = value
        else:
            os.environ.setdefault(var, value)
    os.environ.setdefault("MPCBENCH_TORCH_THREADS", "1")
