"""Scenario families (``mpcbench.families``, ``mpcbench generate``).

Promises checked: the same family and seed give the same text, different seeds
differ; every file loads with the scenario loader; sizes are what the family says
(stations, AGVs, product types, alternative machines, non-re-entrant routes, line
order); the WPC count respects the deadlock-free cap; random valid play runs a
few thousand steps without deadlock; the command line prints or writes the file.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import numpy as np
import pytest

from mpcbench.cli import main
from mpcbench.families import FAMILIES, generate, wpc_cap
from mpcbench.scenario import BUNDLED_DIR, Scenario, bundled_names, load_scenario
from mpcbench.sim import Cell

SEEDS = range(8)


def _load(tmp_path: Path, family: str, seed: int) -> Scenario:
    p = tmp_path / f"{family}-{seed}.toml"
    p.write_text(generate(family, seed), encoding="utf-8")
    return load_scenario(p)


@pytest.mark.parametrize("family", FAMILIES)
def test_deterministic_text(family: str):
    a = generate(family, 3)
    assert a == generate(family, 3)
    assert a != generate(family, 4)
    assert len({generate(family, s) for s in SEEDS}) == len(SEEDS)


@pytest.mark.parametrize("family", FAMILIES)
def test_loads_with_the_promised_sizes(tmp_path: Path, family: str):
    spec = FAMILIES[family]
    alternatives = False
    for seed in SEEDS:
        sc = _load(tmp_path, family, seed)
        assert sc.name == f"{family}-seed{seed}" and sc.deterministic
        assert sc.n_machines == spec.n_stations
        assert spec.n_agv[0] <= sc.n_agv <= spec.n_agv[1]
        assert spec.n_types[0] <= len(sc.products) <= spec.n_types[1]
        assert set(sc.release_sequence) == set(range(len(sc.products)))
        assert all(m.n_buf in spec.n_buf and m.n_dl == 2 * m.n_buf + 1 for m in sc.machines)
        assert sc.n_agv + 1 <= sc.n_wpc <= wpc_cap(sc, spec.kind)
        used = set()
        for p in sc.products:
            assert len(p.ops) >= 2
            seen: set[int] = set()
            for op in p.ops:
                assert not seen & set(op.machines), "re-entrant route"
                seen |= set(op.machines)
                assert 5 <= op.time <= 3 * 40 * 1.3 + 1
                alternatives |= len(op.machines) > 1
            used |= seen
            if spec.kind == "line":
                firsts = [op.machines[0] for op in p.ops]
                assert firsts == sorted(firsts), "a line route out of line order"
        assert used == set(range(sc.n_machines)), "a machine no product uses"
        # layout: the loader derived whole-second travel times, IB -> OB of a machine is short
        for k in range(sc.n_machines):
            assert 1 <= sc.travel[1 + 2 * k][2 + 2 * k] <= 2
    assert alternatives


def test_job_shops_have_distinct_orders(tmp_path: Path):
    # Over a few seeds some job-shop route goes against the machine order (it is not a line).
    backwards = 0
    for seed in SEEDS:
        sc = _load(tmp_path, "jobshop-12", seed)
        for p in sc.products:
            firsts = [op.machines[0] for op in p.ops]
            backwards += firsts != sorted(firsts)
    assert backwards > 0


@pytest.mark.parametrize("family", FAMILIES)
def test_random_valid_play_does_not_deadlock(tmp_path: Path, family: str):
    for seed in range(3):
        sc = _load(tmp_path, family, seed)
        cell = Cell(sc)
        rng = np.random.default_rng(seed)
        for _ in range(3000):
            assert not cell.deadlock
            valid = [i for i, v in enumerate(cell.mask) if v]
            cell.step(valid[int(rng.integers(len(valid)))])
        assert not cell.deadlock and cell.finished > 10


def test_n_agv_override_and_errors():
    text = generate("line-20", 1, n_agv=4)
    assert "n_agv = 4\n" in text
    with pytest.raises(ValueError, match="unknown family"):
        generate("line-7", 0)
    with pytest.raises(ValueError, match="seed"):
        generate("line-6", -1)
    with pytest.raises(ValueError, match="n_agv"):
        generate("line-6", 0, n_agv=0)


def _cli(argv: list[str]) -> int:
    return main(argv)


def test_cli_prints_and_writes(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    assert _cli(["generate", "jobshop-6", "--seed", "5"]) == 0
    assert capsys.readouterr().out == generate("jobshop-6", 5)
    out = tmp_path / "sub" / "js.toml"
    out.parent.mkdir()
    out.write_text("old", encoding="utf-8")
    assert _cli(["generate", "jobshop-6", "--seed", "5", "--out", str(out)]) == 0
    assert capsys.readouterr().out == ""
    assert out.read_text(encoding="utf-8") == generate("jobshop-6", 5)
    assert sorted(os.listdir(out.parent)) == ["js.toml"]  # no temporary file left behind
    assert load_scenario(out).n_machines == 6
    assert _cli(["generate", "line-6", "--seed", "-1"]) == 2
    assert "seed" in capsys.readouterr().err


def test_cli_through_mpcbench_main(tmp_path: Path):
    from mpcbench.cli import main

    out = tmp_path / "line.toml"
    assert main(["generate", "line-12", "--seed", "2", "--out", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == generate("line-12", 2)


def test_shipped_family_files_are_current_and_not_bundled():
    folder = BUNDLED_DIR / "families"
    for family in FAMILIES:
        path = folder / f"{family}-seed0.toml"
        assert path.read_text(encoding="utf-8") == generate(family, 0), f"regenerate {path}"
        assert load_scenario(path).name not in bundled_names()
    assert not {p.stem for p in folder.glob("*.toml")} & set(bundled_names())


@pytest.mark.parametrize("family", ["line-4", "jobshop-5", "line-6"])
def test_binding_wpcs_are_the_largest_count_at_which_the_wpcs_bind(family: str):
    import dataclasses

    from mpcbench.families import BINDING_USE, EXACT_FAMILIES
    from mpcbench.relaxation import fluid_bound
    from mpcbench.scenario import parse_scenario

    spec = {**FAMILIES, **EXACT_FAMILIES}[family]
    for seed in range(2):
        sc = parse_scenario(tomllib.loads(generate(family, seed, wpcs="binding")))
        assert sc.name == f"{family}-seed{seed}-binding"
        assert spec.n_agv[0] <= sc.n_agv <= spec.n_agv[1] and sc.n_machines == spec.n_stations
        cap = wpc_cap(sc, spec.kind)
        assert sc.n_agv + 1 <= sc.n_wpc <= cap
        use = fluid_bound(sc).wpc_util
        assert use >= BINDING_USE or sc.n_wpc == sc.n_agv + 1
        if sc.n_wpc < cap:
            assert fluid_bound(dataclasses.replace(sc, n_wpc=sc.n_wpc + 1)).wpc_util < BINDING_USE
        capped = parse_scenario(tomllib.loads(generate(family, seed, wpcs="binding", max_wpcs=3)))
        assert capped.name == f"{family}-seed{seed}-binding-max3" and capped.n_wpc == min(3, sc.n_wpc)
        # the same draw: only the WPC count (and the name and description) differ
        assert dataclasses.replace(capped, n_wpc=sc.n_wpc, name=sc.name, description=sc.description) == sc


def test_small_families_are_not_in_the_benchmark_families():
    from mpcbench.families import EXACT_FAMILIES

    assert not set(EXACT_FAMILIES) & set(FAMILIES)
    assert generate("line-4", 1) == generate("line-4", 1) != generate("line-4", 2)
    with pytest.raises(ValueError, match="WPC rule"):
        generate("line-4", 0, wpcs="many")
    with pytest.raises(ValueError, match="max_wpcs"):
        generate("line-4", 0, max_wpcs=0)


def test_cli_generates_binding_cells(capsys: pytest.CaptureFixture[str]):
    assert _cli(["generate", "jobshop-4", "--seed", "2", "--wpcs", "binding", "--max-wpcs", "3"]) == 0
    assert capsys.readouterr().out == generate("jobshop-4", 2, wpcs="binding", max_wpcs=3)
    assert _cli(["generate", "jobshop-4", "--wpcs", "tight"]) == 2
    assert "WPC rule" in capsys.readouterr().err
