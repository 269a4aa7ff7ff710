"""Every figure the README, docs/ and experiments/README.md quote is recomputed from the committed data.

:mod:`claims` holds the claims (each a function of the records, curves and experiment outputs that returns the
phrase a document must contain) and the check: every claim's phrase is in its document, every figure of the
documents' prose is covered by a claim, a generated fragment or a listed constant, and every page the report
writes is what it would write now from the records. A result edited in the store (one ``ppo-paper`` seed's
``pph``) must make the check fail; a timing edited there must not: both tried here on a copy of the store.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import claims
import pytest

from mpcbench.store import RecordStatus, read_record

STORE = Path(os.environ.get("MPCBENCH_CLAIMS_STORE", claims.ROOT / "results"))  # another store: a regenerated copy
EDITED = ("paper-set-1", "ppo-paper", 0)  # the record the edits go to: a seed of Table 4's learned column
TIMING = (
    "wall_s",
    "cpu_s",
)  # a record's timing, top level (its `created` is provenance: results/README.md); in its result:
RESULT_TIMING = ("eval_wall_s", "train_wall_s")
TRAIN_TIMING = ("wall_s", "train_s", "cpu_s")


@pytest.fixture(scope="module")
def committed() -> list[str]:
    return claims.check(STORE)


def test_the_documents_say_what_the_records_say(committed):
    assert committed == [], "\n".join(committed)


def test_the_readme_is_short():
    size = len((claims.ROOT / "README.md").read_bytes())
    assert size <= 12_000, f"README.md is {size} bytes"


def _copy(tmp: Path) -> Path:
    """The store (what the check reads: records, manifest, curves, pages, PNGs, the cache), without PDFs and weights."""
    out = tmp / "results"

    def skip(folder: str, names: list[str]) -> set[str]:
        return {n for n in names if n.endswith((".pdf", ".pt")) or n in ("runs", "quick")}

    shutil.copytree(STORE, out, ignore=skip)
    return out


def _rewrite(path: Path, edit) -> None:
    """Edit a record by hand, as a user would, and seal it again: its checksum is the SHA-256 of its canonical JSON
    without the checksum (mpcbench/store.py), so the store reads the edited record as valid."""
    rec = json.loads(path.read_text(encoding="utf-8"))
    edit(rec)
    body = {k: v for k, v in rec.items() if k != "checksum"}
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=True)
    rec["checksum"] = hashlib.sha256(canonical.encode()).hexdigest()
    path.write_text(json.dumps(rec, indent=1), encoding="utf-8")
    status, _ = read_record(path)
    assert status is RecordStatus.OK


def _record(store: Path) -> Path:
    scenario, label, seed = EDITED
    return store / "records" / scenario / label / f"seed-{seed}.json"


@pytest.mark.slow
def test_an_edited_result_fails_the_check_and_an_edited_timing_does_not(committed, tmp_path):
    store = _copy(tmp_path)

    def timing(rec: dict) -> None:
        for k in TIMING:
            rec[k] = 0.0
        for k in RESULT_TIMING:
            rec["result"][k] = 123.0
        for k in TRAIN_TIMING:
            rec["result"]["train"][k] = 456.0

    _rewrite(_record(store), timing)
    assert claims.check(store) == committed  # timing is no result: nothing changes

    def result(rec: dict) -> None:
        rec["result"]["pph"] = round(rec["result"]["pph"] - 1.0, 1)  # one seed one PPH lower

    _rewrite(_record(store), result)
    found = claims.check(store)
    new = [p for p in found if p not in committed]
    assert any("claim" in p for p in new), new  # a figure of the prose no longer holds
    assert any(p.startswith("results/") and "not what" in p for p in new), new  # the report's pages are stale
