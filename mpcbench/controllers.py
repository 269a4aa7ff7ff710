"""Controllers by name: the built-in rules, the optimum's replay, learned agents, user agents.

:func:`make_controller` turns a controller spec into a controller of the suite's
protocol (``reset(seed)``, ``act(observation, info) -> int``) for one scenario:

* a built-in name: ``fifo``, ``bottleneck-first``, ``nearest``, ``longest-queue``,
  ``random``, ``cyclic-optimum``;
* ``ppo:PATH`` or ``ppo-paper:PATH``: a trained checkpoint; ``dispatch:PATH``: a size-agnostic checkpoint
  (:data:`FAMILY_AGENTS`: runs on any cell; not trained per cell by the sweep's default controllers);
* ``family:NAME``: a shipped family policy (``family:line-12``, :mod:`mpcbench.shipped_policies`), a ``dispatch``
  checkpoint that comes with the package;
* ``package.module:callable``: a user's factory, called as ``callable(scenario)``
  (or with no argument when it takes none); the module is found from the current folder
  first, as ``python -m`` finds it (:func:`load_factory`).
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from .errors import did_you_mean
from .scenario import Scenario

__all__ = [
    "BUILTIN",
    "CLASSICAL",
    "FAMILY",
    "FAMILY_AGENTS",
    "LEARNED",
    "SPEC_FORMS",
    "controller_kind",
    "load_factory",
    "make_controller",
    "trained_elsewhere",
    "unknown_controller",
]

# name -> "module:attribute" of a factory taking the scenario (imported lazily)
BUILTIN: dict[str, str] = {
    "fifo": "mpcbench.baselines.rules:FifoController",
    "bottleneck-first": "mpcbench.baselines.rules:BottleneckFirstController",
    "nearest": "mpcbench.baselines.rules:NearestController",
    "longest-queue": "mpcbench.baselines.rules:LongestQueueController",
    "random": "mpcbench.baselines.rules:RandomController",
    "cyclic-optimum": "mpcbench.baselines.optimum:CyclicOptimumController",
}
CLASSICAL = ("fifo", "bottleneck-first", "nearest", "longest-queue", "random")
LEARNED = ("ppo", "ppo-paper")
# learned agents whose weights run on any cell (trained on a family, shipped in results/policies/); kept out of
# LEARNED so that the sweep's default controllers do not train them on every cell
FAMILY_AGENTS = ("dispatch",)
FAMILY = "family"  # family:NAME, a shipped family policy (mpcbench.shipped_policies; mpcbench policies lists them)


@contextmanager
def _cwd_first_on_path() -> Iterator[None]:
    """The current folder first on ``sys.path`` for the block, as ``python -m`` has it; then as before.

    The ``mpcbench`` script's ``sys.path`` starts with the script's own folder, not the current one, so
    ``examples.greedy_agent:make_agent`` would not be found from a clone. Only while the factory's module
    is imported: a process pool started later must not find a folder of the current directory first."""
    cwd = os.getcwd()
    sys.path.insert(0, cwd)
    importlib.invalidate_caches()  # a module written since the last import (a test, a notebook) is found
    try:
        yield
    finally:
        if sys.path and sys.path[0] == cwd:
            del sys.path[0]
        elif cwd in sys.path:
            sys.path.remove(cwd)


def load_factory(ref: str) -> Callable[..., Any]:
    """Import ``package.module:callable``; a clear error when it is not there.

    A user's module is looked for in the current folder first (as ``python -m`` does), then on the
    usual path; the suite's own modules (``mpcbench.…``) are imported as they are."""
    if ":" not in ref:
        raise ValueError(f"{ref!r}: expected a built-in controller ({', '.join(BUILTIN)}) or package.module:callable")
    mod, _, attr = ref.partition(":")
    try:
        if mod == "mpcbench" or mod.startswith("mpcbench."):
            module = importlib.import_module(mod)
        else:
            with _cwd_first_on_path():
                module = importlib.import_module(mod)
    except ImportError as e:
        raise ValueError(f"{ref!r}: cannot import module {mod!r} ({e})") from None
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"{ref!r}: module {mod!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(f"{ref!r}: {attr!r} is not callable")
    return obj


