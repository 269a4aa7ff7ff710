"""Regenerate the small fixed results store of tests/test_report.py (run from the repository root).

    python tests/data/make_report_store.py

Writes ``tests/data/report_store/`` (records whose results are :mod:`mpcbench.records`' ``to_dict``: the
optimum rows :class:`~mpcbench.records.OptimumResult`, the runs :class:`~mpcbench.records.RunRecord`; and a
manifest) and the expected tables beside it in
``tests/data/report_expected/``. Check the expected tables by eye before committing them: they are
the reference the report is tested against.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from mpcbench.records import (
    Bounds,
    CertifiedSchedule,
    CyclicStage,
    OptimumResult,
    OptimumStatus,
    ReplayStatus,
    RunRecord,
    WindowedStage,
)
from mpcbench.report import write_tables
from mpcbench.store import RecordKey, make_record, write_json_atomic, write_record

HERE = Path(__file__).resolve().parent
STORE, EXPECTED = HERE / "report_store", HERE / "report_expected"
VERSIONS = {"mpcbench": "0.1.0", "python": "3.11"}


def info(name: str, ops: str, n_wpc: int = 10, n_buf: int = 3, n_dl: int = 4) -> dict:
    return {
        "name": name,
        "content_hash": f"hash-{name}",
        "locations": ["source", "M1.IB", "M1.OB", "M2.IB", "M2.OB", "sink"],
        "machines": ["M1", "M2"],
        "n_machines": 2,
        "n_agv": 1,
        "n_wpc": n_wpc,
        "n_buf": [n_buf, n_buf],
        "n_dl": [n_dl, n_dl],
        "products": [ops],
        "deterministic": True,
    }


# name -> (scenario info, the cyclic stage's certified schedule (period s, products per period), proven, the
# long-run bound): the reference is the schedule's steady rate, 3600 * products / period
SCENARIOS = {
    "paper-set-1": (info("paper-set-1", "M1 50 s → M2 50 s"), (50, 1), True, 72.0),
    "paper-set-3": (info("paper-set-3", "M1 50 s → M2 50 s → M1 50 s → M2 50 s"), (100, 1), True, 36.0),
    "hard-cell": (info("hard-cell", "M1 40 s → M2 60 s", n_wpc=2, n_buf=1, n_dl=3), (250, 3), False, 45.5),
}
TWO_OPS = ("source", "M1.IB", "M1.OB", "M2.IB", "M2.OB", "sink")
# the schedule's cycle: one product's route through the cell, each drop of it after its pickup
CYCLES = {
    "paper-set-1": TWO_OPS,
    "paper-set-3": ("source", "M1.IB", "M1.OB", "M2.IB", "M2.OB", "M1.IB", "M1.OB", "M2.IB", "M2.OB", "sink"),
    "hard-cell": TWO_OPS * 3,
}


def optimum(name: str) -> OptimumResult:
    """The optimum row of ``name``: a replay-certified cycle, proven or best known below its bound (cyclic)."""
    inf, (period, products), proven, bound = SCENARIOS[name]
    sched = CertifiedSchedule(period, products, cycle=CYCLES[name])
    cyclic = CyclicStage(
        status=OptimumStatus.OPTIMAL if proven else OptimumStatus.FEASIBLE,
        pph=sched.pph,
        source="cp-sat",
        schedule=sched,
        cpsat_pph=sched.pph,
        replay_pph=sched.pph,
        replay=ReplayStatus.OK,
    )
    why = "not run: the cyclic stage proved its value optimal" if proven else "not run: a windowed budget of 0"
    return OptimumResult(
        scenario=name,
        content_hash=inf["content_hash"],
        stochastic=False,
        cyclic=cyclic,
        windowed=WindowedStage(None, why),
        bounds=Bounds(long_run=bound),
    )


# (scenario, controller, kind) -> per-seed (pph, deadlock)
RUNS = {
    ("paper-set-1", "fifo", "evaluate"): [(58.1, False)] * 3,
    ("paper-set-1", "random", "evaluate"): [(49.0, False), (48.2, False), (49.4, False)],
    ("paper-set-1", "ppo-paper", "train"): [(72.0, False), (71.5, False), (37.9, False)],
    ("paper-set-3", "fifo", "evaluate"): [(0.0, True)] * 3,
    ("paper-set-3", "random", "evaluate"): [(0.0, True), (0.1, True), (0.0, True)],
    ("paper-set-3", "ppo-paper", "train"): [(36.0, False), (35.7, False), (0.0, True)],
    ("hard-cell", "fifo", "evaluate"): [(43.2, False)] * 3,
    ("hard-cell", "random", "evaluate"): [(30.1, False), (35.3, False), (33.0, False)],
}


def main() -> None:
    shutil.rmtree(STORE, ignore_errors=True)
    plan = []
    for name, (inf, *_) in SCENARIOS.items():
        cfg = {"kind": "solve", "time_limit": None, "k_max": None}
        res = optimum(name).to_dict()
        rec = make_record(
            "solve", RecordKey(name, "optimum", None), inf["content_hash"], cfg, VERSIONS, 1.0, res, scenario_info=inf
        )
        write_record(STORE, rec)
        plan.append([name, "optimum", None, "solve", rec["scenario_hash"], rec["config_hash"]])
    for (name, ctrl, kind), seeds in RUNS.items():
        inf = SCENARIOS[name][0]
        for seed, (pph, dl) in enumerate(seeds):
            cfg = {"kind": kind, "controller": ctrl, "seed": seed}
            if kind == "train":
                cfg.update(agent=ctrl, episodes=1000, envs=4)
            res = RunRecord(
                pph=pph,
                products=round(10 * pph),
                total_products=round(10 * pph) + 50,
                sim_time=500 if dl else 39600,
                actions=4000,
                invalid_actions=0,
                deadlock=dl,
                deadlock_time=500 if dl else None,
                stopped_invalid=False,
                eval_wall_s=0.1,
            ).to_dict()
            rec = make_record(
                kind, RecordKey(name, ctrl, seed), inf["content_hash"], cfg, VERSIONS, 0.1, res, scenario_info=inf
            )
            write_record(STORE, rec)
            plan.append([name, ctrl, seed, kind, rec["scenario_hash"], rec["config_hash"]])
    manifest = {
        "command": "mpcbench run (fixture)",
        "scenarios": list(SCENARIOS),
        "controllers": ["fifo", "random", "ppo-paper"],
        "plan": plan,
        "status": "complete",
    }
    write_json_atomic(STORE / "manifest.json", manifest)
    shutil.rmtree(EXPECTED, ignore_errors=True)
    EXPECTED.mkdir()
    for p in write_tables(STORE):
        shutil.move(str(p), EXPECTED / p.name)


if __name__ == "__main__":
    main()
