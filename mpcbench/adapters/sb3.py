"""An adapter for sb3-contrib's MaskablePPO (extra ``mpcbench[sb3]``).

:class:`MaskablePPOAgent` is an agent of the suite's interface (``docs/agents.md``):
``learn(make_env, budget, seed)`` trains a :class:`sb3_contrib.MaskablePPO` on
fresh environments from ``make_env`` for ``budget`` environment steps (all
sub-environments together), and ``act(observation, info)`` answers greedily:
the most probable action among the valid ones (``info["action_mask"]``), as
docs/spec.md section 4 asks of a learned agent. Masks reach the policy during training
through :meth:`mpcbench.env.ModularProductionEnv.action_masks`, the method that
sb3-contrib looks for, so no wrapper is needed.

Use it from the command line like any other agent::

    mpcbench check --agent mpcbench.adapters.sb3:make_agent --scenarios paper-set-1 --budget 50000

or wrap a model trained elsewhere: ``MaskablePPOAgent.from_model(model)`` or
``MaskablePPOAgent.load("model.zip")``.

sb3-contrib and torch are imported when an agent learns, loads or acts, never
when this module is imported, so mpcbench works without the extra.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from sb3_contrib import MaskablePPO

    from ..env import ModularProductionEnv
    from ..scenario import Scenario

__all__ = ["DEFAULT_PPO_KWARGS", "MaskablePPOAgent", "make_agent"]

# Close to the paper's Table 3 where MaskablePPO has the same knob (clip 0.1,
# entropy 0.01, 20x80x40x6 network, 4 environments); SB3's critic and GAE stay.
DEFAULT_PPO_KWARGS: dict[str, Any] = {
    "learning_rate": 1e-3,
    "n_steps": 256,
    "batch_size": 256,
    "n_epochs": 4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.1,
    "ent_coef": 0.01,
    "policy_kwargs": {"net_arch": [80, 40]},
}


def _require_sb3() -> Any:
    try:
        import sb3_contrib
    except ImportError as e:
        raise ImportError(
            "the MaskablePPO adapter needs sb3-contrib: pip install 'mpcbench[sb3]' (or sb3-contrib)"
        ) from e
    return sb3_contrib


class MaskablePPOAgent:
    """A MaskablePPO policy as a controller of the suite (``reset``, ``act``) that can ``learn``.

    ``n_envs`` sub-environments (a :class:`stable_baselines3.common.vec_env.DummyVecEnv`
    of ``make_env()``) collect the rollouts; ``ppo_kwargs`` override
    :data:`DEFAULT_PPO_KWARGS`. With a small budget, ``n_steps`` shrinks so that one
    rollout fits into it (at least 16 steps per environment). ``num_threads`` (default 1)
    is set with ``torch.set_num_threads`` before learning and acting: the policy is a
    tiny MLP, and on a busy machine torch's intra-op threads cost far more CPU than
    they save (measured: 15x the CPU time with 2 threads on 2 loaded cores); None
    leaves torch's setting alone.
    """

    name = "maskable-ppo"
    stochastic = False  # greedy: one run on a deterministic scenario
    greedy = True

    def __init__(
        self,
        scenario: Scenario | str | None = None,
        n_envs: int = 4,
        ppo_kwargs: dict[str, Any] | None = None,
        device: str = "cpu",
        verbose: int = 0,
        model: MaskablePPO | None = None,
        num_threads: int | None = 1,
    ) -> None:
        self.scenario = scenario
        self.n_envs = int(n_envs)
        self.ppo_kwargs = {**DEFAULT_PPO_KWARGS, **(ppo_kwargs or {})}
        self.device = device
        self.verbose = verbose
        self.model = model
        self.trained_steps = 0
        self.num_threads = num_threads
        self._threads_set = False

    # -- construction ----------------------------------------------------------
    @classmethod
    def from_model(cls, model: MaskablePPO, scenario: Scenario | str | None = None) -> MaskablePPOAgent:
        """Wrap a MaskablePPO trained elsewhere (on this suite's observation and actions)."""
        return cls(scenario, model=model)

    @classmethod
    def load(cls, path: str | Path, scenario: Scenario | str | None = None, device: str = "cpu") -> MaskablePPOAgent:
        """Load a model saved with :meth:`save` (or ``MaskablePPO.save``).

        Only for models you trust: stable-baselines3's zip format unpickles parts of the file (cloudpickle), which
        can run code; the suite's own checkpoints (``ppo:PATH``) are data and safe to load from anyone.
        """
        sb3_contrib = _require_sb3()
        return cls(scenario, model=sb3_contrib.MaskablePPO.load(str(path), device=device), device=device)

    def save(self, path: str | Path) -> None:
        """Save the model (a ``.zip`` of sb3)."""
        if self.model is None:
            raise RuntimeError("nothing to save: the agent has not learned yet")
        self.model.save(str(path))

    # -- the agent interface ---------------------------------------------------
    def learn(
        self, make_env: Callable[[], ModularProductionEnv], budget: int, seed: int | None = 0
    ) -> MaskablePPOAgent:
        """Train for ``budget`` environment steps on ``n_envs`` fresh environments from ``make_env``.

        A second call continues training the same model (on new environments).
        """
        sb3_contrib = _require_sb3()
        from stable_baselines3.common.vec_env import DummyVecEnv

        self._set_threads()

        venv = DummyVecEnv([make_env for _ in range(self.n_envs)])
        venv.seed(seed)
        if self.model is None:
            kwargs = dict(self.ppo_kwargs)
            n_steps = max(16, min(int(kwargs["n_steps"]), budget // self.n_envs))
            kwargs["n_steps"] = n_steps
            kwargs["batch_size"] = max(2, min(int(kwargs.get("batch_size") or 64), n_steps * self.n_envs))
            self.model = sb3_contrib.MaskablePPO(
                "MlpPolicy", venv, seed=seed, device=self.device, verbose=self.verbose, **kwargs
            )
            if not self.verbose:  # SB3's default logger would leave an empty folder in the temp dir per learn()
                from stable_baselines3.common.logger import Logger

                self.model.set_logger(Logger(folder=None, output_formats=[]))
        else:
            self.model.set_env(venv)
        if budget > 0:
            self.model.learn(total_timesteps=int(budget), reset_num_timesteps=False)
            self.trained_steps = int(self.model.num_timesteps)
        return self

    def _set_threads(self) -> None:
        if self.num_threads is not None:
            import torch

            torch.set_num_threads(self.num_threads)
        self._threads_set = True

    def reset(self, seed: int | None) -> None:
        """Nothing to reset: the greedy policy has no state."""

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> int:
        """The most probable valid action (greedy, deterministic)."""
        if self.model is None:
            raise RuntimeError("the MaskablePPO agent has not learned: call learn() or load a model first")
        if not self._threads_set:
            self._set_threads()
        mask = np.asarray(info["action_mask"], dtype=bool)
        if not mask.any():  # the cell is deadlocked; any answer is ignored
            return 0
        action, _ = self.model.predict(observation, deterministic=True, action_masks=mask)
        return int(action)


def make_agent(scenario: Scenario | str | None = None, **kwargs: Any) -> MaskablePPOAgent:
    """The factory for ``--agent mpcbench.adapters.sb3:make_agent``: an untrained agent that learns."""
    return MaskablePPOAgent(scenario, **kwargs)
