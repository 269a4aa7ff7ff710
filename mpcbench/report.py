"""``mpcbench report``: Table 4 of the paper regenerated from a results store, and the figures.

Everything here is made from the store alone (:mod:`mpcbench.store`): no
simulation, no training, so a report can be rebuilt anywhere from the records
of a run. When the store has a manifest (written by ``mpcbench run``), only the
records of that run's plan count, with the scenario and config they were
planned with; otherwise every complete record does.

Outputs, under the store's root:

* ``table4.md``, ``table4.csv``, ``table4.tex``: one row per scenario: set,
  environment, product, agent, optimal PPH (``*`` when only a best known value,
  with its bound), learned PPH, then one column per controller: mean PPH over
  seeds with its 95% bootstrap interval (:func:`mpcbench.bench.confidence_interval`;
  a point when every seed scores the same), % of the optimum, how many seeds
  came within 1% of it, and deadlocks;
* ``results.csv``: the same numbers in long form, one row per (scenario, controller);
* ``report.md``: the command line, the versions, the tables and the figures;
* ``figures/``: PNG and PDF (see :mod:`mpcbench.figures`).
"""

from __future__ import annotations

import json
import math
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from .bench import confidence_interval
from .store import RecordStatus, iter_records

__all__ = ["StoreData", "controller_table", "load_store", "table4", "to_latex", "to_markdown", "write_report"]

WITHIN = 0.01  # "came within 1% of the optimum"
_CURVE_LABEL = re.compile(r"-envs\d+$")


@dataclass
class StoreData:
    """The records of one run, grouped: per scenario its info and optimum, per (scenario, controller) its seeds."""

    scenarios: list[str]
    info: dict[str, dict[str, Any]]
    optimum: dict[str, dict[str, Any]]
    runs: dict[tuple[str, str], list[dict[str, Any]]]
    controllers: list[str]
    manifest: dict[str, Any] | None = None
    ignored: dict[str, int] = field(default_factory=dict)

    def is_curve_run(self, label: str) -> bool:
        """A Fig. 5 run with a non-default number of environments (not a column of the table)."""
        return bool(_CURVE_LABEL.search(label))

    @property
    def learned(self) -> list[str]:
        return [c for c in self.controllers if any(r["kind"] == "train" for r in self._recs_of(c))]

    def _recs_of(self, label: str) -> list[dict[str, Any]]:
        return [r for (s, c), recs in self.runs.items() if c == label for r in recs]


def load_store(out: str | Path) -> StoreData:
    """Read every valid record under ``out`` (those of the manifest's plan when there is one)."""
    outp = Path(out)
    manifest = None
    mpath = outp / "manifest.json"
    if mpath.is_file():
        try:
            manifest = json.loads(mpath.read_text())
        except ValueError:
            manifest = None
    planned: set[tuple] | None = None
    if manifest and manifest.get("plan"):
        planned = {(s, c, seed, sh, ch) for s, c, seed, _, sh, ch in manifest["plan"]}
    info: dict[str, dict[str, Any]] = {}
    optimum: dict[str, dict[str, Any]] = {}
    runs: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    ignored: dict[str, int] = defaultdict(int)
    for _, status, rec in iter_records(outp):
        if status is not RecordStatus.OK or rec is None:
            ignored[status.value] += 1
            continue
        ident = (rec["scenario"], rec["controller"], rec["seed"], rec["scenario_hash"], rec["config_hash"])
        if planned is not None and ident not in planned:
            ignored["not in the plan"] += 1
            continue
        info.setdefault(rec["scenario"], rec.get("scenario_info") or {"name": rec["scenario"]})
        if rec["kind"] == "solve":
            optimum[rec["scenario"]] = rec["result"]
        else:
            runs[(rec["scenario"], rec["controller"])].append(rec)
    for recs in runs.values():
        recs.sort(key=lambda r: r["seed"])
    names = sorted(info)
    if manifest and manifest.get("plan"):
        order = list(dict.fromkeys(p[0] for p in manifest["plan"]))
        names = [n for n in order if n in info] + [n for n in names if n not in order]
    labels = list(dict.fromkeys(c for (_, c) in runs))
    if manifest and manifest.get("controllers"):
        pref = [c for c in manifest["controllers"] if c in labels]
        labels = pref + [c for c in labels if c not in pref]
    else:
        labels.sort(key=_default_rank)
    return StoreData(names, info, optimum, dict(runs), labels, manifest, dict(ignored))


def _default_rank(label: str) -> tuple[int, str]:
    from .controllers import CLASSICAL, LEARNED

    if label in CLASSICAL:
        return (0, f"{CLASSICAL.index(label):02d}")
    if label in LEARNED:
        return (1, label)
    return (2, label)


