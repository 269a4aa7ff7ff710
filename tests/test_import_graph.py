"""No import cycles among the suite's modules (mpcbench/ and baselines/, installed as mpcbench.baselines).

Every import counts, wherever it is written: at the top of a module, inside a function, inside an
``if TYPE_CHECKING:`` block. Relative imports are resolved; importing a package is an edge to its
``__init__``. And since importing ``a.b.c`` runs ``a/b/__init__.py`` first, a module outside package
``a.b`` that imports ``a.b.c`` also depends on ``a.b`` (the case of an executor importing a worker
module inside a package whose ``__init__`` imports the executor).
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
ROOTS = {"mpcbench": REPO / "mpcbench", "mpcbench.baselines": REPO / "baselines"}


def _modules() -> dict[str, tuple[Path, bool]]:
    """module name -> (file, is a package's __init__)."""
    mods: dict[str, tuple[Path, bool]] = {}
    for prefix, root in ROOTS.items():
        for path in sorted(root.rglob("*.py")):
            rel = path.relative_to(root).with_suffix("").parts
            if "__pycache__" in rel:
                continue
            is_pkg = rel[-1] == "__init__"
            parts = rel[:-1] if is_pkg else rel
            mods[".".join((prefix, *parts))] = (path, is_pkg)
    return mods


def _resolve(target: str, mods: dict[str, tuple[Path, bool]]) -> str | None:
    """The suite module that importing ``target`` loads (``pkg.mod.name``: ``pkg.mod`` when name is no module)."""
    while target:
        if target in mods:
            return target
        target = target.rpartition(".")[0]
    return None


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def import_graph() -> dict[str, set[str]]:
    """Edges ``module -> modules it imports`` among the suite's own modules."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, (path, is_pkg) in mods.items():
        package = name if is_pkg else name.rpartition(".")[0]
        own = {*_ancestors(name), name} if is_pkg else set(_ancestors(name))
        targets: list[str] = []
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets += [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    mod = ".".join([*base, node.module] if node.module else base)
                else:
                    mod = node.module or ""
                targets.append(mod)
                targets += [f"{mod}.{a.name}" for a in node.names]  # ``from pkg import submodule``
        for t in targets:
            hit = _resolve(t, mods)
            if hit is None or hit == name:
                continue
            graph[name].add(hit)
            # the packages that loading ``hit`` initialises first, unless this module is inside them
            graph[name].update(a for a in _ancestors(hit) if a in mods and a not in own and a != name)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (or a module importing itself), as a cycle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                comps.append(_a_cycle(graph, set(comp)))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return comps


def _a_cycle(graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """One concrete cycle through a strongly connected component (for the message)."""
    start = min(comp)
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & comp):
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    return [*reversed(path), start]
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    return sorted(comp)


def test_no_import_cycles():
    cycles = find_cycles(import_graph())
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_checker_sees_function_level_type_checking_and_package_edges(tmp_path, monkeypatch):
    """The walk itself: a cycle through an import inside a function, one through TYPE_CHECKING, and one
    through a package whose __init__ is run by importing one of its modules, are all found."""
    pkg = tmp_path / "mpcbench"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from . import b\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import f\n")
    (pkg / "sub" / "__init__.py").write_text("from .loop import run\n")
    (pkg / "sub" / "loop.py").write_text("from ..executor import go\n")
    (pkg / "sub" / "worker.py").write_text("x = 1\n")
    (pkg / "executor.py").write_text("from .sub.worker import x\n")
    (pkg / "leaf.py").write_text("from mpcbench.sub import worker\n")
    monkeypatch.setitem(ROOTS, "mpcbench", pkg)
    monkeypatch.delitem(ROOTS, "mpcbench.baselines")
    cycles = {frozenset(c) for c in find_cycles(import_graph())}
    assert frozenset({"mpcbench.a", "mpcbench.b"}) in cycles
    assert frozenset({"mpcbench.sub", "mpcbench.sub.loop", "mpcbench.executor"}) in cycles
    assert not any("mpcbench.leaf" in c for c in cycles)


def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        for n in graph.get(m, ()):
            if n not in seen:
                seen.add(n)
                todo.append(n)
    return seen


def test_the_optimum_does_not_reach_the_results_store():
    """The solver sits below the sweep (scenario -> sim -> ... -> bench -> store): no module of the optimum package
    reaches the store, the sweep or its workers, at any depth; the process helpers it needs live in a leaf."""
    graph = import_graph()
    forbidden = {"mpcbench.store", "mpcbench.worker", "mpcbench.sweep", "mpcbench.executors"}
    optimum = [m for m in graph if m.startswith("mpcbench.baselines.optimum")]
    assert "mpcbench.baselines.optimum.solve" in optimum
    for m in optimum:
        bad = {n for n in _reachable(graph, m) if n in forbidden or n.startswith("mpcbench.sweep.")}
        assert not bad, (m, sorted(bad))
    assert _reachable(graph, "mpcbench.processes") == set()
    assert _reachable(graph, "mpcbench.records") == set()
