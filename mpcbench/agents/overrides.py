"""One grammar for changing an agent's ``Config`` from text, and the fields' docs read from their comments.

An override is ``KEY=VALUE``; several are given as repeated ``mpcbench train --set KEY=VALUE`` or joined
by ``;`` inside an agent spec ``AGENT[KEY=VALUE;KEY=VALUE]`` (the experiments' ``--agents``). The value is
read as the field's type, from the ``Config`` dataclass's type hints:

* ``int``, ``float``: a number (``lr=3e-4``; an int may be written ``1e3`` or ``20_000``);
* ``bool``: ``true``/``false``, ``1``/``0``, ``yes``/``no`` (any case), nothing else;
* ``tuple[int, ...]``: comma-separated (``hidden=64,64``; ``64x64`` reads the same, the spelling of older
  experiment labels; an empty value is the empty tuple);
* ``X | None``: ``none`` or ``null`` for None, else an ``X``;
* ``str``: the text as it is.

An unknown key or a value that does not read as its type raises :class:`OverrideError`, naming the key, the
expected type and the valid keys (with the closest ones). No torch here: the Config classes are passed in.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import math
import re
import textwrap
import tokenize
import types
import typing
from collections.abc import Iterable
from typing import Any

from ..errors import UserError, did_you_mean

__all__ = ["OverrideError", "field_docs", "parse_agent_spec", "parse_overrides", "parse_value", "type_name"]

_TRUE = ("true", "1", "yes")
_FALSE = ("false", "0", "no")
_NONE = ("none", "null")


class OverrideError(UserError, ValueError):
    """An override names no field of the Config, or its value does not read as the field's type."""


def _hints(cls: type) -> dict[str, Any]:
    """Field name -> resolved type hint, for the dataclass fields only (not ClassVars)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _optional(t: Any) -> tuple[Any, bool]:
    """``(X, True)`` for ``X | None``, else ``(t, False)``."""
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(t) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(t)) == 2:
            return args[0], True
    return t, False


def _name(t: Any) -> str:
    inner, optional = _optional(t)
    if typing.get_origin(inner) is tuple:
        args = typing.get_args(inner)
        elem = args[0].__name__ if args else "value"
        text = f"comma-separated {elem}s (e.g. 64,64)"
    elif inner is bool:
        text = "bool (true/false, 1/0, yes/no)"
    elif isinstance(inner, type):
        text = inner.__name__
    else:
        text = str(inner)
    return f"{text} or none" if optional else text


def type_name(cls: type, key: str) -> str:
    """How the value of field ``key`` is written, as the help and the error messages say it."""
    return _name(_hints(cls)[key])


def _config_name(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _key_error(cls: type, key: str) -> OverrideError:
    names = [f.name for f in dataclasses.fields(cls)]
    return OverrideError(
        f"{key!r} is not a field of {_config_name(cls)}{did_you_mean(key, names)} (valid keys: {', '.join(names)})"
    )


def _read(t: Any, text: str) -> Any:
    """``text`` as a value of type ``t``; ValueError when it is not one."""
    inner, optional = _optional(t)
    if optional and text.lower() in _NONE:
        return None
    if inner is bool:
        low = text.lower()
        if low in _TRUE or low in _FALSE:
            return low in _TRUE
        raise ValueError(text)
    if inner is int:
        try:
            return int(text)
        except ValueError:
            v = float(text)
            if not v.is_integer():
                raise
            return int(v)
    if inner is float:
        v = float(text)
        if math.isnan(v):
            raise ValueError(text)
        return v
    if inner is str:
        return text
    if typing.get_origin(inner) is tuple:
        args = typing.get_args(inner)
        if len(args) == 2 and args[1] is Ellipsis:
            sep = r"[,x]" if args[0] is int else ","
            parts = [p.strip() for p in re.split(sep, text)] if text.strip() else []
            return tuple(_read(args[0], p) for p in parts)
        parts = [p.strip() for p in text.split(",")]
        if len(parts) != len(args):
            raise ValueError(text)
        return tuple(_read(a, p) for a, p in zip(args, parts, strict=True))
    raise ValueError(f"a field of type {inner} cannot be set from text")


def parse_value(cls: type, key: str, text: str) -> Any:
    """The value of field ``key`` of dataclass ``cls`` written as ``text`` (module docstring)."""
    hints = _hints(cls)
    if key not in hints:
        raise _key_error(cls, key)
    try:
        return _read(hints[key], text.strip())
    except ValueError:
        raise OverrideError(f"{key}={text!r}: expected {_name(hints[key])} (a field of {_config_name(cls)})") from None


def parse_overrides(cls: type, items: Iterable[str]) -> dict[str, Any]:
    """``{"key": value}`` from ``KEY=VALUE`` items (``-`` in a key reads as ``_``; a later item wins)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            raise OverrideError(f"{item!r}: expected KEY=VALUE, KEY a field of {_config_name(cls)}")
        out[key] = parse_value(cls, key, text)
    return out


def parse_agent_spec(spec: str) -> tuple[str, list[str]]:
    """``"ppo[hidden=64,64;lr=1e-3]"`` -> ``("ppo", ["hidden=64,64", "lr=1e-3"])``; ``"ppo"`` -> ``("ppo", [])``."""
    base, bracket, rest = spec.partition("[")
    if not bracket:
        return spec.strip(), []
    if not rest.endswith("]") or "[" in rest or "]" in rest[:-1]:
        raise OverrideError(f"{spec!r}: expected AGENT or AGENT[KEY=VALUE;KEY=VALUE] with one closing ']' at the end")
    return base.strip(), [item.strip() for item in rest[:-1].split(";") if item.strip()]


def _comments(source: str) -> tuple[dict[int, str], set[int]]:
    """Line -> its comment's text, and the lines that hold code (tokenize: a ``#`` inside a string is no comment)."""
    comments: dict[int, str] = {}
    code: set[int] = set()
    skip = (tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT, tokenize.ENDMARKER)
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
        elif tok.type not in skip:
            code.update(range(tok.start[0], tok.end[0] + 1))
    return comments, code


def field_docs(cls: type) -> dict[str, str]:
    """Each dataclass field's doc: its trailing ``# comment``, else the comment lines right above it.

    Read from the class's source (:func:`inspect.getsource`, :mod:`tokenize`), the way tyro documents
    dataclass fields; fields inherited from a dataclass base, or redeclared without a comment (another
    default), are looked up in the base's source. A field without a comment maps to ``""``.
    """
    names = [f.name for f in dataclasses.fields(cls)]
    docs: dict[str, str] = {}
    for klass in cls.__mro__:
        if not dataclasses.is_dataclass(klass) or all(n in docs for n in names):
            continue
        source = textwrap.dedent(inspect.getsource(klass))
        comments, code = _comments(source)
        (node,) = (n for n in ast.parse(source).body if isinstance(n, ast.ClassDef))
        for stmt in node.body:
            if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
                continue
            name = stmt.target.id
            if name not in names or name in docs:
                continue
            end = stmt.end_lineno or stmt.lineno
            trailing = [comments[i] for i in range(stmt.lineno, end + 1) if i in comments]
            above: list[str] = []
            line = stmt.lineno - 1
            while line in comments and line not in code:
                above.insert(0, comments[line])
                line -= 1
            doc = " ".join(trailing or above)
            if doc:  # a field redeclared without a comment (another default) keeps its base's doc
                docs[name] = doc
    return {n: docs.get(n, "") for n in names}
