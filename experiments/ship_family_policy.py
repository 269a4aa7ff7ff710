"""Train a ``dispatch`` policy on a family and ship it: the checkpoint under ``--out`` and its entry in
``--out/manifest.json`` (the ``controller`` string that loads it, the training seeds, and its card).

    python experiments/ship_family_policy.py --family line-12 --train-seeds 1-24 \\
        --set episodes=12 --set bc_decisions=2000 --set bc_epochs=8 --out results/policies

``--checkpoint PATH`` ships a checkpoint already trained (``mpcbench train --agent dispatch --family ...``; the one
already in ``--out`` rewrites its entry alone) instead of training again. The card: the feature names and
``FEATURES_VERSION``, the budget (PPO actions and imitated decisions), the training CPU seconds (this process,
evaluations excluded; the machine may have been shared), the fleet sizes and station counts of the training cells,
and the best rule of each training cell. The entry's ``checkpoint`` is the file's name beside the manifest. Into
``results/policies`` (the shipped policies, package data) the entry's controller is ``family:FAMILY``, which names
it from any folder and from the wheel; into another folder it is ``dispatch:PATH`` (the path as given), for
``mpcbench run --family-policies OUT/manifest.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

from mpcbench.atomic import write_json_atomic
from mpcbench.resources import bundled_policy_dir


def card(ck: Any) -> dict[str, Any]:
    """The manifest entry's card from a dispatch checkpoint."""
    from mpcbench.action_features import CONTEXT, FEATURES, FEATURES_VERSION
    from mpcbench.agents.dispatch import family_pool

    cfg, prog = ck.config, ck.progress
    cells = family_pool(cfg["family"], tuple(cfg["train_seeds"]))
    return {
        "features": [n for n, _ in FEATURES],
        "context": [n for n, _ in CONTEXT],
        "features_version": FEATURES_VERSION,
        "budget_actions": prog["actions"],
        "bc_decisions": prog.get("bc_decisions", 0),
        "cpu_s": round(prog["cpu_s"], 1),
        "n_agv": [min(c.n_agv for c in cells), max(c.n_agv for c in cells)],
        "stations": [min(c.n_machines for c in cells), max(c.n_machines for c in cells)],
        "best_rules": prog.get("best_rules", {}),
        "config": {
            k: cfg[k]
            for k in (
                "episodes",
                "n_envs",
                "rollout",
                "hidden",
                "bc_epochs",
                "gamma_per_s",
                "ready_first",
                "least_loaded_drops",
            )
        },  # fmt: skip
        "greedy_pph_first_cell": prog["evals"][-1][1] if prog.get("evals") else None,
        "seed": prog["seed"],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--family", required=True)
    p.add_argument("--train-seeds", default="1-4")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", metavar="KEY=VALUE")
    p.add_argument("--checkpoint", default=None, help="ship this trained checkpoint instead of training")
    p.add_argument("--out", required=True)
    args = p.parse_args()
    from mpcbench.agents import train
    from mpcbench.agents.checkpoint import load_checkpoint
    from mpcbench.agents.dispatch import Config
    from mpcbench.agents.overrides import parse_overrides
    from mpcbench.cli.train import parse_seeds

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    src = args.checkpoint
    if src is None:
        overrides = parse_overrides(Config, args.set or [])
        overrides.update(family=args.family, train_seeds=parse_seeds(args.train_seeds))
        src = train("dispatch", None, args.seed, out=out / f"{args.family}.run", **overrides).checkpoint
    ck = load_checkpoint(src)
    if ck.kind != "dispatch" or ck.config.get("family") != args.family:
        raise SystemExit(f"{src}: not a dispatch checkpoint trained on family {args.family}")
    dest = out / f"{args.family}.pt"
    if Path(src).resolve() != dest.resolve():
        shutil.copyfile(src, dest)
    manifest_path = out / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    shipped = out.resolve() == bundled_policy_dir().resolve()
    manifest[args.family] = {
        "controller": f"family:{args.family}" if shipped else f"dispatch:{dest.as_posix()}",
        "checkpoint": dest.name,
        "training_seeds": list(ck.config["train_seeds"]),
        "card": card(ck),
    }
    write_json_atomic(manifest_path, dict(sorted(manifest.items())), indent=1)
    print(json.dumps(manifest[args.family], indent=1))


if __name__ == "__main__":
    main()
