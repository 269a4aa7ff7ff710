"""``mpcbench report``: Table 4 of the paper regenerated from a results store, and the figures.

Everything here is made from the store alone, as :mod:`mpcbench.report_data`
reads and groups it: no simulation, no training, so a report can be rebuilt
anywhere from the records of a run. The figures (:mod:`mpcbench.figures`) draw
on the same data; this module calls them, they never call back.

Outputs, under the store's root:

* ``table4.md``, ``table4.csv``, ``table4.tex``: one row per scenario: set,
  environment, product, agent, optimal PPH (``*`` when only a best known value,
  with its bound), the paper's published learned PPH (:mod:`mpcbench.paper`), the
  learned PPH measured greedy and sampled from the empty cell (each with the
  training seeds that came within 1% of the optimum), then one column per controller: mean PPH over
  seeds with its 95% bootstrap interval (:func:`mpcbench.bench.confidence_interval`;
  a point when every seed scores the same), % of the optimum, how many seeds
  came within 1% of it, and deadlocks;
* ``results.csv``: the same numbers in long form, one row per (scenario, controller);
* ``README.md``: which commit made which records (:mod:`mpcbench.report_provenance`);
* ``report.md``: the command line, the versions, the tables (with the footnotes of :func:`footnotes`:
  only the symbols a table uses) and the figures; never rewritten poorer than it is
  (:func:`write_report`, :class:`ReportWouldDegrade`);
* ``figures/``: PNG and PDF (see :mod:`mpcbench.figures`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import statistics
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd

from .atomic import write_atomic
from .errors import UserError
from .paper import PAPER, published
from .records import OptimumResult, pph_text, reference_text
from .report_data import (
    CellStats,
    StoreData,
    StoredRun,
    best_classical,
    cell_stats,
    load_store,
    primary_learned,
    reference_pph,
    reference_warnings,
    round_or_none,
    summary_cell,
)
from .report_provenance import PROVENANCE_FILE, provenance_markdown
from .report_scale import run_kind, scale_markdown, scale_pages, scale_summary_rows, write_scale_tables
from .table_formats import to_latex, to_markdown

__all__ = [
    "COMPARISON_DOC",
    "LEGEND",
    "WINDOW_NOTE",
    "ReportWouldDegrade",
    "StoreData",
    "controller_table",
    "footnotes",
    "generated_pages",
    "load_store",
    "sampled_stats",
    "summary_rows",
    "summary_table",
    "table4",
    "table_pages",
    "training_stop_text",
    "to_latex",
    "to_markdown",
    "write_report",
    "write_tables",
]


def controller_table(data: StoreData) -> pd.DataFrame:
    """Long form: one row per (scenario, controller) with the cell's reference (its value, kind, the bound of
    its kind and the gap; the cyclic stage's certified value beside it, named so) and the numbers of
    :func:`cell_stats`, whose ``pct`` is of the reference."""
    rows = []
    for s in data.scenarios:
        opt = data.optimum.get(s)
        ref = None if opt is None else opt.reference
        for c in data.controllers:
            recs = data.runs.get((s, c))
            if not recs:
                continue
            rows.append(
                {
                    "scenario": s,
                    "controller": c,
                    "kind": run_kind(recs[0]),
                    "reference_pph": None if ref is None else ref.pph,
                    "reference_kind": None if ref is None else ref.kind.value,
                    "reference_bound": None if ref is None else ref.bound_pph,
                    "gap": None if opt is None else opt.gap,
                    "cyclic_stage_pph": None if opt is None else opt.cyclic.pph,
                    **dataclasses.asdict(cell_stats(recs, None if ref is None else ref.pph)),
                }
            )
    return pd.DataFrame(rows)


def _environment(i: dict[str, Any]) -> str:
    def one(v: Any) -> str:
        if isinstance(v, list):
            return str(v[0]) if len(set(v)) == 1 else "/".join(map(str, v))
        return str(v)

    if "n_machines" not in i:
        return ""
    return (
        f"n_M = {i['n_machines']}, n_V = {i['n_agv']}, n_buf = {one(i['n_buf'])}, "
        f"n_WPC = {i['n_wpc']}, n_dl = {one(i['n_dl'])}"
    )


def _availability_bound(o: OptimumResult | None) -> float | None:
    """The availability-adjusted bound of a stochastic scenario's optimum row; None on a deterministic one."""
    ref = None if o is None else o.reference
    return None if ref is None or not ref.is_bound else ref.pph


