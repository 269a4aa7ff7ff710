"""Is the window bound of mpcbench.relaxation valid, and how far above the best play does it sit?

For every cell: the four classical rules and random play (a few seeds) are scored with the
protocol (mpcbench.bench.evaluate, drops in 3600 <= t < 39600, from the empty cell), and the
windowed best-known search (``windowed_search`` with a small budget, a suite controller too)
is run; every play is compared with ``window_bound_pph``; the simple bound and
``fluid_bound_pph`` are recorded too. Writes ``cells.csv`` (one row per cell) and
``summary.md`` to ``--out``.

    python experiments/bounds_validity.py --seeds 0-99 --out experiments/results/window-bound-validity
"""

from __future__ import annotations

import argparse
import csv
import io
import statistics
import sys
import time
import tomllib
from pathlib import Path

from mpcbench.baselines.optimum.windowed import windowed_search
from mpcbench.baselines.rules import (
    BottleneckFirstController,
    FifoController,
    LongestQueueController,
    NearestController,
    RandomController,
)

from mpcbench.atomic import write_atomic
from mpcbench.bench import evaluate
from mpcbench.bounds import simple_bounds
from mpcbench.families import generate
from mpcbench.relaxation import fluid_bound, window_bound_pph
from mpcbench.scenario import Scenario, load_scenario, parse_scenario

RULES = (FifoController, BottleneckFirstController, NearestController, LongestQueueController)
FIELDS = [
    "group", "cell", "n_agv", "n_wpc", "best_rule", "best_rule_pph", "best_random_pph", "windowed_pph",
    "windowed_source", "max_play_pph", "simple_bound", "simple_binding", "fluid_bound", "window_bound",
    "gap_rule_window", "gap_rule_fluid", "gap_best_window", "gap_best_fluid",
    "fluid_machine_util", "fluid_agv_util", "fluid_wpc_util", "fluid_forced_wait_s", "bound_s", "valid",
]  # fmt: skip


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def measure(group: str, sc: Scenario, random_seeds: list[int], budget: int) -> dict[str, object]:
    t0 = time.perf_counter()
    fb = fluid_bound(sc)
    wb = window_bound_pph(sc)
    bound_s = time.perf_counter() - t0
    sb = simple_bounds(sc)
    ws = windowed_search(sc, budget=budget) if budget > 0 else None
    # the search plays the four rules first (the same rule functions, the same protocol): reuse them
    rules = dict(ws.rule_pph) if ws is not None else {c.name: evaluate(c(sc), sc).pph for c in RULES}
    rnd = evaluate(RandomController(sc), sc, seeds=random_seeds).runs
    best_rule = max(rules, key=lambda k: rules[k])
    best_random = max(r.pph for r in rnd)
    best = rules[best_rule]
    windowed = ws.pph if ws is not None else 0.0
    top = max(best, best_random, windowed)
    known = max(best, windowed)  # best known: the best deterministic play (rules, windowed search)
    binding = min(("machine", sb.machine), ("agv", sb.agv), ("wpc", sb.wpc), key=lambda kv: kv[1])[0]
    return {
        "group": group,
        "cell": sc.name,
        "n_agv": sc.n_agv,
        "n_wpc": sc.n_wpc,
        "best_rule": best_rule,
        "best_rule_pph": best,
        "best_random_pph": best_random,
        "windowed_pph": windowed,
        "windowed_source": ws.source if ws is not None else "",
        "max_play_pph": top,
        "simple_bound": round(sb.best, 4),
        "simple_binding": binding,
        "fluid_bound": round(fb.pph, 4),
        "window_bound": wb,
        "gap_rule_window": round((wb - best) / wb, 4),
        "gap_rule_fluid": round((fb.pph - best) / fb.pph, 4),
        "gap_best_window": round((wb - known) / wb, 4),
        "gap_best_fluid": round((fb.pph - known) / fb.pph, 4),
        "fluid_machine_util": round(fb.machine_util, 4),
        "fluid_agv_util": round(fb.agv_util, 4),
        "fluid_wpc_util": round(fb.wpc_util, 4),
        "fluid_forced_wait_s": round(fb.forced_wait_s, 2),
        "bound_s": round(bound_s, 3),
        "valid": top <= wb,
    }


