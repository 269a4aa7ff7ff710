"""Why does greedy `ppo-paper` miss the optimum from the empty cell, and do the paper's own settings explain it?

For each training setting (``--variants``) x paper set x seed this trains `ppo-paper` (Table 3 and the setting's
changes, see ``VARIANTS``; no periodic evaluations) and scores the final checkpoint five ways, all with
:func:`mpcbench.bench.evaluate` (docs/spec.md section 4: 11 simulated hours, products counted after the first):

* ``greedy``: the most probable valid action, from the empty cell (the suite's score);
* ``sampled``: sampling from the policy (over the valid actions; an invalid action costs no time, so this is
  the paper's unmasked sampling with the invalid draws skipped), from the empty cell, ``--eval-seeds`` seeds;
* ``greedy_after_rule``: the cell played for the first hour by the ``nearest`` rule, then greedily by the agent;
* ``greedy_after_sampled``: the first hour played by the agent itself, sampling, then greedily (2 seeds).

Mechanism, per run: the products in the cell (WPCs away from the source) at the end of the greedy run from the
empty cell, and the share of the agent's own continuing sampled play (as in training: from the empty cell,
unmasked, decisions 2,000 to 12,000) spent with at most that many products in the cell.

Convergence criterion, per run, from the learning curves (mean trajectory reward per episode): the smallest
relative deviation reached over the run under the two readings (``each``: every one of 10 consecutive scores
within 0.1% of the mean of the 100 before; ``mean``: the mean of the 10) and the first episode where each holds.

Written to ``--out``: ``runs.csv`` (one row per run; rows already there are skipped, so it resumes),
``summary.md`` and ``mechanism-paper-set-1-seed-0.md`` (the greedy policy's first decisions from the empty cell).
The summary's first table opens with the reference run's `ppo-paper` records (results/records, today's defaults)
for the same sets and seeds, read from their result fields, so a setting compares with the defaults without
retraining them.

    nice -n 10 python experiments/ppo_paper_rampup.py --variants all-episodes,mean-stop --sets 1-5 --seeds 0-9 --jobs 2 \\
        --out experiments/results/paper-sets-ppo-paper-why-greedy-misses-the-ramp-up
    nice -n 10 python experiments/ppo_paper_rampup.py --variants beta0,beta0.05,reset500,zero-output-init \\
        --sets 1,2,5 --seeds 0-4 --out experiments/results/paper-sets-ppo-paper-settings-vs-the-ramp-up
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

PAPER = {"paper-set-1": 72, "paper-set-2": 70, "paper-set-3": 36, "paper-set-4": 36, "paper-set-5": 72}
# training settings: name -> ppo-paper Config overrides (on top of the defaults)
# ("mean-stop": today's defaults, Table 3 stopped by the convergence criterion's "mean" reading, the reference
# run's setting; "beta0" ... "zero-output-init" each change one thing from it; "all-episodes": Table 3 with all
# 1000 episodes, as the criterion's old "each" reading never stops a run)
VARIANTS: dict[str, dict[str, Any]] = {
    "mean-stop": {"convergence_rule": "mean", "stop_on_convergence": True},
    "all-episodes": {"stop_on_convergence": False},
    "beta0": {"beta": 0.0},
    "beta0.05": {"beta": 0.05},
    "reset500": {"reset_every": 500},
    "zero-output-init": {"init": "zero_output"},
}
WARMUP_RULE = "nearest"
WARM_S = 3600  # the first hour: the window of docs/spec.md section 4 starts here
ACTION_NAMES = ("source", "M1.IB", "M1.OB", "M2.IB", "M2.OB", "sink")


class WarmStart:
    """A controller that lets ``first`` play until ``until_s`` simulated seconds, then ``then`` (both reset)."""

    def __init__(self, first: Any, then: Any, until_s: int = WARM_S) -> None:
        self.first, self.then, self.until_s = first, then, until_s
        self.stochastic = bool(getattr(first, "stochastic", False) or getattr(then, "stochastic", False))
        self.env_options = getattr(then, "env_options", None)
        self.name = "warm-start"

    def reset(self, seed: int | None) -> None:
        self.first.reset(seed)
        self.then.reset(seed)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> int:
        who = self.first if info["time"] < self.until_s else self.then
        return int(who.act(observation, info))


@dataclass(frozen=True)
class Deviation:
    """The criterion over one run's scores: smallest deviation reached and the first episode where it holds."""

    smallest: float
    first_episode: int | None


