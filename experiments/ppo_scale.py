"""PPO at scale: ``ppo`` on generated larger cells, greedy PPH against the simple bounds,
the optimum where it is cached, and the classical rules.

    python experiments/ppo_scale.py --agents "ppo,ppo[extra_features=true;r_bonus=100]" \\
        --scenarios scenarios/families/line-6-seed0.toml,scenarios/families/jobshop-6-seed0.toml \\
        --seeds 0-2 --out experiments/results/generated-cells-400k-actions

Agents as in ``experiments/ppo_targets.py`` (``ppo`` or ``ppo[key=value;...]``, ``Config`` fields; the number of
updates follows ``n_envs`` x ``rollout``). Every run evaluates the greedy policy from the empty cell (docs/spec.md section
4) every ``--eval-every`` actions up to ``--actions``. Written to ``--out``: ``refs.csv`` (per scenario: the simple
bounds, ``best`` = their minimum, the cached optimum if any, and the PPH of the rules fifo, nearest,
bottleneck-first), ``evals.csv``, ``runs.csv`` (one row per run; resumable: runs already there are skipped) and
``summary.md``.
"""

from __future__ import annotations

import argparse
import csv
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from ppo_targets import parse_seeds, read_csv

from mpcbench.cli.common import ListOption

RULES = ("fifo", "nearest", "bottleneck-first")
REF_FIELDS = ("scenario", "machines", "agvs", "n_obs", "bound_machine", "bound_agv", "bound_wpc", "bound", "optimum",
              *RULES)  # fmt: skip
EVAL_FIELDS = ("agent", "scenario", "seed", "actions", "pph", "bound", "pct_bound", "train_cpu_s")
RUN_FIELDS = ("agent", "scenario", "seed", "final_pph", "pct_bound", "pct_best_rule", "cpu_s", "wall_s", "actions")


def references(path: str) -> dict[str, Any]:
    from mpcbench.bench import evaluate
    from mpcbench.bounds import simple_bounds
    from mpcbench.controllers import make_controller
    from mpcbench.env import ModularProductionEnv
    from mpcbench.scenario import resolve_scenario

    sc = resolve_scenario(path)
    b = simple_bounds(sc)
    opt = None
    try:
        from mpcbench.baselines.optimum import cached_optimum

        res = cached_optimum(sc)
        opt = None if res is None or res.pph is None else round(float(res.pph), 2)
    except ImportError:
        pass
    row: dict[str, Any] = {"scenario": sc.name, "machines": sc.n_machines, "agvs": sc.n_agv,
                           "n_obs": ModularProductionEnv(sc).observation_space.shape[0],
                           "bound_machine": round(b.machine, 2), "bound_agv": round(b.agv, 2),
                           "bound_wpc": round(b.wpc, 2), "bound": round(b.best, 2), "optimum": opt}  # fmt: skip
    for rule in RULES:
        row[rule] = round(float(evaluate(make_controller(rule, sc), sc).pph), 2)
    return row


def run_one(agent: str, path: str, seed: int, actions: int, eval_every: int, ref: dict[str, Any]):
    import torch

    from mpcbench.agents import train
    from mpcbench.agents.overrides import parse_agent_spec, parse_overrides
    from mpcbench.agents.ppo import Config

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    base, items = parse_agent_spec(agent)
    if base != "ppo":
        raise SystemExit(f"only ppo agents here, got {agent}")
    kw: dict[str, Any] = {"eval_every": eval_every, "checkpoint_every": 0}
    kw.update(parse_overrides(Config, items))
    kw["episodes"] = actions // (kw.get("n_envs", Config().n_envs) * kw.get("rollout", Config().rollout))
    res = train("ppo", path, seed, progress=False, **kw)
    bound = float(ref["bound"])
    best_rule = max(float(ref[r]) for r in RULES)
    rows = [{"agent": agent, "scenario": ref["scenario"], "seed": seed, "actions": a, "pph": p, "bound": bound,
             "pct_bound": round(100 * p / bound, 2), "train_cpu_s": round(c, 2)} for a, p, c in res.evals]  # fmt: skip
    run = {"agent": agent, "scenario": ref["scenario"], "seed": seed, "final_pph": res.pph,
           "pct_bound": round(100 * res.pph / bound, 2), "pct_best_rule": round(100 * res.pph / best_rule, 2),
           "cpu_s": round(res.cpu_s, 2), "wall_s": round(time.perf_counter() - t0, 1), "actions": res.actions}  # fmt: skip
    return rows, run


