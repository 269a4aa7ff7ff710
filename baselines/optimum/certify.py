"""The bounds a certified value is held against, and when a value meets one (docs/bounds.md).

The cyclic stages ask these, and the orchestrator assembles the cell's long-run bound from them: the simple
per-resource bounds of :mod:`mpcbench.bounds` (availability-adjusted on a stochastic cell), the fluid LP bound
of :mod:`mpcbench.relaxation` (deterministic cells), and the exact maximum cycle ratio where it was computed.
"""

from __future__ import annotations

import math

from mpcbench import relaxation
from mpcbench.bounds import availability_bounds, simple_bounds
from mpcbench.records import CyclicStage
from mpcbench.scenario import Scenario

__all__ = ["REL", "best_bound", "fluid_bound", "long_run_bound", "meets", "meets_any", "period_lb", "resource_bounds"]

REL = 1e-9  # tolerance when a float bound is compared with an exact rate
LP_REL = 1e-6  # the fluid LP bound carries a safety margin (relative 1e-7): "meets" within this


def resource_bounds(sc: Scenario) -> dict[str, float]:
    """The simple bounds; on a stochastic scenario the availability-adjusted ones (long-run expected PPH)."""
    b = simple_bounds(sc) if sc.deterministic else availability_bounds(sc)
    return {"machine": b.machine, "agv": b.agv, "wpc": b.wpc}


def fluid_bound(sc: Scenario) -> float | None:
    """The fluid LP bound on the long-run PPH (:func:`mpcbench.relaxation.fluid_bound_pph`), deterministic cells."""
    if not sc.deterministic:
        return None
    v = relaxation.fluid_bound_pph(sc)
    return float(v) if math.isfinite(v) else None


def best_bound(bounds: dict[str, float], fluid: float | None) -> float:
    """The best valid long-run upper bound before any search: the simple bounds and the fluid LP."""
    return min([*bounds.values(), *([] if fluid is None else [fluid])], default=math.inf)


def period_lb(k: int, bound: float) -> int:
    """Least period (s) of a K-cyclic schedule that the best bound allows."""
    return 1 if not math.isfinite(bound) else max(1, math.floor(3600 * k / bound * (1 - REL)))


def meets(value: float, bound: float | None, rel: float = REL) -> bool:
    return bound is not None and math.isfinite(bound) and value >= bound * (1 - rel)


def meets_any(value: float, bounds: dict[str, float], fluid: float | None) -> bool:
    """Whether a certified value meets a simple bound, or the fluid LP bound within its safety margin."""
    return meets(value, min(bounds.values(), default=math.inf)) or meets(value, fluid, LP_REL)


def long_run_bound(bounds: dict[str, float], fluid: float | None, stage: CyclicStage) -> float | None:
    """The cell's best valid long-run upper bound: the optimum itself once proven, else the least of the
    simple bounds, the fluid LP bound and the exact maximum cycle ratio (None when there is none)."""
    if stage.proven and stage.pph is not None:
        return stage.pph
    b = best_bound(bounds, fluid)
    if stage.exact_pph is not None:
        b = min(b, stage.exact_pph)
    return b if math.isfinite(b) else None
