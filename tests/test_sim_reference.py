"""Differential test: mpcbench's :class:`Cell` against the independent reference of ``reference_sim``.

At every request both simulators must agree on the time, the requesting AGV, the
mask, the deadlock flag, the products finished and the physical observation of
docs/spec.md section 3; every step must agree on ``(elapsed, dropped)``. Actions are drawn
at random among the valid ones; after a deadlock both are reset and play goes on.
"""

from __future__ import annotations

import json
import random

import pytest
from reference_sim import RefCell, random_scenario_dict

from mpcbench.env import ModularProductionEnv
from mpcbench.scenario import bundled_names, parse_scenario, resolve_scenario
from mpcbench.sim import Cell


def sim_observation(cell: Cell) -> list[int]:
    """The observation of docs/spec.md section 3, built from mpcbench's view (the env builds it officially)."""
    v = cell.view
    locs = list(cell.scenario.locations)
    obs = [len(v.source)]
    for m in v.machines:
        obs += [len(m.ib), int(m.slot is not None), len(m.ob)]
    for a in v.agvs:
        vp = [0] * len(locs)
        vp[locs.index(a.location)] = 1  # a moving AGV's location is its destination
        obs += [int(a.load is not None), *vp]
    obs += list(cell.mask)
    if cell.scenario.n_agv > 1:
        req = [0] * cell.scenario.n_agv
        if cell.requesting is not None:
            req[cell.requesting] = 1
        obs += req
    return obs


def _state(time, requesting, mask, deadlock, finished, obs) -> dict:
    return {
        "time": time,
        "requesting": requesting,
        "mask": list(mask),
        "deadlock": bool(deadlock),
        "finished": finished,
        "obs": list(obs),
    }


def sim_state(c: Cell) -> dict:
    return _state(c.time, c.requesting, c.mask, c.deadlock, c.finished, sim_observation(c))


def ref_state(r: RefCell) -> dict:
    return _state(r.time, r.requesting, r.mask, r.deadlock, r.finished, r.observation())


def compare(doc: dict, steps: int, rng: random.Random, clone_every: int = 0) -> dict[str, int]:
    """Play ``steps`` random valid actions on both simulators; fail with a reproduction on the first mismatch."""
    sc = parse_scenario(doc, file="<random>")
    cell, ref = Cell(sc), RefCell(sc)
    history: list[int] = []  # actions since the last reset: the reproduction
    stats = {"deadlocks": 0, "drops": 0}

    def where() -> str:
        return f"scenario {json.dumps(doc)}\nactions since reset {history}"

    for s in range(steps):
        got, want = sim_state(cell), ref_state(ref)
        assert got == want, f"state after {len(history)} actions differs:\nsim {got}\nref {want}\n{where()}"
        if cell.deadlock:
            assert not any(cell.mask) and cell.requesting is None
            stats["deadlocks"] += 1
            cell.reset()
            ref.reset()
            history = []
            continue
        if clone_every and s % clone_every == clone_every - 1:
            old, key, t = cell, cell.state_key(), cell.time
            cell = cell.clone()
        else:
            old = None
        action = rng.choice([i for i, v in enumerate(cell.mask) if v])
        history.append(action)
        got_step, want_step = cell.step(action), ref.step(action)
        assert got_step == want_step, (
            f"(elapsed, dropped) of {action} differs: sim {got_step} ref {want_step}\n{where()}"
        )
        stats["drops"] += got_step[1]
        if old is not None:  # stepping a clone leaves the original alone
            assert old.state_key() == key and old.time == t
    return stats


@pytest.mark.parametrize("block", range(6))
def test_random_cells_agree(block):
    totals = {"deadlocks": 0, "drops": 0}
    for seed in range(block * 15, block * 15 + 15):
        rng = random.Random(seed)
        doc = random_scenario_dict(rng)
        stats = compare(doc, 2000, rng, clone_every=97)
        for k in totals:
            totals[k] += stats[k]
    # the random play must exercise both outcomes, or the comparison proves little
    assert totals["deadlocks"] > 0 and totals["drops"] > 0


