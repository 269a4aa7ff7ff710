"""Coupled upper bounds on throughput: a fluid LP over the whole cell and its finite-window version.

:func:`fluid_bound_pph` bounds the long-run products per hour of *every* controller;
:func:`window_bound_pph` bounds the scoring protocol's windowed PPH (docs/spec.md section 4:
drops at the sink in ``3600 <= t < 39600``, from the empty cell) of every play. Both come
from one linear program in *counts* over a window of ``T`` seconds (:func:`window_lp`);
docs/bounds.md has the statements and proofs at more length. The three simple bounds of
:mod:`mpcbench.bounds` are each a relaxation of this LP, so it is never weaker (up to the
solver margin).

Notation: ``tau(a, b)`` travel, ``L``/``U`` load/unload time, ``p(o)`` the processing time of
operation ``o``. A product of type ``P`` makes ``ops + 1`` loaded moves; layer ``j`` is its
``j``-th move, from ``a`` (the source or a machine of operation ``j - 1``, picked up at that
machine's OB) to ``b`` (a machine of operation ``j``, dropped at its IB, or the sink). A
*pickup class* is ``(P, j, a)``: the pickup at ``a`` of a type-``P`` product before its move
``j``.

Variables (counts over the window, products that are *new*: picked up at the source at
``t >= T0`` and dropped at the sink at ``t < T1``, so their whole life lies in the window):

* ``z[P, j, a, b]``: new products of type ``P`` whose move ``j`` goes ``a -> b`` (their
  routes, alternative machines mixed freely); flow conservation at every machine choice.
* ``f[d, (P, j, a)]``: empty moves from drop location ``d`` (an IB or the sink) to a pickup of
  class ``(P, j, a)``; ``g[(P, j, a)]``: the pickups whose empty approach started before the
  window (or from the AGV's start), at most one per AGV; ``o[d]``: drops in the window of
  products that are not new (at most ``n_wpc (2 ops_max + 1)``).

Constraints, each true of every play (proof sketches; ``[.]`` marks the coupling):

1. **Machines.** A machine has one slot: the new products' processing on ``k`` fits in ``T``.
2. **Empty moves.** An AGV alternates pickups and drops; before each pickup it drives empty
   from the location of its previous drop (where it decided), or it started before the
   window. Each drop is followed by at most one empty move. So the pickups of class ``c``
   number ``sum_d f[d, c] + g[c]`` and the empty moves out of ``d`` are at most the drops
   there (new products' drops plus ``o[d]``).
3. **AGV time.** Loaded moves of new products (``L + tau + U`` each) and the empty moves that
   start in the window are disjoint intervals of some AGV's time: ``<= n_agv T``. [The
   empty moves are those of constraint 2, so the route choice pays for both.]
4. **WPC time.** A new product holds its WPC from its pickup at the source to its drop at the
   sink: its loaded moves, its processing, and two waits the rules of the cell force:
   (a) *at a machine*: an AGV may choose ``Mk.OB`` only while its product is in that
   machine's slot or OB, and it needs ``tau(d, OB_k)`` to get there, so the product spends at
   least ``max(p, tau(d, OB_k))`` in slot and OB: ``max(0, tau(d, OB_k) - p)`` more than its
   processing; (b) *at the source*: choosing ``source`` needs an unclaimed WPC there (claims
   <= WPCs at the source) and the WPC leaves only when the AGV arrives, so each source pickup
   is preceded by ``tau(d, source)`` seconds of one WPC standing claimed at the source,
   outside every sojourn (AGVs cannot wait at the source for a WPC). Sojourns and claimed
   waits of one WPC are disjoint, so their total is ``<= n_wpc T`` [the empty flows of
   constraint 2 set both the waits and the AGV time].
5. **Back to the same machine.** An empty move from ``IB_k`` (the AGV has just dropped ``X``
   there) to ``OB_k`` is of one of two kinds, each costlier than constraints 3 and 4 say:
   (own) the AGV's time from the drop to its pickup is at least ``max(tau, p_min(k))``, the
   shortest operation on ``k``: it picks ``X`` itself (``X`` is processed first) or a product
   behind ``X`` (``X`` has left the slot before it); (other) it picks a product ``Y`` ahead of
   ``X``: then ``X`` waits in IB until ``Y`` leaves the slot, or ``Y`` waits at the machine
   after it, ``tau(IB_k, OB_k)`` in all (charged to WPC time: ``X``'s IB wait is in no other
   term, and only this AGV dropped ``X``).
6. **One AGV: the AGV must come back.** With a single AGV the product dropped at ``IB_k``
   is picked up by the same AGV; unless it waits at ``OB_k`` for that very product
   (AGV time ``max(tau, p)``), it has left empty, picked something up and dropped at ``d``
   before coming back: the product's whole visit at ``k`` lasts at least
   ``W(IB_k, d) + L + U + tau(d, OB_k)`` (``W``: the least two-hop walk), so it waits
   that less ``p``. Likewise a WPC back at the source (it came with the AGV's drop at the
   sink) waits there until the AGV's claim, ``tau(sink, source)`` if it claims at once, else
   ``W(sink, d) + L + U + tau(d, source)``; in a window, each WPC's first source pickup may
   follow a return before the window (at most ``n_wpc`` such, charged as before).
7. **Counts and mix.** The source releases the types in the release sequence: ``M`` pickups in
   the window hold ``q w_P`` to ``(q + 1) w_P`` of type ``P`` (``w_P`` its entries in the
   sequence, ``q = floor(M / n)``); at most ``n_wpc`` of them are unfinished at ``T1`` (they
   hold WPCs). Products dropped in the window but picked up before it (*old*) held a WPC at
   ``T0``: at most ``n_wpc``.

The windowed count is at most ``new + old``; :func:`window_bound_pph` is ``floor(LP) / 10``
for the protocol's 10-hour window. The *fluid* LP (:func:`fluid_bound_pph`) drops the
boundary terms (``g = o = old = 0``, exact mix) with ``T = 3600``: by weak LP duality the
window LP's value is at most ``R T + y . delta`` (``R`` the fluid rate, ``y`` an optimal
dual, ``delta`` the bounded boundary terms), so ``R`` bounds every play's long-run rate
``limsup count(t) / t``. LP optima are inflated by a relative ``1e-7`` so that solver
tolerance cannot push a bound below a reachable value.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.optimize import linprog
from scipy.sparse import coo_matrix

from .scenario import Scenario

__all__ = ["BOUND_VERSION", "FluidBound", "fluid_bound", "fluid_bound_pph", "window_bound_pph", "window_lp"]

#: Bumped whenever the value of a bound of this module can change (a cache key for the solver).
BOUND_VERSION = 4

_MARGIN = 1e-7  # relative safety margin on LP optima (upper bounds on counts)
SRC, SNK = -1, -2  # pseudo machines: the source (first pickup) and the sink (last drop)


@dataclass(frozen=True)
class FluidBound:
    """The fluid LP's bound on long-run PPH and, at its optimum, how busy each resource is."""

    pph: float
    machine_util: float  # the busiest machine's share of its time
    agv_util: float  # AGV time used / fleet time
    wpc_util: float  # WPC time used (sojourn + forced waits) / all WPC time
    forced_wait_s: float  # forced waits (source claims, machine approach) per product, seconds

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class _LP:
    """A small sparse LP builder: ``max c x`` s.t. rows ``lo <= a x <= hi``, ``x >= 0``."""

    def __init__(self) -> None:
        self.obj: list[float] = []
        self.ub: list[float | None] = []
        self.rows: list[tuple[dict[int, float], float, float]] = []
        self.names: list[tuple[object, ...]] = []  # a label per variable, for diagnostics

    def var(self, obj: float = 0.0, ub: float | None = None, name: tuple[object, ...] = ()) -> int:
        self.obj.append(obj)
        self.ub.append(ub)
        self.names.append(name)
        return len(self.obj) - 1

    def row(self, coef: dict[int, float], lo: float, hi: float) -> None:
        self.rows.append((coef, lo, hi))

    def solve(self) -> tuple[float, np.ndarray]:
        n = len(self.obj)
        r_ub: list[tuple[dict[int, float], float]] = []
        r_eq: list[tuple[dict[int, float], float]] = []
        for coef, lo, hi in self.rows:
            if lo == hi:
                r_eq.append((coef, hi))
                continue
            if hi < math.inf:
                r_ub.append((coef, hi))
            if lo > -math.inf:
                r_ub.append(({j: -v for j, v in coef.items()}, -lo))

        def mat(rows: list[tuple[dict[int, float], float]]) -> tuple[Any, Any]:
            if not rows:
                return None, None
            ri = [r for r, (coef, _) in enumerate(rows) for _ in coef]
            ci = [j for coef, _ in rows for j in coef]
            vals = [v for coef, _ in rows for v in coef.values()]
            m = coo_matrix((vals, (ri, ci)), shape=(len(rows), n)).tocsr()
            return m, np.array([b for _, b in rows], dtype=float)

        a_ub, b_ub = mat(r_ub)
        a_eq, b_eq = mat(r_eq)
        res = linprog(
            -np.asarray(self.obj),
            A_ub=a_ub,
            b_ub=b_ub,
            A_eq=a_eq,
            b_eq=b_eq,
            bounds=[(0, u) for u in self.ub],
            method="highs",
        )
        if res.status != 0:
            raise RuntimeError(f"relaxation LP failed: {res.message}")
        return -float(res.fun), np.asarray(res.x)


