"""Every file a run and its report write names the same reference for a cell, and no controller sits above it.

The reference of a cell (:attr:`mpcbench.records.OptimumResult.reference`) is decided in one place; this test
reads it back from what a user reads: Table 4 (Markdown, CSV, LaTeX), ``results.csv``, ``summary.md``,
``report.md`` and the figures' titles as the report records them, and for the committed reference run also
the scale table. On generated cells whose cyclic stage is below the classical rules (so that a table reading
the cyclic value instead of the reference would show a number below every rule), it runs the sweep with the
rules and one learned agent at a tiny budget, the references read from a committed cache (``solve --json``'s
results for those cells, made by ``mpcbench solve FILE --cache-dir tests/data/consistency/cache``).
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pandas as pd
import pytest

from mpcbench.cli import main
from mpcbench.records import OptimumResult, Reference, ReferenceKind, reference_text
from mpcbench.report_data import beat_allowance, load_store

DATA = Path(__file__).parent / "data" / "consistency"
COMMITTED = Path(__file__).parent.parent / "results"
CELLS = sorted(DATA.glob("*.toml"))


def _solved(cell: Path) -> OptimumResult:
    """The committed solve of a generated cell (its cache entry)."""
    from mpcbench.baselines.optimum import cached_optimum

    res = cached_optimum(str(cell), cache_dir=DATA / "cache")
    assert res is not None, f"{cell.name}: no committed solve under {DATA / 'cache'}"
    return res


def _row_md(md: str, scenario: str) -> list[str]:
    """The cells of a Markdown table row whose first cell is ``scenario``."""
    for line in md.splitlines():
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip().strip("|"))]
        if cells and cells[0] == scenario:
            return cells
    raise AssertionError(f"no row for {scenario}")


def _names(cell_text: str, ref: Reference) -> bool:
    """Whether a table cell shows the reference: its value to two decimals, and its kind when best known."""
    if ref.is_bound:
        return f"≤ {reference_text(ref.pph)} (avail.)" in cell_text
    if reference_text(ref.pph) not in cell_text.split("(")[0]:
        return False
    return ref.proven or (f"{reference_text(ref.pph)}*" in cell_text and ref.kind.value in cell_text)


def _check_files(out: Path, scenario: str, ref: Reference, tables: tuple[str, ...]) -> None:
    """The reference of ``scenario`` in every file of the store ``out`` that shows it."""
    if "table4" in tables:
        md = (out / "table4.md").read_text(encoding="utf-8")
        header = _row_md(md, "Set")
        row = _row_md(md, scenario)
        assert _names(row[header.index("Reference PPH")], ref), (scenario, row[header.index("Reference PPH")], ref)
        csv = pd.read_csv(out / "table4.csv")
        r = csv[csv["set"] == scenario].iloc[0]
        assert r["reference_kind"] == ref.kind.value
        assert r["reference_pph"] == pytest.approx(ref.pph, rel=1e-3)
        tex = (out / "table4.tex").read_text(encoding="utf-8")
        line = next(ln for ln in tex.splitlines() if ln.startswith(scenario.replace("_", r"\_")))
        assert reference_text(ref.pph) in line, (scenario, line)
    if "scale" in tables:
        md = (out / "table-scale.md").read_text(encoding="utf-8")
        header = _row_md(md, "Cell")
        row = dict(zip(header, _row_md(md, scenario), strict=True))
        assert row["Best known"] == reference_text(ref.pph), (scenario, row)
        assert row["Kind"] == ref.kind.value, (scenario, row)
    results = pd.read_csv(out / "results.csv")
    rows = results[results["scenario"] == scenario]
    assert len(rows) > 0
    assert set(rows["reference_kind"]) == {ref.kind.value}
    assert rows["reference_pph"].to_numpy() == pytest.approx(ref.pph, rel=1e-6)
    summary = (out / "summary.md").read_text(encoding="utf-8")
    srow = _row_md(summary, scenario)
    assert _names(srow[1], ref) or reference_text(ref.pph) in srow[1], (scenario, srow)
    report = (out / "report.md").read_text(encoding="utf-8")
    if "table4" in tables:
        line = next(ln for ln in report.splitlines() if ln.startswith(f"- {scenario}: "))
        assert ref.describe() in line, (line, ref.describe())
    # the strategy figure's titles, as the report records them: its reference panel names the same value
    titles = [ln for ln in report.splitlines() if ln.startswith(f"`strategy-{scenario}.png`")]
    if titles and not ref.is_bound:
        wanted = f"{ref.name} {reference_text(ref.pph)}"
        assert wanted in titles[0], (titles[0], wanted)
        assert not re.search(r"best known \d", titles[0].replace(wanted, "")), titles[0]


def _check_no_beat(out: Path) -> None:
    """No controller above its cell's reference by more than the window allows, nor above the window bound."""
    data = load_store(out)
    for s in data.scenarios:
        o = data.optimum.get(s)
        ref = None if o is None else o.reference
        if ref is None or ref.is_bound:
            continue
        allowance = beat_allowance(ref, data.info.get(s, {}).get("n_wpc"))
        for c in data.controllers:
            for r in data.runs.get((s, c), []):
                pph = float(r.result.pph)
                assert pph <= ref.pph + allowance + 1e-9, (s, c, pph, ref.describe())
                if ref.kind is ReferenceKind.WINDOWED:
                    assert pph <= ref.pph + 1e-9, (s, c, pph, ref.describe())
                if o.bounds.window is not None:
                    assert pph <= o.bounds.window + 1e-9, (s, c, pph, o.bounds.window)


