"""sb3-contrib MaskablePPO on our env against a plain-Python env of the same cell (the SB3 target).

Run: ``python -m pytest benchmarks/bench_sb3_rollout.py --benchmark-only`` (add ``-s`` for the ratio).
Target: ``ModularProductionEnv`` is not slower under MaskablePPO than ``plain_cell_env.PlainCellEnv``, a
hand-written env of the same cell (paper set 2: same observation, actions, masks and rewards step for step).

Each round is ``model.learn(1024)`` with ``n_steps=1024`` on one env in SB3's ``DummyVecEnv``: one rollout
of 1,024 steps and one update (10 epochs), torch on one thread, seed 0, otherwise MaskablePPO's defaults; the
model is built outside the timed part. The update costs the same on both envs (same network, same batches), so
the difference is the env's step and what SB3 does with its returns, above all ``DummyVecEnv``'s ``deepcopy``
of the infos at every step: cheap only because a copy of ``info["view"]`` is the view itself, not a copy of
the cell.
"""

from __future__ import annotations

import statistics
import time

import pytest

pytest.importorskip("sb3_contrib")

import torch  # noqa: E402
from plain_cell_env import PlainCellEnv  # noqa: E402
from sb3_contrib import MaskablePPO  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from mpcbench.env import ModularProductionEnv  # noqa: E402

STEPS = 1024
SCENARIO = "paper-set-2"
_medians: dict[str, tuple[float, float]] = {}  # name -> (wall s, CPU s)


def _model(make_env) -> MaskablePPO:
    torch.set_num_threads(1)
    return MaskablePPO("MlpPolicy", DummyVecEnv([make_env]), n_steps=STEPS, seed=0, device="cpu", verbose=0)


@pytest.fixture(scope="module", autouse=True)
def _warm_up() -> None:
    """One untimed round first: the first run in a process pays torch's start-up costs (about 3 CPU s here,
    then 10% more on the next run), which would otherwise fall on whichever benchmark runs first."""
    _model(PlainCellEnv).learn(STEPS)


def _run(benchmark, name: str, make_env) -> None:
    cpu: list[float] = []

    def learn(model: MaskablePPO) -> None:
        t0 = time.process_time()
        model.learn(STEPS)
        cpu.append(time.process_time() - t0)

    benchmark.group = f"maskable-ppo {SCENARIO}"
    benchmark.pedantic(learn, setup=lambda: ((_model(make_env),), {}), rounds=3, iterations=1)
    wall, cpu_s = benchmark.stats.stats.median, statistics.median(cpu)
    _medians[name] = wall, cpu_s
    benchmark.extra_info["steps_per_s"] = STEPS / wall
    benchmark.extra_info["cpu_s"] = cpu_s  # the process's CPU time: steadier than wall time on a shared machine
    print(f"\n{name}: {wall:.2f} s wall, {cpu_s:.2f} s CPU for {STEPS} steps ({STEPS / wall:,.0f} steps/s)")
    if len(_medians) == 2:
        (w_ours, c_ours), (w_plain, c_plain) = _medians["mpcbench"], _medians["plain"]
        print(f"mpcbench / plain: {w_ours / w_plain:.2f} wall, {c_ours / c_plain:.2f} CPU")


def test_maskable_ppo_plain(benchmark) -> None:
    _run(benchmark, "plain", PlainCellEnv)


def test_maskable_ppo_mpcbench(benchmark) -> None:
    _run(benchmark, "mpcbench", lambda: ModularProductionEnv(SCENARIO))