def _call_factory(factory: Callable[..., Any], scenario: Scenario) -> Any:
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        params = {"scenario": None}
    required = [
        p
        for p in params.values()
        if p.default is inspect.Parameter.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
    ]
    return factory(scenario) if params and (required or "scenario" in params) else factory()


def make_controller(spec: str, scenario: Scenario, **kwargs: Any) -> Any:
    """A controller for ``scenario`` from a spec (see the module docstring)."""
    if spec in BUILTIN:
        factory = load_factory(BUILTIN[spec])
        return factory(scenario, **kwargs)
    head, sep, tail = spec.partition(":")
    if sep and head == FAMILY:
        from .agents import load_agent
        from .shipped_policies import shipped_policy

        return load_agent(shipped_policy(tail).checkpoint, scenario, kind="dispatch", **kwargs)
    if sep and head in (*LEARNED, *FAMILY_AGENTS):
        from .agents import load_agent

        with warnings.catch_warnings():
            # torch warns that a raw pickle's protocol is not its own before the file is refused (CheckpointError):
            # the refusal says what the file is, the warning only startles
            warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
            return load_agent(tail, scenario, kind=head, **kwargs)
    if sep:
        controller = _call_factory(load_factory(spec), scenario)
        for method in ("reset", "act"):
            if not callable(getattr(controller, method, None)):
                raise ValueError(f"{spec!r} returned {type(controller).__name__}, which has no {method}() method")
        return controller
    raise ValueError(unknown_controller(spec))


def controller_kind(spec: str) -> str:
    """What an evaluated controller is, in the words of the tables' ``kind`` column: ``rule`` (a classical rule),
    ``optimum`` (``cyclic-optimum``, the optimum's schedule replayed), ``checkpoint`` (``ppo:PATH`` and the other
    checkpoint forms), ``family policy`` (``family:NAME``) or ``user`` (``package.module:callable``, one's own agent,
    whether it learns or not). An agent the sweep trains is ``learned``; its record says so, not its spec."""
    if spec in CLASSICAL:
        return "rule"
    if spec in BUILTIN:
        return "optimum"
    head, sep, _ = spec.partition(":")
    if sep and head in (*LEARNED, *FAMILY_AGENTS):
        return "checkpoint"
    if sep and head == FAMILY:
        return "family policy"
    return "user"


def trained_elsewhere(spec: str, scenario: Scenario) -> str | None:
    """For a checkpoint of an agent trained per cell (``ppo:PATH``, ``ppo-paper:PATH``) made on another cell than
    ``scenario`` (another content hash): a line saying so, since its score is then a test on a cell it never saw.
    None for every other spec (a family policy, ``dispatch:PATH``, is made to run on any cell) and for a file that
    does not load (:func:`make_controller` says why)."""
    head, sep, tail = spec.partition(":")
    if not sep or head not in LEARNED:
        return None
    from .agents.checkpoint import load_checkpoint
    from .errors import CheckpointError

    try:
        on = load_checkpoint(tail).scenario
    except (CheckpointError, OSError, ValueError):
        return None
    if on.hash == scenario.content_hash:
        return None
    return (
        f"{spec} was trained on {on.name} ({on.hash}), not on {scenario.name} ({scenario.content_hash}): "
        "its score here is on a cell it never saw"
    )


# what a controller spec may be besides a name: a checkpoint of each learned kind, a shipped family policy, a factory
SPEC_FORMS = (*(f"{kind}:PATH" for kind in (*LEARNED, *FAMILY_AGENTS)), f"{FAMILY}:NAME", "package.module:callable")


def unknown_controller(spec: str, trainable: tuple[str, ...] = ()) -> str:
    """Why ``spec`` names no controller: every name and form it could be, and the closest names (case ignored).

    ``trainable``: the agent kinds that the command trains itself (``run`` and ``check`` train ``ppo``), which are
    then names too."""
    names = [*BUILTIN, *trainable]
    agents = f"; agents it trains: {', '.join(trainable)}" if trainable else ""
    return (
        f"unknown controller {spec!r}: expected a classical rule ({', '.join(CLASSICAL)}), cyclic-optimum{agents}; "
        f"or {', '.join(SPEC_FORMS[:-1])} or {SPEC_FORMS[-1]}{did_you_mean(spec, names)}"
    )
