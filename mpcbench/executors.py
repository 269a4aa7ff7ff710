"""Where the jobs of a sweep run: a local process pool (the default) or a Ray cluster.

An executor gets the jobs that still have to run (the sweep has already skipped those whose records
are valid), runs :func:`mpcbench.worker.execute` on each, and hands every ``(status, payload)`` back
to the sweep's ``finished`` callback as jobs complete. The job function writes its own record to the
store (atomically), so a killed sweep resumes the same way whichever executor made the records.

* :class:`LocalPoolExecutor`: ``--jobs 1`` inline, else a 'forkserver' process pool whose workers use
  one thread for torch and BLAS and exit when the sweep's main process is gone, or at once when it is
  interrupted (Ctrl-C: the jobs in flight are dropped, their records not written);
* :class:`RayExecutor`: the same job function as Ray tasks (one CPU each), on a local Ray instance
  with ``--jobs`` CPUs or on the cluster at ``--address``. Ray is imported only here, only then
  (``pip install mpcbench[ray]``).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import socket
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, Protocol, TypeVar

from .errors import ExecutorUnavailable
from .processes import alive, limit_threads, watch_parent
from .store import record_path
from .worker import Task, execute, init_worker

__all__ = ["EXECUTORS", "Executor", "ExecutorUnavailable", "LocalPoolExecutor", "RayExecutor", "make_executor"]

T = TypeVar("T", bound=Task)
Finished = Callable[[T, str, Any], None]


class Executor(Protocol):
    """Runs ``worker.execute(job, out, versions)`` for every job of ``todo``; reports each through ``finished``."""

    name: str

    def run(self, todo: list[T], out: Path, vers: dict[str, Any], finished: Finished[T]) -> None: ...


class LocalPoolExecutor:
    """Inline with one worker (or one job), else a process pool of ``jobs`` workers on this machine."""

    name = "local"

    def __init__(self, jobs: int = 1) -> None:
        self.jobs = max(1, int(jobs))

    def run(self, todo: list[T], out: Path, vers: dict[str, Any], finished: Finished[T]) -> None:
        if self.jobs <= 1 or len(todo) <= 1:
            for j in todo:
                finished(j, *execute(j, str(out), vers))
            return
        methods = multiprocessing.get_all_start_methods()
        ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
        if ctx.get_start_method() == "forkserver":
            ctx.set_forkserver_preload(["mpcbench.sweep"])
        n = min(self.jobs, len(todo))
        stop = ctx.Event()  # set on Ctrl-C (or any error here): every worker ends at once, its job unfinished
        pids = ctx.SimpleQueue()  # each worker's pid, so that an interrupted sweep can wait for them to be gone
        ex = ProcessPoolExecutor(
            max_workers=n, mp_context=ctx, initializer=init_worker, initargs=(os.getpid(), stop, pids)
        )
        try:
            futures: dict[Future, T] = {ex.submit(execute, j, str(out), vers): j for j in todo}
            index = {j: i for i, j in enumerate(todo)}
            remaining = set(futures)
            while remaining:
                done, remaining = wait(remaining, return_when=FIRST_COMPLETED)
                for f in sorted(done, key=lambda f: index[futures[f]]):
                    try:
                        status, payload = f.result()
                    except BrokenProcessPool as e:
                        status, payload = "error", f"a worker died ({e})"
                    finished(futures[f], status, payload)
        except BaseException:
            # no wait for the pool's own threads: a worker ended while it sent a result would leave them blocked
            stop.set()
            ex.shutdown(wait=False, cancel_futures=True)
            _wait_gone(pids)  # then no record can appear any more: the sweep counts what is on disk
            raise
        ex.shutdown(wait=True)


def _wait_gone(pids: Any, timeout: float = 10.0) -> None:
    """Wait until every worker whose pid is in the queue ``pids`` has ended (at most ``timeout`` seconds)."""
    alive_ones = set()
    while not pids.empty():
        alive_ones.add(pids.get())
    deadline = time.monotonic() + timeout
    while alive_ones and time.monotonic() < deadline:
        alive_ones = {p for p in alive_ones if alive(p)}
        time.sleep(0.02)


def _ray_execute(job: Task, out: str, vers: dict[str, Any], driver_pid: int | None = None) -> tuple[str, Any]:
    """The job function in a Ray worker: one thread for torch and BLAS, as in the local pool.

    On a local instance that the sweep started (``driver_pid`` given), the worker also exits as soon as
    the sweep's main process is gone: Ray stops its own processes with the driver, but a worker would
    finish (and store) the job it is running first. On a cluster, Ray ends the tasks of a dead driver.
    """
    limit_threads(force=False)
    if driver_pid is not None:
        watch_parent(driver_pid, name="mpcbench-driver-watch")
    return execute(job, out, vers)


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ExecutorUnavailable(
            "--executor ray: Ray is not installed (install mpcbench[ray], e.g. pip install 'mpcbench[ray]')"
        ) from None
    return ray


class RayExecutor:
    """Every job as a Ray task (one CPU each); results are handed on as they complete (``ray.wait``).

    ``address=None`` starts a local Ray instance with ``jobs`` CPUs and stops it at the end; an address
    (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``) connects to a running cluster, whose CPUs then decide
    how many jobs run at once. When Ray is already initialised in this process, that session is used and
    left running. On a cluster of several machines the store (``--out``) must be a folder that every
    node sees at the same path (the tasks write the records and the training runs' files there), and
    mpcbench must be installed on every node.
    """

    name = "ray"

    def __init__(self, address: str | None = None, jobs: int = 1) -> None:
        self.address = address or None
        self.jobs = max(1, int(jobs))

    def _init(self, ray: Any) -> bool:
        """Start or join Ray; True when this call did (and so :meth:`run` must shut it down)."""
        if ray.is_initialized():
            return False
        kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
        _check_reachable(self.address)
        try:
            if self.address is None:  # a new local instance, even when a cluster runs on this machine
                ray.init(address="local", num_cpus=self.jobs, **kw)
            else:
                ray.init(address=self.address, **kw)
        except (ConnectionError, RuntimeError, ValueError) as e:
            where = f"the Ray cluster at {self.address}" if self.address else "a local Ray instance"
            raise ExecutorUnavailable(f"--executor ray: could not start or join {where}: {e}") from None
        return True

    def run(self, todo: list[T], out: Path, vers: dict[str, Any], finished: Finished[T]) -> None:
        if not todo:
            return
        ray = import_ray()
        started = self._init(ray)
        try:
            task = ray.remote(num_cpus=1)(_ray_execute)
            driver = os.getpid() if started and self.address is None else None
            where = str(Path(out).resolve())  # a worker's current folder need not be the driver's
            refs = {task.remote(j, where, vers, driver): j for j in todo}
            index = {j: i for i, j in enumerate(todo)}
            remaining = list(refs)
            try:
                while remaining:
                    ready, remaining = ray.wait(remaining, num_returns=1)
                    if remaining:  # whatever else is done too, in plan order
                        more, remaining = ray.wait(remaining, num_returns=len(remaining), timeout=0)
                        ready += more
                    for ref in sorted(ready, key=lambda r: index[refs[r]]):
                        job = refs[ref]
                        try:
                            status, payload = ray.get(ref)
                        except ray.exceptions.RayError as e:
                            status, payload = "error", f"the Ray task failed ({type(e).__name__}: {e})"
                        if status == "ok" and not all(record_path(out, k).is_file() for k in job.keys):
                            status, payload = (
                                "error",
                                (
                                    f"the record was written on a Ray node but is not under {out} here: "
                                    "--out must be a folder that every node of the cluster sees at the same path"
                                ),
                            )
                        finished(job, status, payload)
            except BaseException:
                for ref in remaining:
                    ray.cancel(ref, force=True)
                raise
        finally:
            if started:
                ray.shutdown()


def _check_reachable(address: str | None, timeout: float = 5.0) -> None:
    """Fail at once on a ``HOST:PORT`` (or ``ray://HOST:PORT``) that takes no connection: Ray would retry for minutes."""
    if not address or address in ("auto", "local"):
        return
    hostport = address.removeprefix("ray://").rsplit("/", 1)[0]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        return  # let Ray judge it
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as e:
        raise ExecutorUnavailable(f"--address {address}: no Ray cluster answers there ({e})") from None


EXECUTORS = ("local", "ray")


def make_executor(name: str = "local", *, jobs: int = 1, address: str | None = None) -> Executor:
    """The executor ``--executor NAME`` asks for; ``ExecutorUnavailable`` when it cannot run here."""
    if name == "local":
        if address:
            raise ExecutorUnavailable("--address is for --executor ray")
        return LocalPoolExecutor(jobs)
    if name == "ray":
        import_ray()  # fail before the sweep touches the store, with a one-line message
        _check_reachable(address)
        return RayExecutor(address, jobs)
    raise ExecutorUnavailable(f"unknown executor {name!r}: expected one of {', '.join(EXECUTORS)}")
