"""The CP-SAT cyclic optimum: paper values, replay = model, agreement with the exact method, no play beats it."""

from __future__ import annotations

import dataclasses
import json
import random
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mpcbench.baselines.optimum import CyclicOptimumController, OptimumResult, RouteController, route_rate, solve
from mpcbench.baselines.optimum.exact import exact_optimum
from mpcbench.baselines.optimum.fleet_search import parse_routes

from mpcbench.records import OptimumStatus, ReferenceKind, ReplayStatus
from mpcbench.replay import cycle_rate, parse_actions, policy_rate
from mpcbench.scenario import Machine, Operation, Product, Scenario, bundled_names, resolve_scenario
from mpcbench.sim import Cell

PAPER = {"paper-set-1": 72.0, "paper-set-2": 72.0, "paper-set-3": 36.0, "paper-set-4": 36.0, "paper-set-5": 72.0}


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory):
    return tmp_path_factory.mktemp("optimum-cache")


def random_cell(seed: int, multi: bool = False) -> Scenario:
    """A small random one-AGV cell: 2-3 machines, tight buffers, n_dl caps, re-entrant routes, 1-6 WPCs."""
    rng = random.Random(seed)
    n_m = rng.choice([2, 2, 3])
    n_loc = 2 * n_m + 2
    travel = [[0] * n_loc for _ in range(n_loc)]
    for i in range(n_loc):
        for j in range(i + 1, n_loc):
            travel[i][j] = travel[j][i] = rng.randint(1, 20)
    machines = []
    for k in range(n_m):
        b = rng.choice([1, 1, 2, 3])
        ndl = rng.choice([2 * b + 1, rng.randint(1, 2 * b + 1)])
        machines.append(Machine(f"M{k + 1}", b, ndl))
    n_types = rng.choice([1, 2]) if multi else 1
    prods = []
    for t in range(n_types):
        n_ops = rng.randint(1, 4 if n_types == 1 else 3)
        ops = tuple(Operation((rng.randrange(n_m),), rng.choice([0, rng.randint(1, 80)])) for _ in range(n_ops))
        prods.append(Product(f"P{t}", ops))
    rs = (0,) if n_types == 1 else tuple(rng.choice([[0, 1], [0, 1, 1], [1, 0]]))
    return Scenario(
        name=f"random-{seed}{'m' if multi else ''}",
        description="",
        n_wpc=rng.randint(1, 6),
        n_agv=1,
        agv_start=rng.randrange(n_loc),
        machines=tuple(machines),
        products=tuple(prods),
        release_sequence=rs,
        travel=tuple(tuple(r) for r in travel),
    )


# -- the paper's cells ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_sets_replayed(name: str, cache_dir) -> None:
    res = solve(name, cache_dir=cache_dir)
    assert res.cyclic.pph == pytest.approx(PAPER[name], abs=1e-9) and res.pph == res.cyclic.pph
    assert res.cyclic.cpsat_pph == pytest.approx(PAPER[name], abs=1e-9)
    assert res.cyclic.replay is ReplayStatus.OK and res.cyclic.replay_pph == pytest.approx(res.cyclic.pph, abs=1e-9)
    assert res.proven and res.cyclic.status == "optimal" and res.kind is ReferenceKind.PROVEN
    sc = resolve_scenario(name)
    sched = res.schedule
    rate = cycle_rate(sc, parse_actions(sc, sched.ramp_up), parse_actions(sc, sched.cycle))
    assert rate.rate == Fraction(sched.products, sched.period_s)


