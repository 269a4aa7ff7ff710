"""An independent reference implementation of docs/spec.md sections 1-3, for differential tests.

Written from docs/spec.md alone (only the public API of :mod:`mpcbench.sim` was read), so
that a comparison with :class:`mpcbench.sim.Cell` catches misreadings on either side.
It is deliberately plain and slow: a loop over event instants, driven by a Python
generator that stops at every action request.

Reading of docs/spec.md that this file follows:

* At an instant ``t`` the cell first settles: machine completions and the zero-time
  transfers they cause (slot -> OB, IB head -> slot), AGVs parked at an OB taking
  their product when it reaches the head of OB, then AGV arrivals by AGV index, each
  arrival followed by all of its zero-time consequences.
* Then one request round by AGV index: every AGV that waits for a decision (just
  arrived, or waiting without asking) is checked; if it has a valid action it is
  asked and its answer (claims, departure) is applied before the next AGV's mask.
  A zero-travel answer (only possible from ``agv_start``) arrives at the same
  instant, so the instant is settled and a new round is run.
* Claims: ``source`` claims a WPC and the next entry of the release sequence (so the
  product type is fixed at the decision); ``Mk.OB`` claims the first unclaimed
  product (OB order, then the slot); ``Mk.IB`` claims an IB place and one unit of
  ``n_dl``. An AGV at an OB takes its own product once that product is the head of
  the OB (the OB is FIFO); until then it is parked there.
* A waiting AGV is re-checked only at instants where an event happens. When no event
  is pending and no AGV can be asked, the cell is deadlocked: time stays at the last
  event, the mask is all zero and nobody is requesting.

Handling times (``load_time``, ``unload_time``) and stochastic dynamics are not
modelled; the reference refuses such scenarios.
"""

from __future__ import annotations

from collections import deque

from mpcbench.scenario import Scenario

WANT, MOVING, PARKED = "want", "moving", "parked"


class RefInvalidAction(ValueError):
    pass


class _P:
    """A product on its WPC. ``done`` = operations completed (incremented at completion)."""

    __slots__ = ("pid", "ptype", "done")

    def __init__(self, pid: int, ptype: int) -> None:
        self.pid, self.ptype, self.done = pid, ptype, 0


class _M:
    __slots__ = ("ib", "slot", "slot_end", "ob", "ib_claims", "ob_claimed", "n_buf", "n_dl")

    def __init__(self, n_buf: int, n_dl: int) -> None:
        self.ib: deque[_P] = deque()
        self.slot: _P | None = None
        self.slot_end: int | None = None  # end of the running operation; None when finished (blocked)
        self.ob: deque[_P] = deque()
        self.ib_claims = 0
        self.ob_claimed: set[int] = set()  # pids claimed for pickup (in OB or in the slot)
        self.n_buf, self.n_dl = n_buf, n_dl

    def count(self) -> int:
        return len(self.ib) + (self.slot is not None) + len(self.ob)


class _A:
    __slots__ = ("loc", "load", "state", "arrive", "claim")

    def __init__(self, loc: int) -> None:
        self.loc = loc  # where it stands, or its destination while moving
        self.load: _P | None = None
        self.state = WANT
        self.arrive = 0
        self.claim = None  # ("source", ptype) | ("ob", pid) | ("ib",) | ("sink",)


