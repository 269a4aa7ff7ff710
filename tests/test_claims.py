"""Numbers quoted in the docs come from the committed data: each quoted value is compared with the record or cache
entry it was taken from, so that a regenerated entry whose values moved fails here until the prose is updated.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

from mpcbench.scenario import resolve_scenario

REPO = Path(__file__).resolve().parents[1]
ELLIPSIS = "…"


def _json_blocks(path: Path) -> list[str]:
    return re.findall(r"```json\n(.*?)\n```", path.read_text(encoding="utf-8"), flags=re.S)


def _same(shown: Any, actual: Any, where: str) -> list[str]:
    """Where ``shown`` (an abridged copy: ``"…"`` stands for anything, a number is rounded as written, a string
    that ends in ``…`` is a prefix) differs from ``actual``."""
    if shown == ELLIPSIS or shown == [ELLIPSIS]:
        return []
    if isinstance(shown, dict):
        if not isinstance(actual, dict):
            return [f"{where}: a dict in the docs, {actual!r} in the data"]
        out = []
        for k, v in shown.items():
            if k == ELLIPSIS:
                continue
            if k not in actual:
                out.append(f"{where}.{k}: not in the data")
            else:
                out += _same(v, actual[k], f"{where}.{k}")
        return out
    if isinstance(shown, bool) or shown is None:
        return [] if shown is actual else [f"{where}: {shown!r} in the docs, {actual!r} in the data"]
    if isinstance(shown, (int, float)):
        if not isinstance(actual, (int, float)) or isinstance(actual, bool):
            return [f"{where}: {shown!r} in the docs, {actual!r} in the data"]
        text = repr(shown)
        digits = len(text.partition(".")[2]) if "." in text else 0
        ok = math.isclose(round(actual, digits), shown, abs_tol=10 ** -(digits + 3))
        return [] if ok else [f"{where}: {shown!r} in the docs, {actual!r} in the data"]
    if isinstance(shown, str):
        if shown.endswith(ELLIPSIS) or ELLIPSIS in shown:
            head = shown.split(ELLIPSIS)[0]
            ok = isinstance(actual, str) and actual.startswith(head)
        else:
            ok = shown == actual
        return [] if ok else [f"{where}: {shown!r} in the docs, {actual!r} in the data"]
    if isinstance(shown, list):
        if not isinstance(actual, list) or len(shown) != len(actual):
            return [f"{where}: a list of {len(shown)} in the docs, {actual!r:.80} in the data"]
        return [e for i, (a, b) in enumerate(zip(shown, actual, strict=True)) for e in _same(a, b, f"{where}[{i}]")]
    return [f"{where}: {shown!r} not compared"]


def test_the_optimum_docs_example_is_the_committed_cache_entry_of_its_cell() -> None:
    """docs/optimum.md's abridged result of ``line-6-seed0``: every value it shows is the committed cache entry's."""
    (block,) = _json_blocks(REPO / "docs" / "optimum.md")
    shown = json.loads(block)
    sc = resolve_scenario(shown["scenario"])
    assert shown["content_hash"] == sc.content_hash
    (entry,) = sorted((REPO / "results" / "optimum-cache").glob(f"{sc.content_hash}-*[0-9a-f].json"))
    actual = json.loads(entry.read_text(encoding="utf-8"))
    assert _same(shown, actual, "result") == []


def test_the_claims_comparison_fails_on_a_moved_value() -> None:
    """The comparison itself: a number, a string, a prefix and a missing key that differ are each found."""
    actual = {"a": 73.2999, "b": "best play: linear", "c": [1, 2], "d": None}
    assert _same({"a": 73.3, "b": "best play: …", "c": [ELLIPSIS], "d": None}, actual, "r") == []
    assert _same({"a": 73.4}, actual, "r") == ["r.a: 73.4 in the docs, 73.2999 in the data"]
    assert _same({"b": "best cycle: …"}, actual, "r") != []
    assert _same({"e": 1}, actual, "r") == ["r.e: not in the data"]
    assert _same({"d": False}, actual, "r") != []


# -- docs/paper-comparison.md: the reference run's ppo-paper records, set by set ------------------------------------
def _records(cell: str, label: str) -> list[dict[str, Any]]:
    paths = sorted((REPO / "results" / "records" / cell / label).glob("seed-*.json"))
    recs = [json.loads(p.read_text(encoding="utf-8")) for p in paths]
    return sorted(recs, key=lambda r: r["seed"])


def _words(seeds: list[int]) -> str:
    """``[2, 3, 6, 7]`` -> ``2, 3, 6 and 7``."""
    text = [str(s) for s in seeds]
    return text[0] if len(text) == 1 else ", ".join(text[:-1]) + " and " + text[-1]


def _bullet(text: str, n: int) -> str:
    """The bullet of paper set ``n`` (``* **Set n** ...`` up to the next bullet or paragraph)."""
    m = re.search(rf"^\* \*\*Set {n}\*\* .*?(?=^\* |^\n)", text, flags=re.S | re.M)
    assert m, f"no bullet for set {n}"
    return " ".join(m.group(0).split())


def test_paper_comparison_quotes_the_reference_runs_ppo_paper_records() -> None:
    """Per paper set: the greedy mean, how many of the 10 seeds reach the optimum, and which seeds play which slower
    cycle; the episodes at which the convergence criterion stopped them; Fig. 5's counts per environment count."""
    text = (REPO / "docs" / "paper-comparison.md").read_text(encoding="utf-8")
    optima = {1: 72.0, 2: 72.0, 3: 36.0, 4: 36.0, 5: 72.0}
    episodes = []
    for n, opt in optima.items():
        recs = _records(f"paper-set-{n}", "ppo-paper")
        assert len(recs) == 10
        pph = [r["result"]["pph"] for r in recs]
        episodes += [r["result"]["train"]["episodes"] for r in recs]
        at = sum(p >= 0.99 * opt for p in pph)
        bullet = _bullet(text, n)
        assert f"reference {sum(pph) / len(pph):.1f}, {at} of 10 seeds at {opt:g}" in bullet, bullet
        for slower in sorted({p for p in pph if p < 0.99 * opt}):
            seeds = [r["seed"] for r in recs if r["result"]["pph"] == slower]
            assert f"{slower:.1f}" in bullet and f"seeds {_words(seeds)}" in bullet, (slower, seeds, bullet)
    assert f"after {min(episodes)}-{max(episodes)} episodes" in " ".join(text.split())
    fig5 = {2: "ppo-paper-envs2", 4: "ppo-paper", 6: "ppo-paper-envs6"}
    counts = {k: sum(r["result"]["pph"] >= 0.99 * 72 for r in _records("paper-set-1", v)) for k, v in fig5.items()}
    flat = " ".join(text.split())
    assert f"reach 72 in {counts[2]} of 10 runs with 2 environments" in flat
    assert f"{counts[4]} of 10 with 4 (`results/records/paper-set-1/ppo-paper/`) and {counts[6]} of 10 with 6" in flat
    cycles = {len(r["result"]["strategy"]["cycle"]) for n in (1, 2, 5) for r in _records(f"paper-set-{n}", "ppo-paper")}
    assert cycles == {6} and "a 6-action cycle in all 10 seeds of sets 1, 2 and 5" in flat


