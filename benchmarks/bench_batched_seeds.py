"""Ten seeds of ``ppo`` on paper-set-2 trained as one batch against the same ten one after another, in one run.

Run: ``taskset -c 0 python -m pytest benchmarks/bench_batched_seeds.py --benchmark-only``. A small budget
(``EPISODES`` updates of 8 x 250 actions per seed, one evaluation at the end) so that the pair runs in a minute or
two; ``experiments/batched_seeds.py`` measures the whole commands at a larger budget, with their outputs committed.
``extra_info["ratio"]`` of the batched test is its median time over the sequential one's (target: <= 0.25 at the
full budget; the figure at this budget includes each run's set-up, a larger share of a short run).
"""

from __future__ import annotations

import pytest

from mpcbench.agents import train, train_seeds

SEEDS = list(range(10))
EPISODES = 3
KW = {"episodes": EPISODES, "eval_every": 0}
_times: dict[str, float] = {}


def _sequential() -> None:
    for s in SEEDS:
        train("ppo", "paper-set-2", s, progress=False, **KW)


def _batched() -> None:
    train_seeds("ppo", "paper-set-2", SEEDS, progress=False, **KW)


@pytest.mark.parametrize("how", ["sequential", "batched"])
def test_ten_seeds(benchmark, how: str) -> None:
    benchmark.pedantic(_batched if how == "batched" else _sequential, rounds=2, iterations=1)
    _times[how] = benchmark.stats.stats.median
    if how == "batched" and "sequential" in _times:
        benchmark.extra_info["ratio"] = _times["batched"] / _times["sequential"]
        print(f"\nbatched / sequential: {_times['batched'] / _times['sequential']:.3f}")
