"""``mpcbench list``, ``show``, ``replay`` and ``generate``: the bundled cells, one cell, an action sequence, a family draw."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..atomic import write_atomic
from ..errors import UserError
from ..families import EXACT_FAMILIES, FAMILIES, WPC_RULES, generate
from ..resources import TIERS
from ..scenario import Scenario, bundled_cells, resolve_scenario
from .common import ListOption, nonnegative_int, one_of, output_file, positive_int, print_json

__all__ = ["register"]


# -- list / show --------------------------------------------------------------------
def _cmd_list(args: argparse.Namespace) -> int:
    for cell in bundled_cells(args.tier):
        sc = resolve_scenario(cell.path)
        desc = sc.description if len(sc.description) <= 72 else sc.description[:69] + "..."
        print(f"{cell.name:<22} {cell.tier:<5}  {sc.n_machines:>2} machines, {sc.n_agv} AGV, {sc.n_wpc:>2} WPC  {desc}")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from ..bounds import availability, availability_bounds, simple_bounds

    sc = resolve_scenario(args.scenario)
    b = simple_bounds(sc)
    if args.json:
        d = sc.to_dict()
        d["locations"] = list(sc.locations)
        d["content_hash"] = sc.content_hash
        d["bounds"] = b.to_dict()
        if not sc.deterministic:
            d["availability_bounds"] = availability_bounds(sc).to_dict()
        print_json(d)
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
    from ..bench import evaluate
    from ..replay import SequenceController, SequenceError, cycle_rate, parse_actions

    sc = resolve_scenario(args.scenario)
    if args.actions is not None:
        return _replay_play(sc, args.actions, args.json)
    if not args.cycle:
        raise UserError("replay: give --cycle (a cycle to repeat) or --actions FILE (a stored play)")
    try:
        ramp = parse_actions(sc, args.ramp_up)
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
        print_json(out)
    else:
        print(f"{sc.name}: {res.pph:.1f} PPH in the window 3600 <= t < 39600 ({out['products']} products)")
        print(
            f"steady rate: {rate.pph:.2f} PPH = {rate.products} products per {rate.period_s} s "
            f"({rate.repetitions} cycle repetition(s) per period)"
        )
    return 0


def _replay_play(sc: Scenario, path: str, as_json: bool) -> int:
    """Recompute the windowed PPH of a stored play (its own certificate: the simulator is deterministic)."""
    from ..baselines.optimum.play import InvalidPlayError, load_play, replay_actions

    expected = "a stored play (JSON, as mpcbench solve --play-out writes it)"
    if not Path(path).is_file():
        why = "it is a folder" if Path(path).is_dir() else "the file does not exist"
        raise UserError(f"--actions {path}: expected {expected}; {why}")
    try:
        play = load_play(path, sc)
        pph = replay_actions(sc, play.actions)
    except UnicodeDecodeError:
        raise UserError(f"--actions {path}: expected {expected} in UTF-8; it is not UTF-8 text") from None
    except KeyError as e:
        raise UserError(f"--actions {path}: expected {expected}; its field {e} is missing") from None
    except (InvalidPlayError, ValueError, TypeError) as e:
        text = str(e).removeprefix(f"{path}: ")
        raise UserError(f"--actions {path}: expected {expected}; {text}") from None
    out = {
        "scenario": sc.name,
        "content_hash": sc.content_hash,
        "pph": pph,
        "stored_pph": play.pph,
        "agrees": pph == play.pph,
        "actions": len(play.actions),
        "source": play.source,
    }
    if as_json:
        print_json(out)
    else:
        print(f"{sc.name}: {pph:.1f} PPH in the window 3600 <= t < 39600, replayed from {len(play.actions)} actions")
        print(
            f"  the file says {play.pph:.1f} PPH ({'agrees' if out['agrees'] else 'DISAGREES'}); source: {play.source}"
        )
    return 0 if out["agrees"] else 1


# -- generate ---------------------------------------------------------------------
def _cmd_generate(args: argparse.Namespace) -> int:
    if args.out is not None:
        output_file(args.out, "--out")
    try:
        text = generate(args.family, args.seed, wpcs=args.wpcs, max_wpcs=args.max_wpcs)
    except ValueError as e:
        raise UserError(str(e)) from None
    if args.out is None:
        sys.stdout.write(text)
        return 0
    try:
        write_atomic(args.out, text)
    except OSError as e:
        raise UserError(f"--out {args.out}: cannot write ({e.strerror or e})") from None
    print(f"wrote {args.out} ({args.family}, seed {args.seed})", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "list",
        help="list the bundled scenarios and their tier (small: the paper's sets and small cells; scale: families)",
        description="List the bundled scenarios: name, tier, cell size, description. The small tier holds the "
        "paper's sets and the harder small cells (Table 4), the scale tier the generated family cells "
        "(mpcbench generate; table-scale). Every name resolves everywhere a scenario is asked for.",
    )
    p.add_argument(
        "--tier", type=one_of(tuple(TIERS), "tier"), default=None, help="only this tier: small or scale (default both)"
    )
    p.set_defaults(func=_cmd_list)
    p = sub.add_parser("show", help="a scenario: locations, travel, products, simple upper bounds")
    p.add_argument("scenario", help="bundled name or path to a .toml file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_show)
    p = sub.add_parser(
        "replay",
        help="replay an action sequence (ramp-up once, then the cycle repeated) or a stored play (--actions FILE)",
    )
    p.add_argument("scenario")
    p.add_argument(
        "--ramp-up", nargs="*", action=ListOption, default=[], help="location names (spaces or commas), played once"
    )
    p.add_argument("--cycle", nargs="+", action=ListOption, help="location names (spaces or commas), repeated")
    p.add_argument(
        "--actions",
        metavar="FILE",
        default=None,
        help="a stored play from the empty cell (JSON, as the windowed search writes it): recompute its windowed PPH; "
        "exit 1 when it disagrees with the file",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_replay)
    p = sub.add_parser(
        "generate",
        help="generate a scenario of a family (flow lines and job shops of 6, 12, 20 stations; 4 and 5 for ground truth)",
        description="Print (or write, with --out) a scenario file drawn from a family with a seed. "
        "The same family and seed always give the same file. The 4- and 5-station families are small enough "
        "for the exact optimum (ground truth for the bounds; bundled nowhere).",
    )
    families = (*FAMILIES, *EXACT_FAMILIES)
    p.add_argument(
        "family", type=one_of(families, "family"), metavar="FAMILY", help=f"scenario family: {', '.join(families)}"
    )
    p.add_argument("--seed", type=nonnegative_int, default=0, help="random seed (integer >= 0; default 0)")
    p.add_argument(
        "--wpcs",
        type=one_of(WPC_RULES, "WPC rule"),
        default="littles-law",
        help="the WPC count: littles-law (default: Little's law under the deadlock-free cap) or binding (the largest "
        "count at which the WPCs bind at the fluid LP's optimum; the cell is named <family>-seed<N>-binding)",
    )
    p.add_argument("--max-wpcs", type=positive_int, default=None, help="at most this many WPCs (the name gets -max<N>)")
    p.add_argument("--out", default=None, help="write the scenario to this file (atomically) instead of stdout")
    p.set_defaults(func=_cmd_generate)
