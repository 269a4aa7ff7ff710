"""``mpcbench train``: train a PPO agent on a scenario, write a checkpoint and learning curves.

    mpcbench train --agent ppo --scenario paper-set-2 --seed 0 --out runs/ppo-set2-s0 --json
    mpcbench train --agent ppo --scenario paper-set-2 --seeds 0-9 --out runs/ppo-set2 --json
    mpcbench train --agent ppo-paper --scenario paper-set-1 --seed 3 --episodes 1000 --envs 4
    mpcbench train --agent ppo --scenario paper-set-1 --resume runs/ppo-set2-s0 --episodes 300
    mpcbench evaluate --controller ppo:runs/ppo-set2-s0/checkpoint.pt --scenario paper-set-2
    mpcbench train --agent dispatch --family line-12 --train-seeds 1-8 --out runs/dispatch-line-12

``--family F --train-seeds 1-8`` (``dispatch`` only) trains one policy on the generated cells of family ``F`` for
those seeds (each in 1..999: seed 0 is the bundled test cell, seeds from 1000 on are kept for evaluation and are
refused here, exit 2); the policy then runs on every cell of any size (docs/agents-dispatch.md).

``--seeds 0-9`` (a range or a list, ``0,3,5``) trains those seeds at once in one process (stacked networks,
:mod:`mpcbench.agents.harness`), each seed's files in ``OUT/seed-<n>``, with ``--json`` one JSON object per seed
per line; a seed computes there what it computes alone (``--seed N``). A lone number is refused: ``--seeds N`` is
a count in ``run``, ``evaluate`` and ``check``.

``--set KEY=VALUE`` sets any field of the agent's ``Config`` (``--set lr=3e-4 --set hidden=64,64``), in
the grammar of :mod:`mpcbench.agents.overrides`; ``mpcbench train --help`` lists the fields with their docs and
ranges (``--agent ppo --help``: that agent's only). ``--episodes``, ``--envs``, ``--reset-every`` and
``--eval-every`` are those fields too, checked the same way: a value outside a field's range is refused before
anything is written (exit 2, naming the field, the value and the range).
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
from .common import nonnegative_int, one_of, output_folder, print_json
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


def parse_seed_list(text: str) -> tuple[int, ...]:
    """``--seeds``: ``0-9``, ``0,3,5`` or a mix (``0-4,9``) -> the seeds, each >= 0, each once; a lone integer is
    refused with a hint (``--seeds N`` is a count elsewhere)."""
    t = text.strip()
    if t.isdigit():
        n = int(t)
        raise UserError(
            f"--seeds {text!r}: expected a range or a list of seeds (0-9, 0,3,5), not a lone number: --seeds N is a "
            f"count in run, evaluate and check; for the one seed {n} use --seed {n}"
            + (f", for {n} seeds --seeds 0-{n - 1}" if n > 1 else "")
        )
    seeds: list[int] = []
    try:
        for part in t.split(","):
            lo, sep, hi = part.strip().partition("-")
            if sep and int(hi) < int(lo):
                raise ValueError
            seeds += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    except ValueError:
        raise UserError(f"--seeds {text!r}: expected seeds >= 0 as a range or a list (0-9, 0,3,5)") from None
    twice = sorted({s for s in seeds if seeds.count(s) > 1})
    if twice:
        raise UserError(f"--seeds {text!r}: seed {', '.join(map(str, twice))} given twice")
    return tuple(seeds)


def _cmd_train(args: argparse.Namespace) -> int:
    from ..agents import config_class, train, train_seeds
    from ..agents.config import check_value
    from ..agents.overrides import parse_overrides, parse_value
    from ..scenario import resolve_scenario

    cls = config_class(args.agent)
    seeds = parse_seed_list(args.seeds) if args.seeds is not None else None
    if seeds is not None and args.seed is not None:
        raise UserError("--seed and --seeds: give one (--seed N trains one seed, --seeds 0-9 several at once)")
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
    for option, key in (("episodes", "episodes"), ("envs", "n_envs"), ("reset_every", "reset_every"),
                        ("eval_every", "eval_every")):  # fmt: skip
        text = getattr(args, option)
        if text is not None:
            try:
                overrides[key] = check_value(cls, key, parse_value(cls, key, text))
            except ValueError as e:
                raise UserError(f"--{option.replace('_', '-')} {text}: {e}") from None
    overrides.update(parse_overrides(cls, args.set or []))
    resume: Any = args.resume
    if args.resume is not None:
        rp = Path(args.resume)
        batch = sorted(rp.glob("seed-*/checkpoint.pt")) if rp.is_dir() and not (rp / "checkpoint.pt").exists() else []
        if seeds is not None:
            batch = [rp / f"seed-{s}" / "checkpoint.pt" for s in seeds]
        if batch:
            resume = batch
        out = Path(args.out) if args.out else (rp if rp.is_dir() else rp.parent)
    else:
        tag = f"s{args.seed or 0}" if seeds is None else f"seeds{args.seeds.replace(',', '_')}"
        out = Path(args.out) if args.out else Path("runs") / f"{args.agent}-{name}-{tag}"
    output_folder(out, "--out")
    started = time.time()
    progress = not args.quiet
    try:
        if isinstance(resume, list):
            results = train_seeds(args.agent, sc, [], out=out, resume=resume, progress=progress, **overrides)
        elif seeds is not None:
            results = train_seeds(args.agent, sc, seeds, out=out, progress=progress, **overrides)
        else:
            results = [train(args.agent, sc, args.seed or 0, out=out, resume=resume, progress=progress, **overrides)]
    except (FileNotFoundError, ValueError) as e:
        raise UserError(str(e)) from None
    except KeyboardInterrupt:
        raise Interrupted(*train_interrupted_lines(out, args.argv, started)) from None
    for res in results:
        if args.json:
            print_json(res.to_dict())
            continue
        print(
            f"{res.kind} on {res.scenario}, seed {res.seed}: greedy {res.pph:.1f} PPH from the empty cell after "
            f"{res.actions} actions ({res.episodes} episodes{', converged' if res.converged else ''}), "
            f"{res.train_s:.1f} s training ({res.cpu_s:.1f} s CPU), {res.wall_s:.1f} s with evaluations"
            + (f" (seeds {', '.join(map(str, res.batch_seeds))} trained together)" if len(res.batch_seeds) > 1 else "")
        )
        where = Path(res.checkpoint).parent if res.checkpoint else out
        print(f"  checkpoint {res.checkpoint}; learning curves in {where}/curve_env*.csv, evals.csv")
    return 0


def _config_fields_help(kinds: Sequence[str]) -> str:
    """The help section listing every ``Config`` field of each agent kind: name, type, default, doc."""
    from ..agents import config_class
    from ..agents.config import range_text
    from ..agents.overrides import field_docs, type_name

    parts = []
    for kind in kinds:
        cls = config_class(kind)
        docs, defaults = field_docs(cls), cls()
        lines = [f"Config fields of --agent {kind} (--set KEY=VALUE):"]
        for f in dataclasses.fields(cls):
            rng = range_text(cls, f.name)
            kind_text = type_name(cls, f.name) + (f"; {rng}" if rng else "")
            lines.append(f"  {f.name} = {getattr(defaults, f.name)!r}  [{kind_text}]")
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
    p.add_argument("--seed", type=nonnegative_int, default=None, help="the one seed to train (default 0)")
    p.add_argument(
        "--seeds",
        default=None,
        help="several seeds at once, in one process: a range or a list (0-9, 0,3,5); files in OUT/seed-<n>",
    )
    p.add_argument("--episodes", default=None, help="the episodes field: updates (paper: 1000 x 4 envs x 100 actions)")
    p.add_argument("--envs", default=None, help="the n_envs field: parallel environments per seed")
    p.add_argument("--reset-every", default=None, help="the reset_every field: restart each env every K of its steps")
    p.add_argument("--eval-every", default=None, help="the eval_every field: greedy PPH every this many actions")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="any Config field (repeatable; listed below)")
    p.add_argument("--out", default=None, help="output folder (default runs/AGENT-SCENARIO-sSEED)")
    p.add_argument(
        "--resume", default=None, help="continue from a checkpoint (file or folder; a --seeds folder: all its seeds)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print one JSON object per seed, one per line, last")
    p.set_defaults(func=_cmd_train)
