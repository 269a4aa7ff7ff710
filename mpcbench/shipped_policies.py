"""The family policies shipped with the package: one ``dispatch`` checkpoint per family, each with its card.

They live in the repository's ``results/policies/`` (``manifest.json`` and a checkpoint per family) and are installed
as package data (``mpcbench.policies``, :func:`mpcbench.resources.bundled_policy_dir`), so that a policy is named the
same way from a checkout and from a wheel, by the controller ``family:NAME`` (``family:line-12``;
:func:`mpcbench.controllers.make_controller`); ``mpcbench policies`` lists them. The manifest maps a family name to::

    {"controller": "family:line-12", "checkpoint": "line-12.pt", "training_seeds": [1, 2, ...], "card": {...}}

``checkpoint`` is relative to the manifest's own folder (never to the current one); ``card`` says how the policy was
made (its features, budget, CPU seconds, the stations and fleets of its training cells, their best rules, its Config:
``experiments/ship_family_policy.py`` writes it). The sweep evaluates these policies zero-shot on the bundled cells of
their family (:mod:`mpcbench.sweep.family_policies`, whose manifests are the same format).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import did_you_mean
from .resources import bundled_policy_dir

__all__ = ["PREFIX", "ShippedPolicy", "read_manifest", "shipped_manifest", "shipped_policies", "shipped_policy"]

PREFIX = "family:"  # the controller spec of a shipped policy: family:NAME


@dataclass(frozen=True)
class ShippedPolicy:
    """One shipped policy: the family it was trained on, its checkpoint file, the family seeds of its training
    cells and its card."""

    name: str
    checkpoint: Path
    training_seeds: tuple[int, ...]
    card: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def controller(self) -> str:
        """The controller spec that names it (``family:line-12``)."""
        return PREFIX + self.name


def shipped_manifest() -> Path:
    """The manifest of the shipped policies (package data)."""
    return bundled_policy_dir() / "manifest.json"


def _entry(path: Path, name: str, entry: Any) -> ShippedPolicy:
    def bad(fld: str, expected: str, got: Any) -> ValueError:
        return ValueError(f"{path}: {name}.{fld}: expected {expected}, got {got!r}")

    if not isinstance(entry, dict):
        raise bad("(entry)", "an object with controller, checkpoint, training_seeds and card", entry)
    if entry.get("controller") != PREFIX + name:
        raise bad("controller", repr(PREFIX + name), entry.get("controller"))
    ck = entry.get("checkpoint")
    if not isinstance(ck, str) or not ck or Path(ck).is_absolute() or ".." in Path(ck).parts:
        raise bad("checkpoint", "a file name beside the manifest", ck)
    seeds = entry.get("training_seeds")
    if not isinstance(seeds, list) or not all(type(s) is int and s >= 0 for s in seeds):
        raise bad("training_seeds", "a list of integers >= 0", seeds)
    card = entry.get("card", {})
    if not isinstance(card, dict):
        raise bad("card", "an object", card)
    return ShippedPolicy(name, path.parent / ck, tuple(seeds), card)


def shipped_policies() -> list[ShippedPolicy]:
    """Every shipped policy, in the manifest's order (sorted by name); ``ValueError`` naming the file and the field
    when the manifest does not read."""
    path = shipped_manifest()
    return [_entry(path, name, entry) for name, entry in read_manifest(path).items()]


def read_manifest(path: Path) -> dict[str, Any]:
    """A manifest of family policies as JSON (the shipped one or a user's): an object mapping family names to
    policies; ``ValueError`` naming the file and what was expected when it does not read as one."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: expected a JSON object mapping family names to policies ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object mapping family names to policies, got {type(data).__name__}")
    return data


def shipped_policy(name: str) -> ShippedPolicy:
    """The shipped policy of family ``name``; ``ValueError`` listing the shipped ones (and the closest) otherwise."""
    policies = {p.name: p for p in shipped_policies()}
    if name not in policies:
        raise ValueError(
            f"{PREFIX}{name}: no such shipped family policy; expected one of "
            f"{', '.join(PREFIX + n for n in policies)}{did_you_mean(PREFIX + name, [PREFIX + n for n in policies])}"
        )
    return policies[name]
