"""What a report is made of: the records of one run read from a results store, grouped, and their numbers.

The tables (:mod:`mpcbench.report`) and the figures (:mod:`mpcbench.figures`)
both draw on this module and on nothing else of each other: data flows store ->
report data -> tables and figures. Everything here is read from the store alone
(:mod:`mpcbench.store`): no simulation, no training. When the store has a
manifest (written by ``mpcbench run``), only the records of that run's plan
count, with the scenario and config they were planned with; otherwise every
complete record does.

Every scenario of a store has a tier (:func:`mpcbench.scenario.bundled_tier`: ``scale`` for the bundled
family cells, ``small`` for every other cell): Table 4 is the small tier's table
(:meth:`StoreData.restricted`), :mod:`mpcbench.report_scale` the scale tier's. For both,
:func:`reference_beats` finds the controllers that score above their cell's reference by more than a
windowed count allows (:func:`beat_allowance`): the reference is then not the best known value, and
the report and the console say so (:func:`reference_warnings`).
"""

from __future__ import annotations

import json
import math
import re
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pandas as pd

from .bench import confidence_interval
from .errors import UserError
from .records import OptimumResult, Reference, ReferenceKind, RunRecord, pph_text, within_tolerance
from .scenario import bundled_tier
from .store import RecordStatus, iter_records

__all__ = [
    "CellStats",
    "FamilyPolicyRun",
    "RecordOrigin",
    "RecordFormatError",
    "ReferenceBeat",
    "StoreData",
    "StoredRun",
    "beat_allowance",
    "cell_stats",
    "load_store",
    "primary_learned",
    "read_curves",
    "reference_beats",
    "reference_pph",
    "reference_warnings",
    "round_or_none",
]

_CURVE_LABEL = re.compile(r"-envs\d+$")


class RecordFormatError(UserError, ValueError):
    """A record of the store passed its checksum but its result is not one :mod:`mpcbench.records` reads
    (a field missing or of the wrong kind): names the file and what is wrong."""


@dataclass(frozen=True)
class FamilyPolicyRun:
    """What an evaluation of a family policy was (:mod:`mpcbench.sweep.family_policies`): the family, the family
    seeds the policy trained on and the seed of the cell it was tested on (a zero-shot test when not among them)."""

    family: str
    training_seeds: tuple[int, ...]
    test_seed: int | None

    @property
    def zero_shot(self) -> bool:
        """Whether the test cell is none of the cells the policy trained on."""
        return self.test_seed not in self.training_seeds


@dataclass(frozen=True)
class StoredRun:
    """One evaluation or training record of the store: its key, its job's config and its typed result."""

    scenario: str
    controller: str
    seed: int
    kind: str  # "evaluate" or "train" (the store's job kinds)
    config: dict[str, Any]  # the job's config, as hashed into the record's key
    result: RunRecord

    @property
    def learned(self) -> bool:
        """Whether the run is a training job's (the controller learned on the scenario)."""
        return self.kind == "train"

    @property
    def family_policy(self) -> FamilyPolicyRun | None:
        """The family policy this run evaluated (its job's config says so), None for any other run."""
        if self.kind != "evaluate" or "family" not in self.config:
            return None
        seed = self.config.get("test_seed")
        seeds = tuple(int(s) for s in self.config.get("training_seeds") or ())
        return FamilyPolicyRun(str(self.config["family"]), seeds, None if seed is None else int(seed))


@dataclass(frozen=True)
class RecordOrigin:
    """Where one record of the run comes from: its key, its job's kind, the commit that made it (the record's
    ``versions.git``: a short hash, ``-dirty`` when the working tree had changes, None when unknown), the
    versions of the libraries it ran with and when it was written."""

    scenario: str
    controller: str
    kind: str  # "solve", "evaluate" or "train"
    git: str | None
    versions: tuple[tuple[str, str], ...]  # (library, version), the git commit left out
    created: str


