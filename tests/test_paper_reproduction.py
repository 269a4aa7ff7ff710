"""The paper reproduced honestly: evaluation modes, the published column, curves kept with the records, figures.

* ``mpcbench evaluate`` greedy or ``--sample``, from the empty cell or after a warm-up controller (where the
  hand-over and the window fall), and its bad combinations (exit 2);
* Table 4's "published" column is :data:`mpcbench.paper.PUBLISHED`, read from there;
* Fig. 5 is drawn from the curves kept under the store's ``curves/`` (no ``runs/`` folder), at most
  1560 px wide; Fig. 6 names its seed and shows the spread of the seeds' cycles.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

from mpcbench import bench, paper, report
from mpcbench.agents import load_agent, train
from mpcbench.cli import main
from mpcbench.controllers import make_controller
from mpcbench.figures import DPI, MAX_WIDTH_IN, draw_all, kept_curves, strategy_spread
from mpcbench.records import RunRecord
from mpcbench.report_data import load_store
from mpcbench.scenario import resolve_scenario
from mpcbench.store import RecordKey, curve_files, make_record, write_curves, write_record

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A ppo-paper checkpoint of a short training on paper-set-1 (a policy, not a good one) and its curves."""
    out = tmp_path_factory.mktemp("ppo-paper")
    train("ppo-paper", "paper-set-1", 0, out=out, progress=False, episodes=3, n_envs=2)
    return out


@pytest.fixture(scope="module")
def checkpoint(run_dir) -> str:
    return str(run_dir / "checkpoint.pt")


def _evaluate_json(capsys, *argv: str) -> dict:
    capsys.readouterr()
    assert main(["evaluate", "--scenario", "paper-set-1", "--json", *argv]) == 0
    return json.loads(capsys.readouterr().out)


# -- evaluation modes ---------------------------------------------------------------------------------------------------
def test_greedy_is_the_default_and_says_so(capsys, checkpoint):
    out = _evaluate_json(capsys, "--controller", f"ppo-paper:{checkpoint}")
    assert out["mode"] == "greedy" and out["warmup_controller"] is None
    assert out["warmup_s"] == bench.WARMUP_S and out["window_s"] == [bench.WARMUP_S, bench.HORIZON_S]
    assert len(out["per_seed_pph"]) == 1 and out["pph_ci95"] is None  # one deterministic run


def test_sample_gives_every_seed_and_the_suites_interval(capsys, checkpoint):
    out = _evaluate_json(capsys, "--controller", f"ppo-paper:{checkpoint}", "--sample", "--seeds", "4")
    assert out["mode"] == "sample" and out["seeds"] == [0, 1, 2, 3]
    per_seed = out["per_seed_pph"]
    assert len(per_seed) == 4 and out["pph"] == pytest.approx(sum(per_seed) / 4)
    assert out["pph_ci95"] == list(bench.confidence_interval(per_seed))  # the tables' bootstrap, not a second one
    # the sampling controller is the one load_agent(greedy=False) gives, scored the same way
    sc = resolve_scenario("paper-set-1")
    direct = bench.evaluate(load_agent(checkpoint, sc, greedy=False), sc, seeds=4)
    assert [r.pph for r in direct.runs] == per_seed


def test_sample_defaults_to_ten_seeds(capsys, checkpoint):
    out = _evaluate_json(capsys, "--controller", f"ppo-paper:{checkpoint}", "--sample")
    assert len(out["per_seed_pph"]) == 10 and len(out["pph_ci95"]) == 2


def test_a_rule_has_no_mode(capsys):
    assert _evaluate_json(capsys, "--controller", "fifo")["mode"] is None


def test_a_warmup_by_the_agent_itself_for_an_hour_is_the_default_protocol(checkpoint):
    sc = resolve_scenario("paper-set-1")
    agent = load_agent(checkpoint, sc)
    default = bench.evaluate(agent, sc)
    warm = bench.evaluate(agent, sc, warmup_controller=agent, warmup_s=bench.WARMUP_S)
    assert warm.runs[0].pph == default.runs[0].pph and warm.runs[0].products == default.runs[0].products
    assert warm.warmup_controller == "self" and default.warmup_controller is None


