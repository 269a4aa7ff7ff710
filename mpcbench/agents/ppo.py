"""Actor-critic PPO for modular production control, in one file (CleanRL style).

Every detail is here, top to bottom:

* ``Config``: all hyperparameters, one line of doc each.
* The networks: separate actor and critic MLPs (tanh), orthogonal init (gain sqrt(2), actor head 0.01,
  critic head 1), observations scaled to [0, 1] by the observation space's upper bounds.
* Rollout: ``n_envs`` environments in one in-process loop, ``rollout`` steps each, continuing from their last
  state. The actor runs in numpy during the rollout (a batch forward costs ~15 us, torch ~130 us); invalid
  actions get a logit of -1e9, so they are never sampled (masked logits, the mask is stored with the step).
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
  records it (``env_kwargs``), so ``load_agent`` and ``mpcbench.bench.evaluate`` rebuild the same observation.
  ``route_features`` adds the env's route observation the same way (per machine the next operation of the
  product at the head of its OB and in its slot: on a re-entrant route, which visit it is on).
  ``gamma_per_s`` discounts a step by ``gamma_per_s ** elapsed`` (its simulated seconds, semi-MDP) instead of
  ``gamma`` per action, so that the return ranks policies by products per hour rather than per action.
* The masks: ``ready_first`` and ``least_loaded_drops`` (off by default, on in ``LARGE_CELL``) build the envs
  with the env's narrowed action masks (an empty AGV only the ready pickups when there are any, a loaded one only
  its least loaded alternative machines), recorded in the checkpoint's ``env_kwargs`` like the observation options.
* GAE(lambda), advantage normalisation per minibatch, clipped surrogate, clipped value loss, entropy bonus,
  global grad-norm clipping, linear learning-rate annealing, approx-KL and clip fraction logged.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn as nn

from ..env import ModularProductionEnv
from ..scenario import Scenario, resolve_scenario
from .checkpoint import Checkpoint, ResumeState, save_checkpoint, scenario_info
from .common import (
    MASKED,
    NumpyPolicy,
    TrainLog,
    TrainResult,
    VecEnv,
    greedy_pph,
    resolve_config,
    sample_gumbel,
)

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
class Config:
    """Hyperparameters of the actor-critic PPO (budget: 200 updates x 8 envs x 250 steps = 400,000 actions)."""

    episodes: int = 200  # number of updates (rollouts of n_envs x rollout actions)
    n_envs: int = 8  # parallel environments, each continuing from its last state
    rollout: int = 250  # steps per environment per update
    epochs: int = 4  # passes over each rollout
    minibatches: int = 4  # minibatches per pass
    lr: float = 1e-3  # Adam step size at the start
    anneal_lr: bool = True  # decay the step size linearly to 0 over the updates
    gamma: float = 0.99  # discount per action
    gamma_per_s: float | None = None  # semi-MDP: discount a step by gamma_per_s ** (its simulated seconds); None: gamma
    gae_lambda: float = 0.95  # GAE lambda
    clip: float = 0.05  # surrogate clipping epsilon (small: the policy settles later, docs/agents-ppo.md)
    clip_vloss: bool = True  # clip the value loss around the old values (same epsilon, in scaled units)
    norm_adv: bool = True  # normalise advantages per minibatch
    ent_coef: float = 0.01  # entropy bonus
    vf_coef: float = 0.5  # value loss weight
    max_grad_norm: float = 0.5  # global gradient-norm clip
    target_kl: float | None = None  # stop an update's epochs early when approx-KL exceeds this (None: never)
    hidden: tuple[int, ...] = (64, 64)  # hidden layer widths of actor and critic (tanh)
    reward_scale: float = 0.01  # rewards are multiplied by this before learning (values stay O(1))
    r_bonus: float = 100.0  # reward for each product dropped at the sink (the paper's Table 3: 30)
    r_punish: float = -100.0  # reward of an invalid action (never sampled here: masked)
    deadlock_value: float | None = None  # value of a deadlocked cell, raw reward units; None: r_punish/(1-gamma)
    extra_features: bool = True  # observation + per machine remaining processing s, per AGV next op (env option)
    route_features: bool = True  # observation + per machine next op of the OB head and of the slot (env option)
    ready_first: bool = False  # mask: an empty AGV gets only the ready pickups when there are any (env option)
    least_loaded_drops: bool = False  # mask: a loaded AGV gets only its least loaded alternative machines (env option)
    reset_every: int = 500  # restart each env from the empty cell every this many of its steps (0: never)
    eval_every: int = 20000  # greedy PPH from the empty cell every this many actions (0: only at the end)
    checkpoint_every: int = 20  # write the checkpoint every this many updates (and at the end)

    # options added after the reference run, left out of the records' key while at this value (their effect
    # is then nil, so the stored training records stay valid): mpcbench.sweep.agent_config_hash
    HASH_NEUTRAL: ClassVar[dict[str, Any]] = {"ready_first": False, "least_loaded_drops": False}

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)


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
    def __init__(self, n_obs: int, n_actions: int, hidden: tuple[int, ...]):
        super().__init__()
        self.actor = mlp(n_obs, hidden, n_actions, out_std=0.01)
        self.critic = mlp(n_obs, hidden, 1, out_std=1.0)

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x).squeeze(-1)

    def masked_logits(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return torch.where(mask, self.actor(x), torch.full((), MASKED))


def numpy_actor(agent: Agent, obs_scale: np.ndarray) -> NumpyPolicy:
    return NumpyPolicy([p.detach().numpy().copy() for p in agent.actor.parameters()], "tanh", obs_scale)


# -- training --------------------------------------------------------------------------------------------------------
def train(
    scenario: str | Scenario,
    seed: int = 0,
    config: Config | None = None,
    out: str | Path | None = None,
    resume: str | Path | None = None,
    progress: bool = True,
    **overrides: Any,
) -> TrainResult:
    """Train the actor-critic PPO on ``scenario``; write ``out/checkpoint.pt`` (data: all that evaluating needs),
    its training-resume file ``out/checkpoint.resume.pt`` and the learning curves when ``out``; ``resume``: a
    checkpoint of one's own run, continued exactly with the resume file next to it."""
    t_start = time.perf_counter()
    c_start = time.process_time()
    torch.set_num_threads(1)
    cfg, ck, state, seed = resolve_config(Config, config, resume, seed, overrides)
    sc = resolve_scenario(scenario)
    out_dir = Path(out) if out is not None else None
    deadlock_value = cfg.deadlock_value if cfg.deadlock_value is not None else cfg.r_punish / (1 - cfg.gamma)

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env_kwargs: dict[str, Any] = {
        k: True for k in ("extra_features", "route_features", "ready_first", "least_loaded_drops") if getattr(cfg, k)
    }
    envs = VecEnv(sc, cfg.n_envs, seed, cfg.r_bonus, cfg.r_punish, cfg.reset_every, env_kwargs)
    probe = ModularProductionEnv(sc, **env_kwargs)
    n_obs, n_act = probe.observation_space.shape[0], int(probe.action_space.n)
    obs_scale = (1.0 / np.maximum(probe.observation_space.high, 1.0)).astype(np.float32)
    t_scale = torch.from_numpy(obs_scale)
    agent = Agent(n_obs, n_act, cfg.hidden)
    optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.lr, eps=1e-5)

    update = actions = 0
    evals: list[tuple[int, float, float]] = []
    eval_s = eval_cpu = 0.0
    if ck is not None and state is not None:  # resume exactly where the checkpoint stopped
        state.restore(agent, optimizer, rng, envs, ck)
        p = ck.progress
        update, actions, evals = p["episode"], p["actions"], [tuple(e) for e in p["evals"]]
        t_start -= p["wall_s"]
        c_start -= p.get("cpu_s", 0.0)
        eval_s = p["wall_s"] - p["train_s"]
        eval_cpu = 0.0
    actor = numpy_actor(agent, obs_scale)
    log = TrainLog(out_dir, cfg.n_envs, cfg.episodes, progress, resume=ck is not None, initial=update)
    if evals:
        log.pph = evals[-1][1]

    def checkpoint() -> str | None:
        if out_dir is None:
            return None
        wall = time.perf_counter() - t_start
        record = Checkpoint(
            kind=KIND,
            config=asdict(cfg),
            state_dict=agent.state_dict(),
            policy_keys=[f"actor.{k}" for k, _ in agent.actor.named_parameters()],
            activation="tanh",
            obs_scale=obs_scale,
            scenario=scenario_info(sc, n_obs, n_act),
            env_kwargs=env_kwargs,
            progress={"seed": seed, "episode": update, "actions": actions, "evals": evals,
                      "converged": False, "wall_s": wall, "train_s": wall - eval_s,
                      "cpu_s": time.process_time() - c_start - eval_cpu},
        )  # fmt: skip
        training = ResumeState.capture(update, actions, optimizer, rng, envs)
        return str(save_checkpoint(out_dir / "checkpoint.pt", record, training))

    T, N = cfg.rollout, cfg.n_envs
    batch = T * N
    mb_size = batch // cfg.minibatches
    obs_buf = np.zeros((T, N, n_obs), dtype=np.float32)
    mask_buf = np.zeros((T, N, n_act), dtype=bool)
    act_buf = np.zeros((T, N), dtype=np.int64)
    rew_buf = np.zeros((T, N), dtype=np.float64)
    done_buf = np.zeros((T, N), dtype=np.float64)
    disc_buf = np.full((T, N), cfg.gamma, dtype=np.float64)  # discount of each step (per action or per second)
    invalid_rate = 0.0
    while update < cfg.episodes:
        update += 1
        if cfg.anneal_lr:
            optimizer.param_groups[0]["lr"] = cfg.lr * (1.0 - (update - 1.0) / cfg.episodes)

        # 1. rollout: T steps in each of the N environments, masked sampling from the numpy actor
        truncations: list[tuple[int, int, np.ndarray]] = []  # (t, env, observation before the reset)
        invalid = np.zeros(N, dtype=np.int64)
        products = np.zeros(N, dtype=np.int64)
        sim_s = np.zeros(N)  # simulated seconds of each trajectory (whole seconds)
        deadlocks = np.zeros(N, dtype=np.int64)
        for t in range(T):
            obs_buf[t] = envs.obs
            mask = envs.masks > 0
            mask_buf[t] = mask
            logits = np.where(mask, actor.logits(envs.obs), MASKED)
            a = sample_gumbel(logits, rng)
            r, term, valid, final, drops = envs.step(a)
            act_buf[t], rew_buf[t] = a, r * cfg.reward_scale
            done_buf[t] = term
            if cfg.gamma_per_s is not None:
                disc_buf[t] = cfg.gamma_per_s**envs.elapsed
            rew_buf[t] += term * (disc_buf[t] * deadlock_value * cfg.reward_scale)  # terminal: a known value
            for i, fo in enumerate(final):
                if fo is not None:
                    truncations.append((t, i, fo))
                    done_buf[t, i] = 1.0
            invalid += ~valid
            products += drops
            sim_s += envs.elapsed
            deadlocks += term
        actions += batch

        # 2. values, old log-probs, bootstrapped rewards at truncations, GAE
        b_obs = torch.from_numpy(obs_buf.reshape(batch, n_obs)) * t_scale
        b_mask = torch.from_numpy(mask_buf.reshape(batch, n_act))
        b_act = torch.from_numpy(act_buf.reshape(-1))
        with torch.no_grad():
            b_logp_old = torch.log_softmax(agent.masked_logits(b_obs, b_mask), -1).gather(1, b_act[:, None]).squeeze(1)
            values = agent.value(b_obs).numpy().reshape(T, N).astype(np.float64)
            last_value = agent.value(torch.from_numpy(envs.obs) * t_scale).numpy().astype(np.float64)
            if truncations:
                fo = torch.from_numpy(np.stack([f for _, _, f in truncations])) * t_scale
                v_final = agent.value(fo).numpy()
                for (t, i, _), v in zip(truncations, v_final, strict=True):
                    rew_buf[t, i] += disc_buf[t, i] * float(v)  # truncation is not termination: bootstrap
        advantages = np.zeros((T, N), dtype=np.float64)
        last_gae = np.zeros(N, dtype=np.float64)
        for t in range(T - 1, -1, -1):
            next_value = last_value if t == T - 1 else values[t + 1]
            nonterminal = 1.0 - done_buf[t]
            delta = rew_buf[t] + disc_buf[t] * next_value * nonterminal - values[t]
            last_gae = delta + disc_buf[t] * cfg.gae_lambda * nonterminal * last_gae
            advantages[t] = last_gae
        returns = advantages + values
        b_adv = torch.from_numpy(advantages.reshape(-1).astype(np.float32))
        b_ret = torch.from_numpy(returns.reshape(-1).astype(np.float32))
        b_val = torch.from_numpy(values.reshape(-1).astype(np.float32))

        # 3. PPO update: epochs x minibatches
        clipfracs: list[float] = []
        approx_kl = torch.zeros(())
        pg_loss = v_loss = entropy_loss = torch.zeros(())
        for _ in range(cfg.epochs):
            perm = torch.randperm(batch)
            for start in range(0, batch, mb_size):
                mb = perm[start : start + mb_size]
                logp_all = torch.log_softmax(agent.masked_logits(b_obs[mb], b_mask[mb]), -1)
                logp = logp_all.gather(1, b_act[mb, None]).squeeze(1)
                logratio = logp - b_logp_old[mb]
                ratio = logratio.exp()
                with torch.no_grad():
                    approx_kl = ((ratio - 1) - logratio).mean()
                    clipfracs.append(((ratio - 1.0).abs() > cfg.clip).float().mean().item())
                mb_adv = b_adv[mb]
                if cfg.norm_adv:
                    mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                pg_loss = torch.max(-mb_adv * ratio, -mb_adv * torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip)).mean()
                new_value = agent.value(b_obs[mb])
                if cfg.clip_vloss:
                    v_unclipped = (new_value - b_ret[mb]) ** 2
                    v_clipped = b_val[mb] + torch.clamp(new_value - b_val[mb], -cfg.clip, cfg.clip)
                    v_loss = 0.5 * torch.max(v_unclipped, (v_clipped - b_ret[mb]) ** 2).mean()
                else:
                    v_loss = 0.5 * ((new_value - b_ret[mb]) ** 2).mean()
                p_all = logp_all.exp()
                entropy_loss = -(p_all * torch.where(p_all > 0, logp_all, torch.zeros(()))).sum(-1).mean()
                loss = pg_loss - cfg.ent_coef * entropy_loss + cfg.vf_coef * v_loss
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), cfg.max_grad_norm)
                optimizer.step()
            if cfg.target_kl is not None and approx_kl.item() > cfg.target_kl:
                break
        actor = numpy_actor(agent, obs_scale)

        # 4. bookkeeping: learning curves, diagnostics, evaluation, checkpoint
        var_y = float(np.var(returns))
        explained_var = float("nan") if var_y == 0 else 1.0 - float(np.var(returns - values)) / var_y
        traj = rew_buf.sum(axis=0) / cfg.reward_scale
        invalid_rate = float(invalid.sum() / batch)
        log.curve(
            update, actions, [(traj[i], T, invalid[i], products[i], deadlocks[i], int(sim_s[i])) for i in range(N)]
        )
        log.stats({"episode": update, "actions": actions, "lr": optimizer.param_groups[0]["lr"],
                   "pg_loss": pg_loss.item(), "v_loss": v_loss.item(), "entropy": entropy_loss.item(),
                   "approx_kl": approx_kl.item(), "clipfrac": float(np.mean(clipfracs)),
                   "explained_var": explained_var, "products": int(products.sum()),
                   "deadlocks": int(deadlocks.sum())})  # fmt: skip
        if cfg.eval_every and actions // cfg.eval_every > (actions - batch) // cfg.eval_every:
            t0, c0 = time.perf_counter(), time.process_time()
            evals.append((actions, greedy_pph(actor, sc, env_kwargs), c0 - c_start - eval_cpu))
            log.evaluation(actions, update, evals[-1][1], evals[-1][2])
            eval_s += time.perf_counter() - t0
            eval_cpu += time.process_time() - c0
        log.tick(1, float(traj.mean()), invalid_rate)
        if out_dir is not None and cfg.checkpoint_every and update % cfg.checkpoint_every == 0:
            checkpoint()

    t0, c0 = time.perf_counter(), time.process_time()
    final_pph = evals[-1][1] if evals and evals[-1][0] == actions else greedy_pph(actor, sc, env_kwargs)
    if not evals or evals[-1][0] != actions:
        evals.append((actions, final_pph, c0 - c_start - eval_cpu))
        log.evaluation(actions, update, final_pph, evals[-1][2])
    eval_s += time.perf_counter() - t0
    eval_cpu += time.process_time() - c0
    path = checkpoint()
    log.close()
    wall = time.perf_counter() - t_start
    cpu = time.process_time() - c_start - eval_cpu
    return TrainResult(
        KIND, sc.name, seed, path, final_pph, actions, update, wall, wall - eval_s, cpu, False, invalid_rate, evals
    )