def test_paper_set_1_one_wpc_is_25(cache_dir) -> None:
    sc = dataclasses.replace(resolve_scenario("paper-set-1"), n_wpc=1)
    res = solve(sc, cache_dir=cache_dir)
    c = res.cyclic
    assert c.pph == 25.0 and c.cpsat_pph == 25.0 and c.replay is ReplayStatus.OK
    assert (res.schedule.period_s, res.schedule.products) == (144, 1)
    # proven: no simple bound is tight here; the exact method or the one-AGV fluid bound meets the value
    assert res.proven and not any(abs(b - 25.0) < 1e-6 for b in res.bounds.simple.values())
    assert c.exact_pph == 25.0 or abs(res.bounds.long_run - 25.0) < 1e-6


def test_replay_equals_model_on_every_bundled_scenario(cache_dir) -> None:
    for name in bundled_names():  # K = 1 only, to keep the test short; the benchmark runs the full search
        res = solve(name, k_max=1, deterministic_time=0.7, windowed_budget=0, cache_dir=cache_dir, exact_states=0)
        c = res.cyclic
        if c.cpsat_pph is None:
            assert c.status == "not solved" and c.pph is None and c.message  # null, and why
            continue
        assert c.replay is ReplayStatus.OK, f"{name}: {c.message}"
        assert c.replay_pph == pytest.approx(c.cpsat_pph, abs=1e-9)


def test_result_json_and_cache(cache_dir, tmp_path) -> None:
    res = solve("paper-set-1", cache_dir=tmp_path)
    files = list(tmp_path.glob("*.json"))
    assert len(files) == 1
    d = json.loads(files[0].read_text())
    # the reference at the top, each stage nested, and the documented aliases of the older layout
    top = {"layout", "scenario", "content_hash", "kind", "pph", "bound_pph", "gap", "certificate", "why", "solve_s"}
    aliases = {"cpsat_pph", "exact_pph", "replay_pph", "upper_bound_pph", "window_bound_pph", "proven", "reference"}
    assert d.keys() >= top | aliases | {"cyclic", "windowed", "bounds", "rules", "settings"}
    assert (d["kind"], d["pph"], d["reference"], d["proven"], d["gap"]) == ("proven", 72.0, "proven", True, 0.0)
    cyc = d["cyclic"]
    assert cyc.keys() >= {"status", "pph", "cpsat_pph", "exact_pph", "replay_pph", "replay", "schedule", "per_k"}
    assert cyc["schedule"].keys() >= {"period_s", "products", "cycle", "ramp_up", "routes"}
    assert (cyc["status"], cyc["replay"], d["cpsat_pph"]) == ("optimal", "ok", cyc["cpsat_pph"])
    assert set(d["bounds"]["simple"]) >= {"machine", "agv", "wpc"} and d["upper_bound_pph"] == d["bounds"]["long_run"]
    assert cyc["per_k"][0].keys() >= {"k", "status", "pph", "bound_pph", "solve_s"}
    again = solve("paper-set-1", cache_dir=tmp_path)
    assert again == res and OptimumResult.from_dict(d) == res
    assert res.schedule.cycle == ("source", "M1.IB", "M1.OB", "M2.IB", "M2.OB", "sink")  # paper Fig. 6


def test_stochastic_is_not_solved(tmp_path) -> None:
    res = solve("paper-set-1-noise", cache_dir=tmp_path)
    assert res.cyclic.status == "not solved" and not res.proven and res.cyclic.cpsat_pph is None
    assert res.cyclic.pph is None and res.bounds.simple and res.bounds.long_run is not None
    bd = solve("paper-set-1-breakdowns", cache_dir=tmp_path)  # availability 1800 / 1920 on both machines
    assert bd.cyclic.status == "not solved" and bd.bounds.long_run == pytest.approx(72 * 1800 / 1920, abs=1e-3)
    assert "availability-adjusted" in bd.cyclic.message
    assert bd.kind is ReferenceKind.AVAILABILITY and bd.pph == bd.bounds.long_run


