"""Scenario families: seeded generators of larger cells (flow lines and job shops).

``generate(family, seed)`` returns the text of a scenario file (docs/spec.md section 6)
drawn from ``numpy.random.default_rng(seed)``: the same family and seed always give
the same text. ``mpcbench generate FAMILY --seed N [--out FILE]`` is the command.

Families (see :data:`FAMILIES`): ``line-N`` and ``jobshop-N`` for N = 6, 12, 20
stations. :data:`EXACT_FAMILIES` adds ``line-N`` and ``jobshop-N`` for N = 4 and 5 with two
AGVs, one or two product types and buffers of one or two places: cells small enough for the exact
optimum (:mod:`mpcbench.baselines.optimum.exact`), drawn the same way but bundled nowhere and in
no tier (they are ground truth for the bounds, not benchmark cells). The stations are grouped into *work centres* of 1 to 3 identical
machines; an operation at a centre may run on any of its machines (alternative
machines). Every product type visits each centre at most once, so no route is
re-entrant:

* **line**: every type visits the centres in the one line order (a type may skip
  some centres);
* **job shop**: every type visits its own subset of the centres in its own order.

Travel comes from a ``layout`` (Manhattan grid placement, a line as a serpentine,
a job shop's machines on shuffled grid cells) and a ``speed``, rounded up to whole
seconds by the loader.

**Deadlock-free by construction.** The WPC count is a Little's-law estimate of what
saturates the bottleneck, capped so that no sequence of valid actions can
deadlock the deterministic cell. Why the cap suffices: in a deadlock no event is
pending, so no AGV is moving and nothing is claimed. A machine that refuses drops
then holds ``t = 2 n_buf + 1`` products (IB full, hence slot finished and
blocked, hence OB full; ``n_dl`` is left at its default ``2 n_buf + 1``).

* If every AGV is loaded and waits, some operation's machine set S refuses:
  ``n_wpc >= n_agv + sum_{k in S} t_k``.
* If an AGV is empty, every machine holding products offers an OB head whose next
  drop is refused (the sink never refuses); following "needs a refusing machine"
  from machine to machine must close a cycle. On a line the centre order forbids
  any cycle, so this case cannot happen; in a job shop a cycle has at least two
  machines (routes do not revisit a centre): ``n_wpc >= 2 min_k t_k``.

So the generators keep ``n_wpc <= n_agv - 1 + min_S sum_{k in S} t_k`` and, for job
shops, also ``n_wpc <= 2 min_k t_k - 1`` (:func:`wpc_cap`).

**WPC counts** (``wpcs``): ``"littles-law"`` (the default) is the estimate above; ``"binding"``
is the largest count under the same cap at which the WPCs still bind at the optimum of the fluid
LP (:func:`mpcbench.relaxation.fluid_bound`: WPC use >= :data:`BINDING_USE`), the regime where the
WPCs bind together with a machine and the fluid bound is known to be loose; where even ``n_agv + 1``
WPCs have slack, ``n_agv + 1``.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from .scenario import Scenario, parse_scenario

__all__ = ["BINDING_USE", "EXACT_FAMILIES", "FAMILIES", "WPC_RULES", "FamilySpec", "generate", "wpc_cap"]


@dataclass(frozen=True)
class FamilySpec:
    """What a family promises: its kind, station count and the ranges of the draws."""

    kind: str  # "line" or "jobshop"
    n_stations: int
    n_agv: tuple[int, int]  # inclusive range
    n_types: tuple[int, int]  # inclusive range
    n_buf: tuple[int, ...]  # choices per work centre
    columns: int  # grid columns of the layout
    time_step: int = 1  # every processing and travel time a multiple of this many seconds (1: as drawn)


FAMILIES: dict[str, FamilySpec] = {
    "line-6": FamilySpec("line", 6, (2, 3), (2, 3), (2, 3), 3),
    "line-12": FamilySpec("line", 12, (3, 4), (2, 4), (2, 3), 4),
    "line-20": FamilySpec("line", 20, (4, 6), (3, 4), (3, 4), 5),
    "jobshop-6": FamilySpec("jobshop", 6, (2, 3), (2, 3), (2, 3), 3),
    "jobshop-12": FamilySpec("jobshop", 12, (3, 4), (2, 4), (3,), 4),
    "jobshop-20": FamilySpec("jobshop", 20, (4, 6), (3, 4), (4,), 5),
}

#: Cells for ground truth: small enough for the exact optimum; bundled nowhere, in no tier.
EXACT_FAMILIES: dict[str, FamilySpec] = {
    "line-4": FamilySpec("line", 4, (2, 2), (1, 2), (1, 2), 2, 5),
    "line-5": FamilySpec("line", 5, (2, 2), (1, 2), (1, 2), 3, 5),
    "jobshop-4": FamilySpec("jobshop", 4, (2, 2), (1, 2), (1, 2), 2, 5),
    "jobshop-5": FamilySpec("jobshop", 5, (2, 2), (1, 2), (1, 2), 3, 5),
}
WPC_RULES = ("littles-law", "binding")
BINDING_USE = 0.99  # the fluid LP's WPC use from which the WPCs count as binding

_DX, _DY, _X0 = 6, 5, 4  # grid pitch (m) and x of the first column; IB at (x, y), OB at (x + 2, y)
_SPEEDS = (1.0, 1.25, 1.5)  # m/s


def wpc_cap(sc: Scenario, kind: str) -> int:
    """The largest WPC count for which no valid play can deadlock ``sc`` (module docstring).

    Assumes default ``n_dl`` (``2 n_buf + 1``), no route visiting a machine set twice
    and, for ``kind == "line"``, routes that follow the machine order.
    """
    t = [min(m.n_dl, 2 * m.n_buf + 1) for m in sc.machines]
    loaded = sc.n_agv - 1 + min(sum(t[k] for k in op.machines) for p in sc.products for op in p.ops)
    return loaded if kind == "line" else min(loaded, 2 * min(t) - 1)


def _partition(rng: np.random.Generator, n: int) -> list[int]:
    """Work-centre sizes (1 to 3 machines) that add up to ``n``; mostly pairs."""
    sizes: list[int] = []
    while sum(sizes) < n:
        left = n - sum(sizes)
        s = int(rng.choice([1, 2, 2, 3]))
        sizes.append(min(s, left))
    return sizes


def _routes(rng: np.random.Generator, kind: str, n_centres: int, n_types: int) -> list[list[int]]:
    """Each type's centres in visiting order; every centre is used by some type."""
    routes: list[list[int]] = []
    shortest = max(2, math.ceil(n_centres / 2))
    for _ in range(n_types):
        if kind == "line":
            keep = [c for c in range(n_centres) if rng.random() >= 0.25]
            while len(keep) < shortest:
                keep = sorted(set(keep) | {int(rng.integers(n_centres))})
            routes.append(keep)
        else:
            length = int(rng.integers(shortest, n_centres + 1))
            routes.append([int(c) for c in rng.permutation(n_centres)[:length]])
    for c in range(n_centres):
        if not any(c in r for r in routes):
            r = routes[int(rng.integers(n_types))]
            if kind == "line":
                r.append(c)
                r.sort()
            else:
                r.insert(int(rng.integers(len(r) + 1)), c)
    return routes


