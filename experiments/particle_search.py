"""Does a particle search on top of the windowed search's best policy find better plays?

The windowed best-known search (:func:`~mpcbench.baselines.optimum.windowed.windowed_search`) stops on a plateau on
some family cells: ten times its budget finds nothing better on line-6 seed 0. A plateau of one search is no proof
that the schedule side is tight, so this tries a search of another kind from the same start, the best linear
dispatching policy the default search found (``WindowedResult.linear_weights``):

* a *particle search* ("go with the winners") over the play: ``--particles`` plays advance side by side in slices of
  ``--slice`` simulated seconds. At each slice every particle makes ``--children`` copies of itself
  (:meth:`mpcbench.sim.Cell.clone`); the first continues with the policy, each of the others takes, at each
  decision with more than one valid action, a random valid action with probability ``--eps`` and the policy's
  otherwise. At the slice's end the children are ranked by their count at the sink inside the scoring window, then
  by the processing work done so far (a dense measure of progress: the long-run rate is the machines' work rate
  over the work of a product); equal children are kept once and the best ``--particles`` go on.
* the best particle at the end of the window is replayed from the empty cell
  (:func:`~mpcbench.baselines.optimum.play.replay_actions`): its windowed PPH is a value some play reaches.

Deterministic (one ``random.Random(--seed)``). Rows already in ``cells.json`` of ``--out`` (one per cell and
settings) are kept, so the run can be split and resumed.

    python experiments/particle_search.py --out experiments/results/particle-search-on-the-best-policy \\
        --cells line-6-seed0 jobshop-12-seed0
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path

from mpcbench.baselines.optimum.linear_policy import LinearPolicy
from mpcbench.baselines.optimum.play import replay_actions
from mpcbench.baselines.optimum.windowed import windowed_search

from mpcbench.atomic import write_atomic, write_json_atomic
from mpcbench.bench import HORIZON_S, WARMUP_S
from mpcbench.progress import Progress
from mpcbench.relaxation import window_bound_pph
from mpcbench.scenario import Scenario, resolve_scenario
from mpcbench.sim import Cell, CellObserver

WINDOW_H = (HORIZON_S - WARMUP_S) / 3600


class _Meter(CellObserver):
    """The window count and the processing work of the operations started so far (one open one per machine)."""

    def __init__(self, count: int = 0, closed: int = 0, open_ops: dict[int, tuple[int, int]] | None = None) -> None:
        self.count, self.closed = count, closed
        self.open = dict(open_ops or {})

    def reached_sink(self, time: int, agv: int) -> None:
        if WARMUP_S <= time < HORIZON_S:
            self.count += 1

    def op_started(self, time: int, machine: int, finish: int) -> None:
        old = self.open.get(machine)
        if old is not None:
            self.closed += old[1] - old[0]
        self.open[machine] = (time, finish)

    def work(self, t: int) -> int:
        """Processing seconds done by ``t``."""
        return self.closed + sum(min(f, t) - s for s, f in self.open.values() if s < t)

    def copy(self) -> _Meter:
        return _Meter(self.count, self.closed, self.open)


def particle_search(
    sc: Scenario, policy: LinearPolicy, particles: int, children: int, slice_s: int, eps: float, seed: int
) -> tuple[list[int], int]:
    """The best play found (actions from the empty cell) and the decisions simulated (module docstring)."""
    rng = random.Random(seed)
    # a particle is only ever cloned (a clone has no observers), so it carries its meter beside it
    alive: list[tuple[Cell, _Meter, list[int]]] = [(Cell(sc), _Meter(), [])]
    decisions = 0
    t = 0
    while t < HORIZON_S:
        t = min(HORIZON_S, t + slice_s)
        kids = []
        for c, m, acts in alive:
            for j in range(children):
                cc, mm, aa = c.clone(), m.copy(), list(acts)
                cc.add_observer(mm)
                view = cc.view
                e = 0.0 if j == 0 else eps
                while cc.time < t and not cc.deadlock:
                    mask = cc.mask
                    if sum(mask) == 1:
                        a = mask.index(1)
                    elif e and rng.random() < e:
                        a = rng.choice([i for i, v in enumerate(mask) if v])
                    else:
                        a = int(policy(view, mask))
                    aa.append(a)
                    cc.advance(a)
                    decisions += 1
                if not cc.deadlock:
                    kids.append(((mm.count, mm.work(t)), len(kids), cc, mm, aa))
        if not kids:
            raise RuntimeError(f"{sc.name}: every particle deadlocked before {t} s")
        kids.sort(key=lambda k: (k[0], -k[1]), reverse=True)
        seen: set[tuple[int, int]] = set()
        alive = []
        for key, _, cc, mm, aa in kids:
            if key not in seen:
                seen.add(key)
                alive.append((cc, mm, aa))
                if len(alive) == particles:
                    break
    best = max(alive, key=lambda x: x[1].count)
    return best[2], decisions


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for cells.json and summary.md")
    ap.add_argument("--cells", nargs="+", required=True, help="scenario names or files")
    ap.add_argument("--particles", type=int, default=8, help="particles kept at each slice's end")
    ap.add_argument("--children", type=int, default=6, help="copies each particle makes at each slice")
    ap.add_argument("--slice", type=int, default=900, help="simulated seconds between two selections")
    ap.add_argument("--eps", type=float, default=0.01, help="probability of a random action in a copy")
    ap.add_argument("--seed", type=int, default=0, help="seed of the particle search's random choices")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    store = args.out / "cells.json"
    rows: dict[str, dict[str, object]] = json.loads(store.read_text()) if store.is_file() else {}
    conf = {k: getattr(args, k) for k in ("particles", "children", "slice", "eps", "seed")}
    cells = [resolve_scenario(c) for c in args.cells]
    todo = [sc for sc in cells if _key(sc.name, conf) not in rows]
    bar = Progress(len(todo), "particle search", unit="cells")
    for sc in todo:
        t0 = time.process_time()
        res = windowed_search(sc)
        t1 = time.process_time()
        policy = LinearPolicy.from_weights(sc, res.linear_weights)
        acts, decisions = particle_search(sc, policy, args.particles, args.children, args.slice, args.eps, args.seed)
        t2 = time.process_time()
        pph = replay_actions(sc, acts)
        bound = float(window_bound_pph(sc))
        rows[_key(sc.name, conf)] = {
            "cell": sc.name,
            "conf": conf,
            "best_rule_pph": res.best_rule[1],
            "linear_pph": res.linear_pph,
            "search_pph": res.pph,
            "search_source": res.source,
            "search_decisions": res.decisions,
            "search_cpu_s": round(t1 - t0, 1),
            "particle_pph": pph,
            "particle_decisions": decisions,
            "particle_cpu_s": round(t2 - t1, 1),
            "window_bound_pph": bound,
        }
        write_json_atomic(store, dict(sorted(rows.items())))
        bar.update()
    bar.close()
    write_atomic(args.out / "summary.md", _summary(rows, sys.argv))
    return 0


def _key(cell: str, conf: dict[str, object]) -> str:
    """A row's key: the cell and the particle search's settings."""
    return f"{cell}@{conf['particles']}x{conf['children']}/{conf['slice']}s/eps{conf['eps']}/seed{conf['seed']}"


def _summary(rows: dict[str, dict[str, object]], argv: list[str]) -> str:
    lines = [
        "# A particle search on top of the windowed search's best policy",
        "",
        f"Command: `python experiments/particle_search.py {' '.join(argv[1:])}` (rows of earlier runs of the same "
        "folder are kept).",
        "",
        "| cell | best rule | best linear policy | default search | particle search | over the default search "
        "| window bound | gap, default / particle | decisions, particle / default search | CPU s, default / particle "
        "| particle settings |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows.values():
        b, s, p = float(r["window_bound_pph"]), float(r["search_pph"]), float(r["particle_pph"])
        conf = r["conf"]
        assert isinstance(conf, dict)
        lines.append(
            f"| {r['cell']} | {r['best_rule_pph']:.1f} | {r['linear_pph']:.1f} | {s:.1f} | {p:.1f} | {p - s:+.1f} "
            f"| {b:.1f} | {100 * (b - s) / b:.1f}% / {100 * (b - p) / b:.1f}% "
            f"| {int(r['particle_decisions']) / int(r['search_decisions']):.2f} "
            f"| {r['search_cpu_s']:.0f} / {r['particle_cpu_s']:.0f} "
            f"| {conf['particles']} x {conf['children']}, {conf['slice']} s, eps {conf['eps']} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
