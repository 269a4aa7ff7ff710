"""Several seeds trained at once: each seed computes exactly what it computes alone (weights, evaluations,
learning curves, diagnostics), a seed that stops is dropped while the others go on, a batch resumes exactly, and
``mpcbench train --seeds`` names its seeds as a range or a list.

Bit-identity between a seed in a batch and the seed alone is a property of this machine's kernels (MKL rounds some
small products by the alignment of their input; :mod:`mpcbench.agents.stacked` keeps every seed's call as the seed
alone makes it). The single-seed path is the trainers' own arithmetic anywhere.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch
import torch.nn as nn

from mpcbench.agents import train, train_seeds
from mpcbench.agents.checkpoint import load_checkpoint
from mpcbench.agents.stacked import StackedLinear, clip_grad_norm_per_seed, stack_modules
from mpcbench.cli import main


def _rows(path: Path) -> list[list[str]]:
    with open(path) as f:
        rows = list(csv.reader(f))
    if rows and "train_cpu_s" in rows[0]:  # a time, not a result
        i = rows[0].index("train_cpu_s")
        rows = [r[:i] + r[i + 1 :] for r in rows]
    return rows


def _same_run(alone: Path, batched: Path) -> None:
    a, b = load_checkpoint(alone / "checkpoint.pt"), load_checkpoint(batched / "checkpoint.pt")
    assert a.state_dict.keys() == b.state_dict.keys()
    assert all(torch.equal(a.state_dict[k], b.state_dict[k]) for k in a.state_dict)
    for key in ("episode", "actions", "scores", "converged"):
        assert a.progress[key] == b.progress[key], key
    assert [e[:2] for e in a.progress["evals"]] == [e[:2] for e in b.progress["evals"]]
    for f in sorted(alone.glob("*.csv")):
        assert _rows(f) == _rows(batched / f.name), f.name


# -- the stacked primitives --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("n_in", "n_out", "rows"), [(27, 64, 500), (64, 6, 125), (64, 1, 40), (20, 80, 3)])
def test_a_stacked_layer_is_each_seeds_layer_forward_and_backward(n_in: int, n_out: int, rows: int) -> None:
    torch.manual_seed(0)
    layers = [nn.Linear(n_in, n_out) for _ in range(3)]
    stacked = StackedLinear(layers)
    x = torch.randn(3, rows, n_in, requires_grad=True)
    g = torch.randn(3, rows, n_out)
    (stacked(x) * g).sum().backward()
    for s, layer in enumerate(layers):
        xs = x.detach()[s].clone().requires_grad_()
        y = layer(xs)
        (y * g[s]).sum().backward()
        assert torch.equal(y, stacked(x)[s])
        assert torch.equal(layer.weight.grad, stacked.weight.grad[s]) and torch.equal(
            layer.bias.grad, stacked.bias.grad[s]
        )
        assert torch.equal(xs.grad, x.grad[s])


def test_gradients_are_clipped_per_seed_as_torch_clips_one_network() -> None:
    torch.manual_seed(1)
    nets = [nn.Sequential(nn.Linear(20, 64), nn.Tanh(), nn.Linear(64, 6)) for _ in range(3)]
    stacked = stack_modules(nets)
    for p in stacked.parameters():
        p.grad = torch.randn_like(p) * torch.tensor([0.01, 1.0, 10.0]).view(3, *([1] * (p.dim() - 1)))
    for s, net in enumerate(nets):
        for q, p in zip(net.parameters(), stacked.parameters(), strict=True):
            q.grad = p.grad[s].clone()
    clip_grad_norm_per_seed(list(stacked.parameters()), 0.5)
    for s, net in enumerate(nets):
        nn.utils.clip_grad_norm_(net.parameters(), 0.5)
        assert all(torch.equal(q.grad, p.grad[s]) for q, p in zip(net.parameters(), stacked.parameters(), strict=True))


# -- each seed as alone ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kind", "scenario", "kw"),
    [
        ("ppo", "paper-set-3", {"episodes": 3, "n_envs": 4, "rollout": 60, "reset_every": 35, "eval_every": 240}),
        ("dispatch", "paper-set-1", {"episodes": 2, "n_envs": 2, "rollout": 32, "minibatches": 2, "reset_every": 20}),
    ],
    ids=["ppo", "dispatch"],
)  # fmt: skip
def test_every_seed_of_a_batch_trains_as_it_trains_alone(kind: str, scenario: str, kw: dict, tmp_path: Path) -> None:
    results = train_seeds(kind, scenario, [0, 2], out=tmp_path / "batch", progress=False, **kw)
    assert [r.seed for r in results] == [0, 2] and all(r.batch_seeds == [0, 2] for r in results)
    for r in results[-1:]:  # the second seed of the batch: its own streams, its own slice of every tensor
        alone = train(kind, scenario, r.seed, out=tmp_path / f"alone-{r.seed}", progress=False, **kw)
        assert alone.batch_seeds == [r.seed] and (alone.pph, alone.actions) == (r.pph, r.actions)
        _same_run(tmp_path / f"alone-{r.seed}", tmp_path / "batch" / f"seed-{r.seed}")


def test_a_seed_that_converges_stops_and_the_others_go_on(tmp_path: Path) -> None:
    """ppo-paper's criterion (a short window here) stops seeds at different episodes; each is dropped from the
    batch when it stops, and every seed's run is the one it makes alone."""
    kw = {"episodes": 40, "eval_every": 0, "convergence_window": 5, "convergence_run": 2, "convergence_tol": 0.05}
    seeds = [0, 1, 2]
    results = train_seeds("ppo-paper", "paper-set-1", seeds, out=tmp_path / "batch", progress=False, **kw)
    assert all(r.converged for r in results) and len({r.episodes for r in results}) > 1
    for s in seeds:
        train("ppo-paper", "paper-set-1", s, out=tmp_path / f"alone-{s}", progress=False, **kw)
        _same_run(tmp_path / f"alone-{s}", tmp_path / "batch" / f"seed-{s}")


