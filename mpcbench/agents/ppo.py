"""Actor-critic PPO for modular production control, in one file (CleanRL style).

Every detail is here, top to bottom:

* ``Config``: all hyperparameters, one line of doc each.
* The networks: separate actor and critic MLPs (tanh), orthogonal init (gain sqrt(2), actor head 0.01,
  critic head 1), observations scaled to [0, 1] by the observation space's upper bounds.
* Seeds: ``train(scenario, seeds)`` trains every seed at once (:mod:`.harness`): the S seeds' networks are
  stacked weights (one batched call per layer for all of them, :mod:`.stacked`), each seed with its own
  environments, random streams, optimizer state, curves and checkpoint; every tensor below has a leading seed
  dimension S, and every seed computes exactly what it computes alone.
* Rollout: ``n_envs`` environments per seed in one vector env (:class:`mpcbench.vector.ModularProductionVectorEnv`),
  ``rollout`` steps each, continuing from their last state. The actor runs in numpy during the rollout (a batch
  forward costs ~15 us, torch ~130 us); invalid actions get a logit of -1e9, so they are never sampled (masked
  logits, the mask is stored with the step).
* Ramp-up: by default every environment restarts from the empty cell every ``reset_every = 500`` of its
  steps (staggered), so the policy keeps seeing the ramp-up; without it, long training forgets how to fill
  the empty cell (the paper's observation; measured in experiments/README.md).
* Bootstrapping in a continuing task: the end of a rollout is not an end (GAE bootstraps from V(next obs));
  a periodic reset to the empty cell (``reset_every``) is a *truncation*: the step's reward gets
  ``gamma * V(final obs)`` and GAE stops there; a deadlocked cell is a *termination* whose value is
  ``deadlock_value`` (default: an invalid action forever, ``r_punish / (1 - gamma)``), because with the
  paper's negative rewards a value of 0 would make deadlocks look attractive.
* The observation: the paper's state plus two env option blocks, on by default since they solve the harder
  few-WPC cells and keep the paper sets at the optimum (docs/agents-ppo.md, "Harder cells"):
  ``extra_features`` builds every environment (training and evaluation) with the env's timing observation
  (per machine the remaining processing seconds, per AGV the carried product's next operation); the checkpoint
  records the env options (``Config.env_options()``, an :class:`~mpcbench.env_options.EnvOptions`), so
  ``load_agent`` and ``mpcbench.bench.evaluate`` rebuild the same observation.
  ``route_features`` adds the env's route observation the same way (per machine the next operation of the
  product at the head of its OB and in its slot: on a re-entrant route, which visit it is on).
  ``gamma_per_s`` discounts a step by ``gamma_per_s ** elapsed`` (its simulated seconds, semi-MDP) instead of
  ``gamma`` per action, so that the return ranks policies by products per hour rather than per action.
* The masks: ``ready_first`` and ``least_loaded_drops`` (off by default, on in ``LARGE_CELL``) build the envs
  with the env's narrowed action masks (an empty AGV only the ready pickups when there are any, a loaded one only
  its least loaded alternative machines), recorded in the checkpoint's env options like the observation options.
* GAE(lambda), advantage normalisation per minibatch, clipped surrogate, clipped value loss, entropy bonus,
  global grad-norm clipping, linear learning-rate annealing, approx-KL and clip fraction logged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn

from ..env import ModularProductionEnv
from ..env_options import EnvOptions
from ..scenario import Scenario, resolve_scenario
from .common import MASKED, NumpyPolicy, PolicyController, greedy_pphs, sample_gumbel_seeds
from .config import TrainConfig, param
from .harness import PolicyLayout, Run, TrainResult, seed_major, step_major
from .stacked import call_seed, clip_grad_norm_per_seed

KIND = "ppo"
# The defaults before the harder cells were solved (the paper's observation and bonus, CleanRL's clip): an
# ablation, train(..., **PAPER_OBSERVATION) or `--set extra_features=false --set route_features=false ...`
PAPER_OBSERVATION: dict[str, Any] = {"extra_features": False, "route_features": False, "r_bonus": 30.0, "clip": 0.2}
# Large cells with several AGVs: a step there lasts a few simulated seconds, so gamma = 0.99 per action
# looks ~100 decisions (~150 s on line-20-seed0) ahead, far less than a product's time in the cell; discounting
# by simulated seconds keeps the horizon at ~1000 s whatever the fleet. And the env's narrowed masks, as every
# rule chooses: an empty AGV gets only the ready pickups when there are any, a loaded one only the least loaded
# of its alternative machines. train(..., **LARGE_CELL) or `--set gamma_per_s=0.999 --set ready_first=true
# --set least_loaded_drops=true` (docs/agents-ppo.md, "At scale")
LARGE_CELL: dict[str, Any] = {"gamma_per_s": 0.999, "ready_first": True, "least_loaded_drops": True}


@dataclass
class Config(TrainConfig):
    """Hyperparameters of the actor-critic PPO (budget: 200 updates x 8 envs x 250 steps = 400,000 actions; the
    fields every agent has, with their defaults here, are :class:`~mpcbench.agents.config.TrainConfig`'s)."""

    minibatches: int = param(4, ">= 1")  # minibatches per pass (at most n_envs x rollout)
    anneal_lr: bool = True  # decay the step size linearly to 0 over the updates
    gamma: float = param(0.99, "(0, 1]")  # discount per action (1 needs a deadlock_value)
    gamma_per_s: float | None = param(None, "(0, 1]")  # semi-MDP: discount a step by gamma_per_s ** (its seconds)
    gae_lambda: float = param(0.95, "[0, 1]")  # GAE lambda
    clip_vloss: bool = True  # clip the value loss around the old values (same epsilon, in scaled units)
    norm_adv: bool = True  # normalise advantages per minibatch
    ent_coef: float = param(0.01, ">= 0")  # entropy bonus
    vf_coef: float = param(0.5, ">= 0")  # value loss weight
    max_grad_norm: float = param(0.5, "> 0")  # global gradient-norm clip (per seed)
    target_kl: float | None = param(None, "> 0")  # stop an update's epochs early when approx-KL exceeds this
    hidden: tuple[int, ...] = param((64, 64), "each >= 1")  # hidden layer widths of actor and critic (tanh)
    reward_scale: float = param(0.01, "> 0")  # rewards are multiplied by this before learning (values stay O(1))
    deadlock_value: float | None = param(
        None, "finite"
    )  # a deadlocked cell's value, raw reward; None: r_punish/(1-gamma)
    extra_features: bool = True  # observation + per machine remaining processing s, per AGV next op (env option)
    route_features: bool = True  # observation + per machine next op of the OB head and of the slot (env option)
    ready_first: bool = False  # mask: an empty AGV gets only the ready pickups when there are any (env option)
    least_loaded_drops: bool = False  # mask: a loaded AGV gets only its least loaded alternative machines (env option)

    def check(self) -> None:
        if self.minibatches > self.batch:
            raise self.refuse("minibatches", f"at most n_envs x rollout = {self.batch} (one action per minibatch)")
        if self.gamma == 1.0 and self.deadlock_value is None:
            raise self.refuse("gamma", "a value below 1, or a deadlock_value (r_punish / (1 - gamma) is infinite)")

    def env_options(self) -> EnvOptions:
        return EnvOptions(
            extra_features=self.extra_features,
            route_features=self.route_features,
            ready_first=self.ready_first,
            least_loaded_drops=self.least_loaded_drops,
        )


# -- networks ----------------------------------------------------------------------------------------------------------
def layer_init(layer: nn.Linear, std: float = float(np.sqrt(2)), bias: float = 0.0) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias)
    return layer


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, out_std: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    sizes = (n_in, *hidden)
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [layer_init(nn.Linear(a, b)), nn.Tanh()]
    layers.append(layer_init(nn.Linear(sizes[-1], n_out), std=out_std))
    return nn.Sequential(*layers)


