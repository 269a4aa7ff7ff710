"""Constructive primal heuristics: certified cyclic schedules where CP-SAT finds none in time.

Two kinds of candidates, each certified exactly by state repetition in the simulator, so the
reported rate is a true lower bound on the optimum whatever the heuristic got wrong:

* **rule cycles** (:func:`rule_cycles`): every classical rule of :mod:`mpcbench.baselines.rules` runs on the
  deterministic cell from the empty cell until the cell's :meth:`~mpcbench.sim.Cell.state_key`
  repeats at a decision; the actions before the first visit are the ramp-up, those between the two
  visits the cycle, certified by :func:`mpcbench.replay.cycle_rate` (a flat action sequence, played by
  whichever AGV asks, which the simulator makes deterministic). Cheap and exact on small cells; on
  20-station, 4-AGV cells the rules' play does not repeat within hundreds of thousands of decisions
  (alternative machines and four AGVs racing for requests), so it is run with a step budget.
* **searched priority rules** (:func:`rule_search`): a :class:`PriorityRule` is a static dispatcher
  (each operation of each product type on one fixed machine, the pickups in one fixed order), so its
  decision is a function of the cell's ``state_key`` alone. Such rules are rigid enough that their play
  often repeats where the classical rules' does not (a saturated machine paces the cell); a local search
  over the machine plan and the order keeps the best certified rate. The cycle is certified like a rule
  cycle, by :func:`~mpcbench.replay.cycle_rate`.
* **pipeline routes** (:func:`pipeline_routes`): a rigid fleet schedule built without a solver.
  ``K`` product slots (``r`` release cycles) get fixed machines (least assigned work first), a
  nominal timing (slot ``i`` released at ``i T / K``, every stage as early as the processing and
  the loaded travel allow) and hence a phase in the period per move; the moves are given to AGVs by
  a frame dispatch (each move, in phase order, to the AGV that can be there first) or by zones
  (the pickup locations along a nearest-neighbour tour, cut into ``n_agv`` pieces of equal work);
  each AGV's route is its moves in phase order. :class:`~mpcbench.baselines.optimum.fleet.RouteController`
  plays the routes and :func:`~mpcbench.baselines.optimum.fleet.route_rate` certifies the rate. Every AGV
  has a route, so the dynamics stay rigid (the fleet model's serial hint leaves three AGVs on the
  ``fifo`` fallback, whose play does not repeat).
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from mpcbench.replay import SequenceError, cycle_rate
from mpcbench.scenario import Scenario
from mpcbench.sim import Cell

from .fleet import RouteController, RouteRate
from .model import Move, build_moves, concrete_moves

__all__ = ["HeuristicSchedule", "PriorityRule", "best_heuristic", "pipeline_routes", "rule_cycles", "rule_search"]


@dataclass(frozen=True)
class HeuristicSchedule:
    """A certified cyclic schedule of a heuristic.

    Either a flat action sequence (``ramp_up`` + ``cycle``, location indices, played by whichever AGV
    asks) or fleet routes (``routes`` per AGV, played by route following in ``mode``; ``ramp_up`` and
    ``cycle`` empty). ``rate`` is exact (products per second), ``period_s`` and ``products`` are the
    steady period between two equal states and the products finished in it.
    """

    source: str  # what built it, in words (e.g. "the fifo rule's steady cycle")
    rate: Fraction
    period_s: int
    products: int
    ramp_up: tuple[int, ...] = ()
    cycle: tuple[int, ...] = ()
    routes: tuple[tuple[tuple[int, int], ...], ...] = ()
    mode: str = ""
    seconds: float = 0.0

    @property
    def pph(self) -> float:
        return float(3600 * self.rate)


# -- rule cycles -----------------------------------------------------------------------------------------
def _rules(sc: Scenario) -> list[tuple[str, Callable[[Any, Sequence[int]], int]]]:
    from mpcbench.baselines.rules import (
        BottleneckFirstController,
        FifoController,
        LongestQueueController,
        NearestController,
    )

    return [
        (c.name, c(sc).choose)
        for c in (FifoController, BottleneckFirstController, NearestController, LongestQueueController)
    ]


def rule_cycles(sc: Scenario, max_steps: int = 20_000) -> Iterator[HeuristicSchedule]:
    """The steady cycle of every classical rule, certified by :func:`~mpcbench.replay.cycle_rate`.

    A rule's decision is a function of the cell (its view and mask), so its play from the empty cell is
    recorded until a decision state repeats (at most ``max_steps`` decisions per rule: a count, so the
    result does not depend on the machine's speed). A rule whose play deadlocks or does not repeat gives
    nothing.
    """
    for name, choose in _rules(sc):
        t0 = time.perf_counter()
        cell = Cell(sc)
        acts: list[int] = []
        seen: dict[Any, int] = {}
        found: tuple[int, int] | None = None
        for step in range(max_steps):
            if cell.deadlock:
                break
            key = cell.state_key()
            if key in seen:
                found = (seen[key], step)
                break
            seen[key] = step
            mask = cell.mask
            a = choose(cell.view, mask) if sum(mask) > 1 else mask.index(1)
            if not mask[a]:
                a = mask.index(1)
            acts.append(a)
            cell.advance(a)
        if found is None:
            continue
        h = _certified(sc, f"the {name} rule's steady cycle", acts, *found, t0)
        if h is not None:
            yield h


def _certified(sc: Scenario, source: str, acts: list[int], i: int, j: int, t0: float) -> HeuristicSchedule | None:
    """The play ``acts`` read as ramp-up ``acts[:i]`` and cycle ``acts[i:j]``, certified by
    :func:`~mpcbench.replay.cycle_rate`; None when it does not replay (a hash collision), deadlocks or
    finishes nothing."""
    try:
        cr = cycle_rate(sc, acts[:i], acts[i:j])
    except (SequenceError, RuntimeError):  # pragma: no cover - equal states replay equally
        return None
    if cr.deadlock or cr.rate <= 0:
        return None
    return HeuristicSchedule(
        source,
        cr.rate,
        cr.period_s,
        cr.products,
        ramp_up=tuple(acts[:i]),
        cycle=tuple(acts[i:j]),
        seconds=time.perf_counter() - t0,
    )


def long_route_rate(sc: Scenario, controller: RouteController, max_steps: int = 400_000) -> RouteRate:
    """:func:`~mpcbench.baselines.optimum.fleet.route_rate` for long periods: the same exact rate, with the memory of
    a hash per visited state instead of the state. A hash match at decisions ``i < j`` is confirmed by
    running the deterministic play again to decision ``i`` and comparing the full states (a collision
    is passed over), so the rate is exact. At most ``max_steps`` requests (a count, never wall time)."""

    def joint(cell: Cell) -> tuple:
        return (cell.state_key(), controller.state(cell))

    def state_at(i: int) -> tuple:
        cell = Cell(sc)
        controller.reset()
        for _ in range(i):
            cell.step(controller.choose(cell.requesting, cell.mask, cell.view))
        return joint(cell)

    cell = Cell(sc)
    controller.reset()
    seen: dict[int, tuple[int, int, int]] = {}
    for step in range(max_steps):
        if cell.deadlock:
            return RouteRate(0.0, Fraction(0), None, None, cell.time, True, step)
        key = joint(cell)
        h = hash(key)
        hit = seen.get(h)
        if hit is not None:
            i, t0, f0 = hit
            pos, plan = list(controller.pos), list(controller.plan)
            same = state_at(i) == key
            controller.pos, controller.plan = pos, plan  # back to decision ``step``
            if same:
                period, prods = cell.time - t0, cell.finished - f0
                rate = Fraction(prods, period) if period else Fraction(0)
                return RouteRate(float(3600 * rate), rate, period, prods, t0, False, step)
        seen[h] = (step, cell.time, cell.finished)
        cell.step(controller.choose(cell.requesting, cell.mask, cell.view))
    return RouteRate(0.0, None, None, None, None, False, max_steps)


# -- searched priority rules ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PriorityRule:
    """A static dispatcher whose decision depends on the cell's :meth:`~mpcbench.sim.Cell.state_key` only.

    * Loaded AGV: drop at ``plan[type][op]`` (the machine fixed for that operation of that product type)
      if that IB is valid, else the first valid action (the sink when the product is done).
    * Empty AGV: the first *ready* pickup in ``order`` (``source``, or an ``Mk.OB`` holding an unclaimed
      finished product); else park at the valid ``Mk.OB`` whose slot finishes first (ties in ``order``);
      else the first valid action.
    """

    plan: tuple[tuple[int, ...], ...]  # per product type (scenario order), per operation: its machine
    order: tuple[int, ...]  # the pickup locations (0 and every Mk.OB), most preferred first

    def choose(self, cell: Cell) -> int:
        """The rule's action for the requesting AGV of ``cell``."""
        mask = cell.mask
        agv = cell.agvs[cell.requesting]
        p = agv.load
        sc = cell.scenario
        if p is not None:
            ops = self.plan[p.type]
            if p.done < len(ops) and mask[sc.ib(ops[p.done])]:
                return sc.ib(ops[p.done])
            return mask.index(1)
        wait: tuple[int, int] | None = None
        for a in self.order:
            if not mask[a]:
                continue
            if a == sc.source:
                return a
            k = sc.machine_of(a)
            if cell.ready(k):
                return a
            left = cell.remaining(k) if cell.machines[k].up else None  # suspended by a breakdown: not soon
            if left is None:
                left = 1 << 30
            if wait is None or left < wait[0]:
                wait = (left, a)
        return wait[1] if wait is not None else mask.index(1)


def _balanced_plan(sc: Scenario) -> list[list[int]]:
    """Each operation on the alternative with the least work so far, heaviest operations (time times the
    type's share of the release sequence) first."""
    seq = sc.release_sequence
    items = sorted(
        ((op.time * seq.count(t), t, j) for t, prod in enumerate(sc.products) for j, op in enumerate(prod.ops)),
        key=lambda x: (-x[0], x[1], x[2]),
    )
    work = [0] * sc.n_machines
    plan = [[prod.ops[j].machines[0] for j in range(len(prod.ops))] for prod in sc.products]
    for w, t, j in items:
        q = min(sc.products[t].ops[j].machines, key=lambda q: (work[q], q))
        work[q] += w
        plan[t][j] = q
    return plan


def _rule_play(
    sc: Scenario, rule: PriorityRule, max_steps: int
) -> tuple[tuple[Fraction, list[int], int, int] | None, int]:
    """Play ``rule`` from the empty cell until a decision state repeats: ((rate, actions, i, j), steps) with
    the repetition between decisions ``i`` and ``j`` (rate from the play; certified later), or (None, steps);
    ``steps`` is the number of decisions simulated (the search's budget unit).

    States are compared only at the requests of an AGV that has just dropped a product at the sink: a
    repeating play with a positive rate passes such a state in every period, and ``state_key`` (most of
    the cost of a decision) is computed about once per product instead of at every decision."""
    cell = Cell(sc)
    sink = sc.sink
    seen: dict[int, tuple[int, int, int]] = {}
    acts: list[int] = []
    for step in range(max_steps):
        if cell.deadlock:
            return None, step
        if cell.agvs[cell.requesting].loc != sink:
            a = rule.choose(cell)
            acts.append(a)
            cell.step(a)
            continue
        h = hash(cell.state_key())
        hit = seen.get(h)
        if hit is not None:
            i, t0, f0 = hit
            if cell.time == t0:
                return None, step
            return (Fraction(cell.finished - f0, cell.time - t0), acts, i, step), step
        seen[h] = (step, cell.time, cell.finished)
        a = rule.choose(cell)
        acts.append(a)
        cell.step(a)
    return None, max_steps


def rule_search(
    sc: Scenario,
    max_decisions: int = 500_000,
    seed: int = 0,
    max_steps: int = 100_000,
    max_evals: int | None = None,
    bound_pph: float | None = None,
) -> HeuristicSchedule | None:
    """The best certified :class:`PriorityRule` a local search finds in ``max_decisions`` simulated decisions.

    Start: the pickups in location order with the balanced machine plan, then with every operation on its
    first machine; while nothing repeats, random plans and orders. Then a (1+1) search: one or two changes
    (an operation moved to another of its machines, two pickups swapped in the order), kept when the rate
    is not lower. A play counts only if
    its state repeats within ``max_steps`` decisions; every improvement is certified by
    :func:`~mpcbench.replay.cycle_rate` (a hash match that does not replay is passed over). Deterministic
    for a ``seed``: the budget is ``max_decisions`` simulated decisions over all rules played (and at most
    ``max_evals`` rules), never wall time. The search stops early once a certified rate meets ``bound_pph``
    (a valid upper bound).
    """
    t0 = time.perf_counter()
    used = 0
    rng = random.Random(seed)
    choices = [(t, j) for t, prod in enumerate(sc.products) for j, op in enumerate(prod.ops) if len(op.machines) > 1]
    pickups = [sc.source, *(sc.ob(k) for k in range(sc.n_machines))]
    # starting points: the balanced plan, and every operation on its first machine (an unbalanced plan whose
    # busiest machine paces the cell, so that its play tends to repeat)
    starts = [_balanced_plan(sc), [[op.machines[0] for op in prod.ops] for prod in sc.products]]
    plan, order = starts[0], list(pickups)
    best: tuple[Fraction, list[list[int]], list[int]] | None = None
    found: HeuristicSchedule | None = None
    evals = 0
    while used < max_decisions and (max_evals is None or evals < max_evals):
        if found is not None and bound_pph is not None and found.pph >= bound_pph * (1 - 1e-9):
            break
        if 0 < evals < len(starts):
            plan, order = starts[evals], list(pickups)
        elif evals > 0:
            if best is None:  # nothing repeats yet: a random restart
                plan = [[rng.choice(op.machines) for op in prod.ops] for prod in sc.products]
                order = list(pickups)
                rng.shuffle(order)
            else:
                plan = [list(ops) for ops in best[1]]
                order = list(best[2])
                for _ in range(rng.randint(1, 2)):
                    if choices and rng.random() < 0.6:
                        t, j = rng.choice(choices)
                        plan[t][j] = rng.choice(sc.products[t].ops[j].machines)
                    else:
                        x, y = rng.randrange(len(order)), rng.randrange(len(order))
                        order[x], order[y] = order[y], order[x]
        evals += 1
        rule = PriorityRule(tuple(map(tuple, plan)), tuple(order))
        got, steps = _rule_play(sc, rule, min(max_steps, max_decisions - used))
        used += steps
        if got is None:
            continue
        rate, acts, i, j = got
        if best is not None and rate < best[0]:
            continue
        if best is None or rate > best[0]:
            h = _certified(sc, f"a searched priority rule's steady cycle ({evals} rules tried)", acts, i, j, t0)
            if h is None:
                continue
            found, rate = h, h.rate
        best = (rate, [list(ops) for ops in plan], list(order))
    return found


# -- pipeline routes -------------------------------------------------------------------------------------
def _assign_machines(sc: Scenario, k: int) -> tuple[list[Move], list[int], list[float]]:
    """Concrete moves of ``k`` slots: every op on the alternative with the least work assigned so far."""
    moves, ops = build_moves(sc, k)
    work = [0.0] * sc.n_machines
    chosen = []
    for o in ops:
        q = min(o.alts, key=lambda m: (work[m], m))
        work[q] += o.time
        chosen.append(q)
    return concrete_moves(sc, moves, chosen), chosen, work


def _phases(sc: Scenario, moves: list[Move], op_time: dict[tuple[int, int], int], period: float, k: int) -> list[float]:
    """Nominal absolute pickup time per move: slot ``i`` released at ``i T / k``, no waiting."""
    hand = sc.load_time + sc.unload_time
    tr = sc.travel
    out = [0.0] * len(moves)
    t = 0.0
    for x, mv in enumerate(moves):
        if mv.stage == 0:
            t = mv.slot * period / k
        out[x] = t
        t += tr[mv.pick][mv.drop] + hand
        if mv.drop_machine is not None:
            t += op_time[(mv.slot, mv.stage)]
    return out


def _dispatch(sc: Scenario, moves: list[Move], phase: list[float], period: float) -> list[list[int]]:
    """Frame dispatch: in phase order, each move to the AGV that can reach its pickup first (two laps, the
    first one only warms the AGVs' positions and times up)."""
    tr = sc.travel
    hand = sc.load_time + sc.unload_time
    order = sorted(range(len(moves)), key=lambda x: (phase[x] % period, x))
    free = [0.0] * sc.n_agv
    loc = [sc.agv_start] * sc.n_agv
    routes: list[list[int]] = [[] for _ in range(sc.n_agv)]
    for lap in range(2):
        for x in order:
            mv = moves[x]
            want = phase[x] % period + lap * period
            g = min(range(sc.n_agv), key=lambda a: (max(free[a] + tr[loc[a]][mv.pick], want), a))
            start = max(free[g] + tr[loc[g]][mv.pick], want)
            free[g] = start + tr[mv.pick][mv.drop] + hand
            loc[g] = mv.drop
            if lap == 1:
                routes[g].append(x)
    return routes


def _zones(sc: Scenario, moves: list[Move], phase: list[float], period: float) -> list[list[int]]:
    """Zones: pickup locations along a nearest-neighbour tour from the source, cut into ``n_agv`` pieces of
    about equal loaded work; each AGV serves the moves that pick up in its zone, in phase order."""
    tr = sc.travel
    hand = sc.load_time + sc.unload_time
    load: dict[int, float] = {}
    for mv in moves:
        load[mv.pick] = load.get(mv.pick, 0.0) + tr[mv.pick][mv.drop] + hand
    src = sc.source
    left = set(load) - {src}
    tour = [src] if src in load else []
    cur = src
    while left:
        cur = min(left, key=lambda p: (tr[cur][p], p))
        tour.append(cur)
        left.remove(cur)
    total = sum(load.values())
    zone: dict[int, int] = {}
    acc = 0.0
    for p in tour:
        zone[p] = min(sc.n_agv - 1, int(acc / total * sc.n_agv + 1e-9))
        acc += load[p]
    routes: list[list[int]] = [[] for _ in range(sc.n_agv)]
    for x in sorted(range(len(moves)), key=lambda x: (phase[x] % period, x)):
        routes[zone[moves[x].pick]].append(x)
    return routes


def pipeline_routes(
    sc: Scenario, k: int, period: float, assign: str = "dispatch"
) -> tuple[tuple[tuple[int, int], ...], ...]:
    """Fleet routes of ``k`` product slots for a target period (module docstring); ``assign`` is
    ``"dispatch"`` or ``"zones"``. Each route starts at its earliest phase."""
    moves, chosen, _ = _assign_machines(sc, k)
    _, ops = build_moves(sc, k)
    op_time = {(o.slot, o.stage): o.time for o in ops}  # the op fed by move (slot, stage)
    phase = _phases(sc, moves, op_time, period, k)
    groups = _dispatch(sc, moves, phase, period) if assign == "dispatch" else _zones(sc, moves, phase, period)
    return tuple(tuple((moves[x].pick, moves[x].drop) for x in r) for r in groups if r)


# the pipeline variants tried, best first on the generated 20-station cells: (release cycles per period, target
# period / its lower bound, assignment, route-following mode)
PIPELINE_VARIANTS: tuple[tuple[int, float, str, str], ...] = (
    (1, 1.0, "zones", "order"),
    (1, 1.3, "zones", "order"),
    (1, 1.15, "dispatch", "order"),
    (1, 1.0, "zones", "order/first"),
    (2, 1.0, "zones", "order"),
    (1, 1.0, "dispatch", "order"),
    (1, 1.0, "zones", "ready"),
    (1, 1.0, "dispatch", "ready"),
)


def best_heuristic(
    sc: Scenario, bound_pph: float | None, steps: int = 300_000, rule_steps: int = 10_000, seed: int = 0
) -> tuple[HeuristicSchedule | None, list[str]]:
    """The best certified heuristic schedule within ``steps`` simulated decisions, and a log of what was tried.

    Rule cycles first (at most ``rule_steps`` decisions per rule; cheap on small cells), then, with several
    AGVs, the priority-rule search (:func:`rule_search`, half the decisions left, random ``seed``) and the
    pipeline variants of :data:`PIPELINE_VARIANTS` (target periods from the best simple bound ``bound_pph``
    and the busiest machine), each certified by :func:`long_route_rate` with a share of the decisions left.
    Every budget is a count of decisions, never wall time, so the result does not depend on the machine.
    """
    best: HeuristicSchedule | None = None
    log: list[str] = []

    def consider(h: HeuristicSchedule) -> None:
        nonlocal best
        log.append(f"{h.source}: {h.pph:.2f} PPH ({h.seconds:.1f} s)")
        if best is None or h.rate > best.rate:
            best = h

    for h in rule_cycles(sc, max_steps=rule_steps):
        consider(h)
    if sc.n_agv == 1:
        return best, log
    left = max(0, steps - len(_rules(sc)) * rule_steps)
    searched = rule_search(sc, max_decisions=left // 2, seed=seed, bound_pph=bound_pph)
    left -= left // 2
    if searched is not None:
        consider(searched)
    else:
        log.append("searched priority rules: none repeated")
    n_rel = len(sc.release_sequence)
    for n, (r, factor, assign, mode) in enumerate(PIPELINE_VARIANTS):
        if left < 1_000 or (best is not None and bound_pph is not None and best.pph >= bound_pph * (1 - 1e-9)):
            break
        k = r * n_rel
        _, _, work = _assign_machines(sc, k)
        period = max(max(work), 3600 * k / bound_pph if bound_pph else 0.0, 1.0) * factor
        routes = pipeline_routes(sc, k, period, assign)
        t0 = time.perf_counter()
        share = left // min(3, len(PIPELINE_VARIANTS) - n)
        rr = long_route_rate(sc, RouteController(routes, sc.n_agv, mode), max_steps=share)
        left -= rr.steps
        what = f"pipeline routes (K = {k}, target period {period:.0f} s, {assign}, route following '{mode}')"
        if rr.rate is None or rr.rate <= 0:
            log.append(f"{what}: {'deadlock' if rr.deadlock else 'no repeat'} ({rr.steps} decisions)")
            continue
        consider(
            HeuristicSchedule(
                what,
                rr.rate,
                rr.period_s or 0,
                rr.products or 0,
                routes=routes,
                mode=mode,
                seconds=time.perf_counter() - t0,
            )
        )
    return best, log
