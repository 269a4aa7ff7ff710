"""Where does greedy ``ppo-paper`` from the empty cell settle below the optimum, read from the committed records?

The reference run's ``ppo-paper`` records (``results/records/paper-set-N/<label>/seed-K.json``) keep, for each
training seed, the greedy policy's play from the empty cell as the sweep found it (``strategy``: the actions of
the ramp-up, then the repeating cycle, its period and the state at its start) and the training run's report;
``results/curves/`` keeps every training trajectory (products, simulated seconds, deadlocks per episode). This
script reads them, nothing else, and replays each seed's ramp-up and first cycle through the simulator (a
deterministic replay of recorded actions, no policy) to list the decisions where fetching another product from
the source was valid, and which of them the policy declined. Per seed it writes:

* the greedy PPH, the cycle's period and the products in the cell at its start (the records);
* ``declined``: the decisions of the ramp-up and the first cycle (time, products in the cell, what it chose
  instead) where the source was valid and it did not go there;
* the training run: episodes, whether the convergence criterion stopped it, the restarts from the empty cell in
  training (a deadlock restarts an environment; the continuing task never does otherwise), and the training
  trajectories' own throughput over the last 10 episodes (products x 3600 / simulated seconds, over the
  environments).

``--retrain SET:SEED,...`` also retrains those seeds with the sweep's own call on this machine, twice each, and says
whether each reproduces its record (greedy PPH and training actions) and whether the two retrainings agree. Written to ``--out``: ``seeds.csv`` (one row per
seed), ``summary.md`` (per set and label: the seeds by outcome, and the declined decisions of the seeds below the
optimum) and, with ``--retrain``, ``retrain.csv``. ``summary.md`` is a function of the records alone
(:func:`summary_text`), so a test can regenerate it.

    python experiments/ppo_paper_greedy_failures.py --out experiments/results/paper-sets-ppo-paper-greedy-failures
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
STORE = ROOT / "results"
LABELS = ("ppo-paper", "ppo-paper-envs2", "ppo-paper-envs6")  # Table 4's runs, and Fig. 5's 2 and 6 environments
OPTIMUM = {"paper-set-1": 72.0, "paper-set-2": 72.0, "paper-set-3": 36.0, "paper-set-4": 36.0, "paper-set-5": 72.0}
TAIL = 10  # the training trajectories' last episodes, as the paper's Fig. 5 would read them


@dataclass(frozen=True)
class Seed:
    """One training seed's greedy play from the empty cell and its training, from its records."""

    scenario: str
    label: str
    seed: int
    envs: int
    pph: float
    period_s: int | None
    in_cell: int | None  # products in the cell at the cycle's start
    declined: str  # "time s: n in the cell, chose X; ..." where the source was valid and not chosen
    episodes: int
    converged: bool
    restarts: int  # deadlock restarts from the empty cell over the whole training
    train_pph_last: float  # the training trajectories' throughput over the last TAIL episodes


def _records(store: Path) -> list[tuple[str, str, dict[str, Any]]]:
    out = []
    for scenario in OPTIMUM:
        for label in LABELS:
            folder = store / "records" / scenario / label
            for path in sorted(folder.glob("seed-*.json"), key=lambda p: int(p.stem.split("-")[1])):
                out.append((scenario, label, json.loads(path.read_text(encoding="utf-8"))))
    return out


def _curves(store: Path, rec: dict[str, Any]) -> list[list[dict[str, str]]]:
    frames = []
    for rel in rec["result"].get("curves") or []:
        with gzip.open(store / rel, "rt", encoding="utf-8") as f:
            frames.append(list(csv.DictReader(io.StringIO(f.read()))))
    return frames


def _declined(scenario: str, actions: list[str]) -> list[str]:
    """Replays ``actions`` from the empty cell: each decision where the source was valid and another action was
    chosen (``time s: n in the cell, chose X``)."""
    from mpcbench.env import ModularProductionEnv
    from mpcbench.scenario import resolve_scenario

    sc = resolve_scenario(scenario)
    env = ModularProductionEnv(sc)
    names = list(sc.locations)
    _, info = env.reset(seed=0)
    out = []
    for a in actions:
        mask = info["action_mask"]
        in_cell = sc.n_wpc - len(info["view"].source)
        if mask[names.index("source")] and a != "source":
            out.append(f"{info['time']} s: {in_cell} in the cell, chose {a}")
        _, _, term, _, info = env.step(names.index(a))
        if term:
            break
    return out


