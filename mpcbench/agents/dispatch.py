"""``dispatch``: a size-agnostic per-action actor-critic PPO, in one file (CleanRL style; docs/agents-dispatch.md).

The flat observation grows with the cell, so ``ppo`` runs only on the cell it was trained on. This agent reads the
env's per-action feature block instead (``ModularProductionEnv(sc, action_features=True)``, docs/spec.md section
3.1): one row of :data:`mpcbench.action_features.FEATURES` per action and a context vector, both of fixed length.

* The network (:class:`DispatchNet`, pointer-network style): a shared MLP embeds every action's row; the cell is
  pooled as the mean and the max of the embeddings over the cell's actions plus the context vector, through one
  layer; a shared scorer maps (embedding, pooled cell) to one logit per action; masked softmax over the valid
  actions; the critic reads the pooled cell. No weight depends on the number of actions, so the same weights run
  on any cell of any size.
* Training: ``n_envs`` environments, each on a cell of the pool (one scenario, or the training cells of a family:
  ``family`` + ``train_seeds``; every restart draws a cell of the pool), actor-critic PPO with the per-second
  discount (``gamma_per_s ** elapsed``, as ``ppo``'s ``LARGE_CELL``), GAE, clipped surrogate, entropy bonus,
  truncation bootstrapping at the periodic restarts (``reset_every``).
* Warm start (``bc_decisions > 0``): behaviour cloning of each pool cell's best rule
  (:func:`mpcbench.agents.imitation.best_rule`) on its own decisions, the critic fitted to the rule's discounted
  returns, then PPO. Off by default.
* Model selection (``keep_best_every > 0``, one cell only): the greedy policy is scored on the training cell with
  the suite's protocol after the warm start and every ``keep_best_every`` updates, and the best of these
  evaluations is kept as the final checkpoint (as SB3's ``EvalCallback`` keeps its best model). It selects on
  the very cell it is scored on, so family training refuses it. Off by default.
* Play: the actor runs in numpy (:class:`NumpyDispatch`), greedy over the valid actions
  (:class:`DispatchController`); a checkpoint is data (format 2) whose ``env_kwargs`` turn the feature block on.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn as nn

from ..action_features import FEATURES_VERSION, N_CONTEXT, N_FEATURES
from ..env import ModularProductionEnv
from ..errors import CheckpointError
from ..scenario import Scenario, resolve_scenario
from .checkpoint import Checkpoint, save_checkpoint, scenario_info
from .common import MASKED, TrainLog, TrainResult, resolve_config, sample_gumbel

__all__ = ["KIND", "Config", "DispatchController", "DispatchNet", "NumpyDispatch", "family_pool", "train"]

KIND = "dispatch"
SUBNETS = ("embed", "pool", "score", "critic")


@dataclass
class Config:
    """Hyperparameters of the per-action PPO (budget: episodes x n_envs x rollout actions)."""

    episodes: int = 100  # number of updates (rollouts of n_envs x rollout actions)
    n_envs: int = 8  # parallel environments, each continuing from its last state
    rollout: int = 256  # steps per environment per update
    epochs: int = 4  # passes over each rollout
    minibatches: int = 8  # minibatches per pass
    lr: float = 3e-4  # Adam step size at the start
    anneal_lr: bool = True  # decay the step size linearly to 0 over the updates
    gamma_per_s: float = 0.999  # semi-MDP discount of a step: gamma_per_s ** (its simulated seconds)
    gae_lambda: float = 0.95  # GAE lambda
    clip: float = 0.1  # surrogate clipping epsilon
    norm_adv: bool = True  # normalise advantages per minibatch
    ent_coef: float = 0.003  # entropy bonus
    vf_coef: float = 0.5  # value loss weight
    max_grad_norm: float = 0.5  # global gradient-norm clip
    hidden: int = 64  # width of the embedding, pooling, scorer and critic layers (tanh)
    reward_scale: float = 0.01  # rewards are multiplied by this before learning
    r_bonus: float = 100.0  # reward for each product dropped at the sink
    r_punish: float = -100.0  # reward of an invalid action (never sampled: masked)
    deadlock_value: float | None = None  # value of a deadlocked cell, raw reward units; None: r_punish/(1-gamma_per_s)
    ready_first: bool = True  # mask: an empty AGV gets only the ready pickups when there are any (env option)
    least_loaded_drops: bool = False  # mask: a loaded AGV gets only its least loaded alternative machines (env option)
    reset_every: int = 1000  # restart each env from the empty cell (a new pool cell) every this many steps (0: never)
    bc_decisions: int = 0  # warm start: imitate this many decisions of each pool cell's best rule first (0: none)
    bc_epochs: int = 10  # passes over the imitation data
    bc_lr: float = 1e-3  # Adam step size of the imitation
    family: str = ""  # train on generated cells of this family (mpcbench.families) instead of the one scenario
    train_seeds: tuple[int, ...] = ()  # the family's training seeds (1..999; >= 1000 are for evaluation)
    eval_every: int = 0  # greedy PPH on the first pool cell every this many actions (0: only at the end)
    checkpoint_every: int = 20  # write the checkpoint every this many updates (and at the end)
    keep_best_every: int = 0  # one cell only: keep the best greedy PPH on it of the warm start and every N updates

    # options added later, left out of a record's key while they have this value (mpcbench.sweep.plan)
    HASH_NEUTRAL: ClassVar[dict[str, Any]] = {"keep_best_every": 0}

    def __post_init__(self) -> None:
        self.train_seeds = tuple(int(s) for s in self.train_seeds)


# -- the network -----------------------------------------------------------------------------------------------------
def _layer(n_in: int, n_out: int, std: float = float(np.sqrt(2))) -> nn.Linear:
    layer = nn.Linear(n_in, n_out)
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, 0.0)
    return layer


def _mlp(sizes: tuple[int, ...], out_std: float | None = None) -> nn.Sequential:
    """Linear layers with tanh between them; the last is followed by tanh too unless ``out_std`` (a head)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        last = i == len(sizes) - 2
        layers.append(_layer(a, b, out_std if (last and out_std is not None) else float(np.sqrt(2))))
        if not (last and out_std is not None):
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class DispatchNet(nn.Module):
    """Scores each action from its feature row and the pooled cell; the critic reads the pooled cell."""

    def __init__(self, n_features: int = N_FEATURES, n_context: int = N_CONTEXT, hidden: int = 64):
        super().__init__()
        h = hidden
        self.embed = _mlp((n_features, h, h))
        self.pool = _mlp((2 * h + n_context, h))
        self.score = _mlp((2 * h, h, 1), out_std=0.01)
        self.critic = _mlp((h, h, 1), out_std=1.0)

    def pooled(
        self, feats: torch.Tensor, ctx: torch.Tensor, present: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        e = self.embed(feats)  # (B, A, h)
        pm = present.unsqueeze(-1)
        mean = (e * pm).sum(1) / pm.sum(1).clamp(min=1)
        mx = torch.where(pm, e, torch.full((), -1.0)).max(1).values  # tanh outputs lie in [-1, 1]
        return e, self.pool(torch.cat([mean, mx, ctx], -1))

    def forward(
        self, feats: torch.Tensor, ctx: torch.Tensor, present: torch.Tensor, valid: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Masked logits (B, A) and values (B,)."""
        e, g = self.pooled(feats, ctx, present)
        logits = self.score(torch.cat([e, g.unsqueeze(1).expand_as(e)], -1)).squeeze(-1)
        return torch.where(valid, logits, torch.full((), MASKED)), self.critic(g).squeeze(-1)


def _np_mlp(x: np.ndarray, layers: list[tuple[np.ndarray, np.ndarray]], head: bool) -> np.ndarray:
    last = len(layers) - 1
    for i, (W, b) in enumerate(layers):
        x = x @ W + b
        if not (head and i == last):
            x = np.tanh(x)
    return x


class NumpyDispatch:
    """The network of :class:`DispatchNet` in numpy (play and rollouts), from its named weights."""

    def __init__(self, state: dict[str, np.ndarray]):
        def layers(name: str) -> list[tuple[np.ndarray, np.ndarray]]:
            idx = sorted({int(k.split(".")[1]) for k in state if k.startswith(name + ".")})
            return [
                (np.ascontiguousarray(state[f"{name}.{i}.weight"].T, np.float32), state[f"{name}.{i}.bias"])
                for i in idx
            ]

        self.embed, self.pool, self.score, self.critic = (layers(n) for n in SUBNETS)

    @classmethod
    def from_net(cls, net: DispatchNet) -> NumpyDispatch:
        return cls({k: v.detach().numpy().astype(np.float32) for k, v in net.state_dict().items()})

    def forward(self, feats: np.ndarray, ctx: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw logits (B, A) and values (B,) for a batch (rows padded; ``present`` marks the real actions)."""
        e = _np_mlp(feats, self.embed, head=False)
        pm = present[..., None]
        mean = (e * pm).sum(1) / np.maximum(pm.sum(1), 1)
        mx = np.where(pm, e, -1.0).max(1)
        g = _np_mlp(np.concatenate([mean, mx, ctx], -1), self.pool, head=False)
        ge = np.broadcast_to(g[:, None, :], e.shape)
        logits = _np_mlp(np.concatenate([e, ge], -1), self.score, head=True)[..., 0]
        return logits, _np_mlp(g, self.critic, head=True)[..., 0]


class DispatchController:
    """A trained dispatch policy as a controller of the suite (docs/spec.md section 7): greedy over the valid
    actions by default, sampling with ``greedy=False``. ``env_kwargs`` turn on the feature block it reads."""

    def __init__(
        self, policy: NumpyDispatch, greedy: bool = True, name: str = KIND, env_kwargs: dict[str, Any] | None = None
    ):
        self.policy = policy
        self.greedy = greedy
        self.name = name
        self.stochastic = not greedy
        self.env_kwargs = {"action_features": True, **(env_kwargs or {})}
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int | None) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observation: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        feats = observation["action_features"]
        logits, _ = self.policy.forward(feats[None], observation["context"][None], np.ones((1, len(feats)), bool))
        mask = np.asarray(info["action_mask"]) > 0
        logits = np.where(mask, logits[0], MASKED) if mask.any() else logits[0]
        if self.greedy:
            return int(np.argmax(logits))
        return int(sample_gumbel(logits[None], self.rng)[0])


def controller_from_checkpoint(ck: Checkpoint, greedy: bool = True, name: str = KIND) -> DispatchController:
    """The controller of a ``dispatch`` checkpoint (any cell: the weights do not depend on its size)."""
    version = ck.progress.get("features_version")
    if version != FEATURES_VERSION:
        raise CheckpointError(
            f"{name}: trained on action features version {version}, this suite computes version {FEATURES_VERSION}"
        )
    state = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in ck.state_dict.items()}
    return DispatchController(NumpyDispatch(state), greedy=greedy, name=name, env_kwargs=ck.env_kwargs)


