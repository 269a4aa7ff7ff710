"""``ppo-paper``'s default ``Config`` is the paper's Table 3, field by field.

Mayer et al. (2021), Table 3 "PPO default settings": learning rate 2e-3, clipping parameter 0.1,
regulation term 0.01, discount factor 1, 1000 episodes, 2 epochs, 4 environments, trajectory
length 100, punish reward -100, bonus reward +30, Adam, NN configuration 20 x 80 x 40 x 6,
deadlock parameter n_dl 4. The expected values are typed here from the table, independently of
the agent's module.
"""

from __future__ import annotations

import torch

from mpcbench.agents.ppo_paper import Config, make_policy
from mpcbench.env import ModularProductionEnv
from mpcbench.scenario import resolve_scenario

TABLE_3 = {
    "lr": 2e-3,  # learning rate alpha
    "clip": 0.1,  # clipping parameter epsilon
    "beta": 0.01,  # regulation term beta
    "gamma": 1.0,  # discount factor gamma
    "episodes": 1000,  # number of episodes
    "epochs": 2,  # number of epochs
    "n_envs": 4,  # number of environments
    "rollout": 100,  # trajectory length R
    "r_punish": -100.0,  # punish reward
    "r_bonus": 30.0,  # bonus reward
}


def test_defaults_are_table_3() -> None:
    cfg = Config()
    for field, value in TABLE_3.items():
        assert getattr(cfg, field) == value, f"{field}: {getattr(cfg, field)!r}, Table 3 says {value!r}"


def test_network_is_20_80_40_6_relu_on_the_paper_cell() -> None:
    env = ModularProductionEnv("paper-set-1")
    n_obs, n_actions = env.observation_space.shape[0], env.action_space.n
    net = make_policy(n_obs, n_actions, Config().hidden)
    linear = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linear] == [(20, 80), (80, 40), (40, 6)]
    assert sum(isinstance(m, torch.nn.ReLU) for m in net.modules()) == 2


def test_paper_cell_has_the_deadlock_parameter_of_table_3() -> None:
    sc = resolve_scenario("paper-set-1")
    assert all(m.n_dl == 4 for m in sc.machines)
