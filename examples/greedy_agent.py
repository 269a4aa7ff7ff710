"""A 30-line agent for mpcbench (docs/agents.md): a greedy rule that reads the cell's view.

Try it:  PYTHONPATH=examples mpcbench check --agent greedy_agent:make_agent --scenarios paper-set-1
"""

from typing import Any


class EarliestPickupAgent:
    """Loaded: deliver (the sink, else the valid IB with the shortest queue). Empty: the pickup it can make first."""

    def __init__(self, scenario: Any) -> None:
        self.sink = scenario.n_locations - 1  # actions are locations: source, M1.IB, M1.OB, ..., sink

    def reset(self, seed: int | None) -> None:
        """Called before each evaluation run; this rule keeps no state."""

    def act(self, observation: Any, info: dict[str, Any]) -> int:
        view, valid = info["view"], [a for a, ok in enumerate(info["action_mask"]) if ok]
        if not valid:
            return 0
        agv = view.agvs[info["requesting_agv"]]
        here = view.locations.index(agv.location)
        machine = [None, *(m for m in view.machines for _ in "io"), None]  # the machine of each location
        if agv.load is not None:
            return min(valid, key=lambda a: -1 if a == self.sink else len(machine[a].ib) + machine[a].ib_claims)

        def ready_at(a: int) -> tuple[int, int]:  # when the AGV could leave with the product; ties: downstream
            m = machine[a]
            wait = 0 if a == 0 or m.ob else (m.finish or view.time) - view.time
            return max(view.travel(here, a), wait), -a

        return min(valid, key=ready_at)


def make_agent(scenario: Any) -> EarliestPickupAgent:
    """The factory that mpcbench calls once per scenario: ``greedy_agent:make_agent``."""
    return EarliestPickupAgent(scenario)
