"""The ``mpcbench`` command line: the one layer that parses arguments.

Each subcommand is a module of this package with ``register(subparsers)``, which adds
its parser and sets ``func`` to a handler ``func(args) -> int``; the library modules it
calls take typed arguments and know nothing of argparse. Errors a user can fix
(:class:`mpcbench.errors.UserError`: a bad scenario file, an unknown controller, an invalid
action in a sequence) are printed as one line, without a traceback, with exit status 2.
"""

from __future__ import annotations

import argparse
import sys

from ..errors import UserError
from . import cell, check, evaluate, run, solve, train

__all__ = ["build_parser", "main"]

COMMANDS = (cell, evaluate, solve, train, run, check)


def build_parser() -> argparse.ArgumentParser:
    """The ``mpcbench`` parser with every subcommand."""
    parser = argparse.ArgumentParser(prog="mpcbench", description="Benchmark suite for modular production control.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one ``mpcbench`` command; returns its exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"mpcbench: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mpcbench: interrupted", file=sys.stderr)
        return 130
