"""Where the package's data lives: the bundled scenarios, the bundled optimum cache, the shipped family policies,
the user's cache.

The scenarios, the committed optimum cache and the family policies ship inside the installed package (the build
maps the repository's ``scenarios/``, ``results/optimum-cache/`` and ``results/policies/`` to
``mpcbench.scenarios``, ``mpcbench.optimum_cache`` and ``mpcbench.policies``), so they are found the same way
from a checkout, an editable install or a wheel. The bundled scenarios form two *tiers* (:data:`TIERS`): ``small``, the hand-written cells
of the scenarios folder (the paper's sets and the harder small cells), and ``scale``, the generated family
cells of its ``families/`` subfolder (``mpcbench generate``); :func:`bundled_tier_dir` is the one place
that says which folder holds which tier. The bundled cache is read-only: results that a user's runs compute are written to the
user's cache folder (:func:`user_cache_dir`), never into the installed package.
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path

__all__ = [
    "TIERS",
    "bundled_cache_dir",
    "bundled_policy_dir",
    "bundled_scenario_dir",
    "bundled_tier_dir",
    "user_cache_dir",
]

# tier -> its folder under the bundled scenarios (in listing order: the small cells first)
TIERS: dict[str, str] = {"small": ".", "scale": "families"}


def _package_dir(package: str) -> Path:
    return Path(str(importlib.resources.files(package)))


def bundled_scenario_dir() -> Path:
    """The folder of the bundled scenario files: ``$MPCBENCH_SCENARIOS`` if set, else the package data."""
    env = os.environ.get("MPCBENCH_SCENARIOS")
    return Path(env) if env else _package_dir("mpcbench.scenarios")


def bundled_tier_dir(tier: str) -> Path:
    """The folder of one tier's bundled scenario files (:data:`TIERS`); ``ValueError`` for an unknown tier."""
    if tier not in TIERS:
        raise ValueError(f"unknown tier {tier!r}: expected one of {', '.join(TIERS)}")
    return bundled_scenario_dir() / TIERS[tier]


def bundled_cache_dir() -> Path:
    """The committed optimum cache, shipped read-only with the package."""
    return _package_dir("mpcbench.optimum_cache")


def bundled_policy_dir() -> Path:
    """The shipped family policies (their checkpoints and ``manifest.json``), read-only with the package."""
    return _package_dir("mpcbench.policies")


def user_cache_dir() -> Path:
    """The writable optimum cache: ``$MPCBENCH_OPTIMUM_CACHE``, else ``$XDG_CACHE_HOME/mpcbench/optimum``
    (``~/.cache/mpcbench/optimum`` when ``XDG_CACHE_HOME`` is unset)."""
    env = os.environ.get("MPCBENCH_OPTIMUM_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mpcbench" / "optimum"
