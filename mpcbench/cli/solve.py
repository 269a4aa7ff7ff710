"""``mpcbench solve SCENARIO``: the optimum of a scenario, or its best-known reference
(:func:`mpcbench.baselines.optimum.solve`).

The text output names the reference (:meth:`mpcbench.records.Reference.describe`) and its gap, then what each
stage found (a stage that found nothing says why, never a 0), rounds PPH to two decimals and summarises a long
cycle (its length, period, products and first actions); ``--json`` prints the result
(:meth:`mpcbench.records.OptimumResult.to_dict`: the reference at the top, each stage nested), ``--cycle-out
FILE`` writes the cyclic stage's whole ramp-up and cycle. Every budget is deterministic (no wall-clock limit).
While it solves, the stage it is in is shown on stderr (:class:`mpcbench.progress.Progress`).

Exit status: 0 when a reference was produced; 1 when a certificate fails (the best CP-SAT schedule replays at
another rate than the model's, :attr:`mpcbench.records.ReplayStatus.MISMATCH`) or when no reference at all
could be produced; 2 for bad input.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from ..errors import UserError
from .common import nonnegative_int, output_file, output_folder, positive_float, positive_int, print_json

__all__ = ["register"]

SHOWN_ACTIONS = 12  # actions of a cycle the text output shows; the rest: --json or --cycle-out


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``solve`` subcommand; its handler is :func:`solve_main`."""
    p = subparsers.add_parser(
        "solve",
        help="the optimum (a CP-SAT K-cyclic schedule, replayed and certified) or the best-known reference",
    )
    p.add_argument("scenario", help="a bundled scenario name or a path to a TOML file")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument(
        "--k-max", type=positive_int, default=3, help="largest number of release cycles per period (default 3)"
    )
    p.add_argument(
        "--deterministic-time",
        type=positive_float,
        default=None,
        help="CP-SAT deterministic time per K, its machine-independent work unit, not seconds "
        "(default: the solver's, listed under settings in --json)",
    )
    p.add_argument(
        "--windowed-budget",
        type=nonnegative_int,
        default=None,
        help="windowed search budget in play equivalents (simulated decisions / those of the fifo play; "
        "0: off; default: the solver's, listed under settings in --json)",
    )
    p.add_argument(
        "--heuristic-steps",
        type=nonnegative_int,
        default=None,
        help="several AGVs: simulated decisions of the constructive heuristics (default: the solver's)",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="CP-SAT workers (default 1: reproducible, and best on these small models; more are not reproducible)",
    )
    p.add_argument(
        "--seed",
        type=nonnegative_int,
        default=0,
        help="random seed of CP-SAT, the heuristics and the windowed search (default 0)",
    )
    p.add_argument(
        "--jobs",
        type=positive_int,
        default=None,
        help="processes: 2 runs the windowed search beside the cyclic stage, 1 one after the other; the result "
        "is the same (default: 2 on a machine with two cores or more)",
    )
    p.add_argument(
        "--exact-states", type=nonnegative_int, default=100_000, help="largest state graph for the exact check (0: off)"
    )
    p.add_argument(
        "--cycle-out",
        metavar="FILE",
        default=None,
        help="write the whole ramp-up and cycle (location names, as mpcbench replay takes them) to FILE as JSON",
    )
    p.add_argument(
        "--play-out",
        metavar="FILE",
        default=None,
        help="write a windowed reference's play (its certificate: mpcbench replay SCENARIO --actions FILE) to FILE, "
        "with or without the cache",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="neither read nor write the cache (no windowed play is stored unless --play-out)",
    )
    p.add_argument(
        "--cache-dir",
        default=None,
        help="cache folder to read and write (default: the user cache, MPCBENCH_OPTIMUM_CACHE or ~/.cache/mpcbench/optimum, then the bundled cache)",
    )
    p.set_defaults(func=solve_main)
    return p


def solve_main(args: argparse.Namespace) -> int:
    """Solve, print (text or ``--json``); the exit status of the module docstring."""
    from ..baselines.optimum.background import default_jobs
    from ..baselines.optimum.solve import solve
    from ..progress import Progress
    from ..scenario import resolve_scenario

    sc = resolve_scenario(args.scenario)
    for option, path, check in (("--cycle-out", args.cycle_out, output_file), ("--play-out", args.play_out, output_file),
                                ("--cache-dir", args.cache_dir, output_folder)):  # fmt: skip
        if path is not None:
            check(path, option)  # before any work: nothing is solved or cached for an output that cannot be written
    # stages: the bounds, each K, the replay and the certificate (or the fleet's heuristics), the window bound,
    # the windowed search (its start and the wait for it, when it runs in a second process)
    bar = Progress(args.k_max + 6, f"mpcbench solve {sc.name}", "stages", enabled=not (args.json or args.quiet))
    seen = [0]

    def stage(message: str) -> None:
        bar.stage(message, advance=1 if seen[0] else 0)
        seen[0] += 1

    budgets = {
        name: getattr(args, name)
        for name in ("deterministic_time", "windowed_budget", "heuristic_steps")
        if getattr(args, name) is not None
    }
    with bar:
        res = solve(
            sc,
            k_max=args.k_max,
            workers=args.workers,
            seed=args.seed,
            cache=not args.no_cache,
            cache_dir=args.cache_dir,
            exact_states=args.exact_states,
            progress=stage,
            play_out=args.play_out,
            jobs=default_jobs() if args.jobs is None else args.jobs,
            **budgets,
        )
        bar.finish()
    if args.cycle_out:
        _write_cycle(args.cycle_out, res)
    if args.play_out and (res.play is None or Path(res.play) != Path(args.play_out)):
        kind = "none" if res.kind is None else res.kind.value
        print(
            f"mpcbench solve: nothing written to {args.play_out}: the reference is {kind}, "
            "not a windowed play (--cycle-out writes a certified cycle)",
            file=sys.stderr,
        )
    if args.json:
        print_json(res.to_dict())
    else:
        print(_text(res, args.scenario))
    return 1 if res.cyclic.replay.failed or res.kind is None else 0


