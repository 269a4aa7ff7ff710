"""How long does the full comparison take on two cores, and where does the time go?

    cd "$(mktemp -d)" && /usr/bin/time -v mpcbench run --all --jobs 2 --no-progress --out results \
        > run.log 2> time.log
    python experiments/full_run_time.py --store STORE --time-log time.log [--store STORE2 --time-log time2.log] \
        --out experiments/results/full-run-time

The run is ``mpcbench run --all --jobs 2`` from an empty store, from a clean commit, both tiers, the optimum rows
from the committed cache: the reference run. This script reads what such runs left: each store's manifest (its
commit, its record count, the sweep's ``wall_s``), its records (each record's wall and CPU seconds, summed per kind
of job and agent: a training batch's time is split evenly over its records) and the ``/usr/bin/time -v`` output of
the whole command (wall clock, user and system CPU, peak memory). With two stores it also compares every record's
result field by field: the same command twice should give the same records.

Writes ``OUT/runs.json`` (the figures, the time logs' among them) and ``OUT/README.md`` (the tables, from them).
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path
from typing import Any


def time_log(path: Path) -> dict[str, float]:
    """Wall clock, user and system seconds and peak memory (MiB) from a ``/usr/bin/time -v`` output."""
    text = path.read_text(encoding="utf-8")

    def field(name: str) -> str:
        m = re.search(rf"^\s*{re.escape(name)}: (.+)$", text, flags=re.M)
        if not m:
            raise ValueError(f"{path}: no '{name}' line: expected the output of /usr/bin/time -v")
        return m.group(1).strip()

    parts = [float(x) for x in field("Elapsed (wall clock) time (h:mm:ss or m:ss)").split(":")]
    wall = sum(p * 60**i for i, p in enumerate(reversed(parts)))
    return {
        "wall_s": round(wall, 1),
        "user_s": float(field("User time (seconds)")),
        "system_s": float(field("System time (seconds)")),
        "max_rss_mib": round(int(field("Maximum resident set size (kbytes)")) / 1024, 1),
    }


def store_figures(store: Path) -> dict[str, Any]:
    """The manifest's commit, records and sweep time, and the records' seconds per kind of job."""
    manifest = json.loads((store / "manifest.json").read_text(encoding="utf-8"))
    per: dict[str, dict[str, float]] = defaultdict(lambda: {"records": 0, "wall_s": 0.0, "cpu_s": 0.0})
    for path in sorted((store / "records").glob("*/*/*.json")):
        rec = json.loads(path.read_text(encoding="utf-8"))
        what = f"train {rec['controller']}" if rec["kind"] == "train" else rec["kind"]
        per[what]["records"] += 1
        per[what]["wall_s"] += rec.get("wall_s") or 0.0
        per[what]["cpu_s"] += rec.get("cpu_s") or 0.0
    return {
        "commit": manifest["versions"].get("git"),
        "cpu": manifest["versions"].get("cpu"),
        "torch_cpu_capability": manifest["versions"].get("torch_cpu_capability"),
        "status": manifest["status"],
        "records": manifest["outcome"]["planned"],
        "made": manifest["outcome"]["done"],
        "sweep_wall_s": round(manifest["outcome"]["wall_s"], 1),
        "per_job": {k: {**v, "wall_s": round(v["wall_s"], 1), "cpu_s": round(v["cpu_s"], 1)} for k, v in per.items()},
    }


_PATHS = {"checkpoint"}  # a path the training wrote, relative to where it ran; every ``*_s`` field is a time


def _results(store: Path) -> dict[str, Any]:
    """Every record's result without its times (what the run computed, not how long it took)."""

    def strip(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in _PATHS and not k.endswith("_s")}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x

    out = {}
    for path in sorted((store / "records").glob("*/*/*.json")):
        rec = json.loads(path.read_text(encoding="utf-8"))
        out[str(path.relative_to(store))] = strip(rec["result"])
    return out


def readme_text(data: dict[str, Any]) -> str:
    """``README.md`` from ``runs.json``'s content (a function of the data alone, so that a test can regenerate it)."""
    runs, same = data["runs"], data["same_results"]
    lines = [
        "# How long does the full comparison take on two cores?",
        "",
        "Made by `python experiments/full_run_time.py` from the stores and `/usr/bin/time -v` logs of"
        " `mpcbench run --all --jobs 2` from an empty store (the script's docstring gives the commands); the figures"
        " are in `runs.json`.",
        "",
        "| run | commit | records | whole command, wall | sweep, wall | CPU (user + system) of the main process |"
        " peak memory of the main process |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        p = r["process"]
        lines.append(
            f"| {r['run']} | {r['commit']} | {r['records']} ({r['status']}) | {p['wall_s'] / 60:.1f} min |"
            f" {r['sweep_wall_s'] / 60:.1f} min | {p['user_s'] + p['system_s']:.0f} s | {p['max_rss_mib']:.0f} MiB |"
        )
    lines += [
        "",
        f"Machine: {runs[0]['cpu']}, torch's CPU capability {runs[0]['torch_cpu_capability']}, 2 workers. The"
        " workers' CPU is not in the main process's figures; the records hold it, summed here per kind of job"
        " (a training batch's time split evenly over its seeds' records):",
        "",
        "| job | records | wall s (sum over records) | CPU s (sum) | share of the wall sum |",
        "|---|---|---|---|---|",
    ]
    per = runs[0]["per_job"]
    total = sum(v["wall_s"] for v in per.values())
    for k, v in sorted(per.items(), key=lambda kv: -kv[1]["wall_s"]):
        lines.append(
            f"| {k} | {v['records']} | {v['wall_s']:.0f} | {v['cpu_s']:.0f} | {100 * v['wall_s'] / total:.1f}% |"
        )
    lines += ["", f"The wall sum over all records is {total:.0f} s, {total / 2 / 60:.1f} min on two workers."]
    if same is not None:
        lines += [
            "",
            f"The two runs against each other: {same['records']} records in both;"
            f" {len(same['differ'])} differ in any result field other than times and paths"
            + (": " + ", ".join(same["differ"][:10]) if same["differ"] else "")
            + ".",
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", type=Path, action="append", required=True, help="a run's store (repeatable)")
    ap.add_argument("--time-log", type=Path, action="append", required=True, help="its /usr/bin/time -v output")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    args = ap.parse_args(argv)
    if len(args.store) != len(args.time_log):
        ap.error("one --time-log per --store")
    args.out.mkdir(parents=True, exist_ok=True)
    runs = []
    for i, (store, log) in enumerate(zip(args.store, args.time_log, strict=True), 1):
        runs.append({"run": i, "process": time_log(log), **store_figures(store)})
    same = None
    if len(args.store) == 2:
        a, b = _results(args.store[0]), _results(args.store[1])
        differ = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
        same = {"records": len(a.keys() & b.keys()), "differ": differ}
    data = {"runs": runs, "same_results": same}
    (args.out / "runs.json").write_text(json.dumps(data, indent=2) + "\n")
    text = readme_text(data)
    (args.out / "README.md").write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
