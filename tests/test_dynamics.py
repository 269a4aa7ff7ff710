"""Stochastic dynamics (scenario ``[dynamics]``): breakdowns and processing-time noise.

What a production engineer expects, checked on the simulator and the environment:

* a breakdown suspends the running operation, which resumes after the repair with
  the time it had left; a down machine starts nothing; a new time to failure is
  drawn after every repair (exact timelines with ``distribution = "fixed"``);
* over a long run a machine is up MTBF / (MTBF + MTTR) of the time, and up and
  down times have the exponential's mean and coefficient of variation;
* processing times are lognormal with the given coefficient of variation, mean
  preserved, whole seconds;
* nothing is lost: at every request the WPCs at the source, on AGVs and at the
  machines add up to ``n_wpc``, and every released product is either in the cell
  or finished;
* the same seed gives the same trajectory, different seeds differ; ``evaluate``
  scores a stochastic scenario over 10 seeds with a confidence interval; the
  optional machine-up bit of the observation is ``view.machines[k].up``.
"""

from __future__ import annotations

import dataclasses
import signal
from typing import Any

import numpy as np
import pytest

from mpcbench.bench import evaluate
from mpcbench.env import ModularProductionEnv
from mpcbench.scenario import Breakdowns, Dynamics, Scenario, parse_scenario, resolve_scenario
from mpcbench.sim import Cell

BREAKDOWNS = "paper-set-1-breakdowns"
NOISE = "paper-set-1-noise"


def _one_machine(op_time: int, dynamics: dict[str, Any]) -> Scenario:
    """One machine, one AGV: source -> M1.IB 10 s, M1.IB -> M1.OB 1 s, everything else 10 s."""
    times = [[0 if i == j else 10 for j in range(4)] for i in range(4)]
    times[1][2] = times[2][1] = 1
    data = {
        "name": "one-machine",
        "cell": {"n_wpc": 3, "n_buf": 2, "machines": ["M1"], "n_agv": 1},
        "transport": {"times": times},
        "products": [{"name": "P", "ops": [{"machine": "M1", "time": op_time}]}],
        "dynamics": dynamics,
    }
    return parse_scenario(data, file="one-machine")


def _random_play(cell: Cell, rng: np.random.Generator, steps: int, check=None) -> None:
    """Uniformly random valid actions; ``check(cell)`` at every request."""
    for _ in range(steps):
        if cell.deadlock:
            break
        if check is not None:
            check(cell)
        valid = [i for i, v in enumerate(cell.mask) if v]
        cell.step(valid[int(rng.integers(len(valid)))])


class _FirstValid:
    """A deterministic controller: the first valid action."""

    name = "first-valid"

    def reset(self, seed: int | None) -> None:
        pass

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> int:
        return int(np.flatnonzero(info["action_mask"])[0])


# -- exact timelines: suspension, no start while down, a new time to failure after each repair --


def test_breakdown_suspends_the_operation_and_it_resumes_with_the_time_left():
    # Fixed MTBF 55 s, MTTR 20 s: M1 is down in [55, 75), [130, 150), ... The product
    # is dropped at t = 10 and needs 50 s: it runs 10-55 (45 s) and 75-80 (5 s), so it
    # reaches OB at t = 80 (60 without breakdowns; 125 if it restarted from scratch).
    sc = _one_machine(50, {"breakdowns": {"mtbf": 55, "mttr": 20, "distribution": "fixed"}})
    cell = Cell(sc)
    src, ib, ob = 0, 1, 2
    cell.step(src)  # pickup at t = 0 (the AGV stands at the source)
    assert cell.time == 0
    cell.step(ib)
    assert cell.time == 10
    m = cell.view.machines[0]
    assert m.up and m.slot is not None and m.finish == 60
    elapsed, _ = cell.step(ob)  # the AGV waits at the OB parking for its product
    assert cell.time == 80 and elapsed == 70
    assert cell.agvs[0].load is not None


