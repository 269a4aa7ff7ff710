"""``mpcbench train``: train a PPO agent on a scenario, write a checkpoint and learning curves.

    mpcbench train --agent ppo --scenario paper-set-2 --seed 0 --out runs/ppo-set2-s0 --json
    mpcbench train --agent ppo-paper --scenario paper-set-1 --seed 3 --episodes 1000 --envs 4
    mpcbench train --agent ppo --scenario paper-set-1 --resume runs/ppo-set2-s0 --episodes 300
    mpcbench evaluate --controller ppo:runs/ppo-set2-s0/checkpoint.pt --scenario paper-set-2

``--set key=value`` sets any field of the agent's ``Config`` (``--set lr=3e-4 --set hidden=64,64``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import typing
from pathlib import Path
from typing import Any

from ..errors import UserError

__all__ = ["register"]


def _parse_value(cls: type, key: str, text: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if key not in fields:
        raise UserError(f"--set {key}: not a field of {cls.__module__}.Config ({', '.join(fields)})")
    hints = typing.get_type_hints(cls)
    t = hints[key]
    s = str(t)
    if text.lower() in ("none", "null") and "None" in s:
        return None
    if t is bool:
        return text.lower() in ("1", "true", "yes", "on")
    if "tuple" in s:
        return tuple(int(x) for x in text.split(",") if x)
    if t is int:
        return int(float(text))
    if "float" in s:
        return float(text)
    return text


def _cmd_train(args: argparse.Namespace) -> int:
    from ..agents import config_class, train
    from ..scenario import resolve_scenario

    sc = resolve_scenario(args.scenario)
    cls = config_class(args.agent)
    overrides: dict[str, Any] = {}
    if args.episodes is not None:
        overrides["episodes"] = args.episodes
    if args.envs is not None:
        overrides["n_envs"] = args.envs
    if args.reset_every is not None:
        overrides["reset_every"] = args.reset_every
    if args.eval_every is not None:
        overrides["eval_every"] = args.eval_every
    for item in args.set or []:
        key, sep, val = item.partition("=")
        if not sep:
            raise UserError(f"--set {item!r}: expected key=value")
        overrides[key.strip().replace("-", "_")] = _parse_value(cls, key.strip().replace("-", "_"), val.strip())
    if args.resume is not None:
        rp = Path(args.resume)
        out = Path(args.out) if args.out else (rp if rp.is_dir() else rp.parent)
    else:
        out = Path(args.out) if args.out else Path("runs") / f"{args.agent}-{sc.name}-s{args.seed}"
    try:
        res = train(args.agent, sc, args.seed, out=out, resume=args.resume, progress=not args.quiet, **overrides)
    except (FileNotFoundError, ValueError) as e:
        raise UserError(str(e)) from None
    if args.json:
        print(json.dumps(res.to_dict()))
    else:
        print(
            f"{res.kind} on {res.scenario}, seed {res.seed}: greedy {res.pph:.1f} PPH from the empty cell after "
            f"{res.actions} actions ({res.episodes} episodes{', converged' if res.converged else ''}), "
            f"{res.train_s:.1f} s training ({res.cpu_s:.1f} s CPU), {res.wall_s:.1f} s with evaluations"
        )
        print(f"  checkpoint {res.checkpoint}; learning curves in {out}/curve_env*.csv, evals.csv")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a PPO agent (ppo or ppo-paper) on a scenario")
    p.add_argument("--agent", required=True, choices=("ppo", "ppo-paper"))
    p.add_argument("--scenario", required=True, help="bundled name or path to a .toml file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=None, help="updates (paper: 1000 x 4 envs x 100 actions)")
    p.add_argument("--envs", type=int, default=None, help="parallel environments")
    p.add_argument("--reset-every", type=int, default=None, help="restart each env from the empty cell every K steps")
    p.add_argument("--eval-every", type=int, default=None, help="greedy PPH every this many actions (0: at the end)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="any Config field (repeatable)")
    p.add_argument("--out", default=None, help="output folder (default runs/AGENT-SCENARIO-sSEED)")
    p.add_argument("--resume", default=None, help="continue from a checkpoint (file or folder)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=_cmd_train)
