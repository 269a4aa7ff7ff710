"""Simple analytic upper bounds on the throughput of a cell (docs/spec.md section 5: checks, never substitutes).

:func:`simple_bounds` returns three upper bounds on the long-run products per hour
(PPH) that *any* controller can sustain; each holds for every sequence of valid
actions, so an optimum above one of them is a bug. All three are computed per
*release cycle*: the ``n = len(release_sequence)`` products that the source
releases once before the sequence repeats (one product with a single type).
Write ``L`` for the load time and ``U`` for the unload time of the scenario
(zero unless set) and ``tau(a, b)`` for the travel time.

Every product of a cycle makes ``ops + 1`` loaded moves: ``source -> IB(m_1)``,
``OB(m_1) -> IB(m_2)``, ..., ``OB(m_last) -> sink``, where ``m_i`` is the machine
that runs operation ``i`` (one of its alternatives).

**Bottleneck machine** (``machine``). In the long run a machine is busy at most
all the time, so at a rate of ``r`` products per second machine ``k`` works
``r / n * W_k`` seconds per second, where ``W_k`` is the processing time of one
release cycle that lands on ``k``; hence ``r <= n / W_k``. With alternative
machines the split of an operation over its alternatives is the controller's
choice; any long-run split is a point of the LP ``min_x max_k W_k(x)`` (``x``: the
fraction of each operation of the cycle run on each alternative), so
``r <= n / W*`` with ``W*`` the LP optimum is valid for every controller. Without
alternatives ``W*`` is the largest machine load; the bound is ``3600 n / W*``
(``inf`` when no operation takes time).

**AGV workload** (``agv``). An AGV alternates loaded and empty moves: after each
drop (at an IB or the sink) it drives empty to its next pickup (the source or an
OB). Over ``N`` cycles the drops and pickups of all products pair up one to one
(up to the ``n_agv`` first and last moves), so the empty travel is at least a
min-cost assignment of drop locations to pickup locations; the assignment of
``N`` copies of a cycle is ``N`` times that of one cycle (a transportation
problem with integer supplies, totally unimodular). Per cycle the AGVs together
need at least ``T = loaded travel + least empty travel + (moves) * (L + U)``
seconds; ``n_agv`` AGVs give ``r <= n_agv * n / T``, i.e. ``3600 n_agv n / T`` PPH.
Without alternatives the assignment is solved exactly with
:func:`scipy.optimize.linear_sum_assignment`. With alternatives the drop and
pickup locations depend on the choice of machines, and mixing choices over
products can make the pairing cheaper than any single choice, so the bound then
is the LP relaxation that chooses the (fractional) routes, their loaded moves and
the empty transportation together: a lower bound on every mix, hence a valid
upper bound on the rate. The LP value is shrunk by a relative ``1e-9`` so that
solver tolerance cannot push the bound below a reachable rate.

**WPC cycle** (``wpc``). A product holds its WPC from its pickup at the source to
its drop at the sink; the WPC then is back at the source at once. That sojourn is
at least ``S = sum over moves (L + tau + U) + sum of processing times`` (no
waiting; with alternatives the shortest route, a layered shortest path). Little's
law with ``n_wpc`` carriers: ``r <= n_wpc * n / sum_cycle S``, i.e.
``3600 n_wpc n / sum S`` PPH. It ignores the AGV's own empty return, so with one
WPC it is not tight (paper set 1 with ``n_wpc = 1``: 29.27 here, the optimum 25).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment, linprog

from .scenario import Scenario

__all__ = ["Bounds", "availability", "availability_bounds", "expected_op_time", "simple_bounds"]

_LP_SHRINK = 1e-9  # relative safety margin on LP optima (lower bounds on time)
OpTimes = Callable[[int, int], float]  # (product type, operation index) -> seconds


@dataclass(frozen=True)
class Bounds:
    """Upper bounds on PPH (``inf`` where a bound does not apply); ``best`` is the tightest."""

    machine: float
    agv: float
    wpc: float

    @property
    def best(self) -> float:
        return min(self.machine, self.agv, self.wpc)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["best"] = self.best
        return d


def _has_alternatives(sc: Scenario) -> bool:
    return any(len(op.machines) > 1 for pidx in sc.release_sequence for op in sc.products[pidx].ops)


def _per_hour(numerator: int, seconds: float) -> float:
    return math.inf if seconds <= 0 else 3600.0 * numerator / seconds


# -- bottleneck machine ------------------------------------------------------------
def machine_cycle_load(sc: Scenario, times: OpTimes | None = None, capacity: Sequence[float] | None = None) -> float:
    """``W*``: the least possible largest machine load (s) of one release cycle.

    ``times(pidx, i)`` replaces the time of operation ``i`` of product type ``pidx`` (the expected time
    under noise) and ``capacity[k]`` divides machine ``k``'s load (its availability); both default to
    the scenario's own times and full capacity.
    """
    ops = [
        (op.machines, float(op.time if times is None else times(pidx, i)))
        for pidx in sc.release_sequence
        for i, op in enumerate(sc.products[pidx].ops)
    ]
    cap = [1.0] * sc.n_machines if capacity is None else [float(c) for c in capacity]
    if not _has_alternatives(sc):
        loads = [0.0] * sc.n_machines
        for machines, t in ops:
            loads[machines[0]] += t / cap[machines[0]]
        return float(max(loads))
    # LP: variables x[op, alt] (fraction of op on that alternative) and w; minimise w.
    var = [(i, k) for i, (machines, _) in enumerate(ops) for k in machines]
    nv = len(var) + 1
    c = np.zeros(nv)
    c[-1] = 1.0
    a_ub = np.zeros((sc.n_machines, nv))
    for j, (i, k) in enumerate(var):
        a_ub[k, j] = ops[i][1] / cap[k]
    a_ub[:, -1] = -1.0
    a_eq = np.zeros((len(ops), nv))
    for j, (i, _) in enumerate(var):
        a_eq[i, j] = 1.0
    res = linprog(c, A_ub=a_ub, b_ub=np.zeros(sc.n_machines), A_eq=a_eq, b_eq=np.ones(len(ops)), method="highs")
    if res.status != 0:
        raise RuntimeError(f"machine-load LP failed: {res.message}")
    return float(res.fun) * (1 - _LP_SHRINK)


# -- AGV workload ------------------------------------------------------------------
def _moves(sc: Scenario, pidx: int) -> list[tuple[int, int]]:
    """Loaded moves (pickup, drop) of one product type, without alternatives."""
    locs = [sc.source]
    for op in sc.products[pidx].ops:
        k = op.machines[0]
        locs += [sc.ib(k), sc.ob(k)]
    locs.append(sc.sink)
    return [(locs[i], locs[i + 1]) for i in range(0, len(locs), 2)]


def agv_cycle_time(sc: Scenario) -> float:
    """Least AGV seconds (all AGVs together) that one release cycle needs: loaded + empty travel + handling."""
    tau = np.asarray(sc.travel, dtype=float)
    n_moves = sum(len(sc.products[p].ops) + 1 for p in sc.release_sequence)
    handling = n_moves * (sc.load_time + sc.unload_time)
    if not _has_alternatives(sc):
        moves = [m for p in sc.release_sequence for m in _moves(sc, p)]
        loaded = sum(sc.travel[a][b] for a, b in moves)
        pickups = [a for a, _ in moves]
        drops = [b for _, b in moves]
        cost = tau[np.ix_(drops, pickups)]
        r, c = linear_sum_assignment(cost)
        return float(loaded + int(cost[r, c].sum()) + handling)
    return _agv_lp(sc) * (1 - _LP_SHRINK) + handling


def _agv_lp(sc: Scenario) -> float:
    """LP relaxation with alternatives: fractional routes, their loaded moves and the empty transportation."""
    n_loc = sc.n_locations
    cols: list[float] = []  # cost per variable
    eq_rows: list[dict[int, float]] = []
    eq_rhs: list[float] = []
    drop_terms: list[list[tuple[int, float]]] = [[] for _ in range(n_loc)]
    pick_terms: list[list[tuple[int, float]]] = [[] for _ in range(n_loc)]

    def new_var(cost: float) -> int:
        cols.append(cost)
        return len(cols) - 1

    for pidx in sc.release_sequence:
        # layers of positions: source, then the machines of each op, then sink; z[i][(a, b)]
        layers: list[tuple[int, ...]] = [(-1,)] + [op.machines for op in sc.products[pidx].ops] + [(-2,)]

        def pick(k: int) -> int:
            return sc.source if k == -1 else sc.ob(k)

        def drop(k: int) -> int:
            return sc.sink if k == -2 else sc.ib(k)

        zs: list[dict[tuple[int, int], int]] = []
        for i in range(len(layers) - 1):
            z = {}
            for a in layers[i]:
                for b in layers[i + 1]:
                    j = new_var(sc.travel[pick(a)][drop(b)])
                    z[(a, b)] = j
                    pick_terms[pick(a)].append((j, 1.0))
                    drop_terms[drop(b)].append((j, 1.0))
            zs.append(z)
        # one unit through the first move; flow conservation at every machine choice
        eq_rows.append({j: 1.0 for j in zs[0].values()})
        eq_rhs.append(1.0)
        for i in range(1, len(layers) - 1):
            for m in layers[i]:
                row: dict[int, float] = {}
                for (_a, b), j in zs[i - 1].items():
                    if b == m:
                        row[j] = row.get(j, 0.0) + 1.0
                for (a, _b), j in zs[i].items():
                    if a == m:
                        row[j] = row.get(j, 0.0) - 1.0
                eq_rows.append(row)
                eq_rhs.append(0.0)
    # empty transportation f[d, p]: out of each drop location = drops there, into each pickup = pickups there
    drops = [loc for loc in range(n_loc) if drop_terms[loc]]
    picks = [loc for loc in range(n_loc) if pick_terms[loc]]
    f = {(d, p): new_var(sc.travel[d][p]) for d in drops for p in picks}
    for d in drops:
        row = {f[(d, p)]: 1.0 for p in picks}
        for j, v in drop_terms[d]:
            row[j] = row.get(j, 0.0) - v
        eq_rows.append(row)
        eq_rhs.append(0.0)
    for p in picks:
        row = {f[(d, p)]: 1.0 for d in drops}
        for j, v in pick_terms[p]:
            row[j] = row.get(j, 0.0) - v
        eq_rows.append(row)
        eq_rhs.append(0.0)
    a_eq = np.zeros((len(eq_rows), len(cols)))
    for r, row in enumerate(eq_rows):
        for j, v in row.items():
            a_eq[r, j] += v
    res = linprog(np.asarray(cols), A_eq=a_eq, b_eq=np.asarray(eq_rhs), bounds=(0, None), method="highs")
    if res.status != 0:
        raise RuntimeError(f"AGV-workload LP failed: {res.message}")
    return float(res.fun)


# -- WPC cycle ---------------------------------------------------------------------
def min_sojourn(sc: Scenario, pidx: int, times: OpTimes | None = None) -> float:
    """Least seconds from a product's pickup at the source to its drop at the sink (no waiting);
    ``times`` as in :func:`machine_cycle_load`."""
    hand = sc.load_time + sc.unload_time
    best: dict[int, float] = {sc.source: 0}  # pickup location -> least time to be there, loaded
    for i, op in enumerate(sc.products[pidx].ops):
        t_op = op.time if times is None else times(pidx, i)
        nxt: dict[int, float] = {}
        for k in op.machines:
            t = min(v + hand + sc.travel[loc][sc.ib(k)] for loc, v in best.items()) + t_op
            nxt[sc.ob(k)] = min(nxt.get(sc.ob(k), t), t)
        best = nxt
    return min(v + hand + sc.travel[loc][sc.sink] for loc, v in best.items())


# -- all three -----------------------------------------------------------------------
def simple_bounds(scenario: Scenario) -> Bounds:
    """The three analytic upper bounds on PPH of a scenario (module docstring: the derivations)."""
    sc = scenario
    n = len(sc.release_sequence)
    machine = _per_hour(n, machine_cycle_load(sc))
    agv = _per_hour(sc.n_agv * n, agv_cycle_time(sc))
    wpc = _per_hour(sc.n_wpc * n, sum(min_sojourn(sc, p) for p in sc.release_sequence))
    return Bounds(machine=machine, agv=agv, wpc=wpc)


# -- stochastic scenarios: the availability-adjusted bounds ------------------------------
def _expected_draw(mean: float, distribution: str) -> float:
    """E[max(1, round(X))] for the simulator's draw of an up or down time with this mean (s)."""
    if distribution == "fixed":
        return float(max(1, int(round(mean))))
    # X ~ Exp(mean): round(X) = k on [k - 1/2, k + 1/2), so E[round X] = sum_k P(X >= k - 1/2); max(1, .) adds P(X < 1/2)
    q = math.exp(-0.5 / mean)
    return (1.0 - q) + q / (1.0 - math.exp(-1.0 / mean))


