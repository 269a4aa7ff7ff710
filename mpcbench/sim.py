"""The one discrete-event simulator of a modular production cell (docs/spec.md sections 1 and 2).

:class:`Cell` holds the state of a cell and moves it from one *action request* to
the next: ``reset()`` runs to the first request, ``step(action)`` applies the
requesting AGV's destination and runs to the next request of any AGV. In between,
machines process, block and hand products on, AGVs travel, wait at an OB's
parking for their product, or wait without asking when no action is valid.

Semantics, in brief (docs/spec.md is binding; this is the reading the code follows):

* Locations, and actions, in order: ``source``, ``Mk.IB``, ``Mk.OB`` per machine,
  ``sink``. An AGV asks after a drop (at an IB or the sink, empty) and after a
  pickup (at the source or an OB, loaded).
* A machine starts the head of its IB whenever its slot is free; a finished
  product moves to OB if OB has room, else it blocks the slot until an AGV takes
  a product from OB. All of that takes no time.
* Claims: choosing ``source`` claims a WPC and the next release; ``Mk.OB`` claims
  the first unclaimed product there (OB order, then the slot); ``Mk.IB`` claims an
  IB place and one unit of ``n_dl`` until the drop. Claimed products leave an OB
  in claim order (the OB is FIFO), so an AGV parked at an OB takes its own product
  when it reaches the head of the OB.
* Same-instant order: machine events, then AGV events by AGV index, then requests
  by AGV index (waiting AGVs included), each answer applied before the next mask.
* Handling times (``load_time``, ``unload_time``; zero unless the scenario sets
  them): a drop happens ``unload_time`` after the arrival; a pickup takes the
  product at once and the AGV asks ``load_time`` later.
* When no AGV can be asked and no event is pending, the cell is deadlocked.

Questions about the cell's state that controllers and the environment ask
(:meth:`Cell.ready`, :meth:`Cell.load`, :meth:`Cell.remaining`,
:meth:`Cell.next_release`, :meth:`Cell.agv_remaining`, the same on :class:`CellView`) are answered here and
only here; what happens between requests can be followed with an observer
(:class:`CellObserver`, :meth:`Cell.add_observer`).

Every time is a whole second. The simulator imports neither gymnasium nor torch;
all randomness (stochastic dynamics only) comes from the generator it is given.
"""

from __future__ import annotations

import copy
from collections import deque
from heapq import heappop
from typing import NamedTuple, Protocol

import numpy as np

from .events import EventQueue
from .scenario import Scenario

__all__ = [
    "AgvView",
    "Cell",
    "CellObserver",
    "CellView",
    "DropTimes",
    "InvalidActionError",
    "MachineView",
    "ProductView",
    "WpcView",
]

# AGV states
IDLE, MOVING, PARKED, HANDLING, DOWN = 0, 1, 2, 3, 4
# event priorities (same instant: machine events before AGV events)
_MACHINE, _AGV = 0, 1
# event payloads
_FINISH, _FAIL, _REPAIR, _ARRIVE, _READY = 0, 1, 2, 3, 4


class InvalidActionError(ValueError):
    """The action is not valid for the requesting AGV (see :meth:`Cell.action_mask`)."""


class Product:
    """A product on its WPC. ``done`` counts operations started, so it is the index of
    the next operation everywhere except in an IB, where it is the one waited for."""

    __slots__ = ("uid", "type", "done", "ready")

    def __init__(self, uid: int, ptype: int, ready: int) -> None:
        self.uid = uid
        self.type = ptype
        self.done = 0
        self.ready = ready

    def copy(self) -> Product:
        p = Product.__new__(Product)
        p.uid, p.type, p.done, p.ready = self.uid, self.type, self.done, self.ready
        return p


class _Machine:
    __slots__ = (
        "ib",
        "slot",
        "finish",
        "blocked",
        "ob",
        "ib_claims",
        "ob_claimants",
        "count",
        "n_buf",
        "n_dl",
        "up",
        "suspended",
    )

    def __init__(self, n_buf: int, n_dl: int) -> None:
        self.ib: deque[Product] = deque()
        self.slot: Product | None = None
        self.finish = -1  # finish time of the slot's operation; -1 when idle or finished
        self.blocked = False
        self.ob: deque[Product] = deque()
        self.ib_claims = 0
        self.ob_claimants: deque[int] = deque()  # AGVs that claimed a product here, in claim order
        self.count = 0  # products at the machine: IB + slot + OB
        self.n_buf = n_buf
        self.n_dl = n_dl
        self.up = True
        self.suspended = -1  # work left on the slot's operation while a breakdown suspends it; -1 when none


