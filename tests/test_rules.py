"""Tests of the classical priority rules (``mpcbench.baselines.rules``).

Hand-checked traces on the paper cells, the decisions where the rules part ways,
the common fallbacks (wait for the product ready first, the emptiest alternative
machine), determinism, valid actions only on random cells of every kind, and no
rule above the simple upper bounds on the bundled scenarios.
"""

from __future__ import annotations

import dataclasses
import json
import random

import pytest
from mpcbench.baselines import rules as R

from mpcbench.bench import evaluate
from mpcbench.bounds import simple_bounds
from mpcbench.cli import main
from mpcbench.controllers import CLASSICAL, make_controller
from mpcbench.scenario import (
    Breakdowns,
    Dynamics,
    Machine,
    Operation,
    Product,
    Scenario,
    bundled_names,
    resolve_scenario,
)
from mpcbench.sim import Cell

DETERMINISTIC = ("fifo", "bottleneck-first", "nearest", "longest-queue")
CHOOSE = {
    "fifo": R.choose_fifo,
    "bottleneck-first": R.choose_bottleneck_first,
    "nearest": R.choose_nearest,
    "longest-queue": R.choose_longest_queue,
}


def named_trace(rule: str, scenario: str | Scenario, n: int, seed: int | None = None) -> list[tuple[int, str]]:
    """The first ``n`` actions of ``rule`` as (time, location name)."""
    sc = resolve_scenario(scenario)
    res = evaluate(make_controller(rule, sc), sc, seeds=[seed] if seed is not None else None, trace=True)
    return [(t, sc.locations[a]) for t, _, a in res.runs[0].trace[:n]]


# Paper set 1 (docs/spec.md section 6): locations 0 source, 1 M1.IB, 2 M1.OB, 3 M2.IB, 4 M2.OB, 5 sink;
# travel source->M1.IB 10, M1.IB->source 10, M1.IB->M1.OB 1, M1.OB->M2.IB 4, M2.IB->source 15;
# M1 and M2 take 50 s, n_buf 3, n_dl 4, 10 WPCs (all returned at t = 0), one AGV at the source.
PAPER_1_FIRST_12 = [
    (0, "source"),  # only source valid; travel source->source 0: picks P0 at t = 0
    (0, "M1.IB"),  # loaded: the one valid drop; +10 -> t = 10, M1 starts P0 (finish 60)
    (10, "source"),  # ready requests: the source only (WPCs back at 0); P0 still in the slot. +10 -> 20
    (20, "M1.IB"),  # +10 -> 30, IB [P1]
    (30, "source"),  # source valid (IB 1 < 3, M1 holds 2 < n_dl 4); +10 -> 40
    (40, "M1.IB"),  # +10 -> 50, IB [P1, P2]
    (50, "source"),  # IB 2 < 3, M1 holds 3 < 4; +10 -> 60
    (60, "M1.IB"),  # at 60 P0 -> OB (ready 60), P1 starts (finish 110); M1 holds 3 < 4: valid; +10 -> 70
    (70, "M1.OB"),  # M1 holds 4 = n_dl: source invalid; the only request is P0 in M1.OB; +1 -> 71
    (71, "M2.IB"),  # +4 -> 75, M2 starts P0 (finish 125)
    (75, "source"),  # source valid again (M1 holds 3); the slots finish later (110, 125): source. +15 -> 90
    (90, "M1.IB"),  # +10 -> 100, IB [P2, P3, P4]
]


def test_fifo_paper_set_1_first_12_actions() -> None:
    assert named_trace("fifo", "paper-set-1", 12) == PAPER_1_FIRST_12


