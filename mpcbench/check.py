"""``mpcbench check``: a regression test of an agent against the optimum.

Users build new agents and want CI to tell them when one falls behind the
optimum. :func:`check` does that for one agent on several scenarios:

1. build the agent for each scenario with :func:`mpcbench.controllers.make_controller`
   (a built-in name such as ``fifo`` or ``cyclic-optimum``, ``ppo:PATH``, or a
   user's factory ``package.module:callable``); ``ppo`` and ``ppo-paper`` are the
   suite's own agents, untrained (:mod:`mpcbench.adapters.suite`);
2. if the agent learns (it has ``learn(make_env, budget, seed)``), train it with a
   budget of ``budget`` environment steps on fresh environments of that scenario;
3. score it with :func:`mpcbench.bench.evaluate` (docs/spec.md section 4: warm-up 1 h,
   then the window ``3600 <= t < 39600``; one run for deterministic agents on
   deterministic scenarios, else several seeds, with a 95% interval);
4. compare the mean PPH with the optimum of :func:`mpcbench.baselines.optimum.solve`
   (cached by the scenario's content hash): the cell's reference
   (:attr:`mpcbench.records.OptimumResult.reference`, worded as ``evaluate``, the sweep and
   the report word it). Where the solver did not prove its value optimal, the comparison
   is with the best known value, and the table says so together with the solver's upper
   bound. A stochastic cell's reference is an availability bound, not a value a schedule
   reaches: such a scenario is an ``error`` row naming it.

A scenario **passes** when ``mean PPH / optimum >= min_ratio``, less one product
in the window: a windowed PPH moves in steps of 0.1 (docs/spec.md section 4), so an agent
that plays the optimal cycle but whose window happens to cut one product short
is not a regression. The :class:`CheckReport` prints a table, serialises to JSON
and to JUnit XML (one test case per scenario, so that CI systems show each one),
and writes the failure message of the pytest plugin (:mod:`mpcbench.pytest_plugin`).

The command line: ``mpcbench check --agent FACTORY [--scenarios ...] [--min-ratio
0.98] [--seeds N] [--budget STEPS] [--json] [--junit FILE]``; exit status 0 when
every scenario passes, 1 when one fails (or the agent raised while learning or
acting), 2 for a usage error (an unknown scenario or agent, no optimum solver).
"""

from __future__ import annotations

import io
import json
import re
import time as _time
import traceback
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .atomic import write_atomic
from .errors import CheckError
from .records import (
    DeterministicTwin,
    OptimumResult,
    Reference,
    ReferenceKind,
    SweepPart,
    reference_fields,
    reference_text,
)
from .scenario import Scenario, ScenarioError, bundled_names, resolve_scenario

__all__ = [
    "DEFAULT_BUDGET",
    "DEFAULT_MIN_RATIO",
    "WINDOW_STEP_PPH",
    "CheckError",
    "CheckReport",
    "OptimumRef",
    "ScenarioCheck",
    "check",
    "default_scenarios",
    "learns",
    "optimum_record",
    "passes",
    "solve_optimum",
    "train_agent",
]

DEFAULT_MIN_RATIO = 0.98
DEFAULT_BUDGET = 50_000
WINDOW_STEP_PPH = 0.1  # one product in the 10-hour window (docs/spec.md section 4)
_EPS = 1e-9


