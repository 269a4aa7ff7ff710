"""Vector environments of the registered id, with their action masks.

``gymnasium.make_vec("mpcbench/ModularProduction-v0", num_envs=N, vectorization_mode="sync",
scenario=...)`` works as for any registered environment; the masks come out in two
equivalent ways:

* ``infos["action_mask"]``: gymnasium stacks the int8 mask of every
  sub-environment into an ``(N, n_actions)`` array (``infos["_action_mask"]`` says
  which rows are set; after ``reset`` and ``step`` all are);
* ``vec_env.call("action_masks")``: a tuple of the sub-environments' masks, which
  :func:`action_masks` stacks.

Gymnasium's default autoreset mode is ``NEXT_STEP``: when a sub-environment
terminates (a deadlock: its mask row is all zero, ``infos["deadlock"]`` is True),
the *next* ``step`` resets it and ignores its action; the mask row then is the
one of the fresh cell. An all-zero row therefore means "any action, it is
ignored", not "no agent may act".
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ..env import ENV_ID

__all__ = ["action_masks", "make_vec"]


def make_vec(
    scenario: Any = "paper-set-1", num_envs: int = 4, vectorization_mode: str = "sync", **env_kwargs: Any
) -> gym.vector.VectorEnv:
    """``gymnasium.make_vec`` of ``mpcbench/ModularProduction-v0`` for ``scenario`` (a name, path or Scenario)."""
    import mpcbench  # noqa: F401  (registers the id)

    return gym.make_vec(
        ENV_ID, num_envs=num_envs, vectorization_mode=vectorization_mode, scenario=scenario, **env_kwargs
    )


def action_masks(vec_env: gym.vector.VectorEnv) -> np.ndarray:
    """The masks of all sub-environments as an ``(N, n_actions)`` bool array (from each env's ``action_masks()``)."""
    return np.stack(vec_env.call("action_masks")).astype(bool)
