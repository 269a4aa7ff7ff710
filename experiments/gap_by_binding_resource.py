"""Which family cells have a wide gap between the best known value and the bound, and what binds at the bound?

At the fluid LP's optimum (:func:`mpcbench.relaxation.fluid_bound`) a machine is always fully used; the WPCs are
fully used on some cells and not on others. This puts every solved family cell's gap (``mpcbench solve``'s
``gap``: the bound of its reference's kind less the best known value, over that bound) beside how much of each
resource the LP uses at its optimum, to see whether the wide gaps are those where the WPCs and a machine bind
together. Nothing is solved here: the gaps are read from results on record.

* ``--bundled``: bundled cells, their result from the committed optimum cache
  (:func:`~mpcbench.baselines.optimum.solve.cached_optimum`);
* ``--solved``: ``cells.json`` files of ``experiments/solve_cost.py``, each row's scenario file in the
  ``scenarios/`` folder beside it.

Writes ``cells.json`` and ``summary.md`` to ``--out``.

    python experiments/gap_by_binding_resource.py --out experiments/results/gap-by-binding-resource \\
        --bundled line-6-seed0 jobshop-6-seed0 --solved experiments/results/solve-time-of-unseen-cells/cells.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mpcbench.baselines.optimum.solve import cached_optimum

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.relaxation import fluid_bound
from mpcbench.scenario import Scenario, resolve_scenario

WPC_BINDS = 0.99  # WPC use at the LP's optimum from which the WPCs count as binding


def _row(sc: Scenario, gap: float, best_known: float, reference: str, source: str) -> dict:
    fb = fluid_bound(sc)
    return {
        "cell": sc.name,
        "stations": sc.n_machines,
        "agvs": sc.n_agv,
        "wpcs": sc.n_wpc,
        "reference": reference,
        "best_known_pph": round(best_known, 3),
        "gap": round(gap, 6),
        "fluid_bound_pph": round(fb.pph, 3),
        "machine_use": round(fb.machine_util, 3),
        "wpc_use": round(fb.wpc_util, 3),
        "agv_use": round(fb.agv_util, 3),
        "source": source,
    }


def _summary(rows: list[dict]) -> str:
    rows = sorted(rows, key=lambda r: (r["wpc_use"], r["gap"]))
    lines = [
        "# Gap against what binds at the fluid bound's optimum",
        "",
        f"Sorted by the WPCs' use; they count as binding from {WPC_BINDS}.",
        "",
        "| cell | stations / AGVs / WPCs | reference | gap | LP use: machine | WPCs | AGVs |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['cell']} | {r['stations']} / {r['agvs']} / {r['wpcs']} | {r['best_known_pph']:g} ({r['reference']}) "
            f"| {100 * r['gap']:.1f}% | {r['machine_use']:.2f} | {r['wpc_use']:.3f} | {r['agv_use']:.2f} |"
        )
    lines.append("")
    for label, keep in (("the WPCs binding", True), ("the WPCs with slack", False)):
        part = [r for r in rows if (r["wpc_use"] >= WPC_BINDS) == keep]
        if part:
            gaps = [100 * r["gap"] for r in part]
            lines.append(f"- {label}: {len(part)} cells, gap {min(gaps):.1f}-{max(gaps):.1f}%")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="result folder")
    ap.add_argument("--bundled", nargs="*", default=[], help="bundled cells (their result from the committed cache)")
    ap.add_argument("--solved", nargs="*", default=[], type=Path, help="cells.json files of experiments/solve_cost.py")
    a = ap.parse_args(argv)
    rows = []
    for name in a.bundled:
        sc = resolve_scenario(name)
        res = cached_optimum(sc)
        if res is None or res.gap is None or res.pph is None or res.kind is None:
            print(f"{name}: no reference with a gap in the cache", file=sys.stderr)
            return 2
        rows.append(_row(sc, res.gap, res.pph, res.kind.value, "the committed optimum cache"))
    for path in a.solved:
        for r in json.loads(path.read_text()):
            sc = resolve_scenario(path.parent / "scenarios" / f"{r['cell']}.toml")
            rows.append(_row(sc, r["gap"], r["best_known_pph"], r["reference"], str(path)))
    a.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(a.out / "cells.json", rows)
    write_atomic(a.out / "summary.md", _summary(rows))
    print(_summary(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