def test_the_view_shows_the_work_left_on_a_suspended_operation():
    # Fixed MTBF 15 s, MTTR 20 s: M1 is down in [15, 35). The product dropped at t = 10 runs 5 s, then
    # waits with 45 s left; at t = 20 (the AGV has fetched the next product) the view says so.
    sc = _one_machine(50, {"breakdowns": {"mtbf": 15, "mttr": 20, "distribution": "fixed"}})
    cell = Cell(sc)
    cell.step(0)
    cell.step(1)
    assert cell.view.machines[0].suspended_s is None
    cell.step(0)
    assert cell.time == 20
    m = cell.view.machines[0]
    assert not m.up and m.finish is None and m.suspended_s == 45 and m.slot is not None


def test_a_down_machine_starts_nothing():
    # Fixed MTBF 5 s, MTTR 20 s: down in [5, 25), [30, 50), ...; up 5 s in every 25 s.
    # The product arrives at t = 10 while M1 is down: it waits in IB until the repair
    # at 25, then needs ten 5-second up periods: [25, 30), ..., [250, 255) -> OB at 255.
    sc = _one_machine(50, {"breakdowns": {"mtbf": 5, "mttr": 20, "distribution": "fixed"}})
    cell = Cell(sc)
    cell.step(0)
    cell.step(1)
    assert cell.time == 10
    m = cell.view.machines[0]
    assert not m.up
    assert m.slot is None and len(m.ib) == 1 and m.finish is None
    assert cell.mask == [1, 0, 0, 0]  # nothing in the slot or OB to fetch yet
    cell.step(0)  # a second product: picked at t = 20, M1 still down
    assert cell.time == 20 and len(cell.view.machines[0].ib) == 1
    cell.step(1)  # dropped at t = 30: the first product ran 25-30, M1 failed again at 30
    assert cell.time == 30
    m = cell.view.machines[0]
    assert not m.up and m.slot is not None and len(m.ib) == 1 and m.finish is None
    cell.step(2)
    assert cell.time == 255


def test_breakdowns_only_on_the_listed_machines():
    sc = resolve_scenario(BREAKDOWNS)
    bd = dataclasses.replace(sc.dynamics.breakdowns, machines=(1,), mtbf=300.0)
    sc = dataclasses.replace(sc, dynamics=dataclasses.replace(sc.dynamics, breakdowns=bd))
    seen_down = [False, False]

    def check(cell: Cell) -> None:
        for k, m in enumerate(cell.view.machines):
            seen_down[k] |= not m.up

    _random_play(Cell(sc, np.random.default_rng(3)), np.random.default_rng(4), 3000, check)
    assert seen_down == [False, True]


# -- long-run statistics ----------------------------------------------------------------


def _up_down_times(sc: Scenario, horizon: int, seeds: range) -> tuple[list[int], list[int], int, int]:
    """Run random play to ``horizon``; every completed up and down period, the open down time, the total time.

    The simulator's failure and repair handlers are wrapped on the instance, so the
    periods are exact (sampling ``up`` at requests would miss short ones).
    """
    ups: list[int] = []
    downs: list[int] = []
    down_time = total_time = 0
    for seed in seeds:
        cell = Cell(sc)
        last: dict[int, tuple[bool, int]] = {}
        fail, repair = cell._fail, cell._repair

        def on_fail(k: int, cell=cell, last=last, fail=fail) -> None:
            state, since = last.get(k, (True, 0))
            assert state, "a machine failed while down"
            ups.append(cell.time - since)
            last[k] = (False, cell.time)
            fail(k)

        def on_repair(k: int, cell=cell, last=last, repair=repair) -> None:
            state, since = last[k]
            assert not state, "a machine was repaired while up"
            downs.append(cell.time - since)
            last[k] = (True, cell.time)
            repair(k)

        cell._fail, cell._repair = on_fail, on_repair
        cell.reset(np.random.default_rng(seed))
        rng = np.random.default_rng(1000 + seed)
        while cell.time < horizon and not cell.deadlock:
            valid = [i for i, v in enumerate(cell.mask) if v]
            cell.step(valid[int(rng.integers(len(valid)))])
        end = cell.time
        for k in range(sc.n_machines):
            state, since = last.get(k, (True, 0))
            down_time += 0 if state else end - since
            total_time += end
    return ups, downs, down_time, total_time


