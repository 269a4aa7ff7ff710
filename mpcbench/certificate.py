"""A potential-corrected throughput certificate: an upper bound that sees the phases the fluid LP cannot.

**Statement.** Let ``Phi`` be a bounded function of the decision state (here ``theta . features``). If for
*every reachable decision state* ``s`` and every play of ``k`` decisions from ``s`` (a path of ``k`` edges of
the decision-state graph, :mod:`mpcbench.state_graph`)

    products(path) - lam * seconds(path) + Phi(end) - Phi(s) <= 0,

then no play's long-run rate exceeds ``lam``: cut any play from the empty cell into blocks of ``k``
decisions; the inequalities of the blocks telescope to ``products <= lam * seconds + max Phi - min Phi``,
and a partial block adds at most ``k * n_agv`` drops (each AGV drops at most once between two consecutive
decisions: a second drop needs a pickup, after which it asks). A deadlocked state gets a 1-second,
0-product loop (a play that deadlocks has rate 0). With ``k = 1`` and the exact bias function as ``Phi``
this is the optimality certificate of Howard's algorithm (:mod:`mpcbench.baselines.optimum.exact`); with a
``Phi`` from a few features it is a relaxation, valid for any ``theta``.

**Windowed form.** Products dropped in a window of ``T`` seconds: at most ``lam T + (max Phi - min Phi) +
n_agv (k + 1)`` (the whole blocks telescope; before the first whole block at most one edge's drops, after
the last fewer than ``k`` edges' and the rest of one: each at most ``n_agv``). docs/bounds.md has the proof.

**Computation** (:func:`certificate_of_graph`). An LP over ``(lam, theta)``, minimising ``lam`` subject to
the inequalities generated so far (GLOP, rows added between solves; HiGHS should GLOP fail), and a separation
step: for a point ``(lam, theta)`` a dynamic programme over ``k`` steps of the graph finds, for every root
state, the ``k``-decision play of largest violation ``v``; the most violated ones become new rows. Any point
gives a valid rate, ``lam + max(v, 0) / t_min`` (``t_min``: the shortest ``k``-decision play, from the same
programme with ``min``), so the bound is valid at every round. The point separated lies between the LP's
optimum (a lower estimate) and the best valid point so far (in-out separation, Ben-Ameur and Neto 2007: it
stabilises the cutting planes); the rounds stop when the two meet or the round budget is spent. At the end
``theta`` is kept and ``lam`` raised to the least value without a violation (Dinkelbach's iteration on the
same programme). Every number is a float: the violation found is inflated by a margin that covers the
rounding of the programme.

**What it covers.** The bound is valid only where the roots are *every reachable state*: :func:`certificate`
enumerates the whole reachable graph (:func:`mpcbench.state_graph.build_graph`) within a deterministic
state budget, and says ``status = "valid"``; past the budget it gives no bound (``"out of budget"``).
:func:`sampled_certificate` runs the same LP with the roots a pool of sampled states and their ``k``-step
neighbourhoods: that is **not a bound** (a reachable state outside the pool may violate), only an estimate
from below of what the same potential and ``k`` would certify (fewer constraints, a smaller ``lam``); its
status is ``"sampled"``.
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix

from .scenario import Scenario
from .sim import Cell
from .state_graph import StateGraph, build_graph

__all__ = [
    "Certificate",
    "CertificateGraph",
    "StateFeatures",
    "certificate",
    "certificate_of_graph",
    "full_graph",
    "neighbourhood_graph",
    "one_step_certificate",
    "sampled_certificate",
]

#: Bumped whenever the value of the certificate can change (a cache key for a solver that stores it).
CERTIFICATE_VERSION = 2

_MARGIN = 1e-7  # relative margin on the final rate, as in mpcbench.relaxation
_WINDOW_S = 36_000  # the scoring window (docs/spec.md section 4)


# ----------------------------------------------------------------------------------
# Features of a decision state
# ----------------------------------------------------------------------------------


class StateFeatures:
    """The features ``f(s)`` whose weights ``theta`` make the potential ``Phi(s) = theta . f(s)``.

    Read from the cell's public questions only (its view, :meth:`Cell.remaining`, :meth:`Cell.agv_remaining`).
    Per machine ``k``: products in IB, in the slot (running / finished and blocked) and in OB, by product
    type and operation; the slot's work left; IB and OB claims. Per AGV (summed over the AGVs): empty or
    loaded (by type and next operation) by destination, moving or parked or waiting, and the seconds to its
    next event. At the source: unclaimed and claimed WPCs; with several types, the position in the release
    sequence (one-hot: the type released next alone would give two positions of the same type one potential)
    and the open claims by the type each took (:meth:`Cell.claimed_type`: a claim takes the next release's type
    when it is made, and AGVs need not reach the source in the order they claimed; without it the potential
    cannot hold the product mix to the release sequence). Pairwise (``pairwise``):
    the products of every two of a machine's counts and times with the AGVs bound for it (the phases of the
    products and AGVs that share a machine), and of the source's with the AGVs bound for it. Times are in
    units of 100 s so that all features are of order one.
    """

    def __init__(self, sc: Scenario, *, pairwise: bool | str = True) -> None:
        self.scenario = sc
        self.pairwise = pairwise
        self.n_loc = sc.n_locations
        self._index: dict[tuple[Any, ...], int] = {}
        self.names: list[tuple[Any, ...]] = []
        types = range(len(sc.products))
        for k in range(sc.n_machines):
            for p in types:
                for j, op in enumerate(sc.products[p].ops):
                    if k in op.machines:
                        for place in ("ib", "run", "run_s", "blocked", "ob"):
                            self._add(place, k, p, j)
            self._add("ib_claims", k)
            self._add("ob_claims", k)
        for p in types:
            for j in range(len(sc.products[p].ops) + 1):
                for loc in range(self.n_loc):
                    self._add("loaded", p, j, loc)
                    self._add("loaded_s", p, j, loc)
                    self._add("loaded_wait", p, j, loc)
        for loc in range(self.n_loc):
            self._add("empty", loc)
            self._add("empty_s", loc)
            self._add("empty_wait", loc)
        self._add("source_free")
        self._add("source_claims")
        self._positions = len(sc.release_sequence) if len(types) > 1 else 0
        for i in range(self._positions):
            self._add("release_position", i)
        if self._positions:
            for p in types:
                self._add("claimed", p)
        self._groups = sc.n_machines + 1  # one group per machine, one for the source
        self._group_size = 10
        if pairwise == "all":  # every two entries of all groups: the phases across machines too
            flat = [(g, i) for g in range(self._groups) for i in range(self._group_size)]
            for a in range(len(flat)):
                for b in range(a, len(flat)):
                    self._add("pair", *flat[a], *flat[b])
        elif pairwise:
            for g in range(self._groups):
                for i in range(self._group_size):
                    for j in range(i, self._group_size):
                        self._add("pair", g, i, g, j)

    def _add(self, *name: Any) -> None:
        self._index[name] = len(self.names)
        self.names.append(name)

    @property
    def size(self) -> int:
        return len(self.names)

    def __call__(self, cell: Cell) -> tuple[list[int], list[float]]:
        """The non-zero features of the cell's present state: (indices, values)."""
        sc = self.scenario
        view = cell.view
        ix = self._index
        vals: dict[int, float] = {}

        def add(name: tuple[Any, ...], v: float) -> None:
            if v:
                i = ix[name]
                vals[i] = vals.get(i, 0.0) + v

        groups = [[0.0] * self._group_size for _ in range(self._groups)]
        for k, m in enumerate(view.machines):
            g = groups[k]
            for q in m.ib:
                add(("ib", k, q.type_index, q.next_op), 1.0)
                g[0] += 1
            if m.slot is not None:
                j = (len(sc.products[m.slot.type_index].ops) if m.slot.next_op is None else m.slot.next_op) - 1
                rem = cell.remaining(k)
                if rem is not None:
                    add(("run", k, m.slot.type_index, j), 1.0)
                    add(("run_s", k, m.slot.type_index, j), rem / 100)
                    g[1] += 1
                    g[2] += rem / 100
                else:
                    add(("blocked", k, m.slot.type_index, j), 1.0)
                    g[3] += 1
            for q in m.ob:
                j = (len(sc.products[q.type_index].ops) if q.next_op is None else q.next_op) - 1
                add(("ob", k, q.type_index, j), 1.0)
                g[4] += 1
            add(("ib_claims", k), m.ib_claims)
            add(("ob_claims", k), m.ob_claims)
            g[5] += m.ib_claims
            g[6] += m.ob_claims
        src = groups[-1]
        for a, agv in enumerate(view.agvs):
            loc = sc.location_index(agv.location)
            rem = cell.agv_remaining(a)
            s = 0.0 if rem is None else rem / 100
            moving = agv.moving or rem is not None
            machine = sc.machine_of(loc)
            if agv.load is not None:
                p = agv.load.type_index
                j = len(sc.products[p].ops) if agv.load.next_op is None else agv.load.next_op
                if moving:
                    add(("loaded", p, j, loc), 1.0)
                    add(("loaded_s", p, j, loc), s)
                else:
                    add(("loaded_wait", p, j, loc), 1.0)
                if moving and sc.is_ib(loc):
                    groups[machine][7] += 1
                    groups[machine][8] += s
                elif loc == sc.sink and moving:
                    src[7] += 1
                    src[8] += s
            else:
                if moving:
                    add(("empty", loc), 1.0)
                    add(("empty_s", loc), s)
                else:
                    add(("empty_wait", loc), 1.0)
                if machine is not None and sc.is_ob(loc):
                    groups[machine][7 if moving else 9] += 1
                    groups[machine][8] += s
                elif loc == sc.source and moving:
                    src[0] += 1
                    src[1] += s
        free = len(view.source) - view.source_claims
        add(("source_free",), free)
        add(("source_claims",), view.source_claims)
        src[2] += free
        src[3] += view.source_claims
        if self._positions:
            add(("release_position", cell.release_position()), 1.0)
            for a in range(len(view.agvs)):
                claimed = cell.claimed_type(a)
                if claimed is not None:
                    add(("claimed", claimed), 1.0)
        if self.pairwise == "all":
            nz = [(gi, i, x) for gi, g in enumerate(groups) for i, x in enumerate(g) if x]
            for a in range(len(nz)):
                for b in range(a, len(nz)):
                    add(("pair", nz[a][0], nz[a][1], nz[b][0], nz[b][1]), nz[a][2] * nz[b][2])
        elif self.pairwise:
            size = self._group_size
            for gi, g in enumerate(groups):
                for i in range(size):
                    if g[i]:
                        for j in range(i, size):
                            if g[j]:
                                add(("pair", gi, i, gi, j), g[i] * g[j])
        idx = sorted(vals)
        return idx, [vals[i] for i in idx]


