"""`ppo-paper` measured two ways: greedy from the empty cell (docs/spec.md section 4) and as the paper measures it.

The paper's learned column (Table 4: 72, 70, 36, 36, 72) comes with learning curves of the *training*
trajectories (Fig. 5): the continuing environments, sampling from the policy, long after the empty cell.
The suite scores every controller greedily from the empty cell instead. This experiment trains `ppo-paper`
with today's defaults (Table 3, stopped by the convergence criterion's mean reading, at most 1000 episodes =
400,000 actions) and reports, per run:

* ``greedy_pph``: the suite's score, greedy from the empty cell after training;
* ``train_pph_last``: the throughput of the training trajectories over the last 10 episodes (all
  environments), ``3600 * products / simulated seconds`` from the learning-curve CSVs (column ``sim_s``);
* ``train_pph_best``: the best such 10-episode window during training.

Written to ``--out``: ``runs.csv`` (one row per run; runs already there are skipped, so it resumes) and
``summary.md``.

    python experiments/ppo_paper_measure.py --seeds 0-4 --jobs 2 --out experiments/results/NAME

The archived ``experiments/archive/paper-sets-ppo-paper-training-throughput/`` ran all 1000 episodes (before the
mean reading stopped runs), so this script does not reproduce it; the reference run's training trajectories are
read from its committed curves instead (``experiments/ppo_paper_greedy_failures.py``).
"""

from __future__ import annotations

import argparse
import csv
import os
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import pandas as pd

PAPER = {"paper-set-1": 72, "paper-set-2": 70, "paper-set-3": 36, "paper-set-4": 36, "paper-set-5": 72}
FIELDS = ("scenario", "seed", "greedy_pph", "train_pph_last", "train_pph_best", "actions", "cpu_s")
WINDOW = 10  # episodes per throughput window


def training_throughput(out: Path, window: int = WINDOW) -> tuple[float, float]:
    """(last window, best window) throughput of the training trajectories, from ``curve_env*.csv``."""
    frames = [pd.read_csv(p) for p in sorted(out.glob("curve_env*.csv"))]
    df = pd.concat(frames).groupby("episode")[["products", "sim_s"]].sum().sort_index()
    rolled = df.rolling(window).sum().dropna()
    pph = 3600 * rolled["products"] / rolled["sim_s"].clip(lower=1)
    return float(pph.iloc[-1]), float(pph.max())


def run_one(scenario: str, seed: int) -> dict[str, Any]:
    import time

    import torch

    from mpcbench.agents import train

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as d:
        c0 = time.process_time()
        res = train("ppo-paper", scenario, seed, out=d, progress=False)
        cpu = time.process_time() - c0
        last, best = training_throughput(Path(d))
    return {
        "scenario": scenario,
        "seed": seed,
        "greedy_pph": round(float(res.pph), 2),
        "train_pph_last": round(last, 2),
        "train_pph_best": round(best, 2),
        "actions": res.actions,
        "cpu_s": round(cpu, 1),
    }


def summarize(rows: list[dict[str, Any]], path: Path) -> None:
    df = pd.DataFrame(rows)
    lines = [
        "| scenario | paper | seeds | greedy from the empty cell (per seed) | training throughput, last 10 episodes "
        "(per seed) | best 10-episode training throughput (mean) |",
        "|---|---|---|---|---|---|",
    ]
    for s, g in df.sort_values(["scenario", "seed"]).groupby("scenario"):
        lines.append(
            f"| {s} | {PAPER.get(s, '')} | {len(g)} | {' '.join(f'{v:g}' for v in g.greedy_pph)} | "
            f"{' '.join(f'{v:.1f}' for v in g.train_pph_last)} | {g.train_pph_best.mean():.1f} |"
        )
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default=",".join(PAPER))
    ap.add_argument("--seeds", default="0-4", help="a range A-B or a comma list")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", required=True, help="result folder, named by the question it answers")
    args = ap.parse_args()
    a, _, b = args.seeds.partition("-")
    seeds = list(range(int(a), int(b) + 1)) if b else [int(x) for x in args.seeds.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = out / "runs.csv"
    rows: list[dict[str, Any]] = []
    if runs.exists():
        rows = [{k: (v if k == "scenario" else float(v)) for k, v in r.items()} for r in csv.DictReader(runs.open())]
    done = {(r["scenario"], int(r["seed"])) for r in rows}
    todo = [(s, n) for s in args.scenarios.split(",") for n in seeds if (s, n) not in done]
    new = not runs.exists()
    with runs.open("a", newline="") as f, ProcessPoolExecutor(max(1, args.jobs)) as pool:
        w = csv.DictWriter(f, FIELDS)
        if new:
            w.writeheader()
        futs = [pool.submit(run_one, s, n) for s, n in todo]
        for fut in as_completed(futs):
            r = fut.result()
            w.writerow(r)
            f.flush()
            os.fsync(f.fileno())
            rows.append(r)
            print(r, flush=True)
    summarize(rows, out / "summary.md")
    print((out / "summary.md").read_text())


if __name__ == "__main__":
    main()
