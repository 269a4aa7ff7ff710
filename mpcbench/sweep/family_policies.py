"""Family policies: learned controllers trained on several cells of one family, evaluated zero-shot by the sweep.

A manifest (by default the shipped one, :func:`mpcbench.shipped_policies.shipped_manifest`: ``results/policies/``,
installed with the package) maps a family name of :data:`mpcbench.families.FAMILIES` (``line-12``) to the policy
trained on that family::

    {"line-12": {"controller": "family:line-12", "training_seeds": [1, 2, 3], ...}}

``controller`` is a spec that ``--controller`` loads: ``family:NAME`` for a shipped policy, or ``dispatch:PATH``
(relative to the folder the command runs in) for one's own; ``training_seeds`` are the family seeds of the cells it
trained on. Other keys of an entry, and top-level keys that name no family, are left alone. The sweep evaluates
each policy on every bundled scale cell of its family (:func:`mpcbench.sweep.plan.plan_jobs`): a cell of a seed it
did not train on is a zero-shot test. A manifest path that is absent gives no such jobs.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..controllers import FAMILY
from ..errors import UserError
from ..families import FAMILIES
from ..shipped_policies import read_manifest, shipped_manifest, shipped_policy

__all__ = ["FAMILY_POLICY_LABEL", "FamilyPolicy", "load_family_policies"]

FAMILY_POLICY_LABEL = "family-policy"  # the store's label (one column of the scale table) of every family policy


@dataclass(frozen=True)
class FamilyPolicy:
    """One family's policy: the controller spec, the family seeds it trained on, and a fingerprint of its entry
    and of the checkpoint file the spec names (so that a retrained policy's records are redone)."""

    family: str
    controller: str
    training_seeds: tuple[int, ...]
    fingerprint: str

    def key_fields(self) -> dict[str, Any]:
        """What an evaluation of this policy adds to its job's config (its record's key)."""
        return {"family": self.family, "training_seeds": list(self.training_seeds), "policy": self.fingerprint}


def _checkpoint(controller: str, root: Path) -> Path | None:
    """The checkpoint file a controller spec names (a shipped policy's, or a path relative to ``root``), if any."""
    head, sep, tail = controller.partition(":")
    if not sep:
        return None
    if head == FAMILY:
        try:
            return shipped_policy(tail).checkpoint
        except ValueError:
            return None  # the sweep's check of the controllers says why
    path = Path(tail)
    return path if path.is_absolute() else root / path


def _fingerprint(entry: dict[str, Any], controller: str, root: Path) -> str:
    h = hashlib.sha256(json.dumps(entry, sort_keys=True, default=str).encode())
    path = _checkpoint(controller, root)
    if path is not None and path.is_file():
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


def load_family_policies(path: str | Path | None = None, root: str | Path = ".") -> list[FamilyPolicy]:
    """The family policies of the manifest at ``path`` (None: the shipped policies; [] when there is no such file);
    ``root`` is the folder the controllers' paths are relative to (the current one). A manifest that does not read
    raises :class:`~mpcbench.errors.UserError` naming the file, the field and what was expected."""
    p = shipped_manifest() if path is None else Path(path)
    if not p.is_file():
        return []
    try:
        data = read_manifest(p)
    except ValueError as e:
        raise UserError(str(e)) from None
    out = []
    for family, entry in data.items():
        if family not in FAMILIES:
            continue  # metadata, or a policy of no bundled family
        if not isinstance(entry, dict):
            raise UserError(f"{p}: {family}: expected an object with controller and training_seeds")
        controller = entry.get("controller")
        if not isinstance(controller, str) or not controller:
            raise UserError(
                f"{p}: {family}.controller: expected a controller spec (family:NAME, dispatch:PATH, ...), got "
                f"{controller!r}"
            )
        seeds = entry.get("training_seeds")
        if not isinstance(seeds, list) or not all(type(s) is int and s >= 0 for s in seeds):
            raise UserError(f"{p}: {family}.training_seeds: expected a list of integers >= 0, got {seeds!r}")
        out.append(FamilyPolicy(family, controller, tuple(seeds), _fingerprint(entry, controller, Path(root))))
    return out
