"""The shipped family policies: package data named ``family:NAME`` from any folder, listed with their cards."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mpcbench.cli import main
from mpcbench.controllers import controller_kind, make_controller
from mpcbench.resources import bundled_policy_dir
from mpcbench.scenario import resolve_scenario
from mpcbench.shipped_policies import shipped_manifest, shipped_policies, shipped_policy

REPO = Path(__file__).resolve().parent.parent


def test_the_manifest_names_each_policy_without_a_path_of_the_checkout() -> None:
    """Its controller strings are family:NAME and its checkpoints file names beside it: nothing relative to the
    folder a command runs in."""
    raw = json.loads(shipped_manifest().read_text(encoding="utf-8"))
    assert raw and all(e["controller"] == f"family:{name}" for name, e in raw.items())
    assert all("/" not in e["checkpoint"] for e in raw.values())
    policies = shipped_policies()
    assert [p.name for p in policies] == list(raw)
    for p in policies:
        assert p.checkpoint.parent == bundled_policy_dir() and p.checkpoint.is_file() and p.card
        assert p.training_seeds == tuple(raw[p.name]["training_seeds"])


def test_the_checkout_s_policies_are_the_package_data() -> None:
    assert bundled_policy_dir().resolve() == (REPO / "results" / "policies").resolve()


def test_a_shipped_policy_plays_from_any_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mpcbench.env import ModularProductionEnv

    monkeypatch.chdir(tmp_path)  # no results/ here
    sc = resolve_scenario("paper-set-1")
    ctrl = make_controller("family:line-12", sc)
    env = ModularProductionEnv(sc, **ctrl.env_options.env_kwargs())
    obs, info = env.reset(seed=0)
    ctrl.reset(0)
    for _ in range(20):
        action = ctrl.act(obs, info)
        assert info["action_mask"][action]
        obs, _, terminated, _, info = env.step(action)
        assert not terminated
    assert controller_kind("family:line-12") == "family policy"


def test_an_unknown_policy_lists_the_shipped_ones(capsys) -> None:
    with pytest.raises(ValueError, match="family:line-12"):
        shipped_policy("line12")
    assert main(["evaluate", "--controller", "family:line12", "--scenario", "paper-set-1"]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert "no such shipped family policy" in line and "did you mean 'family:line-12'" in line


def test_mpcbench_policies_shows_each_with_its_card(capsys) -> None:
    assert main(["policies"]) == 0
    out = capsys.readouterr().out
    for p in shipped_policies():
        assert f"{p.controller}  (dispatch; trained on {p.name} seeds " in out and str(p.checkpoint) in out
        assert all(f"  {key} " in out for key in p.card)
    assert main(["policies", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert [(p["controller"], p["card"]) for p in d["policies"]] == [(p.controller, p.card) for p in shipped_policies()]