# ----------------------------------------------------------------------------------
# Numbers
# ----------------------------------------------------------------------------------


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else round(float(x), nd)


def cell_stats(recs: list[dict[str, Any]], optimum: float | None) -> dict[str, Any]:
    """Mean PPH over seeds, its 95% interval, % of the optimum, seeds within 1% of it, deadlocks."""
    vals = [float(r["result"]["pph"]) for r in recs]
    mean = sum(vals) / len(vals)
    lo, hi = confidence_interval(vals)
    d: dict[str, Any] = {
        "seeds": len(vals),
        "pph": _r(mean),
        "ci_lo": _r(lo),
        "ci_hi": _r(hi),
        "pct": None,
        "pct_lo": None,
        "pct_hi": None,
        "within_1pct": None,
        "deadlocks": sum(bool(r["result"].get("deadlock")) for r in recs),
        "stopped_invalid": sum(bool(r["result"].get("stopped_invalid")) for r in recs),
        "per_seed": " ".join(f"{v:g}" for v in vals),
    }
    if optimum:
        d.update(
            pct=_r(100 * mean / optimum, 2),
            pct_lo=_r(100 * lo / optimum, 2),
            pct_hi=_r(100 * hi / optimum, 2),
            within_1pct=sum(v >= (1 - WITHIN) * optimum - 1e-9 for v in vals),
        )
    return d


def _opt_value(o: dict[str, Any] | None) -> float | None:
    """The optimal (or best known) PPH; None when the solver found no certified cycle (pph 0)."""
    if not o or not o.get("pph"):
        return None
    return float(o["pph"])


