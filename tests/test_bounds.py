"""The analytic upper bounds of :mod:`mpcbench.bounds`: hand-computed values, and validity against the exact optimum.

Paper cell (docs/spec.md section 6, Table 2 travel matrix), one product M1 50 s then M2 50 s:

* machine: each machine works 50 s per product -> 3600 / 50 = 72 PPH.
* AGV: loaded moves source->M1.IB 10, M1.OB->M2.IB 4, M2.OB->sink 9 = 23 s. Empty
  moves pair drops {M1.IB, M2.IB, sink} with pickups {source, M1.OB, M2.OB}; the
  cheapest pairing is M1.IB->M1.OB 1, M2.IB->M2.OB 1, sink->source 21 = 23 s
  (any other pairing uses a 10+ s move instead of a 1 s one). 46 s per product ->
  3600 / 46 = 78.26 PPH.
* WPC: sojourn 10 + 50 + 4 + 50 + 9 = 123 s -> 10 WPCs: 36000 / 123 = 292.68 PPH;
  5 WPCs (set 2): 146.34; 1 WPC: 29.27 (the optimum is 25: the bound ignores the
  AGV's empty return sink->source, 21 s).
"""

from __future__ import annotations

import dataclasses
import math
import random

import numpy as np
import pytest
from mpcbench.baselines.optimum.exact import exact_optimum

from mpcbench.bounds import Bounds, _agv_lp, agv_cycle_time, machine_cycle_load, min_sojourn, simple_bounds
from mpcbench.scenario import Scenario, parse_scenario, resolve_scenario

PAPER_TIMES = [
    [0, 10, 15, 15, 21, 21],
    [10, 0, 1, 15, 21, 21],
    [15, 15, 0, 4, 15, 15],
    [15, 15, 4, 0, 1, 15],
    [21, 21, 15, 15, 0, 9],
    [21, 21, 15, 15, 9, 0],
]


def paper_cell(products, release=None, n_wpc=10, n_buf=3, n_dl=4, **transport):
    d = {
        "name": "t",
        "cell": {"n_wpc": n_wpc, "n_buf": n_buf, "n_dl": n_dl, "machines": ["M1", "M2"]},
        "transport": {"times": PAPER_TIMES, **transport},
        "products": [{"name": n, "ops": [{"machine": m, "time": t} for m, t in ops]} for n, ops in products],
    }
    if release:
        d["release_sequence"] = release
    return parse_scenario(d)


@pytest.mark.parametrize(
    ("name", "machine", "agv_s", "wpc_s", "n_wpc"),
    [
        # set 1: see the module docstring
        ("paper-set-1", 72.0, 46, 123, 10),
        # set 2: as set 1 with 5 WPCs
        ("paper-set-2", 72.0, 46, 123, 5),
        # set 3: M1, M2, M1, M2, 50 s each: each machine 100 s -> 36. Loaded 10+4+21+4+9 = 48;
        # empty: IB->own OB 1 s four times + sink->source 21 = 25; 73 s -> 49.32. Sojourn 48 + 200 = 248.
        ("paper-set-3", 36.0, 73, 248, 10),
        # set 4: M2 100 s -> 36; travel as set 1 (46 s); sojourn 23 + 150 = 173.
        ("paper-set-4", 36.0, 46, 173, 10),
        # set 5: buffers do not enter any bound: as set 1.
        ("paper-set-5", 72.0, 46, 123, 10),
    ],
)
def test_paper_sets(name, machine, agv_s, wpc_s, n_wpc):
    b = simple_bounds(resolve_scenario(name))
    assert b.machine == pytest.approx(machine, rel=1e-12)
    assert b.agv == pytest.approx(3600 / agv_s, rel=1e-12)
    assert b.wpc == pytest.approx(3600 * n_wpc / wpc_s, rel=1e-12)
    assert b.best == min(b.machine, b.agv, b.wpc) == pytest.approx(machine)
    d = b.to_dict()
    assert d["best"] == b.best and set(d) == {"machine", "agv", "wpc", "best"}


def test_one_wpc_bound_is_valid_but_not_tight():
    sc = dataclasses.replace(resolve_scenario("paper-set-1"), n_wpc=1)
    b = simple_bounds(sc)
    assert b.wpc == pytest.approx(3600 / 123)  # 29.27 >= the optimum 25.0
    assert b.best == pytest.approx(3600 / 123)


