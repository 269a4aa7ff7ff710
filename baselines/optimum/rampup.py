"""From the empty cell onto a K-cyclic schedule's orbit, and the replay that certifies the schedule.

A CP-SAT schedule is a cycle of moves; the simulator starts empty and decides as soon as an action is
valid, so the cycle needs a ramp-up: a valid action sequence from the empty cell to a state on the cycle's
orbit. :func:`replay_schedule` tries the schedule's own ramp-up, then greedy ones, then a bounded
breadth-first search of the simulator's states, and replays each with :func:`mpcbench.replay.cycle_rate`.
Only the cycle is certified; any valid ramp-up will do.
"""

from __future__ import annotations

from collections.abc import Iterator
from fractions import Fraction

from mpcbench.replay import SequenceError, cycle_rate
from mpcbench.scenario import Scenario
from mpcbench.sim import Cell

from .model import Schedule
from .settings import RAMP_STATES

__all__ = ["rate", "replay_schedule"]


def rate(s: Schedule) -> Fraction:
    """A schedule's model rate: products per second."""
    return Fraction(s.k, s.period)


def _greedy_ramp_ups(sc: Scenario, s: Schedule, passes: int) -> Iterator[list[int]]:
    """Ramp-ups that play the cycle's moves in order from the empty cell, skipping a move whose pickup is not
    valid yet (its product is not there, or its drop is not possible); one candidate after every pass."""
    cell = Cell(sc)
    acts: list[int] = []
    moves = [(s.moves[x].pick, s.moves[x].drop) for x in s.order]
    for _ in range(passes):
        for pick, drop in moves:
            if cell.deadlock:
                return
            if not cell.mask[pick]:
                continue
            cell.step(pick)
            acts.append(pick)
            if cell.deadlock:
                return
            a = drop if cell.mask[drop] else cell.mask.index(1)  # the product's own next drop (FIFO)
            cell.step(a)
            acts.append(a)
        yield list(acts)


def _on_orbit(cell: Cell, cycle: list[int], target: Fraction) -> bool:
    """Does one lap of ``cycle`` from ``cell`` come back to the same state at rate ``target``?"""
    c = cell.clone()
    key = c.state_key()
    t0, f0 = c.time, c.finished
    for a in cycle:
        if c.deadlock or not c.mask[a]:
            return False
        c.step(a)
    return c.time > t0 and Fraction(c.finished - f0, c.time - t0) == target and c.state_key() == key


def _bfs_ramp_up(sc: Scenario, s: Schedule, max_states: int) -> list[int] | None:
    """Shortest action sequence from the empty cell to a state on the cycle's orbit (breadth-first, bounded).

    Candidates are the states where the AGV stands empty where the cycle's last drop is, with
    as many WPCs at the source as the schedule has there; each is tested with one lap of the cycle.
    """
    cycle = s.actions()
    target = rate(s)
    start_loc = s.moves[s.order[-1]].drop
    in_cell = sum(s.heights[x] for x, mv in enumerate(s.moves) if mv.drop_machine is None)
    free = sc.n_wpc - in_cell
    root = Cell(sc)
    seen = {root.state_key(): 0}
    parent: list[tuple[int, int]] = [(-1, -1)]
    queue: list[Cell | None] = [root]
    head = 0
    while head < len(queue):
        cell = queue[head]
        assert cell is not None
        idx = head
        head += 1
        agv = cell.agvs[0]
        if agv.load is None and agv.loc == start_loc and cell.source_free == free and _on_orbit(cell, cycle, target):
            path: list[int] = []
            while parent[idx][0] >= 0:
                idx, a = parent[idx]
                path.append(a)
            return path[::-1]
        if len(queue) >= max_states:
            continue  # stop growing, but still test what is queued
        for a, v in enumerate(cell.mask):
            if not v:
                continue
            nxt = cell.clone()
            nxt.step(a)
            key = nxt.state_key()
            if key not in seen:
                seen[key] = len(queue)
                parent.append((idx, a))
                queue.append(nxt)
        queue[idx] = None  # free memory of expanded states
    return None


def replay_schedule(
    sc: Scenario, s: Schedule, ramp_states: int = RAMP_STATES
) -> tuple[Fraction | None, list[int], list[int], str]:
    """Replay a ramp-up + the cycle: ``(steady rate, ramp-up, cycle, why)``, the rate None (with the reason)
    when no ramp-up reached a replay that repeats.

    The first ramp-up tried plays, in frame ``f``, the moves of height ``<= f``. The simulator
    decides as soon as an action is valid, so in the emptier cell of the ramp-up an action of
    the steady state may not be valid yet; then ramp-ups that skip moves not yet possible
    are tried, and last a breadth-first search of the simulator's states for one on the cycle's orbit.
    """
    cyc = s.actions()
    target = rate(s)
    first_why = ""
    best: tuple[Fraction | None, list[int]] = (None, [])

    def candidates() -> Iterator[list[int]]:
        yield s.ramp_up()
        yield from _greedy_ramp_ups(sc, s, max(s.heights) + 6)
        bfs = _bfs_ramp_up(sc, s, ramp_states)
        if bfs is not None:
            yield bfs

    for i, ramp in enumerate(candidates()):
        try:
            cr = cycle_rate(sc, ramp, cyc)
        except (SequenceError, RuntimeError) as e:
            first_why = first_why or str(e)
            continue
        if cr.deadlock:
            first_why = first_why or "the replay deadlocks"
            continue
        if cr.rate == target:
            return cr.rate, ramp, cyc, ""
        if i == 0 or best[0] is None:
            best = (cr.rate, ramp)
    return best[0], best[1], cyc, first_why