# -- the pool of training cells --------------------------------------------------------------------------------------
def family_pool(family: str, seeds: tuple[int, ...]) -> list[Scenario]:
    """The generated cells of ``family`` for the training ``seeds`` (each in 1..999: seed 0 is the suite's bundled
    test cell and seeds from 1000 on are kept for evaluation)."""
    import tomllib

    from ..families import FAMILIES, generate
    from ..scenario import parse_scenario

    if family not in FAMILIES:
        raise ValueError(f"family {family!r}: expected one of {', '.join(FAMILIES)}")
    if not seeds:
        raise ValueError("train_seeds: expected at least one training seed in 1..999")
    bad = [s for s in seeds if not 1 <= s <= 999]
    if bad:
        raise ValueError(
            f"train_seeds {bad}: expected seeds in 1..999 (0 is the bundled test cell, >= 1000 are for evaluation)"
        )
    return [parse_scenario(tomllib.loads(generate(family, s)), file=f"{family}-seed{s}") for s in seeds]


class _Pool:
    """``n`` environments over a pool of cells, features padded to the pool's largest action count."""

    def __init__(self, cells: list[Scenario], n: int, seed: int, cfg: Config, env_kwargs: dict[str, Any]):
        self.cells, self.n, self.cfg, self.env_kwargs = cells, n, cfg, env_kwargs
        self.A = max(sc.n_locations for sc in cells)
        self.rng = np.random.default_rng(seed + 7919)
        self.cache: dict[tuple[int, int], ModularProductionEnv] = {}
        self.envs: list[ModularProductionEnv] = []
        self.feats = np.zeros((n, self.A, N_FEATURES), np.float32)
        self.ctx = np.zeros((n, N_CONTEXT), np.float32)
        self.present = np.zeros((n, self.A), bool)
        self.valid = np.zeros((n, self.A), bool)
        self.elapsed = np.zeros(n)
        self.since = [-(i * cfg.reset_every) // n for i in range(n)]
        for i in range(n):
            self.envs.append(self._env(i, i % len(cells)))
            self._put(i, *self.envs[i].reset(seed=seed * 1000 + i))

    def _env(self, i: int, c: int) -> ModularProductionEnv:
        key = (i, c)
        if key not in self.cache:
            cfg = self.cfg
            self.cache[key] = ModularProductionEnv(
                self.cells[c], r_bonus=cfg.r_bonus, r_punish=cfg.r_punish, **self.env_kwargs
            )
        return self.cache[key]

    def _put(self, i: int, obs: dict[str, np.ndarray], info: dict[str, Any]) -> None:
        a = len(obs["action_features"])
        self.feats[i] = 0.0
        self.feats[i, :a] = obs["action_features"]
        self.ctx[i] = obs["context"]
        self.present[i] = False
        self.present[i, :a] = True
        self.valid[i] = False
        self.valid[i, :a] = info["action_mask"] > 0

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[Any], np.ndarray]:
        """Rewards, terminations, final observations of truncations (features, context, present) and drops."""
        n = self.n
        rewards, term, drops = np.zeros(n), np.zeros(n, bool), np.zeros(n, np.int64)
        final: list[Any] = [None] * n
        for i in range(n):
            env = self.envs[i]
            before = env.cell.finished
            obs, r, terminated, _, info = env.step(int(actions[i]))
            rewards[i], self.elapsed[i], drops[i] = r, info["elapsed"], env.cell.finished - before
            self.since[i] += 1
            restart = terminated or (self.cfg.reset_every and self.since[i] >= self.cfg.reset_every)
            if restart:
                if not terminated:
                    self._put(i, obs, info)
                    final[i] = (self.feats[i].copy(), self.ctx[i].copy(), self.present[i].copy())
                term[i] = terminated
                self.envs[i] = env = self._env(i, int(self.rng.integers(len(self.cells))))
                obs, info = env.reset()
                self.since[i] = 0
            self._put(i, obs, info)
        return rewards, term, final, drops


