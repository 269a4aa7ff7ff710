"""The ``mpcbench`` command line: the one layer that parses arguments.

Each subcommand is a module of this package with ``register(subparsers)``, which adds
its parser and sets ``func`` to a handler ``func(args) -> int``; the library modules it
calls take typed arguments and know nothing of argparse. Every command module is imported
to build the parser (so that ``--help`` is complete), so a command module imports at its top
only what its argument definitions need; the heavy parts (the sweep and its scoring protocol,
torch, OR-Tools, pandas, matplotlib) are imported inside the handlers: ``mpcbench list``
loads none of them (tests/test_cli_output.py). Errors a user can fix
(:class:`mpcbench.errors.UserError`: a bad scenario file, an unknown controller, an invalid
action in a sequence) are printed as one line, without a traceback, with exit status 2, like
argparse's own usage errors (a bad number, an unknown option: one line too, :class:`Parser`), which :func:`main`
returns too.

Output into a closed pipe (``mpcbench list | head``) ends quietly: no traceback, exit status 141,
the status a shell reports for a process that SIGPIPE ended (``set -o pipefail`` scripts see what
they would see from ``cat``).

Exit codes (docs/agents.md, "Exit codes"):

=====  ==================================================================================
0      done (``check``: every scenario passed)
1      a check failed (``check`` below ``--min-ratio`` or in error; ``run`` a failed job;
       ``solve`` a replay mismatch)
2      bad input: a usage error or a :class:`~mpcbench.errors.UserError`, one line on stderr
130    interrupted (``KeyboardInterrupt``): what was kept and how to resume, on stderr (:mod:`.interrupt`)
141    the output pipe was closed (:data:`CLOSED_PIPE`)
=====  ==================================================================================

Every ``--json`` output printed through :func:`mpcbench.cli.common.print_json` carries an integer
``schema_version`` (:data:`mpcbench.cli.common.SCHEMA_VERSION`).
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
from typing import NoReturn

from ..errors import UserError
from . import cell, check, evaluate, policies, run, solve, train
from .interrupt import Interrupted, interrupted_lines

__all__ = ["build_parser", "console", "main"]

COMMANDS = (cell, policies, evaluate, solve, train, run, check)
CLOSED_PIPE = 141  # 128 + SIGPIPE


class Parser(argparse.ArgumentParser):
    """argparse's parser whose usage errors are one line, as every other bad input of the command line (the usage
    itself is one ``--help`` away); the subcommands' parsers are of this class too."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``mpcbench`` parser with every subcommand."""
    parser = Parser(prog="mpcbench", description="Benchmark suite for modular production control.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one ``mpcbench`` command; returns its exit status."""
    try:
        return _run(argv)
    except BrokenPipeError:
        # the Python docs' recipe: stdout onto devnull, so that the flush at exit cannot raise again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return CLOSED_PIPE


def console() -> int:
    """The ``mpcbench`` command (and ``python -m mpcbench.cli``): :func:`main`; after Ctrl-C the process then ends
    without the interpreter's last garbage collection of all that the command built (seconds after a training
    run, on a busy machine), so that it answers at once. Nothing is lost: what it kept is on disk already."""
    status = main()
    if status == 130:
        gc.freeze()  # the final collection skips every object that exists now
    return status


def _run(argv: list[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2), already printed by argparse
        return e.code if isinstance(e.code, int) else int(e.code is not None)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # for a command that says how to resume itself
    try:
        status = int(args.func(args) or 0)
        sys.stdout.flush()
        return status
    except UserError as e:
        print(f"mpcbench: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        sys.stdout.flush()
        lines = e.lines if isinstance(e, Interrupted) else interrupted_lines(args.command)
        for line in lines:
            print(line, file=sys.stderr, flush=True)
        return 130