def deviation(scores: list[float], rule: str) -> Deviation:
    from mpcbench.agents.ppo_paper import Config, convergence_deviation

    cfg = Config(convergence_rule=rule)
    best, first = float("inf"), None
    for k in range(cfg.convergence_run + cfg.convergence_window, len(scores) + 1):
        d = convergence_deviation(scores[:k], cfg)
        if d is None:
            continue
        best = min(best, d)
        if first is None and d <= cfg.convergence_tol:
            first = k
    return Deviation(best, first)


def wip(view: Any, n_wpc: int) -> int:
    """Products in the cell: the WPCs away from the source."""
    return n_wpc - len(view.source)


@dataclass(frozen=True)
class Mechanism:
    """The greedy play from the empty cell against the agent's own continuing sampled play (as in training)."""

    greedy_wip_max: int  # most products in the cell over the greedy run's last hour
    own_wip_mode: int  # the commonest number of products in the cell in the agent's own play
    own_share_at_or_below_greedy_wip: float  # share of own-play decisions with <= greedy_wip_max products
    own_share_in_greedy_cycle: float  # share of own-play decisions in a state of the greedy run's final cycle
    ramp_states_seen: int  # of the greedy run's first RAMP decisions, how many states occur in own play
    own_distinct_states: int  # distinct observations in own play


RAMP = 30  # decisions from the empty cell looked at


def mechanism(ckpt: str, scenario: Any) -> Mechanism:
    """Greedy from the empty cell (11 h) against the agent's own unmasked sampled continuing play from the empty
    cell, decisions 2,000-12,000 (the state distribution late training sees: its environments never restart)."""
    from collections import Counter

    from mpcbench.agents import load_agent
    from mpcbench.env import ModularProductionEnv

    greedy = load_agent(ckpt, scenario, greedy=True)
    env = ModularProductionEnv(scenario)
    obs, info = env.reset(seed=0)
    path: list[bytes] = []
    last_hour: list[int] = []
    while info["time"] < 39600 and not env.cell.deadlock:
        path.append(obs.tobytes())
        obs, _, term, _, info = env.step(greedy.act(obs, info))
        if info["time"] >= 36000:
            last_hour.append(wip(info["view"], scenario.n_wpc))
        if term:
            break
    cycle = set(path[-60:])
    g_wip = max(last_hour) if last_hour else 0
    sampler = load_agent(ckpt, scenario, greedy=False, masked=False)
    sampler.reset(0)
    obs, info = env.reset(seed=0)
    states: Counter[bytes] = Counter()
    wips: Counter[int] = Counter()
    for t in range(12000):
        if t >= 2000:
            states[obs.tobytes()] += 1
            wips[wip(info["view"], scenario.n_wpc)] += 1
        obs, _, term, _, info = env.step(sampler.act(obs, info))
        if term:
            obs, info = env.reset()
    n = sum(states.values())
    return Mechanism(
        greedy_wip_max=g_wip,
        own_wip_mode=wips.most_common(1)[0][0],
        own_share_at_or_below_greedy_wip=round(sum(c for w, c in wips.items() if w <= g_wip) / n, 4),
        own_share_in_greedy_cycle=round(sum(states[x] for x in cycle) / n, 4),
        ramp_states_seen=sum(states[x] > 0 for x in path[:RAMP]),
        own_distinct_states=len(states),
    )


