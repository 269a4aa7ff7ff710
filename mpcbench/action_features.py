"""Per-action features of the requesting AGV's choice, the same length on every cell (docs/spec.md section 3.1).

A flat observation grows with the cell (367 values at 20 stations), so a network that reads it runs on one cell
size only. This module describes each of the ``2 n + 2`` actions of the requesting AGV by one fixed-length vector
(:data:`FEATURES`, one row per location in action order) and the cell as a whole by a fixed-length context vector
(:data:`CONTEXT`): a network that scores each row with shared weights and pools over the rows runs on any cell.
:class:`ActionFeatures` computes both from the public questions the scenario and the cell answer (location
encoding, ``ready``, ``load``, ``remaining``, ``next_release``; the cell's read-only state), with numpy for the
per-location scatter. ``ModularProductionEnv(sc, action_features=True)`` adds them to its observation.

Times are in units of the cell's mean operation time (:attr:`ActionFeatures.time_unit`) and clipped at
:data:`CLIP`; counts are shares of their capacity; so every value lies in [0, CLIP] and the scale is the same
for a small and a large cell. ``FEATURES_VERSION`` changes whenever a feature's meaning or order does: a policy
records the version it was trained with and is refused on another.
"""

from __future__ import annotations

import numpy as np

from .scenario import Scenario
from .sim import Cell

__all__ = ["CLIP", "CONTEXT", "FEATURES", "FEATURES_VERSION", "ActionFeatures"]

FEATURES_VERSION = 1
CLIP = 10.0  # upper bound of every time feature (in time units) and hence of every value

# one row per action (location), in this order; "machine" is the machine whose IB or OB the location is
FEATURES: tuple[tuple[str, str], ...] = (
    ("valid", "1 if the action is in the action mask the env hands out (narrowed or not)"),
    ("is_source", "1 for the source (a release)"),
    ("is_ob", "1 for an OB (a pickup at a machine)"),
    ("is_ib", "1 for an IB (a drop at a machine)"),
    ("is_sink", "1 for the sink (a drop of a finished product)"),
    ("travel", "travel time from the requesting AGV to the location, in time units"),
    ("pick_ready", "pickup: the product it would take is waiting now (a free WPC at the source, Cell.ready at an OB)"),
    ("pick_wait", "pickup at an OB: time until the product it would take leaves the slot (Cell.remaining), units"),
    ("pick_work_left", "pickup: processing time left on the route of the product it would take, in time units"),
    ("pick_to_sink", "pickup: that product has no operation left (it goes to the sink next)"),
    ("pick_next_load", "pickup: Cell.load / n_dl of the least loaded machine of that product's next operation"),
    ("pick_age", "pickup: time since that product became ready (left its slot, or its WPC came back), units"),
    ("ib_fill", "machine: products in its IB / n_buf"),
    ("ob_fill", "machine: products in its OB / n_buf"),
    ("slot_busy", "machine: 1 if its slot holds a product"),
    ("blocked", "machine: 1 if it is blocked (finished product in the slot, OB full)"),
    ("load", "machine: Cell.load (IB + slot + OB + IB places promised) / n_dl"),
    ("slot_left", "machine: Cell.remaining of its slot's operation, in time units (0 when none)"),
    ("static_load", "machine: its processing load per released product / the cell's largest (Scenario.machine_loads)"),
    ("backlog", "machine: processing time waiting there (IB products' operations + slot left), in time units"),
    ("ib_claims", "machine: IB places promised to AGVs on their way / n_buf"),
    ("ob_claims", "machine: AGVs that have claimed a product of its OB (or slot) / n_agv"),
    ("others_here", "share of the other AGVs at the location or on their way to it"),
    ("source_free", "source: unclaimed WPCs at the source / n_wpc"),
    ("up", "machine: 1 if it is not broken down (1 for source and sink)"),
)
# one vector per request, describing the whole cell
CONTEXT: tuple[tuple[str, str], ...] = (
    ("agv_loaded", "1 if the requesting AGV carries a product (its actions are drops)"),
    ("fleet_loaded", "share of the AGVs that carry a product"),
    ("fleet_moving", "share of the AGVs on their way (not asking)"),
    ("source_free", "unclaimed WPCs at the source / n_wpc"),
    ("wip", "WPCs away from the source / n_wpc"),
    ("mean_load", "mean over machines of Cell.load / n_dl"),
    ("busy", "share of the machines whose slot holds a product"),
    ("blocked", "share of the machines that are blocked"),
    ("valid_share", "valid actions / actions"),
    ("agv_per_machine", "n_agv / n_machines (the fleet's size relative to the cell)"),
)
N_FEATURES, N_CONTEXT = len(FEATURES), len(CONTEXT)
_F = {name: i for i, (name, _) in enumerate(FEATURES)}