def test_availability_and_exponential_times_over_a_long_run():
    sc = resolve_scenario(BREAKDOWNS)
    mtbf, mttr = sc.dynamics.breakdowns.mtbf, sc.dynamics.breakdowns.mttr
    ups, downs, open_down, total = _up_down_times(sc, 400_000, range(5))
    # 5 seeds x 400,000 s x 2 machines = 4e6 machine-seconds, about 2,080 up/down cycles.
    n = len(downs)
    assert n > 1800
    availability = 1 - (sum(downs) + open_down) / total
    # Renewal-reward CLT: the down fraction D/C of n cycles (U ~ Exp(1800), D ~ Exp(120),
    # r = 120/1920) has sd sqrt((1-r)^2 MTTR^2 + r^2 MTBF^2) / (MTBF+MTTR) / sqrt(n)
    # = 159 / 1920 / sqrt(2080) = 0.0018. Tolerance 0.008 is > 4 sd (a false alarm
    # < 1e-4); rounding draws to whole seconds shifts the mean by < 0.01 s.
    expected = mtbf / (mtbf + mttr)
    assert abs(availability - expected) < 0.008, (availability, expected)
    # Means within 4.5 sd of the exponential's (sd of the mean = mean / sqrt(n)).
    assert abs(np.mean(downs) - mttr) < 4.5 * mttr / np.sqrt(n)
    assert abs(np.mean(ups) - mtbf) < 4.5 * mtbf / np.sqrt(len(ups))
    # A fresh time to failure after every repair: the exponential's CV is 1 (a reused
    # draw would give CV 0). The CV estimate's sd is about 1/sqrt(n) = 0.022 here.
    assert 0.88 < np.std(ups) / np.mean(ups) < 1.12
    assert 0.88 < np.std(downs) / np.mean(downs) < 1.12
    assert all(d >= 1 for d in downs) and all(u >= 1 for u in ups)


def test_processing_noise_lognormal_mean_preserved_whole_seconds():
    # One machine, one AGV: drop at M1.IB, go to M1.OB (1 s) and wait there; the wait
    # ends when the product reaches OB, so that step's elapsed is the processing time.
    cv, op = 0.2, 100
    sc = _one_machine(op, {"processing_cv": cv})
    cell = Cell(sc, np.random.default_rng(7))
    durations = []
    for _ in range(20_000):
        cell.step(0)  # source
        cell.step(1)  # M1.IB: the product starts at once
        elapsed, _ = cell.step(2)  # M1.OB: wait for it
        durations.append(elapsed)
        cell.step(3)  # sink
    d = np.array(durations)
    assert d.dtype.kind == "i" and (d >= 1).all()
    # sd of the mean: 20 / sqrt(20000) = 0.14 s; tolerance 0.6 s (> 4 sd), while a
    # factor with median 1 instead of mean 1 would be 2 s off. Rounding to whole
    # seconds is unbiased to well below that.
    assert abs(d.mean() - op) < 0.6
    # sd of the sample CV ~ cv * sqrt((kurtosis - 1) / (4 n)) ~ 0.0015; tolerance 0.01.
    assert abs(d.std() / d.mean() - cv) < 0.01
    # Lognormal, not normal: right-skewed, median exp(mu) = op / sqrt(1 + cv^2) = 98.06.
    assert np.median(d) < d.mean() - 1
    logs = np.log(d)
    sigma = np.sqrt(np.log1p(cv * cv))
    assert abs(logs.std() - sigma) < 0.01
    assert len(set(durations)) > 30


# -- conservation -----------------------------------------------------------------------


def _conservation_scenarios() -> list[Scenario]:
    bd = resolve_scenario(BREAKDOWNS)
    both = dataclasses.replace(
        bd,
        name="breakdowns+noise, 2 AGVs",
        n_agv=2,
        n_wpc=5,  # < n_agv + 4 products: M2 cannot be full while both AGVs wait loaded (no deadlock)
        dynamics=Dynamics(Breakdowns(600.0, 90.0), processing_cv=0.3),
    )
    return [bd, resolve_scenario(NOISE), both]