# -- README.md: the reference run's learned agents ---------------------------------------------------------------------
def _readme() -> str:
    return " ".join((REPO / "README.md").read_text(encoding="utf-8").split())


def _table4() -> Any:
    from mpcbench.report import load_store, table4

    return table4(load_store(REPO / "results"))[1].set_index("set")


def test_readme_quotes_ppo_paper_greedy_and_sampled_from_the_records() -> None:
    """The sampled and greedy means of ``ppo-paper`` on sets 1-5 as Table 4 computes them, and the seeds of set 1
    that settle in the slower steady state."""
    num = _table4()
    sets = [f"paper-set-{i}" for i in range(1, 6)]
    sampled = " / ".join(f"{num.loc[s, 'sampled_pph']:.1f}" for s in sets)
    greedy = " / ".join(f"{num.loc[s, 'learned_pph']:.1f}" for s in sets)
    text = _readme()
    assert f"checkpoints score {sampled} PPH on sets 1-5 (greedy {greedy};" in text
    slow = [r for r in _records("paper-set-1", "ppo-paper") if r["result"]["pph"] < 0.99 * 72]
    assert {r["result"]["pph"] for r in slow} == {37.9}
    assert f"greedy from the empty cell {len(slow)} of its 10 seeds settle into a slower steady state" in text


def test_readme_quotes_ppo_against_the_best_rule_from_the_records() -> None:
    """Each ``(ppo X against RULE Y)`` of the README's paragraph on ``ppo`` is Table 4's mean of ``ppo`` and the
    best classical rule's PPH on that cell, and its count of cells at the optimum in 10 of 10 seeds holds."""
    from mpcbench.report import load_store
    from mpcbench.report_data import best_classical, cell_stats

    data = load_store(REPO / "results")
    num = _table4()
    text = _readme()
    quoted = re.findall(r"`([a-z0-9-]+)` \(([\d.]+) against ([a-z-]+) ([\d.]+)", text)
    assert len(quoted) >= 3, quoted
    for cell, ppo, rule, value in quoted:
        best = best_classical({c: cell_stats(recs, None) for (sc, c), recs in data.runs.items() if sc == cell})
        assert (f"{num.loc[cell, 'ppo_pph']:.1f}", rule, f"{num.loc[cell, f'{rule}_pph']:.1f}") == (ppo, best, value)
    hard = ["paper-set-1", "paper-set-2", "paper-set-3", "paper-set-4", "paper-set-5", "tight-2wpc", "onebuf-3wpc"]
    hard.append("reentrant-3m")
    assert all(num.loc[c, "ppo_within_1pct"] == num.loc[c, "ppo_seeds"] == 10 for c in hard)
    assert "reaches the optimum on all five paper sets and on the three small hard cells" in text
    defaults = f"{num.loc['flex-alt', 'ppo_pph']:.1f} and {num.loc['mix-2types', 'ppo_pph']:.1f}"
    assert f"(3 seeds), against the defaults' {defaults}," in text


