"""The reference ``solve`` reports (docs/spec.md section 5): the best known value, its kind, bounds and gap,
the stored windowed play, the cache round trip and the deterministic budget.

Small budgets throughout (one K, a short CP-SAT deterministic time, a few play equivalents), so that the
generated 6-station cell solves in seconds; the defaults are exercised by the committed cache.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
from pathlib import Path
from typing import Any

import pytest
from mpcbench.baselines.optimum import cached_optimum, solve
from mpcbench.baselines.optimum.cache import PLAY_SUFFIX, CacheDirs
from mpcbench.baselines.optimum.play import load_play, replay_actions
from mpcbench.baselines.optimum.settings import SolveSettings

from mpcbench.bench import evaluate
from mpcbench.cli import main
from mpcbench.controllers import CLASSICAL, make_controller
from mpcbench.families import generate
from mpcbench.records import MODEL_VERSION, OptimumResult, Reference, ReferenceKind, best_known_reference
from mpcbench.scenario import resolve_scenario

SMALL: dict[str, Any] = {"k_max": 1, "deterministic_time": 0.05, "windowed_budget": 6, "heuristic_steps": 20_000}
SMALL_FLAGS = ["--k-max", "1", "--deterministic-time", "0.05", "--windowed-budget", "6", "--heuristic-steps", "20000"]


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A generated 6-station line (2 AGVs) as a TOML file; not a bundled cell (seed 0 is), whose committed
    cache entry would answer `evaluate` and `check` with the default budget's value. With these budgets its
    reference is a windowed play (asserted by the first tests: the play's tests never skip)."""
    path = tmp_path_factory.mktemp("cell") / "line-6-seed2.toml"
    path.write_text(generate("line-6", 2))
    return path


@pytest.fixture(scope="module")
def solved(cell: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Path]:
    cache = tmp_path_factory.mktemp("cache")
    return solve(str(cell), cache_dir=cache, **SMALL), cache


def _rule_pph(sc: Any) -> dict[str, float]:
    """Every deterministic classical rule's windowed PPH, scored by the protocol (bench.evaluate)."""
    out = {}
    for name in CLASSICAL:
        ctl = make_controller(name, sc)
        if not getattr(ctl, "stochastic", False):
            out[name] = evaluate(ctl, sc).pph
    return out


def _values(res: Any) -> dict[str, Any]:
    """The result without its timings and where its play was kept (what must not depend on the machine)."""
    d = res.to_dict()
    d.pop("solve_s")
    d.pop("best_known_play")
    d["windowed"].pop("play")
    if d["certificate"] is not None:
        d["certificate"].pop("play", None)
    for k in d["cyclic"]["per_k"]:
        k.pop("solve_s")
    return d


def test_best_known_is_at_least_every_rule_and_of_one_kind(cell: Path, solved) -> None:
    res, _ = solved
    sc = resolve_scenario(str(cell))
    rules = _rule_pph(sc)
    assert len(rules) >= 4 and res.pph is not None
    assert all(res.pph >= pph for pph in rules.values()), (res.pph, rules)
    assert res.rules.pph == rules and res.rules.best == max(rules, key=rules.__getitem__)
    assert not res.proven and res.kind in (ReferenceKind.CYCLIC, ReferenceKind.WINDOWED)
    assert res.cyclic.pph is not None and res.windowed.pph is not None
    assert res.pph == max(res.cyclic.pph, res.windowed.pph)
    assert res.kind is (ReferenceKind.WINDOWED if res.windowed.pph > res.cyclic.pph else ReferenceKind.CYCLIC)
    bound = res.bounds.window if res.kind is ReferenceKind.WINDOWED else res.bounds.long_run
    assert res.bound_pph == bound and res.gap == pytest.approx((bound - res.pph) / bound, abs=1e-6)
    # the long-run bound is the best of the simple bounds and the fluid LP
    assert res.bounds.long_run == min(*res.bounds.simple.values(), res.bounds.fluid)
    assert res.bounds.window is not None and res.windowed.pph <= res.bounds.window


