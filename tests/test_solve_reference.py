"""The reference ``solve`` reports (docs/spec.md section 5): the best known value, its kind, bounds and gap,
the stored windowed play, the cache round trip and the deterministic budget.

Small budgets throughout (one K, a short CP-SAT deterministic time, a few play equivalents), so that the
generated 6-station cell solves in seconds; the defaults are exercised by the committed cache.
"""

from __future__ import annotations

import importlib
import json
import multiprocessing
import shlex
from pathlib import Path
from typing import Any

import pytest
from mpcbench.baselines.optimum.windowed import load_play, replay_actions

from mpcbench.bench import evaluate
from mpcbench.cli import main
from mpcbench.controllers import CLASSICAL, make_controller
from mpcbench.families import generate
from mpcbench.records import OptimumRecord, Reference, ReferenceKind, best_known_reference
from mpcbench.scenario import resolve_scenario

solver = importlib.import_module("mpcbench.baselines.optimum.solve")  # the module (``solve`` is also its function)
SMALL: dict[str, Any] = {"k_max": 1, "deterministic_time": 0.05, "windowed_budget": 6, "heuristic_steps": 20_000}
SMALL_FLAGS = ["--k-max", "1", "--deterministic-time", "0.05", "--windowed-budget", "6", "--heuristic-steps", "20000"]


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A generated 6-station line (2 AGVs) as a TOML file; not a bundled cell (seed 0 is), whose committed
    cache entry would answer `evaluate` and `check` with the default budget's value."""
    path = tmp_path_factory.mktemp("cell") / "line-6-seed2.toml"
    path.write_text(generate("line-6", 2))
    return path


@pytest.fixture(scope="module")
def solved(cell: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Path]:
    cache = tmp_path_factory.mktemp("cache")
    return solver.solve(str(cell), cache_dir=cache, **SMALL), cache


def _rule_pph(sc: Any) -> dict[str, float]:
    """Every deterministic classical rule's windowed PPH, scored by the protocol (bench.evaluate)."""
    out = {}
    for name in CLASSICAL:
        ctl = make_controller(name, sc)
        if not getattr(ctl, "stochastic", False):
            out[name] = evaluate(ctl, sc).pph
    return out


def _values(res: Any) -> dict[str, Any]:
    """The result without its timings (what must not depend on the machine)."""
    d = res.to_dict()
    d.pop("solve_s")
    d.pop("best_known_play")
    for k in d["per_k"]:
        k.pop("solve_s")
    return d


def test_best_known_is_at_least_every_rule_and_of_one_kind(cell: Path, solved) -> None:
    res, _ = solved
    sc = resolve_scenario(str(cell))
    rules = _rule_pph(sc)
    assert len(rules) >= 4 and res.best_known_pph is not None
    assert all(res.best_known_pph >= pph for pph in rules.values()), (res.best_known_pph, rules)
    assert res.rule_pph == rules and res.best_rule == max(rules, key=rules.__getitem__)
    assert not res.proven and res.reference in ("cyclic", "windowed")
    assert res.best_known_pph == max(res.pph, res.windowed_pph)
    assert res.reference == ("windowed" if res.windowed_pph > res.pph else "cyclic")
    bound = res.window_bound_pph if res.reference == "windowed" else res.upper_bound_pph
    assert res.gap == pytest.approx((bound - res.best_known_pph) / bound, abs=1e-6)
    # the long-run bound is the best of the simple bounds and the fluid LP
    assert res.upper_bound_pph == min(*res.bounds.values(), res.fluid_bound_pph)
    assert res.window_bound_pph is not None and res.windowed_pph <= res.window_bound_pph


def test_a_windowed_reference_replays_from_its_stored_play(cell: Path, solved) -> None:
    res, cache = solved
    assert res.reference == "windowed"  # with these budgets the windowed play beats the cycle on this cell
    play = Path(res.best_known_play)
    entry = solver._cache_path(cache, res.content_hash, res.settings)
    assert play.parent == cache and play.name == entry.name[: -len(".json")] + ".play.json"
    stored = load_play(play, str(cell))
    assert replay_actions(str(cell), stored.actions) == res.best_known_pph == stored.pph
    assert json.loads(entry.read_text())["best_known_play"] == play.name  # relative to its entry


