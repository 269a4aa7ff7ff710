"""``mpcbench train``: train a PPO agent on a scenario, write a checkpoint and learning curves.

    mpcbench train --agent ppo --scenario paper-set-2 --seed 0 --out runs/ppo-set2-s0 --json
    mpcbench train --agent ppo-paper --scenario paper-set-1 --seed 3 --episodes 1000 --envs 4
    mpcbench train --agent ppo --scenario paper-set-1 --resume runs/ppo-set2-s0 --episodes 300
    mpcbench evaluate --controller ppo:runs/ppo-set2-s0/checkpoint.pt --scenario paper-set-2
    mpcbench train --agent dispatch --family line-12 --train-seeds 1-8 --out runs/dispatch-line-12

``--family F --train-seeds 1-8`` (``dispatch`` only) trains one policy on the generated cells of family ``F`` for
those seeds (each in 1..999: seed 0 is the bundled test cell, seeds from 1000 on are kept for evaluation and are
refused here, exit 2); the policy then runs on every cell of any size (docs/agents-dispatch.md).

``--set KEY=VALUE`` sets any field of the agent's ``Config`` (``--set lr=3e-4 --set hidden=64,64``), in
the grammar of :mod:`mpcbench.agents.overrides`; ``mpcbench train --help`` lists the fields with their docs
(``--agent ppo --help``: that agent's only).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..controllers import FAMILY_AGENTS, LEARNED
from ..errors import UserError
from .common import nonnegative_int, one_of, output_folder, positive_int, print_json
from .interrupt import Interrupted, train_interrupted_lines

__all__ = ["register"]

AGENTS = (*LEARNED, *FAMILY_AGENTS)


def parse_seeds(text: str) -> tuple[int, ...]:
    """``1-8`` or ``1,3,5`` or a mix (``1-4,9``) -> the training seeds, each in 1..999 (else a UserError)."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            seeds += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    except ValueError:
        raise UserError(f"--train-seeds {text!r}: expected seeds such as 1-8 or 1,3,5") from None
    bad = [s for s in seeds if not 1 <= s <= 999]
    if bad or not seeds:
        raise UserError(
            f"--train-seeds {text!r}: expected training seeds in 1..999 (seed 0 is the bundled test cell, "
            f"seeds >= 1000 are reserved for evaluation); got {bad or 'none'}"
        )
    return tuple(dict.fromkeys(seeds))


def _cmd_train(args: argparse.Namespace) -> int:
    from ..agents import config_class, train
    from ..agents.overrides import parse_overrides
    from ..scenario import resolve_scenario

    cls = config_class(args.agent)
    overrides: dict[str, Any] = {}
    if args.family is not None:
        if args.agent not in FAMILY_AGENTS:
            raise UserError(f"--family: only for --agent {', '.join(FAMILY_AGENTS)}, not {args.agent}")
        from ..families import FAMILIES

        if args.family not in FAMILIES:
            raise UserError(f"--family {args.family!r}: expected one of {', '.join(FAMILIES)}")
        if args.train_seeds is None:
            raise UserError("--family needs --train-seeds (seeds in 1..999, e.g. 1-8)")
        overrides["family"] = args.family
        overrides["train_seeds"] = parse_seeds(args.train_seeds)
        sc = None
        name = args.family
    elif args.scenario is None:
        raise UserError("--scenario: expected a bundled name or a .toml file (or --family for --agent dispatch)")
    else:
        sc = resolve_scenario(args.scenario)
        name = sc.name
    if args.episodes is not None:
        overrides["episodes"] = args.episodes
    if args.envs is not None:
        overrides["n_envs"] = args.envs
    if args.reset_every is not None:
        overrides["reset_every"] = args.reset_every
    if args.eval_every is not None:
        overrides["eval_every"] = args.eval_every
    overrides.update(parse_overrides(cls, args.set or []))
    if args.resume is not None:
        rp = Path(args.resume)
        out = Path(args.out) if args.out else (rp if rp.is_dir() else rp.parent)
    else:
        out = Path(args.out) if args.out else Path("runs") / f"{args.agent}-{name}-s{args.seed}"
    output_folder(out, "--out")
    started = time.time()
    try:
        res = train(args.agent, sc, args.seed, out=out, resume=args.resume, progress=not args.quiet, **overrides)
    except (FileNotFoundError, ValueError) as e:
        raise UserError(str(e)) from None
    except KeyboardInterrupt:
        raise Interrupted(*train_interrupted_lines(out, args.argv, started)) from None
    if args.json:
        print_json(res.to_dict())
    else:
        print(
            f"{res.kind} on {res.scenario}, seed {res.seed}: greedy {res.pph:.1f} PPH from the empty cell after "
            f"{res.actions} actions ({res.episodes} episodes{', converged' if res.converged else ''}), "
            f"{res.train_s:.1f} s training ({res.cpu_s:.1f} s CPU), {res.wall_s:.1f} s with evaluations"
        )
        print(f"  checkpoint {res.checkpoint}; learning curves in {out}/curve_env*.csv, evals.csv")
    return 0


def _config_fields_help(kinds: Sequence[str]) -> str:
    """The help section listing every ``Config`` field of each agent kind: name, type, default, doc."""
    from ..agents import config_class
    from ..agents.overrides import field_docs, type_name

    parts = []
    for kind in kinds:
        cls = config_class(kind)
        docs, defaults = field_docs(cls), cls()
        lines = [f"Config fields of --agent {kind} (--set KEY=VALUE):"]
        for f in dataclasses.fields(cls):
            lines.append(f"  {f.name} = {getattr(defaults, f.name)!r}  [{type_name(cls, f.name)}]")
            lines.append(f"      {docs[f.name]}")
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


class _HelpWithConfigs(argparse.Action):
    """``-h/--help``: the usual help, then the Config fields (imported only now: the agents need torch)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS, **kwargs: Any):
        super().__init__(option_strings, dest=dest, default=argparse.SUPPRESS, nargs=0, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, *_: Any) -> None:
        kind = getattr(namespace, "agent", None)
        parser.epilog = _config_fields_help([kind] if kind else AGENTS)
        parser.print_help()
        parser.exit()


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train a PPO agent (ppo, ppo-paper or dispatch) on a scenario or a family",
        description="Train a PPO agent; --set changes any field of its Config (listed below).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        add_help=False,
    )
    p.add_argument("-h", "--help", action=_HelpWithConfigs, help="show this help and the Config fields, then exit")
    p.add_argument("--agent", required=True, type=one_of(AGENTS, "agent"), metavar="{" + ",".join(AGENTS) + "}")
    p.add_argument("--scenario", default=None, help="bundled name or path to a .toml file")
    p.add_argument("--family", default=None, help="dispatch: train on generated cells of this family (line-12, ...)")
    p.add_argument("--train-seeds", default=None, help="with --family: training seeds in 1..999 (1-8 or 1,3,5)")
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--episodes", type=positive_int, default=None, help="updates (paper: 1000 x 4 envs x 100 actions)")
    p.add_argument("--envs", type=positive_int, default=None, help="parallel environments")
    p.add_argument(
        "--reset-every", type=nonnegative_int, default=None, help="restart each env from the empty cell every K steps"
    )
    p.add_argument(
        "--eval-every", type=nonnegative_int, default=None, help="greedy PPH every this many actions (0: at the end)"
    )
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="any Config field (repeatable; listed below)")
    p.add_argument("--out", default=None, help="output folder (default runs/AGENT-SCENARIO-sSEED)")
    p.add_argument("--resume", default=None, help="continue from a checkpoint (file or folder)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=_cmd_train)
