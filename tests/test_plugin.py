"""The pytest plugin: ``mpcbench_check`` in a user's own test suite."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
import textwrap

import pytest

pytest_plugins = ["pytester"]

AGENTS = textwrap.dedent(
    """
    class FirstValid:
        def __init__(self, scenario):
            pass

        def reset(self, seed):
            pass

        def act(self, observation, info):
            return next(a for a, ok in enumerate(info["action_mask"]) if ok)


    def make_agent(scenario):
        return FirstValid(scenario)
    """
)


@pytest.fixture
def user_suite(pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch) -> pytest.Pytester:
    """A user's project: an agent module and a test file that uses the fixture; the plugin comes by entry point."""
    monkeypatch.delenv("PYTEST_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    pytester.makepyfile(my_agent=AGENTS)
    pytester.syspathinsert()
    return pytester


def test_entry_point_is_registered() -> None:
    eps = importlib.metadata.entry_points(group="pytest11")
    assert any(ep.value == "mpcbench.pytest_plugin" for ep in eps)


def test_failing_agent_reads_well(user_suite: pytest.Pytester) -> None:
    user_suite.makepyfile(
        test_user="""
        def test_agent(mpcbench_check):
            mpcbench_check("my_agent:make_agent", scenarios=["paper-set-1"], min_ratio=0.98)
        """
    )
    result = user_suite.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(failed=1)
    text = result.stdout.str()
    result.stdout.fnmatch_lines(
        [
            "*mpcbench check: agent 'my_agent:make_agent' falls below 0.98 x optimum on 1 of 1 scenario(s):",
            "*paper-set-1: * PPH over 1 run(s), optimum 72.00 (proven) -> ratio 0.* < threshold 0.98: FAIL",
        ]
    )
    assert "Traceback" not in text and "def run_check" not in text  # the message, not the plugin's code


def test_passing_agent_returns_the_report(user_suite: pytest.Pytester) -> None:
    user_suite.makepyfile(
        test_user="""
        def test_optimum(mpcbench_check):
            report = mpcbench_check("cyclic-optimum", scenarios=["paper-set-1"], min_ratio=0.98)
            assert report.passed
            row = report["paper-set-1"]
            assert row.ratio >= 0.98 and row.optimum.pph == 72.0

        def test_low_threshold(mpcbench_check):
            mpcbench_check("my_agent:make_agent", scenarios=["paper-set-1"], min_ratio=0.05)
        """
    )
    junit = user_suite.path / "junit.xml"
    result = user_suite.runpytest("-p", "no:cacheprovider", f"--junitxml={junit}")
    result.assert_outcomes(passed=2)
    xml = junit.read_text()
    assert 'name="mpcbench[paper-set-1]"' in xml and "ratio" in xml  # user_properties in pytest's JUnit


def test_usage_error_is_an_error_of_the_test(user_suite: pytest.Pytester) -> None:
    user_suite.makepyfile(
        test_user="""
        def test_agent(mpcbench_check):
            mpcbench_check("no_such_module_abc:make", scenarios=["paper-set-1"])
        """
    )
    result = user_suite.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*CheckError*no_such_module_abc*"])


def test_plugin_import_is_light() -> None:
    """pytest loads the plugin in every session of everyone who installs mpcbench: nothing heavy at import."""
    code = (
        "import sys, mpcbench.pytest_plugin\n"
        "heavy = [m for m in ('torch', 'ortools', 'sb3_contrib', 'scipy', 'mpcbench.check', 'mpcbench.sim', "
        "'mpcbench.bench') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
