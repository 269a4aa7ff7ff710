"""Where does a training batch's time go once the seeds are batched: the environments, the greedy evaluations, or
the learner? And so, how fast could the full comparison be with a free environment?

    python experiments/training_time_split.py --out experiments/results/where-a-training-batch-spends-its-time

Each case trains one batch of ``ppo`` seeds in this process (:func:`mpcbench.agents.train_seeds`, the code the
sweep runs) with a tenth of the budget and a tenth of the evaluation cadence (20 updates = 40,000 actions per
seed, a greedy evaluation every 2,000 actions), so that a case holds as many greedy evaluations as a full run
(20 per seed); the README scales the environments' and the learner's parts to the full budget. Three clocks (process CPU seconds) run beside it, each around one call the
trainer makes, wrapped here and nowhere else:

* ``env``: :meth:`mpcbench.vector.ModularProductionVectorEnv.step`, every step of every seed's environments;
* ``evaluations``: the harness's :meth:`mpcbench.agents.harness.Run.evaluations` (the greedy runs from the
  empty cell, all due seeds in lockstep);
* ``learner``: the rest of the training (the actor's forward and sampling in the rollout, values, GAE, the PPO
  update, bookkeeping, checkpoints).

The cases are the sweep's kinds of ``ppo`` batch: a deterministic paper set (10 seeds), a stochastic cell
(10 seeds, ten evaluation seeds per evaluation) and a 12-station family cell (3 seeds, the ``LARGE_CELL``
preset that the sweep trains there, :func:`mpcbench.sweep.plan.train_overrides`). The learner's full-budget CPU
of each kind, times the committed reference run's batches of that kind (``results/records/*/ppo/``), plus that
run's other records' CPU as recorded, gives a floor under the full run's wall time on two workers if the
environments and the evaluations cost nothing.

Writes ``OUT/runs.json`` and ``OUT/README.md`` (the tables, from the data). The shares depend on the machine:
the README names the CPU, torch's kernel capability and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
CASES = (
    ("paper-set-2", list(range(10))),
    ("paper-set-1-noise", list(range(10))),
    ("line-12-seed0", [0, 1, 2]),
)
SHARE = 10  # each case trains 1/SHARE of ppo's budget, evaluating SHARE times as often (as many evaluations)


def _budget() -> tuple[int, int, int]:
    """ppo's budget in updates, and the case's updates and evaluation cadence (actions)."""
    from mpcbench.agents.ppo import Config

    cfg = Config()
    return cfg.episodes, cfg.episodes // SHARE, cfg.eval_every // SHARE


def _clocked(owner: Any, name: str, clock: dict[str, float], key: str) -> None:
    """Wrap ``owner.name`` so that its process CPU time adds up in ``clock[key]``."""
    inner = getattr(owner, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        c0 = time.process_time()
        try:
            return inner(*args, **kwargs)
        finally:
            clock[key] += time.process_time() - c0

    setattr(owner, name, wrapper)


def measure(scenario: str, seeds: list[int]) -> dict[str, Any]:
    """Train one batch with the three clocks; its CPU seconds by part."""
    import tempfile

    from mpcbench.agents import harness, train_seeds
    from mpcbench.scenario import resolve_scenario
    from mpcbench.sweep.plan import train_overrides
    from mpcbench.vector import ModularProductionVectorEnv

    clock: dict[str, float] = defaultdict(float)
    saved = (ModularProductionVectorEnv.step, harness.Run.evaluations)
    _clocked(ModularProductionVectorEnv, "step", clock, "env")
    _clocked(harness.Run, "evaluations", clock, "evaluations")
    overrides = train_overrides("ppo", resolve_scenario(scenario))
    full, episodes, eval_every = _budget()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            c0, t0 = time.process_time(), time.perf_counter()
            results = train_seeds(
                "ppo", scenario, seeds, out=tmp, progress=False, episodes=episodes, eval_every=eval_every, **overrides
            )
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    finally:
        ModularProductionVectorEnv.step, harness.Run.evaluations = saved
    env, ev = clock["env"], clock["evaluations"]
    return {
        "scenario": scenario,
        "seeds": seeds,
        "overrides": overrides,
        "full_episodes": full,
        "episodes": episodes,
        "eval_every": eval_every,
        "actions_per_seed": results[0].actions,
        "evaluations_per_seed": len(results[0].evals),
        "cpu_s": round(cpu, 2),
        "wall_s": round(wall, 2),
        "env_cpu_s": round(env, 2),
        "evaluations_cpu_s": round(ev, 2),
        "learner_cpu_s": round(cpu - env - ev, 2),
        "pph": [r.pph for r in results],
    }


def reference_run(root: Path) -> dict[str, Any]:
    """The committed reference run's CPU per kind of job (``cpu_s`` of every record; a batch's split over its
    seeds' records) and its ppo CPU per kind of cell (deterministic or stochastic small cells, scale-tier cells)."""
    from mpcbench.scenario import bundled_tier, resolve_scenario

    kinds: dict[str, float] = defaultdict(float)
    ppo: dict[str, float] = defaultdict(float)
    batches: dict[str, set[str]] = defaultdict(set)
    for f in sorted((root / "records").glob("*/*/seed-*.json")):
        rec = json.loads(f.read_text())
        cell, controller = f.parent.parent.name, f.parent.name
        cpu = float(rec["cpu_s"])
        kinds["ppo" if controller == "ppo" else "other"] += cpu
        if controller == "ppo":
            if bundled_tier(cell) == "scale":
                group = "scale"
            else:
                group = "deterministic" if resolve_scenario(cell).deterministic else "stochastic"
            ppo[group] += cpu
            batches[group].add(cell)
    manifest = json.loads((root / "manifest.json").read_text())
    return {
        "cpu_s": dict(kinds),
        "ppo_cpu_s": dict(ppo),
        "ppo_batches": {g: len(c) for g, c in batches.items()},
        "sweep_wall_s": manifest["outcome"]["wall_s"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--results", type=Path, default=ROOT / "results", help="the reference run's store")
    ap.add_argument("--readme", action="store_true", help="only rewrite OUT/README.md from OUT/runs.json")
    args = ap.parse_args(argv)
    if args.readme:
        data = json.loads((args.out / "runs.json").read_text())
        data["reference_run"] = reference_run(args.results)
        (args.out / "README.md").write_text(readme(data))
        return 0
    import torch

    from mpcbench.machine import cpu_model
    from mpcbench.sweep.versions import versions

    torch.set_num_threads(1)  # as a sweep worker trains
    runs = []
    for scenario, seeds in CASES:
        print(f"{scenario}: {len(seeds)} seeds ...", file=sys.stderr, flush=True)
        runs.append(measure(scenario, seeds))
        print(f"  {runs[-1]}", file=sys.stderr, flush=True)
    ref = reference_run(args.results)
    data = {
        "versions": versions(),
        "machine": {
            "cpu": cpu_model(),
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "python": platform.python_version(),
            "load_average": [round(x, 2) for x in os.getloadavg()],
        },
        "runs": runs,
        "reference_run": ref,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    tmp = args.out / "runs.json.tmp"
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(args.out / "runs.json")
    (args.out / "README.md").write_text(readme(data))
    print(readme(data))
    return 0


def full_budget(r: dict[str, Any]) -> dict[str, float]:
    """A case's CPU seconds by part at the full budget: the environments and the learner scale with the actions
    (``FULL_EPISODES / episodes``), the evaluations are as many as in a full run already."""
    k = r["full_episodes"] / r["episodes"]
    return {"env": r["env_cpu_s"] * k, "evaluations": r["evaluations_cpu_s"], "learner": r["learner_cpu_s"] * k}


def readme(data: dict[str, Any]) -> str:
    """The tables of ``runs.json``."""
    m, ref = data["machine"], data["reference_run"]
    lines = [
        "# Where does a training batch's time go once the seeds are batched?",
        "",
        "Made by `python experiments/training_time_split.py --out experiments/results/where-a-training-batch-spends"
        f"-its-time` at commit {data['versions'].get('git')} (the script's docstring says what each clock holds). "
        "Machine: "
        f"{m['cpu']}, torch's CPU capability {m['torch_cpu_capability']}, load average {m['load_average']} at "
        "the end (the script itself keeps one of the two cores busy: more than 1 means other work shared the "
        "machine, which inflates the CPU figures; the shares are what to read).",
        "",
        f"Each batch trained {data['runs'][0]['episodes']} updates ({data['runs'][0]['actions_per_seed']:,} actions "
        f"per seed) with its {data['runs'][0]['evaluations_per_seed']} greedy evaluations per seed, as many as a "
        f"full run's; the full-budget columns scale the environments and the learner to "
        f"{data['runs'][0]['full_episodes']} updates "
        "and keep the evaluations.",
        "",
        "| batch | seeds | measured CPU s (env / evaluations / learner) | full budget, CPU s | environments | "
        "greedy evaluations | learner |",
        "|---|---|---|---|---|---|---|",
    ]
    learner: dict[str, float] = {}
    for r in data["runs"]:
        f = full_budget(r)
        total = sum(f.values())
        learner[r["scenario"]] = f["learner"]
        lines.append(
            f"| {r['scenario']} | {len(r['seeds'])} | {r['env_cpu_s']:.1f} / {r['evaluations_cpu_s']:.1f} / "
            f"{r['learner_cpu_s']:.1f} | {total:.0f} | {f['env'] / total:.0%} | {f['evaluations'] / total:.0%} | "
            f"{f['learner'] / total:.0%} |"
        )
    group_case = {"deterministic": "paper-set-2", "stochastic": "paper-set-1-noise", "scale": "line-12-seed0"}
    floor_ppo = sum(n * learner[group_case[g]] for g, n in ref["ppo_batches"].items())
    batches = ", ".join(f"{n} {g}" for g, n in sorted(ref["ppo_batches"].items()))
    floor = (floor_ppo + ref["cpu_s"]["other"]) / 2 / 60
    lines += [
        "",
        f"**A floor under the full run.** The reference run (`results/`) trains {batches} ppo batches; at the "
        f"learner's CPU above they alone hold about {floor_ppo:.0f} CPU s. With the reference run's other records "
        f"as recorded ({ref['cpu_s']['other']:.0f} CPU s: ppo-paper, the rules' evaluations, the optimum rows), the "
        f"full run on two workers could not take less than about {floor:.1f} min if the environments and the "
        f"greedy evaluations cost nothing (its sweep took {ref['sweep_wall_s'] / 60:.1f} min): the learner (the PPO "
        f"update and the rollout's forward passes) is about {floor / (ref['sweep_wall_s'] / 60):.0%} of that sweep.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
