"""The console line a sweep prints when every seed of a (scenario, controller) cell is done.

The optimum row's line is the cell's reference as every command words it (:attr:`mpcbench.records.
OptimumResult.reference`, :meth:`~mpcbench.records.Reference.describe`: proven optimal, best known with
its kind and bound, or on a stochastic cell the availability-adjusted bound and the deterministic twin's
optimum); a controller's line gives its mean PPH with a 95% interval (to 0.1), the share of the reference
and how many seeds came within 1% of it (:func:`mpcbench.records.within_tolerance`, the report's
definition), and deadlocks.
"""

from __future__ import annotations

from typing import Any

from ..bench import confidence_interval
from ..records import OptimumResult, Reference, RunRecord, pph_text, reference_text, within_tolerance

__all__ = ["cell_line", "optimum_line", "reference"]


def reference(solve_record: dict[str, Any]) -> Reference | None:
    """What a scenario's controllers are compared with, from its stored optimum record."""
    return OptimumResult.from_dict(solve_record["result"]).reference


def optimum_line(scenario: str, solve_record: dict[str, Any]) -> str:
    """The line of a scenario's optimum row: its reference as every command words it
    (:meth:`mpcbench.records.Reference.describe`), or why there is none."""
    r = OptimumResult.from_dict(solve_record["result"])
    wall = solve_record["wall_s"]
    ref = r.reference
    if ref is not None:
        return f"{scenario} · {ref.describe()}, {wall:.1f} s"
    bound = "" if r.bounds.long_run is None else f"; upper bound {reference_text(r.bounds.long_run)}"
    return f"{scenario} · no reference ({r.why}{bound}), {wall:.1f} s"


def cell_line(cell: tuple[str, str], records: list[dict[str, Any]], ref: Reference | None, total: int) -> str:
    """The line of a finished cell: ``records`` are its stored records (the solve, or one per seed)."""
    sname, label = cell
    if records and records[0]["kind"] == "solve":
        return optimum_line(sname, records[0])
    runs = [RunRecord.from_dict(r["result"]) for r in records]
    vals = [float(r.pph) for r in runs]
    if not vals:
        return f"{sname} · {label}: no record"
    mean = sum(vals) / len(vals)
    lo, hi = confidence_interval(vals)
    s = f"{sname} · {label}: {pph_text(mean)} PPH [{pph_text(lo)}, {pph_text(hi)}]"
    if ref is not None:
        s += f", {ref.compare(mean)}"
        if not ref.is_bound:
            s += f", {sum(within_tolerance(v, ref.pph) for v in vals)}/{len(vals)} within 1%"
    dl = sum(r.deadlock for r in runs)
    if dl:
        s += f", DEADLOCK in {dl}/{len(vals)}"
    s += f", {len(vals)}/{total} seeds, {sum(r['wall_s'] for r in records):.1f} s"
    return s
