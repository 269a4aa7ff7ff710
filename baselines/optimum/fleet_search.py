"""The cyclic stage with several AGVs: constructive heuristics, then the K-cyclic fleet model, every kept
solution replayed by route following; the best certified rate is the value (docs/optimum.md).

The heuristics (:mod:`.heuristic`) get ``heuristic_steps`` simulated decisions, each K the deterministic time
of the settings, the replays :data:`~.settings.FLEET_REPLAY_STEPS` route-following requests together: no
wall-clock budget. The fleet model (:mod:`.fleet`) is a relaxation (it does not capture the no-idle rule and
claims), so its value counts only as far as the simulator replays it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from fractions import Fraction
from typing import Any

from ortools.sat.python import cp_model

from mpcbench.records import (
    CertifiedSchedule,
    CyclicStage,
    KResult,
    KStatus,
    OptimumStatus,
    ReplayStatus,
    RouteSchedule,
)
from mpcbench.scenario import Scenario

from .certify import best_bound, meets_any, period_lb
from .cyclic import cp_status
from .fleet import FleetModel, FleetSchedule, RouteController, route_rate
from .heuristic import HeuristicSchedule, best_heuristic
from .model import serial_period
from .settings import FLEET_REPLAY_STEPS, PROBE_DETERMINISTIC_TIME, SolveSettings

__all__ = ["ROUTE_MODES", "fleet_stage", "parse_routes", "route_tokens"]

ROUTE_MODES = ("ready", "order")


def route_tokens(routes: tuple[tuple[tuple[int, int], ...], ...], names: tuple[str, ...]) -> tuple[str, ...]:
    """A fleet schedule's routes as ``"g:location"`` entries (AGV ``g``, in its route's order): ``RouteSchedule.moves``."""
    return tuple(f"{g}:{names[a]}" for g, r in enumerate(routes) for mv in r for a in mv)


def parse_routes(sc: Scenario, moves: tuple[str, ...]) -> list[list[tuple[int, int]]]:
    """The inverse of :func:`route_tokens`: per AGV, its (pickup, drop) moves."""
    flat: list[list[int]] = [[] for _ in range(sc.n_agv)]
    for tok in moves:
        g, name = tok.split(":", 1)
        flat[int(g)].append(sc.location_index(name))
    return [[(acts[i], acts[i + 1]) for i in range(0, len(acts), 2)] for acts in flat]


def _frate(s: FleetSchedule) -> Fraction:
    return Fraction(s.k, s.period)


class _Pool(cp_model.CpSolverSolutionCallback):
    """Keeps the last ``keep`` solutions of a fleet model (each improves on the one before)."""

    def __init__(self, fm: FleetModel, keep: int = 4) -> None:
        super().__init__()
        self.fm, self.keep, self.sols = fm, keep, []

    def on_solution_callback(self) -> None:
        self.sols.append(self.fm.extract(self))
        del self.sols[: -self.keep]


def _search_k(
    sc: Scenario,
    settings: SolveSettings,
    bounds: dict[str, float],
    fluid: float | None,
    heur: HeuristicSchedule | None,
    say: Callable[[str], None],
) -> tuple[list[KResult], list[FleetSchedule], FleetSchedule | None]:
    """The fleet model per K: per K its result, every kept solution, and the model's best schedule. When a K's
    search runs out of its time below the heuristics' certified rate, the larger K are abandoned: their models
    are larger and get the same deterministic time."""
    bound = best_bound(bounds, fluid)
    n_rel = len(sc.release_sequence)
    serial = serial_period(sc)
    per_k: list[KResult] = []
    cands: list[FleetSchedule] = []
    best: FleetSchedule | None = None
    abandoned = False
    for rep in range(1, settings.k_max + 1):
        k = rep * n_rel
        if best is not None and meets_any(3600 * float(_frate(best)), bounds, fluid):
            per_k.append(KResult(k, KStatus.SKIPPED, None, None, None, 0.0))
            continue
        if abandoned:
            per_k.append(KResult(k, KStatus.ABANDONED, None, None, None, 0.0))
            continue
        t0 = time.perf_counter()
        t_lb = period_lb(k, bound)
        t_ub = rep * serial
        if best is not None:
            t_ub = min(t_ub, math.ceil(Fraction(k * best.period, best.k)) - 1)
        if t_ub < t_lb:
            per_k.append(KResult(k, KStatus.DOMINATED, None, None, 3600 * k / t_lb, 0.0))
            continue
        fm = FleetModel(sc, k, t_lb, t_ub)
        if best is None:
            fm.add_serial_hint(t_ub, PROBE_DETERMINISTIC_TIME)
        solver = cp_model.CpSolver()
        p = solver.parameters
        p.max_deterministic_time = settings.deterministic_time
        say(
            f"K={k} of {settings.k_max * n_rel}: CP-SAT fleet model, deterministic time {settings.deterministic_time:g}"
        )
        p.num_workers = settings.workers
        p.random_seed = settings.seed
        pool = _Pool(fm)
        code = solver.Solve(fm.model, pool)
        status = cp_status(code)
        if status is KStatus.INFEASIBLE and best is not None:
            status = KStatus.DOMINATED
        lb = None
        if code in (cp_model.OPTIMAL, cp_model.FEASIBLE):
            lb = max(t_lb, math.ceil(solver.BestObjectiveBound() - 1e-6))
        elif code == cp_model.INFEASIBLE:
            lb = t_ub + 1
        sched = pool.sols[-1] if pool.sols else None
        cands += pool.sols
        if sched is not None and (best is None or Fraction(sched.k, sched.period) > _frate(best)):
            best = sched
        # the time ran out below the certified heuristic: a larger K's model is larger, at the same budget
        abandoned = (
            heur is not None
            and status in (KStatus.FEASIBLE, KStatus.UNKNOWN)
            and (best is None or _frate(best) < heur.rate)
        )
        per_k.append(KResult.found(k, status, sched.period if sched else None, lb, time.perf_counter() - t0))
    return per_k, cands, best


def _replay_all(
    sc: Scenario, cands: list[FleetSchedule], best: FleetSchedule | None, heur: HeuristicSchedule | None
) -> tuple[tuple[Fraction, FleetSchedule, str, Any] | None, Fraction | None, bool]:
    """Every kept solution replayed in both modes, the two best first, within one replay budget:
    ``(the best certified (rate, schedule, mode, replay), the best model schedule's replayed rate, whether the
    best model schedule was replayed at all)``."""
    chosen: tuple[Fraction, FleetSchedule, str, Any] | None = None
    best_replay: Fraction | None = None
    tried_best = False
    left = FLEET_REPLAY_STEPS
    for fs in sorted(cands, key=_frate, reverse=True)[:2]:
        if heur is not None and _frate(fs) < heur.rate:
            continue  # below the certified heuristic value: its replay budget is not worth spending
        for mode in ROUTE_MODES:
            if left <= 0:
                break
            tried_best = tried_best or fs is best
            rr = route_rate(sc, RouteController(fs.routes, sc.n_agv, mode), max_steps=left)
            left -= rr.steps
            if rr.rate is None:
                continue
            if fs is best and (best_replay is None or rr.rate > best_replay):
                best_replay = rr.rate
            if chosen is None or rr.rate > chosen[0]:
                chosen = (rr.rate, fs, mode, rr)
    return chosen, best_replay, tried_best


def fleet_stage(
    sc: Scenario,
    settings: SolveSettings,
    bounds: dict[str, float],
    fluid: float | None,
    say: Callable[[str], None],
) -> CyclicStage:
    """Several AGVs: the heuristics, the fleet model per K, the replays (module docstring); the best certified
    rate is the value, CP-SAT's on a tie."""
    bound = best_bound(bounds, fluid)
    names = sc.locations
    n_rel = len(sc.release_sequence)
    say(f"constructive heuristics, at most {settings.heuristic_steps} decisions")
    heur, _ = best_heuristic(
        sc, bound if math.isfinite(bound) else None, steps=settings.heuristic_steps, seed=settings.seed
    )
    per_k, cands, best = _search_k(sc, settings, bounds, fluid, heur, say)
    if cands:
        say("replay of the fleet schedules by route following")
    chosen, best_replay, tried_best = _replay_all(sc, cands, best, heur)

    cpsat_rate = _frate(best) if best is not None else None
    use_heur = heur is not None and (chosen is None or heur.rate > chosen[0])
    final = heur.rate if use_heur and heur is not None else (chosen[0] if chosen else None)
    pph = 3600 * float(final) if final is not None else None
    if cpsat_rate is None or not tried_best:
        replay = ReplayStatus.NOT_RUN
    elif best_replay is None:
        replay = ReplayStatus.NOT_CERTIFIED
    else:
        replay = ReplayStatus.OK if best_replay >= cpsat_rate else ReplayStatus.BELOW_MODEL
    proven = (
        pph is not None
        and meets_any(pph, bounds, fluid)
        and (use_heur or (chosen is not None and chosen[0] == cpsat_rate))
    )
    msgs: list[str] = []
    if replay is ReplayStatus.BELOW_MODEL and best_replay is not None and cpsat_rate is not None:
        msgs.append(
            f"the CP-SAT fleet schedule ({3600 * float(cpsat_rate):.4f} PPH in the model) replays by route following "
            f"at {3600 * float(best_replay):.4f} PPH (the model does not capture the no-idle rule and claims)"
        )
    elif replay is ReplayStatus.NOT_CERTIFIED and cpsat_rate is not None:
        msgs.append(
            f"not certified: the CP-SAT fleet schedule ({3600 * float(cpsat_rate):.4f} PPH in the model) reached no "
            f"repeating state within {FLEET_REPLAY_STEPS} route-following requests"
        )
    cp_words = (
        "CP-SAT found no fleet schedule"
        if cpsat_rate is None
        else f"CP-SAT's best fleet schedule ({3600 * float(cpsat_rate):.4f} PPH in the model, "
        f"deterministic time {settings.deterministic_time:g} per K) did not improve it"
    )
    upper = bound if math.isfinite(bound) else None
    if proven:
        status = OptimumStatus.OPTIMAL
        if use_heur and heur is not None:
            msgs.append(f"the heuristic schedule meets a simple bound: {heur.source}")
    elif pph is not None:
        status = OptimumStatus.FEASIBLE
        gap = f", gap {100 * (1 - pph / upper):.2f}% to the upper bound {upper:.4f}" if upper else ""
        if use_heur and heur is not None:
            msgs.append(f"best cyclic schedule found: {heur.source}, {pph:.4f} PPH{gap}; {cp_words}")
        else:
            msgs.append(f"best replayed fleet schedule for K <= {settings.k_max * n_rel}: {pph:.4f} PPH{gap}")
    else:
        status = OptimumStatus.NOT_SOLVED
        msgs.append(
            "not solved: no fleet schedule was certified (no heuristic schedule within "
            f"{settings.heuristic_steps} decisions, {cp_words.replace(' did not improve it', '')})"
        )
    schedule = None
    source = ""
    if use_heur and heur is not None:
        schedule, source = _heuristic_schedule(heur, names), f"heuristic: {heur.source}"
    elif chosen is not None:
        routes = RouteSchedule(chosen[2], route_tokens(chosen[1].routes, names))
        schedule, source = CertifiedSchedule(chosen[3].period_s, chosen[3].products, routes=routes), "cp-sat"
    return CyclicStage(
        status=status,
        pph=pph,
        message="; ".join(msgs),
        source=source,
        schedule=schedule,
        cpsat_pph=None if cpsat_rate is None else 3600 * float(cpsat_rate),
        replay_pph=None if best_replay is None else 3600 * float(best_replay),
        replay=replay,
        per_k=tuple(per_k),
    )


def _heuristic_schedule(h: HeuristicSchedule, names: tuple[str, ...]) -> CertifiedSchedule:
    """A heuristic schedule: fleet routes (:class:`RouteSchedule`), or a rule's ramp-up and cycle."""
    if h.routes:
        return CertifiedSchedule(h.period_s, h.products, routes=RouteSchedule(h.mode, route_tokens(h.routes, names)))
    return CertifiedSchedule(
        h.period_s, h.products, tuple(names[a] for a in h.ramp_up), tuple(names[a] for a in h.cycle)
    )
