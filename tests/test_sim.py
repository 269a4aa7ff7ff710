"""Unit tests of the simulator against docs/spec.md sections 1-2, every expected value worked out by hand.

Location indices: with two machines ``0 source, 1 M1.IB, 2 M1.OB, 3 M2.IB, 4 M2.OB, 5 sink``;
with one machine ``0 source, 1 M1.IB, 2 M1.OB, 3 sink``.
"""

from __future__ import annotations

import random
from fractions import Fraction

import pytest

from mpcbench.replay import cycle_rate, parse_actions
from mpcbench.scenario import parse_scenario, resolve_scenario
from mpcbench.sim import Cell, InvalidActionError

SRC, IB1, OB1, IB2, OB2, SNK = range(6)


def ones(n: int) -> list[list[int]]:
    """A travel matrix with 1 s between any two different locations."""
    return [[0 if i == j else 1 for j in range(n)] for i in range(n)]


def two_machines(ops, *, n_buf=3, n_wpc=10, n_agv=1, machines=None, products=None, release=None, times=None):
    """A two-machine cell, travel 1 s everywhere unless ``times`` is given."""
    doc = {
        "name": "t",
        "cell": {"n_wpc": n_wpc, "n_buf": n_buf, "n_agv": n_agv, "machines": machines or ["M1", "M2"]},
        "transport": {"times": times or ones(6)},
        "products": products or [{"name": "P1", "ops": ops}],
    }
    if release:
        doc["release_sequence"] = release
    return Cell(parse_scenario(doc))


def one_machine(ops, *, n_buf=1, n_wpc=5):
    """source, M1.IB, M1.OB, sink with travel s-IB 2, s-OB 3, s-sink 4, IB-OB 1, IB-sink 4, OB-sink 3."""
    times = [[0, 2, 3, 4], [2, 0, 1, 4], [3, 1, 0, 3], [4, 4, 3, 0]]
    doc = {
        "name": "one",
        "cell": {"n_wpc": n_wpc, "n_buf": n_buf, "machines": ["M1"]},
        "transport": {"times": times},
        "products": [{"name": "P1", "ops": ops}],
    }
    return Cell(parse_scenario(doc))


def op(machine, time):
    return {"machine": machine, "time": time}


def play(cell: Cell, actions) -> list[tuple[int, int]]:
    return [cell.step(a) for a in actions]


def counts(cell: Cell, k: int) -> tuple[int, int, int]:
    m = cell.view.machines[k]
    return len(m.ib), int(m.slot is not None), len(m.ob)


# -- reset -------------------------------------------------------------------------


def test_reset_asks_agv_0_at_time_0_with_only_source_valid():
    cell = Cell(resolve_scenario("paper-set-1"))
    # empty cell: an empty AGV may only fetch a new product (no machine holds one)
    assert (cell.time, cell.requesting, cell.mask, cell.finished, cell.deadlock) == (0, 0, [1, 0, 0, 0, 0, 0], 0, False)
    assert len(cell.view.source) == 10


def test_reset_asks_every_agv_at_time_0_in_agv_order():
    cell = two_machines([op("M1", 10), op("M2", 10)], n_agv=3)
    assert cell.requesting == 0
    # AGV 0 goes to the source where it stands (0 s travel); AGVs 1 and 2 are asked next, still at t = 0
    assert cell.step(SRC) == (0, 0) and cell.requesting == 1 and cell.time == 0
    assert cell.step(SRC) == (0, 0) and cell.requesting == 2
    assert cell.step(SRC) == (0, 0) and cell.requesting == 0
    # then the three pickups at t = 0: AGV 0 is asked first, loaded: only M1.IB
    assert cell.mask == [0, 1, 0, 0, 0, 0] and cell.view.agvs[0].load is not None


# -- empty AGV: source -----------------------------------------------------------


def test_source_needs_a_wpc():
    # n_wpc 1: after the only product is in M1, ss = 0, so source is invalid; M1.OB is valid (product in the slot)
    cell = two_machines([op("M1", 10), op("M2", 10)], n_wpc=1)
    play(cell, [SRC, IB1])
    assert len(cell.view.source) == 0
    assert cell.mask == [0, 0, 1, 0, 0, 0]
    # with 2 WPCs the same state leaves one WPC: source valid again
    cell = two_machines([op("M1", 10), op("M2", 10)], n_wpc=2)
    play(cell, [SRC, IB1])
    assert cell.mask == [1, 0, 1, 0, 0, 0]


