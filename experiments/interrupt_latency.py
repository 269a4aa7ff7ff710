"""How soon does a command answer Ctrl-C, and does it say exactly what it kept?

For each command below, starts the real command in a process group of its own, waits until it is in the middle
of its work, sends SIGINT to the whole group (what a terminal's Ctrl-C does) and times the wall clock from the
signal to the command's exit. The target: within 2 s, every time.

* ``run --jobs 2``: fifo's records are stored and two jobs of a user's agent that sleeps 600 s per action are in
  flight; the run must not wait for them, and its count must be the records on disk;
* ``run --jobs 1``: the same, the slow job running in the main process;
* ``solve --jobs 2``: the windowed search is running in its second process (a generated 6-station job shop);
* ``train``: ``ppo-paper`` after its first checkpoint;
* ``report --jobs 2``: the figures of the committed store being drawn by two worker processes.

Writes ``summary.md`` and ``timing.json`` to ``--out``; the scratch folders are removed. The figures are what the
runs took on whatever else the machine was doing (say so when you commit them).

    python experiments/interrupt_latency.py --out experiments/results/interrupt-latency
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.families import generate

SLOW_AGENT = """import time


class Slow:
    def reset(self, seed):
        pass

    def act(self, observation, info):
        time.sleep(600)
        return 0


def make():
    return Slow()
"""


def _start(argv: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "mpcbench.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        start_new_session=True,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )


def _interrupt(proc: subprocess.Popen) -> tuple[float, int, str]:
    """SIGINT to the group; (seconds to exit, exit status, stderr)."""
    t = time.perf_counter()
    os.killpg(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
    return time.perf_counter() - t, proc.returncode, err


def trial_run(tmp: Path, jobs: int) -> dict:
    (tmp / "slowagent.py").write_text(SLOW_AGENT)
    out = tmp / f"store-{jobs}"
    argv = ["run", "paper-set-1", "--controllers", "fifo,slowagent:make", "--seeds", "3", "--optimum", "none"]
    proc = _start([*argv, "--jobs", str(jobs), "--no-progress", "--no-report", "--out", str(out)], tmp)
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("[3/6]"):
            break
    time.sleep(0.5)
    seconds, status, err = _interrupt(proc)
    on_disk = len(list((out / "records").rglob("seed-*.json")))
    m = re.search(r"interrupted; (\d+) of \d+ records are stored", err)
    said = int(m.group(1)) if m else None
    return {"seconds": seconds, "status": status, "said": said, "on_disk": on_disk, "exact": said == on_disk}


def trial_solve(tmp: Path) -> dict:
    cell = tmp / "js6-4242.toml"
    cell.write_text(generate("jobshop-6", 4242))
    proc = _start(["solve", str(cell), "--jobs", "2", "--no-cache"], tmp)
    assert proc.stderr is not None
    for line in proc.stderr:
        if "started in a second process" in line:
            break
    time.sleep(2.5)
    seconds, status, err = _interrupt(proc)
    return {"seconds": seconds, "status": status, "quiet": "Traceback" not in err and "Process " not in err}


def trial_train(tmp: Path) -> dict:
    out = tmp / "run"
    argv = ["train", "--agent", "ppo-paper", "--scenario", "paper-set-1", "--out", str(out), "--eval-every", "0"]
    proc = _start([*argv, "--episodes", "1000", "--set", "checkpoint_every=1"], tmp)
    while not (out / "checkpoint.pt").exists() and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(0.5)
    seconds, status, err = _interrupt(proc)
    return {"seconds": seconds, "status": status, "resume": "--resume" in err}


def trial_report(tmp: Path) -> dict:
    repo = Path(__file__).resolve().parent.parent
    store = tmp / "report-store"
    shutil.copytree(repo / "results" / "records", store / "records")
    shutil.copy(repo / "results" / "manifest.json", store / "manifest.json")
    proc = _start(["report", "--out", str(store), "--jobs", "2"], tmp)
    assert proc.stderr is not None
    for line in proc.stderr:
        if "drawing the figures: 0/" in line:
            break
    time.sleep(3.0)
    seconds, status, err = _interrupt(proc)
    untouched = sorted(p.name for p in store.iterdir()) == ["manifest.json", "records"]
    return {"seconds": seconds, "status": status, "quiet": "Traceback" not in err and "Process " not in err,
            "untouched": untouched}  # fmt: skip


def summary_text(trials: dict[str, list[dict]]) -> str:
    """``summary.md`` from the trials (``timing.json``'s content): a function of the data alone, so that a test can
    regenerate it."""
    repeats = len(next(iter(trials.values())))
    lines = [
        "# How soon a command answers Ctrl-C",
        "",
        f"SIGINT to the command's process group, {repeats} trials each; seconds from the signal to the exit.",
        "",
        "| command | median s | max s | exit statuses | what it said |",
        "|---|---|---|---|---|",
    ]
    order = [
        "run --jobs 2",
        "run --jobs 1",
        "solve --jobs 2",
        "train",
        "report --jobs 2",
    ]  # timing.json's keys are sorted
    for name in sorted(trials, key=lambda n: order.index(n) if n in order else len(order)):
        ts = trials[name]
        secs = [t["seconds"] for t in ts]
        if name.startswith("run"):
            said = "count = records on disk" if all(t["exact"] for t in ts) else "COUNT WRONG"
        elif name.startswith("solve"):
            said = "no stray traceback" if all(t["quiet"] for t in ts) else "A STRAY TRACEBACK"
        elif name.startswith("report"):
            ok = all(t["quiet"] and t["untouched"] for t in ts)
            said = "no stray traceback, nothing written" if ok else "A TRACEBACK OR A FILE WRITTEN"
        else:
            said = "the --resume command" if all(t["resume"] for t in ts) else "NO --resume"
        statuses = ", ".join(sorted({str(t["status"]) for t in ts}))
        lines.append(f"| `{name}` | {statistics.median(secs):.2f} | {max(secs):.2f} | {statuses} | {said} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="result folder (named by the question)")
    ap.add_argument("--repeats", type=int, default=3, help="trials per command")
    args = ap.parse_args(argv)
    trials: dict[str, list[dict]] = {
        "run --jobs 2": [],
        "run --jobs 1": [],
        "solve --jobs 2": [],
        "train": [],
        "report --jobs 2": [],
    }
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory(prefix="interrupt-") as t:
            tmp = Path(t)
            trials["run --jobs 2"].append(trial_run(tmp, 2))
            trials["run --jobs 1"].append(trial_run(tmp, 1))
            trials["solve --jobs 2"].append(trial_solve(tmp))
            trials["train"].append(trial_train(tmp))
            trials["report --jobs 2"].append(trial_report(tmp))
    text = summary_text(trials)
    write_atomic(args.out / "summary.md", text)
    write_json_atomic(args.out / "timing.json", trials)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
