"""Property tests of the coupled bounds (mpcbench.relaxation): valid for every play, on every family.

* On 20 random generated cells of each family no play of a classical rule or of random play
  scores above ``window_bound_pph`` over the same window. The window is shorter than the
  protocol's (the bound takes it as a parameter and its proof holds for any window from the
  empty cell); a short window stresses the boundary terms of the proof. To stay fast each
  cell of the larger families gets one rule (the four in turn over the seeds) and one
  random play.
* The windowed best-known search (a suite controller too) stays below the window bound of
  the full protocol.
* ``fluid_bound_pph`` is never below a certified long-run rate: the exact optimum of the small
  one-AGV cells (``exact_optimum``, a few hundred states; the paper cells' proven optima are
  checked in tests/test_relaxation.py).
"""

from __future__ import annotations

import tomllib

import pytest
from mpcbench.baselines.optimum.exact import exact_optimum
from mpcbench.baselines.optimum.windowed import windowed_search
from mpcbench.baselines.rules import (
    BottleneckFirstController,
    FifoController,
    LongestQueueController,
    NearestController,
    RandomController,
)

from mpcbench.bench import evaluate
from mpcbench.bounds import simple_bounds
from mpcbench.families import FAMILIES, generate
from mpcbench.relaxation import fluid_bound_pph, window_bound_pph
from mpcbench.scenario import Scenario, parse_scenario, resolve_scenario

RULES = (FifoController, BottleneckFirstController, NearestController, LongestQueueController)
CELLS_PER_FAMILY = 20
WINDOW = (600, 4200)  # (warmup, horizon) seconds: a one-hour window after ten minutes
SMALL_ONE_AGV = ("tight-2wpc", "onebuf-3wpc", "reentrant-3m")  # exact optimum in well under a second


def _cell(family: str, seed: int) -> Scenario:
    return parse_scenario(tomllib.loads(generate(family, seed)), f"{family}-seed{seed}")


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_no_rule_or_random_play_above_the_window_bound(family: str) -> None:
    warmup, horizon = WINDOW
    for i in range(CELLS_PER_FAMILY):
        sc = _cell(family, 200 + i)
        bound = window_bound_pph(sc, warmup, horizon)
        rule = RULES[i % len(RULES)]
        plays = {rule.name: evaluate(rule(sc), sc, warmup_s=warmup, horizon_s=horizon).pph}
        rnd = evaluate(RandomController(sc), sc, seeds=[i], warmup_s=warmup, horizon_s=horizon)
        plays["random"] = rnd.runs[0].pph
        assert max(plays.values()) <= bound + 1e-9, (sc.name, bound, plays)
        assert plays[rule.name] > 0, sc.name  # a rule that finishes nothing would check nothing


def test_windowed_search_below_the_window_bound() -> None:
    sc = _cell("line-6", 0)
    best = windowed_search(sc, budget=5)
    assert 0 < best.pph <= window_bound_pph(sc), (best.pph, best.source)


@pytest.mark.parametrize("name", SMALL_ONE_AGV)
def test_fluid_bound_at_least_the_exact_optimum_of_small_one_agv_cells(name: str) -> None:
    sc = resolve_scenario(name)
    exact = exact_optimum(sc, max_states=20_000)
    assert exact is not None, name
    assert fluid_bound_pph(sc) >= exact.pph
    assert window_bound_pph(sc) >= exact.pph - 0.1  # the windowed count of a steady play, up to its step


def test_one_agv_return_tightens_the_bound() -> None:
    """With one AGV a product waits for the AGV to come back (docs/bounds.md): the bound is below
    every simple bound on the two-WPC cell, where the WPC cycle alone binds."""
    sc = resolve_scenario("tight-2wpc")
    assert fluid_bound_pph(sc) < simple_bounds(sc).best - 1.0