# -- training --------------------------------------------------------------------------------------------------------
def _imitate(
    net: DispatchNet, cells: list[Scenario], cfg: Config, env_kwargs: dict[str, Any], log: TrainLog | None
) -> dict[str, Any]:
    """Behaviour cloning of each cell's best rule (cross-entropy on its decisions) and the critic on its returns."""
    from .imitation import best_rule, rule_decisions

    A = max(sc.n_locations for sc in cells)
    parts, rules = [], {}
    for sc in cells:
        rule, pph = best_rule(sc)
        rules[sc.name] = (rule, pph)
        d = rule_decisions(sc, rule, cfg.bc_decisions, env_kwargs, cfg.r_bonus)
        disc = cfg.gamma_per_s**d.elapsed
        ret = np.zeros(len(d.actions))
        acc = 0.0
        for t in range(len(ret) - 1, -1, -1):  # the rule's discounted return (cut at the end of the data)
            acc = d.rewards[t] * cfg.reward_scale + disc[t] * acc
            ret[t] = acc
        pad = A - d.features.shape[1]
        present = np.zeros((len(ret), A), bool)
        present[:, : d.features.shape[1]] = True
        parts.append((np.pad(d.features, ((0, 0), (0, pad), (0, 0))), d.context, present,
                      np.pad(d.valid, ((0, 0), (0, pad))), d.actions, ret))  # fmt: skip
    feats, ctx, present, valid, acts, ret = (torch.from_numpy(np.concatenate(x)) for x in zip(*parts, strict=True))
    ret = ret.float()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.bc_lr, eps=1e-5)
    n, mb = len(acts), 256
    for _ in range(cfg.bc_epochs):
        perm = torch.randperm(n)
        for s in range(0, n, mb):
            b = perm[s : s + mb]
            logits, v = net(feats[b], ctx[b], present[b], valid[b])
            loss = nn.functional.cross_entropy(logits, acts[b]) + cfg.vf_coef * ((v - ret[b]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
            opt.step()
    with torch.no_grad():
        logits, _ = net(feats, ctx, present, valid)
        agree = float((logits.argmax(-1) == acts).float().mean())
    return {"best_rules": {k: list(v) for k, v in rules.items()}, "bc_agreement": agree, "bc_decisions": n}


def greedy_pph(policy: NumpyDispatch, scenario: Scenario, env_kwargs: dict[str, Any]) -> float:
    """PPH of the greedy policy from the empty cell (docs/spec.md section 4, :func:`mpcbench.bench.evaluate`)."""
    from ..bench import evaluate

    return float(evaluate(DispatchController(policy, env_kwargs=env_kwargs), scenario).pph)


def train(
    scenario: str | Scenario | None,
    seed: int = 0,
    config: Config | None = None,
    out: str | Path | None = None,
    resume: str | Path | None = None,
    progress: bool = True,
    **overrides: Any,
) -> TrainResult:
    """Train the dispatch agent on ``scenario`` (or, with ``family`` and ``train_seeds``, on that family's cells);
    write ``out/checkpoint.pt`` (data: all that evaluating needs) and the learning curves when ``out``."""
    if resume is not None:
        raise ValueError("the dispatch agent does not resume a run: train again with the budget you want")
    t_start, c_start = time.perf_counter(), time.process_time()
    torch.set_num_threads(1)
    cfg, _, _, seed = resolve_config(Config, config, None, seed, overrides)
    if cfg.keep_best_every < 0:
        raise ValueError(f"keep_best_every {cfg.keep_best_every}: expected 0 (off) or a number of updates")
    if cfg.keep_best_every and cfg.family:
        raise ValueError("keep_best_every selects on the training cell itself: not for family training")
    cells = family_pool(cfg.family, cfg.train_seeds) if cfg.family else [resolve_scenario(scenario)]
    sc = cells[0]
    out_dir = Path(out) if out is not None else None
    deadlock_value = cfg.deadlock_value if cfg.deadlock_value is not None else cfg.r_punish / (1 - cfg.gamma_per_s)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env_kwargs: dict[str, Any] = {"action_features": True}
    env_kwargs.update({k: True for k in ("ready_first", "least_loaded_drops") if getattr(cfg, k)})
    net = DispatchNet(hidden=cfg.hidden)
    log = TrainLog(out_dir, cfg.n_envs, cfg.episodes, progress, desc="mpcbench train dispatch")
    info: dict[str, Any] = {"features_version": FEATURES_VERSION, "pool": [c.name for c in cells]}
    if cfg.bc_decisions > 0:
        info.update(_imitate(net, cells, cfg, env_kwargs, log))
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr, eps=1e-5)
    envs = _Pool(cells, cfg.n_envs, seed, cfg, env_kwargs)
    actor = NumpyDispatch.from_net(net)
    update = actions = 0
    evals: list[tuple[int, float, float]] = []
    eval_s = eval_cpu = 0.0
    # the best evaluation so far when keep_best_every: (pph, update, actions, weights); a tie keeps the earlier
    best: tuple[float, int, int, dict[str, torch.Tensor]] | None = None

    def evaluate_now() -> float:
        """Greedy PPH of the current actor on the training cell, logged; its time is kept out of the training's."""
        nonlocal eval_s, eval_cpu, best
        t0, c0 = time.perf_counter(), time.process_time()
        evals.append((actions, greedy_pph(actor, sc, env_kwargs), c0 - c_start - eval_cpu))
        log.evaluation(actions, update, evals[-1][1], evals[-1][2])
        pph = evals[-1][1]
        if cfg.keep_best_every and (best is None or pph > best[0]):
            best = (pph, update, actions, {k: v.detach().clone() for k, v in net.state_dict().items()})
        eval_s += time.perf_counter() - t0
        eval_cpu += time.process_time() - c0
        return pph

    def checkpoint() -> str | None:
        if out_dir is None:
            return None
        wall = time.perf_counter() - t_start
        keys = [k for k in net.state_dict() if k.split(".")[0] in SUBNETS]
        record = Checkpoint(
            kind=KIND, config=asdict(cfg), state_dict=net.state_dict(), policy_keys=keys, activation="tanh",
            obs_scale=None, scenario=scenario_info(sc, N_FEATURES, sc.n_locations), env_kwargs=env_kwargs,
            progress={"seed": seed, "episode": update, "actions": actions, "evals": evals, "converged": False,
                      "wall_s": wall, "train_s": wall - eval_s, "cpu_s": time.process_time() - c_start - eval_cpu,
                      "eval_cpu_s": eval_cpu, **info},
        )  # fmt: skip
        return str(save_checkpoint(out_dir / "checkpoint.pt", record))

    if cfg.keep_best_every:
        evaluate_now()  # the warm start (or the initial network) is a candidate too: update 0
    T, N, A = cfg.rollout, cfg.n_envs, envs.A
    batch = T * N
    mb_size = batch // cfg.minibatches
    f_buf = np.zeros((T, N, A, N_FEATURES), np.float32)
    c_buf = np.zeros((T, N, N_CONTEXT), np.float32)
    p_buf = np.zeros((T, N, A), bool)
    v_buf = np.zeros((T, N, A), bool)
    act_buf = np.zeros((T, N), np.int64)
    rew_buf = np.zeros((T, N))
    done_buf = np.zeros((T, N))
    disc_buf = np.zeros((T, N))
    while update < cfg.episodes:
        update += 1
        if cfg.anneal_lr:
            optimizer.param_groups[0]["lr"] = cfg.lr * (1.0 - (update - 1.0) / cfg.episodes)
        products = np.zeros(N, np.int64)
        sim_s = np.zeros(N)
        deadlocks = np.zeros(N, np.int64)
        for t in range(T):
            f_buf[t], c_buf[t], p_buf[t], v_buf[t] = envs.feats, envs.ctx, envs.present, envs.valid
            logits, _ = actor.forward(envs.feats, envs.ctx, envs.present)
            a = sample_gumbel(np.where(envs.valid, logits, MASKED), rng)
            r, term, final, drops = envs.step(a)
            act_buf[t], done_buf[t] = a, term
            disc_buf[t] = cfg.gamma_per_s**envs.elapsed
            rew_buf[t] = r * cfg.reward_scale + term * disc_buf[t] * deadlock_value * cfg.reward_scale
            for i, fo in enumerate(final):
                if fo is not None:  # a truncation, not an end: bootstrap from the value before the restart
                    _, v = actor.forward(fo[0][None], fo[1][None], fo[2][None])
                    rew_buf[t, i] += disc_buf[t, i] * float(v[0])
                    done_buf[t, i] = 1.0
            products += drops
            sim_s += envs.elapsed
            deadlocks += term
        actions += batch

        b_f = torch.from_numpy(f_buf.reshape(batch, A, N_FEATURES))
        b_c = torch.from_numpy(c_buf.reshape(batch, N_CONTEXT))
        b_p = torch.from_numpy(p_buf.reshape(batch, A))
        b_v = torch.from_numpy(v_buf.reshape(batch, A))
        b_a = torch.from_numpy(act_buf.reshape(-1))
        with torch.no_grad():
            logits, values_t = net(b_f, b_c, b_p, b_v)
            b_logp_old = torch.log_softmax(logits, -1).gather(1, b_a[:, None]).squeeze(1)
            values = values_t.numpy().reshape(T, N).astype(np.float64)
            _, last_v = actor.forward(envs.feats, envs.ctx, envs.present)
        adv = np.zeros((T, N))
        gae = np.zeros(N)
        for t in range(T - 1, -1, -1):
            nxt = last_v if t == T - 1 else values[t + 1]
            nonterm = 1.0 - done_buf[t]
            delta = rew_buf[t] + disc_buf[t] * nxt * nonterm - values[t]
            gae = delta + disc_buf[t] * cfg.gae_lambda * nonterm * gae
            adv[t] = gae
        ret = adv + values
        b_adv = torch.from_numpy(adv.reshape(-1).astype(np.float32))
        b_ret = torch.from_numpy(ret.reshape(-1).astype(np.float32))
        pg_loss = v_loss = ent = torch.zeros(())
        for _ in range(cfg.epochs):
            perm = torch.randperm(batch)
            for s in range(0, batch, mb_size):
                mb = perm[s : s + mb_size]
                logits, v = net(b_f[mb], b_c[mb], b_p[mb], b_v[mb])
                logp_all = torch.log_softmax(logits, -1)
                ratio = (logp_all.gather(1, b_a[mb, None]).squeeze(1) - b_logp_old[mb]).exp()
                mb_adv = b_adv[mb]
                if cfg.norm_adv:
                    mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                pg_loss = torch.max(-mb_adv * ratio, -mb_adv * torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip)).mean()
                v_loss = 0.5 * ((v - b_ret[mb]) ** 2).mean()
                p_all = logp_all.exp()
                ent = -(p_all * torch.where(p_all > 0, logp_all, torch.zeros(()))).sum(-1).mean()
                loss = pg_loss - cfg.ent_coef * ent + cfg.vf_coef * v_loss
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
                optimizer.step()
        actor = NumpyDispatch.from_net(net)

        traj = rew_buf.sum(axis=0) / cfg.reward_scale
        log.curve(update, actions, [(traj[i], T, 0, products[i], deadlocks[i], int(sim_s[i])) for i in range(N)])
        log.stats({"episode": update, "actions": actions, "pg_loss": pg_loss.item(), "v_loss": v_loss.item(),
                   "entropy": ent.item(), "products": int(products.sum()), "deadlocks": int(deadlocks.sum())})  # fmt: skip
        due = cfg.eval_every and actions // cfg.eval_every > (actions - batch) // cfg.eval_every
        if due or (cfg.keep_best_every and update % cfg.keep_best_every == 0):
            evaluate_now()
        log.tick(1, float(traj.mean()), 0.0)
        if out_dir is not None and cfg.checkpoint_every and update % cfg.checkpoint_every == 0:
            checkpoint()

    if not evals or evals[-1][0] != actions:
        evaluate_now()
    pph = evals[-1][1]
    if best is not None:  # model selection: the checkpoint holds the best evaluation's weights, not the last
        pph = best[0]
        net.load_state_dict(best[3])
        info["kept"] = {"update": best[1], "actions": best[2], "pph": best[0], "last_pph": evals[-1][1]}
        if progress:
            print(f"dispatch: kept update {best[1]} ({best[2]} actions), {best[0]:.2f} PPH on {sc.name}", flush=True)
    path = checkpoint()
    log.close()
    wall = time.perf_counter() - t_start
    cpu = time.process_time() - c_start - eval_cpu
    return TrainResult(KIND, sc.name, seed, path, pph, actions, update, wall, wall - eval_s, cpu, False, 0.0, evals)
