"""The scoring protocol of docs/spec.md section 4: every controller is scored the same way.

:func:`evaluate` starts from the empty cell, runs the controller through the
environment for a warm-up of one simulated hour, then counts the products
dropped at the sink at ``3600 <= t < 39600``: PPH = count / 10. Deterministic
controllers on deterministic scenarios run once; stochastic ones over several
evaluation seeds (at least 10 by default), reported as a mean with a 95%
bootstrap confidence interval. A controller that deadlocks the cell scores what
it finished in the window; one that keeps choosing invalid actions is stopped
after ``max_invalid`` of them in a row and scored the same way.

A controller is any object with ``reset(seed)`` and ``act(observation, info)``
(docs/spec.md section 7); ``stochastic = True`` on it asks for several seeds.

Two ways of asking otherwise, for a learned agent (docs/spec.md section 4):

* *sampling* instead of greedy is the controller's own business
  (``mpcbench.agents.load_agent(path, scenario, greedy=False)``, ``stochastic = True``): it runs over
  several evaluation seeds and is reported with its interval and every seed's PPH;
* *from a steady state* (``warmup_controller``): the warm-up is played by another controller.
  Precisely: the cell starts empty; while the simulated time of a decision is below ``warmup_s``
  the warm-up controller decides; the first decision at or after ``warmup_s`` and every later one
  is the controller's (the hand-over, :attr:`RunResult.handover_time`); the products dropped at the
  sink at ``warmup_s <= t < horizon_s`` are counted, PPH = count / window hours. The window is
  placed in simulated time, not at the hand-over, so a move the warm-up controller started before
  ``warmup_s`` may end inside the window. Without a warm-up controller the controller plays its own
  warm-up (the default protocol, unchanged), so a warm-up by the controller itself for
  :data:`WARMUP_S` is the default protocol exactly. :func:`steady_state_window` gives the window of a
  warm-up of any length (the default's 10 hours, after it).
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .env import ModularProductionEnv
from .env_options import EnvOptions
from .scenario import Scenario, resolve_scenario
from .sim import DropTimes

__all__ = [
    "Controller",
    "EvalResult",
    "RunResult",
    "WARMUP_S",
    "HORIZON_S",
    "WINDOW_S",
    "confidence_interval",
    "evaluate",
    "plays_the_same_run_from_every_seed",
    "default_seeds",
    "greedy_means",
    "run_lockstep",
    "run_once",
    "steady_state_window",
]

WARMUP_S = 3600
HORIZON_S = 39600
WINDOW_S = HORIZON_S - WARMUP_S  # the scoring window: 10 simulated hours
WINDOW_H = WINDOW_S / 3600


def steady_state_window(warmup_s: int) -> tuple[int, int]:
    """``(warmup_s, horizon_s)`` of a warm-up of ``warmup_s`` seconds: the default window's length
    (:data:`WINDOW_S`) right after it; ``steady_state_window(WARMUP_S)`` is the default protocol's."""
    if warmup_s < 0:
        raise ValueError(f"warmup_s: expected seconds >= 0, got {warmup_s}")
    return (int(warmup_s), int(warmup_s) + WINDOW_S)


@runtime_checkable
class Controller(Protocol):
    """The controller protocol (docs/spec.md section 7)."""

    def reset(self, seed: int | None) -> None: ...

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> int: ...


@dataclass(frozen=True)
class RunResult:
    """One evaluation run from the empty cell."""

    seed: int | None
    pph: float
    products: int  # dropped at the sink inside the window
    total_products: int  # dropped at the sink over the whole run
    sim_time: int  # simulated seconds at the end of the run
    actions: int
    invalid_actions: int
    deadlock: bool
    deadlock_time: int | None
    stopped_invalid: bool  # stopped after max_invalid invalid actions in a row
    trace: tuple[tuple[int, int, int], ...] | None = None  # (time, agv, action), when asked for
    handover_time: int | None = None  # the controller's first decision after a warm-up controller's play


