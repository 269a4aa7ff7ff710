"""The stored play of a windowed reference: its file format, and its replay through the scoring protocol.

A windowed reference (docs/spec.md section 5, "Cells too large to prove") is the section-4 PPH of a play from
the empty cell; the deterministic simulator makes the play (the action sequence) its own certificate.
:func:`replay_actions` recomputes the windowed PPH of a play through :func:`mpcbench.bench.evaluate` (the same
protocol every controller is scored by); :func:`save_play` / :func:`load_play` keep one in a small JSON file
(format :data:`PLAY_FORMAT`: the scenario's name and content hash, the PPH, where the play came from, the
location list and the actions as location indices). The search that finds plays is
:mod:`mpcbench.baselines.optimum.windowed`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from mpcbench.atomic import write_json_atomic
from mpcbench.bench import HORIZON_S, WARMUP_S, evaluate
from mpcbench.scenario import Scenario, resolve_scenario

__all__ = ["PLAY_FORMAT", "InvalidPlayError", "PlayRecord", "StoredPlay", "load_play", "replay_actions", "save_play"]

PLAY_FORMAT = 1


class InvalidPlayError(ValueError):
    """A stored play does not replay: an action is not valid where it is played, or it ends too early."""


@dataclass(frozen=True)
class StoredPlay:
    """A play read back by :func:`load_play`."""

    scenario: str
    scenario_hash: str
    pph: float
    source: str
    actions: tuple[int, ...]
    locations: tuple[str, ...]
    meta: dict[str, Any]


class PlayRecord(Protocol):
    """What :func:`save_play` writes of a search's result (a
    :class:`~mpcbench.baselines.optimum.windowed.WindowedResult`)."""

    @property
    def pph(self) -> float: ...
    @property
    def actions(self) -> tuple[int, ...]: ...
    @property
    def source(self) -> str: ...
    @property
    def evaluations(self) -> int: ...
    @property
    def decisions(self) -> int: ...
    @property
    def budget(self) -> int: ...
    @property
    def seed(self) -> int: ...
    @property
    def rule_pph(self) -> tuple[tuple[str, float], ...]: ...
    @property
    def search_version(self) -> int: ...


class _PlayController:
    """Plays a stored action list (the suite's controller protocol); raises on an invalid action."""

    name = "stored-play"
    stochastic = False

    def __init__(self, actions: Sequence[int]) -> None:
        self.actions = [int(a) for a in actions]
        self.i = 0

    def reset(self, seed: int | None = None) -> None:
        self.i = 0

    def act(self, observation: Any, info: dict[str, Any]) -> int:
        i = self.i
        if i >= len(self.actions):
            raise InvalidPlayError(f"the play ends after {i} actions, before the end of the window")
        a = self.actions[i]
        mask = info["action_mask"]
        if not (0 <= a < len(mask)) or not mask[a]:
            valid = [j for j, v in enumerate(mask) if v]
            raise InvalidPlayError(f"action {i} ({a}) is not valid (valid there: {valid})")
        self.i = i + 1
        return a


def replay_actions(scenario: Scenario | str, actions: Sequence[int]) -> float:
    """The windowed PPH of a stored play, by :func:`mpcbench.bench.evaluate` from the empty cell.

    Raises :class:`InvalidPlayError` when an action is not valid where it is played, when the play ends
    before the window does, or when it has actions left over after it."""
    sc = resolve_scenario(scenario)
    if not sc.deterministic:
        raise ValueError(f"{sc.name}: a stored play certifies only a deterministic scenario")
    ctl = _PlayController(actions)
    res = evaluate(ctl, sc, name="stored-play", max_invalid=1)
    if ctl.i != len(ctl.actions):
        raise InvalidPlayError(f"the play has {len(ctl.actions) - ctl.i} actions left after the window")
    return res.pph


def save_play(path: str | Path, scenario: Scenario | str, result: PlayRecord) -> Path:
    """Write ``result``'s play as JSON (atomically): scenario name and content hash, PPH, source, the
    location list and the actions as location indices."""
    sc = resolve_scenario(scenario)
    obj = {
        "format": PLAY_FORMAT,
        "kind": "windowed",
        "scenario": sc.name,
        "scenario_hash": sc.content_hash,
        "pph": result.pph,
        "source": result.source,
        "window_s": [WARMUP_S, HORIZON_S],
        "budget": result.budget,
        "seed": result.seed,
        "search_version": result.search_version,
        "evaluations": result.evaluations,
        "decisions": result.decisions,
        "rule_pph": dict(result.rule_pph),
        "locations": list(sc.locations),
        "actions": list(result.actions),
    }
    return write_json_atomic(path, obj, indent=None)


def load_play(path: str | Path, scenario: Scenario | str | None = None) -> StoredPlay:
    """Read a play written by :func:`save_play`; with ``scenario``, check that it is the same cell
    (content hash and locations)."""
    d = json.loads(Path(path).read_text())
    if d.get("format") != PLAY_FORMAT or d.get("kind") != "windowed":
        raise ValueError(f"{path}: not a windowed play of format {PLAY_FORMAT}")
    locs = tuple(d["locations"])
    acts = []
    for a in d["actions"]:
        acts.append(a if isinstance(a, int) else locs.index(a))
    meta = {k: v for k, v in d.items() if k not in ("scenario", "scenario_hash", "pph", "source", "actions")}
    play = StoredPlay(d["scenario"], d["scenario_hash"], float(d["pph"]), d["source"], tuple(acts), locs, meta)
    if scenario is not None:
        sc = resolve_scenario(scenario)
        if sc.content_hash != play.scenario_hash or tuple(sc.locations) != locs:
            raise ValueError(f"{path}: the play is for another cell ({play.scenario}, {play.scenario_hash})")
    return play