class Agent(nn.Module):
    """One seed's actor and critic; :func:`mpcbench.agents.stacked.stack_modules` makes S of them one module
    (the methods below read dimensions from the end, so they serve both)."""

    def __init__(self, n_obs: int, n_actions: int, hidden: tuple[int, ...]):
        super().__init__()
        self.actor = mlp(n_obs, hidden, n_actions, out_std=0.01)
        self.critic = mlp(n_obs, hidden, 1, out_std=1.0)

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x).squeeze(-1)

    def masked_logits(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return torch.where(mask, self.actor(x), torch.full((), MASKED))


def numpy_actor(agent: nn.Module, obs_scale: np.ndarray, j: int | list[int] | None = None) -> NumpyPolicy:
    """The actor in numpy: every seed's (stacked), the ``j``-th seed's alone, or the seeds ``j`` (stacked)."""
    params = [p.detach() if j is None else p.detach()[j] for p in agent.actor.parameters()]
    return NumpyPolicy([p.numpy().copy() for p in params], "tanh", obs_scale)


def _sizes(sc: Scenario, options: EnvOptions) -> tuple[int, int, np.ndarray]:
    probe = ModularProductionEnv(sc, **options.env_kwargs())
    obs_scale = (1.0 / np.maximum(probe.observation_space.high, 1.0)).astype(np.float32)
    return probe.observation_space.shape[0], int(probe.action_space.n), obs_scale


def untrained(scenario: str | Scenario, seed: int = 0, config: Config | None = None) -> PolicyController:
    """The greedy controller of seed ``seed``'s network before any update (``mpcbench check --budget 0``)."""
    cfg = config or Config()
    sc, opts = resolve_scenario(scenario), cfg.env_options()
    n_obs, n_act, obs_scale = _sizes(sc, opts)
    torch.manual_seed(seed)
    agent = Agent(n_obs, n_act, cfg.hidden)
    return PolicyController(numpy_actor(agent, obs_scale), name=f"{KIND} (untrained)", env_options=opts)


# -- training --------------------------------------------------------------------------------------------------------
def train(
    scenario: str | Scenario,
    seeds: Sequence[int] = (0,),
    config: Config | None = None,
    out: str | Path | None = None,
    resume: str | Path | Sequence[str | Path] | None = None,
    progress: bool = True,
    **overrides: Any,
) -> list[TrainResult]:
    """Train the actor-critic PPO on ``scenario``, every seed of ``seeds`` at once; write each seed's checkpoint
    (data: all that evaluating needs), training-resume file and learning curves to its folder under ``out``
    (:func:`mpcbench.agents.harness.seed_dirs`); ``resume``: checkpoints of one's own run, continued exactly."""
    sc = resolve_scenario(scenario)
    run = Run.start(KIND, Config, sc, seeds, config, out, resume, progress, overrides)
    cfg: Config = run.cfg
    opts = cfg.env_options()
    n_obs, n_act, obs_scale = _sizes(sc, opts)
    t_scale = torch.from_numpy(obs_scale)
    deadlock_value = cfg.deadlock_value if cfg.deadlock_value is not None else cfg.r_punish / (1 - cfg.gamma)
    agent = run.networks(lambda: Agent(n_obs, n_act, cfg.hidden))
    optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.lr, eps=1e-5)
    envs = run.environments(opts)
    layout = PolicyLayout(
        tuple(f"actor.{k}" for k, _ in agent.actor.named_parameters()), "tanh", obs_scale, n_obs, n_act
    )
    run.attach(agent, optimizer, envs, layout, lambda js: greedy_pphs(numpy_actor(agent, obs_scale, js), sc, opts))

    T, N = cfg.rollout, cfg.n_envs
    batch = T * N
    mb_size = batch // cfg.minibatches
    while run.active:
        update = run.next_update()
        if cfg.anneal_lr:
            optimizer.param_groups[0]["lr"] = cfg.lr * (1.0 - (update - 1.0) / cfg.episodes)
        S, rngs = run.n, run.active_rngs
        SN = S * N  # the columns of every buffer: seed s's environments are columns s*N .. s*N + N-1
        actor = numpy_actor(agent, obs_scale)
        obs_buf = np.zeros((T, SN, n_obs), dtype=np.float32)
        mask_buf = np.zeros((T, SN, n_act), dtype=bool)
        act_buf = np.zeros((T, SN), dtype=np.int64)
        rew_buf = np.zeros((T, SN), dtype=np.float64)
        done_buf = np.zeros((T, SN), dtype=np.float64)
        disc_buf = np.full((T, SN), cfg.gamma, dtype=np.float64)  # discount of each step (per action or per second)

        # 1. rollout: T steps in each of the S x N environments, masked sampling from the numpy actors
        truncations: list[tuple[int, int, np.ndarray]] = []  # (t, env, observation before the reset)
        invalid = np.zeros(SN, dtype=np.int64)
        products = np.zeros(SN, dtype=np.int64)
        sim_s = np.zeros(SN)  # simulated seconds of each trajectory (whole seconds)
        deadlocks = np.zeros(SN, dtype=np.int64)
        for t in range(T):
            obs_buf[t] = envs.observations
            mask = envs.masks > 0
            mask_buf[t] = mask
            logits = np.where(mask.reshape(S, N, n_act), actor.logits(obs_buf[t].reshape(S, N, n_obs)), MASKED)
            a = sample_gumbel_seeds(logits, rngs).reshape(SN)
            _, r, term, trunc, info = envs.step(a)
            act_buf[t], rew_buf[t] = a, r * cfg.reward_scale
            done_buf[t] = term
            if cfg.gamma_per_s is not None:
                disc_buf[t] = cfg.gamma_per_s ** info["elapsed"]
            rew_buf[t] += term * (disc_buf[t] * deadlock_value * cfg.reward_scale)  # terminal: a known value
            for i in np.flatnonzero(trunc):
                truncations.append((t, int(i), info["final_obs"][i]))
                done_buf[t, i] = 1.0
            invalid += ~info["valid"]
            products += info["dropped"]
            sim_s += info["elapsed"]
            deadlocks += term

        # 2. values, old log-probs, bootstrapped rewards at truncations, GAE
        b_obs = torch.from_numpy(seed_major(S, obs_buf)) * t_scale
        b_mask = torch.from_numpy(seed_major(S, mask_buf))
        b_act = torch.from_numpy(seed_major(S, act_buf))
        with torch.no_grad():
            b_logp_old = torch.log_softmax(agent.masked_logits(b_obs, b_mask), -1).gather(-1, b_act[..., None])[..., 0]
            values = step_major(agent.value(b_obs).numpy().astype(np.float64), T)
            last = torch.from_numpy(envs.observations.reshape(S, N, n_obs)) * t_scale
            last_value = agent.value(last).numpy().reshape(SN).astype(np.float64)
            for j in range(S):  # each seed's truncations (their number differs between seeds)
                mine = [(t, i, fo) for t, i, fo in truncations if i // N == j]
                if mine:
                    fo = torch.from_numpy(np.stack([f for _, _, f in mine])) * t_scale
                    v_final = call_seed(agent.critic, j, fo).squeeze(-1).numpy()
                    for (t, i, _), v in zip(mine, v_final, strict=True):
                        rew_buf[t, i] += disc_buf[t, i] * float(v)  # truncation is not termination: bootstrap
        advantages = np.zeros((T, SN), dtype=np.float64)
        last_gae = np.zeros(SN, dtype=np.float64)
        for t in range(T - 1, -1, -1):
            next_value = last_value if t == T - 1 else values[t + 1]
            nonterminal = 1.0 - done_buf[t]
            delta = rew_buf[t] + disc_buf[t] * next_value * nonterminal - values[t]
            last_gae = delta + disc_buf[t] * cfg.gae_lambda * nonterminal * last_gae
            advantages[t] = last_gae
        returns = advantages + values
        b_adv = torch.from_numpy(seed_major(S, advantages).astype(np.float32))
        b_ret = torch.from_numpy(seed_major(S, returns).astype(np.float32))
        b_val = torch.from_numpy(seed_major(S, values).astype(np.float32))

        # 3. PPO update: epochs x minibatches, each seed its own permutation and its own gradient-norm clip
        seed_rows = torch.arange(S)[:, None]
        clipfracs: list[list[float]] = []
        approx_kl = torch.zeros(S)
        pg_loss = v_loss = entropy_loss = torch.zeros(S)
        epoch_done = torch.zeros(S, dtype=torch.bool)  # target_kl reached: this seed's epochs are over
        for _ in range(cfg.epochs):
            perm = torch.stack([torch.randperm(batch, generator=g) for g in run.generators])
            for start in range(0, batch, mb_size):
                mb = perm[:, start : start + mb_size]
                logp_all = torch.log_softmax(agent.masked_logits(b_obs[seed_rows, mb], b_mask[seed_rows, mb]), -1)
                logp = logp_all.gather(-1, b_act[seed_rows, mb][..., None])[..., 0]
                logratio = logp - b_logp_old[seed_rows, mb]
                ratio = logratio.exp()
                with torch.no_grad():
                    approx_kl = ((ratio - 1) - logratio).mean(-1)
                    clipfracs.append(((ratio - 1.0).abs() > cfg.clip).float().mean(-1).tolist())
                mb_adv = b_adv[seed_rows, mb]
                if cfg.norm_adv:
                    mb_adv = (mb_adv - mb_adv.mean(-1, keepdim=True)) / (mb_adv.std(-1, keepdim=True) + 1e-8)
                pg = torch.max(-mb_adv * ratio, -mb_adv * torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip))
                pg_loss = pg.mean(-1)
                new_value = agent.value(b_obs[seed_rows, mb])
                ret, val = b_ret[seed_rows, mb], b_val[seed_rows, mb]
                if cfg.clip_vloss:
                    v_unclipped = (new_value - ret) ** 2
                    v_clipped = val + torch.clamp(new_value - val, -cfg.clip, cfg.clip)
                    v_loss = 0.5 * torch.max(v_unclipped, (v_clipped - ret) ** 2).mean(-1)
                else:
                    v_loss = 0.5 * ((new_value - ret) ** 2).mean(-1)
                p_all = logp_all.exp()
                entropy_loss = -(p_all * torch.where(p_all > 0, logp_all, torch.zeros(()))).sum(-1).mean(-1)
                loss = pg_loss - cfg.ent_coef * entropy_loss + cfg.vf_coef * v_loss
                optimizer.zero_grad()
                loss.sum().backward()  # each seed's weights get the gradient of its own loss
                clip_grad_norm_per_seed(list(agent.parameters()), cfg.max_grad_norm)
                if epoch_done.any():  # with target_kl: seeds whose epochs are over keep their weights
                    _freeze(agent, optimizer, epoch_done)
                else:
                    optimizer.step()
            if cfg.target_kl is not None:
                epoch_done |= approx_kl > cfg.target_kl
                if epoch_done.all():
                    break

        # 4. bookkeeping: each seed's learning curves and diagnostics (the run evaluates and checkpoints)
        traj = rew_buf.sum(axis=0) / cfg.reward_scale
        curves, stats, rewards, rates = [], [], [], []
        for j in range(S):
            cols = slice(j * N, (j + 1) * N)
            ret_j, val_j = np.ascontiguousarray(returns[:, cols]), np.ascontiguousarray(values[:, cols])
            var_y = float(np.var(ret_j))
            explained_var = float("nan") if var_y == 0 else 1.0 - float(np.var(ret_j - val_j)) / var_y
            inv, prod, dead = invalid[cols], products[cols], deadlocks[cols]
            curves.append(
                [(traj[i], T, invalid[i], products[i], deadlocks[i], int(sim_s[i])) for i in range(j * N, (j + 1) * N)]
            )
            stats.append({"episode": update, "actions": (run.states[run.active[j]].actions + batch),
                          "lr": optimizer.param_groups[0]["lr"], "pg_loss": pg_loss[j].item(),
                          "v_loss": v_loss[j].item(), "entropy": entropy_loss[j].item(),
                          "approx_kl": approx_kl[j].item(), "clipfrac": float(np.mean([c[j] for c in clipfracs])),
                          "explained_var": explained_var, "products": int(prod.sum()),
                          "deadlocks": int(dead.sum())})  # fmt: skip
            rewards.append(float(traj[cols].mean()))
            rates.append(float(inv.sum() / batch))
        run.end_update(batch, curves, stats, rewards, rates)
    return run.results()


def _freeze(agent: nn.Module, optimizer: torch.optim.Optimizer, done: torch.Tensor) -> None:
    """An optimizer step for the seeds whose epochs go on; the others keep their weights and Adam moments (their
    shared step count advances, so a batch with ``target_kl`` is not bit-identical to the seeds alone)."""
    params = list(agent.parameters())
    saved = [
        (p.data[done].clone(), {k: v[done].clone() for k, v in optimizer.state.get(p, {}).items() if v.dim()})
        for p in params
    ]
    optimizer.step()
    for p, (w, st) in zip(params, saved, strict=True):
        p.data[done] = w
        for k, v in st.items():
            optimizer.state[p][k][done] = v
