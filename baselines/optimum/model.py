"""The CP-SAT model of a K-cyclic one-AGV schedule(written out in ``docs/optimum.md``).

A *K-cyclic schedule* repeats every ``T`` seconds and finishes ``K`` products per
period. Products are numbered in release order; product ``c*K + i`` is the copy of
*slot* ``i`` released in period ``c``. Every slot has one loaded *move* per stage
(``source -> IB``, ``OB -> IB``, ..., ``OB -> sink``) and one *operation* per op.

Time is read in the *frame* of the period: the AGV makes every move exactly once
per frame, so every move has one decision time ``d`` in ``[0, T)``, and the
frame begins with the decision of slot 0's source pickup (``d = 0``). A product
stays at a machine from its drop (in some frame) to its pickup ``delta`` frames
later; ``delta`` is a variable, and its product with ``T`` is linearised by a
one-hot encoding. Everything the simulator does between two decisions is a
function of the AGV's order, which is an ``AddCircuit`` over the moves plus a
depot (the frame boundary):

* along the circuit the model carries the *state* the AGV sees when it decides:
  products in the system (WPCs), products at each machine (``n_dl``), and per
  machine the start, slot-leave and pickup times of the last ``n_buf`` drops
  there (IB room, slot free, OB room and FIFO order), all in the frame's time;
  the wrap arc subtracts ``T``;
* backwards along the circuit it carries, per machine, where the product that
  the next pickup there takes is going (so the head of each OB is known) and the
  first machine of the next release (for the no-idle rule).

The machine dynamics are equalities (``start = max(drop, previous slot-leave)``,
``slot-leave = max(finish, pickup n_buf places earlier)``, ``pickup = max(arrival,
slot-leave)``), so the model has no freedom the simulator does not have. The AGV
decides the moment it is free unless nothing is valid; a decision later than that
is allowed only when every action is invalid one second before it.

Scope: one AGV, alternative machines (a choice literal per operation and machine), any
number of product types in a release sequence (``K`` a multiple of its length).
Several AGVs: :mod:`mpcbench.baselines.optimum.fleet`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from ortools.sat.python import cp_model

from mpcbench.scenario import Scenario

__all__ = ["CyclicModel", "Move", "Op", "Schedule", "model_scope", "serial_period"]


@dataclass(frozen=True)
class Op:
    """An operation of a product slot: on ``machine`` for ``time`` seconds, fed by move ``drop_move``."""

    slot: int
    stage: int
    machine: int
    time: int
    drop_move: int
    pick_move: int
    alts: tuple[int, ...] = ()  # the machines that can run it (``machine`` is the first, or the chosen one)


@dataclass(frozen=True)
class Move:
    """A loaded move: pickup at ``pick`` (source or an OB), drop at ``drop`` (an IB or the sink)."""

    slot: int
    stage: int
    pick: int
    drop: int
    pick_op: int | None  # the op whose product is picked (None at the source)
    drop_op: int | None  # the op the drop feeds (None at the sink)
    pick_machine: int | None
    drop_machine: int | None


@dataclass(frozen=True)
class Schedule:
    """A solution: the AGV's order of moves in one frame, the heights and the period."""

    k: int
    period: int
    order: tuple[int, ...]  # move indices in the AGV's order, starting with slot 0's source pickup
    heights: tuple[int, ...]  # per move: frames after its product's release frame
    moves: tuple[Move, ...]
    decisions: tuple[int, ...]  # per move: decision time in the frame

    def actions(self) -> list[int]:
        """The cycle as actions: pickup location, drop location, per move in order."""
        out: list[int] = []
        for x in self.order:
            out += [self.moves[x].pick, self.moves[x].drop]
        return out

    def ramp_up(self) -> list[int]:
        """Actions from the empty cell: frame ``f`` plays the moves of height ``<= f``, until all are played."""
        out: list[int] = []
        for f in range(max(self.heights)):
            for x in self.order:
                if self.heights[x] <= f:
                    out += [self.moves[x].pick, self.moves[x].drop]
        return out


def enforcement(*conds: object) -> list | None:
    """Enforcement literals of a conjunction of True / False / literals: None when it is false, [] when true."""
    out = []
    for c in conds:
        if c is False:
            return None
        if c is not True:
            out.append(c)
    return out


def model_scope(sc: Scenario) -> str | None:
    """Why the model does not apply to ``sc`` (``None`` when it does)."""
    if sc.n_agv != 1:
        return "several AGVs (the model has one AGV)"
    if not sc.deterministic:
        return "stochastic dynamics"
    return None


def serial_period(sc: Scenario) -> int:
    """Seconds of a release cycle done one product at a time with worst-case travel: an upper bound on T."""
    tmax = max(max(r) for r in sc.travel)
    hand = sc.load_time + sc.unload_time
    total = 0
    for p in sc.release_sequence:
        ops = sc.products[p].ops
        total += sum(op.time for op in ops) + (len(ops) + 1) * (2 * tmax + hand)
    return total


