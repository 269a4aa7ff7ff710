"""The typed results a sweep stores and everything downstream reads (the ``result`` of a store record).

* :class:`OptimumRecord`: the optimum row of a scenario (what :func:`mpcbench.baselines.optimum.solve`
  found, plus what the sweep adds: the cycle as read from the sink, its trace, and on a stochastic
  cell the deterministic twin's optimum and the availability-adjusted bound);
* :class:`RunRecord`: one evaluation or training run of a controller on one seed;
* :class:`Reference` (:attr:`OptimumRecord.reference`): the one reference of a cell, its kind (``proven``,
  ``cyclic``, ``windowed``, ``availability``), value and bound, and its one wording (:meth:`Reference.describe`);
  :func:`reference_fields` its JSON; :func:`pph_text` and :func:`reference_text` how PPH (0.1) and
  references (two decimals) are printed;
* :func:`within_tolerance` and :data:`WITHIN`: the one definition of "came within 1% of the reference".

Why a module of its own: the store writes these records as JSON and the report, the figures, the
checks and the console summary read them back. Each record's ``from_dict`` reads every record already
in a store (older formats included), ``to_dict`` writes the JSON the sweep has always written, so the
records' checksums and the store's resumption do not depend on this module. It imports nothing of the
suite (a leaf): the optimum solver uses its status types too.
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
    "DeterministicTwin",
    "KResult",
    "KStatus",
    "OptimumRecord",
    "OptimumStatus",
    "Reference",
    "ReferenceKind",
    "RouteSchedule",
    "RunRecord",
    "TrainInfo",
    "best_known_reference",
    "pph_text",
    "reference_fields",
    "reference_text",
    "within_tolerance",
]

#: The optimum solver's model and result-format version (:mod:`mpcbench.baselines.optimum.solve`): its cache
#: key and the sweep's solve-job configuration. Here, in the leaf module, so that planning a sweep does not
#: import the solver. Bump when the model, the budgets' meaning or the result format changes.
MODEL_VERSION = 9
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


@dataclass(frozen=True)
class OptimumRecord:
    """The optimum row of a scenario, as the store holds it.

    The fields up to ``source`` are :class:`mpcbench.baselines.optimum.OptimumResult`'s; the sweep adds
    ``display_cycle`` (the same cycle read from a drop at the sink, as in the paper), ``trace`` (one
    period of it, :func:`mpcbench.cycles.trace_cycle`, for the figures) or ``trace_error``, and on a
    stochastic cell ``deterministic`` and the availability-adjusted bounds. A fleet schedule is
    ``routes`` (its ``cycle`` and ``ramp_up`` are then empty); older records that hid it in ``cycle``
    with a ``"@route:<mode>"`` ramp-up are read into ``routes``.
    """

    scenario: str = ""
    content_hash: str = ""
    pph: float = 0.0  # best certified value (0 when none)
    cpsat_pph: float | None = None
    exact_pph: float | None = None
    period_s: int | None = None
    products_per_cycle: int | None = None
    status: OptimumStatus = OptimumStatus.NOT_SOLVED
    proven: bool = False
    upper_bound_pph: float | None = None
    bounds: dict[str, float] = field(default_factory=dict)  # simple bounds: machine, agv, wpc
    cycle: tuple[str, ...] = ()  # location names, one per action
    ramp_up: tuple[str, ...] = ()
    routes: RouteSchedule | None = None  # the fleet schedule, when several AGVs follow routes
    replay_pph: float | None = None
    replay_ok: bool = False
    per_k: tuple[KResult, ...] = ()
    solve_s: float = 0.0
    message: str = ""  # the cyclic stage's
    exact_states: int | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    source: str = ""
    reference_message: str = ""  # the reference stage's (since model version 9)
    # the reference (since model version 7; ``reference`` in the JSON is ``reference_kind``)
    best_known_pph: float | None = None
    reference_kind: ReferenceKind | None = None
    fluid_bound_pph: float | None = None
    window_bound_pph: float | None = None
    gap: float | None = None
    best_known_play: str | None = None
    windowed_pph: float | None = None
    windowed_source: str = ""
    windowed_evaluations: int | None = None
    windowed_decisions: int | None = None
    rule_pph: dict[str, float] = field(default_factory=dict)
    best_rule: str | None = None
    # added by the sweep
    display_cycle: tuple[str, ...] | None = None
    trace: dict[str, Any] | None = None  # plain lists, as trace_cycle returns them
    trace_error: str | None = None
    deterministic: DeterministicTwin | None = None
    availability_bounds: dict[str, float | None] | None = None  # machine, agv, wpc, best; stochastic cells only
    availability_bound_pph: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", OptimumStatus(self.status))
        if self.reference_kind is not None:
            object.__setattr__(self, "reference_kind", ReferenceKind(self.reference_kind))

    @property
    def stochastic(self) -> bool:
        """Whether this is the row of a stochastic cell (availability-adjusted bounds, no schedule)."""
        return self.availability_bounds is not None

    @property
    def has_schedule(self) -> bool:
        """Whether a certified schedule comes with the value (a cycle to replay, or a fleet's routes)."""
        return bool(self.cycle) or self.routes is not None

    @property
    def schedule_moves(self) -> tuple[str, ...]:
        """The schedule's actions as listed: the cycle, or a fleet's ``"g:location"`` moves (empty when none)."""
        return self.routes.moves if self.routes is not None else self.cycle

    @property
    def reference(self) -> Reference | None:
        """What the cell's controllers are compared with (:class:`Reference`, the one place that decides it);
        None when there is nothing to compare with.

        A stochastic row: its availability-adjusted bound, with the deterministic twin's optimum beside it;
        a proven value: the optimum; else the best known value (:func:`best_known_reference`): the larger of
        the certified cyclic value (``pph``) and the windowed play's (``windowed_pph``), ``windowed`` when
        the windowed one is the larger, else ``cyclic``. Rows of an older format without ``windowed_pph``:
        ``windowed`` when the value is a stored play's (``source`` ``windowed...``).
        """
        if self.stochastic or self.availability_bound_pph is not None:
            if self.availability_bound_pph is None:
                return None
            twin = self.deterministic
            bound = float(self.availability_bound_pph)
            return Reference(
                bound,
                ReferenceKind.AVAILABILITY,
                upper_bound_pph=bound,
                deterministic_pph=None if twin is None or not twin.pph else float(twin.pph),
                deterministic_proven=None if twin is None else twin.proven,
            )
        old_play = self.windowed_pph is None and self.source.startswith("windowed")
        return best_known_reference(
            proven=self.proven,
            cyclic_pph=None if old_play else self.pph,
            windowed_pph=self.pph if old_play else self.windowed_pph,
            upper_bound_pph=self.upper_bound_pph,
            window_bound_pph=self.window_bound_pph,
        )

    def with_twin(self, twin: OptimumRecord | None) -> OptimumRecord:
        """The row of a stochastic cell: this row (the solver's, whose bounds on a stochastic cell are the
        availability-adjusted ones, :func:`mpcbench.bounds.availability_bounds`) with the availability
        bounds and the deterministic twin's optimum (``twin``: the same cell solved without its dynamics)."""
        bounds = {k: (float(v) if math.isfinite(float(v)) else None) for k, v in self.bounds.items()}
        det = None
        if twin is not None:
            det = DeterministicTwin(
                twin.pph, twin.proven, twin.status, twin.upper_bound_pph, twin.content_hash, twin.period_s
            )
        return replace(
            self,
            availability_bounds={**bounds, "best": self.upper_bound_pph},
            availability_bound_pph=self.upper_bound_pph,
            deterministic=det,
        )

    _SWEEP = ("display_cycle", "trace", "trace_error", "deterministic")
    _STOCHASTIC = ("availability_bounds", "availability_bound_pph")

    def to_dict(self) -> dict[str, Any]:
        """The JSON the store holds: the solver's fields always (``routes`` None without a fleet schedule),
        the sweep's only where they were made."""
        d: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in self._SWEEP:
                if v is None:
                    continue
            elif f.name in self._STOCHASTIC and not self.stochastic:
                continue
            d["reference" if f.name == "reference_kind" else f.name] = _json(v)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OptimumRecord:
        """Read an optimum row of any store or cache file (unknown keys ignored, missing ones defaulted)."""
        known = {f.name for f in fields(cls)} - {"reference_kind"}
        kw: dict[str, Any] = {k: v for k, v in d.items() if k in known}
        if isinstance(d.get("reference"), str):
            kw["reference_kind"] = d["reference"]
        if kw.get("rule_pph") is None:
            kw.pop("rule_pph", None)
        if kw.get("windowed_source") is None:
            kw.pop("windowed_source", None)
        cycle = tuple(str(a) for a in kw.get("cycle") or ())
        ramp = tuple(str(a) for a in kw.get("ramp_up") or ())
        routes = kw.get("routes")
        kw["routes"] = RouteSchedule.from_dict(routes) if isinstance(routes, dict) else None
        if ramp and ramp[0].startswith(ROUTE_MARKER):
            kw["routes"] = RouteSchedule(ramp[0][len(ROUTE_MARKER) :], cycle)
            cycle, ramp = (), ()
        kw["cycle"], kw["ramp_up"] = cycle, ramp
        kw["per_k"] = tuple(KResult.from_dict(k) for k in kw.get("per_k") or ())
        if kw.get("display_cycle") is not None:
            kw["display_cycle"] = tuple(str(a) for a in kw["display_cycle"])
        if kw.get("deterministic") is not None:
            kw["deterministic"] = DeterministicTwin.from_dict(kw["deterministic"])
        if kw.get("status") is None:
            kw.pop("status", None)
        for name in ("bounds", "settings", "message", "source", "reference_message"):
            if kw.get(name) is None:
                kw.pop(name, None)
        return cls(**kw)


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
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: _json(getattr(self, f.name)) for f in fields(self) if f.name != "extra"}
        return {**d, **_json(self.extra)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainInfo:
        known = {f.name for f in fields(cls)} - {"extra"}
        return cls(**{k: v for k, v in d.items() if k in known}, extra={k: v for k, v in d.items() if k not in known})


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
