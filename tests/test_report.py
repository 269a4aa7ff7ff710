"""``mpcbench report``: Table 4 from a small fixed store equals the expected table (tests/data/)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from mpcbench import report
from mpcbench.cli import main
from mpcbench.store import RecordKey, make_record, write_record

DATA = Path(__file__).resolve().parent / "data"
STORE, EXPECTED = DATA / "report_store", DATA / "report_expected"


@pytest.fixture
def store(tmp_path) -> Path:
    out = tmp_path / "store"
    shutil.copytree(STORE, out)
    return out


@pytest.mark.parametrize("name", ["table4.md", "table4.csv", "table4.tex", "results.csv"])
def test_tables_from_the_fixed_store_equal_the_expected(store, name):
    report.write_tables(store)
    assert (store / name).read_text(encoding="utf-8") == (EXPECTED / name).read_text(encoding="utf-8")


def test_what_the_table_says(store):
    text, num = report.table4(report.load_store(store))
    row = num.set_index("set").loc["paper-set-1"]
    assert row["optimal_pph"] == 72 and row["learned_pph"] == pytest.approx(60.4667, abs=1e-3)
    assert row["ppo-paper_within_1pct"] == 2 and row["fifo_pct"] == pytest.approx(80.69)
    t = text.set_index("Set")
    assert t.loc["hard-cell", "Optimal PPH"] == "43.2* (≤ 45.5)"  # best known, with its bound
    assert t.loc["paper-set-3", "fifo"].endswith("3 DL")  # deadlocks shown
    assert t.loc["paper-set-1", "fifo"] == "58.1 [58.1, 58.1] · 80.7% · 0/3"  # every seed the same: a point


def test_records_outside_the_plan_or_corrupt_are_left_out(store):
    stray = make_record(
        "evaluate", RecordKey("paper-set-1", "fifo", 9), "hash-paper-set-1", {"seed": 9}, {}, 0.1, {"pph": 1.0}
    )
    write_record(store, stray)
    (store / "records" / "paper-set-1" / "random" / "seed-0.json").write_text("{ truncated")
    data = report.load_store(store)
    assert len(data.runs[("paper-set-1", "fifo")]) == 3
    assert len(data.runs[("paper-set-1", "random")]) == 2
    assert data.ignored == {"not in the plan": 1, "corrupt": 1}


def test_markdown_and_latex_escape():
    import pandas as pd

    df = pd.DataFrame([{"a|b": "x|y", "c": "50% & M1_IB → sink ≤ 3"}])
    assert "x\\|y" in report.to_markdown(df)
    tex = report.to_latex(df, "cap", "tab:x")
    assert r"50\% \& M1\_IB $\rightarrow$ sink $\leq$ 3" in tex and r"\toprule" in tex


def test_report_command_writes_tables_report_and_figures(store, capsys):
    assert main(["report", "--out", str(store)]) == 0
    printed = capsys.readouterr().out
    assert "table4.md" in printed and (store / "report.md").is_file()
    md = (store / "report.md").read_text()
    assert "## Table 4, regenerated" in md and "mpcbench run (fixture)" in md
    assert (store / "figures" / "throughput.png").is_file() and (store / "figures" / "throughput.pdf").is_file()


def test_report_without_records_is_a_one_line_error(tmp_path, capsys):
    assert main(["report", "--out", str(tmp_path)]) == 2
    assert "no records" in capsys.readouterr().err


def test_readme_results_table_is_the_reference_runs_summary():
    """The README's results table is ``results/summary.md`` (written by the report from the committed
    reference run), not numbers typed in: rerun the report and paste the file when the results change."""
    root = Path(__file__).resolve().parent.parent
    summary = (root / "results" / "summary.md").read_text(encoding="utf-8").strip().splitlines()
    readme = (root / "README.md").read_text(encoding="utf-8").splitlines()
    start = readme.index(summary[0])
    assert readme[start : start + len(summary)] == summary
    fresh = report.to_markdown(report.summary_table(report.load_store(root / "results"))).strip().splitlines()
    assert fresh == summary  # and the file is what the report makes of the records
