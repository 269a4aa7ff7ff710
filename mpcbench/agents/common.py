"""What both PPO agents share: the policy controller, the in-process vector of environments, greedy evaluation,
the training log (progress bar, per-environment learning curves) and reading a run's config from a checkpoint.

The algorithms themselves live, each readable top to bottom, in :mod:`mpcbench.agents.ppo_paper` and
:mod:`mpcbench.agents.ppo`; the checkpoint format (data only: tensors and JSON) and the separate training-resume
file in :mod:`mpcbench.agents.checkpoint`.
"""

from __future__ import annotations

import csv
import os
import pickle
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..env import ModularProductionEnv
from ..errors import CheckpointError
from ..progress import Progress
from ..scenario import Scenario, resolve_scenario
from .checkpoint import Checkpoint, ResumeState, load_for_resume

__all__ = [
    "NumpyPolicy",
    "PolicyController",
    "TrainLog",
    "TrainResult",
    "VecEnv",
    "greedy_pph",
    "policy_from_checkpoint",
    "resolve_config",
]

MASKED = -1e9  # logit of an invalid action when masking


# -- the policy as numpy (fast at play time: ~15 us for a batch forward) ---------------------------------------------
class NumpyPolicy:
    """A feed-forward policy ``obs -> logits`` from a list of (W, b), hidden activation ReLU or tanh."""

    def __init__(self, params: Sequence[np.ndarray], activation: str = "relu", obs_scale: np.ndarray | None = None):
        self.W = [np.ascontiguousarray(np.asarray(params[i], dtype=np.float32).T) for i in range(0, len(params), 2)]
        self.b = [np.asarray(params[i], dtype=np.float32) for i in range(1, len(params), 2)]
        self.act = np.tanh if activation == "tanh" else _relu
        self.obs_scale = None if obs_scale is None else np.asarray(obs_scale, dtype=np.float32)

    def logits(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, dtype=np.float32)
        if self.obs_scale is not None:
            h = h * self.obs_scale
        last = len(self.W) - 1
        for i, (W, b) in enumerate(zip(self.W, self.b, strict=True)):
            h = h @ W + b
            if i < last:
                h = self.act(h)
        return h


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