def _cells(args: argparse.Namespace) -> list[tuple[str, Scenario]]:
    out: list[tuple[str, Scenario]] = []
    root = Path(__file__).resolve().parent.parent
    if args.table:
        for path in sorted((root / "scenarios" / "families").glob("*-seed0.toml")):
            out.append(("table", load_scenario(path)))
        for fam in ("line-20", "jobshop-20"):
            for seed in (3, 1001):
                out.append(("table", parse_scenario(tomllib.loads(generate(fam, seed)), f"{fam}-seed{seed}")))
    for fam in ("line-6", "jobshop-6"):
        for seed in _seeds(args.seeds) if args.seeds else []:
            out.append((fam, parse_scenario(tomllib.loads(generate(fam, seed)), f"{fam}-seed{seed}")))
    return out


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def summary(rows: list[dict[str, object]], command: str, budget: int) -> str:
    lines = ["# Window-bound validity: summary", "", f"Command: `{command}`", ""]
    fams = [g for g in ("line-6", "jobshop-6") if any(r["group"] == g for r in rows)]
    rand = [r for r in rows if r["group"] in fams]
    bad = [r for r in rows if not r["valid"]]
    lines += [
        f"**Validity.** {len(rand)} random 6-station cells plus {len(rows) - len(rand)} table cells; plays "
        "scored per cell: 4 rules, random play and the windowed best-known search (`windowed_search`, budget "
        f"{budget}). Plays above the window bound: **{len(bad)}**"
        + ("" if not bad else " (" + ", ".join(str(r["cell"]) for r in bad) + ")")
        + ".",
        "",
        "**Gap (window bound - best known) / window bound, per family** (best known: the better of the best "
        "rule and the windowed search; then the same against the fluid bound, the gap to the best rule alone, "
        "and how much the fluid bound tightens the simple one):",
        "",
        "| family | cells | gap min | p25 | median | p75 | max | median gap to fluid | median gap rule/window "
        "| median simple -> fluid | binding simple bound (machine/agv/wpc) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for g in fams:
        rs = [r for r in rand if r["group"] == g]
        gaps = [float(r["gap_best_window"]) for r in rs]
        gf = [float(r["gap_best_fluid"]) for r in rs]
        gr = [float(r["gap_rule_window"]) for r in rs]
        tight = [(float(r["simple_bound"]) - float(r["fluid_bound"])) / float(r["simple_bound"]) for r in rs]
        bind = {k: sum(1 for r in rs if r["simple_binding"] == k) for k in ("machine", "agv", "wpc")}
        lines.append(
            f"| {g} | {len(rs)} | {min(gaps):.1%} | {_pct(gaps, 0.25):.1%} | {statistics.median(gaps):.1%} | "
            f"{_pct(gaps, 0.75):.1%} | {max(gaps):.1%} | {statistics.median(gf):.1%} | "
            f"{statistics.median(gr):.1%} | -{statistics.median(tight):.1%} | "
            f"{bind['machine']}/{bind['agv']}/{bind['wpc']} |"
        )
    lines += [
        "",
        "**Gap by what binds at the fluid optimum** (WPC time used >= 99.9% of all WPC time, or not; gap to the "
        "best known):",
        "",
        "| family | WPC-bound cells | their median gap | their max gap | other cells | their median gap | "
        "their max gap |",
        "|---|---|---|---|---|---|---|",
    ]
    for g in fams:
        rs = [r for r in rand if r["group"] == g]
        w = [float(r["gap_best_window"]) for r in rs if float(r["fluid_wpc_util"]) >= 0.999]
        o = [float(r["gap_best_window"]) for r in rs if float(r["fluid_wpc_util"]) < 0.999]

        def cells(xs: list[float]) -> str:
            return f"{len(xs)} | " + (f"{statistics.median(xs):.1%} | {max(xs):.1%}" if xs else "- | -")

        lines.append(f"| {g} | {cells(w)} | {cells(o)} |")
    lines += [
        "",
        "**Table cells** (PPH; gap = (window bound - best known) / window bound):",
        "",
        "| cell | AGVs | WPCs | best rule | best rule PPH | windowed search PPH | simple bound (binding) "
        "| fluid bound | window bound | gap | fluid: machine / AGV / WPC use | bound s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["group"] != "table":
            continue
        lines.append(
            f"| {r['cell']} | {r['n_agv']} | {r['n_wpc']} | {r['best_rule']} | {float(r['best_rule_pph']):.2f} | "
            f"{float(r['windowed_pph']):.2f} | "
            f"{float(r['simple_bound']):.2f} ({r['simple_binding']}) | {float(r['fluid_bound']):.2f} | "
            f"{float(r['window_bound']):.2f} | {float(r['gap_best_window']):.1%} | "
            f"{float(r['fluid_machine_util']):.2f} / {float(r['fluid_agv_util']):.2f} / "
            f"{float(r['fluid_wpc_util']):.2f} | {float(r['bound_s']):.2f} |"
        )
    secs = [float(r["bound_s"]) for r in rows]
    lines += ["", f"Bound time per cell (fluid + window LP): median {statistics.median(secs):.3f} s, "
              f"max {max(secs):.3f} s (shared machine).", ""]  # fmt: skip
    return "\n".join(lines)


def _write_rows(path: Path, rows: list[dict[str, object]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS)
    w.writeheader()
    w.writerows(rows)
    write_atomic(path, buf.getvalue())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0-99", help="line-6 and jobshop-6 seeds, e.g. 0-99")
    ap.add_argument("--random-seeds", default="0-1", help="seeds of random play per cell")
    ap.add_argument("--budget", type=int, default=5, help="windowed_search budget per cell (0: no search)")
    ap.add_argument("--table", action=argparse.BooleanOptionalAction, default=True, help="the table cells too")
    ap.add_argument("--out", type=Path, required=True, help="cells.csv there is extended (cells in it are skipped)")
    ap.add_argument("--command", default="", help="the command line to name in summary.md")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rseeds = _seeds(args.random_seeds)
    path = args.out / "cells.csv"
    rows: list[dict[str, object]] = []
    if path.is_file():
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [dict(r, valid=r["valid"] == "True") for r in csv.DictReader(fh)]
    done = {(r["group"], r["cell"]) for r in rows}
    t0 = time.perf_counter()
    for i, (group, sc) in enumerate(_cells(args)):
        if (group, sc.name) in done:
            continue
        rows.append(measure(group, sc, rseeds, args.budget))
        _write_rows(path, rows)  # after every cell: an interrupted run keeps what it measured
        r = rows[-1]
        print(f"[{i + 1}] {r['cell']}: rule {r['best_rule_pph']} windowed {r['windowed_pph']} "
              f"window {r['window_bound']} fluid {r['fluid_bound']} valid {r['valid']} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    _write_rows(path, rows)
    cmd = args.command or "python experiments/bounds_validity.py " + " ".join(sys.argv[1:] if argv is None else argv)
    write_atomic(args.out / "summary.md", summary(rows, cmd, args.budget))
    return 0 if all(r["valid"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
