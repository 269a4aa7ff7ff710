"""``mpcbench policies``: the shipped family policies (``family:NAME``) with their cards."""

from __future__ import annotations

import argparse
from typing import Any

from ..errors import UserError
from .common import print_json

__all__ = ["register"]

WIDTH = 100  # characters of a card's value shown; the rest: --json


def seeds_text(seeds: tuple[int, ...]) -> str:
    """``(1, 2, 3, 5)`` -> ``1-3, 5``."""
    runs: list[list[int]] = []
    for s in sorted(seeds):
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ", ".join(f"{a}-{b}" if b > a else str(a) for a, b in runs)


def value_text(value: Any) -> str:
    """A card's value on one line: a mapping as ``key value`` pairs, a list comma-separated, cut at :data:`WIDTH`
    with how many items there are."""
    if isinstance(value, dict):  # e.g. each training cell's best rule: "line-12-seed1 fifo 49.0"
        text = ", ".join(
            f"{k} {' '.join(map(str, v)) if isinstance(v, list | tuple) else value_text(v)}" for k, v in value.items()
        )
    elif isinstance(value, list | tuple):
        text = ", ".join(map(str, value))
    else:
        text = str(value)
    n = len(value) if isinstance(value, dict | list | tuple) else 0
    return text if len(text) <= WIDTH else f"{text[: WIDTH - 3]}... ({n} in all)"


def _cmd_policies(args: argparse.Namespace) -> int:
    from ..shipped_policies import shipped_policies

    try:
        policies = shipped_policies()
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.json:
        print_json(
            {
                "policies": [
                    {
                        "name": p.name,
                        "controller": p.controller,
                        "checkpoint": str(p.checkpoint),
                        "training_seeds": list(p.training_seeds),
                        "card": p.card,
                    }
                    for p in policies
                ]
            }
        )
        return 0
    for i, p in enumerate(policies):
        if i:
            print()
        print(f"{p.controller}  (dispatch; trained on {p.name} seeds {seeds_text(p.training_seeds)})")
        print(f"  checkpoint {p.checkpoint}")
        width = max((len(k) for k in p.card), default=0)
        for key, value in p.card.items():
            print(f"  {key:<{width}}  {value_text(value)}")
    print(
        "\n--controller family:NAME scores one (`mpcbench evaluate --controller family:line-12 --scenario line-12-seed0`);"
        " `mpcbench run` evaluates each on the bundled cells of its family"
    )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "policies",
        help="the shipped family policies (--controller family:NAME) and their cards",
        description="List the family policies that come with the package: the controller that names each "
        "(family:NAME), its checkpoint, the family seeds it trained on, and its card (features, budget, CPU "
        "seconds, the stations and fleets of its training cells, their best rules, its Config).",
    )
    p.add_argument("--json", action="store_true", help="every policy with its whole card, as one JSON object")
    p.set_defaults(func=_cmd_policies)
