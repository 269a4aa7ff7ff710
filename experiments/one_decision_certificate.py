"""Does the certificate's potential reproduce the fluid bound with blocks of one decision, and where not, why?

The certificate (:mod:`mpcbench.certificate`) with ``k = 1`` and a potential in the span of its features should,
where those features can express the fluid LP's dual, certify the fluid bound or better. With the features of
certificate version 1, ``k = 10`` and 60 rounds of constraint generation it came out above the fluid bound on 6 of
the 28 exactly solved cells of ``exact-optimum-where-the-wpcs-bind``. This script separates the two possible
causes, rounds that have not converged or a potential that cannot express the bound: it solves the ``k = 1`` LP
whole, one row per edge of the whole reachable graph (:func:`mpcbench.certificate.one_step_certificate`, a valid bound), on

* every cell of that experiment with an exact optimum (its ``cells.json`` gives the cells, the exact optimum, the
  fluid bound and the ``k = 10`` certificate), and
* for every cell there with two product types, the same cell with one type only (its release sequence replaced by
  that type alone): fluid bound, exact optimum (``optimum_of_graph``: Howard, replay-checked) and the one-decision
  certificate. If the single-type variants reproduce the fluid bound and the mixed cells do not, what the
  potential misses is in the mix.

The graphs are built by :func:`mpcbench.certificate.full_graph`, or read from ``--graphs`` where that experiment
saved them with today's features (``CERTIFICATE_VERSION``; else built and saved there). One child process per cell (a graph's memory is given back).
Resumable: a row already in ``OUT/cells.json`` is kept. Writes ``OUT/cells.json``, ``OUT/run.json`` (the commit
of the code that made the rows) and ``OUT/README.md`` (from the data, :func:`readme`).

    python experiments/one_decision_certificate.py --out experiments/results/one-decision-certificate-against-the-fluid-bound
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from exact_where_the_wpcs_bind import MAX_WPCS, graph_for, scenario  # noqa: E402

from mpcbench.atomic import write_atomic, write_json_atomic  # noqa: E402
from mpcbench.families import generate  # noqa: E402
from mpcbench.progress import Progress  # noqa: E402
from mpcbench.relaxation import fluid_bound_pph  # noqa: E402
from mpcbench.scenario import Scenario, parse_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
GROUND_TRUTH = ROOT / "experiments" / "results" / "exact-optimum-where-the-wpcs-bind" / "cells.json"
MAX_STATES = 1_000_000


def single_type(family: str, seed: int, product: str) -> Scenario:
    """The cell of ``family`` and ``seed`` (as the ground-truth experiment generates it) releasing ``product``
    only."""
    data = tomllib.loads(generate(family, seed, wpcs="binding", max_wpcs=MAX_WPCS))
    data["release_sequence"] = [product]
    data["name"] = f"{data['name']}-{product}-only"
    return parse_scenario(data, data["name"])


def _cert(c: Any) -> dict[str, Any]:
    return {
        "status": c.status, "pph": c.pph, "lp_pph": c.lp_pph, "window_pph": c.window_pph, "violation": c.violation,
        "features": c.features, "rows": c.constraints, "theta_at_box": c.theta_at_box, "solve_s": round(c.solve_s, 1),
    }  # fmt: skip


def original_row(family: str, seed: int, graphs: Path | None) -> dict[str, Any]:
    from mpcbench.certificate import full_graph, one_step_certificate

    sc = scenario(family, seed)
    if graphs is not None:
        g = graph_for(sc, graphs, MAX_STATES)
    else:
        built = full_graph(sc, MAX_STATES)
        g = None if built is None else built[0]
    if g is None:
        raise RuntimeError(f"{sc.name}: more than {MAX_STATES} states")
    return {"cell": sc.name, "states": g.n_states, "one_step": _cert(one_step_certificate(g))}


def variant_row(family: str, seed: int, product: str) -> dict[str, Any]:
    from mpcbench.baselines.optimum.exact import optimum_of_graph

    from mpcbench.certificate import full_graph, one_step_certificate

    sc = single_type(family, seed, product)
    built = full_graph(sc, MAX_STATES)
    if built is None:
        return {"cell": sc.name, "states": None, "fluid_pph": fluid_bound_pph(sc)}
    cg, g = built
    exact = optimum_of_graph(sc, g)
    return {
        "cell": sc.name, "states": cg.n_states, "fluid_pph": fluid_bound_pph(sc), "exact_pph": exact.pph,
        "one_step": _cert(one_step_certificate(cg)),
    }  # fmt: skip


def readme(rows: dict[str, dict[str, Any]], truth: dict[str, dict[str, Any]], commit: str) -> str:
    """The folder's README, from its rows and the ground-truth rows they refer to."""
    out = [
        "# Does the certificate's potential reproduce the fluid bound with blocks of one decision?",
        "",
        f"Made by the code of `{commit}` with `python experiments/one_decision_certificate.py --out "
        "experiments/results/one-decision-certificate-against-the-fluid-bound` (the script's docstring says how). "
        "One decision: the certificate's LP with `k = 1` solved whole, one row per edge of the whole reachable "
        "graph (`mpcbench.certificate.one_step_certificate`, a bound). Fluid, exact and `k = 10` (60 rounds of "
        "constraint generation): from `../exact-optimum-where-the-wpcs-bind/cells.json`. Above fluid: the "
        "one-decision certificate less the fluid bound, in PPH.",
        "",
        "| cell | types | states | fluid | exact | k = 10 | one decision | above fluid |",
        "|---|---|---|---|---|---|---|---|",
    ]
    by_types: dict[int, list[float]] = {1: [], 2: []}
    better = 0
    originals = [(name, r) for name, r in rows.items() if name in truth]
    for name, r in sorted(originals):
        t = truth[name]
        one = r["one_step"]["pph"]
        k10 = t["certificate"]["10"]["pph"]
        better += one < k10
        by_types[t["types"]].append(one - t["fluid_pph"])
        out.append(
            f"| {name} | {t['types']} | {r['states']} | {t['fluid_pph']:.2f} | {t['exact_pph']:.2f} | {k10:.2f} | "
            f"{one:.2f} | {one - t['fluid_pph']:+.2f} |"
        )
    out += [
        "",
        "Single-type variants of the two-type cells (the release sequence replaced by one type):",
        "",
        "| cell | states | fluid | exact | one decision | above fluid |",
        "|---|---|---|---|---|---|",
    ]
    variants = [r for name, r in rows.items() if name not in truth]
    v_above = []
    for r in sorted(variants, key=lambda r: r["cell"]):
        if r.get("states") is None:
            out.append(f"| {r['cell']} | more than {MAX_STATES} | {r['fluid_pph']:.2f} | - | - | - |")
            continue
        one = r["one_step"]["pph"]
        v_above.append(one - r["fluid_pph"])
        out.append(
            f"| {r['cell']} | {r['states']} | {r['fluid_pph']:.2f} | {r['exact_pph']:.2f} | {one:.2f} | "
            f"{one - r['fluid_pph']:+.2f} |"
        )
    one_t, two_t = by_types[1], by_types[2]
    k10_above = sum(
        truth[n]["certificate"]["10"]["pph"] > truth[n]["fluid_pph"]
        for n, r in originals
        if truth[n]["types"] > 1 and r["one_step"]["pph"] - truth[n]["fluid_pph"] > 0.01
    )
    tol = 0.01  # PPH: "reproduces" within the solver's tolerance and the certificate's rounding margin
    mixed_above = [x for x in two_t if x > tol]
    out += [
        "",
        "**Result.**",
        "",
        f"- One product type ({len(one_t)} cells): the one-decision certificate is {min(one_t):+.2f} to "
        f"{max(one_t):+.2f} PPH against the fluid bound.",
        f"- Two product types ({len(two_t)} cells): {min(two_t):+.2f} to {max(two_t):+.2f} PPH, more than "
        f"{tol} PPH above it on {len(mixed_above)}.",
        f"- The single-type variants of those cells ({len(v_above)} graphs): {min(v_above):+.2f} to "
        f"{max(v_above):+.2f} PPH against their fluid bound.",
        (
            f"- The `k = 10` certificate of 60 rounds is at or below it on all {len(originals)} cells, as a "
            "converged one must be (a `k`-decision block is a sum of one-decision rows): longer blocks gain there."
            if not better
            else f"- Below the `k = 10` certificate of 60 rounds on {better} of the {len(originals)} cells: there "
            "the rounds had not converged (a `k`-decision block is a sum of one-decision rows, so a converged "
            "`k = 10` certificate is at most the one-decision one)."
        ),
        "",
    ]
    if max(one_t + two_t + v_above) <= tol:
        out += [
            "So on every cell here the features express the fluid bound's potential: with one-decision blocks the "
            f"certificate reproduces the fluid bound (within {tol} PPH) or improves on it, with one product type "
            "or two. Longer blocks are what can take it further below.",
            "",
        ]
    elif max(one_t + v_above) <= tol and mixed_above:
        out += [
            "So the features express the fluid bound's potential on every cell here that releases one type, and "
            f"not on {len(mixed_above)} of the {len(two_t)} that mix two: what the potential misses is in the mix. "
            "On those cells only longer blocks can bring the certificate below the fluid bound; at `k = 10` with 60 "
            f"rounds they stayed above it on {k10_above} of them.",
            "",
        ]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--graphs", type=Path, default=None, help="saved graphs of the ground-truth experiment")
    ap.add_argument("--jobs", type=int, default=2, help="cells at once (one child process each)")
    ap.add_argument("--cells", nargs="*", default=None, help="only these ground-truth cells (default: all)")
    args = ap.parse_args(argv)
    truth = json.loads(GROUND_TRUTH.read_text())
    args.out.mkdir(parents=True, exist_ok=True)
    out = args.out / "cells.json"
    rows: dict[str, dict[str, Any]] = json.loads(out.read_text()) if out.is_file() else {}
    jobs: list[tuple[str, Any, tuple[Any, ...]]] = []
    for name, t in sorted(truth.items(), key=lambda kv: kv[1].get("states") or 0):
        if t.get("exact_pph") is None or (args.cells is not None and name not in args.cells):
            continue
        if name not in rows:
            jobs.append((name, original_row, (t["family"], t["seed"], args.graphs)))
        if t["types"] > 1:
            sc = scenario(t["family"], t["seed"])
            for p in sc.products:
                v = f"{name}-{p.name}-only"
                if v not in rows:
                    jobs.append((v, variant_row, (t["family"], t["seed"], p.name)))
    bar = Progress(len(jobs), "one-decision certificates", unit="cells")
    with ProcessPoolExecutor(max_workers=args.jobs, max_tasks_per_child=1) as pool:
        futures = [(name, pool.submit(fn, *a)) for name, fn, a in jobs]
        for name, fut in futures:
            rows[name] = fut.result()
            write_json_atomic(out, rows, indent=1)
            bar.update()
    bar.close()
    commit = code_commit()
    write_json_atomic(args.out / "run.json", {"commit": commit})
    write_atomic(args.out / "README.md", regenerate(args.out))
    return 0


def code_commit() -> str:
    """The commit of the code that runs: ``HEAD``, ``-dirty`` when a tracked file outside ``experiments/results``
    differs from it (the outputs an experiment rewrites in place say nothing of its code)."""

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=ROOT, check=True).stdout.strip()

    head = git("rev-parse", "--short=7", "HEAD")
    changed = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":!experiments/results")
    return head + ("-dirty" if changed else "")


def regenerate(folder: Path) -> str:
    """The README of ``folder`` from its committed data (what ``tests/test_claims.py`` compares)."""
    rows = json.loads((folder / "cells.json").read_text())
    return readme(rows, json.loads(GROUND_TRUTH.read_text()), json.loads((folder / "run.json").read_text())["commit"])


if __name__ == "__main__":
    sys.exit(main())
