"""The cell, compiled: many cells' states as rows of one integer array, stepped by compiled code.

:class:`mpcbench.sim.Cell` is the simulator; this module is the same simulator for the cells a trainer steps
millions of times, compiled with numba. It covers every scenario (deterministic or with ``[dynamics]``) with the
flat observation of :class:`mpcbench.env.ModularProductionEnv` and any of its options but ``action_features``
(:func:`covers`). :class:`CellBatch` holds ``n`` cells and steps them in one call, with the vector env's periodic
truncation and same-step resets, or plays runs of the scoring protocol;
:class:`mpcbench.vector.ModularProductionVectorEnv` and :func:`mpcbench.bench.run_compiled` use it wherever it
covers the cell.

Every step is the env's, bit for bit: the observation, the mask handed out (narrowed as the options say), the
reward, the elapsed seconds, the products dropped, validity and deadlock (tests/test_cell_kernel.py plays random
cells and the bundled ones against :class:`~mpcbench.env.ModularProductionEnv` step for step). The semantics are
those of docs/spec.md sections 1-3 as :mod:`mpcbench.sim` reads them; the code below follows that module function
for function (``_depart``, ``_next_request``, ``_agv_event``, ``_start``, ``_finish``, ``_serve``, ``_picked``,
``mask_for``), on arrays instead of objects:

* a cell is one ``int64`` row: a header (time, products finished, deadlock, requesting AGV, the request round,
  the source's free and claimed WPCs, the release index, the event counter), then per machine its slot, finish
  time, blocked flag, IB and OB (ring buffers of product slots), IB claims and OB claimants (a ring of AGVs) and
  product count, per AGV its place, load, state, claimed type and whether it waits for a decision, the products
  (type, operations started) with a stack of free slots (a cell holds at most ``n_wpc`` products), the cell's
  mask, and the pending events;
* the events are ``(time, priority, key, sequence, kind)`` as in :mod:`mpcbench.events`; the next one is the
  least of them in that order, which is what the heap pops (the sequence numbers are unique);
* a breakdown leaves its machine's pending finish stale (:meth:`mpcbench.sim.Cell._fail`). A stale finish changes
  nothing when it comes (the repair schedules the suspended operation's finish anew), and while one is pending so
  is its machine's repair or resumed finish, which keep the cell from being judged deadlocked
  (``_progress_pending``) on their own; so the kernel drops a machine's older stale finish when a newer one is made,
  which changes no step (tests/test_cell_kernel.py plays cells with many failures per operation). A machine then
  never has more than its finish, one stale finish (and, in the instant it is handled, the finish its failure
  completed) and its next failure or repair pending: the event room is one per AGV and four per machine;
* a product's uid and ready time, an AGV's last origin and departure time and the source's return times are
  not kept: they change nothing the env shows (views, replays and observers use :class:`~mpcbench.sim.Cell`).
"""

from __future__ import annotations

import pickle
import signal
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numba.typed import List

from .env_options import EnvOptions
from .scenario import Scenario

__all__ = ["CellBatch", "covers"]

# AGV states and event priorities / kinds, as in mpcbench.sim
_IDLE, _MOVING, _PARKED, _HANDLING = 0, 1, 2, 3
_MACHINE, _AGV = 0, 1
_FINISH, _FAIL, _REPAIR, _ARRIVE, _READY = 0, 1, 2, 3, 4

# header of a row
(
    _TIME,
    _FINISHED,
    _DEADLOCK,
    _REQ,
    _ROUND,
    _SRC_FREE,
    _SRC_CLAIMS,
    _REL_IDX,
    _SEQ,
    _NEV,
    _NFREE,
    _OVERFLOW,
    _WIN_LO,
    _WIN_HI,
    _IN_WIN,
    _NDROP,
) = range(16)
_HEADER = 16  # then the drop times of the last step (at most one per AGV)
# a machine's fields (then its IB ring, OB ring and claimant ring)
(_M_SLOT, _M_FINISH, _M_BLOCKED, _M_IBH, _M_IBN, _M_OBH, _M_OBN, _M_IBC, _M_CLH, _M_CLN, _M_COUNT, _M_UP, _M_SUSP) = (
    range(13)
)
_M_FIELDS = 13
# an AGV's fields
_A_LOC, _A_LOAD, _A_STATE, _A_CTYPE, _A_WANT = range(5)
_A_FIELDS = 5
# the cell's constants (array K): sizes and offsets into a row
(
    _K_M,
    _K_G,
    _K_L,
    _K_SINK,
    _K_LOAD,
    _K_UNLOAD,
    _K_WPC,
    _K_START,
    _K_B,
    _K_NREL,
    _K_MACH,
    _K_MSZ,
    _K_AGV,
    _K_PROD,
    _K_FREE,
    _K_MASK,
    _K_EV,
    _K_SIZE,
    _K_EXTRA,
    _K_ROUTE,
    _K_READY_FIRST,
    _K_LEAST_LOADED,
    _K_MACHINE_UP,
    _K_NOISE,
    _K_BD,
    _K_BD_FIXED,
    _K_NEV_MAX,
    _K_NBD,
    _K_DROPS,
) = range(29)


def covers(scenario: Scenario, options: EnvOptions) -> bool:
    """Can :class:`CellBatch` step this cell with these env options (any cell, the flat observation)?"""
    return not options.action_features