def test_bottleneck_first_paper_set_1_first_12_actions() -> None:
    # M1 and M2 both carry 50 s per product: the tie goes to the first machine, M1.
    assert R.bottleneck(resolve_scenario("paper-set-1")) == 0
    # Its feeders are the source's products. Whenever M1 runs dry in these 12 steps (t = 10:
    # IB empty, P0 in the slot) the ready feeder is the source, which FIFO takes anyway; M1 is
    # never blocked with a full OB; so the first 12 actions are FIFO's, written out again:
    assert named_trace("bottleneck-first", "paper-set-1", 12) == [
        (0, "source"),
        (0, "M1.IB"),
        (10, "source"),  # M1 dry (IB 0, no claim): the oldest ready feeder is the source
        (20, "M1.IB"),
        (30, "source"),  # M1 not dry (IB [P1]), not blocked: FIFO
        (40, "M1.IB"),
        (50, "source"),
        (60, "M1.IB"),
        (70, "M1.OB"),  # M1 not dry (IB [P2, P3]); OB [P0] not full; FIFO: the only request
        (71, "M2.IB"),
        (75, "source"),
        (90, "M1.IB"),
    ]


def uncapped_set_4() -> Scenario:
    """Paper set 4 (M1 50 s, M2 100 s) with n_dl = 2 n_buf + 1 = 7, i.e. no extra cap."""
    sc = resolve_scenario("paper-set-4")
    return dataclasses.replace(sc, machines=tuple(dataclasses.replace(m, n_dl=7) for m in sc.machines))


def test_bottleneck_first_feeds_the_dry_bottleneck_set_4() -> None:
    sc = uncapped_set_4()
    assert R.bottleneck(sc) == 1  # M2: 100 s per product against M1's 50 s
    common = [
        (0, "source"),
        (0, "M1.IB"),  # +10 -> 10, M1 starts P0 (finish 60)
        (10, "source"),  # M2 dry, but no ready feeder (P0 in M1's slot): FIFO -> source (ready at 0)
        (20, "M1.IB"),
        (30, "source"),
        (40, "M1.IB"),
        (50, "source"),
        (60, "M1.IB"),  # at 60 P0 -> M1.OB (ready 60), P1 starts (finish 110); +10 -> 70, IB [P2, P3]
    ]
    # t = 70, at M1.IB: source valid (IB 2 < 3, M1 holds 4 < 7, WPC ready since 0) and M1.OB holds P0
    # (ready 60), whose next operation is on M2. M2 is dry (IB empty, no claim).
    assert named_trace("bottleneck-first", sc, 14) == [
        *common,
        (70, "M1.OB"),  # feeds the dry bottleneck; +1 -> 71
        (71, "M2.IB"),  # +4 -> 75, M2 starts P0 (finish 175)
        (75, "source"),  # M2 dry again, no ready feeder (P1 in the slot): FIFO -> source; +15 -> 90
        (90, "M1.IB"),  # +10 -> 100, IB [P2, P3, P4] (full)
        # t = 100: source invalid (IB full); no ready request; slots finish at 110 (M1) and 175 (M2):
        # the common fallback waits at M1.OB (+1 -> 101, the product reaches OB and the AGV at 110)
        (100, "M1.OB"),
        (110, "M2.IB"),
    ]
    # FIFO takes the older request at t = 70: the source's WPC (0) before P0 (60).
    assert named_trace("fifo", sc, 10) == [*common, (70, "source"), (80, "M1.IB")]


def _drive_fifo(scenario: str, steps: int) -> Cell:
    cell = Cell(resolve_scenario(scenario))
    for _ in range(steps):
        cell.step(R.choose_fifo(cell.view, cell.mask))
    return cell


def test_nearest_takes_the_nearest_ready_pickup() -> None:
    # After 20 FIFO actions on paper set 1 the AGV stands empty at M2.IB at t = 188 with three
    # ready pickups: the source (WPCs back at 0, travel 15), M2.OB (a product ready at 175, travel 1),
    # and M1.OB's slot product (not ready). FIFO and longest-queue (5 WPCs > 1) take the source.
    cell = _drive_fifo("paper-set-1", 20)
    view, mask = cell.view, cell.mask
    assert (cell.time, view.agvs[0].location) == (188, "M2.IB")
    assert [p.ready for p in view.machines[1].ob] == [175]
    assert len(view.source) == 5 and view.source[0].returned == 0
    assert R.choose_nearest(view, mask) == 4  # M2.OB
    assert R.choose_fifo(view, mask) == 0
    assert R.choose_longest_queue(view, mask) == 0


