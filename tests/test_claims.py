"""Numbers quoted in the docs come from the committed data: each quoted value is compared with the record or cache
entry it was taken from, so that a regenerated entry whose values moved fails here until the prose is updated.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

from mpcbench.scenario import resolve_scenario

REPO = Path(__file__).resolve().parents[1]
ELLIPSIS = "…"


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
