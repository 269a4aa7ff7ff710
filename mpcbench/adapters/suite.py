"""The suite's own PPO agents (``ppo``, ``ppo-paper``) behind the agent interface of ``docs/agents.md``.

``mpcbench check --agent ppo`` (or ``ppo-paper``) trains the agent with
:func:`mpcbench.agents.train` for the budget of the check, then scores the greedy
policy: our agents are held to the same threshold as a user's. The budget of
environment steps becomes ``ceil(budget / (n_envs * rollout))`` updates of the
agent's ``Config`` (at least one). Training uses the trainer's own environments
of the same scenario, so ``make_env`` is not called. With ``--budget 0`` the agent
does not learn and plays its untrained network (:func:`mpcbench.agents.untrained`).

The agent declares the env options it plays with (``env_options``: the ``Config``'s,
so ``ppo``'s timing and route observation), and :func:`mpcbench.bench.evaluate`
builds its environment with them, trained or not.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from typing import Any

import numpy as np

from ..env_options import EnvOptions
from ..scenario import Scenario, resolve_scenario

__all__ = ["KINDS", "SuiteAgent", "make_agent"]

KINDS = ("ppo", "ppo-paper")


class SuiteAgent:
    """An untrained agent of kind ``ppo`` or ``ppo-paper`` that learns when asked, then acts greedily."""

    stochastic = False
    greedy = True

    def __init__(self, scenario: Scenario | str, kind: str = "ppo", seed: int = 0, **overrides: Any) -> None:
        from ..agents import config_class

        if kind not in KINDS:
            raise ValueError(f"unknown agent kind {kind!r}: expected one of {', '.join(KINDS)}")
        self.scenario = resolve_scenario(scenario)
        self.kind = kind
        self.name = kind
        self.seed = seed
        self.overrides = overrides
        self.env_options: EnvOptions = config_class(kind)(**overrides).env_options()
        self.controller: Any = None
        self.result: Any = None

    def learn(self, make_env: Callable[[], Any], budget: int, seed: int | None = 0) -> SuiteAgent:
        """Train for (about) ``budget`` environment steps with :func:`mpcbench.agents.train`."""
        from ..agents import config_class, load_agent, train

        cfg = config_class(self.kind)()
        episodes = max(1, math.ceil(budget / (cfg.n_envs * cfg.rollout)))
        overrides = {"episodes": episodes, **self.overrides}
        if hasattr(cfg, "eval_every") and "eval_every" not in self.overrides:
            overrides["eval_every"] = 0  # the check evaluates; no periodic evaluations while training
        with tempfile.TemporaryDirectory(prefix="mpcbench-check-") as out:
            self.result = train(
                self.kind, self.scenario, 0 if seed is None else seed, out=out, progress=False, **overrides
            )
            if self.result.checkpoint is None:
                raise RuntimeError(f"{self.kind}: training wrote no checkpoint")
            self.controller = load_agent(self.result.checkpoint, self.scenario, kind=self.kind)
        if self.controller.env_options != self.env_options:
            raise RuntimeError(f"{self.kind}: trained with env options {self.controller.env_options.describe()}, "
                               f"declared {self.env_options.describe()}")  # fmt: skip
        return self

    def reset(self, seed: int | None) -> None:
        if self.controller is None:  # not trained (check --budget 0): the network as it was initialised
            from ..agents import untrained

            self.controller = untrained(self.kind, self.scenario, self.seed, **self.overrides)
        self.controller.reset(seed)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> int:
        if self.controller is None:
            raise RuntimeError(f"the {self.kind} agent acts after reset(): the scoring protocol resets it first")
        return int(self.controller.act(observation, info))


def make_agent(scenario: Scenario | str, kind: str = "ppo", seed: int = 0, **overrides: Any) -> SuiteAgent:
    """The factory behind ``--agent ppo`` / ``--agent ppo-paper`` of ``mpcbench check``."""
    return SuiteAgent(scenario, kind, seed, **overrides)
