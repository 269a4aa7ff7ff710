"""A tiny event core: a heap of (time, priority, key, sequence) with deterministic ties.

Events at the same instant come out by ``priority`` (lower first), then ``key``
(e.g. the AGV index), then the order in which they were scheduled. The domain
(what an event means) lives in :mod:`mpcbench.sim`.
"""

from __future__ import annotations

import heapq
from typing import Any

__all__ = ["EventQueue"]


class EventQueue:
    """Min-heap of events; ``pop`` returns ``(time, priority, key, payload)``.

    ``heap`` holds ``(time, priority, key, sequence, payload)`` tuples; a hot loop
    may pop it with ``heapq.heappop`` directly (the order is the tuple order).
    """

    __slots__ = ("heap", "_seq")

    def __init__(self, heap: list[tuple[int, int, int, int, Any]] | None = None, seq: int = 0) -> None:
        self.heap: list[tuple[int, int, int, int, Any]] = [] if heap is None else heap
        self._seq = seq

    def push(self, time: int, priority: int, key: int, payload: Any) -> None:
        self._seq += 1
        heapq.heappush(self.heap, (time, priority, key, self._seq, payload))

    def pop(self) -> tuple[int, int, int, Any]:
        t, pr, k, _, payload = heapq.heappop(self.heap)
        return t, pr, k, payload

    def peek_time(self) -> int | None:
        return self.heap[0][0] if self.heap else None

    def __len__(self) -> int:
        return len(self.heap)

    def __bool__(self) -> bool:
        return bool(self.heap)

    def items(self) -> list[tuple[int, int, int, Any]]:
        """The pending events in pop order (for state keys and views)."""
        return [(t, p, k, x) for t, p, k, _, x in sorted(self.heap)]

    def copy(self) -> EventQueue:
        return EventQueue(list(self.heap), self._seq)
