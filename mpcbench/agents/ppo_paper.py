"""The paper's PPO (Mayer et al. 2021, Algorithm 1 and Table 3), reproduced as written: no critic.

Read top to bottom:

1. ``Config``: Table 3 (lr 2e-3, clip 0.1, entropy beta 0.01, gamma 1, 1000 episodes, 2 epochs, 4
   environments, trajectories of R = 100 actions, punish -100, bonus +30, Adam, 20 x 80 x 40 x 6 ReLU +
   softmax; input and output sizes follow the scenario).
2. Rollout: each of the ``n_envs`` environments plays R actions from wherever it stopped last time
   (continuing task), sampling from the softmax over *all* actions: invalid actions are not masked, they are
   punished (-100, nothing changes) and the valid-action bits are part of the state.
3. Returns-to-go ``G_t = sum_{k>=t} gamma^(k-t) r_k`` inside the trajectory (Eq. 9, no bootstrapping),
   normalised at each time step over the parallel trajectories (the Udacity DRL code the paper builds on;
   ``normalize = "batch"`` normalises over the whole batch instead).
4. Update: ``epochs`` full-batch Adam steps on ``-(min(r G, clip(r, 1-eps, 1+eps) G) + beta H)`` (Eq. 12,
   plus the entropy bonus), ``r = pi_new(a|s) / pi_old(a|s)``.
5. Stop after ``episodes`` updates, or earlier when the paper's criterion holds: "10 consecutive trajectories
   yield a reward that is within 0.1% deviation concerning the previous 100 trajectories", read as the mean
   score (mean trajectory reward of an episode) of the last 10 episodes within 0.1% of the mean of the 100
   before them (``convergence_rule = "mean"``). The other reading, each of the 10 within 0.1%
   (``"each"``), never holds on the paper cells: R = 100 actions is not a multiple of the 6-action cycle, so a
   converged policy's trajectories alternate between one product more and one fewer (scores about 3% apart),
   and it never stopped a run (experiments/README.md, "Why does greedy ppo-paper miss the ramp-up").

What the paper leaves open and is fixed here (see docs/agents-ppo.md): a deadlocked cell (possible in our
simulator for re-entrant routes, e.g. paper set 3) ends that environment's episode with
``deadlock_penalty`` added to the step's reward (default: ``r_punish`` for each action left in the
trajectory, as if the agent kept answering a dead cell with invalid actions; a fixed -1000 taught the agent
to deadlock on purpose, to escape the -100s of its early invalid actions), returns-to-go are cut there, and
the environment restarts from the empty cell; ``reset_every`` optionally restarts each environment from the empty cell periodically
(the ramp-up remedy the paper suggests; off by default, as in the paper).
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
    NumpyPolicy,
    TrainLog,
    TrainResult,
    VecEnv,
    greedy_pph,
    resolve_config,
    sample_gumbel,
)

KIND = "ppo-paper"


@dataclass
class Config:
    """Hyperparameters of the paper's PPO (defaults: paper Table 3)."""

    episodes: int = 1000  # number of updates; each collects n_envs trajectories of `rollout` actions
    n_envs: int = 4  # parallel environments, each continuing from its last state
    rollout: int = 100  # trajectory length R (actions per environment per episode)
    epochs: int = 2  # full-batch gradient steps per episode
    lr: float = 2e-3  # Adam step size alpha
    clip: float = 0.1  # clipping parameter epsilon of the surrogate
    beta: float = 0.01  # entropy bonus (the paper's regulation term)
    gamma: float = 1.0  # discount of the returns-to-go inside a trajectory
    hidden: tuple[int, ...] = (80, 40)  # hidden layer widths (ReLU); input/output follow the scenario
    normalize: str = "per_step"  # returns normalisation: "per_step" (over the envs at each t) or "batch"
    r_bonus: float = 30.0  # reward for each product dropped at the sink
    r_punish: float = -100.0  # reward of an invalid action (which changes nothing)
    deadlock_penalty: float | None = None  # added to a deadlocking step's reward; None: r_punish per remaining step
    stop_on_convergence: bool = True  # stop when the paper's relative criterion holds
    convergence_window: int = 100  # ... the mean of the previous this-many trajectory scores
    convergence_run: int = 10  # ... this many consecutive scores
    convergence_tol: float = 0.001  # ... within this relative deviation (0.1%)
    convergence_rule: str = "mean"  # "mean": the mean of the last `run` scores; "each": every one of them
    init: str = "default"  # "default": PyTorch's init; "zero_output": output layer 0 (uniform initial policy)
    reset_every: int = 0  # restart each env from the empty cell every this many of its steps (0: never)
    eval_every: int = 20000  # greedy PPH from the empty cell every this many actions (0: only at the end)
    checkpoint_every: int = 100  # write the checkpoint every this many episodes (and at the end)

    # options added later, left out of a record's key while they have this value (mpcbench.sweep.plan)
    HASH_NEUTRAL: ClassVar[dict[str, Any]] = {"init": "default"}

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)
        if self.normalize not in ("per_step", "batch"):
            raise ValueError(f"normalize must be 'per_step' or 'batch', got {self.normalize!r}")
        if self.convergence_rule not in ("each", "mean"):
            raise ValueError(f"convergence_rule must be 'each' or 'mean', got {self.convergence_rule!r}")
        if self.init not in ("default", "zero_output"):
            raise ValueError(f"init must be 'default' or 'zero_output', got {self.init!r}")


