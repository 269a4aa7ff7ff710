"""Does a larger budget move the windowed best-known play on the family cells?

The family cells' gap (window bound - best known) / window bound is 10-15% on line-6, jobshop-12 and
jobshop-20 seed 0. If the schedule side were loose, a search given several times the default budget
(:data:`mpcbench.baselines.optimum.windowed.DEFAULT_BUDGET` play equivalents) should find better plays. For each
cell budget and seed this runs :func:`~mpcbench.baselines.optimum.windowed.windowed_search` (deterministic),
replays the play it returns from the empty cell (:func:`~mpcbench.baselines.optimum.play.replay_actions`),
and writes the windowed PPH, its gain over the default budget and the gap to the window bound.

Rows already in ``cells.json`` of ``--out`` are kept, so the run can be split and resumed.

    python experiments/windowed_budget.py --out experiments/results/windowed-reference-with-larger-budgets \\
        --cells line-6-seed0 --budgets 120 480 1200
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from mpcbench.baselines.optimum.play import replay_actions
from mpcbench.baselines.optimum.windowed import DEFAULT_BUDGET, windowed_search

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.progress import Progress
from mpcbench.relaxation import window_bound_pph
from mpcbench.scenario import resolve_scenario


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for cells.json and summary.md")
    ap.add_argument("--cells", nargs="+", required=True, help="scenario names or files")
    ap.add_argument("--budgets", type=int, nargs="+", default=[DEFAULT_BUDGET], help="play equivalents")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="the search's seeds")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    store = args.out / "cells.json"
    old = json.loads(store.read_text()) if store.is_file() else {}
    rows: dict[str, dict[str, object]] = {
        _key(str(r["cell"]), int(r["budget"]), int(r["seed"])): r for r in old.values()
    }
    cells = [resolve_scenario(c) for c in args.cells]
    todo = [(sc, b, s) for sc in cells for b in args.budgets for s in args.seeds if _key(sc.name, b, s) not in rows]
    bar = Progress(len(todo), "windowed search", unit="searches")
    for sc, budget, seed in todo:
        t0 = time.process_time()
        res = windowed_search(sc, budget=budget, seed=seed)
        cpu = time.process_time() - t0
        replayed = replay_actions(sc, res.actions)
        rows[_key(sc.name, budget, seed)] = {
            "cell": sc.name,
            "budget": budget,
            "seed": seed,
            "windowed_pph": res.pph,
            "replayed_pph": replayed,
            "source": res.source,
            "evaluations": res.evaluations,
            "decisions": res.decisions,
            "best_rule_pph": res.best_rule[1],
            "window_bound_pph": float(window_bound_pph(sc)),
            "cpu_s": round(cpu, 1),
        }
        write_json_atomic(store, rows)
        bar.update()
    bar.close()
    cmd = "python experiments/windowed_budget.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        "# The windowed search with larger budgets",
        "",
        f"Command: `{cmd}` (rows of earlier runs of the same folder are kept).",
        "",
        f"| cell | budget | seed | windowed PPH | replayed | gain over budget {DEFAULT_BUDGET}, seed 0 | best rule "
        "| window bound | gap "
        "| evaluations | CPU s | source |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows.values(), key=lambda r: (str(r["cell"]), int(r["budget"]), int(r["seed"]))):  # type: ignore[call-overload]
        base = rows.get(_key(str(r["cell"]), DEFAULT_BUDGET, 0))
        gain = "-" if base is None else f"{float(r['windowed_pph']) - float(base['windowed_pph']):+.1f}"  # type: ignore[arg-type]
        gap = 1 - float(r["windowed_pph"]) / float(r["window_bound_pph"])  # type: ignore[arg-type]
        lines.append(
            f"| {r['cell']} | {r['budget']} | {r['seed']} | {r['windowed_pph']:.1f} | {r['replayed_pph']:.1f} | {gain} "
            f"| {r['best_rule_pph']:.1f} | {r['window_bound_pph']:.1f} | {100 * gap:.1f}% | {r['evaluations']} "
            f"| {r['cpu_s']:.0f} | {r['source']} |"
        )
    write_atomic(args.out / "summary.md", "\n".join(lines) + "\n")
    bad = [k for k, r in rows.items() if r["replayed_pph"] != r["windowed_pph"]]
    if bad:
        print(f"plays that do not replay to their value: {', '.join(bad)}", file=sys.stderr)
    return 1 if bad else 0


def _key(cell: str, budget: int, seed: int) -> str:
    return f"{cell}@{budget}#{seed}"


if __name__ == "__main__":
    raise SystemExit(main())
