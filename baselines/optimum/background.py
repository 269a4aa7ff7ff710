"""The windowed search in a second process, alongside the cyclic stage.

On a cell that is not proven, :func:`mpcbench.baselines.optimum.solve` runs two independent searches: the
cyclic stage (CP-SAT with one worker, the heuristics, the replays) and the windowed search. Each runs on one
core and neither reads the other's result, so on a machine with two cores they can run side by side: the
whole command then takes about the longer of the two instead of their sum. Both are deterministic, so the
result is the same either way; only the wall time changes.

The windowed search has to start before the cyclic stage has said whether the cell is proven, so it is
started speculatively and stopped (:meth:`BackgroundSearch.cancel`) when the value turns out proven.

The child is a fresh interpreter (``spawn``: never a fork of a parent that may hold threads, CP-SAT's or a
watchdog's), a direct child of this process, so that its CPU time counts in this process's children
(``os.wait4`` of the whole command, ``/usr/bin/time``). It ends itself within half a second once its parent is
gone (:func:`mpcbench.processes.watch_parent`), so a parent killed with SIGKILL leaves no search behind.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from multiprocessing.connection import Connection

from mpcbench.processes import limit_threads, sigint_ignored_by_children, watch_parent
from mpcbench.scenario import Scenario

from .windowed import WindowedResult, windowed_search

__all__ = ["BackgroundSearch", "can_run_beside", "default_jobs"]


def default_jobs() -> int:
    """The processes a solve uses where nobody says: 2 on a machine with two cores or more, else 1."""
    return min(2, os.cpu_count() or 1)


def can_run_beside() -> bool:
    """Whether this process may start a child process: a daemonic process (a worker of a
    ``multiprocessing.Pool``) may not."""
    return not multiprocessing.current_process().daemon


def _child(conn: Connection, parent: int, sc: Scenario, budget: int, seed: int) -> None:
    """The child's whole job: the search's result sent back through ``conn`` (None when it raised: the parent
    then runs the search itself and meets the error there, with its own type and traceback)."""
    limit_threads(force=True)
    watch_parent(parent)
    res: WindowedResult | None = None
    with contextlib.suppress(Exception):
        res = windowed_search(sc, budget=budget, seed=seed)
    conn.send(res)
    conn.close()


class BackgroundSearch:
    """:func:`~mpcbench.baselines.optimum.windowed.windowed_search` of ``sc`` in a child process.

    :meth:`result` waits for it and returns what the same call in this process would return;
    :meth:`cancel` stops it (the parent does not need it). Use as a context manager, so that the child
    is stopped on every way out, an exception or Ctrl-C included."""

    def __init__(self, sc: Scenario, budget: int, seed: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child_conn = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(
            target=_child,
            args=(child_conn, os.getpid(), sc, budget, seed),
            name=f"mpcbench-windowed-{sc.name}",
        )
        with sigint_ignored_by_children():  # Ctrl-C is the parent's, which stops the child
            self._proc.start()
        child_conn.close()
        self._sc, self._budget, self._seed = sc, budget, seed

    def result(self) -> WindowedResult:
        """The search's result (waits for it). A child that died without one (killed, out of memory) or whose
        search raised is replaced by the same search in this process: the result does not depend on where it
        ran, and an error is raised here."""
        try:
            res = self._conn.recv()
        except (EOFError, OSError):
            res = None
        self.cancel()
        return res if res is not None else windowed_search(self._sc, budget=self._budget, seed=self._seed)

    def cancel(self) -> None:
        """Stop the child if it still runs (no-op once it has ended)."""
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join()
        self._conn.close()

    def __enter__(self) -> BackgroundSearch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.cancel()
