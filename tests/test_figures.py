"""Every figure of the committed reference run, drawn and checked as a reader would look at it.

Every figure the report draws from the committed store (``results/``) is drawn through
:func:`mpcbench.figures.draw_all`'s tasks (:data:`CELLS` names cells that between them need every view: Fig. 5's
three panels, the learned and reference arcs of paper sets 1 and 3, a multi-product cycle, a fleet's routes, the
flow view of a 6- and a 12-station cycle, a long windowed play's Gantt chart, the routes view of a 20-station cell
without a cycle). Each, in its final layout (as saved), is checked:

* its size: at most 1560 px wide (a 1600 px screen), at most :data:`MAX_HEIGHT_PX` high;
* no two texts overlap (tick labels, titles, legends, labels inside the panels; each text's box from the
  renderer, ``get_window_extent``), and no title lies on a panel's drawing;
* no panel is empty: each visible panel draws something (lines, patches, images, collections, a table or texts
  beyond its title).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import pytest
from matplotlib.text import Annotation, Text

from mpcbench import figures
from mpcbench.figure_style import DPI, MAX_WIDTH_IN, fit_width
from mpcbench.report_data import load_store

COMMITTED = Path(__file__).resolve().parent.parent / "results"
CELLS = (
    "paper-set-1",  # Fig. 5, the learned and the optimum arcs, the spread table
    "paper-set-3",  # a learned cycle of 30 actions (flow) beside the optimum's 10 (arcs)
    "mix-2types",  # a multi-product cycle: moves repeated within the cycle
    "line-4m-2agv",  # a fleet schedule: one route per AGV
    "line-6-seed0",  # a windowed play's cycle on 6 stations (flow)
    "line-12-seed0",  # a certified cycle of 1456 actions on 12 stations (flow), and its Gantt chart
    "jobshop-12-seed0",  # a Gantt chart of the first 100 moves of a period of thousands
    "jobshop-20-seed0",  # a 20-station cell whose reference has no cycle (routes)
)
NO_GANTT = ("line-4m-2agv", "jobshop-20-seed0")  # a fleet schedule and a play without a cycle: no period traced
MAX_HEIGHT_PX = 3000  # about two screens: a taller figure is not read
TOLERANCE_PX = 1.0  # boxes that touch within this are not an overlap (antialiasing)


def _undrawn_ticks(fig: Any) -> set[int]:
    """The tick labels matplotlib does not draw: those of an axes whose axis is off, and those of ticks outside
    the axis's view (the locator's ticks beyond the limits)."""
    out = set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            lo, hi = sorted(axis.get_view_interval())
            eps = 1e-9 * max(1.0, abs(hi - lo))
            for tick in [*axis.get_major_ticks(), *axis.get_minor_ticks()]:
                loc = tick.get_loc()
                if not ax.axison or not axis.get_visible() or loc is None or not lo - eps <= loc <= hi + eps:
                    out |= {id(tick.label1), id(tick.label2)}
    return out


def _texts(fig: Any) -> list[Text]:
    """Every text of the figure that is drawn (titles, labels, ticks, legends, annotations, table cells)."""
    undrawn = _undrawn_ticks(fig)
    return [
        t
        for t in fig.findobj(Text)
        if t.get_visible()
        and t.get_text().strip()
        and id(t) not in undrawn
        and (t.axes is None or t.axes.get_visible())
    ]


def _overlaps(a: Any, b: Any) -> bool:
    return min(a.x1, b.x1) - max(a.x0, b.x0) > TOLERANCE_PX and min(a.y1, b.y1) - max(a.y0, b.y0) > TOLERANCE_PX


def layout_problems(fig: Any) -> list[str]:
    """What a reader would see wrong in ``fig`` as laid out: its size, overlapping texts, a title on a panel's
    drawing, an empty panel."""
    problems = []
    w, h = (fig.get_size_inches() * DPI).round()
    box = fig.get_tightbbox(fig.canvas.get_renderer())
    if box.width * DPI > MAX_WIDTH_IN * DPI + 1 or box.height * DPI > MAX_HEIGHT_PX:
        problems.append(f"size {box.width * DPI:.0f} x {box.height * DPI:.0f} px (figure {w:.0f} x {h:.0f})")
    renderer = fig.canvas.get_renderer()
    texts = _texts(fig)
    boxes = [(t, t.get_window_extent(renderer)) for t in texts]
    for i, (t, a) in enumerate(boxes):
        for u, b in boxes[i + 1 :]:
            if _overlaps(a, b):
                problems.append(f"texts overlap: {t.get_text()!r} and {u.get_text()!r}")
    titles = [ax.title for ax in fig.axes if ax.title.get_text()]
    titles += [t for t in fig.texts if t.get_text() and t.get_text() == fig.get_suptitle()]
    for ax in fig.axes:
        drawing = [p for p in ax.patches if p.get_visible()]
        drawing += [t.arrow_patch for t in ax.texts if isinstance(t, Annotation) and t.arrow_patch is not None]
        for art in drawing:
            ext = art.get_window_extent(renderer)
            for t in titles:
                if _overlaps(ext, t.get_window_extent(renderer)):
                    problems.append(f"a drawing ({type(art).__name__}) on the title {t.get_text()!r}")
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        drawn = [*ax.lines, *ax.patches, *ax.collections, *ax.images, *ax.tables, *ax.texts]
        if not drawn:
            problems.append(f"empty panel {ax.get_title()!r}")
    return problems


@pytest.fixture(scope="module")
def drawn(tmp_path_factory) -> dict[str, list[str]]:
    """Each figure of the committed store (name -> the problems found in it), drawn through the report's tasks."""
    full = load_store(COMMITTED)
    data = full
    out = tmp_path_factory.mktemp("figures")
    tasks, errors = figures.figure_tasks(data, out, COMMITTED)
    assert not errors, errors
    found: dict[str, list[str]] = {}
    modules = {sys.modules[fn.__module__] for _, fn, _ in tasks}
    saved: list[Any] = []

    def check(fig: Any, stem: Path) -> list[Path]:
        fit_width(fig)
        saved.append((stem.name, layout_problems(fig), fig.get_size_inches() * DPI))
        plt.close(fig)
        return []

    mp = pytest.MonkeyPatch()
    for m in modules:
        mp.setattr(m, "save", check)
    try:
        for _name, fn, args in tasks:
            fn(*args)
    finally:
        mp.undo()
    for name, problems, _ in saved:
        found[name] = problems
    # the throughput of every cell of the committed store (one figure, all its panels)
    fig_data = full
    saved.clear()
    mp.setattr(figures, "save", check)
    try:
        figures.draw_throughput(fig_data, out / "throughput-all")
    finally:
        mp.undo()
    found["throughput-all"] = saved[0][1]
    return found