def test_source_needs_a_valid_first_drop_free_ib_place():
    # n_buf 1: first product in M1's slot, second in M1.IB -> IB full, so a third product could not be dropped
    cell = two_machines([op("M1", 10), op("M2", 10)], n_buf=1)
    play(cell, [SRC, IB1, SRC, IB1])
    assert counts(cell, 0) == (1, 1, 0)
    assert cell.mask == [0, 0, 1, 0, 0, 0]


def test_source_needs_a_valid_first_drop_below_n_dl():
    # n_buf 3 but n_dl 2 on M1: slot + IB = 2 products = the cap, IB still has 2 free places
    cell = two_machines([op("M1", 10), op("M2", 10)], machines=[{"name": "M1", "n_dl": 2}, "M2"])
    play(cell, [SRC, IB1, SRC, IB1])
    assert counts(cell, 0) == (1, 1, 0)
    assert cell.mask == [0, 0, 1, 0, 0, 0]


# -- loaded AGV ----------------------------------------------------------------------


def test_loaded_agv_goes_only_to_the_machine_of_its_next_operation_then_the_sink():
    cell = two_machines([op("M1", 10), op("M2", 10)])
    assert play(cell, [SRC]) == [(0, 0)]
    assert cell.mask == [0, 1, 0, 0, 0, 0]  # next op on M1; not M2, not the sink
    play(cell, [IB1, OB1])
    assert cell.mask == [0, 0, 0, 1, 0, 0]  # one op left, on M2
    play(cell, [IB2, OB2])
    assert cell.mask == [0, 0, 0, 0, 0, 1]  # no op left: only the sink


def test_alternative_machines_make_either_ib_valid():
    cell = two_machines([op(["M1", "M2"], 10)])
    cell.step(SRC)
    assert cell.mask == [0, 1, 0, 1, 0, 0]
    cell.step(IB2)
    # the product runs on M2; its next drop is the sink, so M2.OB is valid; source valid (both machines free)
    assert counts(cell, 1) == (0, 1, 0) and cell.mask == [1, 0, 0, 0, 1, 0]


def test_invalid_action_raises_and_changes_nothing():
    cell = Cell(resolve_scenario("paper-set-1"))
    key, t = cell.state_key(), cell.time
    with pytest.raises(InvalidActionError):
        cell.step(SNK)
    assert cell.state_key() == key and cell.time == t and cell.requesting == 0 and cell.mask == [1, 0, 0, 0, 0, 0]


# -- Mk.OB, waiting at the parking, the WPC back at the source ----------------------


def test_ob_validity_parking_wait_sink_and_wpc_return():
    # paper set 1 travel (Table 2), n_buf 1, ops M1 50 s then M2 200 s
    sc1 = resolve_scenario("paper-set-1")
    doc = {
        "name": "ob",
        "cell": {"n_wpc": 10, "n_buf": 1, "machines": ["M1", "M2"]},
        "transport": {"times": [list(r) for r in sc1.travel]},
        "products": [{"name": "P1", "ops": [op("M1", 50), op("M2", 200)]}],
    }
    cell = Cell(parse_scenario(doc))
    # t=0 source (0 s). M1.IB at 10: A starts, ends 60. M1.OB at 11, A picked at 60 (elapsed 1 + 49 = 50).
    # M2.IB at 64: A starts on M2, ends 264.
    assert play(cell, [SRC, IB1, OB1, IB2]) == [(0, 0), (10, 0), (50, 0), (4, 0)]
    assert cell.time == 64
    # empty at M2.IB: source valid (M1 empty); M1.OB nothing there; M2.OB: A processing, next drop the sink
    assert cell.mask == [1, 0, 0, 0, 1, 0]
    # source at 64+15 = 79 (B); M1.IB at 89, B ends 139; M1.OB at 90, B at 139 (49 s); M2.IB at 143: IB (A runs)
    assert play(cell, [SRC, IB1, OB1, IB2]) == [(15, 0), (10, 0), (50, 0), (4, 0)]
    assert counts(cell, 1) == (1, 1, 0)
    # source at 158 (C); M1.IB at 168: C starts, ends 218
    assert play(cell, [SRC, IB1]) == [(15, 0), (10, 0)]
    # M1.OB invalid: C's next drop is M2.IB, which is full (B). M2.OB valid (A, then sink). source valid.
    assert cell.mask == [1, 0, 0, 0, 1, 0]
    # M1.IB -> M2.OB is 21 s: there at 189, A reaches M2.OB at 264: elapsed 264 - 168 = 96 (the wait included)
    assert cell.step(OB2) == (96, 0)
    assert cell.time == 264 and cell.mask == [0, 0, 0, 0, 0, 1]
    # at 264 B moved from M2.IB into the slot at once
    assert counts(cell, 1) == (0, 1, 0)
    # sink 9 s later, one product dropped; its WPC is back: 10 - 3 picked + 1 = 8
    assert cell.step(SNK) == (9, 1)
    assert cell.time == 273 and cell.finished == 1 and len(cell.view.source) == 8
    assert cell.view.source[-1].returned == 273