def test_cache_round_trip_keeps_the_reference_and_finds_the_play(cell: Path, solved) -> None:
    res, cache = solved
    said: list[str] = []
    again = solver.solve(str(cell), cache_dir=cache, progress=said.append, **SMALL)
    assert len(said) == 1 and said[0].startswith("read from the cache")
    assert again.to_dict() == res.to_dict()
    found = solver.cached_optimum(str(cell), cache_dir=cache)
    assert found is not None and found.best_known_play == res.best_known_play
    assert found.reference == res.reference and found.best_known_pph == res.best_known_pph
    rec = OptimumRecord.from_dict(json.loads(json.dumps(res.to_dict())))
    assert rec.reference is not None and rec.reference.kind.value == res.reference
    assert rec.reference.pph == res.best_known_pph and rec.to_dict()["reference"] == res.reference
    if res.best_known_play is not None:  # an entry whose play is gone is no entry
        moved = Path(res.best_known_play).rename(cache / "elsewhere")
        try:
            assert solver.cached_optimum(str(cell), cache_dir=cache) is None
        finally:
            moved.rename(res.best_known_play)


def test_play_out_keeps_the_certificate_without_the_cache(
    cell: Path, solved, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``solve --no-cache --play-out FILE`` keeps nothing but FILE, which ``replay --actions`` re-checks; from the
    cache, ``--play-out`` copies the entry's play."""
    res, cache = solved
    assert res.reference == "windowed"
    fresh = tmp_path / "fresh.play.json"
    assert main(["solve", str(cell), "--json", "--no-cache", "--play-out", str(fresh), *SMALL_FLAGS]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["best_known_play"] == str(fresh) and d["best_known_pph"] == res.best_known_pph
    assert main(["replay", str(cell), "--actions", str(fresh), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["pph"] == res.best_known_pph
    copied = tmp_path / "copied.play.json"
    assert main(["solve", str(cell), "--json", "--cache-dir", str(cache), "--play-out", str(copied), *SMALL_FLAGS]) == 0
    assert json.loads(capsys.readouterr().out)["best_known_play"] == str(copied)
    assert load_play(copied, str(cell)).actions == load_play(fresh, str(cell)).actions


def test_play_out_says_when_there_is_no_play(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "none.play.json"
    assert main(["solve", "paper-set-1", "--json", "--play-out", str(out)]) == 0
    assert not out.exists() and "nothing written to" in capsys.readouterr().err


def test_the_budget_is_deterministic(cell: Path, solved) -> None:
    res, _ = solved
    twice = solver.solve(str(cell), cache=False, **SMALL)
    assert twice.best_known_play is None  # nothing stored without a cache
    assert _values(twice) == _values(res)
    for key in ("deterministic_time", "windowed_budget", "heuristic_steps", "bound_version", "model_version"):
        assert key in res.settings and "time_limit" not in res.settings


def test_the_windowed_search_in_a_second_process_gives_the_same_result(cell: Path, solved) -> None:
    """``jobs=2`` runs the windowed search beside the cyclic stage; every value is the one of ``jobs=1``, and
    no child process is left behind."""
    res, _ = solved
    said: list[str] = []
    beside = solver.solve(str(cell), cache=False, jobs=2, progress=said.append, **SMALL)
    assert any("second process" in m for m in said)
    assert _values(beside) == _values(res)
    assert not multiprocessing.active_children()


def test_a_proven_cell_stops_the_speculative_search() -> None:
    """On a cell the cyclic stage proves, the windowed search started beside it is stopped, not waited for."""
    said: list[str] = []
    res = solver.solve("paper-set-1", cache=False, jobs=2, progress=said.append, windowed_budget=400)
    assert res.proven and res.windowed_pph is None
    assert any("second process" in m for m in said) and not any("waiting" in m for m in said)
    assert not multiprocessing.active_children()


def test_a_search_process_that_dies_is_replaced_by_the_same_search(cell: Path) -> None:
    """A child killed before it answers (here at once): the parent runs the search itself, same result."""
    from mpcbench.baselines.optimum.background import BackgroundSearch
    from mpcbench.baselines.optimum.windowed import windowed_search

    sc = resolve_scenario(str(cell))
    with BackgroundSearch(sc, 2, 0) as search:
        search._proc.kill()  # noqa: SLF001 (the test's way to kill the child)
        got = search.result()
    want = windowed_search(sc, budget=2, seed=0)
    assert (got.pph, got.actions, got.decisions) == (want.pph, want.actions, want.decisions)
    assert not multiprocessing.active_children()


def test_solve_json_and_text_name_the_reference(cell: Path, solved, capsys: pytest.CaptureFixture[str]) -> None:
    res, cache = solved
    assert main(["solve", str(cell), "--json", "--cache-dir", str(cache), *SMALL_FLAGS]) == 0
    d = json.loads(capsys.readouterr().out)
    for key in (
        "pph",
        "upper_bound_pph",
        "best_known_pph",
        "reference",
        "window_bound_pph",
        "gap",
        "best_known_play",
        "windowed_pph",
        "windowed_source",
        "windowed_evaluations",
        "windowed_decisions",
        "best_rule",
    ):
        assert key in d
    assert d["reference"] == res.reference and d["best_known_play"] == res.best_known_play
    assert main(["solve", str(cell), "--cache-dir", str(cache), *SMALL_FLAGS]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].endswith(f"{res.reference_value.describe()}, gap {100 * res.gap:.2f}%")


def test_evaluate_and_check_carry_the_kind(
    cell: Path, solved, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    res, cache = solved
    monkeypatch.setenv("MPCBENCH_OPTIMUM_CACHE", str(cache))
    assert main(["evaluate", "--controller", "fifo", "--scenario", str(cell), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["reference"] == res.reference and d["reference_pph"] == res.best_known_pph
    assert d["window_bound_pph"] == res.window_bound_pph and d["reference_gap"] == pytest.approx(res.gap)
    from mpcbench.check import OptimumRef

    ref = OptimumRef.from_record(OptimumRecord.from_dict(res.to_dict()))
    assert ref.reference.kind.value == res.reference and res.reference in ref.label


def test_a_stochastic_cell_has_its_availability_bound_and_no_window_bound(tmp_path: Path) -> None:
    res = solver.solve("paper-set-1-breakdowns", cache_dir=tmp_path, **SMALL)
    assert res.reference == "availability" and res.best_known_pph is None and res.gap is None
    assert res.window_bound_pph is None and res.windowed_pph is None and res.best_known_play is None


def test_reference_rule() -> None:
    kw: dict[str, Any] = {"upper_bound_pph": 90.0, "window_bound_pph": 92.0}
    proven = best_known_reference(proven=True, cyclic_pph=90.0, windowed_pph=None, **kw)
    assert proven is not None and proven.kind is ReferenceKind.PROVEN and proven.gap == 0.0
    cyc = best_known_reference(proven=False, cyclic_pph=80.0, windowed_pph=80.0, **kw)  # a tie: the cycle
    assert cyc is not None and cyc.kind is ReferenceKind.CYCLIC and cyc.gap == pytest.approx(10 / 90)
    win = best_known_reference(proven=False, cyclic_pph=80.0, windowed_pph=82.8, **kw)
    assert win is not None and win.kind is ReferenceKind.WINDOWED and win.pph == 82.8
    assert win.gap == pytest.approx(9.2 / 92) and win.describe() == "best known 82.80 (windowed; window bound 92.00)"
    only = best_known_reference(proven=False, cyclic_pph=None, windowed_pph=70.0, **kw)
    assert only is not None and only.kind is ReferenceKind.WINDOWED
    assert best_known_reference(proven=False, cyclic_pph=None, windowed_pph=None, **kw) is None
    avail = best_known_reference(proven=False, cyclic_pph=None, windowed_pph=None, upper_bound_pph=60.0,
                                 window_bound_pph=None, stochastic=True)  # fmt: skip
    assert avail is not None and avail.is_bound and avail.gap is None
    assert Reference(85.7, "cyclic", 90.0).gap == pytest.approx(4.3 / 90)


def test_the_sweep_keeps_a_windowed_play_in_its_store(
    cell: Path, solved, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    res, _ = solved
    assert res.best_known_play is not None  # a windowed reference keeps its play
    from mpcbench.baselines import optimum

    from mpcbench.sweep import jobs

    monkeypatch.setattr(optimum, "solve", lambda sc, **kw: res)
    sc = resolve_scenario(str(cell))
    job = jobs.Job("solve", str(cell), sc.name, sc.content_hash, "optimum", "optimum", None, "{}")
    rec = jobs.run_solve(job, sc, tmp_path, {})
    assert rec.reference is not None and rec.reference.kind is ReferenceKind.WINDOWED
    assert not Path(rec.best_known_play).is_absolute()  # relative to the store: no machine path in it
    assert (tmp_path / rec.best_known_play).read_bytes() == Path(res.best_known_play).read_bytes()


def test_a_stored_play_of_the_same_search_is_reused(cell: Path, solved) -> None:
    """Other settings (here the heuristics' budget; in practice a new bound version) miss the entry but not
    the windowed search, which does not depend on them: its stored play is replayed instead of searched."""
    res, cache = solved
    assert res.best_known_play is not None
    said: list[str] = []
    other = solver.solve(str(cell), cache_dir=cache, progress=said.append, **{**SMALL, "heuristic_steps": 5_000})
    assert any("stored play of the same search" in m for m in said)
    assert (other.windowed_pph, other.windowed_source, other.rule_pph) == (
        res.windowed_pph,
        res.windowed_source,
        res.rule_pph,
    )
    assert other.windowed_decisions == res.windowed_decisions and other.settings != res.settings


def test_an_entry_of_a_cyclic_compatible_version_gives_the_cyclic_stage(
    cell: Path, solved, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An entry of an older model version whose cyclic stage is unchanged (one listed in CYCLIC_COMPATIBLE) gives
    the cyclic result; only the reference is redone (its message too), and the result is what solving from
    scratch gives."""
    res, _ = solved
    old_version = solver.MODEL_VERSION - 1
    monkeypatch.setattr(solver, "CYCLIC_COMPATIBLE", (old_version,))
    old_settings = {**res.settings, "model_version": old_version}
    stale = {**res.to_dict(), "settings": old_settings, "best_known_play": None, "windowed_pph": 0.0}
    stale["reference_message"] = "windowed best-known play (an older search): 1.0 PPH"
    solver._cache_path(tmp_path, res.content_hash, old_settings).write_text(json.dumps(stale))
    said: list[str] = []
    again = solver.solve(str(cell), cache_dir=tmp_path, progress=said.append, **SMALL)
    assert any("compatible model version" in m for m in said)
    assert not any(m.startswith("K=") for m in said)  # no CP-SAT
    assert _values(again) == _values(res)
    assert (again.message, again.reference_message) == (res.message, res.reference_message)


def test_an_entry_of_another_model_version_is_solved_again(
    cell: Path, solved, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An older model version not listed as cyclic-compatible (the cyclic stage changed) is not read at all."""
    res, _ = solved
    monkeypatch.setattr(solver, "CYCLIC_COMPATIBLE", ())
    old_settings = {**res.settings, "model_version": solver.MODEL_VERSION - 1}
    stale = {**res.to_dict(), "settings": old_settings, "pph": 1.0}
    solver._cache_path(tmp_path, res.content_hash, old_settings).write_text(json.dumps(stale))
    said: list[str] = []
    again = solver.solve(str(cell), cache_dir=tmp_path, progress=said.append, **SMALL)
    assert not any("compatible model version" in m for m in said)
    assert _values(again) == _values(res)


def test_the_replay_hint_is_a_command_that_runs(cell: Path, solved, capsys: pytest.CaptureFixture[str]) -> None:
    """The text output's replay hint names the scenario as it was given (here a generated file's path, which is
    no bundled name) and the play by its path: the command, run as printed, re-checks the play."""
    res, cache = solved
    assert main(["solve", str(cell), "--cache-dir", str(cache), *SMALL_FLAGS]) == 0
    (line,) = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip().startswith("play:")]
    argv = shlex.split(line.split("`")[1])
    assert argv == ["mpcbench", "replay", str(cell), "--actions", res.best_known_play]
    assert main([*argv[1:], "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["agrees"]
