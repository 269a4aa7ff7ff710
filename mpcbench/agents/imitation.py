"""The best classical rule of a cell and its decisions, for the ``dispatch`` agent's warm start and its comparison.

* :func:`best_rule` ``(scenario)``: the rule (fifo, bottleneck-first, nearest, longest-queue) with the largest PPH
  under the scoring protocol (:func:`mpcbench.bench.evaluate`), the suite's "best rule" of a cell.
* :func:`rule_decisions` ``(scenario, rule, n, options, r_bonus)``: ``n`` decisions of that rule from the empty cell,
  as the per-action feature block sees them (:class:`Decisions`), with the rewards and discounts of each step so
  a critic can be fitted to the rule's returns too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..env import ModularProductionEnv
from ..env_options import EnvOptions
from ..scenario import Scenario

__all__ = ["RULES", "Decisions", "best_rule", "rule_controller", "rule_decisions"]

RULES = ("fifo", "bottleneck-first", "nearest", "longest-queue")


def rule_controller(name: str, scenario: Scenario) -> Any:
    """The classical rule ``name`` as a controller of ``scenario``."""
    from ..baselines import rules

    classes = {
        "fifo": rules.FifoController,
        "bottleneck-first": rules.BottleneckFirstController,
        "nearest": rules.NearestController,
        "longest-queue": rules.LongestQueueController,
    }
    return classes[name](scenario)


def best_rule(scenario: Scenario) -> tuple[str, float]:
    """The classical rule with the largest PPH on ``scenario`` (ties: the first in :data:`RULES`), and its PPH."""
    from ..bench import evaluate

    scores = {r: float(evaluate(rule_controller(r, scenario), scenario).pph) for r in RULES}
    name = max(RULES, key=lambda r: scores[r])
    return name, scores[name]


@dataclass
class Decisions:
    """A rule's decisions as the feature block saw them: one entry per decision (rows padded to ``n_loc``)."""

    features: np.ndarray  # (n, n_loc, F) float32
    context: np.ndarray  # (n, C) float32
    valid: np.ndarray  # (n, n_loc) bool: the mask handed out
    actions: np.ndarray  # (n,) int64: the rule's choice
    rewards: np.ndarray  # (n,) float64: the env's reward of the step
    elapsed: np.ndarray  # (n,) float64: simulated seconds of the step


def rule_decisions(scenario: Scenario, rule: str, n: int, options: EnvOptions, r_bonus: float) -> Decisions:
    """``n`` decisions of ``rule`` on ``scenario`` from the empty cell (restarting after a deadlock), observed with
    ``options`` (the per-action feature block on)."""
    env = ModularProductionEnv(scenario, r_bonus=r_bonus, **options.env_kwargs())
    ctrl = rule_controller(rule, scenario)
    obs, info = env.reset(seed=0)
    ctrl.reset(0)
    n_loc, F = obs["action_features"].shape
    feats = np.zeros((n, n_loc, F), dtype=np.float32)
    ctx = np.zeros((n, obs["context"].shape[0]), dtype=np.float32)
    valid = np.zeros((n, n_loc), dtype=bool)
    acts = np.zeros(n, dtype=np.int64)
    rew = np.zeros(n)
    el = np.zeros(n)
    for i in range(n):
        a = int(ctrl.act(obs, info))
        feats[i], ctx[i], valid[i], acts[i] = obs["action_features"], obs["context"], info["action_mask"] > 0, a
        valid[i, a] = True  # a rule's choice outside a narrowed mask is still carried out by the env
        obs, r, term, _, info = env.step(a)
        rew[i], el[i] = r, info["elapsed"]
        if term:
            obs, info = env.reset()
    return Decisions(feats, ctx, valid, acts, rew, el)
