"""Decisions per second of the vector env against the env and the plain env of ``plain_cell_env.py``.

Run: ``python -m pytest benchmarks/bench_vector_env.py --benchmark-only``. One recorded trajectory of random valid
actions on paper-set-2 (no deadlocks there) is replayed on: the plain hand-written env (the yardstick), the env
with the paper's observation and with ``ppo``'s (timing and route blocks), its ``step_raw`` (no info dict), and the
vector env of 80 sub-envs (ten seeds' eight environments, as a batch of ``ppo`` trains them) with ``ppo``'s
observation, every sub-env playing the trajectory, on env objects and on the compiled cells. ``extra_info["decisions_per_s"]`` is the figure; the
experiment ``experiments/batched_seeds.py`` measures the same per CPU second beside the training times.
"""

from __future__ import annotations

import numpy as np
import pytest
from plain_cell_env import PlainCellEnv
from trajectories import record

from mpcbench.env import ModularProductionEnv
from mpcbench.vector import ModularProductionVectorEnv

SCENARIO = "paper-set-2"
N_STEPS = 10_000
PPO_OBS = {"extra_features": True, "route_features": True}


@pytest.fixture(scope="module")
def actions() -> list[int]:
    return [a for a in record(SCENARIO, N_STEPS) if a >= 0]


def _single(env, actions: list[int], raw: bool = False) -> None:
    env.reset(seed=0)
    step = env.step_raw if raw else env.step
    for a in actions:
        step(a)


@pytest.mark.parametrize(
    "kind", ["plain", "env-paper-obs", "env-ppo-obs", "step_raw-ppo-obs"], ids=lambda k: k.replace("_", "-")
)
def test_single_env(benchmark, actions: list[int], kind: str) -> None:
    env = {
        "plain": lambda: PlainCellEnv(),
        "env-paper-obs": lambda: ModularProductionEnv(SCENARIO),
        "env-ppo-obs": lambda: ModularProductionEnv(SCENARIO, **PPO_OBS),
        "step_raw-ppo-obs": lambda: ModularProductionEnv(SCENARIO, **PPO_OBS),
    }[kind]()
    benchmark.pedantic(_single, args=(env, actions, kind.startswith("step_raw")), rounds=5, iterations=1)
    rate = len(actions) / benchmark.stats.stats.median
    benchmark.extra_info["decisions_per_s"] = rate
    print(f"\n{kind}: {rate:,.0f} decisions/s")


@pytest.mark.parametrize("compiled", [False, True], ids=["env-objects", "compiled-cells"])
def test_vector_env_of_80(benchmark, actions: list[int], compiled: bool) -> None:
    """The vector env stepping env objects, and stepping the compiled cells (what the trainers step; compiled, or
    loaded from numba's cache, by a first step before the clock)."""
    n = 80
    envs = ModularProductionVectorEnv(SCENARIO, n, copy=False, compiled=compiled, **PPO_OBS)
    batch = np.repeat(np.asarray(actions[:2000])[:, None], n, axis=1)
    envs.reset(seed=[0] * n)
    envs.step(batch[0])

    def play() -> None:
        envs.reset(seed=[0] * n)
        for a in batch:
            envs.step(a)

    benchmark.pedantic(play, rounds=3, iterations=1)
    rate = len(batch) * n / benchmark.stats.stats.median
    benchmark.extra_info["decisions_per_s"] = rate
    print(f"\nvector env of {n} ({'compiled cells' if compiled else 'env objects'}): {rate:,.0f} decisions/s")