def test_a_windowed_reference_replays_from_its_stored_play(cell: Path, solved) -> None:
    res, cache = solved
    assert res.kind is ReferenceKind.WINDOWED and res.certificate == "play"  # this cell, these budgets
    assert res.windowed.pph > res.cyclic.pph
    play = Path(res.play)
    entry = CacheDirs.entry(cache, resolve_scenario(str(cell)), SolveSettings.from_dict(res.settings))
    assert play.parent == cache and play.name == entry.name[: -len(".json")] + PLAY_SUFFIX
    stored = load_play(play, str(cell))
    assert replay_actions(str(cell), stored.actions) == res.pph == stored.pph
    d = json.loads(entry.read_text())
    # named relative to its entry, everywhere the entry names it: no path of this machine in the cache
    assert d["best_known_play"] == d["windowed"]["play"] == d["certificate"]["play"] == play.name
    assert str(cache) not in entry.read_text()


def test_cache_round_trip_keeps_the_reference_and_finds_the_play(cell: Path, solved) -> None:
    res, cache = solved
    said: list[str] = []
    again = solve(str(cell), cache_dir=cache, progress=said.append, **SMALL)
    assert len(said) == 1 and said[0].startswith("read from the cache")
    assert again.to_dict() == res.to_dict()
    found = cached_optimum(str(cell), cache_dir=cache)
    assert found is not None and found.play == res.play
    assert found.kind is res.kind and found.pph == res.pph
    rec = OptimumResult.from_dict(json.loads(json.dumps(res.to_dict())))
    assert rec == res and rec.reference is not None and rec.reference.kind is res.kind
    assert rec.reference.pph == res.pph and rec.to_dict()["reference"] == res.kind.value
    assert res.play is not None  # a windowed reference (asserted above): an entry whose play is gone is no entry
    moved = Path(res.play).rename(cache / "elsewhere")
    try:
        assert cached_optimum(str(cell), cache_dir=cache) is None
    finally:
        moved.rename(res.play)


