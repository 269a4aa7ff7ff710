"""The questions the scenario and the cell answer (docs/spec.md sections 1 and 2), against values worked
out by hand, and the observer hook of the cell.

Location indices: with two machines ``0 source, 1 M1.IB, 2 M1.OB, 3 M2.IB, 4 M2.OB, 5 sink``; with one
machine ``0 source, 1 M1.IB, 2 M1.OB, 3 sink``.
"""

from __future__ import annotations

import pytest

from mpcbench.cycles import policy_cycle, trace_cycle
from mpcbench.scenario import bundled_names, parse_scenario, resolve_scenario
from mpcbench.sim import Cell, CellObserver, DropTimes

SRC, IB1, OB1, IB2, OB2, SNK = range(6)


def ones(n: int) -> list[list[int]]:
    return [[0 if i == j else 1 for j in range(n)] for i in range(n)]


def cell_of(doc: dict) -> Cell:
    return Cell(parse_scenario(doc))


def one_machine(op_time: int, n_buf: int = 1, n_wpc: int = 5, dynamics: dict | None = None) -> Cell:
    """source, M1.IB, M1.OB, sink with travel s-IB 2, s-OB 3, s-sink 4, IB-OB 1, IB-sink 4, OB-sink 3."""
    doc = {
        "name": "one",
        "cell": {"n_wpc": n_wpc, "n_buf": n_buf, "machines": ["M1"]},
        "transport": {"times": [[0, 2, 3, 4], [2, 0, 1, 4], [3, 1, 0, 3], [4, 4, 3, 0]]},
        "products": [{"name": "P1", "ops": [{"machine": "M1", "time": op_time}]}],
    }
    if dynamics is not None:
        doc["dynamics"] = dynamics
    return cell_of(doc)


def questions(cell: Cell, k: int) -> tuple[bool, int, int | None]:
    """(ready, load, remaining) of machine ``k``, checked to be the same on the cell and on its view."""
    got = (cell.ready(k), cell.load(k), cell.remaining(k))
    assert (cell.view.ready(k), cell.view.load(k), cell.view.remaining(k)) == got
    return got


# -- the scenario: locations ------------------------------------------------------------------------------


def test_paper_cell_locations_by_hand() -> None:
    sc = resolve_scenario("paper-set-1")
    assert (sc.source, sc.sink) == (0, 5)
    assert [sc.ib(k) for k in range(2)] == [1, 3]
    assert [sc.ob(k) for k in range(2)] == [2, 4]
    assert [sc.machine_of(a) for a in range(6)] == [None, 0, 0, 1, 1, None]
    assert [sc.is_ib(a) for a in range(6)] == [False, True, False, True, False, False]
    assert [sc.is_ob(a) for a in range(6)] == [False, False, True, False, True, False]
    for a in (-1, 6):
        with pytest.raises(IndexError):
            sc.machine_of(a)


def test_three_machine_cell_locations_by_hand() -> None:
    sc = resolve_scenario("mix-2types")  # source, M1.IB, M1.OB, M2.IB, M2.OB, M3.IB, M3.OB, sink
    assert (sc.source, sc.sink) == (0, 7)
    assert (sc.ib(2), sc.ob(2), sc.machine_of(5), sc.machine_of(6), sc.machine_of(7)) == (5, 6, 2, 2, None)
    assert not sc.is_ib(7) and not sc.is_ob(7) and not sc.is_ob(0)


@pytest.mark.parametrize("name", bundled_names())
def test_location_answers_agree_with_the_location_names(name: str) -> None:
    sc = resolve_scenario(name)
    locs = sc.locations
    assert locs[sc.source] == "source" and locs[sc.sink] == "sink" and sc.sink == sc.n_locations - 1
    for k, m in enumerate(sc.machines):
        assert locs[sc.ib(k)] == f"{m.name}.IB" and locs[sc.ob(k)] == f"{m.name}.OB"
        assert sc.machine_of(sc.ib(k)) == sc.machine_of(sc.ob(k)) == k
        assert sc.is_ib(sc.ib(k)) and not sc.is_ob(sc.ib(k)) and sc.is_ob(sc.ob(k)) and not sc.is_ib(sc.ob(k))


# -- the cell: ready, load, remaining, next release ------------------------------------------------------


