"""The machine a result was made on, where it changes results: the CPU model and the vector kernels torch's CPU
operators run with (its CPU capability, e.g. ``AVX2``; the environment variable ``ATEN_CPU_CAPABILITY`` chooses a
lower one, such as ``default``). A learned agent's training depends on both: the same seed may train to another
policy with other kernels, since their floating-point sums differ in the last bits.

A leaf module (it imports nothing of the suite): the checkpoints (:mod:`mpcbench.agents.checkpoint`) and the
sweep's records (:mod:`mpcbench.sweep.versions`) both ask it.
"""

from __future__ import annotations

import contextlib
import platform
from pathlib import Path

__all__ = ["cpu_model", "torch_cpu_capability"]


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else what :mod:`platform` says)."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    return platform.processor() or platform.machine()


def torch_cpu_capability() -> str | None:
    """The vector kernels torch's CPU operators run with here (``DEFAULT``, ``AVX2``, ``AVX512``, ...); None
    without torch."""
    try:
        import torch
    except ImportError:
        return None
    return str(torch.backends.cpu.get_cpu_capability())
