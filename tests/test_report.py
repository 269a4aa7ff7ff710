"""``mpcbench report``: Table 4 from a small fixed store equals the expected table (tests/data/)."""

from __future__ import annotations

import csv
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


@pytest.mark.parametrize("name", ["table4.md", "table4.csv", "table4.tex", "results.csv", "summary.md"])
def test_tables_from_the_fixed_store_equal_the_expected(store, name):
    report.write_tables(store)
    assert (store / name).read_text(encoding="utf-8") == (EXPECTED / name).read_text(encoding="utf-8")


def test_what_the_table_says(store):
    text, num = report.table4(report.load_store(store))
    row = num.set_index("set").loc["paper-set-1"]
    assert row["reference_pph"] == 72 and row["reference_kind"] == "proven" and row["gap"] == 0
    assert row["learned_pph"] == pytest.approx(60.4667, abs=1e-3)
    assert row["ppo-paper_within_1pct"] == 2 and row["fifo_pct"] == pytest.approx(80.69)
    t = text.set_index("Set")
    assert t.loc["paper-set-1", "Reference PPH"] == "72.00"  # proven: plain, two decimals
    assert t.loc["hard-cell", "Reference PPH"] == "43.20* (cyclic; ≤ 45.50)"  # best known, its kind and bound
    hard = num.set_index("set").loc["hard-cell"]
    assert (hard["reference_kind"], hard["reference_bound"]) == ("cyclic", 45.5)
    assert hard["gap"] == pytest.approx((45.5 - 43.2) / 45.5, abs=1e-6)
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
    fresh = report.to_markdown(report.summary_rows(report.load_store(root / "results"))).strip().splitlines()
    assert fresh == summary  # and the file is what the report makes of the records


def _png_size(path: Path) -> tuple[int, int]:
    from PIL import Image

    with Image.open(path) as im:
        return im.size


def test_the_report_reads_typed_records(store):
    from mpcbench.records import OptimumResult, OptimumStatus, ReferenceKind, RunRecord

    data = report.load_store(store)
    opt = data.optimum["hard-cell"]
    assert isinstance(opt, OptimumResult) and opt.cyclic.status is OptimumStatus.FEASIBLE and not opt.proven
    assert opt.kind is ReferenceKind.CYCLIC and opt.pph == pytest.approx(43.2) and opt.certificate == "cycle"
    run = data.runs[("paper-set-3", "fifo")][0]
    assert isinstance(run.result, RunRecord) and run.result.deadlock and run.seed == 0 and not run.learned
    assert data.runs[("paper-set-1", "ppo-paper")][0].learned


