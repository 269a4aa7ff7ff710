"""Several AGVs: a K-cyclic CP-SAT schedule of a fleet, and the route-following controller that replays it.

:class:`FleetModel` is a *conservative* periodic model: every loaded move is given to
one AGV by a multi-vehicle routing constraint (``AddMultipleCircuit``: every route leaves and
returns to a depot, at most ``n_agv`` routes, each route one AGV's cycle of one period); each
operation chooses one of its machines (optional intervals). Per move: decision ``D``, arrival
``A = D + empty travel``, pickup ``U = max(A, F)`` (the AGV waits at the parking for its
product), drop ``R = U + loaded travel``; per op: start ``S >= R``, finish ``F = S + p``.
Absolute times are read in the period's frame through integer heights (``t = frame + h T``).
Machines, cyclic over the period (an interval and its copy one period later):

* the slot holds the product over ``[S, F)`` (capacity 1);
* the IB holds it (or the promise of a place) over ``[D, S)`` from the decision of the move
  that brings it (capacity ``n_buf``): the drop is valid when the AGV decides, and at the claim;
* the OB holds it over ``[F, U)`` (capacity ``n_buf``): a finished product never waits in the
  slot, blocking is not planned;
* with an ``n_dl`` cap below ``2 n_buf + 1``, the machine holds it over ``[D, U)`` (capacity ``n_dl``);
* an AGV decides on a pickup only when its product is in the slot or the OB (``S <= D``);
* the WPCs: Little's law, the products' total time in the cell ``<= n_wpc T``.

Not modelled (the simulator decides): the no-idle rule (an empty AGV is asked as soon as any
action is valid, so it cannot wait for the product its route wants next) and the claim order
at an OB when several AGVs wait there. Hence the schedule is **replayed** by the
route-following controller :class:`RouteController` and only the replayed rate
(:func:`route_rate`, exact by state repetition) is reported.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from ortools.sat.python import cp_model

from mpcbench.scenario import Scenario
from mpcbench.sim import Cell

from .model import Move, build_moves, concrete_moves, enforcement, machine_choice

__all__ = ["FleetModel", "FleetSchedule", "RouteController", "RouteRate", "route_rate"]


@dataclass(frozen=True)
class FleetSchedule:
    """A fleet solution: per AGV route, the moves (pickup, drop locations) in its order, the period."""

    k: int
    period: int
    routes: tuple[tuple[tuple[int, int], ...], ...]  # per route: (pick, drop) per move, in the AGV's order
    moves: tuple[Move, ...]

    def flat(self) -> list[tuple[int, tuple[int, int]]]:
        return [(g, mv) for g, r in enumerate(self.routes) for mv in r]


def _enforce(ct: cp_model.Constraint, *conds: object) -> None:
    """Enforce ``ct`` by the conjunction ``conds`` (True / literals); it must not be false."""
    e = enforcement(*conds)
    if e is None:
        raise AssertionError
    if e:
        ct.OnlyEnforceIf(e)


class FleetModel:
    """The conservative fleet model for ``k`` products per period, ``t_lb <= T <= t_ub``.

    ``__init__`` builds the model one family at a time (each ``_add_*`` method declares its variables and posts
    one family of constraints, with the rule of docs/spec.md it encodes). The order of the calls is the order of
    the variables and constraints in the model, which CP-SAT's deterministic search depends on.
    """

    def __init__(self, sc: Scenario, k: int, t_lb: int, t_ub: int, h_max: int | None = None) -> None:
        self.sc, self.k = sc, k
        self.moves, self.ops = build_moves(sc, k)
        self.model = cp_model.CpModel()
        self._H = h_max if h_max is not None else max(1, min(sc.n_wpc, 3 * len(self.ops) // max(1, k) + 2))
        self._horizon = (self._H + 2) * t_ub
        self._tmax = max(max(row) for row in sc.travel)
        self.T = self.model.NewIntVar(t_lb, t_ub, "T")
        self.choice = machine_choice(self.model, self.ops)
        self._add_frames(t_ub)
        self._add_agv_times()
        self._add_op_times()
        self._add_routes()
        self._add_route_times(t_ub)
        self._add_occupancies(t_ub)
        self._add_machine_capacities(t_ub)
        self._add_wpcs_and_fleet_work()
        self.t_obj = self.T
        self.model.Minimize(self.T)

    def _picks(self, x: int) -> list[tuple[Any, int]]:
        """The pickup alternatives of move ``x``: (condition, location)."""
        mv = self.moves[x]
        if mv.pick_op is None:
            return [(True, self.sc.source)]
        return [(self.choice[mv.pick_op][q], self.sc.ob(q)) for q in self.ops[mv.pick_op].alts]

    def _drops(self, x: int) -> list[tuple[Any, int]]:
        """The drop alternatives of move ``x``: (condition, location)."""
        mv = self.moves[x]
        if mv.drop_op is None:
            return [(True, self.sc.sink)]
        return [(self.choice[mv.drop_op][q], self.sc.ib(q)) for q in self.ops[mv.drop_op].alts]

    def _add_frames(self, t_ub: int) -> None:
        """Per move: the frame decision ``d`` in ``[0, T)`` and the height ``h`` (absolute decision ``d + h T``;
        source moves ``h = 0``). docs/spec.md section 5 (a cyclic schedule of one period)."""
        m, T, moves, H = self.model, self.T, self.moves, self._H
        nm = len(moves)
        self.d = d = [m.NewIntVar(0, t_ub - 1, f"d{x}") for x in range(nm)]
        self.h = h = [m.NewIntVar(0, 0 if mv.stage == 0 else H, f"h{x}") for x, mv in enumerate(moves)]
        self._hT = hT = [m.NewIntVar(0, H * t_ub, f"hT{x}") for x in range(nm)]
        for x in range(nm):
            if moves[x].stage == 0:
                m.Add(hT[x] == 0)
            else:
                m.AddMultiplicationEquality(hT[x], [h[x], T])
            m.Add(d[x] <= T - 1)

    def _add_agv_times(self) -> None:
        """Per move, absolute times: decision ``D``, arrival ``A = D + empty travel``, drop ``R = U + loaded
        travel`` (load + travel + unload, under the choices of its pickup and drop).

        docs/spec.md section 1 ("AGVs": travel times and handling durations) and section 2 ("Time")."""
        m, nm, horizon, tmax, tr = self.model, len(self.moves), self._horizon, self._tmax, self.sc.travel
        hand = self.sc.load_time + self.sc.unload_time
        self._D = D = [m.NewIntVar(0, horizon, f"D{x}") for x in range(nm)]
        self._A = A = [m.NewIntVar(0, horizon, f"A{x}") for x in range(nm)]
        self._U = U = [m.NewIntVar(0, horizon, f"U{x}") for x in range(nm)]
        self._R = R = [m.NewIntVar(0, horizon, f"R{x}") for x in range(nm)]
        self._emp = emp = [m.NewIntVar(0, tmax, f"emp{x}") for x in range(nm)]
        self._ld = ld = [m.NewIntVar(0, tmax + hand, f"ld{x}") for x in range(nm)]
        for x in range(nm):
            m.Add(D[x] == self.d[x] + self._hT[x])
            m.Add(A[x] == D[x] + emp[x])
            m.Add(R[x] == U[x] + ld[x])
            for cp_, lp in self._picks(x):
                for cd, ldl in self._drops(x):
                    _enforce(m.Add(ld[x] == tr[lp][ldl] + hand), cp_, cd)

    def _add_op_times(self) -> None:
        """Per op: start ``S >= R`` (its drop), finish ``F = S + p``; the pickup ``U = max(A, F)`` (the AGV waits
        at the parking), decided only once the product is in the slot or the OB (``S <= D``) and after its drop;
        at the source ``U = A``.

        docs/spec.md section 1 ("Machines") and section 2 (valid actions of an empty AGV: ``Mk.OB`` needs a
        product in OB or the slot; the AGV waits at the parking until it reaches OB)."""
        m, horizon, no = self.model, self._horizon, len(self.ops)
        D, A, U, R = self._D, self._A, self._U, self._R
        self._S = S = [m.NewIntVar(0, horizon, f"S{o}") for o in range(no)]
        self._F = F = [m.NewIntVar(0, horizon, f"F{o}") for o in range(no)]
        for oi, o in enumerate(self.ops):
            xd, xp = o.drop_move, o.pick_move
            m.Add(S[oi] >= R[xd])
            m.Add(F[oi] == S[oi] + o.time)
            m.AddMaxEquality(U[xp], [A[xp], F[oi]])
            m.Add(S[oi] <= D[xp])  # the product is in the slot or the OB when the AGV decides to fetch it
            m.Add(D[xp] >= R[xd])  # a product is fetched after it was dropped
        for x in range(len(self.moves)):
            if self.moves[x].pick_op is None:
                m.Add(U[x] == A[x])

    def _add_routes(self) -> None:
        """The routes: a multi-vehicle circuit through a depot (node 0), at most ``n_agv`` routes (one route one
        AGV's period), at least one.

        docs/spec.md section 1 ("AGVs": ``n_agv`` of them, each carrying at most one product)."""
        m, nm = self.model, len(self.moves)
        arcs: list[tuple[int, int, Any]] = []
        self.arc: dict[tuple[int, int], Any] = {}
        for x in range(nm):
            for y in range(nm):
                if x != y:
                    self.arc[(y, x)] = m.NewBoolVar(f"arc{y}_{x}")
                    arcs.append((y + 1, x + 1, self.arc[(y, x)]))
            self.arc[(-1, x)] = m.NewBoolVar(f"out{x}")
            self.arc[(x, -1)] = m.NewBoolVar(f"in{x}")
            arcs.append((0, x + 1, self.arc[(-1, x)]))
            arcs.append((x + 1, 0, self.arc[(x, -1)]))
        m.AddMultipleCircuit(arcs)
        n_routes = sum(self.arc[(-1, x)] for x in range(nm))
        m.Add(n_routes <= self.sc.n_agv)
        m.Add(n_routes >= 1)

    def _add_route_times(self, t_ub: int) -> None:
        """Along a route the next decision follows the drop (idle time between) with the empty travel between
        them; a route's first move travels from the route's last drop, and the last drop is back at the first
        decision one period later.

        docs/spec.md section 2 ("When an AGV is asked": after a drop the empty AGV asks for its next action)."""
        m, T, nm, tmax, tr = self.model, self.T, len(self.moves), self._tmax, self.sc.travel
        nloc, d, emp = self.sc.n_locations, self.d, self._emp
        rf = [m.NewIntVar(0, self._horizon, f"rf{x}") for x in range(nm)]  # drop in the frame of the decision
        for x in range(nm):
            m.Add(rf[x] == self._R[x] - self._hT[x])
        first = [m.NewIntVar(0, t_ub - 1, f"first{x}") for x in range(nm)]  # the route's first decision
        last_drop = [m.NewIntVar(0, nloc - 1, f"ldl{x}") for x in range(nm)]  # the route's last drop location
        idle = [m.NewIntVar(0, t_ub, f"idle{x}") for x in range(nm)]
        for (y, x), lit in self.arc.items():
            if y >= 0 and x >= 0:
                m.Add(d[x] == rf[y] + idle[x]).OnlyEnforceIf(lit)
                m.Add(first[x] == first[y]).OnlyEnforceIf(lit)
                m.Add(last_drop[y] == last_drop[x]).OnlyEnforceIf(lit)
                for cd, ldl in self._drops(y):
                    for cp_, lp in self._picks(x):
                        _enforce(m.Add(emp[x] == tr[ldl][lp]), lit, cd, cp_)
            elif y < 0:  # depot -> x: x opens the route
                m.Add(first[x] == d[x]).OnlyEnforceIf(lit)
                for cp_, lp in self._picks(x):
                    col = [tr[i][lp] for i in range(nloc)]
                    v = m.NewIntVar(0, tmax, f"wrapemp{x}_{lp}")
                    m.AddElement(last_drop[x], col, v)
                    _enforce(m.Add(emp[x] == v), lit, cp_)
            else:  # y -> depot: y closes the route, the AGV is back at the route's first move one period later
                m.Add(rf[y] <= first[y] + T).OnlyEnforceIf(lit)
                for cd, ldl in self._drops(y):
                    _enforce(m.Add(last_drop[y] == ldl), lit, cd)

    def _add_occupancy(self, q: int, kind: str, start: Any, end: Any, present: Any, name: str, t_ub: int) -> None:
        """Occupancy ``[start, end)`` of machine ``q`` (absolute, at most one period long), read in the frame: a
        height g, frame start s' in [0, T), and (posted by :meth:`_add_machine_capacities`) the copy one period
        later."""
        m, T, H = self.model, self.T, self._H
        g = m.NewIntVar(0, H + 1, f"g{name}")
        gT = m.NewIntVar(0, (H + 1) * t_ub, f"gT{name}")
        m.AddMultiplicationEquality(gT, [g, T])
        sf = m.NewIntVar(0, t_ub - 1, f"sf{name}")
        m.Add(sf == start - gT)
        m.Add(sf <= T - 1)
        size = m.NewIntVar(0, t_ub, f"len{name}")
        m.Add(size == end - start)
        m.Add(size <= T)
        self._per_q.setdefault(q, {}).setdefault(kind, []).append((sf, size, present, name))

    def _add_occupancies(self, t_ub: int) -> None:
        """Per op and machine it may run on: the slot holds the product over ``[S, F)``, the IB over ``[D, S)``
        from the decision of the move that brings it, the OB over ``[F, U)``, the machine over ``[D, U)`` when
        ``n_dl`` caps (optional under the choice of the machine).

        docs/spec.md section 1 ("Machines": one slot, IB and OB of ``n_buf`` places, the cap ``n_dl``) and
        section 2 (``Mk.IB`` claims an IB place and a unit of ``n_dl`` until the drop)."""
        self._per_q: dict[int, dict[str, list[tuple[Any, Any, Any, Any]]]] = {}
        D, U, S, F = self._D, self._U, self._S, self._F
        for oi, o in enumerate(self.ops):
            xd, xp = o.drop_move, o.pick_move
            for q in o.alts:
                c = self.choice[oi][q]
                pres = True if c is True else c
                self._add_occupancy(q, "slot", S[oi], F[oi], pres, f"s{oi}_{q}", t_ub)
                self._add_occupancy(q, "ib", D[xd], S[oi], pres, f"i{oi}_{q}", t_ub)
                self._add_occupancy(q, "ob", F[oi], U[xp], pres, f"o{oi}_{q}", t_ub)
                mach = self.sc.machines[q]
                if mach.n_dl < 2 * mach.n_buf + 1:
                    self._add_occupancy(q, "dl", D[xd], U[xp], pres, f"n{oi}_{q}", t_ub)

    def _add_machine_capacities(self, t_ub: int) -> None:
        """Per machine, cyclic over the period (each interval and its copy one period later): the slot holds one
        product (``NoOverlap``), IB and OB ``n_buf`` (``Cumulative``), the machine ``n_dl``; its work fits in
        ``T``. docs/spec.md section 1 ("Machines")."""
        m, T = self.model, self.T
        for q, kinds in self._per_q.items():
            mach = self.sc.machines[q]
            caps = {"slot": 1, "ib": mach.n_buf, "ob": mach.n_buf, "dl": mach.n_dl}
            for kind, items in kinds.items():
                ivs = []
                for sf, size, pres, name in items:
                    for copy in (0, 1):
                        if copy:
                            st = m.NewIntVar(0, 2 * t_ub, f"st{name}")
                            m.Add(st == sf + T)
                        else:
                            st = sf
                        en = m.NewIntVar(0, 3 * t_ub, f"en{name}_{copy}")
                        if pres is True:
                            ivs.append(m.NewIntervalVar(st, size, en, f"iv{name}_{copy}"))
                        else:
                            ivs.append(m.NewOptionalIntervalVar(st, size, en, pres, f"iv{name}_{copy}"))
                if caps[kind] == 1:
                    m.AddNoOverlap(ivs)
                elif len(items) > caps[kind]:
                    m.AddCumulative(ivs, [1] * len(ivs), caps[kind])
            work = [
                o.time * (1 if self.choice[oi][q] is True else self.choice[oi][q])
                for oi, o in enumerate(self.ops)
                if q in o.alts
            ]
            m.Add(sum(work) <= T)

    def _add_wpcs_and_fleet_work(self) -> None:
        """The WPCs (Little's law: the products' total time in the cell is at most ``n_wpc T``), the fleet's
        travel fits in ``n_agv T``, and the slots are released in order.

        docs/spec.md section 1 ("Workpiece carriers": a product holds its WPC until the sink; "AGVs") and
        section 1 ("Products": the release sequence)."""
        m, T, sc, moves = self.model, self.T, self.sc, self.moves
        src = [x for x, mv in enumerate(moves) if mv.stage == 0]
        snk = [x for x, mv in enumerate(moves) if mv.drop_op is None]
        m.Add(sum(self._R[y] for y in snk) - sum(self._D[x] for x in src) <= sc.n_wpc * T)
        m.Add(sum(self._ld) + sum(self._emp) <= sc.n_agv * T)
        for i in range(len(src) - 1):
            m.Add(self.d[src[i + 1]] >= self.d[src[i]] + 1)  # slots released in order

    def add_serial_hint(self, period: int, deterministic_time: float = 10.0) -> bool:
        """Hint one route through all moves in product order (one product at a time, one AGV, the first
        machine of every op, all heights 0, decisions of the serial schedule), completed to a full solution
        by a short solve with those values fixed (a complete hint, at most ``deterministic_time`` of CP-SAT's
        deterministic time); False if that fails."""
        from .model import serial_schedule

        m = self.model
        nm = len(self.moves)
        ser = serial_schedule(dataclasses.replace(self.sc, n_agv=1), self.k)  # one AGV, one product at a time
        if ser is None:
            return False
        period = max(period, ser.period)
        hints: list[tuple[Any, int]] = [(self.T, ser.period)]
        for (y, x), lit in self.arc.items():
            if y >= 0 and x >= 0:
                hints.append((lit, int(x == y + 1)))
            elif y < 0:
                hints.append((lit, int(x == 0)))
            else:
                hints.append((lit, int(y == nm - 1)))
        for x in range(nm):
            hints.append((self.h[x], 0))
            hints.append((self.d[x], ser.decisions[x]))
        for oi, ch in enumerate(self.choice):
            for q, c in ch.items():
                if c is not True:
                    hints.append((c, int(q == self.ops[oi].alts[0])))
        for v, val in hints:
            m.AddHint(v, val)
        probe = cp_model.CpSolver()
        probe.parameters.max_deterministic_time = deterministic_time
        probe.parameters.num_workers = 1
        probe.parameters.fix_variables_to_their_hinted_value = True
        probe.parameters.stop_after_first_solution = True
        code = probe.Solve(m)
        if code not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
            return False
        m.ClearHints()
        proto = m.Proto()
        for i in range(len(proto.variables)):
            m.AddHint(m.GetIntVarFromProtoIndex(i), probe.Value(m.GetIntVarFromProtoIndex(i)))
        return True

    def extract(self, solver: cp_model.CpSolver) -> FleetSchedule:
        nm = len(self.moves)
        chosen = [next(q for q, c in ch.items() if c is True or solver.BooleanValue(c)) for ch in self.choice]
        mvs = concrete_moves(self.sc, self.moves, chosen)
        succ = {y: x for (y, x), lit in self.arc.items() if y >= 0 and solver.BooleanValue(lit)}
        routes = []
        for x in range(nm):
            if solver.BooleanValue(self.arc[(-1, x)]):
                r = []
                cur = x
                while cur != -1:
                    r.append((mvs[cur].pick, mvs[cur].drop))
                    cur = succ[cur]
                routes.append(tuple(r))
        return FleetSchedule(self.k, solver.Value(self.T), tuple(routes), tuple(mvs))


# ---------------------------------------------------------------------------------------------------
class RouteController:
    """Route following (docs/spec.md section 7 protocol): at each request, the requesting AGV takes the next action of
    its own route.

    An empty AGV looks at its route from its position on (one lap): ``mode="ready"`` takes the first pickup
    whose product is waiting (in an OB, or a WPC at the source), else the first valid one (it then parks
    at the OB for a product in the slot); ``mode="order"`` takes the first valid one. Skipped items are
    passed over (the simulator has no idle action). It then drops where the route pairs the pickup with
    if valid, else at the product's first valid drop. An AGV with nothing valid on its route falls back to
    the ``fifo`` rule (:mod:`mpcbench.baselines.rules`); with ``mode`` ``"ready/first"`` or ``"order/first"`` (the
    heuristic routes) on the first valid action instead, a choice that depends on the cell's
    :meth:`~mpcbench.sim.Cell.state_key` only, so fewer states are told apart and long plays repeat sooner.
    Deterministic; its state is every AGV's position in its route and the drop it plans.
    """

    def __init__(
        self,
        routes: Sequence[Sequence[tuple[int, int]]],
        n_agv: int,
        mode: str = "ready",
        name: str = "route-optimum",
    ) -> None:
        base, _, fallback = mode.partition("/")
        if base not in ("ready", "order") or fallback not in ("", "first"):
            raise ValueError(f"mode must be 'ready' or 'order', optionally with '/first', got {mode!r}")
        self.routes = [list(r) for r in routes] + [[] for _ in range(max(0, n_agv - len(routes)))]
        self.mode, self.name = base, name
        self.fallback = fallback or "fifo"
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.pos = [0] * len(self.routes)
        self.plan: list[int | None] = [None] * len(self.routes)

    def state(self, cell: Cell | None = None) -> tuple:
        """The controller's state; with ``cell``, also what the ``fifo`` fallback reads that the cell's
        :meth:`~mpcbench.sim.Cell.state_key` omits: the order of the ready times of the OB products and the
        WPCs at the source (dense ranks), so that equal keys mean equal futures."""
        own = (tuple(self.pos), tuple(self.plan))
        if cell is None or self.fallback == "first":
            return own
        times = [p.ready for m in cell.machines for p in m.ob] + list(cell.source_times)
        rank = {t: i for i, t in enumerate(sorted(set(times)))}
        return (*own, tuple(rank[t] for t in times))

    def choose(self, g: int, mask: Sequence[int], view: Any) -> int:
        from mpcbench.baselines.rules import choose_fifo

        if view.agvs[g].load is not None:
            p = self.plan[g]
            self.plan[g] = None
            if p is not None and mask[p]:
                return p
            return choose_fifo(view, mask)
        route = self.routes[g]
        n = len(route)
        sc = view.scenario
        ready_only = self.mode == "ready"
        first_valid = None
        for j in range(n):
            i = (self.pos[g] + j) % n
            pick = route[i][0]
            if not mask[pick]:
                continue
            if not ready_only or pick == sc.source or view.ready(sc.machine_of(pick)):
                first_valid = i
                break
            if first_valid is None:
                first_valid = i
        if first_valid is not None:
            self.pos[g] = (first_valid + 1) % n
            self.plan[g] = route[first_valid][1]
            return route[first_valid][0]
        self.plan[g] = None
        if self.fallback == "first":
            return mask.index(1)
        return choose_fifo(view, mask)

    def act(self, observation: Any, info: dict[str, Any]) -> int:
        return self.choose(int(info["requesting_agv"]), info["action_mask"], info["view"])


@dataclass(frozen=True)
class RouteRate:
    """The exact steady rate of route following (state repetition), or the reason it was not found."""

    pph: float
    rate: Fraction | None
    period_s: int | None
    products: int | None
    ramp_up_end_s: int | None
    deadlock: bool = False
    steps: int = 0


def route_rate(sc: Scenario, controller: RouteController, max_steps: int = 200_000) -> RouteRate:
    """Run ``controller`` on the cell from empty until the joint state (cell, controller) repeats.

    The rate is exact (products per period between two equal states); ``rate`` is None when no state
    repeats within ``max_steps`` requests (a count, never wall time; ``steps``: the requests simulated)."""
    cell = Cell(sc)
    controller.reset()
    seen: dict[Any, tuple[int, int]] = {}
    for step in range(max_steps):
        if cell.deadlock:
            return RouteRate(0.0, Fraction(0), None, None, cell.time, True, step)
        g = cell.requesting
        key = (cell.state_key(), controller.state(cell))
        if key in seen:
            t0, f0 = seen[key]
            period, prods = cell.time - t0, cell.finished - f0
            rate = Fraction(prods, period) if period else Fraction(0)
            return RouteRate(float(3600 * rate), rate, period, prods, t0, False, step)
        seen[key] = (cell.time, cell.finished)
        a = controller.choose(g, cell.mask, cell.view)
        cell.step(a)
    return RouteRate(0.0, None, None, None, None, False, max_steps)
