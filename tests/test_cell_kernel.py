"""The compiled cells (:mod:`mpcbench.cell_kernel`) against the simulator and the env, step for step.

Random cells (``reference_sim.random_scenario_dict``: re-entrant routes, alternative machines, several AGVs,
caps, zero times, handling times) and the bundled deterministic ones, with every observation and mask option
the kernel covers, played with random actions (invalid ones too, and deadlocks): every observation, mask handed
out, reward, elapsed seconds, products dropped, validity and termination equal the env's. The vector env with
and without the kernel gives the same batches, infos, truncations and final observations, keeps the same
groups and resumes a group from its saved state.
"""

from __future__ import annotations

import itertools
import pickle
import random

import numpy as np
import pytest
from reference_sim import random_scenario_dict

from mpcbench import bench, cell_kernel
from mpcbench.bench import run_compiled, run_lockstep
from mpcbench.cell_kernel import CellBatch, covers
from mpcbench.env import ModularProductionEnv
from mpcbench.env_options import EnvOptions
from mpcbench.scenario import parse_scenario, resolve_scenario
from mpcbench.vector import ModularProductionVectorEnv

NAMES = ("extra_features", "route_features", "ready_first", "least_loaded_drops", "machine_up")
OPTIONS = [EnvOptions(**dict(zip(NAMES, flags, strict=True))) for flags in itertools.product((False, True), repeat=5)]
BUNDLED = [
    "paper-set-1",
    "paper-set-3",
    "flex-alt",
    "mix-2types",
    "line-4m-2agv",
    "reentrant-3m",
    "line-12-seed0",
    "paper-set-1-noise",
    "paper-set-1-breakdowns",
]


def _random_cell(seed: int, dynamics: bool = False):
    """A random cell; with ``dynamics`` lognormal processing noise, breakdowns (exponential or fixed, of every
    machine or of some), or both."""
    rng = random.Random(seed)
    doc = random_scenario_dict(rng, zero_times=seed % 3 == 0)
    if seed % 4 == 1:
        doc["transport"]["load_time"] = rng.randint(0, 3)
        doc["transport"]["unload_time"] = rng.randint(0, 3)
    if dynamics:
        dyn: dict = {}
        if seed % 3 != 2:
            dyn["processing_cv"] = rng.choice([0.1, 0.3, 0.8])
        if seed % 3 != 0:
            names = [m["name"] for m in doc["cell"]["machines"]]
            dyn["breakdowns"] = {"mtbf": rng.choice([20, 60, 200]), "mttr": rng.choice([3, 10, 30])}
            if seed % 2:
                dyn["breakdowns"]["distribution"] = "fixed"
            if seed % 5 == 0:
                dyn["breakdowns"]["machines"] = names[:1]
        doc["dynamics"] = dyn
    return parse_scenario(doc)


def _play(sc, options: EnvOptions, steps: int, seed: int) -> int:
    """Random play of the env and a one-cell batch side by side; the number of deadlocks met."""
    env = ModularProductionEnv(sc, **options.env_kwargs())
    obs, _ = env.reset(seed=seed)
    batch = CellBatch(sc, 1, options, env.observation_space.shape[0], 30.0, -100.0, 0, [0])
    batch.reset([seed])
    rng = np.random.default_rng(seed)
    deadlocks = 0
    for t in range(steps):
        assert np.array_equal(batch.obs[0], obs), (sc.name, options, t)
        assert np.array_equal(batch.masks[0], env.mask), (sc.name, options, t)
        valid = np.flatnonzero(env.mask)
        a = int(rng.choice(valid)) if valid.size and rng.random() < 0.9 else int(rng.integers(-1, sc.n_locations + 1))
        obs, reward, term, elapsed, ok, dropped = env.step_raw(a)
        rewards, el, oks, drops, terms, ended, final = batch.step(np.array([a]))
        assert (rewards[0], el[0], oks[0], drops[0], terms[0]) == (reward, elapsed, ok, dropped, term), (sc.name, t)
        assert ended[0] == term
        if term:
            deadlocks += 1
            assert np.array_equal(final[0], obs)
            obs, _ = env.reset()
    return deadlocks


