"""One job of a sweep and how it runs: a solve, an evaluation or a training, each giving one typed record.

* ``solve``: the optimum of a scenario (:func:`mpcbench.baselines.optimum.solve`, or only a cached
  value with ``--optimum cache``) as an :class:`~mpcbench.records.OptimumResult` with the sweep's part: the
  reference's cycle read from the sink and traced for the figures; on a stochastic cell the deterministic
  twin's optimum;
* ``train``: train a learned agent (:func:`mpcbench.agents.train`), score it greedily
  (:func:`mpcbench.bench.evaluate`; ppo-paper also sampling, :data:`SAMPLE_SEEDS`) and find the action
  cycle its policy repeats, as a :class:`~mpcbench.records.RunRecord` with the paths of its checkpoint and
  of its learning curves (kept, gzipped, under ``curves/`` beside the records);
* ``evaluate``: score a controller for one evaluation seed (a user's agent that learns learns first).

:meth:`Job.run` (what a worker calls, :func:`mpcbench.worker.execute`) makes the record and writes it
to the store. The optimum solver and the agents are optional parts of the suite: when one cannot be
imported the job raises :class:`~mpcbench.worker.Unavailable` and is skipped, not recorded.
"""

from __future__ import annotations

import json
import re
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..records import DeterministicTwin, OptimumResult, RunRecord, SweepPart, TrainInfo
from ..scenario import Scenario, resolve_scenario
from ..store import RecordKey, config_hash, make_record, run_dir, write_curves, write_record
from ..worker import JobError, Unavailable, limit_torch_threads

__all__ = [
    "RUNNERS",
    "SAMPLE_SEEDS",
    "Job",
    "TrainBatch",
    "Unavailable",
    "batch_identity",
    "batched",
    "scenario_info",
    "train_batch",
    "train_eval_config",
    "train_record",
]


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
    def keys(self) -> tuple[RecordKey, ...]:
        return (self.key,)

    @property
    def jobs(self) -> tuple[Job, ...]:
        return (self,)

    @property
    def config(self) -> dict[str, Any]:
        return json.loads(self.config_json)

    @property
    def config_hash(self) -> str:
        return config_hash(self.config)

    @property
    def cell(self) -> tuple[str, str]:
        return (self.scenario_name, self.label)

    def run(self, out: Path, versions: dict[str, Any]) -> list[dict[str, Any]]:
        """Make this job's record and store it (:func:`_make_and_store`); returns the stored record (the one of a
        list)."""
        return _make_and_store((self,), out, versions, lambda sc: [RUNNERS[self.kind](self, sc, out, self.config)])


@dataclass(frozen=True)
class TrainBatch:
    """The training jobs of one (cell, agent) that a sweep still has to run, as one task: every seed trained at
    once in one process (:func:`train_batch`), one record per job. A seed trains in a batch as it trains alone, so
    each record is the one its job alone would make, its ``train.batch_seeds`` naming the seeds it shared the
    process with; the batch's time is shared equally among its records (``wall_s``, ``cpu_s``)."""

    jobs: tuple[Job, ...]

    def __post_init__(self) -> None:
        first = self.jobs[0]
        for j in self.jobs:
            if j.kind != "train" or (j.scenario, j.label, j.spec) != (first.scenario, first.label, first.spec):
                raise ValueError(f"a training batch holds the jobs of one (cell, agent): {first.key} and {j.key}")
            if batch_identity(j) != batch_identity(first):
                raise ValueError(f"a training batch holds jobs of one config but the seed: {first.key} and {j.key}")

    kind = "train"

    @property
    def keys(self) -> tuple[RecordKey, ...]:
        return tuple(j.key for j in self.jobs)

    @property
    def cost(self) -> float:
        return sum(j.cost for j in self.jobs)

    def run(self, out: Path, versions: dict[str, Any]) -> list[dict[str, Any]]:
        """Train the batch and store each seed's record; returns the stored records, in the jobs' order."""
        jobs = list(self.jobs)
        return _make_and_store(self.jobs, out, versions, lambda sc: train_batch(jobs, sc, out, jobs[0].config))


def _make_and_store(
    jobs: tuple[Job, ...], out: Path, versions: dict[str, Any], make: Callable[[Scenario], list[Any]]
) -> list[dict[str, Any]]:
    """Load the jobs' scenario, which must still have the content hash they were planned with (a file edited
    during a sweep is not silently mixed in), make their results with ``make`` (one per job, in order) and store
    each job's record; the time taken is shared equally among the records. Returns the stored records."""
    t0, c0 = time.perf_counter(), time.process_time()
    first = jobs[0]
    sc = resolve_scenario(first.scenario)
    if sc.content_hash != first.scenario_hash:
        raise JobError(f"{first.scenario}: the scenario file changed during the sweep; run again")
    results = make(sc)
    wall, cpu = (time.perf_counter() - t0) / len(jobs), (time.process_time() - c0) / len(jobs)
    info = scenario_info(sc)
    stored = []
    for j, result in zip(jobs, results, strict=True):
        rec = make_record(
            j.kind,
            j.key,
            j.scenario_hash,
            j.config,
            versions,
            wall,
            result.to_dict(),
            scenario_ref=j.scenario,
            scenario_info=info,
            cpu_s=round(cpu, 3),
        )
        write_record(out, rec)
        stored.append(rec)
    return stored


