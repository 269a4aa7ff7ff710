"""``mpcbench check``: exit codes, the table, JSON, JUnit XML, learning agents and user agents."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from mpcbench.check import CheckError, OptimumRef, check, default_scenarios, passes, train_agent
from mpcbench.cli import main
from mpcbench.scenario import resolve_scenario

REPO = Path(__file__).resolve().parent.parent

# A user's agents, written outside the repository (into tmp_path) and plugged in by name.
USER_AGENTS = textwrap.dedent(
    '''
    """Agents of a user's own package, for the tests of mpcbench check."""
    import json
    import os


    class FirstValid:
        """Deterministic: always the first valid action (far from the optimum on paper-set-1)."""

        def __init__(self, scenario):
            self.scenario = scenario

        def reset(self, seed):
            pass

        def act(self, observation, info):
            return next(a for a, ok in enumerate(info["action_mask"]) if ok)


    class Learner(FirstValid):
        """Learns by playing budget steps in fresh environments; records what it was given."""

        def learn(self, make_env, budget, seed):
            env = make_env()
            obs, info = env.reset(seed=seed)
            assert info["time"] == 0, "make_env() must give a fresh environment"
            for _ in range(budget):
                obs, reward, terminated, truncated, info = env.step(self.act(obs, info))
                if terminated or truncated:
                    obs, info = env.reset()
            log = os.environ.get("LEARNER_LOG")
            if log:
                with open(log, "a") as f:
                    f.write(json.dumps({"scenario": self.scenario.name, "budget": budget, "seed": seed}) + "\\n")
            self.learned = budget


    class Crashing(FirstValid):
        def act(self, observation, info):
            raise RuntimeError("my agent is broken")


    def make_first_valid(scenario):
        return FirstValid(scenario)


    def make_learner(scenario):
        return Learner(scenario)


    def make_crashing(scenario):
        return Crashing(scenario)


    def make_nothing():
        return object()
    '''
)


@pytest.fixture(scope="module", autouse=True)
def _run_elsewhere(tmp_path_factory: pytest.TempPathFactory):
    """Run from a scratch folder, as a user's CI would: what the check writes (the optimum's cache) stays out of the repo."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path_factory.mktemp("cwd"))
        yield


@pytest.fixture
def user_pkg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A module ``user_agents`` outside the repository, importable for this test."""
    (tmp_path / "user_agents.py").write_text(USER_AGENTS)
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("user_agents", None)
    return tmp_path


def table_row(out: str, scenario: str) -> dict[str, str]:
    """The cells of one scenario's row of the table, by the columns of its dashed rule."""
    lines = out.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("scenario"))
    spans = [m.span() for m in re.finditer(r"-+", lines[i + 1])]
    names = [lines[i][a:b].strip() if j < len(spans) - 1 else lines[i][a:].strip() for j, (a, b) in enumerate(spans)]
    row = next(line for line in lines[i + 2 :] if line.split()[:1] == [scenario])
    cells = [row[a:b].strip() if j < len(spans) - 1 else row[a:].strip() for j, (a, b) in enumerate(spans)]
    return dict(zip(names, cells, strict=True))


def _fake_optimum(sc) -> OptimumRef:
    return OptimumRef(72.0, proven=sc.name != "paper-set-2", upper_bound_pph=75.0)


# -- the two cases, through the command line ------------------------------------
def test_check_random_fails_on_paper_set_1(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    junit = tmp_path / "out" / "check.xml"
    rc = main(["check", "--agent", "random", "--scenarios", "paper-set-1", "--seeds", "3", "--junit", str(junit), "-q"])
    out = capsys.readouterr().out
    assert rc == 1
    row = table_row(out, "paper-set-1")
    assert list(row) == ["scenario", "PPH", "95% CI", "optimum", "ratio", "result", "notes"]
    pph, optimum, ratio = float(row["PPH"]), float(row["optimum"]), float(row["ratio"])
    assert row["result"] == "FAIL"
    assert optimum == pytest.approx(72.0)
    assert 0 < pph < 0.9 * optimum
    assert ratio == pytest.approx(pph / optimum, abs=1e-3)
    lo, hi = (float(x) for x in row["95% CI"].strip("[]").split(","))
    assert lo <= pph <= hi  # the interval beside the mean (3 seeds of a stochastic agent)
    assert "FAILED: 1 of 1" in out
    # JUnit: one test case per scenario, a failure that names the numbers
    root = ET.parse(junit).getroot()
    assert root.tag == "testsuites" and root.get("tests") == "1" and root.get("failures") == "1"
    (case,) = root.iter("testcase")
    assert case.get("name") == "paper-set-1"
    failure = case.find("failure")
    assert failure is not None
    assert "paper-set-1" in failure.get("message") and "ratio" in failure.get("message")
    props = {p.get("name"): p.get("value") for p in case.find("properties")}
    assert float(props["optimum_pph"]) == pytest.approx(72.0)
    assert props["status"] == "fail"


def test_check_cyclic_optimum_passes_on_paper_set_1(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    junit = tmp_path / "check.xml"
    rc = main(["check", "--agent", "cyclic-optimum", "--scenarios", "paper-set-1", "--junit", str(junit), "-q"])
    out = capsys.readouterr().out
    assert rc == 0, out
    row = table_row(out, "paper-set-1")
    assert row["result"] == "PASS" and row["95% CI"] == "-"  # deterministic: one run
    assert float(row["PPH"]) >= 0.98 * 72.0
    assert float(row["ratio"]) >= 0.98
    assert "PASSED: all 1 scenario(s)" in out
    root = ET.parse(junit).getroot()
    assert root.get("failures") == "0" and root.get("errors") == "0"
    (case,) = root.iter("testcase")
    assert case.find("failure") is None and case.find("error") is None


def test_check_json(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["check", "--agent", "fifo", "--scenarios", "paper-set-1", "paper-set-2", "--json", "--min-ratio", "0.9"])
    d = json.loads(capsys.readouterr().out)
    rows = {r["scenario"]: r for r in d["scenarios"]}
    assert d["agent"] == "fifo" and d["min_ratio"] == 0.9
    assert set(rows) == {"paper-set-1", "paper-set-2"}
    for r in rows.values():
        assert r["optimum_pph"] == pytest.approx(72.0)
        assert r["ratio"] == pytest.approx(r["pph"] / r["optimum_pph"])
        assert r["passed"] == (r["ratio"] >= 0.9 - 0.1 / 72 - 1e-9)
    assert rc == (0 if d["passed"] else 1)
    assert d["passed"] == all(r["passed"] for r in rows.values())


# -- usage errors: exit 2, one line -----------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--agent", "no-such-rule"], "no-such-rule"),
        (["--agent", "no_such_module_xyz:make"], "no_such_module_xyz"),
        (["--agent", "random", "--scenarios", "no-such-scenario"], "no-such-scenario"),
        (["--agent", "random", "--min-ratio", "0"], "min_ratio"),
    ],
)
def test_check_usage_errors_exit_2(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", *argv, "-q"]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_factory_without_the_protocol_is_a_usage_error(user_pkg: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "--agent", "user_agents:make_nothing", "--scenarios", "paper-set-1", "-q"]) == 2
    assert "has no reset() method" in capsys.readouterr().err


# -- user agents ----------------------------------------------------------------------
def test_user_agent_that_learns_is_trained_then_scored(
    user_pkg: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    log = tmp_path / "learn.jsonl"
    monkeypatch.setenv("LEARNER_LOG", str(log))
    rep = check("user_agents:make_learner", ["paper-set-1", "paper-set-5"], budget=300, seed=7, optimum=_fake_optimum)
    calls = [json.loads(line) for line in log.read_text().splitlines()]
    assert calls == [
        {"scenario": "paper-set-1", "budget": 300, "seed": 7},
        {"scenario": "paper-set-5", "budget": 300, "seed": 7},
    ]
    assert rep.learns and all(r.trained_steps == 300 for r in rep.results)
    assert "trained 300 steps" in rep.table()
    assert not rep.passed and rep.exit_code == 1  # first-valid is far below 72
    # budget 0: no training (a pre-trained agent)
    log.unlink()
    rep0 = check("user_agents:make_learner", ["paper-set-1"], budget=0, optimum=_fake_optimum)
    assert not log.exists() and rep0["paper-set-1"].trained_steps == 0


def test_user_agent_that_raises_is_an_error_row(user_pkg: Path) -> None:
    rep = check("user_agents:make_crashing", ["paper-set-1"], optimum=_fake_optimum)
    (row,) = rep.results
    assert row.status == "error" and not rep.passed and rep.exit_code == 1
    assert "my agent is broken" in row.error and "Traceback" in row.error
    assert "ERROR" in rep.table()
    xml = ET.tostring(rep.to_junit().getroot(), encoding="unicode")
    assert "<error" in xml and "my agent is broken" in xml


def test_user_agent_through_the_installed_command(tmp_path: Path) -> None:
    """The way a user's CI runs it: a fresh process, the agent's folder on PYTHONPATH."""
    (tmp_path / "user_agents.py").write_text(USER_AGENTS)
    junit = tmp_path / "junit.xml"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-m", "mpcbench.cli", "check", "--agent", "user_agents:make_first_valid"]
    cmd += ["--scenarios", "paper-set-1", "--junit", str(junit)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "paper-set-1" in proc.stdout and "FAIL" in proc.stdout
    assert ET.parse(junit).getroot().get("failures") == "1"


def test_example_agent_reaches_the_optimum(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.syspath_prepend(str(REPO / "examples"))
    sys.modules.pop("greedy_agent", None)
    rc = main(["check", "--agent", "greedy_agent:make_agent", "--scenarios", "paper-set-1", "paper-set-3", "-q"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert (REPO / "examples" / "greedy_agent.py").read_text().count("\n") <= 45


# -- the report itself ----------------------------------------------------------------
def test_not_proven_optimum_is_named_best_known() -> None:
    rep = check("fifo", ["paper-set-1", "paper-set-2"], optimum=_fake_optimum)
    table = rep.table()
    row1, row2 = table_row(table, "paper-set-1"), table_row(table, "paper-set-2")
    assert row2["optimum"] == "72.00*" and row2["notes"] == "best known 72.00 (cyclic; bound 75.00)"
    assert row1["optimum"] == "72.00" and row1["notes"] == ""
    assert "not proven optimal" in table
    assert rep["paper-set-2"].to_dict()["optimum_proven"] is False


def test_deadlocks_are_shown() -> None:
    rep = check("random", ["paper-set-3"], seeds=3, optimum=lambda sc: OptimumRef(36.0, True))
    row = rep["paper-set-3"]
    assert row.deadlock_runs == 3 and row.status == "fail"
    assert table_row(rep.table(), "paper-set-3")["notes"] == "deadlock in 3/3 run(s)"
    assert "(deadlock in 3/3 run(s))" in rep.failure_message()


def test_pass_rule_allows_one_product_in_the_window() -> None:
    assert passes(72.0, 72.0, 1.0)
    assert passes(71.9, 72.0, 1.0)  # one product short in the 10-hour window
    assert not passes(71.8, 72.0, 1.0)
    assert passes(70.56, 72.0, 0.98) and not passes(70.4, 72.0, 0.98)


def test_solver_failure_is_an_error_row_not_a_crash() -> None:
    def broken(sc):
        raise RuntimeError("solver exploded")

    rep = check("fifo", ["paper-set-1"], optimum=broken)
    (row,) = rep.results
    assert row.status == "error" and row.error_source == "optimum" and "solver exploded" in row.error
    assert rep.exit_code == 1 and "the agent raised" not in rep.failure_message()


def test_scenario_without_a_certified_optimum_is_an_error_not_a_pass(tmp_path: Path) -> None:
    """A stochastic cell is outside the solver's model: it must not pass against a value of 0."""
    src = (REPO / "scenarios" / "paper-set-1.toml").read_text()
    noisy = tmp_path / "noisy.toml"
    noisy.write_text(src + "\n[dynamics]\nprocessing_cv = 0.1\n")
    try:
        resolve_scenario(str(noisy))
    except Exception as e:  # the [dynamics] table of another issue may name its fields differently
        pytest.skip(f"no noisy scenario to try: {e}")
    rep = check("fifo", [str(noisy)], seeds=2)
    (row,) = rep.results
    assert row.status == "error" and row.error_source == "optimum" and "no certified optimum" in row.error
    assert not rep.passed


def test_defaults() -> None:
    assert default_scenarios() == [f"paper-set-{i}" for i in range(1, 6)]
    with pytest.raises(CheckError):
        check("random", ["paper-set-1"], seeds=0, optimum=_fake_optimum)


def test_train_agent_helper() -> None:
    class NoLearn:
        pass

    sc = resolve_scenario("paper-set-1")
    assert train_agent(NoLearn(), sc, 100) is None

    class L:
        def learn(self, make_env, budget, seed):
            self.envs = [make_env(), make_env()]
            self.args = (budget, seed)

    a = L()
    assert train_agent(a, sc, 5, seed=3) >= 0
    assert a.args == (5, 3) and a.envs[0] is not a.envs[1] and a.envs[0].scenario == sc


def test_the_check_reads_the_optimum_as_a_typed_record(monkeypatch: pytest.MonkeyPatch) -> None:
    """solve_optimum reads what the solver returns, an OptimumResult: a proven value, a best known one with its
    schedule (a fleet's routes count), and no value where the result has none to compare with."""
    import mpcbench.baselines.optimum as optimum_pkg

    from mpcbench.check import solve_optimum
    from mpcbench.records import (
        Bounds,
        CertifiedSchedule,
        CyclicStage,
        OptimumResult,
        OptimumStatus,
        ReferenceKind,
        RouteSchedule,
        WindowedStage,
    )

    def row(name: str, cyclic: CyclicStage, long_run: float | None) -> OptimumResult:
        return OptimumResult(name, "hash", False, cyclic, WindowedStage(None), Bounds(long_run=long_run))

    fleet = CertifiedSchedule(360, 7, routes=RouteSchedule("ready", ("0:M1.IB", "1:sink")))  # 70 PPH
    rows = {
        "paper-set-1": row(
            "paper-set-1",
            CyclicStage(OptimumStatus.OPTIMAL, 72.0, schedule=CertifiedSchedule(50, 1, (), ("M1.IB",))),
            None,
        ),
        "paper-set-2": row("paper-set-2", CyclicStage(OptimumStatus.FEASIBLE, 70.0, schedule=fleet), 72.0),
        "paper-set-3": row("paper-set-3", CyclicStage(OptimumStatus.FEASIBLE, 30.0), 36.0),  # no schedule
    }
    monkeypatch.setattr(optimum_pkg, "solve", lambda sc, **kw: rows[sc.name])
    assert solve_optimum(resolve_scenario("paper-set-1")) == OptimumRef(72.0, True, None, kind=ReferenceKind.PROVEN)
    best = solve_optimum(resolve_scenario("paper-set-2"))
    assert (
        best == OptimumRef(70.0, False, 72.0, kind=ReferenceKind.CYCLIC)
        and best.label == "best known 70.00 (cyclic; bound 72.00)"
    )
    with pytest.raises(RuntimeError, match=r"no certified optimum \(cyclic stage: feasible; upper bound 36.00 PPH\)"):
        solve_optimum(resolve_scenario("paper-set-3"))


def test_an_optimum_row_missing_fields_has_no_value_to_compare_with() -> None:
    """A row whose stages found nothing (null values) has no value to compare with; a row without the fields of
    a readable layout is refused, saying to solve again; a stochastic row's bound is no value to check against."""
    from mpcbench.records import LayoutError, OptimumResult

    empty = {"layout": 2, "scenario": "paper-set-1", "content_hash": "h", "stochastic": False, "bounds": {}}
    rec = OptimumResult.from_dict({**empty, "cyclic": {"status": "not solved", "pph": None}, "windowed": {"pph": None}})
    with pytest.raises(RuntimeError, match=r"no certified optimum \(cyclic stage: not solved\)"):
        OptimumRef.from_record(rec)
    with pytest.raises(LayoutError, match="solve the cell again"):
        OptimumResult.from_dict({"scenario": "paper-set-1"})
    stochastic = json.loads((REPO / "results/records/paper-set-1-breakdowns/optimum/solve.json").read_text())
    with pytest.raises(RuntimeError, match="stochastic dynamics.*upper bound 67.50 PPH"):
        OptimumRef.from_record(OptimumResult.from_dict(stochastic["result"]))


# -- the suite's own agents: a PASS or FAIL row, never an ERROR ------------------------------------------------------
@pytest.mark.parametrize("budget", ["0", "2000"])
def test_check_agent_ppo_scores_the_observation_it_trains_on(budget: str, capsys: pytest.CaptureFixture[str]) -> None:
    """``ppo`` trains and plays on the timing and route observation (27 values on paper-set-2, not the paper's 20):
    the check scores it on that observation, trained (``--budget 2000``) or untrained (``--budget 0``)."""
    rc = main(["check", "--agent", "ppo", "--scenarios", "paper-set-2", "--budget", budget, "-q"])
    out, err = capsys.readouterr()
    row = table_row(out, "paper-set-2")
    assert row["result"] in ("PASS", "FAIL") and rc in (0, 1), out + err
    assert "Traceback" not in err and float(row["PPH"]) > 0
    assert f"trained {budget} steps" in row["notes"]


def test_the_suite_agent_declares_its_env_options_trained_or_not() -> None:
    from mpcbench.adapters.suite import SuiteAgent
    from mpcbench.bench import evaluate
    from mpcbench.env import ModularProductionEnv
    from mpcbench.env_options import EnvOptions

    agent = SuiteAgent("paper-set-2", "ppo")
    assert agent.env_options == EnvOptions(extra_features=True, route_features=True)
    env = ModularProductionEnv("paper-set-2", **agent.env_options.env_kwargs())
    assert env.observation_space.shape == (27,)
    untrained = evaluate(agent, "paper-set-2")
    again = evaluate(SuiteAgent("paper-set-2", "ppo"), "paper-set-2")
    assert untrained.pph == again.pph  # the seed-0 network as initialised: deterministic
    assert SuiteAgent("paper-set-2", "ppo-paper").env_options == EnvOptions()
