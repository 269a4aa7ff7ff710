"""What a sweep computes: its configuration, the controllers it compares, and the list of its jobs.

:func:`plan_jobs` turns scenarios, controllers and a :class:`SweepConfig` into :class:`~.jobs.Job` s in
the order they should start (solves first, since the %-of-optimum columns need them, then trainings,
longest first, then evaluations). :func:`sweep_scenarios` is what ``run --all`` sweeps: the bundled cells of
both tiers (docs/sweep.md, "Tiers"), or of one. On the scale tier (the generated family cells) the learned
agents train on fewer seeds (:attr:`SweepConfig.scale_train_seeds`), only those of
:attr:`SweepConfig.scale_agents`, and with the configuration that suits the cell's size
(:func:`train_overrides`: ppo's ``LARGE_CELL`` preset from :data:`LARGE_CELL_STATIONS` stations); the family
policies of a manifest (:mod:`.family_policies`) are evaluated zero-shot on the bundled cells of their
family. Each job's config (canonical JSON) is part of its record's identity:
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
from ..controllers import BUILTIN, CLASSICAL, LEARNED, make_controller, unknown_controller
from ..records import MODEL_VERSION
from ..scenario import Scenario, bundled_cells, bundled_tier, resolve_scenario
from .family_policies import FAMILY_POLICY_LABEL, FamilyPolicy
from .jobs import Job, train_eval_config

__all__ = [
    "DEFAULT_OUT",
    "LARGE_CELL_STATIONS",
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
    "sweep_scenarios",
    "train_overrides",
    "trains_on",
]

DEFAULT_OUT = Path("results")
QUICK_OUT = Path("results") / "quick"
_PAPER_TABLE3 = (1000, 4)  # episodes, environments: when an agent's Config cannot be read
LARGE_CELL_STATIONS = 12  # ppo trains with its LARGE_CELL preset on cells of this many stations or more


@dataclass(frozen=True)
class SweepConfig:
    """Everything that decides what a sweep computes (not where, nor how fast)."""

    seeds: int = 10  # evaluation seeds per controller, and training seeds per learned agent unless train_seeds
    train_seeds: int | None = None  # training seeds per learned agent on a small cell (at most ``seeds``); None: seeds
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
    # the scale tier (the bundled family cells; docs/sweep.md, "Tiers")
    scale_train_seeds: int = 3  # training seeds per learned agent on a scale cell (at most ``seeds``)
    paper_agent_on: str = (
        "paper"  # small cells the paper's agent (ppo-paper) trains on: "paper" (its five sets) or "all"
    )
    scale_agents: tuple[str, ...] = ("ppo",)  # the learned agents that train on the scale tier
    scale_max_stations: int | None = None  # ``run --all`` sweeps only the scale cells of at most this many stations
    scale_optimum: str | None = None  # how a scale cell's optimum row is made; None: as ``optimum``

    @classmethod
    def quick_config(cls, **overrides: Any) -> SweepConfig:
        """``--quick``: fewer seeds and episodes (3 evaluation seeds, 2 training seeds, 1 for each extra Fig. 5
        panel), the learned agents on the paper's sets only, the same small cells and controllers, and of the
        scale tier the 6-station cells with their optimum row from the cache only (about 3 min on 2 cores)."""
        base = cls(
            seeds=3,
            train_seeds=2,
            episodes_scale=0.1,
            curve_seeds=1,
            quick=True,
            learned_on="paper",
            scale_max_stations=6,
            scale_optimum="cache",
        )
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
    other defaults (an older checkout, or a field added since) are then redone, not reused. Every field counts.
    None when the Config cannot be read."""
    c = _agent_config(kind)
    if c is None:
        return None
    d = asdict(c)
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


def trains_on(cfg: SweepConfig, sc: Scenario, spec: str | None = None) -> bool:
    """Whether the learned agents (``spec``, when given) train on ``sc``: with ``learned_on="paper"`` only on
    the paper's deterministic sets (the time budget); ppo-paper, with ``paper_agent_on="paper"``, on no other
    bundled small cell; on a scale cell only the agents of ``scale_agents``."""
    paper_set = sc.name.startswith("paper-set-") and sc.deterministic
    if cfg.learned_on != "all" and not paper_set:
        return False
    if spec == "ppo-paper" and cfg.paper_agent_on != "all" and bundled_tier(sc.name) == "small" and not paper_set:
        return False
    return spec is None or bundled_tier(sc.name) != "scale" or spec in cfg.scale_agents


