"""The exact optimum (:mod:`mpcbench.baselines.optimum.exact`): paper cells, hand-checked cells, random cells and the solver."""

from __future__ import annotations

import dataclasses
import itertools
import random
from fractions import Fraction

import numpy as np
import pytest
from mpcbench.baselines.optimum.exact import build_graph, exact_optimum, max_cycle_ratio

from mpcbench.bench import evaluate
from mpcbench.bounds import simple_bounds
from mpcbench.controllers import CLASSICAL, make_controller
from mpcbench.relaxation import fluid_bound_pph, window_bound_pph
from mpcbench.replay import cycle_rate, policy_rate
from mpcbench.scenario import Breakdowns, Dynamics, parse_scenario, resolve_scenario
from mpcbench.sim import Cell


def one_machine_cell(ops, n_wpc, times, n_buf=1, n_dl=None):
    cell = {"n_wpc": n_wpc, "n_buf": n_buf, "machines": ["M1"]}
    if n_dl is not None:
        cell["n_dl"] = n_dl
    d = {
        "name": "tiny",
        "cell": cell,
        "transport": {"times": times},
        "products": [{"name": "P", "ops": [{"machine": "M1", "time": t} for t in ops]}],
    }
    return parse_scenario(d)


# -- paper cells ---------------------------------------------------------------------


def test_one_wpc_paper_cell_gives_25():
    # one WPC: the play is forced: source->M1.IB 10, wait for M1 (50 s; the 1 s move to M1.OB overlaps),
    # M1.OB->M2.IB 4, M2 50 s, M2.OB->sink 9, sink->source 21: 144 s per product -> 25 PPH
    sc = dataclasses.replace(resolve_scenario("paper-set-1"), n_wpc=1)
    res = exact_optimum(sc)
    assert res is not None
    assert res.rate == Fraction(1, 144) and res.pph == 25.0
    assert (res.period_s, res.products) == (144, 1)
    assert sorted(res.cycle) == [0, 1, 2, 3, 4, 5]


@pytest.mark.parametrize(
    ("name", "n_wpc", "pph", "states"),
    [
        ("paper-set-1", 2, 3600 / 78, 36),  # two WPCs: 2 products per 156 s
        ("paper-set-1", 3, 72.0, 396),
        ("paper-set-1", 4, 72.0, 5039),
        ("paper-set-5", None, 72.0, 2578),
        ("paper-set-2", None, 72.0, 52470),
    ],
)
def test_paper_cells(name, n_wpc, pph, states):
    sc = resolve_scenario(name)
    if n_wpc is not None:
        sc = dataclasses.replace(sc, n_wpc=n_wpc)
    res = exact_optimum(sc)
    assert res is not None
    assert res.pph == pytest.approx(pph, rel=1e-12)
    assert res.states == states
    assert res.rate == Fraction(res.products, res.period_s)
    # the result replays to exactly its rate (exact_optimum checks it too: this fails if that check is dropped)
    assert cycle_rate(sc, res.ramp_up, res.cycle).rate == res.rate


def test_paper_set_1_optimal_cycle_is_the_six_action_cycle():
    # paper Fig. 6: source, M1.IB, M1.OB, M2.IB, M2.OB, sink (up to rotation), 50 s per product
    res = exact_optimum(dataclasses.replace(resolve_scenario("paper-set-1"), n_wpc=3))
    assert res is not None and (res.period_s, res.products) == (50, 1)
    i = res.cycle.index(0)
    assert res.cycle[i:] + res.cycle[:i] == [0, 1, 2, 3, 4, 5]


# -- hand-checkable tiny cells --------------------------------------------------------


def test_tiny_forced_cycle():
    # one machine, one WPC, 30 s: source->M1.IB 10, AGV to M1.OB (1 s) and waits until 30 s are over,
    # M1.OB->sink 9, sink->source 20: 10 + 30 + 9 + 20 = 69 s per product -> 3600 / 69 PPH
    times = [[0, 10, 12, 20], [10, 0, 1, 12], [12, 1, 0, 9], [20, 12, 9, 0]]
    res = exact_optimum(one_machine_cell([30], 1, times))
    assert res is not None
    assert res.rate == Fraction(1, 69)
    # states: empty at the source (t = 0 only), loaded at the source, empty at M1.IB, loaded at M1.OB,
    # empty at the sink; the first action (source, 0 s) is the ramp-up, the cycle starts loaded at the source
    assert res.states == 5 and res.edges == 5
    assert res.ramp_up == [0] and res.cycle == [1, 2, 3, 0]


