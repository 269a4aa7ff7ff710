"""The optimum of a scenario: its reference (the proven optimum, else the best known value) and the stages
that find it, and the ``cyclic-optimum`` controller.

* :func:`solve` -> :class:`mpcbench.records.OptimumResult`: the reference (kind, value, bound, gap,
  certificate) and what each stage found (:mod:`.solve`, the orchestrator);
* :func:`cached_optimum`: a cached result, never solving (:mod:`.cache`);
* :class:`CyclicOptimumController`: plays the cyclic stage's certified schedule (its ramp-up, then its cycle;
  with several AGVs its routes);
* the stages: :mod:`.cyclic` (one AGV: the K-cyclic CP-SAT model of :mod:`.model`, the replay of
  :mod:`.rampup`, the exact certificate of :mod:`.exact`), :mod:`.fleet_search` (several AGVs: :mod:`.heuristic`
  and the fleet model of :mod:`.fleet`), :mod:`.reference` (the window bound and the windowed search of
  :mod:`.windowed`, in a second process with :mod:`.background`); their settings :mod:`.settings`.
"""

from __future__ import annotations

from typing import Any

from mpcbench.records import OptimumResult
from mpcbench.replay import SequenceController, parse_actions
from mpcbench.scenario import Scenario, resolve_scenario

from .background import default_jobs
from .cache import cached_optimum
from .cyclic import ReplayMismatch
from .fleet import RouteController, route_rate
from .fleet_search import parse_routes
from .settings import SolveSettings
from .solve import solve

__all__ = [
    "CyclicOptimumController",
    "OptimumResult",
    "ReplayMismatch",
    "RouteController",
    "SolveSettings",
    "cached_optimum",
    "default_jobs",
    "route_rate",
    "solve",
]


class CyclicOptimumController(SequenceController):
    """Plays the cyclic stage's certified schedule of :func:`solve` (docs/spec.md section 7 protocol).

    Keyword arguments go to :func:`solve` (``k_max``, ``deterministic_time``, ``cache`` ...).
    With several AGVs it plays the fleet schedule by route following (:class:`RouteController`).
    Refuses a scenario without a replay-certified cycle (stochastic dynamics, or nothing found).
    """

    def __init__(self, scenario: Scenario | str, **solve_kwargs: Any) -> None:
        sc = resolve_scenario(scenario)
        self.result = solve(sc, **solve_kwargs)
        sched = self.result.schedule
        if sched is None:
            raise ValueError(f"no certified cyclic schedule for {sc.name}: {self.result.cyclic.message}")
        self._route: RouteController | None = None
        if sched.routes is not None:  # several AGVs: route following
            self._route = RouteController(parse_routes(sc, sched.routes.moves), sc.n_agv, sched.routes.mode)
            self.ramp_up, self.cycle, self.name = [], [], "cyclic-optimum"
            return
        super().__init__(parse_actions(sc, sched.ramp_up), parse_actions(sc, sched.cycle), name="cyclic-optimum")

    def reset(self, seed: int | None = None) -> None:
        if self._route is not None:
            self._route.reset(seed)
        else:
            super().reset(seed)

    def act(self, observation: Any, info: dict[str, Any]) -> int:
        if self._route is not None:
            return self._route.act(observation, info)
        return super().act(observation, info)
