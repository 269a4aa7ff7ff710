"""Simulator throughput on a generated 20-station, 4-AGV cell (the scale target).

Run: ``python -m pytest benchmarks/bench_scale.py --benchmark-only`` (add ``-s`` to
see the figures). Target: at least 50,000 steps/s on one core.

The cells are ``line-20`` and ``jobshop-20`` of :mod:`mpcbench.families` (seed 0,
fleet fixed at 4 AGVs). A trajectory of random valid actions is recorded once
with a seeded RNG; the benchmark replays it, on :class:`~mpcbench.sim.Cell`
directly and on the environment's unwrapped ``step`` (observation, mask and info
included). The generated cells are deterministic and deadlock-free, so every
replayed action is valid again and the figure is the cost of a step alone, not
of choosing actions.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from mpcbench.env import ModularProductionEnv
from mpcbench.families import generate
from mpcbench.scenario import Scenario, parse_scenario
from mpcbench.sim import Cell

N_STEPS = 20_000
TARGET_STEPS_PER_S = 50_000


def scenario(family: str) -> Scenario:
    """The 20-station cell of ``family`` (seed 0) with 4 AGVs."""
    return parse_scenario(tomllib.loads(generate(family, 0, n_agv=4)), file=f"{family} (generated)")


def record(sc: Scenario, n: int = N_STEPS, seed: int = 0) -> list[int]:
    """``n`` random valid actions from the empty cell, drawn with ``seed``."""
    cell = Cell(sc)
    rng = np.random.default_rng(seed)
    actions = []
    for _ in range(n):
        valid = [i for i, v in enumerate(cell.mask) if v]
        a = valid[int(rng.integers(len(valid)))]
        actions.append(a)
        cell.step(a)
    assert not cell.deadlock  # the families are deadlock-free by construction
    return actions


def replay_cell(cell: Cell, actions: list[int]) -> None:
    cell.reset()
    step = cell.step
    for a in actions:
        step(a)


def replay_env(env: ModularProductionEnv, actions: list[int]) -> None:
    env.reset(seed=0)
    step = env.step
    for a in actions:
        step(a)


@pytest.mark.parametrize("family", ["line-20", "jobshop-20"])
@pytest.mark.parametrize("target", ["cell", "env"])
def test_scale_steps(benchmark, family: str, target: str) -> None:
    sc = scenario(family)
    assert sc.n_machines == 20 and sc.n_agv == 4
    actions = record(sc)
    if target == "cell":
        benchmark.pedantic(replay_cell, args=(Cell(sc), actions), rounds=5, iterations=1, warmup_rounds=1)
    else:
        benchmark.pedantic(
            replay_env, args=(ModularProductionEnv(sc), actions), rounds=5, iterations=1, warmup_rounds=1
        )
    rate = len(actions) / benchmark.stats.stats.median
    benchmark.extra_info["steps_per_s"] = rate
    benchmark.extra_info["target_steps_per_s"] = TARGET_STEPS_PER_S
    print(
        f"\n{family} ({sc.n_machines} stations, {sc.n_agv} AGVs) {target}: {rate:,.0f} steps/s (target {TARGET_STEPS_PER_S:,})"
    )