@dataclass(frozen=True)
class _Tables:
    """The scenario as arrays (the kernel's read-only inputs)."""

    K: np.ndarray  # constants, indexed by the _K_ names
    travel: np.ndarray  # (L, L) seconds
    op_time: np.ndarray  # (types, ops) seconds
    targets: np.ndarray  # (types, ops + 1, alternatives) machine indices of the next operation
    n_targets: np.ndarray  # (types, ops + 1) how many; -1: the sink (all operations done)
    release: np.ndarray  # the release sequence (product type indices)
    n_buf: np.ndarray  # (M,) buffer size of IB and of OB
    n_dl: np.ndarray  # (M,) products allowed at the machine
    F: np.ndarray  # the stochastic dynamics' parameters: lognormal mu and sigma, mtbf, mttr
    bd_machines: np.ndarray  # the machines that break down, in the scenario's order
    key_len: int  # the longest state key

    @classmethod
    def of(cls, sc: Scenario, options: EnvOptions) -> _Tables:
        M, G, L = sc.n_machines, sc.n_agv, sc.n_locations
        B = max(1, max(m.n_buf for m in sc.machines))
        P = sc.n_wpc
        max_ops = max(len(p.ops) for p in sc.products)
        max_alt = max(len(op.machines) for p in sc.products for op in p.ops)
        op_time = np.zeros((len(sc.products), max_ops), dtype=np.int64)
        targets = np.zeros((len(sc.products), max_ops + 1, max_alt), dtype=np.int64)
        n_targets = np.full((len(sc.products), max_ops + 1), -2, dtype=np.int64)
        for t, prod in enumerate(sc.products):
            for j, op in enumerate(prod.ops):
                op_time[t, j] = op.time
                targets[t, j, : len(op.machines)] = op.machines
                n_targets[t, j] = len(op.machines)
            n_targets[t, len(prod.ops)] = -1
        dyn = sc.dynamics
        bd = dyn.breakdowns if dyn is not None else None
        cv = dyn.processing_cv if dyn is not None else 0.0
        sigma2 = np.log1p(cv * cv)  # as mpcbench.sim.Cell._noisy computes them
        F = np.array([-0.5 * sigma2, np.sqrt(sigma2), bd.mtbf if bd else 0.0, bd.mttr if bd else 0.0], dtype=np.float64)
        bd_machines = np.array(list(bd.machines or range(M)) if bd else [], dtype=np.int64)
        # pending events: one per AGV, one per machine (its finish; with breakdowns also its latest stale finish,
        # the finish its failure completed in the instant it is handled, and its failure or repair)
        n_ev = G + (4 * M if bd else M)
        msz = _M_FIELDS + 2 * B + G
        mach = _HEADER + G
        agv = mach + M * msz
        prod = agv + G * _A_FIELDS
        free = prod + 2 * P
        mask = free + P
        ev = mask + L
        size = ev + 5 * n_ev
        K = np.zeros(29, dtype=np.int64)
        K[_K_DROPS] = _HEADER
        K[[_K_M, _K_G, _K_L, _K_SINK, _K_LOAD, _K_UNLOAD, _K_WPC, _K_START, _K_B, _K_NREL]] = (
            M,
            G,
            L,
            sc.sink,
            sc.load_time,
            sc.unload_time,
            P,
            sc.agv_start,
            B,
            len(sc.release_sequence),
        )
        K[[_K_MACH, _K_MSZ, _K_AGV, _K_PROD, _K_FREE, _K_MASK, _K_EV, _K_SIZE]] = (
            mach,
            msz,
            agv,
            prod,
            free,
            mask,
            ev,
            size,
        )
        K[[_K_EXTRA, _K_ROUTE, _K_READY_FIRST, _K_LEAST_LOADED, _K_MACHINE_UP]] = (
            options.extra_features,
            options.route_features,
            options.ready_first,
            options.least_loaded_drops,
            options.machine_up,
        )
        K[[_K_NOISE, _K_BD, _K_BD_FIXED, _K_NEV_MAX, _K_NBD]] = (
            cv > 0,
            bd is not None,
            bd is not None and bd.distribution == "fixed",
            n_ev,
            len(bd_machines),
        )
        return cls(
            K,
            np.array(sc.travel, dtype=np.int64),
            op_time,
            targets,
            n_targets,
            np.array(sc.release_sequence, dtype=np.int64),
            np.array([m.n_buf for m in sc.machines], dtype=np.int64),
            np.array([m.n_dl for m in sc.machines], dtype=np.int64),
            F,
            bd_machines,
            M * (10 + 4 * B + G) + 6 * G + 6 + 5 * n_ev,
        )


# -- the simulator on one row (mpcbench.sim.Cell, function for function) -------------------------------------------
@njit(cache=True, nogil=True)
def _push(s, K, t, pr, key, kind):
    if s[_NEV] == K[_K_NEV_MAX]:  # no room: the row is marked and CellBatch raises
        s[_OVERFLOW] = 1
        return
    s[_SEQ] += 1
    e = K[_K_EV] + 5 * s[_NEV]
    s[e], s[e + 1], s[e + 2], s[e + 3], s[e + 4] = t, pr, key, s[_SEQ], kind
    s[_NEV] += 1


@njit(cache=True, nogil=True)
def _pop(s, K):
    """Remove the least pending event in (time, priority, key, sequence) order; its priority, key and kind."""
    ev, n = K[_K_EV], s[_NEV]
    best = ev
    for j in range(1, n):
        e = ev + 5 * j
        for f in range(4):  # lexicographic: the first field that differs decides
            if s[e + f] != s[best + f]:
                if s[e + f] < s[best + f]:
                    best = e
                break
    pr, key, kind = s[best + 1], s[best + 2], s[best + 4]
    last = ev + 5 * (n - 1)
    for f in range(5):
        s[best + f] = s[last + f]
    s[_NEV] = n - 1
    return pr, key, kind


@njit(cache=True, nogil=True)
def _earliest(s, K):
    ev, n = K[_K_EV], s[_NEV]
    t = s[ev]
    for j in range(1, n):
        if s[ev + 5 * j] < t:
            t = s[ev + 5 * j]
    return t


