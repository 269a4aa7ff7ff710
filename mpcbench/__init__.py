"""mpcbench: an open benchmark suite for modular production control.

One simulator (:mod:`mpcbench.sim`), a Gymnasium environment registered as
``mpcbench/ModularProduction-v0`` (:mod:`mpcbench.env`), the scoring protocol
(:mod:`mpcbench.bench`), classical rules and the provable optimum (:mod:`mpcbench.baselines`),
PPO agents (:mod:`mpcbench.agents`) and the reports (:mod:`mpcbench.report`).
"""

from gymnasium.envs.registration import register as _register
from gymnasium.envs.registration import registry as _registry

__version__ = "0.1.0"

ENV_ID = "mpcbench/ModularProduction-v0"

if ENV_ID not in _registry:
    _register(
        id=ENV_ID,
        entry_point="mpcbench.env:ModularProductionEnv",
        vector_entry_point="mpcbench.vector:ModularProductionVectorEnv",
    )
