"""The potential certificate (:mod:`mpcbench.certificate`): a bound over every reachable state, never below the
exact optimum or any play; the fluid bound's value at one decision per block; the sampled form says it is none."""

from __future__ import annotations

import dataclasses
import json
import math
import random
import tomllib
from pathlib import Path

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from mpcbench.baselines.optimum.exact import exact_optimum, max_cycle_ratio
from reference_sim import random_scenario_dict

from mpcbench.certificate import (
    StateFeatures,
    certificate,
    certificate_of_graph,
    full_graph,
    one_step_certificate,
    sampled_certificate,
)
from mpcbench.controllers import CLASSICAL, make_controller
from mpcbench.families import generate
from mpcbench.relaxation import fluid_bound_pph
from mpcbench.scenario import parse_scenario, resolve_scenario
from mpcbench.sim import Cell


def _two_agvs(name: str):
    return dataclasses.replace(resolve_scenario(name), n_agv=2)


def test_tight_cell_is_closed_to_its_exact_optimum():
    # tight-2wpc with two AGVs: fluid 54.14, exact 50.0 (21 states); any k closes the gap with these features
    sc = _two_agvs("tight-2wpc")
    c = certificate(sc, k=4)
    assert c.status == "valid" and c.states == 21
    assert fluid_bound_pph(sc) > 54
    assert 50.0 <= c.pph <= 50.0 + 1e-4
    assert c.window_pph is not None and c.window_pph >= 50.0


def test_longer_blocks_tighten_and_stay_above_the_exact_optimum():
    # onebuf-3wpc (one AGV, 801 states), measured: exact 55.10, fluid 61.02, k = 1 65.92, k = 4 58.48
    sc = resolve_scenario("onebuf-3wpc")
    cg, g = full_graph(sc, 5_000)
    exact = 3600 * float(max_cycle_ratio(g.n_states, g.src, g.dst, g.elapsed, g.dropped).ratio)
    one = certificate_of_graph(cg, k=1)
    four = certificate_of_graph(cg, k=4)
    assert exact <= four.pph < min(one.pph, fluid_bound_pph(sc)) - 2
    assert four.lp_pph <= four.pph and four.rounds >= 2 and four.block_s > 0


def test_out_of_budget_gives_no_bound():
    c = certificate(resolve_scenario("paper-set-2"), max_states=1000)
    assert c.status == "out of budget" and c.pph is None and c.window_pph is None


def test_sampled_certificate_is_flagged_as_no_bound():
    sc = _two_agvs("onebuf-3wpc")
    cell = Cell(sc)
    rule = make_controller("fifo", sc)
    pool = []
    for i in range(300):
        cell.advance(rule.choose(cell.view, cell.mask))
        if i % 20 == 0:
            pool.append(cell.clone())
    c = sampled_certificate(sc, pool, k=3, rounds=20)
    assert c.status == "sampled" and "not a bound" in c.message
    assert 0 < c.roots <= len(pool) and c.states > c.roots


def test_features_are_a_function_of_the_state_key():
    sc = _two_agvs("reentrant-3m")
    feats = StateFeatures(sc)
    seen: dict[tuple, tuple] = {}
    rng = random.Random(3)
    cell = Cell(sc)
    for _ in range(400):
        key = cell.state_key()
        f = feats(cell)
        assert seen.setdefault(key, (tuple(f[0]), tuple(f[1]))) == (tuple(f[0]), tuple(f[1]))
        cell.advance(rng.choice([a for a, v in enumerate(cell.mask) if v]))
    assert len(seen) > 50


def _plays(sc, steps: int, seed: int):
    """Each classical rule's play and a random valid play from the empty cell: (name, seconds, products)."""
    rng = random.Random(seed)
    for name in CLASSICAL:
        rule = None if name == "random" else make_controller(name, sc)
        cell = Cell(sc)
        for _ in range(steps):
            if cell.deadlock:
                break
            valid = [a for a, v in enumerate(cell.mask) if v]
            cell.advance(rng.choice(valid) if rule is None else rule.choose(cell.view, cell.mask))
        yield name, cell.time, cell.finished


# derandomized: the same cells every run, so that CI's time is the same every run (a random draw once met a cell,
# seed 1105148 with k = 1, whose master LP ran for minutes)
@settings(max_examples=15, deadline=None, database=None, derandomize=True)
@given(st.integers(min_value=0, max_value=2**32 - 1), st.integers(min_value=1, max_value=3))
def test_never_below_the_exact_optimum_nor_any_play_on_random_cells(cell_seed, k):
    sc = parse_scenario(random_scenario_dict(random.Random(cell_seed)))
    built = full_graph(sc, 1000)
    assume(built is not None)
    cg, g = built
    exact = 3600 * float(max_cycle_ratio(g.n_states, g.src, g.dst, g.elapsed, g.dropped).ratio)
    c = certificate_of_graph(cg, k=k, rounds=15)
    assert c.status == "valid"
    assert c.pph >= exact - 1e-9
    # the finite form: a play of t seconds from the empty cell drops at most rate t + range(Phi) + n_agv (k + 1)
    for name, seconds, products in _plays(sc, 2000, cell_seed):
        assert products <= c.pph / 3600 * seconds + c.potential_range + sc.n_agv * (k + 1) + 1e-6, name


