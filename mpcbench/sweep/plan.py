"""What a sweep computes: its configuration, the controllers it compares, and the list of its jobs.

:func:`plan_jobs` turns scenarios, controllers and a :class:`SweepConfig` into :class:`~.jobs.Job` s in
the order they should start (solves first, since the %-of-optimum columns need them, then trainings,
longest first, then evaluations). Each job's config (canonical JSON) is part of its record's identity:
a record made with another config is redone, never reused.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from ..bench import HORIZON_S, WARMUP_S
from ..controllers import BUILTIN, CLASSICAL, LEARNED, make_controller
from ..scenario import Scenario, resolve_scenario
from .jobs import Job, train_eval_config

__all__ = [
    "DEFAULT_OUT",
    "QUICK_OUT",
    "SweepConfig",
    "agent_config_hash",
    "agent_defaults",
    "available",
    "default_controllers",
    "is_learned",
    "label_text",
    "learned_label",
    "plan_jobs",
    "trains_on",
]

DEFAULT_OUT = Path("results")
QUICK_OUT = Path("results") / "quick"
_PAPER_TABLE3 = (1000, 4)  # episodes, environments: when an agent's Config cannot be read


@dataclass(frozen=True)
class SweepConfig:
    """Everything that decides what a sweep computes (not where, nor how fast)."""

    seeds: int = 10  # evaluation seeds per controller, training seeds per learned agent
    episodes: int | None = None  # training episodes (updates) of every learned agent; None: each agent's default
    episodes_scale: float = 1.0  # ... times this (--quick trains shorter)
    envs: int | None = None  # parallel environments of every learned agent; None: each agent's default
    learned_on: str = "all"  # scenarios the learned agents train on: "all" or "paper" (paper-set-N only)
    curves: bool = True  # Fig. 5: the curve agent with each of curve_envs on curve_scenario
    curve_scenario: str = "paper-set-1"
    curve_agent: str = "ppo-paper"
    curve_envs: tuple[int, ...] = (2, 4, 6)
    curve_seeds: int = 10
    optimum: str = "solve"  # solve (cached by content hash) | cache (only a cached value) | none
    solve_time_limit: float | None = None  # CP-SAT seconds (per K); None: the solver's default (its cache key)
    solve_k_max: int | None = None  # release cycles per period the model may use; None: the solver's default
    warmup_s: int = WARMUP_S
    horizon_s: int = HORIZON_S
    quick: bool = False
    budget: int = 50_000  # environment steps for a user agent that learns (``learn(make_env, budget, seed)``)

    @classmethod
    def quick_config(cls, **overrides: Any) -> SweepConfig:
        """``--quick``: fewer seeds and episodes, the learned agents on the paper's sets only, same scenarios
        and controllers (about 2 min on 2 cores)."""
        base = cls(seeds=3, episodes_scale=0.1, curve_seeds=2, quick=True, learned_on="paper")
        return replace(base, **overrides)


def _cfg_json(d: dict[str, Any]) -> str:
    return json.dumps(d, sort_keys=True, separators=(",", ":"))


def is_learned(spec: str) -> bool:
    """A learned agent to train (``ppo``, ``ppo-paper``, an agent kind of :mod:`mpcbench.agents`)."""
    return spec not in BUILTIN and ":" not in spec


def _agent_config(kind: str) -> Any | None:
    """An agent's default ``Config``; None when the agents are not installed or ``kind`` is none of them."""
    try:
        from ..agents import config_class
    except ImportError:
        return None
    try:
        return config_class(kind)()
    except ValueError:
        return None


def agent_defaults(kind: str) -> tuple[int, int]:
    """(episodes, environments) of an agent's own Config; the paper's Table 3 when it cannot be read."""
    c = _agent_config(kind)
    return (int(c.episodes), int(c.n_envs)) if c is not None else _PAPER_TABLE3


