"""The paper's PPO (Mayer et al. 2021, Algorithm 1 and Table 3), reproduced as written: no critic.

Read top to bottom:

1. ``Config``: Table 3 (lr 2e-3, clip 0.1, entropy beta 0.01, gamma 1, 1000 episodes, 2 epochs, 4
   environments, trajectories of R = 100 actions, punish -100, bonus +30, Adam, 20 x 80 x 40 x 6 ReLU +
   softmax; input and output sizes follow the scenario).
   ``train(scenario, seeds)`` trains every seed at once (:mod:`.harness`): the seeds' networks are stacked
   weights (:mod:`.stacked`), each seed with its own environments, random streams, optimizer state, curves and
   checkpoint; every tensor below has a leading seed dimension, and a seed computes what it computes alone. A
   seed whose convergence criterion holds stops (its final evaluation and checkpoint), the others go on.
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
from .common import NumpyPolicy, PolicyController, greedy_pphs, sample_gumbel_seeds
from .config import TrainConfig, param, redefault
from .harness import PolicyLayout, Run, TrainResult, seed_major

KIND = "ppo-paper"


@dataclass
class Config(TrainConfig):
    """Hyperparameters of the paper's PPO (defaults: paper Table 3; the fields every agent has are
    :class:`~mpcbench.agents.config.TrainConfig`'s, with the paper's defaults here)."""

    episodes: int = redefault(TrainConfig, "episodes", 1000)
    n_envs: int = redefault(TrainConfig, "n_envs", 4)
    rollout: int = redefault(TrainConfig, "rollout", 100)  # trajectory length R (actions per environment per episode)
    epochs: int = redefault(TrainConfig, "epochs", 2)
    lr: float = redefault(TrainConfig, "lr", 2e-3)
    clip: float = redefault(TrainConfig, "clip", 0.1)
    r_bonus: float = redefault(TrainConfig, "r_bonus", 30.0)
    reset_every: int = redefault(TrainConfig, "reset_every", 0)
    checkpoint_every: int = redefault(TrainConfig, "checkpoint_every", 100)
    beta: float = param(0.01, ">= 0")  # entropy bonus (the paper's regulation term)
    gamma: float = param(1.0, "[0, 1]")  # discount of the returns-to-go inside a trajectory
    hidden: tuple[int, ...] = param(
        (80, 40), "each >= 1"
    )  # hidden layer widths (ReLU); input/output follow the scenario
    normalize: str = param(
        "per_step", ("per_step", "batch")
    )  # returns normalisation: over the envs at each t, or the batch
    deadlock_penalty: float | None = param(
        None, "finite"
    )  # added to a deadlocking step's reward; None: r_punish per step left
    stop_on_convergence: bool = True  # stop when the paper's relative criterion holds
    convergence_window: int = param(100, ">= 1")  # ... the mean of the previous this-many trajectory scores
    convergence_run: int = param(10, ">= 1")  # ... this many consecutive scores
    convergence_tol: float = param(0.001, ">= 0")  # ... within this relative deviation (0.1%)
    convergence_rule: str = param("mean", ("mean", "each"))  # "mean": the mean of the last `run` scores; "each": each
    init: str = param("default", ("default", "zero_output"))  # "default": PyTorch's init; "zero_output": output layer 0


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


def numpy_policy(net: nn.Module, j: int | list[int] | None = None) -> NumpyPolicy:
    """The policy in numpy: every seed's (stacked), the ``j``-th seed's alone, or the seeds ``j`` (stacked)."""
    params = [p.detach() if j is None else p.detach()[j] for p in net.parameters()]
    return NumpyPolicy([p.numpy().copy() for p in params], "relu", None)


def returns_to_go(rewards: np.ndarray, dones: np.ndarray, gamma: float) -> np.ndarray:
    """``G_t = r_t + gamma G_{t+1}`` backwards over the trajectory (shape (R, n_envs)), cut at terminations."""
    G = np.zeros_like(rewards)
    run = np.zeros(rewards.shape[1])
    for t in range(rewards.shape[0] - 1, -1, -1):
        run = rewards[t] + gamma * run * (1.0 - dones[t])
        G[t] = run
    return G


def normalized(G: np.ndarray, how: str) -> np.ndarray:
    """One seed's returns-to-go ``(R, n_envs)`` normalised at each step over the environments, or over the batch."""
    if how == "per_step":
        return (G - G.mean(axis=1, keepdims=True)) / (G.std(axis=1, keepdims=True) + 1e-10)
    return (G - G.mean()) / (G.std() + 1e-10)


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


def _sizes(sc: Scenario) -> tuple[int, int]:
    probe = ModularProductionEnv(sc)
    return probe.observation_space.shape[0], int(probe.action_space.n)


