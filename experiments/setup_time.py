"""How long do the README's two set-up commands take on this machine?

Runs each part of them as a new user would, in a fresh virtual environment in a scratch folder, and times it by
the wall clock:

1. ``python3 -m venv V && V/bin/pip install -e ".[dev,sb3,ray]"`` (the install both commands start with; pip's
   download cache is whatever this machine's is, so say whether it was warm);
2. ``V/bin/mpcbench run --all --quick`` into a scratch store (the first command's run; the README's writes
   ``results/quick/``);
3. ``V/bin/ruff check .`` and ``V/bin/python -m pytest -q -n auto`` (the second command's lint and tests), from
   the repository root.

Writes ``timing.json`` (each step's command, wall seconds, exit status and last output line, the machine's CPUs
and load before and after) and ``summary.md`` to ``--out``. Nothing is compared with a target: the figures are
what the steps took, on whatever else the machine was doing (the load says how busy it was).

    python experiments/setup_time.py --out experiments/results/setup-time
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _step(name: str, cmd: list[str], cwd: Path, env: dict[str, str]) -> dict[str, Any]:
    print(f"{name}: {' '.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    tail = [ln for ln in (proc.stdout + proc.stderr).strip().splitlines() if ln.strip()][-1:] or [""]
    print(f"  {wall:.1f} s, exit {proc.returncode}: {tail[0]}", flush=True)
    return {"step": name, "command": " ".join(cmd), "wall_s": round(wall, 1), "exit": proc.returncode, "last": tail[0]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="result folder (named by the question)")
    ap.add_argument("--skip-tests", action="store_true", help="time the install and the quick run only")
    args = ap.parse_args(argv)
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env["MPLBACKEND"] = "Agg"
    load_before = os.getloadavg()
    steps = []
    with tempfile.TemporaryDirectory(prefix="setup-") as tmp:
        venv = Path(tmp) / "venv"
        steps.append(_step("venv", [sys.executable, "-m", "venv", str(venv)], ROOT, env))
        pip = [str(venv / "bin" / "pip"), "install", "-q", "-e", ".[dev,sb3,ray]"]
        steps.append(_step("install", pip, ROOT, env))
        quick = [str(venv / "bin" / "mpcbench"), "run", "--all", "--quick", "--out", str(Path(tmp) / "quick")]
        steps.append(_step("quick run", [*quick, "--no-progress"], ROOT, env))
        if not args.skip_tests:
            steps.append(_step("lint", [str(venv / "bin" / "ruff"), "check", "."], ROOT, env))
            tests = [str(venv / "bin" / "python"), "-m", "pytest", "-q", "-n", "auto", "-p", "no:cacheprovider"]
            steps.append(_step("tests", tests, ROOT, env))
    timing = {
        "cpus": os.cpu_count(),
        "load_before": [round(x, 1) for x in load_before],
        "load_after": [round(x, 1) for x in os.getloadavg()],
        "steps": steps,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "timing.json").write_text(json.dumps(timing, indent=1) + "\n", encoding="utf-8")
    (args.out / "summary.md").write_text(summary_text(timing), encoding="utf-8")
    print((args.out / "summary.md").read_text(encoding="utf-8"))
    return 0


def summary_text(timing: dict[str, Any]) -> str:
    """``summary.md`` from ``timing.json``: one row per step."""
    lines = [
        "# How long the README's set-up commands take",
        "",
        f"{timing['cpus']} CPUs; load average {timing['load_before'][0]:g} before, {timing['load_after'][0]:g} after.",
        "",
        "| step | wall (s) | exit | last line of its output |",
        "|---|---|---|---|",
    ]
    for s in timing["steps"]:
        lines.append(f"| {s['step']} | {s['wall_s']:g} | {s['exit']} | {s['last'].replace('|', '/')} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
