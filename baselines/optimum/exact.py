"""The exact optimum of a small deterministic cell: maximum cycle ratio over the decision-state graph.

With deterministic dynamics the simulator is a finite deterministic automaton
between action requests: from a request state (of whichever AGV asks) every valid
action leads to exactly one next request state (of the same AGV or another, at
the same instant or later), ``elapsed`` seconds later, with ``dropped`` products
finished on the way. :meth:`mpcbench.sim.Cell.state_key` identifies
states that behave identically from then on, so the reachable states form a
finite graph (:func:`build_graph`: breadth-first from the empty cell, one
``Cell.clone()`` + ``step(a)`` per valid action; a deadlocked state has no
outgoing edge). Every infinite run of valid actions is an infinite walk in that
graph, and a walk's long-run rate is at most the best ratio
``sum(products) / sum(seconds)`` of a cycle it can reach; a walk that ends in a
deadlock has rate 0. Hence the optimum of docs/spec.md section 5 is the **maximum cycle
ratio** of the graph (every state is reachable from the start), and the optimal
cycle with the path to it is a replayable ramp-up + cycle.

:func:`max_cycle_ratio` solves it with Howard's policy iteration (multichain, as
in Cochet-Terrasson et al. 1998 and Dasdan 2004), vectorised with numpy and in
exact integer arithmetic: a cycle's ratio is kept as a reduced fraction ``K/T``
and the values of the nodes that drain into a cycle are scaled by its ``T``, so
every comparison is an exact int64 comparison (no epsilon). On termination an
independent check (:func:`_certify`) confirms the optimality conditions on every
edge: the class ratio never increases along an edge, and within a class
``T*p(e) - K*t(e) + x(v) <= x(u)``; summing the latter around any cycle proves
that no cycle beats its class ratio, hence the start's ratio is the maximum.
:func:`exact_optimum` finally replays ramp-up + cycle with
:func:`mpcbench.replay.cycle_rate` and refuses a result whose replayed rate differs.

Scope: a deterministic scenario with at most ``max_states`` states (``None``
otherwise); several AGVs are in scope (the state key holds every AGV and the
events it waits for), but their states multiply quickly, so the solver asks for it
on one-AGV cells only. The build runs at about 20 000 states per CPU second in
CPython (paper set 1: 310 755 states in 16 s) and holds about 2 kB per state; the
solve takes a few percent of that (paper set 1: 13 iterations, 0.9 s).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from mpcbench.replay import cycle_rate
from mpcbench.scenario import Scenario, resolve_scenario
from mpcbench.state_graph import StateGraph, build_graph

__all__ = [
    "CycleRatio",
    "ExactResult",
    "StateGraph",
    "build_graph",
    "exact_optimum",
    "max_cycle_ratio",
    "optimum_of_graph",
]


@dataclass(frozen=True)
class ExactResult:
    """The optimum of a cell: rate, an optimal cycle and the ramp-up to it, and the size of the search."""

    pph: float  # 3600 * rate
    rate: Fraction  # products per second, exact
    period_s: int  # seconds of one lap of the optimal cycle
    products: int  # products finished in one lap
    cycle: list[int]  # actions of the optimal cycle (empty when every run deadlocks: rate 0)
    ramp_up: list[int]  # actions from the empty cell to the cycle's first state (or to a deadlock)
    states: int  # decision states of the graph
    edges: int  # (state, valid action) pairs
    solve_s: float  # wall seconds, graph build and solve together
    build_s: float = 0.0  # wall seconds of the graph build alone
    iterations: int = 0  # Howard policy iterations

    def to_dict(self) -> dict[str, object]:
        return {
            "pph": self.pph,
            "rate": str(self.rate),
            "period_s": self.period_s,
            "products": self.products,
            "cycle": list(self.cycle),
            "ramp_up": list(self.ramp_up),
            "states": self.states,
            "edges": self.edges,
            "solve_s": self.solve_s,
            "build_s": self.build_s,
            "iterations": self.iterations,
        }


# ----------------------------------------------------------------------------------
# Maximum cycle ratio: Howard's policy iteration in exact integer arithmetic
# ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class CycleRatio:
    """The best cycle ratio reachable from ``start``: ``products / seconds`` of ``cycle`` (edge indices, in order).

    Edge indices ``>= m`` (the number of given edges) are the virtual self-loops
    (1 s, 0 products) added at nodes without outgoing edges: a cycle made of one
    of them means that the best the start can reach is a dead end (ratio 0).
    """

    ratio: Fraction
    products: int
    seconds: int
    cycle: list[int]
    iterations: int


def _first_per_segment(seg: np.ndarray) -> np.ndarray:
    """Positions of the first entry of each run of equal values in a sorted array."""
    if len(seg) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])


def max_cycle_ratio(
    n: int,
    src: np.ndarray,
    dst: np.ndarray,
    seconds: np.ndarray,
    products: np.ndarray,
    start: int = 0,
    max_iterations: int = 100_000,
) -> CycleRatio:
    """Maximum of ``sum(products) / sum(seconds)`` over the cycles reachable from ``start`` (Howard, exact).

    Edges are ``src[i] -> dst[i]`` in any order; weights are non-negative integers,
    and a cycle of zero seconds must have zero products (its ratio is then 0).
    """
    src = np.asarray(src, dtype=np.int64)
    m = len(src)
    out_deg = np.bincount(src, minlength=n)
    dead = np.flatnonzero(out_deg == 0)
    # virtual self-loops at dead ends (1 s, 0 products); edges sorted by source (CSR)
    S = np.concatenate([src, dead])
    D = np.concatenate([np.asarray(dst, dtype=np.int64), dead])
    T = np.concatenate([np.asarray(seconds, dtype=np.int64), np.ones(len(dead), dtype=np.int64)])
    P = np.concatenate([np.asarray(products, dtype=np.int64), np.zeros(len(dead), dtype=np.int64)])
    eid = np.concatenate([np.arange(m, dtype=np.int64), m + np.arange(len(dead), dtype=np.int64)])
    order = np.argsort(S, kind="stable")
    S, D, T, P, eid = S[order], D[order], T[order], P[order], eid[order]
    if np.any(T < 0) or np.any(P < 0):
        raise ValueError("seconds and products must be >= 0")
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(S, minlength=n), out=indptr[1:])
    starts = indptr[:-1]
    levels = max(1, math.ceil(math.log2(max(n, 2)))) + 1
    nodes = np.arange(n, dtype=np.int64)
    guard = (int(T.max(initial=0)), int(P.max(initial=0)))
    # initial policy: the edge that drops most, then the shortest
    key = P * (int(T.max(initial=0)) + 1) - T
    best0 = np.maximum.reduceat(key, starts)
    cand = np.flatnonzero(key == best0[S])
    pol = cand[_first_per_segment(S[cand])]

    for it in range(1, max_iterations + 1):
        ev = _evaluate(n, pol, D, T, P, nodes, levels, guard)
        rank, Kn, Tn, X = ev.rank, ev.K, ev.T, ev.X
        # 1. ratio improvement: move to a successor that drains into a better cycle
        er = rank[D]
        best_r = np.maximum.reduceat(er, starts)
        better = best_r > rank
        if better.any():
            cand = np.flatnonzero((er == best_r[S]) & better[S])
            first = cand[_first_per_segment(S[cand])]
            pol[S[first]] = first
            continue
        # 2. value improvement within the same ratio class
        same = er == rank[S]
        val = np.where(same, Tn[S] * P - Kn[S] * T + X[D], np.iinfo(np.int64).min)
        best_v = np.maximum.reduceat(val, starts)
        better = best_v > X
        if not better.any():
            _certify(ev, S, D, T, P, pol, nodes)
            rep = int(ev.root[start])
            cyc = [int(pol[rep])]
            v = int(D[pol[rep]])
            while v != rep:
                cyc.append(int(pol[v]))
                v = int(D[pol[v]])
            k = int(P[cyc].sum())
            t = int(T[cyc].sum())
            ratio = Fraction(k, t) if t else Fraction(0)
            return CycleRatio(ratio, k, t, [int(eid[e]) for e in cyc], it)
        cand = np.flatnonzero((val == best_v[S]) & better[S])
        first = cand[_first_per_segment(S[cand])]
        pol[S[first]] = first
    raise RuntimeError(f"Howard's policy iteration did not converge in {max_iterations} iterations")


@dataclass(frozen=True)
class _Evaluation:
    """Value determination of a policy: per node its cycle's representative, ratio rank, K/T and scaled value."""

    succ: np.ndarray
    root: np.ndarray
    is_rep: np.ndarray
    rank: np.ndarray
    K: np.ndarray
    T: np.ndarray
    X: np.ndarray