@dataclass
class StoreData:
    """The records of one run, grouped: per scenario its info and optimum, per (scenario, controller) its seeds."""

    scenarios: list[str]
    info: dict[str, dict[str, Any]]
    optimum: dict[str, OptimumResult]
    runs: dict[tuple[str, str], list[StoredRun]]
    controllers: list[str]
    manifest: dict[str, Any] | None = None
    ignored: dict[str, int] = field(default_factory=dict)
    origins: list[RecordOrigin] = field(default_factory=list)  # one per record read, in the store's order

    def is_curve_run(self, label: str) -> bool:
        """A Fig. 5 run with a non-default number of environments (not a column of the table)."""
        return bool(_CURVE_LABEL.search(label))

    @property
    def learned(self) -> list[str]:
        """The controllers that were trained (records of kind ``train``), in column order."""
        return [c for c in self.controllers if any(r.learned for r in self._runs_of(c))]

    @property
    def columns(self) -> list[str]:
        """The controllers of the table's columns: every one but the Fig. 5 runs."""
        return [c for c in self.controllers if not self.is_curve_run(c)]

    def _runs_of(self, label: str) -> list[StoredRun]:
        return [r for (s, c), recs in self.runs.items() if c == label for r in recs]

    def tier(self, scenario: str) -> str:
        """The tier of one of the store's scenarios: ``scale`` (a bundled family cell) or ``small``."""
        return bundled_tier(scenario)

    def scenarios_in(self, tier: str) -> list[str]:
        """The store's scenarios of one tier, in the store's order."""
        return [s for s in self.scenarios if self.tier(s) == tier]

    def reference(self, scenario: str) -> Reference | None:
        """The scenario's reference (:attr:`mpcbench.records.OptimumResult.reference`); None without one."""
        o = self.optimum.get(scenario)
        return None if o is None else o.reference

    def restricted(self, tier: str) -> StoreData:
        """The same store with only the scenarios of ``tier`` (Table 4: ``restricted("small")``); the
        controllers are those with a run on one of them."""
        keep = set(self.scenarios_in(tier))
        runs = {k: v for k, v in self.runs.items() if k[0] in keep}
        used = {c for (_, c) in runs}
        return replace(
            self,
            scenarios=[s for s in self.scenarios if s in keep],
            info={s: v for s, v in self.info.items() if s in keep},
            optimum={s: v for s, v in self.optimum.items() if s in keep},
            runs=runs,
            controllers=[c for c in self.controllers if c in used],
            origins=[o for o in self.origins if o.scenario in keep],
        )


def _typed(path: Path, rec: dict[str, Any], kind: type[OptimumResult] | type[RunRecord]) -> Any:
    try:
        return kind.from_dict(rec["result"])
    except (TypeError, ValueError, KeyError, AttributeError) as e:
        raise RecordFormatError(
            f"{path}: its result is not a {kind.__name__} ({e}); delete the record and run `mpcbench run` "
            "again to remake it"
        ) from None


def load_store(out: str | Path) -> StoreData:
    """Read every valid record under ``out`` (those of the manifest's plan when there is one).

    Raises :class:`RecordFormatError` for a record whose result cannot be read as an
    :class:`~mpcbench.records.OptimumResult` or :class:`~mpcbench.records.RunRecord`.
    """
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
    optimum: dict[str, OptimumResult] = {}
    runs: dict[tuple[str, str], list[StoredRun]] = defaultdict(list)
    ignored: dict[str, int] = defaultdict(int)
    origins: list[RecordOrigin] = []
    for path, status, rec in iter_records(outp):
        if status is not RecordStatus.OK or rec is None:
            ignored[status.value] += 1
            continue
        ident = (rec["scenario"], rec["controller"], rec["seed"], rec["scenario_hash"], rec["config_hash"])
        if planned is not None and ident not in planned:
            ignored["not in the plan"] += 1
            continue
        info.setdefault(rec["scenario"], rec.get("scenario_info") or {"name": rec["scenario"]})
        origins.append(_origin(rec))
        if rec["kind"] == "solve":
            optimum[rec["scenario"]] = _typed(path, rec, OptimumResult)
        else:
            run = StoredRun(
                rec["scenario"],
                rec["controller"],
                rec["seed"],
                rec["kind"],
                rec["config"],
                _typed(path, rec, RunRecord),
            )
            runs[(run.scenario, run.controller)].append(run)
    for recs in runs.values():
        recs.sort(key=lambda r: r.seed)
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
    return StoreData(names, info, optimum, dict(runs), labels, manifest, dict(ignored), origins)


