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


class CyclicModel:
    """The CP-SAT model for ``k`` products per period, ``t_lb <= T <= t_ub``; ``solve`` lives in ``solve.py``.

    Alternative machines: a choice literal per operation and machine (``self.choice``); every
    per-machine update along the circuit (counts, shift registers, heads) is enforced under the
    choice, the travel into and along a move under the choices of its pickup and drop.
    """

    def __init__(self, sc: Scenario, k: int, t_lb: int, t_ub: int) -> None:
        if model_scope(sc) is not None:
            raise ValueError(f"the cyclic model does not cover this scenario: {model_scope(sc)}")
        self.sc, self.k = sc, k
        self.moves, self.ops = build_moves(sc, k)
        self.model = m = cp_model.CpModel()
        moves, ops = self.moves, self.ops
        nm = len(moves)
        tr = sc.travel
        W = sc.n_wpc
        used = sorted({q for o in ops for q in o.alts})
        self.used = used
        buf = {q: sc.machines[q].n_buf for q in used}
        ndl = {q: sc.machines[q].n_dl for q in used}
        cap = {q: min(ndl[q], 2 * buf[q] + 1) for q in used}  # products a machine can hold
        dmax = max(0, W - 1)  # sum of all stays across frame boundaries <= products in the cell at d = 0 <= W - 1
        big = (dmax + 4) * t_ub
        lo = -(max(buf.values()) + 3) * t_ub

        # -- machine choice per op: True (only one machine) or a literal ---------------------------------
        self.choice = choice = machine_choice(m, ops)

        def on(oi: int | None, q: int):
            """Op ``oi`` runs on ``q``: True, False or a literal."""
            if oi is None:
                return False
            return choice[oi].get(q, False)

        def add(ct_fn, *conds) -> None:
            e = enforcement(*conds)
            if e is None:
                return
            ct = ct_fn()
            if e:
                ct.OnlyEnforceIf(e)

        def as_int(c):
            return int(c) if isinstance(c, bool) else c

        def neg(c):
            return (not c) if isinstance(c, bool) else c.Not()

        T = self.T = m.NewIntVar(t_lb, t_ub, "T")
        # -- per op: frames spent at the machine (delta) and delta * T ---------------------------------
        self.delta_z: list[list[cp_model.IntVar]] = []
        self.dT: list[cp_model.IntVar] = []
        for oi, o in enumerate(ops):
            hi = min(dmax, max(cap[q] for q in o.alts))
            zs = [m.NewBoolVar(f"z{oi}_{h}") for h in range(hi + 1)]
            m.AddExactlyOne(zs)
            dt = m.NewIntVar(0, hi * t_ub, f"dT{oi}")
            for h, z in enumerate(zs):
                m.Add(dt == h * T).OnlyEnforceIf(z)
            self.delta_z.append(zs)
            self.dT.append(dt)
        delta = [sum(h * z for h, z in enumerate(zs)) for zs in self.delta_z]

        # -- per move: AGV times in the frame ------------------------------------------------------------
        d = self.d = [m.NewIntVar(0, t_ub, f"d{x}") for x in range(nm)]
        a = [m.NewIntVar(0, 2 * t_ub, f"a{x}") for x in range(nm)]
        u = self.u = [m.NewIntVar(0, 2 * t_ub, f"u{x}") for x in range(nm)]
        r = [m.NewIntVar(0, 2 * t_ub, f"r{x}") for x in range(nm)]
        idle = [m.NewIntVar(0, t_ub, f"idle{x}") for x in range(nm)]
        tmax = max(max(row) for row in tr)
        emp = [m.NewIntVar(0, tmax, f"emp{x}") for x in range(nm)]  # empty travel into the move
        ld = [m.NewIntVar(0, tmax + sc.load_time + sc.unload_time, f"ld{x}") for x in range(nm)]
        # -- per op: machine times in the frame of the drop ------------------------------------------------
        s = self.s = [m.NewIntVar(0, big, f"s{o}") for o in range(len(ops))]
        e = [m.NewIntVar(0, big, f"e{o}") for o in range(len(ops))]
        pu = [m.NewIntVar(0, big, f"pu{o}") for o in range(len(ops))]

        # pickup / drop alternatives of each move: (machine or None, condition, location)
        def picks(x: int) -> list[tuple[int | None, object, int]]:
            mv = moves[x]
            if mv.pick_op is None:
                return [(None, True, sc.source)]
            return [(q, on(mv.pick_op, q), sc.ob(q)) for q in ops[mv.pick_op].alts]

        def drops(x: int) -> list[tuple[int | None, object, int]]:
            mv = moves[x]
            if mv.drop_op is None:
                return [(None, True, sc.sink)]
            return [(q, on(mv.drop_op, q), sc.ib(q)) for q in ops[mv.drop_op].alts]

        # -- state seen at each decision (before the move) -----------------------------------------------
        ins = [m.NewIntVar(0, W - 1 if mv.pick_op is None else W, f"ins{x}") for x, mv in enumerate(moves)]
        cnt = {q: [m.NewIntVar(0, cap[q], f"cnt{q}_{x}") for x in range(nm)] for q in used}
        ws = {q: [[m.NewIntVar(lo, big, f"ws{q}_{x}_{j}") for j in range(buf[q])] for x in range(nm)] for q in used}
        wpu = {q: [[m.NewIntVar(lo, big, f"wpu{q}_{x}_{j}") for j in range(buf[q])] for x in range(nm)] for q in used}
        we = {q: [m.NewIntVar(lo, big, f"we{q}_{x}") for x in range(nm)] for q in used}

        # where a product goes next: its next op's alternatives (a tuple), () for the sink
        def group(oi: int | None) -> tuple[int, ...]:
            return () if oi is None else ops[oi].alts

        # backwards: where the next pickup at machine q goes, per decision
        targets = {
            q: sorted({group(mv.drop_op) for mv in moves if mv.pick_op is not None and q in ops[mv.pick_op].alts})
            for q in used
        }
        npt = {q: [{t: m.NewBoolVar(f"npt{q}_{x}_{t}") for t in targets[q]} for x in range(nm)] for q in used}
        first_ms = sorted({group(moves[x].drop_op) for x in range(nm) if moves[x].stage == 0})
        nsm = [{g: m.NewBoolVar(f"nsm{x}_{g}") for g in first_ms} for x in range(nm)]
        for x, mv in enumerate(moves):
            for q in used:
                if targets[q]:
                    m.AddExactlyOne(npt[q][x].values())
                else:
                    for v in npt[q][x].values():
                        m.Add(v == 0)
                pq = on(mv.pick_op, q)
                if pq is not False:
                    add(lambda q=q, x=x, mv=mv: m.Add(npt[q][x][group(mv.drop_op)] == 1), pq)
            m.AddExactlyOne(nsm[x].values())
            if mv.stage == 0:
                m.Add(nsm[x][group(mv.drop_op)] == 1)

        # a machine that only optional ops may use: when none chooses it, its registers are "long ago" (lo)
        used_q: dict[int, object] = {}
        for q in used:
            cs = [choice[oi][q] for oi, o in enumerate(ops) if q in o.alts]
            if any(c is True for c in cs):
                used_q[q] = True
                continue
            uq = m.NewBoolVar(f"used{q}")
            m.AddBoolOr(cs).OnlyEnforceIf(uq)
            for c in cs:
                m.AddImplication(c, uq)
            used_q[q] = uq
            for x in range(nm):
                for v in [*ws[q][x], *wpu[q][x], we[q][x]]:
                    m.Add(v == lo).OnlyEnforceIf(uq.Not())

        # -- the circuit -----------------------------------------------------------------------------
        src_moves = [x for x, mv in enumerate(moves) if mv.stage == 0]  # in slot order
        s0 = src_moves[0]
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

        # anchors: the state at the frame start
        m.Add(ins[s0] == sum(delta))
        dq: dict[tuple[int, int], object] = {}  # delta of op oi if it runs on q, else 0
        for oi, o in enumerate(ops):
            for q in o.alts:
                c = choice[oi][q]
                if c is True:
                    dq[(oi, q)] = delta[oi]
                else:
                    v = m.NewIntVar(0, len(self.delta_z[oi]) - 1, f"dq{oi}_{q}")
                    m.Add(v == delta[oi]).OnlyEnforceIf(c)
                    m.Add(v == 0).OnlyEnforceIf(c.Not())
                    dq[(oi, q)] = v
        for q in used:
            m.Add(cnt[q][s0] == sum(dq[(oi, q)] for oi, o in enumerate(ops) if q in o.alts))

        # the move's own travel: empty into it (under the choices of the previous drop and its pickup), loaded
        for x in range(nm):
            m.Add(a[x] == d[x] + emp[x])
            for _qp, cp_, lp in picks(x):
                for _qd, cd, ldl in drops(x):
                    add(
                        lambda x=x, lp=lp, ldl=ldl: m.Add(ld[x] == sc.load_time + tr[lp][ldl] + sc.unload_time), cp_, cd
                    )

        for (y, x), lit in self.lit.items():
            my = moves[y]
            wrap = x == s0
            sh = T if wrap else 0
            m.Add(d[x] + sh == r[y] + idle[x]).OnlyEnforceIf(lit)
            for _qd, cd, ldl in drops(y):
                for _qp, cp_, lp in picks(x):
                    add(lambda x=x, ldl=ldl, lp=lp: m.Add(emp[x] == tr[ldl][lp]), lit, cd, cp_)
            m.Add(ins[x] == ins[y] + (my.stage == 0) - (my.drop_op is None)).OnlyEnforceIf(lit)
            for q in used:
                dr, pk = on(my.drop_op, q), on(my.pick_op, q)
                m.Add(cnt[q][x] == cnt[q][y] + as_int(dr) - as_int(pk)).OnlyEnforceIf(lit)
                nb = buf[q]
                if dr is not False:
                    o = my.drop_op

                    def shift_in(q=q, x=x, y=y, o=o, nb=nb, sh=sh):
                        return (
                            [
                                m.Add(ws[q][x][0] == s[o] - sh),
                                m.Add(wpu[q][x][0] == pu[o] - sh),
                                m.Add(we[q][x] == e[o] - sh),
                            ]
                            + [m.Add(ws[q][x][j] == ws[q][y][j - 1] - sh) for j in range(1, nb)]
                            + [m.Add(wpu[q][x][j] == wpu[q][y][j - 1] - sh) for j in range(1, nb)]
                        )

                    for ct in shift_in():
                        ct.OnlyEnforceIf(enforcement(lit, dr))
                if dr is not True:

                    def hold(q=q, x=x, y=y, nb=nb, sh=sh):
                        return (
                            [m.Add(ws[q][x][j] == ws[q][y][j] - sh) for j in range(nb)]
                            + [m.Add(wpu[q][x][j] == wpu[q][y][j] - sh) for j in range(nb)]
                            + [m.Add(we[q][x] == we[q][y] - sh)]
                        )

                    for ct in hold():
                        ct.OnlyEnforceIf(enforcement(lit, neg(dr), used_q[q]))
                if pk is not True:
                    for t in targets[q]:
                        add(lambda q=q, y=y, x=x, t=t: m.Add(npt[q][y][t] == npt[q][x][t]), lit, neg(pk))
            if my.stage != 0:
                for g in first_ms:
                    m.Add(nsm[y][g] == nsm[x][g]).OnlyEnforceIf(lit)

        # -- domains in the frame: decisions in [0, T), every drop by the end of the frame, an op's times
        # by the end of its pickup's frame (tight domains keep propagation around cycles short) -----------
        for x in range(nm):
            m.Add(d[x] <= T - 1)
            m.Add(r[x] <= T)
        for o in range(len(ops)):
            m.Add(pu[o] <= self.dT[o] + T)
            m.Add(e[o] <= pu[o])

        # -- each move: validity at its decision, pickup, drop, the machine -----------------------------
        for x, mv in enumerate(moves):
            m.Add(r[x] == u[x] + ld[x])
            if mv.pick_op is None:
                m.Add(u[x] == a[x])
            else:
                o = mv.pick_op
                ready = m.NewIntVar(-big, big, f"ready{x}")
                m.Add(ready == e[o] - self.dT[o])
                m.AddMaxEquality(u[x], [a[x], ready])
                m.Add(pu[o] == u[x] + self.dT[o])
                m.Add(s[o] <= d[x] + self.dT[o])  # the product is in the slot or the OB when the AGV decides
            o = mv.drop_op
            if o is None:
                continue
            alts = ops[o].alts
            if len(alts) == 1:
                q = alts[0]
                m.Add(ws[q][x][buf[q] - 1] <= d[x])  # an IB place is free at the decision
                m.Add(cnt[q][x] <= ndl[q] - 1)
                w_e, w_last, w_first = we[q][x], wpu[q][x][buf[q] - 1], wpu[q][x][0]
            else:
                # the pickup is valid if some alternative takes the product at the decision; the AGV then
                # drops at the chosen one, which must be valid when the loaded AGV asks (u + load time)
                oks = []
                for q in alts:
                    ok = m.NewBoolVar(f"ok{x}_{q}")
                    m.Add(ws[q][x][buf[q] - 1] <= d[x]).OnlyEnforceIf(ok)
                    m.Add(cnt[q][x] <= ndl[q] - 1).OnlyEnforceIf(ok)
                    oks.append(ok)
                    c = choice[o][q]
                    m.Add(ws[q][x][buf[q] - 1] <= u[x] + sc.load_time).OnlyEnforceIf(c)
                    m.Add(cnt[q][x] - as_int(on(mv.pick_op, q)) <= ndl[q] - 1).OnlyEnforceIf(c)
                m.AddBoolOr(oks)
                w_e = m.NewIntVar(lo, big, f"wes{x}")
                w_last = m.NewIntVar(lo, big, f"wls{x}")
                w_first = m.NewIntVar(lo, big, f"wfs{x}")
                for q in alts:
                    c = choice[o][q]
                    m.Add(w_e == we[q][x]).OnlyEnforceIf(c)
                    m.Add(w_last == wpu[q][x][buf[q] - 1]).OnlyEnforceIf(c)
                    m.Add(w_first == wpu[q][x][0]).OnlyEnforceIf(c)
            m.AddMaxEquality(s[o], [r[x], w_e])
            f = m.NewIntVar(0, big, f"f{o}")
            m.Add(f == s[o] + ops[o].time)
            m.AddMaxEquality(e[o], [f, w_last])
            m.Add(pu[o] >= w_first + 1)  # FIFO: the product before it leaves the OB first

        # -- no idling the simulator cannot do ------------------------------------------------------
        for x in range(nm):
            waits = m.NewBoolVar(f"waits{x}")
            m.Add(idle[x] == 0).OnlyEnforceIf(waits.Not())
            m.Add(idle[x] >= 1).OnlyEnforceIf(waits)
            blocked: dict[int, cp_model.IntVar] = {}  # a drop at machine q is invalid one second before d[x]
            for q in used:
                b = m.NewBoolVar(f"blk{x}_{q}")
                full = m.NewBoolVar(f"full{x}_{q}")
                m.Add(ws[q][x][buf[q] - 1] >= d[x]).OnlyEnforceIf(full)
                capped = m.NewBoolVar(f"cap{x}_{q}")
                m.Add(cnt[q][x] >= ndl[q]).OnlyEnforceIf(capped)
                m.AddBoolOr([full, capped]).OnlyEnforceIf(b)
                blocked[q] = b
            # the source is invalid: no WPC, or the next release's first drop is invalid (at every alternative)
            no_wpc = m.NewBoolVar(f"nowpc{x}")
            m.Add(ins[x] >= W).OnlyEnforceIf(no_wpc)
            src_opts = [no_wpc]
            for g in first_ms:
                c = m.NewBoolVar(f"srcblk{x}_{g}")
                m.AddImplication(c, nsm[x][g])
                for q in g:
                    m.AddImplication(c, blocked[q])
                src_opts.append(c)
            m.AddBoolOr(src_opts).OnlyEnforceIf(waits)
            # every machine: empty, or the head's next drop is invalid (the sink is always valid)
            for q in used:
                empty = m.NewBoolVar(f"empty{x}_{q}")
                m.Add(cnt[q][x] == 0).OnlyEnforceIf(empty)
                opts = [empty]
                for t in targets[q]:
                    if not t:
                        continue
                    c = m.NewBoolVar(f"hdblk{x}_{q}_{t}")
                    m.AddImplication(c, npt[q][x][t])
                    for qq in t:
                        m.AddImplication(c, blocked[qq])
                    opts.append(c)
                m.AddBoolOr(opts).OnlyEnforceIf(waits)

        # -- products of one type never overtake each other while they follow the same machines (each FIFO,
        # the AGV moves one product at a time): up to the first op with alternatives, at every stage the
        # absolute decision times of a type's products increase in release order, and the K products of a
        # period span less than one period.
        seq = sc.release_sequence
        slot_moves: dict[int, list[int]] = {}
        for x, mv in enumerate(moves):
            slot_moves.setdefault(mv.slot, []).append(x)
        abs_d: dict[int, cp_model.LinearExpr] = {}
        for xs in slot_moves.values():
            acc: list[cp_model.IntVar] = []
            for x in xs:  # in stage order
                abs_d[x] = d[x] + sum(acc)
                if moves[x].drop_op is not None:
                    acc.append(self.dT[moves[x].drop_op])
        for ptype in sorted(set(seq)):
            same = [i for i in range(k) if seq[i % len(seq)] == ptype]
            p_ops = sc.products[ptype].ops
            last = next((j for j, op in enumerate(p_ops) if len(op.machines) > 1), len(p_ops))
            for stage in range(last + 1):
                xs = [slot_moves[i][stage] for i in same]
                for x0, x1 in zip(xs, xs[1:], strict=False):
                    m.Add(abs_d[x1] >= abs_d[x0] + 1)
                if len(xs) > 1:
                    m.Add(abs_d[xs[0]] + T >= abs_d[xs[-1]] + 1)

        # -- redundant: the period is the AGV's loaded travel, empty travel, waits and idle time; each
        # machine's work fits in it ----------------------------------------------------------------------
        m.Add(sum(r[x] - a[x] for x in range(nm)) + sum(idle) + sum(emp) == T)
        m.Add(sum(ld) + sum(emp) <= T)
        for q in used:
            m.Add(sum(o.time * as_int(on(oi, q)) for oi, o in enumerate(ops) if q in o.alts) <= T)
        m.Minimize(T)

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
