"""env.step throughput with pre-drawn random valid actions (the speed target).

Run: ``python -m pytest benchmarks/bench_env.py --benchmark-only``. Target: at
least 200,000 steps/s on the unwrapped paper cell (one core). A trajectory of
random valid actions is recorded once with a seeded RNG; the benchmark replays
it (the cell is deterministic, so every replayed action is valid again), so the
figure is the cost of ``step`` alone, not of choosing actions.
"""

from __future__ import annotations

import gymnasium as gym
import pytest
from trajectories import record, replay

import mpcbench  # noqa: F401  (registers the env)

N_STEPS = 20_000


@pytest.mark.parametrize("scenario", ["paper-set-1", "line-4m-2agv"])
@pytest.mark.parametrize("wrapped", [False, True], ids=["unwrapped", "gym.make"])
def test_env_step(benchmark, scenario: str, wrapped: bool) -> None:
    try:
        actions = record(scenario, N_STEPS)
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
