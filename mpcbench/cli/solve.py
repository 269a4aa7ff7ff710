"""``mpcbench solve SCENARIO``: the optimum of a scenario (:func:`mpcbench.baselines.optimum.solve`)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from .common import nonnegative_int, positive_float, positive_int

__all__ = ["register"]


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``solve`` subcommand; its handler is :func:`solve_main`."""
    p = subparsers.add_parser("solve", help="the optimum: a CP-SAT K-cyclic schedule, replayed and certified")
    p.add_argument("scenario", help="a bundled scenario name or a path to a TOML file")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument(
        "--k-max", type=positive_int, default=3, help="largest number of release cycles per period (default 3)"
    )
    p.add_argument("--time-limit", type=positive_float, default=15.0, help="CP-SAT seconds per K (default 15)")
    p.add_argument(
        "--workers", type=positive_int, default=1, help="CP-SAT workers (default 1: best on these small models)"
    )
    p.add_argument("--seed", type=nonnegative_int, default=0, help="CP-SAT random seed (default 0)")
    p.add_argument(
        "--exact-states", type=nonnegative_int, default=100_000, help="largest state graph for the exact check (0: off)"
    )
    p.add_argument("--no-cache", action="store_true", help="neither read nor write the cache")
    p.add_argument(
        "--cache-dir",
        default=None,
        help="cache folder to read and write (default: the user cache, MPCBENCH_OPTIMUM_CACHE or ~/.cache/mpcbench/optimum, then the bundled cache)",
    )
    p.set_defaults(func=solve_main)
    return p


def solve_main(args: argparse.Namespace) -> int:
    """Solve, print (text or ``--json``); exit status 0 when replay-certified, 1 on a replay mismatch."""
    from ..baselines.optimum.solve import solve
    from ..scenario import resolve_scenario

    sc = resolve_scenario(args.scenario)
    res = solve(
        sc,
        k_max=args.k_max,
        time_limit=args.time_limit,
        workers=args.workers,
        seed=args.seed,
        cache=not args.no_cache,
        cache_dir=args.cache_dir,
        exact_states=args.exact_states,
    )
    if args.json:
        print(json.dumps(res.to_dict(), default=str))
    else:
        print(_text(res))
    return 1 if res.cpsat_pph is not None and not res.replay_ok else 0


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


def _text(res: Any) -> str:
    lines = [f"{res.scenario}: {res.pph:.4f} PPH ({res.status}{', proven' if res.proven else ''})"]
    if res.period_s:
        lines.append(f"  period {res.period_s} s, {res.products_per_cycle} product(s) per cycle")
    replay = "" if res.cpsat_pph is None else f" ({'ok' if res.replay_ok else 'MISMATCH'})"
    lines.append(
        f"  CP-SAT {_fmt(res.cpsat_pph)}, replay {_fmt(res.replay_pph)}{replay}, "
        f"exact {_fmt(res.exact_pph)}, upper bound {_fmt(res.upper_bound_pph)}"
    )
    if res.bounds:
        lines.append("  simple bounds: " + ", ".join(f"{k} {v:.4g}" for k, v in res.bounds.items()))
    for k in res.per_k:
        lines.append(f"  K={k.k}: {k.status}, {_fmt(k.pph)} PPH, bound {_fmt(k.bound_pph)}, {k.solve_s:.2f} s")
    if res.cycle:
        lines.append(f"  cycle ({len(res.cycle)} actions): {', '.join(res.cycle)}")
        lines.append(f"  ramp-up: {len(res.ramp_up)} actions")
    if res.routes is not None:
        lines.append(f"  routes ({res.routes.mode}, {len(res.routes.moves)} actions): {', '.join(res.routes.moves)}")
    if res.message:
        lines.append(f"  {res.message}")
    lines.append(f"  {res.solve_s:.2f} s")
    return "\n".join(lines)