class RefCell:
    """Reference simulator: ``reset()``, ``requesting``, ``mask``, ``step(a)``, ``deadlock``, ``observation()``."""

    def __init__(self, scenario: Scenario) -> None:
        if scenario.load_time or scenario.unload_time or not scenario.deterministic:
            raise ValueError("the reference models neither handling times nor dynamics")
        self.sc = scenario
        self.nm = scenario.n_machines
        self.nl = 2 * self.nm + 2
        self.sink = self.nl - 1
        self.reset()

    # -- locations ---------------------------------------------------------------
    def ib_loc(self, k: int) -> int:
        return 1 + 2 * k

    def ob_loc(self, k: int) -> int:
        return 2 + 2 * k

    def loc_machine(self, loc: int) -> tuple[int, str] | None:
        if loc == 0 or loc == self.sink:
            return None
        k, r = divmod(loc - 1, 2)
        return k, ("IB" if r == 0 else "OB")

    # -- public API --------------------------------------------------------------
    def reset(self) -> None:
        sc = self.sc
        self.time = 0
        self.finished = 0
        self.deadlock = False
        self.ss = sc.n_wpc
        self.src_claims = 0
        self.rel = 0  # release entries claimed so far
        self.next_pid = 0
        self.m = [_M(mm.n_buf, mm.n_dl) for mm in sc.machines]
        self.a = [_A(sc.agv_start) for _ in range(sc.n_agv)]
        self.requesting: int | None = None
        self.mask = [0] * self.nl
        self._dropped = 0
        self._gen = self._run()
        next(self._gen)

    def step(self, action: int) -> tuple[int, int]:
        if self.requesting is None:
            raise RefInvalidAction("no request (deadlock)")
        if not (0 <= action < self.nl) or not self.mask[action]:
            raise RefInvalidAction(f"invalid action {action}")
        t0 = self.time
        self._dropped = 0
        self._gen.send(action)
        return self.time - t0, self._dropped

    def observation(self) -> list[int]:
        """docs/spec.md section 3: ss, (ib, p, ob) per machine, (vo, vp one-hot) per AGV, mask, [requesting one-hot]."""
        obs = [self.ss]
        for m in self.m:
            obs += [len(m.ib), int(m.slot is not None), len(m.ob)]
        for a in self.a:
            vp = [0] * self.nl
            vp[a.loc] = 1
            obs += [int(a.load is not None), *vp]
        obs += list(self.mask)
        if len(self.a) > 1:
            req = [0] * len(self.a)
            if self.requesting is not None:
                req[self.requesting] = 1
            obs += req
        return obs

    def counts(self) -> dict[str, int]:
        """WPC bookkeeping for property checks."""
        at_m = sum(m.count() for m in self.m)
        on_agv = sum(a.load is not None for a in self.a)
        return {"source": self.ss, "machines": at_m, "agvs": on_agv}

    # -- validity ----------------------------------------------------------------
    def _n_ops(self, ptype: int) -> int:
        return len(self.sc.products[ptype].ops)

    def _drop_ok(self, ptype: int, op: int, k: int) -> bool:
        """Would a drop of a product of ``ptype`` needing operation ``op`` at machine k be valid now?"""
        if op >= self._n_ops(ptype):
            return False
        if k not in self.sc.products[ptype].ops[op].machines:
            return False
        m = self.m[k]
        if len(m.ib) + m.ib_claims >= m.n_buf:
            return False
        return m.count() + m.ib_claims < m.n_dl

    def _next_ok(self, ptype: int, op: int) -> bool:
        """Is the drop this product needs next valid somewhere now (sink when no operation is left)?"""
        if op >= self._n_ops(ptype):
            return True
        return any(self._drop_ok(ptype, op, k) for k in range(self.nm))

    def _ob_candidate(self, k: int) -> tuple[_P, int] | None:
        """First unclaimed product of machine k (OB order, then the slot) and the index of its next op."""
        m = self.m[k]
        for p in m.ob:
            if p.pid not in m.ob_claimed:
                return p, p.done
        if m.slot is not None and m.slot.pid not in m.ob_claimed:
            p = m.slot
            return p, (p.done + 1 if m.slot_end is not None else p.done)
        return None

    def _mask_for(self, i: int) -> list[int]:
        a = self.a[i]
        mask = [0] * self.nl
        if a.load is None:
            if self.ss - self.src_claims >= 1:
                seq = self.sc.release_sequence
                ptype = seq[self.rel % len(seq)]
                mask[0] = int(self._next_ok(ptype, 0))
            for k in range(self.nm):
                c = self._ob_candidate(k)
                if c is not None and self._next_ok(c[0].ptype, c[1]):
                    mask[self.ob_loc(k)] = 1
        else:
            p = a.load
            for k in range(self.nm):
                mask[self.ib_loc(k)] = int(self._drop_ok(p.ptype, p.done, k))
            mask[self.sink] = int(p.done >= self._n_ops(p.ptype))
        return mask

    # -- dynamics ----------------------------------------------------------------
    def _apply(self, i: int, action: int) -> None:
        a = self.a[i]
        if action == 0:
            seq = self.sc.release_sequence
            a.claim = ("source", seq[self.rel % len(seq)])
            self.rel += 1
            self.src_claims += 1
        elif action == self.sink:
            a.claim = ("sink",)
        else:
            k, kind = self.loc_machine(action)
            m = self.m[k]
            if kind == "IB":
                m.ib_claims += 1
                a.claim = ("ib",)
            else:
                p, _ = self._ob_candidate(k)
                m.ob_claimed.add(p.pid)
                a.claim = ("ob", p.pid)
        a.arrive = self.time + self.sc.travel[a.loc][action]
        a.loc = action
        a.state = MOVING

    def _settle_machines(self) -> bool:
        """Machine completions and zero-time transfers at the present instant, until nothing moves."""
        t = self.time
        changed_any = False
        changed = True
        while changed:
            changed = False
            for m in self.m:
                if m.slot is not None and m.slot_end is not None and m.slot_end <= t:
                    m.slot.done += 1
                    m.slot_end = None
                    changed = True
                if m.slot is not None and m.slot_end is None and len(m.ob) < m.n_buf:
                    m.ob.append(m.slot)
                    m.slot = None
                    changed = True
                if m.slot is None and m.ib:
                    p = m.ib.popleft()
                    m.slot = p
                    m.slot_end = t + self.sc.products[p.ptype].ops[p.done].time
                    changed = True
            changed_any |= changed
        return changed_any

    def _try_pickup(self, i: int) -> bool:
        a = self.a[i]
        k, _ = self.loc_machine(a.loc)
        m = self.m[k]
        pid = a.claim[1]
        if m.ob and m.ob[0].pid == pid:
            a.load = m.ob.popleft()
            m.ob_claimed.discard(pid)
            a.claim = None
            a.state = WANT
            return True
        a.state = PARKED
        return False

    def _settle(self) -> None:
        """Everything that happens at the present instant before the requests."""
        while True:
            self._settle_machines()
            if not any(a.state == PARKED and self._try_pickup(i) for i, a in enumerate(self.a)):
                break

    def _arrive(self, i: int) -> None:
        a = self.a[i]
        kind = a.claim[0]
        if kind == "source":
            self.ss -= 1
            self.src_claims -= 1
            a.load = _P(self.next_pid, a.claim[1])
            self.next_pid += 1
            a.claim = None
            a.state = WANT
        elif kind == "sink":
            a.load = None
            a.claim = None
            self.finished += 1
            self._dropped += 1
            self.ss += 1  # the WPC is back at the source at once
            a.state = WANT
        elif kind == "ib":
            k, _ = self.loc_machine(a.loc)
            m = self.m[k]
            m.ib_claims -= 1
            m.ib.append(a.load)
            a.load = None
            a.claim = None
            a.state = WANT
        else:
            self._try_pickup(i)

    def _run(self):
        while True:
            self._settle()
            for i, a in enumerate(self.a):
                if a.state == MOVING and a.arrive == self.time:
                    self._arrive(i)
                    self._settle()
            asked = False
            for i, a in enumerate(self.a):
                if a.state != WANT:
                    continue
                mask = self._mask_for(i)
                if any(mask):
                    self.requesting, self.mask = i, mask
                    action = yield
                    self.requesting, self.mask = None, [0] * self.nl
                    self._apply(i, action)
                    asked = True
            if asked and any(a.state == MOVING and a.arrive == self.time for a in self.a):
                continue  # a zero-travel answer: settle this instant again
            times = [a.arrive for a in self.a if a.state == MOVING]
            times += [m.slot_end for m in self.m if m.slot is not None and m.slot_end is not None]
            if not times:
                self.deadlock = True
                self.requesting, self.mask = None, [0] * self.nl
                while True:
                    yield
            self.time = min(times)