def test_a_record_missing_a_field_is_a_clear_error(store, capsys):
    from mpcbench.report_data import RecordFormatError

    bad = make_record(
        "evaluate", RecordKey("paper-set-1", "fifo", 0), "hash-paper-set-1", {"seed": 0}, {}, 0.1, {"pph": 58.1}
    )
    path = write_record(store, bad)
    (store / "manifest.json").unlink()  # every complete record counts
    with pytest.raises(RecordFormatError, match=r"seed-0\.json: its result is not a RunRecord .*products"):
        report.load_store(store)
    assert main(["report", "--out", str(store), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "Traceback" not in err


def test_within_one_percent_is_the_records_definition(store):
    from mpcbench.records import within_tolerance
    from mpcbench.report_data import cell_stats

    data = report.load_store(store)
    runs = data.runs[("paper-set-1", "ppo-paper")]  # 72.0, 71.5, 37.9 against 72
    assert cell_stats(runs, 72.0).within_1pct == sum(within_tolerance(r.result.pph, 72.0) for r in runs) == 2
    assert cell_stats(runs, 72.0 / 0.99).within_1pct == 1  # exactly at the 1% edge counts
    assert cell_stats(runs, None).within_1pct is None and cell_stats(runs, None).pct is None


def test_every_figure_of_the_report_is_at_most_1560_px_wide(store, tmp_path):
    """Every kind of figure, on screen at 1600 px: the throughput and the strategy figures of the fixed store (its
    cells' certified cycles, no trace: no Gantt chart), the strategy and Gantt figures of committed optimum records
    (a short cell and a long one) and Fig. 5's three panels."""
    import json

    import pandas as pd

    from mpcbench import figures
    from mpcbench.records import OptimumResult

    pngs = [p for p in report.write_report(store) if p.suffix == ".png"]
    assert store / "figures" / "throughput.png" in pngs
    drawn_by_report = len(pngs)
    root = Path(__file__).resolve().parent.parent / "results" / "records"
    for name in ("paper-set-1", "line-4m-2agv"):
        rec = json.loads((root / name / "optimum" / "solve.json").read_text())
        o = OptimumResult.from_dict(rec["result"])
        panel, trace = figures.reference_panel(o, o.reference)
        pngs += figures.draw_strategy(rec["scenario_info"], [panel, panel], tmp_path / name, name)
        if trace:
            pngs += figures.draw_gantt(trace, tmp_path / f"gantt-{name}", name)
    curve = pd.DataFrame({"episode": range(50), "env": 0, "reward": range(50)})
    groups = {n: [[curve.assign(env=e) for e in range(n)]] for n in (2, 4, 6)}
    pngs += figures.draw_learning_curves(groups, tmp_path / "learning-curves", "Fig. 5")
    pngs = [p for p in pngs if p.suffix == ".png"]
    assert len(pngs) == drawn_by_report + 4  # two strategy figures, one Gantt chart, Fig. 5
    for p in pngs:
        width, height = _png_size(p)
        assert width <= round(figures.MAX_WIDTH_IN * figures.DPI) == 1560, (p.name, width, height)


def test_labels_past_the_axes_do_not_widen_a_saved_figure(tmp_path):
    """A figure as wide as allowed whose labels spill past its right edge is shrunk until the saved PNG,
    labels and tight bounding box included, is within the width limit."""
    import matplotlib.pyplot as plt

    from mpcbench import figures

    fig, axes = plt.subplots(2, 3, figsize=(figures.MAX_WIDTH_IN, 4), layout="constrained")
    for ax in axes.flat:
        ax.barh([0, 1], [130, 100])
        ax.set_xlim(0, 135)
        ax.text(134, 0, "120.0%  3 DL")
    png = [p for p in figures.save(fig, tmp_path / "wide") if p.suffix == ".png"][0]
    width, _ = _png_size(png)
    assert round(figures.MAX_WIDTH_IN * figures.DPI) - 40 <= width <= 1560


def test_a_long_period_gantt_shows_its_start_and_says_so(tmp_path, monkeypatch):
    """The committed reference with the longest traced period (a windowed play's cycle, or a long certified one:
    thousands of moves) has a Gantt chart showing the period's first ``GANTT_MAX_MOVES`` moves, and the title
    says how much of how long a period that is; a short period (paper-set-1) is shown whole, with no such words."""
    import json

    from mpcbench import figure_gantt, figures
    from mpcbench.records import OptimumResult

    saved, traces = {}, {}
    monkeypatch.setattr(figure_gantt, "save", lambda fig, stem: saved.setdefault(stem.name, fig) and [])
    root = Path(__file__).resolve().parent.parent / "results" / "records"
    for path in sorted(root.glob("*/optimum/solve.json")):
        sweep = OptimumResult.from_dict(json.loads(path.read_text())["result"]).sweep
        if sweep is not None and sweep.trace:
            traces[path.parent.parent.name] = sweep.trace

    def in_period(tr: dict) -> int:
        return sum(1 for s, e, *_ in tr["moves"] if e > tr["t0"] and s < tr["t1"])

    name = max(traces, key=lambda n: in_period(traces[n]))
    for n in (name, "paper-set-1"):
        figures.draw_gantt(traces[n], tmp_path / n, n)
    long, short, tr = saved[name], saved["paper-set-1"], traces[name]
    period = tr["t1"] - tr["t0"]
    assert in_period(tr) > 2 * figures.GANTT_MAX_MOVES, name
    shown = long.axes[0].get_xlim()[1]
    assert 0 < shown < period
    in_view = [s for s, e, *_ in tr["moves"] if e > tr["t0"] and s < tr["t0"] + shown]  # a bar in the chart
    n_agv = len(tr["state"]["agvs"])  # moves that start at the same time are shown together
    assert figures.GANTT_MAX_MOVES <= len(in_view) < figures.GANTT_MAX_MOVES + n_agv
    assert f"the first {shown:g} s of one period of {period} s" in long.get_suptitle()
    assert "the first" not in short.get_suptitle()


def test_figures_drawn_in_two_processes_are_those_drawn_in_one(store, tmp_path):
    from mpcbench import figures
    from mpcbench.report_data import load_store

    data = load_store(store)
    one, err1 = figures.draw_all(data, tmp_path / "one", store, jobs=1)
    two, err2 = figures.draw_all(data, tmp_path / "two", store, jobs=2)
    assert [p.name for p in one] == [p.name for p in two] and one and err1 == err2
    assert all(p.is_file() and p.stat().st_size > 0 for p in two)


def _write_run(out: Path, scenario: str, controller: str, seed: int, pph: float) -> None:
    from mpcbench.records import RunRecord

    res = RunRecord(pph, round(10 * pph), round(10 * pph), 39600, 100, 0, False, None, False, 0.1).to_dict()
    info = {"name": scenario, "n_machines": 20, "n_agv": 2, "n_buf": 2, "n_wpc": 40, "n_dl": 3, "products": []}
    rec = make_record(
        "evaluate",
        RecordKey(scenario, controller, seed),
        f"hash-{scenario}",
        {"seed": seed},
        {},
        0.1,
        res,
        scenario_info=info,
    )
    write_record(out, rec)


def test_throughput_figure_has_a_panel_per_scenario_and_stays_readable(store, monkeypatch):
    """Many scenarios (scale cells without an optimum among them): one panel each, a few across, so the
    PNG keeps its width; a scenario without an optimum is drawn in PPH."""
    import matplotlib.figure

    from mpcbench.figures import draw_throughput

    (store / "manifest.json").unlink()
    scale = [f"line-20-seed{i}" for i in range(12)]
    for s in scale:
        for c in ("fifo", "random"):
            for seed in range(2):
                _write_run(store, s, c, seed, 40.0 + seed)
    titles: list[str] = []
    labels: list[str] = []
    save = matplotlib.figure.Figure.savefig

    def spy(fig, fname, *args, **kwargs):
        if str(fname).endswith(".png"):
            titles.extend(ax.get_title() for ax in fig.axes if ax.get_title())
            labels.extend(ax.get_xlabel() for ax in fig.axes if ax.get_title())
        return save(fig, fname, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    data = report.load_store(store)
    png = draw_throughput(data, store / "figures" / "throughput")[0]
    assert sorted(titles) == sorted(data.scenarios) and len(titles) == 15
    by = dict(zip(titles, labels, strict=True))
    assert by["line-20-seed0"] == "PPH (no reference)" and by["paper-set-1"] == "% of optimum (72.00 PPH)"
    assert by["hard-cell"] == "% of best known (cyclic) (43.20 PPH)"  # the table's value, named by its kind
    width, height = _png_size(png)
    assert width <= 1600 and height > 1000  # five rows of three panels, not one long row


def test_results_csv_says_what_each_controller_is(tmp_path):
    """``kind``: a classical rule, the optimum's replay, a checkpoint, a user's agent, an agent trained here and a
    family policy each get their own word (a user's agent was once a "rule")."""
    from mpcbench.records import RunRecord

    store = tmp_path / "store"
    kinds = {
        "fifo": "rule",
        "cyclic-optimum": "optimum",
        "ppo:runs/mine/checkpoint.pt": "checkpoint",
        "examples.greedy_agent:make_agent": "user",
        "ppo": "learned",
        "family-policy": "family policy",
    }
    for controller in kinds:
        job = "train" if controller == "ppo" else "evaluate"
        cfg = {"kind": job, "controller": controller, "seed": 0}
        if controller == "family-policy":
            cfg.update(controller="family:line-6", family="line-6", training_seeds=[1], test_seed=0)
        result = RunRecord(50.0, 500, 550, 39600, 1000, 0, False, None, False, 0.1).to_dict()
        rec = make_record(job, RecordKey("paper-set-1", controller, 0), "hash", cfg, {}, 0.1, result)
        write_record(store, rec)
    report.write_tables(store)
    with (store / "results.csv").open(encoding="utf-8") as f:
        got = {row["controller"]: row["kind"] for row in csv.DictReader(f)}
    assert got == kinds


def test_a_corrupt_record_stops_the_report_naming_it_and_how_to_redo_it(store, capsys):
    bad = store / "records" / "paper-set-1" / "random" / "seed-0.json"
    bad.write_bytes(bad.read_bytes()[:40])  # truncated
    assert main(["report", "--out", str(store), "--no-figures"]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("mpcbench: error: report:") and str(bad) in line
    assert "mpcbench run" in line and "--allow-partial" in line
    assert not (store / "table4.md").exists() and not (store / "report.md").exists()
    assert main(["report", "--out", str(store), "--no-figures", "--allow-partial"]) == 0
    err = capsys.readouterr().err
    assert f"warning: left out a corrupt record: {bad}" in err
    assert "1 corrupt" in (store / "report.md").read_text(encoding="utf-8")  # "Records not used: 1 corrupt"


def test_report_shows_its_stages_on_stderr(store, capsys):
    assert main(["report", "--out", str(store), "--no-figures"]) == 0
    err = capsys.readouterr().err
    assert "mpcbench report: reading the store" in err and "mpcbench report: writing the tables" in err
    assert main(["report", "--out", str(store), "--no-figures", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_stage_progress_counts_the_figures(capsys):
    import io

    from mpcbench.cli.progress import StageProgress

    buf = io.StringIO()
    progress = StageProgress("mpcbench report", "figures", file=buf, tty=False, every_s=3600)
    progress("reading the store", 0, 0)
    for done in range(4):
        progress("drawing the figures", done, 3)
    progress("writing the tables", 0, 0)
    lines = buf.getvalue().splitlines()
    assert [ln.split(" (")[0] for ln in lines] == [
        "mpcbench report: reading the store",
        "mpcbench report: drawing the figures: 0/3 figures",
        "mpcbench report: drawing the figures: 3/3 figures",
        "mpcbench report: writing the tables",
    ]


def test_the_share_of_seeds_within_1pct_has_the_wilson_interval() -> None:
    """The interval of a seed count, against the Wilson score formula written out (z = 1.96)."""
    import math

    from mpcbench.report_data import share_interval

    for k, n in ((6, 10), (0, 10), (10, 10), (1, 3)):
        p, z = k / n, 1.959964
        mid, half = (p + z * z / (2 * n)) / (1 + z * z / n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        lo, hi = mid - half / (1 + z * z / n), mid + half / (1 + z * z / n)
        assert share_interval(k, n) == (round(max(lo, 0.0), 2), round(min(hi, 1.0), 2))
    assert share_interval(6, 10) == (0.31, 0.83)


def test_the_store_readme_says_which_commit_made_which_records(store):
    """``README.md`` of a store groups its records by the commit that made them (the records' ``versions.git``),
    with their jobs, and flags a modified working tree; it is what ``write_tables`` writes."""
    import dataclasses

    from mpcbench.report_data import RecordOrigin
    from mpcbench.report_provenance import provenance_markdown

    report.write_tables(store)
    data = report.load_store(store)
    assert (store / "README.md").read_text(encoding="utf-8") == provenance_markdown(data, store)
    lib = (("numpy", "2"),)
    origins = [RecordOrigin("paper-set-1", "fifo", "evaluate", "aaa111", lib, "2026-01-02T00:00:00")] * 3
    origins += [RecordOrigin("paper-set-1", "ppo-paper", "train", "bbb222-dirty", lib, "2026-01-05T00:00:00")]
    md = provenance_markdown(dataclasses.replace(data, origins=origins), store)
    assert "| `aaa111` | 3 | evaluate: fifo 3 | 2026-01-02 |" in md
    assert "| `bbb222-dirty` | 1 | train: ppo-paper 1 | 2026-01-05 |" in md
    assert "modified working tree" in md and "the code of several commits" in md
    assert "Library versions, the same for every record: numpy 2." in md


def test_the_agent_column_says_how_the_training_runs_stopped(store):
    import dataclasses

    from mpcbench.records import TrainInfo

    runs = report.load_store(store).runs[("paper-set-1", "ppo-paper")]
    assert report.training_stop_text(runs) == "1000 episodes"  # records without a training report: the budget
    stopped = [
        dataclasses.replace(r, result=dataclasses.replace(r.result, train=TrainInfo(episodes=e, converged=c)))
        for r, (e, c) in zip(runs, [(201, True), (788, True), (1000, False)], strict=True)
    ]
    text = report.training_stop_text(stopped)
    assert text == "201-1000 episodes, 2/3 stopped by the convergence criterion (at most 1000)"