def _evaluate(
    n: int,
    pol: np.ndarray,
    D: np.ndarray,
    T: np.ndarray,
    P: np.ndarray,
    nodes: np.ndarray,
    levels: int,
    guard: tuple[int, int],
) -> _Evaluation:
    succ = D[pol]
    pe = P[pol]
    te = T[pol]
    # J = succ^(2^levels) lies on the cycle each node drains into; M = min node over 2^levels steps
    J = succ
    M = nodes
    for _ in range(levels):
        M = np.minimum(M, M[J])
        J = J[J]
    on_cycle = np.zeros(n, dtype=bool)
    on_cycle[J] = True
    cyc = np.flatnonzero(on_cycle)
    root = M[J]  # the cycle's representative: its smallest node
    reps = cyc[M[cyc] == cyc]
    k_sum = np.bincount(M[cyc], weights=pe[cyc], minlength=n)[reps]
    t_sum = np.bincount(M[cyc], weights=te[cyc], minlength=n)[reps]
    k_sum = np.rint(k_sum).astype(np.int64)
    t_sum = np.rint(t_sum).astype(np.int64)
    if np.any((t_sum == 0) & (k_sum > 0)):
        raise ValueError("a cycle of zero seconds finishes products (infinite rate)")
    g = np.gcd(k_sum, t_sum)
    g[g == 0] = 1
    k_red, t_red = k_sum // g, t_sum // g
    t_red[k_red == 0] = 1
    pairs = sorted(set(zip(k_red.tolist(), t_red.tolist(), strict=True)), key=lambda kt: Fraction(*kt))
    pair_rank = {pr: i for i, pr in enumerate(pairs)}
    rep_rank = np.fromiter((pair_rank[pr] for pr in zip(k_red.tolist(), t_red.tolist(), strict=True)), np.int64)
    by_rep = np.zeros((3, n), dtype=np.int64)
    by_rep[0, reps] = rep_rank
    by_rep[1, reps] = k_red
    by_rep[2, reps] = t_red
    rank, Kn, Tn = by_rep[0, root], by_rep[1, root], by_rep[2, root]
    w = Tn * pe - Kn * te
    edge_max = int(Tn.max(initial=0)) * guard[1] + int(Kn.max(initial=0)) * guard[0]
    if edge_max * (n + 1) > 2**62:
        raise OverflowError("values could overflow int64")
    is_rep = np.zeros(n, dtype=bool)
    is_rep[reps] = True
    w[is_rep] = 0
    J = succ.copy()
    J[is_rep] = nodes[is_rep]
    X = w
    for _ in range(levels):
        X = X + X[J]
        J = J[J]
    return _Evaluation(succ, root, is_rep, rank, Kn, Tn, X)


