"""pytest plugin of mpcbench (entry point ``pytest11``): the ``mpcbench_check`` fixture.

With mpcbench installed, any test suite can check an agent against the optimum::

    def test_agent(mpcbench_check):
        mpcbench_check("mypkg.agent:make_agent", scenarios=["paper-set-1"], min_ratio=0.98)

The fixture runs :func:`mpcbench.check.check` (train if the agent learns, evaluate,
compare with the optimum) and fails the test with a message that names each
failing scenario with its PPH, the optimum, the ratio and the threshold. It
returns the :class:`~mpcbench.check.CheckReport` when every scenario passes, and
records each scenario's PPH, optimum and ratio in the test's ``user_properties``
(so ``pytest --junitxml`` carries them).

pytest loads this module in every test session of everyone who installs
mpcbench, so it imports nothing heavy at import time: the simulator, the solver
and the agent are imported inside the fixture, when a test uses it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from .check import CheckReport


@pytest.fixture
def mpcbench_check(request: pytest.FixtureRequest) -> Callable[..., CheckReport]:
    """A function ``mpcbench_check(agent, scenarios=None, min_ratio=0.98, seeds=None, budget=50000, seed=0)``.

    ``agent`` is what ``mpcbench check --agent`` takes: ``package.module:callable``,
    a built-in controller name or ``ppo:PATH``. The other arguments are those of
    :func:`mpcbench.check.check`; ``junit`` also writes the JUnit XML of the check.
    Fails the test (``pytest.fail``) when any scenario falls below ``min_ratio``
    or the agent raised; a usage error (unknown agent or scenario) is an error of
    the test, raised as :class:`mpcbench.check.CheckError`.
    """

    def run_check(
        agent: str,
        scenarios: Sequence[str] | None = None,
        min_ratio: float | None = None,
        seeds: int | None = None,
        budget: int | None = None,
        seed: int = 0,
        junit: str | None = None,
    ) -> CheckReport:
        from .check import DEFAULT_BUDGET, DEFAULT_MIN_RATIO, check

        kwargs: dict[str, Any] = {
            "min_ratio": DEFAULT_MIN_RATIO if min_ratio is None else min_ratio,
            "seeds": seeds,
            "budget": DEFAULT_BUDGET if budget is None else budget,
            "seed": seed,
        }
        report = check(agent, list(scenarios) if scenarios is not None else None, **kwargs)
        for r in report.results:
            request.node.user_properties.append((f"mpcbench[{r.scenario}]", r.summary()))
        if junit is not None:
            report.write_junit(junit)
        if not report.passed:
            pytest.fail(report.failure_message(), pytrace=False)
        return report

    return run_check
