"""Checkpoints are data: a file that carries code is refused before any of it runs; the older formats (2: data with
the env options as keyword arguments; 1: a pickle) are refused with the way to convert them, and one migration
function converts both; the training-resume file is apart and only a resumed run reads it."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import pickle
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from mpcbench.agents import load_agent, train, upgrade_checkpoint
from mpcbench.agents.checkpoint import (
    CHECKPOINT_FORMAT,
    load_checkpoint,
    load_for_resume,
    resume_path,
)
from mpcbench.bench import evaluate
from mpcbench.controllers import make_controller, trained_elsewhere
from mpcbench.env_options import EnvOptions
from mpcbench.errors import CheckpointError, UserError
from mpcbench.scenario import resolve_scenario

SET1 = "paper-set-1"
SMALL = {"episodes": 4, "eval_every": 0, "checkpoint_every": 0, "n_envs": 2, "rollout": 50}


class _TouchOnUnpickle:
    """Unpickling this creates ``marker``: what a hostile checkpoint would do instead."""

    def __init__(self, marker: Path, how: str) -> None:
        self.marker, self.how = marker, how

    def __reduce__(self):
        if self.how == "system":
            return (os.system, (f"touch {self.marker}",))
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


@pytest.fixture(params=["touch", "system"])
def hostile(request, tmp_path: Path) -> tuple[Path, Path]:
    """A ``torch.save`` file whose unpickling would create a marker file, shaped like a format-2 checkpoint."""
    marker = tmp_path / "MARKER"
    path = tmp_path / "hostile.pt"
    payload = {"format": CHECKPOINT_FORMAT, "meta": _TouchOnUnpickle(marker, request.param), "state_dict": {}}
    torch.save(payload, path)
    assert not marker.exists()
    return path, marker


@pytest.fixture(scope="module")
def paper_half(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ppo-paper run stopped after 2 of 4 episodes (checkpoint + resume file)."""
    out = tmp_path_factory.mktemp("half")
    train("ppo-paper", SET1, seed=3, out=out, progress=False, **{**SMALL, "episodes": 2})
    return out