class _Agv:
    __slots__ = ("loc", "prev", "load", "state", "claim_type", "since")

    def __init__(self, loc: int) -> None:
        self.loc = loc  # location, or destination while moving
        self.prev = loc  # where the last move started
        self.load: Product | None = None
        self.state = IDLE
        self.claim_type = -1  # product type claimed at the source
        self.since = 0  # time of the last departure or arrival


# ----------------------------------------------------------------------------------
# Observers: what happens between two requests
# ----------------------------------------------------------------------------------


class CellObserver(Protocol):
    """Callbacks from a :class:`Cell` about what happens between requests (attach with :meth:`Cell.add_observer`).

    Every callback is a no-op here; an observer subclasses this class and overrides the ones it needs,
    and the cell calls only those (so a recorder of sink drops adds no call to the other happenings).
    ``time`` is the cell's present time; AGVs and machines are indices, locations location indices.
    Observers only watch: changing the cell from a callback is not supported.
    """

    def departed(self, time: int, agv: int, origin: int, destination: int, loaded: bool) -> None:
        """An AGV has been sent from ``origin`` to ``destination`` (its claims are made)."""

    def arrived(self, time: int, agv: int) -> None:
        """An AGV's arrival event (for a drop, ``unload_time`` after it reached the place), before the drop
        or the pickup happens."""

    def parked(self, time: int, agv: int) -> None:
        """An AGV that arrived at an OB waits at its parking for its product."""

    def picked(self, time: int, agv: int) -> None:
        """An AGV has taken its product (at the source or an OB)."""

    def reached_sink(self, time: int, agv: int) -> None:
        """An AGV has dropped a finished product at the sink."""

    def op_started(self, time: int, machine: int, finish: int) -> None:
        """A machine has started an operation that ends at ``finish`` (unless a breakdown suspends it)."""

    def blocked(self, time: int, machine: int) -> None:
        """A machine's finished product stays in its slot: the OB is full."""

    def unblocked(self, time: int, machine: int) -> None:
        """A machine's blocked product has moved on to the OB (told after the OB's hand-over that freed it)."""

    def handled(self, time: int) -> None:
        """The cell has handled an AGV event, an end of operation or an OB's hand-over: buffer levels may
        have changed."""


class DropTimes(CellObserver):
    """Records when products reach the sink (the evaluation counts the drops within its window)."""

    def __init__(self) -> None:
        self.times: list[int] = []

    def reached_sink(self, time: int, agv: int) -> None:
        self.times.append(time)


# ----------------------------------------------------------------------------------
# Read-only views for controllers (docs/spec.md section 7)
# ----------------------------------------------------------------------------------


class ProductView(NamedTuple):
    uid: int
    type: str
    type_index: int
    next_op: int | None  # index of the next operation, None when all are done
    next_machines: tuple[int, ...]  # machines that can run it; () when it goes to the sink
    ready: int  # when it last became ready for pickup (entered an OB, or its WPC came back to the source)


class MachineView(NamedTuple):
    name: str
    ib: tuple[ProductView, ...]
    slot: ProductView | None
    finish: int | None  # when the slot's operation ends; None when idle, finished or suspended (down)
    blocked: bool
    ob: tuple[ProductView, ...]
    ib_claims: int
    ob_claims: int
    n_buf: int
    n_dl: int
    up: bool
    suspended_s: int | None = None  # seconds of work left on an operation suspended by a breakdown


class AgvView(NamedTuple):
    location: str  # where it is, or where it is going while moving
    origin: str  # where its current or last move started
    moving: bool
    parked: bool  # waiting at an OB's parking for its product
    load: ProductView | None
    destination: str | None


class WpcView(NamedTuple):
    returned: int  # when the WPC came back to the source (0 for the initial ones)
    next_type: str  # type of the product it would carry if picked now (in release order)


