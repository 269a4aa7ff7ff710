"""Repeating action cycles: the one a policy falls into, and a traced replay of one for the Gantt chart.

Both run in a sweep's workers and return plain JSON-ready dicts, so that the
report and its figures are drawn from the results store alone, without
simulating anything again.

* :func:`policy_cycle`: play a deterministic controller from the empty cell
  until the cell's decision state repeats (:meth:`Cell.state_key`); the actions
  between the two visits are the cycle the policy repeats forever (paper
  Figs. 6 and 7), the ones before it its ramp-up.
* :func:`play_cycle`: the same for a stored play (a fixed action sequence): the first decision state it
  visits twice closes a cycle the cell can repeat forever (the simulator is deterministic), within the play.
* :func:`trace_cycle`: replay a ramp-up and a cycle with every AGV move, machine
  operation, blocked interval and buffer level logged, over one period.
"""

from __future__ import annotations

from typing import Any

from .scenario import Scenario
from .sim import Cell, CellObserver

__all__ = ["cell_state", "play_cycle", "policy_cycle", "rotate_to_sink", "trace_cycle"]


def cell_state(cell: Cell) -> dict[str, Any]:
    """Physical counts of the cell now: WPCs at the source, per machine IB / slot / OB, AGV locations."""
    locs = cell.scenario.locations
    return {
        "time": cell.time,
        "ss": cell.source_free,
        "machines": [[len(m.ib), int(m.slot is not None), len(m.ob)] for m in cell.machines],
        "agvs": [{"location": locs[a.loc], "loaded": a.load is not None} for a in cell.agvs],
    }


def rotate_to_sink(ramp_up: list[str], cycle: list[str]) -> tuple[list[str], list[str]]:
    """The same repetition, read from the instant an AGV has just dropped a product at the sink.

    A cycle has no first action; the paper draws it from the sink (Figs. 6 and 7), so the
    cycle is rotated to end with its first ``sink`` action and the actions moved out of
    its head are appended to the ramp-up. Cycles without a drop at the sink are unchanged.
    """
    if "sink" not in cycle:
        return list(ramp_up), list(cycle)
    r = (cycle.index("sink") + 1) % len(cycle)
    return [*ramp_up, *cycle[:r]], [*cycle[r:], *cycle[:r]]


def policy_cycle(controller: Any, scenario: Scenario, seed: int | None = 0, max_steps: int = 50_000) -> dict[str, Any]:
    """The ramp-up and the repeating cycle of a deterministic ``controller`` from the empty cell.

    A stateless deterministic policy of the observation repeats itself once the
    cell state repeats. Returns location names; ``found`` is False when no state
    repeated within ``max_steps`` actions, ``deadlock`` when the cell deadlocked first.
    """
    from .env import ModularProductionEnv

    env = ModularProductionEnv(scenario)
    controller.reset(seed)
    obs, info = env.reset(seed=seed)
    cell = env.cell
    names = scenario.locations
    seen: dict[Any, int] = {}
    times: list[int] = []
    finished: list[int] = []
    states: list[dict[str, Any]] = []
    actions: list[int] = []
    invalid = 0
    for i in range(max_steps):
        if cell.deadlock:
            return {
                "found": False,
                "deadlock": True,
                "deadlock_time": cell.time,
                "ramp_up": [names[a] for a in actions],
            }
        key = cell.state_key()
        if key in seen:
            s = seen[key]
            period = cell.time - times[s]
            products = cell.finished - finished[s]
            ramp, cyc = rotate_to_sink([names[a] for a in actions[:s]], [names[a] for a in actions[s:]])
            return {
                "found": True,
                "deadlock": False,
                "ramp_up": ramp,
                "cycle": cyc,
                "period_s": period,
                "products_per_cycle": products,
                "pph": round(3600 * products / period, 6) if period else 0.0,
                "state": states[len(ramp)],
                "invalid_actions": invalid,
            }
        seen[key] = i
        times.append(cell.time)
        finished.append(cell.finished)
        states.append(cell_state(cell))
        a = int(controller.act(obs, info))
        actions.append(a)
        obs, _, terminated, _, info = env.step(a)
        invalid += 0 if info.get("valid", True) else 1
        if terminated and not cell.deadlock:
            break
    return {"found": False, "deadlock": bool(cell.deadlock), "ramp_up": [], "steps": len(actions)}


def play_cycle(scenario: Scenario, actions: list[int]) -> dict[str, Any]:
    """The first repeating cycle inside a play from the empty cell (:func:`policy_cycle`'s fields); ``found``
    False when no decision state repeats within the play. The cycle is a certified one: from the state where
    it starts, its actions bring the cell back to that state."""
    from .replay import SequenceController

    if not actions:
        return {"found": False, "deadlock": False, "ramp_up": [], "steps": 0}
    play = SequenceController(actions[:-1], actions[-1:], name="play")
    return policy_cycle(play, scenario, seed=0, max_steps=len(actions))