def test_ready_load_remaining_on_the_paper_cell_by_hand() -> None:
    # Ops M1 50 s, M2 50 s; travel source-M1.IB 10, M1.IB-M1.OB 1 (paper Table 2); n_buf 3, n_dl 4.
    cell = Cell(resolve_scenario("paper-set-1"))
    assert questions(cell, 0) == questions(cell, 1) == (False, 0, None)
    cell.step(SRC)  # picked at t = 0
    cell.step(IB1)  # dropped at 10: M1 runs it until 60
    assert cell.time == 10 and questions(cell, 0) == (False, 1, 50)
    cell.step(SRC)  # picked at 20
    cell.step(IB1)  # dropped at 30: waits in IB
    assert cell.time == 30 and questions(cell, 0) == (False, 2, 30)
    cell.step(SRC)  # 40
    cell.step(IB1)  # 50: IB holds two
    assert cell.time == 50 and questions(cell, 0) == (False, 3, 10)
    cell.step(SRC)  # 60: M1 finishes product 1 (to OB, nobody claims it) and starts product 2 (until 110)
    assert cell.time == 60 and questions(cell, 0) == (True, 3, 50)
    cell.step(IB1)  # 70: a fourth product at M1, which is full now (n_dl 4): only M1.OB is valid
    assert cell.time == 70 and questions(cell, 0) == (True, 4, 40)
    assert cell.mask == [0, 0, 1, 0, 0, 0]
    cell.step(OB1)  # 71: takes product 1 at once
    assert cell.time == 71 and questions(cell, 0) == (False, 3, 39)
    assert questions(cell, 1) == (False, 0, None)


def test_blocked_machine_and_its_unclaimed_products_by_hand() -> None:
    # One machine, n_buf 1 (n_dl 3), op 5 s. Products: p1 dropped at 2 (runs 2-7), p2 at 6 (runs 7-12),
    # p1 taken at 7 and dropped at the sink at 10, p3 picked at 14 and dropped at 16 (runs 16-21).
    cell = one_machine(5)
    for a in (0, 1, 0, 1, 2, 3, 0, 1):
        cell.step(a)
    assert cell.time == 16 and questions(cell, 0) == (True, 2, 5)  # p2 waits in OB, unclaimed
    cell.step(0)
    cell.step(1)  # p4 dropped at 20 into IB
    assert cell.time == 20 and questions(cell, 0) == (True, 3, 1)
    assert cell.mask == [0, 0, 1, 0]  # IB full: the source is not valid
    cell.step(2)  # at 21 p3 finishes with OB full (blocked); the AGV takes p2, p3 moves to OB, p4 starts
    assert cell.time == 21 and questions(cell, 0) == (True, 2, 5)


def test_load_counts_the_ib_places_promised_to_agvs_on_their_way() -> None:
    cell = cell_of(
        {
            "name": "two-agv",
            "cell": {"n_wpc": 10, "n_buf": 3, "n_agv": 2, "machines": ["M1", "M2"]},
            "transport": {"times": ones(6)},
            "products": [{"name": "P1", "ops": [{"machine": "M1", "time": 5}, {"machine": "M2", "time": 5}]}],
        }
    )
    cell.step(SRC)  # AGV 0 at t = 0
    cell.step(SRC)  # AGV 1 at t = 0; both pick their products at once
    assert (cell.time, cell.requesting) == (0, 0)
    cell.step(IB1)  # AGV 0 is on its way to M1.IB (arrives at 1)
    assert (cell.time, cell.requesting) == (0, 1)
    assert questions(cell, 0) == (False, 1, None)  # nothing at M1 yet, one place promised
    cell.step(IB1)
    cell.step(SRC)  # AGV 0 at 1, after its drop: M1 runs product 1 until 6, product 2 is on its way
    assert cell.time == 1 and questions(cell, 0) == (False, 2, 5)


def test_next_release_follows_the_sequence_with_claims_in_flight() -> None:
    # Release A, A, B with two AGVs: the second AGV's source claim gets the second A while the first
    # AGV's claim is still in flight; after both pickups the next one is B, then A again.
    cell = cell_of(
        {
            "name": "mix",
            "cell": {"n_wpc": 10, "n_buf": 3, "n_agv": 2, "machines": ["M1", "M2"]},
            "transport": {"times": ones(6)},
            "products": [
                {"name": "A", "ops": [{"machine": "M1", "time": 5}]},
                {"name": "B", "ops": [{"machine": "M2", "time": 5}]},
            ],
            "release_sequence": ["A", "A", "B"],
        }
    )
    a, b = 0, 1
    assert cell.next_release() == cell.view.next_release() == a
    cell.step(SRC)
    assert cell.requesting == 1 and cell.next_release() == a
    cell.step(SRC)
    assert cell.requesting == 0 and cell.next_release() == b
    assert [p.type for p in (cell.agvs[0].load, cell.agvs[1].load)] == [a, a]
    cell.step(IB1)
    cell.step(IB1)
    cell.step(SRC)  # AGV 0 claims the B
    assert cell.next_release() == a
    assert cell.view.source[cell.view.source_claims].next_type == "A"