def _write_cycle(path: str, res: Any) -> None:
    """The cyclic stage's certified schedule, whole, as JSON (atomically): the ramp-up, the cycle, or a fleet's
    routes; ``UserError`` when it has none."""
    from ..atomic import write_json_atomic

    sched = res.schedule
    if sched is None:
        raise UserError(f"--cycle-out {path}: the cyclic stage certified no schedule ({res.cyclic.message})")
    data = {
        "scenario": res.scenario,
        "content_hash": res.content_hash,
        "pph": sched.pph,
        "period_s": sched.period_s,
        "products_per_cycle": sched.products,
        "ramp_up": list(sched.ramp_up),
        "cycle": list(sched.cycle),
        "routes": None if sched.routes is None else sched.routes.to_dict(),
    }
    try:
        write_json_atomic(path, data)
    except OSError as e:
        raise UserError(f"--cycle-out {path}: cannot write ({e.strerror or e})") from None


def _fmt(v: float | None) -> str:
    """A PPH value, two decimals ("-": none)."""
    return "-" if v is None else f"{v:.2f}"


def actions_text(actions: tuple[str, ...] | list[str], shown: int = SHOWN_ACTIONS) -> str:
    """The first ``shown`` actions, comma-separated, then "..." when there are more."""
    head = ", ".join(actions[:shown])
    return head + (", ..." if len(actions) > shown else "")


def _replay_text(res: Any) -> str:
    """The replay's verdict as the text output words it."""
    from ..records import ReplayStatus

    c = res.cyclic
    if c.replay is ReplayStatus.NOT_RUN:
        return "replay - (no model schedule)"
    words = {
        ReplayStatus.OK: "ok",
        ReplayStatus.MISMATCH: "MISMATCH",
        ReplayStatus.BELOW_MODEL: "below the relaxed model's value",
        ReplayStatus.NOT_CERTIFIED: "not certified: no repeating state within the replay budget",
    }
    return f"replay {_fmt(c.replay_pph)} ({words[c.replay]})"


def _text(res: Any, given: str) -> str:
    """The text output: the reference, then each stage (module docstring)."""
    ref = res.reference
    if ref is None:
        lines = [f"{res.scenario}: no reference ({res.why})"]
    else:
        gap = "" if ref.gap is None or ref.proven else f", gap {100 * ref.gap:.2f}%"
        lines = [f"{res.scenario}: {ref.describe()}{gap}"]
    c = res.cyclic
    value = "nothing certified" if c.pph is None else f"{c.pph:.2f} PPH"
    lines.append(f"  cyclic stage: {value} ({c.status}{', proven' if c.proven else ''})")
    sched = c.schedule
    period = "" if sched is None else f"period {sched.period_s} s, {sched.products} product(s)"
    lines.append(
        f"  CP-SAT {_fmt(c.cpsat_pph)}, {_replay_text(res)}, exact {_fmt(c.exact_pph)}, "
        f"long-run bound {_fmt(res.bounds.long_run)}"
    )
    b = res.bounds
    if b.simple:
        lines.append("  simple bounds: " + ", ".join(f"{k} {v:.2f}" for k, v in b.simple.items()))
    if b.fluid is not None or b.window is not None:
        lines.append(f"  fluid LP bound {_fmt(b.fluid)}, window bound {_fmt(b.window)}")
    w = res.windowed
    if w.pph is None:
        lines.append(f"  windowed search: {w.message}")
    else:
        best = res.rules.best
        rule = f"; best rule {best} {res.rules.pph[best]:.1f}" if best else ""
        lines.append(
            f"  windowed search: {w.pph:.1f} PPH ({w.source}; {w.evaluations} evaluations, {w.decisions} "
            f"decisions{rule})"
        )
    if res.play:
        replay = shlex.join(["mpcbench", "replay", given, "--actions", str(res.play)])
        lines.append(f"  play: {res.play} (`{replay}` re-checks it)")
    for k in c.per_k:
        lines.append(f"  K={k.k}: {k.status}, {_fmt(k.pph)} PPH, bound {_fmt(k.bound_pph)}, {k.solve_s:.2f} s")
    long = False
    if sched is not None and sched.cycle:
        lines.append(f"  cycle: {len(sched.cycle)} actions, {period}: {actions_text(sched.cycle)}")
        lines.append(f"  ramp-up: {len(sched.ramp_up)} actions")
        long = len(sched.cycle) > SHOWN_ACTIONS or len(sched.ramp_up) > 0
    if sched is not None and sched.routes is not None:
        moves = sched.routes.moves
        lines.append(f"  routes ({sched.routes.mode}): {len(moves)} actions, {period}: {actions_text(moves)}")
        long = long or len(moves) > SHOWN_ACTIONS
    if long:
        lines.append("  (every action: --json, or --cycle-out FILE)")
    if c.message:
        lines.append(f"  {c.message}")
    for m in res.messages:
        lines.append(f"  {m}")
    lines.append(f"  {res.solve_s:.2f} s")
    return "\n".join(lines)