def test_a_batch_resumes_exactly(tmp_path: Path) -> None:
    kw = {"episodes": 4, "n_envs": 2, "rollout": 50, "reset_every": 30, "eval_every": 0, "anneal_lr": False}
    full = train_seeds("ppo", "paper-set-1", [3, 4], out=tmp_path / "full", progress=False, **kw)
    train_seeds("ppo", "paper-set-1", [3, 4], out=tmp_path / "half", progress=False, **{**kw, "episodes": 2})
    halves = [tmp_path / "half" / f"seed-{s}" / "checkpoint.pt" for s in (3, 4)]
    resumed = train_seeds("ppo", "paper-set-1", [], resume=halves, progress=False, episodes=4)
    assert [r.episodes for r in resumed] == [4, 4]
    for f, r in zip(full, resumed, strict=True):
        a, b = load_checkpoint(f.checkpoint).state_dict, load_checkpoint(r.checkpoint).state_dict
        assert all(torch.equal(a[k], b[k]) for k in a)


# -- the command line ------------------------------------------------------------------------------------------------
def test_cli_seeds_a_range_or_a_list_one_json_line_each(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    argv = ["train", "--agent", "ppo-paper", "--scenario", "paper-set-1", "--episodes", "2", "--out", str(out)]
    assert main([*argv, "--seeds", "0,3", "--json", "--quiet"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert [d["seed"] for d in lines] == [0, 3]
    for d in lines:
        assert {"seed", "pph", "checkpoint"} <= set(d) and Path(
            d["checkpoint"]
        ) == out / f"seed-{d['seed']}" / "checkpoint.pt"
        assert d["batch_seeds"] == [0, 3]
    assert main([*argv[:-2], "--out", str(tmp_path / "r2"), "--seeds", "1-2", "--quiet"]) == 0
    assert "seed 1" in capsys.readouterr().out and (tmp_path / "r2" / "seed-2" / "checkpoint.pt").is_file()


@pytest.mark.parametrize(
    ("extra", "needle"),
    [(["--seeds", "5"], "--seed 5, for 5 seeds --seeds 0-4"), (["--seeds", "3-1"], "range or a list"),
     (["--seeds", "0,0"], "given twice"), (["--seeds", "0-1", "--seed", "2"], "give one"),
     (["--seeds", "a"], "range or a list")],
)  # fmt: skip
def test_cli_seeds_refusals(extra: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    argv = ["train", "--agent", "ppo", "--scenario", "paper-set-1", "--out", str(out), "--quiet", *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not out.exists()


# -- greedy evaluation of a batch --------------------------------------------------------------------------------------
@pytest.mark.parametrize("scenario", ["paper-set-3", "paper-set-1-noise"])
def test_a_batchs_greedy_evaluation_is_each_seeds_alone(scenario: str) -> None:
    """On a deterministic cell one run per seed, on a stochastic one every evaluation seed's run of every training
    seed, all in lockstep: each seed's PPH is the one :func:`mpcbench.bench.evaluate` gives its policy alone."""
    import numpy as np

    from mpcbench.agents import ppo
    from mpcbench.agents.common import greedy_pph, greedy_pphs
    from mpcbench.env import ModularProductionEnv
    from mpcbench.scenario import resolve_scenario

    sc, opts = resolve_scenario(scenario), ppo.Config().env_options()
    space = ModularProductionEnv(sc, **opts.env_kwargs()).observation_space
    scale = (1.0 / np.maximum(space.high, 1.0)).astype(np.float32)
    n_act = ModularProductionEnv(sc, **opts.env_kwargs()).action_space.n
    torch.manual_seed(3)
    nets = [ppo.Agent(space.shape[0], n_act, (64, 64)) for _ in range(2)]
    alone = [greedy_pph(ppo.numpy_actor(n, scale), sc, opts) for n in nets]
    assert greedy_pphs(ppo.numpy_actor(stack_modules(nets), scale), sc, opts) == alone
