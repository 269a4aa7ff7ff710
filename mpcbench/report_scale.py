"""The scale tier's table: the bundled family cells, their best-known references and every controller on them.

Made from the store alone (:mod:`mpcbench.report_data`), like Table 4, which is the small tier's table.
Per scale cell (:meth:`~mpcbench.report_data.StoreData.scenarios_in`): the best known value and its kind
(``proven``, ``cyclic``, ``windowed``; docs/spec.md section 5), the long-run upper bound, the window bound, the
gap (:attr:`mpcbench.records.Reference.gap`), and every controller's mean PPH over its seeds with its 95%
interval and % of the best known value (:func:`~mpcbench.report_data.cell_stats`, as Table 4 computes them).
The family policies (:mod:`mpcbench.sweep.family_policies`) get rows of their own: which family and
training seeds, which test cell and seed, zero-shot or not. A controller above its cell's reference by
more than a windowed count allows is named in a warning line of the notes
(:func:`~mpcbench.report_data.reference_warnings`).

Outputs (:func:`write_scale_tables`), under the store's root: ``table-scale.md`` (both tables and the
notes, :func:`scale_markdown`, also a section of ``report.md``), ``table-scale.csv`` (long form: one row per cell and controller, :class:`ScaleRow`) and
``table-scale.tex``; :func:`scale_summary_rows` gives the scale cells' rows of ``summary.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from .atomic import write_atomic
from .controllers import controller_kind
from .records import Reference, reference_text
from .report_data import (
    StoreData,
    StoredRun,
    best_classical,
    cell_stats,
    reference_warnings,
    round_or_none,
    summary_cell,
)
from .scenario import BundledCell, bundled_cells
from .table_formats import to_latex, to_markdown

__all__ = [
    "SCALE_FILES",
    "ScaleRow",
    "run_kind",
    "scale_notes",
    "scale_markdown",
    "scale_pages",
    "scale_reading",
    "scale_rows",
    "scale_summary_rows",
    "scale_tables",
    "write_scale_tables",
]

SCALE_FILES = ("table-scale.md", "table-scale.csv", "table-scale.tex")
TIER = "scale"

LEGEND = (
    "Scale tier: the bundled family cells (`mpcbench list --tier scale`). Best known: the cell's reference and "
    "its kind (proven, cyclic: the steady rate of a certified cycle, windowed: the windowed PPH of a stored "
    "replayable play); upper bound: the long-run bound; window bound: the bound on every play's windowed PPH; "
    "gap: (bound - best known) / bound with the bound of the reference's kind. Controller columns: mean PPH over "
    "seeds [95% bootstrap interval] · % of the best known value."
)


def run_kind(run: StoredRun) -> str:
    """The ``kind`` column of ``results.csv`` and ``table-scale.csv`` for a (cell, controller)'s runs: ``family
    policy`` (its job evaluated a family policy), ``learned`` (trained on this cell), else what the controller is
    (:func:`mpcbench.controllers.controller_kind`: ``rule``, ``optimum``, ``checkpoint``, ``user`` ...)."""
    if run.family_policy is not None:
        return "family policy"
    return "learned" if run.learned else controller_kind(run.controller)


@dataclass(frozen=True)
class ScaleRow:
    """One (scale cell, controller) of the scale table; the field order is the column order of the CSV.

    ``kind``: :func:`run_kind`; a ``family policy`` was trained on cells of the family (:attr:`training_seeds`;
    ``zero_shot`` when ``test_seed`` is none of them)."""

    cell: str
    family: str | None
    test_seed: int | None
    n_machines: int | None
    n_agv: int | None
    n_wpc: int | None
    reference_kind: str | None
    best_known_pph: float | None
    upper_bound_pph: float | None
    window_bound_pph: float | None
    gap: float | None
    controller: str
    kind: str
    training_seeds: str
    zero_shot: bool | None
    seeds: int
    pph: float | None
    ci_lo: float | None
    ci_hi: float | None
    pct: float | None
    pct_lo: float | None
    pct_hi: float | None
    deadlocks: int


def _window_bound(ref: Reference | None) -> float | None:
    wb = None if ref is None else getattr(ref, "window_bound_pph", None)
    return None if wb is None else float(wb)


def _gap(ref: Reference | None) -> float | None:
    g = None if ref is None else getattr(ref, "gap", None)
    return None if g is None else float(g)


def _cells() -> dict[str, BundledCell]:
    return {c.name: c for c in bundled_cells(TIER)}


def scale_rows(data: StoreData) -> list[ScaleRow]:
    """Every (scale cell, controller) with records, in the table's order (cells, then controllers)."""
    meta = _cells()
    rows = []
    for s in data.scenarios_in(TIER):
        ref = data.reference(s)
        info = data.info.get(s, {})
        cell = meta.get(s)
        for c in data.controllers:
            recs = data.runs.get((s, c))
            if not recs:
                continue
            st = cell_stats(recs, None if ref is None else ref.pph)
            fp = recs[0].family_policy
            kind = run_kind(recs[0])
            test_seed = fp.test_seed if fp is not None else cell.seed if cell is not None else None
            rows.append(
                ScaleRow(
                    cell=s,
                    family=None if cell is None else cell.family,
                    test_seed=test_seed,
                    n_machines=info.get("n_machines"),
                    n_agv=info.get("n_agv"),
                    n_wpc=info.get("n_wpc"),
                    reference_kind=None if ref is None else ref.kind.value,
                    best_known_pph=None if ref is None else round_or_none(ref.pph),
                    upper_bound_pph=None if ref is None else round_or_none(ref.upper_bound_pph),
                    window_bound_pph=round_or_none(_window_bound(ref)),
                    gap=round_or_none(_gap(ref), 6),
                    controller=c,
                    kind=kind,
                    training_seeds="" if fp is None else " ".join(str(x) for x in fp.training_seeds),
                    zero_shot=None if fp is None else fp.zero_shot,
                    seeds=st.seeds,
                    pph=st.pph,
                    ci_lo=st.ci_lo,
                    ci_hi=st.ci_hi,
                    pct=st.pct,
                    pct_lo=st.pct_lo,
                    pct_hi=st.pct_hi,
                    deadlocks=st.deadlocks,
                )
            )
    return rows


