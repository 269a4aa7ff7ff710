"""Speed of the exact optimum: states/s of the decision-state graph build, and the solve on a built graph.

Run: ``python -m pytest benchmarks/bench_exact.py --benchmark-only``. The build
(one ``Cell.clone()`` + ``step`` + ``state_key`` per edge) dominates; its states/s
figure is stored in ``extra_info``, so it shows in ``--benchmark-json`` output.
"""

from __future__ import annotations

import dataclasses

import pytest
from mpcbench.baselines.optimum.exact import build_graph, max_cycle_ratio

from mpcbench.scenario import resolve_scenario

CELLS = {
    "paper-set-1-wpc3": ("paper-set-1", 3),  # 396 states
    "paper-set-5": ("paper-set-5", None),  # 2,578 states
    "paper-set-1-wpc4": ("paper-set-1", 4),  # 5,039 states
}


def scenario(cell: str):
    name, n_wpc = CELLS[cell]
    sc = resolve_scenario(name)
    return sc if n_wpc is None else dataclasses.replace(sc, n_wpc=n_wpc)


@pytest.mark.parametrize("cell", list(CELLS))
def test_build_graph(benchmark, cell):
    sc = scenario(cell)
    g = benchmark.pedantic(build_graph, args=(sc,), rounds=3, iterations=1)
    assert g is not None
    benchmark.extra_info["states"] = g.n_states
    benchmark.extra_info["edges"] = g.n_edges
    benchmark.extra_info["states_per_s"] = g.n_states / benchmark.stats.stats.mean


@pytest.mark.parametrize("cell", ["paper-set-1-wpc4"])
def test_solve(benchmark, cell):
    g = build_graph(scenario(cell))
    assert g is not None
    sol = benchmark(max_cycle_ratio, g.n_states, g.src, g.dst, g.elapsed, g.dropped)
    assert sol.ratio * 3600 == 72
    benchmark.extra_info["states"] = g.n_states
