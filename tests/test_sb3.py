"""The sb3-contrib MaskablePPO adapter: trains a few hundred steps, then is scored like any agent.

CI installs the extra ``mpcbench[sb3]``, so these run there; without sb3-contrib they are skipped.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sb3_contrib")

from mpcbench.adapters.sb3 import MaskablePPOAgent, make_agent  # noqa: E402
from mpcbench.bench import evaluate  # noqa: E402
from mpcbench.check import check, train_agent  # noqa: E402
from mpcbench.env import ModularProductionEnv  # noqa: E402
from mpcbench.scenario import resolve_scenario  # noqa: E402

BUDGET = 256


@pytest.fixture(scope="module", autouse=True)
def _run_elsewhere(tmp_path_factory: pytest.TempPathFactory):
    """Run from a scratch folder: the optimum's cache of the check stays out of the repo."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path_factory.mktemp("cwd"))
        yield


@pytest.fixture(scope="module")
def trained() -> MaskablePPOAgent:
    sc = resolve_scenario("paper-set-1")
    agent = make_agent(sc, n_envs=2)
    assert train_agent(agent, sc, BUDGET, seed=0) is not None
    return agent


def test_trains_and_is_evaluated_greedily(trained: MaskablePPOAgent) -> None:
    assert trained.model is not None and trained.trained_steps >= BUDGET
    res = evaluate(trained, "paper-set-1")
    (run,) = res.runs  # greedy and deterministic: one run
    assert run.invalid_actions == 0  # the mask reaches the policy
    assert run.actions > 100 and 0 < res.pph <= 72.0 + 1e-9


def test_act_is_deterministic_and_valid(trained: MaskablePPOAgent) -> None:
    env = ModularProductionEnv("paper-set-3")  # another cell of the same shape: the masks differ there
    obs, info = env.reset(seed=0)
    for _ in range(200):
        a = trained.act(obs, info)
        assert a == trained.act(obs, info)
        assert info["action_mask"][a] == 1
        obs, _, terminated, _, info = env.step(a)
        if terminated:
            obs, info = env.reset()


def test_save_and_load(trained: MaskablePPOAgent, tmp_path: Path) -> None:
    path = tmp_path / "model.zip"
    trained.save(path)
    again = MaskablePPOAgent.load(path)
    env = ModularProductionEnv("paper-set-1")
    obs, info = env.reset(seed=0)
    acts = []
    for _ in range(50):
        a = trained.act(obs, info)
        acts.append(a)
        assert again.act(obs, info) == a
        obs, _, _, _, info = env.step(a)
    assert len(set(acts)) > 1


def test_untrained_agent_says_so() -> None:
    with pytest.raises(RuntimeError, match="learn"):
        make_agent("paper-set-1").act(np.zeros(20, dtype=np.float32), {"action_mask": np.ones(6, dtype=np.int8)})


def test_check_trains_and_scores_the_adapter() -> None:
    """``mpcbench check --agent mpcbench.adapters.sb3:make_agent`` in-process, a tiny budget."""
    rep = check(
        "mpcbench.adapters.sb3:make_agent",
        ["paper-set-1"],
        min_ratio=0.05,
        budget=BUDGET,
    )
    (row,) = rep.results
    assert row.status in ("pass", "fail"), row.error
    assert row.trained_steps == BUDGET and row.train_wall_s > 0
    assert row.n_runs == 1 and row.pph is not None and row.pph > 0
    assert row.optimum is not None and row.optimum.pph == 72.0 and row.ratio == row.pph / 72.0


def test_a_quiet_learn_leaves_no_log_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With verbose 0, learning writes nothing: SB3's default logger would make an empty ``SB3-<date>``
    folder in the temporary directory at every ``learn()``."""
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    sc = resolve_scenario("paper-set-1")
    train_agent(make_agent(sc, n_envs=1), sc, 32, seed=0)
    assert not list(tmp_path.glob("SB3-*"))