def _layers(sc: Scenario, pidx: int) -> list[tuple[int, ...]]:
    return [(SRC,)] + [op.machines for op in sc.products[pidx].ops] + [(SNK,)]


def _least_processing(sc: Scenario) -> list[float]:
    """Per machine, the shortest operation any product type can run on it (``inf`` if none)."""
    out = [math.inf] * sc.n_machines
    for prod in sc.products:
        for op in prod.ops:
            for k in op.machines:
                out[k] = min(out[k], float(op.time))
    return out


def _two_hop_walks(sc: Scenario) -> list[list[float]]:
    """``w[x][d]``: the least travel of a walk from ``x`` to ``d`` of at least two hops (a lower bound
    for an AGV that leaves ``x`` empty, picks something up and drops at ``d``; no triangle
    inequality assumed: all-pairs shortest paths first)."""
    n = len(sc.travel)
    sp = [[float(sc.travel[i][j]) for j in range(n)] for i in range(n)]
    for m in range(n):
        for i in range(n):
            for j in range(n):
                if sp[i][m] + sp[m][j] < sp[i][j]:
                    sp[i][j] = sp[i][m] + sp[m][j]
    return [[min(sc.travel[x][a] + sp[a][d] for a in range(n) if a != x) for d in range(n)] for x in range(n)]