def controller_table(data: StoreData) -> pd.DataFrame:
    """Long form: one row per (scenario, controller) with the numbers of :func:`cell_stats`."""
    rows = []
    for s in data.scenarios:
        opt = data.optimum.get(s)
        for c in data.controllers:
            recs = data.runs.get((s, c))
            if not recs:
                continue
            kind = recs[0]["kind"]
            rows.append(
                {
                    "scenario": s,
                    "controller": c,
                    "kind": "learned" if kind == "train" else "rule",
                    "optimum_pph": _opt_value(opt),
                    "optimum_proven": None if not opt else bool(opt.get("proven")),
                    "availability_bound_pph": _avail_bound(opt),
                    # pct: of the optimum; on stochastic scenarios of the availability-adjusted bound
                    "pct_of": "optimum" if _avail_bound(opt) is None else "availability bound",
                    **cell_stats(recs, _avail_bound(opt) or _opt_value(opt)),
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


def _avail_bound(o: dict[str, Any] | None) -> float | None:
    """The availability-adjusted bound of a stochastic scenario's optimum row, if any."""
    v = (o or {}).get("availability_bound_pph")
    return None if v is None else float(v)


def _optimal_text(o: dict[str, Any] | None) -> str:
    ab = _avail_bound(o)
    if ab is not None:  # stochastic: the deterministic twin's optimum and the availability bound, both labelled
        det = (o or {}).get("deterministic") or {}
        dv = det.get("pph")
        dtxt = "det. —" if not dv else f"det. {float(dv):.4g}{'' if det.get('proven') else '*'}"
        return f"{dtxt} · ≤ {ab:.4g} (avail.)"
    v = _opt_value(o)
    if v is None:
        ub = (o or {}).get("upper_bound_pph")
        return "—" if ub is None else f"— (≤ {float(ub):.4g})"
    if o.get("proven"):
        return f"{v:.4g}"
    ub = o.get("upper_bound_pph")
    return f"{v:.4g}* (≤ {float(ub):.4g})" if ub is not None else f"{v:.4g}*"


def _cell_text(st: dict[str, Any], optimum: bool = True, of_bound: bool = False) -> str:
    s = f"{st['pph']:.1f} [{st['ci_lo']:.1f}, {st['ci_hi']:.1f}]"
    if optimum and st["pct"] is not None:
        if of_bound:
            s += f" · {st['pct']:.1f}% of bound · {st['seeds']} seeds"
        else:
            s += f" · {st['pct']:.1f}% · {st['within_1pct']}/{st['seeds']}"
    if st["deadlocks"]:
        s += f" · {st['deadlocks']} DL"
    return s


def _agent_text(data: StoreData, s: str, agent: str | None) -> str:
    if agent is None:
        return "—"
    recs = data.runs.get((s, agent))
    if not recs:
        return "—"
    c = recs[0]["config"]
    return f"{agent} (Table 3), {c.get('envs')} envs, {c.get('episodes')} episodes"


def primary_learned(data: StoreData) -> str | None:
    """The agent of the "learned PPH" column: the paper's PPO when it ran, else the first learned agent."""
    learned = [c for c in data.learned if not data.is_curve_run(c)]
    if "ppo-paper" in learned:
        return "ppo-paper"
    return learned[0] if learned else None


def table4(data: StoreData) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Table 4 as display strings and as numbers (same rows): ``(text, numeric)``."""
    agent = primary_learned(data)
    cols = [c for c in data.controllers if not data.is_curve_run(c)]
    text_rows, num_rows = [], []
    for s in data.scenarios:
        i, o = data.info.get(s, {}), data.optimum.get(s)
        opt = _opt_value(o)
        ab = _avail_bound(o)
        ref = ab if ab is not None else opt  # % column: of the optimum, or of the availability bound
        t: dict[str, Any] = {
            "Set": s,
            "Environment": _environment(i),
            "Product": "; ".join(i.get("products", [])),
            "Agent": _agent_text(data, s, agent),
            "Optimal PPH": _optimal_text(o),
        }
        n: dict[str, Any] = {
            "set": s,
            "environment": t["Environment"],
            "product": t["Product"],
            "agent": t["Agent"],
            "optimal_pph": opt,
            "optimal_proven": None if o is None else bool(o.get("proven")),
            "optimal_bound_pph": None if o is None else _r(o.get("upper_bound_pph")),
            "deterministic_optimum_pph": _r(((o or {}).get("deterministic") or {}).get("pph")),
            "availability_bound_pph": _r(ab),
        }
        lrec = data.runs.get((s, agent)) if agent else None
        lst = cell_stats(lrec, opt) if lrec else None
        t["Learned PPH"] = "—" if lst is None else _cell_text(lst, optimum=False)
        n.update(
            learned_pph=None if lst is None else lst["pph"],
            learned_ci_lo=None if lst is None else lst["ci_lo"],
            learned_ci_hi=None if lst is None else lst["ci_hi"],
        )
        for c in cols:
            recs = data.runs.get((s, c))
            st = cell_stats(recs, ref) if recs else None
            t[c] = "—" if st is None else _cell_text(st, of_bound=ab is not None)
            for k in ("pph", "ci_lo", "ci_hi", "pct", "within_1pct", "seeds", "deadlocks"):
                n[f"{c}_{k}"] = None if st is None else st[k]
        text_rows.append(t)
        num_rows.append(n)
    return pd.DataFrame(text_rows), pd.DataFrame(num_rows)


LEGEND = (
    "Optimal PPH: the optimum of the cyclic CP-SAT model, replayed in the simulator; `*`: best known value, "
    "not proven optimal, with its upper bound. Controller columns: mean PPH over seeds [95% bootstrap interval] "
    "· % of the optimum · seeds within 1% of the optimum / seeds; `DL`: runs that deadlocked the cell. "
    "Learned PPH: the greedy policy of the agent in the Agent column, mean over training seeds. "
    "Stochastic scenarios (breakdowns, noise): `det.` is the optimum of the same cell without its dynamics "
    "(a reference, not a bound), `≤ … (avail.)` the availability-adjusted upper bound on the long-run "
    "expected PPH (machine availability and expected processing times, `mpcbench.bounds.availability_bounds`); "
    "their controller columns give % of that bound."
)


# ----------------------------------------------------------------------------------
# Formats (written by hand: no tabulate, no jinja2)
# ----------------------------------------------------------------------------------


def to_markdown(df: pd.DataFrame) -> str:
    """A GitHub Markdown table of string cells."""

    def esc(v: Any) -> str:
        s = "" if v is None or (isinstance(v, float) and math.isnan(v)) else str(v)
        return s.replace("|", "\\|").replace("\n", " ")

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
}


def _tex(v: Any) -> str:
    s = "" if v is None or (isinstance(v, float) and math.isnan(v)) else str(v)
    return "".join(_TEX.get(ch, ch) for ch in s)


def to_latex(df: pd.DataFrame, caption: str, label: str) -> str:
    """A booktabs LaTeX table (needs ``booktabs`` and ``graphicx``), scaled to the text width."""
    cols = list(df.columns)
    out = [
        r"\begin{table}[ht]",
        r"\centering\small",
        rf"\caption{{{_tex(caption)}}}",
        rf"\label{{{label}}}",
        r"\resizebox{\textwidth}{!}{%",
        r"\begin{tabular}{" + "l" * len(cols) + "}",
        r"\toprule",
        " & ".join(_tex(c) for c in cols) + r" \\",
        r"\midrule",
    ]
    for _, row in df.iterrows():
        out.append(" & ".join(_tex(row[c]) for c in cols) + r" \\")
    out += [r"\bottomrule", r"\end{tabular}}", r"\end{table}"]
    return "\n".join(out) + "\n"


# ----------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------


def write_tables(out: str | Path, data: StoreData | None = None) -> list[Path]:
    """``table4.md``, ``table4.csv``, ``table4.tex``, ``results.csv`` and ``summary.md`` (the README's short
    table, :func:`summary_table`) under ``out``."""
    outp = Path(out)
    data = data or load_store(outp)
    text, num = table4(data)
    longdf = controller_table(data)
    paths = [outp / "table4.md", outp / "table4.csv", outp / "table4.tex", outp / "results.csv", outp / "summary.md"]
    paths[4].write_text(to_markdown(summary_table(data)) + "\n", encoding="utf-8")
    paths[0].write_text(to_markdown(text) + "\n" + LEGEND + "\n", encoding="utf-8")
    num.to_csv(paths[1], index=False, float_format="%.4g", lineterminator="\n")
    paths[2].write_text(
        to_latex(
            text,
            "Table 4 of Mayer et al. (2021) regenerated: optimal and learned PPH, and every controller",
            "tab:mpcbench",
        ),
        encoding="utf-8",
    )
    longdf.to_csv(paths[3], index=False, float_format="%.6g", lineterminator="\n")
    return paths


def write_report(out: str | Path, *, figures: bool = True) -> list[Path]:
    """Tables, figures and ``report.md`` from the store at ``out``; returns the files written."""
    outp = Path(out)
    data = load_store(outp)
    written = write_tables(outp, data)
    figs: list[Path] = []
    fig_errors: list[str] = []
    if figures:
        from .figures import draw_all

        figs, fig_errors = draw_all(data, outp / "figures", outp)
        written += figs
    md = _report_md(data, outp, figs, fig_errors)
    (outp / "report.md").write_text(md, encoding="utf-8")
    written.append(outp / "report.md")
    return written


def _report_md(data: StoreData, out: Path, figs: list[Path], errors: list[str]) -> str:
    m = data.manifest or {}
    text, _ = table4(data)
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
    lines += ["## Table 4, regenerated", "", to_markdown(text), LEGEND, ""]
    for s in data.scenarios:
        o = data.optimum.get(s)
        if o and o.get("cycle"):
            lines.append(
                f"- {s}: optimum {_optimal_text(o)} PPH ({o.get('status', '?')}), cycle "
                f"{' → '.join(map(str, o['cycle']))} ({o.get('products_per_cycle', '?')} product(s) per "
                f"{o.get('period_s', '?')} s)"
            )
    lines.append("")
    if figs:
        lines += ["## Figures", ""]
        for p in figs:
            if p.suffix == ".png":
                rel = p.relative_to(out).as_posix()
                lines += [f"![{p.stem}]({rel})", ""]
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


def read_curves(out: Path, rec: dict[str, Any]) -> list[pd.DataFrame]:
    """The learning-curve CSVs of a training record (paths relative to the store), one frame each."""
    frames = []
    for i, rel in enumerate(rec["result"].get("curves") or []):
        p = Path(rel) if Path(rel).is_absolute() else out / rel
        try:
            df = pd.read_csv(p)
        except (OSError, ValueError):
            continue
        if "env" not in df.columns:
            m = re.search(r"env(\d+)", Path(rel).name)
            df["env"] = int(m.group(1)) if m else i
        frames.append(df)
    return frames


# ----------------------------------------------------------------------------------
# The short table of the README
# ----------------------------------------------------------------------------------
def summary_table(data: StoreData) -> pd.DataFrame:
    """The README's results table: per scenario the optimum (or, stochastic, its references), the best
    classical rule by mean PPH, ``random``, ``ppo-paper`` and ``ppo``; % of the optimum (or of the bound)."""
    from .controllers import CLASSICAL

    def cell(st: dict[str, Any] | None, name: str = "") -> str:
        if st is None:
            return "—"
        s = f"{name} {st['pph']:.1f}".strip()
        if st["ci_lo"] != st["ci_hi"]:
            s += f" [{st['ci_lo']:.1f}, {st['ci_hi']:.1f}]"
        if st["pct"] is not None:
            s += f" ({st['pct']:.0f}%)"
        if st["deadlocks"]:
            s += f", {st['deadlocks']} DL"
        return s

    rows = []
    for s in data.scenarios:
        o = data.optimum.get(s)
        ref = _avail_bound(o) or _opt_value(o)
        stats = {c: cell_stats(recs, ref) for (sc, c), recs in data.runs.items() if sc == s}
        rules = [c for c in CLASSICAL if c != "random" and c in stats]
        best = max(rules, key=lambda c: (stats[c]["pph"], -rules.index(c))) if rules else None
        rows.append(
            {
                "scenario": s,
                "optimum PPH": _optimal_text(o),
                "best classical rule": cell(stats.get(best), best or ""),
                "random": cell(stats.get("random")),
                "ppo-paper (the paper's PPO)": cell(stats.get("ppo-paper")),
                "ppo (actor-critic)": cell(stats.get("ppo")),
            }
        )
    return pd.DataFrame(rows)