class ActionFeatures:
    """The feature block of one scenario: ``compute(cell, mask) -> (features (A, F), context (C,))``, float32.

    The scenario's fixed facts (location encoding, work left per route position, static loads, time unit) are
    read once here; each call reads the cell's present state."""

    def __init__(self, scenario: Scenario) -> None:
        sc = scenario
        self.scenario = sc
        n = self.n_machines = sc.n_machines
        self.n_loc = sc.n_locations
        op_times = [op.time for p in sc.products for op in p.ops]
        self.time_unit = float(max(1.0, np.mean(op_times))) if op_times else 1.0
        self.ib_loc = np.array([sc.ib(k) for k in range(n)], dtype=np.intp)
        self.ob_loc = np.array([sc.ob(k) for k in range(n)], dtype=np.intp)
        # work left from route position j of each product type (j = len(ops): none), in time units
        self.work_left = [
            [sum(op.time for op in p.ops[j:]) / self.time_unit for j in range(len(p.ops) + 1)] for p in sc.products
        ]
        self.next_machines = [[op.machines for op in p.ops] + [()] for p in sc.products]
        self.ib_op = [[op.time / self.time_unit for op in p.ops] + [0.0] for p in sc.products]
        loads = sc.machine_loads()
        top = max(loads) if loads and max(loads) > 0 else 1.0
        self.static_load = np.array([x / top for x in loads], dtype=np.float32)
        self.n_buf = np.array([m.n_buf for m in sc.machines], dtype=np.float32)
        self.n_dl = np.array([m.n_dl for m in sc.machines], dtype=np.float32)
        self.n_dl_list = [float(m.n_dl) for m in sc.machines]
        # scale of each per-machine value (rows of compute's table) and where they go in a row
        ones = np.ones(n, dtype=np.float32)
        self.machine_scale = np.stack([1 / self.n_buf, 1 / self.n_buf, ones, ones, 1 / self.n_dl, ones, ones, ones,
                                       ones, ones]) if n else np.zeros((10, 0), np.float32)  # fmt: skip
        names = ("ib_fill", "ob_fill", "slot_busy", "blocked", "load", "slot_left", "backlog", "up")
        self.machine_rows = np.array([0, 1, 2, 3, 4, 5, 6, 9], dtype=np.intp)
        self.machine_cols = np.array([_F[c] for c in names], dtype=np.intp)
        picks = ("pick_ready", "pick_wait", "pick_work_left", "pick_to_sink", "pick_next_load", "pick_age")
        self.pick_cols = np.array([_F[c] for c in picks], dtype=np.intp)
        self.travel = np.minimum(np.array(sc.travel, dtype=np.float32) / self.time_unit, CLIP)
        # the rows' static columns: location kinds, and static load at both of a machine's locations
        base = np.zeros((self.n_loc, N_FEATURES), dtype=np.float32)
        base[sc.source, _F["is_source"]] = 1.0
        base[sc.sink, _F["is_sink"]] = 1.0
        base[self.ib_loc, _F["is_ib"]] = 1.0
        base[self.ob_loc, _F["is_ob"]] = 1.0
        base[self.ib_loc, _F["static_load"]] = self.static_load
        base[self.ob_loc, _F["static_load"]] = self.static_load
        base[[sc.source, sc.sink], _F["up"]] = 1.0
        self.base = base
        self.high = np.ones(N_FEATURES, dtype=np.float32)
        for name in ("travel", "pick_wait", "pick_work_left", "pick_age", "slot_left", "backlog"):
            self.high[_F[name]] = CLIP
        self.context_high = np.ones(N_CONTEXT, dtype=np.float32)
        self.context_high[N_CONTEXT - 1] = max(1.0, sc.n_agv / max(1, n))

    def compute(self, cell: Cell, mask: np.ndarray | list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Features of the requesting AGV's actions under ``mask`` and the context, in the present state."""
        n, unit = self.n_machines, self.time_unit
        now = cell.time
        feats = self.base.copy()
        rows = []  # per machine: ib, ob, busy, blocked, load, left, backlog, ib claims, ob claims, up
        picks = []  # per machine: ready, wait, work left, to sink, next load, age (of the product a pickup takes)
        loads = [cell.load(k) for k in range(n)]
        n_dl = self.n_dl_list
        work_left, next_machines, ib_op = self.work_left, self.next_machines, self.ib_op
        for k, m in enumerate(cell.machines):
            left = cell.remaining(k)
            left_u = 0.0 if left is None else left / unit
            n_ob, claims = len(m.ob), len(m.ob_claimants)
            backlog = left_u
            for p in m.ib:
                backlog += ib_op[p.type][p.done]
            rows.append((len(m.ib), n_ob, m.slot is not None, m.blocked, loads[k], left_u, backlog, m.ib_claims,
                         claims, m.up))  # fmt: skip
            if claims < n_ob:
                q, ready, wait = m.ob[claims], True, 0.0
            elif claims == n_ob and m.slot is not None:
                q, ready, wait = m.slot, False, left_u
            else:
                picks.append((0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
                continue
            nxt = next_machines[q.type][q.done]
            picks.append((ready, wait, work_left[q.type][q.done], not nxt,
                          min(loads[j] / n_dl[j] for j in nxt) if nxt else 0.0,
                          (now - q.ready) / unit if ready else 0.0))  # fmt: skip
        ib, ob = self.ib_loc, self.ob_loc
        if n:
            mach = np.array(rows, dtype=np.float32).T * self.machine_scale
            per_machine = mach[self.machine_rows].T  # (n, machine columns)
            feats[ib[:, None], self.machine_cols] = per_machine
            feats[ob[:, None], self.machine_cols] = per_machine
            feats[ib, _F["ib_claims"]] = mach[7] / self.n_buf
            feats[ob, _F["ob_claims"]] = mach[8] / cell.n_agv
            feats[ob[:, None], self.pick_cols] = np.array(picks, dtype=np.float32)
            means = mach.mean(axis=1).tolist()
        else:
            means = [0.0] * 10
        # the source: a release of the next type in the sequence
        sc = self.scenario
        src = sc.source
        free = cell.source_free - cell.source_claims
        nxt_type = cell.next_release()
        first = self.next_machines[nxt_type][0]
        feats[src, _F["pick_ready"]] = free > 0
        feats[src, _F["pick_work_left"]] = self.work_left[nxt_type][0]
        feats[src, _F["pick_next_load"]] = min(loads[j] / n_dl[j] for j in first) if first else 0.0
        feats[src, _F["source_free"]] = free / sc.n_wpc
        # the requesting AGV and the others
        g = cell.requesting
        agvs = cell.agvs
        n_agv = len(agvs)
        if g is not None:
            feats[:, _F["travel"]] = self.travel[agvs[g].loc]
            if n_agv > 1:
                locs = np.array([a.loc for i, a in enumerate(agvs) if i != g], dtype=np.intp)
                feats[:, _F["others_here"]] = np.bincount(locs, minlength=self.n_loc) / (n_agv - 1)
        mask_arr = np.asarray(mask, dtype=np.float32)
        feats[:, _F["valid"]] = mask_arr
        np.minimum(feats, CLIP, out=feats)
        loaded = sum(a.load is not None for a in agvs)
        ctx = np.array(
            [
                g is not None and agvs[g].load is not None,
                loaded / n_agv,
                (n_agv - sum(cell.want)) / n_agv,
                free / sc.n_wpc,
                (sc.n_wpc - cell.source_free) / sc.n_wpc,
                means[4],
                means[2],
                means[3],
                sum(mask) / len(mask),
                n_agv / max(1, n),
            ],
            dtype=np.float32,
        )
        return feats, np.minimum(ctx, self.context_high)