def batch_identity(job: Job) -> str:
    """What the training jobs of one batch share: the config without the seed (canonical JSON)."""
    return json.dumps({k: v for k, v in job.config.items() if k != "seed"}, sort_keys=True)


def batched(todo: list[Job]) -> list[Job | TrainBatch]:
    """``todo`` as tasks: the training jobs of each (cell, agent, config but the seed) gathered into one
    :class:`TrainBatch` (a lone seed stays a plain job), in the plan's order (solves, trainings, evaluations)
    with the trainings longest first."""
    groups: dict[tuple[str, str, str], list[Job]] = {}
    for j in todo:
        if j.kind == "train":
            groups.setdefault((j.scenario_name, j.label, batch_identity(j)), []).append(j)
    out: list[Job | TrainBatch] = []
    for j in todo:
        if j.kind != "train":
            out.append(j)
            continue
        group = groups[(j.scenario_name, j.label, batch_identity(j))]
        if group[0] is j:
            out.append(j if len(group) == 1 else TrainBatch(tuple(group)))
    order = {"solve": 0, "train": 1, "evaluate": 2}
    return sorted(out, key=lambda t: (order[t.kind], -t.cost if t.kind == "train" else 0))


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


# -- solve --------------------------------------------------------------------------------------------------------------
def _plain(d: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(d, default=str))


def run_solve(job: Job, sc: Scenario, out: Path, cfg: dict[str, Any]) -> OptimumResult:
    """The optimum row of ``sc``: :func:`~mpcbench.baselines.optimum.solve`'s result (cached by content hash), or
    with ``--optimum cache`` only a cached one, with what the sweep adds (:class:`~mpcbench.records.SweepPart`).

    A windowed reference's play is copied to the run's folder and named relative to the store, as checkpoints
    are; the conf's ``model_version`` (:data:`mpcbench.records.MODEL_VERSION`) makes a sweep redo the rows of
    another solver version."""
    try:
        from ..baselines.optimum import cached_optimum, solve
    except ImportError as e:
        raise Unavailable(
            f"the optimum solver (mpcbench.baselines.optimum) is not installed ({e}); no optimum column"
        ) from None
    kw: dict[str, Any] = {}
    if job.mode == "cache":
        res = cached_optimum(sc)
        if res is None:
            raise Unavailable(f"{sc.name}: no cached optimum for content hash {sc.content_hash} (--optimum cache)")
    else:
        kw = {"cache": True}
        if cfg.get("time_limit") is not None:  # the sweep's --time-limit: CP-SAT deterministic time per K
            kw["deterministic_time"] = cfg["time_limit"]
        if cfg.get("k_max") is not None:
            kw["k_max"] = cfg["k_max"]
        res = solve(sc, **kw)
    if res.play is not None:  # a windowed reference: its play goes into the store, named relative to it
        from ..atomic import write_atomic

        play = run_dir(out, job.key) / "best-known.play.json"
        write_atomic(play, Path(res.play).read_bytes())
        res = replace(res, windowed=replace(res.windowed, play=_rel(play, out)))
    twin = None
    if not sc.deterministic:
        det_sc = replace(sc, name=f"{sc.name} (deterministic)", dynamics=None)
        det = cached_optimum(det_sc) if job.mode == "cache" else solve(det_sc, **kw)
        twin = None if det is None else DeterministicTwin.of(det)
    return OptimumResult.from_dict(_plain(res.with_sweep(_sweep_part(sc, res, out, twin)).to_dict()))


