"""The scale tier's table from a small synthetic store, and the warning for a controller above its reference.

The store holds two 6-station family cells (one with a cyclic best-known value, one with a windowed one), a
12-station family cell without an optimum row, and a small cell (paper set 1): rules, a learned agent and a
family policy. The expected numbers are computed here from the records' values, not read back from the table.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from mpcbench.bench import confidence_interval
from mpcbench.records import (
    Bounds,
    CertifiedSchedule,
    CyclicStage,
    OptimumResult,
    OptimumStatus,
    RunRecord,
    TrainInfo,
    WindowedStage,
)
from mpcbench.report_data import beat_allowance, load_store, reference_beats, reference_warnings
from mpcbench.report_scale import SCALE_FILES, scale_rows, scale_summary_rows, scale_tables, write_scale_tables
from mpcbench.scenario import resolve_scenario
from mpcbench.store import RecordKey, make_record, write_record
from mpcbench.sweep.jobs import scenario_info

RANDOM = [60.1, 61.3, 59.8]


def _info(name: str) -> dict:
    return scenario_info(resolve_scenario(name))


def _optimum(
    out: Path,
    name: str,
    cyclic: tuple[int, int] | None,
    bounds: Bounds,
    *,
    proven: bool = False,
    windowed: float | None = None,
) -> None:
    """An optimum row: the cyclic stage's certified schedule (``cyclic``: period s, products) or nothing, the
    windowed stage's value, and the bounds."""
    sc = resolve_scenario(name)
    if cyclic is None:
        stage = CyclicStage(OptimumStatus.NOT_SOLVED, None, "not solved: no replay-certified K-cyclic schedule")
    else:
        sched = CertifiedSchedule(*cyclic, cycle=("source", "sink"))
        stage = CyclicStage(OptimumStatus.OPTIMAL if proven else OptimumStatus.FEASIBLE, sched.pph, schedule=sched)
    w = WindowedStage(windowed, "" if windowed is not None else "not run")
    res = OptimumResult(name, sc.content_hash, False, stage, w, bounds).to_dict()
    key = RecordKey(name, "optimum", None)
    rec = make_record("solve", key, sc.content_hash, {"kind": "solve"}, {}, 1.0, res, scenario_info=_info(name))
    write_record(out, rec)


def _run(out: Path, name: str, label: str, seed: int, pph: float, kind: str = "evaluate", **config) -> None:
    sc = resolve_scenario(name)
    n = round(10 * pph)
    res = RunRecord(pph, n, n, 39600, 100, 0, False, None, False, 0.1)
    if kind == "train":
        res = RunRecord(
            pph, n, n, 39600, 100, 0, False, None, False, 0.1, checkpoint="runs/x.pt", train=TrainInfo(kind=label)
        )
    rec = make_record(
        kind,
        RecordKey(name, label, seed),
        sc.content_hash,
        {"kind": kind, "seed": seed, **config},
        {},
        0.1,
        res.to_dict(),
        scenario_info=_info(name),
    )
    write_record(out, rec)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("scale-store")
    _optimum(out, "line-6-seed0", (90, 2), Bounds(long_run=90.0, window=91.2))  # 80 PPH, cyclic
    _optimum(out, "jobshop-6-seed0", None, Bounds(long_run=74.0, window=75.0), windowed=70.0)
    _optimum(out, "paper-set-1", (50, 1), Bounds(long_run=72.0), proven=True)
    for seed in range(3):
        _run(out, "line-6-seed0", "fifo", seed, 75.0)
        _run(out, "line-6-seed0", "random", seed, RANDOM[seed])
        _run(out, "line-6-seed0", "nearest", seed, 81.0)  # above 80 + 6 WPC / 10: beats the cyclic value
        _run(out, "line-6-seed0", "bottleneck-first", seed, 80.5)  # within what the window allows
        _run(out, "line-6-seed0", "ppo", seed, 78.0 + seed, kind="train")
        _run(out, "line-6-seed0", "family-policy", seed, 77.0, family="line-6", training_seeds=[1, 2, 3], test_seed=0)
        _run(out, "jobshop-6-seed0", "fifo", seed, 70.1)  # one product above a windowed value: beats it
        _run(out, "jobshop-6-seed0", "nearest", seed, 69.0)
        _run(out, "line-12-seed0", "fifo", seed, 60.0)
        _run(out, "paper-set-1", "fifo", seed, 72.0)
        _run(out, "paper-set-1", "nearest", seed, 72.9)  # within 10 WPC / 10 of the proven optimum
        _run(out, "paper-set-1", "random", seed, 80.0)  # beats it
    return out


