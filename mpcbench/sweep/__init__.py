"""``mpcbench run``: the whole comparison, resumable, in parallel (docs/sweep.md).

A sweep is a list of independent *jobs*, one per (scenario, controller, seed) (:mod:`.plan`): the
optimum of each scenario, the trainings of the learned agents and the evaluations of every controller.
Each job makes one typed record (:mod:`mpcbench.records`, :mod:`.jobs`) and writes it to the store
(:mod:`mpcbench.store`); the sweep (:mod:`.loop`) runs the jobs whose records are missing, stale or
corrupt on an executor (:mod:`mpcbench.executors`: a local process pool, inline, or Ray tasks, all
calling :func:`mpcbench.worker.execute`), so a killed sweep resumes where it stopped. At the end,
:mod:`mpcbench.report` writes the tables and figures.

* :mod:`.plan`: :class:`SweepConfig`, :func:`plan_jobs`, the learned agents' labels and config hashes;
* :mod:`.jobs`: :class:`Job` and its runners (solve, evaluate, train);
* :mod:`.loop`: :func:`run_sweep`, the store lock, :class:`SweepOutcome`;
* :mod:`.summary`: the console line of each finished cell; :mod:`.versions`: :func:`versions`.
"""

from __future__ import annotations

from ..worker import Unavailable, execute
from .jobs import RUNNERS, Job, TrainBatch, batched, scenario_info
from .loop import MANIFEST, SweepOutcome, run_sweep
from .plan import (
    DEFAULT_OUT,
    QUICK_OUT,
    SweepConfig,
    agent_config_hash,
    agent_defaults,
    available,
    default_controllers,
    is_learned,
    learned_label,
    plan_jobs,
    trains_on,
)
from .versions import versions

__all__ = [
    "DEFAULT_OUT",
    "MANIFEST",
    "QUICK_OUT",
    "RUNNERS",
    "Job",
    "SweepConfig",
    "SweepOutcome",
    "TrainBatch",
    "Unavailable",
    "agent_config_hash",
    "agent_defaults",
    "available",
    "batched",
    "default_controllers",
    "execute",
    "is_learned",
    "learned_label",
    "plan_jobs",
    "run_sweep",
    "scenario_info",
    "trains_on",
    "versions",
]