@njit(cache=True, nogil=True)
def _mach(K, k):
    return K[_K_MACH] + k * K[_K_MSZ]


@njit(cache=True, nogil=True)
def _agv(K, a):
    return K[_K_AGV] + a * _A_FIELDS


@njit(cache=True, nogil=True)
def _ib_has_room(s, K, tb, k):
    """Can one more product be promised to machine ``k``'s IB (its buffer and its product cap, claims counted)?"""
    m = _mach(K, k)
    c = s[m + _M_IBC]
    return s[m + _M_IBN] + c < tb[5][k] and s[m + _M_COUNT] + c < tb[6][k]


@njit(cache=True, nogil=True)
def _drop_ok(s, K, tb, ptype, nxt):
    targets, n_targets = tb[2], tb[3]
    n = n_targets[ptype, nxt]
    if n < 0:
        return True
    for j in range(n):  # noqa: SIM110 (numba compiles the loop, not a generator)
        if _ib_has_room(s, K, tb, targets[ptype, nxt, j]):
            return True
    return False


@njit(cache=True, nogil=True)
def _mask_for(s, K, tb, a):
    """Write AGV ``a``'s valid actions into the row's mask; is any valid?"""
    targets, n_targets, release = tb[2], tb[3], tb[4]
    mk, B = K[_K_MASK], K[_K_B]
    for loc in range(K[_K_L]):
        s[mk + loc] = 0
    any_valid = False
    p = s[_agv(K, a) + _A_LOAD]
    P = K[_K_PROD]
    if p < 0:
        if s[_SRC_FREE] - s[_SRC_CLAIMS] >= 1 and _drop_ok(s, K, tb, release[s[_REL_IDX] % K[_K_NREL]], 0):
            s[mk] = 1
            any_valid = True
        for k in range(K[_K_M]):
            m = _mach(K, k)
            c, n_ob = s[m + _M_CLN], s[m + _M_OBN]
            if c < n_ob:
                q = s[m + _M_FIELDS + B + (s[m + _M_OBH] + c) % B]
            elif c == n_ob and s[m + _M_SLOT] >= 0:
                q = s[m + _M_SLOT]
            else:
                continue
            if _drop_ok(s, K, tb, s[P + 2 * q], s[P + 2 * q + 1]):
                s[mk + 2 + 2 * k] = 1
                any_valid = True
    else:
        ptype, nxt = s[P + 2 * p], s[P + 2 * p + 1]
        n = n_targets[ptype, nxt]
        if n < 0:
            s[mk + K[_K_SINK]] = 1
            any_valid = True
        else:
            for j in range(n):
                k = targets[ptype, nxt, j]
                if _ib_has_room(s, K, tb, k):
                    s[mk + 1 + 2 * k] = 1
                    any_valid = True
    return any_valid


@njit(cache=True, nogil=True)
def _draw(K, tb, rng, mean):
    """A breakdown's time to failure or to repair (mpcbench.sim.Cell._draw)."""
    if K[_K_BD_FIXED]:
        return max(1, np.int64(np.rint(mean)))
    return max(1, np.int64(np.rint(rng.exponential(mean))))


@njit(cache=True, nogil=True)
def _start(s, K, tb, rng, k):
    """Start the head of machine ``k``'s IB if its slot is free and the machine up (zero time)."""
    op_time = tb[1]
    m, B = _mach(K, k), K[_K_B]
    if s[m + _M_SLOT] < 0 and s[m + _M_IBN] > 0 and s[m + _M_UP]:
        h = s[m + _M_IBH]
        p = s[m + _M_FIELDS + h]
        s[m + _M_IBH] = (h + 1) % B
        s[m + _M_IBN] -= 1
        s[m + _M_SLOT] = p
        P = K[_K_PROD]
        dur = op_time[s[P + 2 * p], s[P + 2 * p + 1]]
        if K[_K_NOISE]:
            F = tb[7]
            dur = max(0, np.int64(np.rint(dur * rng.lognormal(F[0], F[1]))))
        s[P + 2 * p + 1] += 1
        s[m + _M_FINISH] = s[_TIME] + dur
        _push(s, K, s[m + _M_FINISH], _MACHINE, k, _FINISH)


@njit(cache=True, nogil=True)
def _ob_append(s, K, m, p):
    B = K[_K_B]
    s[m + _M_FIELDS + B + (s[m + _M_OBH] + s[m + _M_OBN]) % B] = p
    s[m + _M_OBN] += 1


@njit(cache=True, nogil=True)
def _picked(s, K, a):
    g = _agv(K, a)
    if K[_K_LOAD]:
        s[g + _A_STATE] = _HANDLING
        _push(s, K, s[_TIME] + K[_K_LOAD], _AGV, a, _READY)
    else:
        s[g + _A_STATE] = _IDLE
        s[g + _A_WANT] = 1


@njit(cache=True, nogil=True)
def _serve(s, K, tb, rng, k):
    """Hand OB products to the AGVs parked there for them, in claim order."""
    m, B, G = _mach(K, k), K[_K_B], K[_K_G]
    cl = m + _M_FIELDS + 2 * B
    while s[m + _M_OBN] > 0 and s[m + _M_CLN] > 0 and s[_agv(K, s[cl + s[m + _M_CLH]]) + _A_STATE] == _PARKED:
        a = s[cl + s[m + _M_CLH]]
        s[m + _M_CLH] = (s[m + _M_CLH] + 1) % G
        s[m + _M_CLN] -= 1
        h = s[m + _M_OBH]
        s[_agv(K, a) + _A_LOAD] = s[m + _M_FIELDS + B + h]
        s[m + _M_OBH] = (h + 1) % B
        s[m + _M_OBN] -= 1
        s[m + _M_COUNT] -= 1
        if s[m + _M_BLOCKED]:
            _ob_append(s, K, m, s[m + _M_SLOT])
            s[m + _M_SLOT] = -1
            s[m + _M_BLOCKED] = 0
            _start(s, K, tb, rng, k)
        _picked(s, K, a)