def window_lp(
    sc: Scenario, window_s: float, *, boundary: bool = True, details: bool = False
) -> float | tuple[float, dict[str, float]]:
    """The LP of the module docstring over a window of ``window_s`` seconds: an upper bound on the
    products dropped at the sink in any window of that length (``boundary``) or, without the
    boundary terms, ``window_s`` times the fluid rate. Returns the LP optimum (not yet inflated)
    and, with ``details``, the resource use at the optimum."""
    if not sc.deterministic:
        raise ValueError(f"{sc.name}: the relaxation is for deterministic scenarios")
    T = float(window_s)
    tau = sc.travel
    hand = sc.load_time + sc.unload_time
    seq = sc.release_sequence
    types = sorted(set(seq))
    w = {p: seq.count(p) for p in types}
    n_old = sc.n_wpc if boundary else 0

    def pick_loc(a: int) -> int:
        return sc.source if a == SRC else sc.ob(a)

    def drop_loc(b: int) -> int:
        return sc.sink if b == SNK else sc.ib(b)

    lp = _LP()
    q = lp.var()  # full release cycles among the window's source pickups
    count_terms: dict[int, float] = {}
    machine_terms: list[dict[int, float]] = [{} for _ in range(sc.n_machines)]
    agv_terms: dict[int, float] = {}
    wpc_terms: dict[int, float] = {}
    drop_terms: dict[int, dict[int, float]] = {}  # drop location -> {z var: 1}
    classes: list[tuple[int, int, int, dict[int, float]]] = []  # (pidx, j, a, pickup terms)
    forced_terms: dict[int, float] = {}
    proc_terms: dict[int, float] = {}
    unfinished = []
    for p in types:
        layers = _layers(sc, p)
        ops = sc.products[p].ops
        zs: list[dict[tuple[int, int], int]] = []
        for j in range(len(layers) - 1):
            z: dict[tuple[int, int], int] = {}
            for a in layers[j]:
                for b in layers[j + 1]:
                    v = lp.var(name=("z", p, j, a, b))
                    z[(a, b)] = v
                    cost = hand + tau[pick_loc(a)][drop_loc(b)]
                    agv_terms[v] = cost
                    wpc_terms[v] = cost
                    drop_terms.setdefault(drop_loc(b), {})[v] = 1.0
                    if b != SNK:
                        machine_terms[b][v] = float(ops[j].time)
            zs.append(z)
        # completions c_p = flow of the first move; processing time is the same on every alternative
        first = {v: 1.0 for v in zs[0].values()}
        for v in first:
            count_terms[v] = 1.0
            wpc_terms[v] = wpc_terms.get(v, 0.0) + sum(op.time for op in ops)
            proc_terms[v] = float(sum(op.time for op in ops))
        # mix: picks_p = c_p + u_p with q w_p <= picks_p <= (q + 1) w_p (exact q w_p without boundary)
        if boundary:
            u = lp.var()
            unfinished.append(u)
            lo = {**first, u: 1.0, q: -float(w[p])}
            lp.row(lo, 0.0, float(w[p]))
        else:
            lp.row({**first, q: -float(w[p])}, 0.0, 0.0)
        for j in range(1, len(layers) - 1):
            for m in layers[j]:
                row: dict[int, float] = {}
                for (_a, b), v in zs[j - 1].items():
                    if b == m:
                        row[v] = row.get(v, 0.0) + 1.0
                for (a, _b), v in zs[j].items():
                    if a == m:
                        row[v] = row.get(v, 0.0) - 1.0
                lp.row(row, 0.0, 0.0)
        for j in range(len(layers) - 1):
            for a in layers[j]:
                terms = {v: 1.0 for (aa, _b), v in zs[j].items() if aa == a}
                classes.append((p, j, a, terms))
    # empty moves: f[d, class] from drop locations; g[class] from before the window
    drops = sorted(drop_terms)
    supply: dict[int, dict[int, float]] = {d: {} for d in drops}
    g_vars = []
    p_min = _least_processing(sc)
    one_agv = sc.n_agv == 1
    walk = _two_hop_walks(sc) if one_agv else []
    exempt_vars = []  # one AGV: source pickups of a WPC whose last return may lie before the window
    for p, j, a, terms in classes:
        loc = pick_loc(a)
        row = {v: -c for v, c in terms.items()}
        p_prev = 0.0 if a == SRC else float(sc.products[p].ops[j - 1].time)
        for d in drops:
            t_dl = float(tau[d][loc])
            wait = t_dl if a == SRC else max(0.0, t_dl - p_prev)
            # (agv seconds, wpc seconds, exempt) per empty move kind (constraints 5 and 6)
            kinds = [(t_dl, wait, False)]
            if one_agv:
                back = sc.sink if a == SRC else sc.ib(a)  # where this WPC / product was last left
                tour = walk[back][d] + hand + t_dl  # the AGV left it there and has dropped at d since
                if a == SRC:
                    kinds = [(t_dl, t_dl if d == back else tour, False)]
                    if boundary:
                        kinds.append((t_dl, t_dl, True))
                elif d == back:
                    kinds = [(max(t_dl, p_prev), wait, False), (t_dl, max(0.0, tour - p_prev), False)]
                else:
                    kinds = [(t_dl, max(0.0, tour - p_prev), False)]
            elif a != SRC and d == sc.ib(a):
                kinds = [(max(t_dl, p_min[a]), wait, False), (t_dl, t_dl, False)]
            for kind, (agv_s, wpc_s, exempt) in enumerate(kinds):
                v = lp.var(name=("f", d, p, j, a, kind))
                row[v] = 1.0
                supply[d][v] = 1.0
                agv_terms[v] = agv_s
                if wpc_s > 0:
                    wpc_terms[v] = wpc_s
                    forced_terms[v] = wpc_s
                if exempt:
                    exempt_vars.append(v)
        if boundary:
            gv = lp.var()
            row[gv] = 1.0
            g_vars.append(gv)
        lp.row(row, 0.0, 0.0)
    o_vars = []
    for d in drops:
        row = {**supply[d], **{v: -c for v, c in drop_terms[d].items()}}
        if boundary:
            ov = lp.var()
            o_vars.append(ov)
            row[ov] = -1.0
        lp.row(row, -math.inf, 0.0)
    if boundary:
        max_ops = max(len(sc.products[p].ops) for p in types)
        lp.row({v: 1.0 for v in g_vars}, -math.inf, float(sc.n_agv))
        lp.row({v: 1.0 for v in o_vars}, -math.inf, float(sc.n_wpc * (2 * max_ops + 1)))
        lp.row({v: 1.0 for v in unfinished}, -math.inf, float(sc.n_wpc))
        if exempt_vars:
            lp.row({v: 1.0 for v in exempt_vars}, -math.inf, float(sc.n_wpc))
    for k in range(sc.n_machines):
        if machine_terms[k]:
            lp.row(machine_terms[k], -math.inf, T)
    lp.row(agv_terms, -math.inf, sc.n_agv * T)
    lp.row(wpc_terms, -math.inf, sc.n_wpc * T)
    for v, c in count_terms.items():
        lp.obj[v] = c
    value, x = lp.solve()
    value += n_old
    if not details:
        return value

    def use(terms: dict[int, float]) -> float:
        return float(sum(c * x[v] for v, c in terms.items()))

    new = use(count_terms)
    info = {
        "products": new,
        "machine_util": max((use(t) / T for t in machine_terms if t), default=0.0),
        "agv_util": use(agv_terms) / (sc.n_agv * T),
        "wpc_util": use(wpc_terms) / (sc.n_wpc * T),
        "forced_wait_s": use(forced_terms) / new if new > 0 else 0.0,
    }
    return value, info


def _inflate(v: float) -> float:
    return v * (1 + _MARGIN) + _MARGIN


def fluid_bound(sc: Scenario) -> FluidBound:
    """The fluid LP's long-run bound with the resource use at its optimum (module docstring)."""
    value, info = window_lp(sc, 3600.0, boundary=False, details=True)
    return FluidBound(
        pph=_inflate(value),
        machine_util=info["machine_util"],
        agv_util=info["agv_util"],
        wpc_util=info["wpc_util"],
        forced_wait_s=info["forced_wait_s"],
    )


def fluid_bound_pph(sc: Scenario) -> float:
    """Upper bound on the long-run PPH of every controller on ``sc`` (module docstring)."""
    return fluid_bound(sc).pph


def window_bound_pph(sc: Scenario, warmup_s: int = 3600, horizon_s: int = 39600) -> float:
    """Upper bound on the windowed PPH (drops at the sink in ``warmup_s <= t < horizon_s``, per hour)
    of every play from the empty cell: ``floor(window LP) / hours``."""
    hours = (horizon_s - warmup_s) / 3600
    value = window_lp(sc, float(horizon_s - warmup_s), boundary=True)
    return math.floor(_inflate(value)) / hours