def availability(scenario: Scenario) -> list[float]:
    """Long-run fraction of time each machine is up: ``E[up] / (E[up] + E[down])`` (alternating renewal).

    Up and down times are the simulator's draws (whole seconds, at least 1), so the expectations are
    those of the rounded draws, not ``MTBF`` and ``MTTR`` themselves. 1 for a machine without breakdowns.
    """
    bd = None if scenario.dynamics is None else scenario.dynamics.breakdowns
    out = [1.0] * scenario.n_machines
    if bd is None:
        return out
    up, down = _expected_draw(bd.mtbf, bd.distribution), _expected_draw(bd.mttr, bd.distribution)
    for k in bd.machines or range(scenario.n_machines):
        out[k] = up / (up + down)
    return out


def expected_op_time(seconds: int, cv: float) -> float:
    """E[max(0, round(seconds * X))], X lognormal with mean 1 and coefficient of variation ``cv`` (the
    simulator's processing-time noise); ``seconds`` itself when ``cv`` is 0."""
    if cv <= 0 or seconds == 0:
        return float(seconds)
    from scipy.stats import lognorm

    sigma = math.sqrt(math.log1p(cv * cv))
    dist = lognorm(s=sigma, scale=seconds * math.exp(-0.5 * sigma * sigma))
    # E[round(Y)] = sum_{k >= 1} P(Y >= k - 1/2), Y = seconds * X; the tail beyond 1e-15 is dropped
    hi = int(dist.isf(1e-15)) + 2
    return float(dist.sf(np.arange(1, hi + 1) - 0.5).sum())


