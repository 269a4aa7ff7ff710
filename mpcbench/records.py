"""The typed results a sweep stores and everything downstream reads (the ``result`` of a store record).

* :class:`OptimumResult`: a cell's reference and what each stage of the optimum found (:class:`CyclicStage`,
  :class:`WindowedStage`, :class:`Bounds`, the rules' PPH): the one result type of
  :func:`mpcbench.baselines.optimum.solve`, of its cache and of the store's optimum row (with the sweep's
  :class:`SweepPart`); :func:`migrate_optimum` reads the older layout;
* :class:`RunRecord`: one evaluation or training run of a controller on one seed;
* :class:`Reference` (:attr:`OptimumResult.reference`): the one reference of a cell, its kind (``proven``,
  ``cyclic``, ``windowed``, ``availability``), value and bound, and its one wording (:meth:`Reference.describe`);
  :func:`best_known_reference` the one rule that decides it; :func:`reference_fields` its JSON;
  :func:`pph_text` and :func:`reference_text` how PPH (0.1) and references (two decimals) are printed;
* :func:`within_tolerance` and :data:`WITHIN`: the one definition of "came within 1% of the reference".

Why a module of its own: the solver writes these results to its cache, the store writes them as JSON and
the report, the figures, the checks and the console summary read them back. It imports nothing of the
suite (a leaf), so the optimum solver and the sweep's planning can both use it.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

__all__ = [
    "MODEL_VERSION",
    "ROUTE_MARKER",
    "WITHIN",
    "ALIASES",
    "OPTIMUM_LAYOUT",
    "Bounds",
    "CertifiedSchedule",
    "CyclicStage",
    "DeterministicTwin",
    "KResult",
    "KStatus",
    "LayoutError",
    "OptimumResult",
    "OptimumStatus",
    "Reference",
    "ReferenceKind",
    "ReplayStatus",
    "RouteSchedule",
    "RuleScores",
    "RunRecord",
    "SweepPart",
    "TrainInfo",
    "WindowedStage",
    "best_known_reference",
    "migrate_optimum",
    "pph_text",
    "reference_fields",
    "reference_text",
    "within_tolerance",
]

#: The optimum solver's model and result-format version (:mod:`mpcbench.baselines.optimum.solve`): its cache
#: key and the sweep's solve-job configuration. Here, in the leaf module, so that planning a sweep does not
#: import the solver. Bump when the model, the budgets' meaning or the result format changes. 10: the result's
#: layout 2 (:data:`OPTIMUM_LAYOUT`), the reference at its top level.
MODEL_VERSION = 10
WITHIN = 0.01  # "came within 1% of the optimum" (docs/spec.md section 9)
_SLACK = 1e-9  # a float PPH equal to the reference up to rounding counts as within
ROUTE_MARKER = "@route:"  # the older format: a fleet schedule's route mode as the only ramp-up entry


def within_tolerance(pph: float, reference: float) -> bool:
    """Whether ``pph`` came within :data:`WITHIN` (1%) of ``reference`` (the optimum or a bound)."""
    return pph >= (1 - WITHIN) * reference - _SLACK


class OptimumStatus(enum.StrEnum):
    """What the optimum search of a scenario ended with (a ``str``: its JSON and its f-string are the value)."""

    OPTIMAL = "optimal"  # a valid upper bound meets the certified value
    FEASIBLE = "feasible"  # a certified schedule, its gap to the best upper bound reported
    INFEASIBLE = "infeasible"  # no K-cyclic schedule at all for any K searched
    NOT_SOLVED = "not solved"  # nothing certified (stochastic dynamics, time limit)


class KStatus(enum.StrEnum):
    """CP-SAT's outcome for one ``K`` (release cycles per period) of the optimum search."""

    OPTIMAL = "optimal"  # T minimal for this K
    FEASIBLE = "feasible"  # time limit, a schedule found
    DOMINATED = "dominated"  # proven not to beat the schedule of a smaller K
    INFEASIBLE = "infeasible"  # no K-cyclic schedule at all
    UNKNOWN = "unknown"  # time limit, nothing found
    SKIPPED = "skipped"  # a simple bound was already met
    ABANDONED = "abandoned"  # a smaller K ran out of time below the heuristics' certified value (several AGVs)


def _json(value: Any) -> Any:
    """Plain JSON values: tuples as lists, enums as their strings, records as dicts."""
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, (list, tuple)):
        return [_json(v) for v in value]
    if isinstance(value, dict):
        return {k: _json(v) for k, v in value.items()}
    if hasattr(value, "to_dict"):
        return value.to_dict()
    return value


