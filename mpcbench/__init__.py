"""mpcbench: an open benchmark suite for modular production control.

One simulator (:mod:`mpcbench.sim`), a Gymnasium environment registered as
``mpcbench/ModularProduction-v0`` (:mod:`mpcbench.env`), the scoring protocol
(:mod:`mpcbench.bench`), classical rules and the provable optimum (:mod:`mpcbench.baselines`),
PPO agents (:mod:`mpcbench.agents`) and the reports (:mod:`mpcbench.report`).

Importing the package does not import Gymnasium: the id is registered when Gymnasium is (or has been)
imported (:mod:`mpcbench.registration`), so ``import gymnasium as gym, mpcbench`` then
``gym.make("mpcbench/ModularProduction-v0")`` works, and the simulator runs without Gymnasium.
"""

from .registration import ENV_ID, register_on_gymnasium_import

__version__ = "0.1.0"

__all__ = ["ENV_ID", "__version__"]

register_on_gymnasium_import()
