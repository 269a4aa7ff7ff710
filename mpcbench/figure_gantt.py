"""The Gantt chart of one period of a cell's reference cycle: AGV moves and waits, machine processing and
blocking, and the buffer levels under them.

A period of more than :data:`GANTT_MAX_MOVES` moves (a long windowed play's) is shown from its start until
its first ``GANTT_MAX_MOVES`` moves have begun, and the title says so. A move is labelled with its
destination only where the label fits inside its bar (measured with the renderer after layout), so labels
never cover each other; the buffer panel draws every buffer of a cell of up to :data:`GANTT_BUFFER_LINES`
machines, and on a larger cell the products in all inbound and in all outbound buffers, so its legend stays
a few entries. The trace is :func:`mpcbench.cycles.trace_cycle`'s, read from the store.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Patch

from .figure_style import save, width_limit

__all__ = ["GANTT_BUFFER_LINES", "GANTT_MAX_MOVES", "draw_gantt"]

GANTT_MAX_MOVES = 100  # a longer period is shown from its start up to this many AGV moves: beyond, nothing is legible
GANTT_BUFFER_LINES = 3  # up to this many machines every buffer has its own line; beyond, the IB and OB totals

_STYLES = {
    "loaded": {"fc": "#1f77b4", "ec": "white"},
    "empty": {"fc": "#9ecae1", "ec": "white"},
    "wait": {"fc": "#eeeeee", "ec": "#999", "hatch": "///"},
    "op": {"fc": "#2ca02c", "ec": "white"},
    "blocked": {"fc": "#d62728", "ec": "white"},
}
_LABELS = {
    "loaded": "AGV loaded (label: where it goes)",
    "empty": "AGV empty",
    "wait": "AGV waits at an OB",
    "op": "processing",
    "blocked": "blocked (OB full)",
}


def _shown_until(trace: dict[str, Any]) -> float:
    """The end of the part of the period the chart shows: the period's end, or, after its first
    ``GANTT_MAX_MOVES`` moves, the next start (moves that start together stay together)."""
    t0, period_end = trace["t0"], trace["t1"]
    starts = sorted(s for s, e, *_ in trace["moves"] if e > t0 and s < period_end)
    if len(starts) <= GANTT_MAX_MOVES:
        return period_end
    return next((s for s in starts[GANTT_MAX_MOVES:] if s > starts[GANTT_MAX_MOVES - 1]), period_end)


def _fit_labels(fig: Any, ax: Any, labels: list[tuple[Any, float, str]]) -> None:
    """Keep each move label only where it fits inside its bar (``(text, bar width in data units, two-line
    form)``): the one-line form, else the two-line one, else none."""
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    x_per_px = np.diff(ax.get_xlim())[0] / ax.get_window_extent(renderer).width
    lane_px = ax.get_window_extent(renderer).height / abs(np.diff(ax.get_ylim())[0])
    for text, width, two_lines in labels:
        room = width / x_per_px - 2  # pixels inside the bar
        box = text.get_window_extent(renderer)
        if box.width <= room and box.height <= 0.7 * lane_px:
            continue
        text.set_text(two_lines)
        box = text.get_window_extent(renderer)
        if box.width > room or box.height > 0.7 * lane_px:
            text.remove()


def draw_gantt(trace: dict[str, Any], stem: Path, title: str) -> list[Path]:
    """One period of a cycle (``trace``, :mod:`mpcbench.cycles`): AGV moves and waits, machine processing and
    blocking, and the buffer levels below."""
    t0, period_end = trace["t0"], trace["t1"]
    t1 = _shown_until(trace)
    machines = list(trace["machines"])
    n_agv = len(trace["state"].get("agvs", [])) or 1
    lanes = [f"AGV {a + 1}" for a in range(n_agv)] + machines
    lane_in = 0.3
    fig, (ax, bx) = plt.subplots(
        2,
        1,
        figsize=(width_limit(), 1.3 + lane_in * len(lanes) + 1.9),
        sharex=True,
        gridspec_kw={"height_ratios": [lane_in * len(lanes), 1.5]},
        layout="constrained",
    )
    bars: dict[tuple[int, str], list[tuple[float, float]]] = {}  # (lane, style) -> segments: one collection each

    def bar(lane: int, style: str, s: float, e: float) -> tuple[float, float] | None:
        a, b = max(s, t0), min(e, t1)
        if b <= a:
            return None
        bars.setdefault((lane, style), []).append((a - t0, b - a))
        return a - t0, b - a

    labels: list[tuple[Any, float, str]] = []
    for s, e, a, _src, dst, loaded in trace["moves"]:
        seg = bar(a, "loaded" if loaded else "empty", s, e)
        if seg and loaded:
            text = ax.text(seg[0] + seg[1] / 2, a, dst, ha="center", va="center", fontsize=6, clip_on=True)
            labels.append((text, seg[1], dst.replace(".", "\n")))
    for s, e, a in trace["waits"]:
        bar(a, "wait", s, e)
    for s, e, k in trace["ops"]:
        bar(n_agv + k, "op", s, e)
    for s, e, k in trace["blocked"]:
        bar(n_agv + k, "blocked", s, e)
    for (lane, style), segs in bars.items():
        ax.broken_barh(segs, (lane - 0.35, 0.7), lw=0.5, **_STYLES[style])
    ax.set_yticks(range(len(lanes)))
    ax.set_yticklabels(lanes, fontsize=7 if len(lanes) > 12 else 8)
    ax.set_ylim(len(lanes) - 0.5, -0.5)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(
        handles=[Patch(label=_LABELS[k], **st) for k, st in _STYLES.items()],
        fontsize=7,
        ncol=5,
        loc="lower center",
        bbox_to_anchor=(0.5, 1.0),
        frameon=False,
    )
    _buffer_panel(bx, trace, machines, t0, t1)
    bx.set_xlim(0, t1 - t0)
    rep = trace.get("repetitions", 1)
    shown = f"the first {t1 - t0:g} s of " if t1 < period_end else ""
    fig.suptitle(
        f"{title}: {shown}one period of {period_end - t0} s, {trace['products']} product(s)"
        + (f", {rep} cycle repetitions" if rep and rep > 1 else "")
    )
    _fit_labels(fig, ax, labels)
    return save(fig, stem)


def _buffer_panel(bx: Any, trace: dict[str, Any], machines: list[str], t0: float, t1: float) -> None:
    """Buffer levels over ``[t0, t1]`` as step functions: each buffer of a small cell, the IB and OB totals of a
    larger one; the WPCs at the source on the right axis."""
    lv = trace["levels"]
    times = [x[0] for x in lv]
    pts = lv[max(0, int(np.searchsorted(times, t0, side="right")) - 1) :]
    pts = [p for p in pts if p[0] <= t1]
    xs = [max(p[0], t0) - t0 for p in pts] + [t1 - t0]

    def step(values: list[float], **kw: Any) -> None:
        bx.step(xs, values + values[-1:], where="post", lw=1.2, **kw)

    colours = plt.get_cmap("tab10")
    if len(machines) <= GANTT_BUFFER_LINES:
        top = 0
        for k, m in enumerate(machines):
            for side, j, ls in (("IB", 0, "-"), ("OB", 1, "--")):
                ys = [p[2][k][j] for p in pts]
                top = max([top, *ys])
                step(ys, color=colours(k), ls=ls, label=f"{m}.{side}")
    else:
        ib = [sum(m[0] for m in p[2]) for p in pts]
        ob = [sum(m[1] for m in p[2]) for p in pts]
        top = max(ib + ob + [0])
        step(ib, color="#1f77b4", ls="-", label="products in all IBs")
        step(ob, color="#ff7f0e", ls="--", label="products in all OBs")
    source = [p[1] for p in pts]
    cx = bx.twinx()
    cx.step(xs, source + source[-1:], where="post", color="#555", lw=1.0, ls=":")
    cx.set_ylabel("WPCs at source", fontsize=8)
    cx.set_ylim(0, max(source + [1]) + 0.5)
    bx.plot([], [], color="#555", lw=1.0, ls=":", label="WPCs at source (right)")
    bx.set_ylabel("products\nin buffers", fontsize=8)
    bx.set_ylim(-0.1, top + 0.5)
    bx.set_xlabel(f"time in the cycle (s), from t = {t0} s")
    n = len(bx.get_legend_handles_labels()[0])
    bx.legend(fontsize=7, ncol=min(7, n), loc="upper center", bbox_to_anchor=(0.5, -0.32), frameon=False)
    bx.grid(alpha=0.3)
