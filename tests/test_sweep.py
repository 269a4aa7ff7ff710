"""``mpcbench run``: planning, resuming after SIGKILL, redoing corrupt and stale records, the report at the end.

The optimum solver and the learned agents are replaced by fast fakes here (their own tests live beside
them); the classical rules are the real ones. The SIGKILL test runs the real command line in a subprocess
with a slow fake controller, so that it can be killed while records are being written.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import types
from dataclasses import replace
from pathlib import Path

import pytest

from mpcbench import sweep
from mpcbench.agents.state import TrainResult
from mpcbench.records import (
    Bounds,
    CertifiedSchedule,
    CyclicStage,
    OptimumResult,
    OptimumStatus,
    ReplayStatus,
    WindowedStage,
)
from mpcbench.replay import SequenceController, parse_actions
from mpcbench.scenario import BUNDLED_DIR, resolve_scenario
from mpcbench.store import RecordKey, RecordStatus, iter_records, read_record, record_path

REPO = Path(__file__).resolve().parent.parent
CYCLE_1 = ["source", "M1.IB", "M1.OB", "M2.IB", "M2.OB", "sink"]
RAMP_1 = ["source", "M1.IB", "source", "M1.IB", "M1.OB", "M2.IB"]


# -- fakes --------------------------------------------------------------------------------------------------------------
def fake_optimum(scenario) -> OptimumResult:
    """What mpcbench.baselines.optimum.solve returns, for the cell of paper set 1 (and its variants): the proven
    optimum 72, its certified cycle."""
    sc = resolve_scenario(scenario)
    sched = CertifiedSchedule(50, 1, tuple(RAMP_1), tuple(CYCLE_1))
    stage = CyclicStage(OptimumStatus.OPTIMAL, 72.0, schedule=sched, replay=ReplayStatus.OK)
    windowed = WindowedStage(None, "not run: the cyclic stage proved its value optimal")
    return OptimumResult(sc.name, sc.content_hash, False, stage, windowed, Bounds(long_run=72.0))


def fake_solve(scenario, time_limit=None, cache=True, k_max=None):
    return fake_optimum(scenario)


def fake_train(kind, scenario, seed, episodes=10, n_envs=4, out=None, progress=True):
    out, envs = Path(out), n_envs
    for e in range(envs):
        rows = ["episode,actions,reward"] + [
            f"{i},{100 * envs * (i + 1)},{-400 + 20 * i + 7 * e + seed}" for i in range(episodes)
        ]
        (out / f"curve_env{e}.csv").write_text("\n".join(rows) + "\n")
    ck = out / "checkpoint.pt"
    ck.write_text(json.dumps({"kind": kind, "seed": seed}))
    return TrainResult(
        kind, str(scenario), seed, str(ck), 72.0, 100 * envs * episodes, episodes, 0.01, 0.01, 0.01, False, 0.0
    )


def fake_load_agent(path, scenario, kind="ppo-paper", greedy=True):  # greedy=False: the sampled evaluation
    seed = json.loads(Path(path).read_text())["seed"]
    ramp = RAMP_1 if seed % 2 == 0 else []  # odd seeds never ramp up: a worse policy
    return SequenceController(parse_actions(scenario, ramp), parse_actions(scenario, CYCLE_1), name=kind)


@pytest.fixture
def fakes(monkeypatch):
    """Fake ``mpcbench.baselines.optimum`` and ``mpcbench.agents`` (train, load_agent), counting calls."""
    calls = {"solve": 0, "train": 0}

    def solve(*a, **k):
        calls["solve"] += 1
        return fake_solve(*a, **k)

    def train(*a, **k):
        calls["train"] += 1
        return fake_train(*a, **k)

    def train_seeds(kind, scenario, seeds, out=None, progress=True, **kw):  # a batch: one training per seed
        results = []
        for seed in seeds:
            (Path(out) / f"seed-{seed}").mkdir(parents=True, exist_ok=True)
            results.append(train(kind, scenario, seed, out=Path(out) / f"seed-{seed}", progress=progress, **kw))
        return results

    opt = types.ModuleType("mpcbench.baselines.optimum")
    opt.solve, opt.cached_optimum = solve, lambda sc: fake_optimum(sc)
    agents = types.ModuleType("mpcbench.agents")
    agents.train, agents.load_agent, agents.KINDS = train, fake_load_agent, ("ppo-paper", "ppo")
    agents.train_seeds = train_seeds
    monkeypatch.setitem(sys.modules, "mpcbench.baselines.optimum", opt)
    monkeypatch.setitem(sys.modules, "mpcbench.agents", agents)
    return calls


def count_evaluate(monkeypatch) -> dict[str, int]:
    calls = {"evaluate": 0}
    real = sweep.RUNNERS["evaluate"]

    def counted(*a):
        calls["evaluate"] += 1
        return real(*a)

    monkeypatch.setitem(sweep.RUNNERS, "evaluate", counted)
    return calls


def small_config(**kw) -> sweep.SweepConfig:
    base = {"seeds": 2, "episodes": 5, "curve_seeds": 2, "curve_envs": (2, 4), "envs": 4}
    return sweep.SweepConfig(**{**base, **kw})


# -- planning -----------------------------------------------------------------------------------------------------------
def test_plan_orders_solve_first_and_includes_fig5_runs():
    cfg = small_config()
    jobs = sweep.plan_jobs(["paper-set-1", "paper-set-2"], ["fifo", "ppo-paper"], cfg)
    kinds = [j.kind for j in jobs]
    assert kinds[:2] == ["solve", "solve"]
    assert kinds.index("evaluate") > max(i for i, k in enumerate(kinds) if k == "train")
    labels = {(j.scenario_name, j.label) for j in jobs}
    assert ("paper-set-1", "ppo-paper-envs2") in labels and ("paper-set-2", "ppo-paper-envs2") not in labels
    assert len(jobs) == 2 + 2 * 2 + 2 * 2 + 2  # solves, fifo, ppo-paper (4 envs), the 2-env curve runs
    assert len({j.key for j in jobs}) == len(jobs)
    assert len(sweep.plan_jobs(["paper-set-1"], ["fifo"], small_config(optimum="none"))) == 2


def test_quick_config_is_smaller():
    q, full = sweep.SweepConfig.quick_config(), sweep.SweepConfig()
    assert q.quick and q.seeds < full.seeds and q.episodes_scale < full.episodes_scale and full.seeds == 10


# -- resume, corrupt, stale (in process, inline) ------------------------------------------------------------------------
def test_sweep_resumes_redoes_truncated_and_writes_report(tmp_path, fakes, monkeypatch):
    ev = count_evaluate(monkeypatch)
    jobs = sweep.plan_jobs(["paper-set-1"], ["nearest", "ppo-paper"], small_config())
    lines: list[str] = []
    out = sweep.run_sweep(jobs, tmp_path, 1, progress=False, echo=lines.append)
    assert (out.done, out.skipped, out.failed) == (len(jobs), 0, [])
    assert fakes == {"solve": 1, "train": 4} and ev["evaluate"] == 2
    assert any("nearest: 72.0 PPH" in s and "100.0% of the optimum 72.00 (proven), 2/2 within 1%" in s for s in lines)
    # everything is there: nothing is run again
    again = sweep.run_sweep(jobs, tmp_path, 1, progress=False, echo=lines.append)
    assert (again.done, again.skipped) == (0, len(jobs)) and ev["evaluate"] == 2 and fakes["train"] == 4
    # a truncated record is redone, and only it
    p = record_path(tmp_path, RecordKey("paper-set-1", "nearest", 1))
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    assert read_record(p)[0] is RecordStatus.CORRUPT
    third = sweep.run_sweep(jobs, tmp_path, 1, progress=False, echo=lines.append)
    assert (third.done, third.skipped) == (1, len(jobs) - 1) and ev["evaluate"] == 3
    assert read_record(p)[0] is RecordStatus.OK
    # a changed config (more episodes) redoes the trainings, not the rules
    more = sweep.plan_jobs(["paper-set-1"], ["nearest", "ppo-paper"], small_config(episodes=6))
    fourth = sweep.run_sweep(more, tmp_path, 1, progress=False, echo=lines.append)
    assert fourth.done == 4 and fakes["train"] == 8 and ev["evaluate"] == 3
    # the train record carries its curves and checkpoint, the learned cycle, and the report draws from them
    status, rec = read_record(record_path(tmp_path, RecordKey("paper-set-1", "ppo-paper", 0)))
    assert status is RecordStatus.OK and rec["result"]["pph"] == 72.0
    assert rec["result"]["strategy"]["cycle"] == CYCLE_1 and rec["result"]["strategy"]["pph"] == 72.0
    assert len(rec["result"]["curves"]) == 4 and (tmp_path / rec["result"]["checkpoint"]).is_file()
    from mpcbench.report import write_report

    written = write_report(tmp_path)
    names = {p.name for p in written}
    for stem in ("learning-curves", "throughput", "strategy-paper-set-1", "gantt-paper-set-1"):
        assert f"{stem}.png" in names and f"{stem}.pdf" in names, stem
    table = (tmp_path / "table4.md").read_text()
    assert "| paper-set-1 |" in table and "72.0 [72.0, 72.0] · 100.0% · 2/2" in table


def test_stochastic_row_shows_the_deterministic_optimum_and_the_availability_bound(tmp_path):
    """A stochastic scenario's optimum row (real solver: its deterministic twin is paper set 1, cached)."""
    from mpcbench.report import load_store, table4, write_tables

    jobs = sweep.plan_jobs(["paper-set-1-breakdowns"], ["nearest"], small_config(seeds=10))
    lines: list[str] = []
    out = sweep.run_sweep(jobs, tmp_path, 1, progress=False, echo=lines.append)
    assert out.failed == []
    ref = "availability bound 67.50 (stochastic cell; deterministic twin 72.00)"  # Reference.describe()
    assert any(f"paper-set-1-breakdowns · {ref}" in s for s in lines)
    assert any("nearest:" in s and f"% of the {ref}" in s and "10/10 seeds" in s for s in lines)
    _, rec = read_record(record_path(tmp_path, RecordKey("paper-set-1-breakdowns", "optimum", None)))
    r = rec["result"]
    assert r["sweep"]["deterministic"]["pph"] == 72.0 and r["sweep"]["deterministic"]["proven"]
    assert r["kind"] == "availability" and r["pph"] == pytest.approx(72 * 1800 / 1920, abs=1e-3)
    assert r["bounds"]["long_run"] == r["pph"] and r["cyclic"]["pph"] is None  # no 0 for "nothing certified"
    write_tables(tmp_path)
    text, num = table4(load_store(tmp_path))
    row = text.set_index("Set").loc["paper-set-1-breakdowns"]
    assert row["Reference PPH"] == "det. 72.00 · ≤ 67.50 (avail.)"
    assert row["nearest"].endswith("% of bound · 10 seeds")
    n = num.set_index("set").loc["paper-set-1-breakdowns"]
    assert n["deterministic_optimum_pph"] == 72.0 and n["nearest_pct"] < 100