def train_overrides(spec: str, sc: Scenario) -> dict[str, Any]:
    """The Config fields agent ``spec`` trains with on ``sc`` beyond its defaults (part of the record's config,
    so of its key; the label stays the agent's kind): ppo's ``LARGE_CELL`` preset on cells of
    :data:`LARGE_CELL_STATIONS` stations or more (experiments/README.md, "What makes PPO work at 20 stations
    and 6 AGVs?"), nothing elsewhere."""
    if spec != "ppo" or sc.n_machines < LARGE_CELL_STATIONS:
        return {}
    try:
        from ..agents.ppo import LARGE_CELL
    except ImportError:  # the agents are not installed: the job is skipped as unavailable anyway
        return {}
    return dict(LARGE_CELL)


def sweep_scenarios(tier: str | None, cfg: SweepConfig) -> list[str]:
    """The bundled cells ``run --all`` sweeps: both tiers (``tier`` None) or one, the small cells first; of the
    scale tier only the cells of at most ``cfg.scale_max_stations`` stations when that is set (``--quick``)."""
    names = []
    for cell in bundled_cells(tier):
        limit = cfg.scale_max_stations if cell.tier == "scale" else None
        if limit is not None and resolve_scenario(cell.path).n_machines > limit:
            continue
        names.append(cell.name)
    return names


def plan_jobs(
    scenarios: Iterable[str],
    controllers: Iterable[str],
    cfg: SweepConfig,
    policies: Iterable[FamilyPolicy] = (),
) -> list[Job]:
    """Every job of a sweep, in the order they should start: solves, then trainings (longest first), then rules.

    ``policies`` (:func:`.family_policies.load_family_policies`) are evaluated, zero-shot, on every bundled
    scale cell of their family among ``scenarios``, as the controller :data:`.family_policies.FAMILY_POLICY_LABEL`."""
    controllers = list(dict.fromkeys(controllers))
    policies = list(policies)
    family_of = {c.name: c for c in bundled_cells("scale")}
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
        scale = bundled_tier(sc.name) == "scale"

        def job(kind: str, label: str, spec: str, seed: int | None, conf: dict[str, Any], cost: float) -> Job:
            return Job(kind, ref, sc.name, h, label, spec, seed, _cfg_json(conf), cost, cfg.optimum)  # noqa: B023

        optimum = (cfg.scale_optimum or cfg.optimum) if scale else cfg.optimum
        if optimum != "none":
            conf = {"kind": "solve", "time_limit": cfg.solve_time_limit, "k_max": cfg.solve_k_max}
            conf["model_version"] = MODEL_VERSION  # a new solver redoes the old solve records
            jobs.append(replace(job("solve", "optimum", "optimum", None, conf, 1e9), mode=optimum))
        for spec in controllers:
            if is_learned(spec):
                if not trains_on(cfg, sc, spec):
                    continue
                ep0, env0 = agent_defaults(spec)
                episodes = max(1, round((cfg.episodes or ep0) * cfg.episodes_scale))
                envs = cfg.envs or env0
                env_counts = [envs]
                if cfg.curves and spec == cfg.curve_agent and sc.name == cfg.curve_scenario:
                    env_counts += [n for n in cfg.curve_envs if n != envs]
                overrides = train_overrides(spec, sc)
                for n in env_counts:
                    n_seeds = min(cfg.train_seeds or cfg.seeds, cfg.seeds) if n == envs else cfg.curve_seeds
                    if scale:
                        n_seeds = min(n_seeds, cfg.scale_train_seeds)
                    for seed in range(n_seeds):
                        conf = {
                            "kind": "train",
                            "agent": spec,
                            "seed": seed,
                            "episodes": episodes,
                            "envs": n,
                            "agent_config": agent_config_hash(spec),
                            **base,
                            **train_eval_config(spec, cfg.seeds if cfg.quick else None),
                        }
                        if overrides:  # only then: the records of agents trained with their defaults keep their keys
                            conf["overrides"] = overrides
                        label = learned_label(spec, n, envs)
                        jobs.append(job("train", label, spec, seed, conf, episodes * n))
            else:
                for seed in range(cfg.seeds):
                    conf = {"kind": "evaluate", "controller": spec, "seed": seed, **base}
                    if ":" in spec:  # a user's agent: it may learn first (the budget is then part of the record's key)
                        conf["budget"] = cfg.budget
                    jobs.append(job("evaluate", spec, spec, seed, conf, 1.0))
        cell = family_of.get(sc.name) if scale else None
        for pol in policies if cell is not None else ():
            if pol.family != cell.family:
                continue
            for seed in range(cfg.seeds):
                conf = {"kind": "evaluate", "controller": pol.controller, "seed": seed, **pol.key_fields(), **base}
                conf["test_seed"] = cell.seed
                jobs.append(job("evaluate", FAMILY_POLICY_LABEL, pol.controller, seed, conf, 1.0))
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
            return unknown_controller(spec, trainable=KINDS)
        return None
    try:
        make_controller(spec, sc)
    except (ValueError, ImportError, FileNotFoundError) as e:
        return str(e)
    return None
