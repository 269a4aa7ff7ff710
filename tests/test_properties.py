"""Property tests (hypothesis): random valid play on random cells keeps the cell's invariants."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st
from reference_sim import random_scenario_dict

from mpcbench.scenario import parse_scenario
from mpcbench.sim import Cell

SETTINGS = settings(max_examples=40, deadline=None, database=None)
cells = st.integers(min_value=0, max_value=2**32 - 1)


def check_invariants(cell: Cell, n_wpc: int) -> None:
    v = cell.view
    machines = v.machines
    at_machines = sum(len(m.ib) + (m.slot is not None) + len(m.ob) for m in machines)
    on_agvs = sum(a.load is not None for a in v.agvs)
    # every WPC is somewhere: at the source, on an AGV or at a machine
    assert len(v.source) + on_agvs + at_machines == n_wpc
    # every product in the cell is there once
    uids = [p.uid for m in machines for p in (*m.ib, *m.ob)]
    uids += [m.slot.uid for m in machines if m.slot is not None]
    uids += [a.load.uid for a in v.agvs if a.load is not None]
    assert len(uids) == len(set(uids))
    for m in machines:
        assert len(m.ib) <= m.n_buf and len(m.ob) <= m.n_buf
        assert len(m.ib) + m.ib_claims <= m.n_buf
        count = len(m.ib) + (m.slot is not None) + len(m.ob)
        assert count + m.ib_claims <= m.n_dl
        assert not m.blocked or (m.slot is not None and len(m.ob) == m.n_buf)
    if cell.deadlock:
        assert cell.requesting is None and not any(cell.mask)
    else:
        assert cell.requesting is not None and any(cell.mask)


def play(cell: Cell, rng: random.Random, steps: int):
    """Random valid play; yields (action, elapsed, dropped) and checks the invariants at every request."""
    n_wpc = cell.scenario.n_wpc
    check_invariants(cell, n_wpc)
    for _ in range(steps):
        if cell.deadlock:
            return
        action = rng.choice([i for i, v in enumerate(cell.mask) if v])
        t0, f0 = cell.time, cell.finished
        elapsed, dropped = cell.step(action)
        assert elapsed >= 0 and cell.time == t0 + elapsed  # time never goes back
        assert dropped >= 0 and cell.finished == f0 + dropped
        check_invariants(cell, n_wpc)
        yield action, elapsed, dropped


@SETTINGS
@given(cells, st.integers(min_value=0, max_value=2**32 - 1))
def test_random_play_keeps_wpcs_products_and_capacities(cell_seed, play_seed):
    sc = parse_scenario(random_scenario_dict(random.Random(cell_seed)))
    cell = Cell(sc)
    rng = random.Random(play_seed)
    for _ in range(3):  # play into a deadlock or 400 steps, three times from reset
        list(play(cell, rng, 400))
        cell.reset()


@SETTINGS
@given(cells, st.integers(min_value=0, max_value=2**32 - 1))
def test_same_seed_same_trajectory(cell_seed, play_seed):
    sc = parse_scenario(random_scenario_dict(random.Random(cell_seed)))

    def trajectory(cell: Cell):
        out = []
        for step in play(cell, random.Random(play_seed), 300):
            out.append((step, cell.time, cell.requesting, tuple(cell.mask), cell.state_key()))
        return out

    first = trajectory(Cell(sc))
    assert first == trajectory(Cell(sc))
    cell = Cell(sc)
    list(play(cell, random.Random(0), 50))
    cell.reset()
    assert trajectory(cell) == first  # reset is a full reset


@SETTINGS
@given(cells, st.integers(min_value=0, max_value=2**32 - 1), st.integers(min_value=0, max_value=60))
def test_clone_continues_identically_and_independently(cell_seed, play_seed, at):
    sc = parse_scenario(random_scenario_dict(random.Random(cell_seed)))
    cell = Cell(sc)
    rng = random.Random(play_seed)
    list(play(cell, rng, at))
    twin = cell.clone()
    key = cell.state_key()
    state = rng.getstate()
    a = [(s, cell.time, tuple(cell.mask)) for s in play(cell, rng, 100)]
    assert twin.state_key() == key  # stepping the original left the clone alone
    rng.setstate(state)
    b = [(s, twin.time, tuple(twin.mask)) for s in play(twin, rng, 100)]
    assert a == b


@SETTINGS
@given(
    cells,
    st.integers(min_value=0, max_value=2**32 - 1),
    st.integers(min_value=1, max_value=6000),
    st.floats(min_value=0.0, max_value=0.99),
    st.booleans(),
)
def test_a_repeating_run_is_finished_by_computation_with_the_played_result(
    cell_seed: int, policy_seed: int, horizon: int, warm_share: float, zero_times: bool
) -> None:
    """A memoryless greedy policy on a deterministic cell: the run that stops where its state repeats and computes
    its end (``run_lockstep(..., repeats=True)``) gives the result of the run played to the horizon, field by
    field (drops in the window, products, end time, actions, deadlock), whatever the window."""
    import numpy as np

    from mpcbench.bench import run_lockstep
    from mpcbench.env import ModularProductionEnv

    sc = parse_scenario(random_scenario_dict(random.Random(cell_seed), zero_times=zero_times))
    rng = np.random.default_rng(policy_seed)
    probe = ModularProductionEnv(sc)
    weights = rng.normal(size=(probe.observation_space.shape[0], int(probe.action_space.n))).astype(np.float32)

    def decide(obs, infos):  # a linear greedy policy of the observation, masked
        masks = np.stack([i["action_mask"] for i in infos]) > 0
        return np.argmax(np.where(masks, np.stack(obs) @ weights, -np.inf), axis=-1)

    warmup = int(warm_share * horizon)
    played, computed = (
        run_lockstep(decide, [ModularProductionEnv(sc)], 0, warmup, horizon, repeats=r)[0] for r in (False, True)
    )
    assert computed == played


def test_repeating_runs_stop_early_and_score_as_played() -> None:
    """On the paper's set 2, the lowest valid location every time: the run repeats within a few hundred decisions,
    so it is stopped there (fewer env steps than the played run) with the played run's result."""
    import numpy as np

    from mpcbench.bench import run_lockstep
    from mpcbench.env import ModularProductionEnv

    steps = {}

    def counted(repeats: bool):
        env = ModularProductionEnv("paper-set-2")
        inner, n = env.step, [0]

        def step(a):
            n[0] += 1
            return inner(a)

        env.step = step  # type: ignore[method-assign]
        res = run_lockstep(
            lambda o, infos: [int(np.argmax(i["action_mask"])) for i in infos], [env], 0, repeats=repeats
        )
        steps[repeats] = n[0]
        return res[0]

    played, computed = counted(False), counted(True)
    assert computed == played and played.pph > 0
    assert steps[True] < steps[False] // 4
