"""The errors a user can fix, in one leaf module that every layer may import.

Each is printed by the command line as one line, without a traceback, with exit status 2
(``docs/agents.md`` lists the exit codes). Library callers catch them by class; the command
line catches :class:`UserError`, their common base.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from typing import Any

__all__ = ["CheckError", "CheckpointError", "ExecutorUnavailable", "ScenarioError", "UserError", "did_you_mean"]


def did_you_mean(word: str, names: Iterable[str]) -> str:
    """``"; did you mean 'x'?"`` naming the closest of ``names`` (:func:`difflib.get_close_matches`, case ignored:
    ``FIFO`` gets ``fifo``), or ``""``."""
    folded: dict[str, str] = {}
    for n in names:
        if n != word:
            folded.setdefault(n.lower(), n)
    close = [folded[c] for c in difflib.get_close_matches(word.lower(), list(folded), n=3)]
    return f"; did you mean {' or '.join(map(repr, close))}?" if close else ""


class UserError(Exception):
    """An error the user can fix; printed as one line, exit status 2."""


class ScenarioError(UserError, ValueError):
    """A scenario file is wrong: names the file, the field and what was expected."""

    def __init__(self, file: str, field: str, expected: str, got: Any = None, *, has_got: bool = True):
        self.file, self.field, self.expected = file, field, expected
        msg = f"{file}: {field}: expected {expected}"
        if has_got:
            msg += f", got {got!r}"
        super().__init__(msg)


class CheckError(UserError, ValueError):
    """``mpcbench check`` was asked something it cannot do (a bad ratio, no scenarios, an agent that fails to load)."""


class CheckpointError(UserError, ValueError):
    """A checkpoint file is not one this suite can load as data (names the file and what was expected)."""


class ExecutorUnavailable(UserError, RuntimeError):
    """The executor asked for cannot run here (Ray not installed, no cluster at the address)."""
