"""The console line a sweep prints when every seed of a (scenario, controller) cell is done.

The optimum row's line says what the value is (proven optimal, best known with its bound, or on a
stochastic cell the deterministic twin's optimum and the availability-adjusted bound); a controller's
line gives its mean PPH with a 95% interval, the share of the reference and how many seeds came within
1% of it (:func:`mpcbench.records.within_tolerance`, the report's definition), and deadlocks.
"""

from __future__ import annotations

from typing import Any

from ..bench import confidence_interval
from ..records import OptimumRecord, Reference, RunRecord, within_tolerance

__all__ = ["cell_line", "optimum_line", "reference"]


def reference(solve_record: dict[str, Any]) -> Reference | None:
    """What a scenario's controllers are compared with, from its stored optimum record."""
    return OptimumRecord.from_dict(solve_record["result"]).reference


def optimum_line(scenario: str, solve_record: dict[str, Any]) -> str:
    """The line of a scenario's optimum row."""
    r = OptimumRecord.from_dict(solve_record["result"])
    wall = solve_record["wall_s"]
    if r.availability_bound_pph is not None:
        det = r.deterministic.pph if r.deterministic is not None else None
        return (
            f"{scenario} · stochastic: deterministic optimum {det} PPH, availability-adjusted "
            f"bound {r.availability_bound_pph:.4g} PPH, {wall:.1f} s"
        )
    tag = "optimal" if r.proven else f"best known (bound {r.upper_bound_pph})"
    return f"{scenario} · optimum: {r.pph} PPH, {tag}, {wall:.1f} s"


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
    s = f"{sname} · {label}: {mean:.1f} PPH [{lo:.1f}, {hi:.1f}]"
    if ref is not None and ref.is_bound:
        s += f", {100 * mean / ref.pph:.1f}% of the bound {ref.pph:.4g}"
    elif ref is not None:
        within = sum(within_tolerance(v, ref.pph) for v in vals)
        s += f", {100 * mean / ref.pph:.1f}% of {ref.pph:g} ({within}/{len(vals)} within 1%)"
    dl = sum(r.deadlock for r in runs)
    if dl:
        s += f", DEADLOCK in {dl}/{len(vals)}"
    s += f", {len(vals)}/{total} seeds, {sum(r['wall_s'] for r in records):.1f} s"
    return s
