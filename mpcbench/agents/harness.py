"""The training harness of the three agents: what a run of S seeds does around an algorithm, written once.

An agent (:mod:`.ppo`, :mod:`.ppo_paper`, :mod:`.dispatch`) holds only its algorithm, top to bottom; the
:class:`Run` it drives does the rest:

* **start** (:meth:`Run.start`): the config, checked before anything is written (:mod:`.config`); the scenario;
  the seeds, each with its own numpy and torch random streams, its own environments (one group of a
  :class:`~mpcbench.vector.ModularProductionVectorEnv`), its own :class:`TrainState` and its own output folder
  (learning curves, evaluations, checkpoint); a resumed run reads each seed's checkpoint and training-resume
  file and keeps their config (overrides on top) and seeds;
* **networks** (:meth:`Run.networks`): each seed's network built under ``torch.manual_seed(seed)``, as one seed's
  is built alone, then stacked (:func:`.stacked.stack_modules`), so that one batched call serves every seed;
* **each update** (:meth:`Run.next_update`, :meth:`Run.end_update`): the learning curves and diagnostics, the
  greedy evaluations at the same cadence as a seed trained alone, the checkpoints, the progress display, the
  timing (training time without the evaluations), and each seed's stop: a seed that stops (its budget, or
  ``ppo-paper``'s convergence criterion) gets its final evaluation and checkpoint and is dropped from the
  stacked weights, the optimizer and the environments while the others go on;
* **the end** (:meth:`Run.results`): one :class:`TrainResult` per seed.

The single-seed training of today's records (``train(kind, scenario, seed)``, what the sweep calls) is the same
code with S = 1, computing exactly what it computed before the seeds were batched (tests/test_batched.py).

Timing in a batch: a seed's ``wall_s``, ``train_s`` and ``cpu_s`` are those of the whole batch until that seed
stopped (the batch shares one process); ``batch_seeds`` names the seeds that shared it.
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..env_options import EnvOptions
from ..errors import CheckpointError
from ..progress import Progress
from ..scenario import Scenario
from .checkpoint import Checkpoint, ResumeState, checkpoint_file, load_for_resume, save_checkpoint, scenario_info
from .config import TrainConfig
from .stacked import generator_now, keep_seeds, load_seed_state, seed_state, stack_modules
from .state import TrainResult, TrainState

__all__ = [
    "PolicyLayout",
    "Run",
    "TrainLog",
    "config_from_dict",
    "seed_dirs",
    "seed_major",
    "step_major",
]


@dataclass(frozen=True)
class PolicyLayout:
    """How a seed's weights make its checkpoint: the policy's entries of the state dict, its activation, its
    observation scaling and the sizes it was built for."""

    keys: tuple[str, ...]
    activation: str
    obs_scale: np.ndarray | None
    n_obs: int
    n_actions: int


# -- the learning-curve files of one seed ------------------------------------------------------------------------------
class TrainLog:
    """One learning-curve CSV per environment and the evaluations and diagnostics CSVs under ``out`` (one seed).

    Per environment (``curve_env{i}.csv``), one row per update: episode, actions (all environments so far),
    the trajectory's reward, its steps, invalid actions, products dropped, deadlocks and simulated seconds (so
    ``3600 * products / sim_s`` is the throughput of the training trajectory, the paper's Fig. 5 measure, as
    opposed to the greedy PPH from the empty cell). ``evals.csv``: actions, episode, greedy PPH, training CPU
    seconds so far. ``updates.csv``: the agent's diagnostics of each update (losses, entropy, approx-KL, ...).
    A resumed run appends.
    """

    CURVE_FIELDS = ("episode", "actions", "reward", "steps", "invalid", "products", "deadlocks", "sim_s")

    def __init__(self, out: Path, n_envs: int, resume: bool = False) -> None:
        out.mkdir(parents=True, exist_ok=True)
        self.files: list[Any] = []

        def open_csv(name: str) -> tuple[Any, bool]:
            p = out / name
            new = not (resume and p.exists())
            f = open(p, "w" if new else "a", newline="")  # noqa: SIM115
            self.files.append(f)
            return f, new

        self.curves = []
        for i in range(n_envs):
            f, new = open_csv(f"curve_env{i}.csv")
            w = csv.writer(f)
            if new:
                w.writerow(self.CURVE_FIELDS)
            self.curves.append(w)
        self.eval_file, new = open_csv("evals.csv")
        self.eval_writer = csv.writer(self.eval_file)
        if new:
            self.eval_writer.writerow(("actions", "episode", "pph", "train_cpu_s"))
        self.stats_file, self.stats_new = open_csv("updates.csv")
        self.stats_writer: Any = None

    def curve(self, episode: int, actions: int, rows: Sequence[Sequence[float]]) -> None:
        for w, row in zip(self.curves, rows, strict=True):
            w.writerow((episode, actions, *row))

    def evaluation(self, actions: int, episode: int, pph: float, cpu_s: float) -> None:
        self.eval_writer.writerow((actions, episode, pph, round(cpu_s, 3)))
        self.eval_file.flush()

    def stats(self, row: dict[str, float]) -> None:
        if self.stats_writer is None:
            self.stats_writer = csv.DictWriter(self.stats_file, fieldnames=list(row))
            if self.stats_new:
                self.stats_writer.writeheader()
        self.stats_writer.writerow(row)

    def close(self) -> None:
        for f in self.files:
            f.close()


# -- buffers of S seeds' environments ----------------------------------------------------------------------------------
def seed_major(S: int, x: np.ndarray) -> np.ndarray:
    """A rollout buffer ``(T, S*N, ...)`` (seed ``s``'s environments are columns ``s*N`` to ``s*N + N-1``) as
    ``(S, T*N, ...)``: each seed's rows in time-major order, as one seed's buffer is flattened alone."""
    T, SN = x.shape[:2]
    rest = x.shape[2:]
    return np.ascontiguousarray(np.swapaxes(x.reshape(T, S, SN // S, *rest), 0, 1)).reshape(S, T * (SN // S), *rest)


def step_major(x: np.ndarray, T: int) -> np.ndarray:
    """The inverse of :func:`seed_major` for one value per row: ``(S, T*N)`` -> ``(T, S*N)``."""
    S, TN = x.shape
    N = TN // T
    return np.ascontiguousarray(np.swapaxes(x.reshape(S, T, N), 0, 1)).reshape(T, S * N)


# -- configs ---------------------------------------------------------------------------------------------------------
def config_from_dict(cls: type, d: dict[str, Any]) -> Any:
    """A Config dataclass from a dict (a checkpoint's config, overrides on top); unknown keys are refused."""
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise CheckpointError(f"config fields {', '.join(unknown)} are not fields of {cls.__module__}.{cls.__name__}")
    return cls(**d)


def seed_dirs(out: str | os.PathLike[str] | None, seeds: Sequence[int], alone: bool) -> list[Path | None]:
    """The output folder of each seed: ``out`` itself for a seed trained alone, else ``out/seed-<n>``."""
    if out is None:
        return [None] * len(seeds)
    root = Path(out)
    return [root] if alone else [root / f"seed-{s}" for s in seeds]


# -- a run ---------------------------------------------------------------------------------------------------------------
class Run:
    """S seeds of one agent trained together on one scenario (module docstring). Made by :meth:`start`."""

    def __init__(
        self,
        kind: str,
        cfg: Any,
        scenario: Scenario,
        states: list[TrainState],
        dirs: list[Path | None],
        resumes: list[tuple[Checkpoint, ResumeState] | None],
        progress: bool,
    ) -> None:
        self.kind, self.cfg, self.scenario = kind, cfg, scenario
        self.t_start, self.c_start = time.perf_counter(), time.process_time()
        self.eval_s = self.eval_cpu = 0.0
        first = states[0]
        if any(st.episode != first.episode for st in states):
            raise CheckpointError(
                "the seeds to resume stopped at different episodes "
                f"({', '.join(f'seed {st.seed}: {st.episode}' for st in states)}): resume them one at a time"
            )
        if first.wall_s:  # a resumed run goes on counting its own times
            self.t_start -= first.wall_s
            self.c_start -= first.cpu_s
            self.eval_s = first.wall_s - first.train_s
        batch = [st.seed for st in states]
        for st in states:
            st.batch_seeds = batch
        self.states = states  # every seed, in the order given
        self.active = [k for k, st in enumerate(states) if not (st.converged or st.episode >= cfg.episodes)]
        self.dirs, self.resumes = dirs, resumes
        self.rngs = [np.random.default_rng(st.seed) for st in states]  # the actions' stream of each seed
        self.generators: list[torch.Generator] = []  # the minibatches' stream of each seed (Run.networks)
        self.logs: list[TrainLog | None] = [
            None if d is None else TrainLog(d, cfg.n_envs, resume=resumes[k] is not None) for k, d in enumerate(dirs)
        ]
        desc = f"mpcbench train {kind}" + (f" ({len(states)} seeds)" if len(states) > 1 else "")
        self.bar = Progress(cfg.episodes, desc, "ep", initial=first.episode, enabled=progress) if progress else None
        self.results_: dict[int, TrainResult] = {}
        self.net: torch.nn.Module | None = None
        self.optimizer: torch.optim.Optimizer | None = None
        self.envs: Any = None
        self.layout: PolicyLayout | None = None
        self.evaluate: Callable[[list[int]], list[float]] | None = None
        self.final: Callable[[int], tuple[dict[str, torch.Tensor], float] | None] | None = None
        self.last_pph: float | None = first.evals[-1][1] if first.evals else None
        self.resumable = True

    @classmethod
    def start(
        cls,
        kind: str,
        config_cls: type,
        scenario: Scenario,
        seeds: Sequence[int],
        config: Any = None,
        out: str | os.PathLike[str] | None = None,
        resume: str | os.PathLike[str] | Sequence[str | os.PathLike[str]] | None = None,
        progress: bool = True,
        overrides: Mapping[str, Any] | None = None,
    ) -> Run:
        """A run of ``seeds`` (or, with ``resume``, of the seeds of those checkpoints), checked before anything
        is written: the config (``config``, its fields ``overrides``), or a resumed run's own config. Files go to
        ``out`` for one seed, ``out/seed-<n>`` for several (:func:`seed_dirs`); a resumed run's to its
        checkpoints' folders unless ``out`` is given."""
        torch.set_num_threads(1)
        overrides = dict(overrides or {})
        resumes: list[tuple[Checkpoint, ResumeState] | None]
        paths: list[Path] = []
        if resume is not None:
            paths = [checkpoint_file(p) for p in ([resume] if isinstance(resume, (str, os.PathLike)) else resume)]
            loaded = [load_for_resume(p) for p in paths]
            for ck, _ in loaded:
                if ck.kind != kind:
                    raise CheckpointError(f"a {ck.kind!r} checkpoint cannot resume a {kind!r} run")
            cfg = config_from_dict(config_cls, {**loaded[0][0].config, **overrides})
            states = [TrainState.from_dict(ck.progress) for ck, _ in loaded]
            resumes = list(loaded)
        else:
            cfg = config if config is not None else config_cls()
            if not isinstance(cfg, config_cls):
                raise TypeError(f"config: expected a {config_cls.__module__}.{config_cls.__name__}")
            if overrides:
                cfg = config_from_dict(config_cls, {**asdict(cfg), **overrides})
            if not seeds:
                raise ValueError("seeds: expected at least one seed")
            if len(set(seeds)) != len(seeds) or any(type(s) is not int or s < 0 for s in seeds):
                raise ValueError(f"seeds {list(seeds)}: expected distinct integers >= 0")
            states = [TrainState(seed=s) for s in seeds]
            resumes = [None] * len(seeds)
        assert isinstance(cfg, TrainConfig)
        if resume is not None and out is None:
            dirs: list[Path | None] = [p.parent for p in paths]
        else:
            dirs = seed_dirs(out, [st.seed for st in states], alone=len(states) == 1)
        return cls(kind, cfg, scenario, states, dirs, resumes, progress)

    # -- what the algorithm builds through the run --------------------------------------------------------------------
    @property
    def seeds(self) -> list[int]:
        """The seeds still training, in the order of the stacked weights."""
        return [self.states[k].seed for k in self.active]

    @property
    def n(self) -> int:
        """How many seeds are still training (S of the stacked weights)."""
        return len(self.active)

    def networks(self, build: Callable[[], torch.nn.Module]) -> torch.nn.Module:
        """Each seed's network, ``build()`` under ``torch.manual_seed(seed)`` (as a seed trained alone), stacked;
        each seed's torch stream then continues from there (:attr:`generators`)."""
        nets = []
        for k in self.active or [0]:  # a resumed run whose seeds are all done still has a network
            torch.manual_seed(self.states[k].seed)
            nets.append(build())
            self.generators.append(generator_now())
        return stack_modules(nets)

    def environments(self, options: EnvOptions, cells: Sequence[Scenario] | None = None) -> Any:
        """The seeds' environments as one vector env: a group of ``n_envs`` per seed, env ``i`` of seed ``s``
        seeded ``1000 s + i``; ``cells`` a pool (``dispatch``), each seed's draws from ``seed + 7919``."""
        from ..vector import ModularProductionVectorEnv

        cfg, seeds = self.cfg, self.seeds
        pool = list(cells) if cells else [self.scenario]
        envs = ModularProductionVectorEnv(
            pool,
            cfg.n_envs * len(seeds),
            options=options,
            r_bonus=cfg.r_bonus,
            r_punish=cfg.r_punish,
            reset_every=cfg.reset_every,
            groups=len(seeds),
            pool_rngs=[np.random.default_rng(s + 7919) for s in seeds] if len(pool) > 1 or cells else None,
            copy=False,
        )
        envs.reset(seed=[s * 1000 + i for s in seeds for i in range(cfg.n_envs)])
        return envs

    def attach(
        self,
        net: torch.nn.Module,
        optimizer: torch.optim.Optimizer,
        envs: Any,
        layout: PolicyLayout,
        evaluate: Callable[[list[int]], list[float]],
        final: Callable[[int], tuple[dict[str, torch.Tensor], float] | None] | None = None,
        resumable: bool = True,
    ) -> None:
        """What the run checkpoints, evaluates and drops seeds from: the stacked network, its optimizer, the vector
        env, the checkpoint's policy layout and ``evaluate(js)``, the greedy PPH of each of the training seeds
        ``js`` (indices into the stacked weights; the seeds due together are evaluated together);
        ``final(j)``, when given, the weights and PPH its final checkpoint keeps instead of the last (model
        selection); ``resumable=False``: no training-resume files. A resumed run's weights, optimizer state,
        random streams and environments are put back now."""
        self.resumable = resumable
        self.net, self.optimizer, self.envs, self.layout, self.evaluate, self.final = (
            net,
            optimizer,
            envs,
            layout,
            evaluate,
            final,
        )
        if self.active and any(r is not None for r in self.resumes):
            self._restore()

    def _restore(self) -> None:
        assert self.net is not None and self.optimizer is not None
        ckpts = []
        for j, k in enumerate(self.active):
            resumed = self.resumes[k]
            assert resumed is not None
            ck, res = resumed
            load_seed_state(self.net, j, ck.state_dict)
            self.rngs[k].bit_generator.state = res.rng_numpy
            self.generators[j].set_state(res.rng_torch)
            self.envs.set_group_state(j, res.envs)
            ckpts.append(res.optimizer)
        _load_stacked_optimizer(self.optimizer, ckpts)

    # -- each update ----------------------------------------------------------------------------------------------------
    def next_update(self) -> int:
        """The number of the update that starts now (1 for the first), the same for every seed still training."""
        return self.states[self.active[0]].episode + 1

    @property
    def active_rngs(self) -> list[np.random.Generator]:
        return [self.rngs[k] for k in self.active]

    def end_update(
        self,
        actions: int,
        curves: Sequence[Sequence[Sequence[float]]],
        stats: Sequence[dict[str, float]],
        rewards: Sequence[float],
        invalid_rates: Sequence[float],
        scores: Sequence[float] | None = None,
        converged: Sequence[bool] | None = None,
        evaluate_now: bool = False,
    ) -> None:
        """Book the update just made, for each seed still training (``j``-th entries of the sequences: its curve
        rows, diagnostics, mean trajectory reward, invalid-action share, score and convergence); evaluate on the
        cadence (or ``evaluate_now``), checkpoint on the cadence, stop the seeds that are done."""
        cfg = self.cfg
        stop: list[int] = []
        due: list[int] = []
        for j, k in enumerate(self.active):
            st = self.states[k]
            st.episode += 1
            st.actions += actions
            st.invalid_rate = float(invalid_rates[j])
            if scores is not None:
                st.scores.append(float(scores[j]))
            if converged is not None:
                st.converged = bool(converged[j])
            log = self.logs[k]
            if log is not None:
                log.curve(st.episode, st.actions, curves[j])
                log.stats(stats[j])
            cadence = cfg.eval_every and st.actions // cfg.eval_every > (st.actions - actions) // cfg.eval_every
            if cadence or evaluate_now:
                due.append(j)
            if st.converged or st.episode >= cfg.episodes:
                stop.append(j)
        if due:
            self.evaluations(due)
        if self.bar is not None:
            pph = "-" if self.last_pph is None else f"{self.last_pph:.1f}"
            rate = float(np.mean(invalid_rates))
            self.bar.update(1, f"reward {float(np.mean(rewards)):.1f}, invalid {100 * rate:.1f}%, greedy PPH {pph}")
        episode = self.states[self.active[0]].episode
        if cfg.checkpoint_every and episode % cfg.checkpoint_every == 0:
            for j in range(self.n):
                if j not in stop:
                    self.checkpoint(j)
        last = [
            j
            for j in stop
            if not self.states[self.active[j]].evals
            or self.states[self.active[j]].evals[-1][0] != self.states[self.active[j]].actions
        ]
        if last:  # the final evaluation of the seeds that stop now, unless one was just made
            self.evaluations(last)
        for j in stop:
            self._finish(j)
        if stop:
            keep = [j for j in range(self.n) if j not in stop]
            self.active = [self.active[j] for j in keep]
            self.generators = [self.generators[j] for j in keep]
            if keep:
                assert self.net is not None and self.optimizer is not None
                keep_seeds(self.net, self.optimizer, keep)
                self.envs.keep_groups(keep)

    def evaluations(self, js: list[int]) -> list[float]:
        """Evaluate the training seeds ``js`` now, together (greedy PPH, logged); the time is kept out of the
        training's."""
        assert self.evaluate is not None
        t0, c0 = time.perf_counter(), time.process_time()
        pphs = [float(x) for x in self.evaluate(js)]
        for j, pph in zip(js, pphs, strict=True):
            st = self.states[self.active[j]]
            st.evals.append((st.actions, pph, c0 - self.c_start - self.eval_cpu))
            log = self.logs[self.active[j]]
            if log is not None:
                log.evaluation(st.actions, st.episode, pph, st.evals[-1][2])
            self.last_pph = pph
        self.eval_s += time.perf_counter() - t0
        self.eval_cpu += time.process_time() - c0
        return pphs

    def _times(self, st: TrainState) -> None:
        st.wall_s = time.perf_counter() - self.t_start
        st.train_s = st.wall_s - self.eval_s
        st.cpu_s = time.process_time() - self.c_start - self.eval_cpu
        st.eval_cpu_s = self.eval_cpu

    def checkpoint(self, j: int, weights: dict[str, torch.Tensor] | None = None, resume: bool = True) -> str | None:
        """Write the ``j``-th training seed's checkpoint (and its resume file) to its folder; its path (None
        without an output folder)."""
        k = self.active[j]
        out = self.dirs[k]
        if out is None:
            return None
        assert self.net is not None and self.layout is not None and self.optimizer is not None
        st = self.states[k]
        self._times(st)
        lay = self.layout
        record = Checkpoint(
            kind=self.kind,
            config=asdict(self.cfg),
            state_dict=weights if weights is not None else seed_state(self.net, j),
            policy_keys=list(lay.keys),
            activation=lay.activation,
            obs_scale=lay.obs_scale,
            scenario=scenario_info(self.scenario, lay.n_obs, lay.n_actions),
            env_options=self.cfg.env_options(),
            progress=st.to_dict(),
        )
        training = None
        if resume and self.resumable:
            training = ResumeState(
                st.episode,
                st.actions,
                _seed_optimizer_state(self.optimizer, j),
                self.rngs[k].bit_generator.state,
                self.generators[j].get_state(),
                self.envs.group_state(j),
            )
        return str(save_checkpoint(out / "checkpoint.pt", record, training))

    def _finish(self, j: int) -> None:
        """The ``j``-th training seed stops: final evaluation (unless one was just made), checkpoint, result."""
        k = self.active[j]
        st = self.states[k]
        pph = st.evals[-1][1]
        weights = None
        chosen = self.final(j) if self.final is not None else None
        if chosen is not None:
            weights, pph = chosen
        path = self.checkpoint(j, weights, resume=chosen is None)
        self._times(st)
        self.results_[k] = TrainResult(
            self.kind, self.scenario.name, st.seed, path, pph, st.actions, st.episode, st.wall_s, st.train_s,
            st.cpu_s, st.converged, st.invalid_rate, list(st.evals), list(st.batch_seeds),
        )  # fmt: skip
        log = self.logs[k]
        if log is not None:
            log.close()

    def results(self) -> list[TrainResult]:
        """One result per seed, in the order the seeds were given."""
        if self.bar is not None:
            self.bar.close()
        for log in self.logs:
            if log is not None:
                log.close()
        for k, st in enumerate(self.states):  # resumed seeds that were done already
            if k not in self.results_:
                d = self.dirs[k]
                path = None if d is None else str(d / "checkpoint.pt")
                pph = st.evals[-1][1] if st.evals else float("nan")
                self.results_[k] = TrainResult(
                    self.kind, self.scenario.name, st.seed, path, pph, st.actions, st.episode, st.wall_s,
                    st.train_s, st.cpu_s, st.converged, st.invalid_rate, list(st.evals), list(st.batch_seeds),
                )  # fmt: skip
        return [self.results_[k] for k in range(len(self.states))]


def _seed_optimizer_state(optimizer: torch.optim.Optimizer, j: int) -> dict[str, Any]:
    """The ``j``-th seed's slice of a stacked optimizer's state, as its own network's optimizer would hold it."""
    sd = optimizer.state_dict()
    state = {}
    for idx, st in sd["state"].items():
        state[idx] = {k: (v[j].clone() if isinstance(v, torch.Tensor) and v.dim() > 0 else v) for k, v in st.items()}
    return {"state": state, "param_groups": sd["param_groups"]}


def _load_stacked_optimizer(optimizer: torch.optim.Optimizer, per_seed: Iterable[dict[str, Any]]) -> None:
    """Put the seeds' own optimizer states (:func:`_seed_optimizer_state`) back into the stacked optimizer."""
    seeds = list(per_seed)
    sd = optimizer.state_dict()
    state = {}
    for idx, st in seeds[0]["state"].items():
        state[idx] = {
            k: (torch.stack([s["state"][idx][k] for s in seeds]) if isinstance(v, torch.Tensor) and v.dim() > 0 else v)
            for k, v in st.items()
        }
    groups = seeds[0]["param_groups"]
    for g, own in zip(groups, sd["param_groups"], strict=True):
        g["params"] = own["params"]
    optimizer.load_state_dict({"state": state, "param_groups": groups})
