"""Does the paper agent's seed count depend on the CPU's vector kernels? ``ppo-paper`` on the five paper sets,
ten seeds each, trained under torch's ``default`` kernels beside the reference run's records, which the machine's
own kernels made (``AVX2`` here).

    python experiments/kernel_capability_seeds.py --out experiments/results/kernel-capability-seeds \
        --reference results

For each capability of ``--capabilities`` (default: ``default``) the script runs, in a subprocess with
``ATEN_CPU_CAPABILITY`` set (the variable torch reads when it starts; ``native``: the variable unset),

    mpcbench run paper-set-1 ... paper-set-5 --controllers ppo-paper --seeds 10 --no-curves --optimum cache
        --no-report --no-progress --jobs 2 --out OUT/store-CAPABILITY

the sweep's own training jobs with their defaults (1000 updates of 4 environments, the convergence criterion), so
each record is the one the reference run's sweep makes under that capability. The ``--reference`` store's
``ppo-paper`` records (the reference run, ``results/``) are one more column, labelled with the capability they
name. It then reads the records: per set and column, the seeds whose greedy PPH is within 1% of the proven
optimum, with a 95% Wilson interval for that share, and per seed whether every column gave the same PPH after the
same number of episodes.

Writes ``OUT/seeds.csv`` (one row per set, seed and capability), ``OUT/summary.json`` and ``OUT/README.md`` (the
tables, from the data); the stores are left out of the repository (their checkpoints).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from mpcbench.report_data import share_interval

SETS = tuple(f"paper-set-{i}" for i in range(1, 6))
WITHIN = 0.99  # a seed "at the optimum": greedy PPH >= 99% of the proven optimum


def run_store(capability: str | None, store: Path, seeds: int, jobs: int) -> float:
    """The sweep's ppo-paper trainings on the five sets under ``capability`` (None: the machine's own); wall s."""
    env = {k: v for k, v in os.environ.items() if k != "ATEN_CPU_CAPABILITY"}
    if capability is not None:
        env["ATEN_CPU_CAPABILITY"] = capability
    cmd = [sys.executable, "-m", "mpcbench.cli", "run", *SETS, "--controllers", "ppo-paper", "--seeds", str(seeds)]
    cmd += ["--no-curves", "--optimum", "cache", "--no-report", "--no-progress", "--jobs", str(jobs), "--out"]
    t0 = time.perf_counter()
    subprocess.run([*cmd, str(store)], check=True, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def read_seeds(store: Path, label: str) -> list[dict[str, Any]]:
    rows = []
    for name in SETS:
        optimum = json.loads((store / "records" / name / "optimum" / "solve.json").read_text())["result"]["pph"]
        for path in sorted((store / "records" / name / "ppo-paper").glob("seed-*.json")):
            rec = json.loads(path.read_text())
            res = rec["result"]
            rows.append(
                {
                    "scenario": name,
                    "seed": rec["seed"],
                    "capability": label,
                    "recorded_capability": rec["versions"].get("torch_cpu_capability"),
                    "pph": res["pph"],
                    "episodes": res["train"]["episodes"],
                    "converged": res["train"]["converged"],
                    "optimum": optimum,
                    "at_optimum": res["pph"] >= WITHIN * optimum,
                }
            )
    return rows


def _git_commit() -> str:
    """The short hash of the checkout's HEAD, ``-dirty`` when its working tree has changes."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False)
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True)
    return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def outputs(
    rows: list[dict[str, Any]], caps: list[str], walls: dict[str, float], seeds: int, commit: str
) -> dict[str, str]:
    """The text of ``seeds.csv``, ``summary.json`` and ``README.md`` from the rows of every column (a function of
    the data alone, so that a test can regenerate them from the committed ``seeds.csv`` and the reference run)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\r\n")
    w.writeheader()
    w.writerows(rows)
    per_set: dict[str, dict[str, Any]] = {}
    for name in SETS:
        entry: dict[str, Any] = {}
        for cap in caps:
            mine = [r for r in rows if r["scenario"] == name and r["capability"] == cap]
            k = sum(bool(r["at_optimum"]) for r in mine)
            lo, hi = share_interval(k, len(mine))  # the report's 95% Wilson interval of a seed count
            entry[cap] = {"at_optimum": k, "seeds": len(mine), "wilson95": [lo, hi]}
        pairs: dict[int, dict[str, tuple[float, int]]] = {}
        for r in rows:
            if r["scenario"] == name:
                pairs.setdefault(r["seed"], {})[r["capability"]] = (r["pph"], r["episodes"])
        entry["same_seed_same_result"] = sum(len(set(v.values())) == 1 for v in pairs.values() if len(v) == len(caps))
        per_set[name] = entry
    recorded = sorted({str(r["recorded_capability"]) for r in rows})
    summary = {"walls_s": walls, "per_set": per_set, "recorded_capabilities": recorded, "within": WITHIN}
    summary["commit"] = commit
    lines = [
        "# ppo-paper's seeds at the optimum under two CPU kernel capabilities",
        "",
        f"Made by the code of `{commit}` with `python experiments/kernel_capability_seeds.py --out"
        " experiments/results/kernel-capability-seeds --reference results` (the script's docstring says how; the"
        " reference column is read from the reference run's records in `results/`, and regenerated from them by"
        " `tests/test_claims.py`). Columns: " + ", ".join(caps) + "; the records"
        f" name the capabilities {', '.join(recorded)}. A seed is at the optimum when its greedy PPH is at least"
        f" {WITHIN:.0%} of the proven optimum; the interval is the 95% Wilson interval of that share.",
        "",
        "| set | " + " | ".join(f"{c}: seeds at the optimum [95%]" for c in caps) + " | seeds with the same result |",
        "|---|" + "---|" * (len(caps) + 1),
    ]
    for name, e in per_set.items():
        cells = [
            f"{e[c]['at_optimum']}/{e[c]['seeds']} [{e[c]['wilson95'][0]:.2f}, {e[c]['wilson95'][1]:.2f}]" for c in caps
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {e['same_seed_same_result']}/{seeds} |")
    total = {c: sum(e[c]["at_optimum"] for e in per_set.values()) for c in caps}
    n = seeds * len(SETS)
    lines += [
        "",
        "All five sets: " + "; ".join(f"{c} {total[c]}/{n}" for c in caps) + ".",
        "Wall time of each run (2 workers): " + "; ".join(f"{c} {w} s" for c, w in walls.items()) + ".",
        "",
    ]
    return {
        "seeds.csv": buf.getvalue(),
        "summary.json": json.dumps(summary, indent=2) + "\n",
        "README.md": "\n".join(lines),
    }


def _with_reference(
    rows: list[dict[str, Any]], caps: list[str], reference: Path
) -> tuple[list[dict[str, Any]], list[str]]:
    """``rows`` and ``caps`` with the ``reference`` store's records as one more column, labelled by their capability."""
    ref = read_seeds(reference, "reference")
    label = f"{'/'.join(sorted({str(r['recorded_capability']) for r in ref}))} (reference run)"
    return rows + [{**r, "capability": label} for r in ref], [*caps, label]


