"""``dispatch``: a size-agnostic per-action actor-critic PPO, in one file (CleanRL style; docs/agents-dispatch.md).

The flat observation grows with the cell, so ``ppo`` runs only on the cell it was trained on. This agent reads the
env's per-action feature block instead (``ModularProductionEnv(sc, action_features=True)``, docs/spec.md section
3.1): one row of :data:`mpcbench.action_features.FEATURES` per action and a context vector, both of fixed length.

* The network (:class:`DispatchNet`, pointer-network style): a shared MLP embeds every action's row; the cell is
  pooled as the mean and the max of the embeddings over the cell's actions plus the context vector, through one
  layer; a shared scorer maps (embedding, pooled cell) to one logit per action; masked softmax over the valid
  actions; the critic reads the pooled cell. No weight depends on the number of actions, so the same weights run
  on any cell of any size.
* Seeds: ``train(scenario, seeds)`` trains every seed at once (:mod:`.harness`): stacked weights (:mod:`.stacked`),
  each seed with its own environments, random streams, optimizer state and checkpoint; every tensor below has a
  leading seed dimension, and a seed computes what it computes alone.
* Training: ``n_envs`` environments per seed, each on a cell of the pool (one scenario, or the training cells of a
  family: ``family`` + ``train_seeds``; every restart draws a cell of the pool from the seed's own generator:
  :class:`mpcbench.vector.ModularProductionVectorEnv` with a pool, the rows padded to the largest cell),
  actor-critic PPO with the per-second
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
  (:class:`DispatchController`); a checkpoint is data whose env options turn the feature block on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn

from ..action_features import FEATURES_VERSION, N_CONTEXT, N_FEATURES
from ..env_options import EnvOptions
from ..errors import CheckpointError
from ..scenario import Scenario, resolve_scenario
from .checkpoint import Checkpoint
from .common import MASKED, sample_gumbel, sample_gumbel_seeds
from .config import TrainConfig, param, redefault
from .harness import PolicyLayout, Run, TrainResult, config_from_dict, seed_major, step_major
from .stacked import call_seed, clip_grad_norm_per_seed, seed_state

__all__ = ["KIND", "Config", "DispatchController", "DispatchNet", "NumpyDispatch", "family_pool", "train"]

KIND = "dispatch"
SUBNETS = ("embed", "pool", "score", "critic")


@dataclass
class Config(TrainConfig):
    """Hyperparameters of the per-action PPO (budget: episodes x n_envs x rollout actions; the fields every agent
    has are :class:`~mpcbench.agents.config.TrainConfig`'s, with this agent's defaults here)."""

    episodes: int = redefault(TrainConfig, "episodes", 100)
    rollout: int = redefault(TrainConfig, "rollout", 256)
    lr: float = redefault(TrainConfig, "lr", 3e-4)
    clip: float = redefault(TrainConfig, "clip", 0.1)
    reset_every: int = redefault(
        TrainConfig, "reset_every", 1000
    )  # restart each env (a new pool cell) every this many steps
    eval_every: int = redefault(
        TrainConfig, "eval_every", 0
    )  # greedy PPH on the first pool cell every this many actions
    minibatches: int = param(8, ">= 1")  # minibatches per pass (at most n_envs x rollout)
    anneal_lr: bool = True  # decay the step size linearly to 0 over the updates
    gamma_per_s: float = param(0.999, "(0, 1)")  # semi-MDP discount of a step: gamma_per_s ** (its simulated seconds)
    gae_lambda: float = param(0.95, "[0, 1]")  # GAE lambda
    norm_adv: bool = True  # normalise advantages per minibatch
    ent_coef: float = param(0.003, ">= 0")  # entropy bonus
    vf_coef: float = param(0.5, ">= 0")  # value loss weight
    max_grad_norm: float = param(0.5, "> 0")  # global gradient-norm clip (per seed)
    hidden: int = param(64, ">= 1")  # width of the embedding, pooling, scorer and critic layers (tanh)
    reward_scale: float = param(0.01, "> 0")  # rewards are multiplied by this before learning
    deadlock_value: float | None = param(
        None, "finite"
    )  # a deadlocked cell's value, raw reward; None: r_punish/(1-gamma_per_s)
    ready_first: bool = True  # mask: an empty AGV gets only the ready pickups when there are any (env option)
    least_loaded_drops: bool = False  # mask: a loaded AGV gets only its least loaded alternative machines (env option)
    bc_decisions: int = param(
        0, ">= 0"
    )  # warm start: imitate this many decisions of each pool cell's best rule (0: none)
    bc_epochs: int = param(10, ">= 1")  # passes over the imitation data
    bc_lr: float = param(1e-3, "> 0")  # Adam step size of the imitation
    family: str = (
        ""  # train on generated cells of this family (mpcbench.families) instead of the one scenario (checked)
    )
    train_seeds: tuple[int, ...] = param(
        (), "each [1, 999] or empty"
    )  # the family's training seeds (>= 1000: evaluation)
    keep_best_every: int = param(
        0, ">= 0"
    )  # one cell only: keep the best greedy PPH of the warm start and every N updates

    def check(self) -> None:
        from ..families import FAMILIES

        if self.minibatches > self.batch:
            raise self.refuse("minibatches", f"at most n_envs x rollout = {self.batch} (one action per minibatch)")
        if self.family and self.family not in FAMILIES:
            raise self.refuse("family", f"'' (one scenario) or one of {', '.join(FAMILIES)}")
        if self.family and not self.train_seeds:
            raise self.refuse("train_seeds", "at least one training seed in 1..999 with a family")
        if self.keep_best_every and self.family:
            raise self.refuse("keep_best_every", "0 with a family (it selects on the training cell itself)")

    def env_options(self) -> EnvOptions:
        return EnvOptions(
            action_features=True, ready_first=self.ready_first, least_loaded_drops=self.least_loaded_drops
        )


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
    """Scores each action from its feature row and the pooled cell; the critic reads the pooled cell. Dimensions
    are read from the end, so S seeds' networks stacked (:func:`mpcbench.agents.stacked.stack_modules`) run
    the same code on inputs with a leading seed dimension."""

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
        e = self.embed(feats)  # (..., A, h)
        pm = present.unsqueeze(-1)
        mean = (e * pm).sum(-2) / pm.sum(-2).clamp(min=1)
        mx = torch.where(pm, e, torch.full((), -1.0)).max(-2).values  # tanh outputs lie in [-1, 1]
        return e, self.pool(torch.cat([mean, mx, ctx], -1))

    def forward(
        self, feats: torch.Tensor, ctx: torch.Tensor, present: torch.Tensor, valid: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Masked logits (..., A) and values (...)."""
        e, g = self.pooled(feats, ctx, present)
        logits = self.score(torch.cat([e, g.unsqueeze(-2).expand_as(e)], -1)).squeeze(-1)
        return torch.where(valid, logits, torch.full((), MASKED)), self.critic(g).squeeze(-1)


