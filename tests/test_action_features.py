"""The env's per-action feature block (docs/spec.md section 3.1): shapes, bounds, the mask column, the default
env unchanged, and a network over it that does not depend on the cell's size."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from mpcbench.action_features import CONTEXT, FEATURES, FEATURES_VERSION, N_CONTEXT, N_FEATURES, ActionFeatures
from mpcbench.agents.dispatch import DispatchNet, NumpyDispatch
from mpcbench.env import ModularProductionEnv
from mpcbench.scenario import resolve_scenario

COL = {name: i for i, (name, _) in enumerate(FEATURES)}


def _random_play(env: ModularProductionEnv, steps: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    for _ in range(steps):
        yield obs, info
        valid = np.flatnonzero(info["action_mask"])
        obs, _, term, _, info = env.step(int(rng.choice(valid)))
        if term:
            obs, info = env.reset()


def test_names_and_version() -> None:
    assert len(FEATURES) == N_FEATURES and len(CONTEXT) == N_CONTEXT
    assert len({n for n, _ in FEATURES}) == N_FEATURES and all(doc for _, doc in FEATURES)
    assert isinstance(FEATURES_VERSION, int) and FEATURES_VERSION >= 1


@pytest.mark.parametrize("name", ["paper-set-1", "line-4m-2agv", "paper-set-1-breakdowns", "reentrant-3m"])
def test_check_env_with_the_option_on(name: str) -> None:
    check_env(ModularProductionEnv(name, action_features=True), skip_render_check=True)


def test_off_by_default_keeps_the_flat_box() -> None:
    env = ModularProductionEnv("paper-set-1")
    assert isinstance(env.observation_space, spaces.Box)
    on = ModularProductionEnv("paper-set-1", action_features=True)
    assert isinstance(on.observation_space, spaces.Dict)
    assert on.observation_space["observation"] == env.observation_space
    a, _ = env.reset(seed=0)
    b, _ = on.reset(seed=0)
    np.testing.assert_array_equal(a, b["observation"])


@pytest.mark.parametrize(
    ("name", "narrow"), [("paper-set-2", False), ("line-12-seed0", True), ("jobshop-20-seed0", False)]
)
def test_shapes_bounds_and_mask_column_over_a_random_play(name: str, narrow: bool) -> None:
    sc = resolve_scenario(name)
    env = ModularProductionEnv(sc, action_features=True, ready_first=narrow, least_loaded_drops=narrow)
    for obs, info in _random_play(env, 300):
        feats, ctx = obs["action_features"], obs["context"]
        assert feats.shape == (sc.n_locations, N_FEATURES) and ctx.shape == (N_CONTEXT,)
        assert env.observation_space.contains(obs)
        np.testing.assert_array_equal(feats[:, COL["valid"]], info["action_mask"])
        loaded = info["view"].agvs[info["requesting_agv"]].load is not None
        assert ctx[0] == loaded
        # a pickup row says whether its product is waiting: exactly the cell's ready() at an OB
        for k in range(sc.n_machines):
            assert feats[sc.ob(k), COL["pick_ready"]] == info["view"].ready(k)
            assert feats[sc.ib(k), COL["load"]] == pytest.approx(info["view"].load(k) / sc.machines[k].n_dl)


def test_source_row_at_the_empty_cell() -> None:
    sc = resolve_scenario("paper-set-1")
    af = ActionFeatures(sc)
    env = ModularProductionEnv(sc, action_features=True)
    obs, _ = env.reset(seed=0)
    row = obs["action_features"][sc.source]
    first = sc.products[sc.release_sequence[0]]
    assert row[COL["is_source"]] == 1 and row[COL["pick_ready"]] == 1 and row[COL["source_free"]] == 1
    assert row[COL["pick_work_left"]] == pytest.approx(sum(op.time for op in first.ops) / af.time_unit)
    assert row[COL["travel"]] == pytest.approx(sc.travel[sc.agv_start][sc.source] / af.time_unit)
    assert obs["action_features"][sc.sink, COL["is_sink"]] == 1


def _inputs(name: str, steps: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    env = ModularProductionEnv(name, action_features=True)
    obs, info = list(_random_play(env, steps))[-1]
    return obs["action_features"], obs["context"], info["action_mask"] > 0


def test_one_network_scores_cells_of_every_size_and_padding_changes_nothing() -> None:
    torch.manual_seed(0)
    net = DispatchNet(hidden=16)
    np_net = NumpyDispatch.from_net(net)
    for name in ("paper-set-1", "line-20-seed0"):
        f, c, valid = _inputs(name)
        A = len(f)
        logits, value = np_net.forward(f[None], c[None], np.ones((1, A), bool))
        assert logits.shape == (1, A) and value.shape == (1,)
        pad = np.zeros((1, A + 7, N_FEATURES), np.float32)
        pad[0, :A] = f
        present = np.zeros((1, A + 7), bool)
        present[0, :A] = True
        logits_p, value_p = np_net.forward(pad, c[None], present)
        np.testing.assert_allclose(logits_p[0, :A], logits[0], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(value_p, value, rtol=1e-5, atol=1e-6)
        # the torch network agrees with its numpy twin, and masks the invalid actions
        t_logits, t_value = net(*(torch.from_numpy(x) for x in (f[None], c[None], np.ones((1, A), bool), valid[None])))
        np.testing.assert_allclose(t_logits.detach().numpy()[0, valid], logits[0, valid], rtol=1e-4, atol=1e-5)
        assert (t_logits.detach().numpy()[0, ~valid] < -1e8).all()
        # permuting the actions permutes their scores: no weight belongs to a location
        perm = np.random.default_rng(1).permutation(A)
        logits_perm, _ = np_net.forward(f[perm][None], c[None], np.ones((1, A), bool))
        np.testing.assert_allclose(logits_perm[0], logits[0, perm], rtol=1e-5, atol=1e-6)
