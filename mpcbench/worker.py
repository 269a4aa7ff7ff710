"""What runs in a worker process of a sweep: the job call, the worker's set-up and the orphan watchdog.

Both executors (:mod:`mpcbench.executors`: the local process pool and Ray) import this module and
nothing else of the sweep: a job arrives as a :class:`Task` (the sweep's ``Job``) that knows how to run
itself and store its record, so this module depends on no part of the suite above the store, and the
sweep (:mod:`mpcbench.sweep`), which imports the executors, is never imported back from here.

* :func:`execute` runs one task and turns its outcome into ``(status, payload)``;
* :func:`init_worker` (the pool's initialiser) and :func:`watch_parent` (also used by the Ray tasks)
  end a worker within half a second once the sweep's main process is gone: a SIGKILL of the main
  process leaves its workers behind, and they would finish and store the job they were running; and at
  once when an interrupted sweep (Ctrl-C) asks them to, so that it answers without waiting for its jobs.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import traceback
from pathlib import Path
from typing import Any, Protocol

from .processes import limit_threads, watch_parent
from .store import RecordKey

__all__ = [
    "JobError",
    "Task",
    "Unavailable",
    "execute",
    "init_worker",
    "limit_torch_threads",
]


class Unavailable(RuntimeError):
    """A part of the suite that a job needs is not installed (the job is skipped, not recorded)."""


class JobError(RuntimeError):
    """A job that cannot run as planned (e.g. its scenario file changed); the message is the failure."""


class Task(Protocol):
    """One task of a sweep, as a worker sees it: the keys of the records it makes (one job's, or a training
    batch's), and the call that makes and stores them, returning them in that order."""

    @property
    def keys(self) -> tuple[RecordKey, ...]: ...

    def run(self, out: Path, versions: dict[str, Any]) -> list[dict[str, Any]]: ...


# a pool worker's state for its watchdog (watch_parent): the sweep's stop event, and whether a job is running
_STOP: Any = None
_IN_JOB = threading.Event()


def execute(task: Task, out: str, versions: dict[str, Any]) -> tuple[str, Any]:
    """Run one task: ``("ok", records)``, ``("unavailable", message)`` or ``("error", text)``; never raises.

    In a worker of a stopped sweep (:func:`init_worker`'s ``stop`` set) it ends the process instead of returning,
    so that no result is sent once the sweep has stopped listening."""
    _IN_JOB.set()
    try:
        return "ok", task.run(Path(out), versions)
    except Unavailable as e:
        return "unavailable", str(e)
    except JobError as e:
        return "error", str(e)
    except Exception:
        return "error", traceback.format_exc(limit=8)
    finally:
        if _STOP is not None and _STOP.is_set():
            os._exit(1)
        _IN_JOB.clear()


def limit_torch_threads() -> None:
    """Apply ``MPCBENCH_TORCH_THREADS`` to torch when it is in use (a training job in a worker)."""
    if "torch" in sys.modules or os.environ.get("MPCBENCH_TORCH_THREADS"):
        with contextlib.suppress(ImportError):
            import torch

            torch.set_num_threads(int(os.environ.get("MPCBENCH_TORCH_THREADS", "1")))


def init_worker(main_pid: int, stop: Any = None, pids: Any = None) -> None:
    """A pool worker: one thread for torch and BLAS; Ctrl-C is for the sweep's main process alone (SIGINT is
    ignored here: the terminal sends it to every process of the command); exit at once when the main process is
    gone or sets the event ``stop`` (an interrupted sweep: the job in flight is dropped, not finished); ``pids``
    hears this process's pid."""
    global _STOP
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _STOP = stop
    if pids is not None:  # a multiprocessing SimpleQueue: the main process waits for this pid to be gone
        pids.put(os.getpid())
    limit_threads(force=True)
    watch_parent(main_pid, stop=stop, busy=_IN_JOB)