def test_ob_product_claimed_by_another_agv_is_not_offered():
    # 2 AGVs, 1 WPC, travel 1 s, ops M1 10 s, M2 10 s
    cell = two_machines([op("M1", 10), op("M2", 10)], n_wpc=1, n_agv=2)
    assert cell.step(SRC) == (0, 0)  # AGV 0 claims the only WPC
    # AGV 1 at t=0: source has no unclaimed WPC, nothing else -> it waits; AGV 0 arrives at once and is asked
    assert (cell.requesting, cell.time, cell.mask) == (0, 0, [0, 1, 0, 0, 0, 0])
    # M1.IB at 1: A starts (ends 11). AGV 0 (lower index) asked first: M1.OB (A in slot, M2 free)
    assert cell.step(IB1) == (1, 0)
    assert (cell.requesting, cell.mask) == (0, [0, 0, 1, 0, 0, 0])
    # AGV 0 claims A; AGV 1 finds no unclaimed product and no WPC: it is not asked. AGV 0 picks A at 11.
    assert cell.step(OB1) == (10, 0)
    assert (cell.requesting, cell.time, cell.mask) == (0, 11, [0, 0, 0, 1, 0, 0])
    assert cell.view.agvs[1].load is None and not cell.view.agvs[1].moving
    # M2.IB at 12 (A ends 22), M2.OB at 13 parked until 22, sink at 23
    assert play(cell, [IB2, OB2, SNK]) == [(1, 0), (10, 0), (1, 1)]
    # the WPC is back at 23; both AGVs are free, AGV 0 has the lower index and is asked
    assert (cell.requesting, cell.time, cell.mask) == (0, 23, [1, 0, 0, 0, 0, 0])


def test_ib_claims_and_n_dl_cap_with_two_agvs_and_waiting_without_asking():
    # 2 AGVs at the source, travel 1 s; M1: n_buf 1, n_dl 1 (one product at a time); ops M1 10 s, M2 10 s
    cell = two_machines([op("M1", 10), op("M2", 10)], n_agv=2, machines=[{"name": "M1", "n_buf": 1, "n_dl": 1}, "M2"])
    assert cell.step(SRC) == (0, 0) and cell.requesting == 1
    # a pickup reserves nothing downstream: AGV 1 may also take a product for M1
    assert cell.mask == [1, 0, 0, 0, 0, 0]
    assert cell.step(SRC) == (0, 0) and (cell.requesting, cell.mask) == (0, [0, 1, 0, 0, 0, 0])
    # AGV 0 claims M1's only IB place (and its one n_dl unit); AGV 1, loaded, has nothing valid: it waits
    assert cell.step(IB1) == (1, 0)
    # t=1: AGV 0 dropped A (ends 11); M1 holds 1 = n_dl, so source is invalid; M1.OB valid
    assert (cell.requesting, cell.time, cell.mask) == (0, 1, [0, 0, 1, 0, 0, 0])
    assert cell.view.agvs[1].load is not None and cell.view.machines[0].ib_claims == 0
    # AGV 0 at M1.OB at 2, parked; A to OB at 11, picked: M1 is empty again
    assert cell.step(OB1) == (10, 0)
    assert (cell.requesting, cell.time, cell.mask) == (0, 11, [0, 0, 0, 1, 0, 0])
    # AGV 0 answers; AGV 1, re-checked at 11, now finds M1.IB valid and is asked at the same instant
    assert cell.step(IB2) == (0, 0)
    assert (cell.requesting, cell.time, cell.mask) == (1, 11, [0, 1, 0, 0, 0, 0])


# -- blocking and FIFO ---------------------------------------------------------------


