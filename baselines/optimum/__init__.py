"""The optimum of a scenario: a CP-SAT K-cyclic schedule, certified by replay, and its controller.

* :func:`solve` -> :class:`OptimumResult`: PPH, period, products per cycle, per-K
  statuses and bounds, the simple bounds, the replayed cycle and whether it is proven.
* :class:`CyclicOptimumController`: plays the optimum's ramp-up, then its cycle
  (the ``cyclic-optimum`` controller of the suite).
* :mod:`mpcbench.baselines.optimum.exact`: the exact maximum cycle ratio over the
  simulator's decision-state graph (small cells), the independent certificate.
"""

from __future__ import annotations

from typing import Any

from mpcbench.replay import SequenceController, parse_actions
from mpcbench.scenario import Scenario, resolve_scenario

from .background import default_jobs
from .fleet import RouteController, route_rate
from .solve import (
    KResult,
    OptimumResult,
    OptimumStatus,
    ReplayMismatch,
    RouteSchedule,
    cached_optimum,
    parse_routes,
    solve,
)

__all__ = [
    "CyclicOptimumController",
    "KResult",
    "OptimumResult",
    "OptimumStatus",
    "ReplayMismatch",
    "RouteController",
    "RouteSchedule",
    "cached_optimum",
    "default_jobs",
    "route_rate",
    "solve",
]


class CyclicOptimumController(SequenceController):
    """Plays the ramp-up, then the cycle of :func:`solve` (docs/spec.md section 7 protocol).

    Keyword arguments go to :func:`solve` (``k_max``, ``deterministic_time``, ``cache`` ...).
    With several AGVs it plays the fleet schedule by route following (:class:`RouteController`).
    Refuses a scenario without a replay-certified cycle (stochastic dynamics, or nothing found).
    """

    def __init__(self, scenario: Scenario | str, **solve_kwargs: Any) -> None:
        sc = resolve_scenario(scenario)
        self.result = solve(sc, **solve_kwargs)
        if not self.result.has_schedule:
            raise ValueError(f"no certified cyclic schedule for {sc.name}: {self.result.message or self.result.status}")
        self._route: RouteController | None = None
        routes = self.result.routes
        if routes is not None:  # several AGVs: route following
            self._route = RouteController(parse_routes(sc, routes.moves), sc.n_agv, routes.mode)
            self.ramp_up, self.cycle, self.name = [], [], "cyclic-optimum"
            return
        res = self.result
        super().__init__(parse_actions(sc, res.ramp_up), parse_actions(sc, res.cycle), name="cyclic-optimum")

    def reset(self, seed: int | None = None) -> None:
        if self._route is not None:
            self._route.reset(seed)
        else:
            super().reset(seed)

    def act(self, observation: Any, info: dict[str, Any]) -> int:
        if self._route is not None:
            return self._route.act(observation, info)
        return super().act(observation, info)