def _optimal_text(o: OptimumResult | None) -> str:
    """The reference as a table cell: a proven value plain, a best known value marked ``*`` with its kind and
    the bound of that kind, a stochastic cell's deterministic twin and availability bound, both labelled."""
    if o is None:
        return "—"
    ref = o.reference
    if ref is None:
        ub = o.bounds.long_run
        return "—" if ub is None else f"— (≤ {reference_text(ub)})"
    if ref.is_bound:
        det = None if o.sweep is None else o.sweep.deterministic
        dv = None if det is None else det.pph
        dtxt = "det. —" if not dv else f"det. {reference_text(float(dv))}{'' if det.proven else '*'}"
        return f"{dtxt} · ≤ {reference_text(ref.pph)} (avail.)"
    if ref.proven:
        return reference_text(ref.pph)
    b = ref.bound_pph
    bound = "" if b is None else f"; ≤ {reference_text(b)}"
    return f"{reference_text(ref.pph)}* ({ref.kind.value}{bound})"


def _cell_text(st: CellStats, optimum: bool = True, of_bound: bool = False) -> str:
    s = f"{st.pph:.1f} [{st.ci_lo:.1f}, {st.ci_hi:.1f}]"
    if optimum and st.pct is not None:
        if of_bound:
            s += f" · {st.pct:.1f}% of bound · {st.seeds} seeds"
        else:
            s += f" · {st.pct:.1f}% · {st.within_1pct}/{st.seeds}"
    if st.deadlocks:
        s += f" · {st.deadlocks} DL"
    return s


def _agent_text(data: StoreData, s: str, agent: str | None) -> str:
    """The Agent column: the agent, its environments and how its training runs stopped, from the records (each
    run's episodes, and whether its convergence criterion stopped it before the episode budget)."""
    if agent is None:
        return "—"
    recs = data.runs.get((s, agent))
    if not recs:
        return "—"
    c = recs[0].config
    return f"{agent} (Table 3), {c.get('envs')} envs, " + training_stop_text(recs)


def training_stop_text(runs: list[StoredRun]) -> str:
    """How a learned agent's training runs stopped, from their records: ``1000 episodes`` when each ran its
    budget; else the episodes they ran and how many its convergence criterion stopped, e.g. ``201-788
    episodes, 10/10 stopped by the convergence criterion (at most 1000)``."""
    trained = [r for r in runs if r.result.train is not None]
    budget = runs[0].config.get("episodes")
    if not trained:
        return f"{budget} episodes"
    episodes = sorted(int(r.result.train.episodes) for r in trained)  # type: ignore[union-attr]
    stopped = sum(bool(r.result.train.converged) for r in trained)  # type: ignore[union-attr]
    span = str(episodes[0]) if episodes[0] == episodes[-1] else f"{episodes[0]}-{episodes[-1]}"
    if not stopped:
        return f"{span} episodes"
    return f"{span} episodes, {stopped}/{len(trained)} stopped by the convergence criterion (at most {budget})"


def _learned_text(st: CellStats) -> str:
    """A learned column's cell: mean [95% interval] over training seeds, how many came within 1% of the
    optimum (reached 99% of it) and the 95% interval of that share, e.g. ``44.7 [37.9, 55.0] · 2/10 (6-51%)``."""
    s = f"{st.pph:.1f} [{st.ci_lo:.1f}, {st.ci_hi:.1f}]"
    if st.within_1pct is not None:
        s += f" · {st.within_1pct}/{st.seeds}"
        if st.within_lo is not None and st.within_hi is not None:
            s += f" ({100 * st.within_lo:.0f}-{100 * st.within_hi:.0f}%)"
    return s


def sampled_stats(runs: list[StoredRun], optimum: float | None) -> CellStats | None:
    """The sampled evaluation of a learned agent's checkpoints (:attr:`RunRecord.sampled_pph`): one value per
    training seed (the mean over its sampling seeds) through :func:`cell_stats`, so that its interval and its
    "within 1%" count are the greedy column's; None when no record of ``runs`` has one."""
    with_sampled = [r for r in runs if r.result.sampled_pph]
    if not with_sampled:
        return None
    means = [
        dataclasses.replace(r, result=dataclasses.replace(r.result, pph=statistics.fmean(r.result.sampled_pph)))
        for r in with_sampled
    ]
    return cell_stats(means, optimum)