# ----------------------------------------------------------------------------------
# The graph the certificate is computed on
# ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class CertificateGraph:
    """Decision states with their features and the edges between them; ``roots`` are the states whose
    ``k``-decision plays are constrained, ``expanded`` those whose every valid action is an edge.

    Edges are sorted by source (``indptr`` is the CSR index); a deadlocked state has a 1-second,
    0-product loop. ``covers_reachable`` is true only when the roots are every state reachable from the
    empty cell (the certificate is then a bound)."""

    src: np.ndarray
    dst: np.ndarray
    seconds: np.ndarray
    products: np.ndarray
    indptr: np.ndarray
    features: csr_matrix
    roots: np.ndarray
    expanded: np.ndarray
    covers_reachable: bool
    n_agv: int
    depth: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def n_states(self) -> int:
        return len(self.expanded)


class _FeatureRows:
    """Collects the sparse feature rows of the states in the order they are seen."""

    def __init__(self, feats: StateFeatures) -> None:
        self.feats = feats
        self.indptr = array("q", [0])
        self.indices = array("i")
        self.values = array("f")  # counts, products of counts and hundredths of seconds: exact enough in float32

    def __call__(self, cell: Cell) -> None:
        i, v = self.feats(cell)
        self.indices.extend(i)
        self.values.extend(v)
        self.indptr.append(len(self.indices))

    def matrix(self) -> csr_matrix:
        n = len(self.indptr) - 1
        return csr_matrix(
            (np.asarray(self.values, dtype=np.float64), np.asarray(self.indices), np.asarray(self.indptr)),
            shape=(n, self.feats.size),
        )