def _num(v: float | None, fmt: str = "{:.2f}") -> str:
    return "—" if v is None else fmt.format(v)


def _pph_text(r: ScaleRow) -> str:
    s = f"{r.pph:.1f} [{r.ci_lo:.1f}, {r.ci_hi:.1f}]"
    if r.pct is not None:
        s += f" · {r.pct:.1f}%"
    if r.deadlocks:
        s += f" · {r.deadlocks} DL"
    return s


def _size(r: ScaleRow) -> str:
    return "" if r.n_machines is None else f"{r.n_machines} M, {r.n_agv} AGV, {r.n_wpc} WPC"


def scale_tables(data: StoreData) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The scale table as display strings: one row per cell (its reference, then a column per controller
    trained or evaluated on the cell), and one row per family-policy evaluation (empty when there is none)."""
    rows = scale_rows(data)
    cols = [c for c in data.controllers if any(r.controller == c and r.kind != "family policy" for r in rows)]
    main = []
    for s in data.scenarios_in(TIER):
        mine = {r.controller: r for r in rows if r.cell == s}
        ref = data.reference(s)
        first = next(iter(mine.values()), None)
        t = {
            "Cell": s,
            "Size": "" if first is None else _size(first),
            "Best known": "—" if ref is None else reference_text(ref.pph),
            "Kind": "—" if ref is None else ref.kind.value,
            "Upper bound": _num(None if ref is None else ref.upper_bound_pph),
            "Window bound": _num(_window_bound(ref)),
            "Gap": _num(None if _gap(ref) is None else 100 * _gap(ref), "{:.1f}%"),
        }
        for c in cols:
            r = mine.get(c)
            t[c] = "—" if r is None or r.kind == "family policy" else _pph_text(r)
        main.append(t)
    zero = [
        {
            "Policy": r.controller,
            "Family": r.family or "—",
            "Training seeds": r.training_seeds or "—",
            "Test cell": r.cell,
            "Test seed": "—" if r.test_seed is None else str(r.test_seed),
            "Zero-shot": "yes" if r.zero_shot else "no (a training cell)",
            "PPH": _pph_text(r),
            "Seeds": str(r.seeds),
        }
        for r in rows
        if r.kind == "family policy"
    ]
    return pd.DataFrame(main), pd.DataFrame(zero)


READING = (
    "How to read it. A scale cell's reference is its best known value: `proven` where a certified cycle meets a "
    "valid bound (the optimum), else `cyclic` (the steady rate of a certified repeating cycle, below the long-run "
    "bound) or `windowed` (what a stored play from the empty cell scores in the 10-hour window, replayable with "
    "`mpcbench replay`, below the window bound: a bound on every play's windowed PPH). The true optimum lies "
    "between the best known value and that bound, and the gap is the distance between them, so a controller's "
    "% of best known overstates its % of the optimum by up to the gap: at x% of a best known value g under its "
    "bound, it is between x·(1 - g) and x% of the optimum."
)


def scale_reading(data: StoreData) -> str:
    """:data:`READING`, and the widest gap of the store's scale cells as an example, computed from its best rule:
    ``On jobshop-20-seed0 nearest is at 97.6% of a best known value 15.4% under its bound: between 82.6% and
    97.6% of the optimum.``; "" without a scale cell."""
    cells = [(s, data.reference(s)) for s in data.scenarios_in(TIER)]
    cells = [(s, ref) for s, ref in cells if ref is not None and ref.best_known and ref.gap]
    if not data.scenarios_in(TIER):
        return ""
    if not cells:
        return READING
    s, ref = max(cells, key=lambda c: (c[1].gap, c[0]))
    stats = {c: cell_stats(recs, ref.pph) for (sc, c), recs in data.runs.items() if sc == s}
    best = best_classical(stats)
    if best is None:
        return READING
    pct, gap = stats[best].pct, float(ref.gap)
    return (
        f"{READING} On {s}, the widest gap here, {best} is at {pct:.1f}% of a best known value {100 * gap:.1f}% "
        f"under its bound: between {pct * (1 - gap):.1f}% and {pct:.1f}% of the optimum."
    )


def scale_notes(data: StoreData) -> list[str]:
    """The notes under the scale table: what no value means, deadlocks, the learned agents' seeds, and a warning
    line for every controller above its cell's reference (:func:`~mpcbench.report_data.reference_warnings`)."""
    rows = scale_rows(data)
    main, _ = scale_tables(data)
    notes = []
    if any(str(v) == "—" for col in main.columns for v in main[col]):
        notes.append("`—`: no value (no reference solved for the cell, no such bound, or the controller did not run).")
    if any(r.deadlocks for r in rows):
        notes.append("`DL`: runs that deadlocked the cell (each scores what it finished in the window).")
    learned = sorted({(r.controller, r.seeds) for r in rows if r.kind == "learned"})
    if learned:
        notes.append(
            "Learned agents: mean over their training seeds ("
            + ", ".join(f"{c} {n}" for c, n in learned)
            + "), each scored greedily from the empty cell; "
            + "; ".join(_training_text(data, c) for c in dict.fromkeys(c for c, _ in learned))
            + "."
        )
    if any(r.kind == "family policy" for r in rows):
        notes.append(
            "Family policies: one policy per family, trained on the cells of the training seeds and evaluated on the "
            "bundled cell of the test seed; zero-shot when that seed is not among the training seeds."
        )
    return notes + reference_warnings(data, data.scenarios_in(TIER))