def test_two_product_types_per_release_cycle():
    # P1: M1 50, M2 50; P2: M2 50, M1 50; release P1, P2.
    # machine: M1 and M2 each 100 s per cycle of 2 -> 3600 * 2 / 100 = 72.
    # AGV: loaded P1 23, P2 source->M2.IB 15 + M2.OB->M1.IB 21 + M1.OB->sink 15 = 51 -> 74;
    # empty: four IB->own OB moves 1 s + two sink->source 21 s = 46 -> 120 s per cycle -> 7200 / 120 = 60.
    # WPC: sojourns 123 and 51 + 100 = 151 -> 10 * 2 * 3600 / 274 = 262.77.
    sc = paper_cell([("P1", [("M1", 50), ("M2", 50)]), ("P2", [("M2", 50), ("M1", 50)])], release=["P1", "P2"])
    b = simple_bounds(sc)
    assert b.machine == pytest.approx(72.0)
    assert b.agv == pytest.approx(60.0)
    assert b.wpc == pytest.approx(72000 / 274)
    assert min_sojourn(sc, 1) == 151


def test_handling_times():
    # set 1 with load 2 s and unload 3 s: 3 moves per product, 5 s each.
    sc = paper_cell([("P1", [("M1", 50), ("M2", 50)])], load_time=2, unload_time=3)
    b = simple_bounds(sc)
    assert agv_cycle_time(sc) == 46 + 15
    assert min_sojourn(sc, 0) == 123 + 15
    assert b.agv == pytest.approx(3600 / 61)
    assert b.wpc == pytest.approx(36000 / 138)


def test_alternatives_split_load_by_lp():
    # op 1 on M1 or M2 (100 s), op 2 on M1 (50 s): best split puts 1/4 of op 1 on M1:
    # M1 25 + 50 = 75, M2 75 -> 3600 / 75 = 48. (An even split, M1 100, would claim 36: too low, invalid.)
    sc = paper_cell([("P1", [(["M1", "M2"], 100), ("M1", 50)])])
    assert machine_cycle_load(sc) == pytest.approx(75.0)
    assert simple_bounds(sc).machine == pytest.approx(48.0)
    assert simple_bounds(sc).machine >= 48.0  # the LP margin only loosens the bound


def test_agv_lp_matches_assignment_without_alternatives():
    for name in ("paper-set-1", "paper-set-3", "paper-set-4"):
        sc = resolve_scenario(name)
        assert _agv_lp(sc) == pytest.approx(agv_cycle_time(sc))
    sc = paper_cell([("P1", [("M1", 50), ("M2", 50)]), ("P2", [("M2", 50), ("M1", 50)])], release=["P1", "P2", "P2"])
    assert _agv_lp(sc) == pytest.approx(agv_cycle_time(sc))


def test_agv_lp_with_alternatives_is_below_every_pure_route():
    # with alternatives the LP may mix routes; it must not exceed the cheapest pure route
    sc = paper_cell([("P1", [(["M1", "M2"], 50), (["M1", "M2"], 50)])])
    pure = []
    for m1 in ("M1", "M2"):
        for m2 in ("M1", "M2"):
            pure.append(agv_cycle_time(paper_cell([("P1", [(m1, 50), (m2, 50)])])))
    assert agv_cycle_time(sc) <= min(pure) + 1e-9
    assert math.isfinite(simple_bounds(sc).agv)


def test_bounds_dataclass():
    b = Bounds(machine=math.inf, agv=10.0, wpc=20.0)
    assert b.best == 10.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        b.agv = 1.0  # type: ignore[misc]


def random_cell(seed: int):
    """2-3 machines, 1-4 WPCs, re-entrant routes, alternatives, sometimes two product types."""
    r = random.Random(seed)
    names = [f"M{i + 1}" for i in range(r.randint(2, 3))]
    n_loc = 2 * len(names) + 2
    pos = [(r.randint(0, 10), r.randint(0, 10)) for _ in range(n_loc)]
    times = [
        [0 if i == j else max(1, abs(a[0] - b[0]) + abs(a[1] - b[1])) for j, b in enumerate(pos)]
        for i, a in enumerate(pos)
    ]

    def ops():
        out = []
        for _ in range(r.randint(1, 3)):
            mach = r.sample(names, 2) if r.random() < 0.3 else r.choice(names)
            out.append({"machine": mach, "time": r.randint(1, 40)})
        return out

    products = [{"name": f"P{i}", "ops": ops()} for i in range(r.randint(1, 2))]
    d = {
        "name": f"rand-{seed}",
        "cell": {"n_wpc": r.randint(1, 4), "machines": [{"name": n, "n_buf": r.randint(1, 2)} for n in names]},
        "transport": {"times": times, "load_time": r.choice([0, 0, 1]), "unload_time": r.choice([0, 0, 2])},
        "products": products,
    }
    if len(products) > 1:
        d["release_sequence"] = [r.choice(["P0", "P1"]) for _ in range(r.randint(2, 3))]
    return parse_scenario(d)


