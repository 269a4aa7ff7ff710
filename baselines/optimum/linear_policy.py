"""Linear dispatching policies: the policy space of the windowed search (:mod:`mpcbench.baselines.optimum.windowed`).

A :class:`LinearPolicy` scores each valid action by a state-only (clock-free) ``w . f`` over features of the
action (pickups: :data:`PICK_FEATURES`; drops: :data:`DROP_FEATURES`) plus a per-location bias, and takes the
valid action with the largest score (ties in location order). :func:`rule_weights` gives the weight vectors with
which it plays each classical rule of :data:`RULE_ORDER` exactly (lexicographic keys as widely spaced weights).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from mpcbench.baselines import rules as R

from mpcbench.scenario import Scenario
from mpcbench.sim import CellView

__all__ = ["DROP_FEATURES", "PICK_FEATURES", "RULE_ORDER", "LinearPolicy", "rule_weights"]

_FAR = 1e6  # a wait with no known end (a machine down): far away

PICK_FEATURES = (
    "ready",  # the pickup's product is a request now
    "t_rel",  # request time - now (minus the age) when ready; the expected wait when not
    "ready_travel",  # ready * travel time from the AGV to the pickup
    "ready_queue",  # ready * unclaimed products waiting there
    "dry_feed",  # ready * it feeds the bottleneck * the bottleneck runs dry
    "unblock_b",  # it is the bottleneck's OB, blocked or full (and no dry feed is possible)
    "ready_source",  # ready * it is the source (a release)
    "ready_to_sink",  # ready * the product is done (it goes to the sink)
    "ready_next_load",  # ready * products at (and promised to) its least loaded next machine
    "ready_next_backlog",  # ready * seconds of work waiting at that machine (IB work + slot left)
    "ready_work_left",  # ready * processing seconds the product has left
    "ready_blocked",  # ready * the pickup's machine is blocked (taking the product restarts it)
    "ready_next_travel",  # ready * travel from the pickup to the product's next destination
    "ready_next_idle",  # ready * its next machine has nothing at all (it is starving)
    "wait_travel",  # not ready * travel time to the pickup
    "ready_ob_full",  # ready * the pickup's OB is full
)
DROP_FEATURES = (
    "load",  # products at the machine plus IB places promised (mpcbench.sim.Cell.load)
    "travel",  # travel time from the AGV to the IB
    "backlog",  # seconds of work waiting there (IB work + slot left)
    "static_load",  # the machine's processing load per released product (Scenario.machine_loads)
    "ob_fill",  # products in its OB
)
_NP, _ND = len(PICK_FEATURES), len(DROP_FEATURES)


def rule_weights(name: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(pick weights, drop weights) with which :class:`LinearPolicy` plays the classical rule ``name``
    exactly (lexicographic keys as widely spaced weights; ties in location order, as the rules break them)."""
    p = dict.fromkeys(PICK_FEATURES, 0.0)
    p["ready"], p["t_rel"] = 1e12, -1.0
    if name == "nearest":
        p["ready_travel"] = -1e6
    elif name == "longest-queue":
        p["ready_queue"] = 1e6
    elif name == "bottleneck-first":
        p["dry_feed"], p["unblock_b"] = 1e15, 1e14
    elif name != "fifo":
        raise ValueError(f"no weights for {name!r}")
    d = dict.fromkeys(DROP_FEATURES, 0.0)
    d["load"] = -1.0
    return tuple(p[f] for f in PICK_FEATURES), tuple(d[f] for f in DROP_FEATURES)