def test_tiny_machine_bound_reached():
    # one machine of 100 s, all moves 5 s, three WPCs: the AGV needs 20 s per product and can keep IB full,
    # so the machine runs without a break: 36 PPH, exactly the bottleneck bound
    times = [[0 if i == j else 5 for j in range(4)] for i in range(4)]
    res = exact_optimum(one_machine_cell([100], 3, times, n_buf=1))
    assert res is not None and res.rate == Fraction(1, 100)


def test_every_run_deadlocks():
    # route M1, M1 with n_dl 1: after the first drop nothing is ever valid again: rate 0
    times = [[0 if i == j else 5 for j in range(4)] for i in range(4)]
    sc = one_machine_cell([10, 10], 2, times, n_dl=1)
    res = exact_optimum(sc)
    assert res is not None
    assert res.rate == 0 and res.pph == 0.0 and res.cycle == []
    cell = Cell(sc)
    for a in res.ramp_up:
        cell.step(a)
    assert cell.deadlock


def test_out_of_scope_gives_none():
    sc = resolve_scenario("paper-set-1")
    noisy = dataclasses.replace(sc, dynamics=Dynamics(Breakdowns(1000.0, 50.0)))
    assert exact_optimum(noisy) is None
    assert exact_optimum(sc, max_states=1000) is None
    assert build_graph(sc, max_states=1000) is None
    assert exact_optimum(sc, time_limit=0.0) is None  # checked every 1024 states


# -- random cells ------------------------------------------------------------------------


def random_cell(seed: int):
    """2-3 machines, 1-6 WPCs, re-entrant routes (a machine may come back), n_buf 1-2, some alternatives."""
    r = random.Random(seed)
    names = [f"M{i + 1}" for i in range(r.randint(2, 3))]
    n_loc = 2 * len(names) + 2
    pos = [(r.randint(0, 12), r.randint(0, 12)) for _ in range(n_loc)]
    times = [
        [0 if i == j else max(1, abs(a[0] - b[0]) + abs(a[1] - b[1])) for j, b in enumerate(pos)]
        for i, a in enumerate(pos)
    ]
    ops = []
    for _ in range(r.randint(1, 4)):
        mach = r.sample(names, 2) if r.random() < 0.2 else r.choice(names)
        ops.append({"machine": mach, "time": r.randint(1, 40)})
    d = {
        "name": f"rand-{seed}",
        "cell": {"n_wpc": r.randint(1, 6), "machines": [{"name": n, "n_buf": r.randint(1, 2)} for n in names]},
        "transport": {"times": times},
        "products": [{"name": "P", "ops": ops}],
    }
    return parse_scenario(d)


def stationary_play_rate(sc, rng: random.Random) -> Fraction:
    """Steady rate of a random stationary policy (one random valid action per state, kept forever)."""
    choice: dict = {}

    def choose(cell: Cell) -> int:
        key = cell.state_key()
        if key not in choice:
            choice[key] = rng.choice([a for a, v in enumerate(cell.mask) if v])
        return choice[key]

    return policy_rate(sc, choose)


def random_walk_rate(sc, rng: random.Random, steps: int = 3000) -> tuple[int, int]:
    """Products and seconds of a non-stationary random valid play after a warm-up."""
    cell = Cell(sc)
    for i in range(steps):
        if cell.deadlock:
            break
        if i == steps // 3:
            t0, f0 = cell.time, cell.finished
        cell.step(rng.choice([a for a, v in enumerate(cell.mask) if v]))
    else:
        return cell.finished - f0, cell.time - t0
    return 0, 1