# -- the network: n_obs x 80 x 40 x n_actions, ReLU, softmax -----------------------------------------------------------
def make_policy(n_obs: int, n_actions: int, hidden: tuple[int, ...], init: str = "default") -> nn.Sequential:
    """The policy network (logits; the softmax is applied where it is sampled). ``init="default"``: PyTorch's
    default init; ``"zero_output"``: the output layer's weights and bias 0, so the initial policy is uniform
    over all actions (Algorithm 1 line 2 initialises theta "e.g. to 0"; all weights 0 would leave a ReLU
    network's hidden layers without gradient, so only the output layer is zeroed)."""
    layers: list[nn.Module] = []
    sizes = (n_obs, *hidden)
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), nn.ReLU()]
    out = nn.Linear(sizes[-1], n_actions)
    if init == "zero_output":
        nn.init.zeros_(out.weight)
        nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


def numpy_policy(net: nn.Sequential) -> NumpyPolicy:
    return NumpyPolicy([p.detach().numpy().copy() for p in net.parameters()], "relu", None)


def returns_to_go(rewards: np.ndarray, dones: np.ndarray, gamma: float) -> np.ndarray:
    """``G_t = r_t + gamma G_{t+1}`` backwards over the trajectory (shape (R, n_envs)), cut at terminations."""
    G = np.zeros_like(rewards)
    run = np.zeros(rewards.shape[1])
    for t in range(rewards.shape[0] - 1, -1, -1):
        run = rewards[t] + gamma * run * (1.0 - dones[t])
        G[t] = run
    return G


def convergence_deviation(scores: list[float], cfg: Config) -> float | None:
    """How far the last ``run`` scores are from the mean of the ``window`` scores before them, relative to that
    mean: their mean's deviation (``rule="mean"``) or the largest single deviation (``"each"``); None while
    there are fewer than ``run + window`` scores."""
    n, w = cfg.convergence_run, cfg.convergence_window
    if len(scores) < n + w:
        return None
    ref = float(np.mean(scores[-(n + w) : -n]))
    last = np.asarray(scores[-n:], dtype=float)
    dev = abs(float(last.mean()) - ref) if cfg.convergence_rule == "mean" else float(np.max(np.abs(last - ref)))
    return dev / abs(ref) if ref != 0 else float("inf")


