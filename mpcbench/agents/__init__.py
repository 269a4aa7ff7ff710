"""PPO agents of the suite: the paper's agent (``ppo-paper``), an actor-critic PPO (``ppo``) and the size-agnostic
per-action PPO (``dispatch``, :mod:`.dispatch`: one set of weights for cells of any size, trained on a family).

* :func:`train` ``(kind, scenario, seed, ...)`` trains one seed (dispatching to :mod:`.ppo_paper`, :mod:`.ppo` or
  :mod:`.dispatch`) and returns a :class:`~.harness.TrainResult`; :func:`train_seeds` ``(kind, scenario, seeds,
  ...)`` trains several seeds at once, in one process (stacked networks, :mod:`.harness`), one result per seed,
  each seed's files in ``out/seed-<n>``. A seed trained in a batch computes what it computes alone.
* :func:`load_agent` ``(path, scenario, kind=None, greedy=True)`` turns a checkpoint into a controller of
  the suite (``reset(seed)``, ``act(observation, info) -> int``); ``mpcbench evaluate --controller
  ppo:PATH`` goes through it. A checkpoint is data (tensors and JSON, :mod:`.checkpoint`): one that carries
  code is refused with :class:`mpcbench.errors.CheckpointError` before any of it runs.
* :func:`untrained` ``(kind, scenario, seed)``: the greedy controller of a seed's network before training.
* :func:`upgrade_checkpoint` ``(old, new)`` converts a checkpoint of an older format (2: data, safe; 1: a pickle,
  only for files you trust).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import CheckpointError
from ..scenario import Scenario
from .checkpoint import load_checkpoint, upgrade_checkpoint
from .common import NumpyPolicy, PolicyController, policy_from_checkpoint
from .state import TrainResult

__all__ = [
    "KINDS",
    "NumpyPolicy",
    "PolicyController",
    "TrainResult",
    "config_class",
    "load_agent",
    "train",
    "train_seeds",
    "untrained",
    "upgrade_checkpoint",
]

KINDS = ("ppo", "ppo-paper", "dispatch")


def _module(kind: str) -> Any:
    if kind == "ppo":
        from . import ppo

        return ppo
    if kind == "ppo-paper":
        from . import ppo_paper

        return ppo_paper
    if kind == "dispatch":
        from . import dispatch

        return dispatch
    raise ValueError(f"unknown agent {kind!r}: expected one of {', '.join(KINDS)}")


def config_class(kind: str) -> type:
    """The ``Config`` dataclass of an agent kind."""
    return _module(kind).Config


def train(
    kind: str,
    scenario: str | Scenario,
    seed: int = 0,
    config: Any = None,
    out: str | Path | None = None,
    resume: str | Path | None = None,
    progress: bool = True,
    **overrides: Any,
) -> TrainResult:
    """Train agent ``kind`` (one of :data:`KINDS`) with one seed, its files in ``out``; ``overrides`` set fields of
    its ``Config``; ``resume``: a checkpoint of one's own run (file or folder), continued exactly."""
    if resume is not None:
        return _module(kind).train(scenario, (), config, out, resume, progress, **overrides)[0]
    return _module(kind).train(scenario, (seed,), config, out, None, progress, **overrides)[0]


def train_seeds(
    kind: str,
    scenario: str | Scenario | None,
    seeds: Sequence[int],
    config: Any = None,
    out: str | Path | None = None,
    resume: Sequence[str | Path] | None = None,
    progress: bool = True,
    **overrides: Any,
) -> list[TrainResult]:
    """Train agent ``kind`` with every seed of ``seeds`` at once (one process, stacked networks), each seed's files
    in ``out/seed-<n>``; ``resume``: the seeds' checkpoints of one's own batch (they must have stopped at the same
    episode). One result per seed, in order."""
    if resume is not None:
        return _module(kind).train(scenario, (), config, out, list(resume), progress, **overrides)
    from .harness import seed_dirs

    dirs = seed_dirs(out, list(seeds), alone=False)
    if len(seeds) == 1 and dirs[0] is not None:  # one seed of a batch command still goes to out/seed-<n>
        return _module(kind).train(scenario, tuple(seeds), config, dirs[0], None, progress, **overrides)
    return _module(kind).train(scenario, tuple(seeds), config, out, None, progress, **overrides)


def untrained(kind: str, scenario: str | Scenario, seed: int = 0, **overrides: Any) -> Any:
    """The greedy controller of agent ``kind``'s seed-``seed`` network before any update (``overrides``: Config
    fields, e.g. ``hidden``); ``mpcbench check --agent ppo --budget 0`` scores it."""
    mod = _module(kind)
    return mod.untrained(scenario, seed, mod.Config(**overrides))


def load_agent(
    path: str | Path,
    scenario: str | Scenario | None = None,
    kind: str | None = None,
    greedy: bool = True,
    **kwargs: Any,
) -> Any:
    """A controller from a checkpoint (a file, or a training directory holding ``checkpoint.pt``), read as data.

    ``kind``, when given, must match the checkpoint's. Greedy by default (the most probable valid action);
    ``greedy=False`` samples from the policy over the valid actions. The controller's ``env_options`` are the
    checkpoint's (:class:`~mpcbench.env_options.EnvOptions`, e.g. ``extra_features``), and
    :func:`mpcbench.bench.evaluate` builds its environment with them. A ``dispatch`` checkpoint gives a
    :class:`.dispatch.DispatchController`, which runs on a cell of any size.
    """
    ck = load_checkpoint(path)
    if kind is not None and ck.kind != kind:
        raise CheckpointError(f"{path}: a {ck.kind!r} checkpoint, not {kind!r}")
    if ck.kind == "dispatch":
        from .dispatch import controller_from_checkpoint

        return controller_from_checkpoint(ck, greedy=greedy, name=f"{ck.kind}:{path}")
    policy = policy_from_checkpoint(ck, scenario)
    return PolicyController(policy, greedy=greedy, name=f"{ck.kind}:{path}", env_options=ck.env_options, **kwargs)