def test_blocking_and_fifo_in_ob():
    # travel 1 s, n_buf 1, ops M1 10 s, M2 100 s
    cell = two_machines([op("M1", 10), op("M2", 100)], n_buf=1)
    # src 0 (A), M1.IB 1 (A ends 11), src 2 (B), M1.IB 3 (B in IB)
    assert play(cell, [SRC, IB1, SRC, IB1]) == [(0, 0), (1, 0), (1, 0), (1, 0)]
    assert cell.mask == [0, 0, 1, 0, 0, 0]  # IB full: no source; A's next drop M2.IB is free
    # M1.OB at 4, A at 11 (B starts, ends 21); M2.IB at 12 (A ends 112)
    assert play(cell, [OB1, IB2]) == [(8, 0), (1, 0)]
    assert cell.mask == [1, 0, 1, 0, 1, 0]
    # src 13 (C), M1.IB 14 (C in IB), M1.OB 15, B at 21 (C starts, ends 31), M2.IB 22 (B in M2.IB)
    assert play(cell, [SRC, IB1, OB1, IB2]) == [(1, 0), (1, 0), (7, 0), (1, 0)]
    # C's next drop M2.IB is full: M1.OB invalid
    assert cell.mask == [1, 0, 0, 0, 1, 0]
    # src 23 (D), M1.IB 24 (D in IB)
    assert play(cell, [SRC, IB1]) == [(1, 0), (1, 0)]
    assert cell.mask == [0, 0, 0, 0, 1, 0]
    # M2.OB at 25, A at 112: elapsed 88. Meanwhile C -> M1.OB at 31, D starts, ends 41; D finds OB full: blocked
    assert cell.step(OB2) == (88, 0)
    m1 = cell.view.machines[0]
    assert m1.blocked and counts(cell, 0) == (0, 1, 1)
    c_uid, d_uid = m1.ob[0].uid, m1.slot.uid
    assert cell.step(SNK) == (1, 1)  # sink at 113
    # M1.OB valid: C heads the OB and M2.IB is free (B runs on M2 since 112)
    assert cell.mask == [1, 0, 1, 0, 1, 0]
    # M1.OB at 114: the AGV takes C (FIFO: first in OB); D moves from the slot into OB at once
    assert cell.step(OB1) == (1, 0)
    m1 = cell.view.machines[0]
    assert cell.view.agvs[0].load.uid == c_uid and m1.ob[0].uid == d_uid
    assert not m1.blocked and counts(cell, 0) == (0, 0, 1)


def test_fifo_in_ib():
    # travel 1 s, n_buf 3, ops M1 10 s, M2 10 s: A starts at 1; B then C wait in IB
    cell = two_machines([op("M1", 10), op("M2", 10)])
    uids = []
    for _ in range(3):
        cell.step(SRC)
        uids.append(cell.view.agvs[0].load.uid)
        cell.step(IB1)
    m1 = cell.view.machines[0]
    assert m1.slot.uid == uids[0] and [p.uid for p in m1.ib] == uids[1:]
    # drops at 1, 3, 5; M1.OB at 6, A at 11: elapsed 11 - 5 = 6; the head of IB (B, the first dropped) starts then
    assert cell.step(OB1) == (6, 0) and cell.time == 11
    m1 = cell.view.machines[0]
    assert m1.slot.uid == uids[1] and [p.uid for p in m1.ib] == [uids[2]]


# -- deadlock --------------------------------------------------------------------------


def test_reentrant_one_place_buffers_deadlock():
    # one machine, route M1 (10 s) then M1 again (10 s), n_buf 1, n_dl 3
    cell = one_machine([op("M1", 10), op("M1", 10)])
    # t=0 src (A), M1.IB 2 (A ends 12), src 4 (B), M1.IB 6 (B in IB)
    assert play(cell, [0, 1, 0]) == [(0, 0), (2, 0), (2, 0)]
    assert cell.step(1) == (8, 0)
    # at 6 nothing is valid (IB full; A needs M1.IB again); at 12 A -> OB and B starts (ends 22): asked at 12
    assert (cell.time, cell.mask) == (12, [1, 0, 1, 0])
    # src at 14 (C), M1.IB at 16 (C in IB): IB full, A in OB needs M1.IB -> wait; at 22 B finishes, OB full: blocked
    assert cell.step(0) == (2, 0)
    assert cell.step(1) == (8, 0)  # from 14 to the last event at 22
    assert cell.deadlock and cell.time == 22 and cell.requesting is None
    assert cell.mask == [0, 0, 0, 0]
    assert counts(cell, 0) == (1, 1, 1) and len(cell.view.source) == 2
    with pytest.raises(InvalidActionError):
        cell.step(0)