def test_rules_part_ways_on_paper_set_1() -> None:
    # After 56 FIFO actions: t = 613, the AGV empty at M1.IB; M1 holds 4 (= n_dl: source invalid),
    # M1.OB full with products ready at 510, 560, 610; M2.OB holds two, ready at 490 and 564.
    cell = _drive_fifo("paper-set-1", 56)
    view, mask = cell.view, cell.mask
    assert (cell.time, view.agvs[0].location) == (613, "M1.IB")
    assert [p.ready for p in view.machines[0].ob] == [510, 560, 610]
    assert [p.ready for p in view.machines[1].ob] == [490, 564]
    assert R.choose_fifo(view, mask) == 4  # the oldest request: 490 in M2.OB
    assert R.choose_longest_queue(view, mask) == 2  # 3 products in M1.OB against 2
    assert R.choose_bottleneck_first(view, mask) == 2  # the bottleneck M1's OB is full
    assert R.choose_nearest(view, mask) == 2  # travel 1 against 21


# -- the common fallbacks -------------------------------------------------------------
def _sc(
    machines: list[Machine],
    products: list[Product],
    travel: list[list[int]],
    n_wpc: int = 4,
    n_agv: int = 1,
    release: tuple[int, ...] = (0,),
    dynamics: Dynamics | None = None,
    load: int = 0,
    unload: int = 0,
) -> Scenario:
    return Scenario(
        name="t",
        description="",
        n_wpc=n_wpc,
        n_agv=n_agv,
        agv_start=0,
        machines=tuple(machines),
        products=tuple(products),
        release_sequence=release,
        travel=tuple(tuple(r) for r in travel),
        load_time=load,
        unload_time=unload,
        dynamics=dynamics,
    )


def _uniform(n_loc: int, t: int) -> list[list[int]]:
    return [[0 if i == j else t for j in range(n_loc)] for i in range(n_loc)]


@pytest.mark.parametrize("rule", DETERMINISTIC)
def test_alternative_machines_fewest_products(rule: str) -> None:
    # One operation on M1 or M2 (100 s), travel 5 everywhere: the drops alternate M1 (tie: scenario
    # order), M2 (M1 holds 1); then M1 again (both hold 1: tie), while both are busy until 105 / 115.
    sc = _sc([Machine("M1", 2, 5), Machine("M2", 2, 5)], [Product("P", (Operation((0, 1), 100),))], _uniform(6, 5))
    assert named_trace(rule, sc, 6) == [
        (0, "source"),
        (0, "M1.IB"),  # both empty: the first
        (5, "source"),
        (10, "M2.IB"),  # M1 holds one
        (15, "source"),
        (20, "M1.IB"),  # one each: the first
    ]


def test_wait_for_the_product_ready_first() -> None:
    # Two machines, each product needs only one of them (types A -> M1 30 s, B -> M2 10 s), two WPCs,
    # travel 5: after both releases (A dropped at M1 at 5, finish 35; B at M2 at 15, finish 25) no
    # request is ready: every rule goes to M2.OB (finishes first) although it is not the nearest.
    travel = _uniform(6, 5)
    travel[3][2] = travel[2][3] = 1  # M1.OB is 1 s from M2.IB
    sc = _sc(
        [Machine("M1", 1, 3), Machine("M2", 1, 3)],
        [Product("A", (Operation((0,), 30),)), Product("B", (Operation((1,), 10),))],
        travel,
        n_wpc=2,
        release=(0, 1),
    )
    for rule in DETERMINISTIC:
        assert named_trace(rule, sc, 6) == [
            (0, "source"),
            (0, "M1.IB"),
            (5, "source"),
            (10, "M2.IB"),
            (15, "M2.OB"),  # slots finish at 35 (M1) and 25 (M2); waits at M2.OB until 25
            (25, "sink"),
        ], rule


