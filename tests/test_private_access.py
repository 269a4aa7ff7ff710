"""Nobody reads another object's or module's private members (``_name``) in the package.

A module's private names and an object's ``_x`` attributes are free to change without notice; the
simulator answers what others need through public questions and an observer hook. The test walks the
syntax tree of every module of ``mpcbench`` and ``mpcbench.baselines`` and fails on ``X._name`` where
``X`` is not ``self``, ``cls`` or ``super()``, and on ``from module import _name`` from the package
itself. Truly external private names that have no public spelling are allowed by name.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("mpcbench", "baselines")

# (what the object is called, the private attribute): external APIs without a public spelling
ALLOWED = {
    ("os", "_exit"),  # leave a forked worker without running the parent's clean-up
    ("sys", "_getframe"),
    ("argparse", "_SubParsersAction"),  # the type of add_subparsers(), for annotations
}
# the public API of named tuples is spelled with a leading underscore
NAMEDTUPLE_API = {"_replace", "_asdict", "_fields", "_field_defaults", "_make"}


def _modules() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _own(node: ast.expr) -> bool:
    """``self``, ``cls`` or ``super()``: the object's own members."""
    if isinstance(node, ast.Name):
        return node.id in ("self", "cls")
    return isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "super"


def violations(source: str, filename: str = "<module>") -> list[str]:
    """Private members read from outside their object or module, as ``file:line: expression``."""
    out = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Attribute) and _private(node.attr) and not _own(node.value):
            owner = node.value.id if isinstance(node.value, ast.Name) else None
            if (owner, node.attr) in ALLOWED or node.attr in NAMEDTUPLE_API:
                continue
            out.append(f"{filename}:{node.lineno}: {ast.unparse(node)}")
        elif isinstance(node, ast.ImportFrom):
            ours = node.level > 0 or (node.module or "").split(".")[0] in ("mpcbench", "baselines")
            for alias in node.names:
                if ours and _private(alias.name):
                    out.append(
                        f"{filename}:{node.lineno}: from {'.' * node.level}{node.module or ''} import {alias.name}"
                    )
    return out


def test_the_package_has_modules_to_check() -> None:
    names = {p.relative_to(ROOT).as_posix() for p in _modules()}
    assert {"mpcbench/sim.py", "mpcbench/env.py", "mpcbench/cycles.py", "baselines/rules.py"} <= names


@pytest.mark.parametrize("path", _modules(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_private_member_of_another_object_or_module_is_read(path: Path) -> None:
    assert violations(path.read_text(encoding="utf-8"), path.relative_to(ROOT).as_posix()) == []


@pytest.mark.parametrize(
    ("source", "bad"),
    [
        ("x = cell._remaining", True),
        ("cell._remaining[k] = 1", True),
        ("from .sim import _ARRIVE", True),
        ("from mpcbench.baselines.optimum.model import _ib", True),
        ("c = other.copy()\nc._seq = 1", True),
        ("self._x = 1\ncls._y\nsuper()._start(k, m)", False),
        ("os._exit(0)\nsys._getframe()", False),
        ("v = view._replace(time=0)", False),
        ("x.__dict__\nfrom . import __version__", False),
        ("from numpy import _private_thing", False),  # not ours to police
    ],
)
def test_the_checker_tells_private_reads_apart(source: str, bad: bool) -> None:
    assert bool(violations(source)) == bad
