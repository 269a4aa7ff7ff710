"""Recorded trajectories of random valid actions, shared by the env benchmarks.

A trajectory is drawn once with a seeded RNG and then replayed: the cells are deterministic, so every
replayed action is valid again, and a benchmark times ``step`` alone, not the choice of actions.
"""

from __future__ import annotations

import numpy as np

from mpcbench.env import ModularProductionEnv


def record(scenario: str, n: int, seed: int = 0) -> list[int]:
    """``n`` random valid actions from the empty cell (a reset after a deadlock is marked -1)."""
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


def replay(env: ModularProductionEnv, actions: list[int]) -> None:
    """Play ``actions`` on ``env`` from a reset with seed 0 (-1: reset again)."""
    env.reset(seed=0)
    step, reset = env.step, env.reset
    for a in actions:
        if a < 0:
            reset(seed=0)
        else:
            step(a)
