"""The Gymnasium environment: observation of paper Fig. 4, masks, reward of Eq. 24, API."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mpcbench
from mpcbench.env import ModularProductionEnv
from mpcbench.scenario import BUNDLED_DIR, bundled_names

INFO_KEYS = {"time", "elapsed", "finished", "valid", "action_mask", "deadlock", "requesting_agv", "view"}
SRC, M1IB, M1OB, M2IB, M2OB, SINK = range(6)


@pytest.mark.parametrize("name", bundled_names())
def test_check_env_on_every_bundled_scenario(name: str) -> None:
    env = gym.make(mpcbench.ENV_ID, scenario=name)
    check_env(env.unwrapped, skip_render_check=False)


def test_reset_observation_is_fig4_layout() -> None:
    env = ModularProductionEnv("paper-set-1")
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (20,)
    # ss = 10 WPCs; machines empty; AGV empty at the source; only `source` is valid
    expected = [10, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0]
    assert obs.tolist() == expected
    assert set(info) >= INFO_KEYS
    assert info["time"] == 0 and info["elapsed"] == 0 and info["requesting_agv"] == 0


def test_first_steps_observation_reward_and_info() -> None:
    env = ModularProductionEnv("paper-set-1")
    env.reset(seed=0)
    # source -> source takes 0 s; the AGV is loaded at the source (9 WPCs left), only M1.IB valid
    obs, r, term, trunc, info = env.step(SRC)
    assert obs.tolist() == [9, 0, 0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0]
    assert r == 0.0 and info["elapsed"] == 0 and not term and not trunc
    # to M1.IB (10 s): the product starts at once (p_1 = 1); the empty AGV may fetch more or wait at M1.OB
    obs, r, term, trunc, info = env.step(M1IB)
    assert obs.tolist() == [9, 0, 1, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 1, 0, 0, 0]
    assert r == -10.0 and info["time"] == 10 and info["valid"]
    # M1.OB: 1 s of travel, then the wait at the parking until t = 10 + 50 = 60 -> elapsed 50
    obs, r, _, _, info = env.step(M1OB)
    assert info["elapsed"] == 50 and r == -50.0 and info["time"] == 60
    assert obs[7] == 1 and obs[10] == 1  # loaded, at M1.OB
    np.testing.assert_array_equal(info["action_mask"], [0, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(env.action_masks(), info["action_mask"])
    np.testing.assert_array_equal(obs[14:], info["action_mask"])


def test_sink_step_earns_bonus() -> None:
    env = ModularProductionEnv("paper-set-1", r_bonus=30.0)
    env.reset()
    for a in (SRC, M1IB, M1OB, M2IB, M2OB):
        env.step(a)
    t = env.cell.time
    _, r, _, _, info = env.step(SINK)
    assert info["elapsed"] == 9  # M2.OB -> sink, Table 2
    assert r == -9 + 30 and info["finished"] == 1 and info["time"] == t + 9


def test_invalid_action_is_punished_and_changes_nothing() -> None:
    env = ModularProductionEnv("paper-set-1", r_punish=-100.0)
    obs0, info0 = env.reset()
    obs, r, term, trunc, info = env.step(SINK)
    assert r == -100.0 and not info["valid"] and info["elapsed"] == 0 and info["time"] == 0
    np.testing.assert_array_equal(obs, obs0)
    _, r, _, _, info = env.step(SRC)
    assert info["valid"]


def test_max_steps_truncates_and_nothing_else_ends_a_live_cell() -> None:
    env = ModularProductionEnv("paper-set-1", max_steps=5)
    env.reset()
    flags = [env.step(int(np.flatnonzero(env.action_masks())[0]))[3] for _ in range(5)]
    assert flags == [False, False, False, False, True]


def test_deadlock_terminates_with_zero_mask() -> None:
    # paper set 3 (M1, M2, M1, M2): random valid play deadlocks it (docs/spec.md section 2)
    env = ModularProductionEnv("paper-set-3")
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(5000):
        a = int(rng.choice(np.flatnonzero(env.action_masks())))
        obs, _, term, _, info = env.step(a)
        if term:
            break
    assert term and info["deadlock"]
    assert not info["action_mask"].any() and not obs[14:].any()
    assert info["requesting_agv"] == -1  # an int, so that vector envs can stack it
    with pytest.raises(RuntimeError):
        env.step(0)


def test_scenario_by_path_and_by_name_agree() -> None:
    a = ModularProductionEnv(str(BUNDLED_DIR / "paper-set-4.toml"))
    b = ModularProductionEnv("paper-set-4")
    assert a.scenario == b.scenario
    assert a.observation_space == b.observation_space


def test_extra_features_are_opt_in() -> None:
    plain = ModularProductionEnv("paper-set-1")
    extra = ModularProductionEnv("paper-set-1", extra_features=True)
    assert plain.observation_space.shape == (20,)
    assert extra.observation_space.shape == (20 + 2 + 1,)  # remaining time per machine, next op per AGV
    extra.reset()
    extra.step(SRC)
    obs, *_ = extra.step(M1IB)
    assert obs[20] == 50 and obs[21] == 0  # M1 has 50 s left; M2 idle
    assert obs[22] == 0  # the AGV is empty


def test_route_features_tell_which_visit_a_product_is_on() -> None:
    # reentrant-3m: M1 30 s, M2 40 s, M1 30 s, M3 35 s; per machine (OB head, slot): index + 1 of the next op
    from mpcbench.controllers import make_controller

    plain = ModularProductionEnv("reentrant-3m")
    env = ModularProductionEnv("reentrant-3m", extra_features=True, route_features=True)
    n = plain.observation_space.shape[0]
    n_m = env.scenario.n_machines
    assert env.observation_space.shape == (n + n_m + 1 + 2 * n_m,)
    assert list(env.observation_space.high[-2 * n_m :]) == [5] * (2 * n_m)  # 4 ops + 1
    obs, info = env.reset(seed=0)
    plain.reset(seed=0)
    env.step(SRC)
    obs, *_ = env.step(1)  # M1.IB: the product starts op 0, its next op is op 1 (M2)
    assert obs[n + n_m + 1 :][:2].tolist() == [0, 2]  # M1: OB empty, slot's product next op index 1 -> 2
    fifo = make_controller("fifo", env.scenario)
    fifo.reset(0)
    obs, info = env.reset(seed=0)
    seen_ob, seen_slot = set(), set()
    for _ in range(300):
        pobs = plain._observe()
        np.testing.assert_array_equal(obs[:n], pobs)  # the paper's observation is the prefix, unchanged
        seen_ob.add(int(obs[n + n_m + 1]))
        seen_slot.add(int(obs[n + n_m + 2]))
        a = fifo.act(obs, info)
        obs, _, term, _, info = env.step(a)
        plain.step(a)
        assert not term
    assert {2, 4} <= seen_ob and {2, 4} <= seen_slot  # M1 holds first visits (-> M2) and second ones (-> M3)


def test_several_agvs_add_requesting_one_hot() -> None:
    name = "line-4m-2agv"
    if name not in bundled_names():
        pytest.skip("the 4-machine cell is not bundled")
    env = ModularProductionEnv(name)
    sc = env.scenario
    n_loc = sc.n_locations
    assert env.observation_space.shape == (1 + 3 * sc.n_machines + sc.n_agv * (1 + n_loc) + n_loc + sc.n_agv,)
    obs, info = env.reset()
    assert obs[-sc.n_agv + info["requesting_agv"]] == 1 and obs[-sc.n_agv :].sum() == 1


def test_simulator_imports_neither_gymnasium_nor_torch() -> None:
    root = Path(mpcbench.__file__).parent
    for module in ("sim.py", "events.py", "scenario.py"):
        tree = ast.parse((root / module).read_text())
        names = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
        assert not names & {"gymnasium", "gym", "torch"}, module


@pytest.mark.parametrize(
    "options", [{}, {"extra_features": True, "machine_up": True}, {"extra_features": True, "route_features": True}]
)
def test_large_cell_encoding_equals_the_plain_list(options: dict) -> None:
    # cells above 64 values fill a zero array block by block; it must equal the plain list encoding
    import tomllib

    from mpcbench.families import generate
    from mpcbench.scenario import parse_scenario

    sc = parse_scenario(tomllib.loads(generate("jobshop-12", 1)), "jobshop-12")
    env = ModularProductionEnv(sc, **options)
    assert env._n_obs > 64
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(300):
        np.testing.assert_array_equal(obs, np.array(env._values(), dtype=np.float32))
        assert env.observation_space.contains(obs)
        obs, _, term, _, _ = env.step(int(rng.choice(np.flatnonzero(env.action_masks()))))
        if term:
            obs, _ = env.reset()


def test_pickled_env_leaves_out_its_observation_memo_and_continues_identically():
    """Checkpoints pickle the training environments: the memo is left out (an unpickled env uses its layout's
    shared memo again), the trajectory is unchanged."""
    import pickle

    env = ModularProductionEnv("line-4m-2agv")
    obs, info = env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(3000):
        obs, _, term, _, info = env.step(int(rng.choice(np.flatnonzero(info["action_mask"]))))
        if term:
            obs, info = env.reset()
    assert len(env._obs_cache) > 100
    blob = pickle.dumps(env)
    copy = pickle.loads(blob)
    assert len(blob) < len(pickle.dumps(env.__dict__["_obs_cache"])) and copy._obs_cache is env._obs_cache
    for _ in range(500):
        a = int(rng.choice(np.flatnonzero(info["action_mask"])))
        o1, r1, t1, _, info = env.step(a)
        o2, r2, t2, _, info2 = copy.step(a)
        assert np.array_equal(o1, o2) and r1 == r2 and t1 == t2
        assert np.array_equal(info["action_mask"], info2["action_mask"])
        if t1:
            _, info = env.reset()
            copy.reset()


def test_extra_features_show_the_work_left_on_a_suspended_operation():
    """Fixed MTBF 15 s, MTTR 20 s: the operation dropped at t = 10 runs 5 s of its 50, then is suspended;
    at t = 20 the timing block says 45 s left (the machine is down), not 0."""
    from mpcbench.scenario import parse_scenario

    times = [[0 if i == j else 10 for j in range(4)] for i in range(4)]
    sc = parse_scenario(
        {
            "name": "one-machine",
            "cell": {"n_wpc": 3, "n_buf": 2, "machines": ["M1"], "n_agv": 1},
            "transport": {"times": times},
            "products": [{"name": "P", "ops": [{"machine": "M1", "time": 50}]}],
            "dynamics": {"breakdowns": {"mtbf": 15, "mttr": 20, "distribution": "fixed"}},
        },
        file="one-machine",
    )
    env = ModularProductionEnv(sc, extra_features=True, machine_up=True)
    plain = ModularProductionEnv(sc).observation_space.shape[0]
    env.reset(seed=0)
    env.step(0)
    env.step(1)
    obs, *_ = env.step(0)
    assert env.cell.time == 20
    remaining, agv_next_op, up = obs[plain], obs[plain + 1], obs[plain + 2]
    assert (remaining, agv_next_op, up) == (45, 1, 0)


def test_ready_first_narrows_the_mask_to_ready_pickups() -> None:
    """``ready_first``: with a ready pickup valid, an empty AGV is offered exactly the ready pickups; otherwise,
    and for a loaded AGV, the mask is the simulator's. The valid-action bits of the observation are unchanged,
    and both envs play the same cell."""
    import tomllib

    from mpcbench.families import generate
    from mpcbench.scenario import parse_scenario

    sc = parse_scenario(tomllib.loads(generate("jobshop-12", 0)), "jobshop-12")
    env, plain = ModularProductionEnv(sc, ready_first=True), ModularProductionEnv(sc)
    check_env(ModularProductionEnv(sc, ready_first=True), skip_render_check=True)
    obs, info = env.reset(seed=0)
    pobs, pinfo = plain.reset(seed=0)
    rng = np.random.default_rng(0)
    narrowed = 0
    for _ in range(3_000):
        cell = env.cell
        full = np.array(cell.mask, dtype=np.int8)
        np.testing.assert_array_equal(obs, pobs)
        np.testing.assert_array_equal(pinfo["action_mask"], full)
        agv = cell.agvs[cell.requesting]
        ready = [a for a in np.flatnonzero(full) if agv.load is None and (a == 0 or (
            a % 2 == 0 and a < sc.sink and len(cell.machines[(a - 2) // 2].ob) > len(cell.machines[(a - 2) // 2].ob_claimants)
        ))]  # fmt: skip
        want = full.copy()
        if ready:
            want[:] = 0
            want[ready] = 1
        np.testing.assert_array_equal(info["action_mask"], want)
        np.testing.assert_array_equal(env.action_masks(), want)
        narrowed += int((want != full).any())
        a = int(rng.choice(np.flatnonzero(info["action_mask"])))
        obs, _, term, _, info = env.step(a)
        pobs, _, _, _, pinfo = plain.step(a)
        assert not term
    assert narrowed > 100


def test_least_loaded_drops_narrows_a_loaded_agvs_alternatives() -> None:
    """``least_loaded_drops``: a loaded AGV with several valid drops is offered the machines with the fewest
    products (IB + slot + OB + promised places); one valid drop, the sink, or an empty AGV: unchanged."""
    import tomllib

    from mpcbench.families import generate
    from mpcbench.scenario import parse_scenario

    sc = parse_scenario(tomllib.loads(generate("jobshop-12", 0)), "jobshop-12")
    env = ModularProductionEnv(sc, least_loaded_drops=True)
    check_env(ModularProductionEnv(sc, least_loaded_drops=True), skip_render_check=True)
    obs, info = env.reset(seed=0)
    rng = np.random.default_rng(0)
    narrowed = 0
    for _ in range(3_000):
        cell = env.cell
        full = np.array(cell.mask, dtype=np.int8)
        want = full.copy()
        if cell.agvs[cell.requesting].load is not None:
            drops = [a for a in np.flatnonzero(full) if a != sc.sink]
            if len(drops) > 1:
                n = {a: (lambda m: len(m.ib) + (m.slot is not None) + len(m.ob) + m.ib_claims)(cell.machines[(a - 1) // 2])
                     for a in drops}  # fmt: skip
                want[:] = 0
                want[[a for a in drops if n[a] == min(n.values())]] = 1
        np.testing.assert_array_equal(info["action_mask"], want)
        narrowed += int((want != full).any())
        obs, _, term, _, info = env.step(int(rng.choice(np.flatnonzero(info["action_mask"]))))
        assert not term
    assert narrowed > 50


@pytest.mark.parametrize(
    "code",
    [
        "import sys, mpcbench.sim; assert 'gymnasium' not in sys.modules, 'mpcbench.sim imported gymnasium'",
        "import gymnasium as gym, mpcbench; gym.make(mpcbench.ENV_ID, scenario='paper-set-1').reset(seed=0)",
        "import mpcbench; import gymnasium as gym; gym.make(mpcbench.ENV_ID, scenario='paper-set-1').reset(seed=0)",
    ],
    ids=["sim-without-gymnasium", "gymnasium-first", "mpcbench-first"],
)
def test_the_simulator_imports_without_gymnasium_and_the_id_is_registered_either_way(code: str) -> None:
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