# -- determinism, validity, deadlocks ------------------------------------------------
def random_scenario(rng: random.Random, stochastic: bool = False) -> Scenario:
    """A random cell: 1-4 machines, 1-3 AGVs, 1-3 product types (re-entrant, alternatives), claims and caps."""
    nm = rng.randint(1, 4)
    machines = []
    for k in range(nm):
        n_buf = rng.randint(1, 3)
        machines.append(Machine(f"M{k + 1}", n_buf, rng.randint(1, 2 * n_buf + 1)))
    products = []
    for j in range(rng.randint(1, 3)):
        ops = []
        for _ in range(rng.randint(1, 4)):
            alts = tuple(sorted(rng.sample(range(nm), min(nm, rng.choice((1, 1, 2))))))
            ops.append(Operation(alts, rng.randint(0, 40)))
        products.append(Product(f"P{j + 1}", tuple(ops)))
    release = tuple(rng.randrange(len(products)) for _ in range(rng.randint(1, 4)))
    n_loc = 2 * nm + 2
    travel = [[0 if i == j else rng.randint(1, 12) for j in range(n_loc)] for i in range(n_loc)]
    # processing-time noise only: with breakdowns a deadlocked cell never ends (failures keep coming)
    dyn = Dynamics(None, 0.3) if stochastic else None
    sc = _sc(
        machines,
        products,
        travel,
        n_wpc=rng.randint(1, 8),
        n_agv=rng.randint(1, 3),
        release=release,
        dynamics=dyn,
        load=rng.choice((0, 0, 2)),
        unload=rng.choice((0, 0, 1)),
    )
    return dataclasses.replace(sc, agv_start=rng.randrange(n_loc))


def breakdown_line() -> Scenario:
    """A flow line with an alternative machine and breakdowns; one AGV, so it cannot deadlock."""
    ops = (Operation((0,), 20), Operation((1, 2), 45), Operation((3,), 15))
    sc = _sc(
        [Machine(f"M{k + 1}", 2, 5) for k in range(4)],
        [Product("P", ops)],
        [[0 if i == j else 3 + (i * 7 + j * 3) % 9 for j in range(10)] for i in range(10)],
        n_wpc=6,
        dynamics=Dynamics(Breakdowns(300, 40), 0.1),
    )
    return sc


RANDOM_CELLS = [random_scenario(random.Random(i), stochastic=i % 4 == 3) for i in range(12)] + [breakdown_line()]


def _run_checked(rule: str, sc: Scenario, seed: int, horizon: int) -> list[int]:
    """Play ``rule`` on a bare Cell (``Cell.step`` raises on an invalid action); the actions played."""
    import numpy as np

    from mpcbench.env import ModularProductionEnv

    env = ModularProductionEnv(sc)
    ctrl = make_controller(rule, sc)
    ctrl.reset(seed)
    obs, info = env.reset(seed=seed)
    cell = env.cell
    played = []
    while cell.time < horizon and not cell.deadlock:
        a = ctrl.act(obs, info)
        assert info["action_mask"][a] == 1, (rule, cell.time, a, info["action_mask"])
        played.append(int(a))
        obs, _, _, _, info = env.step(a)
        assert info["valid"]
    assert isinstance(info["action_mask"], np.ndarray)
    return played


@pytest.mark.parametrize("idx", range(len(RANDOM_CELLS)))
def test_valid_actions_and_determinism_on_random_cells(idx: int) -> None:
    sc = RANDOM_CELLS[idx]
    for rule in CLASSICAL:
        first = _run_checked(rule, sc, seed=3, horizon=4000)
        assert first, rule
        assert _run_checked(rule, sc, seed=3, horizon=4000) == first, rule


