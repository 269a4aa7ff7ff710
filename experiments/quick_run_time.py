"""How long does ``mpcbench run --all --quick`` take on this machine, and where does the time go?

Runs the real command (``mpcbench run --all --quick --jobs N --no-progress``) into a scratch folder, times the
whole process by the wall clock (the sweep's own figure, from its last line, splits it into the sweep and the
report), then reads the store it wrote: every record's ``cpu_s`` (``time.process_time`` of its job), summed per
job kind and label.
Writes ``summary.md`` and ``timing.json`` to ``--out``; the scratch store is removed. Nothing is compared with a
target here: the figures are what the run took, on whatever else the machine was doing (say so when you commit
them).

    python experiments/quick_run_time.py --out experiments/results/quick-run-time [--cold]

The compiled cells (:mod:`mpcbench.cell_kernel`) are compiled by a process's first use and kept in numba's cache
beside the module; ``--cold`` deletes that cache first, so that the run compiles them as the first run of a fresh
installation does (each worker compiles them at once, in parallel). The summary says which it was.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.store import RecordStatus, iter_records


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="result folder (named by the question)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes, as `mpcbench run --jobs`")
    ap.add_argument("--cold", action="store_true", help="delete numba's cache of the compiled cells first")
    args = ap.parse_args(argv)
    if args.cold:
        import mpcbench.cell_kernel as kernel

        for f in (Path(kernel.__file__).parent / "__pycache__").glob("cell_kernel.*.nb[ic]"):
            f.unlink()
    with tempfile.TemporaryDirectory(prefix="quick-") as tmp:
        store = Path(tmp) / "quick"
        cmd = [sys.executable, "-m", "mpcbench.cli", "run", "--all", "--quick", "--jobs", str(args.jobs)]
        cmd += ["--out", str(store), "--no-progress"]
        env = {**os.environ, "MPLBACKEND": "Agg"}
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
        lines = (proc.stdout + proc.stderr).splitlines()
        if proc.returncode != 0:
            print("\n".join(lines[-40:]), file=sys.stderr)
            return 1
        sweep_s = next((float(s.split()[-2]) for s in lines if "record(s) made" in s), None)
        per: dict[tuple[str, str], list[float]] = defaultdict(list)
        for _path, st, rec in iter_records(store):
            if st is RecordStatus.OK and rec is not None:
                per[(rec["kind"], rec["controller"])].append(float(rec.get("cpu_s") or 0.0))
    timing = {
        "command": "mpcbench run --all --quick --jobs " + str(args.jobs),
        "compiled_cells": "compiled in this run (numba's cache deleted first)"
        if args.cold
        else "numba's cache as found",
        "wall_s": round(wall, 1),
        "sweep_wall_s": sweep_s,
        "report_wall_s": None if sweep_s is None else round(wall - sweep_s, 1),
        "jobs": {f"{k} {c}": {"records": len(v), "cpu_s": round(sum(v), 1)} for (k, c), v in sorted(per.items())},
    }
    write_json_atomic(args.out / "timing.json", timing)
    rows = sorted(timing["jobs"].items(), key=lambda kv: -kv[1]["cpu_s"])
    md = [
        "# How long does `mpcbench run --all --quick` take?",
        "",
        f"Command: `python experiments/quick_run_time.py --out {args.out.as_posix()} --jobs {args.jobs}"
        f"{' --cold' if args.cold else ''}`",
        "",
        f"- the compiled cells: {timing['compiled_cells']}",
        f"- whole command: **{timing['wall_s']} s** wall",
        f"- the jobs' CPU: {round(sum(v['cpu_s'] for v in timing['jobs'].values()), 1)} s in all (below)",
        f"- sweep: {sweep_s} s wall; report (tables and figures) after it: {timing['report_wall_s']} s wall",
        "",
        "| job kind | controller | records | CPU s (sum of the jobs' `cpu_s`) |",
        "|---|---|---|---|",
        *(f"| {k.split(' ', 1)[0]} | {k.split(' ', 1)[1]} | {v['records']} | {v['cpu_s']} |" for k, v in rows),
        "",
    ]
    write_atomic(args.out / "summary.md", "\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
