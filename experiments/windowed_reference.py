"""The windowed best-known reference on the generated cells (docs/spec.md section 5).

For each cell: the classical rules' windowed PPH, the windowed best-known PPH of
:func:`mpcbench.baselines.optimum.windowed.windowed_search` (a stored play, replayed through
:func:`mpcbench.bench.evaluate` before it is reported), the certified cyclic value where it is cached
(bundled cells only; nothing is solved here), the simple upper bound, the evaluations and the CPU time.

One cell per row of ``cells.json`` in the output folder; a cell already there is not searched again, so
the run can be split (``--cells``) and resumed. ``summary.md`` is rewritten from ``cells.json`` each time.

    .venv/bin/python experiments/windowed_reference.py [--budget N] [--seed S] [--cells NAME ...]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from mpcbench.baselines.optimum import cached_optimum
from mpcbench.baselines.optimum.play import replay_actions, save_play
from mpcbench.baselines.optimum.windowed import DEFAULT_BUDGET, windowed_search

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.bounds import simple_bounds
from mpcbench.families import generate
from mpcbench.scenario import BUNDLED_DIR, Scenario, load_scenario

OUT = Path(__file__).resolve().parent / "results" / "windowed-reference-at-scale"
FAMILIES = ("line-6", "jobshop-6", "line-12", "jobshop-12", "line-20", "jobshop-20")
# the bundled seed-0 cells, seeds 3 and 1001 of the 20-station families, one unseen seed of each 6/12 family
CELLS = (
    [f"{f}-seed0" for f in FAMILIES]
    + [f"{f}-seed{s}" for f in ("line-20", "jobshop-20") for s in (3, 1001)]
    + [f"{f}-seed7" for f in ("line-6", "jobshop-6", "line-12", "jobshop-12")]
)

# certified cyclic values quoted in the task brief (from the suite's optimum runs; used, marked *, where
# cached_optimum has no entry for the cell's content hash; nothing is solved here)
QUOTED_CYCLIC = {
    "line-6-seed0": 68.07,
    "jobshop-6-seed0": 72.35,
    "line-12-seed0": 77.59,
    "jobshop-12-seed0": 58.78,
    "line-20-seed0": 52.75,
    "jobshop-20-seed0": 42.42,
    "line-20-seed3": 43.06,
}


def scenario_of(name: str, tmp: Path) -> tuple[Scenario, bool]:
    """The cell ``<family>-seed<N>`` and whether it is a bundled file."""
    family, _, seed = name.rpartition("-seed")
    bundled = BUNDLED_DIR / "families" / f"{name}.toml"
    if bundled.is_file():
        return load_scenario(bundled), True
    tmp.mkdir(parents=True, exist_ok=True)
    path = tmp / f"{name}.toml"
    path.write_text(generate(family, int(seed)), encoding="utf-8")
    return load_scenario(path), False


def run_cell(name: str, budget: int, seed: int) -> dict:
    sc, bundled = scenario_of(name, OUT / "scenarios")
    res = windowed_search(sc, budget=budget, seed=seed)
    replayed = replay_actions(sc, res.actions)  # the certificate, through the scoring protocol
    if replayed != res.pph:
        raise RuntimeError(f"{name}: the play replays at {replayed}, not {res.pph}")
    save_play(OUT / "plays" / f"{name}.json", sc, res)
    opt = cached_optimum(sc) if bundled else None
    rule, rule_pph = res.best_rule
    return {
        "cell": name,
        "machines": sc.n_machines,
        "agvs": sc.n_agv,
        "wpcs": sc.n_wpc,
        "rules": dict(res.rule_pph),
        "best_rule": rule,
        "best_rule_pph": rule_pph,
        "linear_pph": res.linear_pph,
        "windowed_pph": res.pph,
        "replayed_pph": replayed,
        "source": res.source,
        "certified_cyclic": None if opt is None or opt.schedule is None else round(opt.cyclic.pph, 2),
        "upper_bound": round(simple_bounds(sc).best, 2),
        "evaluations": res.evaluations,
        "decisions": res.decisions,
        "cpu_s": res.runtime_s,
        "budget": budget,
        "seed": seed,
        "play_actions": len(res.actions),
    }


def summary(rows: list[dict], budget: int, seed: int) -> str:
    lines = [
        "# Windowed best-known reference on the generated cells",
        "",
        f"`windowed_search(sc, budget={budget}, seed={seed})`: {budget} play equivalents (simulated decisions "
        "= budget x the fifo play's decisions). Every windowed value is a stored play (plays/), replayed "
        "through `mpcbench.bench.evaluate` from the empty cell before it is reported. CPU s: "
        "`time.process_time` of the search on the shared 2-core machine (informative; the values do not "
        "depend on it).",
        "",
        "| cell | M / AGV / WPC | best rule | windowed best-known | gain | best linear policy | certified "
        "cyclic | upper bound | gap to bound | evaluations | CPU s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        gain = r["windowed_pph"] - r["best_rule_pph"]
        cyc = "-" if r["certified_cyclic"] is None else f"{r['certified_cyclic']:.2f}"
        if r["certified_cyclic"] is None and r["cell"] in QUOTED_CYCLIC:
            cyc = f"{QUOTED_CYCLIC[r['cell']]:.2f}*"
        gap = (r["upper_bound"] - r["windowed_pph"]) / r["upper_bound"]
        lines.append(
            f"| {r['cell']} | {r['machines']} / {r['agvs']} / {r['wpcs']} | {r['best_rule_pph']:.1f} "
            f"({r['best_rule']}) | {r['windowed_pph']:.1f} | +{gain:.1f} ({100 * gain / r['best_rule_pph']:.1f}%) "
            f"| {r['linear_pph']:.1f} | {cyc} | {r['upper_bound']:.2f} | {100 * gap:.1f}% | {r['evaluations']} "
            f"| {r['cpu_s']:.0f} |"
        )
    lines += [
        "",
        "\\* not in `cached_optimum` on this checkout (no cache entry for the cell's content hash); the value "
        "quoted in the task brief. `-`: none known (not solved here).",
        "",
        "Source of each best play:",
        "",
    ]
    lines += [f"* {r['cell']}: {r['source']}" for r in rows]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=DEFAULT_BUDGET)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cells", nargs="*", default=list(CELLS))
    args = ap.parse_args()
    store = OUT / "cells.json"
    rows = json.loads(store.read_text()) if store.is_file() else {}
    for name in args.cells:
        if name in rows and rows[name]["budget"] == args.budget and rows[name]["seed"] == args.seed:
            continue
        t0 = time.perf_counter()
        rows[name] = run_cell(name, args.budget, args.seed)
        r = rows[name]
        print(
            f"{name}: rule {r['best_rule_pph']} -> windowed {r['windowed_pph']} ({r['source']}); "
            f"{r['evaluations']} evaluations, {r['cpu_s']:.0f} s CPU, {time.perf_counter() - t0:.0f} s wall",
            flush=True,
        )
        write_json_atomic(store, rows)
    ordered = [rows[c] for c in CELLS if c in rows] + [r for c, r in rows.items() if c not in CELLS]
    write_atomic(OUT / "summary.md", summary(ordered, args.budget, args.seed))


if __name__ == "__main__":
    main()
