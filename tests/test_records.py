"""The typed records of the store: every committed record reads back and writes back what it read; the optimum's
older layout is read by the one migration (tests/data/layout1_store: rows the old code wrote) or refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mpcbench.records import (
    OPTIMUM_LAYOUT,
    WITHIN,
    Bounds,
    CertifiedSchedule,
    CyclicStage,
    LayoutError,
    OptimumResult,
    OptimumStatus,
    ReferenceKind,
    ReplayStatus,
    RouteSchedule,
    RunRecord,
    WindowedStage,
    migrate_optimum,
    within_tolerance,
)
from mpcbench.store import SCHEMA, RecordStatus, read_record

REPO = Path(__file__).resolve().parent.parent
RECORDS = sorted((REPO / "results" / "records").rglob("*.json"))
CACHE = sorted(p for p in (REPO / "results" / "optimum-cache").glob("*.json") if not p.name.endswith(".play.json"))
LAYOUT1 = Path(__file__).resolve().parent / "data" / "layout1_store"  # solve.json rows of model version 9


def _result(path: Path) -> tuple[str, dict]:
    rec = json.loads(path.read_text())
    return rec["kind"], rec["result"]


def _old_reference(old: dict) -> tuple[str | None, float | None]:
    """The reference the old code wrote into a layout-1 row: its kind, and its value (the best known value, or
    on a stochastic cell the availability bound)."""
    value = old["best_known_pph"] if old["reference"] != "availability" else old["availability_bound_pph"]
    return old["reference"], value


@pytest.mark.skipif(not RECORDS, reason="no committed reference run")
def test_every_committed_record_reads_and_writes_back_its_values():
    """Every committed record reads as its typed record and writes back what it read; an optimum row of this
    layout exactly, one of the older layout (until the reference run is remade) with the old code's reference."""
    fleets = 0
    for path in RECORDS:
        kind, result = _result(path)
        if kind == "solve":
            rec = OptimumResult.from_dict(result)
            assert isinstance(rec.cyclic.status, OptimumStatus)
            back = rec.to_dict()
            if rec.schedule is not None and rec.schedule.routes is not None:
                fleets += 1
                assert back["cyclic"]["schedule"]["cycle"] == back["cyclic"]["schedule"]["ramp_up"] == []
            assert OptimumResult.from_dict(back) == rec
            if result.get("layout") == OPTIMUM_LAYOUT:
                assert back == result, path
            else:
                assert ((rec.kind and rec.kind.value), rec.pph) == _old_reference(result), path
            continue
        rec = RunRecord.from_dict(result)
        assert rec.trained == (kind == "train")
        back = rec.to_dict()
        assert set(back) == set(result)  # the training keys exactly on training records
        assert RunRecord.from_dict(back) == rec
        assert {k: back[k] for k in result} == result, path
    assert fleets >= 1


@pytest.mark.skipif(not RECORDS, reason="no committed reference run")
def test_the_committed_results_are_of_this_layout():
    """The committed reference run's optimum rows and the optimum cache are of this version (remade, not
    patched): every optimum row of this layout and this schema, every cache entry readable by this solver (an
    entry of another version is never read: it would be dead weight, and every cell solved again). The other
    records may keep schema 1, which differs only in a solve record's result."""
    from mpcbench.baselines.optimum.cache import read_entry

    stale = []
    for path in RECORDS:
        status, rec = read_record(path)
        assert status is RecordStatus.OK and rec is not None, path
        if rec["kind"] == "solve" and (rec["schema"] != SCHEMA or rec["result"].get("layout") != OPTIMUM_LAYOUT):
            stale.append(path.relative_to(REPO).as_posix())
    for path in CACHE:
        d = json.loads(path.read_text())
        if read_entry(path, d.get("content_hash", "")) is None:
            stale.append(path.relative_to(REPO).as_posix())
    assert not stale, f"{len(stale)} committed results of an older version (regenerate results/): {stale[:5]}"


def test_the_committed_cache_names_its_plays_by_file_name():
    """A cache entry names its windowed play relative to itself wherever it names it (the play beside it): no
    path of the machine that solved it."""
    named = 0
    for path in CACHE:
        d = json.loads(path.read_text())
        if d.get("layout") != OPTIMUM_LAYOUT or d["windowed"]["play"] is None:
            continue
        names = {d["windowed"]["play"], d["best_known_play"], (d["certificate"] or {}).get("play")}
        assert names == {path.name[: -len(".json")] + ".play.json"}, (path.name, names)
        named += 1
    assert named >= 1 or not CACHE


def test_cache_files_read_with_their_status_and_routes():
    statuses = set()
    for path in CACHE:
        rec = OptimumResult.from_dict(json.loads(path.read_text()))
        statuses.add(rec.cyclic.status)
        d = json.loads(json.dumps(rec.to_dict()))
        assert d["cyclic"]["status"] == rec.cyclic.status.value and d["kind"] == (rec.kind and rec.kind.value)
        if rec.schedule is not None and rec.schedule.routes is not None:
            assert d["cyclic"]["schedule"]["routes"] == rec.schedule.routes.to_dict()
    assert OptimumStatus.OPTIMAL in statuses


