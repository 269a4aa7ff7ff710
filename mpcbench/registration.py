"""The Gymnasium id of the environment, ``mpcbench/ModularProduction-v0``, registered without importing Gymnasium.

``import mpcbench`` must stay light: the simulator (:mod:`mpcbench.sim`) and everything below it run without
Gymnasium, which only :mod:`mpcbench.env` needs. Gymnasium 1.x no longer loads plugins from entry points (its
``gymnasium.envs`` group was dropped in 1.0), so the id is registered by this package itself, by
:func:`register_env`, which needs nothing of the environment but its dotted path:

* :mod:`mpcbench.env` calls it when it is imported;
* ``import mpcbench`` calls it at once when Gymnasium is already imported (``import gymnasium as gym, mpcbench``),
  and otherwise asks to be called the moment Gymnasium finishes importing (:func:`register_on_gymnasium_import`,
  a one-shot import hook), so that ``import mpcbench`` before ``import gymnasium`` works the same.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
from types import ModuleType
from typing import Any

__all__ = ["ENTRY_POINT", "ENV_ID", "VECTOR_ENTRY_POINT", "register_env", "register_on_gymnasium_import"]

ENV_ID = "mpcbench/ModularProduction-v0"
ENTRY_POINT = "mpcbench.env:ModularProductionEnv"
VECTOR_ENTRY_POINT = "mpcbench.vector:ModularProductionVectorEnv"


def register_env() -> None:
    """Register :data:`ENV_ID` with Gymnasium (imports it; once: a second call changes nothing)."""
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(id=ENV_ID, entry_point=ENTRY_POINT, vector_entry_point=VECTOR_ENTRY_POINT)


class _Registering(importlib.abc.Loader):
    """Gymnasium's own loader, then :func:`register_env` once its module has run."""

    def __init__(self, loader: importlib.abc.Loader) -> None:
        self.loader = loader

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return self.loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        self.loader.exec_module(module)
        register_env()


class _OnGymnasiumImport(importlib.abc.MetaPathFinder):
    """Finds nothing itself: wraps the loader of the ``gymnasium`` package the first time it is imported."""

    def find_spec(self, name: str, path: Any = None, target: ModuleType | None = None) -> Any:
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)  # one shot, and the finders below find the real package
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None:
            spec.loader = _Registering(spec.loader)
        return spec


def register_on_gymnasium_import() -> None:
    """:func:`register_env` now when Gymnasium is imported already, else as soon as it is (never importing it)."""
    if "gymnasium" in sys.modules:
        register_env()
    elif not any(isinstance(f, _OnGymnasiumImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _OnGymnasiumImport())