@pytest.fixture(scope="module")
def paper_full(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("full")
    train("ppo-paper", SET1, seed=3, out=out, progress=False, **SMALL)
    return out


def _write_format_1(run: Path, path: Path) -> None:
    """What the format-1 writer made of a run: one pickle with numpy policy, optimizer, RNG and environments."""
    ck, state = load_for_resume(run)
    old = {
        "format": 1,
        "versions": ck.versions,
        "kind": ck.kind,
        "config": {**ck.config, "hidden": tuple(ck.config["hidden"])},
        "policy": [w.copy() for w in ck.policy_params()],
        "activation": ck.activation,
        "obs_scale": ck.obs_scale,
        "state_dict": ck.state_dict,
        "optimizer": state.optimizer,
        "scenario": {"name": ck.scenario.name, "hash": ck.scenario.hash, "n_obs": ck.scenario.n_obs,
                     "n_actions": ck.scenario.n_actions},
        "rng": {"numpy": state.rng_numpy, "torch": state.rng_torch},
        "envs": state.envs,
        "progress": {**ck.progress, "evals": [tuple(e) for e in ck.progress["evals"]]},
    }  # fmt: skip
    torch.save(old, path)


# -- a checkpoint that carries code runs none of it -------------------------------------------------------------------
def test_load_checkpoint_refuses_code_and_runs_none_of_it(hostile):
    path, marker = hostile
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    assert str(path) in str(e.value) and "carries code" in str(e.value) and "format 3" in str(e.value)
    assert not marker.exists()


@pytest.mark.parametrize("kind", ["ppo", "ppo-paper"])
def test_make_controller_refuses_code(hostile, kind):
    path, marker = hostile
    with pytest.raises(CheckpointError, match="carries code"):
        make_controller(f"{kind}:{path}", resolve_scenario(SET1))
    with pytest.raises(CheckpointError):
        load_agent(path, SET1)
    assert not marker.exists()


def test_cli_evaluate_and_check_exit_2_on_code(hostile, capsys):
    from mpcbench.cli import main

    path, marker = hostile
    assert main(["evaluate", "--controller", f"ppo:{path}", "--scenario", SET1]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and "carries code" in err
    assert main(["check", "--agent", f"ppo-paper:{path}", "--scenarios", SET1]) == 2
    assert "carries code" in capsys.readouterr().err
    assert not marker.exists()


def test_cli_evaluate_subprocess_exit_2(hostile):
    import subprocess
    import sys

    path, marker = hostile
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from mpcbench.cli import main; sys.exit(main())",
            "evaluate",
            "--controller",
            f"ppo:{path}",
            "--scenario",
            SET1,
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and str(path) in proc.stderr
    assert not marker.exists()


def test_checkpoint_error_is_a_user_error_and_a_value_error():
    assert issubclass(CheckpointError, UserError) and issubclass(CheckpointError, ValueError)


def test_not_a_checkpoint_at_all(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_checkpoint(junk)
    data = tmp_path / "data.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "meta": "{}", "state_dict": {}}, data)  # data, but no checkpoint
    with pytest.raises(CheckpointError, match="expected an mpcbench checkpoint of format 3"):
        load_checkpoint(data)
    torch.save({"format": 7}, data)
    with pytest.raises(CheckpointError, match="format 7"):
        load_checkpoint(data)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


# -- the new format: data only, evaluation needs nothing else ---------------------------------------------------------
def test_checkpoint_is_tensors_and_json_only(paper_half):
    from torch.serialization import get_unsafe_globals_in_checkpoint

    ck_file = paper_half / "checkpoint.pt"
    assert resume_path(ck_file) == paper_half / "checkpoint.resume.pt"
    for f in (ck_file, resume_path(ck_file)):
        assert zipfile.is_zipfile(f) and get_unsafe_globals_in_checkpoint(f) == []
    raw = torch.load(ck_file, weights_only=True)
    assert set(raw) == {"format", "meta", "state_dict", "obs_scale"} and raw["format"] == 3
    import json

    meta = json.loads(raw["meta"])
    assert {"kind", "config", "policy", "scenario", "env_options", "versions", "progress"} <= set(meta)
    assert set(meta["env_options"]) == {f.name for f in dataclasses.fields(EnvOptions)}  # every option written out
    assert all(isinstance(v, torch.Tensor) for v in raw["state_dict"].values())
    assert "envs" not in raw and "optimizer" not in raw  # the training state is apart


def test_evaluation_needs_only_the_checkpoint(paper_half, tmp_path):
    import shutil

    alone = tmp_path / "alone.pt"
    shutil.copy(paper_half / "checkpoint.pt", alone)
    assert not resume_path(alone).exists()
    a = evaluate(load_agent(alone, SET1, kind="ppo-paper"), SET1).pph
    assert a == evaluate(load_agent(paper_half, SET1), SET1).pph
    with pytest.raises(CheckpointError, match="no training-resume file"):
        train("ppo-paper", SET1, out=tmp_path / "r", resume=alone, progress=False, episodes=4)


def test_resume_file_is_not_a_checkpoint_and_must_match(paper_half, paper_full, tmp_path):
    import shutil

    with pytest.raises(CheckpointError, match="training-resume file, not a checkpoint"):
        load_checkpoint(resume_path(paper_half / "checkpoint.pt"))
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    shutil.copy(paper_half / "checkpoint.pt", mixed / "checkpoint.pt")
    shutil.copy(paper_full / "checkpoint.resume.pt", mixed / "checkpoint.resume.pt")
    with pytest.raises(CheckpointError, match="not written together"):
        load_for_resume(mixed)


# -- the old format: refused, and convertible for one's own files -----------------------------------------------------
def test_old_format_is_refused_with_how_to_convert(paper_half, tmp_path):
    old = tmp_path / "old.pt"
    _write_format_1(paper_half, old)
    for load in (load_checkpoint, lambda p: make_controller(f"ppo-paper:{p}", resolve_scenario(SET1))):
        with pytest.raises(CheckpointError) as e:
            load(old)
        msg = str(e.value)
        assert str(old) in msg and "old format 1" in msg and "upgrade_checkpoint" in msg


def test_upgrade_converts_own_format_1_checkpoint(paper_half, tmp_path):
    old = tmp_path / "old.pt"
    _write_format_1(paper_half, old)
    new = upgrade_checkpoint(old, tmp_path / "up" / "checkpoint.pt")
    up, ref = load_checkpoint(new), load_checkpoint(paper_half)
    assert (up.kind, up.scenario, up.config, up.env_options) == (ref.kind, ref.scenario, ref.config, ref.env_options)
    assert all(np.array_equal(a, b) for a, b in zip(up.policy_params(), ref.policy_params(), strict=True))
    assert evaluate(load_agent(new, SET1), SET1).pph == evaluate(load_agent(paper_half, SET1), SET1).pph
    # the training state is not converted: a run resumes only from what its own version wrote
    with pytest.raises(CheckpointError, match="no training-resume file"):
        train("ppo-paper", SET1, out=tmp_path / "up", resume=new, progress=False, episodes=4)
    with pytest.raises(CheckpointError, match="not an mpcbench checkpoint of format 1 or 2"):
        upgrade_checkpoint(new, tmp_path / "again.pt")


def _write_format_2(ck_file: Path, path: Path) -> None:
    """What the format-2 writer made of a checkpoint: the same tensors, the options that were on as ``env_kwargs``."""
    raw = torch.load(ck_file, weights_only=True)
    meta = json.loads(raw["meta"])
    on = {k: True for k, v in meta.pop("env_options").items() if v}
    torch.save({**raw, "format": 2, "meta": json.dumps({**meta, "env_kwargs": on})}, path)


def test_format_2_is_refused_with_the_migration_and_migrates_exactly(tmp_path):
    """A ppo checkpoint of format 2 (its env options as keyword arguments: the shipped policies' format before
    this one) is refused by the loader, naming the one migration; migrated, it plays the same actions."""
    run = train("ppo", SET1, 0, out=tmp_path / "run", progress=False, **{**SMALL, "episodes": 1, "ready_first": True})
    old = tmp_path / "old.pt"
    _write_format_2(Path(run.checkpoint), old)
    assert torch.load(old, weights_only=True)["format"] == 2
    with pytest.raises(CheckpointError) as e:
        load_agent(old, SET1)
    assert str(old) in str(e.value) and "format 2" in str(e.value) and "upgrade_checkpoint" in str(e.value)
    new = upgrade_checkpoint(old, tmp_path / "new.pt")
    ck, ref = load_checkpoint(new), load_checkpoint(run.checkpoint)
    assert ck.env_options == ref.env_options == EnvOptions(extra_features=True, route_features=True, ready_first=True)
    assert ck.progress == ref.progress and ck.config == ref.config
    assert all(torch.equal(ck.state_dict[k], ref.state_dict[k]) for k in ref.state_dict)
    assert evaluate(load_agent(new, SET1), SET1).pph == run.pph


def test_shipped_family_policies_are_of_this_format():
    """results/policies/*.pt were migrated with upgrade_checkpoint: they load as data and name their options."""
    root = Path(__file__).resolve().parent.parent / "results" / "policies"
    files = sorted(root.glob("*.pt"))
    assert files
    for f in files:
        ck = load_checkpoint(f)
        assert ck.kind == "dispatch" and ck.env_options.action_features


def test_cli_train_resume_without_its_resume_file_exits_2(paper_half, tmp_path, capsys):
    import shutil

    from mpcbench.cli import main

    alone = tmp_path / "alone" / "checkpoint.pt"
    alone.parent.mkdir()
    shutil.copy(paper_half / "checkpoint.pt", alone)
    rc = main(["train", "--agent", "ppo-paper", "--scenario", SET1, "--resume", str(alone), "--episodes", "4",
               "--quiet"])  # fmt: skip
    assert rc == 2 and "no training-resume file" in capsys.readouterr().err


def test_a_raw_pickle_is_refused_in_one_line_without_a_torch_warning(tmp_path, capsys):
    from mpcbench.cli import main

    raw = tmp_path / "raw.pt"
    raw.write_bytes(pickle.dumps({"format": CHECKPOINT_FORMAT}, protocol=4))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["evaluate", "--controller", f"ppo:{raw}", "--scenario", SET1]) == 2
    assert not caught, [str(w.message) for w in caught]
    (line,) = capsys.readouterr().err.splitlines()
    assert str(raw) in line and "refused" in line


def test_a_checkpoint_scored_on_another_cell_gets_a_warning(paper_half, capsys):
    from mpcbench.cli import main

    spec = f"ppo-paper:{paper_half}"
    assert trained_elsewhere(spec, resolve_scenario(SET1)) is None
    assert main(["evaluate", "--controller", spec, "--scenario", "paper-set-2", "--json"]) == 0
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("mpcbench evaluate: warning:") and "trained on paper-set-1" in line and "paper-set-2" in line
    assert main(["check", "--agent", spec, "--scenarios", "paper-set-2", "--budget", "0", "--json"]) in (
        0,
        1,
    )
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("mpcbench check: warning:") and "not on paper-set-2" in line