def test_paper_set_3_random_play_deadlocks():
    # docs/spec.md section 2: random valid play deadlocks paper set 3 within 400 actions, in each of 300 tries
    sc = resolve_scenario("paper-set-3")
    for seed in range(300):
        rng = random.Random(seed)
        cell = Cell(sc)
        for _ in range(400):
            if cell.deadlock:
                break
            cell.step(rng.choice([i for i, v in enumerate(cell.mask) if v]))
        assert cell.deadlock, seed
        # both machines full or at the cap: nothing can move again
        assert not any(cell.mask) and cell.requesting is None


# -- product types ---------------------------------------------------------------------


def test_release_sequence_is_followed_without_skipping():
    # P1: M1 10 s, P2: M2 100 s, n_buf 1, travel 1 s, release P2, P1, P2 (repeated)
    products = [{"name": "P1", "ops": [op("M1", 10)]}, {"name": "P2", "ops": [op("M2", 100)]}]
    cell = two_machines(None, n_buf=1, products=products, release=["P2", "P1", "P2"])
    assert cell.view.source[0].next_type == "P2"
    cell.step(SRC)
    assert cell.view.agvs[0].load.type == "P2" and cell.mask == [0, 0, 0, 1, 0, 0]
    cell.step(IB2)  # t=1: X0 runs on M2 until 101
    cell.step(SRC)
    assert cell.view.agvs[0].load.type == "P1" and cell.mask == [0, 1, 0, 0, 0, 0]
    cell.step(IB1)  # t=3: X1 runs on M1 until 13
    cell.step(SRC)
    assert cell.view.agvs[0].load.type == "P2"
    cell.step(IB2)  # t=5: X2 waits in M2.IB
    # the next release is P2 again (index 3 mod 3 = 0) and M2.IB is full: source is invalid, although a
    # P1 would fit into the empty M1.IB (no skipping)
    assert cell.view.source[0].next_type == "P2"
    assert cell.mask == [0, 0, 1, 0, 1, 0]
    # M1.OB at 6, X1 at 13 (elapsed 8); sink at 14
    assert play(cell, [OB1, SNK]) == [(8, 0), (1, 1)]
    assert cell.mask == [0, 0, 0, 0, 1, 0] and cell.view.source[0].next_type == "P2"


# -- the paper's cycle (Fig. 6) -----------------------------------------------------------


def test_fig6_cycle_from_the_empty_cell_is_25_pph():
    sc = resolve_scenario("paper-set-1")
    cycle = parse_actions(sc, "source, M1.IB, M1.OB, M2.IB, M2.OB, sink")
    # one product at a time: src->M1.IB 10 + M1 50 (the 1 s to M1.OB lies inside) + M1.OB->M2.IB 4
    # + M2 50 + M2.OB->sink 9 + sink->source 21 = 144 s per product; 3600 / 144 = 25
    r = cycle_rate(sc, [], cycle)
    assert r.period_s % 144 == 0 and r.rate == Fraction(1, 144) and r.pph == 25.0


def test_fig6_cycle_after_ramp_up_is_72_pph():
    sc = resolve_scenario("paper-set-1")
    ramp = parse_actions(sc, "source, M1.IB, source, M1.IB, M1.OB, M2.IB")
    cycle = parse_actions(sc, "source, M1.IB, M1.OB, M2.IB, M2.OB, sink")
    # ramp: A at M1 10-60, B dropped at 30, A picked 60 (B starts, ends 110), A on M2 64-114.
    # cycle 1: src 79 (C), M1.IB 89, M1.OB 90 -> B at 110 (C 110-160), M2.IB 114 (A done, B 114-164),
    #          M2.OB 115 (A), sink 124.  cycle 2: src 145, M1.IB 155, M1.OB 156 -> C at 160, M2.IB 164,
    #          M2.OB 165, sink 174: one product every 174 - 124 = 50 s, 3600 / 50 = 72
    r = cycle_rate(sc, ramp, cycle)
    assert r.rate == Fraction(1, 50) and r.pph == 72.0
    cell = Cell(sc)
    play(cell, ramp)
    drops = []
    for _ in range(3):
        for a in cycle:
            cell.step(a)
        drops.append(cell.time)
    assert drops == [124, 174, 224]
