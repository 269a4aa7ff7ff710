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
import math
import os
import re
import shutil
from pathlib import Path
from typing import Any

import claims
import pytest

from mpcbench.scenario import resolve_scenario
from mpcbench.store import RecordStatus, read_record

REPO = claims.ROOT
ELLIPSIS = "…"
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


def test_the_documents_cite_no_archived_experiment():
    """The archive holds outputs of superseded code: the README and the docs cite none of it."""
    for doc in ["README.md", *sorted(f"docs/{p.name}" for p in (REPO / "docs").glob("*.md"))]:
        text = (REPO / doc).read_text(encoding="utf-8")
        assert "experiments/archive/" not in text and "../experiments/archive" not in text, doc
        for m in re.finditer(r"experiments/results/([\w.-]+)", text):
            assert (REPO / "experiments" / "results" / m.group(1)).is_dir(), (doc, m.group(0))


def test_every_experiment_folder_names_its_commit_and_command():
    """Each folder of experiments/results/ says which commit's code made it and the command that did."""
    for readme in sorted((REPO / "experiments" / "results").glob("*/README.md")):
        text = readme.read_text(encoding="utf-8")
        commit = r"`[0-9a-f]{7,12}(-dirty)?`|\| [0-9a-f]{7,12}(-dirty)? \||commit [0-9a-f]{7,12}\b"
        assert re.search(commit, text), readme.parent.name
        assert "python experiments/" in text, readme.parent.name


def test_every_png_of_the_figures_folder_is_shown_by_the_report():
    """The report owns results/figures/: every PNG there is named in results/report.md."""
    report = (STORE / "report.md").read_text(encoding="utf-8")
    pngs = sorted(p.name for p in (STORE / "figures").glob("*.png"))
    assert pngs and [p for p in pngs if f"figures/{p}" not in report] == []


def _json_blocks(path: Path) -> list[str]:
    return re.findall(r"```json\n(.*?)\n```", path.read_text(encoding="utf-8"), flags=re.S)


def _same(shown: Any, actual: Any, where: str) -> list[str]:
    """Where ``shown`` (an abridged copy: ``"…"`` stands for anything, a number is rounded as written, a string
    that ends in ``…`` is a prefix) differs from ``actual``."""
    if shown == ELLIPSIS or shown == [ELLIPSIS]:
        return []
    if isinstance(shown, dict):
        if not isinstance(actual, dict):
            return [f"{where}: a dict in the docs, {actual!r} in the data"]
        out = []
        for k, v in shown.items():
            if k == ELLIPSIS:
                continue
            if k not in actual:
                out.append(f"{where}.{k}: not in the data")
            else:
                out += _same(v, actual[k], f"{where}.{k}")
        return out
    if isinstance(shown, bool) or shown is None:
        return [] if shown is actual else [f"{where}: {shown!r} in the docs, {actual!r} in the data"]
    if isinstance(shown, (int, float)):
        if not isinstance(actual, (int, float)) or isinstance(actual, bool):
            return [f"{where}: {shown!r} in the docs, {actual!r} in the data"]
        text = repr(shown)
        digits = len(text.partition(".")[2]) if "." in text else 0
        ok = math.isclose(round(actual, digits), shown, abs_tol=10 ** -(digits + 3))
        return [] if ok else [f"{where}: {shown!r} in the docs, {actual!r} in the data"]
    if isinstance(shown, str):
        if shown.endswith(ELLIPSIS) or ELLIPSIS in shown:
            head = shown.split(ELLIPSIS)[0]
            ok = isinstance(actual, str) and actual.startswith(head)
        else:
            ok = shown == actual
        return [] if ok else [f"{where}: {shown!r} in the docs, {actual!r} in the data"]
    if isinstance(shown, list):
        if not isinstance(actual, list) or len(shown) != len(actual):
            return [f"{where}: a list of {len(shown)} in the docs, {actual!r:.80} in the data"]
        return [e for i, (a, b) in enumerate(zip(shown, actual, strict=True)) for e in _same(a, b, f"{where}[{i}]")]
    return [f"{where}: {shown!r} not compared"]


def test_the_optimum_docs_example_is_the_committed_cache_entry_of_its_cell() -> None:
    """docs/optimum.md's abridged result of ``line-6-seed0``: every value it shows is the committed cache entry's."""
    (block,) = _json_blocks(REPO / "docs" / "optimum.md")
    shown = json.loads(block)
    sc = resolve_scenario(shown["scenario"])
    assert shown["content_hash"] == sc.content_hash
    (entry,) = sorted((REPO / "results" / "optimum-cache").glob(f"{sc.content_hash}-*[0-9a-f].json"))
    actual = json.loads(entry.read_text(encoding="utf-8"))
    assert _same(shown, actual, "result") == []


def test_the_claims_comparison_fails_on_a_moved_value() -> None:
    """The comparison itself: a number, a string, a prefix and a missing key that differ are each found."""
    actual = {"a": 73.2999, "b": "best play: linear", "c": [1, 2], "d": None}
    assert _same({"a": 73.3, "b": "best play: …", "c": [ELLIPSIS], "d": None}, actual, "r") == []
    assert _same({"a": 73.4}, actual, "r") == ["r.a: 73.4 in the docs, 73.2999 in the data"]
    assert _same({"b": "best cycle: …"}, actual, "r") != []
    assert _same({"e": 1}, actual, "r") == ["r.e: not in the data"]
    assert _same({"d": False}, actual, "r") != []
