"""``mpcbench run`` and ``mpcbench report``: the whole comparison, resumable, in parallel.

A sweep is a list of independent *jobs*, one per (scenario, controller, seed):

* ``solve``: the optimum of a scenario (:func:`mpcbench.baselines.optimum.solve`, cached by
  content hash); one per scenario, queued first since the %-of-optimum columns
  need it;
* ``train``: train a learned agent (:func:`mpcbench.agents.train`), then score it
  greedily with :func:`mpcbench.bench.evaluate` and find the action cycle its
  policy repeats (paper Figs. 6 and 7); the record keeps the paths of the
  checkpoint and of the learning-curve CSVs (paper Fig. 5);
* ``evaluate``: score a controller (classical rules, a checkpoint, a user's
  ``pkg.mod:callable``) for one evaluation seed.

Each job is a plain function call, :func:`execute`, that writes one record to the
store (:mod:`mpcbench.store`) and returns it; the parent runs jobs through an
executor (:mod:`mpcbench.executors`): a process pool (``--jobs``, 'forkserver'
start, one torch thread per worker), inline with ``--jobs 1``, or Ray tasks
(``--executor ray [--address ADDR]``), skipping every job whose record is already
complete and made for the same scenario and config. A killed sweep therefore
resumes where it stopped, on either executor. At the end, :mod:`mpcbench.report`
writes the tables and figures.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import importlib
import importlib.metadata
import inspect
import json
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import threading
import time
import traceback
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from .bench import HORIZON_S, WARMUP_S
from .executors import Executor, LocalPoolExecutor
from .scenario import Scenario, resolve_scenario
from .store import (
    RecordKey,
    RecordStatus,
    check_record,
    clean_temporary,
    config_hash,
    make_record,
    run_dir,
    write_json_atomic,
    write_record,
)

__all__ = [
    "DEFAULT_OUT",
    "Job",
    "SweepConfig",
    "Unavailable",
    "execute",
    "plan_jobs",
    "run_sweep",
    "versions",
]

DEFAULT_OUT = Path("results")
QUICK_OUT = Path("results") / "quick"
MANIFEST = "manifest.json"


class Unavailable(RuntimeError):
    """A part of the suite that a job needs is not installed (the job is skipped, not recorded)."""


# ----------------------------------------------------------------------------------
# Configuration and jobs
# ----------------------------------------------------------------------------------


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


@dataclass(frozen=True)
class Job:
    """One unit of work: makes exactly one record of the store."""

    kind: str  # "solve" | "train" | "evaluate"
    scenario: str  # as given by the user: a bundled name or a path
    scenario_name: str  # the scenario's own name (the store's folder)
    scenario_hash: str
    label: str  # the controller's name in the store and the tables
    spec: str  # what to run: a controller spec, an agent kind, or "optimum"
    seed: int | None
    config_json: str  # canonical JSON of the config: part of the record's identity
    cost: float = 1.0  # rough seconds, to start long jobs first
    mode: str = "solve"  # solve jobs: "solve" or "cache" (how, not what: not part of the identity)

    @property
    def key(self) -> RecordKey:
        return RecordKey(self.scenario_name, self.label, self.seed)

    @property
    def config(self) -> dict[str, Any]:
        return json.loads(self.config_json)

    @property
    def config_hash(self) -> str:
        return config_hash(self.config)

    @property
    def cell(self) -> tuple[str, str]:
        return (self.scenario_name, self.label)


def _cfg_json(d: dict[str, Any]) -> str:
    return json.dumps(d, sort_keys=True, separators=(",", ":"))


def is_learned(spec: str) -> bool:
    """A learned agent to train (``ppo``, ``ppo-paper``, an agent kind of :mod:`mpcbench.agents`)."""
    from .controllers import BUILTIN

    return spec not in BUILTIN and ":" not in spec


def agent_defaults(kind: str) -> tuple[int, int]:
    """(episodes, environments) of an agent's own Config; the paper's Table 3 when it cannot be read."""
    try:
        agents = importlib.import_module("mpcbench.agents")

        c = agents.config_class(kind)()
        return int(c.episodes), int(getattr(c, "n_envs", getattr(c, "envs", 4)))
    except (ImportError, AttributeError, ValueError, TypeError):
        return 1000, 4


def agent_config_hash(kind: str) -> str | None:
    """A hash of an agent's default ``Config``, part of its training records' key: records trained with
    other defaults (an older checkout) are then redone, not reused. None when the Config cannot be read.

    Fields named in the Config's ``HASH_NEUTRAL`` (options added later) are left out while they have the
    value given there, at which they change nothing, so that adding an option keeps the records."""
    try:
        c = importlib.import_module("mpcbench.agents").config_class(kind)()
    except (ImportError, AttributeError, ValueError, TypeError):
        return None
    d = asdict(c)
    for name, neutral in getattr(type(c), "HASH_NEUTRAL", {}).items():
        if name in d and d[name] == neutral:
            del d[name]
    blob = json.dumps(d, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def learned_label(kind: str, envs: int, default_envs: int) -> str:
    return kind if envs == default_envs else f"{kind}-envs{envs}"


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


# ----------------------------------------------------------------------------------
# Versions
# ----------------------------------------------------------------------------------


def versions() -> dict[str, Any]:
    """Versions of the suite, Python and the libraries that change results; the git commit when known."""
    from . import __version__

    out: dict[str, Any] = {"mpcbench": __version__, "python": platform.python_version()}
    for dist in ("numpy", "scipy", "gymnasium", "torch", "ortools", "pandas", "matplotlib", "sb3-contrib"):
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            out[dist] = importlib.metadata.version(dist)
    try:
        root = Path(__file__).resolve().parent.parent
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
        if commit:
            dirty = subprocess.run(
                ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                timeout=5,
            ).stdout.strip()
            out["git"] = commit + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return out


# ----------------------------------------------------------------------------------
# Running one job (in a worker or inline)
# ----------------------------------------------------------------------------------


def scenario_info(sc: Scenario) -> dict[str, Any]:
    """What the report prints about a scenario (so that tables are made from the store alone)."""
    products = []
    for p in sc.products:
        ops = " → ".join(f"{'|'.join(sc.machines[k].name for k in op.machines)} {op.time} s" for op in p.ops)
        products.append(f"{p.name}: {ops}" if len(sc.products) > 1 else ops)
    return {
        "name": sc.name,
        "description": sc.description,
        "content_hash": sc.content_hash,
        "locations": list(sc.locations),
        "machines": [m.name for m in sc.machines],
        "n_machines": sc.n_machines,
        "n_agv": sc.n_agv,
        "n_wpc": sc.n_wpc,
        "n_buf": [m.n_buf for m in sc.machines],
        "n_dl": [m.n_dl for m in sc.machines],
        "products": products,
        "release_sequence": [sc.products[i].name for i in sc.release_sequence],
        "deterministic": sc.deterministic,
    }


def _optimum_dict(res: Any) -> dict[str, Any]:
    d: dict[str, Any] = {}
    if hasattr(res, "to_dict"):
        d.update(res.to_dict())
    for name in ("pph", "proven", "upper_bound_pph", "cycle", "ramp_up", "period_s", "products_per_cycle", "status"):
        if name not in d and hasattr(res, name):
            d[name] = getattr(res, name)
    return json.loads(json.dumps(d, default=str))


def _run_solve(job: Job, sc: Scenario, out: Path, cfg: dict[str, Any]) -> dict[str, Any]:
    try:
        optimum = importlib.import_module("mpcbench.baselines.optimum")
    except ImportError as e:
        raise Unavailable(
            f"the optimum solver (mpcbench.baselines.optimum) is not installed ({e}); no optimum column"
        ) from None
    if not hasattr(optimum, "solve"):
        raise Unavailable("mpcbench.baselines.optimum has no solve(); no optimum column")
    if job.mode == "cache":
        cached = getattr(optimum, "cached_optimum", None)
        res = cached(sc) if cached is not None else None
        if res is None:
            raise Unavailable(f"{sc.name}: no cached optimum for content hash {sc.content_hash} (--optimum cache)")
    else:
        kw: dict[str, Any] = {"cache": True}
        for name, key in (("time_limit", "time_limit"), ("k_max", "k_max")):
            if cfg.get(key) is not None:
                kw[name] = cfg[key]
        res = optimum.solve(sc, **kw)
    result = _optimum_dict(res)
    if not sc.deterministic:
        result.update(_stochastic_optimum(sc, result, optimum, job.mode, kw if job.mode != "cache" else {}))
    cycle, ramp = result.get("cycle"), result.get("ramp_up") or []
    if cycle:
        from .cycles import rotate_to_sink, trace_cycle

        try:
            ramp_d, cycle_d = rotate_to_sink([str(a) for a in ramp], [str(a) for a in cycle])
            result["display_cycle"] = cycle_d  # the same cycle, read from a drop at the sink (as in the paper)
            result["trace"] = trace_cycle(sc, ramp_d, cycle_d)
        except Exception as e:  # the figure is lost, not the optimum
            result["trace_error"] = f"{type(e).__name__}: {e}"
    return result


def _stochastic_optimum(
    sc: Scenario, result: dict[str, Any], optimum: Any, mode: str, kw: dict[str, Any]
) -> dict[str, Any]:
    """The optimum row of a stochastic scenario: the optimum of its deterministic twin (same cell,
    no ``[dynamics]``) and the availability-adjusted bounds, which ``solve`` already reports as the bounds of
    a stochastic scenario (:func:`mpcbench.bounds.availability_bounds`). Both are labelled as what they are:
    the first is no bound on the stochastic cell, the second is one."""
    bounds = {k: _finite(float(v)) for k, v in (result.get("bounds") or {}).items()}
    best = result.get("upper_bound_pph")
    out: dict[str, Any] = {
        "availability_bounds": {**bounds, "best": best},
        "availability_bound_pph": best,
    }
    twin = replace(sc, name=f"{sc.name} (deterministic)", dynamics=None)
    cached = getattr(optimum, "cached_optimum", None)
    det = (cached(twin) if cached is not None else None) if mode == "cache" else optimum.solve(twin, **kw)
    if det is not None:
        d = _optimum_dict(det)
        out["deterministic"] = {
            k: d.get(k) for k in ("pph", "proven", "status", "upper_bound_pph", "content_hash", "period_s")
        }
    return out


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _run_evaluate(job: Job, sc: Scenario, out: Path, cfg: dict[str, Any]) -> dict[str, Any]:
    from .bench import evaluate
    from .check import train_agent
    from .controllers import make_controller

    ctrl = make_controller(job.spec, sc)
    train_s = train_agent(ctrl, sc, cfg.get("budget", 0), seed=job.seed or 0)  # a no-op for agents that do not learn
    res = evaluate(ctrl, sc, seeds=[job.seed], name=job.label, warmup_s=cfg["warmup_s"], horizon_s=cfg["horizon_s"])
    summary = _eval_summary(res)
    if train_s is not None:
        summary["train_wall_s"] = round(train_s, 3)
    return summary


def _eval_summary(res: Any) -> dict[str, Any]:
    run = res.runs[0]
    return {
        "pph": float(run.pph),
        "products": run.products,
        "total_products": run.total_products,
        "sim_time": run.sim_time,
        "actions": run.actions,
        "invalid_actions": run.invalid_actions,
        "deadlock": bool(run.deadlock),
        "deadlock_time": run.deadlock_time,
        "stopped_invalid": bool(run.stopped_invalid),
        "eval_wall_s": round(res.wall_s, 4),
    }


def _first_attr(obj: Any, names: Iterable[str]) -> Any:
    d = obj if isinstance(obj, dict) else {}
    for n in names:
        if n in d:
            return d[n]
        if hasattr(obj, n):
            return getattr(obj, n)
    return None


def _natural(p: Path) -> tuple:
    """Sort ``curve_env10.csv`` after ``curve_env9.csv``."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name))


