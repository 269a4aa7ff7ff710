"""A *windowed* best-known reference (docs/spec.md section 5, "Cells too large to prove").

Where no certified cycle meets a valid bound, the suite may report the section-4 PPH of a stored,
replayable play from the empty cell: the deterministic simulator makes the play (the action sequence)
its own certificate. :func:`windowed_search` looks for such a play; the play's file format and its replay
through the scoring protocol are :mod:`mpcbench.baselines.optimum.play`, the policy space of step 2
:mod:`mpcbench.baselines.optimum.linear_policy`.

The search (deterministic: its budget counts simulated decisions, never wall time)
-------------------------------------------------------------------------------
1. **The classical rules** (fifo, bottleneck-first, nearest, longest-queue) are played; their plays are
   candidates, so the reference is never below any of them.
2. **Linear dispatching policies** (:class:`~mpcbench.baselines.optimum.linear_policy.LinearPolicy`): a state-only (clock-free) score ``w . f`` over
   features of each valid action (pickups: ready or not, request age or wait, travel, queue, the
   bottleneck's feed and unblocking, the product's remaining work, its next machine's load and backlog,
   ...; drops: the machine's load, backlog, travel, ...), the valid action with the largest score taken
   (ties in location order). Weight vectors that reproduce each classical rule exactly (lexicographic
   weights, :func:`~mpcbench.baselines.optimum.linear_policy.rule_weights`) seed a (1+lambda) evolution strategy over the weights (a weight is
   ``sign * 10**level``: mutations move levels, flip or switch off signs, switch features on), each
   candidate scored by its windowed PPH.
3. **Lookahead (policy improvement)** on the best policy so far: at a decision with more than one valid
   action, each valid action is tried, followed by the policy itself for a short horizon (half a mean
   operation time of simulated seconds, ``look_ops``), and the action whose continuation does the most
   processing work before the horizon ends is taken (ties: the policy's own action; a deadlock counts
   least). A deterministic allowance of simulated decisions per decision (its share of the budget spread
   over the play) says where it looks ahead; elsewhere the policy plays. The processing work done is a
   dense signal where a window count is not: the long-run rate is the machines' work rate over the work
   of a product. Its play is a candidate like any other.
4. **Play improvement** on top of the best play: at a random decision, take another valid action, or
   switch from there to another policy of a pool (the rules, the best linear policies), continue with the
   policy in force to the end of the window, and keep the new play when its windowed PPH is not lower.
   States along the best play are check-pointed (:meth:`~mpcbench.sim.Cell.clone`), so a try simulates
   only the suffix from its decision.

``budget`` is in *play equivalents*: the search simulates at most ``budget`` times the number of
decisions of the fifo play (decisions replayed from a checkpoint included), so the result depends on
the scenario, the budget and the seed only.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from mpcbench.baselines import rules as R

from mpcbench.bench import HORIZON_S, WARMUP_S
from mpcbench.scenario import Scenario, resolve_scenario
from mpcbench.sim import Cell, CellObserver, CellView

from .linear_policy import DROP_FEATURES, PICK_FEATURES, RULE_ORDER, LinearPolicy, rule_weights
from .play import StoredPlay

__all__ = ["DEFAULT_BUDGET", "SEARCH_VERSION", "WindowedResult", "stored_search", "windowed_search"]

DEFAULT_BUDGET = 120  # play equivalents (see the module docstring)
SEARCH_VERSION = 2  # bump when the search can give another play for the same cell, budget and seed
WINDOW_H = (HORIZON_S - WARMUP_S) / 3600
_CKPT_EVERY = 250  # decisions between two checkpoints of the best play

Policy = Callable[[CellView, Sequence[int]], int]  # called only when more than one action is valid


# --------------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class WindowedResult:
    """The best play found: its windowed PPH, the whole play from the empty cell, where it came from."""

    scenario: str
    pph: float
    actions: tuple[int, ...]  # every decision from the empty cell until t >= 39600 (or a deadlock)
    source: str  # which policy / search produced it
    evaluations: int  # plays and play suffixes simulated
    decisions: int  # simulated decisions, replays from checkpoints included (the budget's unit)
    runtime_s: float  # CPU seconds of the search (informative only; the result does not depend on it)
    budget: int = DEFAULT_BUDGET
    seed: int = 0
    rule_pph: tuple[tuple[str, float], ...] = ()  # the classical rules' windowed PPH
    linear_pph: float = 0.0  # the best linear policy's windowed PPH (before play improvement)
    lookahead_pph: float = 0.0  # the lookahead play's windowed PPH (0: none played)
    #: the best linear policy's flat weights (:meth:`.LinearPolicy.from_weights`; at the start the best rule's): what
    #: a search of one's own can start from. Not stored with a play (empty from :func:`stored_search`), so not compared.
    linear_weights: tuple[float, ...] = field(default=(), compare=False)

    @property
    def best_rule(self) -> tuple[str, float]:
        """The rule with the highest windowed PPH; on a tie the first in :data:`~mpcbench.baselines.optimum.linear_policy.RULE_ORDER`."""
        return max(self.rule_pph, key=lambda x: x[1])

    @property
    def search_version(self) -> int:
        """The version of the search that gives this result (:data:`SEARCH_VERSION`), stored with its play."""
        return SEARCH_VERSION


class _WindowCounter(CellObserver):
    """Products dropped at the sink inside the scoring window."""

    def __init__(self, n: int = 0) -> None:
        self.n = n

    def reached_sink(self, time: int, agv: int) -> None:
        if WARMUP_S <= time < HORIZON_S:
            self.n += 1


class _WorkMeter(CellObserver):
    """Processing seconds done before ``t_end`` by the operations started while it watches: the lookahead's
    measure of progress (the long-run rate is the machines' work rate over the work of a product)."""

    def __init__(self, t_end: int) -> None:
        self.t_end = t_end
        self.work = 0

    def op_started(self, time: int, machine: int, finish: int) -> None:
        if time < self.t_end:
            self.work += min(finish, self.t_end) - time


def _pph(count: int) -> float:
    return round(count / WINDOW_H, 6)  # exactly as mpcbench.bench.run_once rounds it


def stored_search(play: StoredPlay, budget: int, seed: int) -> WindowedResult | None:
    """The :class:`WindowedResult` a stored play records, when it is what :func:`windowed_search` gives for
    ``budget`` and ``seed`` with this version of the search (the search is deterministic, so a play stored
    for them is its result); None otherwise. ``runtime_s``, ``linear_pph``, ``lookahead_pph`` and
    ``linear_weights`` are not stored (0, or empty)."""
    m = play.meta
    if m.get("budget") != budget or m.get("seed") != seed or m.get("search_version", 1) != SEARCH_VERSION:
        return None
    return WindowedResult(
        play.scenario,
        play.pph,
        play.actions,
        play.source,
        int(m["evaluations"]),
        int(m["decisions"]),
        0.0,
        budget,
        seed,
        _in_rule_order(m["rule_pph"]),
    )


def _in_rule_order(rule_pph: dict[str, Any]) -> tuple[tuple[str, float], ...]:
    """A stored play's rule values (JSON keeps them in key order) in the order the search plays the rules, so
    that the result, ``best_rule`` on a tie included, is the search's."""
    rank = {name: i for i, name in enumerate(RULE_ORDER)}
    items = sorted(rule_pph.items(), key=lambda kv: (rank.get(kv[0], len(rank)), kv[0]))
    return tuple((str(k), float(v)) for k, v in items)


def _rule_policies(sc: Scenario) -> list[tuple[str, Policy]]:
    b = R.bottleneck(sc)
    policies: dict[str, Policy] = {
        "fifo": R.choose_fifo,
        "bottleneck-first": lambda v, m: R.choose_bottleneck_first(v, m, b),
        "nearest": R.choose_nearest,
        "longest-queue": R.choose_longest_queue,
    }
    return [(name, policies[name]) for name in RULE_ORDER]


# --------------------------------------------------------------------------------------------------
# Plays
# --------------------------------------------------------------------------------------------------
@dataclass
class _Play:
    """A play with checkpoints: ``ckpts[j]`` is the cell (and the window count) at decision ``j * K``."""

    count: int
    actions: list[int]
    multi: list[int]  # decisions with more than one valid action
    policy_at: list[tuple[int, int]]  # (first decision, policy id) segments: who plays from there
    ckpts: list[tuple[Cell, int]]
    source: str

    @property
    def pph(self) -> float:
        return _pph(self.count)


class _Search:
    def __init__(self, sc: Scenario, max_decisions: int | None) -> None:
        self.sc = sc
        self.max_decisions = max_decisions
        self.decisions = 0
        self.evaluations = 0
        self.policies: list[Policy] = []
        self.policy_names: list[str] = []

    def add_policy(self, name: str, pol: Policy) -> int:
        self.policies.append(pol)
        self.policy_names.append(name)
        return len(self.policies) - 1

    @property
    def left(self) -> int:
        return math.inf if self.max_decisions is None else self.max_decisions - self.decisions

    def _run(
        self,
        cell: Cell,
        count: int,
        acts: list[int],
        multi: list[int],
        segs: list[tuple[int, int]],
        ckpts: list[tuple[Cell, int]],
        forced: int | None = None,
        look: tuple[int, float] | None = None,
    ) -> int:
        """Play from ``cell`` (at decision ``len(acts)``) to the end of the window; the policy in force is
        the last segment's; ``forced``: the first action. ``look``: (horizon s, decisions allowed per
        decision): a lookahead (:meth:`_lookahead`) at each decision with more than one valid action while
        the allowance lasts (it accrues per decision, so the lookaheads spread over the play). Returns the
        window count."""
        counter = _WindowCounter(count)
        cell.add_observer(counter)
        pol = self.policies[segs[-1][1]]
        view = cell.view
        n = 0
        credit = 0.0
        while cell.time < HORIZON_S and not cell.deadlock:
            i = len(acts)
            if i % _CKPT_EVERY == 0 and len(ckpts) == i // _CKPT_EVERY:
                ckpts.append((cell.clone(), counter.n))
            mask = cell.mask
            if forced is not None:
                a, forced = forced, None
                multi.append(i)
            else:
                nv = sum(mask)
                if nv == 1:
                    a = mask.index(1)
                else:
                    a = int(pol(view, mask))
                    if not (0 <= a < len(mask)) or not mask[a]:
                        a = mask.index(1)
                    if look is not None:
                        credit += look[1]
                        if credit >= 0 and self.left - n > 0:
                            a, cost = self._lookahead(cell, pol, a, look[0])
                            credit -= cost
                            n += cost
                    multi.append(i)
            acts.append(a)
            cell.advance(a)
            n += 1
        cell.remove_observer(counter)
        self.decisions += n
        self.evaluations += 1
        return counter.n

    def _lookahead(self, cell: Cell, pol: Policy, base: int, horizon: int) -> tuple[int, int]:
        """One step of policy improvement: each valid action, then ``pol`` until ``horizon`` simulated
        seconds from now; the action whose continuation does the most processing work before then (a
        deadlock: the least), ties to ``pol``'s own ``base``. Returns (action, decisions simulated)."""
        mask = cell.mask
        t_end = cell.time + horizon
        best_a, best_v, cost = base, -math.inf, 0
        for x in [base] + [j for j, v in enumerate(mask) if v and j != base]:
            c = cell.clone()
            meter = _WorkMeter(t_end)
            c.add_observer(meter)
            c.advance(x)
            cost += 1
            cv = c.view
            while c.time < t_end and not c.deadlock:
                m = c.mask
                y = m.index(1) if sum(m) == 1 else int(pol(cv, m))
                c.advance(y if 0 <= y < len(m) and m[y] else m.index(1))
                cost += 1
            v = -1.0 if c.deadlock else float(meter.work)
            if v > best_v:
                best_a, best_v = x, v
        return best_a, cost

    def play(self, pid: int, source: str, look: tuple[int, float] | None = None) -> _Play:
        acts: list[int] = []
        multi: list[int] = []
        segs = [(0, pid)]
        ckpts: list[tuple[Cell, int]] = []
        count = self._run(Cell(self.sc), 0, acts, multi, segs, ckpts, look=look)
        return _Play(count, acts, multi, segs, ckpts, source)

    def branch(
        self, base: _Play, i: int, pick: Callable[[Cell, int], int | None] | None, pid: int | None
    ) -> _Play | None:
        """``base`` up to decision ``i``, then from ``i``: the action ``pick(cell, base action)`` (None: no
        play) with the policy in force continuing, or policy ``pid`` from ``i`` on."""
        j = i // _CKPT_EVERY
        cell0, count = base.ckpts[j]
        cell = cell0.clone()
        counter = _WindowCounter(count)
        cell.add_observer(counter)
        for a in base.actions[j * _CKPT_EVERY : i]:
            cell.advance(a)
        cell.remove_observer(counter)
        self.decisions += i - j * _CKPT_EVERY
        forced = None
        if pick is not None:
            forced = pick(cell, base.actions[i])
            if forced is None:
                return None
        segs = [s for s in base.policy_at if s[0] <= i]
        if pid is not None:
            segs = [s for s in segs if s[0] < i] + [(i, pid)]
        multi = [d for d in base.multi if d < i]
        acts = base.actions[:i]
        ckpts = base.ckpts[: j + 1]
        n = self._run(cell, counter.n, acts, multi, segs, ckpts, forced=forced)
        return _Play(n, acts, multi, segs, ckpts, base.source)


def _mutate(rng: random.Random, w: list[float], bias_share: float) -> list[float]:
    """One to three changes to a weight vector ``sign * 10**level``: a level moved, a sign flipped, a
    weight switched off or on (a feature weight, or with probability ``bias_share`` a location bias)."""
    w = list(w)
    nf = len(PICK_FEATURES) + len(DROP_FEATURES)
    for _ in range(rng.choice((1, 1, 2, 3))):
        i = rng.randrange(nf, len(w)) if (len(w) > nf and rng.random() < bias_share) else rng.randrange(nf)
        x = w[i]
        u = rng.random()
        if x == 0.0:
            w[i] = rng.choice((-1.0, 1.0)) * 10 ** rng.uniform(-1.0, 13.0)
        elif u < 0.6:
            w[i] = x * 10 ** rng.gauss(0.0, 1.0)
        elif u < 0.8:
            w[i] = -x
        else:
            w[i] = 0.0
    return w


def windowed_search(
    scenario: Scenario | str,
    budget: int = DEFAULT_BUDGET,
    seed: int = 0,
    *,
    es_share: float = 0.6,
    look_share: float = 0.33,
    look_ops: float = 0.5,
    lam: int = 6,
    switch_share: float = 0.5,
    bias_share: float = 0.3,
    tail_share: float = 0.7,
) -> WindowedResult:
    """The best windowed play found within ``budget`` play equivalents (module docstring).

    Deterministic for a scenario, ``budget`` and ``seed``. ``es_share``: the share of the budget for the
    weight search; ``look_share``: the share for the lookahead play; the rest (and what the lookahead leaves)
    goes to play improvement. ``look_ops``: the lookahead's horizon in mean operation times of the cell.
    ``lam``: mutants per generation of the (1+lambda)
    strategy. ``switch_share``: the share of play-improvement tries that switch policy (the others
    deviate by one action). ``bias_share``: the share of mutations that change a location bias.
    ``tail_share``: the share of play-improvement tries made in the last 15% of the play's decisions
    (cheap: only the suffix is simulated), the others anywhere."""
    t_cpu = time.process_time()
    sc = resolve_scenario(scenario)
    if not sc.deterministic:
        raise ValueError(f"{sc.name}: a windowed reference needs a deterministic scenario")
    rng = random.Random(seed)
    S = _Search(sc, None)
    rules = _rule_policies(sc)
    plays: list[_Play] = []
    rule_pph = []
    for name, pol in rules:
        p = S.play(S.add_policy(name, pol), f"rule {name}")
        plays.append(p)
        rule_pph.append((name, p.pph))
    unit = len(plays[0].actions)  # decisions of the fifo play: one play equivalent
    S.max_decisions = max(budget, 4) * unit
    best = max(plays, key=lambda p: p.count)  # ties: the first rule in the list

    # 2. (1+lambda) over linear weights, seeded by the rules' weight vectors
    es_end = int(S.max_decisions * es_share)
    seeds = [(name, rule_weights(name)) for name, _ in rules]
    parent: tuple[list[float], int] | None = None
    pool: list[tuple[int, int]] = []  # (count, policy id) of linear policies worth a switch
    # the linear seeds reproduce the rules: their plays are the rules' (not simulated twice)
    for (_name, (wp, wd)), p in zip(seeds, plays, strict=True):
        if parent is None or p.count > parent[1]:
            parent = ([*wp, *wd, *([0.0] * (2 * sc.n_machines + 1))], p.count)
    gen = 0
    best_linear = best.count
    best_linear_w = parent[0]
    while S.decisions < es_end and S.left > 0:
        gen += 1
        kids = []
        for _ in range(lam):
            if S.decisions >= es_end:
                break
            w = _mutate(rng, parent[0], bias_share)
            pid = S.add_policy(f"linear#{gen}", LinearPolicy.from_weights(sc, w))
            p = S.play(pid, f"linear policy (1+{lam}) generation {gen}")
            kids.append((p.count, w, pid, p))
        if not kids:
            break
        c, w, pid, p = max(kids, key=lambda k: k[0])
        if c >= parent[1]:
            parent = (w, c)
        if c > best.count:
            best = p
        if c > best_linear:
            best_linear, best_linear_w = c, w
        pool.append((c, pid))
    pool.sort(key=lambda x: -x[0])
    switch_ids = list(range(len(rules))) + [pid for _, pid in pool[:4]]
    look_pph = 0.0

    # 3. policy improvement: the best policy so far with a lookahead at its decisions
    if look_share > 0 and S.left > 0 and best.multi:
        base_pid = best.policy_at[0][1]
        ops = [op.time for p in sc.products for op in p.ops]
        horizon = max(1, round(look_ops * sum(ops) / len(ops)))
        allowance = look_share * S.max_decisions / len(best.multi)
        p = S.play(base_pid, f"lookahead on {S.policy_names[base_pid]}", look=(horizon, allowance))
        look_pph = p.pph
        if p.count > best.count:
            best = p
    es_source = best.source

    # 3. play improvement: deviations and policy switches along the best play
    def deviate(cell: Cell, current: int) -> int | None:
        alts = [a for a, v in enumerate(cell.mask) if v and a != current]
        return rng.choice(alts) if alts else None

    moves = 0
    while S.left > 0 and best.multi:
        multi = best.multi
        if rng.random() < tail_share:
            multi = multi[int(len(multi) * 0.85) :] or multi
        i = rng.choice(multi)
        in_force = [s for s in best.policy_at if s[0] <= i][-1][1]
        if rng.random() < switch_share and len(switch_ids) > 1:
            pid = rng.choice([q for q in switch_ids if q != in_force])
            new = S.branch(best, i, None, pid)
        else:
            new = S.branch(best, i, deviate, None)
        if new is not None and new.count >= best.count:
            if new.count > best.count:
                moves += 1
            new.source = es_source + (f" + {moves} improving play moves" if moves else "")
            best = new
    rt = time.process_time() - t_cpu
    return WindowedResult(
        sc.name,
        best.pph,
        tuple(best.actions),
        best.source,
        S.evaluations,
        S.decisions,
        round(rt, 3),
        budget,
        seed,
        tuple(rule_pph),
        _pph(best_linear),
        look_pph,
        tuple(best_linear_w),
    )