def _with_dead_loops(n: int, g_src, g_dst, g_t, g_p, expanded: np.ndarray):
    """Adds a 1 s, 0-product loop at every expanded state without an edge (a deadlock); sorts by source."""
    deg = np.bincount(g_src, minlength=n)
    dead = np.flatnonzero((deg == 0) & expanded)
    src = np.concatenate([g_src, dead])
    dst = np.concatenate([g_dst, dead])
    t = np.concatenate([g_t, np.ones(len(dead), dtype=np.int64)])
    p = np.concatenate([g_p, np.zeros(len(dead), dtype=np.int64)])
    order = np.argsort(src, kind="stable")
    src, dst, t, p = src[order], dst[order], t[order], p[order]
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
    return src, dst, t, p, indptr


def full_graph(
    sc: Scenario, max_states: int, *, pairwise: bool | str = True, time_limit: float | None = None
) -> tuple[CertificateGraph, StateGraph] | None:
    """Every decision state reachable from the empty cell, with features (``None`` past ``max_states``)."""
    rows = _FeatureRows(StateFeatures(sc, pairwise=pairwise))
    g = build_graph(sc, max_states=max_states, time_limit=time_limit, on_state=rows)
    if g is None:
        return None
    n = g.n_states
    expanded = np.ones(n, dtype=bool)
    src, dst, t, p, indptr = _with_dead_loops(n, g.src, g.dst, g.elapsed, g.dropped, expanded)
    cg = CertificateGraph(
        src, dst, t, p, indptr, rows.matrix(), np.ones(n, dtype=bool), expanded, True, sc.n_agv, g.depth
    )
    return cg, g