@dataclass(frozen=True)
class OptimumRef:
    """The value an agent is compared with on one scenario.

    ``proven`` is False when the solver did not prove its value optimal: ``pph`` is then the best known
    value (``kind`` cyclic or windowed), ``upper_bound_pph`` the solver's long-run bound and
    ``window_bound_pph`` the bound a windowed value is compared with.
    """

    pph: float
    proven: bool
    upper_bound_pph: float | None = None
    source: str = "mpcbench.baselines.optimum"
    kind: ReferenceKind | None = None  # None: proven or cyclic, as ``proven`` says
    window_bound_pph: float | None = None

    @property
    def reference(self) -> Reference:
        """The reference this is (:class:`mpcbench.records.Reference`: its kind, value, bound and wording)."""
        kind = self.kind or (ReferenceKind.PROVEN if self.proven else ReferenceKind.CYCLIC)
        return Reference(self.pph, kind, upper_bound_pph=self.upper_bound_pph, window_bound_pph=self.window_bound_pph)

    @classmethod
    def from_record(cls, rec: OptimumResult) -> OptimumRef:
        """The reference an optimum row gives: its value when proven optimal, else when it is a best
        known value with its certificate (a certified schedule or a stored play). Raises RuntimeError when
        there is none to compare with (a cell outside the model's scope, a stochastic cell, nothing found)."""
        ub = rec.bounds.long_run
        ref = rec.reference
        if ref is None or ref.is_bound or rec.certificate is None:
            why = rec.why or rec.cyclic.message
            bound = f"; upper bound {reference_text(ub)} PPH" if ub is not None else ""
            what = f": the cell's reference is the {ref.describe()}, not a value to check against" if ref else ""
            raise RuntimeError(f"no certified optimum ({why}{bound}){what}")
        return cls(
            pph=ref.pph,
            proven=ref.proven,
            upper_bound_pph=None if ub is None else float(ub),
            kind=ref.kind,
            window_bound_pph=ref.window_bound_pph,
        )

    @property
    def label(self) -> str:
        """How the table's notes name the value: :meth:`mpcbench.records.Reference.describe`."""
        return self.reference.describe()


@dataclass(frozen=True)
class ScenarioCheck:
    """The result of one scenario: the agent's score, the optimum, the ratio, and the verdict."""

    scenario: str
    status: str  # "pass", "fail" or "error"
    pph: float | None
    pph_ci95: tuple[float, float] | None
    n_runs: int
    optimum: OptimumRef | None
    ratio: float | None
    min_ratio: float
    deadlock_runs: int = 0
    invalid_actions: int = 0
    trained_steps: int | None = None  # None: the agent does not learn
    train_wall_s: float = 0.0
    eval_wall_s: float = 0.0
    error: str | None = None  # why, when status is "error": the agent's traceback, or why there is no optimum
    error_source: str | None = None  # "agent" (it raised while being built, learning or acting) or "optimum"

    @property
    def passed(self) -> bool:
        return self.status == "pass"

    @property
    def notes(self) -> str:
        """The last column of the table: how the optimum is known, deadlocks, training."""
        out = []
        if self.optimum is not None and not self.optimum.proven:
            out.append(self.optimum.label)
        if self.deadlock_runs:
            out.append(f"deadlock in {self.deadlock_runs}/{self.n_runs} run(s)")
        if self.invalid_actions:
            out.append(f"{self.invalid_actions} invalid action(s)")
        if self.trained_steps is not None:
            out.append(f"trained {self.trained_steps} steps in {self.train_wall_s:.1f} s")
        if self.error is not None:
            out.append(self.error.strip().splitlines()[-1])
        return "; ".join(out)

    def summary(self) -> str:
        """One line that reads well in a failure message: scenario, PPH, optimum, ratio, threshold."""
        if self.status == "error":
            return f"{self.scenario}: ERROR: {self.notes}"
        ci = f" [{self.pph_ci95[0]:.2f}, {self.pph_ci95[1]:.2f}]" if self.pph_ci95 else ""
        opt = self.optimum
        assert opt is not None and self.pph is not None and self.ratio is not None
        cmp = ">=" if self.passed else "<"
        line = (
            f"{self.scenario}: {self.pph:.2f} PPH{ci} over {self.n_runs} run(s), {opt.label}"
            f" -> ratio {self.ratio:.3f} {cmp} threshold {self.min_ratio:g}: {self.status.upper()}"
        )
        if self.deadlock_runs:
            line += f" (deadlock in {self.deadlock_runs}/{self.n_runs} run(s))"
        return line

    def to_dict(self) -> dict[str, Any]:
        opt = self.optimum
        return {
            "scenario": self.scenario,
            "status": self.status,
            "passed": self.passed,
            "pph": self.pph,
            "pph_ci95": list(self.pph_ci95) if self.pph_ci95 is not None else None,
            "runs": self.n_runs,
            **reference_fields(None if opt is None else opt.reference, self.pph),
            # deprecated aliases of reference_pph and of the kind, upper_bound_pph (the JUnit properties keep them)
            "optimum_pph": opt.pph if opt else None,
            "optimum_proven": opt.proven if opt else None,
            "optimum_upper_bound_pph": opt.upper_bound_pph if opt else None,
            "ratio": self.ratio,
            "min_ratio": self.min_ratio,
            "deadlock_runs": self.deadlock_runs,
            "invalid_actions": self.invalid_actions,
            "trained_steps": self.trained_steps,
            "train_wall_s": round(self.train_wall_s, 3),
            "eval_wall_s": round(self.eval_wall_s, 3),
            "error": self.error,
            "error_source": self.error_source,
        }