def test_changed_scenario_invalidates_its_records(tmp_path, monkeypatch):
    ev = count_evaluate(monkeypatch)
    src = (BUNDLED_DIR / "paper-set-1.toml").read_text()
    path = tmp_path / "cell.toml"
    path.write_text(src.replace('name = "paper-set-1"', 'name = "my-cell"'))
    store = tmp_path / "store"
    cfg = small_config(optimum="none")
    sweep.run_sweep(sweep.plan_jobs([str(path)], ["fifo"], cfg), store, 1, progress=False, echo=lambda s: None)
    before = read_record(record_path(store, RecordKey("my-cell", "fifo", 0)))[1]
    # the description does not change behaviour: the records stay
    path.write_text(path.read_text().replace("description = ", 'description = "edited" # '))
    out = sweep.run_sweep(sweep.plan_jobs([str(path)], ["fifo"], cfg), store, 1, progress=False, echo=lambda s: None)
    assert out.skipped == 2 and ev["evaluate"] == 2
    # the second operation now takes 100 s: every record of the scenario is redone
    path.write_text(path.read_text().replace('{ machine = "M2", time = 50 }', '{ machine = "M2", time = 100 }'))
    out = sweep.run_sweep(sweep.plan_jobs([str(path)], ["fifo"], cfg), store, 1, progress=False, echo=lambda s: None)
    assert (out.done, out.skipped) == (2, 0) and ev["evaluate"] == 4
    after = read_record(record_path(store, RecordKey("my-cell", "fifo", 0)))[1]
    assert after["scenario_hash"] == resolve_scenario(path).content_hash != before["scenario_hash"]


