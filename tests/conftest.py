"""Test-session set-up: the optimum cache goes to a scratch folder seeded from ``results/``.

Tests then never write solver results for their random cells into the checkout,
yet reuse the committed cache of the bundled scenarios.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
if "MPCBENCH_OPTIMUM_CACHE" not in os.environ:
    _scratch = Path(tempfile.mkdtemp(prefix="mpcbench-optimum-cache-"))
    _committed = Path(__file__).resolve().parent.parent / "results" / "optimum-cache"
    if _committed.is_dir():
        shutil.copytree(_committed, _scratch, dirs_exist_ok=True)
    os.environ["MPCBENCH_OPTIMUM_CACHE"] = str(_scratch)
