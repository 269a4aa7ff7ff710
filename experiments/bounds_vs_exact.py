"""How far above the exact optimum do the upper bounds sit on the small cells, with one AGV and with several?

For every bundled deterministic small cell with each of the ``--agvs`` fleet sizes (a one-AGV cell is given
that many AGVs, a cell of that many is taken as it is) whose decision-state graph is small enough for
``exact_optimum`` (the maximum cycle ratio, a certified long-run optimum), writes the simple
bound, ``fluid_bound_pph``, ``window_bound_pph`` and the exact optimum to ``cells.csv`` and a
table to ``summary.md`` in ``--out``. A bound below the exact optimum is a bug (exit status 1).

    python experiments/bounds_vs_exact.py --out experiments/results/bounds-vs-exact-one-agv
    python experiments/bounds_vs_exact.py --agvs 2 3 --out experiments/results/bounds-vs-exact-several-agvs
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import sys
import time
from pathlib import Path

from mpcbench.baselines.optimum.exact import exact_optimum

from mpcbench.atomic import write_atomic
from mpcbench.bounds import simple_bounds
from mpcbench.progress import Progress
from mpcbench.relaxation import fluid_bound, window_bound_pph
from mpcbench.scenario import bundled_names, resolve_scenario

FIELDS = ["cell", "n_agv", "n_wpc", "states", "exact_pph", "simple_bound", "fluid_bound", "window_bound",
          "gap_fluid", "gap_simple", "fluid_wpc_util", "fluid_agv_util", "fluid_machine_util", "exact_cpu_s",
          "valid"]  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--max-states", type=int, default=20_000, help="skip cells with more decision states")
    ap.add_argument(
        "--agvs", type=int, nargs="+", default=[1], help="fleet sizes (a one-AGV cell is given each of them)"
    )
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    cells = [(n, k) for k in args.agvs for n in bundled_names("small") if resolve_scenario(n).n_agv in (1, k)]
    rows: list[dict[str, object]] = []
    bar = Progress(len(cells), "bounds vs exact", unit="cells")
    for name, n_agv in cells:
        sc = dataclasses.replace(resolve_scenario(name), n_agv=n_agv)
        if sc.deterministic:
            t0 = time.process_time()
            ex = exact_optimum(sc, max_states=args.max_states)
            cpu = time.process_time() - t0
            if ex is not None:
                fb, sb = fluid_bound(sc), simple_bounds(sc).best
                rows.append({
                    "cell": name, "n_agv": sc.n_agv, "n_wpc": sc.n_wpc, "states": ex.states, "exact_pph": round(ex.pph, 4),
                    "simple_bound": round(sb, 4), "fluid_bound": round(fb.pph, 4),
                    "window_bound": window_bound_pph(sc), "gap_fluid": round((fb.pph - ex.pph) / fb.pph, 4),
                    "gap_simple": round((sb - ex.pph) / sb, 4), "fluid_wpc_util": round(fb.wpc_util, 4),
                    "fluid_agv_util": round(fb.agv_util, 4), "fluid_machine_util": round(fb.machine_util, 4),
                    "exact_cpu_s": round(cpu, 2), "valid": fb.pph >= ex.pph,
                })  # fmt: skip
        bar.update()
    bar.close()
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS)
    w.writeheader()
    w.writerows(rows)
    write_atomic(args.out / "cells.csv", buf.getvalue())
    cmd = "python experiments/bounds_vs_exact.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        f"# Upper bounds vs the exact optimum ({' and '.join(map(str, args.agvs))} AGV{'s' * (args.agvs != [1])})", "",
        f"Command: `{cmd}`", "",
        "| cell | AGVs | WPCs | states | exact PPH | simple bound | fluid bound | window bound | gap fluid | gap simple "
        "| fluid: machine / AGV / WPC use |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in rows:
        lines.append(
            f"| {r['cell']} | {r['n_agv']} | {r['n_wpc']} | {r['states']} | {r['exact_pph']:.2f} | {r['simple_bound']:.2f} | "
            f"{r['fluid_bound']:.2f} | {r['window_bound']:.2f} | {r['gap_fluid']:.1%} | {r['gap_simple']:.1%} | "
            f"{r['fluid_machine_util']:.2f} / {r['fluid_agv_util']:.2f} / {r['fluid_wpc_util']:.2f} |"
        )
    bad = [r["cell"] for r in rows if not r["valid"]]
    lines += ["", f"Bounds below the exact optimum: **{len(bad)}**" + (f" ({', '.join(bad)})" if bad else "") + ".", ""]
    write_atomic(args.out / "summary.md", "\n".join(lines))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
