"""What every PPO variant's ``Config`` has, and the check of every field where it is declared.

Each field of an agent's ``Config`` is declared once, with its default, its range and its doc (the comment on
its line, read by :func:`mpcbench.agents.overrides.field_docs`)::

    episodes: int = param(200, ">= 1")  # number of updates

:func:`param`'s range is one of ``">= 1"``, ``"> 0"``, ``"[0, 1]"``, ``"(0, 1)"`` (any interval, ``inf`` allowed
as a bound), ``"finite"``, ``"each >= 1"`` (a tuple's elements, at least one; ``"each [1, 999] or empty"``: none
allowed), or a tuple of allowed strings; ``Optional``
fields also take ``None``. :class:`TrainConfig` holds the fields every agent has (budget, environments,
rollout, epochs, step size, clip, rewards, restarts, evaluation and checkpoint cadence); an agent that wants
another default redeclares the field with :func:`redefault` (its range and doc stay the base's).

Every ``Config`` checks itself when it is made (``__post_init__``), so ``train(..., episodes=0)``, ``--set
episodes=0``, ``--episodes 0`` and a resumed run's config are refused the same way, before anything is written:
:class:`ConfigError` names the field, the value and the range. No torch here (the CLI's help reads it).
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass
from typing import Any

from ..env_options import EnvOptions
from ..errors import UserError

__all__ = ["ConfigError", "Range", "TrainConfig", "check_value", "param", "range_text", "redefault"]


class ConfigError(UserError, ValueError):
    """A ``Config`` field has a value outside its range (names the field, the value and the range)."""


@dataclass(frozen=True)
class Range:
    """The values a field may take: an interval (``lo``/``hi``, open or closed, None for unbounded), a set of
    strings (``choices``) or, for a tuple, an interval for each element (``each``); ``optional``: None too."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    each: bool = False
    finite: bool = True
    empty_ok: bool = False  # a tuple may be empty

    def admits(self, v: Any) -> bool:
        if self.choices:
            return v in self.choices
        if self.each:
            return (len(v) > 0 or self.empty_ok) and all(self._number(x) for x in v)
        return self._number(v)

    def _number(self, v: Any) -> bool:
        if self.finite and not math.isfinite(v):
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return not (self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi))

    def text(self) -> str:
        """The range in words: ``>= 1``, ``in (0, 1]``, ``one of 'mean', 'each'``, ``each >= 1``."""
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.lo is not None and self.hi is not None:
            t = f"in {'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}{')' if self.hi_open else ']'}"
        elif self.lo is not None:
            t = f"{'>' if self.lo_open else '>='} {_num(self.lo)}"
        elif self.hi is not None:
            t = f"{'<' if self.hi_open else '<='} {_num(self.hi)}"
        else:
            t = "finite"
        if self.each:
            return f"each {t}, or none" if self.empty_ok else f"at least one, each {t}"
        return t


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(x)


_INTERVAL = re.compile(r"^([\[(])\s*([-+0-9.e]+|-inf)\s*,\s*([-+0-9.e]+|inf)\s*([\])])$")
_BOUND = re.compile(r"^(>=|>|<=|<)\s*([-+0-9.e]+)$")


def parse_range(text: str | tuple[str, ...]) -> Range:
    """A :class:`Range` from its short text (module docstring)."""
    if isinstance(text, tuple):
        return Range(choices=text)
    t = text.strip()
    each = t.startswith("each ")
    if each:
        t = t[5:].strip()
    empty_ok = t.endswith(" or empty")
    if empty_ok:
        t = t[: -len(" or empty")].strip()
    if t == "finite":
        return Range(each=each, empty_ok=empty_ok)
    m = _BOUND.match(t)
    if m:
        op, x = m.group(1), float(m.group(2))
        if op.startswith(">"):
            return Range(lo=x, lo_open=op == ">", each=each, empty_ok=empty_ok)
        return Range(hi=x, hi_open=op == "<", each=each, empty_ok=empty_ok)
    m = _INTERVAL.match(t)
    if m:
        lo, hi = float(m.group(2)), float(m.group(3))
        return Range(
            lo=None if math.isinf(lo) else lo,
            hi=None if math.isinf(hi) else hi,
            lo_open=m.group(1) == "(",
            hi_open=m.group(4) == ")",
            each=each,
            empty_ok=empty_ok,
        )
    raise ValueError(f"not a range: {text!r}")


def param(default: Any, allowed: str | tuple[str, ...]) -> Any:
    """A dataclass field with its default and its range (``allowed``, :func:`parse_range`); tuples are defaults
    too (a ``default_factory`` is made for them)."""
    rng = parse_range(allowed)
    if isinstance(default, (list, dict, set)):
        raise TypeError("param: a mutable default; use a tuple")
    return dataclasses.field(default=default, metadata={"range": rng})


def redefault(base: type, name: str, default: Any) -> Any:
    """Field ``name`` of dataclass ``base`` with another default, its range (and doc) kept: an agent's own
    default for a field of :class:`TrainConfig`."""
    f = {f.name: f for f in dataclasses.fields(base)}[name]
    return dataclasses.field(default=default, metadata=f.metadata)


