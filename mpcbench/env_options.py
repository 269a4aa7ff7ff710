"""The observation and mask options of :class:`mpcbench.env.ModularProductionEnv`, as one frozen value.

A policy is trained on one observation (the paper's state, optionally with timing, route and machine-up
blocks, or the per-action feature block) and one action mask (the simulator's, or narrowed as the rules
choose). :class:`EnvOptions` holds that choice as one value: an agent's ``Config`` makes it
(``env_options()``), the trainer builds every environment from it, the checkpoint records it, the loaded
controller carries it (``controller.env_options``) and :func:`mpcbench.bench.evaluate` builds its environment
from it; so a policy is always scored on the observation it was trained on.

No Gymnasium here: the value is plain data that the store, the checkpoint reader and the CLI can use without
the env.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

__all__ = ["EnvOptions"]


@dataclass(frozen=True)
class EnvOptions:
    """Which optional observation blocks and mask narrowings an environment has (docs/spec.md section 3).

    Each field is the :class:`~mpcbench.env.ModularProductionEnv` argument of the same name.
    """

    extra_features: bool = False  # + per machine the remaining processing s, per AGV the carried product's next op
    route_features: bool = False  # + per machine the next op of the product at the OB head and in the slot
    machine_up: bool = False  # + per machine 1 when it is not broken down
    ready_first: bool = False  # mask: an empty AGV gets only the ready pickups when there are any
    least_loaded_drops: bool = False  # mask: a loaded AGV gets only its least loaded alternative machines
    action_features: bool = False  # the Dict observation with one feature row per action (docs/spec.md 3.1)

    def __post_init__(self) -> None:
        for f in fields(self):
            if type(getattr(self, f.name)) is not bool:
                raise ValueError(f"env option {f.name}={getattr(self, f.name)!r}: expected true or false")

    def env_kwargs(self) -> dict[str, bool]:
        """The keyword arguments of :class:`~mpcbench.env.ModularProductionEnv` (every option, on or off)."""
        return asdict(self)

    def to_dict(self) -> dict[str, bool]:
        """The options as JSON values (what a checkpoint records)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "env options") -> EnvOptions:
        """The options of a dict written by :meth:`to_dict`; an unknown name or a value that is not a bool raises
        ValueError naming ``where``, the field and what was expected."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: expected an object of env options, got {type(d).__name__}")
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ValueError(f"{where}: unknown env option(s) {', '.join(unknown)} (expected {', '.join(names)})")
        try:
            return cls(**d)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None

    def describe(self) -> str:
        """The options that are on, comma-separated (``"extra_features, route_features"``), or ``"none"``."""
        on = [f.name for f in fields(self) if getattr(self, f.name)]
        return ", ".join(on) if on else "none"
