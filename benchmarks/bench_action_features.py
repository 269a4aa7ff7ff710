"""Cost of the per-action feature block: env.step with and without ``action_features`` (docs/spec.md section 3.1).

Run: ``python -m pytest benchmarks/bench_action_features.py --benchmark-only -s``, or for a plain table of CPU
microseconds per step (``time.process_time``): ``python benchmarks/bench_action_features.py``. A trajectory of
random valid actions is recorded once with a seeded RNG and replayed on the unwrapped env, so the figure is the
cost of a step (observation, mask, info and, with the option, the feature block), not of choosing actions. The
cells are deterministic, so every replayed action is valid again.
"""

from __future__ import annotations

import time

import pytest
from trajectories import record, replay

from mpcbench.env import ModularProductionEnv
from mpcbench.scenario import resolve_scenario

N_STEPS = 5_000
CELLS = ("paper-set-1", "line-12-seed0", "line-20-seed0", "jobshop-20-seed0")


@pytest.mark.parametrize("scenario", CELLS)
@pytest.mark.parametrize("features", [False, True], ids=["flat", "action_features"])
def test_step_with_and_without_features(benchmark, scenario: str, features: bool) -> None:
    actions = record(scenario, N_STEPS)
    env = ModularProductionEnv(scenario, action_features=features)
    benchmark.pedantic(replay, args=(env, actions), rounds=3, iterations=1, warmup_rounds=1)
    us = 1e6 * benchmark.stats.stats.median / len(actions)
    benchmark.extra_info["us_per_step"] = us
    print(f"\n{scenario} {'action_features' if features else 'flat'}: {us:.1f} us/step")


def table() -> str:
    """CPU microseconds per step, flat and with the block, on each cell (best of 3 replays)."""
    lines = [
        "| cell | actions | flat us/step | with action_features us/step | extra us/step |",
        "|---|---|---|---|---|",
    ]
    for name in CELLS:
        actions = record(name, N_STEPS)
        us = []
        for features in (False, True):
            env = ModularProductionEnv(name, action_features=features)
            best = float("inf")
            for _ in range(3):
                c0 = time.process_time()
                replay(env, actions)
                best = min(best, time.process_time() - c0)
            us.append(1e6 * best / len(actions))
        n_loc = resolve_scenario(name).n_locations
        lines.append(f"| {name} | {n_loc} | {us[0]:.0f} | {us[1]:.0f} | {us[1] - us[0]:.0f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(table())