CYCLE = ("source", "M1.IB", "M1.OB", "M2.IB", "M2.OB", "sink")


def _row(cyclic: CyclicStage, *, stochastic: bool = False, long_run: float | None = None) -> OptimumResult:
    return OptimumResult("cell", "hash", stochastic, cyclic, WindowedStage(None, "not run"), Bounds(long_run=long_run))


def test_stochastic_row_keys_and_reference():
    proven = CyclicStage(OptimumStatus.OPTIMAL, 72.0, schedule=CertifiedSchedule(50, 1, cycle=CYCLE))
    det = _row(proven, long_run=72.0)
    assert det.reference is not None and det.reference.kind == "proven" and det.reference.pph == 72.0
    d = det.to_dict()
    assert not d["stochastic"] and "sweep" not in d and d["certificate"]["routes"] is None
    assert (d["kind"], d["pph"], d["certificate"]["kind"], d["why"]) == ("proven", 72.0, "cycle", "")
    nothing = CyclicStage(OptimumStatus.NOT_SOLVED, None, "not solved: stochastic dynamics")
    sto = _row(nothing, stochastic=True)
    assert sto.stochastic and sto.reference is None and sto.kind is None
    assert sto.to_dict()["pph"] is None and "stochastic dynamics" in sto.why  # null, and why: never a 0
    bound = _row(nothing, stochastic=True, long_run=60.0)
    assert bound.reference is not None and bound.reference.is_bound and bound.pph == 60.0
    assert bound.to_dict()["best_known_pph"] is None and bound.gap is None and bound.certificate is None
    assert _row(nothing).reference is None  # nothing certified, nothing to compare with
    uncertified = CyclicStage(OptimumStatus.FEASIBLE, 50.0)  # a value without a certified schedule counts not
    assert _row(uncertified, long_run=60.0).reference is None
    with pytest.raises(ValueError):
        CyclicStage(status="OPTIMAL", pph=None)


def test_route_schedule_round_trip():
    routes = RouteSchedule("order", ("0:M1.OB", "0:M2.IB"))
    stage = CyclicStage(OptimumStatus.FEASIBLE, 72.0, schedule=CertifiedSchedule(50, 1, routes=routes))
    r = _row(stage, long_run=80.0)
    assert r.schedule is not None and r.schedule.moves == routes.moves and r.kind is ReferenceKind.CYCLIC
    assert OptimumResult.from_dict(json.loads(json.dumps(r.to_dict()))) == r


def test_within_one_percent_is_one_definition():
    assert WITHIN == 0.01
    assert within_tolerance(99.0, 100.0) and within_tolerance(100.0, 100.0)
    assert within_tolerance(0.99 * 72.0, 72.0)  # the float product itself counts
    assert not within_tolerance(98.99, 100.0)


# -- the older layout -------------------------------------------------------------------------------------------
def _layout1(cell: str) -> dict:
    """The store record of ``cell`` in the layout-1 fixture (schema 1: readable, as committed)."""
    status, rec = read_record(LAYOUT1 / "records" / cell / "optimum" / "solve.json")
    assert status is RecordStatus.OK and rec is not None and rec["schema"] == 1
    assert "layout" not in rec["result"] and "reference" in rec["result"]  # layout 1 indeed
    return rec["result"]


@pytest.mark.parametrize("cell", ["paper-set-1", "jobshop-20-seed0", "line-4m-2agv", "paper-set-1-breakdowns"])
def test_a_layout_1_row_migrates_to_the_reference_the_old_code_gave(cell: str):
    old = _layout1(cell)
    res = OptimumResult.from_dict(old)
    kind, value = _old_reference(old)
    assert res.kind is not None and res.kind.value == kind and res.pph == value
    assert res.gap == old["gap"] and res.proven == old["proven"]
    assert (res.bounds.long_run, res.bounds.window, res.bounds.fluid) == (
        old["upper_bound_pph"],
        old["window_bound_pph"],
        old["fluid_bound_pph"],
    )
    assert res.bounds.simple == old["bounds"] and res.cyclic.status.value == old["status"]
    assert res.rules.pph == old["rule_pph"] and res.rules.best == old["best_rule"]
    again = res.to_dict()  # now layout 2, which reads back as itself
    assert again["layout"] == OPTIMUM_LAYOUT and migrate_optimum(again) is again
    assert OptimumResult.from_dict(json.loads(json.dumps(again))) == res