def agent_config_hash(kind: str) -> str | None:
    """A hash of an agent's default ``Config``, part of its training records' key: records trained with
    other defaults (an older checkout) are then redone, not reused. None when the Config cannot be read.

    Fields named in the Config's ``HASH_NEUTRAL`` (options added later) are left out while they have the
    value given there, at which they change nothing, so that adding an option keeps the records."""
    c = _agent_config(kind)
    if c is None:
        return None
    d = asdict(c)
    for name, neutral in getattr(type(c), "HASH_NEUTRAL", {}).items():  # optional: only Configs that grew options
        if name in d and d[name] == neutral:
            del d[name]
    blob = json.dumps(d, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def learned_label(kind: str, envs: int, default_envs: int) -> str:
    """The store's label of a training run: the agent's kind, with ``-envsN`` when not its default count."""
    return kind if envs == default_envs else f"{kind}-envs{envs}"


def label_text(label: str) -> str:
    """A store label in words for the console: ``ppo-paper-envs6`` (a Fig. 5 run, in no table) is
    "ppo-paper with 6 environments (Fig. 5 curves)"; every other label is itself."""
    kind, sep, n = label.rpartition("-envs")
    if sep and kind and n.isdigit():
        return f"{kind} with {n} environments (Fig. 5 curves)"
    return label


def trains_on(cfg: SweepConfig, sc: Scenario) -> bool:
    """Whether the learned agents train on ``sc`` (by default only on the paper's sets: the time budget)."""
    return cfg.learned_on == "all" or sc.name.startswith("paper-set-") and sc.deterministic


def plan_jobs(scenarios: Iterable[str], controllers: Iterable[str], cfg: SweepConfig) -> list[Job]:
    """Every job of a sweep, in the order they should start: solves, then trainings (longest first), then rules."""
    controllers = list(dict.fromkeys(controllers))
    jobs: list[Job] = []
    seen: dict[str, tuple[str, str]] = {}  # scenario name -> (reference, content hash)
    for ref in dict.fromkeys(scenarios):
        sc = resolve_scenario(ref)
        h = sc.content_hash
        if sc.name in seen and seen[sc.name][1] != h:
            # records are stored per scenario name: two different cells of one name would overwrite each other
            raise ValueError(
                f"{ref}: name: expected a scenario name not used by another scenario of this sweep; "
                f"{seen[sc.name][0]} is also named {sc.name!r} with different content (rename one)"
            )
        if sc.name in seen:
            continue  # the same cell twice (a path and its bundled name): once is enough
        seen[sc.name] = (str(ref), h)
        base = {"warmup_s": cfg.warmup_s, "horizon_s": cfg.horizon_s}

        def job(kind: str, label: str, spec: str, seed: int | None, conf: dict[str, Any], cost: float) -> Job:
            return Job(kind, ref, sc.name, h, label, spec, seed, _cfg_json(conf), cost, cfg.optimum)  # noqa: B023

        if cfg.optimum != "none":
            conf = {"kind": "solve", "time_limit": cfg.solve_time_limit, "k_max": cfg.solve_k_max}
            jobs.append(job("solve", "optimum", "optimum", None, conf, 1e9))
        for spec in controllers:
            if is_learned(spec):
                if not trains_on(cfg, sc):
                    continue
                ep0, env0 = agent_defaults(spec)
                episodes = max(1, round((cfg.episodes or ep0) * cfg.episodes_scale))
                envs = cfg.envs or env0
                env_counts = [envs]
                if cfg.curves and spec == cfg.curve_agent and sc.name == cfg.curve_scenario:
                    env_counts += [n for n in cfg.curve_envs if n != envs]
                for n in env_counts:
                    n_seeds = cfg.seeds if n == envs else cfg.curve_seeds
                    for seed in range(n_seeds):
                        conf = {
                            "kind": "train",
                            "agent": spec,
                            "seed": seed,
                            "episodes": episodes,
                            "envs": n,
                            "agent_config": agent_config_hash(spec),
                            **base,
                            **train_eval_config(spec),
                        }
                        label = learned_label(spec, n, envs)
                        jobs.append(job("train", label, spec, seed, conf, episodes * n))
            else:
                for seed in range(cfg.seeds):
                    conf = {"kind": "evaluate", "controller": spec, "seed": seed, **base}
                    if ":" in spec:  # a user's agent: it may learn first (the budget is then part of the record's key)
                        conf["budget"] = cfg.budget
                    jobs.append(job("evaluate", spec, spec, seed, conf, 1.0))
    order = {"solve": 0, "train": 1, "evaluate": 2}
    return sorted(jobs, key=lambda j: (order[j.kind], -j.cost))  # stable: scenario order kept within a kind


def default_controllers() -> list[str]:
    """Our controllers and agents: every classical rule and every learned agent of the suite."""
    return [*CLASSICAL, *sorted(LEARNED, key=lambda k: k != "ppo-paper")]


def available(spec: str, sc: Scenario) -> str | None:
    """None when ``spec`` can run here, else why not."""
    if is_learned(spec):
        try:
            from ..agents import KINDS
        except ImportError as e:
            return f"learned agents (mpcbench.agents) are not installed ({e})"
        if spec not in KINDS:
            return f"unknown agent {spec!r}: expected one of {', '.join(KINDS)}"
        return None
    try:
        make_controller(spec, sc)
    except (ValueError, ImportError, FileNotFoundError) as e:
        return str(e)
    return None