# -- alternative machines (one AGV) ------------------------------------------------------------------
def test_flex_alt_reaches_the_exact_optimum(tmp_path) -> None:
    # exact (576 712 states): 85.71 = 2 per 84 s; the cyclic CP-SAT stage alone (no windowed search)
    res = solve("flex-alt", cache_dir=tmp_path, exact_states=0, windowed_budget=0)
    c = res.cyclic
    assert c.cpsat_pph == pytest.approx(3600 * 2 / 84, abs=1e-9)
    assert c.pph == pytest.approx(3600 * 2 / 84, abs=1e-9) and c.replay is ReplayStatus.OK, c.message
    assert c.status == "feasible" and not res.proven  # no simple bound meets it; the exact check is off
    assert res.kind is ReferenceKind.CYCLIC and res.pph == c.pph  # the windowed search is off
    assert any(a in ("M2.IB", "M3.IB") for a in res.schedule.cycle)


def alt_cell(seed: int) -> Scenario:
    """A random cell of :func:`random_cell` where about half the operations get a second machine."""
    sc = random_cell(seed)
    rng = random.Random(seed + 7)
    n_m = len(sc.machines)
    prods = []
    for p in sc.products:
        ops = tuple(
            Operation(tuple(sorted(rng.sample(range(n_m), 2))), op.time) if rng.random() < 0.5 else op for op in p.ops
        )
        prods.append(Product(p.name, ops))
    return dataclasses.replace(sc, name=f"alt-{seed}", products=tuple(prods))


# cells whose optimum is K-cyclic for K <= 3 (1, 7, 15 and 17 need K >= 4; 6 needs K = 6, run with k_max 6)
ALT_AGREE = [(0, 3), (2, 3), (3, 3), (5, 3), (6, 6), (8, 3), (11, 3), (14, 3), (19, 3), (21, 3)]


@pytest.mark.parametrize(("seed", "k_max"), ALT_AGREE)
def test_alternatives_agree_with_exact(seed: int, k_max: int, tmp_path) -> None:
    sc = alt_cell(seed)
    assert any(len(op.machines) > 1 for p in sc.products for op in p.ops)
    ex = exact_optimum(sc, max_states=200_000)
    assert ex is not None
    res = solve(sc, cache_dir=tmp_path, exact_states=0, k_max=k_max, deterministic_time=0.7, windowed_budget=0)
    c = res.cyclic
    assert c.cpsat_pph == pytest.approx(ex.pph, abs=1e-9), c.per_k
    assert c.pph == pytest.approx(ex.pph, abs=1e-9) and c.replay is ReplayStatus.OK, c.message


# -- several AGVs ------------------------------------------------------------------------------------
def _rule_rate(sc: Scenario, rule: str) -> Fraction:
    """Exact steady rate of a deterministic, state-free rule (cell state repetition)."""
    from mpcbench.controllers import make_controller

    ctrl = make_controller(rule, sc)
    ctrl.reset(0)

    def choose(cell: Cell) -> int:
        info = {"action_mask": cell.mask, "view": cell.view, "requesting_agv": cell.requesting, "time": cell.time}
        return ctrl.act(None, info)

    return policy_rate(sc, choose)


TWO_AGV = ["line-4m-2agv", "paper-set-1-2agv"]


def _two_agv(name: str) -> Scenario:
    if name == "paper-set-1-2agv":
        return dataclasses.replace(resolve_scenario("paper-set-1"), name=name, n_agv=2)
    return resolve_scenario(name)


