"""The PPO targets experiment: seeds x scenarios x agents, greedy PPH every 20,000 actions.

Agents (``--agents``, comma-separated):

* ``ppo``: the actor-critic PPO (mpcbench.agents.ppo, defaults: periodic resets to the empty cell every 500 steps);
* ``ppo-noreset``: the same without the periodic resets (the ramp-up ablation);
* ``ppo-paper``: the paper's agent (mpcbench.agents.ppo_paper, Table 3, the convergence criterion on; after it
  stops, its later evaluations repeat the last one: the policy no longer changes);
* ``ppo-paper-reset``: the paper's agent with resets to the empty cell every 500 steps;
* ``AGENT[key=value;key=value]``: any of the above with ``Config`` fields changed (``ppo[gamma=0.999]``,
  ``ppo[extra_features=true;hidden=128,128]``; the number of updates follows ``n_envs`` x ``rollout``);
* ``maskable``: sb3-contrib's MaskablePPO with default settings on the same environment.

Every run evaluates the greedy policy from the empty cell (docs/spec.md section 4, ``mpcbench.bench.evaluate``) every
``--eval-every`` actions (evaluation time is not training time; invalid actions count as actions), up to
``--actions``. Written to ``--out``: ``evals.csv`` (agent, scenario, seed, actions, pph, optimum, pct,
train_cpu_s), ``runs.csv`` (one row per run) and ``summary.md``. Runs already in ``evals.csv`` are skipped,
so an interrupted experiment resumes.

    python experiments/ppo_targets.py --agents ppo,ppo-paper,maskable --seeds 0-9 --jobs 2 --out experiments/results/QUESTION
    python experiments/ppo_targets.py --summary-only --out experiments/results/paper-sets-maskable-ppo-shared-machine

Target: 99% of the optimum on the paper sets, 97% on the harder cells (``HARD``). ``ppo`` >= 99% of the optimum on all five paper sets in >= 9 of 10 seeds within 400,000 actions and
every evaluation from 200,000 to 400,000 actions >= 99%; <= 30 s per 400,000-action run on one core.
"""

from __future__ import annotations

import argparse
import csv
import os
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from mpcbench.cli.common import ListOption

OPTIMA = {"paper-set-1": 72.0, "paper-set-2": 72.0, "paper-set-3": 36.0, "paper-set-4": 36.0, "paper-set-5": 72.0}
# harder bundled cells (few WPCs, one-place buffers, a re-entrant route), optimum below the bottleneck bound;
# target >= 97% there. Their optima come from mpcbench.baselines.optimum (the cache, else solved), not typed in.
HARD = ("tight-2wpc", "onebuf-3wpc", "reentrant-3m")
PAPER_LEARNED = {
    "paper-set-1": 72.0,
    "paper-set-2": 70.0,
    "paper-set-3": 36.0,
    "paper-set-4": 36.0,
    "paper-set-5": 72.0,
}
EVAL_FIELDS = ("agent", "scenario", "seed", "actions", "pph", "optimum", "pct", "train_cpu_s")
RUN_FIELDS = ("agent", "scenario", "seed", "final_pph", "pct", "cpu_s", "wall_s", "actions", "converged_at")


def optimum_of(scenario: str) -> float:
    """The paper's optimum for a paper set, else mpcbench.baselines.optimum's: its cache, or solved (and cached) here."""
    if scenario in OPTIMA:
        return OPTIMA[scenario]
    try:
        from mpcbench.baselines.optimum import cached_optimum, solve
    except ImportError as exc:
        raise SystemExit(
            f"no known optimum for {scenario}: mpcbench.baselines.optimum is not importable ({exc})"
        ) from exc
    from mpcbench.scenario import resolve_scenario

    sc = resolve_scenario(scenario)
    res = cached_optimum(sc) or solve(sc)
    if res.pph is None:
        raise SystemExit(f"no reference for {scenario}: {res.why}")
    return float(res.pph)


