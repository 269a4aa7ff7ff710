"""Copying ``info`` shares the live view and copies no cell (docs/spec.md section 7), and the plain env of
``benchmarks/bench_sb3_rollout.py`` is the same cell as ours.

Vector envs copy the infos at every step (SB3's ``DummyVecEnv`` deep-copies them): a copy of the view must be
the view itself, while copies of the cell itself (``Cell.clone``, a deep copy or a pickle of the env) still get
a view of their own cell.
"""

from __future__ import annotations

import copy
import importlib.util
import pickle
from pathlib import Path

import numpy as np
import pytest

from mpcbench.env import ModularProductionEnv
from mpcbench.sim import Cell

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def _first_valid(info: dict) -> int:
    return int(np.flatnonzero(info["action_mask"])[0])


def _stepped(n: int = 5) -> tuple[ModularProductionEnv, dict]:
    env = ModularProductionEnv("paper-set-2")
    _, info = env.reset(seed=0)
    for _ in range(n):
        *_, info = env.step(_first_valid(info))
    return env, info


def _plain_env_class():
    spec = importlib.util.spec_from_file_location("plain_cell_env", BENCHMARKS / "plain_cell_env.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.PlainCellEnv


# -- the view is shared, not copied ------------------------------------------------------------------------


def test_a_copy_of_the_view_is_the_view() -> None:
    _, info = _stepped()
    view = info["view"]
    assert copy.copy(view) is view
    assert copy.deepcopy(view) is view


def test_deepcopy_of_info_keeps_the_live_view(monkeypatch: pytest.MonkeyPatch) -> None:
    env, info = _stepped()

    def no_cell_copy(self, memo):
        raise AssertionError("deepcopy of info copied the cell")

    monkeypatch.setattr(Cell, "__deepcopy__", no_cell_copy, raising=False)
    info2 = copy.deepcopy(info)
    monkeypatch.undo()
    assert info2["view"] is info["view"]
    assert info2["time"] == info["time"] and np.array_equal(info2["action_mask"], info["action_mask"])
    assert info2["action_mask"] is not info["action_mask"]  # the small array is copied as usual
    later = info
    for _ in range(5):
        *_, later = env.step(_first_valid(later))
    assert later["time"] > info["time"]
    assert info2["view"].time == later["time"]  # live: it shows the cell now, not when it was copied
    assert info2["view"].finished == later["finished"]


def test_dummy_vec_env_infos_hold_the_live_views() -> None:
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    vec = DummyVecEnv([lambda: ModularProductionEnv("paper-set-2"), lambda: ModularProductionEnv("paper-set-3")])
    vec.reset()
    for _ in range(3):
        actions = np.array([int(np.flatnonzero(m)[0]) for m in vec.env_method("action_masks")])
        _, _, _, infos = vec.step(actions)
        for env, info in zip(vec.envs, infos, strict=True):
            view = env.unwrapped.cell.view
            assert info["view"] is view
            assert view.time == info["time"]


# -- copies of the cell still get their own view ----------------------------------------------------------


def _diverges(env: ModularProductionEnv, other: ModularProductionEnv) -> None:
    """``other`` is an independent copy of ``env``: it has its own view, of its own cell."""
    assert other.cell is not env.cell and other.cell.view is not env.cell.view
    t = env.cell.view.time
    _, _, _, _, info = other.step(_first_valid({"action_mask": other.action_masks()}))
    assert info["view"] is other.cell.view and info["view"].time == info["time"] > t
    assert env.cell.view.time == t  # the original did not move


def test_deepcopy_of_the_env_copies_its_view_with_the_cell() -> None:
    env, _ = _stepped()
    _diverges(env, copy.deepcopy(env))


def test_pickled_env_gets_a_view_of_its_own_cell() -> None:
    env, _ = _stepped()
    _diverges(env, pickle.loads(pickle.dumps(env)))


def test_clone_gets_a_view_of_the_clone() -> None:
    env, _ = _stepped()
    clone = env.cell.clone()
    assert clone.view is not env.cell.view
    t = env.cell.view.time
    clone.step(clone.mask.index(1))
    assert clone.view.time == clone.time > t
    assert env.cell.view.time == t
    deep = copy.deepcopy(env.cell)
    assert deep.view is not env.cell.view
    deep.step(deep.mask.index(1))
    assert deep.view.time == deep.time > t


# -- the benchmark's plain env is the same cell -------------------------------------------------------------


@pytest.mark.parametrize("scenario", ["paper-set-2", "paper-set-3"])
def test_plain_env_is_the_same_cell_step_for_step(scenario: str) -> None:
    """Random play (valid actions and some invalid ones), resets after deadlocks on set 3: the plain env gives
    the same observations, rewards, masks and times as ours (one AGV: the spec's order leaves no choice)."""
    ours, plain = ModularProductionEnv(scenario), _plain_env_class()(SCENARIOS / f"{scenario}.toml")
    assert plain.observation_space == ours.observation_space and plain.action_space == ours.action_space
    rng = np.random.default_rng(0)
    obs_a, info_a = ours.reset(seed=0)
    obs_b, info_b = plain.reset(seed=0)
    for _ in range(3000):
        assert np.array_equal(obs_a, obs_b) and info_a["time"] == info_b["time"]
        assert np.array_equal(info_a["action_mask"], info_b["action_mask"])
        assert np.array_equal(ours.action_masks(), plain.action_masks())
        valid = np.flatnonzero(info_a["action_mask"])
        a = int(rng.integers(6)) if rng.random() < 0.05 else int(valid[rng.integers(len(valid))])
        obs_a, r_a, term_a, _, info_a = ours.step(a)
        obs_b, r_b, term_b, _, info_b = plain.step(a)
        assert (r_a, term_a, info_a["finished"]) == (r_b, term_b, info_b["finished"])
        if term_a:
            obs_a, info_a = ours.reset()
            obs_b, info_b = plain.reset()


def test_plain_env_first_valid_action_finishes_as_many_products() -> None:
    """The policy "first valid action" for one simulated hour of paper set 2: the same count on both envs."""
    finished = []
    for env in (ModularProductionEnv("paper-set-2"), _plain_env_class()()):
        _, info = env.reset(seed=0)
        while info["time"] < 3600:
            _, _, term, _, info = env.step(_first_valid(info))
            assert not term
        finished.append(info["finished"])
    assert finished[0] == finished[1] > 0