def neighbourhood_graph(
    sc: Scenario, pool: Iterable[Cell], k: int, max_states: int, *, pairwise: bool | str = True
) -> CertificateGraph | None:
    """The pool's states (the roots) and every state within ``k - 1`` decisions of one of them, expanded;
    the states at ``k`` decisions are leaves (their features only). ``None`` past ``max_states``.
    Not every reachable state: a certificate on it is no bound (module docstring)."""
    import marshal

    feats = _FeatureRows(StateFeatures(sc, pairwise=pairwise))
    index: dict[bytes, int] = {}
    depth: list[int] = []
    cells: list[Cell | None] = []
    roots: list[int] = []
    for c in pool:
        key = marshal.dumps(c.state_key())
        if key in index:
            continue
        index[key] = len(depth)
        roots.append(len(depth))
        depth.append(0)
        cells.append(c.clone())
        feats(c)
    src: list[int] = []
    dst: list[int] = []
    ts: list[int] = []
    ps: list[int] = []
    expanded = []
    head = 0
    while head < len(cells):  # breadth-first: a state is first reached at its least depth
        c = cells[head]
        cells[head] = None
        u = head
        head += 1
        if depth[u] >= k or c is None:
            expanded.append(False)
            continue
        expanded.append(True)
        if c.deadlock:
            continue
        actions = [a for a, v in enumerate(c.mask) if v]
        for i, a in enumerate(actions):
            d = c if i == len(actions) - 1 else c.clone()
            elapsed, dropped = d.advance(a)
            key = marshal.dumps(d.state_key())
            v = index.get(key)
            if v is None:
                v = len(depth)
                if v >= max_states:
                    return None
                index[key] = v
                depth.append(depth[u] + 1)
                feats(d)
                cells.append(d if depth[-1] < k else None)  # a leaf is never expanded: keep no cell for it
            src.append(u)
            dst.append(v)
            ts.append(elapsed)
            ps.append(dropped)
    n = len(depth)
    exp = np.asarray(expanded, dtype=bool)
    s, d_, t, p, indptr = _with_dead_loops(
        n,
        np.asarray(src, dtype=np.int64),
        np.asarray(dst, dtype=np.int64),
        np.asarray(ts, dtype=np.int64),
        np.asarray(ps, dtype=np.int64),
        exp,
    )
    r = np.zeros(n, dtype=bool)
    r[roots] = True
    return CertificateGraph(s, d_, t, p, indptr, feats.matrix(), r, exp, False, sc.n_agv, np.asarray(depth))


# ----------------------------------------------------------------------------------
# Separation: the k-step dynamic programme
# ----------------------------------------------------------------------------------


class _Programme:
    """``V_j(u) = max_e w(e) + V_{j-1}(dst e)`` over the expanded states (``-inf`` elsewhere for ``j >= 1``),
    with the maximising edge per state and level, so that the best play of each root can be read back."""

    def __init__(self, g: CertificateGraph, k: int) -> None:
        self.g = g
        self.k = k
        exp = g.expanded
        self.exp_nodes = np.flatnonzero(exp)
        self.starts = g.indptr[:-1][exp]
        self.has_edges = g.indptr[1:][exp] > self.starts
        if not self.has_edges.all():
            raise ValueError("an expanded state without an edge (deadlocks must carry their loop)")

    def run(self, w: np.ndarray, v0: np.ndarray, op: str = "max") -> tuple[np.ndarray, list[np.ndarray]]:
        g = self.g
        fill = -np.inf if op == "max" else np.inf
        reduce = np.maximum.reduceat if op == "max" else np.minimum.reduceat
        v = v0.astype(np.float64)
        args: list[np.ndarray] = []
        for _ in range(self.k):
            val = w + v[g.dst]
            best = reduce(val, self.starts)
            nv = np.full(g.n_states, fill)
            nv[self.exp_nodes] = best
            hit = np.flatnonzero(val == nv[g.src])
            sh = g.src[hit]
            first = np.flatnonzero(np.r_[True, sh[1:] != sh[:-1]])
            arg = np.full(g.n_states, -1, dtype=np.int64)
            arg[g.src[hit[first]]] = hit[first]
            args.append(arg)
            v = nv
        return v, args

    def path(self, root: int, args: list[np.ndarray]) -> tuple[int, int, int]:
        """(products, seconds, end state) of the best play from ``root`` (levels read from ``k`` down)."""
        g = self.g
        node, prod, sec = root, 0, 0
        for arg in reversed(args):
            e = int(arg[node])
            prod += int(g.products[e])
            sec += int(g.seconds[e])
            node = int(g.dst[e])
        return prod, sec, node