@njit(cache=True, nogil=True)
def _finish(s, K, tb, rng, k):
    m = _mach(K, k)
    if s[m + _M_FINISH] != s[_TIME]:
        return
    s[m + _M_FINISH] = -1
    if s[m + _M_OBN] < tb[5][k]:
        _ob_append(s, K, m, s[m + _M_SLOT])
        s[m + _M_SLOT] = -1
        _start(s, K, tb, rng, k)
        _serve(s, K, tb, rng, k)
    else:
        s[m + _M_BLOCKED] = 1


@njit(cache=True, nogil=True)
def _drop_stale(s, K, k, newer):
    """Drop machine ``k``'s pending finishes that come before its finish at ``newer``, which is about to go stale
    (module docstring: they only ever do what it does, earlier)."""
    ev = K[_K_EV]
    j = 0
    while j < s[_NEV]:
        e = ev + 5 * j
        if s[e + 1] == _MACHINE and s[e + 2] == k and s[e + 4] == _FINISH and s[e] < newer:
            last = ev + 5 * (s[_NEV] - 1)
            for f in range(5):
                s[e + f] = s[last + f]
            s[_NEV] -= 1
        else:
            j += 1


@njit(cache=True, nogil=True)
def _fail(s, K, tb, rng, k):
    """A breakdown: the running operation is suspended until the repair."""
    m = _mach(K, k)
    if s[m + _M_FINISH] == s[_TIME]:
        _finish(s, K, tb, rng, k)  # an operation ending this very second completes before the failure
    s[m + _M_UP] = 0
    if s[m + _M_FINISH] >= 0:
        s[m + _M_SUSP] = s[m + _M_FINISH] - s[_TIME]
        _drop_stale(s, K, k, s[m + _M_FINISH])
        s[m + _M_FINISH] = -1  # the pending finish event is now stale
    _push(s, K, s[_TIME] + _draw(K, tb, rng, tb[7][3]), _MACHINE, k, _REPAIR)


@njit(cache=True, nogil=True)
def _repair(s, K, tb, rng, k):
    m = _mach(K, k)
    s[m + _M_UP] = 1
    if s[m + _M_SUSP] >= 0:
        s[m + _M_FINISH] = s[_TIME] + s[m + _M_SUSP]
        s[m + _M_SUSP] = -1
        _push(s, K, s[m + _M_FINISH], _MACHINE, k, _FINISH)
    else:
        _start(s, K, tb, rng, k)
    _push(s, K, s[_TIME] + _draw(K, tb, rng, tb[7][2]), _MACHINE, k, _FAIL)


@njit(cache=True, nogil=True)
def _progress_pending(s, K):
    """Can a pending event still change what an AGV may do? (mpcbench.sim.Cell._progress_pending)"""
    ev = K[_K_EV]
    for j in range(s[_NEV]):
        e = ev + 5 * j
        pr, k, kind = s[e + 1], s[e + 2], s[e + 4]
        if pr == _AGV or kind == _FINISH:
            return True
        if kind == _REPAIR:
            m = _mach(K, k)
            if s[m + _M_SUSP] >= 0 or (s[m + _M_SLOT] < 0 and s[m + _M_IBN] > 0):
                return True
    return False


@njit(cache=True, nogil=True)
def _agv_event(s, K, tb, rng, a, kind):
    g = _agv(K, a)
    if kind == _READY:
        s[g + _A_STATE] = _IDLE
        s[g + _A_WANT] = 1
        return
    dest = s[g + _A_LOC]
    B = K[_K_B]
    if dest == 0:
        s[_SRC_FREE] -= 1
        s[_SRC_CLAIMS] -= 1
        s[_NFREE] -= 1
        p = s[K[_K_FREE] + s[_NFREE]]
        s[K[_K_PROD] + 2 * p] = s[g + _A_CTYPE]
        s[K[_K_PROD] + 2 * p + 1] = 0
        s[g + _A_LOAD] = p
        _picked(s, K, a)
    elif dest == K[_K_SINK]:
        s[K[_K_FREE] + s[_NFREE]] = s[g + _A_LOAD]
        s[_NFREE] += 1
        s[g + _A_LOAD] = -1
        s[_FINISHED] += 1
        s[_SRC_FREE] += 1
        t = s[_TIME]
        if s[_WIN_LO] <= t < s[_WIN_HI]:
            s[_IN_WIN] += 1
        s[K[_K_DROPS] + s[_NDROP]] = t
        s[_NDROP] += 1
        s[g + _A_STATE] = _IDLE
        s[g + _A_WANT] = 1
    elif dest % 2 == 1:  # an IB
        k = (dest - 1) // 2
        m = _mach(K, k)
        s[m + _M_IBC] -= 1
        s[m + _M_FIELDS + (s[m + _M_IBH] + s[m + _M_IBN]) % B] = s[g + _A_LOAD]
        s[m + _M_IBN] += 1
        s[m + _M_COUNT] += 1
        s[g + _A_LOAD] = -1
        _start(s, K, tb, rng, k)
        s[g + _A_STATE] = _IDLE
        s[g + _A_WANT] = 1
    else:
        k = (dest - 2) // 2
        s[g + _A_STATE] = _PARKED
        _serve(s, K, tb, rng, k)