class CellView:
    """A read-only window on a :class:`Cell`: always shows the cell's present state.

    A copy of a view is the same view: ``copy.copy`` and ``copy.deepcopy`` return it. It holds no state of
    its own, and vector envs copy ``info`` at every step (SB3's ``DummyVecEnv`` deep-copies it), which would
    otherwise copy the whole cell each time and hand back a frozen snapshot instead of a live view. Only a
    deep copy that copies the cell too (of the cell, or of the env holding it) gives the copy's view to the
    copied cell, as :meth:`Cell.clone` and pickling do.
    """

    __slots__ = ("_c",)

    def __init__(self, cell: Cell) -> None:
        self._c = cell

    def __copy__(self) -> CellView:
        return self

    def __deepcopy__(self, memo: dict[int, object]) -> CellView:
        cell = memo.get(id(self._c))  # set when this deep copy copies the cell as well
        return self if cell is None else CellView(cell)

    @property
    def scenario(self) -> Scenario:
        return self._c.scenario

    @property
    def time(self) -> int:
        return self._c.time

    @property
    def requesting_agv(self) -> int | None:
        return self._c.requesting

    @property
    def locations(self) -> tuple[str, ...]:
        return self._c.scenario.locations

    def travel(self, a: int, b: int) -> int:
        return self._c.travel[a][b]

    def action_mask(self) -> list[int]:
        return list(self._c.mask)

    def _product(self, p: Product | None) -> ProductView | None:
        if p is None:
            return None
        sc = self._c.scenario
        prod = sc.products[p.type]
        nxt = p.done
        if nxt < len(prod.ops):
            return ProductView(p.uid, prod.name, p.type, nxt, prod.ops[nxt].machines, p.ready)
        return ProductView(p.uid, prod.name, p.type, None, (), p.ready)

    @property
    def machines(self) -> tuple[MachineView, ...]:
        c = self._c
        out = []
        for spec, m in zip(c.scenario.machines, c.machines, strict=True):
            out.append(
                MachineView(
                    spec.name,
                    tuple(self._product(p) for p in m.ib),
                    self._product(m.slot),
                    m.finish if m.finish >= 0 else None,
                    m.blocked,
                    tuple(self._product(p) for p in m.ob),
                    m.ib_claims,
                    len(m.ob_claimants),
                    m.n_buf,
                    m.n_dl,
                    m.up,
                    m.suspended if m.suspended >= 0 else None,
                )
            )
        return tuple(out)

    @property
    def agvs(self) -> tuple[AgvView, ...]:
        c = self._c
        names = c.scenario.locations
        out = []
        for a in c.agvs:
            moving = a.state == MOVING
            out.append(
                AgvView(
                    names[a.loc],
                    names[a.prev],
                    moving,
                    a.state == PARKED,
                    self._product(a.load),
                    names[a.loc] if a.state in (MOVING, PARKED, HANDLING) else None,
                )
            )
        return tuple(out)

    @property
    def source(self) -> tuple[WpcView, ...]:
        """The WPCs at the source, oldest return first (claimed ones included)."""
        c = self._c
        sc = c.scenario
        seq = sc.release_sequence
        first = c.release_idx - c.source_claims  # releases so far, less those claimed (the first WPCs)
        return tuple(WpcView(t, sc.products[seq[(first + i) % len(seq)]].name) for i, t in enumerate(c.source_times))

    @property
    def source_claims(self) -> int:
        return self._c.source_claims

    @property
    def finished(self) -> int:
        return self._c.finished

    def ready(self, k: int) -> bool:
        """:meth:`Cell.ready`."""
        return self._c.ready(k)

    def load(self, k: int) -> int:
        """:meth:`Cell.load`."""
        return self._c.load(k)

    def remaining(self, k: int) -> int | None:
        """:meth:`Cell.remaining`."""
        return self._c.remaining(k)

    def next_release(self) -> int:
        """:meth:`Cell.next_release`."""
        return self._c.next_release()

    def release_position(self) -> int:
        """:meth:`Cell.release_position`."""
        return self._c.release_position()

    def claimed_type(self, a: int) -> int | None:
        """:meth:`Cell.claimed_type`."""
        return self._c.claimed_type(a)

    def agv_remaining(self, a: int) -> int | None:
        """:meth:`Cell.agv_remaining`."""
        return self._c.agv_remaining(a)


