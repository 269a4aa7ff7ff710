"""The report's figures, in the style of the paper, drawn from a results store (matplotlib, Agg).

* ``learning-curves``: paper Fig. 5: reward per episode of the paper's PPO on
  paper-set-1 for 2, 4 and 6 parallel environments; one colour per environment
  (the mean over training seeds), the black curve the mean over environments;
  read from the curves the store keeps beside its records (``curves/``,
  :func:`kept_curves`), so a clone of the results redraws it;
* ``strategy-<scenario>``: paper Figs. 6 and 7: the cell with its locations, the
  state at the start of the repeating cycle, and the cycle as numbered arrows,
  for the learned policy (the best training seed; its title names it and how
  many seeds play the same cycle) and for the optimum, and under them a table of
  every seed's learned cycle and products in the cell (:func:`strategy_spread`);
* ``throughput``: one panel per scenario (three across), one horizontal bar per
  controller: its PPH as % of the scenario's reference (the table's: the
  optimum, or the availability bound of a stochastic scenario), with its 95%
  interval; PPH where there is no optimum (cells outside the model's scope);
* ``gantt-<scenario>``: one period of the reference's cycle: AGV moves and waits,
  machine processing and blocking, buffer levels (a period of more than
  :data:`GANTT_MAX_MOVES` moves from its start to that many moves).

Each figure is written as PNG and PDF, at most :data:`MAX_WIDTH_IN` wide, so a
PNG reads on a 1600 px screen: wide content grows downwards (panels in rows, a
long cell's strategy panels one under the other). A figure that cannot be
drawn (no data, no curves) is left out with a reason; it never stops the
report. The data come from :mod:`mpcbench.report_data`; :mod:`mpcbench.report`
calls :func:`draw_all`, never the other way round.
"""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from .processes import sigint_ignored_by_children  # noqa: E402
from .records import OptimumResult, Reference, reference_text  # noqa: E402
from .report_data import (  # noqa: E402
    StoreData,
    StoredRun,
    cell_stats,
    primary_learned,
    read_curves,
    reference_pph,
)
from .store import RecordKey, curve_files  # noqa: E402

__all__ = [
    "SpreadRow",
    "draw_all",
    "figure_tasks",
    "draw_gantt",
    "draw_learning_curves",
    "draw_strategy",
    "draw_throughput",
    "fig5_reached",
    "kept_curves",
    "strategy_spread",
]

plt.rcParams.update({"font.size": 9, "axes.titlesize": 10, "figure.dpi": 100, "svg.hashsalt": "mpcbench"})
_PDF_META = {"CreationDate": None, "Producer": None}
DPI = 150  # of the PNGs
MAX_WIDTH_IN = 10.4  # every figure at most this wide: 1560 px at DPI, readable on a 1600 px screen
THROUGHPUT_COLUMNS = 3  # panels across in the throughput figure


def _fit_width(fig: Any) -> Any:
    """Shrink ``fig`` until its tight bounding box (labels and legends outside the axes included) is at most
    ``MAX_WIDTH_IN`` wide: every saved figure stays within the width a 1600 px screen shows at ``DPI``.
    Returns that box with the saving pad around it, in inches, for both formats' ``bbox_inches``: each save
    then draws once, instead of once more to find the box. A layout engine's placement is kept from then on
    (the engine is set to none), so neither save lays the figure out again."""
    limit = _width_limit()
    for _ in range(4):
        fig.draw_without_rendering()  # lets a layout engine place everything at the current size
        box = fig.get_tightbbox(fig.canvas.get_renderer())
        if box.width <= limit:
            break
        w, h = fig.get_size_inches()
        fig.set_size_inches(w - (box.width - limit) - 0.02, h)
    if fig.get_layout_engine() is not None:
        fig.set_layout_engine("none")
    return box.padded(float(plt.rcParams["savefig.pad_inches"]))


def _width_limit() -> float:
    """The widest tight box a figure may have, in inches: ``MAX_WIDTH_IN`` less the saving pad on both sides (a
    figure made this wide with a layout engine fits at its first draw)."""
    return MAX_WIDTH_IN - 2 * float(plt.rcParams["savefig.pad_inches"])