def _rel(path: Any, out: Path) -> str:
    p = Path(path).resolve()
    try:
        return p.relative_to(out.resolve()).as_posix()
    except ValueError:
        return str(p)


def _run_train(job: Job, sc: Scenario, out: Path, cfg: dict[str, Any]) -> dict[str, Any]:
    try:
        from .agents import load_agent, train
    except ImportError as e:
        raise Unavailable(f"learned agents (mpcbench.agents: train, load_agent) are not installed ({e})") from None
    _one_torch_thread()
    from .bench import evaluate

    rdir = run_dir(out, job.key)
    shutil.rmtree(rdir, ignore_errors=True)  # what a killed earlier try left behind
    rdir.mkdir(parents=True)
    t0 = time.perf_counter()
    res = train(job.spec, sc, job.seed, **_train_kwargs(train, job.spec, cfg, rdir))
    train_wall = time.perf_counter() - t0
    ckpt = _first_attr(res, ("checkpoint", "checkpoint_path", "path", "model_path"))
    if ckpt is None:
        found = sorted(p for p in rdir.rglob("*") if p.suffix in (".pt", ".pth", ".zip", ".ckpt"))
        if not found:
            raise RuntimeError(f"train({job.spec!r}) returned no checkpoint path and none is under {rdir}")
        ckpt = found[0]
    curves = _first_attr(res, ("curves", "curve_csvs", "curve_paths", "learning_curves", "csvs"))
    if isinstance(curves, dict):
        curves = list(curves.values())
    if not curves or not all(isinstance(c, (str, os.PathLike)) for c in curves):
        csvs = sorted(rdir.rglob("*.csv"), key=_natural)
        curves = [c for c in csvs if "curve" in c.name] or csvs
    agent = load_agent(str(ckpt), sc, kind=job.spec)
    ev = evaluate(agent, sc, seeds=[job.seed], name=job.label, warmup_s=cfg["warmup_s"], horizon_s=cfg["horizon_s"])
    result = _eval_summary(ev)
    from .cycles import policy_cycle

    try:
        result["strategy"] = policy_cycle(agent, sc, seed=job.seed)
    except Exception as e:  # the figure is lost, not the score
        result["strategy"] = {"found": False, "error": f"{type(e).__name__}: {e}"}
    greedy = _first_attr(res, ("greedy_pph", "pph"))
    if hasattr(res, "to_dict"):
        result["train"] = {k: v for k, v in res.to_dict().items() if k != "evals"}
    result.update(
        {
            "checkpoint": _rel(ckpt, out),
            "curves": [_rel(c, out) for c in curves],
            "train_wall_s": round(float(_first_attr(res, ("wall_s",)) or train_wall), 3),
            "train_actions": _first_attr(res, ("actions", "steps", "total_steps")),
            "train_greedy_pph": None if greedy is None else float(greedy),
            "episodes": cfg["episodes"],
            "envs": cfg["envs"],
        }
    )
    return json.loads(json.dumps(result, default=str))