def test_rows_per_scale_cell_and_controller(store):
    data = load_store(store)
    rows = {(r.cell, r.controller): r for r in scale_rows(data)}
    assert {c for c, _ in rows} == {"line-6-seed0", "jobshop-6-seed0", "line-12-seed0"}  # not paper-set-1
    fifo = rows[("line-6-seed0", "fifo")]
    assert fifo.reference_kind == "cyclic" and fifo.best_known_pph == 80.0 and fifo.upper_bound_pph == 90.0
    assert fifo.window_bound_pph == 91.2
    assert fifo.gap == pytest.approx((90.0 - 80.0) / 90.0)
    assert fifo.pct == pytest.approx(100 * 75.0 / 80.0) and fifo.kind == "rule" and fifo.seeds == 3
    assert (fifo.family, fifo.test_seed, fifo.n_machines, fifo.n_wpc) == ("line-6", 0, 6, 6)
    rnd = rows[("line-6-seed0", "random")]
    lo, hi = confidence_interval(RANDOM)
    assert rnd.pph == pytest.approx(sum(RANDOM) / 3) and (rnd.ci_lo, rnd.ci_hi) == (round(lo, 4), round(hi, 4))
    assert rows[("line-6-seed0", "ppo")].kind == "learned"
    assert rows[("line-6-seed0", "ppo")].pph == pytest.approx(79.0)
    pol = rows[("line-6-seed0", "family-policy")]
    assert (pol.kind, pol.training_seeds, pol.test_seed, pol.zero_shot) == ("family policy", "1 2 3", 0, True)
    win = rows[("jobshop-6-seed0", "fifo")]
    assert win.reference_kind == "windowed"
    assert win.gap == pytest.approx((75.0 - 70.0) / 75.0, abs=1e-6)  # a windowed value's gap is to the window bound
    none = rows[("line-12-seed0", "fifo")]
    assert none.best_known_pph is None and none.pct is None and none.gap is None


def test_tables_files_and_notes(store):
    data = load_store(store)
    main, zero = scale_tables(data)
    assert list(main["Cell"]) == data.scenarios_in("scale")
    line6 = main[main["Cell"] == "line-6-seed0"].iloc[0]
    assert (line6["Best known"], line6["Kind"], line6["Upper bound"]) == ("80.00", "cyclic", "90.00")
    assert (line6["Window bound"], line6["Gap"]) == ("91.20", f"{100 * 10 / 90:.1f}%")
    assert line6["fifo"] == f"75.0 [75.0, 75.0] · {100 * 75 / 80:.1f}%"
    assert "family-policy" not in main.columns
    assert main[main["Cell"] == "line-12-seed0"].iloc[0]["Best known"] == "—"
    assert list(zero["Test cell"]) == ["line-6-seed0"] and list(zero["Training seeds"]) == ["1 2 3"]
    out = store / "tables"
    paths = write_scale_tables(data, out)
    assert [p.name for p in paths] == list(SCALE_FILES)
    md = (out / "table-scale.md").read_text(encoding="utf-8")
    assert "paper-set-1" not in md
    assert "WARNING: nearest beats the reference of line-6-seed0" in md
    assert "WARNING: fifo beats the reference of jobshop-6-seed0" in md
    assert "### Family policies" in md
    rows = list(csv.DictReader((out / "table-scale.csv").open(encoding="utf-8")))
    assert len(rows) == len(scale_rows(data)) == 9
    assert "tab:mpcbench-scale" in (out / "table-scale.tex").read_text(encoding="utf-8")


def test_no_scale_cell_writes_no_scale_table(store, tmp_path):
    small = load_store(store).restricted("small")
    assert small.scenarios == ["paper-set-1"]
    assert set(small.controllers) == {"fifo", "nearest", "random"}
    assert write_scale_tables(small, tmp_path) == []
    assert not list(tmp_path.iterdir())


def test_beats_the_reference_serves_both_tiers(store):
    data = load_store(store)
    beats = {(b.scenario, b.controller): b for b in reference_beats(data)}
    assert set(beats) == {("line-6-seed0", "nearest"), ("jobshop-6-seed0", "fifo"), ("paper-set-1", "random")}
    assert beats[("line-6-seed0", "nearest")].allowance == pytest.approx(0.6)  # 6 WPCs, one step each
    assert beats[("jobshop-6-seed0", "fifo")].allowance == 0.0  # a windowed value: the same count
    assert not beats[("line-6-seed0", "nearest")].above_window_bound
    lines = reference_warnings(data, ["paper-set-1"])
    assert len(lines) == 1 and lines[0].startswith("WARNING: random beats the reference of paper-set-1")
    assert "80.0 PPH" in lines[0] and "optimum 72.00 (proven)" in lines[0]


def test_beat_allowance_by_kind(store):
    data = load_store(store)
    assert beat_allowance(data.reference("jobshop-6-seed0"), 6) == 0.0
    assert beat_allowance(data.reference("line-6-seed0"), 6) == pytest.approx(0.6)
    assert beat_allowance(data.reference("paper-set-1"), None) == pytest.approx(0.1)


def test_summary_rows_join_the_summary_table(store):
    from mpcbench.report import summary_table

    data = load_store(store)
    rows = scale_summary_rows(data)
    assert list(rows.columns) == list(summary_table(data.restricted("small")).columns)
    assert list(rows["scenario"]) == data.scenarios_in("scale")
    line6 = rows[rows["scenario"] == "line-6-seed0"].iloc[0]
    assert line6["reference PPH"] == f"80.00* (cyclic; gap {100 * 10 / 90:.1f}%)"
    assert line6["best classical rule"].startswith("nearest 81.0")


def test_the_reading_of_the_scale_tier_with_its_widest_gap(store):
    """The section opens with how to read best known, windowed and the bound, and the widest gap's example: the
    best rule's % of best known and the interval of % of the optimum it stands for (x(1 - g) to x)."""
    from mpcbench.report_scale import READING, scale_markdown

    data = load_store(store)
    md = scale_markdown(data)
    assert md.startswith("## Scale tier\n\n" + READING)
    pct, gap = 100 * 81.0 / 80.0, (90.0 - 80.0) / 90.0  # line-6-seed0: nearest 81.0 of a cyclic 80 below 90
    want = f"On line-6-seed0, the widest gap here, nearest is at {pct:.1f}% of a best known value {100 * gap:.1f}%"
    assert want in md and f"between {pct * (1 - gap):.1f}% and {pct:.1f}% of the optimum" in md