def untrained(scenario: str | Scenario, seed: int = 0, config: Config | None = None) -> PolicyController:
    """The greedy controller of seed ``seed``'s network before any update (``mpcbench check --budget 0``)."""
    cfg = config or Config()
    sc = resolve_scenario(scenario)
    torch.manual_seed(seed)
    net = make_policy(*_sizes(sc), cfg.hidden, cfg.init)
    return PolicyController(numpy_policy(net), name=f"{KIND} (untrained)", env_options=cfg.env_options())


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
    """Train the paper's PPO on ``scenario``, every seed of ``seeds`` at once; write each seed's checkpoint (data:
    all that evaluating needs), training-resume file and learning curves to its folder under ``out``
    (:func:`mpcbench.agents.harness.seed_dirs`); ``resume``: checkpoints of one's own run, continued exactly."""
    sc = resolve_scenario(scenario)
    run = Run.start(KIND, Config, sc, seeds, config, out, resume, progress, overrides)
    cfg: Config = run.cfg
    opts = EnvOptions()  # the paper's observation and the simulator's mask
    n_obs, n_act = _sizes(sc)
    net = run.networks(lambda: make_policy(n_obs, n_act, cfg.hidden, cfg.init))  # seeding: torch for the weights
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    envs = run.environments(opts)  # numpy (each seed's own generator) for the actions
    layout = PolicyLayout(tuple(k for k, _ in net.named_parameters()), "relu", None, n_obs, n_act)
    run.attach(net, optimizer, envs, layout, lambda js: greedy_pphs(numpy_policy(net, js), sc, opts))

    R, N = cfg.rollout, cfg.n_envs
    while run.active:
        S, rngs = run.n, run.active_rngs
        SN = S * N  # the columns of every buffer: seed s's environments are columns s*N .. s*N + N-1
        policy = numpy_policy(net)
        obs_buf = np.zeros((R, SN, n_obs), dtype=np.float32)
        act_buf = np.zeros((R, SN), dtype=np.int64)
        rew_buf = np.zeros((R, SN), dtype=np.float64)
        done_buf = np.zeros((R, SN), dtype=np.float64)

        # 1. generate n_env trajectories of length R per seed with pi_old (unmasked softmax over all actions)
        invalid = np.zeros(SN, dtype=np.int64)
        products = np.zeros(SN, dtype=np.int64)
        sim_s = np.zeros(SN)  # simulated seconds of each trajectory (whole seconds)
        deadlocks = np.zeros(SN, dtype=np.int64)
        for t in range(R):
            obs_buf[t] = envs.observations
            a = sample_gumbel_seeds(policy.logits(obs_buf[t].reshape(S, N, n_obs)), rngs).reshape(SN)
            _, r, term, _, info = envs.step(a)
            # a deadlocked cell would answer every remaining action of the trajectory with r_punish
            penalty = cfg.r_punish * (R - 1 - t) if cfg.deadlock_penalty is None else cfg.deadlock_penalty
            r = r + penalty * term
            act_buf[t], rew_buf[t], done_buf[t] = a, r, term
            invalid += ~info["valid"]
            products += info["dropped"]
            sim_s += info["elapsed"]
            deadlocks += term

        # 2. returns-to-go, normalised per seed
        G = returns_to_go(rew_buf, done_buf, cfg.gamma)
        G = np.concatenate(
            [normalized(np.ascontiguousarray(G[:, j * N : (j + 1) * N]), cfg.normalize) for j in range(S)], 1
        )

        # 3. n_epochs full-batch steps on the clipped surrogate + entropy bonus
        b_obs = torch.from_numpy(seed_major(S, obs_buf))
        b_act = torch.from_numpy(seed_major(S, act_buf))
        b_G = torch.from_numpy(seed_major(S, G).astype(np.float32))
        with torch.no_grad():
            old_logp = torch.log_softmax(net(b_obs), dim=-1).gather(-1, b_act[..., None])[..., 0]
        for _ in range(cfg.epochs):
            logp_all = torch.log_softmax(net(b_obs), dim=-1)
            logp = logp_all.gather(-1, b_act[..., None])[..., 0]
            logratio = logp - old_logp
            ratio = torch.exp(logratio)
            surrogate = torch.min(ratio * b_G, torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip) * b_G)
            entropy = -(logp_all.exp() * logp_all).sum(-1)
            loss = -(surrogate + cfg.beta * entropy).mean(-1)
            optimizer.zero_grad()
            loss.sum().backward()  # each seed's weights get the gradient of its own loss
            optimizer.step()
        with torch.no_grad():
            approx_kl = ((ratio - 1) - logratio).mean(-1)
            clipfrac = ((ratio - 1.0).abs() > cfg.clip).float().mean(-1)

        # 4. bookkeeping: each seed's learning curves and convergence (the run evaluates and checkpoints)
        traj = rew_buf.sum(axis=0)
        curves, stats, scores, rates, stops = [], [], [], [], []
        for j in range(S):
            st, cols = run.states[run.active[j]], slice(j * N, (j + 1) * N)
            scores.append(float(traj[cols].mean()))
            rates.append(float(invalid[cols].sum() / (R * N)))
            curves.append(
                [(traj[i], R, invalid[i], products[i], deadlocks[i], int(sim_s[i])) for i in range(j * N, (j + 1) * N)]
            )
            stats.append({"episode": st.episode + 1, "actions": st.actions + R * N, "loss": loss[j].item(),
                          "entropy": entropy[j].mean().item(), "approx_kl": approx_kl[j].item(),
                          "clipfrac": clipfrac[j].item(), "invalid_rate": rates[-1],
                          "products": int(products[cols].sum()), "deadlocks": int(deadlocks[cols].sum())})  # fmt: skip
            stops.append(cfg.stop_on_convergence and converged([*st.scores, scores[-1]], cfg))
        run.end_update(R * N, curves, stats, scores, rates, scores=scores, converged=stops)
    return run.results()