def _certify(
    ev: _Evaluation, S: np.ndarray, D: np.ndarray, T: np.ndarray, P: np.ndarray, pol: np.ndarray, nodes: np.ndarray
) -> None:
    """Exact optimality conditions of the final policy; raises if any fails (a solver bug)."""
    # policy equations: x(u) = T*p - K*t + x(succ u) off the representatives, x(rep) = 0, cycle sums 0
    w = ev.T * P[pol] - ev.K * T[pol]
    off = ~ev.is_rep
    if np.any(ev.X[ev.is_rep] != 0) or np.any(ev.X[off] != w[off] + ev.X[ev.succ[off]]):
        raise AssertionError("policy values do not satisfy their equations")
    reps = nodes[ev.is_rep]
    if np.any(w[reps] + ev.X[ev.succ[reps]] != 0):
        raise AssertionError("a policy cycle's scaled weight is not zero")
    # no edge leads to a better class; within a class no edge improves the value
    if np.any(ev.rank[D] > ev.rank[S]):
        raise AssertionError("an edge leads to a better ratio class")
    same = ev.rank[D] == ev.rank[S]
    lhs = ev.T[S] * P - ev.K[S] * T + ev.X[D]
    if np.any(lhs[same] > ev.X[S][same]):
        raise AssertionError("an edge improves a value within its class")