def sample_gumbel(logits: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One categorical sample per row of ``logits`` (Gumbel-max trick)."""
    u = rng.random(logits.shape)
    return np.argmax(logits - np.log(-np.log(u + 1e-20) + 1e-20), axis=-1)


class PolicyController:
    """A trained policy as a controller of the suite (docs/spec.md section 7).

    Greedy (default): the most probable *valid* action (the mask from ``info["action_mask"]``). With
    ``greedy=False`` it samples from the policy restricted to the valid actions (``stochastic = True``, so
    :func:`mpcbench.bench.evaluate` runs several seeds); ``masked=False`` samples from the raw softmax
    (invalid actions possible, as the paper's agent plays while it learns).
    """

    def __init__(
        self,
        policy: NumpyPolicy,
        greedy: bool = True,
        masked: bool = True,
        name: str = "ppo",
        env_kwargs: dict[str, Any] | None = None,
    ):
        self.policy = policy
        # the observation options the policy was trained with (e.g. extra_features): evaluate() builds its env so
        self.env_kwargs = dict(env_kwargs or {})
        self.greedy = greedy
        self.masked = masked
        self.name = name
        self.stochastic = not greedy
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int | None) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> int:
        logits = self.policy.logits(observation[None, :])[0]
        mask = info.get("action_mask")
        if mask is not None and (self.masked or self.greedy) and np.any(mask):
            logits = np.where(np.asarray(mask) > 0, logits, MASKED)
        if self.greedy:
            return int(np.argmax(logits))
        return int(sample_gumbel(logits[None, :], self.rng)[0])


def greedy_pph(policy: NumpyPolicy, scenario: Scenario, env_kwargs: dict[str, Any] | None = None) -> float:
    """PPH of the greedy policy from the empty cell (docs/spec.md section 4, via :func:`mpcbench.bench.evaluate`)."""
    from ..bench import evaluate

    return float(evaluate(PolicyController(policy, greedy=True, env_kwargs=env_kwargs), scenario).pph)


# -- the environments: a plain in-process loop over n ModularProductionEnv ------------------------------------------
class VecEnv:
    """``n`` environments stepped in one Python loop (no gymnasium vector wrapper: it costs more than the cell).

    Continuing task: an environment is reset only when its cell deadlocks (termination) or, with
    ``reset_every > 0``, after every ``reset_every`` of its own steps (a truncation: the ramp-up option),
    staggered so that the environments do not all restart at once. ``step`` returns the observation after
    any reset, and for each environment ``final_obs`` (the observation before a truncating reset, else None)
    so that an actor-critic can bootstrap through truncations.
    """

    def __init__(
        self,
        scenario: Scenario,
        n: int,
        seed: int,
        r_bonus: float,
        r_punish: float,
        reset_every: int = 0,
        env_kwargs: dict[str, Any] | None = None,
    ):
        kw = env_kwargs or {}
        self.envs = [ModularProductionEnv(scenario, r_bonus=r_bonus, r_punish=r_punish, **kw) for _ in range(n)]
        self.n = n
        self.reset_every = reset_every
        obs = []
        masks = []
        for i, env in enumerate(self.envs):
            o, info = env.reset(seed=seed * 1000 + i)
            obs.append(o)
            masks.append(info["action_mask"])
        self.obs = np.stack(obs)
        self.masks = np.stack(masks)
        self.elapsed = np.zeros(n, dtype=np.float64)  # simulated seconds of each environment's last step
        # staggered counters: env i first restarts after (1 + i / n) * reset_every steps
        self.since_reset = [-(i * reset_every) // n for i in range(n)]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[Any], list[int]]:
        """Step all; returns rewards, terminated (deadlock), valid, final_obs (truncations) and products dropped."""
        n = self.n
        rewards = np.empty(n, dtype=np.float64)
        term = np.zeros(n, dtype=bool)
        valid = np.ones(n, dtype=bool)
        final: list[Any] = [None] * n
        drops = [0] * n
        for i in range(n):
            env = self.envs[i]
            before = env.cell.finished
            o, r, terminated, _, info = env.step(int(actions[i]))
            rewards[i] = r
            self.elapsed[i] = info["elapsed"]
            valid[i] = info["valid"]
            drops[i] = env.cell.finished - before
            self.since_reset[i] += 1
            if terminated:
                term[i] = True
                o, info = env.reset()
                self.since_reset[i] = 0
            elif self.reset_every and self.since_reset[i] >= self.reset_every:
                final[i] = o
                o, info = env.reset()
                self.since_reset[i] = 0
            self.obs[i] = o
            self.masks[i] = info["action_mask"]
        return rewards, term, valid, final, drops  # type: ignore[return-value]

    def state(self) -> bytes:
        """The environments in their last state, pickled: the simulator's state is Python objects, not data, so
        this goes only into the local training-resume file (:mod:`mpcbench.agents.checkpoint`), never a checkpoint."""
        return pickle.dumps((self.envs, self.obs, self.masks, self.since_reset))

    def restore(self, blob: bytes) -> None:
        """Continue from :meth:`state` (unpickles: only a blob of one's own training run)."""
        self.envs, self.obs, self.masks, self.since_reset = pickle.loads(blob)
        self.n = len(self.envs)
        self.elapsed = np.zeros(self.n, dtype=np.float64)


def policy_from_checkpoint(ck: Checkpoint, scenario: Scenario | str | None = None, strict: bool = False) -> NumpyPolicy:
    """The numpy policy of a checkpoint; checks that it fits the scenario's observation and action sizes."""
    if scenario is not None:
        sc = resolve_scenario(scenario)
        try:
            env = ModularProductionEnv(sc, **ck.env_kwargs)
        except TypeError as e:
            raise CheckpointError(f"checkpoint env_kwargs {ck.env_kwargs!r} are not options of the env ({e})") from None
        n_obs, n_act = env.observation_space.shape[0], env.action_space.n
        on = ck.scenario
        if (on.n_obs, on.n_actions) != (n_obs, n_act):
            raise CheckpointError(
                f"checkpoint trained on {on.name} ({on.n_obs} observations, {on.n_actions} actions) "
                f"does not fit {sc.name} ({n_obs}, {n_act})"
            )
        if strict and on.hash != sc.content_hash:
            raise CheckpointError(f"checkpoint trained on {on.name} ({on.hash}), not {sc.name} ({sc.content_hash})")
    return NumpyPolicy(ck.policy_params(), ck.activation, ck.obs_scale)


# -- training log: progress bar, per-environment learning curves, evaluations ----------------------------------------
@dataclass
class TrainResult:
    """What a training run returns (and ``mpcbench train --json`` prints)."""

    kind: str
    scenario: str
    seed: int
    checkpoint: str | None
    pph: float  # greedy, from the empty cell, after training
    actions: int  # environment steps used (invalid actions included)
    episodes: int  # updates (paper: episodes)
    wall_s: float  # training wall time including evaluations
    train_s: float  # training wall time without the periodic evaluations
    cpu_s: float  # training CPU time of this process without the evaluations (robust on a loaded machine)
    converged: bool  # the paper's convergence criterion was met (ppo-paper only)
    invalid_rate: float  # invalid actions / actions over the last update
    evals: list[tuple[int, float, float]] = field(default_factory=list)  # (actions, greedy PPH, training CPU s)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["evals"] = [list(e) for e in self.evals]
        return d


class TrainLog:
    """A progress display, one learning-curve CSV per environment and an evaluations CSV under ``out``.

    The display (with ``progress``) counts updates on stderr: a tqdm bar on a terminal, else a plain line
    every 10 s (:class:`mpcbench.progress.Progress`), with the mean reward, the invalid-action share and
    the last greedy PPH.

    Per environment (``curve_env{i}.csv``), one row per update: episode, actions (all environments so far),
    the trajectory's reward, its invalid actions, products dropped, deadlocks and simulated seconds (so
    ``3600 * products / sim_s`` is the throughput of the training trajectory, the paper's Fig. 5 measure,
    as opposed to the greedy PPH from the empty cell). ``evals.csv``: actions,
    episode, greedy PPH, training CPU seconds so far.
    """

    CURVE_FIELDS = ("episode", "actions", "reward", "steps", "invalid", "products", "deadlocks", "sim_s")

    def __init__(
        self,
        out: Path | None,
        n_envs: int,
        total: int,
        progress: bool,
        resume: bool = False,
        initial: int = 0,
        desc: str = "mpcbench train",
    ):
        self.out = out
        self.files: list[Any] = []
        self.writers: list[Any] = []
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            mode = "a" if resume else "w"
            for i in range(n_envs):
                p = out / f"curve_env{i}.csv"
                new = not (resume and p.exists())
                f = open(p, mode if not new else "w", newline="")  # noqa: SIM115
                w = csv.writer(f)
                if new:
                    w.writerow(self.CURVE_FIELDS)
                self.files.append(f)
                self.writers.append(w)
            p = out / "evals.csv"
            new = not (resume and p.exists())
            self.eval_file = open(p, "w" if new else "a", newline="")  # noqa: SIM115
            self.eval_writer = csv.writer(self.eval_file)
            if new:
                self.eval_writer.writerow(("actions", "episode", "pph", "train_cpu_s"))
            p = out / "updates.csv"
            self.stats_new = not (resume and p.exists())
            self.stats_file = open(p, "w" if self.stats_new else "a", newline="")  # noqa: SIM115
            self.stats_writer: Any = None
        self.bar = Progress(total, desc, "ep", initial=initial, enabled=progress) if progress else None
        self.pph: float | None = None

    def curve(self, episode: int, actions: int, rows: Sequence[Sequence[float]]) -> None:
        for w, row in zip(self.writers, rows, strict=False):
            w.writerow((episode, actions, *row))

    def evaluation(self, actions: int, episode: int, pph: float, cpu_s: float) -> None:
        self.pph = pph
        if self.out is not None:
            self.eval_writer.writerow((actions, episode, pph, round(cpu_s, 3)))
            self.eval_file.flush()

    def stats(self, row: dict[str, float]) -> None:
        """One row of per-update diagnostics (losses, entropy, approx-KL, ...) in ``updates.csv``."""
        if self.out is None:
            return
        if self.stats_writer is None:
            self.stats_writer = csv.DictWriter(self.stats_file, fieldnames=list(row))
            if self.stats_new:
                self.stats_writer.writeheader()
        self.stats_writer.writerow(row)

    def tick(self, n: int, mean_reward: float, invalid_rate: float) -> None:
        if self.bar is not None:
            pph = "-" if self.pph is None else f"{self.pph:.1f}"
            self.bar.update(n, f"reward {mean_reward:.1f}, invalid {100 * invalid_rate:.1f}%, greedy PPH {pph}")

    def close(self) -> None:
        for f in self.files:
            f.close()
        if self.out is not None:
            self.eval_file.close()
            self.stats_file.close()
        if self.bar is not None:
            self.bar.close()


def resolve_config(
    cls: type, config: Any, resume: str | os.PathLike[str] | None, seed: int, overrides: dict[str, Any]
) -> tuple[Any, Checkpoint | None, ResumeState | None, int]:
    """A run's config, checkpoint, training state and seed: a resumed run keeps its own config (overrides on top)
    and seed, and reads the checkpoint with the training-resume file next to it (:func:`.checkpoint.load_for_resume`)."""
    if resume is not None:
        ck, state = load_for_resume(resume)
        return config_from_dict(cls, {**ck.config, **overrides}), ck, state, ck.progress["seed"]
    cfg = config or cls()
    if overrides:
        cfg = config_from_dict(cls, {**asdict(cfg), **overrides})
    return cfg, None, None, seed


def config_from_dict(cls: type, d: dict[str, Any]) -> Any:
    """A Config dataclass from a dict, ignoring unknown keys (older or newer checkpoints)."""
    names = {f for f in cls.__dataclass_fields__}
    return cls(**{k: v for k, v in d.items() if k in names})