def test_readme_says_which_run_the_reference_run_is() -> None:
    """The commit, the record count and the sweep's minutes that the README gives are the manifest's."""
    manifest = json.loads((REPO / "results" / "manifest.json").read_text(encoding="utf-8"))
    outcome = manifest["outcome"]
    assert manifest["status"] == "complete" and outcome["failed"] == [] and outcome["skipped"] == 0
    commit = manifest["versions"]["git"]
    assert not commit.endswith("-dirty")
    text = _readme()
    minutes = round(outcome["wall_s"] / 60)
    assert (
        f"from an empty store at the clean commit {commit[:7]}, both tiers, {outcome['planned']} records, the optimum "
        f"rows read from the committed cache: its sweep took {minutes} minutes" in text
    )


def _md_rows(text: str) -> list[list[str]]:
    """The rows of the Markdown tables in ``text`` (header and separator rows left out; ``\\|`` is a pipe)."""
    rows = []
    for line in text.splitlines():
        if line.startswith("|") and not set(line) <= set("|-: "):
            rows.append([c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]])
    return rows


def test_experiments_readme_table_of_the_reference_run_is_the_summarys() -> None:
    """The experiment log's table of the cells beyond the paper sets gives, per cell, the reference, the best rule and
    ``ppo`` exactly as the report's ``summary.md`` does (the cells have no ``ppo-paper`` record)."""
    log = (REPO / "experiments" / "README.md").read_text(encoding="utf-8")
    section = log.split("## What do the agents reach on every bundled cell? (the reference run)")[1].split("\n## ")[0]
    summary = _md_rows((REPO / "results" / "summary.md").read_text(encoding="utf-8"))
    header, body = summary[0], {r[0]: r for r in summary[1:]}
    cols = [header.index(c) for c in ("reference PPH", "best classical rule", "ppo (actor-critic)")]
    rows = _md_rows(section)
    assert rows[0] == ["scenario", "reference PPH", "best classical rule", "ppo (actor-critic)"]
    assert len(rows) > 5
    for row in rows[1:]:
        assert row[1:] == [body[row[0]][i] for i in cols], row
        assert body[row[0]][header.index("ppo-paper (the paper's PPO)")] == "—"


def test_experiments_readme_quotes_the_defaults_mean_on_the_alternative_machine_cells() -> None:
    """The ``LARGE_CELL`` paragraph's comparison with the defaults quotes the reference run's ``ppo`` means."""
    num = _table4()
    log = " ".join((REPO / "experiments" / "README.md").read_text(encoding="utf-8").split())
    assert f"the defaults' 10-seed mean in the reference run is {num.loc['flex-alt', 'ppo_pph']:.1f}" in log
    assert (
        f"defaults {num.loc['mix-2types', 'ppo_pph']:.1f}, best rule {num.loc['mix-2types', 'nearest_pph']:.1f}" in log
    )


def test_paper_comparison_quotes_the_kernel_capability_counts() -> None:
    """The counts per set under torch's default kernels (the experiment's summary) and the reference run's."""
    summary = json.loads(
        (REPO / "experiments" / "results" / "kernel-capability-seeds" / "summary.json").read_text(encoding="utf-8")
    )
    per = summary["per_set"]
    default = [per[f"paper-set-{i}"]["default"]["at_optimum"] for i in range(1, 6)]
    ref = [sum(r["result"]["pph"] >= 0.99 * opt for r in _records(f"paper-set-{i}", "ppo-paper")) for i, opt in
           zip(range(1, 6), (72, 72, 36, 36, 72), strict=True)]  # fmt: skip
    reference = [per[f"paper-set-{i}"]["AVX2 (reference run)"]["at_optimum"] for i in range(1, 6)]
    assert reference == ref
    text = " ".join((REPO / "docs" / "paper-comparison.md").read_text(encoding="utf-8").split())
    assert f"the same seeds train to other policies, and {_words(default)} of 10 reach the optimum" in text
    assert f"against the reference run's {_words(ref)}" in text
    assert max(abs(a - b) for a, b in zip(default, ref, strict=True)) <= 2 and "by up to 2 seeds per set" in text
    assert all(d < 9 and r < 9 for i, (d, r) in enumerate(zip(default, ref, strict=True)) if i + 1 in (1, 2, 5))
