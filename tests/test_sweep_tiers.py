"""Planning the two tiers: what ``run --all`` sweeps (``--tier``, ``--quick``), the learned agents' seeds and
configs on the scale cells, and the family policies of a manifest, evaluated on the cells of their family."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

from mpcbench.cli import main
from mpcbench.errors import UserError
from mpcbench.scenario import bundled_cells, bundled_names, resolve_scenario
from mpcbench.shipped_policies import shipped_manifest, shipped_policies
from mpcbench.sweep import SweepConfig, default_controllers, plan_jobs
from mpcbench.sweep.family_policies import FAMILY_POLICY_LABEL, load_family_policies
from mpcbench.sweep.plan import LARGE_CELL_STATIONS, sweep_scenarios


def test_all_sweeps_both_tiers_and_tier_picks_one():
    cfg = SweepConfig()
    both = sweep_scenarios(None, cfg)
    assert both == bundled_names("small") + bundled_names("scale")
    assert sweep_scenarios("small", cfg) == bundled_names("small")
    assert sweep_scenarios("scale", cfg) == bundled_names("scale")


def test_quick_keeps_the_small_cells_and_the_6_station_scale_cells():
    q = SweepConfig.quick_config()
    names = sweep_scenarios(None, q)
    scale = [c.name for c in bundled_cells("scale") if resolve_scenario(c.path).n_machines <= 6]
    assert len(scale) >= 2
    assert names == bundled_names("small") + scale
    solves = {j.scenario_name: j.mode for j in plan_jobs(names, ["fifo"], q) if j.kind == "solve"}
    assert {solves[n] for n in scale} == {"cache"}  # the optimum from the committed cache only
    assert {solves[n] for n in bundled_names("small")} == {"solve"}


def test_quick_trains_two_seeds_and_evaluates_three():
    """``--quick`` evaluates every rule on 3 seeds but trains each learned agent on 2 (1 for each extra Fig. 5 panel)."""
    q = SweepConfig.quick_config()
    jobs = plan_jobs(["paper-set-1"], default_controllers(), q)
    train = Counter(j.label for j in jobs if j.kind == "train")
    assert train == {"ppo": 2, "ppo-paper": 2, "ppo-paper-envs2": 1, "ppo-paper-envs6": 1}
    assert {j.seed for j in jobs if j.label == "ppo"} == {0, 1}
    evals = Counter(j.label for j in jobs if j.kind == "evaluate")
    assert set(evals.values()) == {3}
    # the paper's agent still samples as many seeds as the rules are evaluated on
    assert {j.config["sample_seeds"] for j in jobs if j.label == "ppo-paper"} == {3}
    # train_seeds never exceeds seeds
    few = SweepConfig.quick_config(seeds=1)
    assert Counter(j.label for j in plan_jobs(["paper-set-1"], ["ppo"], few) if j.kind == "train") == {"ppo": 1}


def test_learned_agents_on_the_scale_tier():
    cfg = SweepConfig()
    jobs = plan_jobs(bundled_names("scale"), default_controllers(), cfg)
    train = [j for j in jobs if j.kind == "train"]
    assert {j.label for j in train} == set(cfg.scale_agents) == {"ppo"}  # the store's label is the agent's kind
    per_cell = Counter(j.scenario_name for j in train)
    assert per_cell == {n: cfg.scale_train_seeds for n in bundled_names("scale")}
    from mpcbench.agents.ppo import LARGE_CELL

    for j in train:
        large = resolve_scenario(j.scenario).n_machines >= LARGE_CELL_STATIONS
        assert j.config.get("overrides") == (LARGE_CELL if large else None), j.scenario_name
    # rules: every rule, the small tier's 10 evaluation seeds
    evals = Counter((j.scenario_name, j.label) for j in jobs if j.kind == "evaluate")
    assert set(evals.values()) == {cfg.seeds} and len(evals) == 5 * len(bundled_names("scale"))


def test_the_small_tier_keeps_its_plan():
    """Records of the small tier keep their keys: no overrides, every seed; ppo-paper on the paper's sets only
    unless ``paper_agent_on="all"``."""
    cfg = SweepConfig()
    jobs = plan_jobs(["paper-set-1", "flex-alt"], default_controllers(), cfg)
    train = [j for j in jobs if j.kind == "train" and not j.label.endswith(("envs2", "envs6"))]
    assert Counter(j.label for j in train) == {"ppo": 2 * cfg.seeds, "ppo-paper": cfg.seeds}
    assert {j.scenario_name for j in train if j.label == "ppo-paper"} == {"paper-set-1"}
    assert all("overrides" not in j.config for j in jobs)
    jobs = plan_jobs(["paper-set-1", "flex-alt"], default_controllers(), SweepConfig(paper_agent_on="all"))
    train = [j for j in jobs if j.kind == "train" and not j.label.endswith(("envs2", "envs6"))]
    assert Counter(j.label for j in train) == {"ppo": 2 * cfg.seeds, "ppo-paper": 2 * cfg.seeds}


def _manifest(tmp_path: Path, entries: dict) -> Path:
    p = tmp_path / "manifest.json"
    p.write_text(json.dumps(entries), encoding="utf-8")
    return p


def test_family_policies_are_evaluated_on_the_cells_of_their_family(tmp_path):
    path = _manifest(
        tmp_path,
        {
            "line-6": {"controller": "fifo", "training_seeds": [1, 2, 3], "note": "kept"},
            "schema_version": 1,
        },
    )
    (pol,) = load_family_policies(path)
    assert (pol.family, pol.controller, pol.training_seeds) == ("line-6", "fifo", (1, 2, 3))
    cfg = SweepConfig(seeds=2)
    jobs = plan_jobs(["line-6-seed0", "jobshop-6-seed0", "paper-set-1"], ["nearest"], cfg, [pol])
    fam = [j for j in jobs if j.label == FAMILY_POLICY_LABEL]
    assert [(j.scenario_name, j.seed) for j in fam] == [("line-6-seed0", 0), ("line-6-seed0", 1)]
    c = fam[0].config
    assert (c["family"], c["training_seeds"], c["test_seed"], c["controller"]) == ("line-6", [1, 2, 3], 0, "fifo")
    # another manifest entry (a retrained policy) is another record key
    (other,) = load_family_policies(_manifest(tmp_path, {"line-6": {"controller": "fifo", "training_seeds": [4]}}))
    again = [j for j in plan_jobs(["line-6-seed0"], [], cfg, [other]) if j.label == FAMILY_POLICY_LABEL]
    assert again[0].config_hash != fam[0].config_hash


def test_no_manifest_no_family_policy_jobs(tmp_path):
    assert load_family_policies(tmp_path / "absent.json") == []


@pytest.mark.parametrize(
    ("entries", "field"),
    [
        ({"line-6": {"training_seeds": [1]}}, "line-6.controller"),
        ({"line-6": {"controller": "fifo", "training_seeds": "1"}}, "line-6.training_seeds"),
        ({"line-6": ["fifo"]}, "line-6"),
    ],
)
def test_a_bad_manifest_names_the_field(tmp_path, entries, field):
    with pytest.raises(UserError) as e:
        load_family_policies(_manifest(tmp_path, entries))
    assert f"{field}:" in str(e.value) and "manifest.json" in str(e.value)


def test_the_default_manifest_is_the_shipped_one_wherever_the_command_runs(tmp_path, monkeypatch):
    """From a folder without results/ (a wheel's user), the sweep still evaluates the shipped policies, named as
    family:NAME and fingerprinted with their checkpoint's bytes."""
    monkeypatch.chdir(tmp_path)
    policies = load_family_policies()
    assert {p.family for p in policies} == {p.name for p in shipped_policies()} and policies
    assert all(p.controller == f"family:{p.family}" for p in policies)
    assert load_family_policies(shipped_manifest()) == policies


def test_tier_needs_all(capsys):
    assert main(["run", "paper-set-1", "--tier", "small", "--out", "unused"]) == 2
    assert "--tier small picks the bundled cells of --all" in capsys.readouterr().err


def test_run_a_scale_cell_by_name_end_to_end(tmp_path, capsys):
    """``run`` resolves a scale cell by name, and its store knows the cell's tier."""
    from mpcbench.report_data import load_store

    out = tmp_path / "store"
    argv = ["run", "line-6-seed0", "--controllers", "fifo", "--seeds", "1", "--optimum", "none"]
    argv += ["--family-policies", "none", "--jobs", "1", "--no-progress", "--no-figures", "--out", str(out)]
    assert main(argv) == 0
    assert (out / "records" / "line-6-seed0" / "fifo" / "seed-0.json").is_file()
    assert load_store(out).scenarios_in("scale") == ["line-6-seed0"]
