"""Put the learning curves of a store's Fig. 5 runs beside its records, by retraining each run as recorded.

Question: can the curves of the reference run's Fig. 5 trainings (ppo-paper on paper-set-1 with 2, 4 and
6 environments, 10 seeds each), which lived only in the store's ``runs/`` folder (not kept), be put under
``curves/`` so that ``mpcbench report`` redraws Fig. 5 from the records alone, and are they the curves of
the recorded runs?

For every such training record of ``--store``, the run is trained again with its record's config (seed,
episodes, environments; the agent's default Config of this checkout),
its checkpoint scored greedily from the empty cell as the sweep's training job does, and compared with
the record: the greedy PPH and the number of training actions. Only a run that reproduces both has its
curves written (gzipped) under ``STORE/curves/`` (:func:`mpcbench.store.write_curves`); the comparison of
every run goes to ``OUT/retrained.csv``.

    python experiments/fig5_curves.py --store results --out experiments/results/fig5-curves-retrained
"""

from __future__ import annotations

import argparse
import csv
import json
import tempfile
import time
from pathlib import Path

import torch

from mpcbench.agents import load_agent, train
from mpcbench.bench import evaluate
from mpcbench.report_data import load_store
from mpcbench.scenario import resolve_scenario
from mpcbench.store import RecordKey, write_curves


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", type=Path, default=Path("results"))
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scenario", default="paper-set-1")
    ap.add_argument("--agent", default="ppo-paper")
    args = ap.parse_args()
    data = load_store(args.store)
    sc = resolve_scenario(args.scenario)
    torch.set_num_threads(1)  # one training per core, as the sweep's workers run them
    args.out.mkdir(parents=True, exist_ok=True)
    done_file = args.out / "retrained.jsonl"  # one line per run done: a killed run resumes after them
    rows = [json.loads(line) for line in done_file.read_text().splitlines()] if done_file.is_file() else []
    done = {(r["label"], r["seed"]) for r in rows}
    todo = [
        (label, r)
        for (s, label), runs in data.runs.items()
        if s == args.scenario and (label == args.agent or label.startswith(args.agent + "-envs"))
        for r in runs
        if r.learned and (label, r.seed) not in done
    ]
    # seed by seed across the environment counts: a run stopped early has every panel of Fig. 5 with its first seeds
    for label, r in sorted(todo, key=lambda t: (t[1].seed, int(t[1].config["envs"]))):
        s = r.scenario
        cfg = r.config
        c0 = time.process_time()
        with tempfile.TemporaryDirectory() as tmp:
            res = train(args.agent, sc, r.seed, out=tmp, progress=False, episodes=cfg["episodes"], n_envs=cfg["envs"])
            agent = load_agent(str(res.checkpoint), sc, kind=args.agent)
            ev = evaluate(agent, sc, seeds=[r.seed], warmup_s=cfg["warmup_s"], horizon_s=cfg["horizon_s"])
            same = ev.pph == r.result.pph and res.actions == r.result.train_actions
            written = ()
            if same:
                csvs = sorted(Path(tmp).glob("curve_env*.csv"), key=lambda p: int(p.stem.split("env")[-1]))
                written = write_curves(args.store, RecordKey(s, label, r.seed), csvs)
        rows.append(
            {
                "label": label,
                "envs": cfg["envs"],
                "seed": r.seed,
                "recorded_pph": r.result.pph,
                "retrained_pph": ev.pph,
                "recorded_train_actions": r.result.train_actions,
                "retrained_train_actions": res.actions,
                "reproduced": same,
                "curve_files": len(written),
                "cpu_s": round(time.process_time() - c0, 1),
            }
        )
        print(rows[-1], flush=True)
        with open(done_file, "a") as f:
            f.write(json.dumps(rows[-1]) + "\n")
    rows.sort(key=lambda r: (r["envs"], r["seed"]))
    with open(args.out / "retrained.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"{sum(r['reproduced'] for r in rows)}/{len(rows)} runs reproduced; curves under {args.store / 'curves'}")


if __name__ == "__main__":
    main()