def _layout(
    rng: np.random.Generator, spec: FamilySpec
) -> tuple[list[tuple[int, int]], tuple[int, int], tuple[int, int]]:
    """IB positions of the machines (OB 2 m to the right), the source and the sink."""
    cols = spec.columns
    rows = math.ceil(spec.n_stations / cols)
    cells = [(c, r) for r in range(rows) for c in (range(cols) if r % 2 == 0 else reversed(range(cols)))]
    if spec.kind == "jobshop":
        cells = [cells[i] for i in rng.permutation(len(cells))]
    pos = [(_X0 + c * _DX, r * _DY) for c, r in cells[: spec.n_stations]]
    if spec.kind == "line":
        return pos, (0, 0), (0, rows * _DY)
    right = _X0 + cols * _DX
    return pos, (0, int(rng.integers(rows)) * _DY), (right, int(rng.integers(rows)) * _DY)


def _travel(a: tuple[int, int], b: tuple[int, int], speed: float) -> int:
    """Seconds from ``a`` to ``b`` as the loader computes them (Manhattan, rounded up)."""
    d = abs(a[0] - b[0]) + abs(a[1] - b[1])
    return math.ceil(Fraction(d) / Fraction(repr(speed)))


def generate(
    family: str, seed: int, *, n_agv: int | None = None, wpcs: str = "littles-law", max_wpcs: int | None = None
) -> str:
    """The scenario file (TOML text) of ``family`` drawn with ``seed``.

    ``n_agv`` overrides the drawn AGV count (the WPC cap follows it), e.g. for a
    benchmark that needs a fixed fleet. ``wpcs`` picks the WPC count (module docstring;
    ``"binding"`` names the cell ``<family>-seed<seed>-binding``). ``max_wpcs`` caps the count the rule
    picks (``-max<N>`` is added to the name), e.g. to keep a cell small enough for the exact optimum: with
    fewer WPCs than the binding count they bind all the more. Raises ``ValueError`` for an unknown family
    or WPC rule, a negative seed, ``n_agv < 1`` or ``max_wpcs < 1``.
    """
    specs = {**FAMILIES, **EXACT_FAMILIES}
    if family not in specs:
        raise ValueError(f"unknown family {family!r}: expected one of {', '.join(specs)}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if wpcs not in WPC_RULES:
        raise ValueError(f"unknown WPC rule {wpcs!r}: expected one of {', '.join(WPC_RULES)}")
    if max_wpcs is not None and (isinstance(max_wpcs, bool) or not isinstance(max_wpcs, int) or max_wpcs < 1):
        raise ValueError(f"max_wpcs must be an integer >= 1, got {max_wpcs!r}")
    spec = specs[family]
    rng = np.random.default_rng(int(seed))

    sizes = _partition(rng, spec.n_stations)
    centres: list[list[int]] = []
    for s in sizes:
        first = sum(len(c) for c in centres)
        centres.append(list(range(first, first + s)))
    bufs = [int(rng.choice(spec.n_buf)) for _ in sizes]
    drawn_agv = int(rng.integers(spec.n_agv[0], spec.n_agv[1] + 1))
    agvs = drawn_agv if n_agv is None else int(n_agv)
    if agvs < 1:
        raise ValueError(f"n_agv must be >= 1, got {n_agv!r}")
    n_types = int(rng.integers(spec.n_types[0], spec.n_types[1] + 1))
    routes = _routes(rng, spec.kind, len(sizes), n_types)
    # ~40 s per machine of a centre, +-30%: a centre's capacity is roughly balanced
    base = [40 * s for s in sizes]
    times = [[max(5, round(base[c] * rng.uniform(0.7, 1.3))) for c in r] for r in routes]
    step = spec.time_step
    if step > 1:
        times = [[max(step, step * round(t / step)) for t in r] for r in times]
    counts = [int(rng.integers(1, 3)) for _ in range(n_types)]
    release = [int(p) for p in rng.permutation(np.repeat(np.arange(n_types), counts))]
    ib_pos, source, sink = _layout(rng, spec)
    speed = float(rng.choice(_SPEEDS))

    # WPCs: Little's law (flow time / bottleneck time per product), plus one per AGV, capped
    loads = [0.0] * spec.n_stations
    flow = 0.0
    for p in release:
        prev = source
        for c, t in zip(routes[p], times[p], strict=True):
            for k in centres[c]:
                loads[k] += t / len(centres[c]) / len(release)
            ib = ib_pos[centres[c][0]]
            flow += (_travel(prev, ib, speed) + t) / len(release)
            prev = (ib[0] + 2, ib[1])
        flow += _travel(prev, sink, speed) / len(release)
    target = math.ceil(flow / max(loads)) + agvs
    t_k = [2 * bufs[c] + 1 for c, s in enumerate(sizes) for _ in range(s)]
    cap = agvs - 1 + min(sum(t_k[k] for k in centres[c]) for r in routes for c in r)
    if spec.kind == "jobshop":
        cap = min(cap, 2 * min(t_k) - 1)
    littles = max(agvs + 1, min(target, cap))
    assert littles <= cap  # cap >= agvs + 1 always: t_k >= 5

    names = [f"M{k + 1}" for k in range(spec.n_stations)]
    q = json.dumps
    centre_txt = ", ".join("+".join(names[k] for k in c) for c in centres)
    kind_txt = "flow line" if spec.kind == "line" else "job shop"
    binding = wpcs == "binding"
    capped = f" --max-wpcs {max_wpcs}" if max_wpcs is not None else ""
    command = f"mpcbench generate {family} --seed {seed}" + (" --wpcs binding" if binding else "") + capped
    name = f"{family}-seed{seed}" + ("-binding" if binding else "") + (f"-max{max_wpcs}" if capped else "")

    def text(n_wpc: int) -> str:
        rule = (
            " (the largest count under the deadlock-free cap"
            + (f" and {max_wpcs}" if capped else "")
            + " at which the WPCs bind at the fluid LP's optimum)"
            if binding
            else ""
        )
        desc = (
            f"Generated by `{command}`: a {kind_txt} of {spec.n_stations} stations in "
            f"{len(sizes)} work centres ({centre_txt}; alternative machines within a centre), {agvs} AGVs, "
            f"{n_types} product types, {n_wpc} WPCs{rule}. Non-re-entrant routes; deadlock-free by construction "
            "(see mpcbench.families)."
        )
        out = [f"name = {q(name)}", f"description = {q(desc)}"]
        out.append("release_sequence = [" + ", ".join(q(f"P{p + 1}") for p in release) + "]")
        out += ["", "[cell]", f"n_wpc = {n_wpc}", f"n_agv = {agvs}", 'agv_start = "source"', "machines = ["]
        for c, members in enumerate(centres):
            for k in members:
                out.append(f"  {{ name = {q(names[k])}, n_buf = {bufs[c]} }},  # centre {c + 1} of {len(sizes)}")
        if step > 1:  # the layout's travel times rounded up to the time step, as a matrix
            places = [source, *[q for x, y in ib_pos for q in ((x, y), (x + 2, y))], sink]
            out += ["]", "", "[transport]", f"# seconds: travel at {speed!r} m/s, rounded up to a multiple of {step} s"]
            out.append("times = [")
            for i, a in enumerate(places):
                row = [0 if i == j else step * math.ceil(_travel(a, b, speed) / step) for j, b in enumerate(places)]
                out.append("  [" + ", ".join(str(v) for v in row) + "],")
            out.append("]")
        else:
            out += [
                "]",
                "",
                "[transport]",
                f"speed = {speed!r}   # m/s; travel = Manhattan distance / speed, rounded up",
            ]
            out += ["", "[transport.layout]   # metres"]
            out.append(f"source = [{source[0]}, {source[1]}]")
            for k, (x, y) in enumerate(ib_pos):
                out.append(f'"{names[k]}.IB" = [{x}, {y}]')
                out.append(f'"{names[k]}.OB" = [{x + 2}, {y}]')
            out.append(f"sink = [{sink[0]}, {sink[1]}]")
        for p in range(n_types):
            out += ["", "[[products]]", f'name = "P{p + 1}"', "ops = ["]
            for c, t in zip(routes[p], times[p], strict=True):
                ms = [names[k] for k in centres[c]]
                m_txt = q(ms[0]) if len(ms) == 1 else "[" + ", ".join(q(m) for m in ms) + "]"
                out.append(f"  {{ machine = {m_txt}, time = {t} }},")
            out.append("]")
        return "\n".join(out) + "\n"

    top = cap if max_wpcs is None else min(cap, max_wpcs)
    if not binding:
        return text(min(littles, top))
    from .relaxation import fluid_bound  # scipy: only for --wpcs binding (the cell listing stays light)

    for n_wpc in range(top, agvs + 1, -1):
        candidate = text(n_wpc)
        if fluid_bound(parse_scenario(tomllib.loads(candidate))).wpc_util >= BINDING_USE:
            return candidate
    return text(min(agvs + 1, top))