def _training_text(data: StoreData, agent: str) -> str:
    """How a learned agent trained on the scale cells, from its records: the actions per training run, and the
    configuration (its records' ``overrides``) by cell, e.g. ``ppo trained 400,000 actions a seed, with
    gamma_per_s = 0.999, least_loaded_drops and ready_first on line-12-seed0 and line-20-seed0, with its
    defaults on line-6-seed0``."""
    by_config: dict[str, list[str]] = {}
    actions = set()
    for s in data.scenarios_in(TIER):
        recs = data.runs.get((s, agent)) or []
        if not recs:
            continue
        actions |= {r.result.train_actions for r in recs if r.result.train_actions}
        over = recs[0].config.get("overrides") or {}
        what = _and([k if v is True else f"{k} = {v}" for k, v in sorted(over.items())]) or "its defaults"
        by_config.setdefault(what, []).append(s)
    budget = " or ".join(f"{a:,}" for a in sorted(actions))
    return f"{agent} trained {budget} actions a seed, " + ", ".join(
        f"with {what} on {_and(cells)}" for what, cells in by_config.items()
    )


def _and(items: list[str]) -> str:
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]


def _notes_md(notes: list[str]) -> str:
    return LEGEND + "\n" + ("\n" + "\n".join(f"- {n}" for n in notes) + "\n" if notes else "")


