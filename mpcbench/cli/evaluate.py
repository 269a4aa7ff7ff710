"""``mpcbench evaluate``: score one controller on one scenario with the protocol of docs/spec.md section 4.

The score is compared with the cell's reference (:attr:`mpcbench.records.OptimumResult.reference`, as
``check``, the sweep and the report word it), read from the optimum caches only (never solved here); a
cell with none says so and names the ``mpcbench solve`` command that would give one.

Evaluation modes (docs/spec.md section 4), for a learned agent (``ppo:PATH``, ``ppo-paper:PATH``):

* greedy (default) or ``--sample`` (the policy samples its actions, as the paper's agent plays; over
  ``--seeds`` evaluation seeds, 10 by default, with a 95% bootstrap interval and every seed's PPH);
* from the empty cell (default) or from a steady state: ``--warmup-controller NAME --warmup-s SECONDS``
  (NAME any controller spec, or ``self``/the agent's own spec for the agent itself) plays the first
  SECONDS, the agent decides from the first decision at or after them, and the products dropped in the
  10 hours after SECONDS are counted (:func:`mpcbench.bench.steady_state_window`).

The JSON carries ``mode`` (``greedy``/``sample``; null for a controller that is no learned agent),
``warmup_controller`` (null: the controller played its own warm-up), ``warmup_s``, ``window_s``,
``per_seed_pph`` and ``pph_ci95`` (null for one run) beside the reference fields.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from typing import Any

from ..check import optimum_record
from ..controllers import LEARNED
from ..errors import CheckError, UserError
from ..records import OptimumResult, pph_text, reference_fields, reference_text
from ..scenario import resolve_scenario
from .common import nonnegative_int, positive_int, print_json

__all__ = ["register"]


# -- evaluate -----------------------------------------------------------------------
def _cmd_evaluate(args: argparse.Namespace) -> int:
    from ..bench import evaluate, steady_state_window
    from ..controllers import make_controller, trained_elsewhere

    sc = resolve_scenario(args.scenario)
    learned = _learned(args.controller)
    if args.sample and not learned:
        raise UserError(
            f"--sample: expected a learned agent (ppo:PATH or ppo-paper:PATH), got {args.controller!r}, "
            "which has no policy to sample from"
        )
    if args.warmup_controller is not None and args.warmup_s is None:
        raise UserError(
            f"--warmup-controller {args.warmup_controller}: expected --warmup-s SECONDS too (how long it plays)"
        )
    try:
        ctrl = make_controller(args.controller, sc, **({"greedy": False} if args.sample else {}))
    except (ValueError, FileNotFoundError) as e:
        raise UserError(str(e)) from None
    elsewhere = trained_elsewhere(args.controller, sc)
    if elsewhere:
        print(f"mpcbench evaluate: warning: {elsewhere}", file=sys.stderr)
    lead, lead_name = _warmup_controller(args, sc, ctrl)
    kw: dict[str, Any] = {}
    if args.warmup_s is not None:
        warmup_s, horizon_s = steady_state_window(args.warmup_s)
        kw = {"warmup_s": warmup_s, "horizon_s": horizon_s, "warmup_controller": lead, "warmup_name": lead_name}
    try:
        res = evaluate(ctrl, sc, seeds=args.seeds, name=args.controller, **kw)
    except ValueError as e:  # a warm-up controller that cannot play in the agent's environment
        raise UserError(f"--warmup-controller {args.warmup_controller}: {e}") from None
    rec = _cached_record(sc)
    ref = None if rec is None else rec.reference
    out = res.to_dict()
    out["mode"] = ("sample" if args.sample else "greedy") if learned else None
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
    how = "" if out["mode"] is None else f" ({out['mode']})"
    print(f"{args.controller}{how} on {sc.name}: {pph_text(res.pph)} PPH{ci} over {len(res.seeds)} run(s)")
    if res.warmup_controller is not None:
        start, end = res.window
        print(f"  warm-up by {res.warmup_controller} for {start} s; products counted at {start} <= t < {end} s")
    if len(res.runs) > 1:
        print("  per seed: " + " ".join(pph_text(r.pph) for r in res.runs))
    print(f"  {ref.compare(res.pph)}" if ref is not None else f"  no reference: {out['no_reference']}")
    print(f"  products in window {res.products:.1f}, simulated {res.sim_time:.0f} s, {res.wall_s:.2f} s wall")
    if res.deadlock:
        print(f"  DEADLOCK in {len(res.deadlock_times)} run(s), at t = {', '.join(map(str, res.deadlock_times))} s")
    inv = sum(r.invalid_actions for r in res.runs)
    if inv:
        print(f"  {inv} invalid action(s)" + (", stopped (too many in a row)" if out["stopped_invalid"] else ""))
    return 0


def _learned(spec: str) -> bool:
    """Whether ``spec`` names a trained checkpoint (``ppo:PATH``, ``ppo-paper:PATH``): a policy with modes."""
    head, sep, _ = spec.partition(":")
    return bool(sep) and head in LEARNED


def _warmup_controller(args: argparse.Namespace, sc: Any, ctrl: Any) -> tuple[Any, str | None]:
    """The controller of ``--warmup-controller`` (``ctrl`` itself for ``self`` or the agent's own spec, and
    when only ``--warmup-s`` is given) and its name; (None, None) without a warm-up option."""
    from ..controllers import make_controller

    name = args.warmup_controller
    if name is None:
        return (ctrl, "self") if args.warmup_s is not None else (None, None)
    if name in ("self", args.controller):
        return ctrl, "self"
    try:
        return make_controller(name, sc), name
    except (ValueError, FileNotFoundError) as e:
        raise UserError(f"--warmup-controller: {e}") from None


def _cached_record(sc: Any) -> OptimumResult | None:
    """The scenario's optimum row from the caches only (never solves): :func:`mpcbench.check.optimum_record`."""
    try:
        return optimum_record(sc, cached_only=True)
    except CheckError:  # the solver is not installed: no reference
        return None


def _no_reference(scenario: str, rec: OptimumResult | None) -> str:
    """Why there is no reference, and the command that would give one."""
    solve = f"`mpcbench solve {shlex.quote(scenario)}`"
    if rec is None:
        return f"no optimum of this cell is cached; {solve} computes one"
    why = rec.why or rec.cyclic.message
    bound = "" if rec.bounds.long_run is None else f"; upper bound {reference_text(rec.bounds.long_run)}"
    return f"the cached optimum has no value ({why}{bound})"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score a controller on a scenario (docs/spec.md section 4)")
    p.add_argument("--controller", required=True, help="built-in name, ppo:PATH, ppo-paper:PATH or pkg.mod:callable")
    p.add_argument("--scenario", required=True)
    p.add_argument(
        "--seeds", type=positive_int, default=None, help="evaluation seeds (default: 1 if deterministic, else 10)"
    )
    p.add_argument(
        "--sample",
        action="store_true",
        help="a learned agent samples its actions (as the paper's agent plays) instead of greedy; over --seeds (10)",
    )
    p.add_argument(
        "--warmup-controller",
        metavar="NAME",
        default=None,
        help="who plays the warm-up (a controller spec, or self): score from the steady state it leaves",
    )
    p.add_argument(
        "--warmup-s",
        metavar="SECONDS",
        type=nonnegative_int,
        default=None,
        help="length of that warm-up; the 10-hour window starts there (default protocol: the agent itself, 3600)",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_evaluate)
