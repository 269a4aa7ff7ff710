"""How long do the README's two set-up commands take on this machine?

Runs each part of them as a new user would, in a fresh virtual environment in a scratch folder, and times it by
the wall clock:

1. ``python3 -m venv V && V/bin/pip install -e ".[dev,sb3,ray]"`` (the install both commands start with; pip's
   download cache is whatever this machine's is, so say whether it was warm);
2. ``V/bin/mpcbench run --all --quick`` into a scratch store (the first command's run; the README's writes
   ``results/quick/``);
3. ``V/bin/ruff check .`` and ``V/bin/python -m pytest -q -n auto`` (the second command's lint and tests), from
   the repository root; ``--test-workers`` sets ``-n``, and ``--tests-only VENV`` times these two alone with an
   existing venv and adds them to the outputs of an earlier run.

Writes ``timing.json`` (each step's command, wall seconds, exit status, last output line, commit and the load
average before and after it; the machine's CPUs) and ``summary.md`` to ``--out``. Nothing is compared with a target: the figures are
what the steps took, on whatever else the machine was doing (the load says how busy it was).

    python experiments/setup_time.py --out experiments/results/setup-time
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _git_commit() -> str:
    """The short hash of the checkout's HEAD, ``-dirty`` when its tracked files have changes."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True
    )
    return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def _public(line: str) -> str:
    """``line`` without this machine's paths: the checkout as ``.``, the scratch folder as ``TMP``, a local package
    index's ``file://`` address as ``file://…``."""
    line = line.replace(str(ROOT), ".").replace(tempfile.gettempdir(), "TMP")
    return re.sub(r"file://\S+", "file://…", line)


def _step(name: str, cmd: list[str], cwd: Path, env: dict[str, str]) -> dict[str, Any]:
    """Run ``cmd`` and time it; the step's record (with the load average before and after and the commit)."""
    print(f"{name}: {' '.join(cmd)}", flush=True)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    tail = [_public(ln) for ln in (proc.stdout + proc.stderr).strip().splitlines() if ln.strip()][-1:] or [""]
    print(f"  {wall:.1f} s, exit {proc.returncode}: {tail[0]}", flush=True)
    return {
        "step": name,
        "command": _public(" ".join(cmd)),
        "wall_s": round(wall, 1),
        "exit": proc.returncode,
        "last": tail[0],
        "load_before": round(load_before, 1),
        "load_after": round(os.getloadavg()[0], 1),
        "commit": _git_commit(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="result folder (named by the question)")
    ap.add_argument("--skip-tests", action="store_true", help="time the install and the quick run only")
    ap.add_argument(
        "--tests-only",
        type=Path,
        metavar="VENV",
        default=None,
        help="time the lint and the tests only, with this venv's ruff and python; the steps are added to --out's",
    )
    ap.add_argument("--test-workers", default="auto", help="pytest-xdist's -n (the README's: auto)")
    args = ap.parse_args(argv)
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env["MPLBACKEND"] = "Agg"
    steps = []
    with tempfile.TemporaryDirectory(prefix="setup-") as tmp:
        venv = Path(tmp) / "venv" if args.tests_only is None else args.tests_only.resolve()
        if args.tests_only is None:
            steps.append(_step("venv", [sys.executable, "-m", "venv", str(venv)], ROOT, env))
            pip = [str(venv / "bin" / "pip"), "install", "-q", "-e", ".[dev,sb3,ray]"]
            steps.append(_step("install", pip, ROOT, env))
            quick = [str(venv / "bin" / "mpcbench"), "run", "--all", "--quick", "--out", str(Path(tmp) / "quick")]
            steps.append(_step("quick run", [*quick, "--no-progress"], ROOT, env))
        if not args.skip_tests:
            steps.append(_step("lint", [str(venv / "bin" / "ruff"), "check", "."], ROOT, env))
            tests = [str(venv / "bin" / "python"), "-m", "pytest", "-q", "-n", args.test_workers]
            steps.append(_step("tests", [*tests, "-p", "no:cacheprovider"], ROOT, env))
    args.out.mkdir(parents=True, exist_ok=True)
    old = args.out / "timing.json"
    earlier = json.loads(old.read_text(encoding="utf-8"))["steps"] if args.tests_only and old.is_file() else []
    timing = {"cpus": os.cpu_count(), "steps": [*earlier, *steps]}
    (args.out / "timing.json").write_text(json.dumps(timing, indent=1) + "\n", encoding="utf-8")
    (args.out / "summary.md").write_text(summary_text(timing), encoding="utf-8")
    print((args.out / "summary.md").read_text(encoding="utf-8"))
    return 0


def summary_text(timing: dict[str, Any]) -> str:
    """``summary.md`` from ``timing.json``: one row per step (a function of the data, so a test can regenerate it)."""
    lines = [
        "# How long the README's set-up commands take",
        "",
        f"{timing['cpus']} CPUs. Load average: the 1-minute average before and after each step.",
        "",
        "| step | commit | wall (s) | load average | exit | last line of its output |",
        "|---|---|---|---|---|---|",
    ]
    for s in timing["steps"]:
        lines.append(
            f"| {s['step']} | `{s['commit']}` | {s['wall_s']:g} | {s['load_before']:g} to {s['load_after']:g} | "
            f"{s['exit']} | {s['last'].replace('|', '/')} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