# ----------------------------------------------------------------------------------
# The certificate
# ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Certificate:
    """The certificate's result. ``pph`` is an upper bound on every play's long-run PPH only when
    ``status == "valid"`` (else ``None`` for ``"out of budget"``, or the estimate of ``"sampled"``, no bound).

    ``window_pph``: the windowed form (drops in a 10-hour window, per hour) under the same condition;
    ``lp_pph``: the last LP's ``lam`` (a lower estimate of what this potential and ``k`` can certify);
    ``violation``: the largest violation (products per block) proven at the last LP's ``(lam, theta)``;
    ``block_s``: the shortest ``k``-decision play; ``potential_range``: max - min of ``Phi`` over the roots."""

    status: str
    pph: float | None
    window_pph: float | None
    lp_pph: float | None
    violation: float | None
    block_s: int | None
    rounds: int
    k: int
    states: int
    roots: int
    constraints: int
    features: int
    potential_range: float | None
    theta_at_box: int
    solve_s: float
    history: list[tuple[float, float]] = field(default_factory=list)  # per round: (LP pph, valid pph)
    message: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def certificate(
    sc: Scenario,
    max_states: int = 2_000_000,
    *,
    k: int = 10,
    rounds: int = 60,
    pairwise: bool | str = True,
) -> Certificate:
    """The certificate of ``sc`` over every reachable state (status ``"valid"``), or ``"out of budget"`` when
    the cell has more than ``max_states`` decision states. Deterministic: the budget is the state count and
    the number of LP rounds, never a clock."""
    t0 = time.perf_counter()
    built = full_graph(sc, max_states, pairwise=pairwise)
    if built is None:
        return Certificate(
            "out of budget", None, None, None, None, None, 0, k, 0, 0, 0, 0, None, 0, time.perf_counter() - t0,
            message=f"more than {max_states} decision states",
        )  # fmt: skip
    return certificate_of_graph(built[0], k=k, rounds=rounds, started=t0)


def sampled_certificate(
    sc: Scenario,
    pool: Iterable[Cell],
    *,
    k: int = 6,
    max_states: int = 1_000_000,
    rounds: int = 60,
    pairwise: bool | str = True,
) -> Certificate:
    """The same LP with the roots a pool of states (status ``"sampled"``): **not a bound**, an estimate from
    below of what the potential and ``k`` would certify over every reachable state."""
    t0 = time.perf_counter()
    g = neighbourhood_graph(sc, pool, k, max_states, pairwise=pairwise)
    if g is None:
        return Certificate(
            "out of budget", None, None, None, None, None, 0, k, 0, 0, 0, 0, None, 0, time.perf_counter() - t0,
            message=f"more than {max_states} states in the pool's neighbourhoods",
        )  # fmt: skip
    return certificate_of_graph(g, k=k, rounds=rounds, started=t0)