def converged(scores: list[float], cfg: Config) -> bool:
    """The paper's relative criterion: the last ``run`` scores within ``tol`` of the mean of the ``window`` before."""
    dev = convergence_deviation(scores, cfg)
    return dev is not None and dev <= cfg.convergence_tol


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
    """Train the paper's PPO on ``scenario``; write ``out/checkpoint.pt`` (data: all that evaluating needs),
    its training-resume file ``out/checkpoint.resume.pt`` and the learning curves when ``out``; ``resume``: a
    checkpoint of one's own run, continued exactly with the resume file next to it."""
    t_start = time.perf_counter()
    c_start = time.process_time()
    torch.set_num_threads(1)
    cfg, ck, state, seed = resolve_config(Config, config, resume, seed, overrides)
    sc = resolve_scenario(scenario)
    out_dir = Path(out) if out is not None else None

    # seeding: numpy for actions, torch for the weights
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    envs = VecEnv(sc, cfg.n_envs, seed, cfg.r_bonus, cfg.r_punish, cfg.reset_every)
    probe = ModularProductionEnv(sc)
    n_obs, n_act = probe.observation_space.shape[0], int(probe.action_space.n)
    net = make_policy(n_obs, n_act, cfg.hidden, cfg.init)
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr)

    episode = actions = 0
    scores: list[float] = []
    evals: list[tuple[int, float, float]] = []
    eval_s = eval_cpu = 0.0
    is_converged = False
    if ck is not None and state is not None:  # resume exactly where the checkpoint stopped
        state.restore(net, optimizer, rng, envs, ck)
        p = ck.progress
        episode, actions, scores, evals = p["episode"], p["actions"], list(p["scores"]), [tuple(e) for e in p["evals"]]
        is_converged = p["converged"]
        t_start -= p["wall_s"]
        c_start -= p.get("cpu_s", 0.0)
        eval_s = p["wall_s"] - p["train_s"]
        eval_cpu = 0.0
    policy = numpy_policy(net)
    log = TrainLog(out_dir, cfg.n_envs, cfg.episodes, progress, resume=ck is not None, initial=episode)
    if evals:
        log.pph = evals[-1][1]

    def checkpoint() -> str | None:
        if out_dir is None:
            return None
        wall = time.perf_counter() - t_start
        record = Checkpoint(
            kind=KIND,
            config=asdict(cfg),
            state_dict=net.state_dict(),
            policy_keys=[k for k, _ in net.named_parameters()],
            activation="relu",
            obs_scale=None,
            scenario=scenario_info(sc, n_obs, n_act),
            progress={"seed": seed, "episode": episode, "actions": actions, "scores": scores, "evals": evals,
                      "converged": is_converged, "wall_s": wall, "train_s": wall - eval_s,
                      "cpu_s": time.process_time() - c_start - eval_cpu},
        )  # fmt: skip
        training = ResumeState.capture(episode, actions, optimizer, rng, envs)
        return str(save_checkpoint(out_dir / "checkpoint.pt", record, training))

    R, N = cfg.rollout, cfg.n_envs
    obs_buf = np.zeros((R, N, n_obs), dtype=np.float32)
    act_buf = np.zeros((R, N), dtype=np.int64)
    rew_buf = np.zeros((R, N), dtype=np.float64)
    done_buf = np.zeros((R, N), dtype=np.float64)
    invalid_rate = 0.0
    while episode < cfg.episodes and not is_converged:
        # 1. generate n_env trajectories of length R with pi_old (unmasked softmax over all actions)
        invalid = np.zeros(N, dtype=np.int64)
        products = np.zeros(N, dtype=np.int64)
        sim_s = np.zeros(N)  # simulated seconds of each trajectory (whole seconds)
        deadlocks = np.zeros(N, dtype=np.int64)
        for t in range(R):
            obs_buf[t] = envs.obs
            a = sample_gumbel(policy.logits(envs.obs), rng)
            r, term, valid, _, drops = envs.step(a)
            # a deadlocked cell would answer every remaining action of the trajectory with r_punish
            penalty = cfg.r_punish * (R - 1 - t) if cfg.deadlock_penalty is None else cfg.deadlock_penalty
            r = r + penalty * term
            act_buf[t], rew_buf[t], done_buf[t] = a, r, term
            invalid += ~valid
            products += drops
            sim_s += envs.elapsed
            deadlocks += term
        episode += 1
        actions += R * N

        # 2. returns-to-go, normalised
        G = returns_to_go(rew_buf, done_buf, cfg.gamma)
        if cfg.normalize == "per_step":
            G = (G - G.mean(axis=1, keepdims=True)) / (G.std(axis=1, keepdims=True) + 1e-10)
        else:
            G = (G - G.mean()) / (G.std() + 1e-10)

        # 3. n_epochs full-batch steps on the clipped surrogate + entropy bonus
        b_obs = torch.from_numpy(obs_buf.reshape(R * N, n_obs))
        b_act = torch.from_numpy(act_buf.reshape(-1))
        b_G = torch.from_numpy(G.reshape(-1).astype(np.float32))
        with torch.no_grad():
            old_logp = torch.log_softmax(net(b_obs), dim=-1).gather(1, b_act[:, None]).squeeze(1)
        for _ in range(cfg.epochs):
            logp_all = torch.log_softmax(net(b_obs), dim=-1)
            logp = logp_all.gather(1, b_act[:, None]).squeeze(1)
            logratio = logp - old_logp
            ratio = torch.exp(logratio)
            surrogate = torch.min(ratio * b_G, torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip) * b_G)
            entropy = -(logp_all.exp() * logp_all).sum(-1)
            loss = -(surrogate + cfg.beta * entropy).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        with torch.no_grad():
            approx_kl = ((ratio - 1) - logratio).mean().item()
            clipfrac = ((ratio - 1.0).abs() > cfg.clip).float().mean().item()
        policy = numpy_policy(net)

        # 4. bookkeeping: learning curves, convergence, evaluation, checkpoint
        traj = rew_buf.sum(axis=0)
        scores.append(float(traj.mean()))
        invalid_rate = float(invalid.sum() / (R * N))
        log.curve(
            episode, actions, [(traj[i], R, invalid[i], products[i], deadlocks[i], int(sim_s[i])) for i in range(N)]
        )
        log.stats({"episode": episode, "actions": actions, "loss": loss.item(), "entropy": entropy.mean().item(),
                   "approx_kl": approx_kl, "clipfrac": clipfrac, "invalid_rate": invalid_rate,
                   "products": int(products.sum()), "deadlocks": int(deadlocks.sum())})  # fmt: skip
        if cfg.stop_on_convergence:
            is_converged = converged(scores, cfg)
        if cfg.eval_every and actions // cfg.eval_every > (actions - R * N) // cfg.eval_every:
            t0, c0 = time.perf_counter(), time.process_time()
            evals.append((actions, greedy_pph(policy, sc), c0 - c_start - eval_cpu))
            log.evaluation(actions, episode, evals[-1][1], evals[-1][2])
            eval_s += time.perf_counter() - t0
            eval_cpu += time.process_time() - c0
        log.tick(1, scores[-1], invalid_rate)
        if out_dir is not None and cfg.checkpoint_every and episode % cfg.checkpoint_every == 0:
            checkpoint()

    t0, c0 = time.perf_counter(), time.process_time()
    final = evals[-1][1] if evals and evals[-1][0] == actions else greedy_pph(policy, sc)
    if not evals or evals[-1][0] != actions:
        evals.append((actions, final, c0 - c_start - eval_cpu))
        log.evaluation(actions, episode, final, evals[-1][2])
    eval_s += time.perf_counter() - t0
    eval_cpu += time.process_time() - c0
    path = checkpoint()
    log.close()
    wall = time.perf_counter() - t_start
    cpu = time.process_time() - c_start - eval_cpu
    return TrainResult(
        KIND, sc.name, seed, path, final, actions, episode, wall, wall - eval_s, cpu, is_converged, invalid_rate, evals
    )