def test_generated_cells_have_their_cyclic_stage_below_the_rules() -> None:
    """The cells are the ones the test is for: a cyclic stage below the best rule (or with nothing certified), so
    a table that read the cyclic value would show a number below every rule; the reference is windowed."""
    assert len(CELLS) >= 3 and any("-20-" in c.name for c in CELLS)
    for cell in CELLS:
        res = _solved(cell)
        assert res.rules.best is not None
        best_rule = res.rules.pph[res.rules.best]
        assert res.cyclic.pph is None or res.cyclic.pph < best_rule, cell.name
        assert res.kind is ReferenceKind.WINDOWED and res.pph is not None and res.pph >= best_rule


@pytest.mark.slow
def test_every_file_of_a_run_names_the_one_reference(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The sweep and report on the generated cells: every file names ``solve``'s reference, none the cyclic value."""
    cache = tmp_path / "cache"
    shutil.copytree(DATA / "cache", cache)
    monkeypatch.setenv("MPCBENCH_OPTIMUM_CACHE", str(cache))
    cells = [shutil.copy(c, tmp_path / c.name) for c in CELLS]
    out = tmp_path / "store"
    argv = ["run", *map(str, cells), "--controllers", "fifo", "ppo", "--seeds", "1", "--episodes", "1"]
    argv += ["--optimum", "cache", "--out", str(out), "--no-progress", "--jobs", "2"]
    assert main(argv) == 0
    for cell in CELLS:
        res = _solved(cell)
        ref = res.reference
        assert ref is not None
        solve_json = json.loads(json.dumps(res.to_dict()))
        assert solve_json["pph"] == ref.pph and solve_json["kind"] == ref.kind.value
        _check_files(out, res.scenario, ref, ("table4",))
    _check_no_beat(out)


def test_the_committed_reference_run_names_one_reference_per_cell() -> None:
    """The same on the committed reference run: each cell's stored optimum row against every file."""
    data = load_store(COMMITTED)
    assert data.optimum
    for s, o in data.optimum.items():
        ref = o.reference
        if ref is None:
            continue
        tables = ("scale",) if data.tier(s) == "scale" else ("table4",)
        _check_files(COMMITTED, s, ref, tables)
    _check_no_beat(COMMITTED)
