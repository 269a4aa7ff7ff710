"""The ``dispatch`` agent: a tiny training run, its checkpoint as data, the same weights on a cell of another
size, family training seeds, and its place next to (not inside) the sweep's default controllers."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import pytest
import torch

from mpcbench.action_features import FEATURES_VERSION
from mpcbench.agents import KINDS, load_agent, train
from mpcbench.agents.checkpoint import load_checkpoint
from mpcbench.agents.dispatch import Config, DispatchController, controller_from_checkpoint, family_pool
from mpcbench.bench import evaluate
from mpcbench.cli import main
from mpcbench.controllers import FAMILY_AGENTS, LEARNED, make_controller
from mpcbench.errors import CheckpointError
from mpcbench.scenario import resolve_scenario
from mpcbench.sweep.plan import agent_config_hash, default_controllers

TINY = {"episodes": 2, "n_envs": 2, "rollout": 32, "minibatches": 2}


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dispatch")
    res = train("dispatch", "paper-set-1", 0, out=out, progress=False, bc_decisions=60, bc_epochs=2, **TINY)
    assert res.kind == "dispatch" and res.actions == 2 * 2 * 32 and res.checkpoint is not None
    return Path(res.checkpoint)


def test_checkpoint_is_data_and_round_trips(trained: Path) -> None:
    raw = torch.load(trained, weights_only=True)  # tensors and JSON only
    assert raw["format"] == 3
    ck = load_checkpoint(trained)
    assert ck.kind == "dispatch" and ck.env_options.action_features is True
    assert ck.progress["features_version"] == FEATURES_VERSION
    assert ck.progress["best_rules"]["paper-set-1"][0] in ("fifo", "bottleneck-first", "nearest", "longest-queue")
    assert 0.0 <= ck.progress["bc_agreement"] <= 1.0
    ctrl = load_agent(trained, "paper-set-1", kind="dispatch")
    assert isinstance(ctrl, DispatchController)
    again = controller_from_checkpoint(load_checkpoint(trained))
    a, b = evaluate(ctrl, "paper-set-1"), evaluate(again, "paper-set-1")
    assert a.pph == b.pph and a.runs[0].invalid_actions == 0


def test_another_features_version_is_refused(trained: Path) -> None:
    ck = load_checkpoint(trained)
    old = dataclasses.replace(ck, progress={**ck.progress, "features_version": FEATURES_VERSION + 1})
    with pytest.raises(CheckpointError, match="features version"):
        controller_from_checkpoint(old)


@pytest.mark.parametrize("other", ["line-6-seed0", "line-20-seed0", "paper-set-3"])
def test_same_weights_run_on_a_cell_of_another_size(trained: Path, other: str) -> None:
    sc = resolve_scenario(other)
    assert sc.n_locations != resolve_scenario("paper-set-1").n_locations or other == "paper-set-3"
    ctrl = make_controller(f"dispatch:{trained}", sc)
    res = evaluate(ctrl, sc, horizon_s=7200)
    assert res.runs[0].invalid_actions == 0 and res.pph >= 0.0


def test_family_training_seeds(tmp_path: Path) -> None:
    assert [sc.name for sc in family_pool("line-6", (1, 2))] == ["line-6-seed1", "line-6-seed2"]
    for bad in ((0,), (1000,), ()):
        with pytest.raises(ValueError, match="1..999|at least one"):
            family_pool("line-6", bad)
    argv = ["train", "--agent", "dispatch", "--family", "line-6", "--out", str(tmp_path / "x"), "--quiet"]
    assert main([*argv, "--train-seeds", "1000-1002"]) == 2
    assert main([*argv, "--train-seeds", "0,1"]) == 2
    assert main([*argv, "--train-seeds", "1", "--set", "episodes=1", "--set", "n_envs=2", "--set", "rollout=16"]) == 0
    ck = load_checkpoint(tmp_path / "x" / "checkpoint.pt")
    assert ck.config["family"] == "line-6" and ck.config["train_seeds"] == [1]
    assert ck.progress["pool"] == ["line-6-seed1"]


def test_registered_but_not_trained_per_cell_by_the_sweep() -> None:
    assert "dispatch" in KINDS and "dispatch" in FAMILY_AGENTS and "dispatch" not in LEARNED
    assert "dispatch" not in default_controllers()


def test_keep_best_keeps_the_best_logged_evaluation(tmp_path: Path) -> None:
    """With ``keep_best_every`` the checkpoint holds the weights of the best greedy evaluation on the training
    cell (ties: the earlier), the initial network included, and records which update that was."""
    res = train(
        "dispatch", "paper-set-1", 0, out=tmp_path, progress=False, keep_best_every=1, **{**TINY, "episodes": 1}
    )
    assert [e[0] for e in res.evals] == [0, 2 * 32]  # before the first update and after it
    ck = load_checkpoint(res.checkpoint)
    kept, scores = ck.progress["kept"], [e[1] for e in res.evals]
    assert kept["pph"] == max(scores) == res.pph and kept["last_pph"] == scores[-1]
    assert kept["actions"] == res.evals[scores.index(max(scores))][0] and kept["update"] == kept["actions"] // 64
    assert evaluate(controller_from_checkpoint(ck), "paper-set-1").pph == kept["pph"]
    assert ck.progress["eval_cpu_s"] > 0.0
    with pytest.raises(ValueError, match="family"):
        train("dispatch", None, 0, progress=False, family="line-6", train_seeds=(1,), keep_best_every=1)


def test_keep_best_off_by_default_and_in_the_key() -> None:
    """The option is off by default and, as every field, part of the Config's hash (the records' key)."""
    assert Config().keep_best_every == 0
    blob = json.dumps(dataclasses.asdict(Config()), sort_keys=True, default=str)
    assert "keep_best_every" in blob
    assert agent_config_hash("dispatch") == hashlib.sha256(blob.encode()).hexdigest()[:12]