def _sweep_part(sc: Scenario, res: OptimumResult, out: Path, twin: DeterministicTwin | None) -> SweepPart:
    """The reference's repeating cycle read from a drop at the sink and one traced period of it, for the
    figures: the certified schedule's cycle (a proven or cyclic reference; one AGV), or for a windowed
    reference the cycle its play repeats, where it has one."""
    from ..cycles import play_cycle, rotate_to_sink, trace_cycle

    ramp: list[str] = []
    cycle: list[str] = []
    source = None
    pph = None
    try:
        if res.certificate == "cycle" and res.schedule is not None and res.schedule.cycle:
            ramp, cycle = rotate_to_sink(list(res.schedule.ramp_up), list(res.schedule.cycle))
            source, pph = "schedule", res.schedule.pph
        elif res.certificate == "play" and res.play is not None:
            from ..baselines.optimum.play import load_play

            found = play_cycle(sc, list(load_play(out / res.play, sc).actions))
            if found.get("found"):
                ramp, cycle, source, pph = found["ramp_up"], found["cycle"], "play", float(found["pph"])
        if not cycle:
            return SweepPart(deterministic=twin)
        trace = _plain(trace_cycle(sc, ramp, cycle))
        return SweepPart(tuple(cycle), source, pph, trace, None, twin)
    except Exception as e:  # the figure is lost, not the optimum
        return SweepPart(tuple(cycle) or None, source, pph, None, f"{type(e).__name__}: {e}", twin)


# -- evaluate -----------------------------------------------------------------------------------------------------------
#: The runs this worker process has made of a deterministic classical rule on a deterministic scenario, by
#: (scenario content hash, controller, warm-up, horizon): every evaluation seed plays the same run there.
_SEED_FREE_RUNS: dict[tuple[str, str, int, int], RunRecord] = {}


def run_evaluate(job: Job, sc: Scenario, out: Path, cfg: dict[str, Any]) -> RunRecord:
    """Score the controller ``job.spec`` on seed ``job.seed`` (a user's agent that learns learns first).

    A deterministic classical rule (:data:`mpcbench.controllers.CLASSICAL` without ``stochastic``) on a
    deterministic scenario plays the same run from every seed
    (:func:`mpcbench.bench.plays_the_same_run_from_every_seed`; :func:`mpcbench.bench.evaluate` runs it once):
    a worker that has played it for one seed gives that run for the others (with ``eval_wall_s`` 0, since
    nothing was simulated)."""
    from ..bench import evaluate, plays_the_same_run_from_every_seed
    from ..check import train_agent
    from ..controllers import CLASSICAL, make_controller

    ctrl = make_controller(job.spec, sc)
    seed_free = job.spec in CLASSICAL and plays_the_same_run_from_every_seed(ctrl, sc)
    key = (sc.content_hash, job.spec, int(cfg["warmup_s"]), int(cfg["horizon_s"])) if seed_free else None
    if key is not None and key in _SEED_FREE_RUNS:
        return replace(_SEED_FREE_RUNS[key], eval_wall_s=0.0)
    train_s = train_agent(ctrl, sc, cfg.get("budget", 0), seed=job.seed or 0)  # a no-op for agents that do not learn
    res = evaluate(ctrl, sc, seeds=[job.seed], name=job.label, warmup_s=cfg["warmup_s"], horizon_s=cfg["horizon_s"])
    rec = _run_record(res)
    if key is not None:
        _SEED_FREE_RUNS[key] = rec
    return rec if train_s is None else replace(rec, train_wall_s=round(train_s, 3))


def _run_record(res: Any) -> RunRecord:
    """The record of the one run of an :class:`mpcbench.bench.EvalResult`."""
    run = res.runs[0]
    return RunRecord(
        pph=float(run.pph),
        products=run.products,
        total_products=run.total_products,
        sim_time=run.sim_time,
        actions=run.actions,
        invalid_actions=run.invalid_actions,
        deadlock=bool(run.deadlock),
        deadlock_time=run.deadlock_time,
        stopped_invalid=bool(run.stopped_invalid),
        eval_wall_s=round(res.wall_s, 4),
    )


# -- train --------------------------------------------------------------------------------------------------------------
def _natural(p: Path) -> tuple:
    """Sort ``curve_env10.csv`` after ``curve_env9.csv``."""
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name))


def _rel(path: str | Path, out: Path) -> str:
    p = Path(path).resolve()
    try:
        return p.relative_to(out.resolve()).as_posix()
    except ValueError:
        return str(p)


SAMPLE_SEEDS = {"ppo-paper": 10}
"""Agents whose training job also scores the checkpoint sampling its actions (the paper's agent samples), and
over how many evaluation seeds (0..n-1) from the empty cell; the count is part of the job's config (its key)."""


def train_eval_config(spec: str, max_seeds: int | None = None) -> dict[str, Any]:
    """What a training job of agent ``spec`` adds to its config for its evaluations: ``sample_seeds`` for the
    agents of :data:`SAMPLE_SEEDS` (at most ``max_seeds``: ``--quick`` samples as many seeds as it evaluates),
    nothing for the others (whose records keep their keys)."""
    n = SAMPLE_SEEDS.get(spec)
    if n and max_seeds is not None:
        n = min(n, max_seeds)
    return {"sample_seeds": n} if n else {}


