"""The typed records of the store: every committed record reads back, and writes back what it read."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mpcbench.records import (
    WITHIN,
    OptimumRecord,
    OptimumStatus,
    RouteSchedule,
    RunRecord,
    within_tolerance,
)

REPO = Path(__file__).resolve().parent.parent
RECORDS = sorted((REPO / "results" / "records").rglob("*.json"))
CACHE = sorted((REPO / "results" / "optimum-cache").glob("*.json"))


def _result(path: Path) -> tuple[str, dict]:
    rec = json.loads(path.read_text())
    return rec["kind"], rec["result"]


@pytest.mark.skipif(not RECORDS, reason="no committed reference run")
def test_every_committed_record_reads_and_writes_back_its_values():
    fleets = 0
    for path in RECORDS:
        kind, result = _result(path)
        if kind == "solve":
            rec = OptimumRecord.from_dict(result)
            assert isinstance(rec.status, OptimumStatus)
            back = rec.to_dict()
            if rec.routes is not None and result.get("routes") is not None:  # today's format: its own field
                fleets += 1
                assert result["routes"] == back["routes"] and back["cycle"] == back["ramp_up"] == []
            elif rec.routes is not None:  # the older format: the fleet schedule in cycle / ramp_up
                fleets += 1
                assert result["ramp_up"] == [f"@route:{rec.routes.mode}"]
                assert list(rec.routes.moves) == result["cycle"] == back["routes"]["moves"]
                assert back["cycle"] == back["ramp_up"] == []
                result = {k: v for k, v in result.items() if k not in ("cycle", "ramp_up")}
            assert OptimumRecord.from_dict(back) == rec
        else:
            rec = RunRecord.from_dict(result)
            assert rec.trained == (kind == "train")
            back = rec.to_dict()
            assert set(back) == set(result)  # the training keys exactly on training records
            assert RunRecord.from_dict(back) == rec
        assert {k: back[k] for k in result} == result, path
    assert fleets >= 1


def test_cache_files_read_with_their_status_and_routes():
    statuses = set()
    for path in CACHE:
        rec = OptimumRecord.from_dict(json.loads(path.read_text()))
        statuses.add(rec.status)
        assert json.loads(json.dumps(rec.to_dict()))["status"] == rec.status.value
    assert OptimumStatus.OPTIMAL in statuses


def test_stochastic_row_keys_and_reference():
    det = OptimumRecord(pph=72.0, proven=True, status="optimal")
    assert det.reference is not None and det.reference.kind == "proven" and det.reference.pph == 72.0
    assert "availability_bound_pph" not in det.to_dict() and det.to_dict()["routes"] is None
    sto = OptimumRecord(availability_bounds={"machine": 60.0, "best": None}, availability_bound_pph=None)
    assert sto.stochastic and sto.reference is None
    assert sto.to_dict()["availability_bound_pph"] is None  # the key is there on a stochastic row
    bound = OptimumRecord(availability_bounds={"best": 60.0}, availability_bound_pph=60.0, pph=0.0)
    assert bound.reference is not None and bound.reference.is_bound
    assert OptimumRecord().reference is None  # nothing certified, nothing to compare with
    with pytest.raises(ValueError):
        OptimumRecord(status="OPTIMAL")


def test_route_schedule_round_trip():
    r = OptimumRecord(routes=RouteSchedule("order", ("0:M1.OB", "0:M2.IB")), status=OptimumStatus.FEASIBLE)
    assert OptimumRecord.from_dict(json.loads(json.dumps(r.to_dict()))) == r


def test_within_one_percent_is_one_definition():
    assert WITHIN == 0.01
    assert within_tolerance(99.0, 100.0) and within_tolerance(100.0, 100.0)
    assert within_tolerance(0.99 * 72.0, 72.0)  # the float product itself counts
    assert not within_tolerance(98.99, 100.0)