def scale_markdown(data: StoreData) -> str:
    """The scale tier's section in Markdown (``table-scale.md``, and a section of ``report.md``): the table, the
    family policies' rows and the notes; "" when the store has no scale cell."""
    if not data.scenarios_in(TIER):
        return ""
    main, zero = scale_tables(data)
    md = "## Scale tier\n\n" + scale_reading(data) + "\n\n" + to_markdown(main)
    if len(zero):
        md += "\n### Family policies\n\n" + to_markdown(zero)
    return md + "\n" + _notes_md(scale_notes(data))


def scale_pages(data: StoreData) -> dict[str, str]:
    """The text of ``table-scale.md``, ``table-scale.csv`` and ``table-scale.tex``, by name; {} when the store
    has no scale cell."""
    if not data.scenarios_in(TIER):
        return {}
    main, zero = scale_tables(data)
    fields = [f.name for f in dataclasses.fields(ScaleRow)]
    longdf = pd.DataFrame([dataclasses.asdict(r) for r in scale_rows(data)], columns=fields)
    notes = [LEGEND, *scale_notes(data)]
    tex = to_latex(main, "The scale tier: best-known references and every controller", "tab:mpcbench-scale", notes)
    if len(zero):
        tex += to_latex(zero, "The scale tier: family policies", "tab:mpcbench-scale-policies")
    md, csv = scale_markdown(data), longdf.to_csv(index=False, float_format="%.6g", lineterminator="\n")
    return dict(zip(SCALE_FILES, (md, csv, tex), strict=True))


def write_scale_tables(data: StoreData, out: str | Path) -> list[Path]:
    """``table-scale.md``, ``table-scale.csv`` and ``table-scale.tex`` under ``out`` (atomically); [] and nothing
    written when the store has no scale cell."""
    paths = []
    for name, text in scale_pages(data).items():
        write_atomic(Path(out) / name, text)
        paths.append(Path(out) / name)
    return paths


SUMMARY_COLUMNS = (
    "scenario",
    "reference PPH",
    "best classical rule",
    "random",
    "ppo-paper (the paper's PPO)",
    "ppo (actor-critic)",
)  # summary.md's columns (mpcbench.report.summary_table), so that the scale rows join its table


def scale_summary_rows(data: StoreData) -> pd.DataFrame:
    """The scale cells' rows of ``summary.md``, with its columns (:data:`SUMMARY_COLUMNS`): the best known value
    with its kind and gap, the best classical rule, ``random``, ``ppo-paper`` and ``ppo`` (% of the best known)."""
    rows = []
    for s in data.scenarios_in(TIER):
        ref = data.reference(s)
        stats = {
            c: cell_stats(recs, None if ref is None else ref.pph) for (sc, c), recs in data.runs.items() if sc == s
        }
        best = best_classical(stats)
        if ref is None:
            value = "—"
        else:
            gap = _gap(ref)
            value = f"{reference_text(ref.pph)}{'' if ref.proven else '*'} ({ref.kind.value}"
            value += ")" if gap is None else f"; gap {100 * gap:.1f}%)"
        rows.append(
            dict(
                zip(
                    SUMMARY_COLUMNS,
                    (
                        s,
                        value,
                        summary_cell(stats.get(best), best or ""),
                        summary_cell(stats.get("random")),
                        summary_cell(stats.get("ppo-paper")),
                        summary_cell(stats.get("ppo")),
                    ),
                    strict=True,
                )
            )
        )
    return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))