def test_next_release_with_claims_in_flight() -> None:
    # Two AGVs and two types: the second AGV is asked while the first one's source claim is in
    # flight, so the next release is the one after the claimed one (the cell's own counter).
    for sc in [c for c in RANDOM_CELLS if len(c.release_sequence) > 1 and c.n_agv > 1][:3]:
        cell = Cell(sc)
        rng = random.Random(1)
        seen_claims = 0
        for _ in range(300):
            if cell.deadlock:
                break
            expected = cell.release_seq[cell.release_idx % len(cell.release_seq)]
            assert R.next_release(cell.view) == expected
            seen_claims += cell.view.source_claims
            cell.step(rng.choice([i for i, v in enumerate(cell.mask) if v]))
        assert seen_claims > 0  # the case with claims in flight did occur


@pytest.mark.parametrize("rule", DETERMINISTIC)
def test_deterministic_rules_repeat_exactly(rule: str) -> None:
    for name in ("paper-set-1", "paper-set-3"):
        a = evaluate(make_controller(rule, resolve_scenario(name)), name, trace=True)
        b = evaluate(make_controller(rule, resolve_scenario(name)), name, trace=True)
        assert a.pph == b.pph and a.runs[0].trace == b.runs[0].trace
        assert a.pph_ci95 is None and len(a.runs) == 1  # one run: not stochastic


def test_random_is_seeded() -> None:
    sc = resolve_scenario("paper-set-1")
    ctrl = make_controller("random", sc)
    assert ctrl.stochastic and ctrl.name == "random"
    a = evaluate(ctrl, sc, seeds=[0, 1], trace=True)
    b = evaluate(make_controller("random", sc), sc, seeds=[0, 1], trace=True)
    assert a.runs[0].trace == b.runs[0].trace and a.runs[1].trace == b.runs[1].trace
    assert a.runs[0].trace != a.runs[1].trace
    assert evaluate(ctrl, sc).seeds == tuple(range(10))  # stochastic = True: 10 evaluation seeds


def test_names() -> None:
    sc = resolve_scenario("paper-set-1")
    for rule in CLASSICAL:
        assert make_controller(rule, sc).name == rule


def test_deadlock_is_a_result() -> None:
    # Paper set 3 (M1, M2, M1, M2): FIFO floods M1 from the source; at t = 410 both machines hold
    # n_dl = 4 (slot blocked, OB full), each OB headed by a product that needs the other machine.
    res = evaluate(make_controller("fifo", resolve_scenario("paper-set-3")), "paper-set-3")
    assert res.deadlock and res.deadlock_times == [410] and res.pph == 0.0


# -- upper bounds ----------------------------------------------------------------------
@pytest.mark.parametrize("name", bundled_names())
def test_no_rule_exceeds_the_simple_bounds(name: str) -> None:
    sc = resolve_scenario(name)
    best = simple_bounds(sc).best
    for rule in CLASSICAL:
        res = evaluate(make_controller(rule, sc), sc, seeds=None if sc.deterministic else 3)
        assert all(r.invalid_actions == 0 for r in res.runs)
        # a windowed PPH moves in steps of 0.1 (docs/spec.md section 4)
        assert res.pph <= best + 0.1 + 1e-9, (rule, res.pph, best)


# -- the command line --------------------------------------------------------------------
def test_cli_evaluate_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--controller", "fifo", "--scenario", "paper-set-3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "paper-set-3" and out["controller"] == "fifo"
    assert out["pph"] == 0.0 and out["pph_ci95"] is None and out["seeds"] == [0]
    assert out["deadlock"] is True and out["deadlock_times"] == [410]
    assert {"products", "sim_time", "optimum_pph", "pct_of_optimum"} <= set(out)
    assert main(["evaluate", "--controller", "random", "--scenario", "paper-set-1", "--seeds", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["seeds"] == [0, 1, 2] and len(out["pph_ci95"]) == 2