def test_remaining_of_an_operation_suspended_by_breakdowns_by_hand() -> None:
    # One machine, source -> M1.IB 10 s, M1.IB -> M1.OB 1 s, else 10 s; op 50 s; fixed MTBF 15 s, MTTR 20 s:
    # M1 is down in [15, 35) and [50, 70). The product dropped at 10 runs 10-15 (45 s left), 35-50 (30 left).
    times = [[0 if i == j else 10 for j in range(4)] for i in range(4)]
    times[1][2] = times[2][1] = 1
    cell = cell_of(
        {
            "name": "one-machine",
            "cell": {"n_wpc": 3, "n_buf": 2, "machines": ["M1"], "n_agv": 1},
            "transport": {"times": times},
            "products": [{"name": "P", "ops": [{"machine": "M1", "time": 50}]}],
            "dynamics": {"breakdowns": {"mtbf": 15, "mttr": 20, "distribution": "fixed"}},
        }
    )
    cell.step(0)
    cell.step(1)
    assert cell.time == 10 and questions(cell, 0) == (False, 1, 50)  # running until 60
    cell.step(0)
    assert cell.time == 20 and questions(cell, 0) == (False, 1, 45)  # suspended
    assert cell.view.machines[0].suspended_s == 45
    cell.step(1)
    assert cell.time == 30 and questions(cell, 0) == (False, 2, 45)  # still down; the second product waits in IB
    cell.step(0)
    assert cell.time == 40 and questions(cell, 0) == (False, 2, 40)  # repaired at 35: runs until 80
    assert cell.view.machines[0].suspended_s is None
    cell.step(1)
    assert cell.time == 50 and questions(cell, 0) == (False, 3, 30)  # down again at 50 with 30 s left


# -- the observer hook --------------------------------------------------------------------------------------


class Recorder(CellObserver):
    """Everything but ``handled``, in the order the cell tells it."""

    def __init__(self) -> None:
        self.log: list[tuple] = []
        self.handled_times: list[int] = []

    def departed(self, time: int, agv: int, origin: int, destination: int, loaded: bool) -> None:
        self.log.append(("departed", time, agv, origin, destination, loaded))

    def arrived(self, time: int, agv: int) -> None:
        self.log.append(("arrived", time, agv))

    def parked(self, time: int, agv: int) -> None:
        self.log.append(("parked", time, agv))

    def picked(self, time: int, agv: int) -> None:
        self.log.append(("picked", time, agv))

    def reached_sink(self, time: int, agv: int) -> None:
        self.log.append(("sink", time, agv))

    def op_started(self, time: int, machine: int, finish: int) -> None:
        self.log.append(("op", time, machine, finish))

    def blocked(self, time: int, machine: int) -> None:
        self.log.append(("blocked", time, machine))

    def unblocked(self, time: int, machine: int) -> None:
        self.log.append(("unblocked", time, machine))

    def handled(self, time: int) -> None:
        self.handled_times.append(time)


def test_observer_is_told_one_product_through_the_paper_cell_by_hand() -> None:
    # travel source-M1.IB 10, M1.IB-M1.OB 1, M1.OB-M2.IB 4, M2.IB-M2.OB 1, M2.OB-sink 9; ops 50 s each
    cell = Cell(resolve_scenario("paper-set-1"))
    rec = Recorder()
    cell.add_observer(rec)
    for a in (SRC, IB1, OB1, IB2, OB2, SNK):
        cell.step(a)
    assert rec.log == [
        ("departed", 0, 0, SRC, SRC, False),
        ("arrived", 0, 0),
        ("picked", 0, 0),
        ("departed", 0, 0, SRC, IB1, True),
        ("arrived", 10, 0),
        ("op", 10, 0, 60),
        ("departed", 10, 0, IB1, OB1, False),
        ("arrived", 11, 0),
        ("parked", 11, 0),
        ("picked", 60, 0),
        ("departed", 60, 0, OB1, IB2, True),
        ("arrived", 64, 0),
        ("op", 64, 1, 114),
        ("departed", 64, 0, IB2, OB2, False),
        ("arrived", 65, 0),
        ("parked", 65, 0),
        ("picked", 114, 0),
        ("departed", 114, 0, OB2, SNK, True),
        ("arrived", 123, 0),
        ("sink", 123, 0),
    ]
    assert set(rec.handled_times) == {0, 10, 11, 60, 64, 65, 114, 123}


