"""The cyclic stage with one AGV: the best K-cyclic schedule for ``K <= k_max`` release cycles per period,
replayed in the simulator and, where a bound meets it, proven (docs/optimum.md).

For each ``K`` the model of :mod:`.model` minimises the period ``T`` (warm-started with the best smaller
schedule repeated, fixed seed, one CP-SAT *deterministic* time limit per ``K``). The best schedule is replayed
(:func:`.rampup.replay_schedule`); only a replayed rate that equals the model's ``3600 K / T`` counts. Where no
simple or fluid bound meets the value and the cell's decision-state graph is small, the exact maximum cycle
ratio (:mod:`.exact`) certifies it or finds the better cycle.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from fractions import Fraction

from ortools.sat.python import cp_model

from mpcbench.records import CertifiedSchedule, CyclicStage, KResult, KStatus, OptimumStatus, ReplayStatus
from mpcbench.scenario import Scenario

from .certify import best_bound, meets, meets_any, period_lb
from .exact import exact_optimum
from .model import CyclicModel, Schedule, model_scope, serial_period, serial_schedule
from .rampup import rate, replay_schedule
from .settings import SolveSettings

__all__ = ["ReplayMismatch", "cp_status", "cyclic_stage", "out_of_scope"]


class ReplayMismatch(UserWarning):
    """The replayed rate of a CP-SAT schedule differs from the model's value (a model bug)."""


def cp_status(code: int) -> KStatus:
    """CP-SAT's status code as a :class:`~mpcbench.records.KStatus`."""
    return {
        cp_model.OPTIMAL: KStatus.OPTIMAL,
        cp_model.FEASIBLE: KStatus.FEASIBLE,
        cp_model.INFEASIBLE: KStatus.INFEASIBLE,
    }.get(code, KStatus.UNKNOWN)


def _solve_k(
    sc: Scenario, k: int, t_lb: int, t_ub: int, hint: Schedule | None, settings: SolveSettings
) -> tuple[KStatus, Schedule | None, int | None, float]:
    """Minimise T for ``k`` products per period within the deterministic time of ``settings``:
    (status, schedule, lower bound on T, seconds)."""
    t0 = time.perf_counter()
    cm = CyclicModel(sc, k, t_lb, t_ub)
    if hint is not None:
        cm.add_hint(hint)
    solver = cp_model.CpSolver()
    p = solver.parameters
    p.max_deterministic_time = settings.deterministic_time
    p.num_workers = settings.workers
    p.random_seed = settings.seed
    code = solver.Solve(cm.model)
    status = cp_status(code)
    sched = cm.extract(solver) if code in (cp_model.OPTIMAL, cp_model.FEASIBLE) else None
    lb = None
    if code in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        lb = max(t_lb, math.ceil(solver.BestObjectiveBound() - 1e-6))
    elif code == cp_model.INFEASIBLE:
        lb = t_ub + 1
    return status, sched, lb, time.perf_counter() - t0


def out_of_scope(sc: Scenario, why: str) -> CyclicStage:
    """The stage of a cell the models do not cover: nothing certified, and why."""
    what = "bounds" if sc.deterministic else "availability-adjusted bounds (long-run expected PPH)"
    return CyclicStage(OptimumStatus.NOT_SOLVED, None, f"not solved: {why}; only the {what} are reported")


def _search_k(
    sc: Scenario, settings: SolveSettings, bounds: dict[str, float], fluid: float | None, say: Callable[[str], None]
) -> tuple[list[KResult], list[Schedule]]:
    """The K search: per K its result, and every schedule CP-SAT found."""
    bound = best_bound(bounds, fluid)
    n_rel = len(sc.release_sequence)
    serial = serial_period(sc)
    per_k: list[KResult] = []
    scheds: list[Schedule] = []
    best: Schedule | None = None
    for rep in range(1, settings.k_max + 1):
        k = rep * n_rel
        if best is not None and meets_any(3600 * float(rate(best)), bounds, fluid):
            per_k.append(KResult(k, KStatus.SKIPPED, None, None, None, 0.0))
            continue
        t_lb = period_lb(k, bound)
        t_ub = rep * serial
        first_hint = None
        if not scheds:  # nothing to repeat yet: one product at a time, timed by the simulator
            first_hint = serial_schedule(sc, k)
            if first_hint is not None:
                t_ub = min(t_ub, first_hint.period)
        cut = False
        if best is not None:  # only schedules strictly better than the incumbent are of interest
            cap = math.ceil(k / rate(best)) - 1
            if cap < t_ub:
                t_ub, cut = cap, True
        if t_ub < t_lb:
            per_k.append(KResult(k, KStatus.DOMINATED if cut else KStatus.INFEASIBLE, None, None, 3600 * k / t_lb, 0.0))
            continue
        hint = next((s for s in sorted(scheds, key=rate, reverse=True) if k % s.k == 0), first_hint)
        say(f"K={k} of {settings.k_max * n_rel}: CP-SAT, deterministic time {settings.deterministic_time:g}")
        status, sched, lb, secs = _solve_k(sc, k, t_lb, t_ub, hint, settings)
        if status is KStatus.INFEASIBLE and cut:
            status = KStatus.DOMINATED
        if sched is not None:
            scheds.append(sched)
            if best is None or rate(sched) > rate(best):
                best = sched
        per_k.append(KResult.found(k, status, sched.period if sched else None, lb, secs))
    return per_k, scheds


