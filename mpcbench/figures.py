"""The report's figures, in the style of the paper, drawn from a results store (matplotlib, Agg).

* ``learning-curves``: paper Fig. 5, the reward per episode of the paper's PPO on paper-set-1 for 2, 4 and 6
  parallel environments: every training seed's curve, the mean of all seeds with a stopped seed carried at its
  final level, the stop points, and the seeds still training at every episode (:mod:`mpcbench.figure_curves`);
  read from the curves the store keeps beside its records (``curves/``, :func:`kept_curves`), so a clone of
  the results redraws it;
* ``strategy-<scenario>``: paper Figs. 6 and 7: the repeating cycle of the learned policy (the best training
  seed; its title names it and how many seeds play the same cycle) and of the reference, each in the view
  that reads at its size (the paper's numbered arrows on a small cell, a flow matrix in route order on a long
  cell or cycle), and under them every seed's learned cycle (:mod:`mpcbench.figure_strategy`);
* ``throughput``: one panel per scenario (three across), one horizontal bar per controller: its PPH as % of
  the scenario's reference (the table's: the optimum, the best known value, or the availability bound of a
  stochastic scenario), with its 95% interval; PPH where there is no reference;
* ``gantt-<scenario>``: one period of the reference's cycle: AGV moves and waits, machine processing and
  blocking, buffer levels (:mod:`mpcbench.figure_gantt`).

Every figure is saved by :func:`mpcbench.figure_style.save` (PNG and PDF, at most ``MAX_WIDTH_IN`` wide, its
titles in the PNG for the report). A figure that cannot be drawn (no data, no curves) is left out with a
reason; it never stops the report. The data come from :mod:`mpcbench.report_data`; :mod:`mpcbench.report`
calls :func:`draw_all`, never the other way round.
"""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import pandas as pd

from .figure_curves import draw_learning_curves
from .figure_gantt import GANTT_MAX_MOVES, draw_gantt
from .figure_strategy import SpreadRow, StrategyPanel, draw_strategy, strategy_spread
from .figure_style import DPI, MAX_WIDTH_IN, figure_titles, read_titles, save, width_limit
from .processes import sigint_ignored_by_children
from .records import OptimumResult, Reference, reference_text
from .report_data import (
    StoreData,
    StoredRun,
    cell_stats,
    primary_learned,
    read_curves,
    reference_pph,
)
from .store import RecordKey, curve_files

__all__ = [
    "DPI",
    "GANTT_MAX_MOVES",
    "MAX_WIDTH_IN",
    "SpreadRow",
    "StrategyPanel",
    "draw_all",
    "draw_gantt",
    "draw_learning_curves",
    "draw_strategy",
    "draw_throughput",
    "fig5_reached",
    "figure_tasks",
    "figure_titles",
    "kept_curves",
    "read_titles",
    "reference_panel",
    "strategy_spread",
]

THROUGHPUT_COLUMNS = 3  # panels across in the throughput figure


# ----------------------------------------------------------------------------------
# Throughput as % of the reference
# ----------------------------------------------------------------------------------


def reference_label(ref: Reference) -> str:
    """How a figure names a cell's reference, with the tables' number: ``optimum 72.00``, ``best known 73.30
    (windowed)``, ``availability bound 67.50``."""
    kind = f" ({ref.kind.value})" if ref.best_known else ""
    return f"{ref.name} {reference_text(ref.pph)}{kind}"


def _reference_name(o: OptimumResult | None) -> str:
    """How a panel names what its % is of: the availability bound, the optimum, or the best known value and
    its kind."""
    ref = None if o is None else o.reference
    if ref is None:
        return "reference"
    return ref.name + (f" ({ref.kind.value})" if ref.best_known else "")