@dataclass(frozen=True)
class EvalResult:
    """A controller's score on a scenario: PPH, its interval, and what happened."""

    scenario: str
    controller: str
    pph: float
    pph_ci95: tuple[float, float] | None  # None when one deterministic run
    seeds: tuple[int | None, ...]
    runs: tuple[RunResult, ...] = field(repr=False)
    wall_s: float = 0.0
    warmup_controller: str | None = None  # who played the warm-up; None: the controller itself
    window: tuple[int, int] = (WARMUP_S, HORIZON_S)  # the scoring window [start, end) in simulated seconds

    @property
    def deadlock(self) -> bool:
        return any(r.deadlock for r in self.runs)

    @property
    def deadlock_times(self) -> list[int]:
        return [r.deadlock_time for r in self.runs if r.deadlock]

    @property
    def products(self) -> float:
        return float(np.mean([r.products for r in self.runs]))

    @property
    def sim_time(self) -> float:
        return float(np.mean([r.sim_time for r in self.runs]))

    def to_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "controller": self.controller,
            "pph": self.pph,
            "pph_ci95": list(self.pph_ci95) if self.pph_ci95 is not None else None,
            "seeds": list(self.seeds),
            "per_seed_pph": [r.pph for r in self.runs],
            "products": self.products,
            "sim_time": self.sim_time,
            "deadlock": self.deadlock,
            "deadlock_times": self.deadlock_times,
            "invalid_actions": sum(r.invalid_actions for r in self.runs),
            "stopped_invalid": any(r.stopped_invalid for r in self.runs),
            "wall_s": self.wall_s,
            "warmup_controller": self.warmup_controller,
            "warmup_s": self.window[0],
            "window_s": list(self.window),
            "runs": [{k: v for k, v in asdict(r).items() if k != "trace"} for r in self.runs],
        }