def test_bounds_are_valid_upper_bounds_of_the_exact_optimum():
    checked = 0
    for seed in range(40):
        sc = random_cell(seed)
        res = exact_optimum(sc, max_states=3000)
        if res is None:
            continue
        checked += 1
        b = simple_bounds(sc)
        assert res.pph <= b.best * (1 + 1e-9), (seed, res.pph, b)
    assert checked >= 25


# -- stochastic scenarios: the availability-adjusted bounds ---------------------------------------------------------
def test_expected_draws_are_those_of_the_simulators_rounded_draws():
    from mpcbench.bounds import _expected_draw, expected_op_time

    rng = np.random.default_rng(0)
    n = 400_000
    for mean in (0.3, 2.0, 120.0):  # small means: max(1, round(.)) moves the mean a lot
        mc = np.maximum(1, np.round(rng.exponential(mean, n))).mean()
        sd = max(mean, 1.0) / math.sqrt(n)
        assert abs(_expected_draw(mean, "exponential") - mc) < 5 * sd, (mean, mc)
    assert _expected_draw(0.3, "exponential") > 1.0  # never below the 1 s floor
    assert _expected_draw(120.4, "fixed") == 120.0
    for seconds, cv in ((50, 0.2), (3, 0.5), (1, 1.0)):
        sigma2 = math.log1p(cv * cv)
        x = rng.lognormal(-0.5 * sigma2, math.sqrt(sigma2), n)
        mc = np.maximum(0, np.round(seconds * x)).mean()
        assert abs(expected_op_time(seconds, cv) - mc) < 5 * seconds * max(cv, 0.1) / math.sqrt(n) + 1e-3
    assert expected_op_time(50, 0.0) == 50.0


def test_availability_bounds_on_the_bundled_stochastic_cells():
    from mpcbench.bounds import availability, availability_bounds

    det = simple_bounds(resolve_scenario("paper-set-1"))
    bd = resolve_scenario("paper-set-1-breakdowns")  # MTBF 1800 s, MTTR 120 s on both machines
    a = availability(bd)
    assert a == pytest.approx([1800 / 1920] * 2, abs=1e-5)
    b = availability_bounds(bd)
    assert b.machine == pytest.approx(72 * a[0]) and b.agv == det.agv and b.wpc == det.wpc
    noise = availability_bounds(resolve_scenario("paper-set-1-noise"))  # mean-preserving, 50 s: E = 50.0
    assert noise.machine == pytest.approx(72.0, rel=1e-4)
    assert availability_bounds(resolve_scenario("paper-set-1")) == det  # deterministic: the simple bounds


def _with_dynamics(name: str, **dyn) -> Scenario:
    from mpcbench.scenario import Breakdowns, Dynamics

    bd = dyn.pop("breakdowns", None)
    return dataclasses.replace(
        resolve_scenario(name), dynamics=Dynamics(breakdowns=None if bd is None else Breakdowns(*bd), **dyn)
    )


@pytest.mark.parametrize(
    "sc",
    [
        _with_dynamics("paper-set-1", breakdowns=(300, 300)),  # availability 1/2: bound 36 PPH
        _with_dynamics("paper-set-4", breakdowns=(200, 100, "fixed", (1,))),  # only the bottleneck M2 fails
        _with_dynamics("flex-alt", breakdowns=(400, 200), processing_cv=0.5),  # alternatives and noise
    ],
    ids=["set1-half-up", "set4-bottleneck-fixed", "flex-alt-noise"],
)
def test_no_rule_beats_the_availability_bound_over_a_long_run(sc: Scenario):
    """Long runs (40,000 s, 3 seeds) of every rule stay under the bound, the bound is below the deterministic one."""
    from mpcbench.bench import evaluate
    from mpcbench.bounds import availability_bounds
    from mpcbench.controllers import make_controller

    b = availability_bounds(sc)
    assert b.best < simple_bounds(sc).best
    for rule in ("fifo", "nearest", "bottleneck-first"):
        res = evaluate(make_controller(rule, sc), sc, seeds=range(3), horizon_s=40_000)
        # 1%: a finite window may count a few products more than the long-run rate (set 4, fixed: 24.03 vs 24)
        assert res.pph <= b.best * 1.01, (rule, res.pph, b)
