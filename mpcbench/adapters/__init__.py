"""Adapters for the RL tools users already have.

* :mod:`mpcbench.adapters.sb3`: sb3-contrib's MaskablePPO as an agent of the suite
  (``--agent mpcbench.adapters.sb3:make_agent``; needs the extra ``mpcbench[sb3]``);
* :mod:`mpcbench.adapters.vector`: ``gymnasium.make_vec`` of the registered id and
  its stacked action masks.

Nothing heavy is imported here: each adapter imports its library when used.
"""