def test_missing_parts_are_skipped_not_recorded(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "mpcbench.baselines.optimum", None)  # import fails
    jobs = sweep.plan_jobs(["paper-set-1"], ["fifo"], small_config())
    lines: list[str] = []
    out = sweep.run_sweep(jobs, tmp_path, 1, progress=False, echo=lines.append)
    assert len(out.unavailable) == 1 and out.done == 2 and not out.failed
    assert any("optimum solver" in s for s in lines)
    assert not record_path(tmp_path, RecordKey("paper-set-1", "optimum", None)).exists()


# -- the command line, killed with SIGKILL and resumed -------------------------------------------------------------------
SLOW_CONTROLLER = '''
import time
import numpy as np


class Slow:
    """Random valid actions, seeded; slow to reset so that a sweep can be killed in the middle."""

    stochastic = True

    def reset(self, seed):
        time.sleep(0.12)
        self.rng = np.random.default_rng(seed)

    def act(self, obs, info):
        valid = np.flatnonzero(info["action_mask"])
        return int(valid[self.rng.integers(len(valid))])
'''


def _run_cli(args: list[str], env: dict[str, str], **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "mpcbench.cli", "run", *args],
        env=env,
        cwd=kw.pop("cwd"),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        **kw,
    )


def _live_in_group(pgid: int) -> list[int]:
    """Processes of group ``pgid`` that still run (zombies, dead but not reaped, do not count)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_bytes().rsplit(b")", 1)[-1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid and fields[0] != b"Z":
                pids.append(int(d.name))
    return pids


def _group_gone(pgid: int, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if not _live_in_group(pgid):
            return True
        time.sleep(0.1)
    return False


def _valid_records(out: Path) -> dict[str, str]:
    return {str(p.relative_to(out)): rec["checksum"] for p, st, rec in iter_records(out) if st is RecordStatus.OK}


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_sigkill_mid_sweep_then_resume_matches_uninterrupted_run(tmp_path):
    (tmp_path / "slowctl.py").write_text(SLOW_CONTROLLER)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(REPO)]), "MPLBACKEND": "Agg"}
    args = ["paper-set-1", "paper-set-5", "--controllers", "slowctl:Slow", "--seeds", "8"]
    args += ["--optimum", "none", "--no-figures", "--no-progress", "--jobs", "2"]
    n_records = 2 * 8
    killed, clean = tmp_path / "killed", tmp_path / "clean"

    # an uninterrupted run, for reference
    ref = _run_cli([*args, "--out", str(clean)], env, cwd=tmp_path)
    assert ref.wait(timeout=60) == 0, ref.stdout.read().decode()

    # a run killed with SIGKILL once a few records exist
    proc = _run_cli([*args, "--out", str(killed)], env, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 40
        while len(_valid_records(killed)) < 4 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        # the workers notice that their parent is gone and stop (they must not write on behind our back)
        assert _group_gone(proc.pid, 10), "worker processes outlived the killed sweep"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # our own process group, should anything be left
    before = _valid_records(killed)
    assert 4 <= len(before) < n_records, f"{len(before)} records before the kill: not mid-way"
    assert not (killed / "table4.md").exists()

    res = _run_cli([*args, "--out", str(killed)], env, cwd=tmp_path)
    log = res.communicate(timeout=60)[0].decode()
    assert res.returncode == 0, log
    assert f"{len(before)} of {n_records} records already in" in log
    after = _valid_records(killed)
    files = [p for p in (killed / "records").rglob("*") if p.is_file()]
    assert len(after) == n_records == len(files), "every record exactly once, no temporary files"
    assert all(after[k] == v for k, v in before.items()), "a finished record was made again"
    for name in ("table4.md", "table4.csv", "results.csv"):
        assert (killed / name).read_text() == (clean / name).read_text(), name


def test_cli_run_errors_are_one_line(tmp_path):
    from mpcbench.cli import main

    assert main(["run", "--out", str(tmp_path)]) == 2
    assert main(["run", "paper-set-1", "--controllers", "nosuchrule", "--out", str(tmp_path)]) == 2


def test_training_records_are_keyed_on_the_agents_default_config(monkeypatch):
    """A changed default of an agent's Config (a newer checkout) changes its training jobs' identity."""
    import dataclasses

    from mpcbench import agents
    from mpcbench.agents.ppo import Config

    def cfgs():
        jobs = sweep.plan_jobs(["paper-set-1"], ["ppo"], small_config(optimum="none"))
        return {json.loads(j.config_json)["agent_config"] for j in jobs if j.kind == "train"}

    before = cfgs()
    assert before == {sweep.agent_config_hash("ppo")} and None not in before
    monkeypatch.setattr(agents, "config_class", lambda kind: dataclasses.make_dataclass(
        "Changed", [(f.name, f.type, dataclasses.field(default=f.default if f.name != "clip" else 0.3))
                    for f in dataclasses.fields(Config) if f.default is not dataclasses.MISSING]))  # fmt: skip
    assert cfgs() != before


def test_every_config_field_is_part_of_the_key(monkeypatch):
    """A field added to an agent's Config, at any value, changes the key of its training records (no field is
    kept out of the key to spare a re-run): the sweep then redoes them."""
    import dataclasses

    from mpcbench import agents
    from mpcbench.agents.ppo import Config

    assert not hasattr(Config, "HASH_NEUTRAL")
    before = sweep.agent_config_hash("ppo")

    @dataclasses.dataclass
    class WithNewField(Config):
        new_option: bool = False

    monkeypatch.setattr(agents, "config_class", lambda kind: WithNewField)
    assert sweep.agent_config_hash("ppo") != before


def test_a_cells_training_seeds_are_one_batch_whose_records_are_those_of_each_seed_alone(tmp_path):
    """The sweep trains every missing seed of a (cell, agent) in one task (:class:`sweep.TrainBatch`): each
    record is the one that seed's job alone makes (same score, training, weights), and names the batch's seeds;
    a resumed sweep batches only the seeds still missing."""
    import torch

    cfg = sweep.SweepConfig(seeds=2, episodes=2, envs=2, curves=False, optimum="none")
    jobs = sweep.plan_jobs(["paper-set-1"], ["ppo"], cfg)
    tasks = sweep.batched(jobs)
    assert len(tasks) == 1 and isinstance(tasks[0], sweep.TrainBatch) and tasks[0].keys == tuple(j.key for j in jobs)
    together = sweep.run_sweep(jobs, tmp_path / "batch", 1, progress=False, echo=lambda s: None)
    assert (together.done, together.failed) == (2, [])
    for job in jobs:  # each seed alone, as a sweep of that one job
        assert sweep.batched([job]) == [job]
        sweep.run_sweep([job], tmp_path / "alone", 1, progress=False, echo=lambda s: None)
    for job in jobs:
        a = read_record(record_path(tmp_path / "batch", job.key))[1]["result"]
        b = read_record(record_path(tmp_path / "alone", job.key))[1]["result"]
        assert a["train"]["batch_seeds"] == [0, 1] and b["train"]["batch_seeds"] == [job.seed]
        assert (a["pph"], a["train"]["actions"], a["strategy"]) == (b["pph"], b["train"]["actions"], b["strategy"])
        wa = torch.load(tmp_path / "batch" / a["checkpoint"], weights_only=True)["state_dict"]
        wb = torch.load(tmp_path / "alone" / b["checkpoint"], weights_only=True)["state_dict"]
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    record_path(tmp_path / "batch", jobs[1].key).unlink()
    assert [t.keys for t in sweep.batched([jobs[1]])] == [(jobs[1].key,)]
    resumed = sweep.run_sweep(jobs, tmp_path / "batch", 1, progress=False, echo=lambda s: None)
    assert (resumed.done, resumed.skipped) == (1, 1)


def test_a_training_batch_holds_one_cell_agent_and_config():
    cfg = sweep.SweepConfig(seeds=2, episodes=2, envs=2, curves=False, optimum="none")
    a = sweep.plan_jobs(["paper-set-1"], ["ppo"], cfg)
    b = sweep.plan_jobs(["paper-set-1"], ["ppo"], replace(cfg, episodes=3))
    with pytest.raises(ValueError, match="one config but the seed"):
        sweep.TrainBatch((a[0], b[1]))
    c = sweep.plan_jobs(["paper-set-2"], ["ppo"], cfg)
    with pytest.raises(ValueError, match="one \\(cell, agent\\)"):
        sweep.TrainBatch((a[0], c[1]))
    mixed = sweep.batched([*a, *b])
    assert [len(t.keys) for t in mixed] == [2, 2]


def test_two_different_scenarios_of_one_name_are_refused(tmp_path, capsys):
    """Records are stored per scenario name: a second, different cell of the same name is a one-line error."""
    from mpcbench.cli import main

    src = (BUNDLED_DIR / "paper-set-1.toml").read_text()
    other = tmp_path / "other.toml"
    other.write_text(src.replace("n_wpc = 10", "n_wpc = 9"))
    same = tmp_path / "same.toml"
    same.write_text(src)
    assert main(["run", "paper-set-1", str(other), "--controllers", "fifo", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "other.toml: name:" in err[0] and "'paper-set-1'" in err[0], err
    jobs = sweep.plan_jobs(["paper-set-1", str(same)], ["fifo"], small_config())  # the same cell twice: once
    assert sum(j.kind == "solve" for j in jobs) == 1

    v = sweep.versions()
    assert v["mpcbench"] and v["python"] and "numpy" in v


def test_a_deterministic_rule_is_played_once_and_its_run_given_for_every_seed(tmp_path):
    """On a deterministic cell a deterministic rule plays the same run from every seed (checked here, action by
    action), so a worker plays it once and gives that run for the other seeds; a stochastic controller is played
    for each seed."""
    from mpcbench.bench import evaluate
    from mpcbench.controllers import make_controller

    for name in ("paper-set-1", "line-6-seed0"):
        sc = resolve_scenario(name)
        for rule in ("fifo", "bottleneck-first", "nearest", "longest-queue"):
            a, b = evaluate(make_controller(rule, sc), sc, seeds=[0, 3], trace=True).runs
            assert a.trace and replace(a, seed=3) == b, (name, rule)
    jobs = sweep.plan_jobs(["paper-set-1"], ["fifo", "random"], small_config(seeds=3))
    assert sweep.run_sweep(jobs, tmp_path, 1, progress=False).failed == []
    runs = {}
    for c in ("fifo", "random"):
        for s in range(3):
            _, rec = read_record(record_path(tmp_path, RecordKey("paper-set-1", c, s)))
            runs[c, s] = rec["result"]
    fifo = [runs["fifo", s] for s in range(3)]
    assert sum(r["eval_wall_s"] == 0.0 for r in fifo) >= 2, "played again for another seed"
    assert all({**r, "eval_wall_s": 0.0} == {**fifo[0], "eval_wall_s": 0.0} for r in fifo)
    assert all(runs["random", s]["eval_wall_s"] > 0.0 for s in range(3))
    assert len({runs["random", s]["actions"] for s in range(3)}) > 1  # its seeds play different runs