@dataclass(frozen=True)
class CheckReport:
    """All scenarios of one ``check``: the table, JSON, JUnit XML and the failure message."""

    agent: str
    min_ratio: float
    budget: int
    seed: int
    results: tuple[ScenarioCheck, ...]
    wall_s: float = 0.0
    learns: bool = False

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.results)

    @property
    def failed(self) -> tuple[ScenarioCheck, ...]:
        return tuple(r for r in self.results if not r.passed)

    @property
    def exit_code(self) -> int:
        return 0 if self.passed else 1

    def __getitem__(self, scenario: str) -> ScenarioCheck:
        for r in self.results:
            if r.scenario == scenario:
                return r
        raise KeyError(scenario)

    # -- text ------------------------------------------------------------------
    def table(self) -> str:
        """The table of the command line: scenario, PPH, 95% CI, optimum, ratio, result, notes."""
        head = ("scenario", "PPH", "95% CI", "optimum", "ratio", "result", "notes")
        rows = []
        for r in self.results:
            ci = f"[{r.pph_ci95[0]:.2f}, {r.pph_ci95[1]:.2f}]" if r.pph_ci95 else "-"
            opt = "-" if r.optimum is None else f"{r.optimum.pph:.2f}" + ("" if r.optimum.proven else "*")
            rows.append(
                (
                    r.scenario,
                    "-" if r.pph is None else f"{r.pph:.2f}",
                    ci,
                    opt,
                    "-" if r.ratio is None else f"{r.ratio:.3f}",
                    r.status.upper(),
                    r.notes,
                )
            )
        widths = [max(len(str(x)) for x in col) for col in zip(head, *rows, strict=True)]
        right = {1, 3, 4}

        def fmt(row: Sequence[str]) -> str:
            cells = [
                f"{c:>{w}}" if i in right else f"{c:<{w}}" for i, (c, w) in enumerate(zip(row, widths, strict=True))
            ]
            return "  ".join(cells).rstrip()

        n_fail = len(self.failed)
        learn = f"; learning agents train {self.budget} steps (seed {self.seed})" if self.learns else ""
        lines = [
            f"mpcbench check: {self.agent} (min ratio {self.min_ratio:g}{learn})",
            fmt(head),
            fmt(["-" * w for w in widths]),
            *(fmt(r) for r in rows),
            "",
            "ratio = mean PPH over the runs / optimum; a scenario passes when ratio >= min ratio, "
            f"less one product in the window ({WINDOW_STEP_PPH:g} PPH).",
        ]
        if any(r.optimum is not None and not r.optimum.proven for r in self.results):
            lines.append("* not proven optimal: the best known value (the solver's upper bound is in the notes).")
        verdict = (
            f"PASSED: all {len(self.results)} scenario(s)"
            if self.passed
            else f"FAILED: {n_fail} of {len(self.results)} scenario(s) below the threshold or in error"
        )
        lines.append(f"{verdict} ({self.wall_s:.1f} s)")
        return "\n".join(lines)

    def failure_message(self) -> str:
        """A multi-line message naming each failing scenario with its PPH, optimum, ratio and threshold."""
        lines = [
            f"mpcbench check: agent {self.agent!r} falls below {self.min_ratio:g} x optimum on "
            f"{len(self.failed)} of {len(self.results)} scenario(s):"
        ]
        lines += [f"  {r.summary()}" for r in self.failed]
        passed = [r for r in self.results if r.passed]
        if passed:
            lines.append("passing:")
            lines += [f"  {r.summary()}" for r in passed]
        for r in self.failed:
            if r.error and r.error_source == "agent":
                lines.append(f"\n{r.scenario}: the agent raised:\n{r.error.rstrip()}")
        return "\n".join(lines)

    # -- machine-readable ------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "agent": self.agent,
            "min_ratio": self.min_ratio,
            "budget": self.budget,
            "seed": self.seed,
            "passed": self.passed,
            "wall_s": round(self.wall_s, 3),
            "scenarios": [r.to_dict() for r in self.results],
        }

    def to_junit(self) -> ET.ElementTree:
        """JUnit XML: one ``<testcase>`` per scenario, ``<failure>`` / ``<error>`` where it does not pass."""
        n_fail = sum(r.status == "fail" for r in self.results)
        n_err = sum(r.status == "error" for r in self.results)
        counts = {"tests": str(len(self.results)), "failures": str(n_fail), "errors": str(n_err), "skipped": "0"}
        root = ET.Element("testsuites", {"name": "mpcbench check", **counts, "time": f"{self.wall_s:.3f}"})
        suite = ET.SubElement(
            root,
            "testsuite",
            {
                "name": f"mpcbench check {self.agent}",
                **counts,
                "time": f"{self.wall_s:.3f}",
                "timestamp": _time.strftime("%Y-%m-%dT%H:%M:%S"),
            },
        )
        props = ET.SubElement(suite, "properties")
        for k, v in (
            ("agent", self.agent),
            ("min_ratio", self.min_ratio),
            ("budget", self.budget),
            ("seed", self.seed),
        ):
            ET.SubElement(props, "property", {"name": k, "value": str(v)})
        classname = "mpcbench.check." + re.sub(r"[^A-Za-z0-9_-]+", "_", self.agent).strip("_")
        for r in self.results:
            case = ET.SubElement(
                suite,
                "testcase",
                {"classname": classname, "name": r.scenario, "time": f"{r.train_wall_s + r.eval_wall_s:.3f}"},
            )
            cprops = ET.SubElement(case, "properties")
            for k, v in r.to_dict().items():
                if k not in ("scenario", "error") and v is not None:
                    ET.SubElement(cprops, "property", {"name": k, "value": v if isinstance(v, str) else json.dumps(v)})
            if r.status == "fail":
                el = ET.SubElement(case, "failure", {"message": r.summary(), "type": "BelowOptimum"})
                el.text = r.summary()
            elif r.status == "error":
                last = (r.error or "").strip().splitlines()[-1:] or ["error"]
                kind = "AgentError" if r.error_source == "agent" else "NoOptimum"
                el = ET.SubElement(case, "error", {"message": last[0], "type": kind})
                el.text = r.error
            ET.SubElement(case, "system-out").text = r.summary()
        ET.indent(root)
        return ET.ElementTree(root)

    def write_junit(self, path: str | Path) -> Path:
        """Write :meth:`to_junit` to ``path`` atomically (parent folders are created)."""
        buf = io.BytesIO()
        self.to_junit().write(buf, encoding="utf-8", xml_declaration=True)
        return write_atomic(path, buf.getvalue())