def figure_titles(fig: Any) -> list[str]:
    """Every title the figure shows: its suptitle, then each panel's title (one line each, in panel order)."""
    out = []
    sup = getattr(fig, "_suptitle", None)
    if sup is not None and sup.get_text():
        out.append(sup.get_text())
    for ax in fig.axes:
        for loc in ("center", "left", "right"):
            t = ax.get_title(loc=loc)
            if t:
                out.append(t)
    return [" ".join(t.split()) for t in out]


TITLES_KEY = "Description"  # the PNG text chunk that holds the figure's titles (read back by read_titles)


def read_titles(png: Path) -> list[str]:
    """The titles a PNG of this module shows (:func:`figure_titles`, kept in its metadata): what the report
    records of each figure."""
    from PIL import Image

    with Image.open(png) as im:
        text = im.text.get(TITLES_KEY, "")  # type: ignore[attr-defined]
    return [t for t in text.split("\n") if t]


def _save(fig: Any, stem: Path) -> list[Path]:
    stem.parent.mkdir(parents=True, exist_ok=True)
    box = _fit_width(fig)
    png, pdf = stem.with_suffix(".png"), stem.with_suffix(".pdf")
    titles = "\n".join(figure_titles(fig))
    fig.savefig(png, dpi=DPI, bbox_inches=box, metadata={"Software": None, TITLES_KEY: titles})
    fig.savefig(pdf, bbox_inches=box, metadata=_PDF_META)
    plt.close(fig)
    return [png, pdf]


# ----------------------------------------------------------------------------------
# Fig. 5: learning curves
# ----------------------------------------------------------------------------------


def draw_learning_curves(
    groups: dict[int, list[list[pd.DataFrame]]], stem: Path, title: str, reached: dict[int, str] | None = None
) -> list[Path]:
    """``groups``: number of environments -> per training seed the curve frames (episode, env, reward);
    ``reached``: per number of environments a note for its panel's title (how many of its seeds' greedy
    policies reach the optimum from the empty cell)."""
    keys = sorted(groups)
    fig, axes = plt.subplots(
        1,
        len(keys),
        figsize=(min(MAX_WIDTH_IN, 3.3 * len(keys)), 3.0),
        sharey=True,
        squeeze=False,
        layout="constrained",  # within the figure's width: a tight bounding box then adds nothing
    )
    colours = plt.get_cmap("tab10")
    for ax, n, tag in zip(axes[0], keys, "abcdefgh", strict=False):
        runs = groups[n]
        frames = []
        for seed, run in enumerate(runs):
            for f in run:
                g = f[["episode", "env", "reward"]].copy()
                g["seed"] = seed
                frames.append(g)
        if not frames:
            continue
        df = pd.concat(frames, ignore_index=True)
        per_env = df.groupby(["env", "episode"])["reward"].mean()
        for e in sorted(df["env"].unique()):
            s = per_env.loc[e]
            ax.plot(s.index, s.values, lw=0.7, alpha=0.75, color=colours(int(e) % 10), label=f"env {int(e) + 1}")
        mean = df.groupby("episode")["reward"].mean()
        ax.plot(mean.index, mean.values, color="black", lw=1.6, label="mean")
        note = (reached or {}).get(n)
        ax.set_title(f"({tag}) $n_{{env}} = {n}$, {len(runs)} seed(s)" + (f"\n{note}" if note else ""), fontsize=9)
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("reward per episode")
    axes[0][-1].legend(fontsize=7, loc="lower right", ncol=2)
    fig.suptitle(title)
    return _save(fig, stem)


# ----------------------------------------------------------------------------------
# Figs. 6 and 7: the cell and the repeating cycle
# ----------------------------------------------------------------------------------


def _layout(locations: list[str]) -> dict[str, tuple[float, float]]:
    machines = [loc[:-3] for loc in locations if loc.endswith(".IB")]
    pos: dict[str, tuple[float, float]] = {}
    width = 2.6 * max(1, len(machines))
    pos["source"] = (0.0, 0.0)
    pos["sink"] = (width + 0.6, 0.0)
    for k, m in enumerate(machines):
        x = 1.9 + 2.6 * k
        pos[f"{m}.IB"] = (x - 0.55, 1.6)
        pos[f"{m}.OB"] = (x + 0.55, 1.6)
    return pos