def serial_schedule(sc: Scenario, k: int) -> Schedule | None:
    """The schedule that moves one product at a time through the cell (``k`` slots), timed by the simulator.

    Always valid unless the cell deadlocks by itself (e.g. ``n_dl = 1`` with two operations in a row on one
    machine); a feasible first hint, and with its period a tight first upper bound on ``T``.
    """
    from mpcbench.sim import Cell

    moves, _ = build_moves(sc, k)
    cell = Cell(sc)
    starts: list[list[int]] = []
    for _lap in range(2):  # lap 1 starts at agv_start; from lap 2 on every lap starts in the same state
        t0 = cell.time
        lap: list[int] = []
        for mv in moves:
            if cell.deadlock or not cell.mask[mv.pick]:
                return None
            lap.append(cell.time - t0)
            cell.step(mv.pick)
            if cell.deadlock or not cell.mask[mv.drop]:
                return None
            cell.step(mv.drop)
        starts.append(lap)
        period = cell.time - t0
    return Schedule(k, period, tuple(range(len(moves))), (0,) * len(moves), tuple(moves), tuple(starts[1]))


def build_moves(sc: Scenario, k: int) -> tuple[list[Move], list[Op]]:
    """Moves and ops of ``k`` product slots (slot ``i`` has type ``release_sequence[i mod len]``)."""
    moves: list[Move] = []
    ops: list[Op] = []
    seq = sc.release_sequence
    for i in range(k):
        prod = sc.products[seq[i % len(seq)]]
        n = len(prod.ops)
        first_move = len(moves)
        first_op = len(ops)
        for j, op in enumerate(prod.ops):
            ops.append(Op(i, j, op.machines[0], op.time, first_move + j, first_move + j + 1, tuple(op.machines)))
        for j in range(n + 1):
            pick_m = ops[first_op + j - 1].machine if j > 0 else None
            drop_m = ops[first_op + j].machine if j < n else None
            moves.append(
                Move(
                    slot=i,
                    stage=j,
                    pick=sc.source if pick_m is None else sc.ob(pick_m),
                    drop=sc.sink if drop_m is None else sc.ib(drop_m),
                    pick_op=first_op + j - 1 if j > 0 else None,
                    drop_op=first_op + j if j < n else None,
                    pick_machine=pick_m,
                    drop_machine=drop_m,
                )
            )
    return moves, ops


def machine_choice(m: cp_model.CpModel, ops: list[Op]) -> list[dict[int, cp_model.IntVar | bool]]:
    """Per operation, machine -> "runs there": ``True`` when it has one machine, else exactly one of its literals."""
    choice: list[dict[int, cp_model.IntVar | bool]] = []
    for oi, o in enumerate(ops):
        if len(o.alts) == 1:
            choice.append({o.alts[0]: True})
        else:
            lits = {q: m.NewBoolVar(f"c{oi}_{q}") for q in o.alts}
            m.AddExactlyOne(lits.values())
            choice.append(lits)
    return choice


def concrete_moves(sc: Scenario, moves: list[Move], machine_of_op: list[int]) -> list[Move]:
    """The moves with each op on its chosen machine (``machine_of_op[op index]``)."""
    out = []
    for mv in moves:
        pm = machine_of_op[mv.pick_op] if mv.pick_op is not None else None
        dm = machine_of_op[mv.drop_op] if mv.drop_op is not None else None
        out.append(
            Move(
                mv.slot,
                mv.stage,
                sc.source if pm is None else sc.ob(pm),
                sc.sink if dm is None else sc.ib(dm),
                mv.pick_op,
                mv.drop_op,
                pm,
                dm,
            )
        )
    return out


def _as_int(c: cp_model.IntVar | bool) -> cp_model.IntVar | int:
    """A condition (True / False / a literal) as a 0/1 term of a linear expression."""
    return int(c) if isinstance(c, bool) else c


def _negation(c: cp_model.IntVar | bool) -> cp_model.IntVar | bool:
    """The negation of a condition (True / False / a literal)."""
    return (not c) if isinstance(c, bool) else c.Not()


def _add_if(post: Callable[[], cp_model.Constraint], *conds: object) -> None:
    """Post ``post()`` enforced by the conjunction ``conds`` (True / False / literals); nothing when it is false."""
    e = enforcement(*conds)
    if e is None:
        return
    ct = post()
    if e:
        ct.OnlyEnforceIf(e)


