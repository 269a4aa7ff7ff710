"""Property tests of mpcbench.relaxation: the coupled bounds are valid for every play and tighter.

Validity is checked against real plays (the four classical rules and random play) from the
empty cell. To stay fast the random-cell checks score short windows (the bound takes the
window as a parameter, and a short window stresses the boundary terms of its proof more
than the protocol's 10 h one); the bundled cells are scored with the full protocol.
"""

from __future__ import annotations

import tomllib

import pytest
from mpcbench.baselines.rules import (
    BottleneckFirstController,
    FifoController,
    LongestQueueController,
    NearestController,
    RandomController,
)

from mpcbench.bench import evaluate
from mpcbench.bounds import simple_bounds
from mpcbench.families import generate
from mpcbench.relaxation import fluid_bound, fluid_bound_pph, window_bound_pph
from mpcbench.scenario import Scenario, parse_scenario, resolve_scenario

RULES = (FifoController, BottleneckFirstController, NearestController, LongestQueueController)
PAPER_OPTIMA = {"paper-set-1": 72, "paper-set-2": 72, "paper-set-3": 36, "paper-set-4": 36, "paper-set-5": 72}
SHORT_WINDOWS = ((600, 4200), (300, 1500))  # (warmup, horizon) in seconds


def _cell(family: str, seed: int) -> Scenario:
    return parse_scenario(tomllib.loads(generate(family, seed)), f"{family}-seed{seed}")


def _plays(sc: Scenario, warmup: int, horizon: int, random_seeds: tuple[int, ...] = (0, 1)) -> dict[str, float]:
    out = {c.name: evaluate(c(sc), sc, warmup_s=warmup, horizon_s=horizon).pph for c in RULES}
    rnd = evaluate(RandomController(sc), sc, seeds=list(random_seeds), warmup_s=warmup, horizon_s=horizon)
    out.update({f"random-{r.seed}": r.pph for r in rnd.runs})
    return out


@pytest.mark.parametrize("family", ["line-6", "jobshop-6"])
def test_no_play_above_window_bound_on_random_6_station_cells(family: str) -> None:
    for seed in range(20):
        sc = _cell(family, 100 + seed)
        warmup, horizon = SHORT_WINDOWS[seed % 2]
        bound = window_bound_pph(sc, warmup, horizon)
        plays = _plays(sc, warmup, horizon)
        assert max(plays.values()) <= bound + 1e-9, (sc.name, warmup, horizon, bound, plays)


@pytest.mark.parametrize(("family", "seed"), [("line-12", 5), ("jobshop-12", 5), ("line-20", 5), ("jobshop-20", 5)])
def test_no_play_above_window_bound_on_larger_cells(family: str, seed: int) -> None:
    sc = _cell(family, seed)
    bound = window_bound_pph(sc, 600, 4200)
    plays = _plays(sc, 600, 4200, random_seeds=(0,))
    assert max(plays.values()) <= bound + 1e-9, (sc.name, bound, plays)


def test_full_protocol_window_bound_on_a_generated_cell() -> None:
    sc = _cell("jobshop-6", 0)
    bound = window_bound_pph(sc)
    best = max(evaluate(c(sc), sc).pph for c in RULES)
    assert best <= bound
    assert bound <= fluid_bound_pph(sc) + 1.0 + sc.n_wpc / 10 + 1e-6  # boundary terms stay small


@pytest.mark.parametrize("name", sorted(PAPER_OPTIMA))
def test_paper_cells_bounds_hold_and_are_tight(name: str) -> None:
    sc = resolve_scenario(name)
    fluid = fluid_bound_pph(sc)
    assert fluid >= PAPER_OPTIMA[name]
    assert fluid <= PAPER_OPTIMA[name] + 1e-3  # the paper cells are at their bottleneck: no slack left
    window = window_bound_pph(sc)
    for c in RULES:
        assert evaluate(c(sc), sc).pph <= window


@pytest.mark.parametrize("family", ["line-6", "jobshop-6", "line-12", "jobshop-12", "line-20", "jobshop-20"])
def test_fluid_bound_at_least_as_tight_as_simple_bounds(family: str) -> None:
    for seed in range(8):
        sc = _cell(family, seed)
        fb = fluid_bound(sc)
        assert fb.pph <= simple_bounds(sc).best * (1 + 1e-6) + 1e-6, sc.name
        assert 0 < fb.pph <= window_bound_pph(sc) + 0.1  # the window bound is floor(count) / 10
        assert max(fb.machine_util, fb.agv_util, fb.wpc_util) == pytest.approx(1.0, abs=1e-6)


def test_window_bound_tends_to_the_fluid_bound() -> None:
    sc = _cell("line-6", 0)
    short, long_ = window_bound_pph(sc, 600, 4200), window_bound_pph(sc)
    assert long_ <= short  # the boundary allowance is spread over a longer window
    assert long_ >= fluid_bound_pph(sc) - 0.1 - 1e-9  # never below the long-run rate, up to the floor