def test_observer_is_told_of_blocking_by_hand() -> None:
    cell = one_machine(5)
    rec = Recorder()
    cell.add_observer(rec)
    for a in (0, 1, 0, 1, 2, 3, 0, 1, 0, 1, 2):
        cell.step(a)
    assert [e for e in rec.log if e[0] in ("blocked", "unblocked", "sink")] == [
        ("sink", 10, 0),
        ("blocked", 21, 0),
        ("unblocked", 21, 0),
    ]
    # the hand-over at 21: p4 starts as p3 leaves the slot, the AGV has p2, then the unblocking is told
    assert rec.log[-3:] == [("op", 21, 0, 26), ("picked", 21, 0), ("unblocked", 21, 0)]


def test_drop_times_detach_and_clones_have_no_observers() -> None:
    cell = Cell(resolve_scenario("paper-set-1"))
    drops = DropTimes()
    cell.add_observer(drops)
    for a in (SRC, IB1, OB1, IB2, OB2, SNK):
        cell.step(a)
    assert drops.times == [123]
    twin = cell.clone()
    cell.remove_observer(drops)
    for c in (cell, twin):
        for a in (SRC, IB1, OB1, IB2, OB2, SNK):
            c.step(a)
    assert drops.times == [123]  # neither the detached cell nor its clone told it of the second drop
    assert cell.finished == twin.finished == 2


def test_an_observer_changes_nothing() -> None:
    sc = resolve_scenario("line-4m-2agv")
    plain, watched = Cell(sc), Cell(sc)
    rec = Recorder()
    watched.add_observer(rec)
    watched.add_observer(DropTimes())
    for i in range(3000):
        a = plain.mask.index(1) if i % 3 else len(plain.mask) - 1 - plain.mask[::-1].index(1)
        assert plain.step(a) == watched.step(a)
        assert plain.state_key() == watched.state_key()
    assert len([e for e in rec.log if e[0] == "sink"]) == plain.finished > 0


def test_trace_cycle_of_the_fifo_cycle_on_the_paper_cell() -> None:
    from mpcbench.baselines.rules import FifoController

    sc = resolve_scenario("paper-set-1")
    pc = policy_cycle(FifoController(sc), sc)
    tr = trace_cycle(sc, pc["ramp_up"], pc["cycle"])
    assert tr["period_s"] == pc["period_s"] and tr["products"] == pc["products_per_cycle"]
    t0, t1 = tr["t0"], tr["t1"]
    # in one period every product is moved (n ops + 1) times and each machine runs once per product
    in_period = [m for m in tr["moves"] if t0 <= m[0] < t1 and m[5]]
    assert len(in_period) == 3 * tr["products"]
    assert len([o for o in tr["ops"] if t0 <= o[0] < t1]) == 2 * tr["products"]


def test_a_cell_runs_plain_unless_an_observer_wants_more_than_sink_drops() -> None:
    cell = Cell(resolve_scenario("paper-set-1"))
    drops, rec = DropTimes(), Recorder()
    cell.add_observer(drops)
    assert type(cell) is Cell  # a sink-drop recorder costs one test per drop, as before
    cell.add_observer(rec)
    assert type(cell) is not Cell and isinstance(cell, Cell)
    assert type(cell.clone()) is Cell
    cell.remove_observer(rec)
    assert type(cell) is Cell
    cell.step(SRC)
    assert rec.log == [] and drops.times == []


def test_agv_remaining_counts_down_to_the_arrival_and_is_none_while_waiting() -> None:
    doc = {
        "name": "one-two-agvs",
        "cell": {"n_wpc": 2, "n_buf": 2, "machines": ["M1"], "n_agv": 2, "agv_start": "source"},
        "transport": {"times": [[0, 2, 3, 4], [2, 0, 1, 4], [3, 1, 0, 3], [4, 4, 3, 0]]},
        "products": [{"name": "P1", "ops": [{"machine": "M1", "time": 10}]}],
    }
    cell = cell_of(doc)
    assert cell.requesting == 0 and cell.agv_remaining(0) is None and cell.agv_remaining(1) is None
    cell.step(0)  # AGV 0 claims a WPC at the source, 0 s away: its arrival is pending now
    assert (cell.requesting, cell.time) == (1, 0) and cell.agv_remaining(0) == 0
    cell.step(0)  # AGV 1 claims the other; both arrive, pick up and ask again, loaded (AGV 0 first)
    assert (cell.requesting, cell.time) == (0, 0)
    cell.step(1)  # AGV 0 to M1.IB: 2 s (plus no unload time)
    assert (cell.requesting, cell.time) == (1, 0)
    assert cell.agv_remaining(0) == 2 == cell.view.agv_remaining(0)
    assert cell.agv_remaining(1) is None  # the asking AGV has no pending event
