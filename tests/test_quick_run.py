"""`mpcbench run --all --quick` end to end, into a temporary folder (CI runs it).

The longest test of the suite (about 3-5 minutes on 2 cores): the real command in
a subprocess, every small bundled scenario and the 6-station cells of the scale
tier, the optimum (from the committed cache where it is current), every classical
controller and both learned agents, then the report. The assertions check what the
command computed against independent expectations: the paper's optima, one record
per (scenario, controller, seed), the table rows, Table 4 holding the small cells
only and the scale table the scale cells.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mpcbench.controllers import CLASSICAL
from mpcbench.records import OptimumResult
from mpcbench.scenario import bundled_cells, bundled_names, resolve_scenario

PAPER_OPTIMA = {"paper-set-1": 72.0, "paper-set-2": 72.0, "paper-set-3": 36.0, "paper-set-4": 36.0, "paper-set-5": 72.0}


@pytest.mark.slow
def test_run_all_quick_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "quick"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, "-m", "mpcbench.cli", "run", "--all", "--quick", "--out", str(out), "--no-progress"],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    names = bundled_names()
    scale = [c.name for c in bundled_cells("scale") if resolve_scenario(c.path).n_machines <= 6]
    assert len(scale) >= 2, scale
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert rows, "results.csv is empty"
    by = {(r["scenario"], r["controller"]): r for r in rows}
    for sc in names + scale:
        for c in CLASSICAL:
            assert (sc, c) in by, f"no result for {c} on {sc}"
    assert not {r["scenario"] for r in rows} - set(names + scale), "a scale cell of more than 6 stations in --quick"
    # the optimum column carries the paper's known optima
    opt, best = {}, {}
    for p in (out / "records").glob("*/optimum/*.json"):
        rec = json.loads(p.read_text())
        res = OptimumResult.from_dict(rec["result"])
        assert rec["result"]["pph"] == res.pph  # the row's top-level value is its reference
        opt[rec["scenario"]] = (res.pph, res.proven)
        ref = res.reference
        if ref is not None and not ref.is_bound:  # a value some play reaches: no rule may score above it
            best[rec["scenario"]] = ref.pph
    for sc, value in PAPER_OPTIMA.items():
        assert opt.get(sc) == (pytest.approx(value), True), f"optimum of {sc}"
    # every classical record once per seed (3 with --quick), and no rule above its scenario's reference
    for sc in names + scale:
        for c in CLASSICAL:
            seeds = sorted(p.name for p in (out / "records" / sc / c).glob("seed-*.json"))
            assert seeds == ["seed-0.json", "seed-1.json", "seed-2.json"], (sc, c, seeds)
            # a 10 h window can hold up to n_wpc products more than the long-run rate gives (those in the cell
            # when it opens), so a rule may exceed the optimum's (or best known) PPH by n_wpc / 10, never by more
            slack = resolve_scenario(sc).n_wpc / 10 + 1e-9
            for p in (out / "records" / sc / c).glob("seed-*.json"):
                pph = json.loads(p.read_text())["result"]["pph"]
                if sc in best:
                    assert pph <= best[sc] + slack, (sc, c, pph, best[sc])
    table = (out / "table4.md").read_text()
    for sc in PAPER_OPTIMA:
        assert sc in table
    assert not any(f"| {sc} |" in table for sc in scale), "Table 4 is the small tier's"
    scale_table = (out / "table-scale.md").read_text()
    for sc in scale:
        assert f"| {sc} |" in scale_table
    assert any((out / "figures").glob("*.png")) and any((out / "figures").glob("*.pdf"))