class _Counting:
    """A rule that counts its decisions (the warm-up controller of the placement test)."""

    def __init__(self, inner):
        self.inner, self.calls = inner, 0

    def reset(self, seed):
        self.inner.reset(seed)

    def act(self, obs, info):
        self.calls += 1
        return self.inner.act(obs, info)


def test_the_warmup_controller_decides_before_the_handover_and_the_window_follows_it(checkpoint):
    sc = resolve_scenario("paper-set-1")
    agent = load_agent(checkpoint, sc)
    lead = _Counting(make_controller("nearest", sc))
    start, end = bench.steady_state_window(5000)
    assert (start, end) == (5000, 5000 + bench.WINDOW_S)
    res = bench.evaluate(agent, sc, warmup_controller=lead, warmup_s=start, horizon_s=end, trace=True)
    run = res.runs[0]
    times = [t for t, _agv, _a in run.trace]
    # the warm-up controller made every decision before warmup_s, the agent every one from the first at/after it
    assert lead.calls == sum(t < start for t in times) > 0
    assert run.handover_time == min(t for t in times if t >= start)
    assert res.window == (start, end) and run.sim_time >= end
    assert res.to_dict()["warmup_s"] == start and res.to_dict()["window_s"] == [start, end]


def test_steady_state_window_refuses_negative_seconds():
    with pytest.raises(ValueError, match="warmup_s"):
        bench.steady_state_window(-1)


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--controller", "fifo", "--sample"], "--sample: expected a learned agent"),
        (["--controller", "CKPT", "--warmup-controller", "no-such-rule", "--warmup-s", "60"], "--warmup-controller"),
        (["--controller", "CKPT", "--warmup-s", "-5"], "--warmup-s"),
        (["--controller", "CKPT", "--warmup-controller", "nearest"], "expected --warmup-s"),
    ],
)
def test_bad_mode_combinations_exit_2_with_one_message(capsys, checkpoint, argv, says):
    argv = [a.replace("CKPT", f"ppo-paper:{checkpoint}") for a in argv]
    capsys.readouterr()
    assert main(["evaluate", "--scenario", "paper-set-1", *argv]) == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err


# -- the published column -----------------------------------------------------------------------------------------------
@pytest.fixture
def store(tmp_path) -> Path:
    out = tmp_path / "store"
    shutil.copytree(DATA / "report_store", out)
    return out


def test_the_published_column_is_mpcbench_paper(store, monkeypatch):
    text, num = report.table4(load_store(store))
    for s, printed, value in zip(text["Set"], text["published"], num["published_pph"], strict=True):
        pub = paper.published(s)
        if pub is None:
            assert printed == "—" and value != value  # NaN: an empty cell of the numeric table
        else:
            assert (printed, value) == (pub.printed, pub.pph)
    assert any(paper.published(s) for s in text["Set"])
    # typed once: change the data and the column follows
    changed = tuple(replace(p, printed=f"≈ {p.pph + 1:g}", pph=p.pph + 1) for p in paper.PUBLISHED)
    monkeypatch.setattr(paper, "PUBLISHED", changed)
    text2, num2 = report.table4(load_store(store))
    row = text2.set_index("Set").loc["paper-set-1"]
    assert row["published"] == "≈ 73" and num2.set_index("set").loc["paper-set-1", "published_pph"] == 73


def test_published_data_names_its_source():
    assert [p.scenario for p in paper.PUBLISHED] == [f"paper-set-{i}" for i in range(1, 6)]
    for p in paper.PUBLISHED:
        assert p.source.startswith("Table 4, set") and p.printed == f"≈ {p.pph:g}"
    assert paper.published("paper-set-2").pph == 70 and paper.published("flex-alt") is None


def _train_record(store: Path, label: str, seed: int, result: RunRecord, envs: int = 4) -> None:
    cfg = {"kind": "train", "agent": "ppo-paper", "seed": seed, "envs": envs, "episodes": 3}
    rec = make_record("train", RecordKey("paper-set-1", label, seed), "h", cfg, {}, 0.1, result.to_dict())
    write_record(store, rec)


def _result(pph: float, sampled: tuple[float, ...] = (), strategy: dict | None = None) -> RunRecord:
    return RunRecord(pph, 0, 0, 39600, 0, 0, False, None, False, 0.0, checkpoint="x", strategy=strategy,
                     sampled_pph=sampled)  # fmt: skip


