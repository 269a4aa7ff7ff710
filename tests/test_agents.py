"""PPO agents: a learning signal, checkpoint round-trips, determinism, resume, the CLI (fast: short runs)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from mpcbench.agents import load_agent, train
from mpcbench.agents.checkpoint import load_checkpoint
from mpcbench.agents.ppo_paper import Config as PaperConfig
from mpcbench.agents.ppo_paper import converged, returns_to_go
from mpcbench.bench import evaluate
from mpcbench.controllers import make_controller
from mpcbench.env_options import EnvOptions
from mpcbench.scenario import resolve_scenario

SET1 = "paper-set-1"


def _curve(out: Path, env: int = 0) -> list[dict[str, str]]:
    with open(out / f"curve_env{env}.csv") as f:
        return list(csv.DictReader(f))


def _invalid_rate(out: Path, n_envs: int, rows: slice) -> float:
    inv = steps = 0
    for i in range(n_envs):
        for r in _curve(out, i)[rows]:
            inv += int(r["invalid"])
            steps += int(r["steps"])
    return inv / steps


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("paper")
    res = train("ppo-paper", SET1, seed=0, out=out, progress=False, episodes=60, eval_every=0)
    return out, res


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("ppo")
    res = train("ppo", SET1, seed=0, out=out, progress=False, episodes=30, n_envs=4, rollout=250, eval_every=0)
    return out, res


def test_paper_agent_learns_to_avoid_invalid_actions(paper_run):
    out, res = paper_run
    assert res.actions == 60 * 4 * 100
    first, last = _invalid_rate(out, 4, slice(0, 5)), _invalid_rate(out, 4, slice(-5, None))
    assert first > 0.3  # the untrained softmax picks invalid actions often
    assert last < 0.5 * first  # the learning signal: the invalid-action rate falls


def test_curves_carry_the_simulated_seconds_of_each_trajectory(paper_run, ppo_run):
    """``sim_s`` closes the paper's reward (Eq. 24) on a cell without deadlocks: reward = 30 products - seconds
    - 100 invalid, so ``3600 products / sim_s`` is the training throughput (the paper's Fig. 5 measure)."""
    rows = _curve(paper_run[0], 1)
    assert rows and all(int(r["sim_s"]) > 0 for r in rows)
    for r in rows:
        assert int(r["deadlocks"]) == 0
        want = 30 * int(r["products"]) - int(r["sim_s"]) - 100 * int(r["invalid"])
        assert float(r["reward"]) == pytest.approx(want, abs=1e-6)
    # ppo's trajectory reward also holds the truncation bootstraps of its periodic resets: only the seconds here
    assert all(int(r["sim_s"]) > 0 for r in _curve(ppo_run[0], 1))


def test_ppo_never_samples_invalid_actions_and_learns(ppo_run):
    out, res = ppo_run
    rows = _curve(out)
    assert all(int(r["invalid"]) == 0 for r in rows)  # masked logits
    with open(out / "updates.csv") as f:
        upd = list(csv.DictReader(f))
    assert len(upd) == 30 and {"approx_kl", "clipfrac", "explained_var", "entropy"} <= set(upd[0])
    first = np.mean([float(r["entropy"]) for r in upd[:2]])
    last = np.mean([float(r["entropy"]) for r in upd[-2:]])
    assert last < 0.9 * first  # the policy sharpens as it learns
    assert res.pph > 0


@pytest.mark.parametrize("which", ["paper", "ppo"])
def test_checkpoint_round_trip_gives_identical_actions(which, paper_run, ppo_run):
    out, res = paper_run if which == "paper" else ppo_run
    kind = "ppo-paper" if which == "paper" else "ppo"
    ck = load_checkpoint(out / "checkpoint.pt")
    assert ck.kind == kind and ck.scenario.hash == resolve_scenario(SET1).content_hash
    assert {"torch", "mpcbench", "numpy"} <= set(ck.versions)
    # the controller's actions equal the torch network's greedy masked actions
    if kind == "ppo":
        from mpcbench.agents.ppo import Agent, Config

        net = Agent(ck.scenario.n_obs, ck.scenario.n_actions, Config().hidden)
        net.load_state_dict(ck.state_dict)
        scale = torch.from_numpy(ck.obs_scale)

        def torch_logits(o):
            return net.actor(torch.from_numpy(o)[None] * scale)[0]
    else:
        from mpcbench.agents.ppo_paper import make_policy

        net = make_policy(ck.scenario.n_obs, ck.scenario.n_actions, PaperConfig().hidden)
        net.load_state_dict(ck.state_dict)

        def torch_logits(o):
            return net(torch.from_numpy(o)[None])[0]

    ctrl = load_agent(out / "checkpoint.pt", SET1, kind=kind)
    from mpcbench.env import ModularProductionEnv

    env = ModularProductionEnv(SET1, **ck.env_options.env_kwargs())  # the observation it was trained on
    obs, info = env.reset(seed=0)
    ctrl.reset(0)
    for _ in range(300):
        a = ctrl.act(obs, info)
        with torch.no_grad():
            lg = torch_logits(obs).numpy()
        lg = np.where(info["action_mask"] > 0, lg, -np.inf)
        assert a == int(np.argmax(lg))
        obs, _, term, _, info = env.step(a)
        if term:
            obs, info = env.reset()
    # and the suite loads it by spec, with the same score as the training run reported
    via_spec = make_controller(f"{kind}:{out / 'checkpoint.pt'}", resolve_scenario(SET1))
    assert evaluate(via_spec, SET1).pph == res.pph
    with pytest.raises(ValueError):
        load_agent(out / "checkpoint.pt", SET1, kind="ppo" if kind == "ppo-paper" else "ppo-paper")


def test_ppo_extra_features_checkpoint_is_self_describing(tmp_path):
    """A checkpoint trained on the extra-features observation is evaluated on that observation."""
    from mpcbench.agents.ppo import Agent, Config
    from mpcbench.env import ModularProductionEnv

    kw = {"episodes": 3, "n_envs": 2, "rollout": 100, "eval_every": 0, "extra_features": True, "gamma_per_s": 0.999,
          "route_features": False}  # fmt: skip
    res = train("ppo", SET1, seed=0, out=tmp_path, progress=False, **kw)
    ck = load_checkpoint(res.checkpoint)
    env = ModularProductionEnv(SET1, extra_features=True)
    assert ck.env_options == EnvOptions(extra_features=True)
    n_paper = ModularProductionEnv(SET1).observation_space.shape[0]
    assert ck.scenario.n_obs == env.observation_space.shape[0] > n_paper
    net = Agent(ck.scenario.n_obs, ck.scenario.n_actions, Config().hidden)
    net.load_state_dict(ck.state_dict)
    scale = torch.from_numpy(ck.obs_scale)
    ctrl = make_controller(f"ppo:{res.checkpoint}", resolve_scenario(SET1))
    assert ctrl.env_options == EnvOptions(extra_features=True)
    obs, info = env.reset(seed=0)
    for _ in range(200):
        a = ctrl.act(obs, info)
        with torch.no_grad():
            lg = net.actor(torch.from_numpy(obs)[None] * scale)[0].numpy()
        assert a == int(np.argmax(np.where(info["action_mask"] > 0, lg, -np.inf)))
        obs, _, term, _, info = env.step(a)
        if term:
            obs, info = env.reset()
    assert evaluate(ctrl, SET1).pph == res.pph  # evaluate() builds the extra-features env from the controller


@pytest.mark.parametrize("kind", ["ppo-paper", "ppo"])
def test_same_seed_same_weights_and_resume_is_exact(kind, tmp_path):
    kw = {"episodes": 4, "eval_every": 0, "checkpoint_every": 0, "n_envs": 2, "rollout": 50}
    if kind == "ppo":
        kw["reset_every"] = 30  # exercise the truncation path too
        kw["anneal_lr"] = False  # the annealing schedule follows the total: a shorter first leg would change it
    a = train(kind, SET1, seed=3, out=tmp_path / "a", progress=False, **kw)
    b = train(kind, SET1, seed=3, out=tmp_path / "b", progress=False, **kw)
    c = train(kind, SET1, seed=4, out=tmp_path / "c", progress=False, **kw)
    half = train(kind, SET1, seed=3, out=tmp_path / "d", progress=False, **{**kw, "episodes": 2})
    resumed = train(kind, SET1, out=tmp_path / "d", resume=half.checkpoint, progress=False, episodes=4)
    sa, sb, sc_ = (load_checkpoint(r.checkpoint).state_dict for r in (a, b, c))
    sr = load_checkpoint(resumed.checkpoint).state_dict
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc_[k]) for k in sa)
    assert resumed.actions == a.actions and resumed.episodes == 4
    assert all(torch.equal(sa[k], sr[k]) for k in sa)  # resume continues exactly (envs, RNG, optimizer)