def certificate_of_graph(
    g: CertificateGraph,
    *,
    k: int = 10,
    rounds: int = 100,
    per_round: int = 1000,
    box: float = 50.0,
    tol: float = 1e-9,
    alpha: float = 0.5,
    gap_tol: float = 5e-4,
    max_rows: int | None = None,
    warm: bool = True,
    started: float | None = None,
    progress: Callable[[int, float, float], None] | None = None,
) -> Certificate:
    """Constraint generation on ``g`` (module docstring): at most ``rounds`` LPs, ``per_round`` new rows each
    (the most violated roots' plays), ``theta`` in ``[-box, box]`` per (scaled) feature; stops when the best
    valid rate is within ``gap_tol`` (relative) of the LP's. ``alpha``: the weight of the LP's point in the
    point separated (in-out separation; 1 separates at the LP's point, Kelley's cutting planes). ``warm``: the
    best valid point starts as the one-decision LP's (:func:`one_step_certificate`), so that the result is never
    above the one-decision certificate (up to its solver tolerance)."""
    t0 = time.perf_counter() if started is None else started
    prog = _Programme(g, k)
    roots = np.flatnonzero(g.roots)
    F = _scaled_features(g)
    d = F.shape[1]
    t_edge = g.seconds.astype(np.float64)
    p_edge = g.products.astype(np.float64)
    blocks = _shortest_blocks(g, k, roots, t_edge)
    t_min = blocks[0][1]
    lp = _MasterLP(d, box)
    seen: set[tuple[int, int, int, int]] = set()
    lam_out, theta_out = 0.0, np.zeros(d)  # the LP's optimum: a lower estimate
    lam_in, m_in, theta_in = math.inf, 1, theta_out  # the best valid point so far: a bound
    if warm:  # the one-decision LP's point satisfies (C) for every k: the rounds start at its valid rate
        lam1, theta_in = _one_step_lp(g, F, box)
        lam_in, m_in, _ = _checked_rate(prog, F @ theta_in, lam1, blocks)
    history: list[tuple[float, float]] = []
    last_v = math.inf
    n_round = 0
    for n_round in range(1, rounds + 1):  # noqa: B007 (the count is reported)
        # in-out separation (Ben-Ameur and Neto): separate between the LP's point and the best valid one
        if math.isfinite(lam_in):
            lam_s, theta_s = alpha * lam_out + (1 - alpha) * lam_in, alpha * theta_out + (1 - alpha) * theta_in
        else:
            lam_s, theta_s = lam_out, theta_out
        phi = F @ theta_s
        v, args = prog.run(p_edge - lam_s * t_edge, phi)
        viol = v[roots] - phi[roots]
        vmax = float(viol.max())
        err = _rounding(phi, k, lam_s, g)
        valid, m_used = _valid_rate(lam_s, vmax + err, blocks)
        if valid < lam_in:
            lam_in, m_in, theta_in = valid, m_used, theta_s
        history.append((3600 * lam_out, 3600 * lam_in))
        if progress is not None:
            progress(n_round, 3600 * lam_out, 3600 * lam_in)
        last_v = vmax
        if lam_in - lam_out <= gap_tol * max(lam_out, 1e-12):
            break
        order = np.argsort(-viol)[:per_round]
        added = 0
        for i in order:
            if viol[i] <= tol:
                break
            r = int(roots[i])
            prod, sec, end = prog.path(r, args)
            key = (r, end, prod, sec)
            if key in seen:
                continue
            seen.add(key)
            lp.add(float(prod), float(sec), *_row_difference(F, end, r))
            added += 1
        if added:
            if max_rows is not None and lp.rows > 2 * max_rows:
                lp.prune(lam_out, theta_out, keep=max_rows)
            lam_out, theta_out = lp.solve()
        elif lam_s == lam_out:
            break  # the LP's point violates nothing: it is optimal
    # raise lam for the best valid theta, and for the LP's, until no k-play from a root violates (Dinkelbach)
    best = (lam_in, m_in, theta_in)
    for th, lam0 in ((theta_in, lam_out), (theta_out, lam_out)):
        lam_final, v_final = _dinkelbach(prog, F, th, max(lam0, 0.0), p_edge, t_edge, roots, g)
        err = _rounding(F @ th, k, lam_final, g)
        rate_th, m_th = _valid_rate(lam_final, v_final + err, blocks)
        if rate_th < best[0]:
            best = (rate_th, m_th, th)
    rate, m_used, theta_used = best
    return _result(
        g, F @ theta_used, rate, m_used, k, lam_out, last_v, t_min, n_round, lp.generated, theta_used, box,
        time.perf_counter() - t0, history,
    )  # fmt: skip


def one_step_certificate(g: CertificateGraph, *, box: float = 50.0, started: float | None = None) -> Certificate:
    """The certificate with blocks of one decision (``k = 1``), its LP solved whole: one row (C) per edge of
    ``g``, every one at once (HiGHS), no constraint generation. With one-decision blocks that is the least rate
    any ``theta`` in the box certifies; a block of ``k`` decisions is a sum of ``k`` one-decision rows, so this
    ``(lam, theta)`` satisfies (C) for every ``k`` too, and :func:`certificate_of_graph` at any ``k`` can only do
    better where its rounds converge. The rate returned is checked as every round's is: the programme's largest
    violation at the LP's point, plus its rounding, is added (``_valid_rate``)."""
    t0 = time.perf_counter() if started is None else started
    F = _scaled_features(g)
    lam, theta = _one_step_lp(g, F, box)
    phi = F @ theta
    blocks = _shortest_blocks(g, 1, np.flatnonzero(g.roots), g.seconds.astype(np.float64))
    rate, m_used, vmax = _checked_rate(_Programme(g, 1), phi, lam, blocks)
    rows = int(g.expanded[g.src].sum())
    return _result(g, phi, rate, m_used, 1, lam, vmax, blocks[0][1], 1, rows, theta, box, time.perf_counter() - t0, [])


def _checked_rate(
    prog: _Programme, phi: np.ndarray, lam: float, blocks: list[tuple[int, float]]
) -> tuple[float, int, float]:
    """The valid rate of the point ``(lam, phi)``: ``lam`` plus what its largest violation over the programme's
    ``k``-decision plays (and the rounding of that programme) adds (``_valid_rate``); with ``m`` and the
    violation found."""
    g = prog.g
    roots = np.flatnonzero(g.roots)
    v, _ = prog.run(g.products.astype(np.float64) - lam * g.seconds.astype(np.float64), phi)
    vmax = float((v[roots] - phi[roots]).max())
    rate, m = _valid_rate(lam, max(vmax, 0.0) + _rounding(phi, prog.k, lam, g), blocks)
    return rate, m, vmax


def _scaled_features(g: CertificateGraph) -> csr_matrix:
    """The features of ``g`` scaled to ``[-1, 1]`` per column, the columns never non-zero dropped (any ``theta``
    is valid; the scale only conditions the LP)."""
    scale = np.asarray(abs(g.features).max(axis=0).todense()).ravel()
    used = np.flatnonzero(scale > 0)
    return (g.features[:, used] @ csr_matrix(np.diag(1.0 / scale[used]))).tocsr()