def cyclic_stage(
    sc: Scenario,
    settings: SolveSettings,
    bounds: dict[str, float],
    fluid: float | None,
    say: Callable[[str], None],
) -> CyclicStage:
    """One AGV: the K search, the replay certificate and the exact certificate (module docstring)."""
    scope = model_scope(sc)
    if scope is not None:
        return out_of_scope(sc, scope)
    names = sc.locations
    n_rel = len(sc.release_sequence)
    per_k, scheds = _search_k(sc, settings, bounds, fluid, say)

    # replay, best first: the best CP-SAT schedule must replay at its model rate
    ranked = sorted(scheds, key=rate, reverse=True)
    cpsat_rate = rate(ranked[0]) if ranked else None
    replay_rate: Fraction | None = None
    replay = ReplayStatus.NOT_RUN
    chosen: tuple[Schedule, list[int], list[int]] | None = None
    msgs: list[str] = []
    if scheds:
        say("replay of the best schedule in the simulator")
    for i, s in enumerate(ranked):
        r, ramp, cyc, why = replay_schedule(sc, s)
        if i == 0:
            replay_rate = r
            if r == rate(s):
                replay = ReplayStatus.OK
            elif r is None:
                replay = ReplayStatus.NOT_CERTIFIED
                msgs.append(
                    f"not certified: CP-SAT K={s.k} T={s.period} ({3600 * float(rate(s)):.4f} PPH) reached no "
                    f"repeating state in the replay {why}".rstrip()
                )
            else:
                replay = ReplayStatus.MISMATCH
                msg = (
                    f"REPLAY MISMATCH on {sc.name}: CP-SAT K={s.k} T={s.period} ({3600 * float(rate(s)):.4f} PPH) "
                    f"replays at {3600 * float(r):.4f} PPH {why}".rstrip()
                )
                warnings.warn(msg, ReplayMismatch, stacklevel=3)
                msgs.append(msg)
        if r is not None and r == rate(s):
            chosen = (s, ramp, cyc)
            break

    # the certificate
    pph = 3600 * float(rate(chosen[0])) if chosen else None
    exact_pph = None
    n_states = None
    exact_cycle: tuple[list[int], list[int], int, int] | None = None  # ramp-up, cycle, period, products
    # one AGV only: with several the decision states multiply past any useful limit on all but toy cells
    if settings.exact_states > 0 and sc.n_agv == 1 and not (pph is not None and meets_any(pph, bounds, fluid)):
        say(f"exact certificate (at most {settings.exact_states} states)")
        ex = exact_optimum(sc, max_states=settings.exact_states)
        if ex is not None:
            exact_pph, n_states = ex.pph, ex.states
            if chosen is not None and ex.rate != rate(chosen[0]):
                msg = f"DISAGREEMENT on {sc.name}: exact {ex.pph:.4f} PPH, CP-SAT certified {pph:.4f} PPH"
                if ex.rate > rate(chosen[0]):
                    msg += f" (the optimum needs a cycle CP-SAT did not reach with K <= {settings.k_max * n_rel})"
                warnings.warn(msg, stacklevel=3)
                msgs.append(msg)
            elif chosen is None and ex.rate > 0:
                msgs.append(f"DISAGREEMENT on {sc.name}: exact {ex.pph:.4f} PPH, CP-SAT found no schedule")
            if ex.rate > 0 and (chosen is None or ex.rate > rate(chosen[0])):
                # the exact method's own cycle is replay-checked inside exact_optimum: it is the best certified one
                exact_cycle = (list(ex.ramp_up), list(ex.cycle), ex.period_s, ex.products)
                pph = ex.pph

    proven = (
        chosen is not None
        and replay is ReplayStatus.OK
        and pph is not None
        and (meets_any(pph, bounds, fluid) or (exact_pph is not None and meets(pph, exact_pph)))
    ) or exact_cycle is not None
    if chosen is None and exact_pph == 0.0:
        proven, pph = True, 0.0  # every run deadlocks: 0 is the optimum
    if proven:
        status = OptimumStatus.OPTIMAL
    elif chosen is not None:
        status = OptimumStatus.FEASIBLE
        upper = best_bound(bounds, fluid)
        if exact_pph is not None:
            upper = min(upper, exact_pph)
        gap = f", gap {100 * (1 - pph / upper):.2f}% to the upper bound {upper:.4f}" if math.isfinite(upper) else ""  # type: ignore[operator]
        msgs.append(f"best K-cyclic schedule for K <= {settings.k_max * n_rel}: {pph:.4f} PPH{gap}")
    elif per_k and all(k.status is KStatus.INFEASIBLE for k in per_k):
        status = OptimumStatus.INFEASIBLE
        msgs.append(f"no K-cyclic schedule exists for K <= {settings.k_max * n_rel}")
    else:
        status = OptimumStatus.NOT_SOLVED
        msgs.append(f"not solved: no replay-certified K-cyclic schedule for K <= {settings.k_max * n_rel}")
    schedule = None
    if exact_cycle is not None:
        ramp_a, cyc_a, period, products = exact_cycle
        schedule = CertifiedSchedule(period, products, tuple(names[a] for a in ramp_a), tuple(names[a] for a in cyc_a))
    elif chosen is not None:
        s = chosen[0]
        schedule = CertifiedSchedule(
            s.period, s.k, tuple(names[a] for a in chosen[1]), tuple(names[a] for a in chosen[2])
        )
    return CyclicStage(
        status=status,
        pph=pph,
        message="; ".join(msgs),
        source="exact" if exact_cycle is not None else ("cp-sat" if chosen else ""),
        schedule=schedule,
        cpsat_pph=None if cpsat_rate is None else 3600 * float(cpsat_rate),
        replay_pph=None if replay_rate is None else 3600 * float(replay_rate),
        replay=replay,
        exact_pph=exact_pph,
        exact_states=n_states,
        per_k=tuple(per_k),
    )