class LinearPolicy:
    """Valid action with the largest ``w . features`` plus a per-location bias (ties: the first in
    location order).

    State-only: every feature is a function of the present state relative to the present time."""

    def __init__(
        self,
        sc: Scenario,
        pick: Sequence[float],
        drop: Sequence[float],
        pick_bias: Sequence[float] | None = None,
        drop_bias: Sequence[float] | None = None,
    ) -> None:
        n = sc.n_machines
        pick_bias = [0.0] * (n + 1) if pick_bias is None else pick_bias
        drop_bias = [0.0] * n if drop_bias is None else drop_bias
        if len(pick) != _NP or len(drop) != _ND or len(pick_bias) != n + 1 or len(drop_bias) != n:
            raise ValueError("wrong number of weights")
        self.sc = sc
        self.pick = tuple(float(w) for w in pick)
        self.drop = tuple(float(w) for w in drop)
        # per-location preferences: a ready pickup at the source / at Mk.OB; a drop at Mk.IB
        self.pick_bias = tuple(float(w) for w in pick_bias)
        self.drop_bias = tuple(float(w) for w in drop_bias)
        self._pick_on = [i for i, w in enumerate(self.pick) if w != 0.0]
        self._drop_on = [i for i, w in enumerate(self.drop) if w != 0.0]
        self.b = R.bottleneck(sc)
        self.travel = sc.travel
        self.sink = sc.sink
        self.loc_index = {n: i for i, n in enumerate(sc.locations)}
        self.op_time = [[op.time for op in p.ops] for p in sc.products]
        self.work_left = [[sum(t[j:]) for j in range(len(t) + 1)] for t in self.op_time]
        self.mload = sc.machine_loads()
        self._ob = [sc.ob(k) for k in range(sc.n_machines)]
        self._ib = [sc.ib(k) for k in range(sc.n_machines)]

    @classmethod
    def from_weights(cls, sc: Scenario, w: Sequence[float]) -> LinearPolicy:
        """The policy of a flat weight vector (:attr:`weights`): pick weights, drop weights, pick biases, drop
        biases."""
        n = sc.n_machines
        a, b, c = _NP, _NP + _ND, _NP + _ND + n + 1
        return cls(sc, w[:a], w[a:b], w[b:c], w[c:])

    @property
    def weights(self) -> tuple[float, ...]:
        """The flat weight vector :meth:`from_weights` reads."""
        return (*self.pick, *self.drop, *self.pick_bias, *self.drop_bias)

    def _backlog(self, m: Any, now: int) -> float:
        w = 0.0
        for p in m.ib:
            w += self.op_time[p.type_index][p.next_op]
        if m.finish is not None:
            w += m.finish - now
        elif m.suspended_s is not None:
            w += m.suspended_s
        return w

    def __call__(self, view: CellView, mask: Sequence[int]) -> int:
        a = view.requesting_agv
        agv = view.agvs[a]
        here = self.loc_index[agv.location]
        now = view.time
        machines = view.machines
        trav = self.travel[here]
        best, best_s = -1, -math.inf
        if agv.load is not None:
            if mask[self.sink]:
                return self.sink
            wd, on = self.drop, self._drop_on
            for k, ib in enumerate(self._ib):
                if not mask[ib]:
                    continue
                m = machines[k]
                if not on:
                    s = 0.0
                else:
                    f = (
                        len(m.ib) + (m.slot is not None) + len(m.ob) + m.ib_claims,
                        trav[ib],
                        self._backlog(m, now) if wd[2] else 0.0,
                        self.mload[k],
                        len(m.ob),
                    )
                    s = sum(wd[i] * f[i] for i in on)
                s += self.drop_bias[k]
                if s > best_s:
                    best, best_s = ib, s
            return best if best >= 0 else mask.index(1)
        wp, on = self.pick, self._pick_on
        b = self.b
        mb = machines[b]
        b_dry = len(mb.ib) + mb.ib_claims == 0
        cands = []  # (action, ready, time, queue, next machines, ptype, done, machine or None)
        sc = self.sc
        if mask[0]:
            src = view.source
            claims = view.source_claims
            wpc = src[min(claims, len(src) - 1)]
            t = view.next_release()
            cands.append((0, True, float(wpc.returned), len(src) - claims, sc.products[t].ops[0].machines, t, 0, None))
        for k, m in enumerate(machines):
            ob = self._ob[k]
            if not mask[ob]:
                continue
            if len(m.ob) > m.ob_claims:
                p = m.ob[m.ob_claims]
                cands.append(
                    (ob, True, float(p.ready), len(m.ob) - m.ob_claims, p.next_machines, p.type_index, p.next_op, k)
                )
            elif m.slot is not None:
                p = m.slot
                if m.blocked:
                    t = float(now)
                elif m.finish is not None:
                    t = float(m.finish)
                else:
                    t = now + _FAR
                cands.append((ob, False, t, 0, p.next_machines, p.type_index, p.next_op, k))
        dry_any = b_dry and any(c[1] and b in c[4] for c in cands)
        unblock_ok = (mb.blocked or len(mb.ob) >= mb.n_buf) and not dry_any
        b_ob = self._ob[b]
        for act, ready, t, queue, nxt, ptype, done, k in cands:
            f = [0.0] * _NP
            r = 1.0 if ready else 0.0
            f[0] = r
            f[1] = t - now
            if act == b_ob and unblock_ok:
                f[5] = 1.0
            if ready:
                f[2] = trav[act]
                f[3] = queue
                f[4] = 1.0 if (b_dry and b in nxt) else 0.0
                f[6] = 1.0 if act == 0 else 0.0
                if not nxt:
                    f[7] = 1.0
                    f[12] = self.travel[act][self.sink]
                else:
                    loads = []
                    for q in nxt:
                        mq = machines[q]
                        loads.append((len(mq.ib) + (mq.slot is not None) + len(mq.ob) + mq.ib_claims, q))
                    nl, q = min(loads)
                    f[8] = nl
                    if wp[9]:
                        f[9] = self._backlog(machines[q], now)
                    f[12] = self.travel[act][self._ib[q]]
                    f[13] = 1.0 if nl == 0 else 0.0
                done_i = done if done is not None else len(self.op_time[ptype])
                f[10] = self.work_left[ptype][done_i]
                if k is not None:
                    mk = machines[k]
                    f[11] = 1.0 if mk.blocked else 0.0
                    f[15] = 1.0 if len(mk.ob) >= mk.n_buf else 0.0
            else:
                f[14] = trav[act]
            s = sum(wp[i] * f[i] for i in on)
            if ready:
                s += self.pick_bias[0 if k is None else k + 1]
            if s > best_s:
                best, best_s = act, s
        return best if best >= 0 else mask.index(1)


#: The classical rules in the order the search plays them (ties between their plays go to the first).
RULE_ORDER = ("fifo", "bottleneck-first", "nearest", "longest-queue")