def _one_step_lp(g: CertificateGraph, F: csr_matrix, box: float) -> tuple[float, np.ndarray]:
    """The optimum ``(lam, theta)`` of the LP with one row (C) per edge of an expanded state (HiGHS)."""
    from scipy.optimize import linprog
    from scipy.sparse import hstack

    rows = g.expanded[g.src]  # a leaf's edges are no rows: its plays are not constrained
    src, dst = g.src[rows], g.dst[rows]
    a_ub = hstack([csr_matrix(-g.seconds[rows].astype(np.float64)[:, None]), F[dst] - F[src]]).tocsr()
    c = np.zeros(1 + F.shape[1])
    c[0] = 1.0
    bounds = [(0.0, None)] + [(-box, box)] * F.shape[1]
    res = linprog(c, A_ub=a_ub, b_ub=-g.products[rows].astype(np.float64), bounds=bounds, method="highs")
    if res.status != 0:
        raise RuntimeError(f"one-decision certificate LP failed: {res.message}")
    return float(res.x[0]), np.asarray(res.x[1:])


def _result(
    g: CertificateGraph,
    phi: np.ndarray,
    rate: float,
    m_used: int,
    k: int,
    lam_lp: float,
    violation: float,
    t_min: float,
    rounds: int,
    constraints: int,
    theta: np.ndarray,
    box: float,
    solve_s: float,
    history: list[tuple[float, float]],
) -> Certificate:
    """The certificate of a valid rate ``rate`` (per second) for the potential ``phi`` (module docstring: the
    long-run rate, and the windowed form with the potential's range and the leftover edges)."""
    roots = np.flatnonzero(g.roots)
    pot_range = float(phi[roots].max() - phi[roots].min())
    window_count = _inflate(rate * _WINDOW_S + pot_range + g.n_agv * (m_used * k + 1))
    window = math.floor(window_count) / (_WINDOW_S / 3600) if math.isfinite(window_count) else math.inf
    status = "valid" if g.covers_reachable else "sampled"
    return Certificate(
        status=status,
        pph=_inflate(3600 * rate),
        window_pph=window,
        lp_pph=3600 * lam_lp,
        violation=violation,
        block_s=int(t_min),
        rounds=rounds,
        k=k,
        states=g.n_states,
        roots=len(roots),
        constraints=constraints,
        features=len(theta),
        potential_range=pot_range,
        theta_at_box=int(np.sum(np.abs(theta) >= box * (1 - 1e-6))),
        solve_s=solve_s,
        history=history,
        message=("" if status == "valid" else "sampled states only: not a bound"),
    )


class _MasterLP:
    """``min lam`` s.t. ``products - lam seconds + theta . (F(end) - F(start)) <= 0`` for every play generated,
    ``theta`` in ``[-box, box]``: GLOP (OR-Tools), rows added between solves, each solve warm from the last;
    should GLOP give up on one (numerically), the LP is solved from scratch by HiGHS (scipy)."""

    def __init__(self, d: int, box: float) -> None:
        from ortools.linear_solver import pywraplp

        self.optimal = pywraplp.Solver.OPTIMAL
        self.pywraplp = pywraplp
        self.d = d
        self.box = box
        self.kept: list[tuple[float, float, np.ndarray, np.ndarray]] = []
        self.generated = 0
        self._model()

    def _model(self) -> None:
        self.solver = self.pywraplp.Solver.CreateSolver("GLOP")
        self.lam = self.solver.NumVar(0.0, self.solver.infinity(), "lam")
        self.theta = [self.solver.NumVar(-self.box, self.box, f"theta{i}") for i in range(self.d)]
        obj = self.solver.Objective()
        obj.SetCoefficient(self.lam, 1.0)
        obj.SetMinimization()
        for row in self.kept:
            self._constraint(*row)

    def _constraint(self, products: float, seconds: float, idx: np.ndarray, val: np.ndarray) -> None:
        ct = self.solver.Constraint(-self.solver.infinity(), -products)
        ct.SetCoefficient(self.lam, -seconds)
        for i, v in zip(idx.tolist(), val.tolist(), strict=True):
            ct.SetCoefficient(self.theta[i], v)

    def prune(self, lam: float, theta: np.ndarray, keep: int) -> None:
        """Drop the rows slackest at ``(lam, theta)`` beyond the ``keep`` tightest and rebuild the model (a
        dropped row that matters again is generated again)."""
        if len(self.kept) <= keep:
            return
        slack = np.array([lam * t - p - float(theta[i] @ v) for p, t, i, v in self.kept])
        order = np.argsort(slack, kind="stable")[:keep]
        self.kept = [self.kept[i] for i in sorted(order.tolist())]
        self._model()

    @property
    def rows(self) -> int:
        return len(self.kept)

    def add(self, products: float, seconds: float, idx: np.ndarray, val: np.ndarray) -> None:
        self._constraint(products, seconds, idx, val)
        self.kept.append((products, seconds, idx, val))
        self.generated += 1

    def solve(self) -> tuple[float, np.ndarray]:
        if self.solver.Solve() == self.optimal:
            return self.lam.solution_value(), np.array([t.solution_value() for t in self.theta])
        from scipy.optimize import linprog

        n = len(self.kept)
        ri = np.concatenate([np.full(len(i) + 1, r) for r, (_, _, i, _) in enumerate(self.kept)])
        ci = np.concatenate([np.r_[0, i + 1] for _, _, i, _ in self.kept])
        vals = np.concatenate([np.r_[-s, v] for _, s, _, v in self.kept])
        a = csr_matrix((vals, (ri, ci)), shape=(n, self.d + 1))
        c = np.zeros(self.d + 1)
        c[0] = 1.0
        b = -np.array([p for p, _, _, _ in self.kept])
        res = linprog(c, A_ub=a, b_ub=b, bounds=[(0.0, None)] + [(-self.box, self.box)] * self.d, method="highs")
        if res.status != 0:
            raise RuntimeError(f"certificate LP failed: {res.message}")
        return float(res.x[0]), np.asarray(res.x[1:])


