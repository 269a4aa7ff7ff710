"""The windowed best-known reference: plays that replay, never below the rules, deterministic."""

from __future__ import annotations

import json

import pytest
from mpcbench.baselines import rules as R
from mpcbench.baselines.optimum.linear_policy import LinearPolicy, rule_weights
from mpcbench.baselines.optimum.play import InvalidPlayError, load_play, replay_actions, save_play
from mpcbench.baselines.optimum.windowed import stored_search, windowed_search

from mpcbench.bench import evaluate
from mpcbench.families import generate
from mpcbench.scenario import BUNDLED_DIR, load_scenario, resolve_scenario

BUDGET = 5  # play equivalents: the four rules' plays and a few more
RULES = {
    "fifo": R.FifoController,
    "bottleneck-first": R.BottleneckFirstController,
    "nearest": R.NearestController,
    "longest-queue": R.LongestQueueController,
}


class _Ctl:
    def __init__(self, pol):
        self.pol = pol

    def reset(self, seed=None):
        pass

    def act(self, obs, info):
        mask = [int(v) for v in info["action_mask"]]
        return mask.index(1) if sum(mask) == 1 else self.pol(info["view"], mask)


@pytest.fixture(scope="module")
def cells(tmp_path_factory):
    path = tmp_path_factory.mktemp("cells") / "line-6-seed0.toml"
    path.write_text(generate("line-6", 0), encoding="utf-8")
    line6 = load_scenario(path)
    assert line6.content_hash == load_scenario(BUNDLED_DIR / "families" / "line-6-seed0.toml").content_hash
    return {"paper-set-1": resolve_scenario("paper-set-1"), "line-6-seed0": line6}


@pytest.fixture(scope="module")
def results(cells):
    return {name: windowed_search(sc, budget=BUDGET, seed=0) for name, sc in cells.items()}


def test_not_below_any_rule_and_replays(cells, results):
    for name, sc in cells.items():
        res = results[name]
        for rule, cls in RULES.items():
            pph = evaluate(cls(sc), sc).pph
            assert res.pph >= pph, (name, rule)
            assert dict(res.rule_pph)[rule] == pph
        assert replay_actions(sc, res.actions) == res.pph
        assert res.evaluations >= 4 and res.decisions > 0 and res.source


def test_linear_seeds_are_the_rules(cells):
    """The weight vectors of rule_weights play each classical rule's play, action for action."""
    sc = cells["paper-set-1"]
    for rule, cls in RULES.items():
        a = evaluate(cls(sc), sc, trace=True).runs[0].trace
        pol = LinearPolicy(sc, *rule_weights(rule))

        b = evaluate(_Ctl(pol), sc, trace=True).runs[0].trace
        assert a == b, rule


def test_tampered_play_raises(cells, results):
    sc = cells["paper-set-1"]
    acts = list(results["paper-set-1"].actions)
    # the first action is a pickup by an empty AGV at the source: the sink is never valid there
    bad = [sc.sink, *acts[1:]]
    with pytest.raises(InvalidPlayError):
        replay_actions(sc, bad)
    mid = len(acts) // 2
    with pytest.raises(InvalidPlayError):
        replay_actions(sc, acts[:mid])  # ends before the window does
    with pytest.raises(InvalidPlayError):
        replay_actions(sc, [*acts, 0])  # actions left over


def test_save_load_round_trip(tmp_path, cells, results):
    sc = cells["line-6-seed0"]
    res = results["line-6-seed0"]
    path = save_play(tmp_path / "play.json", sc, res)
    d = json.loads(path.read_text())
    assert d["scenario"] == sc.name and d["scenario_hash"] == sc.content_hash
    assert d["locations"] == list(sc.locations)
    play = load_play(path, sc)
    assert play.actions == res.actions and play.pph == res.pph and play.source == res.source
    assert replay_actions(sc, play.actions) == play.pph
    with pytest.raises(ValueError):
        load_play(path, cells["paper-set-1"])  # another cell
    stored = stored_search(play, res.budget, res.seed)
    assert stored is not None and stored.rule_pph == res.rule_pph  # the search's order (JSON sorts the keys)
    assert stored.best_rule == res.best_rule


def test_deterministic(cells, results):
    sc = cells["paper-set-1"]
    again = windowed_search(sc, budget=BUDGET, seed=0)
    first = results["paper-set-1"]
    assert (again.pph, again.actions, again.source, again.evaluations, again.decisions) == (
        first.pph,
        first.actions,
        first.source,
        first.evaluations,
        first.decisions,
    )


def test_the_best_linear_weights_play_the_best_linear_value(cells):
    """``linear_weights`` are the best linear policy's: rebuilt, it plays ``linear_pph``; with no weight search they
    are the best rule's weights and play that rule's value."""
    sc = cells["line-6-seed0"]
    res = windowed_search(sc, budget=12, seed=0, es_share=0.9, look_share=0.0)
    pol = LinearPolicy.from_weights(sc, res.linear_weights)
    assert pol.weights == res.linear_weights
    assert evaluate(_Ctl(pol), sc).pph == res.linear_pph
    assert res.linear_pph > max(dict(res.rule_pph).values())  # the search found a better one than every rule
    bare = windowed_search(sc, budget=BUDGET, seed=0, es_share=0.0, look_share=0.0)
    name, value = bare.best_rule
    rule = LinearPolicy.from_weights(sc, bare.linear_weights)
    assert (rule.pick, rule.drop) == rule_weights(name)
    assert evaluate(_Ctl(rule), sc).pph == bare.linear_pph == value


def test_the_lookahead_play_replays(cells):
    """The lookahead phase plays the best policy with a lookahead at its decisions; the result is a play."""
    sc = cells["line-6-seed0"]
    res = windowed_search(sc, budget=BUDGET, seed=0, es_share=0.0, look_share=0.9)
    assert res.lookahead_pph > 0
    assert res.pph >= max(res.lookahead_pph, *dict(res.rule_pph).values())
    assert replay_actions(sc, res.actions) == res.pph