# ----------------------------------------------------------------------------------
# The cell
# ----------------------------------------------------------------------------------


class Cell:
    """The simulator. ``reset()``, then ``step(action)`` for the AGV in ``requesting``.

    Attributes read by the environment (treat them as read-only): ``time``,
    ``requesting`` (AGV index, ``None`` after a deadlock), ``mask`` (valid-action
    list of 0/1 for the requesting AGV), ``finished`` (products dropped at the
    sink), ``deadlock``.
    """

    def __init__(self, scenario: Scenario, rng: np.random.Generator | None = None) -> None:
        self.scenario = scenario
        self.n_machines = scenario.n_machines
        self.n_agv = scenario.n_agv
        self.n_loc = scenario.n_locations
        self.sink = scenario.sink
        self.travel = scenario.travel
        self.load_time = scenario.load_time
        self.unload_time = scenario.unload_time
        self.release_seq = scenario.release_sequence
        self.rng = rng if rng is not None else np.random.default_rng(0)
        # drop targets of (product type, next op): tuple of machine indices, or None for the sink
        self._targets: list[list[tuple[int, ...] | None]] = []
        self._op_time: list[list[int]] = []
        for prod in scenario.products:
            self._targets.append([op.machines for op in prod.ops] + [None])
            self._op_time.append([op.time for op in prod.ops])
        # the location encoding as tables (hot path), built from the scenario's answers
        self._ib_loc = [scenario.ib(k) for k in range(self.n_machines)]
        self._ob_loc = [scenario.ob(k) for k in range(self.n_machines)]
        self._loc_machine = [scenario.machine_of(a) for a in range(self.n_loc)]
        self._loc_is_ib = [scenario.is_ib(a) for a in range(self.n_loc)]
        dyn = scenario.dynamics
        self._noise_cv = dyn.processing_cv if dyn is not None else 0.0
        self._breakdowns = dyn.breakdowns if dyn is not None else None
        self.view = CellView(self)
        self.clear_observers()
        self.reset()

    # -- set-up ----------------------------------------------------------------
    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Back to the empty cell at t = 0 and on to the first request."""
        if rng is not None:
            self.rng = rng
        sc = self.scenario
        self.time = 0
        self.finished = 0
        self.deadlock = False
        self.events = EventQueue()
        self.machines = [_Machine(m.n_buf, m.n_dl) for m in sc.machines]
        self.agvs = [_Agv(sc.agv_start) for _ in range(sc.n_agv)]
        self.want = [True] * sc.n_agv  # AGVs that wait for a decision
        self.source_free = sc.n_wpc
        self.source_times: deque[int] = deque([0] * sc.n_wpc)
        self.source_claims = 0
        self.release_idx = 0  # index of the next release claim
        self.next_uid = 0
        self.requesting: int | None = None
        self.mask: list[int] = [0] * self.n_loc
        self._round = 0
        if self._breakdowns is not None:
            self._schedule_failures()
        self._next_request()

    # -- observers -------------------------------------------------------------
    def add_observer(self, observer: CellObserver) -> None:
        """Have ``observer`` told what happens from now on (it stays attached across :meth:`reset`).

        A cell without observers pays nothing for the hook: while some observer wants more than the sink
        drops, the cell runs as its observed subclass, which tells them around the plain cell's steps."""
        self._observers = (*self._observers, observer)
        self._bind_observers()

    def remove_observer(self, observer: CellObserver) -> None:
        """Stop telling ``observer``."""
        self._observers = tuple(o for o in self._observers if o is not observer)
        self._bind_observers()

    def clear_observers(self) -> None:
        """Detach every observer."""
        self._observers: tuple[CellObserver, ...] = ()
        self._bind_observers()

    def _bind_observers(self) -> None:
        """Per callback, the bound methods of the observers that define it (tested at each happening)."""

        def bound(name: str) -> tuple:
            base = getattr(CellObserver, name)
            return tuple(getattr(o, name) for o in self._observers if getattr(type(o), name, base) is not base)

        self._on_departed = bound("departed")
        self._on_arrived = bound("arrived")
        self._on_parked = bound("parked")
        self._on_picked = bound("picked")
        self._on_sink = bound("reached_sink")
        self._on_op = bound("op_started")
        self._on_blocked = bound("blocked")
        self._on_unblocked = bound("unblocked")
        self._on_handled = bound("handled")
        watched = (
            self._on_departed,
            self._on_arrived,
            self._on_parked,
            self._on_picked,
            self._on_op,
            self._on_blocked,
            self._on_unblocked,
            self._on_handled,
        )
        if any(watched) and type(self) is Cell:
            self.__class__ = _ObservedCell
        elif not any(watched) and type(self) is _ObservedCell:
            self.__class__ = Cell
        elif any(watched) and type(self) is not _ObservedCell:
            raise TypeError(f"observers of more than the sink drops need a plain Cell, not a {type(self).__name__}")

    # -- questions about the present state ---------------------------------------
    def ready(self, k: int) -> bool:
        """Does machine ``k``'s OB hold a product no AGV has claimed (a pickup there takes it at once)?

        Claims beyond the OB's products are on the product in the slot."""
        m = self.machines[k]
        return len(m.ob) > len(m.ob_claimants)

    def load(self, k: int) -> int:
        """Products at machine ``k`` (IB + slot + OB) plus the IB places promised to AGVs on their way."""
        m = self.machines[k]
        return m.count + m.ib_claims

    def remaining(self, k: int) -> int | None:
        """Seconds of work left on machine ``k``'s operation: until its finish while it runs, what is left
        while a breakdown suspends it; None when no operation is in progress (idle, finished or blocked)."""
        m = self.machines[k]
        if m.finish >= 0:
            return m.finish - self.time
        return m.suspended if m.suspended >= 0 else None

    def next_release(self) -> int:
        """Index of the product type the next pickup at the source gets (docs/spec.md section 2: the
        release sequence in order, no skipping)."""
        seq = self.release_seq
        return seq[self.release_idx % len(seq)]

    def release_position(self) -> int:
        """Where in the release sequence the next pickup at the source is (``0 .. len - 1``): the types of all
        later releases, which :meth:`next_release` alone does not tell when a type repeats in the sequence."""
        return self.release_idx % len(self.release_seq)

    def claimed_type(self, a: int) -> int | None:
        """Index of the product type AGV ``a`` claimed at the source, while that claim is open (the AGV empty,
        bound for or at the source): a claim takes the next release's type when it is made, and AGVs need not
        reach the source in the order they claimed. None otherwise."""
        agv = self.agvs[a]
        return agv.claim_type if agv.load is None and agv.loc == 0 and agv.claim_type >= 0 else None

    def agv_remaining(self, a: int) -> int | None:
        """Seconds until AGV ``a``'s pending event: its arrival (for a drop, once unloaded) or the end of its
        loading; None when it has none (it waits for a decision or a valid action, or is parked at an OB)."""
        for t, pr, key, _, _ in self.events.heap:
            if pr == _AGV and key == a:
                return t - self.time
        return None

    # -- validity --------------------------------------------------------------
    def _drop_ok(self, ptype: int, nxt: int) -> bool:
        targets = self._targets[ptype][nxt]
        if targets is None:
            return True
        for k in targets:
            m = self.machines[k]
            c = m.ib_claims
            if len(m.ib) + c < m.n_buf and m.count + c < m.n_dl:
                return True
        return False

    def mask_for(self, a: int) -> list[int]:
        """Valid-action list (0/1 per location) for AGV ``a`` in the present state."""
        mask = [0] * self.n_loc
        p = self.agvs[a].load
        machines = self.machines
        if p is None:
            if self.source_free - self.source_claims >= 1:
                seq = self.release_seq  # next_release(), inline on the hot path
                if self._drop_ok(seq[self.release_idx % len(seq)], 0):
                    mask[0] = 1
            ob_loc = self._ob_loc
            for k, m in enumerate(machines):
                c = len(m.ob_claimants)
                n_ob = len(m.ob)
                if c < n_ob:
                    q = m.ob[c]
                elif c == n_ob and m.slot is not None:
                    q = m.slot
                else:
                    continue
                if self._drop_ok(q.type, q.done):
                    mask[ob_loc[k]] = 1
        else:
            targets = self._targets[p.type][p.done]
            if targets is None:
                mask[self.sink] = 1
            else:
                ib_loc = self._ib_loc
                for k in targets:
                    m = machines[k]
                    c = m.ib_claims
                    if len(m.ib) + c < m.n_buf and m.count + c < m.n_dl:
                        mask[ib_loc[k]] = 1
        return mask

    # -- the decision ----------------------------------------------------------
    def step(self, action: int) -> tuple[int, int]:
        """Apply ``action`` for the requesting AGV and run to the next request.

        Returns ``(elapsed, dropped)``: simulated seconds until the next request and
        products dropped at the sink meanwhile. Raises :class:`InvalidActionError`
        (and changes nothing) when the action is not valid.
        """
        a = self.requesting
        if a is None:
            raise InvalidActionError("the cell is deadlocked: no AGV is asking")
        if not (0 <= action < self.n_loc) or not self.mask[action]:
            raise InvalidActionError(f"action {action} is not valid for AGV {a} (mask {self.mask})")
        return self.advance(action)

    def advance(self, action: int) -> tuple[int, int]:
        """:meth:`step` without the validity check, for a caller that has just read ``mask``."""
        t0, f0 = self.time, self.finished
        self._depart(self.requesting, action)
        self._next_request()
        return self.time - t0, self.finished - f0

    def _depart(self, a: int, dest: int) -> None:
        agv = self.agvs[a]
        t = self.time
        if dest == 0:
            self.source_claims += 1
            seq = self.release_seq  # next_release(), inline on the hot path
            agv.claim_type = seq[self.release_idx % len(seq)]
            self.release_idx += 1
            arrive = t + self.travel[agv.loc][0]
        elif dest == self.sink:
            arrive = t + self.travel[agv.loc][dest] + self.unload_time
        elif self._loc_is_ib[dest]:
            self.machines[self._loc_machine[dest]].ib_claims += 1
            arrive = t + self.travel[agv.loc][dest] + self.unload_time
        else:  # Mk.OB
            self.machines[self._loc_machine[dest]].ob_claimants.append(a)
            arrive = t + self.travel[agv.loc][dest]
        self.want[a] = False
        agv.prev = agv.loc
        agv.loc = dest
        agv.state = MOVING
        agv.since = t
        self.events.push(arrive, _AGV, a, _ARRIVE)

    # -- the run between requests ----------------------------------------------
    def _next_request(self) -> None:
        want = self.want
        n = self.n_agv
        heap = self.events.heap  # popped inline: this loop is the simulator's hot path
        while True:
            r = self._round
            while r < n:
                a = r
                r += 1
                if want[a]:
                    mask = self.mask_for(a)
                    if 1 in mask:
                        self._round = r
                        self.requesting = a
                        self.mask = mask
                        return
            if not heap or (self._breakdowns is not None and not self._progress_pending()):
                self._round = r
                self.deadlock = True
                self.requesting = None
                self.mask = [0] * self.n_loc
                return
            t = heap[0][0]
            self.time = t
            while heap and heap[0][0] == t:
                _, pr, key, _, kind = heappop(heap)
                if pr == _AGV:
                    self._agv_event(key, kind)
                elif kind == _FINISH:
                    self._finish(key)
                elif kind == _FAIL:
                    self._fail(key)
                else:
                    self._repair(key)
            self._round = 0

    def _start(self, k: int, m: _Machine) -> None:
        """Start the head of IB if the slot is free (zero time)."""
        if m.slot is None and m.ib and m.up:
            p = m.ib.popleft()
            m.slot = p
            dur = self._op_time[p.type][p.done]
            if self._noise_cv > 0:
                dur = self._noisy(dur)
            p.done += 1
            m.finish = self.time + dur
            self.events.push(m.finish, _MACHINE, k, _FINISH)

    def _finish(self, k: int) -> None:
        m = self.machines[k]
        if m.finish != self.time:
            return  # stale: the operation was suspended by a breakdown
        m.finish = -1
        if len(m.ob) < m.n_buf:
            p = m.slot
            p.ready = self.time
            m.ob.append(p)
            m.slot = None
            self._start(k, m)
            self._serve(k, m)
        else:
            m.blocked = True

    def _serve(self, k: int, m: _Machine) -> None:
        """Hand OB products to the AGVs parked there for them, in claim order."""
        agvs = self.agvs
        while m.ob and m.ob_claimants and agvs[m.ob_claimants[0]].state == PARKED:
            a = m.ob_claimants.popleft()
            agv = agvs[a]
            agv.load = m.ob.popleft()
            m.count -= 1
            if m.blocked:
                p = m.slot
                p.ready = self.time
                m.ob.append(p)
                m.slot = None
                m.blocked = False
                self._start(k, m)
            self._picked(a, agv)

    def _picked(self, a: int, agv: _Agv) -> None:
        agv.since = self.time
        if self.load_time:
            agv.state = HANDLING
            self.events.push(self.time + self.load_time, _AGV, a, _READY)
        else:
            agv.state = IDLE
            self.want[a] = True

    def _agv_event(self, a: int, kind: int) -> None:
        agv = self.agvs[a]
        t = self.time
        if kind == _READY:
            agv.state = IDLE
            self.want[a] = True
            return
        dest = agv.loc
        agv.since = t
        if dest == 0:
            self.source_free -= 1
            self.source_claims -= 1
            self.source_times.popleft()
            agv.load = Product(self.next_uid, agv.claim_type, t)
            self.next_uid += 1
            self._picked(a, agv)
        elif dest == self.sink:
            agv.load = None
            self.finished += 1
            self.source_free += 1
            self.source_times.append(t)
            agv.state = IDLE
            self.want[a] = True
            if self._on_sink:
                for f in self._on_sink:
                    f(t, a)
        elif self._loc_is_ib[dest]:
            k = self._loc_machine[dest]
            m = self.machines[k]
            m.ib_claims -= 1
            m.ib.append(agv.load)
            m.count += 1
            agv.load = None
            self._start(k, m)
            agv.state = IDLE
            self.want[a] = True
        else:
            k = self._loc_machine[dest]
            agv.state = PARKED
            self._serve(k, self.machines[k])

    # -- stochastic dynamics (scenario [dynamics]) ---------------------------------
    def _progress_pending(self) -> bool:
        """Can a pending event still change what an AGV may do? Failures never can, and a
        repair only when the machine has a suspended operation or an IB product to start."""
        for _, pr, k, _, kind in self.events.heap:
            if pr == _AGV or kind == _FINISH:
                return True
            if kind == _REPAIR:
                m = self.machines[k]
                if m.suspended >= 0 or (m.slot is None and m.ib):
                    return True
        return False

    def _noisy(self, dur: int) -> int:
        cv = self._noise_cv
        sigma2 = np.log1p(cv * cv)
        x = self.rng.lognormal(-0.5 * sigma2, np.sqrt(sigma2))
        return max(0, int(round(dur * x)))

    def _draw(self, mean: float) -> int:
        if self._breakdowns.distribution == "fixed":
            return max(1, int(round(mean)))
        return max(1, int(round(self.rng.exponential(mean))))

    def _schedule_failures(self) -> None:
        bd = self._breakdowns
        for k in bd.machines or range(self.n_machines):
            self.events.push(self.time + self._draw(bd.mtbf), _MACHINE, k, _FAIL)

    def _fail(self, k: int) -> None:
        """A breakdown: the running operation is suspended until the repair."""
        m = self.machines[k]
        if m.finish == self.time:
            self._finish(k)  # an operation ending this very second completes before the failure
        m.up = False
        if m.finish >= 0:
            m.suspended = m.finish - self.time
            m.finish = -1  # the pending finish event is now stale
        self.events.push(self.time + self._draw(self._breakdowns.mttr), _MACHINE, k, _REPAIR)

    def _repair(self, k: int) -> None:
        m = self.machines[k]
        m.up = True
        if m.suspended >= 0:
            m.finish = self.time + m.suspended
            m.suspended = -1
            self.events.push(m.finish, _MACHINE, k, _FINISH)
        else:
            self._start(k, m)
        self.events.push(self.time + self._draw(self._breakdowns.mtbf), _MACHINE, k, _FAIL)

    # -- copies and keys (exact methods, property tests) ---------------------------
    def clone(self) -> Cell:
        """An independent copy of the present state, without observers (on stochastic cells the RNG is
        copied too)."""
        c = Cell.__new__(Cell)
        c.__dict__.update(self.__dict__)
        c.clear_observers()
        pmap: dict[int, Product] = {}

        def cp(p: Product | None) -> Product | None:
            if p is None:
                return None
            q = pmap.get(p.uid)
            if q is None:
                q = pmap[p.uid] = p.copy()
            return q

        c.machines = []
        for m in self.machines:
            n = _Machine.__new__(_Machine)
            for s in _Machine.__slots__:
                setattr(n, s, getattr(m, s))
            n.ib = deque(cp(p) for p in m.ib)
            n.slot = cp(m.slot)
            n.ob = deque(cp(p) for p in m.ob)
            n.ob_claimants = deque(m.ob_claimants)
            c.machines.append(n)
        c.agvs = []
        for a in self.agvs:
            n = _Agv.__new__(_Agv)
            for s in _Agv.__slots__:
                setattr(n, s, getattr(a, s))
            n.load = cp(a.load)
            c.agvs.append(n)
        c.want = list(self.want)
        c.source_times = deque(self.source_times)
        c.events = self.events.copy()
        c.mask = list(self.mask)
        # a deterministic cell never draws, so the copy may share the generator (fresh ones are costly)
        c.rng = self.rng if self.scenario.deterministic else copy.deepcopy(self.rng)
        c.view = CellView(c)
        return c

    def state_key(self) -> tuple:
        """A hashable key of the decision state, relative to the present time.

        Two states with equal keys behave identically from now on (deterministic
        scenarios): products are described by (type, operations started), times by
        what remains. Used by the exact certificate and by cycle detection.
        """
        t = self.time

        def pk(p: Product | None):
            return None if p is None else (p.type, p.done)

        ms = tuple(
            (
                tuple(pk(p) for p in m.ib),
                pk(m.slot),
                m.finish - t if m.finish >= 0 else -1,
                m.blocked,
                tuple(pk(p) for p in m.ob),
                m.ib_claims,
                tuple(m.ob_claimants),
                m.up,
            )
            for m in self.machines
        )
        ags = tuple((a.loc, a.state, pk(a.load), a.claim_type) for a in self.agvs)
        ev = tuple((et - t, pr, k, x) for et, pr, k, x in self.events.items() if not (pr == _MACHINE and x == _FINISH))
        return (
            ms,
            ags,
            ev,
            tuple(self.want),
            self._round,
            self.requesting,
            self.source_free,
            self.source_claims,
            self.release_idx % len(self.release_seq),
        )


