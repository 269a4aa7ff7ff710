"""The constructive heuristics of the optimum (baselines/optimum/heuristic.py) give certified cyclic
schedules where the fleet model finds nothing good in time, and the cyclic-optimum controller plays them."""

from __future__ import annotations

import dataclasses
import tomllib
import warnings
from fractions import Fraction

import pytest
from mpcbench.baselines.optimum import CyclicOptimumController, ReplayMismatch, RouteController, solve
from mpcbench.baselines.optimum.heuristic import best_heuristic, long_route_rate, pipeline_routes, rule_cycles

from mpcbench.families import generate
from mpcbench.records import KStatus, ReplayStatus
from mpcbench.replay import cycle_rate, parse_actions
from mpcbench.scenario import Scenario, parse_scenario, resolve_scenario


def _generated(family: str, n_agv: int) -> Scenario:
    return parse_scenario(tomllib.loads(generate(family, 0, n_agv=n_agv)), f"{family}-seed0-{n_agv}agv")


def test_rule_cycle_is_certified_by_replay() -> None:
    sc = _generated("line-6", 2)
    found = list(rule_cycles(sc))
    assert found
    for h in found:
        cr = cycle_rate(sc, list(h.ramp_up), list(h.cycle))
        assert cr.rate == h.rate > 0 and (cr.period_s, cr.products) == (h.period_s, h.products)


def test_pipeline_routes_are_certified_by_route_following() -> None:
    sc = _generated("line-6", 2)
    routes = pipeline_routes(sc, len(sc.release_sequence), 400.0, "zones")
    n_moves = sum(len(sc.products[t].ops) + 1 for t in sc.release_sequence)
    assert sum(len(r) for r in routes) == n_moves and len(routes) <= sc.n_agv  # every move once per period
    rr = long_route_rate(sc, RouteController(routes, sc.n_agv, "order"), max_steps=400_000)
    if rr.rate is not None and not rr.deadlock:
        from mpcbench.baselines.optimum import route_rate

        assert route_rate(sc, RouteController(routes, sc.n_agv, "order")).rate == rr.rate


def test_heuristic_schedule_is_reported_and_played(tmp_path) -> None:
    """On a generated 6-station, 2-AGV cell the heuristic beats the fleet model's schedule: the result names it,
    its rate is certified by replay and within the bound, and the controller reproduces it."""
    from mpcbench.bench import evaluate

    sc = _generated("line-6", 2)
    res = solve(sc, cache_dir=tmp_path, k_max=1, deterministic_time=0.7, windowed_budget=0)
    c = res.cyclic
    assert c.source.startswith("heuristic: ") and c.status in ("feasible", "optimal")
    assert 0 < c.pph <= res.bounds.long_run * (1 + 1e-9)
    assert c.source[len("heuristic: ") :] in c.message
    assert res.pph == c.pph and res.kind is not None and res.certificate == "cycle"  # no windowed search
    sched = res.schedule
    assert sched is not None and sched.routes is None  # a rule's cycle on this cell (routes: the fleet tests)
    cr = cycle_rate(sc, parse_actions(sc, sched.ramp_up), parse_actions(sc, sched.cycle))
    assert cr.pph == pytest.approx(c.pph, abs=1e-9)
    assert Fraction(sched.products, sched.period_s) == cr.rate
    ctrl = CyclicOptimumController(sc, cache_dir=tmp_path, k_max=1, deterministic_time=0.7, windowed_budget=0)
    assert ctrl.result.cyclic.pph == c.pph  # from the cache
    ev = evaluate(ctrl, sc)
    assert ev.pph == pytest.approx(c.pph, abs=0.1 + sc.n_wpc / 10 + 1e-9)


