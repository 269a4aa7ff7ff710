"""One reference per cell, one wording: ``evaluate``, ``check``, the sweep's console lines and the report
say the same thing for the same cell (:attr:`mpcbench.records.OptimumResult.reference`); JSON carries
the reference's kind and values with null where one is missing and a ``schema_version``; the exit
codes; the report's computed footnotes; a report that would lose figures is refused."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mpcbench import report
from mpcbench.check import CheckReport, OptimumRef, ScenarioCheck, check
from mpcbench.cli import main
from mpcbench.cli.common import SCHEMA_VERSION
from mpcbench.records import (
    Bounds,
    CertifiedSchedule,
    CyclicStage,
    DeterministicTwin,
    OptimumResult,
    OptimumStatus,
    Reference,
    ReferenceKind,
    SweepPart,
    WindowedStage,
    reference_fields,
)
from mpcbench.sweep.summary import cell_line, optimum_line

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "results"
STORE = REPO / "tests" / "data" / "report_store"
RAW_FLOAT = re.compile(r"\d+\.\d{3,}")  # a number printed with more digits than it means

FLEX = "best known 85.71 (cyclic; bound 90.00)"
BREAKDOWNS = "availability bound 67.50 (stochastic cell; deterministic twin 72.00)"


def _solve_record(scenario: str) -> dict:
    return json.loads((RESULTS / "records" / scenario / "optimum" / "solve.json").read_text())


# -- the one reference and its wording -------------------------------------------------------------
def test_each_kind_has_one_wording() -> None:
    assert Reference(72.0, "proven", 72.0).describe() == "optimum 72.00 (proven)"
    assert Reference(85.714285, "cyclic", 90.00000009).describe() == FLEX
    windowed = Reference(85.7, "windowed", 87.3, window_bound_pph=88.1)  # compared with the window bound
    assert windowed.describe() == "best known 85.70 (windowed; window bound 88.10)"
    avail = Reference(67.4998, "availability", 67.4998, deterministic_pph=72.0, deterministic_proven=True)
    assert avail.describe() == BREAKDOWNS and avail.is_bound
    assert Reference(67.5, "availability", 67.5).describe() == "availability bound 67.50 (stochastic cell)"
    assert avail.compare(63.3) == f"93.8% of the {BREAKDOWNS}"


def _result(cyclic_pph: float | None, windowed_pph: float | None = None, **kw) -> OptimumResult:
    """A row whose cyclic stage certified ``cyclic_pph`` (a schedule of 6 products per 252 s: 85.71 PPH) or
    nothing, and whose windowed stage found ``windowed_pph``."""
    status = kw.pop("status", OptimumStatus.FEASIBLE if cyclic_pph else OptimumStatus.NOT_SOLVED)
    sched = CertifiedSchedule(252, 6, cycle=("source", "sink")) if cyclic_pph else None
    return OptimumResult(
        "cell",
        "h",
        kw.pop("stochastic", False),
        CyclicStage(status, cyclic_pph, schedule=sched),
        WindowedStage(windowed_pph),
        Bounds(long_run=kw.pop("long_run", 90.0), window=91.0),
        **kw,
    )


def test_the_record_decides_the_kind() -> None:
    assert _result(72.0, status=OptimumStatus.OPTIMAL).kind is ReferenceKind.PROVEN
    best = _result(85.7)
    assert best.kind is ReferenceKind.CYCLIC and best.reference.upper_bound_pph == 90.0 and best.bound_pph == 90.0
    assert _result(85.7, 85.7).kind is ReferenceKind.CYCLIC  # a tie keeps the certified cycle
    play = _result(80.0, 85.7)
    assert play.kind is ReferenceKind.WINDOWED and play.pph == 85.7 and play.bound_pph == 91.0
    assert _result(None, 85.7).kind is ReferenceKind.WINDOWED
    twin = DeterministicTwin(72.0, True, None, 72.0, "h", 50)
    sto = _result(None, stochastic=True, long_run=67.5, sweep=SweepPart(deterministic=twin))
    assert sto.kind is ReferenceKind.AVAILABILITY and sto.reference.deterministic_pph == 72.0 and sto.pph == 67.5
    assert _result(None).reference is None and _result(None).pph is None


def test_the_sweep_and_the_report_read_the_stored_rows_the_same_way() -> None:
    flex, brk = _solve_record("flex-alt"), _solve_record("paper-set-1-breakdowns")
    assert OptimumResult.from_dict(flex["result"]).reference.describe() == FLEX
    assert OptimumResult.from_dict(brk["result"]).reference.describe() == BREAKDOWNS
    line = optimum_line("flex-alt", flex)
    assert line.startswith(f"flex-alt · {FLEX}") and not RAW_FLOAT.search(line)
    assert optimum_line("paper-set-1-breakdowns", brk).startswith(f"paper-set-1-breakdowns · {BREAKDOWNS}")
    seeds = [json.loads(p.read_text()) for p in sorted((RESULTS / "records" / "flex-alt" / "nearest").glob("*.json"))]
    ref = OptimumResult.from_dict(flex["result"]).reference
    cell = cell_line(("flex-alt", "nearest"), seeds, ref, len(seeds))
    assert f"90.0% of the {FLEX}" in cell and not RAW_FLOAT.search(cell)
    md = report._report_md(report.load_store(RESULTS), RESULTS, [], [])
    assert f"- flex-alt: {FLEX}, cycle" in md and "- paper-set-1: optimum 72.00 (proven), cycle" in md


# -- evaluate ---------------------------------------------------------------------------------------
def test_evaluate_names_a_best_known_value_as_such(capsys) -> None:
    assert main(["evaluate", "--controller", "fifo", "--scenario", "flex-alt"]) == 0
    out = capsys.readouterr().out
    assert f"76.7% of the {FLEX}" in out and "optimum 85.71" not in out and not RAW_FLOAT.search(out)
    assert main(["evaluate", "--controller", "fifo", "--scenario", "flex-alt", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["schema_version"] == SCHEMA_VERSION and isinstance(SCHEMA_VERSION, int)
    assert d["reference"] == "cyclic" and d["reference_pph"] == pytest.approx(85.714, abs=1e-3)
    assert d["upper_bound_pph"] == pytest.approx(90.0) and d["pct_of_reference"] == pytest.approx(76.65, abs=0.01)
    assert d["reference_text"] == FLEX


def test_evaluate_on_a_stochastic_cell_gives_its_bound_and_no_zero(capsys) -> None:
    argv = ["evaluate", "--controller", "nearest", "--scenario", "paper-set-1-breakdowns", "--seeds", "2"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert f"% of the {BREAKDOWNS}" in out
    assert main([*argv, "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["reference"] == "availability" and d["reference_pph"] == pytest.approx(67.5, abs=1e-3)
    assert d["optimum_pph"] is None and d["pct_of_optimum"] is None  # never 0.0: a bound is not an optimum
    assert d["pct_of_reference"] == pytest.approx(100 * d["pph"] / d["reference_pph"], abs=0.01)


def test_evaluate_without_a_reference_says_how_to_get_one(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("MPCBENCH_OPTIMUM_CACHE", str(tmp_path / "cache"))  # an empty user cache
    cell = tmp_path / "x.toml"
    assert main(["generate", "line-6", "--seed", "7", "--out", str(cell)]) == 0
    capsys.readouterr()
    assert main(["evaluate", "--controller", "fifo", "--scenario", str(cell)]) == 0
    out = capsys.readouterr().out
    assert "no reference" in out and f"`mpcbench solve {cell}`" in out
    assert main(["evaluate", "--controller", "fifo", "--scenario", str(cell), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["reference"] is None and d["reference_pph"] is None and d["pct_of_reference"] is None
    assert d["optimum_pph"] is None and f"mpcbench solve {cell}" in d["no_reference"]


# -- check ------------------------------------------------------------------------------------------
def test_check_json_carries_the_reference(capsys) -> None:
    rc = main(["check", "--agent", "nearest", "--scenarios", "paper-set-1", "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["schema_version"] == SCHEMA_VERSION
    (row,) = d["scenarios"]
    assert row["reference"] == "proven" and row["reference_pph"] == 72.0 and row["pct_of_reference"] == 100.0
    assert row["upper_bound_pph"] == pytest.approx(72.0)


def test_check_words_the_reference_as_evaluate_does() -> None:
    rep = check("fifo", ["paper-set-2"], optimum=lambda sc: OptimumRef(85.714, False, 90.0))
    assert "best known 85.71 (cyclic; bound 90.00)" in rep.table()
    assert "best known 85.71 (cyclic; bound 90.00) -> ratio" in rep.failure_message()
    row = rep["paper-set-2"].to_dict()
    assert row["reference"] == "cyclic" and row["upper_bound_pph"] == 90.0
    err = ScenarioCheck("x", "error", None, None, 0, None, None, 0.98, error="no optimum")
    assert {k: err.to_dict()[k] for k in reference_fields(None)} == reference_fields(None)
    assert all(err.to_dict()[k] is None for k in reference_fields(None))
    assert CheckReport("a", 0.98, 0, 0, (err,)).to_dict()["scenarios"][0]["reference"] is None


def test_check_names_a_stochastic_cells_reference() -> None:
    rec = OptimumResult.from_dict(_solve_record("paper-set-1-breakdowns")["result"])
    with pytest.raises(RuntimeError, match=re.escape(BREAKDOWNS)):
        OptimumRef.from_record(rec)


# -- exit codes -------------------------------------------------------------------------------------
def test_exit_codes_of_evaluate_and_check(tmp_path, monkeypatch, capsys) -> None:
    assert main(["evaluate", "--controller", "fifo", "--scenario", "paper-set-4"]) == 0
    assert main(["evaluate", "--controller", "fifo", "--scenario", str(tmp_path / "missing.toml")]) == 2
    assert main(["evaluate", "--controller", "fifo", "--scenario", "paper-set-4", "--seeds", "0"]) == 2
    assert main(["check", "--agent", "fifo", "--scenarios", "paper-set-4", "--min-ratio", "2"]) == 2
    assert main(["check", "--agent", "fifo", "--scenarios", "paper-set-1", "-q"]) == 1  # 58.1 of 72
    import mpcbench.bench

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(mpcbench.bench, "evaluate", interrupted)
    assert main(["evaluate", "--controller", "fifo", "--scenario", "paper-set-4"]) == 130
    assert main(["check", "--agent", "fifo", "--scenarios", "paper-set-4", "-q"]) == 130
    assert "interrupted" in capsys.readouterr().err


def test_evaluate_into_a_closed_pipe_is_141() -> None:
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        argv = [sys.executable, "-m", "mpcbench.cli", "evaluate", "--controller", "fifo", "--scenario", "paper-set-4"]
        proc = subprocess.run(argv, stdout=write_end, stderr=subprocess.PIPE, timeout=120)
    finally:
        os.close(write_end)
    assert proc.returncode == 141 and "Traceback" not in proc.stderr.decode()


def test_exit_codes_are_documented() -> None:
    doc = (REPO / "docs" / "agents.md").read_text()
    section = doc[doc.index("### Exit codes") :]
    import mpcbench.cli

    for code in ("0", "1", "2", "130", "141"):
        assert re.search(rf"^\| {code} \|", section, re.M), code
        assert re.search(rf"^{code}\s", mpcbench.cli.__doc__, re.M), code


# -- the report's footnotes -------------------------------------------------------------------------
@pytest.fixture
def store(tmp_path) -> Path:
    out = tmp_path / "store"
    shutil.copytree(STORE, out)
    return out


def test_footnotes_explain_the_symbols_a_table_uses_and_only_those(store) -> None:
    text, num = report.table4(report.load_store(store))
    notes = report.footnotes(text, num)
    # the reference column's note (always: every % is of it), then one per symbol used
    assert [n.split(":")[0] for n in notes] == ["Reference PPH", "`*`", "`—`", "`DL`"]
    shutil.rmtree(store / "records" / "paper-set-3")  # the deadlocks' scenario
    shutil.rmtree(store / "records" / "hard-cell")  # the best known value's
    (store / "manifest.json").unlink()
    text, num = report.table4(report.load_store(store))
    # no symbol left but the sampled column's dash (this store's ppo-paper records predate the sampled evaluation)
    notes = report.footnotes(text, num)
    assert [n.split(":")[0] for n in notes] == ["Reference PPH", "`—`"] and "Learned PPH, sampled" in notes[1], notes
    assert "Reference PPH" not in notes[1] and "DL" not in notes[1]
    report.write_tables(store)
    md = (store / "table4.md").read_text()
    # no footnote of a symbol the table does not use (the legend above them names the column's `*` marker)
    assert md.endswith(notes[1] + "\n") and "`DL`" not in md and "\n- `*`" not in md


def test_a_value_above_a_proven_optimum_is_explained() -> None:
    text, num = report.table4(report.load_store(RESULTS))
    notes = report.footnotes(text, num)
    above = [n for n in notes if n.startswith("Above a proven optimum")]
    assert len(above) == 1 and "line-4m-2agv, bottleneck-first 72.1 > 72.00" in above[0]
    assert "steps of 0.1" in above[0] and "began before" in above[0]
    assert any(n.startswith("Stochastic scenarios") for n in notes)  # det. / avail.
    assert (RESULTS / "table4.md").read_text().count("Above a proven optimum") == 1


# -- a report is never made poorer in place ---------------------------------------------------------
def test_report_refuses_to_drop_the_learning_curves(store, capsys) -> None:
    old = "# mpcbench results\n\n## Figures\n\n![learning-curves](figures/learning-curves.png)\n"
    (store / "report.md").write_text(old)
    assert not (store / "runs").exists()
    assert main(["report", "--out", str(store)]) == 2
    err = capsys.readouterr().err
    assert "learning-curves" in err and "--allow-partial" in err and "--out" in err and "Traceback" not in err
    assert (store / "report.md").read_text() == old and not (store / "table4.md").exists()  # nothing written
    assert not [p for p in store.iterdir() if p.name.startswith(".report-")]  # no scratch left behind
    assert main(["report", "--out", str(store), "--no-figures", "--allow-partial"]) == 0
    assert "## Table 4, regenerated" in (store / "report.md").read_text()