def _origin(rec: dict[str, Any]) -> RecordOrigin:
    versions = dict(rec.get("versions") or {})
    git = versions.pop("git", None)
    return RecordOrigin(
        rec["scenario"],
        rec["controller"],
        rec["kind"],
        None if git is None else str(git),
        tuple(sorted((str(k), str(v)) for k, v in versions.items())),
        str(rec.get("created") or ""),
    )


def _default_rank(label: str) -> tuple[int, str]:
    from .controllers import CLASSICAL, LEARNED

    if label in CLASSICAL:
        return (0, f"{CLASSICAL.index(label):02d}")
    if label in LEARNED:
        return (1, label)
    return (2, label)


def primary_learned(data: StoreData) -> str | None:
    """The agent of the "learned PPH" column: the paper's PPO when it ran, else the first learned agent."""
    learned = [c for c in data.learned if not data.is_curve_run(c)]
    if "ppo-paper" in learned:
        return "ppo-paper"
    return learned[0] if learned else None


def read_curves(out: Path, run: StoredRun) -> list[pd.DataFrame]:
    """The learning-curve CSVs of a training run (paths relative to the store), one frame each."""
    frames = []
    for i, rel in enumerate(run.result.curves):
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
# Numbers
# ----------------------------------------------------------------------------------


def round_or_none(x: float | None, nd: int = 4) -> float | None:
    """``x`` rounded to ``nd`` decimals; None for None and NaN (an empty cell of a table)."""
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else round(float(x), nd)


@dataclass(frozen=True)
class CellStats:
    """The numbers of one (scenario, controller) cell over its seeds; the ``pct*`` and ``within_1pct``
    fields are None when there is no reference to compare with. Field order is the column order of
    ``results.csv``."""

    seeds: int
    pph: float | None
    ci_lo: float | None
    ci_hi: float | None
    pct: float | None
    pct_lo: float | None
    pct_hi: float | None
    within_1pct: int | None
    within_lo: float | None  # the 95% Wilson interval of the share of seeds within 1% (0-1)
    within_hi: float | None
    deadlocks: int
    stopped_invalid: int
    per_seed: str


def cell_stats(runs: list[StoredRun], optimum: float | None) -> CellStats:
    """Mean PPH over seeds, its 95% interval, % of ``optimum`` (the reference), seeds within 1% of it
    (:func:`mpcbench.records.within_tolerance`), deadlocks; no % without a reference."""
    vals = [float(r.result.pph) for r in runs]
    mean = sum(vals) / len(vals)
    lo, hi = confidence_interval(vals)
    pct = pct_lo = pct_hi = None
    within = None
    within_lo = within_hi = None
    if optimum:
        pct, pct_lo, pct_hi = (
            round_or_none(100 * mean / optimum, 2),
            round_or_none(100 * lo / optimum, 2),
            round_or_none(100 * hi / optimum, 2),
        )
        within = sum(within_tolerance(v, optimum) for v in vals)
        within_lo, within_hi = share_interval(within, len(vals))
    return CellStats(
        seeds=len(vals),
        pph=round_or_none(mean),
        ci_lo=round_or_none(lo),
        ci_hi=round_or_none(hi),
        pct=pct,
        pct_lo=pct_lo,
        pct_hi=pct_hi,
        within_1pct=within,
        within_lo=within_lo,
        within_hi=within_hi,
        deadlocks=sum(bool(r.result.deadlock) for r in runs),
        stopped_invalid=sum(bool(r.result.stopped_invalid) for r in runs),
        per_seed=" ".join(f"{v:g}" for v in vals),
    )


def share_interval(k: int, n: int) -> tuple[float, float]:
    """The 95% Wilson score interval of a share of ``k`` in ``n`` (e.g. the training seeds that reach the optimum),
    rounded to 2 decimals: what the count says about the share another set of seeds, or another machine's vector
    kernels, would give (:func:`scipy.stats.binomtest`)."""
    from scipy.stats import binomtest

    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return round(float(ci.low), 2), round(float(ci.high), 2)


def reference_pph(o: OptimumResult | None) -> float | None:
    """What a controller's PPH is a percentage of (:attr:`OptimumResult.reference`): the availability
    bound of a stochastic scenario, else the optimum (or best known value); None when there is neither."""
    ref = None if o is None else o.reference
    return None if ref is None else ref.pph