def regenerate(folder: Path, reference: Path) -> dict[str, str]:
    """The outputs of ``folder`` made again from its committed data: the trained columns of its ``seeds.csv``, its
    walls and commit (``summary.json``), and the ``reference`` store's records read again as the last column."""
    summary = json.loads((folder / "summary.json").read_text())
    with open(folder / "seeds.csv", newline="") as f:
        trained = [r for r in csv.DictReader(f) if r["capability"] in summary["walls_s"]]
    rows = [
        {
            **r,
            "seed": int(r["seed"]),
            "pph": float(r["pph"]),
            "episodes": int(r["episodes"]),
            "converged": r["converged"] == "True",
            "optimum": float(r["optimum"]),
            "at_optimum": r["at_optimum"] == "True",
        }
        for r in trained
    ]
    rows, caps = _with_reference(rows, list(summary["walls_s"]), reference)
    seeds = len({r["seed"] for r in rows})
    return outputs(rows, caps, summary["walls_s"], seeds, summary["commit"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--seeds", type=int, default=10, help="training seeds per set (the reference run's 10)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes of each run")
    ap.add_argument("--capabilities", nargs="+", default=["default"], help="'native': ATEN_CPU_CAPABILITY unset")
    ap.add_argument("--reference", type=Path, default=None, help="a store whose ppo-paper records are one more column")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    walls: dict[str, float] = {}
    caps = list(args.capabilities)
    for cap in caps:
        store = args.out / f"store-{cap}"
        walls[cap] = round(run_store(None if cap == "native" else cap, store, args.seeds, args.jobs), 1)
        rows += read_seeds(store, cap)
    if args.reference is not None:
        rows, caps = _with_reference(rows, caps, args.reference)
    for name, text in outputs(rows, caps, walls, args.seeds, _git_commit()).items():
        (args.out / name).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