@pytest.mark.parametrize("block", range(2))
def test_random_cells_with_zero_time_operations_agree(block):
    for seed in range(1000 + block * 15, 1000 + block * 15 + 15):
        rng = random.Random(seed)
        compare(random_scenario_dict(rng, zero_times=True), 1500, rng)


def test_generator_covers_the_brief():
    """The random cells span 2-4 machines, 1-3 AGVs, 1-3 types, n_buf 1-3, 1-8 WPCs, caps, alternatives, re-entry."""
    seen: dict[str, set] = {k: set() for k in ("nm", "agv", "types", "buf", "wpc")}
    flags = {"alt": False, "reentrant": False, "cap": False, "layout": False}
    for seed in range(150):
        doc = random_scenario_dict(random.Random(seed))
        sc = parse_scenario(doc)
        seen["nm"].add(sc.n_machines)
        seen["agv"].add(sc.n_agv)
        seen["types"].add(len(sc.products))
        seen["wpc"].add(sc.n_wpc)
        seen["buf"] |= {m.n_buf for m in sc.machines}
        flags["cap"] |= any(m.n_dl < 2 * m.n_buf + 1 for m in sc.machines)
        flags["layout"] |= "layout" in doc["transport"]
        for p in sc.products:
            flags["alt"] |= any(len(op.machines) > 1 for op in p.ops)
            route = [op.machines[0] for op in p.ops if len(op.machines) == 1]
            flags["reentrant"] |= len(route) != len(set(route))
    assert seen == {"nm": {2, 3, 4}, "agv": {1, 2, 3}, "types": {1, 2, 3}, "buf": {1, 2, 3}, "wpc": set(range(1, 9))}
    assert all(flags.values()), flags


def _modelled_by_the_reference(name: str) -> bool:
    """The reference models neither handling times nor dynamics: the bundled cells without them."""
    sc = resolve_scenario(name)
    return not (sc.load_time or sc.unload_time or not sc.deterministic)


MODELLED = [n for n in bundled_names() if _modelled_by_the_reference(n)]


def test_the_paper_sets_are_among_the_cells_compared():
    assert {f"paper-set-{i}" for i in range(1, 6)} <= set(MODELLED), MODELLED


@pytest.mark.parametrize("name", MODELLED)
def test_bundled_scenarios_agree(name):
    sc = resolve_scenario(name)
    doc_rng = random.Random(name)
    cell, ref = Cell(sc), RefCell(sc)
    for _ in range(1500):
        assert sim_state(cell) == ref_state(ref)
        if cell.deadlock:
            cell.reset()
            ref.reset()
            continue
        action = doc_rng.choice([i for i, v in enumerate(cell.mask) if v])
        assert cell.step(action) == ref.step(action)


@pytest.mark.parametrize("block", range(2))
def test_env_observation_and_reward_match_reference(block):
    """The official env (mpcbench/env.py) against the reference: observation, reward (paper Eq. 24), invalid actions."""
    for seed in range(2000 + block * 10, 2000 + block * 10 + 10):
        rng = random.Random(seed)
        sc = parse_scenario(random_scenario_dict(rng))
        env = ModularProductionEnv(sc)
        obs, info = env.reset(seed=seed)
        ref = RefCell(sc)
        for _ in range(500):
            assert [int(x) for x in obs] == ref.observation()
            expected_agv = -1 if ref.requesting is None else ref.requesting  # the env reports -1 after a deadlock
            assert list(info["action_mask"]) == ref.mask and info["requesting_agv"] == expected_agv
            if ref.deadlock:
                obs, info = env.reset(seed=seed)
                ref.reset()
                continue
            if rng.random() < 0.1:  # an invalid action: punished, nothing changes, no time passes
                bad = [i for i, v in enumerate(ref.mask) if not v]
                obs, reward, term, trunc, info = env.step(rng.choice(bad))
                assert (reward, term, info["elapsed"], info["valid"]) == (-100.0, False, 0, False)
                continue
            action = rng.choice([i for i, v in enumerate(ref.mask) if v])
            elapsed, dropped = ref.step(action)
            obs, reward, term, trunc, info = env.step(action)
            assert reward == -elapsed + 30.0 * dropped
            assert term == ref.deadlock and info["elapsed"] == elapsed
