"""The two tiers of bundled cells: small (the paper's sets, the harder small cells) and scale (the family cells).

Every bundled cell of either tier is listed with its tier (``mpcbench list``, ``--tier``) and resolves by name
wherever a scenario is asked for (``show``, ``solve``, ``evaluate``, ``run``); the scale cells are the files the
family generator makes (their family and seed read back from the name).
"""

from __future__ import annotations

import json

import pytest

from mpcbench.cli import main
from mpcbench.errors import UserError
from mpcbench.families import FAMILIES, generate
from mpcbench.resources import TIERS, bundled_tier_dir
from mpcbench.scenario import bundled_cells, bundled_names, bundled_tier, resolve_scenario


def test_tiers_are_disjoint_and_cover_every_bundled_file():
    small, scale = bundled_names("small"), bundled_names("scale")
    assert small and scale
    assert not set(small) & set(scale)
    files = {p.stem for t in TIERS for p in bundled_tier_dir(t).glob("*.toml")}
    assert set(bundled_names(None)) == files
    assert bundled_names() == small  # the default is the small tier (what the per-cell tests go through)


def test_scale_cells_are_the_generated_family_cells():
    cells = bundled_cells("scale")
    assert {c.family for c in cells} == set(FAMILIES)
    for c in cells:
        assert c.tier == "scale" and c.family in FAMILIES and c.seed is not None
        assert c.path.read_text(encoding="utf-8") == generate(c.family, c.seed)
        assert resolve_scenario(c.name).name == c.name
        assert bundled_tier(c.name) == "scale"
    assert all(c.family is None and c.tier == "small" for c in bundled_cells("small"))
    assert bundled_tier("paper-set-1") == "small"
    assert bundled_tier("a-cell-of-my-own") == "small"


def test_scale_listing_orders_station_counts_as_numbers():
    names = bundled_names("scale")
    assert names.index("line-6-seed0") < names.index("line-12-seed0") < names.index("line-20-seed0")


def test_list_marks_the_tier(capsys):
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    tier = {ln.split()[0]: ln.split()[1] for ln in lines}
    assert tier == {c.name: c.tier for c in bundled_cells()}
    assert main(["list", "--tier", "scale"]) == 0
    assert {ln.split()[0] for ln in capsys.readouterr().out.splitlines()} == set(bundled_names("scale"))
    assert main(["list", "--tier", "large"]) == 2
    assert "unknown tier 'large'" in capsys.readouterr().err


def test_show_and_evaluate_resolve_a_scale_cell_by_name(capsys):
    assert main(["show", "line-6-seed0", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["name"] == "line-6-seed0"
    (cell,) = [c for c in bundled_cells("scale") if c.name == "line-6-seed0"]
    assert d["content_hash"] == resolve_scenario(cell.path).content_hash
    assert main(["evaluate", "--scenario", "jobshop-6-seed0", "--controller", "fifo", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"] == "jobshop-6-seed0"


def test_an_unknown_name_suggests_a_scale_cell():
    with pytest.raises(UserError) as e:
        resolve_scenario("line-12-seed")
    assert "line-12-seed0" in str(e.value)
