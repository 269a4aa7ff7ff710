"""``mpcbench evaluate``: score one controller on one scenario with the protocol of docs/spec.md section 4.

The score is compared with the cell's reference (:attr:`mpcbench.records.OptimumRecord.reference`, as
``check``, the sweep and the report word it), read from the optimum caches only (never solved here); a
cell with none says so and names the ``mpcbench solve`` command that would give one.
"""

from __future__ import annotations

import argparse
import shlex
from typing import Any

from ..check import optimum_record
from ..errors import CheckError, UserError
from ..records import OptimumRecord, pph_text, reference_fields, reference_text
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
    rec = _cached_record(sc)
    ref = None if rec is None else rec.reference
    out = res.to_dict()
    out.update(reference_fields(ref, res.pph))
    out["reference_text"] = ref.describe() if ref is not None else None
    # deprecated aliases (a value a schedule reaches only: null on a stochastic cell's bound, never 0.0)
    value = ref is not None and not ref.is_bound
    out["optimum_pph"] = ref.pph if value else None
    out["pct_of_optimum"] = out["pct_of_reference"] if value else None
    if ref is None:
        out["no_reference"] = _no_reference(args.scenario, rec)
    if args.json:
        out.pop("runs")
        print_json(out)
        return 0
    ci = f" [{pph_text(res.pph_ci95[0])}, {pph_text(res.pph_ci95[1])}] 95% CI" if res.pph_ci95 else ""
    print(f"{args.controller} on {sc.name}: {pph_text(res.pph)} PPH{ci} over {len(res.seeds)} run(s)")
    print(f"  {ref.compare(res.pph)}" if ref is not None else f"  no reference: {out['no_reference']}")
    print(f"  products in window {res.products:.1f}, simulated {res.sim_time:.0f} s, {res.wall_s:.2f} s wall")
    if res.deadlock:
        print(f"  DEADLOCK in {len(res.deadlock_times)} run(s), at t = {', '.join(map(str, res.deadlock_times))} s")
    inv = sum(r.invalid_actions for r in res.runs)
    if inv:
        print(f"  {inv} invalid action(s)" + (", stopped (too many in a row)" if out["stopped_invalid"] else ""))
    return 0


def _cached_record(sc: Any) -> OptimumRecord | None:
    """The scenario's optimum row from the caches only (never solves): :func:`mpcbench.check.optimum_record`."""
    try:
        return optimum_record(sc, cached_only=True)
    except CheckError:  # the solver is not installed: no reference
        return None


def _no_reference(scenario: str, rec: OptimumRecord | None) -> str:
    """Why there is no reference, and the command that would give one."""
    solve = f"`mpcbench solve {shlex.quote(scenario)}`"
    if rec is None:
        return f"no optimum of this cell is cached; {solve} computes one"
    why = rec.message or rec.status.value
    bound = "" if rec.upper_bound_pph is None else f"; upper bound {reference_text(rec.upper_bound_pph)}"
    return f"the cached optimum has no value ({why}{bound})"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score a controller on a scenario (docs/spec.md section 4)")
    p.add_argument("--controller", required=True, help="built-in name, ppo:PATH, ppo-paper:PATH or pkg.mod:callable")
    p.add_argument("--scenario", required=True)
    p.add_argument(
        "--seeds", type=positive_int, default=None, help="evaluation seeds (default: 1 if deterministic, else 10)"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_evaluate)