def test_returns_to_go_and_convergence_criterion():
    r = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    d = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    G = returns_to_go(r, d, 1.0)
    assert G[:, 0].tolist() == [6.0, 5.0, 3.0]
    assert G[:, 1].tolist() == [3.0, 2.0, 3.0]  # cut at the termination
    cfg = PaperConfig(convergence_rule="each")  # one score at a time; both readings: test_ppo_paper_options.py
    assert not converged([-100.0] * 109, cfg)
    assert converged([-100.0] * 110, cfg)
    assert not converged([-100.0] * 109 + [-100.2], cfg)
    assert converged([-100.0] * 109 + [-100.09], cfg)


def test_cli_train_json(tmp_path, capsys):
    from mpcbench.cli import main

    rc = main(["train", "--agent", "ppo-paper", "--scenario", SET1, "--seed", "1", "--episodes", "3",
               "--out", str(tmp_path / "cli"), "--quiet", "--json", "--set", "lr=1e-3"])  # fmt: skip
    assert rc == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"checkpoint", "pph", "actions", "wall_s"} <= set(last)
    assert last["actions"] == 1200 and Path(last["checkpoint"]).exists()
    assert load_checkpoint(last["checkpoint"]).config["lr"] == 1e-3
    assert main(["evaluate", "--controller", f"ppo-paper:{last['checkpoint']}", "--scenario", SET1, "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["pph"] == last["pph"]


def test_ppo_route_features_checkpoint_records_both_options(tmp_path):
    """``route_features`` goes into the checkpoint's env options next to ``extra_features``; evaluation uses both."""
    from mpcbench.env import ModularProductionEnv

    kw = {"episodes": 2, "n_envs": 2, "rollout": 50, "eval_every": 0, "extra_features": True, "route_features": True}
    res = train("ppo", "reentrant-3m", seed=0, out=tmp_path, progress=False, **kw)
    ck = load_checkpoint(res.checkpoint)
    assert ck.env_options == EnvOptions(extra_features=True, route_features=True)
    env = ModularProductionEnv("reentrant-3m", extra_features=True, route_features=True)
    assert ck.scenario.n_obs == env.observation_space.shape[0]
    ctrl = make_controller(f"ppo:{res.checkpoint}", resolve_scenario("reentrant-3m"))
    assert ctrl.env_options == ck.env_options
    assert evaluate(ctrl, "reentrant-3m").pph == res.pph


def test_ppo_defaults_and_the_paper_observation_ablation():
    from dataclasses import fields, replace

    from mpcbench.agents.ppo import PAPER_OBSERVATION, Config

    assert set(PAPER_OBSERVATION) <= {f.name for f in fields(Config)}
    c = Config()
    assert (c.clip, c.r_bonus, c.extra_features, c.route_features) == (0.05, 100.0, True, True)
    old = replace(c, **PAPER_OBSERVATION)
    assert (old.clip, old.r_bonus, old.extra_features, old.route_features) == (0.2, 30.0, False, False)


def test_ppo_large_cell_preset_is_a_semi_mdp_discount():
    from dataclasses import fields, replace

    from mpcbench.agents.ppo import LARGE_CELL, Config

    assert set(LARGE_CELL) <= {f.name for f in fields(Config)}
    big = replace(Config(), **LARGE_CELL)
    assert big.gamma_per_s is not None and 0 < big.gamma_per_s < 1 and Config().gamma_per_s is None
    assert big.ready_first and big.least_loaded_drops and not Config().ready_first and not Config().least_loaded_drops


def test_ppo_narrowed_masks_train_and_evaluate(tmp_path):
    """``ready_first`` and ``least_loaded_drops`` (part of ``LARGE_CELL``) reach the env of training and of
    evaluation: the checkpoint records them and the loaded controller acts within the narrowed mask."""
    from mpcbench.bench import evaluate
    from mpcbench.env import ModularProductionEnv

    name = "line-4m-2agv"
    kw = {"episodes": 2, "n_envs": 2, "rollout": 100, "eval_every": 0, "ready_first": True, "least_loaded_drops": True}
    res = train("ppo", name, seed=0, out=tmp_path, progress=False, **kw)
    ck = load_checkpoint(res.checkpoint)
    assert ck.env_options == EnvOptions(
        extra_features=True, route_features=True, ready_first=True, least_loaded_drops=True
    )
    ctrl = make_controller(f"ppo:{res.checkpoint}", resolve_scenario(name))
    assert ctrl.env_options == ck.env_options
    env = ModularProductionEnv(name, **ctrl.env_options.env_kwargs())
    obs, info = env.reset(seed=0)
    narrowed = 0
    for _ in range(500):
        a = ctrl.act(obs, info)
        assert info["action_mask"][a]
        narrowed += int(sum(info["action_mask"]) < sum(env.cell.mask))
        obs, _, term, _, info = env.step(a)
        assert not term
    assert narrowed > 0
    assert evaluate(ctrl, name).pph > 0