def test_the_sampled_column_is_the_records_sampled_evaluation(tmp_path):
    store = tmp_path / "s"
    shutil.copytree(
        DATA / "report_store" / "records" / "paper-set-1" / "optimum", store / "records" / "paper-set-1" / "optimum"
    )
    _train_record(store, "ppo-paper", 0, _result(37.9, (72.0, 71.5)))
    _train_record(store, "ppo-paper", 1, _result(72.0, (72.0, 72.0)))
    text, num = report.table4(load_store(store))
    row = num.set_index("set").loc["paper-set-1"]
    assert row["sampled_pph"] == pytest.approx((71.75 + 72.0) / 2) and row["sampled_seeds"] == 2
    assert row["sampled_within_1pct"] == 2 and row["learned_within_1pct"] == 1  # 71.75 is within 1% of 72
    # the count with the 95% Wilson interval of its share (scipy's binomtest: 1 of 2 is 9-91%)
    assert text.set_index("Set").loc["paper-set-1", "Learned PPH"].endswith("· 1/2 (9-91%)")
    assert (row["learned_within_lo"], row["learned_within_hi"]) == (0.09, 0.91)
    assert (row["sampled_within_lo"], row["sampled_within_hi"]) == (0.34, 1.0)


# -- curves kept with the records, and the figures ----------------------------------------------------------------------
def test_fig5_is_drawn_from_the_kept_curves_alone(tmp_path, run_dir):
    from PIL import Image

    store = tmp_path / "s"
    csvs = sorted(run_dir.glob("curve_env*.csv"))
    for label, envs in (("ppo-paper-envs2", 2), ("ppo-paper", 4), ("ppo-paper-envs6", 6)):
        key = RecordKey("paper-set-1", label, 0)
        rel = write_curves(store, key, csvs)
        assert all(r.startswith("curves/") and r.endswith(".csv.gz") for r in rel)
        _train_record(store, label, 0, replace(_result(72.0), curves=rel), envs=envs)
    assert not (store / "runs").exists()
    data = load_store(store)
    run = data.runs[("paper-set-1", "ppo-paper")][0]
    frames = kept_curves(store, run)
    assert len(frames) == len(csvs) == len(curve_files(store, RecordKey("paper-set-1", "ppo-paper", 0)))
    assert list(frames[0]["reward"]) == list(__import__("pandas").read_csv(csvs[0])["reward"])
    written, errors = draw_all(data, tmp_path / "figs", store)
    png = tmp_path / "figs" / "learning-curves.png"
    assert png in written, errors
    assert Image.open(png).size[0] <= round(MAX_WIDTH_IN * DPI) == 1560


def test_fig6_names_its_seed_and_the_spread_comes_from_the_records(tmp_path):
    from PIL import Image

    store = tmp_path / "s"
    cyc = ["source", "M1.IB", "M1.OB", "M2.IB", "M2.OB", "sink"]
    one = {"agvs": [{"loaded": False, "location": "sink"}], "machines": [[0, 0, 0], [0, 1, 0]], "ss": 9}
    two = {"agvs": [{"loaded": False, "location": "sink"}], "machines": [[0, 1, 0], [0, 1, 0]], "ss": 8}
    slow = {"found": True, "cycle": cyc, "state": one, "period_s": 95, "pph": 37.894737}
    fast = {"found": True, "cycle": cyc, "state": two, "period_s": 50, "pph": 72.0}
    for seed, st, pph in (
        (0, slow, 37.9),
        (1, fast, 72.0),
        (2, slow, 37.9),
        (3, {"found": False, "deadlock": True}, 0),
    ):
        _train_record(store, "ppo-paper", seed, _result(pph, strategy=st))
    info = json.loads((DATA / "report_store" / "records" / "paper-set-1" / "optimum" / "solve.json").read_text())
    data = load_store(store)
    data.info["paper-set-1"] = info["scenario_info"]
    spread = strategy_spread(data.runs[("paper-set-1", "ppo-paper")])
    assert [(r.seeds, r.products_in_cell, r.outcome) for r in spread] == [
        ((0, 2), 1, "cycle"),
        ((1,), 2, "cycle"),
        ((3,), None, "deadlock"),
    ]
    written, errors = draw_all(data, tmp_path / "figs", store)
    png = tmp_path / "figs" / "strategy-paper-set-1.png"
    assert png in written, errors
    assert Image.open(png).size[0] <= 1560
