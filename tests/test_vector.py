"""The vector env: many cells in one call, masks as a batch, same-step autoreset, periodic truncation with its
final observation, groups (a trainer's seeds), a pool of cells, and the registered id's ``make_vec``."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest

import mpcbench
from mpcbench.env import ModularProductionEnv
from mpcbench.env_options import EnvOptions
from mpcbench.families import generate
from mpcbench.vector import ModularProductionVectorEnv


def _first_valid(masks: np.ndarray) -> np.ndarray:
    return np.array([int(np.flatnonzero(m)[0]) for m in masks])


def test_make_vec_uses_the_vector_entry_point_and_stacks_the_masks() -> None:
    envs = gym.make_vec(mpcbench.ENV_ID, num_envs=3, scenario="paper-set-1")
    assert isinstance(envs, ModularProductionVectorEnv)
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, infos = envs.reset(seed=0)
    assert obs.shape == (3, 20) and envs.observation_space.shape == (3, 20)
    assert infos["action_mask"].shape == (3, 6) and infos["action_mask"].dtype == np.int8
    _, info1 = ModularProductionEnv("paper-set-1").reset(seed=0)
    assert (infos["action_mask"] == info1["action_mask"]).all()  # every sub-env starts from the empty cell
    assert (envs.action_masks() == infos["action_mask"].astype(bool)).all()
    # Gymnasium's own sync vector env of the same env still works
    sync = gym.make_vec(mpcbench.ENV_ID, num_envs=2, vectorization_mode="sync", scenario="paper-set-1")
    assert sync.reset(seed=0)[0].shape == (2, 20)


def test_steps_equal_the_single_envs_and_reset_deadlocks_in_the_same_step() -> None:
    """paper-set-3: random valid play deadlocks; each row is its own env's, a deadlocked row is the fresh cell."""
    n = 4
    envs = ModularProductionVectorEnv("paper-set-3", n)
    singles = [ModularProductionEnv("paper-set-3") for _ in range(n)]
    obs, infos = envs.reset(seed=[10 + i for i in range(n)])
    for i, env in enumerate(singles):
        o, _ = env.reset(seed=10 + i)
        assert (obs[i] == o).all()
    rng = np.random.default_rng(0)
    deadlocks = 0
    for _ in range(600):
        masks = infos["action_mask"]
        assert masks.any(axis=1).all()  # same-step autoreset: every row asks for an action
        assert (obs[:, 14:20] == masks).all()  # the valid-action bits of the observation
        acts = np.array([rng.choice(np.flatnonzero(m)) for m in masks])
        obs, rewards, terminated, truncated, infos = envs.step(acts)
        assert infos["valid"].all() and not truncated.any()
        for i, env in enumerate(singles):
            o, r, term, _, info = env.step(int(acts[i]))
            assert r == rewards[i] and term == terminated[i] and info["elapsed"] == infos["elapsed"][i]
            if term:
                assert infos["_final_obs"][i] and (infos["final_obs"][i] == o).all()
                o, info = env.reset()
            assert (obs[i] == o).all() and (infos["action_mask"][i] == info["action_mask"]).all()
        deadlocks += int(terminated.sum())
    assert deadlocks >= 2


def test_periodic_truncation_is_staggered_and_reports_the_final_observation() -> None:
    envs = ModularProductionVectorEnv("paper-set-1", 2, reset_every=4)
    obs, infos = envs.reset(seed=0)
    truncs = []
    for _ in range(8):
        before = obs.copy()
        obs, _, term, trunc, infos = envs.step(_first_valid(infos["action_mask"]))
        assert not term.any()
        truncs.append(trunc.tolist())
        for i in np.flatnonzero(trunc):
            assert infos["final_obs"][i].shape == before[i].shape
    # env 0 restarts every 4 steps, env 1 (staggered by half) first after 6, then every 4
    assert [t[0] for t in truncs] == [False, False, False, True, False, False, False, True]
    assert [t[1] for t in truncs] == [False, False, False, False, False, True, False, False]


def test_groups_are_staggered_alone_and_can_be_dropped_and_saved() -> None:
    """Two groups of two: each group restarts as a vector env of two would; dropping group 0 keeps group 1's
    state; a saved group goes on exactly where it stopped."""
    two = ModularProductionVectorEnv("paper-set-2", 4, reset_every=6, groups=2, copy=False)
    one = ModularProductionVectorEnv("paper-set-2", 2, reset_every=6, copy=False)
    two.reset(seed=[0, 1, 1000, 1001])
    one.reset(seed=[1000, 1001])
    for _ in range(5):
        a = _first_valid(two.masks)
        _, r2, _, t2, _ = two.step(a)
        _, r1, _, t1, _ = one.step(a[2:])
        assert (r2[2:] == r1).all() and (t2[2:] == t1).all()
    blob = two.group_state(1)
    two.keep_groups([1])
    assert two.num_envs == 2 and (two.observations == one.observations).all()
    copy = ModularProductionVectorEnv("paper-set-2", 2, reset_every=6, copy=False)
    copy.set_group_state(0, pickle.loads(pickle.dumps(blob)))
    for _ in range(7):
        a = _first_valid(one.masks)
        for envs in (two, copy):
            _, r, _, t, _ = envs.step(a)
        _, r1, _, t1, _ = one.step(a)
        assert (r == r1).all() and (t == t1).all()
        assert (two.observations == one.observations).all() and (copy.observations == one.observations).all()


def test_a_pool_of_cells_pads_the_rows_and_draws_cells_per_group() -> None:
    import tomllib

    from mpcbench.scenario import parse_scenario

    cells = [parse_scenario(tomllib.loads(generate("line-6", s)), file=f"line-6-seed{s}") for s in (1, 2)]
    cells.append(mpcbench.scenario.resolve_scenario("paper-set-1"))
    envs = ModularProductionVectorEnv(
        cells, 6, options=EnvOptions(action_features=True), reset_every=5, groups=2,
        pool_rngs=[np.random.default_rng(7), np.random.default_rng(8)],
    )  # fmt: skip
    obs, infos = envs.reset(seed=list(range(6)))
    A = max(sc.n_locations for sc in cells)
    assert obs["action_features"].shape[:2] == (6, A) and obs["present"].shape == (6, A)
    # sub-env j of each group starts on cell j
    assert obs["present"].sum(1).tolist() == [sc.n_locations for sc in cells] * 2
    seen = set()
    for _ in range(40):
        assert ((infos["action_mask"] > 0) <= (obs["present"] > 0)).all()  # padded rows are never valid
        obs, _, _, trunc, infos = envs.step(_first_valid(infos["action_mask"]))
        seen.update(obs["present"].sum(1).tolist())
        for i in np.flatnonzero(trunc):
            assert set(infos["final_obs"][i]) == {"action_features", "context", "present"}
    assert seen == {sc.n_locations for sc in cells}
    with pytest.raises(ValueError, match="action_features"):
        ModularProductionVectorEnv(cells, 2)