# -- the optimum ---------------------------------------------------------------------
def solve_optimum(scenario: Scenario) -> OptimumRef:
    """The optimum of :func:`mpcbench.baselines.optimum.solve` (cached there by content hash), read as an
    :class:`~mpcbench.records.OptimumResult` (:func:`optimum_record`) and made an :class:`OptimumRef`
    (:meth:`OptimumRef.from_record`)."""
    rec = optimum_record(scenario)
    assert rec is not None  # solve always returns a row
    return OptimumRef.from_record(rec)


def optimum_record(scenario: Scenario, *, cached_only: bool = False) -> OptimumResult | None:
    """The optimum row of ``scenario`` as the sweep compares with it: :func:`mpcbench.baselines.optimum.solve`'s
    result (``cached_only``: only :func:`~mpcbench.baselines.optimum.cached_optimum`'s, None when there is
    none; a solve uses :func:`~mpcbench.baselines.optimum.default_jobs` processes), and on a stochastic cell its
    deterministic twin's optimum beside the availability bound (:class:`~mpcbench.records.SweepPart`). Its
    :attr:`~mpcbench.records.OptimumResult.reference` is what ``evaluate`` and ``check`` compare with. Raises
    :class:`CheckError` when the solver is not installed."""
    from dataclasses import replace

    try:
        from mpcbench.baselines import optimum as solver
    except ImportError as e:
        raise CheckError(f"the optimum solver (mpcbench.baselines.optimum) cannot be imported: {e}") from None

    def row(sc: Scenario) -> OptimumResult | None:
        return solver.cached_optimum(sc) if cached_only else solver.solve(sc, jobs=solver.default_jobs())

    rec = row(scenario)
    if rec is None or scenario.deterministic:
        return rec
    twin = row(replace(scenario, name=f"{scenario.name} (deterministic)", dynamics=None))
    return rec.with_sweep(SweepPart(deterministic=None if twin is None else DeterministicTwin.of(twin)))


