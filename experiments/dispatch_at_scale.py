"""The size-agnostic ``dispatch`` agent against each cell's best rule: the shipped family policies zero-shot on
held-out cells (with the share of their decisions that differ from the best rule's on the same states), and the
agent trained per cell.

    python experiments/dispatch_at_scale.py zero-shot --families line-12,jobshop-20 --seeds 1000-1004 \\
        --out experiments/results/dispatch-policy-vs-best-rule/zero-shot
    python experiments/dispatch_at_scale.py ppo-baseline --families line-12,jobshop-20 --seeds 1000-1004 \\
        --out experiments/results/dispatch-policy-vs-best-rule/ppo-baseline
    python experiments/dispatch_at_scale.py per-cell --scenarios jobshop-20-seed0,line-20-seed0 --seeds 0-2 \\
        --set episodes=16 --set bc_decisions=3000 --set bc_epochs=10 \\
        --out experiments/results/dispatch-policy-vs-best-rule/per-cell-20
    python experiments/dispatch_at_scale.py per-cell --scenarios jobshop-20-seed0 --seeds 0-2 \\
        --set episodes=16 --set bc_decisions=3000 --set bc_epochs=10 --set keep_best_every=4 \\
        --out experiments/results/dispatch-policy-vs-best-rule/per-cell-20-keep-best

``zero-shot`` reads ``results/policies/manifest.json`` (the ``controller`` of each family) and, on the generated
cell of each held-out seed (>= 1000, never trained on), scores the policy and the four rules with the protocol
(:func:`mpcbench.bench.evaluate`, docs/spec.md section 4); while the policy plays, the cell's best rule is asked
for its choice on the same state and the differences are counted (over all decisions and over those with at
least two valid actions). ``ppo-baseline`` trains ``ppo`` + ``LARGE_CELL`` on each held-out cell itself with the
family policy's PPO budget (``budget_actions`` of its card). ``per-cell`` trains the agent on each scenario for each seed (``--set`` any Config
field) and scores it the same way; with ``--set keep_best_every=N`` the checkpoint is the best of the greedy
evaluations on the training cell after the warm start and every N updates (model selection on the cell it is
scored on; ``kept_update`` and ``last_pph``, the last update's PPH, in the CSV; ``cpu_s`` is training CPU without
these evaluations, ``eval_cpu_s`` theirs). Written to ``--out``: ``zero_shot.csv`` / ``per_cell.csv`` (one row per cell
or run, rewritten after each row, atomically) and ``summary.md``. The exact commands of the committed results: experiments/results/dispatch-policy-vs-best-rule/README.md.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from mpcbench.atomic import write_atomic

ZERO_FIELDS = ("family", "cell", "n_agv", "stations", "best_rule", "best_rule_pph", "policy_pph", "pct_best_rule",
               "decisions", "differ", "differ_multi", "multi", "eval_cpu_s")  # fmt: skip
CELL_FIELDS = ("scenario", "seed", "best_rule", "best_rule_pph", "pph", "pct_best_rule", "actions", "cpu_s",
               "bc_agreement", "differ_multi", "eval_cpu_s", "kept_update", "last_pph")  # fmt: skip


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.partition("-")
        out += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    return out


def write_csv(path: Path, fields: tuple[str, ...], rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    w.writerows(rows)
    write_atomic(path, buf.getvalue())


class Comparing:
    """Plays ``policy``; on every state also asks ``rule`` and counts where they differ."""

    def __init__(self, policy: Any, rule: Any) -> None:
        self.policy, self.rule = policy, rule
        self.env_options = policy.env_options
        self.name = policy.name
        self.stochastic = False
        self.decisions = self.differ = self.multi = self.differ_multi = 0

    def reset(self, seed: int | None) -> None:
        self.policy.reset(seed)
        self.rule.reset(seed)

    def act(self, observation: Any, info: dict[str, Any]) -> int:
        a = self.policy.act(observation, info)
        b = self.rule.act(observation, info)
        many = int(np.sum(info["action_mask"])) > 1
        self.decisions += 1
        self.differ += a != b
        self.multi += many
        self.differ_multi += many and a != b
        return a


def zero_shot(args: argparse.Namespace, out: Path) -> None:
    import tomllib

    from mpcbench.agents.imitation import best_rule, rule_controller
    from mpcbench.bench import evaluate
    from mpcbench.controllers import make_controller
    from mpcbench.families import generate
    from mpcbench.scenario import parse_scenario

    manifest = json.loads(Path(args.manifest).read_text())
    rows: list[dict[str, Any]] = []
    for fam in args.families.split(","):
        entry = manifest[fam]
        for seed in parse_seeds(args.seeds):
            if seed < 1000:
                raise SystemExit(f"--seeds: held-out seeds are >= 1000, got {seed}")
            sc = parse_scenario(tomllib.loads(generate(fam, seed)), file=f"{fam}-seed{seed}")
            c0 = time.process_time()
            rule, rule_pph = best_rule(sc)
            ctrl = Comparing(make_controller(entry["controller"], sc), rule_controller(rule, sc))
            pph = float(evaluate(ctrl, sc).pph)
            rows.append({"family": fam, "cell": sc.name, "n_agv": sc.n_agv, "stations": sc.n_machines,
                         "best_rule": rule, "best_rule_pph": round(rule_pph, 2), "policy_pph": round(pph, 2),
                         "pct_best_rule": round(100 * pph / rule_pph, 2) if rule_pph else None,
                         "decisions": ctrl.decisions, "differ": round(ctrl.differ / max(1, ctrl.decisions), 4),
                         "differ_multi": round(ctrl.differ_multi / max(1, ctrl.multi), 4),
                         "multi": ctrl.multi, "eval_cpu_s": round(time.process_time() - c0, 1)})  # fmt: skip
            print(rows[-1], flush=True)
            write_csv(out / "zero_shot.csv", ZERO_FIELDS, rows)
    lines = ["# Shipped family policies zero-shot on held-out cells", "",
             "| family | cells | mean % of best rule | min % | cells >= 98% | decisions differing (>= 2 valid) |",
             "|---|---|---|---|---|---|"]  # fmt: skip
    for fam in args.families.split(","):
        fr = [r for r in rows if r["family"] == fam]
        pct = [r["pct_best_rule"] for r in fr]
        lines.append(f"| {fam} | {len(fr)} | {np.mean(pct):.1f} | {min(pct):.1f} | {sum(p >= 98 for p in pct)} | "
                     f"{100 * np.mean([r['differ_multi'] for r in fr]):.1f}% |")  # fmt: skip
    write_atomic(out / "summary.md", "\n".join(lines) + "\n")


def per_cell(args: argparse.Namespace, out: Path) -> None:
    from mpcbench.agents import train
    from mpcbench.agents.checkpoint import load_checkpoint
    from mpcbench.agents.dispatch import Config
    from mpcbench.agents.imitation import best_rule, rule_controller
    from mpcbench.agents.overrides import parse_overrides
    from mpcbench.bench import evaluate
    from mpcbench.controllers import make_controller
    from mpcbench.scenario import resolve_scenario

    overrides = parse_overrides(Config, args.set or [])
    rows: list[dict[str, Any]] = []
    for name in args.scenarios.split(","):
        sc = resolve_scenario(name)
        rule, rule_pph = best_rule(sc)
        for seed in parse_seeds(args.seeds):
            res = train("dispatch", sc, seed, out=out / "runs" / f"{sc.name}-s{seed}", progress=False, **overrides)
            ctrl = Comparing(make_controller(f"dispatch:{res.checkpoint}", sc), rule_controller(rule, sc))
            pph = float(evaluate(ctrl, sc).pph)
            progress = load_checkpoint(res.checkpoint).progress
            agree, kept = progress.get("bc_agreement"), progress.get("kept")
            rows.append({"scenario": sc.name, "seed": seed, "best_rule": rule, "best_rule_pph": round(rule_pph, 2),
                         "pph": round(pph, 2), "pct_best_rule": round(100 * pph / rule_pph, 2) if rule_pph else None,
                         "actions": res.actions, "cpu_s": round(res.cpu_s, 1),
                         "bc_agreement": None if agree is None else round(agree, 4),
                         "differ_multi": round(ctrl.differ_multi / max(1, ctrl.multi), 4),
                         "eval_cpu_s": round(progress.get("eval_cpu_s", 0.0), 1),
                         "kept_update": None if kept is None else kept["update"],
                         "last_pph": None if kept is None else round(kept["last_pph"], 2)})  # fmt: skip
            print(rows[-1], flush=True)
            write_csv(out / "per_cell.csv", CELL_FIELDS, rows)


PPO_FIELDS = ("family", "cell", "seed", "actions", "pph", "cpu_s")


def ppo_baseline(args: argparse.Namespace, out: Path) -> None:
    """``ppo`` + ``LARGE_CELL`` trained on each held-out cell itself, with the family policy's PPO budget."""
    import tomllib

    from mpcbench.agents import train
    from mpcbench.agents.ppo import LARGE_CELL
    from mpcbench.families import generate
    from mpcbench.scenario import parse_scenario

    manifest = json.loads(Path(args.manifest).read_text())
    rows: list[dict[str, Any]] = []
    for fam in args.families.split(","):
        budget = manifest[fam]["card"]["budget_actions"]
        for seed in parse_seeds(args.seeds):
            sc = parse_scenario(tomllib.loads(generate(fam, seed)), file=f"{fam}-seed{seed}")
            episodes = max(1, budget // (8 * 250))
            res = train("ppo", sc, 0, progress=False, episodes=episodes, eval_every=0, **LARGE_CELL)
            rows.append({"family": fam, "cell": sc.name, "seed": 0, "actions": res.actions, "pph": round(res.pph, 2),
                         "cpu_s": round(res.cpu_s, 1)})  # fmt: skip
            print(rows[-1], flush=True)
            write_csv(out / "ppo_per_cell.csv", PPO_FIELDS, rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="part", required=True)
    z = sub.add_parser("zero-shot")
    z.add_argument("--families", default="line-12,jobshop-20")
    z.add_argument("--seeds", default="1000-1004")
    z.add_argument("--manifest", default="results/policies/manifest.json")
    z.add_argument("--out", required=True)
    b = sub.add_parser("ppo-baseline")
    b.add_argument("--families", default="line-12,jobshop-20")
    b.add_argument("--seeds", default="1000-1004")
    b.add_argument("--manifest", default="results/policies/manifest.json")
    b.add_argument("--out", required=True)
    c = sub.add_parser("per-cell")
    c.add_argument("--scenarios", required=True)
    c.add_argument("--seeds", default="0-2")
    c.add_argument("--set", action="append", metavar="KEY=VALUE")
    c.add_argument("--out", required=True)
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    {"zero-shot": zero_shot, "ppo-baseline": ppo_baseline, "per-cell": per_cell}[args.part](args, out)


if __name__ == "__main__":
    main()