def _train_kwargs(train: Callable[..., Any], kind: str, cfg: dict[str, Any], rdir: Path) -> dict[str, Any]:
    """Keyword arguments for ``agents.train``: episodes and environments under the names its Config uses."""
    kw: dict[str, Any] = {"episodes": cfg["episodes"], "envs": cfg["envs"], "out": rdir}
    try:
        agents = importlib.import_module("mpcbench.agents")

        fields = set(getattr(agents.config_class(kind), "__dataclass_fields__", {}))
    except (ImportError, AttributeError, ValueError):
        fields = set()
    if "n_envs" in fields and "envs" not in fields:
        kw["n_envs"] = kw.pop("envs")
    with contextlib.suppress(TypeError, ValueError):
        if "progress" in inspect.signature(train).parameters:
            kw["progress"] = False  # the sweep has its own progress bar
    return kw


RUNNERS: dict[str, Callable[[Job, Scenario, Path, dict[str, Any]], dict[str, Any]]] = {
    "solve": _run_solve,
    "evaluate": _run_evaluate,
    "train": _run_train,
}


def _one_torch_thread() -> None:
    if "torch" in sys.modules or os.environ.get("MPCBENCH_TORCH_THREADS"):
        with contextlib.suppress(ImportError):
            import torch

            torch.set_num_threads(int(os.environ.get("MPCBENCH_TORCH_THREADS", "1")))


