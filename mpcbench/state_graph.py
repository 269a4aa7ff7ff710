"""The decision-state graph of a deterministic cell: every request state reachable from the empty cell.

With deterministic dynamics the simulator is a finite deterministic automaton between action
requests: from a request state (of whichever AGV asks) every valid action leads to exactly one next
request state, ``elapsed`` seconds later, with ``dropped`` products finished on the way.
:meth:`mpcbench.sim.Cell.state_key` identifies states that behave identically from then on, so the
reachable states form a finite graph. :func:`build_graph` enumerates it breadth-first from the empty
cell (one ``Cell.clone()`` + ``advance(a)`` per valid action; a deadlocked state has no outgoing
edge). The exact optimum (:mod:`mpcbench.baselines.optimum.exact`, Howard's maximum cycle ratio) and
the potential certificate (:mod:`mpcbench.certificate`) both read it; ``on_state`` lets a caller see
each new state's cell once (to compute its features) without keeping the cells.

Memory: each state's key is kept as its ``marshal`` bytes (the same equality as the nested tuple at
about a fifth of its size) and the edges in typed arrays; the cells of the breadth-first frontier
(about a fifth of the states on the cells measured, some 13 kB each) are what bounds the size in
practice: about 3 kB per state overall. Speed: about 10 000-20 000 states per CPU second.
"""

from __future__ import annotations

import gc
import marshal
import time
from array import array
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .scenario import Scenario
from .sim import Cell

__all__ = ["StateGraph", "build_graph"]


@dataclass(frozen=True)
class StateGraph:
    """The decision-state graph: node 0 is the first request of the empty cell; edges sorted by source.

    ``indptr`` is the CSR index (edges of node ``u`` are ``indptr[u]:indptr[u+1]``);
    ``parent`` is the edge that first reached each node (``-1`` for node 0) and
    ``depth`` its breadth-first depth, so ``parent`` gives shortest ramp-ups.
    """

    src: np.ndarray
    dst: np.ndarray
    action: np.ndarray
    elapsed: np.ndarray
    dropped: np.ndarray
    indptr: np.ndarray
    parent: np.ndarray
    depth: np.ndarray
    deadlocks: int

    @property
    def n_states(self) -> int:
        return len(self.parent)

    @property
    def n_edges(self) -> int:
        return len(self.src)

    def path_to(self, node: int) -> list[int]:
        """Actions from node 0 to ``node`` along the breadth-first tree."""
        acts = []
        while node != 0:
            e = int(self.parent[node])
            acts.append(int(self.action[e]))
            node = int(self.src[e])
        return acts[::-1]


def build_graph(
    scenario: Scenario,
    max_states: int = 1_000_000,
    time_limit: float | None = None,
    on_state: Callable[[Cell], None] | None = None,
) -> StateGraph | None:
    """Breadth-first search of every decision state reachable from the empty cell (``None`` past the limits).

    The cyclic garbage collector is paused during the search: it would rescan the
    growing index of state keys again and again (more than half the build time on
    100 000+ states). Cells are freed by reference counting instead: each one whose
    state is already known drops its ``view`` (the only reference cycle of a cell).
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        return _bfs(scenario, max_states, time_limit, on_state)
    finally:
        if enabled:
            gc.enable()


def _bfs(
    scenario: Scenario, max_states: int, time_limit: float | None, on_state: Callable[[Cell], None] | None
) -> StateGraph | None:
    t0 = time.perf_counter()
    cell = Cell(scenario)
    # keys are stored as their marshal bytes: the same equality, a tenth of the memory of the nested tuples
    index: dict[bytes, int] = {marshal.dumps(cell.state_key()): 0}
    if on_state is not None:
        on_state(cell)
    queue: deque[Cell] = deque([cell])
    src = array("q")
    dst = array("q")
    act = array("q")
    dts = array("q")
    dps = array("q")
    parent = array("q", [-1])
    depth = array("q", [0])
    deadlocks = 0
    u = -1
    while queue:
        c = queue.popleft()  # the frontier alone holds cells: each is freed once expanded
        u += 1
        if c.deadlock:
            deadlocks += 1
            c.view = None  # break the cell <-> view cycle: freed at once
            continue
        actions = [a for a, v in enumerate(c.mask) if v]
        last = len(actions) - 1
        for i, a in enumerate(actions):
            d = c if i == last else c.clone()
            elapsed, dropped = d.advance(a)
            key = marshal.dumps(d.state_key())
            v = index.get(key)
            if v is None:
                v = len(index)
                if v >= max_states:
                    return None
                index[key] = v
                if on_state is not None:
                    on_state(d)
                queue.append(d)
                parent.append(len(src))
                depth.append(depth[u] + 1)
            else:
                d.view = None
            src.append(u)
            dst.append(v)
            act.append(a)
            dts.append(elapsed)
            dps.append(dropped)
        if time_limit is not None and not u & 1023 and time.perf_counter() - t0 > time_limit:
            return None
    n = len(index)
    del index
    src_a = np.asarray(src, dtype=np.int64)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src_a, minlength=n), out=indptr[1:])
    return StateGraph(
        src=src_a,
        dst=np.asarray(dst, dtype=np.int64),
        action=np.asarray(act, dtype=np.int64),
        elapsed=np.asarray(dts, dtype=np.int64),
        dropped=np.asarray(dps, dtype=np.int64),
        indptr=indptr,
        parent=np.asarray(parent, dtype=np.int64),
        depth=np.asarray(depth, dtype=np.int64),
        deadlocks=deadlocks,
    )