@pytest.mark.parametrize("name", TWO_AGV)
def test_two_agv_schedule_is_certified_and_beats_the_rules(name: str, tmp_path) -> None:
    from mpcbench.bounds import simple_bounds

    sc = _two_agv(name)
    res = solve(sc, cache_dir=tmp_path, deterministic_time=0.7, windowed_budget=0)
    sched = res.schedule
    assert sched is not None and sched.routes is not None  # a certified schedule
    assert sched.routes.moves and not sched.cycle and not sched.ramp_up and sched.routes.mode in ("ready", "order")
    assert OptimumResult.from_dict(res.to_dict()) == res
    c = res.cyclic
    routes = parse_routes(sc, sched.routes.moves)
    rr = route_rate(sc, RouteController(routes, sc.n_agv, sched.routes.mode))
    assert rr.rate is not None and not rr.deadlock
    assert rr.pph == pytest.approx(c.pph, abs=1e-9)  # the reported value is the certified replay
    assert Fraction(sched.products, sched.period_s) == rr.rate
    b = simple_bounds(sc)
    assert c.pph <= min(b.machine, b.agv, b.wpc) * (1 + 1e-9)
    best_rule = max(_rule_rate(sc, r) for r in ["fifo", "bottleneck-first", "nearest", "longest-queue"])
    assert Fraction(c.pph) >= 3600 * best_rule * (1 - Fraction(1, 10**9)), (c.pph, float(3600 * best_rule))
    if res.proven:
        assert c.replay is ReplayStatus.OK and c.pph == pytest.approx(c.cpsat_pph, abs=1e-9)
        assert c.pph == pytest.approx(min(b.machine, b.agv, b.wpc), abs=1e-9)
    assert c.pph == pytest.approx(72.0, abs=1e-9) and res.proven  # both cells reach the bottleneck bound


def test_fleet_result_keys_unchanged(tmp_path) -> None:
    one = solve("paper-set-1", cache_dir=tmp_path).to_dict()
    fleet = solve("line-4m-2agv", cache_dir=tmp_path, deterministic_time=0.7, windowed_budget=0).to_dict()
    assert set(fleet) == set(one)
    for part in ("cyclic", "windowed", "bounds", "rules", "certificate"):
        assert set(fleet[part]) == set(one[part]), part
    assert set(fleet["cyclic"]["schedule"]) == set(one["cyclic"]["schedule"])
    assert OptimumResult.from_dict(json.loads(json.dumps(fleet))).to_dict() == fleet
    assert fleet["cyclic"]["per_k"][0].keys() == one["cyclic"]["per_k"][0].keys()


def test_fleet_controller_plays_the_schedule(tmp_path) -> None:
    from mpcbench.bench import evaluate

    sc = resolve_scenario("line-4m-2agv")
    ctrl = CyclicOptimumController(sc, cache_dir=tmp_path, deterministic_time=0.7, windowed_budget=0)
    ev = evaluate(ctrl, sc)
    assert ev.pph == pytest.approx(ctrl.result.cyclic.pph, abs=0.1 + sc.n_wpc / 10 + 1e-9)


# -- the independent certificate ---------------------------------------------------------------------
# unseen-style cells; several need K = 2 (103, 106, 124, 128) or K = 3 (110, 126) for their optimum
AGREE = [0, 2, 4, 9, 10, 11, 100, 103, 106, 110, 124, 126, 128]


@pytest.mark.parametrize("seed", AGREE)
def test_cpsat_agrees_with_exact(seed: int, tmp_path) -> None:
    sc = random_cell(seed)
    ex = exact_optimum(sc, max_states=200_000)
    assert ex is not None
    res = solve(sc, cache_dir=tmp_path, exact_states=0, windowed_budget=0)  # CP-SAT's cycle, not a windowed play
    c = res.cyclic
    assert c.cpsat_pph == pytest.approx(ex.pph, abs=1e-9), c.per_k
    assert c.pph == pytest.approx(ex.pph, abs=1e-9) and c.replay is ReplayStatus.OK, c.message


# -- nothing beats it ---------------------------------------------------------------------------------
def _stationary_policy_rate(sc: Scenario, seed: int, max_steps: int = 50_000) -> Fraction | None:
    """Rate of the cycle a random *stationary* policy (valid action drawn once per state) ends in."""
    rng = random.Random(seed)
    choice: dict[tuple, int] = {}

    def choose(cell: Cell) -> int:
        key = cell.state_key()
        if key not in choice:
            choice[key] = rng.choice([a for a, v in enumerate(cell.mask) if v])
        return choice[key]

    try:
        return policy_rate(sc, choose, max_steps)
    except RuntimeError:  # no repeating state within max_steps
        return None


