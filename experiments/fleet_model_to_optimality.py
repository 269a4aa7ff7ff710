"""How fast can a cell run in a periodic schedule of one release cycle, by CP-SAT's fleet model solved to the end?

The best-known plays of some family cells sit 8-15% below the window bound, and every search tried ends within
about 1.7 PPH of them. This asks the question from another side: CP-SAT's *fleet model*
(:class:`~mpcbench.baselines.optimum.fleet.FleetModel`, docs/optimum.md), with ``K`` products per period (``K`` one
release cycle by default), is given a long deterministic time so that it may prove its optimum. ``solve`` gives it
1 unit of deterministic time per ``K``, where it finds far less.

What the value means, and what it does not: the fleet model is *conservative* in some ways (an AGV waits at the OB
for its product, a finished product never blocks the slot, every AGV's route repeats each period, ``K`` fixed) and
*relaxed* in others (the WPCs through Little's law, not one by one; the simulator's no-idle rule and its claim order
at an OB are not modelled). Its optimum is therefore neither a bound nor a value some play reaches: the kept
schedules are replayed by route following (:class:`~mpcbench.baselines.optimum.fleet.RouteController`, both modes)
and only a replayed rate is reachable. It says how fast one-release-cycle periodic schedules of that kind can be.

Rows already in ``cells.json`` of ``--out`` (one per cell, ``K`` and deterministic time) are kept, so a run can be
split and resumed.

    python experiments/fleet_model_to_optimality.py --out experiments/results/fleet-model-to-optimality \\
        --cells line-6-seed0 jobshop-6-seed0
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from mpcbench.baselines.optimum.fleet import FleetModel, FleetSchedule, RouteController, route_rate
from mpcbench.baselines.optimum.model import serial_period
from mpcbench.baselines.optimum.solve import ROUTE_MODES
from ortools.sat.python import cp_model

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.relaxation import fluid_bound_pph, window_bound_pph
from mpcbench.scenario import Scenario, resolve_scenario


class _Kept(cp_model.CpSolverSolutionCallback):
    """Every improving solution: (wall s since the start, the schedule)."""

    def __init__(self, fm: FleetModel) -> None:
        super().__init__()
        self.fm, self.t0, self.sols = fm, time.perf_counter(), []

    def on_solution_callback(self) -> None:
        self.sols.append((round(time.perf_counter() - self.t0, 1), self.fm.extract(self)))


def run_cell(sc: Scenario, k: int, det_time: float, workers: int, replay_steps: int) -> dict:
    """One cell: the fleet model at ``k`` products per period, solved for at most ``det_time`` of CP-SAT's
    deterministic time; its best period, CP-SAT's bound on the period, and the replayed rates of its three best
    schedules."""
    fluid = fluid_bound_pph(sc)
    t_lb = max(1, math.floor(3600 * k / fluid))  # no K-cyclic schedule is faster than the long-run bound
    t_ub = serial_period(sc) * k // len(sc.release_sequence)
    fm = FleetModel(sc, k, t_lb, t_ub)
    fm.add_serial_hint(t_ub, 5.0)
    solver = cp_model.CpSolver()
    solver.parameters.max_deterministic_time = det_time
    solver.parameters.num_workers = workers
    kept = _Kept(fm)
    t0 = time.process_time()
    code = solver.Solve(fm.model, kept)
    cpu = time.process_time() - t0
    best: FleetSchedule | None = min((s for _, s in kept.sols), key=lambda s: s.period, default=None)
    replays = []
    for _, fs in sorted(kept.sols, key=lambda x: x[1].period)[:3]:
        for mode in ROUTE_MODES:
            rr = route_rate(sc, RouteController(fs.routes, sc.n_agv, mode), max_steps=replay_steps)
            replays.append(
                {
                    "model_pph": round(3600 * k / fs.period, 3),
                    "mode": mode,
                    "replay_pph": None if rr.rate is None else round(3600 * float(rr.rate), 3),
                }
            )
    lb = math.ceil(solver.BestObjectiveBound() - 1e-6) if code in (cp_model.OPTIMAL, cp_model.FEASIBLE) else None
    reached = [r["replay_pph"] for r in replays if r["replay_pph"] is not None]
    return {
        "cell": sc.name,
        "k": k,
        "deterministic_time": det_time,
        "workers": workers,
        "status": solver.StatusName(code),
        "period_s": None if best is None else best.period,
        "model_pph": None if best is None else round(3600 * k / best.period, 3),
        "model_bound_pph": None if lb is None else round(3600 * k / lb, 3),
        "best_replay_pph": max(reached, default=None),
        "replays": replays,
        "improvements": [(t, round(3600 * k / s.period, 3)) for t, s in kept.sols],
        "fluid_bound_pph": round(fluid, 3),
        "window_bound_pph": window_bound_pph(sc),
        "wall_s": round(solver.WallTime(), 1),
        "cpu_s": round(cpu, 1),
    }


def _summary(rows: list[dict]) -> str:
    lines = [
        "# The fleet model solved to the end, one release cycle per period",
        "",
        "| cell | K | status | model PPH | CP-SAT's bound (its class) | best replay | fluid bound | window bound "
        "| wall s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['cell']} | {r['k']} | {r['status']} | {r['model_pph']} | {r['model_bound_pph']} "
            f"| {r['best_replay_pph']} | {r['fluid_bound_pph']} | {r['window_bound_pph']} | {r['wall_s']} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--cells", nargs="+", required=True, help="bundled names or scenario files")
    ap.add_argument("--k", type=int, default=None, help="products per period (default: one release cycle)")
    ap.add_argument("--det-time", type=float, default=300.0, help="CP-SAT deterministic time per cell")
    ap.add_argument("--workers", type=int, default=2, help="CP-SAT workers")
    ap.add_argument("--replay-steps", type=int, default=200_000, help="route-following requests per replay")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "cells.json"
    rows = json.loads(path.read_text()) if path.exists() else []
    for cell in a.cells:
        sc = resolve_scenario(cell)
        k = a.k or len(sc.release_sequence)
        if any(r["cell"] == sc.name and r["k"] == k and r["deterministic_time"] == a.det_time for r in rows):
            continue
        print(f"{sc.name}: K = {k}, deterministic time {a.det_time:g}", flush=True)
        rows.append(run_cell(sc, k, a.det_time, a.workers, a.replay_steps))
        print(
            f"  {rows[-1]['status']}: model {rows[-1]['model_pph']} PPH, replay {rows[-1]['best_replay_pph']}",
            flush=True,
        )
        write_json_atomic(path, rows, indent=1)
    write_atomic(out / "summary.md", _summary(rows))


if __name__ == "__main__":
    main()