class _ObservedCell(Cell):
    """A :class:`Cell` with observers of more than the sink drops (:meth:`Cell.add_observer` switches a cell
    to it and back): it tells them what happens around the plain cell's steps."""

    def _depart(self, a: int, dest: int) -> None:
        super()._depart(a, dest)
        agv = self.agvs[a]
        for f in self._on_departed:
            f(self.time, a, agv.prev, dest, agv.load is not None)

    def _agv_event(self, a: int, kind: int) -> None:
        if kind == _ARRIVE:
            for f in self._on_arrived:
                f(self.time, a)
        super()._agv_event(a, kind)
        if kind == _ARRIVE and self.agvs[a].state == PARKED:
            for f in self._on_parked:
                f(self.time, a)
        for f in self._on_handled:
            f(self.time)

    def _picked(self, a: int, agv: _Agv) -> None:
        super()._picked(a, agv)
        for f in self._on_picked:
            f(self.time, a)

    def _start(self, k: int, m: _Machine) -> None:
        idle = m.slot is None
        super()._start(k, m)
        if idle and m.slot is not None:
            for f in self._on_op:
                f(self.time, k, m.finish)

    def _finish(self, k: int) -> None:
        m = self.machines[k]
        was = m.blocked
        super()._finish(k)
        if m.blocked and not was:
            for f in self._on_blocked:
                f(self.time, k)
        for f in self._on_handled:
            f(self.time)

    def _serve(self, k: int, m: _Machine) -> None:
        was = m.blocked
        super()._serve(k, m)
        if was and not m.blocked:
            for f in self._on_unblocked:
                f(self.time, k)
        for f in self._on_handled:
            f(self.time)