def _draw_cell(ax: Any, info: dict[str, Any], state: dict[str, Any] | None) -> dict[str, tuple[float, float]]:
    from matplotlib.patches import FancyBboxPatch, Rectangle

    locs = info["locations"]
    pos = _layout(locs)
    machines = [loc[:-3] for loc in locs if loc.endswith(".IB")]
    for k, m in enumerate(machines):
        x = 1.9 + 2.6 * k
        ax.add_patch(FancyBboxPatch((x - 1.05, 1.15), 2.1, 0.9, boxstyle="round,pad=0.03", fc="#eef2f7", ec="#556"))
        ax.text(x, 2.18, m, ha="center", va="bottom", fontsize=9, weight="bold")
        ax.add_patch(Rectangle((x - 0.17, 1.43), 0.34, 0.34, fc="white", ec="#556"))
        if state is not None and k < len(state["machines"]):
            ib, p, ob = state["machines"][k]
            if p:
                ax.plot([x], [1.6], "o", color="#c33", ms=7)
            for side, cnt in (("IB", ib), ("OB", ob)):
                cx, cy = pos[f"{m}.{side}"]
                for i in range(cnt):
                    ax.plot([cx - 0.18 + 0.12 * (i % 4)], [cy - 0.28 - 0.11 * (i // 4)], "s", color="#c33", ms=4)
    for name, (x, y) in pos.items():
        is_end = name in ("source", "sink")
        ax.add_patch(
            FancyBboxPatch(
                (x - 0.28, y - 0.16),
                0.56,
                0.32,
                boxstyle="round,pad=0.02",
                fc="#d9e7d4" if is_end else "white",
                ec="#333",
                zorder=3,
            )
        )
        ax.text(x, y, name.split(".")[-1] if not is_end else name, ha="center", va="center", fontsize=7.5, zorder=4)
    if state is not None:
        ax.text(pos["source"][0], -0.35, f"ss = {state['ss']}", ha="center", va="top", fontsize=7.5)
        for a, agv in enumerate(state.get("agvs", [])):
            loc = agv["location"]
            if loc in pos:
                x, y = pos[loc]
                ax.plot([x + 0.33], [y + 0.2 + 0.12 * a], marker="^", color="#15a", ms=8, zorder=5)
    return pos


def draw_strategy(
    info: dict[str, Any],
    panels: list[tuple[str, dict[str, Any]]],
    stem: Path,
    title: str,
    spread: tuple[str, list[SpreadRow]] | None = None,
) -> list[Path]:
    """``panels``: (title, {"cycle": [location names], "state": cell state at the cycle start}) per panel;
    ``spread``: (agent, :func:`strategy_spread` rows), drawn as a table under the panels."""
    n_machines = sum(loc.endswith(".IB") for loc in info["locations"])
    extra = 0.0 if spread is None else 0.55 + 0.22 * len(spread[1])
    if n_machines >= 4:  # a long cell: one full-width panel under the other
        height = MAX_WIDTH_IN * 3.35 / (2.6 * n_machines + 1.8) + 1.0
        rows, cols, size = len(panels), 1, (MAX_WIDTH_IN, height * len(panels))
    else:
        rows, cols, size = 1, len(panels), (min(MAX_WIDTH_IN, 5.2 * len(panels)), 3.2)
    fig = plt.figure(figsize=(size[0], size[1] + extra))
    grid = fig.add_gridspec(
        rows + (spread is not None), cols, height_ratios=[size[1] / rows] * rows + ([extra] if spread else [])
    )
    axes = np.array([[fig.add_subplot(grid[i, j]) for j in range(cols)] for i in range(rows)])
    if spread is not None:
        _spread_table(fig.add_subplot(grid[rows, :]), spread[1], spread[0])
    for ax, (ptitle, strat) in zip(axes.flat, panels, strict=True):
        pos = _draw_cell(ax, info, strat.get("state"))
        cycle = [c for c in strat.get("cycle") or [] if c in pos]
        n_draw = min(len(cycle), 24)
        prev = cycle[-1] if cycle else None
        for i, loc in enumerate(cycle[:n_draw]):
            (x1, y1), (x2, y2) = pos[prev], pos[loc]
            rad = 0.25 if i % 2 == 0 else -0.25
            if (x1, y1) != (x2, y2):
                ax.annotate(
                    "",
                    xy=(x2, y2),
                    xytext=(x1, y1),
                    arrowprops={
                        "arrowstyle": "-|>",
                        "color": "#c22",
                        "lw": 1.3,
                        "shrinkA": 11,
                        "shrinkB": 11,
                        "connectionstyle": f"arc3,rad={rad}",
                    },
                    zorder=2,
                )
                mx, my = (x1 + x2) / 2 + 0.5 * rad * (y2 - y1), (y1 + y2) / 2 - 0.5 * rad * (x2 - x1)
            else:
                mx, my = x1, y1 + 0.45
            ax.text(
                mx,
                my,
                str(i + 1),
                ha="center",
                va="center",
                fontsize=7,
                color="white",
                zorder=6,
                bbox={"boxstyle": "circle,pad=0.18", "fc": "#c22", "ec": "none"},
            )
            prev = loc
        if strat.get("note"):
            sub = strat["note"]
        else:
            sub = (
                " → ".join(cycle)
                if len(cycle) <= 8
                else f"{len(cycle)} actions" + (" (first 24 drawn)" if len(cycle) > 24 else "")
            )
        extra = ""
        if strat.get("pph") is not None:
            extra = f"\n{reference_text(float(strat['pph']))} PPH in steady state"
        ax.set_title(f"{ptitle}{extra}\n{sub}", fontsize=8.5)
        xs = [p[0] for p in pos.values()]
        ax.set_xlim(min(xs) - 0.6, max(xs) + 0.6)
        ax.set_ylim(-0.75, 2.6)
        ax.set_aspect("equal")
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, stem)


# ----------------------------------------------------------------------------------
# Throughput as % of the optimum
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
        nrow, ncol, figsize=(_width_limit(), panel_h * nrow + 0.4), squeeze=False, sharey=True, layout="constrained"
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
        axes[k // ncol][k % ncol].axis("off")
    axes[0][0].set_yticks(ys)
    axes[0][0].set_yticklabels(cols)
    axes[0][0].invert_yaxis()
    fig.suptitle("Every controller's throughput (mean over seeds, 95% interval; DL: runs that deadlocked)")
    return _save(fig, stem)


# ----------------------------------------------------------------------------------
# Gantt chart of one optimal cycle
# ----------------------------------------------------------------------------------


GANTT_MAX_MOVES = 100  # a longer period is shown from its start up to this many AGV moves: beyond, nothing is legible


def draw_gantt(trace: dict[str, Any], stem: Path, title: str) -> list[Path]:
    """One period of a cycle (``trace``, :mod:`mpcbench.cycles`): AGV moves and waits, machine processing and
    blocking, and the buffer levels below. A period of more than ``GANTT_MAX_MOVES`` moves (a long windowed
    play's) is shown from its start until its first ``GANTT_MAX_MOVES`` moves have begun, and the title says so."""
    t0, period_end = trace["t0"], trace["t1"]
    starts = sorted(s for s, e, *_ in trace["moves"] if e > t0 and s < period_end)
    # up to the next start after the first GANTT_MAX_MOVES moves (moves that start together stay together)
    t1 = next((s for s in starts[GANTT_MAX_MOVES:] if s > starts[GANTT_MAX_MOVES - 1]), period_end)
    machines = trace["machines"]
    n_agv = len(trace["state"].get("agvs", [])) or 1
    lanes = [f"AGV {a + 1}" for a in range(n_agv)] + list(machines)
    fig, (ax, bx) = plt.subplots(
        2, 1, figsize=(9, 1.0 + 0.5 * len(lanes) + 2.0), sharex=True, gridspec_kw={"height_ratios": [len(lanes), 3]}
    )

    def clip(a: float, b: float) -> tuple[float, float] | None:
        a, b = max(a, t0), min(b, t1)
        return (a - t0, b - a) if b > a else None

    bars: dict[tuple[int, str], list[tuple[float, float]]] = {}  # (lane, style) -> segments: one collection each

    def bar(lane: int, style: str, s: float, e: float) -> tuple[float, float] | None:
        seg = clip(s, e)
        if seg:
            bars.setdefault((lane, style), []).append(seg)
        return seg

    for s, e, a, _src, dst, loaded in trace["moves"]:
        seg = bar(a, "loaded" if loaded else "empty", s, e)
        if seg and seg[1] >= 4:
            ax.text(seg[0] + seg[1] / 2, a, dst.replace(".", "\n"), ha="center", va="center", fontsize=6)
    for s, e, a in trace["waits"]:
        bar(a, "wait", s, e)
    for s, e, k in trace["ops"]:
        bar(n_agv + k, "op", s, e)
    for s, e, k in trace["blocked"]:
        bar(n_agv + k, "blocked", s, e)
    styles = {
        "loaded": {"fc": "#1f77b4", "ec": "white"},
        "empty": {"fc": "#9ecae1", "ec": "white"},
        "wait": {"fc": "#eeeeee", "ec": "#999", "hatch": "///"},
        "op": {"fc": "#2ca02c", "ec": "white"},
        "blocked": {"fc": "#d62728", "ec": "white"},
    }
    for (lane, style), segs in bars.items():
        ax.broken_barh(segs, (lane - 0.35, 0.7), lw=0.5, **styles[style])
    ax.set_yticks(range(len(lanes)))
    ax.set_yticklabels(lanes)
    ax.invert_yaxis()
    ax.grid(axis="x", alpha=0.3)
    from matplotlib.patches import Patch

    ax.legend(
        handles=[
            Patch(fc="#1f77b4", label="AGV loaded"),
            Patch(fc="#9ecae1", label="AGV empty"),
            Patch(fc="#eeeeee", ec="#999", hatch="///", label="AGV waits at OB"),
            Patch(fc="#2ca02c", label="processing"),
            Patch(fc="#d62728", label="blocked"),
        ],
        fontsize=7,
        ncol=5,
        loc="upper center",
        bbox_to_anchor=(0.5, 1.32),
    )
    # buffer levels: step functions over [t0, t1]
    lv = trace["levels"]
    times = [x[0] for x in lv]
    idx0 = max(0, int(np.searchsorted(times, t0, side="right")) - 1)
    pts = lv[idx0:]
    colours = plt.get_cmap("tab10")
    for k, m in enumerate(machines):
        for side, j, ls in (("IB", 0, "-"), ("OB", 1, "--")):
            xs = [max(p[0], t0) - t0 for p in pts if p[0] <= t1]
            ys = [p[2][k][j] for p in pts if p[0] <= t1]
            xs.append(t1 - t0)
            ys.append(ys[-1] if ys else 0)
            bx.step(xs, ys, where="post", color=colours(k), ls=ls, lw=1.2, label=f"{m}.{side}")
    xs = [max(p[0], t0) - t0 for p in pts if p[0] <= t1] + [t1 - t0]
    ys = [p[1] for p in pts if p[0] <= t1]
    ys.append(ys[-1] if ys else 0)
    cx = bx.twinx()
    cx.step(xs, ys, where="post", color="#555", lw=1.0, ls=":", label="WPCs at source (right)")
    cx.set_ylabel("WPCs at source")
    cx.set_ylim(0, max(ys + [1]) + 0.5)
    bx.plot([], [], color="#555", lw=1.0, ls=":", label="WPCs at source (right)")
    bx.set_ylabel("products in buffer")
    bx.set_ylim(-0.1, max([p[2][k][j] for p in pts for k in range(len(machines)) for j in (0, 1)] + [1]) + 0.5)
    bx.set_xlabel(f"time in the cycle (s), from t = {t0} s")
    bx.legend(fontsize=7, ncol=min(7, 2 * len(machines) + 1), loc="upper center", bbox_to_anchor=(0.5, -0.35))
    bx.grid(alpha=0.3)
    bx.set_xlim(0, t1 - t0)
    rep = trace.get("repetitions", 1)
    shown = f"the first {t1 - t0:g} s of " if t1 < period_end else ""
    fig.suptitle(
        f"{title}: {shown}one period of {period_end - t0} s, {trace['products']} product(s)"
        + (f", {rep} cycle repetitions" if rep and rep > 1 else ""),
        y=1.02,
    )
    fig.tight_layout()
    return _save(fig, stem)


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


@dataclass(frozen=True)
class SpreadRow:
    """The training seeds of a learned agent that settle into the same repeating cycle from the empty cell:
    the same actions, the same period and the same number of products in the cell at the cycle's start.
    ``cycle`` is empty for seeds whose policy repeats no cycle (``outcome`` says why)."""

    cycle: tuple[str, ...]
    products_in_cell: int | None
    pph: float  # the cycle's steady PPH (from the records' strategy)
    seeds: tuple[int, ...]
    outcome: str = "cycle"  # "cycle", "deadlock" or "no cycle"


def _products_in_cell(state: dict[str, Any] | None) -> int | None:
    """Products in the cell in a recorded state: in the machines' buffers and processing, and on the AGVs."""
    if not state:
        return None
    on_machines = sum(sum(int(v) for v in m) for m in state.get("machines", []))
    return on_machines + sum(bool(a.get("loaded")) for a in state.get("agvs", []))


def strategy_spread(runs: list[StoredRun]) -> list[SpreadRow]:
    """How a learned agent's training seeds spread over repeating cycles (the records' ``strategy``), the
    most common first; what Fig. 6's learned panel is one of."""
    groups: dict[tuple[Any, ...], list[StoredRun]] = {}
    for r in runs:
        st = r.result.strategy or {}
        if st.get("found"):
            cycle = tuple(st.get("cycle") or ())
            key: tuple[Any, ...] = ("cycle", cycle, _products_in_cell(st.get("state")), st.get("period_s"))
        else:
            key = ("deadlock" if st.get("deadlock") else "no cycle", (), None, None)
        groups.setdefault(key, []).append(r)
    rows = []
    for (outcome, cycle, products, _period), rs in groups.items():
        pph = float((rs[0].result.strategy or {}).get("pph") or 0.0) if outcome == "cycle" else 0.0
        rows.append(SpreadRow(cycle, products, round(pph, 1), tuple(sorted(r.seed for r in rs)), outcome))
    return sorted(rows, key=lambda row: (-len(row.seeds), -row.pph, row.seeds))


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


def _spread_table(ax: Any, spread: list[SpreadRow], agent: str) -> None:
    """The spread of the learned cycles over the seeds, as a small table in ``ax``."""
    ax.axis("off")
    cells = []
    for row in spread:
        if row.outcome == "cycle":
            acts = " → ".join(row.cycle) if len(row.cycle) <= 8 else f"{len(row.cycle)} actions"
            cells.append([acts, str(row.products_in_cell), f"{row.pph:g}", ", ".join(map(str, row.seeds))])
        else:
            cells.append([row.outcome, "—", "—", ", ".join(map(str, row.seeds))])
    table = ax.table(
        cellText=cells,
        colLabels=["learned cycle", "products in the cell", "steady PPH", f"{agent} training seeds"],
        loc="center",
        cellLoc="left",
        colLoc="left",
    )
    table.auto_set_font_size(False)
    table.set_fontsize(7.5)
    table.auto_set_column_width(list(range(4)))
    ax.set_title("the learned cycle of every training seed (greedy, from the empty cell)", fontsize=8.5)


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
        panels: list[tuple[str, dict[str, Any]]] = []
        spread = None
        if agent and data.runs.get((s, agent)):
            st = _best_strategy(data.runs[(s, agent)])
            if st:
                panels.append(
                    (
                        f"learned ({agent}, seed {st['seed']}, the best of {st['of_seeds']} seeds;\n"
                        f"{st['same_cycle']} of {st['of_seeds']} seeds: this cycle, period and products in the cell)",
                        st,
                    )
                )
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


def reference_panel(o: OptimumResult, ref: Reference) -> tuple[tuple[str, dict[str, Any]], dict[str, Any] | None]:
    """The strategy figure's panel of a cell's reference and the trace of its cycle (None without one): the
    certified cycle (proven or cyclic), the cycle a windowed reference's play repeats, or, where there is no
    cycle to draw, a panel that says so."""
    part = o.sweep
    label = reference_label(ref)
    if part is not None and part.display_cycle:
        what = "its certified cycle" if part.cycle_source == "schedule" else "the cycle its play repeats"
        strat = {"cycle": list(part.display_cycle), "state": (part.trace or {}).get("state"), "pph": part.cycle_pph}
        return (f"{label}: {what}", strat), part.trace
    if o.certificate == "play":
        note = "the reference is a stored play from the empty cell without a repeating cycle: no cycle to draw"
    elif o.schedule is not None and o.schedule.routes is not None:
        n = len({m.split(":", 1)[0] for m in o.schedule.routes.moves})
        note = f"the reference is a fleet schedule, {n} AGVs following their routes: no single cycle to draw"
    else:
        note = "no cycle of the reference to draw"
    return (label, {"cycle": [], "state": None, "pph": None, "note": note}), None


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