def execute(job: Job, out: str, vers: dict[str, Any]) -> tuple[str, Any]:
    """Run one job and store its record: ``("ok", record)``, ``("unavailable", message)`` or ``("error", text)``.

    The scenario is loaded again here and must still have the content hash the
    job was planned with (a file edited during a sweep is not silently mixed in).
    """
    outp = Path(out)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        sc = resolve_scenario(job.scenario)
        if sc.content_hash != job.scenario_hash:
            return "error", f"{job.scenario}: the scenario file changed during the sweep; run again"
        cfg = job.config
        result = RUNNERS[job.kind](job, sc, outp, cfg)
    except Unavailable as e:
        return "unavailable", str(e)
    except Exception:
        return "error", traceback.format_exc(limit=8)
    wall = time.perf_counter() - t0
    rec = make_record(
        job.kind,
        job.key,
        job.scenario_hash,
        cfg,
        vers,
        wall,
        result,
        scenario_ref=job.scenario,
        scenario_info=scenario_info(sc),
        cpu_s=round(time.process_time() - c0, 3),
    )
    write_record(outp, rec)
    return "ok", rec


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, killed but not yet reaped, counts as dead)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[-1].split()[0] != b"Z"
    except OSError:
        return True


def _worker_init(main_pid: int) -> None:
    """A pool worker: one thread for torch and BLAS; exit at once when the sweep's main process is gone.

    A SIGKILL of the main process leaves its pool workers (and the forkserver) behind, blocked on a
    queue that nobody feeds; they would also finish and store the job they were running. The watch
    thread ends them within half a second instead.
    """
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    os.environ.setdefault("MPCBENCH_TORCH_THREADS", "1")

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if not _alive(main_pid):
                os._exit(1)

    threading.Thread(target=watch, name="mpcbench-parent-watch", daemon=True).start()