# ----------------------------------------------------------------------------------
# Random cells for the differential and property tests
# ----------------------------------------------------------------------------------


def random_scenario_dict(rng, zero_times: bool = False) -> dict:
    """A random valid scenario document (the TOML structure of docs/spec.md section 6) from a ``random.Random``.

    2-4 machines (per-machine ``n_buf`` 1-3 and sometimes an ``n_dl`` cap), 1-3 AGVs,
    1-8 WPCs, 1-3 product types of 1-5 operations on random machines (so routes are
    often re-entrant), some with an alternative machine, a release sequence, travel
    from a random matrix or a layout with a speed. Small times, so that events often
    fall on the same instant.
    """
    nm = rng.randint(2, 4)
    names = [f"M{k + 1}" for k in range(nm)]
    machines = []
    for nmn in names:
        n_buf = rng.randint(1, 3)
        m = {"name": nmn, "n_buf": n_buf}
        if rng.random() < 0.5:
            m["n_dl"] = rng.randint(1, 2 * n_buf + 1)
        machines.append(m)
    locations = ["source"] + [f"{n}.{b}" for n in names for b in ("IB", "OB")] + ["sink"]
    products = []
    for j in range(rng.randint(1, 3)):
        ops = []
        for _ in range(rng.randint(1, 5)):
            t = rng.randint(0 if zero_times else 1, 12)
            if rng.random() < 0.25:
                mach = rng.sample(names, 2)
            else:
                mach = rng.choice(names)
            ops.append({"machine": mach, "time": t})
        products.append({"name": f"P{j + 1}", "ops": ops})
    doc = {
        "name": "random",
        "cell": {
            "n_wpc": rng.randint(1, 8),
            "n_agv": rng.randint(1, 3),
            "agv_start": rng.choice(locations),
            "machines": machines,
        },
        "products": products,
    }
    if len(products) > 1 or rng.random() < 0.3:
        doc["release_sequence"] = [rng.choice(products)["name"] for _ in range(rng.randint(1, 4))]
        if len(products) > 1 and len(set(doc["release_sequence"])) == 1:
            doc["release_sequence"].append(products[-1]["name"] if doc["release_sequence"][0] != "P1" else "P2")
    if rng.random() < 0.3:
        pts = rng.sample([(x, y) for x in range(6) for y in range(4)], len(locations))
        doc["transport"] = {"layout": {loc: list(p) for loc, p in zip(locations, pts, strict=True)}, "speed": 0.5}
    else:
        n = len(locations)
        doc["transport"] = {"times": [[0 if i == j else rng.randint(1, 8) for j in range(n)] for i in range(n)]}
    return doc
