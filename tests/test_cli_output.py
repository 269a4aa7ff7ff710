"""What the long commands show a user: progress, solve's summarised cycle, the end of a run, factories from the
current folder, and the imports of ``mpcbench list``."""

from __future__ import annotations

import dataclasses
import importlib
import io
import json
import os
import signal
import subprocess
import sys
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
    solver = importlib.import_module("mpcbench.baselines.optimum.solve")

    said: list[str] = []
    res = solver.solve("paper-set-1", cache_dir=tmp_path, progress=said.append)
    assert said[0].startswith("simple bounds") and said[1].startswith("K=1 of 3: CP-SAT")
    assert any("replay" in m for m in said) and said[-1].startswith("window bound")
    defaults = (solver.DEFAULT_DETERMINISTIC_TIME, 1, 0, 100_000, solver.DEFAULT_WINDOWED_BUDGET)
    assert res.settings == solver._settings(3, *defaults, solver.DEFAULT_HEURISTIC_STEPS)  # the cache key's settings
    assert [p.name for p in tmp_path.iterdir()] == [solver._cache_path(tmp_path, res.content_hash, res.settings).name]
    again: list[str] = []
    cached = solver.solve("paper-set-1", cache_dir=tmp_path, progress=again.append)
    assert cached.pph == res.pph == 72.0 and len(again) == 1 and again[0].startswith("read from the cache")


def test_solve_summarises_a_long_cycle_and_writes_it_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    solver = importlib.import_module("mpcbench.baselines.optimum.solve")

    real = solver.solve("paper-set-1")
    long_cycle = real.cycle * 865 + real.cycle[:2]  # 5192 actions, as a 6-station cell's optimum has
    fake = dataclasses.replace(real, cycle=long_cycle, period_s=43_260, products_per_cycle=865)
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
    assert written["cycle"] == list(long_cycle) and written["ramp_up"] == list(real.ramp_up)
    assert [p.name for p in out_file.parent.iterdir()] == ["cycle.json"]  # atomic: no temporary file left
    assert main(["solve", "paper-set-1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["cycle"] == list(long_cycle)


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
                finished(job, "ok", {**record, "label": job.label, "seed": job.seed})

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