@pytest.mark.parametrize("cell_seed", range(40))
def test_random_cells_step_for_step(cell_seed: int) -> None:
    sc = _random_cell(cell_seed)
    for options in OPTIONS[cell_seed % 8 :: 8]:
        _play(sc, options, 400, cell_seed)


@pytest.mark.parametrize("cell_seed", range(30))
def test_random_stochastic_cells_step_for_step(cell_seed: int) -> None:
    """Noise and breakdowns: each draw from the cell's generator as the env's simulator draws it."""
    sc = _random_cell(cell_seed, dynamics=True)
    assert not sc.deterministic
    for options in OPTIONS[cell_seed % 8 :: 8]:
        _play(sc, options, 400, cell_seed)


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_cells_step_for_step(name: str) -> None:
    sc = resolve_scenario(name)
    for k, options in enumerate(OPTIONS[::9]):
        _play(sc, options, 1500, k)


def test_deadlocks_are_met_and_reset() -> None:
    """paper-set-3 deadlocks under random play: the kernel terminates and restarts as the env does."""
    assert _play(resolve_scenario("paper-set-3"), EnvOptions(), 3000, 0) > 0


def test_covers_flat_observations_only() -> None:
    assert covers(resolve_scenario("paper-set-2"), EnvOptions(extra_features=True, ready_first=True))
    assert covers(resolve_scenario("paper-set-1-breakdowns"), EnvOptions(machine_up=True))
    assert not covers(resolve_scenario("paper-set-2"), EnvOptions(action_features=True))
    with pytest.raises(ValueError, match="compiled=True"):
        ModularProductionVectorEnv("paper-set-2", 2, compiled=True, action_features=True)


def _vector_pair(name: str, n: int, **kw):
    both = [ModularProductionVectorEnv(name, n, compiled=c, copy=True, **kw) for c in (True, False)]
    assert both[0].kernel is not None and both[1].kernel is None
    return both


def _same_step(a, b, actions) -> None:
    out_a, out_b = a.step(actions), b.step(actions)
    for x, y in zip(out_a[:4], out_b[:4], strict=True):
        assert np.array_equal(x, y)
    ia, ib = out_a[4], out_b[4]
    assert set(ia) == set(ib)
    for key in ia:
        if key == "final_obs":
            assert [r is None for r in ia[key]] == [r is None for r in ib[key]]
            for r, s in zip(ia[key], ib[key], strict=True):
                assert r is None or np.array_equal(r, s)
        else:
            assert np.array_equal(ia[key], ib[key]) and ia[key].dtype == ib[key].dtype, key


@pytest.mark.parametrize("name", ["paper-set-3", "paper-set-1-breakdowns"])
def test_vector_env_compiled_or_not_gives_the_same_batches(name: str) -> None:
    """Groups, staggered truncations every 7 steps, deadlocks, a group dropped, a group saved and restored."""
    opts = {"extra_features": True, "route_features": True, "ready_first": True}
    a, b = _vector_pair(name, 6, reset_every=7, groups=3, **opts)
    oa, ia = a.reset(seed=[3, 1, 4, 1, 5, 9])
    ob, ib = b.reset(seed=[3, 1, 4, 1, 5, 9])
    assert np.array_equal(oa, ob) and np.array_equal(ia["action_mask"], ib["action_mask"])
    assert a.single_observation_space == b.single_observation_space
    rng = np.random.default_rng(0)
    for t in range(300):
        masks = a.action_masks()
        acts = np.array([int(rng.choice(np.flatnonzero(m))) if rng.random() < 0.95 else 0 for m in masks])
        _same_step(a, b, acts)
        if t == 100:
            a.keep_groups([2, 0])
            b.keep_groups([2, 0])
    # group 1 saved and continued in a fresh batch: the same steps as in the batch it was saved from
    saved = a.group_state(1)
    fresh = ModularProductionVectorEnv(name, 4, compiled=True, reset_every=7, groups=2, **opts)
    fresh.reset(seed=1)
    fresh.set_group_state(1, saved)
    for _ in range(30):
        acts = np.array([int(np.flatnonzero(m)[0]) for m in a.action_masks()])
        ra, rf = a.step(acts), fresh.step(acts)
        assert np.array_equal(ra[0][2:], rf[0][2:]) and np.array_equal(ra[1][2:], rf[1][2:])
        assert np.array_equal(ra[4]["action_mask"][2:], rf[4]["action_mask"][2:])