@pytest.mark.parametrize(("n_agv", "least"), [(1, 20), (2, 18)])
def test_exact_beats_every_random_play_on_random_cells(n_agv, least):
    """With one AGV and with two (the decision states then hold both AGVs and whose turn it is)."""
    checked = 0
    tight = 0
    for seed in range(30):
        sc = dataclasses.replace(random_cell(seed), n_agv=n_agv)
        res = exact_optimum(sc, max_states=4000)
        if res is None:
            continue
        checked += 1
        rng = random.Random(seed)
        best = Fraction(0)
        for _ in range(15):
            rate = stationary_play_rate(sc, rng)
            assert rate <= res.rate, (seed, rate, res.rate)
            best = max(best, rate)
        tight += best == res.rate
        # a long non-stationary walk can beat the optimum only by a boundary term (a few products)
        k, t = random_walk_rate(sc, rng)
        assert k <= res.rate * t + 3 * max(1, res.products), (seed, k, t, res.rate)
        assert res.pph <= simple_bounds(sc).best * (1 + 1e-9), (seed, res.pph)
        assert res.pph <= fluid_bound_pph(sc), (seed, res.pph)  # constraint 5 of the LP is the several-AGV one
    assert checked >= least
    assert tight >= 1  # random play does find the optimum sometimes: the comparison is not vacuous


# -- the solver on random graphs -------------------------------------------------------------


def brute_force_ratio(n, edges, start):
    """Best ratio of a simple cycle reachable from start, by enumeration (0 when none; zero-time cycles: 0)."""
    adj = {u: [(v, t, p) for (uu, v, t, p) in edges if uu == u] for u in range(n)}
    reach = {start}
    stack = [start]
    while stack:
        u = stack.pop()
        for v, _, _ in adj[u]:
            if v not in reach:
                reach.add(v)
                stack.append(v)
    best = Fraction(0)

    def dfs(s, u, visited, tt, pp):
        nonlocal best
        for v, t, p in adj[u]:
            if v == s:
                if tt + t > 0:
                    best = max(best, Fraction(pp + p, tt + t))
            elif v > s and v not in visited:
                dfs(s, v, visited | {v}, tt + t, pp + p)

    for s in reach:
        dfs(s, s, {s}, 0, 0)
    return best


@pytest.mark.parametrize("seed", range(300))
def test_max_cycle_ratio_matches_enumeration(seed):
    r = random.Random(seed)
    n = r.randint(1, 7)
    edges = []
    for u in range(n):
        for _ in range(r.choice([0, 1, 1, 2, 2, 3])):
            t = r.randint(0, 6)
            p = 0 if t == 0 else r.choice([0, 0, 1, 1, 2, 3])
            edges.append((u, r.randrange(n), t, p))
    r.shuffle(edges)  # any edge order
    src, dst, tim, prod = (np.array([e[i] for e in edges], dtype=np.int64) for i in range(4))
    start = r.randrange(n)
    sol = max_cycle_ratio(n, src, dst, tim, prod, start=start)
    assert sol.ratio == brute_force_ratio(n, edges, start)
    # the returned cycle is a real closed walk with the stated sums (or one virtual dead-end loop)
    m = len(edges)
    if sol.cycle[0] < m:
        assert all(e < m for e in sol.cycle)
        for a, b in itertools.pairwise(sol.cycle + sol.cycle[:1]):
            assert edges[a][1] == edges[b][0]
        assert sum(edges[e][2] for e in sol.cycle) == sol.seconds
        assert sum(edges[e][3] for e in sol.cycle) == sol.products
    else:
        assert sol.ratio == 0


@pytest.mark.parametrize("name", ["tight-2wpc", "onebuf-3wpc", "reentrant-3m", "paper-set-5"])
def test_a_second_agv_on_the_small_cells(name):
    """The bundled one-AGV cells with a second AGV: the exact optimum is a valid reference (no rule's windowed
    play beats it by more than the WPCs a window can open with) and the bounds stay above it."""
    sc = dataclasses.replace(resolve_scenario(name), n_agv=2)
    res = exact_optimum(sc, max_states=50_000)
    assert res is not None and res.rate > 0
    assert res.pph <= fluid_bound_pph(sc) and res.pph <= simple_bounds(sc).best * (1 + 1e-9)
    for rule in CLASSICAL:
        ctl = make_controller(rule, sc)
        if getattr(ctl, "stochastic", False):
            continue
        pph = evaluate(ctl, sc).pph
        assert pph <= res.pph + sc.n_wpc / 10 + 1e-9, (rule, pph, res.pph)
        assert pph <= window_bound_pph(sc)
