"""On the family cells, how much of the gap between the fluid bound and the best known could the potential
certificate close at most? The sampled LP (no bound itself), against the stopping rule.

No family cell's reachable graph can be enumerated, so the certificate of :mod:`mpcbench.certificate` cannot
be made a bound there. What can be measured is :func:`mpcbench.certificate.sampled_certificate`: the same LP
over ``(lam, theta)`` with its ``k``-decision plays only from a pool of sampled states (the four rules' plays,
random-rule plays with one random action in five, and every state of a stretch of the best-known play where it
is stored). Fewer
constraints than over every reachable state (every ``k``-decision play of a root lies inside the pool's
neighbourhood, so each row is a row of the full LP), so the LP's ``lam`` at any round (``lp_pph``) is at most
what the certificate over every reachable state with the same features, ``k`` and box would prove: the share of
the gap it closes is an upper limit on that certificate's share. ``pph`` (the rate raised until no pool play
violates) is no bound and no limit; it is reported beside.

Per cell, into ``--out/cells.json`` and ``summary.md``: the fluid bound, the best known (from
``--reference``, a ``cells.json`` of ``gap_by_binding_resource.py``), and per ``--k`` the estimate, the
states and roots, and the share of the gap it closes, ``(fluid - estimate) / (fluid - best known)``.
Resumable per (cell, k); an estimate made by another ``CERTIFICATE_VERSION`` is made again (a cell's fluid bound
and best known are kept from when its row was made).

    python experiments/certificate_on_family_cells.py --cells line-6-seed0 jobshop-6-seed0 --k 4,6,8 --out experiments/results/certificate-estimate-on-family-cells
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from exact_where_the_wpcs_bind import play_pool

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.certificate import CERTIFICATE_VERSION, sampled_certificate
from mpcbench.progress import Progress
from mpcbench.relaxation import fluid_bound
from mpcbench.scenario import Scenario, parse_scenario, resolve_scenario
from mpcbench.sim import Cell

REPO = Path(__file__).resolve().parent.parent


def cell_scenario(name: str) -> Scenario:
    """A bundled cell, or ``<family>-seed<N>`` generated."""
    try:
        return resolve_scenario(name)
    except Exception:
        import tomllib

        from mpcbench.families import generate

        family, _, seed = name.rpartition("-seed")
        return parse_scenario(tomllib.loads(generate(family, int(seed))), name)


def best_play_states(sc: Scenario, stretch: int) -> list[Cell]:
    """Every state of ``stretch`` consecutive decisions of the stored best-known play (the committed optimum
    cache), from the middle of the play, if there is one: its blocks then telescope along the best play."""
    from mpcbench.baselines.optimum.play import load_play

    plays = sorted((REPO / "results" / "optimum-cache").glob(f"{sc.content_hash}-*.play.json"))
    if not plays:
        return []
    play = load_play(plays[-1], sc)
    cell = Cell(sc)
    out = []
    first = max(0, len(play.actions) // 2 - stretch // 2)
    for i, a in enumerate(play.actions[: first + stretch]):
        if cell.deadlock:
            break
        cell.step(a)
        if i >= first:
            out.append(cell.clone())
    return out


def row(name: str, k: int, decisions: int, every: int, random_plays: int, stretch: int, rounds: int, max_states: int):
    sc = cell_scenario(name)
    t0 = time.process_time()
    best = best_play_states(sc, stretch)
    pool = play_pool(sc, decisions, every, random_plays) + best
    c = sampled_certificate(sc, pool, k=k, rounds=rounds, max_states=max_states)
    return {
        "status": c.status, "k": k, "lp_pph": c.lp_pph, "pph": c.pph, "roots": c.roots, "states": c.states,
        "rounds": c.rounds, "constraints": c.constraints, "features": c.features, "message": c.message,
        "best_play_roots": len(best), "pph_over_pool": c.pph,
        "cpu_s": round(time.process_time() - t0, 1), "version": CERTIFICATE_VERSION,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cells", nargs="+", required=True, help="bundled names or <family>-seed<N>")
    ap.add_argument("--k", default="4,6,8", help="decisions per block (comma-separated)")
    ap.add_argument("--decisions", type=int, default=2000, help="decisions of each sampled play")
    ap.add_argument("--every", type=int, default=20, help="a root every so many decisions of a play")
    ap.add_argument("--random-plays", type=int, default=4, help="random-rule plays besides the four rules'")
    ap.add_argument("--stretch", type=int, default=1000, help="consecutive decisions of the best-known play, all roots")
    ap.add_argument("--rounds", type=int, default=60, help="LP rounds")
    ap.add_argument("--max-states", type=int, default=1_500_000, help="states of the pool's neighbourhoods")
    ap.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="best known values for cells not yet in OUT (cells.json of gap_by_binding_resource.py)",
    )
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    out = args.out / "cells.json"
    rows: dict[str, Any] = json.loads(out.read_text()) if out.exists() else {}
    refs = {r["cell"]: r for r in json.loads(args.reference.read_text())} if args.reference else {}
    ks = [int(k) for k in args.k.split(",")]

    def pending(c: str, k: int) -> bool:  # not made yet, or made by the code of another certificate version
        return rows.get(c, {}).get("sampled", {}).get(str(k), {}).get("version") != CERTIFICATE_VERSION

    todo = [(c, k) for c in args.cells for k in ks if pending(c, k)]
    bar = Progress(len(todo), "sampled certificate", unit="runs")
    for name, k in todo:
        if name not in rows:
            sc = cell_scenario(name)
            fb = fluid_bound(sc)
            ref = refs.get(name, {})
            rows[name] = {
                "cell": name, "stations": sc.n_machines, "n_agv": sc.n_agv, "n_wpc": sc.n_wpc, "fluid_pph": fb.pph,
                "fluid_wpc_use": fb.wpc_util, "best_known_pph": ref.get("best_known_pph"),
                "reference": ref.get("reference"), "sampled": {},
            }  # fmt: skip
        with ProcessPoolExecutor(max_workers=1, max_tasks_per_child=1) as pool:
            job = pool.submit(
                row, name, k, args.decisions, args.every, args.random_plays, args.stretch, args.rounds, args.max_states
            )
            rows[name]["sampled"][str(k)] = job.result()
        write_json_atomic(out, rows, indent=1)
        bar.update()
    bar.close()
    cmd = "python experiments/certificate_on_family_cells.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        "# The sampled certificate LP on family cells: a lower limit on what the certificate could prove (no bound)",
        "",
        f"Command: `{cmd}`",
        "",
        "Estimate: the sampled LP's value, at most what the certificate over every reachable state with the same "
        "features, k and box proves. Closed: (fluid - estimate) / (fluid - best known), the most "
        "that certificate could close of the gap to the best known.",
        "",
        "| cell | stations / AGVs / WPCs | fluid (WPC use) | best known | "
        + " | ".join(f"k={k}: estimate (closed), roots / states" for k in ks)
        + " |",
        "|---|---|---|---|" + "---|" * len(ks),
    ]
    for r in rows.values():
        fl, best = r["fluid_pph"], r["best_known_pph"]
        cols = []
        for k in ks:
            s = r["sampled"].get(str(k))
            if s is None or s["lp_pph"] is None:
                cols.append("-")
                continue
            closed = f"{(fl - s['lp_pph']) / (fl - best):.0%}" if best and fl > best else "-"
            cols.append(f"{s['lp_pph']:.2f} ({closed}), {s['roots']} / {s['states']}")
        lines.append(
            f"| {r['cell']} | {r['stations']} / {r['n_agv']} / {r['n_wpc']} | {fl:.2f} ({r['fluid_wpc_use']:.2f}) | "
            f"{best if best is not None else '-'} ({r['reference'] or '-'}) | " + " | ".join(cols) + " |"
        )
    write_atomic(args.out / "summary.md", "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