def _np_mlp(x: np.ndarray, layers: list[tuple[np.ndarray, np.ndarray]], head: bool, stacked: bool) -> np.ndarray:
    last = len(layers) - 1
    for i, (W, b) in enumerate(layers):
        if stacked:  # W (S, in, out), b (S, out): broadcast over the batch dimensions of x (S, ..., in)
            W = W.reshape(W.shape[0], *([1] * (x.ndim - 3)), *W.shape[1:])
            b = b.reshape(b.shape[0], *([1] * (x.ndim - 2)), b.shape[-1])
        x = x @ W + b
        if not (head and i == last):
            x = np.tanh(x)
    return x


class NumpyDispatch:
    """The network of :class:`DispatchNet` in numpy (play and rollouts), from its named weights; stacked weights
    (a leading seed dimension, ``stacked=True``) serve S seeds at once, inputs with a leading seed dimension too."""

    def __init__(self, state: dict[str, np.ndarray], stacked: bool = False):
        self.stacked = stacked

        def layers(name: str) -> list[tuple[np.ndarray, np.ndarray]]:
            idx = sorted({int(k.split(".")[1]) for k in state if k.startswith(name + ".")})
            return [
                (
                    np.ascontiguousarray(np.swapaxes(state[f"{name}.{i}.weight"], -1, -2), np.float32),
                    state[f"{name}.{i}.bias"],
                )
                for i in idx
            ]

        self.embed, self.pool, self.score, self.critic = (layers(n) for n in SUBNETS)

    @classmethod
    def from_net(cls, net: nn.Module, j: int | list[int] | None = None) -> NumpyDispatch:
        """From a network: one seed's, every seed's of a stacked one (``j`` None), the ``j``-th seed's, or the
        seeds ``j`` (a list) of a stacked one."""
        sd = net.state_dict()
        stacked = sd["embed.0.weight"].dim() == 3 and not isinstance(j, int)
        take = (lambda v: v) if j is None else (lambda v: v[j])
        return cls({k: take(v.detach()).numpy().astype(np.float32) for k, v in sd.items()}, stacked)

    def forward(self, feats: np.ndarray, ctx: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw logits (..., A) and values (...) for a batch (rows padded; ``present`` marks the real actions)."""
        st = self.stacked
        e = _np_mlp(feats, self.embed, False, st)
        pm = present[..., None]
        mean = (e * pm).sum(-2) / np.maximum(pm.sum(-2), 1)
        mx = np.where(pm, e, -1.0).max(-2)
        g = _np_mlp(np.concatenate([mean, mx, ctx], -1), self.pool, False, st)
        ge = np.broadcast_to(g[..., None, :], e.shape)
        logits = _np_mlp(np.concatenate([e, ge], -1), self.score, True, st)[..., 0]
        return logits, _np_mlp(g, self.critic, True, st)[..., 0]


class DispatchController:
    """A trained dispatch policy as a controller of the suite (docs/spec.md section 7): greedy over the valid
    actions by default, sampling with ``greedy=False``. ``env_options`` turn on the feature block it reads."""

    def __init__(
        self, policy: NumpyDispatch, greedy: bool = True, name: str = KIND, env_options: EnvOptions | None = None
    ):
        self.policy = policy
        self.greedy = greedy
        self.name = name
        self.stochastic = not greedy
        opts = env_options or EnvOptions(action_features=True)
        if not opts.action_features:
            raise CheckpointError(f"{name}: the dispatch policy reads the per-action features (action_features)")
        self.env_options = opts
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
    return DispatchController(NumpyDispatch(state), greedy=greedy, name=name, env_options=ck.env_options)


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


# -- training --------------------------------------------------------------------------------------------------------
def _imitate(net: nn.Module, cells: list[Scenario], cfg: Config, run: Run) -> dict[str, Any]:
    """Behaviour cloning of each cell's best rule (cross-entropy on its decisions) and the critic on its returns,
    for every seed's network at once (the rules' decisions are the same for all seeds: made once)."""
    from .imitation import best_rule, rule_decisions

    opts = cfg.env_options()
    A = max(sc.n_locations for sc in cells)
    parts, rules = [], {}
    for sc in cells:
        rule, pph = best_rule(sc)
        rules[sc.name] = (rule, pph)
        d = rule_decisions(sc, rule, cfg.bc_decisions, opts, cfg.r_bonus)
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
    n, mb, S = len(acts), 256, run.n
    for _ in range(cfg.bc_epochs):
        perm = torch.stack([torch.randperm(n, generator=g) for g in run.generators])
        for s in range(0, n, mb):
            b = perm[:, s : s + mb]
            logits, v = net(feats[b], ctx[b], present[b], valid[b])
            ce = torch.stack([nn.functional.cross_entropy(logits[j], acts[b[j]]) for j in range(S)])
            loss = ce + cfg.vf_coef * ((v - ret[b]) ** 2).mean(-1)
            opt.zero_grad()
            loss.sum().backward()
            clip_grad_norm_per_seed(list(net.parameters()), cfg.max_grad_norm)
            opt.step()
    agree = []
    with torch.no_grad():
        for j in range(S):
            logits, _ = call_seed(net, j, feats, ctx, present, valid)
            agree.append(float((logits.argmax(-1) == acts).float().mean()))
    return {"best_rules": {k: list(v) for k, v in rules.items()}, "bc_agreement": agree, "bc_decisions": n}


def greedy_pph(policy: NumpyDispatch, scenario: Scenario, options: EnvOptions) -> float:
    """PPH of the greedy policy from the empty cell (docs/spec.md section 4, :func:`mpcbench.bench.evaluate`)."""
    from ..bench import evaluate

    return float(evaluate(DispatchController(policy, env_options=options), scenario).pph)


def greedy_pphs(net: nn.Module, js: list[int], scenario: Scenario, options: EnvOptions) -> list[float]:
    """:func:`greedy_pph` of the seeds ``js`` of a stacked network, all at once: every run of every seed (one on
    a deterministic cell, one per evaluation seed on a stochastic one, :func:`mpcbench.bench.default_seeds`) in
    lockstep, one batched forward per decision (:func:`mpcbench.bench.greedy_means`, a run on a deterministic
    cell stopped where its state repeats and its end computed); each run, and each seed's PPH (the mean over its
    runs), are those :func:`greedy_pph` gives it alone."""
    from ..bench import default_seeds, greedy_means

    E = len(default_seeds(not scenario.deterministic))
    policy = NumpyDispatch.from_net(net, [j for j in js for _ in range(E)])  # run i * E + e: seed js[i]

    def decide(obs: Sequence[dict[str, np.ndarray]], mask_batch: np.ndarray) -> np.ndarray:
        feats = np.stack([o["action_features"] for o in obs])[:, None]
        ctx = np.stack([o["context"] for o in obs])[:, None]
        logits, _ = policy.forward(feats, ctx, np.ones(feats.shape[:3], bool))
        logits = logits[:, 0]
        masks = mask_batch > 0
        return np.argmax(np.where(masks | ~masks.any(1, keepdims=True), logits, MASKED), axis=-1)

    return greedy_means(decide, scenario, len(js), options)


def untrained(scenario: str | Scenario, seed: int = 0, config: Config | None = None) -> DispatchController:
    """The greedy controller of seed ``seed``'s network before any update (and without the warm start)."""
    cfg = config or Config()
    torch.manual_seed(seed)
    net = DispatchNet(hidden=cfg.hidden)
    return DispatchController(NumpyDispatch.from_net(net), name=f"{KIND} (untrained)", env_options=cfg.env_options())


