"""What the long commands show a user: progress, solve's summarised cycle, the end of a run, factories from the
current folder, and the imports of ``mpcbench list``."""

from __future__ import annotations

import dataclasses
import importlib
import io
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mpcbench.cli import main
from mpcbench.progress import Progress
from mpcbench.scenario import resolve_scenario


class FakeClock:
    """A clock the test moves by hand (no real time in the assertions)."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


# -- the progress display ---------------------------------------------------------------------------------------------
def test_progress_off_a_terminal_prints_plain_lines_at_a_modest_rate() -> None:
    out, clock = io.StringIO(), FakeClock()
    bar = Progress(10, "mpcbench run", "jobs", file=out, every_s=10.0, clock=clock)
    assert bar.bar is None  # a StringIO is no terminal: no tqdm bar
    for _ in range(10):
        clock.t += 3.0  # a unit every 3 s: a line for the first, then at most one per 10 s, and the last
        bar.update(1)
    bar.close()
    lines = out.getvalue().splitlines()
    assert lines[0] == "mpcbench run: 1/10 jobs (10%), 0:03 elapsed, about 0:27 left"
    assert lines[-1] == "mpcbench run: 10/10 jobs (100%), 0:30 elapsed"
    assert [line.split()[2] for line in lines] == ["1/10", "5/10", "9/10", "10/10"]
    assert "\r" not in out.getvalue()


def test_progress_counts_a_resumed_task_from_where_it_was_and_stages_are_lines() -> None:
    out, clock = io.StringIO(), FakeClock()
    bar = Progress(4, "mpcbench run", "jobs", initial=2, file=out, every_s=0.0, clock=clock)
    clock.t = 60.0
    bar.update(1, "fifo done")
    bar.stage("replay")
    assert out.getvalue().splitlines() == [
        "mpcbench run: 3/4 jobs (75%), 1:00 elapsed, about 1:00 left; fifo done",  # the rate of this session
        "mpcbench run: replay (1:00 elapsed)",
    ]
    silent = io.StringIO()
    Progress(4, "x", file=silent, enabled=False).update(4)
    assert silent.getvalue() == ""


def test_progress_on_a_terminal_is_a_tqdm_bar() -> None:
    out = io.StringIO()
    bar = Progress(5, "mpcbench train", "ep", file=out, tty=True)
    bar.update(2, "reward 1.0")
    bar.close()
    text = out.getvalue()
    assert "mpcbench train" in text and "2/5" in text and "reward 1.0" in text and "\r" in text


def test_training_prints_plain_lines_when_stderr_is_no_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    from mpcbench.agents import train, train_seeds

    train("ppo-paper", "paper-set-1", 0, progress=True, episodes=2, n_envs=2, rollout=20, eval_every=40)
    err = capsys.readouterr().err
    assert "mpcbench train ppo-paper: 2/2 ep (100%)" in err and "greedy PPH" in err
    train_seeds("ppo-paper", "paper-set-1", [0, 1], progress=True, episodes=1, n_envs=2, rollout=20)
    assert "mpcbench train ppo-paper (2 seeds): 1/1 ep" in capsys.readouterr().err


# -- solve ----------------------------------------------------------------------------------------------------------
def test_solve_reports_its_stages_and_keeps_result_and_cache_key(tmp_path: Path) -> None:
    from mpcbench.baselines.optimum import settings, solve
    from mpcbench.baselines.optimum.cache import CacheDirs

    said: list[str] = []
    res = solve("paper-set-1", cache_dir=tmp_path, progress=said.append)
    assert said[0].startswith("simple bounds") and said[1].startswith("K=1 of 3: CP-SAT")
    assert any("replay" in m for m in said) and said[-1].startswith("window bound")
    key = settings.SolveSettings(
        3,
        settings.DEFAULT_DETERMINISTIC_TIME,
        1,
        0,
        100_000,
        settings.DEFAULT_WINDOWED_BUDGET,
        settings.DEFAULT_HEURISTIC_STEPS,
    )
    assert res.settings == key.to_dict()  # the cache key's settings
    entry = CacheDirs.entry(tmp_path, resolve_scenario("paper-set-1"), key)
    assert [p.name for p in tmp_path.iterdir()] == [entry.name]
    again: list[str] = []
    cached = solve("paper-set-1", cache_dir=tmp_path, progress=again.append)
    assert cached.pph == res.pph == res.cyclic.pph == 72.0 and len(again) == 1
    assert again[0].startswith("read from the cache")


def test_solve_summarises_a_long_cycle_and_writes_it_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    solver = importlib.import_module("mpcbench.baselines.optimum.solve")

    real = solver.solve("paper-set-1")
    cycle = real.schedule.cycle
    long_cycle = cycle * 865 + cycle[:2]  # 5192 actions, as a 6-station cell's optimum has
    sched = dataclasses.replace(real.schedule, cycle=long_cycle, period_s=43_260, products=865)
    fake = dataclasses.replace(real, cyclic=dataclasses.replace(real.cyclic, schedule=sched))
    monkeypatch.setattr(solver, "solve", lambda *a, **kw: fake)
    out_file = tmp_path / "sub" / "cycle.json"
    assert main(["solve", "paper-set-1", "--cycle-out", str(out_file)]) == 0
    out = capsys.readouterr().out
    assert max(len(line) for line in out.splitlines()) < 200  # was one line of the whole cycle (~50 kB)
    cycle_line = next(line for line in out.splitlines() if line.strip().startswith("cycle:"))
    assert "5192 actions" in cycle_line and "period 43260 s" in cycle_line and "865 product(s)" in cycle_line
    assert cycle_line.endswith(", ".join(long_cycle[:12]) + ", ...")
    assert "72.00 PPH" in out and "--cycle-out" in out
    written = json.loads(out_file.read_text())
    assert written["cycle"] == list(long_cycle) and written["ramp_up"] == list(real.schedule.ramp_up)
    assert [p.name for p in out_file.parent.iterdir()] == ["cycle.json"]  # atomic: no temporary file left
    assert main(["solve", "paper-set-1", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["cyclic"]["schedule"]["cycle"] == d["certificate"]["cycle"] == list(long_cycle)


@pytest.mark.parametrize(("cell", "kind"), [("paper-set-1", "proven"), ("paper-set-1-breakdowns", "availability")])
def test_solve_exits_0_with_a_reference(cell: str, kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    """A bundled cell with a reference (proven; a stochastic cell's availability bound): exit 0, text and JSON."""
    assert main(["solve", cell, "-q"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith(f"{cell}: ") and "no reference" not in first
    assert main(["solve", cell, "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["kind"] == d["reference"] == kind and d["pph"] and d["why"] == ""


def _pph_values(d: object, path: str = "") -> list[tuple[str, object]]:
    """Every value of a key that names a PPH (``pph``, ``*_pph``) in a JSON document, with its path."""
    out: list[tuple[str, object]] = []
    if isinstance(d, dict):
        for k, v in d.items():
            if k == "pph" or k.endswith("_pph"):
                out.append((f"{path}.{k}", v))
            out += _pph_values(v, f"{path}.{k}")
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out += _pph_values(v, f"{path}[{i}]")
    return out


def test_solve_json_has_null_never_0_for_a_stage_that_found_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A stage that found nothing reports null and says why, never 0: the windowed search of a proven cell, both
    stages of a stochastic cell, and (tiny CP-SAT budget, one AGV) the cyclic stage of a generated cell whose
    reference is then the windowed play."""
    from mpcbench.families import generate

    cell = tmp_path / "line-6-seed2-1agv.toml"
    cell.write_text(generate("line-6", 2, n_agv=1))
    tiny = ["--k-max", "1", "--deterministic-time", "0.01", "--exact-states", "0", "--windowed-budget", "1"]
    cases = {
        "paper-set-1": (["paper-set-1", "--json"], ("windowed",)),
        "paper-set-1-breakdowns": (["paper-set-1-breakdowns", "--json"], ("cyclic", "windowed")),
        "generated": ([str(cell), "--json", "--no-cache", "--jobs", "1", *tiny], ("cyclic",)),
    }
    for name, (argv, empty) in cases.items():
        assert main(["solve", *argv]) == 0, name  # a reference was produced
        d = json.loads(capsys.readouterr().out)
        for stage in empty:
            assert d[stage]["pph"] is None and d[stage]["message"].strip(), (name, stage, d[stage])
        zeros = [(k, v) for k, v in _pph_values(d) if v == 0]
        assert not zeros, (name, zeros)
    assert d["kind"] == "windowed" and d["pph"] == d["windowed"]["pph"] and d["cyclic"]["status"] == "not solved"
    assert d["cyclic"]["replay"] == "not run" and d["cpsat_pph"] is None  # the alias is null too


def _with_cyclic(res: object, **changes: object) -> object:
    return dataclasses.replace(res, cyclic=dataclasses.replace(res.cyclic, **changes))  # type: ignore[attr-defined]


def test_solve_exits_1_only_on_a_mismatch_or_without_a_reference(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Exit 1 when a certificate fails (a replay that disagrees with the model: MISMATCH) or when there is no
    reference; a replay without a repeating state is "not certified", not a mismatch, and the windowed
    reference beside it still exits 0."""
    from mpcbench.records import OptimumStatus, ReplayStatus, WindowedStage

    solver = importlib.import_module("mpcbench.baselines.optimum.solve")
    real = solver.solve("paper-set-1")
    assert real.kind is not None
    results = {
        "mismatch": _with_cyclic(real, replay=ReplayStatus.MISMATCH, replay_pph=70.0),
        "not certified": dataclasses.replace(
            _with_cyclic(
                real,
                status=OptimumStatus.NOT_SOLVED,
                pph=None,
                schedule=None,
                replay=ReplayStatus.NOT_CERTIFIED,
                replay_pph=None,
                message="not certified: CP-SAT K=1 T=50 (72.0000 PPH) reached no repeating state in the replay",
            ),
            windowed=WindowedStage(71.5, "best play: rule fifo, 71.5 PPH", "rule fifo"),
        ),
        "nothing": dataclasses.replace(
            _with_cyclic(real, status=OptimumStatus.NOT_SOLVED, pph=None, schedule=None, message="not solved: x"),
            windowed=WindowedStage(None, "not run: a windowed budget of 0"),
        ),
    }
    chosen = ["mismatch"]
    monkeypatch.setattr(solver, "solve", lambda *a, **kw: results[chosen[0]])
    assert main(["solve", "paper-set-1", "-q"]) == 1
    out = capsys.readouterr().out
    assert "MISMATCH" in out and "optimum 72.00" in out  # the reference is there, its certificate failed
    chosen[0] = "not certified"
    assert main(["solve", "paper-set-1", "-q"]) == 0
    out = capsys.readouterr().out
    assert "not certified" in out and "MISMATCH" not in out and "best known 71.50 (windowed" in out
    chosen[0] = "nothing"
    assert main(["solve", "paper-set-1", "-q"]) == 1
    out = capsys.readouterr().out
    assert out.startswith("paper-set-1: no reference (not solved: x; not run: a windowed budget of 0)")
    assert main(["solve", "paper-set-1", "--json"]) == 1
    d = json.loads(capsys.readouterr().out)
    assert d["kind"] is None and d["pph"] is None and d["cyclic"]["pph"] is None and d["why"]


# -- run ------------------------------------------------------------------------------------------------------------
TINY = ["paper-set-1", "--controllers", "fifo", "--optimum", "cache", "--no-figures", "--seeds", "1", "--jobs", "1"]


def test_run_ends_naming_every_file_it_wrote(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "store"
    assert main(["run", *TINY, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    for name in ("report.md", "summary.md", "table4.md", "table4.csv", "table4.tex", "results.csv"):
        assert (out / name).is_file()
        assert sum(line.split()[0] == str(out / name) for line in lines if line.startswith("  ")) == 1, name
    assert any(line.split()[0] == f"{out / 'records'}/" for line in lines if line.startswith("  "))
    assert f"open first: {out / 'report.md'}" in lines
    resume = next(line for line in lines if line.startswith("resume or extend: "))
    assert resume.startswith(
        f"resume or extend: mpcbench run paper-set-1 --controllers fifo --seeds 1 --jobs 1 --out {out}"
    )
    assert f"redraw the report: mpcbench report --out {out}" in lines
    assert "mpcbench run: 1/2 jobs (50%)" in captured.err  # the plain progress lines (stderr is no terminal)


def test_fig5_labels_are_explained_where_printed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mpcbench.sweep import run_sweep
    from mpcbench.sweep.jobs import Job
    from mpcbench.sweep.plan import label_text

    assert label_text("ppo-paper-envs6") == "ppo-paper with 6 environments (Fig. 5 curves)"
    assert label_text("ppo-paper") == "ppo-paper" and label_text("my-envs") == "my-envs"
    assert main(["run", *TINY, "--out", str(tmp_path / "store"), "--no-report"]) == 0
    capsys.readouterr()
    record = json.loads(next((tmp_path / "store" / "records" / "paper-set-1" / "fifo").glob("seed-*.json")).read_text())

    class Fake:
        def run(self, todo, out, vers, finished):
            for job in todo:
                finished(job, "ok", [{**record, "label": job.label, "seed": job.seed}])

    h = resolve_scenario("paper-set-1").content_hash
    job = Job("train", "paper-set-1", "paper-set-1", h, "ppo-paper-envs6", "ppo-paper", 0, "{}")
    lines: list[str] = []
    run_sweep([job], tmp_path / "other", progress=False, echo=lines.append, executor=Fake())
    assert lines == [lines[0]] and "paper-set-1 · ppo-paper with 6 environments (Fig. 5 curves): " in lines[0]


def test_interrupted_lines_say_how_much_is_stored_and_that_rerunning_resumes() -> None:
    from mpcbench.cli.run import interrupted_lines

    lines = interrupted_lines(Path("results/quick"), 12, 37, "mpcbench run --all --quick")
    assert lines == [
        "mpcbench run: interrupted; 12 of 37 records are stored in results/quick/",
        "mpcbench run: re-running the same command resumes from there: mpcbench run --all --quick",
    ]


@pytest.mark.slow
def test_ctrl_c_after_the_first_record_exits_130_saying_how_to_resume(tmp_path: Path) -> None:
    out = tmp_path / "store"
    argv = [*TINY, "--seeds", "10", "--out", str(out)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpcbench.cli", "run", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("[1/11]"):  # the optimum's record is stored; ten fifo runs are left
            proc.send_signal(signal.SIGINT)
            break
    rest, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    stored = len(list((out / "records").rglob("*.json")))
    assert f"mpcbench run: interrupted; {stored} of 11 records are stored in {out}/" in err
    assert "re-running the same command resumes from there: mpcbench run paper-set-1" in err


SLOW_AGENT = """import time


class Slow:
    def reset(self, seed):
        pass

    def act(self, observation, info):
        time.sleep(600)  # a job that would hold its worker for hours
        return 0


def make():
    return Slow()
"""


def test_ctrl_c_stops_the_jobs_in_flight_and_counts_the_records_on_disk(tmp_path: Path) -> None:
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) on a pool with jobs in flight: the run
    does not wait for them, says exactly how many of the plan's records are on disk, and leaves no process."""
    (tmp_path / "slowagent.py").write_text(SLOW_AGENT)
    out = tmp_path / "store"
    argv = ["paper-set-1", "--controllers", "fifo,slowagent:make", "--seeds", "3", "--optimum", "none", "--jobs", "2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpcbench.cli", "run", *argv, "--no-progress", "--no-report", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
        start_new_session=True,
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("[3/6]"):  # fifo's three records are stored; the slow agent's jobs are running
            break
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGINT)
    try:
        rest, err = proc.communicate(timeout=30)  # the slow jobs would take 600 s per action
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # leave nothing behind, then fail
        raise
    assert proc.returncode == 130, err
    stored = len(list((out / "records").rglob("seed-*.json")))
    assert stored == 3 and f"mpcbench run: interrupted; {stored} of 6 records are stored in {out}/" in err
    assert "re-running the same command resumes from there: mpcbench run paper-set-1" in err
    assert "Traceback" not in err and not list((out / "records").rglob("*.tmp-*"))
    assert json.loads((out / "manifest.json").read_text())["status"] == "interrupted"
    for _ in range(40):  # no process of the command is left (the forkserver ends once its parent has, and the
        try:  # zombies of its children are reaped soon after)
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.25)
    else:
        raise AssertionError("processes of the interrupted run are still there")


def _blocks_sigint(pid: int) -> bool:
    """Whether process ``pid`` would not act on a SIGINT now: its main thread blocks it, or it ignores it
    (``SigBlk``, ``SigIgn`` of ``/proc/PID/status``)."""
    bit = 1 << (signal.SIGINT - 1)
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    return bool((int(fields["SigBlk"], 16) | int(fields["SigIgn"], 16)) & bit)


def _interrupt(proc: subprocess.Popen) -> tuple[int, str]:
    """SIGINT to the command's whole process group (a terminal's Ctrl-C); its exit status and stderr."""
    os.killpg(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    return proc.returncode, err


def _spawn(argv: list[str]) -> subprocess.Popen:
    """``mpcbench ARGV`` in a process group of its own (so that a Ctrl-C can reach the whole command)."""
    return subprocess.Popen(
        [sys.executable, "-m", "mpcbench.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _started(argv: list[str], marker: str) -> subprocess.Popen:
    """:func:`_spawn`, once the command's stderr has printed a line with ``marker``."""
    proc = _spawn(argv)
    assert proc.stderr is not None
    for line in proc.stderr:
        if marker in line:
            break
    return proc


def test_ctrl_c_on_solve_stops_its_search_process_quietly(tmp_path: Path) -> None:
    """The windowed search runs in a second process; Ctrl-C ends both with one message and nothing cached (the
    child printed a traceback of its own, "Process mpcbench-windowed-...")."""
    from mpcbench.families import generate

    cell = tmp_path / "js6-4242.toml"
    cell.write_text(generate("jobshop-6", 4242))
    cache = tmp_path / "cache"
    proc = _started(["solve", str(cell), "--jobs", "2", "--cache-dir", str(cache)], "started in a second process")
    time.sleep(2.5)  # the child is searching
    status, err = _interrupt(proc)
    assert status == 130, err
    assert "Process mpcbench-windowed" not in err and "Traceback" not in err and "KeyboardInterrupt" not in err
    assert err.strip().endswith("mpcbench solve: interrupted; nothing was cached (only a finished solve is); run "
                                "the same command again to solve from the start")  # fmt: skip
    assert not cache.exists() or not any(cache.iterdir())


def test_ctrl_c_on_train_names_the_last_checkpoint_and_the_resume_command(tmp_path: Path) -> None:
    out = tmp_path / "run"
    argv = ["train", "--agent", "ppo-paper", "--scenario", "paper-set-1", "--out", str(out), "--eval-every", "0"]
    argv += ["--episodes", "1000", "--set", "checkpoint_every=1", "--set", "n_envs=2"]
    proc = _spawn(argv)
    for _ in range(600):
        if (out / "checkpoint.pt").exists() or proc.poll() is not None:
            break
        time.sleep(0.1)
    status, err = _interrupt(proc)
    assert status == 130, err
    *_, said, how = err.strip().splitlines()
    assert said.startswith(f"mpcbench train: interrupted; the last checkpoint is {out / 'checkpoint.pt'} (episode ")
    episode = int(said.split("(episode ")[1].split(")")[0])
    resume = shlex.split(how.removeprefix("mpcbench train: resume from it with: "))
    assert resume == ["mpcbench", *argv, "--resume", str(out)]
    # the command runs: here on to one episode more than the checkpoint's
    assert main([*resume[1:], "--episodes", str(episode + 1), "--quiet", "--json"]) == 0


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["evaluate", "--controller", "fifo", "--scenario", "paper-set-1"], "nothing was stored; run the same command"),
        (["check", "--agent", "fifo", "--scenarios", "paper-set-1", "-q"], "nothing was stored; run the same command"),
        (["replay", "paper-set-1", "--cycle", "source,M1.IB,M1.OB,M2.IB,M2.OB,sink"], "nothing was written; run"),
    ],
)
def test_every_interrupted_command_says_what_was_kept_and_how_to_go_on(
    argv: list[str], said: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import mpcbench.bench

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(mpcbench.bench, "evaluate", interrupted)
    assert main(argv) == 130
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"mpcbench {argv[0]}: interrupted; ") and said in line


def test_an_interrupted_report_leaves_each_table_whole(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    import shutil

    from mpcbench import report

    store = tmp_path / "store"
    shutil.copytree(Path(__file__).resolve().parent / "data" / "report_store", store)
    assert main(["report", "--out", str(store), "--no-figures", "-q"]) == 0
    before = {p.name: p.read_bytes() for p in store.iterdir() if p.is_file()}

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_scale_tables", interrupted)  # after Table 4 and results.csv are written
    assert main(["report", "--out", str(store), "--no-figures", "-q"]) == 130
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("mpcbench report: interrupted; each file of the report is either the old one or the new")
    assert {p.name: p.read_bytes() for p in store.iterdir() if p.is_file()} == before  # the same store: the same bytes
    assert not [p for p in store.rglob("*") if ".tmp-" in p.name]


def test_ctrl_c_on_report_stops_its_figure_workers_quietly(tmp_path: Path) -> None:
    """The figures are drawn by worker processes; Ctrl-C ends them and the report with one line, nothing written."""
    import shutil

    repo = Path(__file__).resolve().parent.parent
    store = tmp_path / "store"
    shutil.copytree(repo / "results" / "records", store / "records")
    shutil.copy(repo / "results" / "manifest.json", store / "manifest.json")
    proc = _started(["report", "--out", str(store), "--jobs", "2"], "drawing the figures: 0/")
    # the pool's two workers (and its resource tracker) started, and the report neither blocks nor ignores SIGINT
    # any more: it has left the instant in which it ignores Ctrl-C so that they start ignoring it
    # (mpcbench.processes.sigint_ignored_by_children), which on a loaded machine can last seconds, and in which a
    # Ctrl-C that the kernel gives another of its threads is lost
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (len(children.read_text().split()) < 3 or _blocks_sigint(proc.pid)):
        time.sleep(0.01)
    status, err = _interrupt(proc)
    assert status == 130, err
    assert "Traceback" not in err and "Process" not in err and "KeyboardInterrupt" not in err
    assert err.strip().splitlines()[-1].startswith("mpcbench report: interrupted; each file of the report is")
    assert sorted(p.name for p in store.iterdir()) == ["manifest.json", "records"]  # no table, no scratch folder


def test_train_interrupted_before_its_first_checkpoint_says_there_is_nothing_to_resume(tmp_path: Path) -> None:
    from mpcbench.cli.interrupt import train_interrupted_lines

    old = tmp_path / "checkpoint.pt"
    old.write_bytes(b"an earlier run's")
    (line,) = train_interrupted_lines(tmp_path, ["train", "--agent", "ppo"], started=old.stat().st_mtime + 10)
    assert "before its first checkpoint" in line and line.endswith("start over: mpcbench train --agent ppo")


# -- agent factories from the current folder ------------------------------------------------------------------------
def test_a_factory_is_found_in_the_current_folder(tmp_path: Path) -> None:
    pkg = tmp_path / "myagents"  # a folder without __init__.py, like the repository's examples/
    pkg.mkdir()
    (pkg / "cwd_agent.py").write_text(
        "from mpcbench.baselines.rules import FifoController\n\n\ndef make_agent(scenario):\n"
        "    return FifoController(scenario)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    code = (
        "import os, sys; from mpcbench.cli import main; "
        "s = main(['evaluate', '--controller', 'myagents.cwd_agent:make_agent', '--scenario', 'paper-set-1', '--json']); "
        "print('CWD-ON-PATH' if {'', '.', os.getcwd()} & set(sys.path) else 'CWD-GONE'); sys.exit(s)"
    )
    # -P: no current folder on sys.path, as for the installed `mpcbench` script
    proc = subprocess.run([sys.executable, "-P", "-c", code], cwd=tmp_path, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    first, last = proc.stdout.splitlines()[0], proc.stdout.splitlines()[-1]
    assert json.loads(first)["pph"] == pytest.approx(58.1, abs=0.05)
    assert last == "CWD-GONE"  # only while the factory's module is imported


# -- lazy command modules -------------------------------------------------------------------------------------------
def test_list_imports_neither_the_sweep_nor_torch_nor_ortools() -> None:
    code = (
        "import sys; from mpcbench.cli import main; main(['list']); "
        "heavy = ('mpcbench.sweep', 'mpcbench.bench', 'torch', 'ortools', 'scipy', 'pandas', 'matplotlib'); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in heavy or m.startswith(heavy)))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "paper-set-1" in proc.stdout
    assert proc.stdout.splitlines()[-1] == "[]"
    # the folders named in run's parser are the sweep's own
    from mpcbench.cli import run
    from mpcbench.sweep import DEFAULT_OUT, QUICK_OUT

    assert (run.DEFAULT_OUT, run.QUICK_OUT) == (DEFAULT_OUT, QUICK_OUT)


# -- check ----------------------------------------------------------------------------------------------------------
def test_check_shows_a_bar_over_its_scenarios(capsys: pytest.CaptureFixture[str]) -> None:
    from mpcbench.cli.progress import ScenarioProgress

    out = io.StringIO()
    bar = ScenarioProgress("mpcbench check", ["paper-set-1", "paper-set-2"], file=out)
    for msg in ("paper-set-1: solving the optimum", "paper-set-1: evaluating fifo", "paper-set-2: evaluating fifo"):
        bar(msg)
    assert [line.split(" (")[0] for line in out.getvalue().splitlines()] == [
        "mpcbench check: [1/2] paper-set-1: solving the optimum",
        "mpcbench check: [1/2] paper-set-1: evaluating fifo",
        "mpcbench check: [2/2] paper-set-2: evaluating fifo",
    ]
    assert bar.bar.n == 1  # one scenario done, the second under way
    tty = io.StringIO()
    on_terminal = ScenarioProgress("mpcbench check", ["paper-set-1", "paper-set-2"], file=tty, tty=True)
    on_terminal("paper-set-1: solving the optimum")
    on_terminal("paper-set-2: solving the optimum")
    on_terminal.close()
    assert "1/2" in tty.getvalue() and "\r" in tty.getvalue()
    assert main(["check", "--agent", "fifo", "--scenarios", "paper-set-2", "--budget", "0"]) == 0
    assert "mpcbench check: [1/1] paper-set-2: evaluating fifo" in capsys.readouterr().err
