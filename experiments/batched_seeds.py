"""Ten seeds at once: ``ppo`` on ``paper-set-2`` trained as one batch against the same ten seeds one after another,
both pinned to one core; and what a decision of the env costs.

    python experiments/batched_seeds.py --episodes 40 --repeats 2 --out experiments/results/batched-seeds

* **Training.** Each repeat runs the batch, ``mpcbench train --agent ppo --scenario paper-set-2 --seeds 0-9``
  (one process: stacked networks, one vector env, ``mpcbench.agents.harness``), and the ten single-seed commands
  ``mpcbench train ... --seed N`` one after another, each under ``taskset -c CORE`` (one core, when ``taskset``
  exists), the batch first in odd repeats and last in even ones so that a change in the machine's load hits
  both. It records each command's wall time and CPU time (``getrusage`` of the children), each seed's training
  CPU time and greedy PPH as the command printed them (``--json``), and whether every seed's checkpoint holds
  the same weights in the batch as alone (it should: a seed computes in a batch what it computes alone).
  ``--episodes`` is the budget per seed (the default ``ppo`` budget is 200 updates = 400,000 actions; the
  evaluation cadence stays every 20,000 actions).
* **Decisions per CPU second.** A recorded trajectory of random valid actions on paper-set-2 replayed on the
  plain env of ``benchmarks/plain_cell_env.py`` (the yardstick), on :class:`mpcbench.env.ModularProductionEnv`
  (the paper's observation, and ``ppo``'s with the timing and route blocks), on its ``step_raw`` (no info dict),
  and on :class:`mpcbench.vector.ModularProductionVectorEnv` of 80 sub-envs (ten seeds' eight envs) with ``ppo``'s
  observation, stepping env objects and stepping the compiled cells (:mod:`mpcbench.cell_kernel`, what the
  trainers step on a deterministic cell; compiled before the clock starts): decisions / process CPU seconds, the
  best of ``--env-repeats`` runs.

Writes ``OUT/runs.json`` (every measurement), ``OUT/summary.json`` and ``OUT/README.md`` (the tables, from the
data). The numbers depend on the machine and its load: the README says which CPU and which load average.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = "paper-set-2"
SEEDS = list(range(10))


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _train(args: list[str], core: int | None) -> tuple[float, float, list[dict[str, Any]]]:
    """Run one ``mpcbench train`` command; (wall s, CPU s, the JSON lines it printed)."""
    cmd = [sys.executable, "-m", "mpcbench.cli", "train", *args, "--quiet", "--json"]
    if core is not None:
        cmd = ["taskset", "-c", str(core), *cmd]
    c0, t0 = _children_cpu(), time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    return wall, cpu, [json.loads(line) for line in proc.stdout.strip().splitlines()]


def _same_weights(a: Path, b: Path) -> bool:
    import torch

    from mpcbench.agents.checkpoint import load_checkpoint

    sa, sb = load_checkpoint(a).state_dict, load_checkpoint(b).state_dict
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def training(episodes: int, repeats: int, core: int | None, scratch: Path) -> list[dict[str, Any]]:
    base = ["--agent", "ppo", "--scenario", SCENARIO, "--episodes", str(episodes)]
    rows = []
    for rep in range(repeats):
        order = ["batch", "sequential"] if rep % 2 == 0 else ["sequential", "batch"]
        row: dict[str, Any] = {"repeat": rep, "order": order, "load_before": os.getloadavg()[0]}
        for what in order:
            out = scratch / f"rep{rep}-{what}"
            if what == "batch":
                wall, cpu, lines = _train([*base, "--seeds", f"0-{SEEDS[-1]}", "--out", str(out)], core)
            else:
                wall = cpu = 0.0
                lines = []
                for s in SEEDS:
                    w, c, one = _train([*base, "--seed", str(s), "--out", str(out / f"seed-{s}")], core)
                    wall, cpu, lines = wall + w, cpu + c, lines + one
            row[what] = {
                "wall_s": round(wall, 2),
                "cpu_s": round(cpu, 2),
                "pph": {d["seed"]: d["pph"] for d in lines},
                "train_cpu_s": {d["seed"]: round(d["cpu_s"], 2) for d in lines},
            }
            print(f"repeat {rep} {what}: {wall:.1f} s wall, {cpu:.1f} s CPU", flush=True)
        row["load_after"] = os.getloadavg()[0]
        row["ratio_wall"] = round(row["batch"]["wall_s"] / row["sequential"]["wall_s"], 4)
        row["ratio_cpu"] = round(row["batch"]["cpu_s"] / row["sequential"]["cpu_s"], 4)
        b, q = scratch / f"rep{rep}-batch", scratch / f"rep{rep}-sequential"
        row["same_weights"] = all(
            _same_weights(b / f"seed-{s}" / "checkpoint.pt", q / f"seed-{s}" / "checkpoint.pt") for s in SEEDS
        )
        row["same_pph"] = row["batch"]["pph"] == row["sequential"]["pph"]
        rows.append(row)
    return rows


def decisions(env_repeats: int) -> dict[str, float]:
    """Decisions per CPU second of each env on one recorded trajectory (the best of ``env_repeats``)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import numpy as np
    from plain_cell_env import PlainCellEnv
    from trajectories import record

    from mpcbench.env import ModularProductionEnv
    from mpcbench.vector import ModularProductionVectorEnv

    acts = [a for a in record(SCENARIO, 20_000) if a >= 0]  # paper-set-2 does not deadlock: no resets
    ppo_obs = {"extra_features": True, "route_features": True}

    def single(make: Any, raw: bool = False) -> float:
        env = make()
        env.reset(seed=0)
        step = env.step_raw if raw else env.step
        c = time.process_time()
        for a in acts:
            step(a)
        return len(acts) / (time.process_time() - c)

    def vector(n: int, compiled: bool) -> float:
        envs = ModularProductionVectorEnv(SCENARIO, n, copy=False, compiled=compiled, **ppo_obs)
        batch = np.repeat(np.asarray(acts)[:, None], n, axis=1)
        envs.reset(seed=[0] * n)
        envs.step(batch[0])  # the compiled cells are compiled (or loaded from numba's cache) by their first calls
        envs.reset(seed=[0] * n)
        c = time.process_time()
        for a in batch:
            envs.step(a)
        return len(acts) * n / (time.process_time() - c)

    kinds = {
        "plain env (benchmarks/plain_cell_env.py)": lambda: single(PlainCellEnv),
        "env, paper observation": lambda: single(lambda: ModularProductionEnv(SCENARIO)),
        "env, ppo observation": lambda: single(lambda: ModularProductionEnv(SCENARIO, **ppo_obs)),
        "env.step_raw, ppo observation": lambda: single(lambda: ModularProductionEnv(SCENARIO, **ppo_obs), raw=True),
        "vector env of 80, ppo observation, env objects": lambda: vector(80, False),
        "vector env of 80, ppo observation, compiled cells (what the trainers step)": lambda: vector(80, True),
    }
    return {k: round(max(f() for _ in range(env_repeats))) for k, f in kinds.items()}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_commit() -> str:
    """The short hash of the checkout's HEAD, ``-dirty`` when its working tree has changes."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False)
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True)
    return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def readme(summary: dict[str, Any], rows: list[dict[str, Any]], speeds: dict[str, float]) -> str:
    s = summary
    lines = [
        "# Ten seeds of ppo on paper-set-2: one batch against one after another",
        "",
        f"Made by the code of `{s['commit']}` with "
        f"`python experiments/batched_seeds.py --episodes {s['episodes']} --repeats {s['repeats']}` "
        f"({s['episodes']} updates = {s['actions_per_seed']:,} actions per seed; the full budget is 200 updates = "
        f"400,000 actions), each command pinned to core {s['core']} (`taskset -c {s['core']}`), on "
        f"{s['cpu']} (torch {s['torch']}, kernels {s['capability']}), load average {s['load_min']:.1f} to "
        f"{s['load_max']:.1f} while it ran; bytecode {'cached' if s['bytecode_cached'] else 'not cached'} "
        "(each process starts as an installed one does).",
        "",
        "| repeat | batch wall s | sequential wall s | wall ratio | batch CPU s | sequential CPU s | CPU ratio | "
        "same weights | same PPH |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['repeat']} | {r['batch']['wall_s']} | {r['sequential']['wall_s']} | {r['ratio_wall']} | "
            f"{r['batch']['cpu_s']} | {r['sequential']['cpu_s']} | {r['ratio_cpu']} | {r['same_weights']} | "
            f"{r['same_pph']} |"
        )
    lines += [
        "",
        f"Median wall ratio {s['median_ratio_wall']} (target <= 0.25), median CPU ratio {s['median_ratio_cpu']}. "
        f"Greedy PPH of the ten seeds: {s['pph']}.",
        "",
        "Decisions per CPU second on paper-set-2 (a recorded trajectory of random valid actions, best of "
        f"{s['env_repeats']}):",
        "",
        "| env | decisions / CPU s |",
        "|---|---|",
        *(f"| {k} | {v:,} |" for k, v in speeds.items()),
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200, help="updates per seed (default 200: the full budget)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--env-repeats", type=int, default=3)
    ap.add_argument("--core", type=int, default=0, help="the CPU core every command is pinned to")
    ap.add_argument("--out", default="experiments/results/batched-seeds")
    args = ap.parse_args()
    import torch

    core = args.core if shutil.which("taskset") else None
    with tempfile.TemporaryDirectory(prefix="mpcbench-batched-") as tmp:
        rows = training(args.episodes, args.repeats, core, Path(tmp))
    speeds = decisions(args.env_repeats)
    loads = [r["load_before"] for r in rows] + [r["load_after"] for r in rows]
    summary = {
        "episodes": args.episodes,
        "actions_per_seed": args.episodes * 8 * 250,
        "repeats": args.repeats,
        "env_repeats": args.env_repeats,
        "core": core,
        "cpu": _cpu_model(),
        "torch": torch.__version__,
        "capability": torch.backends.cpu.get_cpu_capability(),
        "load_min": min(loads),
        "load_max": max(loads),
        "median_ratio_wall": round(statistics.median(r["ratio_wall"] for r in rows), 4),
        "median_ratio_cpu": round(statistics.median(r["ratio_cpu"] for r in rows), 4),
        "pph": sorted(rows[0]["batch"]["pph"].values()),
        "commit": _git_commit(),
        "decisions_per_cpu_s": speeds,
        # a process that compiles its modules (no bytecode cache) starts seconds later: the sequential runs pay it ten times
        "bytecode_cached": not os.environ.get("PYTHONDONTWRITEBYTECODE") or bool(os.environ.get("PYTHONPYCACHEPREFIX")),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "runs.json").write_text(json.dumps(rows, indent=1) + "\n")
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "README.md").write_text(readme(summary, rows, speeds))
    print(readme(summary, rows, speeds))


if __name__ == "__main__":
    main()