def test_one_decision_lp_solved_whole_is_no_weaker_than_its_rounds_and_no_lower_than_the_optimum():
    sc = resolve_scenario("onebuf-3wpc")
    cg, g = full_graph(sc, 5_000)
    exact = 3600 * float(max_cycle_ratio(g.n_states, g.src, g.dst, g.elapsed, g.dropped).ratio)
    whole = one_step_certificate(cg)
    rounds = certificate_of_graph(cg, k=1)
    assert whole.status == "valid" and whole.k == 1 and whole.constraints == len(cg.src)
    assert exact <= whole.pph <= rounds.pph + 1e-3  # the same LP; its solver tolerance is added back
    assert whole.lp_pph <= whole.pph and whole.window_pph >= exact


def _two_types(family: str, seed: int, sequence: list[str]):
    """A generated cell with its release sequence replaced and two WPCs (a graph of a few thousand states)."""
    data = tomllib.loads(generate(family, seed, wpcs="binding", max_wpcs=3))
    data["release_sequence"] = sequence
    data["cell"]["n_wpc"] = 2
    return parse_scenario(data, f"{family} seed {seed}, {sequence}")


@pytest.mark.parametrize(
    "family,seed,sequence",
    [("line-5", 3, ["P2", "P1"]), ("line-5", 3, ["P1", "P2", "P2"]), ("jobshop-5", 6, ["P1", "P2", "P2"])],
)
def test_one_decision_certificate_holds_two_types_to_their_mix(family, seed, sequence):
    # without the open claims by type the potential let the cell pick more of the cheaper type than the release
    # sequence gives (measured 40.76, 40.23 and 37.64 against fluid bounds of 36.46, 32.73 and 35.12)
    sc = _two_types(family, seed, sequence)
    cg, g = full_graph(sc, 20_000)
    exact = 3600 * float(max_cycle_ratio(g.n_states, g.src, g.dst, g.elapsed, g.dropped).ratio)
    one = one_step_certificate(cg)
    assert exact - 1e-9 <= one.pph <= fluid_bound_pph(sc) + 1e-3
    warm = certificate_of_graph(cg, k=4, rounds=3)
    assert exact - 1e-9 <= warm.pph <= one.pph + 1e-3  # the rounds start at the one-decision point


@settings(max_examples=10, deadline=None, database=None, derandomize=True)
@given(st.integers(min_value=0, max_value=2**32 - 1))
def test_one_decision_certificate_never_below_the_optimum_nor_any_play_on_random_cells(cell_seed):
    sc = parse_scenario(random_scenario_dict(random.Random(cell_seed)))
    built = full_graph(sc, 1000)
    assume(built is not None)
    cg, g = built
    exact = 3600 * float(max_cycle_ratio(g.n_states, g.src, g.dst, g.elapsed, g.dropped).ratio)
    c = one_step_certificate(cg)
    assert c.status == "valid" and c.pph >= exact - 1e-9
    for name, seconds, products in _plays(sc, 2000, cell_seed):
        assert products <= c.pph / 3600 * seconds + c.potential_range + sc.n_agv * 2 + 1e-6, name


@pytest.mark.parametrize("name", ["tight-2wpc", "onebuf-3wpc", "reentrant-3m"])
def test_one_agv_cells_with_an_exact_optimum(name):
    sc = resolve_scenario(name)
    ex = exact_optimum(sc)
    c = certificate(sc, k=3, rounds=30)
    assert c.status == "valid" and not math.isinf(c.pph)
    assert ex.pph <= c.pph


_GROUND = Path(__file__).resolve().parent.parent / "experiments/results/exact-optimum-where-the-wpcs-bind/cells.json"


def _ground_truth() -> list[dict]:
    return [r for r in json.loads(_GROUND.read_text()).values() if r.get("exact_pph") is not None]


def test_committed_ground_truth_has_twenty_exact_cells_and_no_bound_below_them():
    # the committed ground truth (experiments/exact_where_the_wpcs_bind.py): the fluid bound and every
    # certificate at or above each exact optimum; a cyclic schedule of solve's search never above it
    rows = _ground_truth()
    assert len(rows) >= 20
    for r in rows:
        assert r["fluid_pph"] >= r["exact_pph"] - 1e-9, r["cell"]
        for k, c in r.get("certificate", {}).items():
            assert c["status"] == "valid" and c["pph"] >= r["exact_pph"] - 1e-9, (r["cell"], k)
        if r.get("solve_cyclic_pph") is not None:
            assert r["solve_cyclic_pph"] <= r["exact_pph"] + 1e-6, r["cell"]


def test_a_ground_truth_row_is_reproduced_and_the_certificate_stays_above_it():
    r = min(_ground_truth(), key=lambda r: r["states"])
    sc = parse_scenario(tomllib.loads(generate(r["family"], r["seed"], wpcs="binding", max_wpcs=r["n_wpc"])))
    assert sc.n_wpc == r["n_wpc"]
    ex = exact_optimum(sc, max_states=r["states"])
    assert ex is not None and ex.pph == pytest.approx(r["exact_pph"], abs=1e-9)
    assert fluid_bound_pph(sc) == pytest.approx(r["fluid_pph"], abs=1e-6)
    c = certificate(sc, max_states=r["states"], k=2, rounds=15)
    assert c.status == "valid" and c.states == r["states"] and c.pph >= ex.pph