# ----------------------------------------------------------------------------------
# The sweep
# ----------------------------------------------------------------------------------


@dataclass
class SweepOutcome:
    """What a sweep did: records skipped (already there), made, unavailable, failed."""

    planned: int = 0
    skipped: int = 0
    done: int = 0
    unavailable: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    wall_s: float = 0.0


def _reference(result: dict[str, Any]) -> tuple[float, str] | None:
    """What a cell's PPH is compared with: the optimum, or on a stochastic scenario its availability bound."""
    if result.get("availability_bound_pph") is not None:
        return float(result["availability_bound_pph"]), "bound"
    return (float(result["pph"]), "optimum") if result.get("pph") else None


def _cell_line(cell: tuple[str, str], recs: list[dict[str, Any]], ref: tuple[float, str] | None, total: int) -> str:
    from .bench import confidence_interval

    sname, label = cell
    if recs and recs[0]["kind"] == "solve":
        r = recs[0]["result"]
        if r.get("availability_bound_pph") is not None:
            det = r.get("deterministic") or {}
            return (
                f"{sname} · stochastic: deterministic optimum {det.get('pph')} PPH, availability-adjusted "
                f"bound {r['availability_bound_pph']:.4g} PPH, {recs[0]['wall_s']:.1f} s"
            )
        tag = "optimal" if r.get("proven") else f"best known (bound {r.get('upper_bound_pph')})"
        return f"{sname} · optimum: {r.get('pph')} PPH, {tag}, {recs[0]['wall_s']:.1f} s"
    vals = [float(r["result"]["pph"]) for r in recs]
    if not vals:
        return f"{sname} · {label}: no record"
    mean = sum(vals) / len(vals)
    lo, hi = confidence_interval(vals)
    s = f"{sname} · {label}: {mean:.1f} PPH [{lo:.1f}, {hi:.1f}]"
    if ref is not None and ref[1] == "bound":
        s += f", {100 * mean / ref[0]:.1f}% of the bound {ref[0]:.4g}"
    elif ref is not None:
        optimum = ref[0]
        within = sum(v >= 0.99 * optimum for v in vals)
        s += f", {100 * mean / optimum:.1f}% of {optimum:g} ({within}/{len(vals)} within 1%)"
    dl = sum(bool(r["result"].get("deadlock")) for r in recs)
    if dl:
        s += f", DEADLOCK in {dl}/{len(vals)}"
    s += f", {len(vals)}/{total} seeds, {sum(r['wall_s'] for r in recs):.1f} s"
    return s


def _lock(out: Path) -> Any:
    out.mkdir(parents=True, exist_ok=True)
    f = open(out / ".lock", "w")  # noqa: SIM115 (held for the whole sweep)
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise RuntimeError(f"another mpcbench run is writing to {out}") from None
    return f