def draw_throughput(data: StoreData, stem: Path) -> list[Path]:
    """One panel per scenario (``THROUGHPUT_COLUMNS`` across), one horizontal bar per controller: its mean
    PPH over seeds as % of the scenario's reference (the optimum, or on a stochastic scenario the
    availability bound: the table's % column), with its 95% interval; plain PPH where there is no
    reference. Every scenario of the store that has a run gets a panel, the scale cells included."""
    cols = data.columns
    scen = [s for s in data.scenarios if any(data.runs.get((s, c)) for c in cols)]
    if not scen or not cols:
        raise ValueError("no controller runs to draw")
    ncol = min(THROUGHPUT_COLUMNS, len(scen))
    nrow = math.ceil(len(scen) / ncol)
    panel_h = 0.75 + 0.24 * len(cols)
    fig, axes = plt.subplots(
        nrow, ncol, figsize=(width_limit(), panel_h * nrow + 0.4), squeeze=False, sharey=True, layout="constrained"
    )
    colours = plt.get_cmap("tab10")
    ys = list(range(len(cols)))
    for k, s in enumerate(scen):
        ax = axes[k // ncol][k % ncol]
        o = data.optimum.get(s)
        ref = reference_pph(o)
        stats = {c: cell_stats(data.runs[(s, c)], ref) for c in cols if data.runs.get((s, c))}
        bars = {c: (st.pct, st.pct_lo, st.pct_hi) if ref else (st.pph, st.ci_lo, st.ci_hi) for c, st in stats.items()}
        xmax = 135.0 if ref else 1.3 * max([1.0] + [max(v, hi) for v, _, hi in bars.values()])
        for j, c in enumerate(cols):
            if c not in stats:
                ax.text(0.01 * xmax, j, "no run", va="center", ha="left", fontsize=7, color="#777")
                continue
            v, lo, hi = bars[c]
            err = [[max(0.0, v - lo)], [max(0.0, hi - v)]]
            ax.barh(j, v, 0.7, color=colours(j % 10), xerr=err, capsize=2, error_kw={"lw": 0.8})
            label = f"{v:.1f}%" if ref else f"{v:.1f}"
            dls = stats[c].deadlocks
            if dls:
                label += f"  {dls} DL"
            colour = "#a00" if dls else "#222"
            ax.text(
                max(hi, v) + 0.012 * xmax,
                j,
                label,
                va="center",
                ha="left",
                fontsize=7,
                color=colour,
                bbox={"fc": "white", "ec": "none", "pad": 0.6, "alpha": 0.85},
            )
        ax.set_xlim(0, xmax)
        if ref:
            ax.axvline(100, color="black", lw=0.8, ls="--")
            ax.set_xlabel(f"% of {_reference_name(o)} ({reference_text(ref)} PPH)", fontsize=8)
        else:
            ax.set_xlabel("PPH (no reference)", fontsize=8)
        ax.set_title(s, fontsize=9, weight="bold")
        ax.grid(axis="x", alpha=0.3)
        ax.tick_params(labelsize=8)
    for k in range(len(scen), nrow * ncol):
        axes[k // ncol][k % ncol].set_visible(False)
    axes[0][0].set_yticks(ys)
    axes[0][0].set_yticklabels(cols)
    axes[0][0].invert_yaxis()
    fig.suptitle("Every controller's throughput (mean over seeds, 95% interval; DL: runs that deadlocked)")
    return save(fig, stem)


# ----------------------------------------------------------------------------------
# Gantt chart of one optimal cycle


# ----------------------------------------------------------------------------------
# All of them
# ----------------------------------------------------------------------------------


def fig5_reached(data: StoreData, scen: str, agent: str) -> dict[int, str]:
    """Per number of environments of the Fig. 5 runs: how many training seeds' greedy policies came within 1%
    of the optimum from the empty cell (:func:`mpcbench.report_data.cell_stats`), as a panel's note."""
    o = data.optimum.get(scen)
    reference = None if o is None else o.reference
    notes: dict[int, str] = {}
    if reference is None or not reference.pph:
        return notes
    for (s, label), recs in data.runs.items():
        if s == scen and (label == agent or label.startswith(agent + "-envs")) and recs:
            st = cell_stats(recs, reference.pph)
            notes[int(recs[0].config.get("envs", 0))] = (
                f"greedy at the {reference.name}: {st.within_1pct}/{st.seeds} seeds"
            )
    return notes


def _curve_groups(data: StoreData, out: Path) -> tuple[dict[int, list[list[pd.DataFrame]]], str, str]:
    cfg = (data.manifest or {}).get("config") or {}
    scen, agent = cfg.get("curve_scenario", "paper-set-1"), cfg.get("curve_agent", "ppo-paper")
    groups: dict[int, list[list[pd.DataFrame]]] = {}
    for (s, label), recs in data.runs.items():
        if s != scen or not (label == agent or label.startswith(agent + "-envs")):
            continue
        for r in recs:
            n = int(r.config.get("envs", 0))
            frames = kept_curves(out, r) or read_curves(out, r)
            if frames:
                groups.setdefault(n, []).append(frames)
    return groups, scen, agent


def kept_curves(out: Path, run: StoredRun) -> list[pd.DataFrame]:
    """The learning curves of a training run as the store keeps them (``OUT/curves/...``, gzipped CSV,
    :func:`mpcbench.store.curve_files`), one frame per environment in env order; empty when none are kept
    (an older store: :func:`mpcbench.report_data.read_curves` then reads the training run's folder)."""
    frames = []
    for i, path in enumerate(curve_files(out, RecordKey(run.scenario, run.controller, run.seed))):
        df = pd.read_csv(path)
        if "env" not in df.columns:
            df["env"] = i
        frames.append(df)
    return frames


def _best_strategy(runs: list[StoredRun]) -> dict[str, Any] | None:
    """The action cycle of the best-scoring seed whose policy repeats one (its seed added), if any; with
    how many of the seeds play the same cycle from the same steady state (``same_cycle``) and out of how
    many (``of_seeds``)."""
    found = [r for r in runs if (r.result.strategy or {}).get("found")]
    if not found:
        return None
    best = max(found, key=lambda r: (float(r.result.pph), -int(r.seed)))
    st = dict(best.result.strategy or {})
    st["seed"] = best.seed
    st["same_cycle"] = next(len(row.seeds) for row in strategy_spread(runs) if best.seed in row.seeds)
    st["of_seeds"] = len(runs)
    return st


FigureTask = tuple[str, Callable[..., list[Path]], tuple[Any, ...]]  # (name, draw function, its arguments)


def figure_tasks(data: StoreData, figdir: Path, out: Path) -> tuple[list[FigureTask], list[str]]:
    """Every figure the store has data for, as a task to draw (name, function, arguments; each draws one
    figure into ``figdir`` and returns its files), and the reasons for those left out."""
    tasks: list[FigureTask] = []
    errors: list[str] = []
    groups, cscen, cagent = _curve_groups(data, out)
    if groups:
        title = f"Learning curves of {cagent} on {cscen} (Fig. 5)"
        reached = fig5_reached(data, cscen, cagent)
        tasks.append(("learning-curves", draw_learning_curves, (groups, figdir / "learning-curves", title, reached)))
    else:
        errors.append("learning-curves: no training run with curves in the store")
    if data.controllers:
        tasks.append(("throughput", draw_throughput, (data, figdir / "throughput")))
    agent = primary_learned(data)
    for s in data.scenarios:
        info = data.info.get(s, {})
        if "locations" not in info:
            continue
        panels: list[StrategyPanel] = []
        spread = None
        if agent and data.runs.get((s, agent)):
            panel = learned_panel(agent, data.runs[(s, agent)])
            if panel is not None:
                panels.append(panel)
                spread = (agent, strategy_spread(data.runs[(s, agent)]))
        o = data.optimum.get(s)
        ref = None if o is None else o.reference
        if o is not None and ref is not None and not ref.is_bound:
            panel, trace = reference_panel(o, ref)
            panels.append(panel)
            if trace:
                tag = reference_label(ref)
                tasks.append((f"gantt-{s}", draw_gantt, (trace, figdir / f"gantt-{s}", f"{s}: {tag}, its cycle")))
        if panels:
            args = (info, panels, figdir / f"strategy-{s}", f"{s}: the repeating cycle", spread)
            tasks.append((f"strategy-{s}", draw_strategy, args))
    return tasks, errors


def learned_panel(agent: str, runs: list[StoredRun]) -> StrategyPanel | None:
    """The strategy figure's panel of a learned agent: the cycle of its best-scoring seed whose policy repeats
    one, titled with the seed and how many seeds play the same cycle; None when no seed's policy repeats one."""
    st = _best_strategy(runs)
    if st is None:
        return None
    title = (
        f"learned ({agent}, seed {st['seed']}, the best of {st['of_seeds']} seeds;\n"
        f"{st['same_cycle']} of {st['of_seeds']} seeds: this cycle, period and products in the cell)"
    )
    return StrategyPanel(title, tuple(st.get("cycle") or ()), st.get("state"), st.get("pph"))


def reference_panel(o: OptimumResult, ref: Reference) -> tuple[StrategyPanel, dict[str, Any] | None]:
    """The strategy figure's panel of a cell's reference and the trace of its cycle (None without one): the
    certified cycle (proven or cyclic), the cycle a windowed reference's play repeats, a fleet schedule's
    routes (one per AGV), or, where there is no cycle to draw, a panel that says so."""
    part = o.sweep
    label = reference_label(ref)
    if part is not None and part.display_cycle:
        what = "its certified cycle" if part.cycle_source == "schedule" else "the cycle its play repeats"
        trace = part.trace
        state = None if trace is None else trace.get("state")
        return StrategyPanel(f"{label}: {what}", tuple(part.display_cycle), state, part.cycle_pph, trace=trace), trace
    sched = o.schedule
    if o.certificate == "cycle" and sched is not None and sched.routes is not None:
        n = len({m.split(":", 1)[0] for m in sched.routes.moves})
        title = f"{label}: its certified fleet schedule, {n} AGVs following their routes"
        return StrategyPanel(title, tuple(sched.routes.moves), None, sched.pph), None
    if o.certificate == "play":
        note = "the reference is a stored play from the empty cell without a repeating cycle: no cycle to draw"
    else:
        note = "no cycle of the reference to draw"
    return StrategyPanel(label, note=note), None


def _attempt(task: FigureTask) -> tuple[list[Path], str | None]:
    """Draws one task's figure: (its files, None), or ([], the reason) when it fails: a figure never stops
    the report."""
    name, fn, args = task
    try:
        return fn(*args), None
    except Exception as e:
        plt.close("all")
        return [], f"{name}: {type(e).__name__}: {e}"


def draw_all(
    data: StoreData, figdir: Path, out: Path, jobs: int = 1, progress: Callable[[int, int], None] | None = None
) -> tuple[list[Path], list[str]]:
    """Every figure the store has data for; returns (files written, reasons for those left out). With
    ``jobs`` > 1 the figures are drawn in that many processes (each figure is independent of the others;
    the files and their order are the same). ``progress(done, total)`` is called before the first figure and
    after each one."""
    tasks, errors = figure_tasks(data, figdir, out)
    results: list[tuple[list[Path], str | None]] = []
    if progress is not None:
        progress(0, len(tasks))
    if jobs > 1 and len(tasks) > 1:
        # spawn, not fork: the parent may hold threads (a sweep's pool, torch's) that a forked child inherits
        ctx = multiprocessing.get_context("spawn")
        # the workers ignore Ctrl-C (from their start: the pool starts them all at once); this process stops them
        with sigint_ignored_by_children():
            pool = ctx.Pool(min(jobs, len(tasks)))
        try:
            for r in pool.imap(_attempt, tasks):
                results.append(r)
                if progress is not None:
                    progress(len(results), len(tasks))
            pool.close()
        except BaseException:
            pool.terminate()  # the figures not drawn yet are dropped
            raise
        finally:
            pool.join()
    else:
        for t in tasks:
            results.append(_attempt(t))
            if progress is not None:
                progress(len(results), len(tasks))
    written = [f for files, _ in results for f in files]
    errors += [e for _, e in results if e]
    return written, errors