class CyclicModel:
    """The CP-SAT model for ``k`` products per period, ``t_lb <= T <= t_ub``; ``solve`` lives in ``solve.py``.

    Alternative machines: a choice literal per operation and machine (``self.choice``); every
    per-machine update along the circuit (counts, shift registers, heads) is enforced under the
    choice, the travel into and along a move under the choices of its pickup and drop.

    ``__init__`` builds the model one family at a time (each ``_new_*`` method declares variables, each
    ``_add_*`` method posts one family of constraints, with the rule of docs/spec.md it encodes). The order of
    the calls is the order of the variables and constraints in the model, which CP-SAT's deterministic search
    depends on: reordering them changes the schedules found.
    """

    def __init__(self, sc: Scenario, k: int, t_lb: int, t_ub: int) -> None:
        if model_scope(sc) is not None:
            raise ValueError(f"the cyclic model does not cover this scenario: {model_scope(sc)}")
        self.sc, self.k = sc, k
        self.moves, self.ops = build_moves(sc, k)
        self.model = cp_model.CpModel()
        self._set_sizes(t_ub)
        self.choice = machine_choice(self.model, self.ops)
        self.T = self.model.NewIntVar(t_lb, t_ub, "T")
        self._add_stays(t_ub)
        self._new_agv_times(t_ub)
        self._new_machine_times()
        self._new_state()
        self._add_heads()
        self._add_unused_machines()
        self._add_circuit()
        self._add_frame_start()
        self._add_travel()
        self._add_transitions()
        self._add_frame_domains()
        self._add_moves()
        self._add_no_idle()
        self._add_no_overtaking()
        self._add_redundant()
        self.model.Minimize(self.T)

    # -- sizes and shared helpers ---------------------------------------------------------------------
    def _set_sizes(self, t_ub: int) -> None:
        """The machines the ops may use, their buffers and caps, and the bounds of the time domains."""
        sc = self.sc
        self.used = used = sorted({q for o in self.ops for q in o.alts})
        self._buf = {q: sc.machines[q].n_buf for q in used}
        self._ndl = {q: sc.machines[q].n_dl for q in used}
        self._cap = {q: min(self._ndl[q], 2 * self._buf[q] + 1) for q in used}  # products a machine can hold
        # sum of all stays across frame boundaries <= products in the cell at d = 0 <= W - 1
        self._dmax = max(0, sc.n_wpc - 1)
        self._big = (self._dmax + 4) * t_ub
        self._lo = -(max(self._buf.values()) + 3) * t_ub

    def _on(self, oi: int | None, q: int) -> cp_model.IntVar | bool:
        """Op ``oi`` runs on ``q``: True, False or a literal."""
        if oi is None:
            return False
        return self.choice[oi].get(q, False)

    def _picks(self, x: int) -> list[tuple[int | None, object, int]]:
        """The pickup alternatives of move ``x``: (machine or None, condition, location)."""
        mv = self.moves[x]
        if mv.pick_op is None:
            return [(None, True, self.sc.source)]
        return [(q, self._on(mv.pick_op, q), self.sc.ob(q)) for q in self.ops[mv.pick_op].alts]

    def _drops(self, x: int) -> list[tuple[int | None, object, int]]:
        """The drop alternatives of move ``x``: (machine or None, condition, location)."""
        mv = self.moves[x]
        if mv.drop_op is None:
            return [(None, True, self.sc.sink)]
        return [(q, self._on(mv.drop_op, q), self.sc.ib(q)) for q in self.ops[mv.drop_op].alts]

    def _group(self, oi: int | None) -> tuple[int, ...]:
        """Where a product goes next: its next op's alternatives, () for the sink."""
        return () if oi is None else self.ops[oi].alts

    # -- variables ------------------------------------------------------------------------------------
    def _add_stays(self, t_ub: int) -> None:
        """Per op: the frames ``delta`` its product stays at the machine (one-hot) and ``delta * T``.

        docs/spec.md section 1 (a product leaves a machine only on an AGV): the stay from drop to pickup may
        cross frame boundaries; at most ``min(cap, n_wpc - 1)`` of them."""
        m, T = self.model, self.T
        self.delta_z: list[list[cp_model.IntVar]] = []
        self.dT: list[cp_model.IntVar] = []
        for oi, o in enumerate(self.ops):
            hi = min(self._dmax, max(self._cap[q] for q in o.alts))
            zs = [m.NewBoolVar(f"z{oi}_{h}") for h in range(hi + 1)]
            m.AddExactlyOne(zs)
            dt = m.NewIntVar(0, hi * t_ub, f"dT{oi}")
            for h, z in enumerate(zs):
                m.Add(dt == h * T).OnlyEnforceIf(z)
            self.delta_z.append(zs)
            self.dT.append(dt)
        self._delta = [sum(h * z for h, z in enumerate(zs)) for zs in self.delta_z]

    def _new_agv_times(self, t_ub: int) -> None:
        """Per move, the AGV's times in the frame: decision ``d``, arrival ``a``, pickup ``u``, drop ``r``, the
        idle time before the decision, the empty travel into the move and its loaded travel (docs/spec.md
        section 2, "Time")."""
        m, nm = self.model, len(self.moves)
        self.d = [m.NewIntVar(0, t_ub, f"d{x}") for x in range(nm)]
        self._a = [m.NewIntVar(0, 2 * t_ub, f"a{x}") for x in range(nm)]
        self.u = [m.NewIntVar(0, 2 * t_ub, f"u{x}") for x in range(nm)]
        self._r = [m.NewIntVar(0, 2 * t_ub, f"r{x}") for x in range(nm)]
        self._idle = [m.NewIntVar(0, t_ub, f"idle{x}") for x in range(nm)]
        tmax = max(max(row) for row in self.sc.travel)
        self._emp = [m.NewIntVar(0, tmax, f"emp{x}") for x in range(nm)]  # empty travel into the move
        hand = self.sc.load_time + self.sc.unload_time
        self._ld = [m.NewIntVar(0, tmax + hand, f"ld{x}") for x in range(nm)]

    def _new_machine_times(self) -> None:
        """Per op, the machine's times in the frame of the drop: start ``s``, slot-leave ``e``, pickup ``pu``."""
        m, big, no = self.model, self._big, len(self.ops)
        self.s = [m.NewIntVar(0, big, f"s{o}") for o in range(no)]
        self._e = [m.NewIntVar(0, big, f"e{o}") for o in range(no)]
        self._pu = [m.NewIntVar(0, big, f"pu{o}") for o in range(no)]

    def _new_state(self) -> None:
        """The state the AGV sees at each decision (before the move): products in the cell (``ins``, the WPCs
        out), products at each machine (``cnt``, the ``n_dl`` count) and per machine the start, pickup and
        slot-leave times of its last ``n_buf`` drops (``ws``, ``wpu``, ``we``: IB room, OB room, FIFO order)."""
        m, nm, W, lo, big = self.model, len(self.moves), self.sc.n_wpc, self._lo, self._big
        used, buf, cap = self.used, self._buf, self._cap
        self._ins = [m.NewIntVar(0, W - 1 if mv.pick_op is None else W, f"ins{x}") for x, mv in enumerate(self.moves)]
        self._cnt = {q: [m.NewIntVar(0, cap[q], f"cnt{q}_{x}") for x in range(nm)] for q in used}
        self._ws = {
            q: [[m.NewIntVar(lo, big, f"ws{q}_{x}_{j}") for j in range(buf[q])] for x in range(nm)] for q in used
        }
        self._wpu = {
            q: [[m.NewIntVar(lo, big, f"wpu{q}_{x}_{j}") for j in range(buf[q])] for x in range(nm)] for q in used
        }
        self._we = {q: [m.NewIntVar(lo, big, f"we{q}_{x}") for x in range(nm)] for q in used}

    # -- constraints ----------------------------------------------------------------------------------
    def _add_heads(self) -> None:
        """Where the next pickup at each machine goes (``npt``: the head's next machines) and the first machines
        of the next release (``nsm``), per decision; set here at the moves that fix them, carried backwards
        along the circuit by :meth:`_add_transitions`.

        docs/spec.md section 2: ``Mk.OB`` and ``source`` are valid only if the drop their product needs next
        would be valid now, so the no-idle rule must know where the head of each OB and the next release go."""
        m, moves, used = self.model, self.moves, self.used
        nm = len(moves)
        self._targets = targets = {
            q: sorted(
                {self._group(mv.drop_op) for mv in moves if mv.pick_op is not None and q in self.ops[mv.pick_op].alts}
            )
            for q in used
        }
        self._npt = npt = {
            q: [{t: m.NewBoolVar(f"npt{q}_{x}_{t}") for t in targets[q]} for x in range(nm)] for q in used
        }
        self._first_ms = first_ms = sorted({self._group(moves[x].drop_op) for x in range(nm) if moves[x].stage == 0})
        self._nsm = nsm = [{g: m.NewBoolVar(f"nsm{x}_{g}") for g in first_ms} for x in range(nm)]
        for x, mv in enumerate(moves):
            for q in used:
                if targets[q]:
                    m.AddExactlyOne(npt[q][x].values())
                else:
                    for v in npt[q][x].values():
                        m.Add(v == 0)
                pq = self._on(mv.pick_op, q)
                if pq is not False:
                    _add_if(lambda q=q, x=x, mv=mv: m.Add(npt[q][x][self._group(mv.drop_op)] == 1), pq)
            m.AddExactlyOne(nsm[x].values())
            if mv.stage == 0:
                m.Add(nsm[x][self._group(mv.drop_op)] == 1)

    def _add_unused_machines(self) -> None:
        """A machine that only optional ops may use: when none chooses it, its registers are "long ago" (lo).

        docs/spec.md section 1 (alternative machines): a machine no product visits holds nothing."""
        m, nm, ops, lo = self.model, len(self.moves), self.ops, self._lo
        self._used_q: dict[int, object] = {}
        for q in self.used:
            cs = [self.choice[oi][q] for oi, o in enumerate(ops) if q in o.alts]
            if any(c is True for c in cs):
                self._used_q[q] = True
                continue
            uq = m.NewBoolVar(f"used{q}")
            m.AddBoolOr(cs).OnlyEnforceIf(uq)
            for c in cs:
                m.AddImplication(c, uq)
            self._used_q[q] = uq
            for x in range(nm):
                for v in [*self._ws[q][x], *self._wpu[q][x], self._we[q][x]]:
                    m.Add(v == lo).OnlyEnforceIf(uq.Not())

    def _add_circuit(self) -> None:
        """The AGV's order of the moves: an ``AddCircuit`` over the moves plus a depot (the frame boundary), the
        frame starting with slot 0's source decision (``d = 0``) and the releases in slot order.

        docs/spec.md section 1 (one AGV carries one product at a time) and section 5 (a cyclic schedule)."""
        m, nm, d = self.model, len(self.moves), self.d
        src_moves = [x for x, mv in enumerate(self.moves) if mv.stage == 0]  # in slot order
        self._s0 = s0 = src_moves[0]
        arcs: list[tuple[int, int, cp_model.IntVar]] = []
        self.lit: dict[tuple[int, int], cp_model.IntVar] = {}  # (y, x): x is y's successor in the cyclic order
        one = m.NewConstant(1)
        arcs.append((0, s0 + 1, one))
        for y in range(nm):
            for x in range(nm):
                if x == y:
                    continue
                lit = m.NewBoolVar(f"arc{y}_{x}")
                self.lit[(y, x)] = lit
                arcs.append((y + 1, 0 if x == s0 else x + 1, lit))
        m.AddCircuit(arcs)
        m.Add(d[s0] == 0)
        for i in range(len(src_moves) - 1):
            m.Add(d[src_moves[i + 1]] >= d[src_moves[i]] + 1)

    def _add_frame_start(self) -> None:
        """The state at the frame start: products in the cell = the sum of all stays, products at a machine =
        the stays of the ops that run there.

        docs/spec.md section 1 (a product stays on its WPC until the sink; ``n_dl`` counts IB, slot and OB)."""
        m, ops = self.model, self.ops
        m.Add(self._ins[self._s0] == sum(self._delta))
        dq: dict[tuple[int, int], object] = {}  # delta of op oi if it runs on q, else 0
        for oi, o in enumerate(ops):
            for q in o.alts:
                c = self.choice[oi][q]
                if c is True:
                    dq[(oi, q)] = self._delta[oi]
                else:
                    v = m.NewIntVar(0, len(self.delta_z[oi]) - 1, f"dq{oi}_{q}")
                    m.Add(v == self._delta[oi]).OnlyEnforceIf(c)
                    m.Add(v == 0).OnlyEnforceIf(c.Not())
                    dq[(oi, q)] = v
        for q in self.used:
            m.Add(self._cnt[q][self._s0] == sum(dq[(oi, q)] for oi, o in enumerate(ops) if q in o.alts))

    def _add_travel(self) -> None:
        """The move's own travel: arrival = decision + empty travel into it; loaded travel = load + travel +
        unload (under the choices of its pickup and drop).

        docs/spec.md section 1 ("AGVs": travel times and handling durations)."""
        m, sc, tr = self.model, self.sc, self.sc.travel
        ld = self._ld
        for x in range(len(self.moves)):
            m.Add(self._a[x] == self.d[x] + self._emp[x])
            for _qp, cp_, lp in self._picks(x):
                for _qd, cd, ldl in self._drops(x):
                    _add_if(
                        lambda x=x, lp=lp, ldl=ldl: m.Add(ld[x] == sc.load_time + tr[lp][ldl] + sc.unload_time), cp_, cd
                    )

    def _add_transitions(self) -> None:
        """Along each arc ``y -> x`` of the circuit: the next decision after the drop (idle time between), the
        empty travel between them, the WPC count, every machine's count, shift registers and head, the next
        release's first machines (the wrap arc into the frame start subtracts ``T``).

        docs/spec.md section 2 ("When an AGV is asked": after a drop the empty AGV asks for its next action) and
        section 1 (the machines' FIFO buffers, the WPCs)."""
        m, T, moves, tr = self.model, self.T, self.moves, self.sc.travel
        d, r, idle, emp, ins = self.d, self._r, self._idle, self._emp, self._ins
        for (y, x), lit in self.lit.items():
            my = moves[y]
            wrap = x == self._s0
            sh = T if wrap else 0
            m.Add(d[x] + sh == r[y] + idle[x]).OnlyEnforceIf(lit)
            for _qd, cd, ldl in self._drops(y):
                for _qp, cp_, lp in self._picks(x):
                    _add_if(lambda x=x, ldl=ldl, lp=lp: m.Add(emp[x] == tr[ldl][lp]), lit, cd, cp_)
            m.Add(ins[x] == ins[y] + (my.stage == 0) - (my.drop_op is None)).OnlyEnforceIf(lit)
            for q in self.used:
                self._add_machine_transition(y, x, lit, q, sh)
            if my.stage != 0:
                for g in self._first_ms:
                    m.Add(self._nsm[y][g] == self._nsm[x][g]).OnlyEnforceIf(lit)

    def _add_machine_transition(self, y: int, x: int, lit: cp_model.IntVar, q: int, sh: object) -> None:
        """Machine ``q`` along arc ``y -> x``: its count, its shift registers (a drop there shifts the new
        product in, else they hold) and its head (a pickup elsewhere keeps it)."""
        m, my = self.model, self.moves[y]
        cnt, ws, wpu, we = self._cnt, self._ws, self._wpu, self._we
        dr, pk = self._on(my.drop_op, q), self._on(my.pick_op, q)
        m.Add(cnt[q][x] == cnt[q][y] + _as_int(dr) - _as_int(pk)).OnlyEnforceIf(lit)
        nb = self._buf[q]
        if dr is not False:
            o = my.drop_op
            shift_in = (
                [
                    m.Add(ws[q][x][0] == self.s[o] - sh),
                    m.Add(wpu[q][x][0] == self._pu[o] - sh),
                    m.Add(we[q][x] == self._e[o] - sh),
                ]
                + [m.Add(ws[q][x][j] == ws[q][y][j - 1] - sh) for j in range(1, nb)]
                + [m.Add(wpu[q][x][j] == wpu[q][y][j - 1] - sh) for j in range(1, nb)]
            )
            for ct in shift_in:
                ct.OnlyEnforceIf(enforcement(lit, dr))
        if dr is not True:
            hold = (
                [m.Add(ws[q][x][j] == ws[q][y][j] - sh) for j in range(nb)]
                + [m.Add(wpu[q][x][j] == wpu[q][y][j] - sh) for j in range(nb)]
                + [m.Add(we[q][x] == we[q][y] - sh)]
            )
            for ct in hold:
                ct.OnlyEnforceIf(enforcement(lit, _negation(dr), self._used_q[q]))
        if pk is not True:
            npt = self._npt
            for t in self._targets[q]:
                _add_if(lambda t=t: m.Add(npt[q][y][t] == npt[q][x][t]), lit, _negation(pk))

    def _add_frame_domains(self) -> None:
        """Decisions in ``[0, T)``, every drop by the end of the frame, an op's times by the end of its pickup's
        frame (tight domains keep propagation around cycles short). docs/spec.md section 5 (one period)."""
        m, T = self.model, self.T
        for x in range(len(self.moves)):
            m.Add(self.d[x] <= T - 1)
            m.Add(self._r[x] <= T)
        for o in range(len(self.ops)):
            m.Add(self._pu[o] <= self.dT[o] + T)
            m.Add(self._e[o] <= self._pu[o])

    def _add_moves(self) -> None:
        """Each move: drop = pickup + loaded travel, its pickup (:meth:`_add_pickup`), its drop's validity
        (:meth:`_drop_validity`) and the machine it feeds (:meth:`_add_machine`)."""
        for x, mv in enumerate(self.moves):
            self.model.Add(self._r[x] == self.u[x] + self._ld[x])
            self._add_pickup(x, mv)
            o = mv.drop_op
            if o is None:
                continue
            self._add_machine(x, o, *self._drop_validity(x, mv))

    def _add_pickup(self, x: int, mv: Move) -> None:
        """The pickup: at once at the source; at an OB when the AGV has arrived and the product has left the slot
        (the AGV waits at the parking), which must be there (in the slot or the OB) when the AGV decides.

        docs/spec.md section 2 (valid actions of an empty AGV: ``Mk.OB`` needs a product in OB or the slot)."""
        m, u, a, d = self.model, self.u, self._a, self.d
        if mv.pick_op is None:
            m.Add(u[x] == a[x])
            return
        o = mv.pick_op
        ready = m.NewIntVar(-self._big, self._big, f"ready{x}")
        m.Add(ready == self._e[o] - self.dT[o])
        m.AddMaxEquality(u[x], [a[x], ready])
        m.Add(self._pu[o] == u[x] + self.dT[o])
        m.Add(self.s[o] <= d[x] + self.dT[o])  # the product is in the slot or the OB when the AGV decides

    def _drop_validity(self, x: int, mv: Move) -> tuple[object, object, object]:
        """The drop's machine has an IB place and is below its cap ``n_dl`` at the decision (with alternatives:
        some alternative at the decision, the chosen one when the loaded AGV asks); returns, of the chosen
        machine, the slot-leave time of its last drop and the pickup times of its last and ``n_buf``-th last.

        docs/spec.md section 2 (``source`` and ``Mk.OB`` are valid only if the next drop would be valid now;
        ``Mk.IB`` needs a free IB place and the machine below ``n_dl``)."""
        m, d, u = self.model, self.d, self.u
        cnt, ws, wpu, we, buf, ndl = self._cnt, self._ws, self._wpu, self._we, self._buf, self._ndl
        o = mv.drop_op
        alts = self.ops[o].alts
        if len(alts) == 1:
            q = alts[0]
            m.Add(ws[q][x][buf[q] - 1] <= d[x])  # an IB place is free at the decision
            m.Add(cnt[q][x] <= ndl[q] - 1)
            return we[q][x], wpu[q][x][buf[q] - 1], wpu[q][x][0]
        # the pickup is valid if some alternative takes the product at the decision; the AGV then
        # drops at the chosen one, which must be valid when the loaded AGV asks (u + load time)
        oks = []
        for q in alts:
            ok = m.NewBoolVar(f"ok{x}_{q}")
            m.Add(ws[q][x][buf[q] - 1] <= d[x]).OnlyEnforceIf(ok)
            m.Add(cnt[q][x] <= ndl[q] - 1).OnlyEnforceIf(ok)
            oks.append(ok)
            c = self.choice[o][q]
            m.Add(ws[q][x][buf[q] - 1] <= u[x] + self.sc.load_time).OnlyEnforceIf(c)
            m.Add(cnt[q][x] - _as_int(self._on(mv.pick_op, q)) <= ndl[q] - 1).OnlyEnforceIf(c)
        m.AddBoolOr(oks)
        lo, big = self._lo, self._big
        w_e = m.NewIntVar(lo, big, f"wes{x}")
        w_last = m.NewIntVar(lo, big, f"wls{x}")
        w_first = m.NewIntVar(lo, big, f"wfs{x}")
        for q in alts:
            c = self.choice[o][q]
            m.Add(w_e == we[q][x]).OnlyEnforceIf(c)
            m.Add(w_last == wpu[q][x][buf[q] - 1]).OnlyEnforceIf(c)
            m.Add(w_first == wpu[q][x][0]).OnlyEnforceIf(c)
        return w_e, w_last, w_first

    def _add_machine(self, x: int, o: int, w_e: object, w_last: object, w_first: object) -> None:
        """The machine dynamics of op ``o`` dropped by move ``x``: start = max(drop, previous slot-leave),
        slot-leave = max(finish, pickup ``n_buf`` places earlier), pickups in FIFO order.

        docs/spec.md section 1 ("Machines": the head of IB starts as soon as the slot is free; a finished product
        goes into OB if it has a place, else the machine is blocked; IB and OB are first in, first out)."""
        m, s, e = self.model, self.s, self._e
        m.AddMaxEquality(s[o], [self._r[x], w_e])
        f = m.NewIntVar(0, self._big, f"f{o}")
        m.Add(f == s[o] + self.ops[o].time)
        m.AddMaxEquality(e[o], [f, w_last])
        m.Add(self._pu[o] >= w_first + 1)  # FIFO: the product before it leaves the OB first

    def _add_no_idle(self) -> None:
        """No idling the simulator cannot do: the AGV decides later than the moment it is free only when every
        action is invalid one second before its decision (the source, and the head of every machine).

        docs/spec.md section 2 ("Waiting and deadlock": an AGV with no valid action waits and is asked as soon
        as one of its actions is valid)."""
        m = self.model
        for x in range(len(self.moves)):
            waits = m.NewBoolVar(f"waits{x}")
            m.Add(self._idle[x] == 0).OnlyEnforceIf(waits.Not())
            m.Add(self._idle[x] >= 1).OnlyEnforceIf(waits)
            blocked = self._blocked_drops(x)
            self._add_source_blocked(x, waits, blocked)
            self._add_heads_blocked(x, waits, blocked)

    def _blocked_drops(self, x: int) -> dict[int, cp_model.IntVar]:
        """Per machine ``q``: a literal that implies that a drop at ``q`` is invalid one second before ``d[x]``
        (IB full or the machine at ``n_dl``)."""
        m, cnt, ws = self.model, self._cnt, self._ws
        blocked: dict[int, cp_model.IntVar] = {}
        for q in self.used:
            b = m.NewBoolVar(f"blk{x}_{q}")
            full = m.NewBoolVar(f"full{x}_{q}")
            m.Add(ws[q][x][self._buf[q] - 1] >= self.d[x]).OnlyEnforceIf(full)
            capped = m.NewBoolVar(f"cap{x}_{q}")
            m.Add(cnt[q][x] >= self._ndl[q]).OnlyEnforceIf(capped)
            m.AddBoolOr([full, capped]).OnlyEnforceIf(b)
            blocked[q] = b
        return blocked

    def _add_source_blocked(self, x: int, waits: cp_model.IntVar, blocked: dict[int, cp_model.IntVar]) -> None:
        """A wait needs the source invalid: no WPC, or the next release's first drop is invalid (at every
        alternative)."""
        m = self.model
        no_wpc = m.NewBoolVar(f"nowpc{x}")
        m.Add(self._ins[x] >= self.sc.n_wpc).OnlyEnforceIf(no_wpc)
        src_opts = [no_wpc]
        for g in self._first_ms:
            c = m.NewBoolVar(f"srcblk{x}_{g}")
            m.AddImplication(c, self._nsm[x][g])
            for q in g:
                m.AddImplication(c, blocked[q])
            src_opts.append(c)
        m.AddBoolOr(src_opts).OnlyEnforceIf(waits)

    def _add_heads_blocked(self, x: int, waits: cp_model.IntVar, blocked: dict[int, cp_model.IntVar]) -> None:
        """A wait needs every machine empty or its head's next drop invalid (the sink is always valid)."""
        m = self.model
        for q in self.used:
            empty = m.NewBoolVar(f"empty{x}_{q}")
            m.Add(self._cnt[q][x] == 0).OnlyEnforceIf(empty)
            opts = [empty]
            for t in self._targets[q]:
                if not t:
                    continue
                c = m.NewBoolVar(f"hdblk{x}_{q}_{t}")
                m.AddImplication(c, self._npt[q][x][t])
                for qq in t:
                    m.AddImplication(c, blocked[qq])
                opts.append(c)
            m.AddBoolOr(opts).OnlyEnforceIf(waits)

    def _add_no_overtaking(self) -> None:
        """Redundant: products of one type never overtake each other while they follow the same machines (each
        FIFO, the AGV moves one product at a time): up to the first op with alternatives, at every stage the
        absolute decision times of a type's products increase in release order, and the K products of a period
        span less than one period.

        docs/spec.md section 1 (FIFO buffers, one product per AGV) and section 2 (releases in sequence order)."""
        m, T, k, moves = self.model, self.T, self.k, self.moves
        seq = self.sc.release_sequence
        slot_moves: dict[int, list[int]] = {}
        for x, mv in enumerate(moves):
            slot_moves.setdefault(mv.slot, []).append(x)
        abs_d: dict[int, cp_model.LinearExpr] = {}
        for xs in slot_moves.values():
            acc: list[cp_model.IntVar] = []
            for x in xs:  # in stage order
                abs_d[x] = self.d[x] + sum(acc)
                if moves[x].drop_op is not None:
                    acc.append(self.dT[moves[x].drop_op])
        for ptype in sorted(set(seq)):
            same = [i for i in range(k) if seq[i % len(seq)] == ptype]
            p_ops = self.sc.products[ptype].ops
            last = next((j for j, op in enumerate(p_ops) if len(op.machines) > 1), len(p_ops))
            for stage in range(last + 1):
                xs = [slot_moves[i][stage] for i in same]
                for x0, x1 in zip(xs, xs[1:], strict=False):
                    m.Add(abs_d[x1] >= abs_d[x0] + 1)
                if len(xs) > 1:
                    m.Add(abs_d[xs[0]] + T >= abs_d[xs[-1]] + 1)

    def _add_redundant(self) -> None:
        """Redundant: the period is the AGV's loaded travel, empty travel, waits and idle time; the AGV's travel
        and each machine's work fit in it (docs/spec.md section 5: a cycle of one period)."""
        m, T, nm = self.model, self.T, len(self.moves)
        r, a, emp = self._r, self._a, self._emp
        m.Add(sum(r[x] - a[x] for x in range(nm)) + sum(self._idle) + sum(emp) == T)
        m.Add(sum(self._ld) + sum(emp) <= T)
        for q in self.used:
            m.Add(sum(o.time * _as_int(self._on(oi, q)) for oi, o in enumerate(self.ops) if q in o.alts) <= T)

    # -- hints and solutions ------------------------------------------------------------------------
    def add_hint(self, sched: Schedule) -> bool:
        """Hint the schedule ``sched`` (``k`` a multiple of its ``k``) repeated; False when it does not fit."""
        if self.k % sched.k:
            return False
        rep = self.k // sched.k
        per_old = len(sched.moves) // sched.k if sched.k else 0
        if per_old * self.k != len(self.moves):
            return False
        m = self.model
        # new move index of (old move x, repetition rho0 of its slot)
        old_moves = sched.moves
        slot_first = {}
        for x, mv in enumerate(self.moves):
            slot_first.setdefault(mv.slot, x)
        old_slot_first = {}
        for x, mv in enumerate(old_moves):
            old_slot_first.setdefault(mv.slot, x)
        seq: list[tuple[int, int, int]] = []  # (new move, new height, decision time)
        for rho in range(rep):
            for x in sched.order:
                mv = old_moves[x]
                h = sched.heights[x]
                # in old frame q = rep*F + rho, the move belongs to old product period c = q - h
                rho0 = (rho - h) % rep
                new_h = (rho0 + h) // rep
                new_slot = rho0 * sched.k + mv.slot
                nx = slot_first[new_slot] + mv.stage
                seq.append((nx, new_h, sched.decisions[x] + rho * sched.period))
        if not seq or seq[0][0] != 0:
            return False
        m.ClearHints()
        m.AddHint(self.T, sched.period * rep)
        nxt = {seq[i][0]: seq[(i + 1) % len(seq)][0] for i in range(len(seq))}
        for (y, x), lit in self.lit.items():
            m.AddHint(lit, int(nxt[y] == x))
        heights = {nx: h for nx, h, _ in seq}
        for nx, _, t in seq:
            m.AddHint(self.d[nx], t)
        for oi, o in enumerate(self.ops):
            dl = heights[o.pick_move] - heights[o.drop_move]
            for h, z in enumerate(self.delta_z[oi]):
                m.AddHint(z, int(h == dl))
        old_of = [x for _rho in range(rep) for x in sched.order]  # the old move of each entry of seq
        for (nx, _, _), ox in zip(seq, old_of, strict=True):
            q = old_moves[ox].drop_machine
            oi = self.moves[nx].drop_op
            if oi is not None and q is not None:
                for qq, c in self.choice[oi].items():
                    if not isinstance(c, bool):
                        m.AddHint(c, int(qq == q))
        return True

    def extract(self, solver: cp_model.CpSolver) -> Schedule:
        """The schedule of the solver's best solution."""
        nm = len(self.moves)
        succ = {y: x for (y, x), lit in self.lit.items() if solver.BooleanValue(lit)}
        order = [0]
        while len(order) < nm:
            order.append(succ[order[-1]])
        heights = [0] * nm
        for oi, o in enumerate(self.ops):
            dl = next(h for h, z in enumerate(self.delta_z[oi]) if solver.BooleanValue(z))
            heights[o.pick_move] = heights[o.drop_move] + dl
        # ops are listed per slot in stage order, so heights accumulate correctly in that order
        chosen = [next(q for q, c in ch.items() if c is True or solver.BooleanValue(c)) for ch in self.choice]
        return Schedule(
            k=self.k,
            period=solver.Value(self.T),
            order=tuple(order),
            heights=tuple(heights),
            moves=tuple(concrete_moves(self.sc, self.moves, chosen)),
            decisions=tuple(solver.Value(v) for v in self.d),
        )
