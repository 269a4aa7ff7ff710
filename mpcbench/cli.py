"""The ``mpcbench`` command line.

Each subcommand lives beside what it runs: a module in ``COMMAND_MODULES`` has
``register(subparsers)``, which adds its parser and sets ``func`` to a handler
``func(args) -> int``. Errors a user can fix (a bad scenario file, an unknown
controller, an invalid action in a sequence) are printed as one line, without a
traceback, with exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from typing import Any

from .scenario import ScenarioError, bundled_names, resolve_scenario

__all__ = ["main"]

COMMAND_MODULES = (
    "mpcbench.cli",  # list, show, replay, evaluate
    "mpcbench.baselines.optimum.cli",  # solve
    "mpcbench.agents.cli",  # train
    "mpcbench.sweep",  # run, report
    "mpcbench.check",  # check
    "mpcbench.families",  # generate
)


class UserError(Exception):
    """An error the user can fix; printed as one line, exit status 2."""


def _print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=None, default=str))


# -- list / show --------------------------------------------------------------------
def _cmd_list(args: argparse.Namespace) -> int:
    for name in bundled_names():
        sc = resolve_scenario(name)
        desc = sc.description if len(sc.description) <= 80 else sc.description[:77] + "..."
        print(f"{name:<22} {sc.n_machines} machines, {sc.n_agv} AGV, {sc.n_wpc:>2} WPC  {desc}")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from .bounds import availability, availability_bounds, simple_bounds

    sc = resolve_scenario(args.scenario)
    b = simple_bounds(sc)
    if args.json:
        d = sc.to_dict()
        d["locations"] = list(sc.locations)
        d["content_hash"] = sc.content_hash
        d["bounds"] = b.to_dict()
        if not sc.deterministic:
            d["availability_bounds"] = availability_bounds(sc).to_dict()
        _print_json(d)
        return 0
    locs = sc.locations
    print(f"{sc.name}  ({sc.content_hash})")
    if sc.description:
        print(f"  {sc.description}")
    print(f"\ncell: {sc.n_machines} machines, {sc.n_agv} AGV(s), {sc.n_wpc} WPCs, AGVs start at {locs[sc.agv_start]}")
    for m in sc.machines:
        print(f"  {m.name}: n_buf {m.n_buf}, n_dl {m.n_dl}")
    print("\nlocations (= actions): " + ", ".join(f"{i} {n}" for i, n in enumerate(locs)))
    w = max(len(n) for n in locs) + 1
    print("\ntravel times (s):")
    print(" " * w + "".join(f"{n:>{w}}" for n in locs))
    for n, row in zip(locs, sc.travel, strict=True):
        print(f"{n:<{w}}" + "".join(f"{v:>{w}}" for v in row))
    if sc.load_time or sc.unload_time:
        print(f"  load {sc.load_time} s, unload {sc.unload_time} s")
    print("\nproducts:")
    for p in sc.products:
        ops = " -> ".join(f"{'|'.join(sc.machines[k].name for k in op.machines)} {op.time}s" for op in p.ops)
        print(f"  {p.name}: {ops}")
    if len(sc.products) > 1 or len(sc.release_sequence) > 1:
        print("  release sequence: " + ", ".join(sc.products[i].name for i in sc.release_sequence))
    if sc.dynamics is not None:
        print(f"\ndynamics: {sc.dynamics}")
    print("\nsimple upper bounds (PPH):")
    print(f"  bottleneck machine {b.machine:.2f}")
    print(f"  AGV workload       {b.agv:.2f}")
    print(f"  WPC cycle          {b.wpc:.2f}")
    print(f"  best               {b.best:.2f}")
    if not sc.deterministic:
        a = availability_bounds(sc)
        up = ", ".join(f"{m.name} {100 * v:.2f}%" for m, v in zip(sc.machines, availability(sc), strict=True))
        print("\navailability-adjusted upper bounds on the long-run expected PPH (stochastic scenario):")
        print(f"  machine availability: {up}")
        print(f"  bottleneck machine {a.machine:.2f}")
        print(f"  AGV workload       {a.agv:.2f}")
        print(f"  WPC cycle          {a.wpc:.2f}")
        print(f"  best               {a.best:.2f}")
    return 0


# -- replay -------------------------------------------------------------------------
def _cmd_replay(args: argparse.Namespace) -> int:
    from .bench import evaluate
    from .replay import SequenceController, SequenceError, cycle_rate, parse_actions

    sc = resolve_scenario(args.scenario)
    try:
        ramp = parse_actions(sc, args.ramp_up or "")
        cycle = parse_actions(sc, args.cycle)
    except KeyError as e:
        raise UserError(str(e.args[0])) from None
    if not cycle:
        raise UserError("--cycle: expected at least one location name")
    try:
        rate = cycle_rate(sc, ramp, cycle)
    except SequenceError as e:
        raise UserError(str(e)) from None
    res = evaluate(SequenceController(ramp, cycle), sc, name="replay")
    out = {
        "scenario": sc.name,
        "pph": res.pph,
        "steady_pph": rate.pph,
        "period_s": rate.period_s,
        "products_per_period": rate.products,
        "cycle_repetitions_per_period": rate.repetitions,
        "products": res.runs[0].products,
        "deadlock": res.deadlock,
    }
    if args.json:
        _print_json(out)
    else:
        print(f"{sc.name}: {res.pph:.1f} PPH in the window 3600 <= t < 39600 ({out['products']} products)")
        print(
            f"steady rate: {rate.pph:.4g} PPH = {rate.products} products per {rate.period_s} s "
            f"({rate.repetitions} cycle repetition(s) per period)"
        )
    return 0


# -- evaluate -----------------------------------------------------------------------
def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .bench import evaluate
    from .controllers import make_controller

    sc = resolve_scenario(args.scenario)
    try:
        ctrl = make_controller(args.controller, sc)
    except (ValueError, FileNotFoundError) as e:
        raise UserError(str(e)) from None
    res = evaluate(ctrl, sc, seeds=args.seeds, name=args.controller)
    optimum = _known_optimum(sc)
    out = res.to_dict()
    out["optimum_pph"] = optimum
    out["pct_of_optimum"] = round(100 * res.pph / optimum, 2) if optimum else None
    if args.json:
        out.pop("runs")
        _print_json(out)
        return 0
    ci = f" [{res.pph_ci95[0]:.2f}, {res.pph_ci95[1]:.2f}] 95% CI" if res.pph_ci95 else ""
    print(f"{args.controller} on {sc.name}: {res.pph:.2f} PPH{ci} over {len(res.seeds)} run(s)")
    if optimum:
        print(f"  optimum {optimum:.2f} PPH -> {out['pct_of_optimum']:.1f}% of it")
    print(f"  products in window {res.products:.1f}, simulated {res.sim_time:.0f} s, {res.wall_s:.2f} s wall")
    if res.deadlock:
        print(f"  DEADLOCK in {len(res.deadlock_times)} run(s), at t = {', '.join(map(str, res.deadlock_times))} s")
    inv = sum(r.invalid_actions for r in res.runs)
    if inv:
        print(f"  {inv} invalid action(s)" + (", stopped (too many in a row)" if out["stopped_invalid"] else ""))
    return 0


def _known_optimum(sc: Any) -> float | None:
    """The cached optimum of the scenario, when one has been solved (never solves here)."""
    try:
        from mpcbench.baselines.optimum import cached_optimum
    except ImportError:
        return None
    res = cached_optimum(sc)
    return None if res is None else res.pph


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("list", help="list the bundled scenarios")
    p.set_defaults(func=_cmd_list)
    p = sub.add_parser("show", help="a scenario: locations, travel, products, simple upper bounds")
    p.add_argument("scenario", help="bundled name or path to a .toml file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_show)
    p = sub.add_parser("replay", help="replay an action sequence (ramp-up once, then the cycle repeated)")
    p.add_argument("scenario")
    p.add_argument("--ramp-up", default="", help="comma-separated location names, played once")
    p.add_argument("--cycle", required=True, help="comma-separated location names, repeated")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_replay)
    p = sub.add_parser("evaluate", help="score a controller on a scenario (docs/spec.md section 4)")
    p.add_argument("--controller", required=True, help="built-in name, ppo:PATH, ppo-paper:PATH or pkg.mod:callable")
    p.add_argument("--scenario", required=True)
    p.add_argument("--seeds", type=int, default=None, help="evaluation seeds (default: 1 if deterministic, else 10)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_evaluate)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mpcbench", description="Benchmark suite for modular production control.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        module = sys.modules[__name__] if name == __name__ else _import_command_module(name)
        if module is not None:
            module.register(sub)
    return parser


def _import_command_module(name: str):
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as e:
        if e.name == name or name.startswith(str(e.name) + "."):
            return None  # that part of the suite is not installed
        raise


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ScenarioError, UserError) as e:
        print(f"mpcbench: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mpcbench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
