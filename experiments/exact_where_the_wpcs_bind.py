"""Where the WPCs bind with a machine, which side is loose: the bound or the search? And how much does the
potential certificate close? Ground truth on 4- and 5-station cells with an exact optimum.

For every cell ``mpcbench generate FAMILY --seed S --wpcs binding --max-wpcs 3`` (families ``line-4``,
``jobshop-4``, ``line-5``, ``jobshop-5``: two AGVs, the WPC count the largest at which the WPCs bind at the
fluid LP's optimum, at most 3) whose decision-state graph has at most ``--max-states`` states, writes to
``--out/cells.json``:

* stage ``exact`` (one child process per cell, so that each graph's memory is given back): the fluid bound and
  its resource use, the window bound, the exact optimum (``optimum_of_graph``: Howard, replay-checked); the
  graph with its features is saved to ``--graphs`` (not committed: hundreds of MB);
* stage ``certificate``: from the saved graph, the certificate (``mpcbench.certificate.certificate_of_graph``
  over every reachable state: a bound) for each ``--k``, and the sampled estimate (``sampled_certificate``,
  roots sampled from the rules' and random plays: no bound) at ``--sampled-k``;
* stage ``solve``: ``solve(sc, cache=False)``'s best known (cyclic and windowed) and its time;
* always: ``summary.md``, the table.

Resumable: a cell already in ``cells.json`` for a stage is skipped (a certificate made by another
``CERTIFICATE_VERSION`` is made again, on a graph built again where the saved one's features are of other code). Exit status 1 when a bound (fluid or
certificate) is below an exact optimum.

    E=experiments/results/exact-optimum-where-the-wpcs-bind
    python experiments/exact_where_the_wpcs_bind.py --stage exact --seeds 0-7 --graphs graphs --out $E
    python experiments/exact_where_the_wpcs_bind.py --stage certificate --seeds 0-7 --graphs graphs --out $E
    python experiments/exact_where_the_wpcs_bind.py --stage solve --seeds 0-7 --graphs graphs --out $E
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.bounds import simple_bounds
from mpcbench.certificate import (
    CERTIFICATE_VERSION,
    CertificateGraph,
    certificate_of_graph,
    full_graph,
    sampled_certificate,
)
from mpcbench.families import EXACT_FAMILIES, generate
from mpcbench.progress import Progress
from mpcbench.relaxation import fluid_bound, window_bound_pph
from mpcbench.scenario import Scenario, parse_scenario
from mpcbench.sim import Cell

RULES = ("fifo", "bottleneck-first", "nearest", "longest-queue")


MAX_WPCS = 3  # more WPCs than 3 with two AGVs: millions of decision states on most of these cells


def scenario(family: str, seed: int) -> Scenario:
    text = generate(family, seed, wpcs="binding", max_wpcs=MAX_WPCS)
    return parse_scenario(tomllib.loads(text), f"{family} seed {seed}")


def cell_name(family: str, seed: int) -> str:
    return f"{family}-seed{seed}-binding-max{MAX_WPCS}"


def play_pool(
    sc: Scenario, decisions: int, every: int, random_plays: int, stretch: int = 300, seed: int = 0
) -> list[Cell]:
    """States along plays from the empty cell: the four rules' and ``random_plays`` plays that follow a
    random rule and take a random valid action one decision in five. Of each play, one state every ``every``
    decisions after the first ``decisions // 4`` (the ramp-up), and every state of its last ``stretch``
    decisions (consecutive roots: the blocks along that stretch telescope, so the estimate cannot drop below
    the stretch's own rate)."""
    from mpcbench.controllers import make_controller

    rng = np.random.default_rng(seed)
    rules = [make_controller(r, sc) for r in RULES]
    pool = []
    plans = [(i, 0.0) for i in range(len(RULES))] + [(int(rng.integers(len(RULES))), 0.2) for _ in range(random_plays)]
    for rule, eps in plans:
        cell = Cell(sc)
        for i in range(decisions):
            if cell.deadlock:
                break
            valid = [a for a, v in enumerate(cell.mask) if v]
            if eps and rng.random() < eps:
                a = valid[int(rng.integers(len(valid)))]
            else:
                a = rules[rule].choose(cell.view, cell.mask)
            cell.advance(a)
            if (i >= decisions // 4 and i % every == 0) or i >= decisions - stretch:
                pool.append(cell.clone())
    return pool


def save_graph(path: Path, cg: CertificateGraph) -> None:
    f = cg.features
    arrays = {
        "src": cg.src, "dst": cg.dst, "seconds": cg.seconds, "products": cg.products, "indptr": cg.indptr,
        "f_data": f.data.astype(np.float32), "f_indices": f.indices, "f_indptr": f.indptr,
        "f_shape": np.asarray(f.shape), "n_agv": np.asarray(cg.n_agv), "version": np.asarray(CERTIFICATE_VERSION),
    }  # fmt: skip
    write_atomic(path, lambda fh: np.savez(fh, **arrays))


def load_graph(path: Path) -> CertificateGraph | None:
    """The graph saved at ``path``, or None when there is none or its features are of another
    ``CERTIFICATE_VERSION`` (a graph saved by other feature code is never used)."""
    if not path.is_file():
        return None
    z = np.load(path)
    if "version" not in z or int(z["version"]) != CERTIFICATE_VERSION:
        return None
    n = len(z["indptr"]) - 1
    feats = csr_matrix((z["f_data"].astype(np.float64), z["f_indices"], z["f_indptr"]), shape=tuple(z["f_shape"]))
    every = np.ones(n, dtype=bool)
    return CertificateGraph(
        z["src"], z["dst"], z["seconds"], z["products"], z["indptr"], feats, every, every, True, int(z["n_agv"])
    )


def exact_row(family: str, seed: int, max_states: int, graphs: Path) -> dict[str, Any]:
    from mpcbench.baselines.optimum.exact import optimum_of_graph

    sc = scenario(family, seed)
    fb = fluid_bound(sc)
    row: dict[str, Any] = {
        "cell": sc.name, "family": family, "seed": seed, "stations": sc.n_machines, "n_agv": sc.n_agv,
        "n_wpc": sc.n_wpc, "types": len(sc.products), "fluid_pph": fb.pph, "fluid_machine_use": fb.machine_util,
        "fluid_wpc_use": fb.wpc_util, "fluid_agv_use": fb.agv_util, "window_bound_pph": window_bound_pph(sc),
        "simple_bound_pph": simple_bounds(sc).best,
    }  # fmt: skip
    t0 = time.process_time()
    built = full_graph(sc, max_states)
    if built is None:
        row.update(states=None, exact_pph=None, note=f"more than {max_states} states")
        return row
    cg, g = built
    ex = optimum_of_graph(sc, g, check=True)
    row.update(
        states=g.n_states, edges=g.n_edges, exact_pph=ex.pph, exact_rate=str(ex.rate), exact_period_s=ex.period_s,
        exact_products=ex.products, exact_cpu_s=round(time.process_time() - t0, 1),
    )  # fmt: skip
    save_graph(graphs / f"{sc.name}.npz", cg)
    return row


def graph_for(sc: Scenario, graphs: Path, max_states: int) -> CertificateGraph | None:
    """The cell's graph with today's features: the one saved in ``graphs`` if it is current, else built (and
    saved); None past ``max_states``."""
    path = graphs / f"{sc.name}.npz"
    cg = load_graph(path)
    if cg is None:
        built = full_graph(sc, max_states)
        if built is None:
            return None
        cg = built[0]
        save_graph(path, cg)
    return cg


def certificate_row(
    family: str, seed: int, graphs: Path, ks: list[int], sampled_k: int, rounds: int, max_states: int
) -> dict[str, Any]:
    sc = scenario(family, seed)
    cg = graph_for(sc, graphs, max_states)
    assert cg is not None, f"{sc.name}: the exact stage found at most {max_states} states"
    certs = {}
    for k in ks:
        t1 = time.process_time()
        c = certificate_of_graph(cg, k=k, rounds=rounds)
        certs[str(k)] = {
            "status": c.status, "pph": c.pph, "lp_pph": c.lp_pph, "window_pph": c.window_pph, "rounds": c.rounds,
            "constraints": c.constraints, "block_s": c.block_s, "features": c.features,
            "cpu_s": round(time.process_time() - t1, 1), "version": CERTIFICATE_VERSION,
        }  # fmt: skip
    del cg
    if sampled_k == 0:
        return {"certificate": certs}
    t1 = time.process_time()
    pool = play_pool(sc, decisions=2000, every=10, random_plays=4)
    s = sampled_certificate(sc, pool, k=sampled_k, rounds=rounds)
    sampled = {
        "status": s.status, "k": sampled_k, "roots": s.roots, "states": s.states, "lp_pph": s.lp_pph, "pph": s.pph,
        "rounds": s.rounds, "cpu_s": round(time.process_time() - t1, 1),
    }  # fmt: skip
    return {"certificate": certs, "sampled": sampled}


def solve_row(family: str, seed: int) -> dict[str, Any]:
    """``solve``'s search without its exact stage (``exact_states=0``): what the search finds on its own, the
    side of the gap this experiment weighs against the bound's."""
    from mpcbench.baselines.optimum.solve import solve

    sc = scenario(family, seed)
    t0 = time.perf_counter()
    res = solve(sc, cache=False, exact_states=0)
    return {
        "solve_cyclic_pph": res.cyclic.pph, "solve_windowed_pph": res.windowed.pph,
        "solve_reference_pph": res.pph, "solve_reference_kind": None if res.kind is None else str(res.kind.value),
        "solve_bound_pph": res.bounds.long_run, "solve_s": round(time.perf_counter() - t0, 1),
    }  # fmt: skip


def means(done: list[dict[str, Any]], ks: list[str]) -> list[str]:
    """The averages the question is answered by: the fluid gap, the bound's side of the gap to the search's best
    (where the search ran) and the certificate's closed share per ``k`` (over the cells with a fluid gap)."""
    out = []
    gaps = [(r["fluid_pph"] - r["exact_pph"]) / r["fluid_pph"] for r in done]
    if gaps:
        out.append(
            f"Fluid gap to the exact optimum: mean {np.mean(gaps):.1%}, range {min(gaps):.1%} to {max(gaps):.1%}."
        )
    searched = [r for r in done if r.get("solve_s") is not None and r["fluid_pph"] - _best(r) > 1e-6]
    if searched:
        cyc = [(r["exact_pph"] - (r["solve_cyclic_pph"] or 0.0)) / r["exact_pph"] for r in searched]
        out.append(
            f"`solve`'s cyclic schedule (without its exact stage; long-run, as the exact optimum) below the exact "
            f"optimum: mean {np.mean(cyc):.1%}, at most {max(cyc):.1%}, on {len(searched)} cells; equal on "
            f"{sum(x < 1e-6 for x in cyc)}."
        )
        lost = [(r["exact_pph"] - _best(r)) / r["exact_pph"] for r in searched]
        out.append(
            f"`solve`'s best known (the better of the cyclic and the windowed; a 10-hour window's PPH can pass the "
            f"long-run optimum by what is staged before the window) below the exact optimum: mean {np.mean(lost):.1%}, "
            f"at most {max(lost):.1%}; at or above it on {sum(x < 1e-6 for x in lost)}."
        )
        sides = [(r["fluid_pph"] - r["exact_pph"]) / (r["fluid_pph"] - _best(r)) for r in searched]
        out.append(f"Bound side of the gap (fluid - exact) / (fluid - best known): mean {np.mean(sides):.0%}.")
    for k in ks:
        closed = [
            (r["fluid_pph"] - r["certificate"][k]["pph"]) / (r["fluid_pph"] - r["exact_pph"])
            for r in done
            if k in r.get("certificate", {}) and r["fluid_pph"] - r["exact_pph"] > 1e-6
        ]
        if closed:
            out.append(
                f"Certificate k={k}: closes on average {np.mean(closed):.0%} of the fluid gap "
                f"(range {min(closed):.0%} to {max(closed):.0%}, {len(closed)} cells); the smaller of it and the "
                f"fluid bound closes {np.mean(np.maximum(closed, 0.0)):.0%}; above the fluid bound on "
                f"{sum(x < 0 for x in closed)} cells."
            )
    return out


def _best(r: dict[str, Any]) -> float:
    return max(v for v in (r.get("solve_cyclic_pph"), r.get("solve_windowed_pph"), 0.0) if v is not None)


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stage", choices=("exact", "certificate", "solve", "summary"), required=True)
    ap.add_argument("--graphs", type=Path, required=True, help="folder for the graphs the exact stage builds")
    ap.add_argument("--families", default=",".join(EXACT_FAMILIES), help="comma-separated")
    ap.add_argument("--seeds", default="0-7", help="a range, e.g. 0-7")
    ap.add_argument(
        "--max-states", type=int, default=1_200_000, help="skip cells with more decision states (every stage)"
    )
    ap.add_argument("--k", default="1,4,10", help="decisions per block of the certificate (comma-separated)")
    ap.add_argument("--sampled-k", type=int, default=6, help="decisions per block of the sampled estimate (0: none)")
    ap.add_argument("--rounds", type=int, default=60, help="LP rounds of the certificate (its budget)")
    ap.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="cells at once, one child process each (the solve stage's times are for one at a time)",
    )
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    out = args.out / "cells.json"
    rows: dict[str, dict[str, Any]] = json.loads(out.read_text()) if out.exists() else {}
    cells = [(f, s) for f in args.families.split(",") for s in _seeds(args.seeds)]
    ks = [int(k) for k in args.k.split(",")]
    if args.stage != "summary":

        def pending(name: str) -> bool:
            r = rows.get(name)
            if args.stage == "exact":
                return r is None
            if r is None or r.get("exact_pph") is None or r["states"] > args.max_states:
                return False
            if args.stage == "certificate":  # a certificate of other code is made again
                return any(r.get("certificate", {}).get(str(k), {}).get("version") != CERTIFICATE_VERSION for k in ks)
            return "solve_s" not in r

        todo = [(f, s) for f, s in cells if pending(cell_name(f, s))]
        if args.stage != "exact":  # the smallest graphs first: an interrupted stage has done the most cells
            todo.sort(key=lambda fs: rows[cell_name(*fs)]["states"])
        bar = Progress(len(todo), f"{args.stage} stage", unit="cells")
        # one child process per cell (a graph's memory is given back), --jobs cells at once
        with ProcessPoolExecutor(max_workers=args.jobs, max_tasks_per_child=1) as pool:
            jobs = []
            for f, s in todo:
                if args.stage == "exact":
                    job = pool.submit(exact_row, f, s, args.max_states, args.graphs)
                elif args.stage == "certificate":
                    job = pool.submit(
                        certificate_row, f, s, args.graphs, ks, args.sampled_k, args.rounds, args.max_states
                    )
                else:
                    job = pool.submit(solve_row, f, s)
                jobs.append((cell_name(f, s), job))
            for name, job in jobs:
                if args.stage == "exact":
                    rows[name] = job.result()
                else:
                    rows[name].update(job.result())
                write_json_atomic(out, rows, indent=1)
                bar.update()
        bar.close()
    return summary(args, rows, argv)


def summary(args: argparse.Namespace, rows: dict[str, dict[str, Any]], argv: list[str] | None) -> int:
    cmd = "python experiments/exact_where_the_wpcs_bind.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        "# Exact optimum, bounds and best known where the WPCs bind (4- and 5-station cells, 2 AGVs)",
        "",
        f"Last command: `{cmd}` (its stage's rows; the other stages' rows are from their own commands).",
        "",
        "Gap of the fluid bound: (fluid - exact) / fluid. Bound side: the share of (fluid - best known) that is "
        "(fluid - exact). Closed: (fluid - certificate) / (fluid - exact). `-`: not run or not known.",
        "",
        "| cell | WPCs | states | fluid | exact | cyclic | windowed | fluid gap | bound side | "
        + " | ".join(f"certificate k={k} (closed)" for k in args.k.split(","))
        + " | sampled (no bound) |",
        "|---|---|---|---|---|---|---|---|---|" + "---|" * (len(args.k.split(",")) + 1),
    ]
    bad = []
    done = [r for r in rows.values() if r.get("exact_pph") is not None]
    for r in sorted(done, key=lambda r: (r["family"], r["seed"])):
        fl, ex = r["fluid_pph"], r["exact_pph"]
        best = _best(r)
        side = f"{(fl - ex) / (fl - best):.0%}" if best and fl > best else "-"
        cert = []
        for k in args.k.split(","):
            c = r.get("certificate", {}).get(k)
            if c is None:
                cert.append("-")
                continue
            if c["pph"] < ex - 1e-6:
                bad.append(f"{r['cell']} k={k}")
            closed = (fl - c["pph"]) / (fl - ex) if fl - ex > 1e-9 else float("nan")
            cert.append(f"{c['pph']:.2f} ({closed:.0%})")
        if fl < ex - 1e-6:
            bad.append(f"{r['cell']} fluid")
        s = r.get("sampled", {})
        cyc = f"{r['solve_cyclic_pph']:.2f}" if r.get("solve_cyclic_pph") else "-"
        win = f"{r['solve_windowed_pph']:.2f}" if r.get("solve_windowed_pph") else "-"
        lines.append(
            f"| {r['cell']} | {r['n_wpc']} | {r['states']} | {fl:.2f} | {ex:.2f} | {cyc} | {win} | {(fl - ex) / fl:.1%} | "
            f"{side} | " + " | ".join(cert) + (f" | {s['lp_pph']:.2f} |" if s.get("lp_pph") is not None else " | - |")
        )
    skipped = [r for r in rows.values() if r.get("exact_pph") is None]
    lines += ["", *means(done, args.k.split(","))]
    lines += [
        "",
        f"Cells with an exact optimum: {len(done)}; skipped (too many states): {len(skipped)}"
        + (f" ({', '.join(sorted(r['cell'] for r in skipped))})" if skipped else "")
        + ".",
        f"Bounds below an exact optimum: **{len(bad)}**" + (f" ({', '.join(bad)})" if bad else "") + ".",
        "",
    ]
    write_atomic(args.out / "summary.md", "\n".join(lines))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