def run_sweep(
    jobs: list[Job],
    out: str | os.PathLike[str],
    n_jobs: int = 1,
    *,
    progress: bool = True,
    echo: Callable[[str], None] | None = None,
    manifest: dict[str, Any] | None = None,
    executor: Executor | None = None,
) -> SweepOutcome:
    """Run every job whose record is not already in the store; returns what happened.

    ``executor`` runs the jobs (:mod:`mpcbench.executors`); by default the local one:
    ``n_jobs == 1`` runs inline (no subprocess), more uses a process pool. One
    progress bar counts every job of the sweep; a line is printed whenever all
    seeds of a (scenario, controller) cell are done.
    """
    from tqdm import tqdm

    outp = Path(out)
    t_start = time.perf_counter()
    lock = _lock(outp)
    try:
        clean_temporary(outp)
        vers = versions()
        if manifest is not None:
            write_json_atomic(outp / MANIFEST, {**manifest, "versions": vers, "status": "running"})
        outcome = SweepOutcome(planned=len(jobs))
        cells: dict[tuple[str, str], list[Job]] = defaultdict(list)
        for j in jobs:
            cells[j.cell].append(j)
        have: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
        optimum: dict[str, tuple[float, str] | None] = {}
        todo: list[Job] = []
        for j in jobs:
            status, rec = check_record(outp, j.key, j.scenario_hash, j.config_hash)
            if status is RecordStatus.OK:
                have[j.cell].append(rec)
                outcome.skipped += 1
                if j.kind == "solve":
                    optimum[j.scenario_name] = _reference(rec["result"])
            else:
                todo.append(j)
        pending = defaultdict(int)
        for j in todo:
            pending[j.cell] += 1
        bar = tqdm(
            total=len(jobs),
            initial=outcome.skipped,
            desc="mpcbench run",
            unit="job",
            file=sys.stderr,
            disable=not progress or not sys.stderr.isatty(),
            dynamic_ncols=True,
        )
        say = echo or (lambda s: tqdm.write(s, file=sys.stdout))
        if outcome.skipped:
            say(f"resuming: {outcome.skipped} of {len(jobs)} records already in {outp}, skipped")
        warned: set[str] = set()
        count = [outcome.skipped]

        def finished(job: Job, status: str, payload: Any) -> None:
            bar.update(1)
            count[0] += 1
            pending[job.cell] -= 1
            if status == "ok":
                outcome.done += 1
                have[job.cell].append(payload)
                if job.kind == "solve":
                    optimum[job.scenario_name] = _reference(payload["result"])
            elif status == "unavailable":
                outcome.unavailable.append(f"{job.key}: {payload}")
                if payload not in warned:
                    warned.add(payload)
                    say(f"skipped: {payload}")
            else:
                outcome.failed.append(f"{job.key}: {payload}")
                say(f"FAILED {job.scenario_name} · {job.label} · seed {job.seed}:\n{payload}")
            if pending[job.cell] == 0 and have[job.cell]:
                recs = sorted(have[job.cell], key=lambda r: -1 if r["seed"] is None else r["seed"])
                line = _cell_line(job.cell, recs, optimum.get(job.scenario_name), len(cells[job.cell]))
                say(f"[{count[0]}/{len(jobs)}] {line}")

        try:
            (executor or LocalPoolExecutor(n_jobs)).run(todo, outp, vers, finished)
        finally:
            bar.close()
        outcome.wall_s = time.perf_counter() - t_start
        if manifest is not None:
            status = "complete" if not outcome.failed and not outcome.unavailable else "incomplete"
            write_json_atomic(
                outp / MANIFEST,
                {**manifest, "versions": vers, "status": status, "outcome": asdict(outcome)},
            )
        return outcome
    finally:
        lock.close()


# ----------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------


def default_controllers() -> list[str]:
    """Our controllers and agents: every classical rule and every learned agent of the suite."""
    from .controllers import CLASSICAL, LEARNED

    return [*CLASSICAL, *sorted(LEARNED, key=lambda k: k != "ppo-paper")]


def available(spec: str, sc: Scenario) -> str | None:
    """None when ``spec`` can run here, else why not."""
    if is_learned(spec):
        try:
            agents = importlib.import_module("mpcbench.agents")
        except ImportError as e:
            return f"learned agents (mpcbench.agents) are not installed ({e})"
        kinds = getattr(agents, "KINDS", None) or getattr(agents, "AGENTS", None)
        if kinds and spec not in kinds:
            return f"unknown agent {spec!r}: expected one of {', '.join(map(str, kinds))}"
        if not hasattr(agents, "train"):
            return "mpcbench.agents has no train()"
        return None
    from .controllers import make_controller

    try:
        make_controller(spec, sc)
    except (ValueError, ImportError, FileNotFoundError) as e:
        return str(e)
    return None