# ----------------------------------------------------------------------------------
# The optimum of a scenario
# ----------------------------------------------------------------------------------


def exact_optimum(
    scenario: Scenario | str, max_states: int = 1_000_000, time_limit: float | None = None, check: bool = True
) -> ExactResult | None:
    """The best long-run rate of any sequence of valid actions (deterministic cells; ``None`` out of scope).

    ``None`` when the cell has stochastic dynamics, has more than
    ``max_states`` decision states, or the graph build exceeds ``time_limit``
    seconds. ``check`` replays ramp-up + cycle with :func:`mpcbench.replay.cycle_rate`
    and raises :class:`AssertionError` unless the replayed rate is the same.
    """
    sc = resolve_scenario(scenario)
    if not sc.deterministic:
        return None
    t0 = time.perf_counter()
    g = build_graph(sc, max_states=max_states, time_limit=time_limit)
    if g is None:
        return None
    return optimum_of_graph(sc, g, check=check, started=t0)


def optimum_of_graph(sc: Scenario, g: StateGraph, check: bool = True, started: float | None = None) -> ExactResult:
    """:func:`exact_optimum` on a graph already built (``build_graph(sc)``), e.g. one whose states were also
    read for something else; ``started`` is when its build began (for the times reported)."""
    t0 = time.perf_counter() if started is None else started
    build_s = time.perf_counter() - t0
    sol = max_cycle_ratio(g.n_states, g.src, g.dst, g.elapsed, g.dropped, start=0)
    m = g.n_edges
    if sol.cycle[0] >= m:  # the best the start can reach is a dead end: rate 0
        dead = np.flatnonzero(np.bincount(g.src, minlength=g.n_states) == 0)
        node = int(dead[sol.cycle[0] - m])
        elapsed = time.perf_counter() - t0
        return ExactResult(0.0, Fraction(0), 0, 0, [], g.path_to(node), g.n_states, m, elapsed, build_s, sol.iterations)
    # rotate the cycle to start at its state closest to the empty cell
    nodes_on = [int(g.src[e]) for e in sol.cycle]
    i0 = min(range(len(nodes_on)), key=lambda i: (int(g.depth[nodes_on[i]]), i))
    cyc_edges = sol.cycle[i0:] + sol.cycle[:i0]
    cycle = [int(g.action[e]) for e in cyc_edges]
    ramp_up = g.path_to(nodes_on[i0])
    result = ExactResult(
        pph=float(3600 * sol.ratio),
        rate=sol.ratio,
        period_s=sol.seconds,
        products=sol.products,
        cycle=cycle,
        ramp_up=ramp_up,
        states=g.n_states,
        edges=m,
        solve_s=time.perf_counter() - t0,
        build_s=build_s,
        iterations=sol.iterations,
    )
    if check:
        replay = cycle_rate(sc, ramp_up, cycle)
        if replay.rate != result.rate:
            raise AssertionError(f"replayed rate {replay.rate} differs from the exact optimum {result.rate}")
    return result