def summarize(out: Path) -> str:
    refs = {r["scenario"]: r for r in read_csv(out / "refs.csv")}
    lines = ["| scenario | machines x AGVs | n_obs | simple bound (best) | optimum (cached) | " + " | ".join(RULES) + " |",
             "|---|---|---|---|---|" + "---|" * len(RULES)]  # fmt: skip
    for r in refs.values():
        lines.append(f"| {r['scenario']} | {r['machines']} x {r['agvs']} | {r['n_obs']} | {r['bound']} | "
                     f"{r['optimum'] or '-'} | " + " | ".join(r[x] for x in RULES) + " |")  # fmt: skip
    groups: dict[tuple[str, str], list[dict[str, str]]] = defaultdict(list)
    for run in read_csv(out / "runs.csv"):
        groups[(run["agent"], run["scenario"])].append(run)
    lines += ["", "| agent | scenario | seeds | final PPH per seed | mean % of bound | mean % of best rule | "
              "best eval PPH (any seed) | CPU s / run (mean) |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    best_eval: dict[tuple[str, str], float] = defaultdict(float)
    for e in read_csv(out / "evals.csv"):
        k = (e["agent"], e["scenario"])
        best_eval[k] = max(best_eval[k], float(e["pph"]))
    for (agent, sc), runs in sorted(groups.items()):
        runs.sort(key=lambda r: int(r["seed"]))
        n = len(runs)
        finals = " ".join(f"{float(r['final_pph']):g}" for r in runs)
        lines.append(f"| {agent} | {sc} | {n} | {finals} | "
                     f"{_mean(runs, 'pct_bound'):.1f}% | {_mean(runs, 'pct_best_rule'):.1f}% | {best_eval[(agent, sc)]:g} | "
                     f"{_mean(runs, 'cpu_s'):.1f} |")  # fmt: skip
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    return text


def _mean(runs: list[dict[str, str]], key: str) -> float:
    return sum(float(r[key]) for r in runs) / len(runs)


def append(path: Path, fields: tuple[str, ...], rows: list[dict[str, Any]]) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fields)
        if new:
            w.writeheader()
        w.writerows(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", nargs="+", action=ListOption, default=["ppo"])
    ap.add_argument("--scenarios", nargs="+", action=ListOption, default=["scenarios/families/line-6-seed0.toml"])
    ap.add_argument("--seeds", nargs="+", action=ListOption, default=["0-2"])
    ap.add_argument("--actions", type=int, default=400_000)
    ap.add_argument("--eval-every", type=int, default=40_000)
    ap.add_argument("--out", required=True, help="result folder, named by the question it answers")
    ap.add_argument("--summary-only", action="store_true")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.summary_only:
        refs = {r["scenario"]: r for r in read_csv(out / "refs.csv")} if (out / "refs.csv").exists() else {}
        done = (
            {(r["agent"], r["scenario"], int(r["seed"])) for r in read_csv(out / "runs.csv")}
            if (out / "runs.csv").exists()
            else set()
        )
        for path in args.scenarios:
            name = Path(path).stem if path.endswith(".toml") else path
            if name not in refs:
                refs[name] = references(path)
                append(out / "refs.csv", REF_FIELDS, [refs[name]])
                print(refs[name], flush=True)
            for seed in parse_seeds(args.seeds):
                for agent in args.agents:
                    if (agent, name, seed) in done:
                        continue
                    rows, run = run_one(agent, path, seed, args.actions, args.eval_every, refs[name])
                    append(out / "evals.csv", EVAL_FIELDS, rows)
                    append(out / "runs.csv", RUN_FIELDS, [run])
                    print(run, flush=True)
    print(summarize(out))


if __name__ == "__main__":
    main()