def table4(data: StoreData) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Table 4 as display strings and as numbers (same rows): ``(text, numeric)``."""
    agent = primary_learned(data)
    cols = data.columns
    text_rows, num_rows = [], []
    for s in data.scenarios:
        i, o = data.info.get(s, {}), data.optimum.get(s)
        reference = None if o is None else o.reference
        ab = _availability_bound(o)
        ref = reference_pph(o)  # % column: of the reference (the optimum, best known, or the availability bound)
        opt = None if reference is None or reference.is_bound else reference.pph  # learned "within 1%" counts
        t: dict[str, Any] = {
            "Set": s,
            "Environment": _environment(i),
            "Product": "; ".join(i.get("products", [])),
            "Agent": _agent_text(data, s, agent),
            "Reference PPH": _optimal_text(o),
        }
        n: dict[str, Any] = {
            "set": s,
            "environment": t["Environment"],
            "product": t["Product"],
            "agent": t["Agent"],
            "reference_pph": None if reference is None else reference.pph,
            "reference_kind": None if reference is None else reference.kind.value,
            "reference_bound": None if reference is None else round_or_none(reference.bound_pph),
            "gap": None if o is None else o.gap,
            "deterministic_optimum_pph": None
            if o is None or o.sweep is None or o.sweep.deterministic is None
            else round_or_none(o.sweep.deterministic.pph),
            "availability_bound_pph": round_or_none(ab),
        }
        pub = published(s)
        t["published"] = "—" if pub is None else pub.printed
        n["published_pph"] = None if pub is None else pub.pph
        lrec = data.runs.get((s, agent)) if agent else None
        lst = cell_stats(lrec, opt) if lrec else None
        t["Learned PPH"] = "—" if lst is None else _learned_text(lst)
        n.update(
            learned_pph=None if lst is None else lst.pph,
            learned_ci_lo=None if lst is None else lst.ci_lo,
            learned_ci_hi=None if lst is None else lst.ci_hi,
            learned_within_1pct=None if lst is None else lst.within_1pct,
            learned_within_lo=None if lst is None else lst.within_lo,
            learned_within_hi=None if lst is None else lst.within_hi,
            learned_seeds=None if lst is None else lst.seeds,
        )
        sst = sampled_stats(lrec, opt) if lrec else None
        t["Learned PPH, sampled"] = "—" if sst is None else _learned_text(sst)
        n.update(
            sampled_pph=None if sst is None else sst.pph,
            sampled_ci_lo=None if sst is None else sst.ci_lo,
            sampled_ci_hi=None if sst is None else sst.ci_hi,
            sampled_within_1pct=None if sst is None else sst.within_1pct,
            sampled_within_lo=None if sst is None else sst.within_lo,
            sampled_within_hi=None if sst is None else sst.within_hi,
            sampled_seeds=None if sst is None else sst.seeds,
        )
        for c in cols:
            recs = data.runs.get((s, c))
            st = cell_stats(recs, ref) if recs else None
            t[c] = "—" if st is None else _cell_text(st, of_bound=ab is not None)
            for k in ("pph", "ci_lo", "ci_hi", "pct", "within_1pct", "seeds", "deadlocks"):
                n[f"{c}_{k}"] = None if st is None else getattr(st, k)
        text_rows.append(t)
        num_rows.append(n)
    return pd.DataFrame(text_rows), pd.DataFrame(num_rows)


COMPARISON_DOC = "docs/paper-comparison.md"  # why the measured learned PPH differs from the paper's, set by set

LEGEND = (
    "Reference PPH: the optimum where it is proven (a certified cycle that a valid bound meets), else the best known "
    "value (`*`). Controller columns: mean PPH over seeds [95% bootstrap interval] · % of the reference · seeds "
    "within 1% of it / seeds. "
    f"published: the paper's Learned PPH ({PAPER}, Table 4; `mpcbench/paper.py` gives each value's source). "
    "Learned PPH: the agent of the Agent column, its greedy policy from the empty cell, mean over training seeds "
    "[95% interval] · training seeds within 1% of the reference (99% of it reached) / training seeds (the 95% "
    "Wilson interval of that share: a count of 10 seeds is a sample, and the same seed may train to another policy "
    "with another CPU's vector kernels, so read the count with its interval); "
    "Learned PPH, sampled: the same checkpoints sampling their actions (as the paper's agent plays), from the "
    "empty cell, per checkpoint the mean over its sampling seeds, then as the greedy column (— where the store's "
    f"records have no sampled evaluation). Why measured and published differ: {COMPARISON_DOC}."
)  # what every Table 4 says; the symbols it uses are explained by :func:`footnotes`

WINDOW_NOTE = (
    "a windowed PPH counts the products dropped in the 10-hour window, so it moves in steps of 0.1 and can exceed "
    "the long-run optimum by a step or so, because the window holds products whose work began before it opened"
)


def footnotes(text: pd.DataFrame, num: pd.DataFrame) -> list[str]:
    """One note per symbol the table uses (``text`` and ``num`` as :func:`table4` returns them): ``*``, ``—``,
    ``DL``, ``det.``/``avail.``, and the values above 100% of a proven optimum (with why). A symbol that
    does not appear gets no note."""
    cells = [str(v) for col in text.columns for v in text[col]]
    optimal = [str(v) for v in text["Reference PPH"]] if "Reference PPH" in text else []
    controllers = [c for c in text.columns if c not in _DESCRIPTIVE]
    notes = []
    notes.append(
        "Reference PPH: the cell's reference (the paper's Optimal PPH where it is proven); every % column of a row is "
        "of it."
    )
    if any("*" in v for v in optimal):
        notes.append(
            "`*`: best known value, not proven optimal, with its kind and the upper bound of that kind `(…; ≤ …)`: "
            "`cyclic`, the steady rate of a certified cycle, below the long-run bound; `windowed`, the windowed PPH "
            "of a stored replayable play, below the window bound. The optimum lies between the two."
        )
    empty = []
    if any(v.startswith("—") for v in optimal):
        empty.append("under Reference PPH, the scenario has no reference (no optimum solved, or none with a value)")
    if "published" in text and any(str(v) == "—" for v in text["published"]):
        empty.append("under published, the paper has no such cell (only its five parameter sets)")
    if "Learned PPH, sampled" in text and any(
        str(v) == "—" and str(g) != "—" for v, g in zip(text["Learned PPH, sampled"], text["Learned PPH"], strict=True)
    ):
        empty.append(
            "under Learned PPH, sampled, the agent's training records carry no sampled evaluation (the sweep makes "
            "one for ppo-paper only, and records trained before it did have none)"
        )
    if any(str(v) == "—" for c in ("Agent", "Learned PPH", *controllers) if c in text for v in text[c]):
        empty.append("elsewhere, that agent or controller was not run on the scenario (no record)")
    if empty:
        notes.append("`—`: no value: " + "; ".join(empty) + ".")
    if any(" DL" in v for v in cells):
        notes.append("`DL`: runs that deadlocked the cell (each scores what it finished in the window).")
    if any("det." in v for v in optimal):
        notes.append(
            "Stochastic scenarios (breakdowns, noise): `det.` is the optimum of the same cell without its dynamics "
            "(a reference, not a bound), `≤ … (avail.)` the availability-adjusted upper bound on the long-run "
            "expected PPH (machine availability and expected processing times, "
            "`mpcbench.bounds.availability_bounds`); their controller columns give % of that bound."
        )
    above = _above_proven(text, num, controllers)
    if above:
        notes.append(f"Above a proven optimum ({'; '.join(above)}): {WINDOW_NOTE}.")
    return notes


_DESCRIPTIVE = (
    "Set",
    "Environment",
    "Product",
    "Agent",
    "Reference PPH",
    "published",
    "Learned PPH",
    "Learned PPH, sampled",
)


def _above_proven(text: pd.DataFrame, num: pd.DataFrame, controllers: list[str]) -> list[str]:
    """The cells of ``text`` whose % is above 100 of a proven optimum: ``set, controller PPH > optimum``."""
    out = []
    for (_, t), (_, n) in zip(text.iterrows(), num.iterrows(), strict=True):
        if n.get("reference_kind") != "proven":
            continue
        if not _missing(n.get("availability_bound_pph")):
            continue
        for c in controllers:
            pct = n.get(f"{c}_pct")
            if not _missing(pct) and pct > 100:
                out.append(f"{t['Set']}, {c} {pph_text(n[f'{c}_pph'])} > {reference_text(n['reference_pph'])}")
    return out


def _missing(v: Any) -> bool:
    """An empty cell of a numeric table: None or NaN."""
    return v is None or (isinstance(v, float) and math.isnan(v))


def _notes_md(text: pd.DataFrame, num: pd.DataFrame) -> str:
    """The legend and the footnotes under a Markdown Table 4."""
    notes = footnotes(text, num)
    return LEGEND + "\n" + ("\n" + "\n".join(f"- {n}" for n in notes) + "\n" if notes else "")


# ----------------------------------------------------------------------------------
# Formats (written by hand: no tabulate, no jinja2)
# ----------------------------------------------------------------------------------


# ----------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------


def table_pages(data: StoreData, out: str | Path) -> dict[str, str]:
    """The text of every table file the report writes, by name under the store: ``table4.md``, ``table4.csv``,
    ``table4.tex``, ``results.csv``, ``summary.md`` (the README's short table, :func:`summary_table`),
    ``README.md`` (which commit made which records, :func:`mpcbench.report_provenance.provenance_markdown`) and
    the scale tier's (:func:`mpcbench.report_scale.scale_pages`)."""
    small = data.restricted("small")  # Table 4 is the paper-style table of the small tier
    text, num = table4(small)
    tex = to_latex(
        text,
        "Table 4 of Mayer et al. (2021) regenerated: optimal and learned PPH, and every controller",
        "tab:mpcbench",
        [LEGEND, *footnotes(text, num)],
    )
    pages = {
        "table4.md": to_markdown(text) + "\n" + _notes_md(text, num),
        "table4.csv": num.to_csv(index=False, float_format="%.4g", lineterminator="\n"),
        "table4.tex": tex,
        "results.csv": controller_table(data).to_csv(index=False, float_format="%.6g", lineterminator="\n"),
        "summary.md": to_markdown(summary_rows(data)) + "\n",
        PROVENANCE_FILE: provenance_markdown(data, Path(out)),
    }
    return pages | scale_pages(data)


def write_tables(out: str | Path, data: StoreData | None = None) -> list[Path]:
    """Every table file of :func:`table_pages` under ``out``: the small tier's and the store's ``README.md``, then
    the scale tier's (:func:`mpcbench.report_scale.write_scale_tables`); returns their paths."""
    outp = Path(out)
    data = data or load_store(outp)
    paths = []
    scale = scale_pages(data)
    for name, text in table_pages(data, outp).items():
        if name in scale:
            continue
        # each file atomically: an interrupted report leaves every file either as it was or new, never cut short
        write_atomic(outp / name, text)
        paths.append(outp / name)
    return paths + write_scale_tables(data, outp)


def generated_pages(out: str | Path, data: StoreData | None = None) -> dict[str, str]:
    """What ``mpcbench report`` would write under the store ``out`` from its records, figures aside, computed in
    memory: :func:`table_pages` and ``report.md``, whose figure lines name the figures the report draws
    (:func:`mpcbench.figures.figure_tasks`) with the titles their PNGs under ``out/figures`` carry. What a test
    compares with the committed text: it differs exactly when the report has not been rerun since the records
    (or the report's code) changed."""
    from .figures import figure_tasks, read_titles

    outp = Path(out)
    data = data or load_store(outp)
    tasks, errors = figure_tasks(data, outp / "figures", outp)
    figs = [outp / "figures" / f"{name}{ext}" for name, _, _ in tasks for ext in (".png", ".pdf")]
    titles = {p.name: read_titles(p) for p in figs if p.suffix == ".png" and p.is_file()}
    return table_pages(data, outp) | {"report.md": _report_md(data, outp, figs, errors, titles=titles)}


class ReportWouldDegrade(UserError):
    """``report.md`` exists and shows something (a figure) that the store can no longer make: rewriting it
    would lose it. Names what, and how to proceed (another ``--out``, or ``allow_partial``)."""


def write_report(
    out: str | Path,
    *,
    figures: bool = True,
    allow_partial: bool = False,
    jobs: int = 1,
    progress: Callable[[str, int, int], None] | None = None,
) -> list[Path]:
    """Tables, figures and ``report.md`` from the store at ``out``; returns the files written.

    ``progress(stage, done, total)`` hears of each stage (``reading the store``, ``drawing the figures`` with the
    figures drawn of those to draw, ``writing the tables``), for a display that only the caller makes.

    An existing ``report.md`` is never silently made poorer: when it shows a figure that this report
    would leave out (the learning curves of a store whose ``runs/`` folder is not there, or every figure
    with ``figures=False``), nothing is written and :class:`ReportWouldDegrade` says what and why, unless
    ``allow_partial``. The figures are drawn into a scratch folder first and moved into ``figures/``
    only when the report is written; ``jobs`` processes draw them (:func:`mpcbench.figures.draw_all`). The
    report owns ``figures/``: a PNG or PDF there that it did not draw this time is removed, so every figure in
    the folder is one ``report.md`` shows.
    """
    outp = Path(out)
    say = progress or (lambda _stage, _done, _total: None)
    say("reading the store", 0, 0)
    data = load_store(outp)
    with tempfile.TemporaryDirectory(prefix=".report-", dir=outp) as scratch:
        drawn: list[Path] = []
        fig_errors: list[str] = []
        if figures:
            from .figures import draw_all

            drawn, fig_errors = draw_all(
                data, Path(scratch) / "figures", outp, jobs=jobs, progress=lambda d, t: say("drawing the figures", d, t)
            )
        figs = [outp / "figures" / p.name for p in drawn]
        md = _report_md(data, outp, figs, fig_errors, titles=_titles(drawn))
        lost = _figures_lost(outp / "report.md", md)
        if lost and not allow_partial:
            raise ReportWouldDegrade(_degrade_message(outp, lost, fig_errors, figures))
        say("writing the tables", 0, 0)
        written = write_tables(outp, data)
        if drawn:
            figs[0].parent.mkdir(parents=True, exist_ok=True)
        for src, dst in zip(drawn, figs, strict=True):
            os.replace(src, dst)
        if figures:  # the report owns its figure folder: a figure it did not draw this time is stale
            for stale in sorted(set((outp / "figures").glob("*.p[nd][gf]")) - set(figs)):
                stale.unlink()
    written += figs
    write_atomic(outp / "report.md", md)
    written.append(outp / "report.md")
    return written


_IMAGE = re.compile(r"!\[([^\]]*)\]\(([^)]+)\)")


def _figures_lost(existing: Path, new_md: str) -> list[str]:
    """The figures (their names) that ``existing`` (a report.md, if there is one) shows and ``new_md`` does not."""
    try:
        old = existing.read_text(encoding="utf-8")
    except OSError:
        return []
    have = {m.group(1) for m in _IMAGE.finditer(new_md)}
    return [name for name in dict.fromkeys(m.group(1) for m in _IMAGE.finditer(old)) if name not in have]


def _degrade_message(out: Path, lost: list[str], errors: list[str], figures: bool) -> str:
    why = {e.split(":", 1)[0]: e.split(":", 1)[1].strip() for e in errors if ":" in e}
    what = "; ".join(f"{n} ({why[n]})" if n in why else n for n in lost)
    if not figures:
        what += " (--no-figures)"
    return (
        f"report: {out / 'report.md'} shows figures this store cannot make now: {what}. Nothing was written. "
        f"Write the report elsewhere (`mpcbench report --out ELSEWHERE` on a copy of the store), restore what is "
        f"missing (e.g. the training runs' curves under {out / 'runs'}), or pass --allow-partial to rewrite it "
        "without them."
    )


def _titles(drawn: list[Path]) -> dict[str, list[str]]:
    """Each drawn PNG's titles (:func:`mpcbench.figures.read_titles`), by file name: what report.md records."""
    from .figures import read_titles

    return {p.name: read_titles(p) for p in drawn if p.suffix == ".png"}


def _report_md(
    data: StoreData, out: Path, figs: list[Path], errors: list[str], titles: dict[str, list[str]] | None = None
) -> str:
    m = data.manifest or {}
    small = data.restricted("small")
    text, num = table4(small)
    lines = ["# mpcbench results", ""]
    if m.get("command"):
        lines += ["Made by", "", "```", m["command"], "```", ""]
    if m:
        wall = (m.get("outcome") or {}).get("wall_s")
        extra = f", {wall / 60:.1f} min wall" if wall else ""
        lines.append(
            f"Run started {m.get('started', '?')} on {m.get('cpus', '?')} CPU(s), {m.get('jobs', '?')} worker(s){extra}."
        )
        if m.get("status") != "complete":
            lines.append(
                f"Status: **{m.get('status', 'unknown')}** (some records are missing; run the command again to finish)."
            )
        lines.append("")
    if m.get("versions"):
        lines += ["Versions: " + ", ".join(f"{k} {v}" for k, v in m["versions"].items()), ""]
    warnings = reference_warnings(data)
    if warnings:
        lines += ["## Above the reference", "", *[f"- **{w}**" for w in warnings], ""]
    lines += ["## Table 4, regenerated", "", to_markdown(text), _notes_md(text, num)]
    for s in small.scenarios:
        o = data.optimum.get(s)
        line = None if o is None else certificate_line(o)
        if line:
            lines.append(f"- {s}: {line}")
    lines.append("")
    scale = scale_markdown(data)
    if scale:
        lines += [scale, ""]
    if figs:
        lines += ["## Figures", ""]
        from .figures import fig5_reached

        cfg = m.get("config") or {}
        scen, agent = cfg.get("curve_scenario", "paper-set-1"), cfg.get("curve_agent", "ppo-paper")
        reached = fig5_reached(data, scen, agent)
        if reached:
            each = "; ".join(f"{n} environments: {reached[n].split(': ', 1)[1]}" for n in sorted(reached))
            lines += [
                f"Fig. 5 ({agent} on {scen}), the greedy policy of each training seed at the optimum (within 1%) "
                f"from the empty cell: {each}.",
                "",
            ]
        for p in figs:
            if p.suffix == ".png":
                rel = p.relative_to(out).as_posix()
                shown = " · ".join((titles or {}).get(p.name, []))
                lines += [f"![{p.stem}]({rel})", "", f"`{p.name}`: {shown}" if shown else f"`{p.name}`", ""]
    if errors:
        lines += ["Figures not drawn:", ""] + [f"- {e}" for e in errors] + [""]
    lines += [
        "Files: `table4.md`, `table4.csv`, `table4.tex`, `results.csv` (one row per scenario and controller), "
        "`records/` (one JSON record per scenario, controller and seed), `figures/` (PNG and PDF).",
        "",
    ]
    if data.ignored:
        lines += ["Records not used: " + ", ".join(f"{n} {k}" for k, n in sorted(data.ignored.items())), ""]
    return "\n".join(lines)


def certificate_line(o: OptimumResult) -> str | None:
    """One line naming a cell's reference and its certificate: the cycle (whole when short, else its length,
    period and first actions) or the stored play; None without a reference."""
    ref = o.reference
    if ref is None:
        return None
    if o.certificate == "play":
        return f"{ref.describe()}, certified by the stored play `{o.play}` (`mpcbench replay` re-checks it)"
    sched = o.schedule
    if o.certificate != "cycle" or sched is None:
        return ref.describe()
    moves = list(sched.moves)
    shown = " → ".join(moves) if len(moves) <= CYCLE_SHOWN else " → ".join(moves[:CYCLE_SHOWN]) + " → …"
    return (
        f"{ref.describe()}, cycle of {len(moves)} actions, {sched.products} product(s) per {sched.period_s} s: {shown}"
    )


CYCLE_SHOWN = 24  # actions of a cycle report.md lists; the whole cycle is in the store's optimum record


# ----------------------------------------------------------------------------------
# The short table of the README
# ----------------------------------------------------------------------------------
def summary_rows(data: StoreData) -> pd.DataFrame:
    """``summary.md``'s table (the README's): :func:`summary_table` of the small tier, then the scale tier's rows
    (:func:`mpcbench.report_scale.scale_summary_rows`)."""
    return pd.concat([summary_table(data.restricted("small")), scale_summary_rows(data)], ignore_index=True)


def summary_table(data: StoreData) -> pd.DataFrame:
    """The README's results table: per scenario the optimum (or, stochastic, its references), the best
    classical rule by mean PPH, ``random``, ``ppo-paper`` and ``ppo``; % of the optimum (or of the bound)."""
    rows = []
    for s in data.scenarios:
        o = data.optimum.get(s)
        ref = reference_pph(o)
        stats = {c: cell_stats(recs, ref) for (sc, c), recs in data.runs.items() if sc == s}
        best = best_classical(stats)
        rows.append(
            {
                "scenario": s,
                "reference PPH": _optimal_text(o),
                "best classical rule": summary_cell(stats.get(best), best or ""),
                "random": summary_cell(stats.get("random")),
                "ppo-paper (the paper's PPO)": summary_cell(stats.get("ppo-paper")),
                "ppo (actor-critic)": summary_cell(stats.get("ppo")),
            }
        )
    return pd.DataFrame(rows)
