"""Scenario files: load and validate the TOML format of docs/spec.md section 6.

A scenario is a frozen :class:`Scenario` built from a TOML file with
:func:`load_scenario`, or with :func:`resolve_scenario` from a bundled name (``paper-set-1``,
``line-12-seed0``) or any path. The bundled cells form two tiers (:data:`mpcbench.resources.TIERS`):
``small`` (the paper's sets and the harder small cells) and ``scale`` (the generated family cells);
:func:`bundled_cells` lists them with their tier, family and seed.
Every problem with a file raises one :class:`ScenarioError` that names the file,
the field and what was expected; nothing is half-built.

Locations are numbered in the fixed order of docs/spec.md section 1, which is also the
order of the actions: ``source``, then ``Mk.IB``, ``Mk.OB`` for each machine in
scenario order, then ``sink``.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import re
import tomllib
from dataclasses import asdict, dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

from .errors import ScenarioError, did_you_mean
from .resources import TIERS, bundled_scenario_dir, bundled_tier_dir

__all__ = [
    "BUNDLED_DIR",
    "Breakdowns",
    "BundledCell",
    "Dynamics",
    "Machine",
    "Operation",
    "Product",
    "Scenario",
    "ScenarioError",
    "bundled_cells",
    "bundled_names",
    "bundled_tier",
    "load_scenario",
    "parse_scenario",
    "resolve_scenario",
]

BUNDLED_DIR = bundled_scenario_dir()


@dataclass(frozen=True)
class Operation:
    """One operation of a product: the machines that can run it (indices) and its time (s)."""

    machines: tuple[int, ...]
    time: int

    def __post_init__(self) -> None:
        if not self.machines:
            raise ValueError("an operation needs at least one machine")
        if self.time < 0:
            raise ValueError("processing time must be >= 0")


@dataclass(frozen=True)
class Product:
    """A product type: its name and its ordered operations."""

    name: str
    ops: tuple[Operation, ...]


@dataclass(frozen=True)
class Machine:
    """A workstation: inbound and outbound buffer capacity ``n_buf``, product cap ``n_dl``."""

    name: str
    n_buf: int
    n_dl: int

    def __post_init__(self) -> None:
        if self.n_buf < 1 or self.n_dl < 1:
            raise ValueError("n_buf and n_dl must be >= 1")


@dataclass(frozen=True)
class Breakdowns:
    """Machine breakdowns: time between failures and time to repair, in seconds."""

    mtbf: float
    mttr: float
    distribution: str = "exponential"  # or "fixed"
    machines: tuple[int, ...] = ()  # empty: every machine


@dataclass(frozen=True)
class Dynamics:
    """Stochastic behaviour of a scenario (``[dynamics]``); ``None`` on a scenario means deterministic."""

    breakdowns: Breakdowns | None = None
    processing_cv: float = 0.0  # coefficient of variation of processing times (lognormal noise)

    @property
    def stochastic(self) -> bool:
        return self.breakdowns is not None or self.processing_cv > 0


@dataclass(frozen=True)
class Scenario:
    """A production cell: everything the simulator needs, validated, immutable."""

    name: str
    description: str
    n_wpc: int
    n_agv: int
    agv_start: int
    machines: tuple[Machine, ...]
    products: tuple[Product, ...]
    release_sequence: tuple[int, ...]
    travel: tuple[tuple[int, ...], ...]
    load_time: int = 0
    unload_time: int = 0
    dynamics: Dynamics | None = None
    path: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        n_loc = self.n_locations
        if len(self.travel) != n_loc or any(len(r) != n_loc for r in self.travel):
            raise ValueError("travel matrix must be square over the locations")
        if self.n_wpc < 1 or self.n_agv < 1:
            raise ValueError("n_wpc and n_agv must be >= 1")
        if not 0 <= self.agv_start < n_loc:
            raise ValueError("agv_start out of range")
        if not self.release_sequence or any(not 0 <= p < len(self.products) for p in self.release_sequence):
            raise ValueError("release_sequence must name products")

    # -- locations -----------------------------------------------------------------
    @property
    def n_machines(self) -> int:
        return len(self.machines)

    @property
    def n_locations(self) -> int:
        return 2 * len(self.machines) + 2

    @functools.cached_property
    def locations(self) -> tuple[str, ...]:  # cached: the simulator's views ask for it at every decision
        names = ["source"]
        for m in self.machines:
            names += [f"{m.name}.IB", f"{m.name}.OB"]
        return (*names, "sink")

    @property
    def source(self) -> int:
        """Location index of the source (always 0)."""
        return 0

    @property
    def sink(self) -> int:
        """Location index of the sink (the last location)."""
        return 2 * len(self.machines) + 1

    # The location encoding lives here and nowhere else: source, then M1.IB, M1.OB, M2.IB, ..., then sink.
    def ib(self, k: int) -> int:
        """Location index of machine ``k``'s inbound buffer (``Mk.IB``)."""
        return 1 + 2 * k

    def ob(self, k: int) -> int:
        """Location index of machine ``k``'s outbound buffer (``Mk.OB``)."""
        return 2 + 2 * k

    def machine_of(self, a: int) -> int | None:
        """The machine whose IB or OB location ``a`` is; None for the source and the sink.

        Raises :class:`IndexError` for an index that is not a location.
        """
        sink = 2 * len(self.machines) + 1
        if 0 < a < sink:
            return (a - 1) >> 1
        if a == 0 or a == sink:
            return None
        raise IndexError(f"location index {a} out of range 0..{sink}")

    def is_ib(self, a: int) -> bool:
        """Is location ``a`` an inbound buffer (a drop of a product that has operations left)?"""
        return 0 < a < 2 * len(self.machines) + 1 and a % 2 == 1

    def is_ob(self, a: int) -> bool:
        """Is location ``a`` an outbound buffer (a pickup of a processed product)?"""
        return 0 < a < 2 * len(self.machines) + 1 and a % 2 == 0

    def location_index(self, name: str) -> int:
        """Index of a location name (``source``, ``M1.IB``, ``M1.OB``, ``sink``)."""
        try:
            return self.locations.index(name)
        except ValueError:
            raise KeyError(f"unknown location {name!r}; expected one of {', '.join(self.locations)}") from None

    @property
    def deterministic(self) -> bool:
        return self.dynamics is None or not self.dynamics.stochastic

    # -- identity ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("path")
        return d

    @property
    def content_hash(self) -> str:
        """SHA-256 of everything that changes behaviour (not the name, description or path)."""
        d = self.to_dict()
        d.pop("name")
        d.pop("description")
        blob = json.dumps(d, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def machine_loads(self) -> list[float]:
        """Processing seconds per released product on each machine, alternatives split evenly.

        A heuristic load (the rules use it to name the bottleneck), not a bound: the valid
        machine bound chooses the best split (:func:`mpcbench.bounds.simple_bounds`).
        """
        loads = [0.0] * self.n_machines
        seq = self.release_sequence
        for pidx in seq:
            for op in self.products[pidx].ops:
                for k in op.machines:
                    loads[k] += op.time / len(op.machines) / len(seq)
        return loads


# ----------------------------------------------------------------------------------
# Parsing
# ----------------------------------------------------------------------------------

_TOP_KEYS = {"name", "description", "cell", "transport", "products", "release_sequence", "dynamics"}
_CELL_KEYS = {"n_wpc", "n_buf", "n_dl", "agv_start", "machines", "n_agv", "release_sequence"}
_TRANSPORT_KEYS = {"times", "layout", "speed", "load_time", "unload_time"}


class _Reader:
    def __init__(self, file: str):
        self.file = file

    def fail(self, fld: str, expected: str, got: Any = None, *, has_got: bool = True) -> ScenarioError:
        return ScenarioError(self.file, fld, expected, got, has_got=has_got)

    def table(self, d: dict, fld: str, allowed: set[str]) -> dict:
        if not isinstance(d, dict):
            raise self.fail(fld, "a table", d)
        unknown = sorted(set(d) - allowed)
        if unknown:
            name = f"{fld}.{unknown[0]}" if fld else unknown[0]
            raise self.fail(name, f"one of the known keys ({', '.join(sorted(allowed))})", has_got=False)
        return d

    def req(self, d: dict, key: str, fld: str) -> Any:
        if key not in d:
            raise self.fail(fld, "a value (the field is missing)", has_got=False)
        return d[key]

    def integer(self, v: Any, fld: str, lo: int = 0) -> int:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail(fld, f"an integer >= {lo}", v)
        if isinstance(v, float):
            if not v.is_integer():
                raise self.fail(fld, "a whole number of seconds or items (fractions are refused)", v)
            v = int(v)
        if v < lo:
            raise self.fail(fld, f"an integer >= {lo}", v)
        return v

    def number(self, v: Any, fld: str, positive: bool = True) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.fail(fld, "a number", v)
        if positive and v <= 0:
            raise self.fail(fld, "a number > 0", v)
        if not positive and v < 0:
            raise self.fail(fld, "a number >= 0", v)
        return float(v)

    def string(self, v: Any, fld: str) -> str:
        if not isinstance(v, str) or not v:
            raise self.fail(fld, "a non-empty string", v)
        return v


def parse_scenario(data: dict[str, Any], file: str = "<scenario>", path: str | None = None) -> Scenario:
    """Validate an already-parsed TOML document into a :class:`Scenario`."""
    r = _Reader(file)
    r.table(data, "", _TOP_KEYS)
    name = r.string(r.req(data, "name", "name"), "name")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise r.fail("description", "a string", description)

    cell = r.table(r.req(data, "cell", "cell"), "cell", _CELL_KEYS)
    n_wpc = r.integer(r.req(cell, "n_wpc", "cell.n_wpc"), "cell.n_wpc", 1)
    n_agv = r.integer(cell.get("n_agv", 1), "cell.n_agv", 1)
    default_buf = r.integer(cell["n_buf"], "cell.n_buf", 1) if "n_buf" in cell else None
    default_dl = r.integer(cell["n_dl"], "cell.n_dl", 1) if "n_dl" in cell else None

    raw_machines = r.req(cell, "machines", "cell.machines")
    if not isinstance(raw_machines, list) or not raw_machines:
        raise r.fail("cell.machines", "a non-empty list of machine names or tables", raw_machines)
    machines: list[Machine] = []
    for i, m in enumerate(raw_machines):
        fld = f"cell.machines[{i}]"
        if isinstance(m, str):
            mname, n_buf, n_dl = m, default_buf, default_dl
        elif isinstance(m, dict):
            r.table(m, fld, {"name", "n_buf", "n_dl"})
            mname = r.string(r.req(m, "name", f"{fld}.name"), f"{fld}.name")
            n_buf = r.integer(m["n_buf"], f"{fld}.n_buf", 1) if "n_buf" in m else default_buf
            n_dl = r.integer(m["n_dl"], f"{fld}.n_dl", 1) if "n_dl" in m else default_dl
        else:
            raise r.fail(fld, "a machine name or a table {name, n_buf, n_dl}", m)
        if not mname or mname in ("source", "sink") or "." in mname:
            raise r.fail(f"{fld}.name", "a machine name other than source/sink, without '.'", mname)
        if mname in {x.name for x in machines}:
            raise r.fail(f"{fld}.name", "a name not used by another machine", mname)
        if n_buf is None:
            raise r.fail("cell.n_buf", "a value (the field is missing)", has_got=False)
        machines.append(Machine(mname, n_buf, n_dl if n_dl is not None else 2 * n_buf + 1))
    mindex = {m.name: i for i, m in enumerate(machines)}
    locations = ["source"] + [f"{m.name}.{b}" for m in machines for b in ("IB", "OB")] + ["sink"]
    n_loc = len(locations)

    agv_start_name = cell.get("agv_start", "source")
    if agv_start_name not in locations:
        raise r.fail("cell.agv_start", f"a location name ({', '.join(locations)})", agv_start_name)

    # products
    raw_products = r.req(data, "products", "products")
    if not isinstance(raw_products, list) or not raw_products:
        raise r.fail("products", "a non-empty array of tables [[products]]", raw_products)
    products: list[Product] = []
    for i, p in enumerate(raw_products):
        fld = f"products[{i}]"
        r.table(p, fld, {"name", "ops"})
        pname = r.string(r.req(p, "name", f"{fld}.name"), f"{fld}.name")
        if pname in {x.name for x in products}:
            raise r.fail(f"{fld}.name", "a name not used by another product", pname)
        raw_ops = r.req(p, "ops", f"{fld}.ops")
        if not isinstance(raw_ops, list) or not raw_ops:
            raise r.fail(f"{fld}.ops", "a non-empty list of { machine, time } tables", raw_ops)
        ops = []
        for j, op in enumerate(raw_ops):
            ofld = f"{fld}.ops[{j}]"
            r.table(op, ofld, {"machine", "time"})
            mach = r.req(op, "machine", f"{ofld}.machine")
            names = [mach] if isinstance(mach, str) else mach
            if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
                raise r.fail(f"{ofld}.machine", "a machine name or a non-empty list of names", mach)
            for n in names:
                if n not in mindex:
                    raise r.fail(f"{ofld}.machine", f"a machine of cell.machines ({', '.join(mindex)})", n)
            if len(set(names)) != len(names):
                raise r.fail(f"{ofld}.machine", "distinct alternative machines", mach)
            t = r.integer(r.req(op, "time", f"{ofld}.time"), f"{ofld}.time", 0)
            ops.append(Operation(tuple(mindex[n] for n in names), t))
        products.append(Product(pname, tuple(ops)))
    pindex = {p.name: i for i, p in enumerate(products)}

    # release sequence
    if "release_sequence" in data and "release_sequence" in cell:
        raise r.fail("release_sequence", "one release_sequence (top level or [cell], not both)", has_got=False)
    rs_fld = "release_sequence" if "release_sequence" in data else "cell.release_sequence"
    raw_rs = data.get("release_sequence", cell.get("release_sequence"))
    if raw_rs is None:
        if len(products) > 1:
            raise r.fail(
                "release_sequence", "a list of product names (required with several product types)", has_got=False
            )
        release = (0,)
    else:
        if not isinstance(raw_rs, list) or not raw_rs:
            raise r.fail(rs_fld, "a non-empty list of product names", raw_rs)
        for n in raw_rs:
            if n not in pindex:
                raise r.fail(rs_fld, f"product names ({', '.join(pindex)})", n)
        release = tuple(pindex[n] for n in raw_rs)

    # transport
    tr = r.table(r.req(data, "transport", "transport"), "transport", _TRANSPORT_KEYS)
    if ("times" in tr) == ("layout" in tr):
        raise r.fail("transport", "exactly one of 'times' (a matrix) or 'layout' with 'speed'", has_got=False)
    if "times" in tr:
        if "speed" in tr:
            raise r.fail("transport.speed", "no speed with a times matrix (speed goes with layout)", tr["speed"])
        raw = tr["times"]
        if not isinstance(raw, list) or len(raw) != n_loc:
            got = len(raw) if isinstance(raw, list) else raw
            raise r.fail("transport.times", f"{n_loc} rows, one per location ({', '.join(locations)})", got)
        travel = []
        for i, row in enumerate(raw):
            if not isinstance(row, list) or len(row) != n_loc:
                got = len(row) if isinstance(row, list) else row
                raise r.fail(f"transport.times[{i}]", f"{n_loc} columns", got)
            out_row = []
            for j, v in enumerate(row):
                fld = f"transport.times[{i}][{j}] ({locations[i]} -> {locations[j]})"
                v = r.integer(v, fld, 0)
                if i == j and v != 0:
                    raise r.fail(fld, "0 on the diagonal", v)
                if i != j and v == 0:
                    raise r.fail(fld, "a travel time >= 1 off the diagonal", v)
                out_row.append(v)
            travel.append(tuple(out_row))
    else:
        layout = tr["layout"]
        if not isinstance(layout, dict):
            raise r.fail("transport.layout", "a table of location = [x, y]", layout)
        unknown = sorted(set(layout) - set(locations))
        if unknown:
            raise r.fail(f"transport.layout.{unknown[0]}", f"a location name ({', '.join(locations)})", has_got=False)
        coords = {}
        for loc in locations:
            if loc not in layout:
                raise r.fail(f"transport.layout.{loc}", "[x, y] (the location is missing)", has_got=False)
            xy = layout[loc]
            ok = isinstance(xy, list) and len(xy) == 2
            ok = ok and all(isinstance(c, int | float) and not isinstance(c, bool) and c >= 0 for c in xy)
            if not ok:
                raise r.fail(f"transport.layout.{loc}", "[x, y] with numbers >= 0", xy)
            coords[loc] = (Fraction(repr(xy[0])), Fraction(repr(xy[1])))
        speed = Fraction(repr(r.number(r.req(tr, "speed", "transport.speed"), "transport.speed")))
        travel = []
        for a in locations:
            row = []
            for b in locations:
                d = abs(coords[a][0] - coords[b][0]) + abs(coords[a][1] - coords[b][1])
                t = math.ceil(d / speed)
                if a != b and t == 0:
                    raise r.fail(
                        f"transport.layout.{b}",
                        f"a position apart from {a} (travel 0 only on the diagonal)",
                        list(layout[b]),
                    )
                row.append(t)
            travel.append(tuple(row))
    load_time = r.integer(tr.get("load_time", 0), "transport.load_time", 0)
    unload_time = r.integer(tr.get("unload_time", 0), "transport.unload_time", 0)

    dynamics = _parse_dynamics(r, data.get("dynamics"), mindex) if "dynamics" in data else None

    return Scenario(
        name=name,
        description=description,
        n_wpc=n_wpc,
        n_agv=n_agv,
        agv_start=locations.index(agv_start_name),
        machines=tuple(machines),
        products=tuple(products),
        release_sequence=release,
        travel=tuple(travel),
        load_time=load_time,
        unload_time=unload_time,
        dynamics=dynamics,
        path=path,
    )


def _parse_dynamics(r: _Reader, d: Any, mindex: dict[str, int]) -> Dynamics:
    r.table(d, "dynamics", {"breakdowns", "processing_cv"})
    bd = None
    if "breakdowns" in d:
        b = r.table(d["breakdowns"], "dynamics.breakdowns", {"mtbf", "mttr", "distribution", "machines"})
        mtbf = r.number(r.req(b, "mtbf", "dynamics.breakdowns.mtbf"), "dynamics.breakdowns.mtbf")
        mttr = r.number(r.req(b, "mttr", "dynamics.breakdowns.mttr"), "dynamics.breakdowns.mttr")
        dist = b.get("distribution", "exponential")
        if dist not in ("exponential", "fixed"):
            raise r.fail("dynamics.breakdowns.distribution", "'exponential' or 'fixed'", dist)
        machines = b.get("machines", [])
        if not isinstance(machines, list) or any(m not in mindex for m in machines):
            raise r.fail("dynamics.breakdowns.machines", f"a list of machine names ({', '.join(mindex)})", machines)
        bd = Breakdowns(mtbf, mttr, dist, tuple(mindex[m] for m in machines))
    cv = r.number(d.get("processing_cv", 0.0), "dynamics.processing_cv", positive=False)
    return Dynamics(bd, cv)


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Load and validate one scenario file."""
    p = Path(path)
    file = str(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ScenarioError(file, "(file)", "a readable scenario file", e.strerror, has_got=True) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        expected = f"UTF-8 text, as TOML is; byte 0x{raw[e.start]:02x} on line {line} is not (save the file as UTF-8)"
        raise ScenarioError(file, "(encoding)", expected, has_got=False) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(file, "(syntax)", f"valid TOML ({e})", has_got=False) from None
    return parse_scenario(data, file=file, path=str(p.resolve()))


@dataclass(frozen=True)
class BundledCell:
    """One bundled scenario file: its name, its tier and file, and for a generated cell (tier ``scale``) the
    family and seed that :func:`mpcbench.families.generate` drew it with (its name is ``<family>-seed<seed>``)."""

    name: str
    tier: str
    path: Path
    family: str | None = None
    seed: int | None = None


_FAMILY_CELL = re.compile(r"(?P<family>.+)-seed(?P<seed>\d+)")


def _natural(p: Path) -> tuple:
    """Order file names with their numbers read as numbers (``line-6`` before ``line-12``)."""
    return tuple((1, int(t)) if t.isdigit() else (0, t) for t in re.split(r"(\d+)", p.name))


def bundled_cells(tier: str | None = None) -> list[BundledCell]:
    """The bundled cells of ``tier`` (``small`` or ``scale``; None: every tier), sorted by name within a tier
    (numbers as numbers: ``line-6-seed0`` before ``line-12-seed0``), the tiers in the order of :data:`mpcbench.resources.TIERS`."""
    cells = []
    for t in TIERS if tier is None else (tier,):
        folder = bundled_tier_dir(t)
        if not folder.is_dir():
            continue
        for p in sorted(folder.glob("*.toml"), key=_natural):
            m = _FAMILY_CELL.fullmatch(p.stem) if t == "scale" else None
            family, seed = (m["family"], int(m["seed"])) if m else (None, None)
            cells.append(BundledCell(p.stem, t, p, family, seed))
    return cells


def bundled_names(tier: str | None = "small") -> list[str]:
    """Names of the bundled scenarios of ``tier``, sorted: by default the ``small`` tier (the paper's sets and
    the harder small cells, what the per-cell tests and ``mpcbench check`` go through); ``"scale"`` the
    generated family cells; None every tier (``mpcbench list``, ``mpcbench run --all``)."""
    return [c.name for c in bundled_cells(tier)]


def bundled_tier(name: str) -> str:
    """The tier of a scenario name: ``scale`` for a bundled scale cell's name, ``small`` for every other one
    (the bundled small cells and a user's own files)."""
    return "scale" if name in bundled_names("scale") else "small"


def resolve_scenario(name_or_path: str | os.PathLike[str] | Scenario) -> Scenario:
    """A :class:`Scenario` from a bundled name of any tier (``paper-set-1``, ``line-12-seed0``), a path, or a
    Scenario."""
    if isinstance(name_or_path, Scenario):
        return name_or_path
    s = str(name_or_path)
    if not s.endswith(".toml"):
        for cell in bundled_cells():
            if cell.name == s:
                return load_scenario(cell.path)
    p = Path(s)
    if p.is_file():
        return load_scenario(p)
    if s.endswith(".toml") or p.parent != Path("."):
        why = "is not a file" if p.exists() else "does not exist"
        raise ScenarioError(s, "(scenario)", f"a scenario file, but this path {why}", has_got=False)
    names = bundled_names(None)
    expected = f"a bundled scenario name ({', '.join(names)}) or a path to a .toml file{did_you_mean(s, names)}"
    raise ScenarioError(s, "(scenario)", expected, has_got=False)
