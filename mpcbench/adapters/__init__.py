"""Adapters for the RL tools users already have.

* :mod:`mpcbench.adapters.sb3`: sb3-contrib's MaskablePPO as an agent of the suite
  (``--agent mpcbench.adapters.sb3:make_agent``; needs the extra ``mpcbench[sb3]``);
* :mod:`mpcbench.adapters.suite`: the suite's own PPO agents behind the agent interface (``mpcbench check``).

Vector environments are not an adapter: :class:`mpcbench.vector.ModularProductionVectorEnv` is the registered id's
vector entry point (``gymnasium.make_vec("mpcbench/ModularProduction-v0", num_envs=N, scenario=...)``).
Nothing heavy is imported here: each adapter imports its library when used.
"""
