"""The optimum solver's settings: every input its result depends on besides the cell, and so its cache key.

Every budget is deterministic (CP-SAT's deterministic time with one worker, counts of simulated decisions
and states), so the same settings give the same result on any machine. The versions of the model, the
bounds and the windowed search are part of the settings: a changed version changes the key, and the cell is
solved again; an entry of another version is never reused.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from mpcbench import relaxation
from mpcbench.records import MODEL_VERSION

from .windowed import DEFAULT_BUDGET, SEARCH_VERSION

__all__ = [
    "DEFAULT_DETERMINISTIC_TIME",
    "DEFAULT_HEURISTIC_STEPS",
    "DEFAULT_WINDOWED_BUDGET",
    "FLEET_REPLAY_STEPS",
    "PROBE_DETERMINISTIC_TIME",
    "RAMP_STATES",
    "SolveSettings",
]

DEFAULT_DETERMINISTIC_TIME = 1.0  # CP-SAT deterministic time per K (about 15 CPU s on the small models)
DEFAULT_HEURISTIC_STEPS = 300_000  # several AGVs: simulated decisions of the constructive heuristics
DEFAULT_WINDOWED_BUDGET = DEFAULT_BUDGET  # play equivalents of the windowed search
RAMP_STATES = 200_000  # states of the breadth-first ramp-up search
FLEET_REPLAY_STEPS = 200_000  # several AGVs: route-following requests of all replays together
PROBE_DETERMINISTIC_TIME = 0.5  # several AGVs: completing the serial hint of the first K


@dataclass(frozen=True)
class SolveSettings:
    """What :func:`mpcbench.baselines.optimum.solve` is asked to do (PyJobShop style: validated on creation).

    ``k_max``: the largest number of release cycles per period the cyclic stage searches;
    ``deterministic_time``: CP-SAT's deterministic time per K (its machine-independent work unit);
    ``workers`` and ``seed``: CP-SAT's (one worker: the search is reproducible; the seed also seeds the
    heuristics and the windowed search); ``exact_states``: the largest decision-state graph of the exact
    certificate (0: never); ``windowed_budget``: the windowed search's budget in play equivalents (0: off);
    ``heuristic_steps``: several AGVs, the simulated decisions of the constructive heuristics. The versions are
    filled in, never chosen.
    """

    k_max: int = 3
    deterministic_time: float = DEFAULT_DETERMINISTIC_TIME
    workers: int = 1
    seed: int = 0
    exact_states: int = 100_000
    windowed_budget: int = DEFAULT_WINDOWED_BUDGET
    heuristic_steps: int = DEFAULT_HEURISTIC_STEPS
    model_version: int = field(default=MODEL_VERSION, init=False)
    bound_version: int = field(default=relaxation.BOUND_VERSION, init=False)
    search_version: int = field(default=SEARCH_VERSION, init=False)

    def __post_init__(self) -> None:
        checks = (
            ("k_max", self.k_max >= 1, "an integer >= 1"),
            ("deterministic_time", self.deterministic_time > 0, "a number > 0"),
            ("workers", self.workers >= 1, "an integer >= 1"),
            ("seed", self.seed >= 0, "an integer >= 0"),
            ("exact_states", self.exact_states >= 0, "an integer >= 0"),
            ("windowed_budget", self.windowed_budget >= 0, "an integer >= 0"),
            ("heuristic_steps", self.heuristic_steps >= 0, "an integer >= 0"),
        )
        for name, ok, expected in checks:
            if not ok:
                raise ValueError(f"solve settings: {name} = {getattr(self, name)!r}, expected {expected}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SolveSettings:
        """The settings of a stored result; ``ValueError`` when its versions are not this solver's."""
        chosen = {f.name: d[f.name] for f in fields(cls) if f.init and f.name in d}
        s = cls(**chosen)
        if s.to_dict() != {f.name: d.get(f.name) for f in fields(cls)}:
            raise ValueError("settings of another solver version")
        return s

    @property
    def key(self) -> str:
        """The cache key of these settings: a short SHA-256 of their canonical JSON."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:12]