class _Tracer(CellObserver):
    """Logs what happens in a cell between requests, in the order it happens (for the Gantt chart only)."""

    def __init__(self, cell: Cell) -> None:
        self.cell = cell
        self.log: list[tuple] = []

    def departed(self, time: int, agv: int, origin: int, destination: int, loaded: bool) -> None:
        self.log.append(("depart", time, agv, origin, destination, loaded))

    def arrived(self, time: int, agv: int) -> None:
        self.log.append(("arrive", time, agv))

    def parked(self, time: int, agv: int) -> None:
        self.log.append(("parked", time, agv))

    def picked(self, time: int, agv: int) -> None:
        self.log.append(("picked", time, agv))

    def op_started(self, time: int, machine: int, finish: int) -> None:
        self.log.append(("op", time, machine, finish))

    def blocked(self, time: int, machine: int) -> None:
        self.log.append(("blocked", time, machine))

    def unblocked(self, time: int, machine: int) -> None:
        self.log.append(("unblocked", time, machine))

    def handled(self, time: int) -> None:
        cell = self.cell
        lv = ("levels", time, cell.source_free, tuple((len(m.ib), len(m.ob)) for m in cell.machines))
        if not self.log or self.log[-1] != lv:
            self.log.append(lv)


def trace_cycle(
    scenario: Scenario, ramp_up: list[str], cycle: list[str], max_repetitions: int = 1000
) -> dict[str, Any]:
    """Replay ``ramp_up`` then ``cycle`` until the cycle-start state repeats, logging one period.

    Returns ``t0``/``t1`` (the period), the state at ``t0`` and the intervals of
    AGV moves, waits at OB parkings, machine operations and blocking, and buffer
    levels (step functions), all as plain lists.
    """
    idx = [scenario.location_index(n) for n in ramp_up], [scenario.location_index(n) for n in cycle]
    cell = Cell(scenario)
    tracer = _Tracer(cell)
    cell.add_observer(tracer)
    cell.reset()  # watched from the empty cell on
    for a in idx[0]:
        cell.step(a)
    seen: dict[Any, tuple[int, int, int, dict[str, Any]]] = {}
    for rep in range(max_repetitions + 1):
        key = cell.state_key()
        if key in seen:
            t0, f0, r0, state0 = seen[key]
            reps = rep - r0
            break
        seen[key] = (cell.time, cell.finished, rep, cell_state(cell))
        for a in idx[1]:
            cell.step(a)
    else:
        raise RuntimeError(f"no repeating state within {max_repetitions} repetitions of the cycle")
    t1 = cell.time
    products = cell.finished - f0
    for a in idx[1]:  # one more cycle, so that operations running at t1 are complete in the log
        cell.step(a)
    moves, waits, ops, blocked, levels = [], [], [], [], []
    open_move: dict[int, list[Any]] = {}
    parked: dict[int, int] = {}
    block_start: dict[int, int] = {}
    for ev in tracer.log:
        kind, t = ev[0], ev[1]
        if kind == "depart":
            _, _, a, src, dst, loaded = ev
            open_move[a] = [t, None, a, scenario.locations[src], scenario.locations[dst], loaded]
        elif kind == "arrive" and ev[2] in open_move:
            mv = open_move.pop(ev[2])
            mv[1] = t
            moves.append(mv)
        elif kind == "parked":
            parked[ev[2]] = t
        elif kind == "picked" and ev[2] in parked:
            waits.append([parked.pop(ev[2]), t, ev[2]])
        elif kind == "levels":
            levels.append([t, ev[2], [list(x) for x in ev[3]]])
        elif kind == "op":
            ops.append([t, ev[3], ev[2]])
        elif kind == "blocked":
            block_start[ev[2]] = t
        elif kind == "unblocked" and ev[2] in block_start:
            blocked.append([block_start.pop(ev[2]), t, ev[2]])
    return {
        "t0": t0,
        "t1": t1,
        "period_s": t1 - t0,
        "products": products,
        "repetitions": reps,
        "state": state0,
        "machines": [m.name for m in scenario.machines],
        "moves": sorted(moves),  # [start, end, agv, from, to, loaded]
        "waits": sorted(waits),  # [start, end, agv] at an OB parking
        "ops": sorted(ops),  # [start, end, machine]
        "blocked": sorted(blocked),  # [start, end, machine]
        "levels": levels,  # [time, ss, [[ib, ob] per machine]]
    }
