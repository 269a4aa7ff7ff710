"""The optimum of a scenario, or its best-known reference (docs/spec.md section 5).

:func:`solve` searches ``K = 1 .. k_max`` release cycles per period with the model
of :mod:`mpcbench.baselines.optimum.model`, minimising the period ``T`` for each ``K``
(warm-started with the best smaller schedule repeated, fixed seed, one worker,
one CP-SAT *deterministic* time limit per ``K``). The best schedule becomes actions (a ramp-up from the
empty cell, then the cycle) and is replayed with :func:`mpcbench.replay.cycle_rate`;
only a replayed rate that equals the model's ``3600 K / T`` counts. The value is
called *proven* (status ``optimal``) only when a valid upper bound meets it: one
of the simple bounds of :mod:`mpcbench.bounds`, the fluid LP bound of :mod:`mpcbench.relaxation`
or the exact maximum cycle ratio of :mod:`mpcbench.baselines.optimum.exact` (run on small cells).
Otherwise it is "the best K-cyclic schedule for K <= k_max" (the *cyclic* best-known value), and on a
deterministic cell the windowed search of :mod:`mpcbench.baselines.optimum.windowed` looks for a stored
play with a higher windowed PPH (the *windowed* best-known value, compared with the window bound); the
reference is the larger of the two, of one kind or the other, never mixed.

Every budget is deterministic (CP-SAT's deterministic time with one worker, counts of simulated
decisions and states), so the same settings give the same result on any machine. Results are cached as
JSON, keyed by the scenario's content hash and the solver settings, written atomically (a temporary
file, then :func:`os.replace`); a windowed reference's play is stored next to its entry
(``<entry>.play.json``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from fractions import Fraction
from pathlib import Path
from typing import Any

from ortools.sat.python import cp_model

from mpcbench import relaxation
from mpcbench.atomic import write_json_atomic
from mpcbench.bounds import availability_bounds, simple_bounds
from mpcbench.records import (
    MODEL_VERSION,  # bump when the model or the result format changes (invalidates the cache)
    ROUTE_MARKER,
    KResult,
    KStatus,
    OptimumStatus,
    Reference,
    ReferenceKind,
    RouteSchedule,
    best_known_reference,
)
from mpcbench.replay import SequenceError, cycle_rate
from mpcbench.resources import bundled_cache_dir, user_cache_dir
from mpcbench.scenario import Scenario, resolve_scenario
from mpcbench.sim import Cell

from .background import BackgroundSearch, can_run_beside
from .exact import exact_optimum
from .fleet import FleetModel, FleetSchedule, RouteController, route_rate
from .heuristic import HeuristicSchedule, best_heuristic
from .model import CyclicModel, Schedule, model_scope, serial_period, serial_schedule
from .windowed import DEFAULT_BUDGET as DEFAULT_WINDOWED_BUDGET
from .windowed import WindowedResult, load_play, replay_actions, save_play, stored_search, windowed_search

__all__ = [
    "DEFAULT_DETERMINISTIC_TIME",
    "DEFAULT_HEURISTIC_STEPS",
    "DEFAULT_WINDOWED_BUDGET",
    "MODEL_VERSION",
    "KResult",
    "KStatus",
    "OptimumResult",
    "OptimumStatus",
    "ReplayMismatch",
    "RouteSchedule",
    "solve",
]


DEFAULT_DETERMINISTIC_TIME = 1.0  # CP-SAT deterministic time per K (about 15 CPU s on the small models)
DEFAULT_HEURISTIC_STEPS = 300_000  # several AGVs: simulated decisions of the constructive heuristics
RAMP_STATES = 200_000  # states of the breadth-first ramp-up search
FLEET_REPLAY_STEPS = 200_000  # several AGVs: route-following requests of all replays together
PROBE_DETERMINISTIC_TIME = 0.5  # several AGVs: completing the serial hint of the first K
_REL = 1e-9  # tolerance when a float bound is compared with an exact rate
_LP_REL = 1e-6  # the fluid LP bound carries a safety margin (relative 1e-7): "meets" within this
PLAY_SUFFIX = ".play.json"
#: Older model versions whose cyclic stage (bounds, K search, replay and exact certificates) this version
#: computes unchanged: a cache entry of one of them for the same settings gives its cyclic result, and only
#: the reference (the windowed search) is redone. Version 9 changed the cyclic stage (several AGVs: the larger K
#: are abandoned when a smaller one runs out of time below the heuristics), so none is.
CYCLIC_COMPATIBLE: tuple[int, ...] = ()


class ReplayMismatch(UserWarning):
    """The replayed rate of a CP-SAT schedule differs from the model's value (a model bug)."""


