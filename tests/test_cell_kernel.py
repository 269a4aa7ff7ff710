"""The compiled cells (:mod:`mpcbench.cell_kernel`) against the simulator and the env, step for step.

Random cells (``reference_sim.random_scenario_dict``: re-entrant routes, alternative machines, several AGVs,
caps, zero times, handling times) and the bundled deterministic ones, with every observation and mask option
the kernel covers, played with random actions (invalid ones too, and deadlocks): every observation, mask handed
out, reward, elapsed seconds, products dropped, validity and termination equal the env's. The vector env with
and without the kernel gives the same batches, infos, truncations and final observations, keeps the same
groups and resumes a group from its saved state.
"""

from __future__ import annotations

import itertools
import pickle
import random

import numpy as np
import pytest
from reference_sim import random_scenario_dict

from mpcbench.cell_kernel import CellBatch, covers
from mpcbench.env import ModularProductionEnv
from mpcbench.env_options import EnvOptions
from mpcbench.scenario import parse_scenario, resolve_scenario
from mpcbench.vector import ModularProductionVectorEnv

OPTIONS = [
    EnvOptions(
        **dict(zip(("extra_features", "route_features", "ready_first", "least_loaded_drops"), flags, strict=True))
    )
    for flags in itertools.product((False, True), repeat=4)
]
BUNDLED = ["paper-set-1", "paper-set-3", "flex-alt", "mix-2types", "line-4m-2agv", "reentrant-3m", "line-12-seed0"]


def _random_cell(seed: int):
    rng = random.Random(seed)
    doc = random_scenario_dict(rng, zero_times=seed % 3 == 0)
    if seed % 4 == 1:
        doc["transport"]["load_time"] = rng.randint(0, 3)
        doc["transport"]["unload_time"] = rng.randint(0, 3)
    return parse_scenario(doc)


def _play(sc, options: EnvOptions, steps: int, seed: int) -> int:
    """Random play of the env and a one-cell batch side by side; the number of deadlocks met."""
    env = ModularProductionEnv(sc, **options.env_kwargs())
    obs, _ = env.reset(seed=0)
    batch = CellBatch(sc, 1, options, env.observation_space.shape[0], 30.0, -100.0, 0, [0])
    batch.reset()
    rng = np.random.default_rng(seed)
    deadlocks = 0
    for t in range(steps):
        assert np.array_equal(batch.obs[0], obs), (sc.name, options, t)
        assert np.array_equal(batch.masks[0], env.mask), (sc.name, options, t)
        valid = np.flatnonzero(env.mask)
        a = int(rng.choice(valid)) if valid.size and rng.random() < 0.9 else int(rng.integers(-1, sc.n_locations + 1))
        obs, reward, term, elapsed, ok, dropped = env.step_raw(a)
        rewards, el, oks, drops, terms, ended, final = batch.step(np.array([a]))
        assert (rewards[0], el[0], oks[0], drops[0], terms[0]) == (reward, elapsed, ok, dropped, term), (sc.name, t)
        assert ended[0] == term
        if term:
            deadlocks += 1
            assert np.array_equal(final[0], obs)
            obs, _ = env.reset()
    return deadlocks


@pytest.mark.parametrize("cell_seed", range(40))
def test_random_cells_step_for_step(cell_seed: int) -> None:
    sc = _random_cell(cell_seed)
    for options in OPTIONS[cell_seed % 4 :: 4]:
        _play(sc, options, 400, cell_seed)


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_cells_step_for_step(name: str) -> None:
    sc = resolve_scenario(name)
    for k, options in enumerate(OPTIONS[::5]):
        _play(sc, options, 1500, k)


def test_deadlocks_are_met_and_reset() -> None:
    """paper-set-3 deadlocks under random play: the kernel terminates and restarts as the env does."""
    assert _play(resolve_scenario("paper-set-3"), EnvOptions(), 3000, 0) > 0


def test_covers_deterministic_flat_observations_only() -> None:
    assert covers(resolve_scenario("paper-set-2"), EnvOptions(extra_features=True, ready_first=True))
    assert not covers(resolve_scenario("paper-set-1-noise"), EnvOptions())
    assert not covers(resolve_scenario("paper-set-2"), EnvOptions(action_features=True))
    assert not covers(resolve_scenario("paper-set-2"), EnvOptions(machine_up=True))
    with pytest.raises(ValueError, match="compiled=True"):
        ModularProductionVectorEnv("paper-set-1-noise", 2, compiled=True)


def _vector_pair(name: str, n: int, **kw):
    both = [ModularProductionVectorEnv(name, n, compiled=c, copy=True, **kw) for c in (True, False)]
    assert both[0].kernel is not None and both[1].kernel is None
    return both


def _same_step(a, b, actions) -> None:
    out_a, out_b = a.step(actions), b.step(actions)
    for x, y in zip(out_a[:4], out_b[:4], strict=True):
        assert np.array_equal(x, y)
    ia, ib = out_a[4], out_b[4]
    assert set(ia) == set(ib)
    for key in ia:
        if key == "final_obs":
            assert [r is None for r in ia[key]] == [r is None for r in ib[key]]
            for r, s in zip(ia[key], ib[key], strict=True):
                assert r is None or np.array_equal(r, s)
        else:
            assert np.array_equal(ia[key], ib[key]) and ia[key].dtype == ib[key].dtype, key


def test_vector_env_compiled_or_not_gives_the_same_batches() -> None:
    """Groups, staggered truncations every 7 steps, deadlocks, a group dropped, a group saved and restored."""
    opts = {"extra_features": True, "route_features": True, "ready_first": True}
    a, b = _vector_pair("paper-set-3", 6, reset_every=7, groups=3, **opts)
    oa, ia = a.reset(seed=0)
    ob, ib = b.reset(seed=0)
    assert np.array_equal(oa, ob) and np.array_equal(ia["action_mask"], ib["action_mask"])
    assert a.single_observation_space == b.single_observation_space
    rng = np.random.default_rng(0)
    for t in range(300):
        masks = a.action_masks()
        acts = np.array([int(rng.choice(np.flatnonzero(m))) if rng.random() < 0.95 else 0 for m in masks])
        _same_step(a, b, acts)
        if t == 100:
            a.keep_groups([2, 0])
            b.keep_groups([2, 0])
    # group 1 saved and continued in a fresh batch: the same steps as in the batch it was saved from
    saved = a.group_state(1)
    fresh = ModularProductionVectorEnv("paper-set-3", 4, compiled=True, reset_every=7, groups=2, **opts)
    fresh.reset(seed=1)
    fresh.set_group_state(1, saved)
    for _ in range(30):
        acts = np.array([int(np.flatnonzero(m)[0]) for m in a.action_masks()])
        ra, rf = a.step(acts), fresh.step(acts)
        assert np.array_equal(ra[0][2:], rf[0][2:]) and np.array_equal(ra[1][2:], rf[1][2:])
        assert np.array_equal(ra[4]["action_mask"][2:], rf[4]["action_mask"][2:])


def test_a_saved_group_of_the_other_kind_is_refused() -> None:
    a, b = _vector_pair("paper-set-2", 2)
    a.reset(seed=0)
    b.reset(seed=0)
    with pytest.raises(ValueError, match="does not fit"):
        a.set_group_state(0, b.group_state(0))
    with pytest.raises(ValueError, match="does not fit"):
        b.set_group_state(0, a.group_state(0))
    assert pickle.loads(a.group_state(0))[0] == "compiled"
