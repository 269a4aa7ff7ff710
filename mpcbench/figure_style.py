"""What every figure of the report shares: its size limits, how it is saved, and the titles it records.

Every figure is saved as PNG and PDF at most :data:`MAX_WIDTH_IN` wide, so a PNG reads on a 1600 px screen
(wide content grows downwards instead), and its titles go into the PNG's metadata (:data:`TITLES_KEY`), which
is how ``report.md`` names what each figure shows (:func:`read_titles`). The drawing modules
(:mod:`mpcbench.figures`, :mod:`mpcbench.figure_curves`, :mod:`mpcbench.figure_strategy`,
:mod:`mpcbench.figure_gantt`) import this one; it imports none of them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

__all__ = [
    "DPI",
    "MAX_WIDTH_IN",
    "TITLES_KEY",
    "figure_titles",
    "fit_width",
    "read_titles",
    "save",
    "width_limit",
]

plt.rcParams.update({"font.size": 9, "axes.titlesize": 10, "figure.dpi": 100, "svg.hashsalt": "mpcbench"})
_PDF_META = {"CreationDate": None, "Producer": None}
DPI = 150  # of the PNGs
MAX_WIDTH_IN = 10.4  # every figure at most this wide: 1560 px at DPI, readable on a 1600 px screen
TITLES_KEY = "Description"  # the PNG text chunk that holds the figure's titles (read back by read_titles)


def width_limit() -> float:
    """The widest tight box a figure may have, in inches: ``MAX_WIDTH_IN`` less the saving pad on both sides (a
    figure made this wide with a layout engine fits at its first draw)."""
    return MAX_WIDTH_IN - 2 * float(plt.rcParams["savefig.pad_inches"])


def fit_width(fig: Any) -> Any:
    """Shrink ``fig`` until its tight bounding box (labels and legends outside the axes included) is at most
    ``MAX_WIDTH_IN`` wide: every saved figure stays within the width a 1600 px screen shows at ``DPI``.
    Returns that box with the saving pad around it, in inches, for both formats' ``bbox_inches``: each save
    then draws once, instead of once more to find the box. A layout engine's placement is kept from then on
    (the engine is set to none), so neither save lays the figure out again."""
    limit = width_limit()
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


def figure_titles(fig: Any) -> list[str]:
    """Every title the figure shows: its suptitle, then each panel's title (one line each, in panel order)."""
    out = []
    sup = fig.get_suptitle()
    if sup:
        out.append(sup)
    for ax in fig.axes:
        for loc in ("center", "left", "right"):
            t = ax.get_title(loc=loc)
            if t:
                out.append(t)
    return [" ".join(t.split()) for t in out]


def read_titles(png: Path) -> list[str]:
    """The titles a PNG of the report shows (:func:`figure_titles`, kept in its metadata): what the report
    records of each figure."""
    from PIL import Image

    with Image.open(png) as im:
        text = im.text.get(TITLES_KEY, "")  # type: ignore[attr-defined]
    return [t for t in text.split("\n") if t]


def save(fig: Any, stem: Path) -> list[Path]:
    """``fig`` as ``stem.png`` and ``stem.pdf`` (at most ``MAX_WIDTH_IN`` wide, its titles in the PNG); closes it."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    box = fit_width(fig)
    png, pdf = stem.with_suffix(".png"), stem.with_suffix(".pdf")
    titles = "\n".join(figure_titles(fig))
    fig.savefig(png, dpi=DPI, bbox_inches=box, metadata={"Software": None, TITLES_KEY: titles})
    fig.savefig(pdf, bbox_inches=box, metadata=_PDF_META)
    plt.close(fig)
    return [png, pdf]
