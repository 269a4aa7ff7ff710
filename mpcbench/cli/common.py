"""What every subcommand shares: list options, checked numbers and names, printing JSON.

* :class:`ListOption`, the action of every option (and positional) that takes a list: values separated by
  spaces, commas or both (``--controllers fifo,nearest random``), never split inside brackets, so that an
  agent spec ``ppo[hidden=64,64;lr=1e-3]`` stays one value (:func:`split_list`).
* ``type=`` functions that refuse a nonsensical number before anything runs, with argparse's one-line
  message naming the option and exit status 2: :func:`positive_int`, :func:`nonnegative_int`,
  :func:`positive_float`, :func:`min_ratio`; and :func:`one_of` for a name from a fixed set, which
  suggests the closest names when one is misspelled.
* :func:`output_file`, :func:`output_folder`: an output path refused before any work when it cannot be written.
* :func:`print_json`: every command's JSON, one object on one line with its ``schema_version``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from ..errors import UserError, did_you_mean

__all__ = [
    "SCHEMA_VERSION",
    "ListOption",
    "min_ratio",
    "nonnegative_int",
    "one_of",
    "output_file",
    "output_folder",
    "positive_float",
    "positive_int",
    "print_json",
    "split_list",
]


SCHEMA_VERSION = 3  # of every command's JSON; 2: ``reference``, ``reference_pph``, ``pct_of_reference``, ...; 3: solve's result in layout 2 (the reference at the top, each stage nested)


def print_json(obj: Any) -> None:
    """One JSON object on one line (``default=str`` for paths and enums), with the ``schema_version`` of
    every command's JSON (:data:`SCHEMA_VERSION`) first; a list is printed as it is."""
    if isinstance(obj, dict):
        obj = {"schema_version": SCHEMA_VERSION, **obj}
    print(json.dumps(obj, indent=None, default=str))


# -- lists ----------------------------------------------------------------------------
def split_list(values: str | Iterable[str]) -> list[str]:
    """The items of a list option: each value split at the commas outside brackets, blanks dropped.

    ``["fifo,nearest", "random"]`` -> ``["fifo", "nearest", "random"]``;
    ``["ppo[hidden=64,64;lr=1e-3],fifo"]`` -> ``["ppo[hidden=64,64;lr=1e-3]", "fifo"]``.
    """
    items: list[str] = []
    for value in [values] if isinstance(values, str) else values:
        depth, start = 0, 0
        for i, ch in enumerate(value):
            if ch == "[":
                depth += 1
            elif ch == "]":
                depth = max(0, depth - 1)
            elif ch == "," and depth == 0:
                items.append(value[start:i])
                start = i + 1
        items.append(value[start:])
    return [s.strip() for s in items if s.strip()]


class ListOption(argparse.Action):
    """Store the values of a ``nargs="+"``/``"*"`` option as one list (:func:`split_list`)."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        setattr(namespace, self.dest, split_list([] if values is None else values))


# -- numbers ----------------------------------------------------------------------------
def _number(text: str, kind: Callable[[str], Any], ok: Callable[[Any], bool], expected: str) -> Any:
    try:
        value = kind(text)
    except ValueError:
        value = None
    if value is None or (isinstance(value, float) and not math.isfinite(value)) or not ok(value):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1 (seeds, episodes, environments, workers, K)."""
    return _number(text, int, lambda v: v >= 1, "an integer >= 1")


def nonnegative_int(text: str) -> int:
    """An integer >= 0 (a random seed, a step count where 0 means off)."""
    return _number(text, int, lambda v: v >= 0, "an integer >= 0")


def positive_float(text: str) -> float:
    """A finite number > 0 (a time limit in seconds)."""
    return _number(text, float, lambda v: v > 0, "a number > 0")


def min_ratio(text: str) -> float:
    """``check --min-ratio``: PPH / optimum in (0, 1]; above 1 no agent can pass on a proven optimum."""
    return _number(text, float, lambda v: 0 < v <= 1, "min_ratio in (0, 1] (PPH / optimum)")


# -- output paths -----------------------------------------------------------------------------------------------
def _nearest_existing(p: Path) -> Path:
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _writable_under(p: Path, option: str, shown: str) -> None:
    """The nearest existing folder above ``p`` must be a folder this process may write in (folders below it are made
    when the output is written)."""
    base = _nearest_existing(p.parent)
    if not base.is_dir():
        raise UserError(f"{option} {shown}: cannot write there: {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise UserError(f"{option} {shown}: cannot write there: the folder {base} is not writable")


def output_file(path: str | os.PathLike[str], option: str) -> Path:
    """An output file (``--out``, ``--cycle-out``, ``--junit`` ...), refused before any work when it cannot be
    written: a folder, or a path under a file or in a folder one may not write."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{option} {path}: expected a file to write, but it is a folder")
    _writable_under(p, option, str(path))
    return p


def output_folder(path: str | os.PathLike[str], option: str) -> Path:
    """An output folder (a results store, a training run's folder), refused before any work when it cannot be
    written: a file, or a path under a file or in a folder one may not write (a missing folder is made later)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{option} {path}: expected a folder, but it is a file")
    if p.is_dir():
        if not os.access(p, os.W_OK | os.X_OK):
            raise UserError(f"{option} {path}: cannot write there: the folder is not writable")
        return p
    _writable_under(p, option, str(path))
    return p


# -- names ------------------------------------------------------------------------------
def one_of(names: Iterable[str], what: str) -> Callable[[str], str]:
    """A ``type=`` function accepting one of ``names``; a misspelled one gets "did you mean" (difflib)."""
    allowed = tuple(names)

    def check(text: str) -> str:
        if text in allowed:
            return text
        raise argparse.ArgumentTypeError(
            f"unknown {what} {text!r}{did_you_mean(text, allowed)} (expected one of {', '.join(allowed)})"
        )

    check.__name__ = what
    return check