@pytest.mark.parametrize("sc", _conservation_scenarios(), ids=lambda s: s.name)
def test_no_product_or_wpc_lost(sc: Scenario):
    def check(cell: Cell) -> None:
        v = cell.view
        products = [a.load for a in v.agvs if a.load is not None]
        for m in v.machines:
            products += [*m.ib, *m.ob] + ([m.slot] if m.slot is not None else [])
            if not m.up:
                assert m.finish is None  # a down machine runs nothing
        assert len(v.source) + len(products) == sc.n_wpc
        uids = [p.uid for p in products]
        assert len(set(uids)) == len(uids)
        assert len(products) + v.finished == cell.next_uid  # every released product is somewhere

    for seed in range(12):
        cell = Cell(sc, np.random.default_rng(seed))
        _random_play(cell, np.random.default_rng(100 + seed), 600, check)
        assert not cell.deadlock
        assert cell.finished > 0


# -- seeds --------------------------------------------------------------------------------


def _trajectory(env: ModularProductionEnv, seed: int, steps: int = 400) -> list[tuple]:
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(12345)  # the same action choices every time
    out = [(obs.tobytes(), info["time"])]
    for _ in range(steps):
        valid = np.flatnonzero(info["action_mask"])
        obs, r, term, trunc, info = env.step(int(valid[rng.integers(len(valid))]))
        out.append((obs.tobytes(), r, info["time"], info["finished"]))
    return out


@pytest.mark.parametrize("name", [BREAKDOWNS, NOISE])
def test_same_seed_same_trajectory_different_seeds_differ(name: str):
    env = ModularProductionEnv(name, machine_up=True)
    a = _trajectory(env, 5)
    _trajectory(env, 6)  # the environment is reused: reset(seed) must start afresh
    b = _trajectory(env, 5)
    c = _trajectory(ModularProductionEnv(name, machine_up=True), 5)
    assert a == b == c
    assert _trajectory(env, 6) != a
    assert len({tuple(_trajectory(env, s)[-1]) for s in range(5)}) > 1


def test_evaluate_uses_10_seeds_and_a_confidence_interval():
    det = evaluate(_FirstValid(), "paper-set-1")
    assert det.seeds == (0,) and det.pph_ci95 is None
    res = evaluate(_FirstValid(), BREAKDOWNS)
    assert len(res.seeds) == 10 and len(set(res.seeds)) == 10 and len(res.runs) == 10
    lo, hi = res.pph_ci95
    per_seed = [r.pph for r in res.runs]
    assert lo <= res.pph <= hi and lo < hi
    assert len(set(per_seed)) > 1
    # Breakdowns (93.75% availability) cost throughput against the same rule without them.
    assert res.pph < det.pph
    assert res.pph > 0.8 * det.pph
    noise = evaluate(_FirstValid(), NOISE)
    assert len(noise.seeds) == 10 and noise.pph_ci95 is not None


# -- the machine-up bit ----------------------------------------------------------------------


def test_machine_up_bit_reflects_the_view():
    env = ModularProductionEnv(BREAKDOWNS, machine_up=True)
    plain = ModularProductionEnv(BREAKDOWNS)
    n = env.scenario.n_machines
    assert env.observation_space.shape[0] == plain.observation_space.shape[0] + n
    obs, info = env.reset(seed=1)
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(3000):
        bits = [m.up for m in info["view"].machines]
        assert obs[-n:].tolist() == [float(b) for b in bits]
        assert env.observation_space.contains(obs)
        seen.update((k, b) for k, b in enumerate(bits))
        valid = np.flatnonzero(info["action_mask"])
        obs, _, _, _, info = env.step(int(valid[rng.integers(len(valid))]))
    assert seen == {(k, b) for k in range(n) for b in (True, False)}


# -- deadlock detection with breakdowns -------------------------------------------------------


class _Hang(Exception):
    pass


def test_deadlock_is_detected_with_breakdowns():
    # Paper set 3 (re-entrant M1, M2, M1, M2) deadlocks under random play within a few
    # hundred actions; with breakdowns the same must end with a detected deadlock, although
    # failures and repairs keep the event queue from ever running empty.
    base = resolve_scenario("paper-set-3")
    sc = dataclasses.replace(base, dynamics=Dynamics(Breakdowns(1800.0, 120.0)))

    def alarm(*_: Any) -> None:
        raise _Hang

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(2)
    try:
        for seed in range(5):
            cell = Cell(sc, np.random.default_rng(seed))
            _random_play(cell, np.random.default_rng(100 + seed), 5000)
            assert cell.deadlock and cell.requesting is None and not any(cell.mask)
    except _Hang:
        pytest.fail("the simulator did not return: deadlock not detected")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