def default_scenarios() -> list[str]:
    """The bundled paper scenarios (``paper-set-1`` ... ``paper-set-5``), else every bundled scenario."""
    names = bundled_names()
    paper = [n for n in names if re.fullmatch(r"paper-set-\d+", n)]
    return paper or names


# -- the check -----------------------------------------------------------------------
def learns(agent: Any) -> bool:
    """Whether the agent has the optional ``learn(make_env, budget, seed)`` of the interface."""
    return callable(getattr(agent, "learn", None))


def train_agent(agent: Any, scenario: Scenario, budget: int, seed: int = 0) -> float | None:
    """Train ``agent`` if it learns: ``agent.learn(make_env, budget, seed)``; the wall seconds it took.

    ``make_env()`` returns a fresh :class:`~mpcbench.env.ModularProductionEnv` of
    ``scenario`` at each call. None when the agent does not learn; ``budget`` 0
    skips the call (a pre-trained agent) and returns 0.0. Any command that scores
    user agents (``check``, ``run``) trains them through this one function.
    """
    from .env import ModularProductionEnv

    if not learns(agent):
        return None
    if budget <= 0:
        return 0.0

    def make_env() -> ModularProductionEnv:
        return ModularProductionEnv(scenario)

    t0 = _time.perf_counter()
    agent.learn(make_env, int(budget), seed)
    return _time.perf_counter() - t0


def _ratio(pph: float, optimum: float) -> float:
    if optimum <= 0:
        return 1.0 if pph >= 0 else 0.0
    return pph / optimum


def passes(pph: float, optimum: float, min_ratio: float) -> bool:
    """``pph / optimum >= min_ratio``, allowing one product in the window (:data:`WINDOW_STEP_PPH`)."""
    return pph + WINDOW_STEP_PPH + _EPS >= min_ratio * optimum