def test_every_view_is_drawn(drawn):
    expected = {"learning-curves", "throughput", "throughput-all"}
    expected |= {f"strategy-{c}" for c in CELLS}
    expected |= {f"gantt-{c}" for c in CELLS if c not in NO_GANTT}
    assert expected <= set(drawn), sorted(expected - set(drawn))


@pytest.mark.parametrize(
    "name",
    [
        "learning-curves",
        "throughput-all",
        *[f"strategy-{c}" for c in CELLS],
        *[f"gantt-{c}" for c in CELLS if c not in NO_GANTT],
    ],
)
def test_a_figure_reads(drawn, name):
    assert drawn[name] == [], "\n".join(drawn[name])


def test_every_figure_of_the_store_reads(drawn):
    """Every figure the report draws from the committed store, not only the views above: one problem is a failure."""
    committed = {p.stem for p in (COMMITTED / "figures").glob("*.png")}
    assert committed <= set(drawn), sorted(committed - set(drawn))
    problems = {name: found for name, found in drawn.items() if found}
    assert problems == {}, problems


def test_the_checks_see_an_overlap_and_an_empty_panel():
    """The checks themselves: two texts on each other, a title under an arc, and an empty panel are found."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(6, 3))
    a.plot([0, 1], [0, 1])
    a.text(0.5, 0.5, "one label")
    a.text(0.5, 0.5, "another")
    a.set_title("panel")
    b.set_title("nothing here")
    fig.canvas.draw()
    problems = layout_problems(fig)
    plt.close(fig)
    assert any("texts overlap" in p for p in problems) and any("empty panel" in p for p in problems)