def run_one(variant: str, scenario: str, seed: int, eval_seeds: int) -> dict[str, Any]:
    import time

    import torch

    from mpcbench.agents import load_agent, train
    from mpcbench.bench import evaluate
    from mpcbench.controllers import make_controller
    from mpcbench.scenario import resolve_scenario

    torch.set_num_threads(1)
    sc = resolve_scenario(scenario)
    opt = {"paper-set-1": 72, "paper-set-2": 72, "paper-set-3": 36, "paper-set-4": 36, "paper-set-5": 72}[scenario]
    with tempfile.TemporaryDirectory() as d:
        c0 = time.process_time()
        res = train("ppo-paper", sc, seed, out=d, progress=False, eval_every=0, **VARIANTS[variant])
        train_cpu = time.process_time() - c0
        frames = [pd.read_csv(p) for p in sorted(Path(d).glob("curve_env*.csv"))]
        scores = [float(x) for x in pd.concat(frames).groupby("episode")["reward"].mean().sort_index()]
        sampled = evaluate(load_agent(d, sc, greedy=False), sc, seeds=eval_seeds)
        after_rule = evaluate(WarmStart(make_controller(WARMUP_RULE, sc), load_agent(d, sc)), sc, seeds=1)
        after_self = evaluate(WarmStart(load_agent(d, sc, greedy=False), load_agent(d, sc)), sc, seeds=2)
        mech = mechanism(d, sc)
        each, mean = deviation(scores, "each"), deviation(scores, "mean")
    per_seed = [r.pph for r in sampled.runs]
    return {
        "variant": variant,
        "scenario": scenario,
        "seed": seed,
        "episodes": res.episodes,
        "converged": res.converged,
        "greedy": round(res.pph, 2),
        "sampled_mean": round(float(np.mean(per_seed)), 2),
        "sampled_at_opt": sum(p >= 0.99 * opt for p in per_seed),
        "sampled_seeds": len(per_seed),
        "greedy_after_rule": round(after_rule.pph, 2),
        "greedy_after_sampled": round(after_self.pph, 2),
        "greedy_wip_max": mech.greedy_wip_max,
        "own_wip_mode": mech.own_wip_mode,
        "own_share_at_or_below_greedy_wip": mech.own_share_at_or_below_greedy_wip,
        "own_share_in_greedy_cycle": mech.own_share_in_greedy_cycle,
        "ramp_states_seen": mech.ramp_states_seen,
        "own_distinct_states": mech.own_distinct_states,
        "each_smallest": round(each.smallest, 6),
        "each_first": each.first_episode if each.first_episode is not None else "",
        "mean_smallest": round(mean.smallest, 6),
        "mean_first": mean.first_episode if mean.first_episode is not None else "",
        "train_cpu_s": round(train_cpu, 1),
    }


FIELDS = (
    "variant", "scenario", "seed", "episodes", "converged", "greedy", "sampled_mean", "sampled_at_opt",
    "sampled_seeds", "greedy_after_rule", "greedy_after_sampled", "greedy_wip_max", "own_wip_mode",
    "own_share_at_or_below_greedy_wip", "own_share_in_greedy_cycle", "ramp_states_seen", "own_distinct_states",
    "each_smallest", "each_first", "mean_smallest", "mean_first",
    "train_cpu_s",
)  # fmt: skip


TRACE_TITLES = {
    "all-episodes": "Table 3, 1000 episodes",
    "mean-stop": "Table 3, stopped by the criterion's mean reading",
}


