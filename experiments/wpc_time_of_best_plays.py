"""Where does a best-known play lose the WPC time that the fluid bound says it could save?

On the family cells whose gap misses the target, the WPCs bind at the fluid LP's optimum: every product needs
its WPC for its whole sojourn, so the long-run rate is at most ``n_wpc * 3600 / (sojourn)``. A play reaches the
bound only if its products spend (almost) nothing in the cell beyond their processing, their loaded moves and the
short waits the LP charges. This replays a stored play (the committed cache's windowed reference of each cell)
and splits every WPC's time inside the scoring window (``3600 <= t < 39600``) into what it was doing: standing at
the source (unclaimed, or claimed with an AGV on its way), carried, waiting in an IB, processed, blocked in a
finished slot, waiting finished in an OB. It splits the AGVs' time the same way (moving loaded or empty, parked
at an OB for a product, standing with no valid action). Figures are per product dropped in the window (WPC
seconds) and shares of the fleet's time, next to the LP's own: its WPC cycle ``n_wpc * 3600 / bound`` and its
forced waits per product.

    python experiments/wpc_time_of_best_plays.py --out experiments/results/where-the-best-known-plays-lose-wpc-time \\
        --cells line-6-seed0 jobshop-6-seed0 jobshop-12-seed0 line-20-seed0 jobshop-20-seed0
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

from mpcbench.baselines.optimum.play import load_play, replay_actions
from mpcbench.baselines.optimum.solve import cached_optimum

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.bench import HORIZON_S, WARMUP_S
from mpcbench.relaxation import fluid_bound
from mpcbench.scenario import Scenario, resolve_scenario
from mpcbench.sim import Cell, CellObserver, DropTimes

WPC_STATES = (
    "source_unclaimed",
    "source_claimed",
    "carried",
    "ib_wait",
    "processing",
    "blocked",
    "ob_wait",
)
AGV_STATES = ("moving_loaded", "moving_empty", "parked", "no_valid_action")


def _snapshot(cell: Cell) -> Counter[str]:
    """How many WPCs and AGVs are in each state now (the state holds until the next event)."""
    v = cell.view
    s: Counter[str] = Counter()
    for a in v.agvs:
        if a.moving:
            s["agv:moving_loaded" if a.load is not None else "agv:moving_empty"] += 1
        elif a.parked:
            s["agv:parked"] += 1
        else:
            s["agv:no_valid_action"] += 1
        if a.load is not None:
            s["wpc:carried"] += 1
    at_source = len(v.source)
    claimed = min(v.source_claims, at_source)
    s["wpc:source_claimed"] += claimed
    s["wpc:source_unclaimed"] += at_source - claimed
    for m in v.machines:
        s["wpc:ib_wait"] += len(m.ib)
        if m.slot is not None:
            s["wpc:blocked" if m.blocked or m.finish is None else "wpc:processing"] += 1
        s["wpc:ob_wait"] += len(m.ob)
    return s


class _Integrator(CellObserver):
    """Integrates the snapshot over time inside the window (state changes happen only at events)."""

    def __init__(self, cell: Cell) -> None:
        self.cell = cell
        self.total: Counter[str] = Counter()
        self.t = 0
        self.now = _snapshot(cell)

    def mark(self, time: int) -> None:
        lo, hi = max(self.t, WARMUP_S), min(time, HORIZON_S)
        if hi > lo:
            for k, n in self.now.items():
                self.total[k] += n * (hi - lo)
        self.t = time
        self.now = _snapshot(self.cell)

    def departed(self, time: int, agv: int, origin: int, destination: int, loaded: bool) -> None:
        self.mark(time)

    def handled(self, time: int) -> None:
        self.mark(time)


def split_play(sc: Scenario, actions: tuple[int, ...]) -> dict[str, float]:
    """The play's WPC seconds per product in the window, by state, and the AGVs' shares of fleet time."""
    cell = Cell(sc)
    obs = _Integrator(cell)
    cell.add_observer(obs)
    drops = DropTimes()
    cell.add_observer(drops)
    for a in actions:
        if cell.time >= HORIZON_S:
            break
        cell.step(a)
    obs.mark(max(cell.time, HORIZON_S))
    n = sum(1 for t in drops.times if WARMUP_S <= t < HORIZON_S)
    window = HORIZON_S - WARMUP_S
    row: dict[str, float] = {"products": n}
    for k in WPC_STATES:
        row[f"wpc_s_{k}"] = obs.total[f"wpc:{k}"] / n
    row["wpc_s_total"] = sum(row[f"wpc_s_{k}"] for k in WPC_STATES)
    for k in AGV_STATES:
        row[f"agv_share_{k}"] = obs.total[f"agv:{k}"] / (window * sc.n_agv)
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for cells.json and summary.md")
    ap.add_argument("--cells", nargs="+", required=True, help="bundled cells with a windowed reference in the cache")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = {}
    for name in args.cells:
        sc = resolve_scenario(name)
        res = cached_optimum(sc)
        if res is None or res.play is None:
            print(f"{name}: no windowed reference in the cache", file=sys.stderr)
            return 2
        play = load_play(res.play, sc)
        pph = replay_actions(sc, play.actions)
        fb = fluid_bound(sc)
        row = {
            "cell": sc.name,
            "n_wpc": sc.n_wpc,
            "n_agv": sc.n_agv,
            "play_pph": pph,
            "window_bound_pph": res.bounds.window,
            "fluid_bound_pph": fb.pph,
            "lp_wpc_cycle_s": sc.n_wpc * 3600 / fb.pph,
            "lp_forced_wait_s": fb.forced_wait_s,
            "lp_agv_util": fb.agv_util,
            "lp_wpc_util": fb.wpc_util,
            "lp_machine_util": fb.machine_util,
            "mean_processing_s": sum(sc.machine_loads()),  # processing seconds per released product
            **split_play(sc, play.actions),
        }
        # the LP's WPC time per product, less its processing and forced waits: its loaded moves
        row["lp_carried_s"] = row["lp_wpc_cycle_s"] * fb.wpc_util - row["mean_processing_s"] - fb.forced_wait_s
        rows[sc.name] = row
        print(f"{sc.name}: {pph:.1f} PPH, WPC cycle {row['wpc_s_total']:.0f} s (LP {row['lp_wpc_cycle_s']:.0f} s)")
    write_json_atomic(args.out / "cells.json", rows)
    write_atomic(args.out / "summary.md", _summary(rows, argv))
    return 0


def _summary(rows: dict[str, dict[str, float]], argv: list[str] | None) -> str:
    cmd = "python experiments/wpc_time_of_best_plays.py " + " ".join(sys.argv[1:] if argv is None else argv)
    out = [
        "# Where the best-known plays lose WPC time",
        "",
        f"Command: `{cmd}`",
        "",
        "WPC seconds per product dropped in the window, by state. The LP's WPC cycle is n_wpc * 3600 / fluid bound; "
        "its WPC and machine use are at its optimum (1.0: the resource binds); its carried time is its WPC time per "
        "product less processing and forced waits.",
        "",
        "| cell | WPC / AGV | play PPH | fluid bound | LP use: WPC, busiest machine | WPC cycle: play / LP | processing "
        "| carried: play / LP | source (unclaimed + claimed) | IB wait | blocked | OB wait | LP forced waits |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows.values():
        out.append(
            f"| {r['cell']} | {r['n_wpc']} / {r['n_agv']} | {r['play_pph']:.1f} | {r['fluid_bound_pph']:.2f} "
            f"| {r['lp_wpc_util']:.2f}, {r['lp_machine_util']:.2f} "
            f"| {r['wpc_s_total']:.0f} / {r['lp_wpc_cycle_s']:.0f} | {r['wpc_s_processing']:.0f} "
            f"| {r['wpc_s_carried']:.0f} / {r['lp_carried_s']:.0f} "
            f"| {r['wpc_s_source_unclaimed']:.0f} + {r['wpc_s_source_claimed']:.0f} "
            f"| {r['wpc_s_ib_wait']:.0f} | {r['wpc_s_blocked']:.0f} | {r['wpc_s_ob_wait']:.0f} "
            f"| {r['lp_forced_wait_s']:.0f} |"
        )
    out += [
        "",
        "Shares of the fleet's time in the window (the LP's AGV use at its optimum for comparison):",
        "",
        "| cell | moving loaded | moving empty | parked at an OB | no valid action | LP AGV use |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows.values():
        out.append(
            f"| {r['cell']} | {100 * r['agv_share_moving_loaded']:.0f}% | {100 * r['agv_share_moving_empty']:.0f}% "
            f"| {100 * r['agv_share_parked']:.0f}% | {100 * r['agv_share_no_valid_action']:.0f}% "
            f"| {100 * r['lp_agv_util']:.0f}% |"
        )
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