def test_larger_k_are_abandoned_when_cp_sat_runs_out_below_the_heuristic() -> None:
    """Several AGVs: when a K's CP-SAT search runs out of its deterministic time below the heuristics' certified
    rate, the larger K (larger models, the same budget) are not run; after a K it finishes, they are."""
    said: list[str] = []
    budget = {"cache": False, "k_max": 3, "deterministic_time": 0.2, "windowed_budget": 0, "heuristic_steps": 20_000}
    res = solve(_generated("line-6", 2), progress=said.append, **budget)
    first, *rest = res.cyclic.per_k
    assert first.status in (KStatus.FEASIBLE, KStatus.UNKNOWN) and (first.pph or 0.0) < res.cyclic.pph
    assert res.cyclic.source.startswith("heuristic: ")
    assert [k.status for k in rest] == [KStatus.ABANDONED] * 2 and all(k.solve_s == 0 for k in rest)
    assert sum(m.startswith("K=") for m in said) == 1  # CP-SAT ran once
    # the fleet model's value (52.2) replays at the exact optimum, 50.0: below the relaxed model, which is no
    # failed certificate (a warning of its own only for a one-AGV mismatch), and the replayed value counts
    with warnings.catch_warnings():
        warnings.simplefilter("error", ReplayMismatch)
        small = solve(dataclasses.replace(resolve_scenario("tight-2wpc"), n_agv=2), **budget)
    c = small.cyclic
    assert c.replay is ReplayStatus.BELOW_MODEL and not c.replay.failed and "replays by route following" in c.message
    assert c.cpsat_pph == pytest.approx(52.17, abs=0.01) and c.replay_pph == c.pph == pytest.approx(50.0)
    assert small.cyclic.per_k[0].status is KStatus.OPTIMAL
    assert KStatus.ABANDONED not in [k.status for k in small.cyclic.per_k[1:]]


def test_best_heuristic_never_claims_above_the_bound() -> None:
    from mpcbench.bounds import simple_bounds

    sc = _generated("jobshop-6", 2)
    b = simple_bounds(sc)
    bound = min(b.machine, b.agv, b.wpc)
    h, log = best_heuristic(sc, bound, steps=100_000)
    assert h is not None and log
    assert 0 < h.pph <= bound * (1 + 1e-9)


def test_priority_rule_takes_only_valid_actions_and_follows_its_plan() -> None:
    """Random plans and pickup orders on a job shop with alternative machines: every decision is valid, a loaded
    AGV drops at its planned machine whenever that IB is valid, and an empty one takes a ready pickup over
    parking at a busy slot."""
    import random

    from mpcbench.baselines.optimum.heuristic import PriorityRule

    from mpcbench.sim import Cell

    sc = _generated("jobshop-6", 2)
    rng = random.Random(3)
    for _ in range(5):
        plan = tuple(tuple(rng.choice(op.machines) for op in p.ops) for p in sc.products)
        order = [0, *(2 + 2 * k for k in range(sc.n_machines))]
        rng.shuffle(order)
        rule = PriorityRule(plan, tuple(order))
        cell = Cell(sc)
        for _ in range(2_000):
            if cell.deadlock:
                break
            mask = cell.mask
            a = rule.choose(cell)
            assert mask[a]
            agv = cell.agvs[cell.requesting]
            if agv.load is not None and agv.load.done < len(plan[agv.load.type]):
                want = 1 + 2 * plan[agv.load.type][agv.load.done]
                assert a == want or not mask[want]
            elif agv.load is None:
                ready = [
                    x
                    for x in order
                    if mask[x]
                    and (x == 0 or len(cell.machines[(x - 2) // 2].ob) > len(cell.machines[(x - 2) // 2].ob_claimants))
                ]
                if ready:
                    assert a == ready[0]
            cell.step(a)


def test_rule_search_is_certified_deterministic_and_within_the_bound() -> None:
    from mpcbench.baselines.optimum.heuristic import rule_search

    from mpcbench.bounds import simple_bounds

    sc = _generated("line-12", 4)
    b = simple_bounds(sc)
    bound = min(b.machine, b.agv, b.wpc)
    h = rule_search(sc, seed=1, max_evals=6)
    assert h is not None and 0 < h.pph <= bound * (1 + 1e-9)
    cr = cycle_rate(sc, list(h.ramp_up), list(h.cycle))
    assert cr.rate == h.rate and (cr.period_s, cr.products) == (h.period_s, h.products)
    again = rule_search(sc, seed=1, max_evals=6)
    assert again is not None and (again.rate, again.cycle) == (h.rate, h.cycle)


def test_rule_search_stops_at_the_bound(monkeypatch) -> None:
    """On the 2-AGV line the first rule meets the bottleneck bound (72 PPH): no further rule is played."""
    from mpcbench.baselines.optimum import heuristic

    from mpcbench.scenario import resolve_scenario

    sc = resolve_scenario("line-4m-2agv")
    calls = []
    play = heuristic._rule_play

    def counting(*a, **k):
        calls.append(1)
        return play(*a, **k)

    monkeypatch.setattr(heuristic, "_rule_play", counting)
    h = heuristic.rule_search(sc, max_evals=50, bound_pph=72.0)
    assert h is not None and h.pph == pytest.approx(72.0) and len(calls) == 1