def test_a_layout_1_windowed_row_has_no_cyclic_value_and_keeps_its_play():
    """jobshop-20-seed0: the old row's ``pph`` 0.0 was no measurement (nothing replay-certified): the cyclic stage
    now has None, the replay's verdict is "not certified" (no repeating state), not a mismatch."""
    old = _layout1("jobshop-20-seed0")
    assert old["pph"] == 0.0 and old["replay_pph"] is None and old["cpsat_pph"]
    res = OptimumResult.from_dict(old)
    assert res.cyclic.pph is None and res.schedule is None and res.cyclic.replay is ReplayStatus.NOT_CERTIFIED
    assert res.cyclic.cpsat_pph == old["cpsat_pph"] and res.cyclic.message == old["message"]
    assert res.kind is ReferenceKind.WINDOWED and res.certificate == "play" and res.play == old["best_known_play"]
    w = res.windowed
    assert (w.pph, w.source, w.evaluations, w.decisions) == (
        old["windowed_pph"],
        old["windowed_source"],
        old["windowed_evaluations"],
        old["windowed_decisions"],
    )
    assert res.messages == (old["reference_message"],)


def test_a_layout_1_proven_row_keeps_its_cycle_and_the_sweeps_part():
    old = _layout1("paper-set-1")
    res = OptimumResult.from_dict(old)
    assert res.kind is ReferenceKind.PROVEN and res.cyclic.replay is ReplayStatus.OK and res.certificate == "cycle"
    s = res.schedule
    assert s is not None and s.routes is None
    assert (list(s.ramp_up), list(s.cycle), s.period_s, s.products) == (
        old["ramp_up"],
        old["cycle"],
        old["period_s"],
        old["products_per_cycle"],
    )
    assert s.pph == old["pph"] and len(res.cyclic.per_k) == len(old["per_k"])
    assert res.sweep is not None and list(res.sweep.display_cycle or ()) == old["display_cycle"]
    assert res.sweep.trace == old["trace"] and res.sweep.deterministic is None


def test_a_layout_1_fleet_row_keeps_its_routes():
    old = _layout1("line-4m-2agv")
    res = OptimumResult.from_dict(old)
    s = res.schedule
    assert s is not None and s.routes == RouteSchedule.from_dict(old["routes"]) and not s.cycle and not s.ramp_up
    assert s.moves == tuple(old["routes"]["moves"]) and (s.period_s, s.products) == (50, 1)
    assert res.kind is ReferenceKind.PROVEN and res.cyclic.replay is ReplayStatus.OK


def test_a_layout_1_stochastic_row_keeps_its_deterministic_twin():
    old = _layout1("paper-set-1-breakdowns")
    res = OptimumResult.from_dict(old)
    assert res.stochastic and res.kind is ReferenceKind.AVAILABILITY and res.cyclic.pph is None  # not the old 0.0
    twin = res.sweep.deterministic if res.sweep is not None else None
    assert twin is not None and (twin.pph, twin.proven, twin.period_s) == (72.0, True, 50)
    assert twin.content_hash == old["deterministic"]["content_hash"]
    assert res.reference is not None and res.reference.deterministic_pph == 72.0
    assert res.reference.describe() == "availability bound 67.50 (stochastic cell; deterministic twin 72.00)"
    assert res.windowed.pph is None and res.play is None and res.bounds.window is None


def test_the_report_reads_a_store_of_the_older_schema():
    """The fixture's schema-1 store reads (:func:`mpcbench.report_data.load_store`), each row's reference the old
    code's."""
    from mpcbench.report_data import load_store

    data = load_store(LAYOUT1)
    assert sorted(data.optimum) == ["jobshop-20-seed0", "line-4m-2agv", "paper-set-1", "paper-set-1-breakdowns"]
    for cell, res in data.optimum.items():
        assert ((res.kind and res.kind.value), res.pph) == _old_reference(_layout1(cell))


def test_an_older_layout_is_refused_with_what_to_do(tmp_path: Path):
    """A row older than layout 1 (no ``reference`` key: before model version 7) holds no windowed search or
    window bound to migrate: refused, saying to solve again; the report names the record and what to do."""
    older = {k: v for k, v in _layout1("paper-set-1").items() if k not in ("reference", "best_known_pph", "gap")}
    older["settings"] = {**older["settings"], "model_version": 6}
    with pytest.raises(LayoutError, match="solve the cell again"):
        migrate_optimum(older)
    with pytest.raises(LayoutError, match="solve the cell again"):
        OptimumResult.from_dict(older)
    with pytest.raises(LayoutError, match="solve the cell again"):
        OptimumResult.from_dict({**OptimumResult.from_dict(_layout1("paper-set-1")).to_dict(), "layout": 3})

    from mpcbench.report_data import RecordFormatError, load_store
    from mpcbench.store import RecordKey, make_record, write_record

    rec = make_record("solve", RecordKey("paper-set-1", "optimum", None), "hash", {"kind": "solve"}, {}, 0.1, older)
    path = write_record(tmp_path, rec)
    with pytest.raises(RecordFormatError, match="solve the cell again") as err:
        load_store(tmp_path)
    assert str(path) in str(err.value)
