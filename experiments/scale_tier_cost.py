"""What does the scale tier of ``mpcbench run --all`` cost in CPU time, and should ``ppo-paper`` train on it?

Runs real jobs of the sweep's own plan (:func:`mpcbench.sweep.plan_jobs` with the default
:class:`~mpcbench.sweep.SweepConfig`, the scale tier's cells and the default controllers) into a scratch store
and reads each record's ``cpu_s`` (``time.process_time`` of the job):

* every rule's evaluation on every scale cell (seed 0; the sweep runs 10 seeds of each);
* one ``ppo`` training job per cell size (the line cell of 6, 12 and 20 stations, seed 0), with the config the
  plan gives it (``LARGE_CELL`` from 12 stations), or cut to ``--ppo-episodes`` updates with its training CPU
  scaled to the plan's updates (the rest of the job added as measured); the job cost of a job shop of the same size is taken to be
  the line's (an estimate, said so in the output);
* ``ppo-paper`` on the 20-station line with its Table 3 config cut to ``--ppo-paper-episodes`` updates: its
  training CPU is scaled to the 1000 updates of Table 3 (the paper's stopping criterion may end it earlier,
  so this is an upper estimate), the rest of its job (greedy and 10 sampled evaluations, the policy's cycle)
  added as measured;
* with ``--solve``, the optimum row of every scale cell, solved into a scratch cache.

The estimate of the whole scale tier is the sum over the plan's jobs of the measured cost of their kind.
Outputs ``costs.json`` (every measured job) and ``summary.md`` under ``--out``.

    python experiments/scale_tier_cost.py --out experiments/results/scale-tier-cpu-cost [--solve]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from collections import Counter
from dataclasses import replace
from pathlib import Path

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.scenario import bundled_names, resolve_scenario
from mpcbench.sweep import SweepConfig, default_controllers, plan_jobs, versions


def _run(job, store: Path, vers: dict) -> dict:
    rec = job.run(store, vers)
    res = rec["result"]
    train = res.get("train") or {}
    return {
        "scenario": job.scenario_name,
        "label": job.label,
        "kind": job.kind,
        "seed": job.seed,
        "config": job.config,
        "cpu_s": rec.get("cpu_s"),
        "wall_s": rec["wall_s"],
        "train_cpu_s": train.get("cpu_s"),
        "train_actions": res.get("train_actions"),
        "pph": res.get("pph"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="result folder (named by the question)")
    ap.add_argument("--ppo-paper-episodes", type=int, default=100, help="updates of the cut ppo-paper run")
    ap.add_argument(
        "--ppo-episodes",
        type=int,
        default=None,
        help="cut ppo's training jobs to this many updates; their training CPU is then scaled to the plan's",
    )
    ap.add_argument("--solve", action="store_true", help="also solve every scale cell's optimum row")
    ap.add_argument(
        "--parts",
        default="evaluate,train-6,train-12,train-20,ppo-paper",
        help="what to measure (comma-separated): evaluate, train-6, train-12, train-20, ppo-paper",
    )
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    cells = bundled_names("scale")
    cfg = SweepConfig()
    plan = plan_jobs(cells, default_controllers(), cfg)
    vers = versions()
    measured: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp) / "store"
        os.environ["MPCBENCH_OPTIMUM_CACHE"] = str(Path(tmp) / "cache")  # solve here, never reuse a cache
        for j in plan if "evaluate" in parts else ():
            if j.kind == "evaluate" and j.seed == 0:
                measured.append(_run(j, store, vers))
                print(measured[-1]["scenario"], j.label, measured[-1]["cpu_s"], flush=True)
        tplan = (
            plan if args.ppo_episodes is None else plan_jobs(cells, ["ppo"], replace(cfg, episodes=args.ppo_episodes))
        )
        for n in [n for n in (6, 12, 20) if f"train-{n}" in parts]:
            (j,) = [j for j in tplan if j.kind == "train" and j.scenario_name == f"line-{n}-seed0" and j.seed == 0]
            m = _run(j, store, vers)
            (full,) = [f for f in plan if f.kind == "train" and f.scenario_name == j.scenario_name and f.seed == 0]
            scale = full.config["episodes"] / j.config["episodes"]
            m["cpu_s_at_plan_episodes"] = round(m["train_cpu_s"] * scale + (m["cpu_s"] - m["train_cpu_s"]), 3)
            measured.append(m)
            print(j.scenario_name, j.label, m["cpu_s"], m["cpu_s_at_plan_episodes"], flush=True)
        pp = None
        if "ppo-paper" in parts:
            short = replace(cfg, episodes=args.ppo_paper_episodes, scale_agents=("ppo", "ppo-paper"))
            plan_pp = plan_jobs(["line-20-seed0"], ["ppo-paper"], short)
            (pj,) = [j for j in plan_pp if j.kind == "train" and j.seed == 0]
            pp = _run(pj, store, vers)
            measured.append(pp)
            print("ppo-paper", pp["cpu_s"], flush=True)
        if args.solve:
            for j in plan:
                if j.kind == "solve":
                    measured.append(_run(replace(j, mode="solve"), store, vers))
                    print(j.scenario_name, "solve", measured[-1]["cpu_s"], flush=True)

    def size(name: str) -> int:
        return resolve_scenario(name).n_machines

    eval_cost = {(m["scenario"], m["label"]): m["cpu_s"] for m in measured if m["kind"] == "evaluate"}
    train_cost = {
        size(m["scenario"]): m["cpu_s_at_plan_episodes"] for m in measured if m["kind"] == "train" and m is not pp
    }
    solve_cost = {m["scenario"]: m["cpu_s"] for m in measured if m["kind"] == "solve"}
    counts = Counter(j.kind for j in plan)
    n_cells = len(cells)
    result: dict = {
        "cells": cells,
        "parts": sorted(parts),
        "plan_jobs": dict(counts),
        "scale_train_seeds": cfg.scale_train_seeds,
        "scale_agents": list(cfg.scale_agents),
        "measured": measured,
    }
    lines = [
        "# Scale tier: CPU time of `mpcbench run --all`",
        "",
        f"Parts measured: {', '.join(sorted(parts))}. Plan (scale tier, default config): {dict(counts)}; learned "
        f"agents {list(cfg.scale_agents)} with {cfg.scale_train_seeds} training seeds.",
        "",
        "| job | cell | cpu s |",
        "|---|---|---|",
    ]
    lines += [
        f"| {m['kind']} {m['label']} ({(m['config'].get('episodes'))} updates) | {m['scenario']} | {m['cpu_s']:.1f} |"
        if m["kind"] == "train"
        else f"| {m['kind']} {m['label']} | {m['scenario']} | {m['cpu_s']:.1f} |"
        for m in measured
    ]
    lines += [
        f"| train {m['label']} at the plan's updates (training CPU scaled) | {m['scenario']} | "
        f"{m['cpu_s_at_plan_episodes']:.1f} |"
        for m in measured
        if m["kind"] == "train" and m is not pp
    ]
    lines.append("")
    if {"evaluate", "train-6", "train-12", "train-20"} <= parts:
        est_eval = sum(eval_cost[(j.scenario_name, j.label)] for j in plan if j.kind == "evaluate")
        est_train = sum(train_cost[size(j.scenario_name)] for j in plan if j.kind == "train")
        est_solve = sum(solve_cost.get(j.scenario_name, 0.0) for j in plan if j.kind == "solve")
        result["estimate_cpu_s"] = {
            "evaluate": round(est_eval, 1),
            "train": round(est_train, 1),
            "solve": round(est_solve, 1) if solve_cost else None,
        }
        total = est_eval + est_train + est_solve
        lines += [
            f"Estimate (CPU s): evaluations {est_eval:.0f}, trainings {est_train:.0f}"
            + (f", solves {est_solve:.0f}" if solve_cost else " (solves not measured)")
            + f"; total {total:.0f} s = {total / 60:.1f} min.",
            "",
        ]
    if pp is not None:
        pp_full = pp["train_cpu_s"] * 1000 / args.ppo_paper_episodes + (pp["cpu_s"] - pp["train_cpu_s"])
        est_pp = pp_full * cfg.scale_train_seeds * n_cells
        result["ppo_paper"] = {
            "episodes_run": args.ppo_paper_episodes,
            "job_cpu_s": pp["cpu_s"],
            "train_cpu_s": pp["train_cpu_s"],
            "train_actions": pp["train_actions"],
            "greedy_pph": pp["pph"],
            "job_cpu_s_at_1000_episodes": round(pp_full, 1),
            "upper_estimate_3_seeds_on_every_cell_cpu_s": round(est_pp, 1),
        }
        lines += [
            f"ppo-paper on line-20-seed0, {args.ppo_paper_episodes} updates: job {pp['cpu_s']:.1f} s CPU (training "
            f"{pp['train_cpu_s']:.1f} s, greedy PPH {pp['pph']}); at Table 3's 1000 updates about {pp_full:.0f} s "
            f"per job, {est_pp:.0f} s for {cfg.scale_train_seeds} seeds on all {n_cells} cells (upper estimate: the "
            "20-station cost for every size).",
            "",
        ]
    write_json_atomic(out / "costs.json", result)
    write_atomic(out / "summary.md", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
