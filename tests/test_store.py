"""The results store: atomic writes, validation on read (truncated, tampered, stale), temporary files."""

from __future__ import annotations

import json
import os

import pytest

from mpcbench import store
from mpcbench.store import RecordKey, RecordStatus


def _record(seed: int | None = 0, pph: float = 72.0, scenario_hash: str = "abc", episodes: int = 10) -> dict:
    key = RecordKey("paper-set-1", "fifo", seed)
    cfg = {"kind": "evaluate", "controller": "fifo", "seed": seed, "episodes": episodes}
    return store.make_record("evaluate", key, scenario_hash, cfg, {"mpcbench": "0"}, 0.5, {"pph": pph})


def test_roundtrip_and_layout(tmp_path):
    rec = _record(3)
    path = store.write_record(tmp_path, rec)
    assert path == tmp_path / "records" / "paper-set-1" / "fifo" / "seed-3.json"
    status, back = store.read_record(path)
    assert status is RecordStatus.OK and back == rec
    solve = store.RecordKey("paper-set-1", "optimum", None)
    assert store.record_path(tmp_path, solve).name == "solve.json"
    assert oct(path.stat().st_mode & 0o777) == "0o644"


def test_unsafe_controller_names_make_safe_folders():
    assert store.safe_name("pkg.mod:make") == "pkg.mod_make"
    assert store.safe_name("../../etc") == "_etc" or "/" not in store.safe_name("../../etc")
    assert "/" not in store.RecordKey("a/b", "ppo:/x/y.pt", 0).relpath().parent.name


def test_missing_truncated_tampered_are_detected(tmp_path):
    key = RecordKey("paper-set-1", "fifo", 0)
    assert store.read_record(store.record_path(tmp_path, key))[0] is RecordStatus.MISSING
    path = store.write_record(tmp_path, _record(0))
    raw = path.read_bytes()
    for cut in (0, 1, len(raw) // 2, len(raw) - 3):
        path.write_bytes(raw[:cut])
        assert store.read_record(path)[0] is RecordStatus.CORRUPT, cut
    d = json.loads(raw)
    d["result"]["pph"] = 71.9  # edited by hand: the checksum no longer matches
    path.write_text(json.dumps(d))
    assert store.read_record(path)[0] is RecordStatus.CORRUPT
    d = json.loads(raw)
    del d["versions"]
    path.write_text(json.dumps(d))
    assert store.read_record(path)[0] is RecordStatus.CORRUPT
    path.write_bytes(b"\xff\xfe not json")
    assert store.read_record(path)[0] is RecordStatus.CORRUPT


def test_stale_scenario_or_config(tmp_path):
    rec = _record(0, scenario_hash="h1", episodes=10)
    store.write_record(tmp_path, rec)
    key = RecordKey("paper-set-1", "fifo", 0)
    ch = rec["config_hash"]
    assert store.check_record(tmp_path, key, "h1", ch)[0] is RecordStatus.OK
    assert store.check_record(tmp_path, key, "h2", ch)[0] is RecordStatus.STALE
    other = _record(0, scenario_hash="h1", episodes=11)["config_hash"]
    assert other != ch and store.check_record(tmp_path, key, "h1", other)[0] is RecordStatus.STALE


def test_config_hash_is_order_free():
    assert store.config_hash({"a": 1, "b": [1, 2]}) == store.config_hash({"b": [1, 2], "a": 1})
    assert store.config_hash({"a": 1}) != store.config_hash({"a": 2})


def test_a_failed_write_leaves_the_old_record(tmp_path, monkeypatch):
    path = store.write_record(tmp_path, _record(0, pph=10.0))

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        store.write_record(tmp_path, _record(0, pph=20.0))
    monkeypatch.undo()
    status, rec = store.read_record(path)
    assert status is RecordStatus.OK and rec["result"]["pph"] == 10.0
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # the temporary file is gone


def test_leftover_temporary_files_are_ignored_and_cleaned(tmp_path):
    path = store.write_record(tmp_path, _record(0))
    tmp = path.parent / (path.name + ".tmp-abc123")
    tmp.write_text('{"half": ')
    assert [p.name for p, _, _ in store.iter_records(tmp_path)] == [path.name]
    assert store.clean_temporary(tmp_path) == 1 and not tmp.exists() and path.exists()


def test_iter_records_reports_status(tmp_path):
    store.write_record(tmp_path, _record(0))
    bad = store.write_record(tmp_path, _record(1))
    bad.write_text("{")
    statuses = {p.name: st for p, st, _ in store.iter_records(tmp_path)}
    assert statuses == {"seed-0.json": RecordStatus.OK, "seed-1.json": RecordStatus.CORRUPT}
