"""PPO agents of the suite: the paper's agent (``ppo-paper``), an actor-critic PPO (``ppo``) and the size-agnostic
per-action PPO (``dispatch``, :mod:`.dispatch`: one set of weights for cells of any size, trained on a family).

* :func:`train` ``(kind, scenario, seed, ...)`` trains one (dispatching to :mod:`.ppo_paper` or :mod:`.ppo`)
  and returns a :class:`~.common.TrainResult`.
* :func:`load_agent` ``(path, scenario, kind=None, greedy=True)`` turns a checkpoint into a controller of
  the suite (``reset(seed)``, ``act(observation, info) -> int``); ``mpcbench evaluate --controller
  ppo:PATH`` goes through it. A checkpoint is data (tensors and JSON, :mod:`.checkpoint`): one that carries
  code is refused with :class:`mpcbench.errors.CheckpointError` before any of it runs.
* :func:`upgrade_checkpoint` ``(old, new)`` converts one's own checkpoint of the old format 1 (a pickle: only
  for files you trust).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import CheckpointError
from ..scenario import Scenario
from .checkpoint import load_checkpoint, upgrade_checkpoint
from .common import NumpyPolicy, PolicyController, TrainResult, policy_from_checkpoint

__all__ = [
    "KINDS",
    "NumpyPolicy",
    "PolicyController",
    "TrainResult",
    "config_class",
    "load_agent",
    "train",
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
    """Train agent ``kind`` (one of :data:`KINDS`); ``overrides`` set fields of its ``Config``."""
    return _module(kind).train(scenario, seed, config=config, out=out, resume=resume, progress=progress, **overrides)


def load_agent(
    path: str | Path,
    scenario: str | Scenario | None = None,
    kind: str | None = None,
    greedy: bool = True,
    **kwargs: Any,
) -> Any:
    """A controller from a checkpoint (a file, or a training directory holding ``checkpoint.pt``), read as data.

    ``kind``, when given, must match the checkpoint's. Greedy by default (the most probable valid action);
    ``greedy=False`` samples from the policy over the valid actions. A checkpoint trained with observation
    options (``env_kwargs``, e.g. ``extra_features``) gives a controller whose ``env_kwargs`` carry them, and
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
    return PolicyController(policy, greedy=greedy, name=f"{ck.kind}:{path}", env_kwargs=ck.env_kwargs, **kwargs)
