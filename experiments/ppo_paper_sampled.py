"""ppo-paper on the paper's five sets, scored greedy and sampling, by the sweep's own training job.

Question: the paper's agent samples its actions ("the agent samples an action out of the probability
distribution of actions upon an action request"); the suite's Table 4 scores ppo-paper greedily. Does
the same checkpoint, sampling from the empty cell, come closer to the paper's Learned PPH (Table 4:
≈ 72, ≈ 70, ≈ 36, ≈ 36, ≈ 72)?

Each training of ``--store``'s ppo-paper records on paper-set-1 ... paper-set-5 (the default 4
environments, seeds 0..9) is run again by the sweep's training job (:class:`mpcbench.sweep.jobs.Job`,
:func:`mpcbench.sweep.jobs.run_train`) with the record's config plus the sampled evaluation the sweep now
asks of ppo-paper (``sample_seeds``, :data:`mpcbench.sweep.jobs.SAMPLE_SEEDS`), into a store of its own
under ``OUT/store`` (records and kept curves; the checkpoints are removed), with the reference run's
optimum records copied beside them. ``OUT/runs.csv`` compares every run with the record it repeats
(greedy PPH, training actions) and gives its sampled PPH per seed; ``mpcbench report`` of ``OUT/store``
(its ``table4.md``) shows the published, greedy and sampled columns.

    python experiments/ppo_paper_sampled.py --store results --out experiments/results/ppo-paper-greedy-vs-sampled

A killed run resumes from the records it stored; ``--stored-only`` writes the outputs from them alone.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import statistics
from pathlib import Path

from mpcbench.report import write_tables
from mpcbench.report_data import load_store
from mpcbench.store import RecordKey, RecordStatus, read_record, record_path
from mpcbench.sweep.jobs import Job, train_eval_config
from mpcbench.sweep.versions import versions

SETS = tuple(f"paper-set-{i}" for i in range(1, 6))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", type=Path, default=Path("results"))
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", type=int, default=10, help="training seeds per set (0..n-1)")
    ap.add_argument(
        "--stored-only", action="store_true", help="train nothing: write the outputs from the runs OUT/store holds"
    )
    args = ap.parse_args()
    data = load_store(args.store)
    store = args.out / "store"
    vers = versions()
    rows = []
    for s in SETS:
        _, opt = read_record(record_path(args.store, RecordKey(s, "optimum", None)))
        if opt is not None:
            dst = record_path(store, RecordKey(s, "optimum", None))
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(record_path(args.store, RecordKey(s, "optimum", None)), dst)
        for r in data.runs.get((s, "ppo-paper"), [])[: args.seeds]:
            _, raw = read_record(record_path(args.store, RecordKey(s, "ppo-paper", r.seed)))
            assert raw is not None
            cfg = {**r.config, **train_eval_config("ppo-paper")}
            job = Job("train", s, s, raw["scenario_hash"], "ppo-paper", "ppo-paper", r.seed, json.dumps(cfg))
            status, done = read_record(record_path(store, job.key))  # a killed run resumes after what it stored
            if (status is not RecordStatus.OK or done is None) and args.stored_only:
                continue
            full = done if status is RecordStatus.OK and done is not None else job.run(store, vers)
            rec = full["result"]
            sampled = rec.get("sampled_pph") or []
            rows.append(
                {
                    "scenario": s,
                    "seed": r.seed,
                    "recorded_greedy_pph": r.result.pph,
                    "greedy_pph": rec["pph"],
                    "recorded_train_actions": r.result.train_actions,
                    "train_actions": rec["train_actions"],
                    "reproduced": rec["pph"] == r.result.pph and rec["train_actions"] == r.result.train_actions,
                    "sampled_mean_pph": round(statistics.fmean(sampled), 4) if sampled else None,
                    "sampled_pph": " ".join(f"{v:g}" for v in sampled),
                    "cpu_s": full.get("cpu_s"),  # of the job, as its record says
                }
            )
            print(rows[-1], flush=True)
    shutil.rmtree(store / "runs", ignore_errors=True)  # the checkpoints: not kept
    with open(args.out / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    write_tables(store)
    print(f"{sum(r['reproduced'] for r in rows)}/{len(rows)} runs reproduced the records; table: {store / 'table4.md'}")


if __name__ == "__main__":
    main()