def range_of(cls: type, name: str) -> Range | None:
    """The :class:`Range` declared for field ``name`` of ``cls`` (None: no range, e.g. a bool)."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    return f.metadata.get("range")


def range_text(cls: type, name: str) -> str:
    """Field ``name``'s range in words, ``or none`` when it may be None (``""`` when it has none)."""
    rng = range_of(cls, name)
    hint = typing.get_type_hints(cls)[name]
    optional = typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint)
    text = rng.text() if rng is not None else ""
    return f"{text} or none" if optional and text else text


@dataclass
class TrainConfig:
    """The fields every PPO variant of the suite has (each agent's ``Config`` adds its own and may redefault these).

    The budget is ``episodes x n_envs x rollout`` actions per seed.
    """

    episodes: int = param(200, ">= 1")  # number of updates (rollouts of n_envs x rollout actions)
    n_envs: int = param(8, ">= 1")  # parallel environments, each continuing from its last state
    rollout: int = param(250, ">= 1")  # steps per environment per update
    epochs: int = param(4, ">= 1")  # passes over each rollout (ppo-paper: one full-batch step each)
    lr: float = param(1e-3, "> 0")  # Adam step size (at the start, when it is annealed)
    clip: float = param(0.05, "> 0")  # surrogate clipping epsilon
    r_bonus: float = param(100.0, "finite")  # reward for each product dropped at the sink
    r_punish: float = param(-100.0, "finite")  # reward of an invalid action (which changes nothing)
    reset_every: int = param(
        500, ">= 0"
    )  # restart each env from the empty cell every this many of its steps (0: never)
    eval_every: int = param(
        20000, ">= 0"
    )  # greedy PPH from the empty cell every this many actions (0: only at the end)
    checkpoint_every: int = param(20, ">= 0")  # write the checkpoint every this many updates (and at the end)

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            setattr(self, f.name, _checked(type(self), f, hints[f.name], getattr(self, f.name)))
        self.check()

    def check(self) -> None:
        """Checks that involve several fields (an agent's ``Config`` adds its own); raises :class:`ConfigError`."""

    def refuse(self, name: str, expected: str) -> ConfigError:
        """The :class:`ConfigError` of field ``name``'s present value (for :meth:`check`)."""
        return ConfigError(f"{name}={getattr(self, name)!r}: expected {expected} ({_where(type(self))})")

    def env_options(self) -> EnvOptions:
        """The observation and mask options every environment of this agent is built with (and recorded with)."""
        return EnvOptions()

    @property
    def batch(self) -> int:
        """Actions per update and seed: ``n_envs x rollout``."""
        return self.n_envs * self.rollout


def check_value(cls: type, name: str, value: Any) -> Any:
    """``value`` as field ``name`` of the config class ``cls`` holds it, checked as the constructor checks it
    (its type and range); :class:`ConfigError` when it is refused. For a caller that names the value itself, as
    the CLI's ``--envs`` does."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    return _checked(cls, f, typing.get_type_hints(cls)[name], value)


def _where(cls: type) -> str:
    return f"a field of {cls.__module__}.{cls.__qualname__}"


def _checked(cls: type, f: dataclasses.Field, hint: Any, v: Any) -> Any:
    """``v`` as field ``f``'s type (an int for a float field becomes a float, a list for a tuple a tuple), or a
    :class:`ConfigError` when it is not of that type or outside the field's range."""
    inner, optional = hint, False
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        inner, optional = args[0], len(args) < len(typing.get_args(hint))
    if v is None:
        if optional:
            return None
        raise ConfigError(f"{f.name}=None: expected {_type_words(inner)} ({_where(cls)})")
    got = _as_type(inner, v)
    if got is _BAD:
        raise ConfigError(f"{f.name}={v!r}: expected {_type_words(inner)} ({_where(cls)})")
    rng: Range | None = f.metadata.get("range")
    if rng is not None and not rng.admits(got):
        shown = list(got) if isinstance(got, tuple) else got
        raise ConfigError(f"{f.name}={shown!r}: expected {rng.text()} ({_where(cls)})")
    return got


_BAD = object()


def _as_type(t: Any, v: Any) -> Any:
    if t is bool:
        return v if type(v) is bool else _BAD
    if t is int:
        return v if type(v) is int else _BAD
    if t is float:
        return float(v) if type(v) in (int, float) else _BAD
    if t is str:
        return v if isinstance(v, str) else _BAD
    if typing.get_origin(t) is tuple:
        elem = typing.get_args(t)[0]
        if not isinstance(v, (tuple, list)):
            return _BAD
        out = tuple(_as_type(elem, x) for x in v)
        return _BAD if any(x is _BAD for x in out) else out
    return v


def _type_words(t: Any) -> str:
    if typing.get_origin(t) is tuple:
        return f"a tuple of {typing.get_args(t)[0].__name__}s"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(t, str(t))
