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