def test_play_out_keeps_the_certificate_without_the_cache(
    cell: Path, solved, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``solve --no-cache --play-out FILE`` keeps nothing but FILE, which ``replay --actions`` re-checks; from the
    cache, ``--play-out`` copies the entry's play."""
    res, cache = solved
    assert res.kind is ReferenceKind.WINDOWED  # this cell, these budgets
    fresh = tmp_path / "fresh.play.json"
    assert main(["solve", str(cell), "--json", "--no-cache", "--play-out", str(fresh), *SMALL_FLAGS]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["best_known_play"] == d["windowed"]["play"] == d["certificate"]["play"] == str(fresh)
    assert d["pph"] == d["best_known_pph"] == res.pph and d["kind"] == "windowed"
    assert main(["replay", str(cell), "--actions", str(fresh), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["pph"] == res.pph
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
    twice = solve(str(cell), cache=False, **SMALL)
    assert twice.play is None  # nothing stored without a cache
    assert _values(twice) == _values(res)
    for key in ("deterministic_time", "windowed_budget", "heuristic_steps", "bound_version", "model_version"):
        assert key in res.settings and "time_limit" not in res.settings


def test_the_windowed_search_in_a_second_process_gives_the_same_result(cell: Path, solved) -> None:
    """``jobs=2`` runs the windowed search beside the cyclic stage; every value is the one of ``jobs=1``, and
    no child process is left behind."""
    res, _ = solved
    said: list[str] = []
    beside = solve(str(cell), cache=False, jobs=2, progress=said.append, **SMALL)
    assert any("second process" in m for m in said)
    assert _values(beside) == _values(res)
    assert not multiprocessing.active_children()


def test_a_proven_cell_stops_the_speculative_search() -> None:
    """On a cell the cyclic stage proves, the windowed search started beside it is stopped, not waited for."""
    said: list[str] = []
    res = solve("paper-set-1", cache=False, jobs=2, progress=said.append, windowed_budget=400)
    assert res.proven and res.windowed.pph is None and "proved" in res.windowed.message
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
    for key in ("kind", "pph", "bound_pph", "gap", "certificate", "why", "cyclic", "windowed", "bounds", "rules"):
        assert key in d
    for alias in ("upper_bound_pph", "best_known_pph", "reference", "window_bound_pph", "best_known_play"):
        assert alias in d
    assert d["windowed"].keys() >= {"pph", "source", "evaluations", "decisions", "budget", "play", "message"}
    assert d["rules"]["best"] == res.rules.best and d["bounds"]["window"] == d["window_bound_pph"]
    assert d["kind"] == d["reference"] == res.kind.value and d["best_known_play"] == res.play
    assert (d["pph"], d["bound_pph"], d["gap"]) == (res.pph, res.bound_pph, res.gap)
    assert main(["solve", str(cell), "--cache-dir", str(cache), *SMALL_FLAGS]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].endswith(f"{res.reference.describe()}, gap {100 * res.gap:.2f}%")


def test_evaluate_and_check_carry_the_kind(
    cell: Path, solved, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    res, cache = solved
    monkeypatch.setenv("MPCBENCH_OPTIMUM_CACHE", str(cache))
    assert main(["evaluate", "--controller", "fifo", "--scenario", str(cell), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["reference"] == res.kind.value and d["reference_pph"] == res.pph
    assert d["window_bound_pph"] == res.bounds.window and d["reference_gap"] == pytest.approx(res.gap)
    from mpcbench.check import OptimumRef

    ref = OptimumRef.from_record(OptimumResult.from_dict(res.to_dict()))
    assert ref.reference.kind is res.kind and res.kind.value in ref.label


def test_a_stochastic_cell_has_its_availability_bound_and_no_window_bound(tmp_path: Path) -> None:
    res = solve("paper-set-1-breakdowns", cache_dir=tmp_path, **SMALL)
    assert res.kind is ReferenceKind.AVAILABILITY and res.to_dict()["best_known_pph"] is None and res.gap is None
    assert res.bounds.window is None and res.windowed.pph is None and res.play is None
    assert res.pph == res.bounds.long_run and res.cyclic.pph is None and res.cyclic.message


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
    assert res.play is not None  # a windowed reference: a play to keep
    from mpcbench.baselines import optimum

    from mpcbench.sweep import jobs

    monkeypatch.setattr(optimum, "solve", lambda sc, **kw: res)
    sc = resolve_scenario(str(cell))
    job = jobs.Job("solve", str(cell), sc.name, sc.content_hash, "optimum", "optimum", None, "{}")
    rec = jobs.run_solve(job, sc, tmp_path, {})
    assert rec.reference is not None and rec.kind is ReferenceKind.WINDOWED and rec.play is not None
    assert not Path(rec.play).is_absolute()  # relative to the store: no machine path in it
    assert rec.to_dict()["certificate"]["play"] == rec.play
    assert (tmp_path / rec.play).read_bytes() == Path(res.play).read_bytes()
    assert rec.pph == res.pph and rec.sweep is not None and rec.sweep.deterministic is None


def test_a_stored_play_of_the_same_search_is_reused(cell: Path, solved) -> None:
    """Other settings (here the heuristics' budget; in practice a new bound version) miss the entry but not
    the windowed search, which does not depend on them: its stored play is replayed instead of searched."""
    res, cache = solved
    assert res.play is not None  # a windowed reference: its play is stored
    said: list[str] = []
    other = solve(str(cell), cache_dir=cache, progress=said.append, **{**SMALL, "heuristic_steps": 5_000})
    assert any("stored play of the same search" in m for m in said)
    assert (other.windowed.pph, other.windowed.source, other.rules.pph) == (
        res.windowed.pph,
        res.windowed.source,
        res.rules.pph,
    )
    assert other.windowed.decisions == res.windowed.decisions and other.settings != res.settings


def test_an_entry_of_another_model_version_is_solved_again(cell: Path, solved, tmp_path: Path) -> None:
    """An entry of another model version is never reused, whatever its name: not under its own settings' key,
    nor renamed to this version's key (its settings do not match); the cell is solved again (CP-SAT runs), to
    the result of solving from scratch. No version's entry is read in place of another's."""
    res, _ = solved
    sc = resolve_scenario(str(cell))
    old_settings = {**res.settings, "model_version": MODEL_VERSION - 1}
    old_key = hashlib.sha256(json.dumps(old_settings, sort_keys=True).encode()).hexdigest()[:12]
    stale = res.to_dict()
    stale["settings"] = old_settings
    stale["cyclic"] = {**stale["cyclic"], "pph": 1.0}  # a value this version would not give
    stale["windowed"] = {**stale["windowed"], "pph": 1.0, "play": None}
    (tmp_path / f"{res.content_hash}-{old_key}.json").write_text(json.dumps(stale))
    renamed = CacheDirs.entry(tmp_path, sc, SolveSettings.from_dict(res.settings))
    renamed.write_text(json.dumps(stale))
    said: list[str] = []
    again = solve(str(cell), cache_dir=tmp_path, progress=said.append, **SMALL)
    assert not any(m.startswith("read from the cache") for m in said)
    assert any(m.startswith("K=") for m in said)  # CP-SAT: solved again
    assert _values(again) == _values(res)
    assert json.loads(renamed.read_text())["settings"] == res.settings  # the stale entry is overwritten