def trace(out: Path, scenario: str = "paper-set-1", seed: int = 0, n: int = 24, variant: str = "all-episodes") -> None:
    """The greedy policy's first ``n`` decisions from the empty cell, with its probabilities over the actions,
    after training under ``variant``."""
    import torch

    from mpcbench.agents import load_agent, train
    from mpcbench.env import ModularProductionEnv
    from mpcbench.scenario import resolve_scenario

    torch.set_num_threads(1)
    sc = resolve_scenario(scenario)
    with tempfile.TemporaryDirectory() as d:
        res = train("ppo-paper", sc, seed, out=d, progress=False, eval_every=0, **VARIANTS[variant])
        g = load_agent(d, sc, greedy=True)
        env = ModularProductionEnv(sc)
        obs, info = env.reset(seed=0)
        lines = [
            f"# Greedy `ppo-paper` ({TRACE_TITLES.get(variant, variant)}), {scenario}, training seed {seed}: the first "
            f"{n} decisions from the empty cell",
            "",
            f"Trained {res.episodes} episodes; greedy from the empty cell {res.pph:.1f} PPH.",
            "",
            "| time (s) | products in the cell | valid actions | policy probabilities (" + ", ".join(ACTION_NAMES)
            + ") | chosen |",
            "|---|---|---|---|---|",
        ]  # fmt: skip
        for _ in range(n):
            logits = g.policy.logits(obs[None, :])[0]
            p = np.exp(logits - logits.max())
            p /= p.sum()
            a = g.act(obs, info)
            valid = [ACTION_NAMES[i] for i, m in enumerate(info["action_mask"]) if m]
            lines.append(
                f"| {info['time']} | {wip(info['view'], sc.n_wpc)} | {', '.join(valid)} | "
                f"{' '.join(f'{x:.2f}' for x in p)} | {ACTION_NAMES[a]} |"
            )
            obs, _, _, _, info = env.step(a)
    (out / f"mechanism-{scenario}-seed-{seed}.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


RECORDS = Path(__file__).resolve().parents[1] / "results" / "records"
BASELINE = "Table 3 defaults (reference records)"


def baseline(df: pd.DataFrame, opt: dict[str, int]) -> list[str]:
    """Rows of the first table for the reference run's `ppo-paper` records (today's defaults) on the sets and
    seeds of ``df``: read from their result fields, not trained here; the warm-start columns are not recorded."""
    lines = []
    for s in sorted(df.scenario.unique()):
        recs = []
        for n in sorted({int(x) for x in df[df.scenario == s].seed}):
            f = RECORDS / s / "ppo-paper" / f"seed-{n}.json"
            if f.exists():
                recs.append(json.loads(f.read_text(encoding="utf-8"))["result"])
        if not recs:
            continue
        o = opt[s]
        sampled = [p for r in recs for p in r["sampled_pph"]]
        lines.append(
            f"| {BASELINE} | {s[-1]} | {PAPER[s]} | {len(recs)} | {np.mean([r['train']['episodes'] for r in recs]):.0f} | "
            f"{sum(r['pph'] >= 0.99 * o for r in recs)} | {np.mean([r['pph'] for r in recs]):.1f} | "
            f"{sum(p >= 0.99 * o for p in sampled)} / {len(sampled)} | "
            f"{np.mean([np.mean(r['sampled_pph']) for r in recs]):.1f} | - | - |"
        )
    return lines


def bar(df: pd.DataFrame, opt: dict[str, int]) -> list[str]:
    """Per setting, the reproduction bar on the runs there (all their seeds at 99% of the optimum on sets 1, 3, 4
    and 5, a mean of at least 70 on set 2), greedy and sampled (a run's sampled mean over its sampling seeds),
    with the reference records of the same sets and seeds first."""
    per_run: list[tuple[str, str, float, float]] = []
    for s in sorted(df.scenario.unique()):
        for n in sorted({int(x) for x in df[df.scenario == s].seed}):
            f = RECORDS / s / "ppo-paper" / f"seed-{n}.json"
            if f.exists():
                r = json.loads(f.read_text(encoding="utf-8"))["result"]
                per_run.append((BASELINE, s, r["pph"], float(np.mean(r["sampled_pph"]))))
    per_run += [(r.variant, r.scenario, r.greedy, r.sampled_mean) for r in df.itertuples()]
    runs = pd.DataFrame(per_run, columns=["variant", "scenario", "greedy", "sampled"])
    sets = sorted(runs.scenario.unique())
    lines = [
        "The reproduction bar on these runs, per setting (sets 1, 3, 4, 5: runs at 99% of the optimum of runs; "
        "set 2: the mean; sampled: each run's mean over its sampling seeds):",
        "",
        "| setting | " + " | ".join(f"set {s[-1]} greedy" for s in sets) + " | "
        + " | ".join(f"set {s[-1]} sampled" for s in sets) + " | bar met, greedy / sampled |",
        "|---|" + "---|" * (2 * len(sets) + 1),
    ]  # fmt: skip
    for v in [BASELINE, *sorted(df.variant.unique())]:
        g = runs[runs.variant == v]
        cells, ok = [], {"greedy": True, "sampled": True}
        for col in ("greedy", "sampled"):
            for s in sets:
                x = g[g.scenario == s][col]
                if s == "paper-set-2":
                    cells.append(f"{x.mean():.1f}")
                    ok[col] &= bool(x.mean() >= 70)
                else:
                    k = int((x >= 0.99 * opt[s]).sum())
                    cells.append(f"{k} / {len(x)}")
                    ok[col] &= k == len(x)
        yn = {True: "yes", False: "no"}
        lines.append(f"| {v} | " + " | ".join(cells) + f" | {yn[ok['greedy']]} / {yn[ok['sampled']]} |")
    return lines


def summarize(rows: list[dict[str, Any]], path: Path) -> None:
    df = pd.DataFrame(rows)
    opt = {"paper-set-1": 72, "paper-set-2": 72, "paper-set-3": 36, "paper-set-4": 36, "paper-set-5": 72}
    groups = list(df.sort_values(["variant", "scenario", "seed"]).groupby(["variant", "scenario"], sort=False))
    lines = [
        "| setting | set | paper | runs | episodes (mean) | greedy: runs >= 99% | greedy mean | sampled: seeds >= 99% "
        "| sampled mean | greedy after an hour of `nearest`: runs >= 99% (mean) | greedy after an hour of its own "
        "sampling: mean |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *baseline(df, opt),
    ]
    for (v, s), g in groups:
        o = opt[s]
        lines.append(
            f"| {v} | {s[-1]} | {PAPER[s]} | {len(g)} | {g.episodes.mean():.0f} | {int((g.greedy >= 0.99 * o).sum())} "
            f"| {g.greedy.mean():.1f} | {int(g.sampled_at_opt.sum())} / {int(g.sampled_seeds.sum())} | "
            f"{g.sampled_mean.mean():.1f} | {int((g.greedy_after_rule >= 0.99 * o).sum())} "
            f"({g.greedy_after_rule.mean():.1f}) | {g.greedy_after_sampled.mean():.1f} |"
        )
    lines += ["", *bar(df, opt)]
    if "own_share_in_greedy_cycle" in df:
        lines += ["", "Mechanism: greedy from the empty cell against the agent's own continuing sampled play "
                  "(decisions 2,000-12,000), runs where greedy is below 99% / at 99% or more:", "",
                  "| setting | set | greedy below 99%: runs | greedy's most products in the cell, last hour (median) | "
                  "own play's commonest (median) | own play in a state of greedy's final cycle (mean share) | "
                  f"of greedy's first {RAMP} states, seen in own play (mean) | same three for the runs at 99% |",
                  "|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for (v, s), g in groups:
            bad, good = g[g.greedy < 0.99 * opt[s]], g[g.greedy >= 0.99 * opt[s]]

            def cols(x: pd.DataFrame) -> str:
                if not len(x):
                    return "- | - | - | -"
                return (f"{x.greedy_wip_max.median():g} | {x.own_wip_mode.median():g} | "
                        f"{x.own_share_in_greedy_cycle.mean():.3f} | {x.ramp_states_seen.mean():.1f}")  # fmt: skip

            good_cols = cols(good).split(" | ")
            lines.append(f"| {v} | {s[-1]} | {len(bad)} | {cols(bad)} | {', '.join(good_cols)} |")
    lines += ["", "The convergence criterion, smallest relative deviation reached in a run (tolerance 0.001), "
              "and how many runs it would have stopped:", "",
              "| setting | set | 'each' reading: min over runs / median | held in runs | 'mean' reading: min / median "
              "| held in runs | first episode it held, 'mean' reading (median) |",
              "|---|---|---|---|---|---|---|"]  # fmt: skip
    for (v, s), g in groups:
        each = pd.to_numeric(g["each_first"], errors="coerce").dropna()
        firsts = pd.to_numeric(g["mean_first"], errors="coerce").dropna()
        lines.append(
            f"| {v} | {s[-1]} | {g.each_smallest.min():.4f} / {g.each_smallest.median():.4f} | {len(each)} of {len(g)} "
            f"| {g.mean_smallest.min():.6f} / {g.mean_smallest.median():.6f} | {len(firsts)} of {len(g)} | "
            f"{f'{firsts.median():.0f}' if len(firsts) else 'never'} |"
        )
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_rows(runs: Path) -> list[dict[str, Any]]:
    """The rows of a ``runs.csv`` (none when there is no file), numbers as floats: what :func:`summarize` reads."""
    rows: list[dict[str, Any]] = []
    if runs.exists():
        for r in csv.DictReader(runs.open()):
            rows.append({k: (v if k in ("variant", "scenario", "each_first", "mean_first", "converged") else
                             float(v)) for k, v in r.items() if v is not None})  # fmt: skip
    return rows


def parse_range(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b) + 1)) if b else [int(x) for x in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default="all-episodes", help=f"comma list of {', '.join(VARIANTS)}")
    ap.add_argument("--sets", default="1-5", help="paper sets: a range A-B or a comma list")
    ap.add_argument("--seeds", default="0-9", help="a range A-B or a comma list")
    ap.add_argument("--eval-seeds", type=int, default=10, help="sampling seeds per checkpoint")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--trace", action="store_true", help="also write a greedy trace (--trace-set, --trace-seed)")
    ap.add_argument("--trace-only", action="store_true", help="only write the greedy trace")
    ap.add_argument("--trace-set", type=int, default=1, help="the paper set of the greedy trace")
    ap.add_argument("--trace-seed", type=int, default=0, help="the training seed of the greedy trace")
    ap.add_argument("--trace-variant", default="all-episodes", help="the training setting of the greedy trace")
    ap.add_argument("--summary-only", action="store_true", help="rewrite summary.md from runs.csv, train nothing")
    ap.add_argument("--out", required=True, help="result folder, named by the question it answers")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    trace_args = (out, f"paper-set-{args.trace_set}", args.trace_seed, 24, args.trace_variant)
    if args.trace_only:
        trace(*trace_args)
        return
    runs = out / "runs.csv"
    rows = read_rows(runs)
    done = {(r["variant"], r["scenario"], int(r["seed"])) for r in rows}
    todo = [
        (v, f"paper-set-{s}", n)
        for v in args.variants.split(",")
        for n in parse_range(args.seeds)
        for s in parse_range(args.sets)
        if (v, f"paper-set-{s}", n) not in done
    ]
    if args.summary_only:
        todo = []
    new = not runs.exists()
    with runs.open("a", newline="") as f, ProcessPoolExecutor(max(1, args.jobs)) as pool:
        w = csv.DictWriter(f, FIELDS)
        if new:
            w.writeheader()
        futs = [pool.submit(run_one, v, s, n, args.eval_seeds) for v, s, n in todo]
        if args.trace:
            futs.append(pool.submit(trace, *trace_args))
        for fut in as_completed(futs):
            r = fut.result()
            if r is None:
                continue
            w.writerow(r)
            f.flush()
            os.fsync(f.fileno())
            rows.append(r)
            print({k: r[k] for k in ("variant", "scenario", "seed", "greedy", "sampled_mean", "episodes")}, flush=True)
    summarize(rows, out / "summary.md")
    print((out / "summary.md").read_text())


if __name__ == "__main__":
    main()
