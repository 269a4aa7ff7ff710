"""How long does ``mpcbench solve CELL --json`` take with its deterministic default budget, and what does it give?

For each cell: the whole command, run as a child process (``python -m mpcbench.cli solve CELL --json`` plus the
given solve flags, ``--no-cache`` by default), its CPU time (user + system of that child, from
``os.wait4``) and wall time, and the reference it reports. Unseen family cells are drawn with
``mpcbench generate FAMILY --seed SEED`` into ``OUT/scenarios/``. Writes ``OUT/cells.json`` (every field
per cell, rewritten after each cell) and ``OUT/summary.md`` (the table).

    python experiments/solve_cost.py --out DIR [--cells PATH ...] [--generate FAMILY:SEED ...] [--jobs N]
        [--solve-args ...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.progress import Progress

FAMILY_CELLS = tuple(
    f"scenarios/families/{f}-seed0.toml"
    for f in ("line-6", "jobshop-6", "line-12", "jobshop-12", "line-20", "jobshop-20")
)
UNSEEN = ("line-12:1001", "jobshop-20:1001")


@dataclass(frozen=True)
class SolveCost:
    """One cell: what the command reported and what it cost."""

    cell: str
    stations: int
    agvs: int
    exit_code: int
    cpu_s: float
    wall_s: float
    pph: float | None  # certified cyclic
    windowed_pph: float | None
    best_known_pph: float | None
    reference: str | None
    upper_bound_pph: float | None
    window_bound_pph: float | None
    gap: float | None
    best_rule: str | None
    best_rule_pph: float | None
    windowed_source: str
    settings: dict


def _solve(path: str, extra: list[str], tmp: Path) -> SolveCost:
    """Run the command on one cell; its own CPU time from ``os.wait4`` (cells may run side by side)."""
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "mpcbench.cli", "solve", path, "--json", *extra]
    out_file = tmp / f"{Path(path).stem}.stdout"
    with open(out_file, "w") as out, open(out_file.with_suffix(".stderr"), "w") as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True)
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    code = os.waitstatus_to_exitcode(status)
    cpu = usage.ru_utime + usage.ru_stime
    if code not in (0, 1):
        raise RuntimeError(f"{' '.join(cmd)} failed ({code}): {out_file.with_suffix('.stderr').read_text()[-2000:]}")
    d = json.loads(out_file.read_text())
    from mpcbench.scenario import resolve_scenario

    sc = resolve_scenario(path)
    rules = d["rules"]["pph"]
    best = d["rules"]["best"]
    return SolveCost(
        cell=sc.name,
        stations=sc.n_machines,
        agvs=sc.n_agv,
        exit_code=code,
        cpu_s=round(cpu, 1),
        wall_s=round(wall, 1),
        pph=d["cyclic"]["pph"],
        windowed_pph=d["windowed"]["pph"],
        best_known_pph=d["pph"],
        reference=d["kind"],
        upper_bound_pph=d["bounds"]["long_run"],
        window_bound_pph=d["bounds"]["window"],
        gap=d["gap"],
        best_rule=best,
        best_rule_pph=rules.get(best) if best else None,
        windowed_source=d["windowed"]["source"],
        settings=d["settings"],
    )


def _f(v: float | None, nd: int = 2) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def _summary(rows: list[SolveCost], extra: list[str]) -> str:
    head = (
        "| cell | stations / AGVs | certified cyclic | windowed | best known | kind | upper bound | window bound "
        "| gap | best rule | CPU s | wall s |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    body = "".join(
        f"| {r.cell} | {r.stations} / {r.agvs} | {_f(r.pph)} | {_f(r.windowed_pph, 1)} | {_f(r.best_known_pph)} "
        f"| {r.reference} | {_f(r.upper_bound_pph)} | {_f(r.window_bound_pph, 1)} "
        f"| {'-' if r.gap is None else f'{100 * r.gap:.1f}%'} | {r.best_rule} {_f(r.best_rule_pph, 1)} "
        f"| {r.cpu_s:.0f} | {r.wall_s:.0f} |\n"
        for r in rows
    )
    settings = rows[0].settings if rows else {}
    return (
        f"# `mpcbench solve CELL --json {' '.join(extra)}`: cost and reference\n\n"
        f"Settings (the solver's defaults unless given): `{json.dumps(settings, sort_keys=True)}`.\n\n"
        "CPU s: user + system time of the command (a child process, `os.wait4`); wall s: the whole command, "
        "which depends on the machine's speed and on what else ran (the folder's README says).\n\n" + head + body
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--cells", nargs="*", default=list(FAMILY_CELLS), help="scenario files or bundled names")
    ap.add_argument("--generate", nargs="*", default=list(UNSEEN), help="unseen cells as FAMILY:SEED")
    ap.add_argument("--jobs", type=int, default=1, help="cells solved side by side (default 1)")
    ap.add_argument(
        "--solve-args", nargs=argparse.REMAINDER, default=["--no-cache"], help="flags for mpcbench solve (last)"
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    paths = list(args.cells)
    for spec in args.generate:
        family, seed = spec.split(":")
        p = out / "scenarios" / f"{family}-seed{seed}.toml"
        subprocess.run(
            [sys.executable, "-m", "mpcbench.cli", "generate", family, "--seed", seed, "--out", str(p)], check=True
        )
        paths.append(str(p))
    done_file = out / "cells.json"
    rows = [SolveCost(**r) for r in json.loads(done_file.read_text())] if done_file.is_file() else []
    seen = {r.cell for r in rows}
    todo = [p for p in paths if (Path(p).stem if p.endswith(".toml") else p) not in seen]
    with Progress(len(todo), "solve cost", "cells") as bar, tempfile.TemporaryDirectory() as tmp:
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            futures = [pool.submit(_solve, p, args.solve_args, Path(tmp)) for p in todo]
            for fut in futures:
                row = fut.result()
                rows.append(row)
                write_json_atomic(done_file, [asdict(r) for r in rows])
                bar.stage(row.cell, advance=1)
        bar.finish()
    write_atomic(out / "summary.md", _summary(rows, args.solve_args))
    print((out / "summary.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
