"""``mpcbench run`` and ``mpcbench report``: the whole comparison into a results store, and its report."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from ..errors import ExecutorUnavailable, UserError
from ..executors import EXECUTORS, make_executor
from ..resources import TIERS
from ..scenario import bundled_cells, resolve_scenario
from .common import ListOption, nonnegative_int, output_folder, positive_float, positive_int

__all__ = ["closing_lines", "interrupted_lines", "register"]

# mpcbench.sweep.plan's DEFAULT_OUT and QUICK_OUT (a test keeps them equal): named here so that building the
# parser does not import the sweep (~2 s: the scoring protocol, scipy); the handler imports it
DEFAULT_OUT = Path("results")
QUICK_OUT = DEFAULT_OUT / "quick"

# what the files of a results store hold, in the order the end of a run lists them
STORE_FILES = {
    "report.md": "open this first: Table 4, the per-controller table, the figures, how the run was made",
    "summary.md": "the per-controller table (the README's)",
    "table4.md": "Table 4 of the paper, regenerated (Markdown)",
    "table4.csv": "Table 4 (CSV)",
    "table4.tex": "Table 4 (LaTeX)",
    "table-scale.md": "the scale tier: best-known references, gaps, every controller on the family cells (Markdown)",
    "table-scale.csv": "the scale tier (CSV, one row per cell and controller)",
    "table-scale.tex": "the scale tier (LaTeX)",
    "results.csv": "every (scenario, controller): mean PPH, interval, % of the reference",
}


def _command_line(args: argparse.Namespace) -> str:
    """The ``mpcbench run`` command line that reproduces this sweep (for the report)."""
    parts = ["mpcbench", "run"]
    parts += ["--all"] if args.all else list(args.scenarios)
    if args.tier:
        parts += ["--tier", args.tier]
    for flag in ("quick", "no_curves"):
        if getattr(args, flag):
            parts.append("--" + flag.replace("_", "-"))
    if args.controllers:
        parts += ["--controllers", *args.controllers]
    for flag in ("seeds", "episodes", "learned_on", "time_limit", "budget", "family_policies", "jobs", "out"):
        v = getattr(args, flag)
        if v is not None:
            parts += ["--" + flag.replace("_", "-"), str(v)]
    if args.optimum != "solve":
        parts += ["--optimum", args.optimum]
    if args.executor != "local":
        parts += ["--executor", args.executor]
    if args.address:
        parts += ["--address", args.address]
    return shlex.join(parts)


def closing_lines(out: Path, written: Sequence[Path], stored: int, command: str, figures: bool = True) -> list[str]:
    """The end of a run: every file it wrote, one per line (the figures as their folder), which to open
    first, and the commands that resume the run and redraw the report."""
    tops = {Path(p).name: Path(p) for p in written if Path(p).parent == out}
    figs = [Path(p) for p in written if Path(p).parent != out]
    rows: list[tuple[str, str]] = [(str(tops.pop(n)), what) for n, what in STORE_FILES.items() if n in tops]
    rows += [(str(p), "") for p in tops.values()]
    if figs:
        kinds = ", ".join(sorted({p.suffix.lstrip(".").upper() for p in figs}))
        rows.append((f"{out / 'figures'}/", f"{len(figs)} figures ({kinds})"))
    rows.append((f"{out / 'records'}/", f"the store: {stored} record(s), and {out / 'manifest.json'}"))
    width = max(len(path) for path, _ in rows) + 2
    lines = [f"mpcbench run: wrote into {out}/"]
    lines += [f"  {path:<{width}}{what}".rstrip() for path, what in rows]
    redraw = f"mpcbench report --out {shlex.quote(str(out))}"
    if written and not figures:
        lines.append(f"  (no figures: --no-figures; `{redraw}` draws them)")
    if written:
        lines.append(f"open first: {out / 'report.md'}")
    lines.append(f"resume or extend: {command}  (the same arguments; stored records are kept)")
    lines.append(f"redraw the report: {redraw}")
    return lines


def interrupted_lines(out: Path, stored: int, planned: int, command: str) -> list[str]:
    """What an interrupted run (Ctrl-C) prints: how much is stored, and that re-running resumes."""
    return [
        f"mpcbench run: interrupted; {stored} of {planned} records are stored in {out}/",
        f"mpcbench run: re-running the same command resumes from there: {command}",
    ]


def _cmd_run(args: argparse.Namespace) -> int:
    if args.all and args.scenarios:
        raise UserError("run: give scenario names or --all, not both")
    if args.tier and not args.all:
        raise UserError(
            f"run: --tier {args.tier} picks the bundled cells of --all; give --all, or scenario names alone"
        )
    if not args.all and not args.scenarios:
        raise UserError("run: name at least one scenario, or --all for every bundled one")
    over: dict[str, Any] = {}
    if args.seeds is not None:
        over["seeds"] = over["train_seeds"] = over["curve_seeds"] = args.seeds
    if args.episodes is not None:
        over["episodes"] = args.episodes
        over["episodes_scale"] = 1.0
    if args.learned_on:
        over["learned_on"] = args.learned_on
    if args.no_curves:
        over["curves"] = False
    over["optimum"] = args.optimum
    if args.optimum != "solve":  # an explicit --optimum holds for both tiers
        over["scale_optimum"] = None
    if args.time_limit is not None:
        over["solve_time_limit"] = args.time_limit
    if args.budget is not None:
        over["budget"] = args.budget
    from ..controllers import trained_elsewhere
    from ..shipped_policies import shipped_manifest
    from ..sweep import SweepConfig, available, default_controllers, plan_jobs, run_sweep
    from ..sweep.family_policies import load_family_policies
    from ..sweep.loop import SweepInterrupted
    from ..sweep.plan import sweep_scenarios

    cfg = SweepConfig.quick_config(**over) if args.quick else replace(SweepConfig(), **over)
    out = output_folder(args.out, "--out") if args.out else (QUICK_OUT if args.quick else DEFAULT_OUT)
    scenarios = sweep_scenarios(args.tier, cfg) if args.all else list(args.scenarios)
    if not scenarios:
        raise UserError(f"run: --all{' --tier ' + args.tier if args.tier else ''}: no bundled scenario found")
    for s in scenarios:
        resolve_scenario(s)  # a bad file stops here, with its one-line message
    manifest_path = shipped_manifest() if args.family_policies is None else Path(args.family_policies)
    if args.family_policies not in (None, "none") and not manifest_path.is_file():
        why = "it is a folder" if manifest_path.is_dir() else "it does not exist"
        raise UserError(f"--family-policies {args.family_policies}: expected a manifest file; {why}")
    policies = [] if args.family_policies == "none" else load_family_policies(manifest_path)

    first = resolve_scenario(scenarios[0])
    if args.controllers:
        controllers = list(dict.fromkeys(args.controllers))
        for c in controllers:
            why = available(c, first)
            if why:
                raise UserError(f"--controllers {c}: {why}")
    else:
        controllers = []
        for c in default_controllers():
            why = available(c, first)
            if why:
                print(f"mpcbench run: leaving out {c}: {why}", file=sys.stderr)
            else:
                controllers.append(c)
    for c in controllers:  # a per-cell checkpoint on a cell it was not trained on
        for s in scenarios if c.partition(":")[1] else ():
            line = trained_elsewhere(c, resolve_scenario(s))
            if line:
                print(f"mpcbench run: warning: {line}", file=sys.stderr)
    n_jobs = args.jobs or os.cpu_count() or 1
    try:
        executor = make_executor(args.executor, jobs=n_jobs, address=args.address)
    except ExecutorUnavailable as e:
        raise UserError(str(e)) from None
    family_cell = {c.family: c.name for c in bundled_cells("scale") if c.name in scenarios}
    for pol in policies:  # a policy that does not load stops here, before the sweep
        why = (
            available(pol.controller, resolve_scenario(family_cell[pol.family])) if pol.family in family_cell else None
        )
        if why:
            raise UserError(f"{manifest_path}: {pol.family}.controller: {why}")
    try:
        jobs = plan_jobs(scenarios, controllers, cfg, policies)
    except ValueError as e:
        raise UserError(str(e)) from None
    command = _command_line(args)
    manifest = {
        "command": command,
        "scenarios": scenarios,
        "controllers": controllers,
        "family_policies": [asdict(p) for p in policies],
        "config": asdict(cfg),
        "jobs": n_jobs,
        "executor": args.executor if not args.address else f"{args.executor} at {args.address}",
        "cpus": os.cpu_count(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "plan": [[j.scenario_name, j.label, j.seed, j.kind, j.scenario_hash, j.config_hash] for j in jobs],
    }
    print(
        f"mpcbench run: {len(scenarios)} scenario(s), {len(controllers)} controller(s), {len(jobs)} jobs "
        + (f"on the Ray cluster at {args.address} " if args.address else f"on {n_jobs} worker(s) ")
        + (f"({args.executor}) " if args.executor != "local" else "")
        + f"into {out}/"
        + (" (--quick)" if cfg.quick else ""),
        flush=True,
    )
    try:
        outcome = run_sweep(jobs, out, n_jobs, progress=not args.no_progress, manifest=manifest, executor=executor)
    except RuntimeError as e:  # the store is locked by another run; Ray could not start or join its cluster
        raise UserError(str(e)) from None
    except SweepInterrupted as e:
        sys.stdout.flush()
        for line in interrupted_lines(out, e.stored, len(jobs), command):
            print(line, file=sys.stderr, flush=True)
        return 130
    print(
        f"mpcbench run: {outcome.done} record(s) made, {outcome.skipped} already there, "
        f"{len(outcome.unavailable)} skipped (not installed, or no cached optimum), {len(outcome.failed)} failed, "
        f"{outcome.wall_s:.1f} s",
        flush=True,
    )
    written: list[Path] = []
    if not args.no_report:
        from ..report import write_report

        written = write_report(out, figures=not args.no_figures, jobs=n_jobs)
    for line in closing_lines(out, written, outcome.done + outcome.skipped, command, figures=not args.no_figures):
        print(line)
    _warn_beats(out)
    return 1 if outcome.failed else 0


def _warn_beats(out: Path) -> None:
    """On stderr, a line for every controller of the store above its cell's reference by more than a windowed
    count allows (:func:`mpcbench.report_data.reference_warnings`, the lines of the tables' notes)."""
    from ..report_data import load_store, reference_warnings

    if not (out / "records").is_dir():
        return
    for line in reference_warnings(load_store(out)):
        print(f"mpcbench: {line}", file=sys.stderr, flush=True)


def _store_manifest(out: Path) -> tuple[str, set[Path] | None]:
    """The command that made the store at ``out`` (its manifest's, which redoes its missing and corrupt records),
    and the record files of its plan (None without a manifest)."""
    import json

    from ..store import RecordKey, record_path

    try:
        manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
        command, plan = manifest.get("command"), manifest.get("plan")
    except (OSError, ValueError, AttributeError):
        command, plan = None, None
    if not isinstance(command, str) or not command:
        command = f"mpcbench run SCENARIOS --out {shlex.quote(str(out))}"
    try:
        planned = None if plan is None else {record_path(out, RecordKey(*row[:3])) for row in plan}
    except (TypeError, ValueError):
        planned = None
    return command, planned


def _files(what: str, paths: Sequence[Path]) -> str:
    shown = ", ".join(map(str, paths[:3])) + (f" and {len(paths) - 3} more" if len(paths) > 3 else "")
    return f"{f'a {what} record' if len(paths) == 1 else f'{len(paths)} {what} records'}: {shown}"


def _check_corrupt(out: Path, allow_partial: bool) -> None:
    """Refuse a store whose plan has a corrupt record (truncated, unreadable, failing its checksum), naming the files
    and the command that redoes them; with ``allow_partial`` a warning instead. A corrupt file outside the plan (the
    report would not use it either way) gets a warning that says to delete it."""
    from ..store import corrupt_records

    corrupt = corrupt_records(out)
    if not corrupt:
        return
    command, planned = _store_manifest(out)
    redo = [p for p in corrupt if planned is None or p in planned]
    stray = [p for p in corrupt if p not in redo]
    if stray:
        print(
            f"mpcbench report: warning: {_files('corrupt', stray)}, of no job of the run's plan (so not used); delete "
            f"{'it' if len(stray) == 1 else 'them'}",
            file=sys.stderr,
        )
    if not redo:
        return
    what = f"{_files('corrupt', redo)} (truncated, unreadable or failing its checksum)"
    how = f"re-running `{command}` redoes {'it' if len(redo) == 1 else 'them'} (the stored records are kept)"
    if not allow_partial:
        raise UserError(f"report: {what}; {how}, or pass --allow-partial to report without")
    print(f"mpcbench report: warning: left out {what}; {how}", file=sys.stderr, flush=True)


def _cmd_report(args: argparse.Namespace) -> int:
    from ..report import write_report
    from .progress import StageProgress

    out = Path(args.out)
    if not (out / "records").is_dir():
        raise UserError(f"report: no records under {out}/records (run `mpcbench run` first)")
    _check_corrupt(out, args.allow_partial)
    progress = StageProgress("mpcbench report", "figures", enabled=not args.quiet)
    try:
        written = write_report(
            out,
            figures=not args.no_figures,
            allow_partial=args.allow_partial,
            jobs=args.jobs or os.cpu_count() or 1,
            progress=progress,
        )
    finally:
        progress.close()
    for p in written:
        print(p)
    _warn_beats(out)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="the whole comparison: optimum, classical controllers, learned agents; then the report",
        description="Run every controller on every scenario over N seeds (resumable), then write the report.",
    )
    p.add_argument(
        "scenarios", nargs="*", action=ListOption, help="bundled names or .toml paths (spaces or commas between)"
    )
    p.add_argument("--all", action="store_true", help="every bundled scenario, both tiers (or --tier)")
    p.add_argument(
        "--tier",
        choices=tuple(TIERS),
        default=None,
        help="with --all: only the small cells (the paper's sets and small cells: Table 4) or only the scale cells "
        "(the family cells: table-scale); default both",
    )
    p.add_argument(
        "--controllers",
        nargs="+",
        action=ListOption,
        metavar="C",
        help="controllers and agents, separated by spaces or commas (default: every classical rule, ppo-paper and "
        "ppo); e.g. fifo random ppo-paper ppo:PATH pkg.mod:callable or an external agent kind",
    )
    p.add_argument(
        "--seeds",
        type=positive_int,
        default=None,
        help="seeds per controller and learned agent (default 10; --quick 3, learned agents 2)",
    )
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=None,
        help="training episodes of every learned agent (default: each agent's own)",
    )
    p.add_argument(
        "--learned-on",
        choices=("paper", "all"),
        default=None,
        help="train the learned agents on every scenario (default) or on the paper's sets only (--quick's default)",
    )
    p.add_argument(
        "--jobs",
        "-j",
        type=positive_int,
        default=None,
        help="worker processes, or a local Ray instance's CPUs; as many processes draw the figures (default: all cores)",
    )
    p.add_argument(
        "--executor",
        choices=EXECUTORS,
        default="local",
        help="where the jobs run: a local process pool (default) or Ray tasks (needs mpcbench[ray])",
    )
    p.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="--executor ray: the cluster to join (auto, HOST:PORT, ray://HOST:PORT; default: a new local instance)",
    )
    p.add_argument("--out", default=None, help=f"results store (default {DEFAULT_OUT}/, --quick {QUICK_OUT}/)")
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"3 seeds (learned agents 2), a tenth of the training episodes, learned agents on the paper sets only, "
        f"of the scale tier only the 6-station cells (optimum from the cache), into {QUICK_OUT}/ (about 3 minutes)",
    )
    p.add_argument(
        "--optimum",
        choices=("solve", "cache", "none"),
        default="solve",
        help="solve the optimum (cached by content hash; default), use only a cached one, or none",
    )
    p.add_argument(
        "--time-limit",
        type=positive_float,
        default=None,
        help="CP-SAT deterministic time per K, not seconds (default: the solver's, which the committed cache is keyed on)",
    )
    p.add_argument(
        "--family-policies",
        default=None,
        metavar="FILE",
        help="a manifest of family policies to evaluate zero-shot on the scale cells of their family (default: the "
        "shipped ones, `mpcbench policies`; none: no such runs)",
    )
    p.add_argument("--no-curves", action="store_true", help="leave out the Fig. 5 runs with 2 and 6 environments")
    p.add_argument(
        "--budget",
        type=nonnegative_int,
        default=None,
        help="environment steps for a user agent that learns (default 50000)",
    )
    p.add_argument("--no-report", action="store_true", help="do not write the report at the end")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress display on stderr (a bar on a terminal, else a line every 10 s); the per-cell lines stay",
    )
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser(
        "report",
        help="Table 4 and the figures from a results store",
        description="Write the tables, figures and report.md of a results store. A store with a corrupt record is "
        "refused (exit 2, naming the file and the command that redoes it) unless --allow-partial. An existing "
        "report.md is never rewritten poorer: when it shows a figure the store cannot make now (learning curves whose runs/ folder "
        "is missing), nothing is written and the exit status is 2, unless --allow-partial (docs/sweep.md).",
    )
    p.add_argument("--out", default=str(DEFAULT_OUT), help=f"results store (default {DEFAULT_OUT}/)")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.add_argument(
        "--jobs", "-j", type=positive_int, default=None, help="processes drawing the figures (default: one per CPU)"
    )
    p.add_argument(
        "--allow-partial",
        action="store_true",
        help="report without the corrupt records of the store (a warning names them), and rewrite report.md even "
        "when it loses figures the store cannot make now (e.g. no runs/ curves)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_cmd_report)