@dataclass(frozen=True)
class KResult:
    """One ``K`` of the optimum search: CP-SAT's status, its best schedule's PPH and its bound on K-cyclic PPH."""

    k: int
    status: KStatus
    pph: float | None
    period_s: int | None
    bound_pph: float | None
    solve_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", KStatus(self.status))

    @classmethod
    def found(cls, k: int, status: KStatus, period_s: int | None, lb_period_s: int | None, solve_s: float) -> KResult:
        """One K's result from CP-SAT's best period (None: no schedule) and its lower bound on the period."""
        pph = None if period_s is None else 3600 * k / period_s
        bound = None if lb_period_s is None else 3600 * k / lb_period_s
        return cls(k, status, pph, period_s, bound, round(solve_s, 3))

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _json(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> KResult:
        return cls(**d)


@dataclass(frozen=True)
class RouteSchedule:
    """A fleet schedule (several AGVs): each AGV's moves as ``"g:location"`` entries (AGV ``g``, in its
    route's order; :func:`mpcbench.baselines.optimum.solve.parse_routes` reads them) and the
    route-following mode that plays them (``ready`` or ``order``)."""

    mode: str
    moves: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "moves": list(self.moves)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RouteSchedule:
        return cls(str(d["mode"]), tuple(str(m) for m in d["moves"]))


@dataclass(frozen=True)
class DeterministicTwin:
    """The optimum of a stochastic cell's deterministic twin (same cell, no dynamics): no bound on the
    stochastic cell, shown for comparison."""

    pph: float | None
    proven: bool | None
    status: OptimumStatus | None
    upper_bound_pph: float | None
    content_hash: str | None
    period_s: int | None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _json(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def of(cls, twin: OptimumResult) -> DeterministicTwin:
        """The twin's row from its solve: its reference value (the optimum, or its best known value)."""
        sched = twin.cyclic.schedule
        return cls(
            pph=twin.pph,
            proven=twin.proven,
            status=twin.cyclic.status,
            upper_bound_pph=twin.bounds.long_run,
            content_hash=twin.content_hash,
            period_s=None if sched is None else sched.period_s,
        )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DeterministicTwin:
        status = d.get("status")
        return cls(
            pph=d.get("pph"),
            proven=d.get("proven"),
            status=None if status is None else OptimumStatus(status),
            upper_bound_pph=d.get("upper_bound_pph"),
            content_hash=d.get("content_hash"),
            period_s=d.get("period_s"),
        )


class ReferenceKind(enum.StrEnum):
    """What a cell's reference is (docs/spec.md section 5): a ``str``, so its JSON is the value."""

    PROVEN = "proven"  # a certified value that meets a valid upper bound: the optimum
    CYCLIC = "cyclic"  # best known: the steady rate of a certified cycle, below the long-run bound
    WINDOWED = "windowed"  # best known: the windowed PPH of a stored replayable play, below the window bound
    AVAILABILITY = "availability"  # a stochastic cell: the availability-adjusted upper bound


def pph_text(pph: float) -> str:
    """A measured PPH as every human-readable line prints it: to 0.1 (a windowed count moves in steps of 0.1)."""
    return f"{pph:.1f}"


def reference_text(pph: float) -> str:
    """An optimum, best known value or bound as every human-readable line prints it: to two decimals."""
    return f"{pph:.2f}"


@dataclass(frozen=True)
class Reference:
    """What a cell's PPH is compared with: its kind, its value and its bound (docs/spec.md section 5).

    ``pph`` is the value a controller's PPH is a percentage of: the optimum (``proven``), the best known
    value (``cyclic``, ``windowed``) or on a stochastic cell the availability-adjusted upper bound
    (``availability``). ``upper_bound_pph`` is the valid long-run upper bound (the bound itself on a
    stochastic cell); ``window_bound_pph`` the bound on the windowed PPH of every play, the one a windowed
    value is compared with; ``deterministic_pph`` on a stochastic cell the optimum of its deterministic
    twin (shown for comparison: no bound on the stochastic cell). :meth:`describe` is the one wording
    every command and the report use.
    """

    pph: float
    kind: ReferenceKind
    upper_bound_pph: float | None = None
    deterministic_pph: float | None = None
    deterministic_proven: bool | None = None
    window_bound_pph: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", ReferenceKind(self.kind))

    @property
    def is_bound(self) -> bool:
        """Whether the value is an upper bound (a stochastic cell), not a value a schedule reaches."""
        return self.kind is ReferenceKind.AVAILABILITY

    @property
    def proven(self) -> bool:
        return self.kind is ReferenceKind.PROVEN

    @property
    def best_known(self) -> bool:
        """A best known value, not proven optimal (marked ``*`` in the tables)."""
        return self.kind in (ReferenceKind.CYCLIC, ReferenceKind.WINDOWED)

    @property
    def name(self) -> str:
        """What the value is called in a sentence: ``optimum``, ``best known`` or ``availability bound``."""
        if self.proven:
            return "optimum"
        return "availability bound" if self.is_bound else "best known"

    @property
    def bound_pph(self) -> float | None:
        """The bound of the reference's kind: the window bound for a windowed value (a window count is
        compared with a window bound, never with the long-run one), else the long-run upper bound."""
        if self.kind is ReferenceKind.WINDOWED:
            return self.window_bound_pph
        return self.upper_bound_pph

    @property
    def gap(self) -> float | None:
        """(bound - value) / bound with the bound of the reference's kind (:attr:`bound_pph`): 0 for an
        optimum; None for an availability bound or where there is no bound."""
        if self.proven:
            return 0.0
        b = self.bound_pph
        if self.is_bound or b is None or not math.isfinite(b) or b <= 0:
            return None
        return (b - self.pph) / b

    def describe(self) -> str:
        """The one wording of the reference, e.g. ``optimum 72.00 (proven)``, ``best known 85.71 (cyclic;
        bound 90.00)``, ``best known 73.30 (windowed; window bound 80.10)``, ``availability bound 67.50
        (stochastic cell; deterministic twin 72.00)``."""
        value = f"{self.name} {reference_text(self.pph)}"
        if self.proven:
            return f"{value} (proven)"
        if self.is_bound:
            twin = ""
            if self.deterministic_pph:
                star = "" if self.deterministic_proven else " best known"
                twin = f"; deterministic twin{star} {reference_text(self.deterministic_pph)}"
            return f"{value} (stochastic cell{twin})"
        b = self.bound_pph
        word = "window bound" if self.kind is ReferenceKind.WINDOWED else "bound"
        bound = "" if b is None else f"; {word} {reference_text(b)}"
        return f"{value} ({self.kind.value}{bound})"

    def pct(self, pph: float) -> float:
        """``pph`` as a percentage of the reference (rounded to 0.01)."""
        return round(100 * pph / self.pph, 2)

    def compare(self, pph: float) -> str:
        """``pph`` against the reference, as one phrase: ``93.8% of the availability bound 67.50 (...)``."""
        return f"{self.pct(pph):.1f}% of the {self.describe()}"


def best_known_reference(
    *,
    proven: bool,
    cyclic_pph: float | None,
    windowed_pph: float | None,
    upper_bound_pph: float | None,
    window_bound_pph: float | None,
    stochastic: bool = False,
    availability_bound_pph: float | None = None,
) -> Reference | None:
    """The reference of a cell from what the solver found (the one rule, docs/spec.md section 5): a stochastic
    cell's availability bound; a proven value (``cyclic_pph``, proven) the optimum; else the larger of the
    certified cyclic value and the windowed value, of the kind it is (``windowed`` only when strictly larger:
    a tie keeps the cyclic one, a long-run certificate); None when nothing is known."""
    if stochastic:
        b = availability_bound_pph if availability_bound_pph is not None else upper_bound_pph
        return None if b is None else Reference(float(b), ReferenceKind.AVAILABILITY, upper_bound_pph=float(b))
    ub = None if upper_bound_pph is None else float(upper_bound_pph)
    wb = None if window_bound_pph is None else float(window_bound_pph)
    if proven and cyclic_pph:
        return Reference(float(cyclic_pph), ReferenceKind.PROVEN, upper_bound_pph=ub, window_bound_pph=wb)
    if windowed_pph and (not cyclic_pph or windowed_pph > cyclic_pph):
        return Reference(float(windowed_pph), ReferenceKind.WINDOWED, upper_bound_pph=ub, window_bound_pph=wb)
    if cyclic_pph:
        return Reference(float(cyclic_pph), ReferenceKind.CYCLIC, upper_bound_pph=ub, window_bound_pph=wb)
    return None


def reference_fields(ref: Reference | None, pph: float | None = None) -> dict[str, Any]:
    """The reference of a result as JSON (``evaluate --json``, ``check --json``): ``reference`` (the kind),
    ``reference_pph``, ``upper_bound_pph``, ``window_bound_pph``, ``reference_gap`` (:attr:`Reference.gap`)
    and ``pct_of_reference`` (of ``pph``); null where missing."""
    return {
        "reference": None if ref is None else ref.kind.value,
        "reference_pph": None if ref is None else ref.pph,
        "upper_bound_pph": None if ref is None else ref.upper_bound_pph,
        "window_bound_pph": None if ref is None else ref.window_bound_pph,
        "reference_gap": None if ref is None or ref.gap is None else round(ref.gap, 6),
        "pct_of_reference": None if ref is None or pph is None else ref.pct(pph),
    }


class ReplayStatus(enum.StrEnum):
    """What replaying the cyclic stage's best model schedule in the simulator showed."""

    OK = "ok"  # the schedule replays at the model's value: certified
    MISMATCH = "mismatch"  # one AGV: it replays at another rate, a model bug (the certificate fails)
    BELOW_MODEL = "below model"  # several AGVs: route following replays below the relaxed fleet model's value
    NOT_CERTIFIED = "not certified"  # no repeating state within the replay budget: no value either way
    NOT_RUN = "not run"  # no model schedule to replay

    @property
    def failed(self) -> bool:
        """Whether a replay disagrees with its claimed value (``solve`` exits 1)."""
        return self is ReplayStatus.MISMATCH


@dataclass(frozen=True)
class CertifiedSchedule:
    """A replay-certified repeating schedule: a ramp-up from the empty cell and the cycle repeated after it
    (location names, one per action), or with several AGVs the fleet's routes (``routes``; ``ramp_up`` and
    ``cycle`` empty); its steady period and the products finished per period."""

    period_s: int
    products: int
    ramp_up: tuple[str, ...] = ()
    cycle: tuple[str, ...] = ()
    routes: RouteSchedule | None = None

    @property
    def moves(self) -> tuple[str, ...]:
        """The schedule's actions as listed: the cycle, or a fleet's ``"g:location"`` moves."""
        return self.routes.moves if self.routes is not None else self.cycle

    @property
    def pph(self) -> float:
        """Its steady rate."""
        return 3600 * self.products / self.period_s

    def to_dict(self) -> dict[str, Any]:
        return {
            "period_s": self.period_s,
            "products": self.products,
            "ramp_up": list(self.ramp_up),
            "cycle": list(self.cycle),
            "routes": None if self.routes is None else self.routes.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CertifiedSchedule:
        routes = d.get("routes")
        return cls(
            period_s=int(d["period_s"]),
            products=int(d["products"]),
            ramp_up=tuple(str(a) for a in d.get("ramp_up") or ()),
            cycle=tuple(str(a) for a in d.get("cycle") or ()),
            routes=None if routes is None else RouteSchedule.from_dict(routes),
        )


@dataclass(frozen=True)
class CyclicStage:
    """What the cyclic stage found: the best replay-certified repeating schedule and whether a bound proves it.

    ``pph`` is its certified steady rate, None when it certified nothing (``message`` says why: a cell outside
    the model's scope, a stochastic cell, the time ran out); never 0 for "nothing found" (0 only as a proven
    optimum: every run deadlocks). ``cpsat_pph`` is the CP-SAT model's own best value, ``replay_pph`` what its
    best schedule replays at, ``replay`` the verdict; ``exact_pph`` the exact maximum cycle ratio where the
    state graph was small enough (``exact_states`` states); ``source`` what gave the value (``cp-sat``,
    ``exact``, ``heuristic: ...``)."""

    status: OptimumStatus
    pph: float | None
    message: str = ""
    source: str = ""
    schedule: CertifiedSchedule | None = None
    cpsat_pph: float | None = None
    replay_pph: float | None = None
    replay: ReplayStatus = ReplayStatus.NOT_RUN
    exact_pph: float | None = None
    exact_states: int | None = None
    per_k: tuple[KResult, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", OptimumStatus(self.status))
        object.__setattr__(self, "replay", ReplayStatus(self.replay))

    @property
    def proven(self) -> bool:
        return self.status is OptimumStatus.OPTIMAL

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _json(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CyclicStage:
        kw = dict(d)
        kw["schedule"] = None if d.get("schedule") is None else CertifiedSchedule.from_dict(d["schedule"])
        kw["per_k"] = tuple(KResult.from_dict(k) for k in d.get("per_k") or ())
        return cls(**kw)


@dataclass(frozen=True)
class WindowedStage:
    """What the windowed search found (docs/spec.md section 5): the best windowed PPH of a play from the
    empty cell, None when it did not run (``message`` says why: the value is proven, a stochastic cell, a
    budget of 0). ``budget`` is what it was given (play equivalents), ``evaluations`` and ``decisions`` what it
    used; ``play`` the stored play (a path) when it is the cell's reference and was kept."""

    pph: float | None
    message: str = ""
    source: str = ""
    budget: int = 0
    evaluations: int | None = None
    decisions: int | None = None
    play: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _json(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> WindowedStage:
        return cls(**d)


@dataclass(frozen=True)
class Bounds:
    """The valid upper bounds of a cell (docs/bounds.md): the simple per-resource bounds (``simple``:
    ``machine``, ``agv``, ``wpc``; availability-adjusted on a stochastic cell), the fluid LP's, the best
    long-run bound of all (``long_run``: the simple and fluid bounds and the exact maximum cycle ratio; the
    optimum itself once proven) and the bound on every play's windowed PPH (``window``). None: not computed."""

    simple: dict[str, float] = field(default_factory=dict)
    fluid: float | None = None
    long_run: float | None = None
    window: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _json(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Bounds:
        return cls(
            simple={k: float(v) for k, v in (d.get("simple") or {}).items()},
            **{k: d.get(k) for k in ("fluid", "long_run", "window")},
        )


@dataclass(frozen=True)
class RuleScores:
    """Each classical rule's windowed PPH on the cell, as the windowed search played them (empty where it did
    not run), and the best of them (``best``: the first in the search's order on a tie)."""

    pph: dict[str, float] = field(default_factory=dict)
    best: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"pph": dict(self.pph), "best": self.best}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RuleScores:
        return cls({str(k): float(v) for k, v in (d.get("pph") or {}).items()}, d.get("best"))


@dataclass(frozen=True)
class SweepPart:
    """What only the sweep adds to a cell's optimum row in the store: the reference's repeating cycle read
    from a drop at the sink (``display_cycle``, as the paper draws it; for a windowed reference the cycle the
    play repeats, where it has one: ``cycle_source``), one traced period of it for the figures (``trace``, or
    ``trace_error``), and on a stochastic cell the optimum of its deterministic twin (no bound on it)."""

    display_cycle: tuple[str, ...] | None = None
    cycle_source: str | None = None  # "schedule" (the certified cycle) or "play" (the windowed play's own cycle)
    cycle_pph: float | None = None  # the displayed cycle's steady rate
    trace: dict[str, Any] | None = None  # plain lists, as mpcbench.cycles.trace_cycle returns them
    trace_error: str | None = None
    deterministic: DeterministicTwin | None = None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _json(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SweepPart:
        kw = dict(d)
        if kw.get("display_cycle") is not None:
            kw["display_cycle"] = tuple(str(a) for a in kw["display_cycle"])
        if kw.get("deterministic") is not None:
            kw["deterministic"] = DeterministicTwin.from_dict(kw["deterministic"])
        return cls(**kw)


#: The top-level keys of :meth:`OptimumResult.to_dict` that repeat a nested value under the name an older
#: layout gave it (documented aliases, read by nobody here; :meth:`OptimumResult.from_dict` ignores them).
ALIASES = (
    "cpsat_pph",
    "exact_pph",
    "replay_pph",
    "upper_bound_pph",
    "window_bound_pph",
    "best_known_pph",
    "best_known_play",
    "proven",
    "reference",
)


@dataclass(frozen=True)
class OptimumResult:
    """A cell's reference and what each stage of :func:`mpcbench.baselines.optimum.solve` found: the one
    result type of the optimum, returned by ``solve``, kept in its cache and, with the sweep's
    :class:`SweepPart`, in the results store; every table, figure and command reads it.

    The top level is the reference (docs/spec.md section 5), decided in one place from the stages
    (:func:`best_known_reference`): :attr:`kind` (``proven``, ``cyclic``, ``windowed``, ``availability``, or
    None when there is nothing to compare with, :attr:`why` then says why), :attr:`pph`, :attr:`bound_pph` (the
    bound of that kind), :attr:`gap` and :attr:`certificate` (``cycle``: the cyclic stage's certified schedule;
    ``play``: the windowed stage's stored play). The stages: :attr:`cyclic`, :attr:`windowed`, :attr:`bounds`
    and :attr:`rules` (each classical rule's windowed PPH, measured by the windowed search).
    """

    scenario: str
    content_hash: str
    stochastic: bool
    cyclic: CyclicStage
    windowed: WindowedStage
    bounds: Bounds
    rules: RuleScores = field(default_factory=lambda: RuleScores())
    settings: dict[str, Any] = field(default_factory=dict)  # the solver's settings (its cache key), as solved
    solve_s: float = 0.0
    messages: tuple[str, ...] = ()  # warnings of the reference stage (a play above the window bound)
    sweep: SweepPart | None = None

    # -- the reference --------------------------------------------------------------------------------------
    @property
    def reference(self) -> Reference | None:
        """The reference as a :class:`Reference` (its wording, :meth:`Reference.describe`; its comparisons);
        None when there is nothing to compare with. A stochastic cell's is its availability bound, with the
        deterministic twin's optimum (from :attr:`sweep`) beside it."""
        twin = None if self.sweep is None else self.sweep.deterministic
        ref = best_known_reference(
            proven=self.cyclic.proven,
            cyclic_pph=self.cyclic.pph if self.cyclic.schedule is not None or self.cyclic.proven else None,
            windowed_pph=self.windowed.pph,
            upper_bound_pph=self.bounds.long_run,
            window_bound_pph=self.bounds.window,
            stochastic=self.stochastic,
        )
        if ref is not None and ref.is_bound and twin is not None:
            ref = replace(
                ref,
                deterministic_pph=twin.pph or None,
                deterministic_proven=twin.proven,
            )
        return ref

    @property
    def kind(self) -> ReferenceKind | None:
        ref = self.reference
        return None if ref is None else ref.kind

    @property
    def pph(self) -> float | None:
        """The reference value: what a controller's PPH is a percentage of (None: there is none)."""
        ref = self.reference
        return None if ref is None else ref.pph

    @property
    def proven(self) -> bool:
        return self.kind is ReferenceKind.PROVEN

    @property
    def bound_pph(self) -> float | None:
        """The bound of the reference's kind (:attr:`Reference.bound_pph`)."""
        ref = self.reference
        return None if ref is None else ref.bound_pph

    @property
    def gap(self) -> float | None:
        ref = self.reference
        return None if ref is None or ref.gap is None else round(ref.gap, 6)

    @property
    def certificate(self) -> str | None:
        """What certifies the reference: ``cycle`` (:attr:`CyclicStage.schedule`, replayed), ``play``
        (:attr:`WindowedStage.play`, replayable with ``mpcbench replay``), ``bound`` (a proven value met by a
        bound without a schedule: every run deadlocks) or None (an availability bound, or no reference)."""
        kind = self.kind
        if kind is ReferenceKind.WINDOWED:
            return "play"
        if kind in (ReferenceKind.PROVEN, ReferenceKind.CYCLIC):
            return "cycle" if self.cyclic.schedule is not None else "bound"
        return None

    @property
    def schedule(self) -> CertifiedSchedule | None:
        """The cyclic stage's certified schedule (what ``cyclic-optimum`` plays), whatever the reference."""
        return self.cyclic.schedule

    @property
    def play(self) -> str | None:
        """The windowed reference's stored play (a path), else None."""
        return self.windowed.play if self.kind is ReferenceKind.WINDOWED else None

    @property
    def why(self) -> str:
        """Why there is no reference (empty when there is one): the stages' own words."""
        if self.kind is not None:
            return ""
        parts = [self.cyclic.message or f"cyclic stage: {self.cyclic.status.value}"]
        if self.windowed.message and self.windowed.pph is None:
            parts.append(self.windowed.message)
        return "; ".join(parts)

    def _certificate_dict(self) -> dict[str, Any] | None:
        """The certificate as the JSON shows it: its kind and the cycle (``period_s``, ``products``,
        ``ramp_up``, ``cycle``, ``routes``) or the play (its path and windowed PPH)."""
        kind = self.certificate
        if kind == "cycle" and self.cyclic.schedule is not None:
            return {"kind": kind, **self.cyclic.schedule.to_dict()}
        if kind == "play":
            return {"kind": kind, "play": self.windowed.play, "pph": self.windowed.pph}
        return None if kind is None else {"kind": kind}

    def with_sweep(self, part: SweepPart) -> OptimumResult:
        """This result with what the sweep adds (:class:`SweepPart`)."""
        return replace(self, sweep=part)

    # -- JSON -----------------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The JSON of the cache, the store and ``solve --json``: the reference first (``kind``, ``pph``,
        ``bound_pph``, ``gap``, ``certificate``, ``why``), the stages, then the documented :data:`ALIASES`."""
        d: dict[str, Any] = {
            "layout": OPTIMUM_LAYOUT,
            "scenario": self.scenario,
            "content_hash": self.content_hash,
            "kind": None if self.kind is None else self.kind.value,
            "pph": self.pph,
            "bound_pph": self.bound_pph,
            "gap": self.gap,
            "certificate": self._certificate_dict(),
            "why": self.why,
            "stochastic": self.stochastic,
            "cyclic": self.cyclic.to_dict(),
            "windowed": self.windowed.to_dict(),
            "bounds": self.bounds.to_dict(),
            "rules": self.rules.to_dict(),
            "settings": _json(self.settings),
            "solve_s": self.solve_s,
            "messages": list(self.messages),
        }
        if self.sweep is not None:
            d["sweep"] = self.sweep.to_dict()
        ref = self.reference
        d.update(
            cpsat_pph=self.cyclic.cpsat_pph,
            exact_pph=self.cyclic.exact_pph,
            replay_pph=self.cyclic.replay_pph,
            upper_bound_pph=self.bounds.long_run,
            window_bound_pph=self.bounds.window,
            best_known_pph=None if ref is None or ref.is_bound else ref.pph,
            best_known_play=self.play,
            proven=self.proven,
            reference=d["kind"],
        )
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OptimumResult:
        """Read a result of this layout; an older one through :func:`migrate_optimum` (which refuses what it
        cannot read, with what to do)."""
        d = migrate_optimum(d)
        return cls(
            scenario=str(d["scenario"]),
            content_hash=str(d["content_hash"]),
            stochastic=bool(d["stochastic"]),
            cyclic=CyclicStage.from_dict(d["cyclic"]),
            windowed=WindowedStage.from_dict(d["windowed"]),
            bounds=Bounds.from_dict(d["bounds"]),
            rules=RuleScores.from_dict(d.get("rules") or {}),
            settings=dict(d.get("settings") or {}),
            solve_s=float(d.get("solve_s") or 0.0),
            messages=tuple(str(m) for m in d.get("messages") or ()),
            sweep=None if d.get("sweep") is None else SweepPart.from_dict(d["sweep"]),
        )


#: The layout of :meth:`OptimumResult.to_dict` (``layout`` in the JSON). 2: the reference at the top level,
#: each stage nested; 1 (no ``layout`` key): the flat layout of model versions 7-9.
OPTIMUM_LAYOUT = 2


class LayoutError(ValueError):
    """An optimum result of a layout that cannot be read: the message says to solve (or run) again."""


def migrate_optimum(d: dict[str, Any]) -> dict[str, Any]:
    """An optimum result's JSON in this layout (:data:`OPTIMUM_LAYOUT`): the one migration of older cache
    entries and store rows. Layout 2 is returned as it is. The flat layout 1 (model versions 7-9: the
    cyclic stage's value in ``pph``, the reference in ``best_known_pph`` and ``reference`` beside it, the
    sweep's fields at the top) is nested into the stages; the reference is then decided again from the
    stages, by the same rule. Anything older (no ``reference`` key: before model version 7) raises
    :class:`LayoutError`: it holds no windowed search or window bound to migrate."""
    layout = d.get("layout", 1)
    if layout == OPTIMUM_LAYOUT:
        return d
    if layout != 1 or "reference" not in d or "cyclic" in d:
        raise LayoutError(
            f"an optimum result of layout {layout!r} (model version {d.get('settings', {}).get('model_version')}) "
            "cannot be read by this version: solve the cell again (mpcbench solve), or run the sweep again"
        )
    cycle = tuple(d.get("cycle") or ())
    ramp = tuple(d.get("ramp_up") or ())
    routes = d.get("routes")
    if ramp and str(ramp[0]).startswith(ROUTE_MARKER):  # the oldest fleet layout: the route mode as the ramp-up
        routes, cycle, ramp = {"mode": ramp[0][len(ROUTE_MARKER) :], "moves": list(cycle)}, (), ()
    cyclic_value = d.get("pph") or None
    windowed_play = str(d.get("source", "")).startswith("windowed") and d.get("windowed_pph") is None
    if windowed_play:  # model version 7: the play's value stood in ``pph``
        cyclic_value = None
    status = OptimumStatus(d.get("status") or OptimumStatus.NOT_SOLVED)
    schedule = None
    if (cycle or routes) and d.get("period_s") and d.get("products_per_cycle") and not windowed_play:
        schedule = {
            "period_s": d["period_s"],
            "products": d["products_per_cycle"],
            "ramp_up": list(ramp),
            "cycle": list(cycle),
            "routes": routes,
        }
    if d.get("cpsat_pph") is None:
        replay = ReplayStatus.NOT_RUN
    elif d.get("replay_ok"):
        replay = ReplayStatus.OK
    elif d.get("replay_pph") is None:
        replay = ReplayStatus.NOT_CERTIFIED
    else:
        replay = ReplayStatus.MISMATCH if len(routes or ()) == 0 else ReplayStatus.BELOW_MODEL
    if status is OptimumStatus.OPTIMAL and cyclic_value is None and d.get("exact_pph") == 0.0:
        cyclic_value = 0.0  # every run deadlocks: 0 is the proven optimum
    stochastic = (
        d.get("reference") == ReferenceKind.AVAILABILITY.value
        or d.get("availability_bound_pph") is not None
        or d.get("availability_bounds") is not None
    )
    wpph = d.get("pph") if windowed_play else d.get("windowed_pph")
    new: dict[str, Any] = {
        "layout": OPTIMUM_LAYOUT,
        "scenario": d.get("scenario", ""),
        "content_hash": d.get("content_hash", ""),
        "stochastic": stochastic,
        "cyclic": {
            "status": status.value,
            "pph": cyclic_value,
            "message": d.get("message") or "",
            "source": "" if windowed_play else d.get("source") or "",
            "schedule": schedule,
            "cpsat_pph": d.get("cpsat_pph"),
            "replay_pph": d.get("replay_pph"),
            "replay": replay.value,
            "exact_pph": d.get("exact_pph"),
            "exact_states": d.get("exact_states"),
            "per_k": d.get("per_k") or [],
        },
        "windowed": {
            "pph": wpph,
            "message": "" if wpph is not None else "not run",
            "source": d.get("windowed_source") or (d.get("source", "") if windowed_play else ""),
            "budget": int((d.get("settings") or {}).get("windowed_budget") or 0),
            "evaluations": d.get("windowed_evaluations"),
            "decisions": d.get("windowed_decisions"),
            "play": d.get("best_known_play"),
        },
        "bounds": {
            "simple": d.get("bounds") or {},
            "fluid": d.get("fluid_bound_pph"),
            "long_run": d.get("upper_bound_pph"),
            "window": d.get("window_bound_pph"),
        },
        "rules": {"pph": d.get("rule_pph") or {}, "best": d.get("best_rule")},
        "settings": d.get("settings") or {},
        "solve_s": d.get("solve_s") or 0.0,
        "messages": [m for m in [d.get("reference_message") or ""] if m],
    }
    sweep_keys = ("display_cycle", "trace", "trace_error", "deterministic")
    if any(d.get(k) is not None for k in sweep_keys):
        new["sweep"] = {
            "display_cycle": d.get("display_cycle"),
            "cycle_source": None if d.get("display_cycle") is None else "schedule",
            "cycle_pph": None,
            "trace": d.get("trace"),
            "trace_error": d.get("trace_error"),
            "deterministic": d.get("deterministic"),
        }
    return new


@dataclass(frozen=True)
class TrainInfo:
    """What a training run reported (:class:`mpcbench.agents.TrainResult` without its evaluations);
    ``extra`` keeps fields this module does not know (a newer agent), so that they are written back."""

    kind: str = ""
    scenario: str = ""
    seed: int = 0
    checkpoint: str | None = None  # as the agent wrote it (the record's ``checkpoint`` is relative to the store)
    pph: float = 0.0
    actions: int = 0
    episodes: int = 0
    wall_s: float = 0.0
    train_s: float = 0.0
    cpu_s: float = 0.0
    converged: bool = False
    invalid_rate: float = 0.0
    batch_seeds: tuple[int, ...] = ()  # the seeds trained together in one process, this one among them
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: _json(getattr(self, f.name)) for f in fields(self) if f.name != "extra"}
        if not self.batch_seeds:  # not said (a record made before batches were recorded)
            del d["batch_seeds"]
        return {**d, **_json(self.extra)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainInfo:
        known = {f.name for f in fields(cls)} - {"extra"}
        kw = {k: v for k, v in d.items() if k in known}
        if "batch_seeds" in kw:
            kw["batch_seeds"] = tuple(int(x) for x in kw["batch_seeds"])
        return cls(**kw, extra={k: v for k, v in d.items() if k not in known})


@dataclass(frozen=True)
class RunRecord:
    """One run of a controller on one evaluation seed: its score, and for a learned agent its training.

    The first block is :class:`mpcbench.bench.RunResult`'s (greedy run from the empty cell); ``train_wall_s``
    is there for every agent that learned first; the rest only for a training job of the sweep: the
    training run's report, the action cycle its policy repeats (``strategy``, the paper's Figs. 6 and 7)
    and the paths, relative to the store, of its checkpoint and learning curves (Fig. 5).
    """

    pph: float
    products: int
    total_products: int
    sim_time: int
    actions: int
    invalid_actions: int
    deadlock: bool
    deadlock_time: int | None
    stopped_invalid: bool
    eval_wall_s: float
    train_wall_s: float | None = None
    # training jobs only (``checkpoint`` is set exactly for them)
    checkpoint: str | None = None
    curves: tuple[str, ...] = ()
    strategy: dict[str, Any] | None = None  # mpcbench.cycles.policy_cycle, or {"found": False, "error": ...}
    train: TrainInfo | None = None
    train_actions: int | None = None
    train_greedy_pph: float | None = None
    episodes: int | None = None
    envs: int | None = None
    # the trained policy sampling (not greedy) from the empty cell, one PPH per evaluation seed 0..n-1
    # (training jobs of agents the sweep samples, e.g. ppo-paper; empty otherwise)
    sampled_pph: tuple[float, ...] = ()

    _EVALUATE = (
        "pph",
        "products",
        "total_products",
        "sim_time",
        "actions",
        "invalid_actions",
        "deadlock",
        "deadlock_time",
        "stopped_invalid",
        "eval_wall_s",
    )

    @property
    def trained(self) -> bool:
        """Whether this is a training job's record (checkpoint, curves, strategy)."""
        return self.checkpoint is not None

    def to_dict(self) -> dict[str, Any]:
        """The JSON the store holds (the training keys only on a training job's record)."""
        d = {name: _json(getattr(self, name)) for name in self._EVALUATE}
        if self.train_wall_s is not None:
            d["train_wall_s"] = self.train_wall_s
        if self.trained:
            d["checkpoint"] = self.checkpoint
            d["curves"] = list(self.curves)
            d["strategy"] = self.strategy
            if self.train is not None:
                d["train"] = self.train.to_dict()
            d["train_actions"] = self.train_actions
            d["train_greedy_pph"] = self.train_greedy_pph
            d["episodes"] = self.episodes
            d["envs"] = self.envs
            if self.sampled_pph:
                d["sampled_pph"] = list(self.sampled_pph)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunRecord:
        """Read the result of an evaluation or training record of any store."""
        known = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in known}
        kw["curves"] = tuple(str(c) for c in kw.get("curves") or ())
        kw["sampled_pph"] = tuple(float(v) for v in kw.get("sampled_pph") or ())
        if isinstance(kw.get("train"), dict):
            kw["train"] = TrainInfo.from_dict(kw["train"])
        return cls(**kw)