def test_a_saved_group_of_the_other_kind_is_refused() -> None:
    a, b = _vector_pair("paper-set-2", 2)
    a.reset(seed=0)
    b.reset(seed=0)
    with pytest.raises(ValueError, match="does not fit"):
        a.set_group_state(0, b.group_state(0))
    with pytest.raises(ValueError, match="does not fit"):
        b.set_group_state(0, a.group_state(0))
    assert pickle.loads(a.group_state(0))[0] == "compiled"


def _linear_greedy(sc, options: EnvOptions, seed: int):
    """A random linear greedy policy of the observation, masked: for the compiled runs and for the env's."""
    probe = ModularProductionEnv(sc, **options.env_kwargs())
    weights = np.random.default_rng(seed).normal(size=(probe.observation_space.shape[0], sc.n_locations))

    def on_batches(obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        return np.argmax(np.where(masks > 0, obs.astype(np.float64) @ weights, -np.inf), axis=-1)

    def on_envs(obs, infos) -> np.ndarray:
        return on_batches(np.stack(obs), np.stack([i["action_mask"] for i in infos]))

    return on_batches, on_envs


@pytest.mark.parametrize("cell_seed", range(24))
def test_compiled_runs_score_as_the_envs_runs(cell_seed: int) -> None:
    """run_compiled against run_lockstep, field by field, with and without repeats, on random deterministic and
    stochastic cells, several evaluation seeds, windows cut anywhere."""
    sc = _random_cell(cell_seed, dynamics=cell_seed % 2 == 1)
    options = OPTIONS[(7 * cell_seed) % len(OPTIONS)]
    on_batches, on_envs = _linear_greedy(sc, options, cell_seed)
    seeds = [0, 1, 2] if cell_seed % 2 else [0]
    warmup, horizon = [(0, 600), (300, 2000), (1234, 1235), (3600, 39600)][cell_seed % 4]
    for repeats in (False, True):
        envs = [ModularProductionEnv(sc, **options.env_kwargs()) for _ in seeds]
        want = run_lockstep(on_envs, envs, seeds, warmup, horizon, repeats=repeats)
        got = run_compiled(on_batches, sc, options, seeds, warmup, horizon, repeats=repeats)
        assert got == want, (cell_seed, repeats)


def test_compiled_runs_stop_invalid_and_deadlock_as_the_envs() -> None:
    """paper-set-3 deadlocks under the lowest valid location; always location 0 (invalid once the source is
    claimed) stops on max_invalid."""
    sc = resolve_scenario("paper-set-3")
    lowest = (
        lambda obs, masks: np.argmax(masks > 0, axis=-1),
        lambda obs, infos: [int(np.argmax(i["action_mask"])) for i in infos],
    )
    zero = (lambda obs, masks: np.zeros(len(masks), dtype=np.int64), lambda obs, infos: [0] * len(infos))
    for on_batches, on_envs in (lowest, zero):
        want = run_lockstep(on_envs, [ModularProductionEnv(sc)], 0, max_invalid=50)
        got = run_compiled(on_batches, sc, EnvOptions(), [0], max_invalid=50)
        assert got == want
        assert got[0].deadlock or got[0].stopped_invalid
    assert got[0].stopped_invalid


def test_greedy_means_on_compiled_cells_and_on_envs_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    """The trainers' evaluation: the compiled path and the env path give each policy the same mean."""
    for name in ("paper-set-2", "paper-set-1-noise"):
        sc = resolve_scenario(name)
        options = EnvOptions(extra_features=True)
        on_batches, _ = _linear_greedy(sc, options, 5)
        compiled = bench.greedy_means(on_batches, sc, 2, options)
        with monkeypatch.context() as m:
            m.setattr(cell_kernel, "covers", lambda *a: False)
            by_env = bench.greedy_means(on_batches, sc, 2, options)
        assert compiled == by_env


def _breakdown_heavy_cell(seed: int):
    """Long operations and frequent breakdowns, so that stale finishes pile up (several failures during one
    operation), with zero-second operations now and then."""
    rng = random.Random(seed)
    doc = random_scenario_dict(rng, zero_times=seed % 2 == 0)
    for prod in doc["products"]:
        for op in prod["ops"]:
            op["time"] = 0 if op["time"] == 0 else rng.choice([100, 200, 1000])
    names = [m["name"] for m in doc["cell"]["machines"]]
    doc["dynamics"] = {"breakdowns": {"mtbf": rng.choice([10, 20, 40]), "mttr": rng.choice([1, 3, 5])}}
    if seed % 3 == 0:
        doc["dynamics"]["breakdowns"]["distribution"] = "fixed"
    if seed % 4 == 0:
        doc["dynamics"]["breakdowns"]["machines"] = names[:1]
    if seed % 5 == 0:
        doc["dynamics"]["processing_cv"] = 0.5
    return parse_scenario(doc)


@pytest.mark.parametrize("cell_seed", range(16))
def test_breakdown_heavy_cells_step_for_step(cell_seed: int) -> None:
    """Many failures during one operation (stale finishes): the same steps, deadlock times included, and runs of
    the protocol scored as the env's."""
    sc = _breakdown_heavy_cell(cell_seed)
    _play(sc, OPTIONS[cell_seed % len(OPTIONS)], 600, cell_seed)
    on_batches, on_envs = _linear_greedy(sc, EnvOptions(), cell_seed)
    envs = [ModularProductionEnv(sc) for _ in range(3)]
    want = run_lockstep(on_envs, envs, [0, 1, 2], 600, 6000)
    assert run_compiled(on_batches, sc, EnvOptions(), [0, 1, 2], 600, 6000) == want


def test_state_keys_split_states_as_the_simulators_do() -> None:
    """Along random plays of random deterministic cells, two states have equal compiled keys exactly when their
    Cell.state_key are equal."""
    repeats = 0
    for cell_seed in range(12):
        sc = _random_cell(cell_seed)
        env = ModularProductionEnv(sc)
        env.reset(seed=0)
        batch = CellBatch(sc, 1, EnvOptions(), env.observation_space.shape[0], reset_every=-1)
        batch.reset([0])
        rng = np.random.default_rng(cell_seed)
        by_cell: dict[tuple, bytes] = {}
        by_kernel: dict[bytes, tuple] = {}
        for _ in range(800):
            key, kkey = env.cell.state_key(), batch.state_key(0)
            repeats += key in by_cell
            assert by_cell.setdefault(key, kkey) == kkey
            assert by_kernel.setdefault(kkey, key) == key
            valid = np.flatnonzero(env.mask)
            if not valid.size:
                break
            a = int(valid[rng.integers(valid.size)]) if rng.random() < 0.5 else int(valid[0])
            env.step_raw(a)
            batch.step(np.array([a]))
    assert repeats > 100  # the plays revisit states: equal keys are compared, not only distinct ones


def test_compiled_runs_with_repeats_stop_early(monkeypatch: pytest.MonkeyPatch) -> None:
    """paper-set-2, the lowest valid location every time: with repeats the compiled run stops within a few hundred
    decisions and scores as the run played to the horizon."""
    steps = {True: 0, False: 0}
    inner = CellBatch.step
    sc = resolve_scenario("paper-set-2")
    results = {}
    for repeats in (False, True):

        def counted(self, actions, rows=None, _r=repeats):
            steps[_r] += 1
            return inner(self, actions, rows)

        monkeypatch.setattr(CellBatch, "step", counted)
        results[repeats] = run_compiled(lambda o, m: np.argmax(m > 0, axis=-1), sc, EnvOptions(), [0], repeats=repeats)
    assert results[True] == results[False] and results[True][0].pph > 0
    assert steps[True] < steps[False] // 4


def test_a_saved_stochastic_group_continues_with_its_generators() -> None:
    """A breakdown-heavy cell: a group saved after 50 steps and restored into a batch seeded otherwise plays the
    next 40 steps (rewards, terminations, truncations, final observations) as the batch it was saved from; without
    the restore it does not."""
    sc = _breakdown_heavy_cell(1)
    a = ModularProductionVectorEnv(sc, 4, compiled=True, reset_every=9, groups=2)
    a.reset(seed=[11, 12, 13, 14])
    pick = np.random.default_rng(0)

    def acts(masks: np.ndarray) -> np.ndarray:
        return np.array([int(pick.choice(np.flatnonzero(m))) for m in masks])

    for _ in range(50):
        a.step(acts(a.masks))
    saved = a.group_state(1)
    plan = []
    outputs = []
    for _ in range(40):
        x = acts(a.masks)
        plan.append(x)
        obs, r, term, trunc, info = a.step(x)
        outputs.append((obs[2:].copy(), r[2:], term[2:], trunc[2:], [f for f in info.get("final_obs", [None] * 4)[2:]]))

    def replay(restore: bool) -> bool:
        b = ModularProductionVectorEnv(sc, 4, compiled=True, reset_every=9, groups=2)
        b.reset(seed=[21, 22, 23, 24])
        if restore:
            b.set_group_state(1, saved)
        same = True
        for x, (obs, r, term, trunc, final) in zip(plan, outputs, strict=True):
            o2, r2, t2, tr2, info2 = b.step(x)
            f2 = info2.get("final_obs", [None] * 4)[2:]
            same &= np.array_equal(obs, o2[2:]) and np.array_equal(r, r2[2:])
            same &= np.array_equal(term, t2[2:]) and np.array_equal(trunc, tr2[2:])
            same &= all(
                (u is None) == (v is None) and (u is None or np.array_equal(u, v))
                for u, v in zip(final, f2, strict=True)
            )
        return same

    assert replay(True)
    assert not replay(False)


def test_a_ctrl_c_that_numba_turns_into_an_unboxing_error_reaches_the_sigint_handler_again():
    # measured with a timer raising KeyboardInterrupt every 20-120 us while stepping a stochastic cell: about 1 in 200
    # interrupts came out of the compiled step as this TypeError, the KeyboardInterrupt lost
    import signal

    from mpcbench.cell_kernel import _with_generators

    calls = []

    def entry(x):
        calls.append(x)
        if len(calls) == 1:
            raise TypeError("can't unbox a <class 'numba.typed.typedlist.List'> as a <NULL>")
        return x + 1

    with pytest.raises(KeyboardInterrupt):  # the default handler (conftest): Ctrl-C stops the caller, the entry not run
        _with_generators(entry, 1)
    assert calls == [1]
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: held.append(signum))
    try:
        calls.clear()
        assert _with_generators(entry, 1) == 2  # a handler that holds Ctrl-C: it has it, and the call is made
    finally:
        signal.signal(signal.SIGINT, previous)
    assert held == [signal.SIGINT] and calls == [1, 1]

    def wrong(x):
        raise TypeError("can't unbox array(float64, 1d, C) as array(int64, 1d, C)")

    with pytest.raises(TypeError):  # any other type error is what it is
        _with_generators(wrong, 1)
