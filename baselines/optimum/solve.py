"""The optimum of a scenario, or its best-known reference (docs/spec.md section 5, docs/optimum.md).

:func:`solve` runs the stages and assembles their findings into the one result type,
:class:`mpcbench.records.OptimumResult`:

1. the bounds (:mod:`.certify`): the simple per-resource bounds and the fluid LP bound;
2. the cyclic stage: with one AGV the K-cyclic CP-SAT model, its replay and the exact certificate
   (:mod:`.cyclic`); with several the constructive heuristics and the fleet model (:mod:`.fleet_search`). Its
   value is *proven* only when a valid bound meets it;
3. the reference stage (:mod:`.reference`): the window bound, and where nothing is proven on a deterministic
   cell the windowed search for a stored play with a higher windowed PPH. With ``jobs`` 2 the search runs in
   a second process beside stage 2 (:mod:`.background`): the same result, in about the longer stage's time.

The reference is then decided from the stages by one rule (:func:`mpcbench.records.best_known_reference`):
the proven optimum, else the larger of the certified cyclic value and the windowed value, of one kind or the
other, never mixed. Every budget is deterministic (:class:`.settings.SolveSettings`), so the same settings give
the same result on any machine; results are cached by content hash and settings (:mod:`.cache`).
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from mpcbench.atomic import write_json_atomic
from mpcbench.records import Bounds, OptimumResult, ReferenceKind
from mpcbench.scenario import Scenario, resolve_scenario

from .background import BackgroundSearch, can_run_beside
from .cache import CacheDirs
from .certify import fluid_bound, long_run_bound, resource_bounds
from .cyclic import cyclic_stage
from .fleet_search import fleet_stage
from .model import model_scope
from .play import save_play
from .reference import stored_windowed, windowed_stage
from .settings import (
    DEFAULT_DETERMINISTIC_TIME,
    DEFAULT_HEURISTIC_STEPS,
    DEFAULT_WINDOWED_BUDGET,
    SolveSettings,
)
from .windowed import WindowedResult

__all__ = ["solve"]


def _quiet(_message: str) -> None:
    pass


def solve(
    scenario: Scenario | str,
    k_max: int = 3,
    deterministic_time: float = DEFAULT_DETERMINISTIC_TIME,
    workers: int = 1,
    seed: int = 0,
    cache: bool = True,
    cache_dir: str | os.PathLike[str] | None = None,
    exact_states: int = 100_000,
    *,
    windowed_budget: int = DEFAULT_WINDOWED_BUDGET,
    heuristic_steps: int = DEFAULT_HEURISTIC_STEPS,
    progress: Callable[[str], None] | None = None,
    play_out: str | os.PathLike[str] | None = None,
    jobs: int = 1,
) -> OptimumResult:
    """The reference of ``scenario`` and what each stage found (module docstring).

    The budgets are :class:`.settings.SolveSettings`' fields (``ValueError`` for one out of range).
    ``cache`` reads and writes ``cache_dir``; by default it reads the user's cache
    (:func:`mpcbench.resources.user_cache_dir`), then the bundled one, and writes the user's; a windowed
    reference's play is written next to its entry (:attr:`~mpcbench.records.OptimumResult.play`: the path as
    found; with ``cache`` False no play is written and it is None). ``play_out`` writes a windowed reference's
    play to that file as well, with or without the cache (the result then names that path), so that a solve
    that keeps nothing still leaves its certificate. ``progress``, when given, is called with a short message as
    each stage starts; it changes nothing else. ``jobs`` 2 or more runs the windowed search in a second process
    alongside the cyclic stage (1: one after the other, in this process); the result is the same.
    """
    say = progress or _quiet
    sc = resolve_scenario(scenario)
    settings = SolveSettings(k_max, deterministic_time, workers, seed, exact_states, windowed_budget, heuristic_steps)
    dirs = CacheDirs.of(cache_dir)
    if cache:
        found = dirs.find(sc, settings)
        if found is not None:
            res, path = found
            say(f"read from the cache ({path})")
            if res.scenario != sc.name:
                res = replace(res, scenario=sc.name)
            if play_out is not None and res.play is not None:
                stored = write_json_atomic(play_out, _read_json(Path(res.play)), indent=None)
                res = replace(res, windowed=replace(res.windowed, play=str(stored)))
            return res
    res, play = _solve_uncached(sc, settings, say, dirs if cache else None, jobs)
    if cache:
        res = dirs.store(sc, settings, res, play)
    if play_out is not None and play is not None:
        res = replace(res, windowed=replace(res.windowed, play=str(save_play(play_out, sc, play))))
    return res


def _read_json(path: Path) -> object:
    return json.loads(path.read_text(encoding="utf-8"))


def _solve_uncached(
    sc: Scenario, settings: SolveSettings, say: Callable[[str], None], dirs: CacheDirs | None, jobs: int
) -> tuple[OptimumResult, WindowedResult | None]:
    """The stages, then the result; with the windowed play when it is the reference (to be stored)."""
    t_start = time.perf_counter()
    search: WindowedResult | BackgroundSearch | None = None
    if jobs > 1 and sc.deterministic and settings.windowed_budget > 0 and can_run_beside():
        search = stored_windowed(sc, settings, dirs)
        if search is None:
            say(f"windowed search ({settings.windowed_budget} play equivalents) started in a second process")
            search = BackgroundSearch(sc, settings.windowed_budget, settings.seed)
    with search if isinstance(search, BackgroundSearch) else contextlib.nullcontext():
        say("simple bounds and the fluid LP bound")
        simple = resource_bounds(sc)
        fluid = fluid_bound(sc)
        several = sc.deterministic and sc.n_agv > 1 and model_scope(sc) is not None
        stage = (fleet_stage if several else cyclic_stage)(sc, settings, simple, fluid, say)
        windowed, window_bound, rules, wres, msgs = windowed_stage(sc, settings, stage.proven, say, dirs, search)
    res = OptimumResult(
        scenario=sc.name,
        content_hash=sc.content_hash,
        stochastic=not sc.deterministic,
        cyclic=stage,
        windowed=windowed,
        bounds=Bounds(simple, fluid, long_run_bound(simple, fluid, stage), window_bound),
        rules=rules,
        settings=settings.to_dict(),
        solve_s=round(time.perf_counter() - t_start, 3),
        messages=msgs,
    )
    return res, (wres if res.kind is ReferenceKind.WINDOWED else None)
