"""env.step throughput with pre-drawn random valid actions (the speed target).

Run: ``python -m pytest benchmarks/bench_env.py --benchmark-only``. Target: at
least 200,000 steps/s on the unwrapped paper cell (one core). A trajectory of
random valid actions is recorded once with a seeded RNG; the benchmark replays
it (the cell is deterministic, so every replayed action is valid again), so the
figure is the cost of ``step`` alone, not of choosing actions.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import mpcbench  # noqa: F401  (registers the env)
from mpcbench.env import ModularProductionEnv

N_STEPS = 20_000


def record(scenario: str, n: int = N_STEPS, seed: int = 0) -> list[int]:
    """Random valid actions from the empty cell (a reset after a deadlock is marked -1)."""
    env = ModularProductionEnv(scenario)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    actions = []
    for _ in range(n):
        valid = np.flatnonzero(env.cell.mask)
        a = int(valid[rng.integers(len(valid))])
        actions.append(a)
        _, _, term, _, _ = env.step(a)
        if term:
            actions.append(-1)
            env.reset(seed=seed)
    return actions


def replay(env, actions: list[int]) -> None:
    env.reset(seed=0)
    step, reset = env.step, env.reset
    for a in actions:
        if a < 0:
            reset(seed=0)
        else:
            step(a)


@pytest.mark.parametrize("scenario", ["paper-set-1", "line-4m-2agv"])
@pytest.mark.parametrize("wrapped", [False, True], ids=["unwrapped", "gym.make"])
def test_env_step(benchmark, scenario: str, wrapped: bool) -> None:
    try:
        actions = record(scenario)
    except Exception as e:  # the 4-machine cell may not be bundled yet
        pytest.skip(str(e))
    env = (
        gym.make(mpcbench.ENV_ID, scenario=scenario)
        if wrapped
        else gym.make(mpcbench.ENV_ID, scenario=scenario).unwrapped
    )
    benchmark.pedantic(replay, args=(env, actions), rounds=5, iterations=1, warmup_rounds=1)
    steps = sum(1 for a in actions if a >= 0)
    benchmark.extra_info["steps_per_s"] = steps / benchmark.stats.stats.median
    print(f"\n{scenario} {'gym.make' if wrapped else 'unwrapped'}: {steps / benchmark.stats.stats.median:,.0f} steps/s")