def train(
    scenario: str | Scenario | None,
    seeds: Sequence[int] = (0,),
    config: Config | None = None,
    out: str | Path | None = None,
    resume: str | Path | Sequence[str | Path] | None = None,
    progress: bool = True,
    **overrides: Any,
) -> list[TrainResult]:
    """Train the dispatch agent on ``scenario`` (or, with ``family`` and ``train_seeds``, on that family's cells),
    every seed of ``seeds`` at once; write each seed's checkpoint (data: all that evaluating needs) and learning
    curves to its folder under ``out`` (:func:`mpcbench.agents.harness.seed_dirs`)."""
    if resume is not None:
        raise ValueError("the dispatch agent does not resume a run: train again with the budget you want")
    checked = config_from_dict(Config, {**asdict(config or Config()), **overrides})  # before anything is read
    cells = family_pool(checked.family, checked.train_seeds) if checked.family else [resolve_scenario(scenario)]
    sc = cells[0]
    run = Run.start(KIND, Config, sc, seeds, config, out, None, progress, overrides)
    cfg: Config = run.cfg
    opts = cfg.env_options()
    deadlock_value = cfg.deadlock_value if cfg.deadlock_value is not None else cfg.r_punish / (1 - cfg.gamma_per_s)
    net = run.networks(lambda: DispatchNet(hidden=cfg.hidden))
    info: dict[str, Any] = {"features_version": FEATURES_VERSION, "pool": [c.name for c in cells]}
    warm: dict[str, Any] = _imitate(net, cells, cfg, run) if cfg.bc_decisions > 0 else {}
    for j, k in enumerate(run.active):
        own = {**warm, "bc_agreement": warm["bc_agreement"][j]} if warm else {}
        run.states[k].info.update({**info, **own})
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr, eps=1e-5)
    envs = run.environments(opts, cells if cfg.family else None)
    # the best evaluation so far of each seed when keep_best_every: (pph, update, actions, weights); ties keep the first
    best: list[tuple[float, int, int, dict[str, torch.Tensor]] | None] = [None] * run.n

    def evaluate(js: list[int]) -> list[float]:
        pphs = greedy_pphs(net, js, sc, opts)
        for j, pph in zip(js, pphs, strict=True):
            st = run.states[run.active[j]]
            if cfg.keep_best_every and (best[j] is None or pph > best[j][0]):  # type: ignore[index]
                best[j] = (pph, st.episode, st.actions, seed_state(net, j))
        return pphs

    def final(j: int) -> tuple[dict[str, torch.Tensor], float] | None:
        chosen = best[j]
        if chosen is None:  # no model selection: the last weights
            return None
        st = run.states[run.active[j]]
        st.info["kept"] = {"update": chosen[1], "actions": chosen[2], "pph": chosen[0], "last_pph": st.evals[-1][1]}
        if progress:
            print(
                f"dispatch: kept update {chosen[1]} ({chosen[2]} actions), {chosen[0]:.2f} PPH on {sc.name}", flush=True
            )
        return chosen[3], chosen[0]

    keys = tuple(k for k in net.state_dict() if k.split(".")[0] in SUBNETS)
    run.attach(net, optimizer, envs, PolicyLayout(keys, "tanh", None, N_FEATURES, sc.n_locations), evaluate, final,
               resumable=False)  # fmt: skip
    if cfg.keep_best_every:
        run.evaluations(list(range(run.n)))  # the warm start (or the initial network) is a candidate too: update 0
    T, N, A = cfg.rollout, cfg.n_envs, envs.n_actions
    batch = T * N
    mb_size = batch // cfg.minibatches
    while run.active:
        update = run.next_update()
        if cfg.anneal_lr:
            optimizer.param_groups[0]["lr"] = cfg.lr * (1.0 - (update - 1.0) / cfg.episodes)
        S, rngs = run.n, run.active_rngs
        SN = S * N  # the columns of every buffer: seed s's environments are columns s*N .. s*N + N-1
        actor = NumpyDispatch.from_net(net)
        seed_actors: dict[int, NumpyDispatch] = {}  # one seed's own network, for its truncations' final values
        f_buf = np.zeros((T, SN, A, N_FEATURES), np.float32)
        c_buf = np.zeros((T, SN, N_CONTEXT), np.float32)
        p_buf = np.zeros((T, SN, A), bool)
        v_buf = np.zeros((T, SN, A), bool)
        act_buf = np.zeros((T, SN), np.int64)
        rew_buf = np.zeros((T, SN))
        done_buf = np.zeros((T, SN))
        disc_buf = np.zeros((T, SN))
        products = np.zeros(SN, np.int64)
        sim_s = np.zeros(SN)
        deadlocks = np.zeros(SN, np.int64)
        obs = envs.observations
        for t in range(T):
            f_buf[t], c_buf[t], p_buf[t], v_buf[t] = obs["action_features"], obs["context"], obs["present"], envs.masks
            logits, _ = actor.forward(
                f_buf[t].reshape(S, N, A, -1), c_buf[t].reshape(S, N, -1), p_buf[t].reshape(S, N, A)
            )
            a = sample_gumbel_seeds(np.where(v_buf[t].reshape(S, N, A), logits, MASKED), rngs).reshape(SN)
            _, r, term, trunc, info_t = envs.step(a)
            act_buf[t], done_buf[t] = a, term
            disc_buf[t] = cfg.gamma_per_s ** info_t["elapsed"]
            rew_buf[t] = r * cfg.reward_scale + term * disc_buf[t] * deadlock_value * cfg.reward_scale
            for i in np.flatnonzero(trunc):  # a truncation, not an end: bootstrap from the value before the restart
                j = int(i) // N
                if j not in seed_actors:
                    seed_actors[j] = NumpyDispatch.from_net(net, j)
                fo = info_t["final_obs"][i]
                f, c, pr = fo["action_features"][None], fo["context"][None], fo["present"][None] > 0
                _, v = seed_actors[j].forward(f, c, pr)
                rew_buf[t, i] += disc_buf[t, i] * float(v[0])
                done_buf[t, i] = 1.0
            products += info_t["dropped"]
            sim_s += info_t["elapsed"]
            deadlocks += term

        b_f = torch.from_numpy(seed_major(S, f_buf))
        b_c = torch.from_numpy(seed_major(S, c_buf))
        b_p = torch.from_numpy(seed_major(S, p_buf))
        b_v = torch.from_numpy(seed_major(S, v_buf))
        b_a = torch.from_numpy(seed_major(S, act_buf))
        with torch.no_grad():
            logits_t, values_t = net(b_f, b_c, b_p, b_v)
            b_logp_old = torch.log_softmax(logits_t, -1).gather(-1, b_a[..., None])[..., 0]
            values = step_major(values_t.numpy().astype(np.float64), T)
            _, last_v = actor.forward(obs["action_features"].reshape(S, N, A, -1), obs["context"].reshape(S, N, -1),
                                      obs["present"].reshape(S, N, A) > 0)  # fmt: skip
            last_v = last_v.reshape(SN)
        adv = np.zeros((T, SN))
        gae = np.zeros(SN)
        for t in range(T - 1, -1, -1):
            nxt = last_v if t == T - 1 else values[t + 1]
            nonterm = 1.0 - done_buf[t]
            delta = rew_buf[t] + disc_buf[t] * nxt * nonterm - values[t]
            gae = delta + disc_buf[t] * cfg.gae_lambda * nonterm * gae
            adv[t] = gae
        ret = adv + values
        b_adv = torch.from_numpy(seed_major(S, adv).astype(np.float32))
        b_ret = torch.from_numpy(seed_major(S, ret).astype(np.float32))
        rows = torch.arange(S)[:, None]
        pg_loss = v_loss = ent = torch.zeros(S)
        for _ in range(cfg.epochs):
            perm = torch.stack([torch.randperm(batch, generator=g) for g in run.generators])
            for s in range(0, batch, mb_size):
                mb = perm[:, s : s + mb_size]
                logits_t, v = net(b_f[rows, mb], b_c[rows, mb], b_p[rows, mb], b_v[rows, mb])
                logp_all = torch.log_softmax(logits_t, -1)
                ratio = (logp_all.gather(-1, b_a[rows, mb][..., None])[..., 0] - b_logp_old[rows, mb]).exp()
                mb_adv = b_adv[rows, mb]
                if cfg.norm_adv:
                    mb_adv = (mb_adv - mb_adv.mean(-1, keepdim=True)) / (mb_adv.std(-1, keepdim=True) + 1e-8)
                pg = torch.max(-mb_adv * ratio, -mb_adv * torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip))
                pg_loss = pg.mean(-1)
                v_loss = 0.5 * ((v - b_ret[rows, mb]) ** 2).mean(-1)
                p_all = logp_all.exp()
                ent = -(p_all * torch.where(p_all > 0, logp_all, torch.zeros(()))).sum(-1).mean(-1)
                loss = pg_loss - cfg.ent_coef * ent + cfg.vf_coef * v_loss
                optimizer.zero_grad()
                loss.sum().backward()  # each seed's weights get the gradient of its own loss
                clip_grad_norm_per_seed(list(net.parameters()), cfg.max_grad_norm)
                optimizer.step()

        traj = rew_buf.sum(axis=0) / cfg.reward_scale
        curves, stats, rewards = [], [], []
        for j in range(S):
            st, cols = run.states[run.active[j]], slice(j * N, (j + 1) * N)
            curves.append(
                [(traj[i], T, 0, products[i], deadlocks[i], int(sim_s[i])) for i in range(j * N, (j + 1) * N)]
            )
            stats.append({"episode": update, "actions": st.actions + batch, "pg_loss": pg_loss[j].item(),
                          "v_loss": v_loss[j].item(), "entropy": ent[j].item(), "products": int(products[cols].sum()),
                          "deadlocks": int(deadlocks[cols].sum())})  # fmt: skip
            rewards.append(float(traj[cols].mean()))
        keep_best_due = bool(cfg.keep_best_every) and update % cfg.keep_best_every == 0
        run.end_update(batch, curves, stats, rewards, [0.0] * S, evaluate_now=keep_best_due)
    return run.results()
