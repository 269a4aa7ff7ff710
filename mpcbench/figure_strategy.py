"""Figs. 6 and 7 of the paper: the cell and the repeating cycle of a learned policy and of the reference.

Each panel draws one cycle in the view that stays readable at its size:

* **arcs** (the paper's view), for a cell of at most :data:`ARC_MAX_MACHINES` machines and a cycle of at most
  :data:`ARC_MAX_MOVES` distinct moves: the locations, the state at the cycle's start and one arrow per distinct
  move, labelled with the steps of the cycle that make it (``3, 9``), so that a move repeated in a
  multi-product cycle is one arrow with every step named instead of numbers stacked on each other; a fleet's
  routes (several AGVs, ``"g:location"`` moves) get one colour per AGV. A legend names every symbol.
* **flow**, for a longer cell or cycle (12 and 20 stations, windowed plays of hundreds of actions): a matrix of
  the loaded moves per period, from the station where the AGV picked up to the one where it dropped, the
  stations in route order (the source, the machines in the order the products first visit them, the sink),
  and beside it each machine's share of the period spent processing (and blocked), from the cycle's trace.
* **routes**, where there is no cycle to draw on a long cell: the products' routes as rows of stations, with
  the reason in the title (on a small cell the arcs view draws the cell without arrows, with the reason).

Under the panels an optional table gives every training seed's learned cycle (:func:`strategy_spread`). The
data are the store's records (:mod:`mpcbench.report_data`); :mod:`mpcbench.figures` builds the panels.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import FancyBboxPatch, Rectangle

from .figure_style import save, width_limit
from .records import reference_text
from .report_data import StoredRun

__all__ = [
    "ARC_MAX_MOVES",
    "ARC_MAX_MACHINES",
    "SpreadRow",
    "StrategyPanel",
    "draw_strategy",
    "panel_view",
    "route_order",
    "strategy_spread",
]

ARC_MAX_MOVES = 16  # a cycle of more distinct moves is drawn as a flow matrix: more arrows do not read
ARC_MAX_MACHINES = 6  # a cell of more machines is drawn as a flow matrix: its arcs would cross the whole figure
_MOVE = "#c22"
_AGV_COLOURS = ("#c22", "#1f5fa8", "#2a8a3a", "#b8860b", "#7b3fa0", "#555555")


@dataclass(frozen=True)
class StrategyPanel:
    """One panel of a strategy figure: its title and the cycle it draws (location names in decision order; a
    fleet's routes as ``"g:location"``), the cell's state at the cycle's start, the cycle's steady PPH, one
    traced period (:func:`mpcbench.cycles.trace_cycle`: the flow view's loaded moves and machine shares), or,
    where there is nothing to draw, ``note``: why (the panel's title says it)."""

    title: str
    cycle: tuple[str, ...] = ()
    state: dict[str, Any] | None = None
    pph: float | None = None
    note: str | None = None
    trace: dict[str, Any] | None = field(default=None, repr=False)


def panel_view(info: dict[str, Any], panel: StrategyPanel) -> str:
    """How a panel is drawn: ``arcs``, ``flow`` or ``routes`` (see the module's docstring)."""
    long_cell = len(info.get("machines") or []) > ARC_MAX_MACHINES
    if not panel.cycle:
        return "routes" if long_cell else "arcs"
    return "flow" if long_cell or _distinct_moves(panel.cycle) > ARC_MAX_MOVES else "arcs"


def _distinct_moves(cycle: Sequence[str]) -> int:
    """The arrows the arcs view would draw: the distinct (from, to) moves of each AGV's track."""
    n = 0
    for track in _tracks(cycle).values():
        n += len({(a, b) for a, b in zip([track[-1], *track[:-1]], track, strict=True)})
    return n


def route_order(info: dict[str, Any]) -> list[str]:
    """The cell's machines in the order the products first visit them (their routes as the scenario info
    writes them, ``P1: M4|M5 82 s → M6 50 s``), the machines no route visits last."""
    machines = list(info.get("machines") or [])
    seen: list[str] = []
    for route in info.get("products") or []:
        for m in re.findall(r"[A-Za-z_][\w-]*", route.split(":", 1)[-1]):
            if m in machines and m not in seen:
                seen.append(m)
    return seen + [m for m in machines if m not in seen]


# ----------------------------------------------------------------------------------
# The figure
# ----------------------------------------------------------------------------------


def draw_strategy(
    info: dict[str, Any],
    panels: Sequence[StrategyPanel],
    stem: Path,
    title: str,
    spread: tuple[str, list[SpreadRow]] | None = None,
) -> list[Path]:
    """The strategy figure of one cell: ``panels`` (each in its :func:`panel_view`), and under them the table of
    ``spread`` (agent, :func:`strategy_spread` rows), when given."""
    if not panels:
        raise ValueError("no panel to draw")
    views = [panel_view(info, p) for p in panels]
    n_machines = len(info.get("machines") or [])
    side_by_side = n_machines <= 3 and all(v == "arcs" for v in views) and len(panels) <= 2
    panel_w = min(width_limit(), 5.1 * len(panels)) / len(panels) if side_by_side else width_limit()
    heights = [_panel_height(info, p, v, panel_w - 0.2) for p, v in zip(panels, views, strict=True)]
    table_h = 0.0 if spread is None else 0.45 + 0.2 * (len(spread[1]) + 1)
    legend_h = 0.45 if "arcs" in views else 0.0
    if side_by_side:
        rows, cols = 1, len(panels)
        size = (panel_w * len(panels), max(heights) + table_h + legend_h + 0.5)
        ratios = [max(heights)]
    else:
        rows, cols = len(panels), 1
        size = (width_limit(), sum(heights) + table_h + legend_h + 0.5)
        ratios = heights
    fig = plt.figure(figsize=size, layout="constrained")
    grid = fig.add_gridspec(rows + (spread is not None), cols, height_ratios=ratios + ([table_h] if spread else []))
    for k, (panel, view) in enumerate(zip(panels, views, strict=True)):
        cell = grid[0, k] if side_by_side else grid[k, 0]
        if view == "flow":
            _draw_flow(fig, cell, info, panel)
        elif view == "routes":
            _draw_routes(fig.add_subplot(cell), info, panel)
        else:
            _draw_arcs(fig, fig.add_subplot(cell), info, panel)
    if spread is not None:
        _spread_table(fig.add_subplot(grid[rows, :]), spread[1], spread[0])
    if "arcs" in views:
        fig.legend(handles=_arc_legend(panels, views), loc="outside lower center", ncol=3, fontsize=7, frameon=False)
    fig.suptitle(title)
    if "arcs" in views:
        _separate_labels(fig)
    return save(fig, stem)


def _panel_height(info: dict[str, Any], panel: StrategyPanel, view: str, width_in: float) -> float:
    """A panel's height in inches for a panel ``width_in`` wide: the arcs view by its data at equal aspect, the
    flow view by its number of stations, the routes view by its rows of stations; each with its title."""
    n = len(info.get("machines") or [])
    if view == "flow":
        return 1.3 + 0.24 * (n + 1)
    if view == "routes":
        return 1.0 + 0.75 * sum(_route_rows(len(_route_steps(r))) for r in info.get("products") or [""])
    return _arcs_height(info, panel, width_in)


def _steady(panel: StrategyPanel) -> str:
    return "" if panel.pph is None else f"\n{reference_text(float(panel.pph))} PPH in steady state"


# ----------------------------------------------------------------------------------
# Arcs: the paper's view
# ----------------------------------------------------------------------------------


def _layout(info: dict[str, Any]) -> tuple[list[str], dict[str, tuple[float, float]]]:
    machines = list(info.get("machines") or [loc[:-3] for loc in info["locations"] if loc.endswith(".IB")])
    pos: dict[str, tuple[float, float]] = {"source": (0.0, 0.0), "sink": (2.6 * max(1, len(machines)) + 0.6, 0.0)}
    for k, m in enumerate(machines):
        x = 1.9 + 2.6 * k
        pos[f"{m}.IB"] = (x - 0.55, 1.6)
        pos[f"{m}.OB"] = (x + 0.55, 1.6)
    return machines, pos


def _draw_cell(ax: Any, info: dict[str, Any], state: dict[str, Any] | None) -> dict[str, tuple[float, float]]:
    machines, pos = _layout(info)
    for k, m in enumerate(machines):
        x = 1.9 + 2.6 * k
        ax.add_patch(FancyBboxPatch((x - 1.05, 1.15), 2.1, 0.9, boxstyle="round,pad=0.03", fc="#eef2f7", ec="#556"))
        ax.text(x, 2.18, m, ha="center", va="bottom", fontsize=9, weight="bold")
        ax.add_patch(Rectangle((x - 0.17, 1.43), 0.34, 0.34, fc="white", ec="#556"))
        if state is not None and k < len(state["machines"]):
            ib, busy, ob = state["machines"][k]
            if busy:
                ax.plot([x], [1.6], "o", color=_MOVE, ms=7)
            for side, cnt in (("IB", ib), ("OB", ob)):
                cx, cy = pos[f"{m}.{side}"]
                for i in range(cnt):
                    ax.plot([cx - 0.18 + 0.12 * (i % 4)], [cy - 0.28 - 0.11 * (i // 4)], "s", color=_MOVE, ms=4)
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
        ax.text(x, y, name if is_end else name.split(".")[-1], ha="center", va="center", fontsize=7.5, zorder=4)
    if state is not None:
        ax.text(pos["source"][0], -0.35, f"ss = {state['ss']}", ha="center", va="top", fontsize=7.5)
        for a, agv in enumerate(state.get("agvs", [])):
            if agv["location"] in pos:
                x, y = pos[agv["location"]]
                colour = _AGV_COLOURS[a % len(_AGV_COLOURS)] if len(state.get("agvs", [])) > 1 else "#15a"
                ax.plot([x + 0.36], [y + 0.2 + 0.12 * a], marker="^", color=colour, ms=7, zorder=5)
    return pos


def _tracks(cycle: Sequence[str]) -> dict[int, list[str]]:
    """The cycle per AGV: a fleet's ``"g:location"`` moves split by ``g``; any other cycle is one track."""
    tracks: dict[int, list[str]] = {}
    for move in cycle:
        agv, sep, loc = move.partition(":")
        if sep and agv.isdigit():
            tracks.setdefault(int(agv), []).append(loc)
        else:
            tracks.setdefault(0, []).append(move)
    return tracks


@dataclass(frozen=True)
class _Arcs:
    """What the arcs view draws: the locations' positions, per AGV (track) its distinct moves with the steps of
    the cycle that make them, and the vertical extent the arcs need."""

    pos: dict[str, tuple[float, float]]
    moves: dict[int, dict[tuple[str, str], list[int]]]
    lo: float
    hi: float


def _arcs(info: dict[str, Any], panel: StrategyPanel) -> _Arcs:
    _, pos = _layout(info)
    ys = [p[1] for p in pos.values()]
    lo, hi = min(ys) - 0.75, max(ys) + 0.8
    moves: dict[int, dict[tuple[str, str], list[int]]] = {}
    for agv, track in _tracks(panel.cycle).items():
        track = [m for m in track if m in pos]
        steps: dict[tuple[str, str], list[int]] = {}
        prev = track[-1] if track else None
        for i, loc in enumerate(track):
            steps.setdefault((prev, loc), []).append(i + 1)
            prev = loc
        moves[agv] = steps
        for a, b in steps:
            mx, my = _label_at(pos[a], pos[b])
            lo, hi = min(lo, my - 0.3), max(hi, my + 0.3)
    return _Arcs(pos, moves, lo, hi)


def _rad(p1: tuple[float, float], p2: tuple[float, float]) -> float:
    """The curvature of a move's arc: a move to the right bends one way, a move back the other, so the two
    directions between the same locations never lie on each other."""
    return 0.25 if (p2[0] - p1[0]) + 0.01 * (p2[1] - p1[1]) > 0 else -0.25


def _label_at(p1: tuple[float, float], p2: tuple[float, float]) -> tuple[float, float]:
    """Where a move's label sits: the midpoint of its arc (arc3's quadratic curve), above a location for a
    move that stays there."""
    (x1, y1), (x2, y2) = p1, p2
    if (x1, y1) == (x2, y2):
        return x1, y1 + 0.45
    rad = _rad(p1, p2)
    return (x1 + x2) / 2 + 0.5 * rad * (y2 - y1), (y1 + y2) / 2 - 0.5 * rad * (x2 - x1)


def _arcs_height(info: dict[str, Any], panel: StrategyPanel, width_in: float) -> float:
    """The arcs panel's height for an axes ``width_in`` wide: its data at equal aspect, and its title."""
    geo = _arcs(info, panel)
    xs = [p[0] for p in geo.pos.values()]
    return width_in * (geo.hi - geo.lo) / (max(xs) - min(xs) + 1.2) + 0.2 * (4 + (panel.note is not None))


def _draw_arcs(fig: Any, ax: Any, info: dict[str, Any], panel: StrategyPanel) -> None:
    _draw_cell(ax, info, panel.state)
    geo = _arcs(info, panel)
    pos = geo.pos
    for agv, steps in geo.moves.items():
        colour = _AGV_COLOURS[agv % len(_AGV_COLOURS)] if len(geo.moves) > 1 else _MOVE
        for (a, b), numbers in steps.items():
            if pos[a] != pos[b]:
                ax.annotate(
                    "",
                    xy=pos[b],
                    xytext=pos[a],
                    arrowprops={
                        "arrowstyle": "-|>",
                        "color": colour,
                        "lw": 1.3,
                        "shrinkA": 11,
                        "shrinkB": 11,
                        "connectionstyle": f"arc3,rad={_rad(pos[a], pos[b])}",
                    },
                    zorder=2,
                )
            mx, my = _label_at(pos[a], pos[b])
            several = len(numbers) > 1
            ax.text(
                mx,
                my,
                "\n".join(", ".join(map(str, numbers[i : i + 4])) for i in range(0, len(numbers), 4)),
                ha="center",
                va="center",
                fontsize=6.5 if several else 7,
                color="white",
                zorder=6,
                gid="step-label",
                bbox={"boxstyle": "round,pad=0.2" if several else "circle,pad=0.18", "fc": colour, "ec": "none"},
            )
    tracks = _tracks(panel.cycle)
    if panel.note:
        sub = panel.note
    elif len(panel.cycle) <= 8 and len(tracks) == 1:
        sub = " → ".join(panel.cycle)
    else:
        per = f", {len(tracks)} AGV routes" if len(tracks) > 1 else ""
        sub = f"{len(panel.cycle)} actions{per}"
    ax.set_title(f"{panel.title}{_steady(panel)}\n{_wrap(sub, 90)}", fontsize=8.5)
    xs = [p[0] for p in pos.values()]
    ax.set_xlim(min(xs) - 0.6, max(xs) + 0.6)
    ax.set_ylim(geo.lo, geo.hi)
    ax.set_aspect("equal")
    ax.axis("off")


def _wrap(text: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width)) or text


def _arc_legend(panels: Sequence[StrategyPanel], views: list[str]) -> list[Any]:
    fleet = max((len(_tracks(p.cycle)) for p, v in zip(panels, views, strict=True) if v == "arcs"), default=1)
    handles: list[Any] = []
    if fleet > 1:
        for a in range(fleet):
            colour = _AGV_COLOURS[a % len(_AGV_COLOURS)]
            handles.append(Line2D([], [], color=colour, lw=1.3, label=f"AGV {a + 1}: its route (numbers: its steps)"))
    else:
        handles.append(Line2D([], [], color=_MOVE, lw=1.3, label="AGV move (numbers: the steps of the cycle)"))
    handles += [
        Line2D([], [], color=_MOVE, marker="o", ls="none", ms=6, label="product in a machine's slot"),
        Line2D([], [], color=_MOVE, marker="s", ls="none", ms=4, label="product in a buffer (IB, OB)"),
        Line2D([], [], color="#15a", marker="^", ls="none", ms=7, label="AGV where the cycle starts"),
        Line2D([], [], ls="none", label="ss: WPCs waiting at the source"),
    ]
    return handles


def _separate_labels(fig: Any) -> None:
    """Move the step labels of the arcs view off each other and off the cell's own texts: each label that
    overlaps one placed before it is tried a little above or below its arc, a few times."""
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        fixed = [t.get_window_extent(renderer) for t in ax.texts if t.get_gid() != "step-label" and t.get_text()]
        placed: list[Any] = []
        for t in (t for t in ax.texts if t.get_gid() == "step-label"):
            x0, y0 = t.get_position()
            for k in range(9):
                dy = (0.22 * ((k + 1) // 2)) * (1 if k % 2 else -1)
                t.set_position((x0, y0 + dy))
                box = t.get_window_extent(renderer)
                if not any(box.overlaps(b) for b in fixed + placed):
                    break
            placed.append(t.get_window_extent(renderer))


# ----------------------------------------------------------------------------------
# Flow: the loaded moves per period between stations, in route order
# ----------------------------------------------------------------------------------


def _station(location: str) -> str:
    return location.split(".", 1)[0]


def _flow(info: dict[str, Any], panel: StrategyPanel) -> tuple[list[str], list[str], np.ndarray, str]:
    """(pickup stations, drop stations, loaded moves per period from each to each, what they were read from)."""
    order = route_order(info)
    rows, cols = ["source", *order], [*order, "sink"]
    counts = np.zeros((len(rows), len(cols)))
    tr = panel.trace
    if tr:
        for s, _e, _agv, src, dst, loaded in tr["moves"]:
            if loaded and src != dst and tr["t0"] <= s < tr["t1"] and _station(src) in rows and _station(dst) in cols:
                counts[rows.index(_station(src)), cols.index(_station(dst))] += 1
        return rows, cols, counts, "the traced period"
    tracks = _tracks(panel.cycle)
    if len(tracks) == 1 and int(info.get("n_agv") or 1) > 1:  # several AGVs, one list: who moved is not known
        for loc in panel.cycle:
            if _station(loc) in cols and (loc.endswith(".IB") or loc == "sink"):
                counts[0, cols.index(_station(loc))] += 1
        return ["(any)"], cols, counts[:1], "the cycle's drops (which AGV carried each is not recorded)"
    for moves in tracks.values():
        prev = moves[-1]
        for loc in moves:
            if (loc.endswith(".IB") or loc == "sink") and _station(prev) in rows:
                counts[rows.index(_station(prev)), cols.index(_station(loc))] += 1
            prev = loc
    return rows, cols, counts, "the cycle"


def _busy(info: dict[str, Any], trace: dict[str, Any] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """Per machine of :func:`route_order`, the % of the traced period spent processing and blocked."""
    if not trace:
        return None
    order, names = route_order(info), list(trace["machines"])
    t0, t1 = trace["t0"], trace["t1"]
    shares = np.zeros((2, len(order)))
    for j, key in enumerate(("ops", "blocked")):
        for s, e, k in trace.get(key) or []:
            if 0 <= k < len(names) and names[k] in order:
                shares[j, order.index(names[k])] += max(0.0, min(e, t1) - max(s, t0))
    return tuple(100 * shares / max(1, t1 - t0))  # type: ignore[return-value]


def _draw_flow(fig: Any, cell: Any, info: dict[str, Any], panel: StrategyPanel) -> None:
    rows, cols, counts, source = _flow(info, panel)
    busy = _busy(info, panel.trace)
    sub = cell.subgridspec(1, 2 if busy is not None else 1, width_ratios=[5, 1] if busy is not None else [1])
    ax = fig.add_subplot(sub[0, 0])
    shown = np.ma.masked_equal(counts, 0)
    ax.imshow(shown, cmap="Reds", aspect="auto", vmin=0, vmax=max(1.0, float(counts.max())))
    size = 6 if len(cols) > 14 else 7
    top = float(counts.max()) or 1.0
    for (i, j), v in np.ndenumerate(counts):
        if v:
            ax.text(j, i, f"{v:g}", ha="center", va="center", fontsize=size, color="white" if v > 0.6 * top else "#222")
    ax.set_xticks(range(len(cols)), cols, fontsize=size, rotation=90 if len(cols) > 8 else 0)
    ax.set_yticks(range(len(rows)), rows, fontsize=size)
    ax.set_xlabel("to: where the AGV dropped (IB, sink)", fontsize=7.5)
    ax.set_ylabel("from: where it picked up (source, OB)", fontsize=7.5)
    ax.set_xticks(np.arange(-0.5, len(cols)), minor=True)
    ax.set_yticks(np.arange(-0.5, len(rows)), minor=True)
    ax.grid(which="minor", color="#ddd", lw=0.5)
    ax.tick_params(which="minor", length=0)
    n_moves = int(counts.sum())
    period = "" if not panel.trace else f" per period of {panel.trace['t1'] - panel.trace['t0']} s"
    what = f"{len(panel.cycle)} actions; loaded moves{period} ({n_moves}), read from {source}"
    ax.set_title(f"{panel.title}{_steady(panel)}\n{_wrap(what, 100)}", fontsize=8.5)
    if busy is not None:
        bx = fig.add_subplot(sub[0, 1], sharey=ax)
        order = route_order(info)
        ys = [rows.index(m) for m in order]
        bx.barh(ys, busy[0], 0.7, color="#2ca02c", label="processing")
        bx.barh(ys, busy[1], 0.7, left=busy[0], color="#d62728", label="blocked")
        bx.set_xlim(0, 100)
        bx.set_xlabel("% of the period", fontsize=7.5)
        bx.tick_params(labelleft=False, labelsize=size)
        bx.grid(axis="x", alpha=0.3)
        bx.set_title("machines busy", fontsize=8)
        bx.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.09 - 0.9 / len(rows)), frameon=False)


# ----------------------------------------------------------------------------------
# Routes: where there is no cycle to draw on a long cell
# ----------------------------------------------------------------------------------

_ROUTE_PER_ROW = 11  # stations per row of a route: more do not read at the figure's width


def _route_steps(route: str) -> list[str]:
    """The stations of one product's route as the scenario info writes it (``M4|M5 82 s``), source and sink
    around them."""
    return ["source", *[s.strip() for s in route.split(":", 1)[-1].split("→") if s.strip()], "sink"]


def _route_rows(n: int) -> int:
    return max(1, -(-n // _ROUTE_PER_ROW))


def _draw_routes(ax: Any, info: dict[str, Any], panel: StrategyPanel) -> None:
    y = 0.0
    for route in info.get("products") or []:
        name = route.split(":", 1)[0] if ":" in route else "product"
        steps = _route_steps(route)
        ax.text(-0.7, y, name, ha="right", va="center", fontsize=7.5, weight="bold")
        for i, step in enumerate(steps):
            row, col = divmod(i, _ROUTE_PER_ROW)
            x, yy = col * 1.0, y - 0.75 * row
            label = step.replace("|", "|\n", 2).replace(" ", "\n", 1) if step not in ("source", "sink") else step
            end = step in ("source", "sink")
            ax.add_patch(
                FancyBboxPatch(
                    (x - 0.42, yy - 0.27),
                    0.84,
                    0.54,
                    boxstyle="round,pad=0.02",
                    fc="#d9e7d4" if end else "#eef2f7",
                    ec="#556",
                )
            )
            ax.text(x, yy, label, ha="center", va="center", fontsize=5.5 if label.count("\n") > 1 else 6.5)
            if i + 1 < len(steps) and col + 1 < _ROUTE_PER_ROW:
                ax.annotate(
                    "", xy=(x + 0.58, yy), xytext=(x + 0.42, yy), arrowprops={"arrowstyle": "-|>", "color": "#556"}
                )
        y -= 0.75 * _route_rows(len(steps)) + 0.2
    ax.set_xlim(-1.6, _ROUTE_PER_ROW - 0.4)
    ax.set_ylim(y + 0.35, 0.55)
    ax.axis("off")
    ax.set_title(f"{panel.title}\n{_wrap(panel.note or '', 100)}\nthe cell's routes:", fontsize=8.5)


# ----------------------------------------------------------------------------------
# The learned cycle of every training seed
# ----------------------------------------------------------------------------------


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
        colLabels=["learned cycle", "products in the cell at its start", "steady PPH", f"{agent} training seeds"],
        loc="center",
        cellLoc="left",
        colLoc="left",
    )
    table.auto_set_font_size(False)
    table.set_fontsize(7.5)
    table.auto_set_column_width(list(range(4)))
    ax.set_title("the learned cycle of every training seed (greedy, from the empty cell)", fontsize=8.5)
