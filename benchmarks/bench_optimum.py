"""Solve time of the CP-SAT cyclic optimum (the targets), replay certification included.

Run: ``python -m pytest benchmarks/bench_optimum.py --benchmark-only``. Targets on
2 cores: every paper set solved and replayed in at most 10 s; the bundled small
hard cells (2-3 machines, few WPCs) in at most 60 s each. No cache: each round
solves from scratch with the default settings (K <= 3, 15 s per K, 1 worker, seed 0).
Beyond the paper: flex-alt (alternative machines) at its exact optimum, the 2-AGV line at its bound, and
the scale target: generated 20-station, 4-AGV cells (``line-20``, ``jobshop-20``), a certified
schedule and a bound within 120 s, the gap in ``extra_info``.
"""

from __future__ import annotations

import pytest
from mpcbench.baselines.optimum import solve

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


def test_solve_flex_alt(benchmark) -> None:
    """Alternative machines, one AGV: the exact optimum 85.71 PPH (2 products per 84 s)."""
    res = benchmark.pedantic(solve, args=("flex-alt",), kwargs={"cache": False}, rounds=1, iterations=1)
    benchmark.extra_info.update(pph=res.pph, status=res.status, upper=res.upper_bound_pph)
    assert res.replay_ok and res.pph == pytest.approx(3600 * 2 / 84)


def test_solve_two_agv_line(benchmark) -> None:
    """Two AGVs, 4-machine line: the fleet model meets the bottleneck bound, the replay certifies it."""
    res = benchmark.pedantic(solve, args=("line-4m-2agv",), kwargs={"cache": False}, rounds=1, iterations=1)
    benchmark.extra_info.update(pph=res.pph, status=res.status)
    assert res.proven and res.pph == pytest.approx(72.0)


@pytest.mark.parametrize("family", ["line-20", "jobshop-20"])
def test_solve_20_station_4_agv_cell(benchmark, family: str) -> None:
    """the scale target: a generated 20-station, 4-AGV cell; one release cycle per period (k_max 1),
    a certified cyclic schedule and a bound within 120 s (the heuristics first, then CP-SAT with the rest of
    the 80 s); the gap is reported (``extra_info``)."""
    import tomllib

    from mpcbench.families import generate
    from mpcbench.scenario import parse_scenario

    sc = parse_scenario(tomllib.loads(generate(family, 0, n_agv=4)), f"{family}-seed0-4agv")
    res = benchmark.pedantic(
        solve,
        args=(sc,),
        kwargs={"cache": False, "k_max": 1, "deterministic_time": 5.0, "windowed_budget": 0},
        rounds=1,
        iterations=1,
    )
    gap = None if not res.upper_bound_pph else 1 - res.pph / res.upper_bound_pph
    benchmark.extra_info.update(
        pph=res.pph,
        cpsat_pph=res.cpsat_pph,
        upper=res.upper_bound_pph,
        gap=gap,
        status=res.status,
        source=res.source,
        period_s=res.period_s,
        products=res.products_per_cycle,
        solve_s=res.solve_s,
        msg=res.message,
    )
    print(f"{family}: {res.pph:.2f} PPH ({res.source}), bound {res.upper_bound_pph}, {res.solve_s:.1f} s")
    assert res.upper_bound_pph is not None and res.solve_s <= 120.0
    assert 0 < res.pph <= res.upper_bound_pph * (1 + 1e-9) and res.status in ("feasible", "optimal")
