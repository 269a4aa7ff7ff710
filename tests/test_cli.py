"""The command line's grammar: Config overrides, list options, checked numbers and names, a closed pipe."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mpcbench.agents.overrides import OverrideError, field_docs, parse_agent_spec, parse_overrides, parse_value
from mpcbench.agents.ppo import Config as PPOConfig
from mpcbench.agents.ppo_paper import Config as PaperConfig
from mpcbench.cli import build_parser, main
from mpcbench.cli.common import split_list
from mpcbench.controllers import CLASSICAL, SPEC_FORMS
from mpcbench.errors import ScenarioError
from mpcbench.scenario import resolve_scenario


# -- the override grammar ------------------------------------------------------------------------------------------
def test_tuples_bools_none_and_numbers_follow_the_type_hints() -> None:
    got = parse_overrides(
        PPOConfig, ["hidden=64,32", "anneal-lr=no", "target_kl=none", "deadlock_value=null", "lr=3e-4", "episodes=1e3"]
    )
    assert got == {
        "hidden": (64, 32),
        "anneal_lr": False,
        "target_kl": None,
        "deadlock_value": None,
        "lr": 3e-4,
        "episodes": 1000,
    }
    assert type(got["episodes"]) is int and type(parse_value(PPOConfig, "r_bonus", "100")) is float
    assert parse_value(PPOConfig, "hidden", "128") == (128,)
    assert parse_value(PPOConfig, "hidden", "128x128") == (128, 128)  # older experiment labels
    assert parse_value(PPOConfig, "target_kl", "0.01") == 0.01
    assert parse_value(PaperConfig, "normalize", "batch") == "batch"


@pytest.mark.parametrize(("text", "value"), [("true", True), ("1", True), ("YES", True), ("False", False), ("0", False), ("no", False)])  # fmt: skip
def test_bool_spellings(text: str, value: bool) -> None:
    assert parse_value(PPOConfig, "extra_features", text) is value


@pytest.mark.parametrize(
    ("item", "needles"),
    [
        ("extra_features=on", ["extra_features", "bool"]),
        ("extra_features=2", ["extra_features", "bool"]),
        ("hidden=a,b", ["hidden", "comma-separated int"]),
        ("episodes=2.5", ["episodes", "int"]),
        ("lr=fast", ["lr", "float"]),
        ("clip=none", ["clip", "float"]),  # not Optional: none is no value
        ("gamma", ["KEY=VALUE"]),
    ],
)
def test_bad_values_name_the_key_and_the_type(item: str, needles: list[str]) -> None:
    with pytest.raises(OverrideError) as e:
        parse_overrides(PPOConfig, [item])
    assert all(n in str(e.value) for n in needles), str(e.value)


def test_an_unknown_key_gets_a_suggestion_and_the_valid_keys() -> None:
    with pytest.raises(OverrideError) as e:
        parse_overrides(PPOConfig, ["gama=0.9"])
    msg = str(e.value)
    assert "'gama'" in msg and "did you mean 'gamma'" in msg
    assert all(f.name in msg for f in dataclasses.fields(PPOConfig))


def test_agent_spec_splits_at_semicolons_inside_the_brackets() -> None:
    assert parse_agent_spec("ppo") == ("ppo", [])
    assert parse_agent_spec("ppo[hidden=64,64;lr=1e-3]") == ("ppo", ["hidden=64,64", "lr=1e-3"])
    assert parse_agent_spec("ppo-paper[]") == ("ppo-paper", [])
    base, items = parse_agent_spec("ppo[extra_features=true;hidden=64,64]")
    assert parse_overrides(PPOConfig, items) == {"extra_features": True, "hidden": (64, 64)}
    for bad in ("ppo[lr=1", "ppo[lr=1]x", "ppo[[lr=1]]"):
        with pytest.raises(OverrideError):
            parse_agent_spec(bad)


def test_the_grammar_imports_no_torch() -> None:
    code = "import sys, mpcbench.agents.overrides; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


# -- field docs ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("cls", [PPOConfig, PaperConfig])
def test_every_config_field_has_a_doc(cls: type) -> None:
    docs = field_docs(cls)
    assert list(docs) == [f.name for f in dataclasses.fields(cls)]
    assert all(docs.values()), [k for k, v in docs.items() if not v]
    assert "#" not in "".join(docs.values())


def test_field_docs_read_trailing_comments_then_the_lines_above() -> None:
    @dataclasses.dataclass
    class Demo:
        a: int = 1  # the a
        # the b,
        # over two lines
        b: str = "# not a comment"
        c: float = 0.0

        # after a blank line: not c's
        d: tuple[int, ...] = (
            1,
            2,
        )  # the d

    assert field_docs(Demo) == {"a": "the a", "b": "the b, over two lines", "c": "", "d": "the d"}


def test_train_help_lists_every_config_field_with_its_doc(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--help"]) == 0
    out = capsys.readouterr().out
    for cls in (PPOConfig, PaperConfig):
        for name, doc in field_docs(cls).items():
            assert f"  {name} = " in out and doc in out, name
    assert main(["train", "--agent", "ppo-paper", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--agent ppo-paper" in out and "--agent ppo (" not in out and "convergence_tol" in out


def test_train_refuses_a_bad_override_before_training(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["train", "--agent", "ppo", "--scenario", "paper-set-1", "--out", str(tmp_path / "r"), "--quiet"]
    assert main([*argv, "--set", "gama=0.9"]) == 2
    assert "did you mean 'gamma'" in capsys.readouterr().err
    assert main([*argv, "--set", "hidden=64;64"]) == 2
    assert "hidden" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


# -- list options ----------------------------------------------------------------------------------------------------
def test_split_list_keeps_brackets_whole() -> None:
    assert split_list(["fifo,nearest", "random"]) == ["fifo", "nearest", "random"]
    assert split_list(["ppo[hidden=64,64;lr=1e-3],fifo", "pkg.mod:factory", "ppo:runs/x/checkpoint.pt"]) == [
        "ppo[hidden=64,64;lr=1e-3]",
        "fifo",
        "pkg.mod:factory",
        "ppo:runs/x/checkpoint.pt",
    ]
    assert split_list("a,,b, ") == ["a", "b"]


def test_list_options_take_spaces_and_commas() -> None:
    p = build_parser()
    a = p.parse_args(["run", "paper-set-1,paper-set-2", "paper-set-3", "--controllers", "fifo,nearest", "random"])
    assert a.scenarios == ["paper-set-1", "paper-set-2", "paper-set-3"]
    assert a.controllers == ["fifo", "nearest", "random"]
    assert p.parse_args(["run", "--all"]).scenarios == []
    a = p.parse_args(["check", "--agent", "fifo", "--scenarios", "paper-set-1,paper-set-2", "tight-2wpc"])
    assert a.scenarios == ["paper-set-1", "paper-set-2", "tight-2wpc"]
    a = p.parse_args(["replay", "paper-set-1", "--ramp-up", "source", "M1.IB,source", "--cycle", "sink,source"])
    assert a.ramp_up == ["source", "M1.IB", "source"] and a.cycle == ["sink", "source"]
    assert p.parse_args(["replay", "paper-set-1", "--cycle", "source"]).ramp_up == []


def test_replay_reads_the_same_with_commas_or_spaces(capsys: pytest.CaptureFixture[str]) -> None:
    ramp = "source,M1.IB,source,M1.IB,source,M1.IB,source,M1.IB,M1.OB,M2.IB,source,M1.IB,M1.OB,M2.IB,source,M1.IB,M1.OB,M2.IB"
    cycle = "source,M1.IB,M1.OB,M2.IB,M2.OB,sink"
    assert main(["replay", "paper-set-1", "--ramp-up", ramp, "--cycle", cycle, "--json"]) == 0
    commas = json.loads(capsys.readouterr().out)
    argv = ["replay", "paper-set-1", "--ramp-up", *ramp.split(","), "--cycle", "source", "M1.IB,M1.OB", "M2.IB"]
    assert main([*argv, "M2.OB", "sink", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == commas
    assert commas["steady_pph"] == pytest.approx(72.0)


# -- numbers ---------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seeds", ["0", "-3", "two"])
def test_evaluate_refuses_seeds_below_one(seeds: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--controller", "fifo", "--scenario", "paper-set-1", "--seeds", seeds]) == 2
    out, err = capsys.readouterr()
    assert "--seeds" in err and "integer >= 1" in err and out == "" and "Traceback" not in err


@pytest.mark.parametrize(
    "flag",
    [
        ["--deterministic-time", "-1"],
        ["--deterministic-time", "nan"],
        ["--windowed-budget", "-1"],
        ["--k-max", "0"],
        ["--workers", "0"],
    ],
)
def test_solve_refuses_before_solving_or_caching(flag: list[str], tmp_path: Path, capsys) -> None:
    cache = tmp_path / "cache"
    cache.mkdir()
    assert main(["solve", "tight-2wpc", "--cache-dir", str(cache), *flag]) == 2
    assert flag[0] in capsys.readouterr().err
    assert list(cache.iterdir()) == []


@pytest.mark.parametrize("ratio", ["1.5", "0", "-0.1"])
def test_check_min_ratio_is_in_zero_one(ratio: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "--agent", "fifo", "--scenarios", "paper-set-1", "--min-ratio", ratio, "-q"]) == 2
    assert "--min-ratio" in capsys.readouterr().err
    assert build_parser().parse_args(["check", "--agent", "fifo", "--min-ratio", "1"]).min_ratio == 1.0


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "paper-set-1", "--seeds", "0"],
        ["run", "paper-set-1", "--jobs", "-1"],
        ["run", "paper-set-1", "--time-limit", "0"],
        ["train", "--agent", "ppo", "--scenario", "paper-set-1", "--seed", "-1"],
        ["generate", "line-6", "--seed", "-1"],
        ["check", "--agent", "fifo", "--budget", "-5"],
    ],
)
def test_other_numbers_are_checked_too(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"argument {argv[-2]}" in err and "expected" in err


# -- names and files -------------------------------------------------------------------------------------------------
def test_a_missing_file_says_it_does_not_exist(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nothere.toml"
    assert main(["show", str(missing)]) == 2
    assert "does not exist" in capsys.readouterr().err
    for name in ("nothere.toml", str(tmp_path / "nothere")):
        with pytest.raises(ScenarioError, match="does not exist"):
            resolve_scenario(name)
    with pytest.raises(ScenarioError, match="is not a file"):
        resolve_scenario(str(tmp_path))


@pytest.mark.parametrize(
    ("argv", "suggestion"),
    [
        (["show", "papr-set-1"], "'paper-set-1'"),
        (["evaluate", "--controller", "fifoo", "--scenario", "paper-set-1"], "'fifo'"),
        (["evaluate", "--controller", "bottleneck-frist", "--scenario", "paper-set-1"], "'bottleneck-first'"),
        (["generate", "line6"], "'line-6'"),
        (["train", "--agent", "ppo-papr", "--scenario", "paper-set-1"], "'ppo-paper'"),
        (["run", "paper-set-1", "--controllers", "nearst"], "'nearest'"),
        (["evaluate", "--controller", "FIFO", "--scenario", "paper-set-1"], "'fifo'"),  # case ignored
        (["run", "paper-set-1", "--controllers", "FIFO"], "'fifo'"),
        (["check", "--agent", "Nearest", "--scenarios", "paper-set-1"], "'nearest'"),
        (["check", "--agent", "PPO", "--scenarios", "paper-set-1"], "'ppo'"),
    ],
)
def test_a_misspelled_name_gets_did_you_mean(argv: list[str], suggestion: str, tmp_path: Path, capsys) -> None:
    if argv[0] == "run":
        argv = [*argv, "--out", str(tmp_path / "store")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"did you mean {suggestion}" in err and "Traceback" not in err
    assert not (tmp_path / "store").exists()


@pytest.mark.parametrize(
    ("argv", "trains"),
    [
        (["run", "paper-set-1", "--controllers", "fifoo"], True),
        (["evaluate", "--controller", "fifoo", "--scenario", "paper-set-1"], False),
        (["check", "--agent", "fifoo", "--scenarios", "paper-set-1"], True),
    ],
)
def test_an_unknown_controller_lists_the_rules_and_every_form(
    argv: list[str], trains: bool, tmp_path: Path, capsys
) -> None:
    """Every classical rule is listed as a candidate (not only the learned agents), with the spec forms; the agents
    the command trains itself where it does (run, check)."""
    if argv[0] == "run":
        argv = [*argv, "--out", str(tmp_path / "store")]
    assert main(argv) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert all(rule in line for rule in CLASSICAL) and "cyclic-optimum" in line and "did you mean 'fifo'" in line
    assert all(form in line for form in SPEC_FORMS)
    assert ("ppo-paper" in line.replace("ppo-paper:PATH", "")) is trains


# -- a closed pipe ---------------------------------------------------------------------------------------------------
def test_output_into_a_closed_pipe_ends_quietly() -> None:
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader has gone before a line is written, as `mpcbench list | head -0`
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "mpcbench.cli", "list"], stdout=write_end, stderr=subprocess.PIPE, timeout=120
        )
    finally:
        os.close(write_end)
    err = proc.stderr.decode()
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    assert proc.returncode == 141


# -- replay --actions: a stored play is its own certificate ------------------------------------------------
_CELL = "scenarios/families/line-6-seed0.toml"
# the committed reference of line-6-seed0: the windowed play its cache entry certifies
_PLAY = next(
    (Path(__file__).resolve().parent.parent / "results" / "optimum-cache").glob("43bb0bbf629eb685-*.play.json")
)


def test_replay_actions_recomputes_a_stored_play(capsys) -> None:
    stored = json.loads(_PLAY.read_text())
    assert main(["replay", _CELL, "--actions", str(_PLAY), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["pph"] == stored["pph"] and out["agrees"] is True and out["actions"] == len(stored["actions"])


def test_replay_actions_refuses_a_tampered_play(tmp_path: Path, capsys) -> None:
    stored = json.loads(_PLAY.read_text())
    claimed = tmp_path / "claimed.json"
    claimed.write_text(json.dumps({**stored, "pph": stored["pph"] + 1.0}))
    assert main(["replay", _CELL, "--actions", str(claimed)]) == 1  # the file claims more than the play gives
    assert "DISAGREES" in capsys.readouterr().out
    broken = tmp_path / "broken.json"
    acts = list(stored["actions"])
    acts[0] = len(stored["locations"]) - 1  # the sink, for an empty AGV at t = 0: invalid
    broken.write_text(json.dumps({**stored, "actions": acts}))
    assert main(["replay", _CELL, "--actions", str(broken)]) == 2
    assert main(["replay", "paper-set-1", "--actions", str(_PLAY)]) == 2  # a play of another cell
    assert main(["replay", _CELL, "--actions", str(tmp_path / "nothere.json")]) == 2
    assert "another cell" in capsys.readouterr().err
