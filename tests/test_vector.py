"""Vector environments: ``gymnasium.make_vec`` with the registered id, masks included."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import mpcbench
from mpcbench.adapters.vector import action_masks, make_vec
from mpcbench.env import ModularProductionEnv


def test_make_vec_masks_are_stacked_in_infos() -> None:
    envs = gym.make_vec(mpcbench.ENV_ID, num_envs=3, vectorization_mode="sync", scenario="paper-set-1")
    obs, infos = envs.reset(seed=0)
    assert obs.shape == (3, 20)
    assert infos["action_mask"].shape == (3, 6) and infos["action_mask"].dtype == np.int8
    assert infos["_action_mask"].all()
    single = ModularProductionEnv("paper-set-1")
    _, info1 = single.reset(seed=0)
    assert (infos["action_mask"] == info1["action_mask"]).all()  # every sub-env starts from the empty cell
    assert (action_masks(envs) == infos["action_mask"].astype(bool)).all()
    envs.close()


def test_masks_follow_each_sub_env_through_deadlocks_and_autoreset() -> None:
    """paper-set-3: random valid play deadlocks; the masks in infos stay those of each sub-env."""
    envs = make_vec("paper-set-3", num_envs=4)
    obs, infos = envs.reset(seed=1)
    rng = np.random.default_rng(0)
    deadlocks = 0
    pending_reset = np.zeros(4, dtype=bool)
    for _ in range(600):
        masks = infos["action_mask"]
        assert (action_masks(envs) == masks.astype(bool)).all()
        assert (obs[:, 14:20] == masks).all()  # the valid-action bits of the observation
        acts = np.array([rng.choice(np.flatnonzero(m)) if m.any() else 0 for m in masks])
        assert (masks.any(axis=1) | pending_reset).all()  # all-zero only for a sub-env that just deadlocked
        obs, rewards, terminated, truncated, infos = envs.step(acts)
        assert infos["valid"].all()  # never an invalid action: the masks are right
        deadlocks += int(terminated.sum())
        assert (infos["deadlock"] == terminated).all()
        pending_reset = terminated
    assert deadlocks >= 2
    envs.close()
