"""Every Config field is checked where it is declared: ``--set``, ``--episodes`` and the Python ``train(...)``
refuse a value outside the field's range the same way, before anything is written (exit 2, one line naming the
field, the value and the range); ``train --help`` shows each range beside its doc."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from mpcbench.agents import config_class, train
from mpcbench.agents.config import ConfigError, range_text
from mpcbench.cli import main

# (agent, --set item, field, the range's words in the message)
CASES = [
    ("ppo", "minibatches=0", "minibatches", ">= 1"),
    ("ppo-paper", "epochs=0", "epochs", ">= 1"),
    ("ppo", "epochs=0", "epochs", ">= 1"),
    ("ppo", "rollout=0", "rollout", ">= 1"),
    ("ppo", "rollout=-1", "rollout", ">= 1"),
    ("ppo", "n_envs=0", "n_envs", ">= 1"),
    ("ppo", "gamma=1.5", "gamma", "in (0, 1]"),
    ("ppo", "gae_lambda=2", "gae_lambda", "in [0, 1]"),
    ("ppo", "clip=-1", "clip", "> 0"),
    ("ppo", "minibatches=-2", "minibatches", ">= 1"),
    ("ppo", "hidden=0", "hidden", "each >= 1"),
    ("ppo", "hidden=", "hidden", "at least one"),
    ("ppo", "reset_every=-5", "reset_every", ">= 0"),
    ("ppo", "max_grad_norm=-1", "max_grad_norm", "> 0"),
    ("ppo", "episodes=0", "episodes", ">= 1"),
    ("ppo", "minibatches=3000", "minibatches", "at most n_envs x rollout"),
    ("ppo-paper", "gamma=1.5", "gamma", "in [0, 1]"),
    ("ppo-paper", "hidden=", "hidden", "at least one"),
    ("dispatch", "hidden=0", "hidden", ">= 1"),
    ("dispatch", "gamma_per_s=1", "gamma_per_s", "in (0, 1)"),
]


@pytest.mark.parametrize(("agent", "item", "field", "words"), CASES, ids=[f"{a}-{i}" for a, i, _, _ in CASES])
def test_set_refuses_out_of_range_before_writing(agent, item, field, words, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    argv = ["train", "--agent", agent, "--scenario", "paper-set-1", "--out", str(out), "--quiet", "--set", item]
    assert main(argv) == 2
    err = capsys.readouterr().err
    value = item.partition("=")[2]
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{field}=" in err and words in err, err
    assert value in err or field == "hidden", err  # the value as given (hidden= is the empty tuple, [])
    assert not out.exists()  # nothing written


@pytest.mark.parametrize(("agent", "item", "field", "words"), CASES[:8], ids=[f"{a}-{i}" for a, i, _, _ in CASES[:8]])
def test_python_train_refuses_the_same(agent, item, field, words, tmp_path: Path) -> None:
    from mpcbench.agents.overrides import parse_overrides

    over = parse_overrides(config_class(agent), [item])
    with pytest.raises(ConfigError) as e:
        train(agent, "paper-set-1", 0, out=tmp_path / "run", progress=False, **over)
    assert f"{field}=" in str(e.value) and words in str(e.value)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("flag", "value", "field"),
    [("--episodes", "0", "episodes"), ("--envs", "0", "n_envs"), ("--reset-every", "-5", "reset_every"),
     ("--eval-every", "-1", "eval_every"), ("--episodes", "2.5", "episodes")],
)  # fmt: skip
def test_the_options_are_the_fields_checked_the_same_way(flag, value, field, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    argv = ["train", "--agent", "ppo", "--scenario", "paper-set-1", "--out", str(out), "--quiet", flag, value]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and field in err and value in err and "expected" in err, err
    assert not out.exists()


def test_a_config_made_in_python_is_checked_too() -> None:
    cls = config_class("ppo")
    with pytest.raises(ConfigError, match="gamma=1.5"):
        cls(gamma=1.5)
    with pytest.raises(ConfigError, match="lr='fast': expected a number"):
        cls(lr="fast")
    with pytest.raises(ConfigError, match="target_kl=-0.1"):
        dataclasses.replace(cls(), target_kl=-0.1)
    assert cls(target_kl=None, hidden=[32]).hidden == (32,)  # None where allowed, a list read as the tuple
    with pytest.raises(ConfigError, match="keep_best_every"):
        config_class("dispatch")(family="line-6", train_seeds=(1,), keep_best_every=5)
    with pytest.raises(ConfigError, match="train_seeds"):
        config_class("dispatch")(family="line-6", train_seeds=(0,))


@pytest.mark.parametrize("agent", ["ppo", "ppo-paper", "dispatch"])
def test_every_numeric_field_has_a_range_shown_in_the_help(agent: str, capsys) -> None:
    cls = config_class(agent)
    for f in dataclasses.fields(cls):
        t = f.type if isinstance(f.type, str) else str(f.type)
        if t.startswith(("int", "float", "tuple[int", "float |")):
            assert range_text(cls, f.name), f.name
    assert main(["train", "--agent", agent, "--help"]) == 0
    out = capsys.readouterr().out
    for f in dataclasses.fields(cls):
        rng = range_text(cls, f.name)
        if rng:
            assert f"  {f.name} = " in out and rng in out, f.name