@njit(cache=True, nogil=True)
def _depart(s, K, tb, a, dest):
    travel, release = tb[0], tb[4]
    g = _agv(K, a)
    t, loc = s[_TIME], s[g + _A_LOC]
    if dest == 0:
        s[_SRC_CLAIMS] += 1
        s[g + _A_CTYPE] = release[s[_REL_IDX] % K[_K_NREL]]
        s[_REL_IDX] += 1
        arrive = t + travel[loc, 0]
    elif dest == K[_K_SINK]:
        arrive = t + travel[loc, dest] + K[_K_UNLOAD]
    elif dest % 2 == 1:
        s[_mach(K, (dest - 1) // 2) + _M_IBC] += 1
        arrive = t + travel[loc, dest] + K[_K_UNLOAD]
    else:
        m = _mach(K, (dest - 2) // 2)
        G = K[_K_G]
        s[m + _M_FIELDS + 2 * K[_K_B] + (s[m + _M_CLH] + s[m + _M_CLN]) % G] = a
        s[m + _M_CLN] += 1
        arrive = t + travel[loc, dest]
    s[g + _A_WANT] = 0
    s[g + _A_LOC] = dest
    s[g + _A_STATE] = _MOVING
    _push(s, K, arrive, _AGV, a, _ARRIVE)


@njit(cache=True, nogil=True)
def _next_request(s, K, tb, rng):
    G = K[_K_G]
    while True:
        r = s[_ROUND]
        while r < G:
            a = r
            r += 1
            if s[_agv(K, a) + _A_WANT] and _mask_for(s, K, tb, a):
                s[_ROUND] = r
                s[_REQ] = a
                return
        if s[_NEV] == 0 or (K[_K_BD] and not _progress_pending(s, K)):
            s[_ROUND] = r
            s[_DEADLOCK] = 1
            s[_REQ] = -1
            for loc in range(K[_K_L]):
                s[K[_K_MASK] + loc] = 0
            return
        t = _earliest(s, K)
        s[_TIME] = t
        while s[_NEV] > 0 and _earliest(s, K) == t:
            pr, key, kind = _pop(s, K)
            if pr == _AGV:
                _agv_event(s, K, tb, rng, key, kind)
            elif kind == _FINISH:
                _finish(s, K, tb, rng, key)
            elif kind == _FAIL:
                _fail(s, K, tb, rng, key)
            else:
                _repair(s, K, tb, rng, key)
        s[_ROUND] = 0


@njit(cache=True, nogil=True)
def _reset(s, K, tb, rng):
    """The empty cell at t = 0, run to its first request (the counting window kept, and an event-room overflow
    for :meth:`CellBatch.step` to report)."""
    lo, hi, overflow = s[_WIN_LO], s[_WIN_HI], s[_OVERFLOW]
    s[:] = 0
    s[_WIN_LO], s[_WIN_HI], s[_OVERFLOW] = lo, hi, overflow
    s[_SRC_FREE] = K[_K_WPC]
    s[_REQ] = -1
    for k in range(K[_K_M]):
        m = _mach(K, k)
        s[m + _M_SLOT] = -1
        s[m + _M_FINISH] = -1
        s[m + _M_UP] = 1
        s[m + _M_SUSP] = -1
    for a in range(K[_K_G]):
        g = _agv(K, a)
        s[g + _A_LOC] = K[_K_START]
        s[g + _A_LOAD] = -1
        s[g + _A_CTYPE] = -1
        s[g + _A_WANT] = 1
    for p in range(K[_K_WPC]):  # the free slots, popped from the top: slot 0 first
        s[K[_K_FREE] + p] = K[_K_WPC] - 1 - p
    s[_NFREE] = K[_K_WPC]
    if K[_K_BD]:
        for j in range(K[_K_NBD]):
            _push(s, K, s[_TIME] + _draw(K, tb, rng, tb[7][2]), _MACHINE, tb[8][j], _FAIL)
    _next_request(s, K, tb, rng)


# -- the env's observation and mask (mpcbench.env.ModularProductionEnv) ----------------------------------------------
@njit(cache=True, nogil=True)
def _observe(s, K, tb, obs, mask):
    """The flat observation into ``obs`` and the mask handed out (narrowed by the options) into ``mask``."""
    M, G, L, B = K[_K_M], K[_K_G], K[_K_L], K[_K_B]
    P, mk = K[_K_PROD], K[_K_MASK]
    i = 0
    obs[i] = s[_SRC_FREE]
    i += 1
    for k in range(M):
        m = _mach(K, k)
        obs[i] = s[m + _M_IBN]
        obs[i + 1] = 1.0 if s[m + _M_SLOT] >= 0 else 0.0
        obs[i + 2] = s[m + _M_OBN]
        i += 3
    for a in range(G):
        g = _agv(K, a)
        obs[i] = 1.0 if s[g + _A_LOAD] >= 0 else 0.0
        for loc in range(L):
            obs[i + 1 + loc] = 0.0
        obs[i + 1 + s[g + _A_LOC]] = 1.0
        i += 1 + L
    for loc in range(L):
        obs[i + loc] = s[mk + loc]
        mask[loc] = s[mk + loc]
    i += L
    if G > 1:
        for a in range(G):
            obs[i + a] = 1.0 if s[_REQ] == a else 0.0
        i += G
    if K[_K_EXTRA]:
        for k in range(M):
            m = _mach(K, k)
            f, susp = s[m + _M_FINISH], s[m + _M_SUSP]
            obs[i + k] = f - s[_TIME] if f >= 0 else (susp if susp >= 0 else 0.0)
        i += M
        for a in range(G):
            p = s[_agv(K, a) + _A_LOAD]
            obs[i + a] = 0.0 if p < 0 else s[P + 2 * p + 1] + 1
        i += G
    if K[_K_ROUTE]:
        for k in range(M):
            m = _mach(K, k)
            head = s[m + _M_FIELDS + B + s[m + _M_OBH]]
            obs[i] = s[P + 2 * head + 1] + 1 if s[m + _M_OBN] > 0 else 0.0
            slot = s[m + _M_SLOT]
            obs[i + 1] = 0.0 if slot < 0 else s[P + 2 * slot + 1] + 1
            i += 2
    if K[_K_MACHINE_UP]:
        for k in range(M):
            obs[i + k] = s[_mach(K, k) + _M_UP]
        i += M
    a = s[_REQ]
    if a < 0 or not (K[_K_READY_FIRST] or K[_K_LEAST_LOADED]):
        return
    kept = 0
    if s[_agv(K, a) + _A_LOAD] < 0:
        if K[_K_READY_FIRST]:
            for loc in range(L):
                mask[loc] = 0
            if s[mk]:
                mask[0] = 1
                kept += 1
            for k in range(M):
                m = _mach(K, k)
                if s[mk + 2 + 2 * k] and s[m + _M_OBN] > s[m + _M_CLN]:
                    mask[2 + 2 * k] = 1
                    kept += 1
    elif K[_K_LEAST_LOADED]:
        n, fewest = 0, 0
        for k in range(M):
            if s[mk + 1 + 2 * k]:
                m = _mach(K, k)
                load = s[m + _M_COUNT] + s[m + _M_IBC]
                if n == 0 or load < fewest:
                    fewest = load
                n += 1
        if n > 1:
            for loc in range(L):
                mask[loc] = 0
            for k in range(M):
                m = _mach(K, k)
                if s[mk + 1 + 2 * k] and s[m + _M_COUNT] + s[m + _M_IBC] == fewest:
                    mask[1 + 2 * k] = 1
                    kept += 1
    if kept == 0:  # nothing to narrow to: the cell's mask
        for loc in range(L):
            mask[loc] = s[mk + loc]


# -- a decision's state as a key (mpcbench.sim.Cell.state_key) -----------------------------------------------------
@njit(cache=True, nogil=True)
def _product_key(s, K, p, out, n):
    if p < 0:
        out[n], out[n + 1] = -1, -1
    else:
        out[n], out[n + 1] = s[K[_K_PROD] + 2 * p], s[K[_K_PROD] + 2 * p + 1]
    return n + 2


@njit(cache=True, nogil=True)
def _key(s, K, out):
    """Write the decision state into ``out`` as :meth:`mpcbench.sim.Cell.state_key` describes it (products by type
    and operations started, times relative to now, events in pop order without the machines' finishes, the
    release index modulo the sequence), each list after its length; returns the key's length."""
    M, G, B = K[_K_M], K[_K_G], K[_K_B]
    t = s[_TIME]
    n = 0
    for k in range(M):
        m = _mach(K, k)
        out[n] = s[m + _M_IBN]
        n += 1
        for j in range(s[m + _M_IBN]):
            n = _product_key(s, K, s[m + _M_FIELDS + (s[m + _M_IBH] + j) % B], out, n)
        n = _product_key(s, K, s[m + _M_SLOT], out, n)
        out[n] = s[m + _M_FINISH] - t if s[m + _M_FINISH] >= 0 else -1
        out[n + 1] = s[m + _M_BLOCKED]
        out[n + 2] = s[m + _M_OBN]
        n += 3
        for j in range(s[m + _M_OBN]):
            n = _product_key(s, K, s[m + _M_FIELDS + B + (s[m + _M_OBH] + j) % B], out, n)
        out[n] = s[m + _M_IBC]
        out[n + 1] = s[m + _M_CLN]
        n += 2
        for j in range(s[m + _M_CLN]):
            out[n] = s[m + _M_FIELDS + 2 * B + (s[m + _M_CLH] + j) % G]
            n += 1
        out[n] = s[m + _M_UP]
        n += 1
    for a in range(G):
        g = _agv(K, a)
        out[n], out[n + 1] = s[g + _A_LOC], s[g + _A_STATE]
        n = _product_key(s, K, s[g + _A_LOAD], out, n + 2)
        out[n] = s[g + _A_CTYPE]
        n += 1
    # the pending events but the machines' finishes, in pop order (time, priority, key, sequence)
    ev = K[_K_EV]
    start = n + 1
    count = 0
    for j in range(s[_NEV]):
        e = ev + 5 * j
        if s[e + 1] == _MACHINE and s[e + 4] == _FINISH:
            continue
        rec = (s[e] - t, s[e + 1], s[e + 2], s[e + 3], s[e + 4])
        q = start + 5 * count
        while q > start:  # insertion sort by (time, priority, key, sequence)
            p = q - 5
            later = False
            for f in range(4):
                if out[p + f] != rec[f]:
                    later = out[p + f] > rec[f]
                    break
            if not later:
                break
            for f in range(5):
                out[q + f] = out[p + f]
            q = p
        for f in range(5):
            out[q + f] = rec[f]
        count += 1
    out[n] = count
    for c in range(count):  # the sequence numbers only ordered them
        out[start + 5 * c + 3] = 0
    n = start + 5 * count
    for a in range(G):
        out[n + a] = s[_agv(K, a) + _A_WANT]
    n += G
    out[n], out[n + 1], out[n + 2] = s[_ROUND], s[_REQ], s[_SRC_FREE]
    out[n + 3], out[n + 4] = s[_SRC_CLAIMS], s[_REL_IDX] % K[_K_NREL]
    return n + 5


# -- the batch ---------------------------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _reset_rows(S, rows, K, tb, rngs, obs, masks):
    """Reset the rows ``rows``, row ``i`` drawing from ``rngs[i]`` (one generator for all: a deterministic cell)."""
    for i in rows:
        _reset(S[i], K, tb, rngs[i % len(rngs)])
        _observe(S[i], K, tb, obs[i], masks[i])


@njit(cache=True, nogil=True)
def _step_row(S, i, since, K, tb, rng, a, r_bonus, r_punish, reset_every, obs, masks, out_f, out_i, final):
    """One step of row ``i``: ``out_f[i]`` reward, elapsed; ``out_i[i]`` valid, dropped, terminated, ended
    (terminated or truncated after ``reset_every`` steps: reset within the step, its last observation in
    ``final[i]``; ``reset_every < 0``: a run of the protocol, which ends at a deadlock and is not reset)."""
    s = S[i]
    s[_NDROP] = 0
    if 0 <= a < K[_K_L] and s[K[_K_MASK] + a]:
        t0, f0 = s[_TIME], s[_FINISHED]
        _depart(s, K, tb, s[_REQ], a)
        _next_request(s, K, tb, rng)
        elapsed, dropped = s[_TIME] - t0, s[_FINISHED] - f0
        out_f[i, 0] = r_bonus * dropped - elapsed
        out_f[i, 1] = elapsed
        out_i[i, 0], out_i[i, 1] = 1, dropped
    else:
        out_f[i, 0], out_f[i, 1] = r_punish, 0.0
        out_i[i, 0], out_i[i, 1] = 0, 0
    _observe(s, K, tb, obs[i], masks[i])
    out_i[i, 2] = s[_DEADLOCK]
    out_i[i, 3] = 0
    if reset_every < 0:
        return
    since[i] += 1
    if s[_DEADLOCK] or (reset_every > 0 and since[i] >= reset_every):
        final[i] = obs[i]
        _reset(s, K, tb, rng)
        _observe(s, K, tb, obs[i], masks[i])
        since[i] = 0
        out_i[i, 3] = 1


@njit(cache=True, nogil=True)
def _step_rows(S, rows, since, K, tb, rngs, actions, r_bonus, r_punish, reset_every, obs, masks, out_f, out_i, final):
    """:func:`_step_row` of every row in ``rows``, row ``i`` drawing from ``rngs[i]`` (one generator for all, never
    drawn from: a deterministic cell)."""
    for i in rows:
        rng = rngs[i % len(rngs)]
        _step_row(S, i, since, K, tb, rng, actions[i], r_bonus, r_punish, reset_every, obs, masks, out_f, out_i, final)


class CellBatch:
    """``n`` cells of one scenario stepped together (module docstring): the observation and mask batches (``obs``,
    ``masks``) are updated in place by :meth:`reset` and :meth:`step`.

    ``reset_every`` and the staggered first restarts (``since``) are the vector env's
    (:class:`mpcbench.vector.ModularProductionVectorEnv`); ``reset_every=-1`` plays runs of the protocol instead
    (a deadlocked cell stays so), counting the products dropped at the sink within ``window`` (``[lo, hi)``
    seconds). On a stochastic cell every cell draws from its own generator, seeded as
    :meth:`mpcbench.env.ModularProductionEnv.reset` seeds the env's (``np_random``); the compiled code reads them
    from a numba typed list (passing a generator to compiled code costs more than a step of the cell)."""

    def __init__(
        self,
        scenario: Scenario,
        n: int,
        options: EnvOptions,
        n_obs: int,
        r_bonus: float = 30.0,
        r_punish: float = -100.0,
        reset_every: int = 0,
        since: list[int] | None = None,
        window: tuple[int, int] = (0, 0),
    ) -> None:
        if not covers(scenario, options):
            raise ValueError(f"{scenario.name}: the compiled cells cover the flat observation (no action_features)")
        self.tables = t = _Tables.of(scenario, options)
        self._tb = (t.travel, t.op_time, t.targets, t.n_targets, t.release, t.n_buf, t.n_dl, t.F, t.bd_machines)
        self.fingerprint = (scenario.content_hash, options.to_dict())  # what a saved group must have been saved from
        self.deterministic = scenario.deterministic
        self.r_bonus, self.r_punish, self.reset_every = float(r_bonus), float(r_punish), int(reset_every)
        self.state = np.zeros((n, int(self.tables.K[_K_SIZE])), dtype=np.int64)
        self.state[:, _WIN_LO], self.state[:, _WIN_HI] = window
        self.since = np.array(since if since is not None else [0] * n, dtype=np.int64)
        self.rngs: list[np.random.Generator | None] = [None] * n
        self.obs = np.zeros((n, n_obs), dtype=np.float32)
        self.masks = np.zeros((n, scenario.n_locations), dtype=np.int8)
        self._final = np.zeros_like(self.obs)
        self._out_f = np.zeros((n, 2), dtype=np.float64)
        self._out_i = np.zeros((n, 4), dtype=np.int64)
        self._typed = _typed_list([np.random.default_rng(0)])  # a deterministic cell's: never drawn from
        self._key = np.zeros(int(self.tables.key_len), dtype=np.int64)

    def reset(self, seeds: list[int | None] | None = None) -> None:
        """Every cell from the empty state, run to its first request; ``seeds``: each cell's generator seed (None:
        keep its generator, as an env reset without a seed does)."""
        rows = np.arange(len(self.state))
        if not self.deterministic:
            from gymnasium.utils import seeding

            for i in rows:
                seed = None if seeds is None else seeds[i]
                if seed is not None or self.rngs[i] is None:
                    self.rngs[i] = seeding.np_random(seed)[0]
            self._typed = _typed_list(self.rngs)
        _with_generators(_reset_rows, self.state, rows, self.tables.K, self._tb, self._typed, self.obs, self.masks)
        self._check(rows)

    def step(
        self, actions: np.ndarray, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One step of every cell (or of the cells ``rows``; the others keep their state and outputs):
        ``(rewards, elapsed, valid, dropped, terminated, ended, final)``, ``ended`` the cells reset within the step
        (terminated or truncated) and ``final`` their last observations (rows of the others are stale)."""
        acts = np.ascontiguousarray(actions, dtype=np.int64)
        if acts.shape != (len(self.state),):
            raise ValueError(f"actions: expected one per cell, shape ({len(self.state)},), got {acts.shape}")
        idx = np.arange(len(self.state)) if rows is None else rows
        K, tb, f, i = self.tables.K, self._tb, self._out_f, self._out_i
        common = (self.r_bonus, self.r_punish, self.reset_every, self.obs, self.masks, f, i, self._final)
        _with_generators(_step_rows, self.state, idx, self.since, K, tb, self._typed, acts, *common)
        if not self.deterministic:
            self._check(idx)
        return f[:, 0].copy(), f[:, 1].copy(), i[:, 0] > 0, i[:, 1].copy(), i[:, 2] > 0, i[:, 3] > 0, self._final

    def _check(self, rows: np.ndarray) -> None:
        if self.state[rows, _OVERFLOW].any():
            raise RuntimeError(
                f"compiled cells: more pending events than the {int(self.tables.K[_K_NEV_MAX])} room was made for "
                "(breakdowns far more frequent than operations); step this cell with compiled=False"
            )

    # -- what the protocol's runs read ---------------------------------------------------------------------------------
    def time(self) -> np.ndarray:
        return self.state[:, _TIME]

    def finished(self) -> np.ndarray:
        return self.state[:, _FINISHED]

    def deadlocked(self) -> np.ndarray:
        return self.state[:, _DEADLOCK] > 0

    def in_window(self) -> np.ndarray:
        """Products dropped at the sink within the window, so far."""
        return self.state[:, _IN_WIN]

    def drops(self, i: int) -> np.ndarray:
        """The times of cell ``i``'s drops at the sink during its last step."""
        d = int(self.tables.K[_K_DROPS])
        return self.state[i, d : d + self.state[i, _NDROP]]

    def state_key(self, i: int) -> bytes:
        """Cell ``i``'s decision state as :meth:`mpcbench.sim.Cell.state_key` describes it (equal keys: the same
        behaviour from now on, on a deterministic cell)."""
        n = _key(self.state[i], self.tables.K, self._key)
        return self._key[:n].tobytes()

    # -- groups ----------------------------------------------------------------------------------------------------------
    def keep(self, idx: list[int]) -> None:
        """Keep only the cells ``idx``, in that order (each at most once: a cell has one generator)."""
        if len(set(idx)) != len(idx):
            raise ValueError(f"keep: each cell at most once, got {list(idx)}")
        for name in ("state", "since", "obs", "masks", "_final", "_out_f", "_out_i"):
            setattr(self, name, getattr(self, name)[idx].copy())
        self.rngs = [self.rngs[i] for i in idx]
        if not self.deterministic:
            self._typed = _typed_list(self.rngs)

    def rows_state(self, rows: slice) -> bytes:
        """The cells ``rows`` in their present state (plain arrays and generator states, pickled)."""
        rngs = [None if g is None else g.bit_generator.state for g in self.rngs[rows]]
        return pickle.dumps(
            (
                "compiled",
                self.fingerprint,
                self.state[rows].copy(),
                self.since[rows].copy(),
                self.obs[rows].copy(),
                self.masks[rows].copy(),
                rngs,
            )
        )

    def set_rows_state(self, rows: slice, blob: bytes) -> None:
        """Continue the cells ``rows`` from :meth:`rows_state`."""
        saved = pickle.loads(blob)
        if not (isinstance(saved, tuple) and len(saved) == 7 and saved[0] == "compiled"):
            raise ValueError(
                "a saved group of env objects (a training-resume file written before the compiled cells) does not "
                "fit this batch: resume it with the code that wrote it, or train again"
            )
        _, fingerprint, state, since, obs, masks, rngs = saved
        if fingerprint != self.fingerprint or state.shape != self.state[rows].shape:
            raise ValueError("a saved group of another cell, other env options or another group size does not fit")
        self.state[rows], self.since[rows], self.obs[rows], self.masks[rows] = state, since, obs, masks
        for i, st in zip(range(*rows.indices(len(self.state))), rngs, strict=True):
            if st is not None:
                g = np.random.Generator(np.random.PCG64())
                g.bit_generator.state = st
                self.rngs[i] = g
        if not self.deterministic:
            self._typed = _typed_list(self.rngs)


def _with_generators(entry: Callable[..., Any], *args: Any) -> Any:
    """``entry(*args)``, a compiled entry given the typed list of generators. Numba runs Python code to unbox that
    list; a Ctrl-C whose ``KeyboardInterrupt`` is raised there comes out of numba as ``TypeError: can't unbox a
    <class 'numba.typed.typedlist.List'> as a <NULL>``, the interrupt lost (seen in about 1 of 200 interrupts of
    a stepping loop), and the entry has not run. So the signal goes to this process's SIGINT handler again (the
    default one raises ``KeyboardInterrupt``); a handler that does not raise (one that holds Ctrl-C, or ignores
    it) lets the call be made after all."""
    try:
        return entry(*args)
    except TypeError as e:
        if "can't unbox" not in str(e) or "typedlist.List" not in str(e) or "<NULL>" not in str(e):
            raise
    signal.raise_signal(signal.SIGINT)
    return entry(*args)


def _typed_list(rngs: list[np.random.Generator | None]) -> Any:
    """The generators as a numba typed list (each passed to compiled code once, here)."""
    out = List()
    for g in rngs:
        out.append(g if g is not None else np.random.default_rng(0))
    return out