# ----------------------------------------------------------------------------------
# A controller above its cell's reference
# ----------------------------------------------------------------------------------

WINDOW_STEP = 0.1  # a windowed PPH is a count of products / 10 (docs/spec.md section 4)
_FLOAT = 1e-9


def beat_allowance(ref: Reference, n_wpc: int | None) -> float:
    """How far a controller's windowed PPH may lie above ``ref`` without beating it (docs/spec.md sections 4
    and 5): nothing above a ``windowed`` reference (the same count, from the same empty cell); above a
    long-run value (``proven``, ``cyclic``, ``availability``) what the window can hold of products whose
    work began before it opened, at most one per WPC: ``n_wpc`` steps of 0.1 (one step when ``n_wpc`` is
    not known)."""
    if ref.kind is ReferenceKind.WINDOWED:
        return 0.0
    return WINDOW_STEP * (n_wpc if n_wpc else 1)


@dataclass(frozen=True)
class ReferenceBeat:
    """A controller that scored above its cell's reference by more than :func:`beat_allowance`: its best seed
    (its mean on a stochastic cell, whose reference bounds the mean) against the reference."""

    scenario: str
    controller: str
    pph: float
    reference: Reference
    allowance: float

    @property
    def above_window_bound(self) -> bool:
        """Whether the score is even above the cell's window bound (a bound that does not hold)."""
        wb = getattr(self.reference, "window_bound_pph", None)
        return wb is not None and self.pph > float(wb) + _FLOAT

    def message(self) -> str:
        """One line naming the controller, the cell, the score and the reference."""
        what = "the seed mean" if self.reference.is_bound else "its best seed"
        s = (
            f"WARNING: {self.controller} beats the reference of {self.scenario}: {what} scores "
            f"{pph_text(self.pph)} PPH, above the {self.reference.describe()} by more than a windowed count allows "
            f"({self.allowance:.1f} PPH)"
        )
        if self.above_window_bound:
            return s + "; it is even above the window bound, so that bound does not hold: report this"
        return s + "; the reference is not the best known value"


def reference_beats(data: StoreData, scenarios: list[str] | None = None) -> list[ReferenceBeat]:
    """Every (scenario, controller) of ``data`` (of ``scenarios``, by default all) whose score is above the
    scenario's reference by more than :func:`beat_allowance`, in table order."""
    out = []
    for s in data.scenarios if scenarios is None else scenarios:
        ref = data.reference(s)
        if ref is None:
            continue
        allowance = beat_allowance(ref, data.info.get(s, {}).get("n_wpc"))
        for c in data.controllers:
            recs = data.runs.get((s, c))
            if not recs:
                continue
            vals = [float(r.result.pph) for r in recs]
            v = sum(vals) / len(vals) if ref.is_bound else max(vals)
            if v > ref.pph + allowance + _FLOAT:
                out.append(ReferenceBeat(s, c, v, ref, allowance))
    return out


def reference_warnings(data: StoreData, scenarios: list[str] | None = None) -> list[str]:
    """The lines of :func:`reference_beats`, for the tables' notes and the console."""
    return [b.message() for b in reference_beats(data, scenarios)]


def summary_cell(st: CellStats | None, name: str = "") -> str:
    """One controller's cell of ``summary.md``: ``name`` (a rule's), mean PPH, its interval where the seeds
    differ, % of the reference and the deadlocks; "—" without runs. Both tiers' rows are worded by it."""
    if st is None:
        return "—"
    s = f"{name} {st.pph:.1f}".strip()
    if st.ci_lo != st.ci_hi:
        s += f" [{st.ci_lo:.1f}, {st.ci_hi:.1f}]"
    if st.pct is not None:
        s += f" ({st.pct:.0f}%)"
    if st.deadlocks:
        s += f", {st.deadlocks} DL"
    return s


def best_classical(stats: dict[str, CellStats]) -> str | None:
    """The classical rule (``random`` aside) of the largest mean PPH among ``stats``; a tie goes to the rule
    listed first in :data:`mpcbench.controllers.CLASSICAL`. None when no rule ran."""
    from .controllers import CLASSICAL

    rules = [c for c in CLASSICAL if c != "random" and c in stats]
    return max(rules, key=lambda c: (stats[c].pph, -rules.index(c))) if rules else None