def check(
    agent_spec: str,
    scenarios: Sequence[str | Scenario] | None = None,
    min_ratio: float = DEFAULT_MIN_RATIO,
    seeds: int | None = None,
    budget: int = DEFAULT_BUDGET,
    *,
    seed: int = 0,
    optimum: Callable[[Scenario], OptimumRef] | None = None,
    progress: Callable[[str], None] | None = None,
) -> CheckReport:
    """Train (if it learns), evaluate and compare ``agent_spec`` with the optimum on each scenario.

    ``agent_spec``: a built-in controller name, ``ppo:PATH`` or ``package.module:callable``
    (a factory called with the scenario). ``scenarios``: names, paths or
    :class:`Scenario` objects (default :func:`default_scenarios`). ``seeds``: the
    number of evaluation seeds (None: :func:`mpcbench.bench.evaluate`'s default, one
    run for deterministic agents on deterministic scenarios, else 10).
    ``budget``: environment steps for ``learn(make_env, budget, seed)``; 0 skips
    training (a pre-trained agent). ``optimum``: the reference per scenario
    (default :func:`solve_optimum`). Raises :class:`CheckError` for usage errors;
    an agent that raises while learning or acting gives an ``error`` row instead.
    """
    from .bench import evaluate

    if not 0 < min_ratio <= 1.5:
        raise CheckError(f"min_ratio must be in (0, 1.5], got {min_ratio!r}")
    if seeds is not None and seeds < 1:
        raise CheckError(f"seeds must be >= 1, got {seeds!r}")
    if budget < 0:
        raise CheckError(f"budget must be >= 0, got {budget!r}")
    names = list(scenarios) if scenarios else default_scenarios()
    if not names:
        raise CheckError("no scenarios to check")
    try:
        resolved = [resolve_scenario(s) for s in names]
    except (ScenarioError, FileNotFoundError, KeyError) as e:
        raise CheckError(str(e)) from None
    optimum = optimum or solve_optimum
    say = progress or (lambda _msg: None)

    t_all = _time.perf_counter()
    results: list[ScenarioCheck] = []
    learns_any = False
    for sc in resolved:
        try:
            agent = _make_agent(agent_spec, sc, seed)
        except ImportError as e:
            raise CheckError(f"{agent_spec!r}: {e}") from None
        except (ValueError, FileNotFoundError) as e:
            raise CheckError(str(e)) from None
        except Exception:  # the user's factory raised: the agent's failure, shown with its traceback
            results.append(_error_row(sc.name, min_ratio, traceback.format_exc(), "agent", None))
            continue
        say(f"{sc.name}: solving the optimum")
        try:
            opt = optimum(sc)
        except CheckError:
            raise
        except Exception as e:  # the solver's trouble is the scenario's row, not a crash of the whole check
            results.append(_error_row(sc.name, min_ratio, f"no optimum for {sc.name}: {e}", "optimum", None))
            continue
        trained: int | None = None
        t_train = 0.0
        try:
            if learns(agent):
                learns_any = True
                say(f"{sc.name}: training {agent_spec} for {budget} steps")
                t_train = train_agent(agent, sc, budget, seed) or 0.0
                trained = budget
            say(f"{sc.name}: evaluating {agent_spec}")
            res = evaluate(agent, sc, seeds=seeds, name=agent_spec)
        except Exception:
            results.append(_error_row(sc.name, min_ratio, traceback.format_exc(), "agent", opt, trained, t_train))
            continue
        ratio = _ratio(res.pph, opt.pph)
        ok = passes(res.pph, opt.pph, min_ratio)
        results.append(
            ScenarioCheck(
                scenario=sc.name,
                status="pass" if ok else "fail",
                pph=res.pph,
                pph_ci95=res.pph_ci95,
                n_runs=len(res.runs),
                optimum=opt,
                ratio=ratio,
                min_ratio=min_ratio,
                deadlock_runs=sum(r.deadlock for r in res.runs),
                invalid_actions=sum(r.invalid_actions for r in res.runs),
                trained_steps=trained,
                train_wall_s=t_train,
                eval_wall_s=res.wall_s,
            )
        )
    return CheckReport(
        agent=agent_spec,
        min_ratio=min_ratio,
        budget=budget,
        seed=seed,
        results=tuple(results),
        wall_s=_time.perf_counter() - t_all,
        learns=learns_any,
    )


def _make_agent(agent_spec: str, scenario: Scenario, seed: int = 0) -> Any:
    """``ppo`` / ``ppo-paper``: the suite's agent, trained by the check (its untrained network of ``seed`` with
    budget 0); anything else: :func:`make_controller`."""
    from .adapters.suite import KINDS, SuiteAgent
    from .controllers import BUILTIN, make_controller, unknown_controller

    if agent_spec in KINDS:
        return SuiteAgent(scenario, agent_spec, seed)
    if agent_spec not in BUILTIN and ":" not in agent_spec:
        raise ValueError(unknown_controller(agent_spec, trainable=KINDS))
    return make_controller(agent_spec, scenario)


def _error_row(
    name: str,
    min_ratio: float,
    error: str,
    source: str,
    opt: OptimumRef | None,
    trained: int | None = None,
    t_train: float = 0.0,
) -> ScenarioCheck:
    return ScenarioCheck(
        scenario=name,
        status="error",
        pph=None,
        pph_ci95=None,
        n_runs=0,
        optimum=opt,
        ratio=None,
        min_ratio=min_ratio,
        trained_steps=trained,
        train_wall_s=t_train,
        error=error,
        error_source=source,
    )