def availability_bounds(scenario: Scenario) -> Bounds:
    """Upper bounds on the long-run expected PPH of a stochastic scenario, for every controller.

    * ``machine``: machine ``k`` can only process while up, a long-run fraction ``A_k``
      (:func:`availability`; a failure suspends the operation, which resumes with the time it had
      left, so no work is lost or added), and one release cycle needs ``E[W_k]`` seconds of its work
      (expected noisy times, :func:`expected_op_time`); hence ``r <= A_k / E[W_k]`` per cycle, the
      split over alternatives chosen by the same LP as in :func:`simple_bounds`.
    * ``agv``: travel is deterministic, so the deterministic AGV bound.
    * ``wpc``: Little's law with the expected least sojourn (expected processing times; downtime can
      only lengthen a sojourn, so it is left out).

    On a deterministic scenario these are :func:`simple_bounds`.
    """
    sc = scenario
    det = simple_bounds(sc)
    if sc.deterministic:
        return det
    cv = sc.dynamics.processing_cv if sc.dynamics is not None else 0.0
    cache: dict[tuple[int, int], float] = {}

    def times(pidx: int, i: int) -> float:
        if (pidx, i) not in cache:
            cache[(pidx, i)] = expected_op_time(sc.products[pidx].ops[i].time, cv)
        return cache[(pidx, i)]

    n = len(sc.release_sequence)
    machine = _per_hour(n, machine_cycle_load(sc, times, availability(sc)))
    wpc = _per_hour(sc.n_wpc * n, sum(min_sojourn(sc, p, times) for p in sc.release_sequence))
    return Bounds(machine=machine, agv=det.agv, wpc=wpc)
