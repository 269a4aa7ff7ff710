"""``README.md`` of a results store: which commit made which records, from the records themselves.

A store that a sweep has resumed over several commits holds records of each (a record is redone only when
its scenario, its job's configuration or the agent's default ``Config`` changed): every record names the
commit whose code made it (``versions.git``, :class:`mpcbench.report_data.RecordOrigin`). This page groups
them by commit, with the jobs each made and when, the library versions, and the manifest's command and
status, so that no hand-written text has to say it. :mod:`mpcbench.report` writes it; it reads only
:class:`~mpcbench.report_data.StoreData`.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from pathlib import Path

from .report_data import RecordOrigin, StoreData

__all__ = ["PROVENANCE_FILE", "provenance_markdown"]

PROVENANCE_FILE = "README.md"  # under the store's root: what GitHub shows for the folder


def _commit(o: RecordOrigin) -> str:
    return o.git or "unknown"


def _jobs(origins: list[RecordOrigin]) -> str:
    """``evaluate: fifo 190, nearest 190; train: ppo 6`` (a Fig. 5 label counted under its agent's label)."""
    by_kind: dict[str, Counter[str]] = defaultdict(Counter)
    for o in origins:
        by_kind[o.kind][o.controller] += 1
    return "; ".join(
        f"{kind}: " + ", ".join(f"{c} {n}" for c, n in sorted(by_kind[kind].items()))
        for kind in ("solve", "evaluate", "train")
        if kind in by_kind
    )


def _day(created: str) -> str:
    return created[:10] if created else "?"


_FILES = (
    ("report.md", "[report.md](report.md): the report (Table 4, the scale tier, the figures)"),
    ("summary.md", "[summary.md](summary.md): the short table of the repository's README"),
    ("table4.md", "[table4.md](table4.md) (also `.csv`, `.tex`): Table 4 of the paper, the small tier"),
    ("table-scale.md", "[table-scale.md](table-scale.md) (also `.csv`, `.tex`): the scale tier"),
    ("results.csv", "`results.csv`: one row per scenario and controller"),
    ("records", "`records/`: one JSON record per scenario, controller and seed"),
    ("curves", "`curves/`: the training runs' learning curves"),
    ("figures", "`figures/`: the report's figures, PNG and PDF"),
    ("optimum-cache", "`optimum-cache/`: the solved references (the cache `mpcbench solve` reads)"),
)  # (name under the store, what the page says of it)
_INPUTS = ("curves", "optimum-cache")  # listed where the store has them; the rest is what the report writes


def provenance_markdown(data: StoreData, out: Path) -> str:
    """The ``README.md`` of the store at ``out``: the run's command and status, then one row per commit whose
    code made records of the run (its records, its jobs, when they were written), the library versions, and
    the files the store has."""
    m = data.manifest or {}
    origins = data.origins
    lines = [
        "# Where these results come from",
        "",
        "Written by `mpcbench report` from the records of this folder (regenerate it, do not edit it).",
        "",
    ]
    groups: dict[str, list[RecordOrigin]] = defaultdict(list)
    for o in origins:
        groups[_commit(o)].append(o)
    several = (
        "so its records were made by the code of several commits"
        if len(groups) > 1
        else "here all by the code of one commit"
    )
    if m.get("command"):
        status = m.get("status", "unknown")
        planned = len(m.get("plan") or [])
        lines += [
            f"Made by `{m['command']}` (status: {status}; {planned} records in its plan, {len(origins)} read). "
            "The sweep redoes a record only when its scenario, its job's configuration or the agent's default "
            f"`Config` changed, {several}; each record names its own (`versions.git`):",
            "",
        ]
    else:
        lines += [f"{len(origins)} records, each naming the commit whose code made it (`versions.git`):", ""]
    order = sorted(groups, key=lambda g: (min(o.created for o in groups[g]), g))
    lines += ["| commit | records | jobs | written |", "|---|---|---|---|"]
    for g in order:
        os_ = groups[g]
        first, last = _day(min(o.created for o in os_)), _day(max(o.created for o in os_))
        when = first if first == last else f"{first} to {last}"
        lines.append(f"| `{g}` | {len(os_)} | {_jobs(os_)} | {when} |")
    lines.append("")
    dirty = sorted(g for g in groups if g.endswith("-dirty"))
    if dirty:
        lines += [
            f"**Made from a modified working tree** (not reproducible from the commit alone): {', '.join(dirty)}.",
            "",
        ]
    if "unknown" in groups:
        lines += ["`unknown`: records that name no commit (made outside a git checkout).", ""]
    versions = Counter(o.versions for o in origins)
    if len(versions) == 1:
        (only,) = versions
        lines += ["Library versions, the same for every record: " + ", ".join(f"{k} {v}" for k, v in only) + ".", ""]
    elif versions:
        lines += ["Library versions (records):", ""]
        lines += [f"- {n}: " + ", ".join(f"{k} {v}" for k, v in vs) for vs, n in versions.most_common()]
        lines.append("")
    scale = bool(data.scenarios_in("scale"))
    files = [
        what
        for name, what in _FILES
        if (name not in _INPUTS or (out / name).exists()) and (name != "table-scale.md" or scale)
    ]
    if files:
        lines += ["Files:", "", *[f"- {f}" for f in files], ""]
    return "\n".join(lines)