def run_train(job: Job, sc: Scenario, out: Path, cfg: dict[str, Any]) -> RunRecord:
    """Train agent ``job.spec`` with seed ``job.seed`` alone; the record :func:`train_record` makes of it."""
    return train_batch([job], sc, out, cfg)[0]


def train_batch(jobs: list[Job], sc: Scenario, out: Path, cfg: dict[str, Any]) -> list[RunRecord]:
    """Train agent ``spec`` with the seeds of ``jobs`` (one (cell, agent), the same config but the seed) at once
    in this process (:func:`mpcbench.agents.train_seeds`: stacked networks, each seed trained as it trains
    alone), each seed's files in its run folder; one record per job (:func:`train_record`), in order."""
    try:
        from ..agents import train_seeds
    except ImportError as e:
        raise Unavailable(f"learned agents (mpcbench.agents: train_seeds) are not installed ({e})") from None
    limit_torch_threads()
    dirs = [run_dir(out, j.key) for j in jobs]
    parent = dirs[0].parent  # train_seeds writes seed n's files in parent/seed-<n>, each job's run folder
    assert all(d == parent / f"seed-{j.seed}" for d, j in zip(dirs, jobs, strict=True)), dirs
    for d in dirs:
        shutil.rmtree(d, ignore_errors=True)  # what a killed earlier try left behind
        d.mkdir(parents=True)
    t0 = time.perf_counter()
    over = cfg.get("overrides") or {}  # Config fields beyond the agent's defaults (plan.train_overrides)
    seeds = [int(j.seed or 0) for j in jobs]
    kw = {"episodes": cfg["episodes"], "n_envs": cfg["envs"], **over}
    results = train_seeds(jobs[0].spec, sc, seeds, out=parent, progress=False, **kw)  # one seed: as train() alone
    train_wall = time.perf_counter() - t0
    return [train_record(j, sc, out, cfg, res, train_wall) for j, res in zip(jobs, results, strict=True)]


def train_record(job: Job, sc: Scenario, out: Path, cfg: dict[str, Any], res: Any, train_wall: float) -> RunRecord:
    """Score a trained seed greedily (and, with ``sample_seeds`` in its config, sampling over that many seeds
    from the empty cell), find the cycle its policy repeats, and keep its learning curves beside the records
    (:func:`mpcbench.store.write_curves`)."""
    from ..agents import load_agent
    from ..bench import evaluate
    from ..cycles import policy_cycle

    rdir = run_dir(out, job.key)
    ckpt: str | Path | None = res.checkpoint
    if ckpt is None:
        found = sorted(p for p in rdir.rglob("*") if p.suffix in (".pt", ".pth", ".zip", ".ckpt"))
        if not found:
            raise RuntimeError(f"train({job.spec!r}) returned no checkpoint path and none is under {rdir}")
        ckpt = found[0]
    csvs = sorted(rdir.rglob("*.csv"), key=_natural)
    curves = write_curves(out, job.key, [c for c in csvs if "curve" in c.name] or csvs)  # kept with the records
    agent = load_agent(str(ckpt), sc, kind=job.spec)
    ev = evaluate(agent, sc, seeds=[job.seed], name=job.label, warmup_s=cfg["warmup_s"], horizon_s=cfg["horizon_s"])
    sampled: tuple[float, ...] = ()
    if cfg.get("sample_seeds"):  # the same checkpoint sampling its actions, as the paper's agent plays
        sampler = load_agent(str(ckpt), sc, kind=job.spec, greedy=False)
        sev = evaluate(
            sampler,
            sc,
            seeds=int(cfg["sample_seeds"]),
            name=f"{job.label} (sampled)",
            warmup_s=cfg["warmup_s"],
            horizon_s=cfg["horizon_s"],
        )
        sampled = tuple(float(r.pph) for r in sev.runs)
    try:
        strategy = policy_cycle(agent, sc, seed=job.seed)
    except Exception as e:  # the figure is lost, not the score
        strategy = {"found": False, "error": f"{type(e).__name__}: {e}"}
    info = {k: v for k, v in res.to_dict().items() if k != "evals"}
    rec = replace(
        _run_record(ev),
        strategy=strategy,
        train=TrainInfo.from_dict(info),
        checkpoint=_rel(ckpt, out),
        curves=curves,
        train_wall_s=round(float(res.wall_s or train_wall), 3),
        train_actions=res.actions,
        train_greedy_pph=float(res.pph),
        episodes=cfg["episodes"],
        envs=cfg["envs"],
        sampled_pph=sampled,
    )
    return RunRecord.from_dict(_plain(rec.to_dict()))  # JSON values throughout, as the store reads them back


RUNNERS: dict[str, Callable[[Job, Scenario, Path, dict[str, Any]], OptimumResult | RunRecord]] = {
    "solve": run_solve,
    "evaluate": run_evaluate,
    "train": run_train,
}
