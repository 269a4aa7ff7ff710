"""What a training run reports and records, as plain data (no torch: the CLI and the sweep read it).

* :class:`TrainResult`: what a run of one seed returns (``mpcbench train --json``: one line per seed);
* :class:`TrainState`: one seed's progress, typed: what its checkpoint records as ``progress`` and a resumed run
  continues from.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

__all__ = ["TrainResult", "TrainState"]


@dataclass
class TrainResult:
    """What a training run of one seed returns (and ``mpcbench train --json`` prints, one line per seed)."""

    kind: str
    scenario: str
    seed: int
    checkpoint: str | None
    pph: float  # greedy, from the empty cell, after training
    actions: int  # environment steps used (invalid actions included)
    episodes: int  # updates (paper: episodes)
    wall_s: float  # training wall time including evaluations (a batch's: shared)
    train_s: float  # training wall time without the periodic evaluations
    cpu_s: float  # training CPU time of this process without the evaluations (robust on a loaded machine)
    converged: bool  # the paper's convergence criterion was met (ppo-paper only)
    invalid_rate: float  # invalid actions / actions over the last update
    evals: list[tuple[int, float, float]] = field(default_factory=list)  # (actions, greedy PPH, training CPU s)
    batch_seeds: list[int] = field(default_factory=list)  # the seeds trained together in one process

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["evals"] = [list(e) for e in self.evals]
        return d


@dataclass
class TrainState:
    """One seed's progress, typed: what its checkpoint records (``progress``) and a resumed run continues from.

    ``info`` holds the agent's own facts (``dispatch``: the features version, the pool of cells, the warm
    start's rules), written flat beside the fields.
    """

    seed: int
    episode: int = 0
    actions: int = 0
    evals: list[tuple[int, float, float]] = field(default_factory=list)  # (actions, greedy PPH, training CPU s)
    scores: list[float] = field(default_factory=list)  # mean trajectory reward of each update (ppo-paper's criterion)
    converged: bool = False
    invalid_rate: float = 0.0
    wall_s: float = 0.0
    train_s: float = 0.0
    cpu_s: float = 0.0
    eval_cpu_s: float = 0.0
    batch_seeds: list[int] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "info"}
        d["evals"] = [list(e) for e in self.evals]
        return {**d, **self.info}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrainState:
        known = {f.name for f in fields(cls)} - {"info"}
        st = cls(**{k: v for k, v in d.items() if k in known}, info={k: v for k, v in d.items() if k not in known})
        st.evals = [tuple(e) for e in st.evals]  # type: ignore[misc]
        st.scores = list(st.scores)
        return st