def confidence_interval(values: list[float] | np.ndarray, level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """A bootstrap interval of the mean (``scipy.stats.bootstrap``, BCa); a point when all values agree."""
    x = np.asarray(values, dtype=float)
    if len(x) == 0:
        raise ValueError("no values")
    if np.all(x == x[0]):
        return (float(x[0]), float(x[0]))
    if len(x) < 3:
        return (float(x.min()), float(x.max()))
    from scipy import stats  # here, not at the top: its import costs a CLI run about 2 s

    res = stats.bootstrap((x,), np.mean, confidence_level=level, n_resamples=9999, method="BCa", random_state=seed)
    lo, hi = res.confidence_interval
    if not (np.isfinite(lo) and np.isfinite(hi)):
        res = stats.bootstrap(
            (x,), np.mean, confidence_level=level, n_resamples=9999, method="percentile", random_state=seed
        )
        lo, hi = res.confidence_interval
    return (float(lo), float(hi))


def _repeat_end(
    times: list[int], fin: list[int], drops: list[int], s: int, i: int, lo: int, hi: int
) -> tuple[int, int, int, int] | None:
    """A run's end from its repeating decisions ``s .. i-1`` (decision ``i`` is decision ``s`` again), given every
    decision's time and products finished and the drop times so far: ``(actions, time, products, drops in [lo,
    hi))``, or None when a repetition takes no time. Decision ``s + q L + r`` is at time ``times[s + r] + q P`` with
    ``fin[s + r] + q F`` products finished (L decisions, P seconds and F products a repetition); the run ends at the
    first decision at or after ``hi``, and the k-th drop after decision ``s`` repeats every F drops, P seconds
    later."""
    L, P, F = i - s, times[i] - times[s], fin[i] - fin[s]
    if P <= 0:
        return None
    ends = []  # per step of the repetition: (decision index, time, finished) of its first at the horizon
    for r in range(L):
        q = -(-(hi - times[s + r]) // P)
        ends.append((s + q * L + r, times[s + r] + q * P, fin[s + r] + q * F))
    j, t_end, total = min(ends)
    base = fin[s]  # drops 1..base happened before decision s; drop base + 1 + k repeats with k % F
    n = sum(1 for d in drops[:base] if lo <= d < hi)
    if F:
        cycle = drops[base : base + F]
        for k in range(total - base):
            q, r = divmod(k, F)
            if lo <= cycle[r] + q * P < hi:
                n += 1
    return (j, t_end, total, n)


class _Run:
    """One run of the protocol from the empty cell, advanced one decision at a time: :func:`run_once` and
    :func:`run_lockstep` both play through it, so the window, the invalid-action stop and the result are
    counted in one place."""

    def __init__(
        self,
        env: ModularProductionEnv,
        seed: int | None,
        warmup_s: int,
        horizon_s: int,
        max_invalid: int,
        trace: bool,
        repeats: bool = False,
    ) -> None:
        self.env, self.seed, self.warmup_s, self.horizon_s = env, seed, warmup_s, horizon_s
        self.max_invalid, self.trace = max_invalid, trace
        self.obs, self.info = env.reset(seed=seed)
        self.cell = env.cell
        self.drops = DropTimes()
        self.cell.add_observer(self.drops)
        self.actions = self.invalid = self.in_a_row = 0
        self.stopped = self.ended = False
        self.steps: list[tuple[int, int, int]] = []
        self.handover: int | None = None
        # every decision's time and products finished, and the states seen right after a drop (state key ->
        # decision index): a run whose state repeats repeats from there on, and its end is computed (:meth:`_repeat`)
        self.seen: dict[tuple, int] | None = {} if repeats and env.scenario.deterministic and not trace else None
        self.times: list[int] = []
        self.finished: list[int] = []
        self.end: tuple[int, int, int, int] | None = None  # (actions, sim time, products, in window)
        self._look()

    @property
    def done(self) -> bool:
        return self.ended or self.cell.time >= self.horizon_s or self.cell.deadlock

    def _look(self) -> None:
        """Before a decision: note its time and products; right after a drop at the sink, if this state was seen
        before (right after an earlier drop), the run repeats the steps since then forever. Two equal states
        anywhere would do; those right after a drop are few (a key costs about a step) and recur with the
        cycle, unless it drops nothing, and then the run is played."""
        if self.seen is None or self.done or self.invalid:
            return
        cell, i = self.cell, len(self.times)
        self.times.append(cell.time)
        self.finished.append(cell.finished)
        if i and cell.finished == self.finished[i - 1]:
            return
        key = cell.state_key()
        first = self.seen.get(key)
        if first is None:
            self.seen[key] = i
        else:
            self._repeat(first, i)

    def _repeat(self, s: int, i: int) -> None:
        """The run's end from the repeating decisions ``s .. i-1`` (decision ``i`` is decision ``s`` again):
        decision ``s + q L + r`` is at time ``times[s + r] + q P`` with ``finished[s + r] + q F`` products
        finished (L decisions, P seconds and F products a repetition); the run ends at the first decision at or
        after the horizon, and the k-th drop after decision ``s`` repeats every F drops, P seconds later."""
        self.end = _repeat_end(self.times, self.finished, self.drops.times, s, i, self.warmup_s, self.horizon_s)
        if self.end is None:  # decisions that take no time: nothing to extrapolate, the run plays on
            self.seen = None
        else:
            self.ended = True

    def step(self, a: int) -> None:
        if self.trace:
            self.steps.append((self.cell.time, self.cell.requesting, a))
        self.obs, _, terminated, _, self.info = self.env.step(a)
        self.actions += 1
        if self.info["valid"]:
            self.in_a_row = 0
        else:
            self.invalid += 1
            self.in_a_row += 1
            if self.in_a_row >= self.max_invalid:
                self.stopped = self.ended = True
        if terminated:
            self.ended = True
        self._look()

    def result(self) -> RunResult:
        cell = self.cell
        cell.remove_observer(self.drops)
        end = self.end
        if end is None:
            in_window = sum(1 for t in self.drops.times if self.warmup_s <= t < self.horizon_s)
            end = (self.actions, cell.time, cell.finished, in_window)
        return _run_result(
            self.seed,
            end,
            self.invalid,
            cell.time if cell.deadlock else None,
            self.stopped,
            self.horizon_s - self.warmup_s,
            trace=tuple(self.steps) if self.trace else None,
            handover=self.handover,
        )


def _run_result(
    seed: int | None,
    end: tuple[int, int, int, int],
    invalid: int,
    deadlock_time: int | None,
    stopped: bool,
    window_s: int,
    trace: tuple[tuple[int, int, int], ...] | None = None,
    handover: int | None = None,
) -> RunResult:
    """A run's result from its end ``(actions, time, products finished, drops in the window)``: the PPH is the drops
    in the window per hour of it."""
    actions, sim_time, total, in_window = (int(x) for x in end)
    return RunResult(
        seed=seed,
        pph=round(in_window / (window_s / 3600), 6),
        products=in_window,
        total_products=total,
        sim_time=sim_time,
        actions=actions,
        invalid_actions=int(invalid),
        deadlock=deadlock_time is not None,
        deadlock_time=deadlock_time,
        stopped_invalid=bool(stopped),
        trace=trace,
        handover_time=handover,
    )


def run_once(
    controller: Controller,
    env: ModularProductionEnv,
    seed: int | None = None,
    warmup_s: int = WARMUP_S,
    horizon_s: int = HORIZON_S,
    max_invalid: int = 1000,
    trace: bool = False,
    warmup_controller: Controller | None = None,
) -> RunResult:
    """One run of docs/spec.md section 4 from the empty cell; drops counted in ``[warmup_s, horizon_s)``.

    With ``warmup_controller`` it decides while a decision's time is below ``warmup_s``, ``controller``
    from the first decision at or after it on (the module docstring)."""
    lead = None if warmup_controller is controller else warmup_controller
    controller.reset(seed)
    if lead is not None:
        lead.reset(seed)
    run = _Run(env, seed, warmup_s, horizon_s, max_invalid, trace)
    while not run.done:
        if lead is not None and run.cell.time < warmup_s:
            a = int(lead.act(run.obs, run.info))
        else:
            if lead is not None and run.handover is None:
                run.handover = run.cell.time
            a = int(controller.act(run.obs, run.info))
        run.step(a)
    return run.result()


def run_lockstep(
    decide: Callable[[Sequence[Any], Sequence[dict[str, Any]]], Sequence[int]],
    envs: Sequence[ModularProductionEnv],
    seed: int | None | Sequence[int | None] = None,
    warmup_s: int = WARMUP_S,
    horizon_s: int = HORIZON_S,
    max_invalid: int = 1000,
    repeats: bool = False,
) -> list[RunResult]:
    """:func:`run_once` of several greedy (non-sampling) controllers at once, one environment each, their
    decisions asked for together: ``decide(observations, infos)`` returns one action per environment (a batch
    of policies, e.g. the seeds of a training batch, evaluated by one batched forward per step). ``seed``: the
    evaluation seed of every run, or one per environment (a stochastic cell's evaluation seeds, each run with
    its own). An environment whose run has ended keeps its last observation and its action is ignored. Each
    run is the one :func:`run_once` makes with that environment's controller and seed (same steps, same
    result).

    ``repeats``: ``decide`` is a function of each environment's observation and mask alone (a policy without
    memory, e.g. a network's greedy action). On a deterministic cell such a run repeats itself once its decision
    state (:meth:`mpcbench.sim.Cell.state_key`) repeats, so it stops there and its result (the drops in the
    window, its actions, end time and products) is computed from the repeating steps, the same result as
    played to the horizon."""
    seeds = list(seed) if isinstance(seed, Sequence) else [seed] * len(envs)
    if len(seeds) != len(envs):
        raise ValueError(f"seed: expected one per environment ({len(envs)}), got {len(seeds)}")
    runs = [_Run(env, s, warmup_s, horizon_s, max_invalid, False, repeats) for env, s in zip(envs, seeds, strict=True)]
    while not all(r.done for r in runs):
        actions = decide([r.obs for r in runs], [r.info for r in runs])
        for r, a in zip(runs, actions, strict=True):
            if not r.done:
                r.step(int(a))
    return [r.result() for r in runs]


def run_compiled(
    decide: Callable[[np.ndarray, np.ndarray], Sequence[int]],
    scenario: Scenario,
    options: EnvOptions,
    seeds: Sequence[int | None],
    warmup_s: int = WARMUP_S,
    horizon_s: int = HORIZON_S,
    max_invalid: int = 1000,
    repeats: bool = False,
) -> list[RunResult]:
    """:func:`run_lockstep` on the compiled cells (:class:`mpcbench.cell_kernel.CellBatch`, where it
    :func:`~mpcbench.cell_kernel.covers` the cell), one run per seed of ``seeds``: ``decide(observations, masks)``
    gets the batches (every run's row; a finished run's action is ignored). Each run, and its result, is the one
    :func:`run_lockstep` plays with an env of these options (tests/test_cell_kernel.py)."""
    from .cell_kernel import CellBatch  # numba: imported by the processes that step compiled cells

    n = len(seeds)
    probe = ModularProductionEnv(scenario, **options.env_kwargs())
    batch = CellBatch(
        scenario, n, options, probe.observation_space.shape[0], reset_every=-1, window=(warmup_s, horizon_s)
    )
    batch.reset(list(seeds))
    actions, invalid, in_a_row = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    ended, stopped = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    ends: list[tuple[int, int, int, int] | None] = [None] * n
    # repeats (a deterministic cell): every decision's time and products, every drop, and the states right after a
    # drop, as _Run keeps them
    watch = repeats and scenario.deterministic
    seen: list[dict[bytes, int] | None] = [{} if watch else None for _ in range(n)]
    times: list[list[int]] = [[] for _ in range(n)]
    fins: list[list[int]] = [[] for _ in range(n)]
    drops: list[list[int]] = [[] for _ in range(n)]

    def done() -> np.ndarray:
        return ended | (batch.time() >= horizon_s) | batch.deadlocked()

    def look(rows: np.ndarray) -> None:
        t, f = batch.time(), batch.finished()
        for r in rows:
            table = seen[r]
            if table is None or invalid[r]:
                continue
            i = len(times[r])
            times[r].append(int(t[r]))
            fins[r].append(int(f[r]))
            if i and fins[r][i] == fins[r][i - 1]:
                continue
            key = batch.state_key(r)
            first = table.get(key)
            if first is None:
                table[key] = i
                continue
            ends[r] = _repeat_end(times[r], fins[r], drops[r], first, i, warmup_s, horizon_s)
            if ends[r] is None:
                seen[r] = None
            else:
                ended[r] = True

    rows = np.flatnonzero(~done())
    look(rows)
    rows = np.flatnonzero(~done())
    while rows.size:
        acts = np.asarray(decide(batch.obs, batch.masks), dtype=np.int64)
        _, _, valid, dropped, terminated, _, _ = batch.step(acts, rows)
        actions[rows] += 1
        ok = valid[rows]
        in_a_row[rows] = np.where(ok, 0, in_a_row[rows] + 1)
        invalid[rows] += ~ok
        stop = rows[in_a_row[rows] >= max_invalid]
        stopped[stop] = ended[stop] = True
        ended[rows[terminated[rows]]] = True
        if watch:
            for r in rows[dropped[rows] > 0]:
                drops[r].extend(batch.drops(r).tolist())
            look(rows[~done()[rows]])
        rows = np.flatnonzero(~done())
    t, fin, dead, win = batch.time(), batch.finished(), batch.deadlocked(), batch.in_window()
    return [
        _run_result(
            seeds[r],
            ends[r] or (actions[r], t[r], fin[r], win[r]),
            invalid[r],
            int(t[r]) if dead[r] else None,
            stopped[r],
            horizon_s - warmup_s,
        )
        for r in range(n)
    ]


def greedy_means(
    decide: Callable[[Any, np.ndarray], Sequence[int]],
    scenario: Scenario,
    n: int,
    options: EnvOptions,
) -> list[float]:
    """The PPH of ``n`` memoryless greedy policies on ``scenario``, as :func:`evaluate` scores each alone (the
    mean over its evaluation seeds, :func:`default_seeds`), all their runs in lockstep with ``repeats``: on the
    compiled cells (:func:`run_compiled`) where they cover the cell, else in one :func:`run_lockstep`. Run
    ``i * E + e`` is policy ``i`` with evaluation seed ``e`` (E seeds a policy): ``decide(observations, masks)``
    answers for the runs in that order (observations a batch, or a list of dicts with ``action_features``)."""
    from .cell_kernel import covers

    seeds = list(default_seeds(not scenario.deterministic)) * n
    E = len(seeds) // n
    if covers(scenario, options):
        runs = run_compiled(decide, scenario, options, seeds, repeats=True)
    else:
        envs = [ModularProductionEnv(scenario, **options.env_kwargs()) for _ in range(len(seeds))]

        def by_env(obs: Sequence[Any], infos: Sequence[dict[str, Any]]) -> Sequence[int]:
            masks = np.stack([info["action_mask"] for info in infos])
            return decide(obs if isinstance(obs[0], dict) else np.stack(obs), masks)

        runs = run_lockstep(by_env, envs, seeds, repeats=True)
    pphs = [r.pph for r in runs]
    return [float(np.mean(pphs[i * E : (i + 1) * E])) for i in range(n)]


def env_options_of(controller: Controller | None) -> EnvOptions:
    """The observation and mask options a controller declares it plays with (``controller.env_options``, an
    :class:`~mpcbench.env_options.EnvOptions`; a learned agent's are its checkpoint's), else the env's defaults."""
    opts = getattr(controller, "env_options", None)
    if opts is None:
        return EnvOptions()
    if not isinstance(opts, EnvOptions):
        raise TypeError(f"{type(controller).__name__}.env_options: expected an EnvOptions, got {type(opts).__name__}")
    return opts


def plays_the_same_run_from_every_seed(
    controller: Controller, scenario: Scenario, warmup_controller: Controller | None = None
) -> bool:
    """Whether every evaluation seed gives the same run: the scenario is deterministic and neither the controller
    nor the warm-up controller declares ``stochastic`` (docs/spec.md section 7). :func:`evaluate` then runs once."""
    return (
        scenario.deterministic
        and not getattr(controller, "stochastic", False)
        and not getattr(warmup_controller, "stochastic", False)
    )


def default_seeds(stochastic: bool) -> tuple[int, ...]:
    """The evaluation seeds :func:`evaluate` runs when none are given: 0..9 where the runs differ from seed to
    seed (a stochastic cell or controller), else the one run of seed 0."""
    return tuple(range(10)) if stochastic else (0,)


def evaluate(
    controller: Controller,
    scenario: str | Scenario,
    seeds: int | list[int] | None = None,
    *,
    name: str | None = None,
    warmup_s: int = WARMUP_S,
    horizon_s: int = HORIZON_S,
    max_invalid: int = 1000,
    env_options: EnvOptions | None = None,
    trace: bool = False,
    warmup_controller: Controller | None = None,
    warmup_name: str | None = None,
) -> EvalResult:
    """Score ``controller`` on ``scenario`` (docs/spec.md section 4).

    ``seeds``: a list of evaluation seeds, a count (seeds 0..n-1), or None: one run
    when both controller and scenario are deterministic, else 10 seeds.
    ``warmup_controller``: who plays the warm-up ``[0, warmup_s)`` (None: ``controller`` itself, the
    default protocol); :func:`steady_state_window` places a longer warm-up and its window. It plays in
    the controller's environment (its observation options), so it must declare none of its own that
    differ. A stochastic warm-up controller also asks for several seeds.
    """
    if warmup_s < 0 or horizon_s <= warmup_s:
        raise ValueError(f"expected 0 <= warmup_s < horizon_s, got warmup_s={warmup_s}, horizon_s={horizon_s}")
    own_env = env_options_of(controller)
    if warmup_controller is not None and warmup_controller is not controller:
        lead_env = env_options_of(warmup_controller)
        if lead_env != EnvOptions() and lead_env != own_env:
            raise ValueError(
                f"the warm-up controller observes with env options {lead_env.describe()}, the controller with "
                f"{own_env.describe()}: one environment cannot serve both"
            )
    sc = resolve_scenario(scenario)
    stochastic = not plays_the_same_run_from_every_seed(controller, sc, warmup_controller)
    if seeds is None:
        seed_list: list[int | None] = list(default_seeds(stochastic))
    elif isinstance(seeds, int):
        seed_list = list(range(seeds))
    else:
        seed_list = list(seeds)
    # a controller may declare the observation options it was trained with (a PPO checkpoint's env options)
    env = ModularProductionEnv(sc, **(env_options or own_env).env_kwargs())
    t0 = _time.perf_counter()
    runs = tuple(
        run_once(controller, env, s, warmup_s, horizon_s, max_invalid, trace, warmup_controller) for s in seed_list
    )
    wall = _time.perf_counter() - t0
    values = [r.pph for r in runs]
    ci = confidence_interval(values) if len(runs) > 1 else None
    label = name or getattr(controller, "name", None) or type(controller).__name__
    lead = None
    if warmup_controller is not None:
        lead = "self" if warmup_controller is controller else warmup_name or getattr(warmup_controller, "name", None)
        lead = lead or type(warmup_controller).__name__
    return EvalResult(
        sc.name, label, float(np.mean(values)), ci, tuple(seed_list), runs, wall, lead, (warmup_s, horizon_s)
    )
