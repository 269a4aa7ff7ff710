"""Solve time of the CP-SAT cyclic optimum (issue 4's targets), replay certification included.

Run: ``python -m pytest benchmarks/bench_optimum.py --benchmark-only``. Targets on
2 cores: every paper set solved and replayed in at most 10 s; the bundled small
hard cells (2-3 machines, few WPCs) in at most 60 s each. No cache: each round
solves from scratch with the default settings (K <= 3, 15 s per K, 1 worker, seed 0).
"""

from __future__ import annotations

import pytest

from baselines.optimum import solve
from mpcbench.scenario import bundled_names

PAPER = {"paper-set-1": 72.0, "paper-set-2": 72.0, "paper-set-3": 36.0, "paper-set-4": 36.0, "paper-set-5": 72.0}
SMALL = [n for n in ("tight-2wpc", "onebuf-3wpc", "reentrant-3m") if n in bundled_names()]


@pytest.mark.parametrize("name", sorted(PAPER))
def test_solve_paper_set(benchmark, name: str) -> None:
    res = benchmark.pedantic(solve, args=(name,), kwargs={"cache": False}, rounds=1, iterations=1)
    assert res.replay_ok and res.pph == pytest.approx(PAPER[name]) and res.proven
    assert res.solve_s <= 10.0


@pytest.mark.parametrize("name", SMALL)
def test_solve_small_cell(benchmark, name: str) -> None:
    res = benchmark.pedantic(solve, args=(name,), kwargs={"cache": False}, rounds=1, iterations=1)
    benchmark.extra_info.update(pph=res.pph, exact_pph=res.exact_pph, status=res.status)
    assert res.replay_ok
    assert res.solve_s <= 60.0