def run_one(agent: str, scenario: str, seed: int, actions: int, eval_every: int) -> tuple[list[dict], dict]:
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    converged_at: int | None = None
    if agent == "maskable":
        evals, cpu = run_maskable(scenario, seed, actions, eval_every)
    else:
        from mpcbench.agents import train

        kind, base, overrides = agent_overrides(agent)
        kw: dict[str, Any] = {"eval_every": eval_every, "checkpoint_every": 0, **overrides}
        if kind == "ppo":
            from mpcbench.agents.ppo import Config

            per_update = kw.get("n_envs", Config().n_envs) * kw.get("rollout", Config().rollout)
            kw["episodes"] = actions // per_update
            if base == "ppo-noreset":
                kw["reset_every"] = 0
        else:
            from mpcbench.agents.ppo_paper import Config

            per_update = Config().n_envs * Config().rollout
            kw["episodes"] = actions // per_update
            if base == "ppo-paper-reset":
                kw["reset_every"] = 500
        res = train(kind, scenario, seed, progress=False, **kw)
        evals = [(a, p, c) for a, p, c in res.evals]
        cpu = res.cpu_s
        if res.converged:  # frozen policy: later evaluations repeat the last one
            converged_at = res.actions
            last = evals[-1]
            a = (last[0] // eval_every + 1) * eval_every
            while a <= actions:
                evals.append((a, last[1], last[2]))
                a += eval_every
    opt = optimum_of(scenario)
    rows = [
        {"agent": agent, "scenario": scenario, "seed": seed, "actions": a, "pph": p, "optimum": opt,
         "pct": round(100 * p / opt, 2), "train_cpu_s": round(c, 2)}
        for a, p, c in evals
    ]  # fmt: skip
    final = evals[-1][1]
    run = {"agent": agent, "scenario": scenario, "seed": seed, "final_pph": final, "pct": round(100 * final / opt, 2),
           "cpu_s": round(cpu, 2), "wall_s": round(time.perf_counter() - t0, 1), "actions": actions,
           "converged_at": converged_at}  # fmt: skip
    return rows, run


def agent_overrides(agent: str) -> tuple[str, str, dict[str, Any]]:
    """``(kind, base name, Config overrides)`` of an agent spec ``AGENT[KEY=VALUE;...]`` (mpcbench.agents.overrides)."""
    from mpcbench.agents import config_class
    from mpcbench.agents.overrides import parse_agent_spec, parse_overrides

    base, items = parse_agent_spec(agent)
    kind = "ppo" if base.startswith("ppo") and not base.startswith("ppo-paper") else "ppo-paper"
    return kind, base, parse_overrides(config_class(kind), items)


def run_maskable(
    scenario: str, seed: int, actions: int, eval_every: int
) -> tuple[list[tuple[int, float, float]], float]:
    """sb3-contrib MaskablePPO, default settings, greedy (deterministic, masked) evaluations every eval_every steps."""
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.callbacks import BaseCallback

    from mpcbench.bench import evaluate
    from mpcbench.env import ModularProductionEnv

    class Greedy:
        name = "maskable-ppo"

        def __init__(self, model: Any):
            self.model = model

        def reset(self, seed: int | None) -> None:
            pass

        def act(self, observation: Any, info: dict) -> int:
            a, _ = self.model.predict(observation, action_masks=info["action_mask"].astype(bool), deterministic=True)
            return int(a)

    evals: list[tuple[int, float, float]] = []
    eval_cpu = [0.0]
    c_start = time.process_time()

    class EvalCallback(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % eval_every == 0:
                c0 = time.process_time()
                pph = evaluate(Greedy(self.model), scenario).pph
                evals.append((self.num_timesteps, pph, c0 - c_start - eval_cpu[0]))
                eval_cpu[0] += time.process_time() - c0
            return True

    env = ModularProductionEnv(scenario)
    model = MaskablePPO("MlpPolicy", env, seed=seed, verbose=0, device="cpu")
    model.learn(total_timesteps=actions, callback=EvalCallback())
    return evals, time.process_time() - c_start - eval_cpu[0]


def parse_seeds(items: list[str]) -> list[int]:
    """Seeds from list items, each a seed or an inclusive range ``A-B`` (``["0-2", "7"]`` -> 0, 1, 2, 7)."""
    out: list[int] = []
    for part in items:
        if "-" in part:
            a, b = part.split("-")
            out += list(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def summarize(out: Path) -> str:
    rows = read_csv(out / "evals.csv")
    runs = {(r["agent"], r["scenario"], int(r["seed"])): r for r in read_csv(out / "runs.csv")}
    by: dict[tuple[str, str, int], list[tuple[int, float, float, float]]] = defaultdict(list)
    for r in rows:
        by[(r["agent"], r["scenario"], int(r["seed"]))].append(
            (int(r["actions"]), float(r["pph"]), float(r["optimum"]), float(r["train_cpu_s"]))
        )
    groups: dict[tuple[str, str], list[tuple[int, list]]] = defaultdict(list)
    for (agent, sc, seed), ev in sorted(by.items()):
        groups[(agent, sc)].append((seed, sorted(ev)))
    lines = [
        "| agent | scenario | seeds | reached target | stayed (200k-400k) | actions to target (median) "
        "| CPU s to target (median) | evals >= target after first | final PPH per seed | CPU s / run (mean) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (agent, sc), seeds in sorted(groups.items()):
        reached = stayed = 0
        to_a: list[int] = []
        to_c: list[float] = []
        after: list[float] = []
        finals: list[str] = []
        cpus: list[float] = []
        for seed, ev in seeds:
            opt = ev[0][2]
            frac = 0.99 if sc in OPTIMA else 0.97
            ok = [p >= frac * opt - 1e-9 for _, p, _, _ in ev]
            if any(ok):
                reached += 1
                i = ok.index(True)
                to_a.append(ev[i][0])
                to_c.append(ev[i][3])
                after.append(sum(ok[i:]) / len(ok[i:]))
            late = [o for (a, *_), o in zip(ev, ok, strict=True) if 200_000 <= a <= 400_000]
            if late and all(late):
                stayed += 1
            finals.append(f"{ev[-1][1]:g}")
            run = runs.get((agent, sc, seed))
            if run:
                cpus.append(float(run["cpu_s"]))
        med = (lambda x: sorted(x)[len(x) // 2]) if to_a else None
        lines.append(
            f"| {agent} | {sc} | {len(seeds)} | {reached} | {stayed} | {med(to_a) if med else '-'} | "
            f"{f'{med(to_c):.1f}' if med else '-'} | {f'{100 * sum(after) / len(after):.0f}%' if after else '-'} | "
            f"{' '.join(finals)} | {f'{sum(cpus) / len(cpus):.1f}' if cpus else '-'} |"
        )
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", nargs="+", action=ListOption, default=["ppo", "ppo-paper", "maskable"])
    ap.add_argument("--scenarios", nargs="+", action=ListOption, default=list(OPTIMA))
    ap.add_argument("--seeds", nargs="+", action=ListOption, default=["0-9"])
    ap.add_argument("--actions", type=int, default=400_000)
    ap.add_argument("--eval-every", type=int, default=20_000)
    ap.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 2) - 0))
    ap.add_argument("--out", required=True, help="result folder, named by the question it answers")
    ap.add_argument("--summary-only", action="store_true")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ev_path, run_path = out / "evals.csv", out / "runs.csv"
    for p, fields in ((ev_path, EVAL_FIELDS), (run_path, RUN_FIELDS)):
        if not p.exists():
            with open(p, "w", newline="") as f:
                csv.writer(f).writerow(fields)
    if not args.summary_only:
        for a in args.agents:
            if a != "maskable":
                try:
                    agent_overrides(a)  # a bad spec stops here, not in a worker hours later
                except ValueError as e:
                    raise SystemExit(f"--agents {a}: {e}") from None
        done = {(r["agent"], r["scenario"], int(r["seed"])) for r in read_csv(run_path)}
        jobs = [
            (a, s, seed)
            for seed in parse_seeds(args.seeds)
            for s in args.scenarios
            for a in args.agents
            if (a, s, seed) not in done
        ]
        print(f"{len(jobs)} runs, {args.jobs} in parallel")
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futs = {
                pool.submit(run_one, a, s, seed, args.actions, args.eval_every): (a, s, seed) for a, s, seed in jobs
            }
            for fut in as_completed(futs):
                rows, run = fut.result()
                with open(ev_path, "a", newline="") as f:
                    csv.DictWriter(f, EVAL_FIELDS).writerows(rows)
                with open(run_path, "a", newline="") as f:
                    csv.DictWriter(f, RUN_FIELDS).writerow(run)
                print(f"{run['agent']:>16} {run['scenario']} seed {run['seed']}: final {run['final_pph']} PPH "
                      f"({run['pct']}%), {run['cpu_s']} s CPU, {run['wall_s']} s wall", flush=True)  # fmt: skip
    print(summarize(out))


if __name__ == "__main__":
    main()
