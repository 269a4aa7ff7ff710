"""``mpcbench check``: an agent against the optimum, for CI (:func:`mpcbench.check.check`)."""

from __future__ import annotations

import argparse
import sys

from ..check import DEFAULT_BUDGET, DEFAULT_MIN_RATIO, check, default_scenarios
from ..errors import CheckError, UserError
from .common import ListOption, min_ratio, nonnegative_int, output_file, positive_int, print_json
from .progress import ScenarioProgress

__all__ = ["register"]


def _warn_trained_elsewhere(agent: str, scenarios: list[str] | None) -> None:
    """A line on stderr for every scenario that a per-cell checkpoint (``ppo:PATH``) was not trained on."""
    from ..controllers import trained_elsewhere
    from ..scenario import resolve_scenario

    if not agent.partition(":")[1]:
        return
    for name in scenarios or default_scenarios():
        try:
            line = trained_elsewhere(agent, resolve_scenario(name))
        except UserError:
            return  # a bad scenario: check() says so
        if line:
            print(f"mpcbench check: warning: {line}", file=sys.stderr)


def _cmd_check(args: argparse.Namespace) -> int:
    if args.junit:
        output_file(args.junit, "--junit")
    _warn_trained_elsewhere(args.agent, args.scenarios)
    progress = None if args.json or args.quiet else ScenarioProgress("mpcbench check", args.scenarios)
    try:
        report = check(
            args.agent,
            args.scenarios,
            min_ratio=args.min_ratio,
            seeds=args.seeds,
            budget=args.budget,
            seed=args.seed,
            progress=progress,
        )
    except CheckError as e:
        raise UserError(str(e)) from None
    if args.junit:
        report.write_junit(args.junit)
    if args.json:
        print_json(report.to_dict())
    else:
        print(report.table())
        for r in report.results:
            if r.error and r.error_source == "agent":
                print(f"\n{r.scenario}: the agent raised:\n{r.error.rstrip()}", file=sys.stderr)
    return report.exit_code


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``check`` to the ``mpcbench`` command line."""
    p = sub.add_parser(
        "check",
        help="regression test: an agent against the optimum (exit 1 when below --min-ratio)",
        description=(
            "Train the agent if it learns, evaluate it on each scenario (docs/spec.md section 4), compare the mean PPH with "
            "the optimum and exit 1 when any scenario falls below --min-ratio (0 all pass, 2 usage errors; docs/agents.md, "
            "Exit codes)."
        ),
    )
    p.add_argument(
        "--agent",
        required=True,
        help="package.module:callable (a factory called with the scenario), a built-in controller "
        "(fifo, bottleneck-first, nearest, longest-queue, random, cyclic-optimum), ppo or ppo-paper "
        "(the suite's agents, trained for --budget steps) or ppo:PATH (a trained checkpoint)",
    )
    p.add_argument(
        "--scenarios",
        nargs="+",
        action=ListOption,
        default=None,
        help="bundled names or .toml paths, separated by spaces or commas (default: the paper sets)",
    )
    p.add_argument(
        "--min-ratio", type=min_ratio, default=DEFAULT_MIN_RATIO, help="pass threshold, PPH / optimum in (0, 1] (0.98)"
    )
    p.add_argument(
        "--seeds", type=positive_int, default=None, help="evaluation seeds (default: 1 if deterministic, else 10)"
    )
    p.add_argument(
        "--budget", type=nonnegative_int, default=DEFAULT_BUDGET, help="env steps for learn() (default 50000; 0: skip)"
    )
    p.add_argument("--seed", type=nonnegative_int, default=0, help="training seed passed to learn() (default 0)")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of the table")
    p.add_argument("--junit", metavar="FILE", default=None, help="also write JUnit XML, one test case per scenario")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=_cmd_check)
