"""The versions a sweep's records carry: the suite, Python, the libraries that change results, the git commit, and
the machine where it matters (:mod:`mpcbench.machine`: the CPU model and torch's CPU capability)."""

from __future__ import annotations

import contextlib
import importlib.metadata
import platform
import subprocess
from pathlib import Path
from typing import Any

from .. import __version__
from ..machine import cpu_model, torch_cpu_capability

__all__ = ["versions"]

_LIBRARIES = ("numpy", "scipy", "gymnasium", "torch", "ortools", "pandas", "matplotlib", "sb3-contrib")
_CHECKOUT = Path(__file__).resolve().parents[2]  # the source checkout, when installed from one


def versions() -> dict[str, Any]:
    """Versions of the suite, Python and the libraries that change results, the CPU model and torch's CPU
    capability; the git commit when known."""
    out: dict[str, Any] = {"mpcbench": __version__, "python": platform.python_version(), "cpu": cpu_model()}
    for dist in _LIBRARIES:
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            out[dist] = importlib.metadata.version(dist)
    capability = torch_cpu_capability()
    if capability is not None:
        out["torch_cpu_capability"] = capability
    try:
        commit = subprocess.run(
            ["git", "-C", str(_CHECKOUT), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, timeout=5
        ).stdout.strip()
        if commit:
            dirty = subprocess.run(
                ["git", "-C", str(_CHECKOUT), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                timeout=5,
            ).stdout.strip()
            out["git"] = commit + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return out
