"""Classical priority-rule dispatchers: the rules a plant runs today.

Each rule is a controller of the suite's protocol (docs/spec.md section 7): ``reset(seed)``
and ``act(observation, info) -> int``, built as ``Rule(scenario)``. The rules read
only ``info["action_mask"]`` and the read-only view ``info["view"]``, so they work
for any cell of the simulator (several machines, several AGVs with claims,
alternative machines, several product types). Every decision is a pure function
of (view, mask) with deterministic tie-breaks, except ``random``, which draws
from its own generator seeded by ``reset(seed)``. A rule only ever returns a
valid action: when the mask has one valid action it is taken, and the preferred
choice always comes from the valid ones.

Terms used by all rules
-----------------------
*Pickup*: a valid action of an empty AGV, i.e. ``source`` or an ``Mk.OB``. The
product it claims is, for ``source``, the next WPC of the release sequence and,
for ``Mk.OB``, the first unclaimed product of OB, else the one in the slot.

*Request*: a product ready for pickup. It arises when the product enters an OB
(its ``ready`` time) or when its WPC is back at the source (``returned``; 0 for
the initial WPCs). A pickup is *ready* when its product is a request (an
unclaimed product in OB; at the source, an unclaimed WPC); an ``Mk.OB`` pickup
whose product is still in the slot is *not ready*: its expected ready time is the
slot's ``finish``, the present time when the slot is blocked (finished, it moves
to OB as soon as the claimed OB products are taken), and infinity while the
machine is down (breakdowns suspend the operation).

The two common fallbacks (the same for every rule unless it says otherwise):

* **No ready pickup** (empty AGV): go and wait for the product that will be ready
  first: the not-ready pickup with the smallest expected ready time, ties in
  location order. If no pickup is valid at all, the first valid action.
* **Loaded AGV**: take its valid drop; ``sink`` when the product is done; with
  alternative machines, the valid ``Mk.IB`` of the machine with the fewest
  products (IB + slot + OB + IB places promised to other AGVs), ties in scenario
  order.

The rules (empty AGV with at least one ready pickup)
----------------------------------------------------
* ``fifo``: the ready pickup whose request is oldest (smallest ready time), ties
  in location order.
* ``bottleneck-first``: the *bottleneck* ``B`` is the machine with the largest
  processing load per released product (:meth:`Scenario.machine_loads`,
  alternatives split evenly), ties in scenario order (the first such machine).
  ``B`` *runs dry* when no product waits for it: its IB is empty and no AGV holds
  a claim on a place in it (``len(ib) + ib_claims == 0``), whether its slot is busy
  or idle. A pickup *feeds* ``B`` when the product it claims has a next operation
  that ``B`` can run. In this order:

  1. if ``B`` runs dry: the oldest ready pickup that feeds ``B`` (ties in location
     order), if there is one;
  2. if ``B`` is blocked or its OB is full (``len(ob) >= n_buf``) and ``B.OB`` is
     a valid pickup: ``B.OB`` (ready or not);
  3. else ``fifo`` (with its fallbacks).
* ``nearest`` (nearest job first): the ready pickup with the shortest travel time
  from the AGV's location, ties by the oldest request, then location order.
* ``longest-queue`` (the emptiest-buffer idea of Kuhnle et al.: drain the fullest
  queue): the ready pickup with the most unclaimed products waiting there (an OB's
  unclaimed products; at the source, its unclaimed WPCs), ties by the oldest
  request, then location order.
* ``random``: uniform over the valid actions, whoever asks and whatever is loaded
  (the floor of every table). ``stochastic = True``; ``reset(seed)`` seeds a
  ``numpy.random.default_rng(seed)`` (``None`` is read as seed 0, so that a run is
  always reproducible).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mpcbench.scenario import Scenario
from mpcbench.sim import CellView, MachineView

__all__ = [
    "BottleneckFirstController",
    "FifoController",
    "LongestQueueController",
    "NearestController",
    "Pickup",
    "RandomController",
    "RuleController",
    "bottleneck",
    "choose_bottleneck_first",
    "choose_drop",
    "choose_fifo",
    "choose_longest_queue",
    "choose_nearest",
    "next_release",
    "pickups",
]


def _valid(mask: Sequence[int]) -> list[int]:
    return [i for i, v in enumerate(mask) if v]


@dataclass(frozen=True)
class Pickup:
    """A valid pickup of the requesting (empty) AGV, as the rules see it."""

    action: int  # location index: 0 (source) or an Mk.OB
    ready: bool  # its product is a request now (in OB, or a WPC at the source)
    time: float  # request time when ready; expected ready time when not (inf: unknown)
    queue: int  # unclaimed products waiting there (OB products, or WPCs at the source)
    next_machines: tuple[int, ...]  # machines that can run the claimed product's next operation


def pickups(view: CellView, mask: Sequence[int], machines: tuple[MachineView, ...] | None = None) -> list[Pickup]:
    """The valid pickups (``source`` and ``Mk.OB`` set in ``mask``), in location order."""
    sc = view.scenario
    out: list[Pickup] = []
    if machines is None:
        machines = view.machines
    if mask[sc.source]:
        src = view.source
        claims = view.source_claims
        wpc = src[min(claims, len(src) - 1)]  # the first unclaimed WPC (claims take the oldest)
        ptype = sc.products[view.next_release()]
        out.append(Pickup(sc.source, True, float(wpc.returned), len(src) - claims, ptype.ops[0].machines))
    for k, m in enumerate(machines):
        ob = sc.ob(k)
        if not mask[ob]:
            continue
        if view.ready(k):
            p = m.ob[m.ob_claims]  # the first unclaimed product (claims take the OB in order)
            out.append(Pickup(ob, True, float(p.ready), len(m.ob) - m.ob_claims, p.next_machines))
        elif m.slot is not None:
            if m.blocked:
                t = float(view.time)
            elif m.finish is not None:
                t = float(m.finish)
            else:
                t = math.inf  # down: the operation is suspended until the repair
            out.append(Pickup(ob, False, t, 0, m.slot.next_machines))
    return out


def next_release(view: CellView) -> int:
    """Index of the product type that the next pickup at the source gets (the cell's answer,
    :meth:`~mpcbench.sim.Cell.next_release`; docs/spec.md section 2: no skipping)."""
    return view.next_release()


def _wait_or_first(cands: list[Pickup], mask: Sequence[int]) -> int:
    """The fallback with no ready pickup: wait for the product ready first; else the first valid action."""
    waiting = [c for c in cands if not c.ready]
    if waiting:
        return min(waiting, key=lambda c: (c.time, c.action)).action
    return _valid(mask)[0]


def choose_drop(view: CellView, mask: Sequence[int]) -> int:
    """The loaded AGV's drop: ``sink`` if valid, else the valid IB of the least loaded machine
    (:meth:`~mpcbench.sim.Cell.load`: products there plus IB places promised), ties in scenario order."""
    sc = view.scenario
    if mask[sc.sink]:
        return sc.sink
    best: tuple[int, int] | None = None
    for k in range(sc.n_machines):
        ib = sc.ib(k)
        if mask[ib]:
            n = view.load(k)
            if best is None or n < best[0]:
                best = (n, ib)
    return best[1] if best is not None else _valid(mask)[0]


def _is_loaded(view: CellView) -> bool:
    a = view.requesting_agv
    return a is not None and view.agvs[a].load is not None


def _by_key(view: CellView, mask: Sequence[int], key: Callable[[Pickup], tuple]) -> int:
    """The common frame: loaded -> drop; ready pickups -> min by ``key``; else wait, else first valid."""
    if _is_loaded(view):
        return choose_drop(view, mask)
    cands = pickups(view, mask)
    ready = [c for c in cands if c.ready]
    if ready:
        return min(ready, key=key).action
    return _wait_or_first(cands, mask)


def _fifo_key(c: Pickup) -> tuple:
    return (c.time, c.action)


def choose_fifo(view: CellView, mask: Sequence[int]) -> int:
    """``fifo``: the oldest request, ties in location order."""
    return _by_key(view, mask, _fifo_key)


def choose_nearest(view: CellView, mask: Sequence[int]) -> int:
    """``nearest``: the ready pickup nearest to the AGV, ties by the oldest request, then location order."""
    a = view.requesting_agv
    here = view.locations.index(view.agvs[a].location) if a is not None else 0
    return _by_key(view, mask, lambda c: (view.travel(here, c.action), c.time, c.action))


def choose_longest_queue(view: CellView, mask: Sequence[int]) -> int:
    """``longest-queue``: the ready pickup with most unclaimed products waiting, then the oldest, then location."""
    return _by_key(view, mask, lambda c: (-c.queue, c.time, c.action))


def bottleneck(scenario: Scenario) -> int:
    """Index of the bottleneck: the largest processing load per product, ties to the first machine."""
    loads = scenario.machine_loads()
    return max(range(len(loads)), key=lambda k: (loads[k], -k))


def choose_bottleneck_first(view: CellView, mask: Sequence[int], b: int | None = None) -> int:
    """``bottleneck-first`` (module docstring): feed the dry bottleneck, unblock it, else ``fifo``."""
    if b is None:
        b = bottleneck(view.scenario)
    if _is_loaded(view):
        return choose_drop(view, mask)
    machines = view.machines
    cands = pickups(view, mask, machines)
    mb = machines[b]
    if len(mb.ib) + mb.ib_claims == 0:
        feeders = [c for c in cands if c.ready and b in c.next_machines]
        if feeders:
            return min(feeders, key=_fifo_key).action
    ob = view.scenario.ob(b)
    if (mb.blocked or len(mb.ob) >= mb.n_buf) and mask[ob]:
        return ob
    ready = [c for c in cands if c.ready]
    if ready:
        return min(ready, key=_fifo_key).action
    return _wait_or_first(cands, mask)


# ----------------------------------------------------------------------------------
# Controllers of the protocol
# ----------------------------------------------------------------------------------


class RuleController:
    """A deterministic priority rule as a controller: ``act`` applies ``choose(view, mask)``.

    The one valid action is taken without asking the rule; a choice outside the
    mask (which the rules never make) falls back to the first valid action, so
    the controller can only return valid actions while any exists.
    """

    name = "rule"
    stochastic = False

    def __init__(self, scenario: Scenario | None = None) -> None:
        self.scenario = scenario

    def reset(self, seed: int | None = None) -> None:
        """Nothing to reset: the rule is a function of the present state."""

    def choose(self, view: CellView, mask: Sequence[int]) -> int:
        raise NotImplementedError

    def act(self, observation: Any, info: dict[str, Any]) -> int:
        mask = [int(v) for v in info["action_mask"]]
        valid = _valid(mask)
        if not valid:
            return 0  # deadlock: nobody is asked (defensive)
        if len(valid) == 1:
            return valid[0]
        a = int(self.choose(info["view"], mask))
        return a if 0 <= a < len(mask) and mask[a] else valid[0]


class FifoController(RuleController):
    """First come, first served over transport requests."""

    name = "fifo"

    def choose(self, view: CellView, mask: Sequence[int]) -> int:
        return choose_fifo(view, mask)


class BottleneckFirstController(RuleController):
    """Keep the bottleneck busy: feed it when it runs dry, unblock it, else FIFO."""

    name = "bottleneck-first"

    def __init__(self, scenario: Scenario | None = None) -> None:
        super().__init__(scenario)
        self._b = bottleneck(scenario) if scenario is not None else None

    def choose(self, view: CellView, mask: Sequence[int]) -> int:
        if self._b is None or view.scenario is not self.scenario:
            self.scenario, self._b = view.scenario, bottleneck(view.scenario)
        return choose_bottleneck_first(view, mask, self._b)


class NearestController(RuleController):
    """Nearest job first: the ready pickup with the shortest travel time."""

    name = "nearest"

    def choose(self, view: CellView, mask: Sequence[int]) -> int:
        return choose_nearest(view, mask)


class LongestQueueController(RuleController):
    """Drain the fullest queue: the ready pickup with most unclaimed products waiting."""

    name = "longest-queue"

    def choose(self, view: CellView, mask: Sequence[int]) -> int:
        return choose_longest_queue(view, mask)


class RandomController:
    """Uniform over the valid actions, seeded by ``reset(seed)`` (``None`` -> 0): the floor of every table."""

    name = "random"
    stochastic = True

    def __init__(self, scenario: Scenario | None = None, seed: int | None = None) -> None:
        self.scenario = scenario
        self.rng = np.random.default_rng(0 if seed is None else seed)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(0 if seed is None else seed)

    def act(self, observation: Any, info: dict[str, Any]) -> int:
        valid = _valid(info["action_mask"])
        if not valid:
            return 0
        if len(valid) == 1:
            return valid[0]
        return valid[int(self.rng.integers(len(valid)))]