def _row_difference(F: csr_matrix, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """The non-zero entries of row ``a`` minus row ``b`` of ``F`` (indices, values)."""
    acc: dict[int, float] = {}
    for row, sign in ((a, 1.0), (b, -1.0)):
        lo, hi = F.indptr[row], F.indptr[row + 1]
        for i, v in zip(F.indices[lo:hi].tolist(), F.data[lo:hi].tolist(), strict=True):
            acc[i] = acc.get(i, 0.0) + sign * v
    idx = np.array([i for i, v in acc.items() if v != 0.0], dtype=np.int64)
    return idx, np.array([acc[i] for i in idx.tolist()], dtype=np.float64)


def _dinkelbach(prog, F, theta, lam, p_edge, t_edge, roots, g, max_iter: int = 60) -> tuple[float, float]:
    """The least ``lam`` at which no root's ``k``-play violates, for this ``theta``; returns (lam, violation left)."""
    phi = F @ theta
    vmax = math.inf
    for _ in range(max_iter):
        v, args = prog.run(p_edge - lam * t_edge, phi)
        viol = v[roots] - phi[roots]
        i = int(np.argmax(viol))
        vmax = float(viol[i])
        if vmax <= 1e-12:
            return lam, max(vmax, 0.0)
        prod, sec, end = prog.path(int(roots[i]), args)
        if sec == 0:
            return lam, vmax  # a zero-time play violates: raising lam cannot help; longer blocks may (_valid_rate)
        lam += vmax / sec
    return lam, max(vmax, 0.0)


def _rounding(phi: np.ndarray, k: int, lam: float, g: CertificateGraph) -> float:
    """A bound on the float error of one play's violation (sums of ``k`` terms and two potentials)."""
    big = (
        float(np.abs(phi).max(initial=0.0))
        + 1.0
        + k * (float(g.products.max(initial=0)) + lam * float(g.seconds.max(initial=0)))
    )
    return 64 * np.finfo(np.float64).eps * (k + 2) * big


def _shortest_blocks(g: CertificateGraph, k: int, roots: np.ndarray, t_edge: np.ndarray) -> list[tuple[int, float]]:
    """``(m, shortest play of m k decisions from a root)`` for ``m = 1`` and, while that is 0 s (several AGVs
    may decide at one instant), ``m = 2, 3, 4`` (a play of ``m`` blocks violates by at most ``m v``)."""
    out = []
    for m in range(1, 5 if g.covers_reachable else 2):
        v, _ = _Programme(g, m * k).run(t_edge, np.zeros(g.n_states), op="min")
        out.append((m, float(v[roots].min())))
        if out[-1][1] > 0:
            break
    return out


def _valid_rate(lam: float, violation: float, blocks: list[tuple[int, float]]) -> tuple[float, int]:
    """``lam`` plus what a violation of at most ``violation`` per block can add to the long-run rate: over ``m``
    blocks at most ``m violation`` in at least ``t_min(m k)`` seconds. Returns the rate and ``m`` (the
    inequality then holds for blocks of ``m k`` decisions)."""
    if violation <= 0:
        return lam, 1
    return min(((lam + m * violation / t if t > 0 else math.inf), m) for m, t in blocks)


def _inflate(v: float) -> float:
    return v * (1 + _MARGIN) + _MARGIN
