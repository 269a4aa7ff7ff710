"""``mpcbench evaluate``: score one controller on one scenario with the protocol of docs/spec.md section 4."""

from __future__ import annotations

import argparse
from typing import Any

from ..errors import UserError
from ..scenario import resolve_scenario
from .common import positive_int, print_json

__all__ = ["register"]


# -- evaluate -----------------------------------------------------------------------
def _cmd_evaluate(args: argparse.Namespace) -> int:
    from ..bench import evaluate
    from ..controllers import make_controller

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
        print_json(out)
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
    p = sub.add_parser("evaluate", help="score a controller on a scenario (docs/spec.md section 4)")
    p.add_argument("--controller", required=True, help="built-in name, ppo:PATH, ppo-paper:PATH or pkg.mod:callable")
    p.add_argument("--scenario", required=True)
    p.add_argument(
        "--seeds", type=positive_int, default=None, help="evaluation seeds (default: 1 if deterministic, else 10)"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_evaluate)