@dataclass(frozen=True)
class OptimumResult:
    """The optimum of one scenario (PyJobShop style: ``objective``, ``bound``, ``status``, ``runtime``)."""

    scenario: str
    content_hash: str
    pph: float  # best value found, certified by replay (0 when none)
    cpsat_pph: float | None  # the CP-SAT model's own best value
    exact_pph: float | None  # exact maximum cycle ratio (None where not run or too large)
    period_s: int | None
    products_per_cycle: int | None
    status: OptimumStatus
    proven: bool
    upper_bound_pph: float | None  # the best valid upper bound on any controller's PPH
    bounds: dict[str, float]  # simple bounds: machine, agv, wpc
    cycle: tuple[str, ...]  # location names, one per action (empty for a fleet schedule)
    ramp_up: tuple[str, ...]
    replay_pph: float | None  # exact steady rate of the replayed best CP-SAT schedule
    replay_ok: bool
    per_k: tuple[KResult, ...]
    solve_s: float
    message: str = ""  # what the cyclic stage found (bounds, K search, replay, exact certificate)
    exact_states: int | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    source: str = ""  # what gave ``pph``: "cp-sat", "exact", or a heuristic (e.g. "heuristic: the fifo rule's ...")
    reference_message: str = ""  # what the reference stage found (the windowed play, a window bound below a play)
    routes: RouteSchedule | None = None  # several AGVs: the certified fleet schedule (route following)
    # the reference (docs/spec.md section 5): the best known value, its kind, its bounds and gap
    best_known_pph: float | None = None  # proven optimum, else max(certified cyclic, windowed); None: nothing
    reference: str | None = None  # "proven" | "cyclic" | "windowed" | "availability" (stochastic) | None
    fluid_bound_pph: float | None = None  # mpcbench.relaxation.fluid_bound_pph (deterministic cells)
    window_bound_pph: float | None = None  # mpcbench.relaxation.window_bound_pph (deterministic cells)
    gap: float | None = None  # (bound - best known) / bound, the bound of the reference's kind
    best_known_play: str | None = None  # the stored play of a windowed reference (a path), else None
    # the windowed search (deterministic cells whose value is not proven)
    windowed_pph: float | None = None
    windowed_source: str = ""
    windowed_evaluations: int | None = None
    windowed_decisions: int | None = None
    rule_pph: dict[str, float] = field(default_factory=dict)  # the classical rules' windowed PPH
    best_rule: str | None = None  # the classical rule with the highest windowed PPH

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", OptimumStatus(self.status))

    @property
    def reference_value(self) -> Reference | None:
        """The reference as a :class:`mpcbench.records.Reference` (its one wording: ``describe()``); None
        when there is nothing to compare with."""
        if self.reference is None or self.best_known_pph is None:
            return None
        return Reference(
            float(self.best_known_pph),
            ReferenceKind(self.reference),
            upper_bound_pph=self.upper_bound_pph,
            window_bound_pph=self.window_bound_pph,
        )

    @property
    def has_schedule(self) -> bool:
        """Whether a certified schedule comes with the value (a cycle to replay, or a fleet's routes)."""
        return bool(self.cycle) or self.routes is not None

    # PyJobShop-style names
    @property
    def objective(self) -> float:
        return self.pph

    @property
    def bound(self) -> float | None:
        return self.upper_bound_pph

    @property
    def runtime(self) -> float:
        return self.solve_s

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON values (``routes`` is None unless several AGVs follow routes)."""
        d = asdict(self)
        d["status"] = self.status.value
        d["cycle"] = list(self.cycle)
        d["ramp_up"] = list(self.ramp_up)
        d["per_k"] = [k.to_dict() for k in self.per_k]
        d["routes"] = None if self.routes is None else self.routes.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OptimumResult:
        """Read a cached result; one of an older format (a fleet schedule in ``cycle`` behind a
        ``"@route:<mode>"`` ramp-up) is read into ``routes``."""
        d = dict(d)
        d["cycle"] = tuple(d["cycle"])
        d["ramp_up"] = tuple(d["ramp_up"])
        d["per_k"] = tuple(KResult.from_dict(k) for k in d["per_k"])
        routes = d.get("routes")
        d["routes"] = None if routes is None else RouteSchedule.from_dict(routes)
        if d["ramp_up"] and d["ramp_up"][0].startswith(ROUTE_MARKER):
            d["routes"] = RouteSchedule(d["ramp_up"][0][len(ROUTE_MARKER) :], d["cycle"])
            d["cycle"], d["ramp_up"] = (), ()
        return cls(**d)


# ---------------------------------------------------------------------------------------------------
def _status_name(code: int) -> KStatus:
    return {
        cp_model.OPTIMAL: KStatus.OPTIMAL,
        cp_model.FEASIBLE: KStatus.FEASIBLE,
        cp_model.INFEASIBLE: KStatus.INFEASIBLE,
    }.get(code, KStatus.UNKNOWN)


def _solve_k(
    sc: Scenario, k: int, t_lb: int, t_ub: int, hint: Schedule | None, det_time: float, workers: int, seed: int
) -> tuple[str, Schedule | None, int | None, float]:
    """Minimise T for ``k`` products per period within ``det_time`` of CP-SAT's deterministic time:
    (status, schedule, lower bound on T, seconds)."""
    t0 = time.perf_counter()
    cm = CyclicModel(sc, k, t_lb, t_ub)
    if hint is not None:
        cm.add_hint(hint)
    solver = cp_model.CpSolver()
    p = solver.parameters
    p.max_deterministic_time = det_time
    p.num_workers = workers
    p.random_seed = seed
    code = solver.Solve(cm.model)
    status = _status_name(code)
    sched = cm.extract(solver) if code in (cp_model.OPTIMAL, cp_model.FEASIBLE) else None
    lb = None
    if code in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        lb = max(t_lb, math.ceil(solver.BestObjectiveBound() - 1e-6))
    elif code == cp_model.INFEASIBLE:
        lb = t_ub + 1
    return status, sched, lb, time.perf_counter() - t0


def _rate(s: Schedule) -> Fraction:
    return Fraction(s.k, s.period)


def _greedy_ramp_ups(sc: Scenario, s: Schedule, passes: int):
    """Ramp-ups that play the cycle's moves in order from the empty cell, skipping a move whose pickup is not
    valid yet (its product is not there, or its drop is not possible); one candidate after every pass."""
    cell = Cell(sc)
    acts: list[int] = []
    moves = [(s.moves[x].pick, s.moves[x].drop) for x in s.order]
    for _ in range(passes):
        for pick, drop in moves:
            if cell.deadlock:
                return
            if not cell.mask[pick]:
                continue
            cell.step(pick)
            acts.append(pick)
            if cell.deadlock:
                return
            a = drop if cell.mask[drop] else cell.mask.index(1)  # the product's own next drop (FIFO)
            cell.step(a)
            acts.append(a)
        yield list(acts)


def _on_orbit(cell: Cell, cycle: list[int], target: Fraction) -> bool:
    """Does one lap of ``cycle`` from ``cell`` come back to the same state at rate ``target``?"""
    c = cell.clone()
    key = c.state_key()
    t0, f0 = c.time, c.finished
    for a in cycle:
        if c.deadlock or not c.mask[a]:
            return False
        c.step(a)
    return c.time > t0 and Fraction(c.finished - f0, c.time - t0) == target and c.state_key() == key


def _bfs_ramp_up(sc: Scenario, s: Schedule, max_states: int) -> list[int] | None:
    """Shortest action sequence from the empty cell to a state on the cycle's orbit (breadth-first, bounded).

    Candidates are the states where the AGV stands empty where the cycle's last drop is, with
    as many WPCs at the source as the schedule has there; each is tested with one lap of the cycle.
    """
    cycle = s.actions()
    target = _rate(s)
    start_loc = s.moves[s.order[-1]].drop
    in_cell = sum(s.heights[x] for x, mv in enumerate(s.moves) if mv.drop_machine is None)
    free = sc.n_wpc - in_cell
    root = Cell(sc)
    seen = {root.state_key(): 0}
    parent: list[tuple[int, int]] = [(-1, -1)]
    queue = [root]
    head = 0
    while head < len(queue):
        cell = queue[head]
        idx = head
        head += 1
        agv = cell.agvs[0]
        if agv.load is None and agv.loc == start_loc and cell.source_free == free and _on_orbit(cell, cycle, target):
            path: list[int] = []
            while parent[idx][0] >= 0:
                idx, a = parent[idx]
                path.append(a)
            return path[::-1]
        if len(queue) >= max_states:
            continue  # stop growing, but still test what is queued
        for a, v in enumerate(cell.mask):
            if not v:
                continue
            nxt = cell.clone()
            nxt.step(a)
            key = nxt.state_key()
            if key not in seen:
                seen[key] = len(queue)
                parent.append((idx, a))
                queue.append(nxt)
        queue[idx] = None  # type: ignore[call-overload]  # free memory of expanded states
    return None


def _replay(
    sc: Scenario, s: Schedule, ramp_states: int = RAMP_STATES
) -> tuple[Fraction | None, list[int], list[int], str]:
    """Replay a ramp-up + the cycle; the steady rate, or None with the reason.

    The first ramp-up tried plays, in frame ``f``, the moves of height ``<= f``. The simulator
    decides as soon as an action is valid, so in the emptier cell of the ramp-up an action of
    the steady state may not be valid yet; then ramp-ups that skip moves not yet possible
    (:func:`_greedy_ramp_ups`) are tried, and last a breadth-first search of the simulator's states for
    one on the cycle's orbit (:func:`_bfs_ramp_up`). Only the cycle is certified; any valid ramp-up will do.
    """
    cyc = s.actions()
    target = _rate(s)
    first_why = ""
    best: tuple[Fraction | None, list[int]] = (None, [])

    def candidates():
        yield s.ramp_up()
        yield from _greedy_ramp_ups(sc, s, max(s.heights) + 6)
        bfs = _bfs_ramp_up(sc, s, ramp_states)
        if bfs is not None:
            yield bfs

    for i, ramp in enumerate(candidates()):
        try:
            cr = cycle_rate(sc, ramp, cyc)
        except (SequenceError, RuntimeError) as e:
            first_why = first_why or str(e)
            continue
        if cr.deadlock:
            first_why = first_why or "the replay deadlocks"
            continue
        if cr.rate == target:
            return cr.rate, ramp, cyc, ""
        if i == 0 or best[0] is None:
            best = (cr.rate, ramp)
    return best[0], best[1], cyc, first_why


def _settings(
    k_max: int,
    deterministic_time: float,
    workers: int,
    seed: int,
    exact_states: int,
    windowed_budget: int,
    heuristic_steps: int,
) -> dict[str, Any]:
    """The cache key's settings: everything the result depends on (the bounds' version included)."""
    return {
        "k_max": k_max,
        "deterministic_time": deterministic_time,
        "workers": workers,
        "seed": seed,
        "exact_states": exact_states,
        "windowed_budget": windowed_budget,
        "heuristic_steps": heuristic_steps,
        "bound_version": getattr(relaxation, "BOUND_VERSION", 1),
        "model_version": MODEL_VERSION,
    }


def _cache_path(cache_dir: Path, content_hash: str, settings: dict[str, Any]) -> Path:
    key = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:12]
    return cache_dir / f"{content_hash}-{key}.json"


def _bounds(sc: Scenario) -> dict[str, float]:
    """The simple bounds; on a stochastic scenario the availability-adjusted ones (long-run expected PPH)."""
    b = simple_bounds(sc) if sc.deterministic else availability_bounds(sc)
    return {"machine": b.machine, "agv": b.agv, "wpc": b.wpc}


def _fluid(sc: Scenario) -> float | None:
    """The fluid LP bound on the long-run PPH (:func:`mpcbench.relaxation.fluid_bound_pph`), deterministic cells."""
    if not sc.deterministic:
        return None
    v = relaxation.fluid_bound_pph(sc)
    return float(v) if math.isfinite(v) else None


def _best_bound(bounds: dict[str, float], fluid: float | None) -> float:
    """The best valid long-run upper bound before any search: the simple bounds and the fluid LP."""
    return min([*bounds.values(), *([] if fluid is None else [fluid])], default=math.inf)


def _period_lb(k: int, best_bound: float) -> int:
    """Least period (s) of a K-cyclic schedule that the best simple bound allows."""
    return 1 if not math.isfinite(best_bound) else max(1, math.floor(3600 * k / best_bound * (1 - _REL)))


def _meets(value: float, bound: float | None, rel: float = _REL) -> bool:
    return bound is not None and math.isfinite(bound) and value >= bound * (1 - rel)


def _meets_any(value: float, bounds: dict[str, float], fluid: float | None) -> bool:
    """Whether a certified value meets a simple bound, or the fluid LP bound within its safety margin."""
    return _meets(value, min(bounds.values(), default=math.inf)) or _meets(value, fluid, _LP_REL)


# ---------------------------------------------------------------------------------------------------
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
    """The best K-cyclic schedule for ``K <= k_max`` release cycles per period, replayed and, where possible,
    proven; where not, the best-known reference (cyclic or windowed, module docstring).

    ``deterministic_time`` is CP-SAT's deterministic time per K (not seconds: the same on every machine),
    ``workers`` and ``seed`` are CP-SAT's (one worker: the search is reproducible). The exact certificate
    runs when no bound meets the value and the cell has at most ``exact_states`` decision states (0: never).
    ``windowed_budget`` is the windowed search's budget in play equivalents (0: no windowed search),
    ``heuristic_steps`` the simulated decisions of the constructive heuristics (several AGVs).
    ``cache`` reads and writes ``cache_dir``; by default it reads the user's cache
    (:func:`mpcbench.resources.user_cache_dir`), then the bundled one, and writes the user's; a windowed
    reference's play is written next to its entry (``best_known_play``: the path as found; with ``cache``
    False no play is written and ``best_known_play`` is None). ``play_out`` writes a windowed reference's play
    to that file as well, with or without the cache (``best_known_play`` is then that path), so that a solve
    that keeps nothing still leaves its certificate. ``progress``, when given, is called with a short message as
    each stage starts; it changes nothing else (neither the result nor the cache key). ``jobs`` 2 or more runs
    the windowed search in a second process alongside the cyclic stage (:mod:`.background`): the same result,
    in about the longer stage's time instead of both stages' (1: one after the other, in this process).
    """
    say = progress or _quiet
    sc = resolve_scenario(scenario)
    settings = _settings(k_max, deterministic_time, workers, seed, exact_states, windowed_budget, heuristic_steps)
    write_dir, read_dirs = _cache_dirs(cache_dir)
    if cache:
        for cdir in read_dirs:
            path = _cache_path(cdir, sc.content_hash, settings)
            res = _read_entry(path, sc.content_hash)
            if res is not None:
                say(f"read from the cache ({path})")
                res = _renamed(res, sc.name)
                if play_out is not None and res.best_known_play is not None:
                    stored = json.loads(Path(res.best_known_play).read_text(encoding="utf-8"))
                    res = replace(res, best_known_play=str(write_json_atomic(play_out, stored, indent=None)))
                return res
    cyclic = _compatible_cyclic(sc, settings, read_dirs) if cache else None
    if cyclic is not None:
        say("cyclic stage from a cache entry of a compatible model version; the reference is redone")
        res, play = _with_reference(sc, cyclic, _fluid(sc), windowed_budget, seed, time.perf_counter(), say, read_dirs)
    else:
        res, play = _solve_uncached(
            sc,
            k_max,
            deterministic_time,
            workers,
            seed,
            exact_states,
            windowed_budget,
            heuristic_steps,
            settings,
            say,
            read_dirs if cache else [],
            jobs,
        )
    if cache:
        path = _cache_path(write_dir, sc.content_hash, settings)
        if play is not None:
            play_path = save_play(_play_path(path), sc, play)
            res = replace(res, best_known_play=str(play_path))
        write_json_atomic(path, _entry_dict(res))
    if play_out is not None and play is not None:
        res = replace(res, best_known_play=str(save_play(play_out, sc, play)))
    return res


def _compatible_cyclic(sc: Scenario, settings: dict[str, Any], dirs: list[Path]) -> OptimumResult | None:
    """The cyclic result of a cache entry whose cyclic stage is this one's: of this model version or one of
    :data:`CYCLIC_COMPATIBLE`, with the same settings but for the windowed budget (the cyclic stage does not
    depend on it); its reference (and the reference's message) removed and the settings made these. None when
    there is none. The cyclic stage is deterministic, so this is what solving it again gives."""
    versions = (MODEL_VERSION, *CYCLIC_COMPATIBLE)
    loose = ("model_version", "windowed_budget")
    want = {k: v for k, v in settings.items() if k not in loose}
    for cdir in dirs:
        for path in sorted(cdir.glob(f"{sc.content_hash}-*.json")):
            if path.name.endswith(PLAY_SUFFIX):
                continue
            try:
                old = OptimumResult.from_dict(json.loads(path.read_text(encoding="utf-8")))
            except (OSError, ValueError, TypeError, KeyError):
                continue
            got = {k: v for k, v in old.settings.items() if k not in loose}
            if old.content_hash != sc.content_hash or old.settings.get("model_version") not in versions or got != want:
                continue
            return replace(
                old,
                reference_message="",
                settings=settings,
                best_known_pph=None,
                reference=None,
                gap=None,
                best_known_play=None,
                windowed_pph=None,
                windowed_source="",
                windowed_evaluations=None,
                windowed_decisions=None,
                rule_pph={},
                best_rule=None,
            )
    return None


def _play_path(entry: Path) -> Path:
    """The stored play of a cache entry: the same stem, ``.play.json``."""
    return entry.with_name(entry.name[: -len(".json")] + PLAY_SUFFIX)


def _entry_dict(res: OptimumResult) -> dict[str, Any]:
    """The cache file's JSON: ``best_known_play`` as the play's file name (it lies next to the entry)."""
    d = res.to_dict()
    if res.best_known_play is not None:
        d["best_known_play"] = Path(res.best_known_play).name
    return d


def _read_entry(path: Path, content_hash: str) -> OptimumResult | None:
    """A cache entry of this content hash and model version, with ``best_known_play`` the path of its play
    as found; None when missing, corrupt, outdated, or a windowed reference whose play file is missing."""
    if not path.is_file():
        return None
    try:
        res = OptimumResult.from_dict(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, TypeError, KeyError):
        return None  # a corrupt or outdated file: solve again
    if res.content_hash != content_hash or res.settings.get("model_version") != MODEL_VERSION:
        return None
    if res.reference == ReferenceKind.WINDOWED.value:
        play = _play_path(path)
        if not play.is_file():
            return None
        res = replace(res, best_known_play=str(play))
    return res


def _cache_dirs(cache_dir: str | os.PathLike[str] | None) -> tuple[Path, list[Path]]:
    """The folder results are written to, and the folders read, in order: an explicit ``cache_dir``
    alone, else the user's cache and then the bundled, read-only one."""
    if cache_dir is not None:
        return Path(cache_dir), [Path(cache_dir)]
    user = user_cache_dir()
    return user, [user, bundled_cache_dir()]


def cached_optimum(scenario: Scenario | str, cache_dir: str | os.PathLike[str] | None = None) -> OptimumResult | None:
    """The cached result of the scenario's content hash, if any (never solves).

    With several cached settings, the proven result first, then the highest best-known PPH.
    """
    sc = resolve_scenario(scenario)
    found = []
    paths = [
        p
        for cdir in _cache_dirs(cache_dir)[1]
        for p in sorted(cdir.glob(f"{sc.content_hash}-*.json"))
        if not p.name.endswith(PLAY_SUFFIX)
    ]
    for path in paths:
        res = _read_entry(path, sc.content_hash)
        if res is not None:
            found.append(res)
    if not found:
        return None
    return _renamed(max(found, key=lambda r: (r.proven, r.best_known_pph or 0.0, r.pph)), sc.name)


def _renamed(res: OptimumResult, name: str) -> OptimumResult:
    if res.scenario == name:
        return res
    d = res.to_dict()
    d["scenario"] = name
    return OptimumResult.from_dict(d)


def _quiet(_message: str) -> None:
    pass


def _solve_uncached(
    sc: Scenario,
    k_max: int,
    det_time: float,
    workers: int,
    seed: int,
    exact_states: int,
    windowed_budget: int,
    heuristic_steps: int,
    settings: dict[str, Any],
    say: Callable[[str], None] = _quiet,
    play_dirs: list[Path] | None = None,
    jobs: int = 1,
) -> tuple[OptimumResult, WindowedResult | None]:
    """The cyclic search (one AGV or a fleet), then on a deterministic cell whose value is not proven the
    windowed search (or a stored play of the same search in ``play_dirs``, :func:`_stored_windowed`); the
    result with its reference, and the windowed play when it is the reference. With ``jobs`` > 1 the windowed
    search starts first, in a second process, and is stopped if the cyclic stage proves the value."""
    t_start = time.perf_counter()
    play_dirs = play_dirs or []
    windowed: WindowedResult | BackgroundSearch | None = None
    if jobs > 1 and sc.deterministic and windowed_budget > 0 and can_run_beside():
        windowed = _stored_windowed(sc, windowed_budget, seed, play_dirs)
        if windowed is None:
            say(f"windowed search ({windowed_budget} play equivalents) started in a second process")
            windowed = BackgroundSearch(sc, windowed_budget, seed)
    with windowed if isinstance(windowed, BackgroundSearch) else contextlib.nullcontext():
        say("simple bounds and the fluid LP bound")
        bounds = _bounds(sc)
        fluid = _fluid(sc)
        scope = model_scope(sc)
        if scope is not None and sc.deterministic and sc.n_agv > 1:
            res = _solve_fleet(
                sc, k_max, det_time, workers, seed, settings, bounds, fluid, heuristic_steps, t_start, say
            )
        else:
            res = _solve_cyclic(sc, k_max, det_time, workers, seed, exact_states, settings, bounds, fluid, t_start, say)
        return _with_reference(sc, res, fluid, windowed_budget, seed, t_start, say, play_dirs, windowed)


def _with_reference(
    sc: Scenario,
    res: OptimumResult,
    fluid: float | None,
    windowed_budget: int,
    seed: int,
    t_start: float,
    say: Callable[[str], None],
    play_dirs: list[Path],
    windowed: WindowedResult | BackgroundSearch | None = None,
) -> tuple[OptimumResult, WindowedResult | None]:
    """Add the reference to a cyclic result (docs/spec.md section 5): the windowed search where the value is
    not proven (deterministic cells), the window bound, the best known value, its kind and its gap.
    ``windowed``: the search's result already found (a stored play), or the search running in a second
    process; None: look for a stored play, else search here."""
    msgs: list[str] = []
    wres: WindowedResult | None = None
    window_bound = None
    if sc.deterministic:
        say("window bound (LP)")
        window_bound = float(relaxation.window_bound_pph(sc))
        if not res.proven and windowed_budget > 0:
            if isinstance(windowed, BackgroundSearch):
                say("windowed search: waiting for its process")
                wres = windowed.result()
            else:
                wres = windowed or _stored_windowed(sc, windowed_budget, seed, play_dirs)
                if wres is None:
                    say(f"windowed search ({windowed_budget} play equivalents)")
                    wres = windowed_search(sc, budget=windowed_budget, seed=seed)
                else:
                    say("windowed search: a stored play of the same search, replayed")
            if wres.pph > window_bound + 1e-9:
                msg = f"WINDOW BOUND BELOW A PLAY on {sc.name}: a play reaches {wres.pph:.1f}, bound {window_bound:.1f}"
                warnings.warn(msg, stacklevel=3)
                msgs.append(msg)
    cyclic = res.pph if res.pph > 0 and (res.has_schedule or res.proven) else None
    ref = best_known_reference(
        proven=res.proven,
        cyclic_pph=cyclic,
        windowed_pph=None if wres is None else wres.pph,
        upper_bound_pph=res.upper_bound_pph,
        window_bound_pph=window_bound,
        stochastic=not sc.deterministic,
    )
    if ref is not None and ref.kind is ReferenceKind.WINDOWED and wres is not None:
        gap = "" if ref.gap is None else f", gap {100 * ref.gap:.2f}% to the window bound {window_bound:.2f}"
        msgs.append(f"windowed best-known play ({wres.source}): {wres.pph:.1f} PPH{gap}")
    best_rule = None if wres is None or not wres.rule_pph else wres.best_rule[0]
    res = replace(
        res,
        best_known_pph=None if ref is None or ref.is_bound else ref.pph,
        reference=None if ref is None else ref.kind.value,
        fluid_bound_pph=fluid,
        window_bound_pph=window_bound,
        gap=None if ref is None or ref.gap is None else round(ref.gap, 6),
        windowed_pph=None if wres is None else wres.pph,
        windowed_source="" if wres is None else wres.source,
        windowed_evaluations=None if wres is None else wres.evaluations,
        windowed_decisions=None if wres is None else wres.decisions,
        rule_pph={} if wres is None else dict(wres.rule_pph),
        best_rule=best_rule,
        reference_message="; ".join(msgs),
        solve_s=round(time.perf_counter() - t_start, 3),
    )
    return res, (wres if ref is not None and ref.kind is ReferenceKind.WINDOWED else None)


def _stored_windowed(sc: Scenario, budget: int, seed: int, dirs: list[Path]) -> WindowedResult | None:
    """The windowed search's result for ``sc``, ``budget`` and ``seed`` from a play stored in ``dirs`` (the
    entry of other settings, e.g. of an older bound version: the search does not depend on the bounds), if
    one is there and replays to its PPH; None otherwise. The search is deterministic, so this is its result."""
    for d in dirs:
        for path in sorted(d.glob(f"{sc.content_hash}-*{PLAY_SUFFIX}")):
            try:
                play = load_play(path, sc)
            except (OSError, ValueError, KeyError, TypeError):
                continue
            found = stored_search(play, budget, seed)
            try:
                if found is not None and replay_actions(sc, found.actions) == found.pph:
                    return found
            except ValueError:  # it does not replay: not a result of this cell
                continue
    return None


def _solve_cyclic(
    sc: Scenario,
    k_max: int,
    det_time: float,
    workers: int,
    seed: int,
    exact_states: int,
    settings: dict[str, Any],
    bounds: dict[str, float],
    fluid: float | None,
    t_start: float,
    say: Callable[[str], None] = _quiet,
) -> OptimumResult:
    """One AGV: the K search, the replay certificate and the exact certificate (module docstring)."""
    best_bound = _best_bound(bounds, fluid)
    names = sc.locations
    scope = model_scope(sc)
    if scope is not None:
        return OptimumResult(
            scenario=sc.name,
            content_hash=sc.content_hash,
            pph=0.0,
            cpsat_pph=None,
            exact_pph=None,
            period_s=None,
            products_per_cycle=None,
            status=OptimumStatus.NOT_SOLVED,
            proven=False,
            upper_bound_pph=best_bound if math.isfinite(best_bound) else None,
            bounds=bounds,
            cycle=(),
            ramp_up=(),
            replay_pph=None,
            replay_ok=False,
            per_k=(),
            solve_s=time.perf_counter() - t_start,
            message=f"not solved: {scope}; only the "
            + ("bounds" if sc.deterministic else "availability-adjusted bounds (long-run expected PPH)")
            + " are reported",
            settings=settings,
        )

    n_rel = len(sc.release_sequence)
    serial = serial_period(sc)
    per_k: list[KResult] = []
    scheds: list[Schedule] = []
    best: Schedule | None = None
    for rep in range(1, k_max + 1):
        k = rep * n_rel
        if best is not None and _meets_any(3600 * float(_rate(best)), bounds, fluid):
            per_k.append(KResult(k, KStatus.SKIPPED, None, None, None, 0.0))
            continue
        t_lb = _period_lb(k, best_bound)
        t_ub = rep * serial
        first_hint = None
        if not scheds:  # nothing to repeat yet: one product at a time, timed by the simulator
            first_hint = serial_schedule(sc, k)
            if first_hint is not None:
                t_ub = min(t_ub, first_hint.period)
        cut = False
        if best is not None:  # only schedules strictly better than the incumbent are of interest
            cap = math.ceil(k / _rate(best)) - 1
            if cap < t_ub:
                t_ub, cut = cap, True
        if t_ub < t_lb:
            per_k.append(KResult(k, KStatus.DOMINATED if cut else KStatus.INFEASIBLE, None, None, 3600 * k / t_lb, 0.0))
            continue
        hint = next((s for s in sorted(scheds, key=_rate, reverse=True) if k % s.k == 0), first_hint)
        say(f"K={k} of {k_max * n_rel}: CP-SAT, deterministic time {det_time:g}")
        status, sched, lb, secs = _solve_k(sc, k, t_lb, t_ub, hint, det_time, workers, seed)
        if status is KStatus.INFEASIBLE and cut:
            status = KStatus.DOMINATED
        bound_pph = None if lb is None else 3600 * k / lb
        if sched is not None:
            scheds.append(sched)
            if best is None or _rate(sched) > _rate(best):
                best = sched
        per_k.append(
            KResult(
                k,
                status,
                3600 * k / sched.period if sched else None,
                sched.period if sched else None,
                bound_pph,
                round(secs, 3),
            )
        )

    # replay, best first: the best CP-SAT schedule must replay at its model rate
    cpsat_rate = _rate(best) if best is not None else None
    replay_rate: Fraction | None = None
    replay_ok = False
    chosen: tuple[Schedule, list[int], list[int]] | None = None
    msgs: list[str] = []
    if scheds:
        say("replay of the best schedule in the simulator")
    for i, s in enumerate(sorted(scheds, key=_rate, reverse=True)):
        rate, ramp, cyc, why = _replay(sc, s)
        if i == 0:
            replay_rate = rate
            replay_ok = rate == _rate(s)
            if not replay_ok:
                msg = (
                    f"REPLAY MISMATCH on {sc.name}: CP-SAT K={s.k} T={s.period} ({3600 * float(_rate(s)):.4f} PPH) "
                    f"replays at {'nothing' if rate is None else f'{3600 * float(rate):.4f} PPH'} {why}".rstrip()
                )
                warnings.warn(msg, ReplayMismatch, stacklevel=3)
                msgs.append(msg)
        if rate is not None and rate == _rate(s):
            chosen = (s, ramp, cyc)
            break

    # the certificate
    pph = 3600 * float(_rate(chosen[0])) if chosen else 0.0
    exact_pph = None
    n_states = None
    exact_cycle: tuple[list[int], list[int], int, int] | None = None  # ramp-up, cycle, period, products
    # one AGV only: with several the decision states multiply past any useful limit on all but toy cells
    if exact_states > 0 and sc.n_agv == 1 and not (chosen and _meets_any(pph, bounds, fluid)):
        say(f"exact certificate (at most {exact_states} states)")
        ex = exact_optimum(sc, max_states=exact_states)
        if ex is not None:
            exact_pph, n_states = ex.pph, ex.states
            if chosen is not None and ex.rate != _rate(chosen[0]):
                msg = f"DISAGREEMENT on {sc.name}: exact {ex.pph:.4f} PPH, CP-SAT certified {pph:.4f} PPH"
                if ex.rate > _rate(chosen[0]):
                    msg += f" (the optimum needs a cycle CP-SAT did not reach with K <= {k_max * n_rel})"
                warnings.warn(msg, stacklevel=3)
                msgs.append(msg)
            elif chosen is None and ex.rate > 0:
                msgs.append(f"DISAGREEMENT on {sc.name}: exact {ex.pph:.4f} PPH, CP-SAT found no schedule")
            if ex.rate > 0 and (chosen is None or ex.rate > _rate(chosen[0])):
                # the exact method's own cycle is replay-checked inside exact_optimum: it is the best certified one
                exact_cycle = (list(ex.ramp_up), list(ex.cycle), ex.period_s, ex.products)
                pph = ex.pph

    upper = best_bound if math.isfinite(best_bound) else None
    if exact_pph is not None:
        upper = exact_pph if upper is None else min(upper, exact_pph)
    proven = (
        chosen is not None
        and replay_ok
        and (_meets_any(pph, bounds, fluid) or (exact_pph is not None and _meets(pph, exact_pph)))
    ) or exact_cycle is not None
    if chosen is None and exact_pph == 0.0:
        proven = True  # every run deadlocks: 0 is the optimum
    if proven:
        status = OptimumStatus.OPTIMAL
        upper = pph
    elif chosen is not None:
        status = OptimumStatus.FEASIBLE
    elif per_k and all(k.status is KStatus.INFEASIBLE for k in per_k):
        status = OptimumStatus.INFEASIBLE
    else:
        status = OptimumStatus.NOT_SOLVED
    if not proven and chosen is not None:
        gap = f", gap {100 * (1 - pph / upper):.2f}% to the upper bound {upper:.4f}" if upper else ""
        msgs.append(f"best K-cyclic schedule for K <= {k_max * n_rel}: {pph:.4f} PPH{gap}")
    s = chosen[0] if chosen else None
    period, products = (s.period, s.k) if s else (None, None)
    if exact_cycle is not None:
        chosen_ramp, chosen_cycle, period, products = exact_cycle
        chosen = (s, chosen_ramp, chosen_cycle)  # type: ignore[assignment]
    return OptimumResult(
        scenario=sc.name,
        content_hash=sc.content_hash,
        pph=pph,
        cpsat_pph=3600 * float(cpsat_rate) if cpsat_rate is not None else None,
        exact_pph=exact_pph,
        period_s=period,
        products_per_cycle=products,
        status=status,
        proven=proven,
        upper_bound_pph=upper,
        bounds=bounds,
        cycle=tuple(names[a] for a in chosen[2]) if chosen else (),
        ramp_up=tuple(names[a] for a in chosen[1]) if chosen else (),
        replay_pph=3600 * float(replay_rate) if replay_rate is not None else None,
        replay_ok=replay_ok,
        per_k=tuple(per_k),
        solve_s=round(time.perf_counter() - t_start, 3),
        message="; ".join(msgs),
        exact_states=n_states,
        settings=settings,
        source="exact" if exact_cycle is not None else ("cp-sat" if chosen else ""),
    )


# -- several AGVs ---------------------------------------------------------------------------------------
ROUTE_MODES = ("ready", "order")


def route_tokens(routes: tuple[tuple[tuple[int, int], ...], ...], names: tuple[str, ...]) -> tuple[str, ...]:
    """A fleet schedule's routes as ``"g:location"`` entries (AGV ``g``, in its route's order): ``RouteSchedule.moves``."""
    return tuple(f"{g}:{names[a]}" for g, r in enumerate(routes) for mv in r for a in mv)


def parse_routes(sc: Scenario, moves: tuple[str, ...]) -> list[list[tuple[int, int]]]:
    """The inverse of :func:`route_tokens`: per AGV, its (pickup, drop) moves."""
    routes: list[list[tuple[int, int]]] = [[] for _ in range(sc.n_agv)]
    flat: list[list[int]] = [[] for _ in range(sc.n_agv)]
    for tok in moves:
        g, name = tok.split(":", 1)
        flat[int(g)].append(sc.location_index(name))
    for g, acts in enumerate(flat):
        routes[g] = [(acts[i], acts[i + 1]) for i in range(0, len(acts), 2)]
    return routes


class _Pool(cp_model.CpSolverSolutionCallback):
    """Keeps the last ``keep`` solutions of a fleet model (each improves on the one before)."""

    def __init__(self, fm: FleetModel, keep: int = 4) -> None:
        super().__init__()
        self.fm, self.keep, self.sols = fm, keep, []

    def on_solution_callback(self) -> None:
        self.sols.append(self.fm.extract(self))
        del self.sols[: -self.keep]


def _solve_fleet(
    sc: Scenario,
    k_max: int,
    det_time: float,
    workers: int,
    seed: int,
    settings: dict[str, Any],
    bounds: dict[str, float],
    fluid: float | None,
    heuristic_steps: int,
    t_start: float,
    say: Callable[[str], None] = _quiet,
) -> OptimumResult:
    """Several AGVs: the constructive heuristics (:mod:`mpcbench.baselines.optimum.heuristic`) first, then the fleet
    model per K (:mod:`mpcbench.baselines.optimum.fleet`), every kept solution replayed by route following in both
    modes; the best certified rate (state repetition) is the value, CP-SAT's on a tie. When a K's search runs out
    of its time (no optimum, no infeasibility proof) below the heuristics' certified rate, the larger K are
    abandoned: their models are larger and get the same deterministic time.

    The heuristics get ``heuristic_steps`` simulated decisions, each K ``det_time`` of CP-SAT's deterministic
    time, the replays :data:`FLEET_REPLAY_STEPS` route-following requests together: no wall-clock budget."""
    best_bound = _best_bound(bounds, fluid)
    n_rel = len(sc.release_sequence)
    say(f"constructive heuristics, at most {heuristic_steps} decisions")
    heur, _ = best_heuristic(sc, best_bound if math.isfinite(best_bound) else None, steps=heuristic_steps, seed=seed)
    serial = serial_period(sc)
    per_k: list[KResult] = []
    cands: list[FleetSchedule] = []
    best_model: FleetSchedule | None = None
    abandoned = False
    for rep in range(1, k_max + 1):
        k = rep * n_rel
        if best_model is not None and _meets_any(3600 * float(_frate(best_model)), bounds, fluid):
            per_k.append(KResult(k, KStatus.SKIPPED, None, None, None, 0.0))
            continue
        if abandoned:
            per_k.append(KResult(k, KStatus.ABANDONED, None, None, None, 0.0))
            continue
        t0 = time.perf_counter()
        t_lb = _period_lb(k, best_bound)
        t_ub = rep * serial
        if best_model is not None:
            t_ub = min(t_ub, math.ceil(Fraction(k * best_model.period, best_model.k)) - 1)
        if t_ub < t_lb:
            per_k.append(KResult(k, KStatus.DOMINATED, None, None, 3600 * k / t_lb, 0.0))
            continue
        fm = FleetModel(sc, k, t_lb, t_ub)
        if best_model is None:
            fm.add_serial_hint(t_ub, PROBE_DETERMINISTIC_TIME)
        solver = cp_model.CpSolver()
        p = solver.parameters
        p.max_deterministic_time = det_time
        say(f"K={k} of {k_max * n_rel}: CP-SAT fleet model, deterministic time {det_time:g}")
        p.num_workers = workers
        p.random_seed = seed
        pool = _Pool(fm)
        code = solver.Solve(fm.model, pool)
        status = _status_name(code)
        if status is KStatus.INFEASIBLE and best_model is not None:
            status = KStatus.DOMINATED
        lb = None
        if code in (cp_model.OPTIMAL, cp_model.FEASIBLE):
            lb = max(t_lb, math.ceil(solver.BestObjectiveBound() - 1e-6))
        elif code == cp_model.INFEASIBLE:
            lb = t_ub + 1
        sched = pool.sols[-1] if pool.sols else None
        cands += pool.sols
        if sched is not None and (best_model is None or Fraction(sched.k, sched.period) > _frate(best_model)):
            best_model = sched
        # the time ran out below the certified heuristic: a larger K's model is larger, at the same budget
        abandoned = (
            heur is not None
            and status in (KStatus.FEASIBLE, KStatus.UNKNOWN)
            and (best_model is None or _frate(best_model) < heur.rate)
        )
        per_k.append(
            KResult(
                k,
                status,
                3600 * k / sched.period if sched else None,
                sched.period if sched else None,
                None if lb is None else 3600 * k / lb,
                round(time.perf_counter() - t0, 3),
            )
        )

    # replay every kept solution in both modes; the best certified rate wins (ties: the better model value)
    names = sc.locations
    chosen: tuple[Fraction, FleetSchedule, str, Any] | None = None
    best_model_replay: Fraction | None = None
    replay_left = FLEET_REPLAY_STEPS  # one replay budget (route-following requests) for all replays
    if cands:
        say("replay of the fleet schedules by route following")
    for fs in sorted(cands, key=_frate, reverse=True)[:2]:  # the two best kept solutions
        if heur is not None and _frate(fs) < heur.rate:
            continue  # below the certified heuristic value: its replay budget is not worth spending
        for mode in ROUTE_MODES:
            if replay_left <= 0:
                break
            rr = route_rate(sc, RouteController(fs.routes, sc.n_agv, mode), max_steps=replay_left)
            replay_left -= rr.steps
            if rr.rate is None:
                continue
            if fs is best_model and (best_model_replay is None or rr.rate > best_model_replay):
                best_model_replay = rr.rate
            if chosen is None or rr.rate > chosen[0]:
                chosen = (rr.rate, fs, mode, rr)
    cpsat_rate = _frate(best_model) if best_model is not None else None
    use_heur = heur is not None and (chosen is None or heur.rate > chosen[0])
    final = heur.rate if use_heur and heur is not None else (chosen[0] if chosen else None)
    pph = 3600 * float(final) if final is not None else 0.0
    replay_ok = final is not None and cpsat_rate is not None and final >= cpsat_rate
    proven = final is not None and _meets_any(pph, bounds, fluid) and (use_heur or chosen[0] == cpsat_rate)  # type: ignore[index]
    upper = best_bound if math.isfinite(best_bound) else None
    msgs: list[str] = []
    if chosen is not None and cpsat_rate is not None and chosen[0] < cpsat_rate:
        msg = (
            f"REPLAY BELOW MODEL on {sc.name}: CP-SAT fleet schedule {3600 * float(cpsat_rate):.4f} PPH, "
            f"route following replays at {3600 * float(chosen[0]):.4f} PPH (the model does not capture the no-idle "
            "rule and claims)"
        )
        warnings.warn(msg, ReplayMismatch, stacklevel=3)
        msgs.append(msg)
    cp_words = (
        "CP-SAT found no fleet schedule"
        if cpsat_rate is None
        else f"CP-SAT's best fleet schedule ({3600 * float(cpsat_rate):.4f} PPH in the model, "
        f"deterministic time {det_time:g} per K) did not improve it"
    )
    if proven:
        status, upper = OptimumStatus.OPTIMAL, pph
        if use_heur and heur is not None:
            msgs.append(f"the heuristic schedule meets a simple bound: {heur.source}")
    elif final is not None:
        status = OptimumStatus.FEASIBLE
        gap = f", gap {100 * (1 - pph / upper):.2f}% to the upper bound {upper:.4f}" if upper else ""
        if use_heur and heur is not None:
            msgs.append(f"best cyclic schedule found: {heur.source}, {pph:.4f} PPH{gap}; {cp_words}")
        else:
            msgs.append(f"best replayed fleet schedule for K <= {k_max * n_rel}: {pph:.4f} PPH{gap}")
    elif cpsat_rate is not None:
        status = OptimumStatus.NOT_SOLVED
        msgs.append(
            f"not solved: the CP-SAT fleet schedule ({3600 * float(cpsat_rate):.4f} PPH) was not certified: its "
            "route-following replay did not reach a repeating state within the replay budget, and no heuristic "
            f"schedule was certified within {heuristic_steps} decisions"
        )
    else:
        status = OptimumStatus.NOT_SOLVED
        msgs.append("not solved: no fleet schedule found within the time limit; only the simple bounds are reported")
    names = sc.locations
    routes: RouteSchedule | None = None
    if use_heur and heur is not None:
        cycle, ramp_up, routes, period_s, products, source = _heur_actions(heur, names)
    elif chosen is not None:
        cycle, ramp_up, routes = (), (), RouteSchedule(chosen[2], route_tokens(chosen[1].routes, names))
        period_s, products, source = chosen[3].period_s, chosen[3].products, "cp-sat"
    else:
        cycle, ramp_up, period_s, products, source = (), (), None, None, ""
    return OptimumResult(
        scenario=sc.name,
        content_hash=sc.content_hash,
        pph=pph,
        cpsat_pph=3600 * float(cpsat_rate) if cpsat_rate is not None else None,
        exact_pph=None,
        period_s=period_s,  # the certified steady period and its products
        products_per_cycle=products,
        status=status,
        proven=proven,
        upper_bound_pph=upper,
        bounds=bounds,
        cycle=cycle,
        ramp_up=ramp_up,
        replay_pph=3600 * float(best_model_replay) if best_model_replay is not None else None,
        replay_ok=replay_ok,
        per_k=tuple(per_k),
        solve_s=round(time.perf_counter() - t_start, 3),
        message="; ".join(msgs),
        settings=settings,
        source=source,
        routes=routes,
    )


def _heur_actions(
    h: HeuristicSchedule, names: tuple[str, ...]
) -> tuple[tuple[str, ...], tuple[str, ...], RouteSchedule | None, int, int, str]:
    """A heuristic schedule as result fields: (cycle, ramp_up, routes, period, products, source). Fleet routes
    are a :class:`RouteSchedule` (cycle and ramp-up empty); a rule cycle is plain location names."""
    source = f"heuristic: {h.source}"
    if h.routes:
        return (), (), RouteSchedule(h.mode, route_tokens(h.routes, names)), h.period_s, h.products, source
    cycle = tuple(names[a] for a in h.cycle)
    return cycle, tuple(names[a] for a in h.ramp_up), None, h.period_s, h.products, source


def _frate(s: FleetSchedule) -> Fraction:
    return Fraction(s.k, s.period)