def read_seeds(store: Path = STORE) -> list[Seed]:
    """Every ``ppo-paper`` training seed of the store, as :class:`Seed`."""
    rows = []
    for scenario, label, rec in _records(store):
        res = rec["result"]
        st = res.get("strategy") or {}
        in_cell = None
        if st.get("state"):
            state = st["state"]
            in_cell = sum(sum(m) for m in state["machines"]) + sum(bool(a.get("loaded")) for a in state["agvs"])
        actions = list(st.get("ramp_up") or []) + list(st.get("cycle") or [])
        declined = _declined(scenario, actions) if actions else []
        frames = _curves(store, rec)
        last = [r for f in frames for r in f[-TAIL:]]
        sim = sum(float(r["sim_s"]) for r in last)
        train = res.get("train") or {}
        rows.append(
            Seed(
                scenario=scenario,
                label=label,
                seed=int(rec["seed"]),
                envs=int(rec["config"]["envs"]),
                pph=float(res["pph"]),
                period_s=st.get("period_s"),
                in_cell=in_cell,
                declined="; ".join(declined),
                episodes=int(train.get("episodes") or 0),
                converged=bool(train.get("converged")),
                restarts=sum(int(r["deadlocks"]) for f in frames for r in f),
                train_pph_last=round(3600 * sum(float(r["products"]) for r in last) / sim, 1) if sim else 0.0,
            )
        )
    return rows


def summary_text(seeds: list[Seed]) -> str:
    """``summary.md``: per set and label the seeds by greedy outcome, and for the seeds below the optimum the
    decisions where they declined another product."""
    lines = [
        "# Greedy `ppo-paper` from the empty cell, by training seed (the reference run's records)",
        "",
        "| set | label | envs | greedy PPH | period (s) | seeds | episodes | restarts from the empty cell in "
        "training | training throughput, last 10 episodes (PPH) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple[Any, ...], list[Seed]] = {}
    for s in sorted(seeds, key=lambda x: (x.scenario, LABELS.index(x.label), -x.pph, x.seed)):
        groups.setdefault((s.scenario, s.label, s.envs, s.pph, s.period_s), []).append(s)
    for (scenario, label, envs, pph, period), g in groups.items():
        ep = sorted(x.episodes for x in g)
        tr = sorted(x.train_pph_last for x in g)
        restarts = sum(x.restarts for x in g)
        lines.append(
            f"| {scenario} | {label} | {envs} | {pph:g} | {period} | {', '.join(str(x.seed) for x in g)} | "
            f"{_span(ep)} | {restarts} | {_span(tr)} |"
        )
    lines += ["", "Decisions where the source was valid and the greedy policy went elsewhere (seeds below 99%):", ""]
    for s in seeds:
        if s.pph < 0.99 * OPTIMUM[s.scenario]:
            lines.append(f"- {s.scenario} {s.label} seed {s.seed} ({s.pph:g} PPH): {s.declined or 'none'}")
    return "\n".join(lines) + "\n"


def _span(values: list[Any]) -> str:
    return f"{values[0]:g}" if values[0] == values[-1] else f"{values[0]:g}-{values[-1]:g}"


def retrain(spec: list[tuple[str, int]], store: Path = STORE) -> list[dict[str, Any]]:
    """Retrain ``(scenario, seed)`` of Table 4's ``ppo-paper`` with the sweep's call, twice; whether each reproduces
    its record, and whether the two agree."""
    import tempfile

    from mpcbench.agents import train
    from mpcbench.scenario import resolve_scenario

    out = []
    for scenario, seed in spec:
        rec = json.loads((store / "records" / scenario / "ppo-paper" / f"seed-{seed}.json").read_text())
        cfg = rec["config"]
        runs = []
        for _ in range(2):
            with tempfile.TemporaryDirectory() as d:
                runs.append(train("ppo-paper", resolve_scenario(scenario), seed, out=d, progress=False,
                                  episodes=cfg["episodes"], n_envs=cfg["envs"]))  # fmt: skip
        rr = rec["result"]
        res, again = runs
        out.append(
            {
                "scenario": scenario,
                "seed": seed,
                "record_pph": rr["pph"],
                "record_episodes": rr["train"]["episodes"],
                "retrained_pph": res.pph,
                "retrained_episodes": res.episodes,
                "same": res.pph == rr["pph"] and res.actions == rr["train_actions"],
                "same_twice": (res.pph, res.actions) == (again.pph, again.actions),
            }
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="result folder, named by the question it answers")
    ap.add_argument("--retrain", default="", help="SET:SEED,... (e.g. 1:3,5:0) to retrain and compare")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = read_seeds()
    with (args.out / "seeds.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, list(asdict(seeds[0])), lineterminator="\n")
        w.writeheader()
        w.writerows(asdict(s) for s in seeds)
    (args.out / "summary.md").write_text(summary_text(seeds), encoding="utf-8")
    if args.retrain:
        spec = [(f"paper-set-{a}", int(b)) for a, b in (x.split(":") for x in args.retrain.split(","))]
        rows = retrain(spec)
        with (args.out / "retrain.csv").open("w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, list(rows[0]), lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
    print((args.out / "summary.md").read_text(encoding="utf-8"))


if __name__ == "__main__":
    main()
