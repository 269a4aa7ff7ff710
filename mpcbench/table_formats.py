"""Tables as text: GitHub Markdown and booktabs LaTeX, written by hand (no tabulate, no jinja2).

Display tables (a :class:`pandas.DataFrame` of string cells) become a Markdown table (:func:`to_markdown`)
or a LaTeX ``table`` with its notes (:func:`to_latex`). The scale tier's tables
(:mod:`mpcbench.report_scale`) are written with these; they are the same functions as Table 4's
(:mod:`mpcbench.report`), which may import them from here.
"""

from __future__ import annotations

import math
from typing import Any

import pandas as pd

__all__ = ["tex", "to_latex", "to_markdown"]


def _text(v: Any) -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else str(v)


def to_markdown(df: pd.DataFrame) -> str:
    """A GitHub Markdown table of string cells."""

    def esc(v: Any) -> str:
        return _text(v).replace("|", "\\|").replace("\n", " ")

    cols = list(df.columns)
    lines = ["| " + " | ".join(esc(c) for c in cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, row in df.iterrows():
        lines.append("| " + " | ".join(esc(row[c]) for c in cols) + " |")
    return "\n".join(lines) + "\n"


_TEX = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "→": r"$\rightarrow$",
    "≤": r"$\leq$",
    "≥": r"$\geq$",
    "·": r"\textperiodcentered{}",
    "—": "---",
    "…": r"\dots{}",
}


def tex(v: Any) -> str:
    """A cell's text with LaTeX's special characters escaped."""
    return "".join(_TEX.get(ch, ch) for ch in _text(v))


def to_latex(df: pd.DataFrame, caption: str, label: str, notes: list[str] | tuple[str, ...] = ()) -> str:
    """A booktabs LaTeX table (needs ``booktabs`` and ``graphicx``), scaled to the text width; ``notes``
    (the footnotes) in small type under it, one paragraph each."""
    cols = list(df.columns)
    out = [
        r"\begin{table}[ht]",
        r"\centering\small",
        rf"\caption{{{tex(caption)}}}",
        rf"\label{{{label}}}",
        r"\resizebox{\textwidth}{!}{%",
        r"\begin{tabular}{" + "l" * len(cols) + "}",
        r"\toprule",
        " & ".join(tex(c) for c in cols) + r" \\",
        r"\midrule",
    ]
    for _, row in df.iterrows():
        out.append(" & ".join(tex(row[c]) for c in cols) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}}"]
    if notes:
        out += [r"\par\smallskip\footnotesize"] + [tex(n.replace("`", "")) + r"\par" for n in notes]
    out += [r"\end{table}"]
    return "\n".join(out) + "\n"