PROPERTY_CELLS = ["paper-set-1-wpc2", 0, 5, 103, 124, 128]


def _property_cell(ref) -> Scenario:
    if ref == "paper-set-1-wpc2":
        return dataclasses.replace(resolve_scenario("paper-set-1"), n_wpc=2)
    return random_cell(ref)


_OPT: dict = {}


def _optimum(ref) -> OptimumResult:
    if ref not in _OPT:
        _OPT[ref] = solve(_property_cell(ref), cache=False)
    return _OPT[ref]


@settings(max_examples=25, deadline=None, derandomize=True)
@given(cell=st.sampled_from(PROPERTY_CELLS), seed=st.integers(0, 2**31 - 1))
def test_random_play_never_beats_the_optimum(cell, seed: int) -> None:
    res = _optimum(cell)
    assert res.proven
    rate = _stationary_policy_rate(_property_cell(cell), seed)
    assert rate is not None
    assert 3600 * rate <= Fraction(res.cyclic.pph) * (1 + Fraction(1, 10**9))


@pytest.mark.parametrize("rule", ["fifo", "bottleneck-first", "nearest", "longest-queue", "random"])
def test_no_rule_beats_the_optimum(rule: str) -> None:
    from mpcbench.bench import evaluate
    from mpcbench.controllers import make_controller

    for ref in ["paper-set-1-wpc2", 103]:
        sc = _property_cell(ref)
        res = _optimum(ref)
        ev = evaluate(make_controller(rule, sc), sc, seeds=1)
        # a 10 h window can hold a few products more than rate * 10 h (those already in the cell when it
        # opens, finishing in a burst): allow the 0.1 PPH step plus one product per WPC
        assert ev.pph <= res.cyclic.pph + 0.1 + sc.n_wpc / 10 + 1e-9, (rule, ref, ev.pph, res.cyclic.pph)


def test_controller_plays_the_optimum(cache_dir) -> None:
    from mpcbench.bench import evaluate

    sc = resolve_scenario("paper-set-1")
    ctrl = CyclicOptimumController(sc, cache_dir=cache_dir)
    ev = evaluate(ctrl, sc)
    assert ev.pph == pytest.approx(72.0, abs=0.1 + 1e-9)


def test_committed_cache_reads_fleet_schedules_as_routes() -> None:
    """Cache files read a fleet schedule into the certified schedule's ``routes`` (never a ``"@route:<mode>"``
    ramp-up); every status is an OptimumStatus whose JSON is the stored string, and a result of this layout
    writes back exactly the JSON it was read from."""
    from mpcbench.records import OPTIMUM_LAYOUT, migrate_optimum
    from mpcbench.resources import bundled_cache_dir

    fleets = 0
    for path in sorted(bundled_cache_dir().glob("*.json")):
        if path.name.endswith(".play.json"):
            continue  # a windowed reference's stored play, not a result
        raw = json.loads(path.read_text())
        res = OptimumResult.from_dict(raw)
        stored = migrate_optimum(raw)  # as layout 2 (a committed entry of the older layout until re-solved)
        assert isinstance(res.cyclic.status, OptimumStatus)
        assert res.to_dict()["cyclic"]["status"] == stored["cyclic"]["status"]
        sched = res.schedule
        assert sched is None or all(not a.startswith("@route:") for a in sched.ramp_up)
        if sched is not None and sched.routes is not None:
            fleets += 1
            assert stored["cyclic"]["schedule"]["routes"] == sched.routes.to_dict()
            assert not sched.cycle and not sched.ramp_up
        if raw.get("layout") == OPTIMUM_LAYOUT:
            assert res.to_dict() == raw  # the results keep their JSON
    assert fleets >= 1
