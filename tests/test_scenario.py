"""Scenario files (docs/spec.md section 6): broken files are refused with a message naming file, field and expectation."""

from __future__ import annotations

import copy
import json
import math
import tomllib

import pytest
from mpcbench.baselines.optimum import exact

from mpcbench import bounds
from mpcbench.scenario import BUNDLED_DIR, ScenarioError, bundled_names, load_scenario, resolve_scenario
from mpcbench.sim import Cell

TIMES = [
    [0, 10, 15, 15, 21, 21],
    [10, 0, 1, 15, 21, 21],
    [15, 15, 0, 4, 15, 15],
    [15, 15, 4, 0, 1, 15],
    [21, 21, 15, 15, 0, 9],
    [21, 21, 15, 15, 9, 0],
]


def base() -> dict:
    """A valid two-machine scenario document (paper set 1)."""
    return {
        "name": "base",
        "description": "a valid cell",
        "cell": {"n_wpc": 10, "n_buf": 3, "n_dl": 4, "agv_start": "source", "machines": ["M1", "M2"], "n_agv": 1},
        "transport": {"times": copy.deepcopy(TIMES)},
        "products": [{"name": "P1", "ops": [{"machine": "M1", "time": 50}, {"machine": "M2", "time": 50}]}],
    }


def _value(v) -> str:
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def to_toml(doc: dict) -> str:
    """A small TOML writer for scenario documents: scalars first, then tables, then arrays of tables."""
    lines = [f"{k} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict) and not _is_aot(v)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines += [f"{json.dumps(kk)} = {_value(vv)}" for kk, vv in v.items()]
    for k, v in doc.items():
        if _is_aot(v):
            for item in v:
                lines.append(f"\n[[{k}]]")
                lines += [f"{json.dumps(kk)} = {_value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def _is_aot(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def write(tmp_path, doc: dict, name: str = "cell.toml"):
    p = tmp_path / name
    p.write_text(to_toml(doc), encoding="utf-8")
    return p


def test_toml_writer_round_trips():
    assert tomllib.loads(to_toml(base())) == base()


# -- broken files ------------------------------------------------------------------


def _del(path):
    def f(d):
        *head, last = path
        for k in head:
            d = d[k]
        del d[last]

    return f


def _set(path, value):
    def f(d):
        *head, last = path
        for k in head:
            d = d[k]
        d[last] = value

    return f


def _two_products(d):
    d["products"].append({"name": "P2", "ops": [{"machine": "M2", "time": 30}]})


def _layout_without_sink(d):
    d["transport"] = {
        "layout": {"source": [0, 0], "M1.IB": [1, 0], "M1.OB": [2, 0], "M2.IB": [3, 0], "M2.OB": [4, 0]},
        "speed": 1,
    }


def _five_columns(d):
    d["transport"]["times"][2] = d["transport"]["times"][2][:5]


BROKEN = [
    # (id, mutation, field named in the message, what was expected)
    ("missing-n_wpc", _del(["cell", "n_wpc"]), "cell.n_wpc", "missing"),
    ("missing-name", _del(["name"]), "name", "missing"),
    ("missing-products", _del(["products"]), "products", "missing"),
    ("missing-transport", _del(["transport"]), "transport", "missing"),
    ("missing-op-time", _del(["products", 0, "ops", 1, "time"]), "products[0].ops[1].time", "missing"),
    ("wrong-type-n_wpc", _set(["cell", "n_wpc"], "ten"), "cell.n_wpc", "an integer"),
    ("wrong-type-machines", _set(["cell", "machines"], 2), "cell.machines", "list"),
    ("wrong-type-bool", _set(["cell", "n_agv"], True), "cell.n_agv", "an integer"),
    ("unknown-machine-in-op", _set(["products", 0, "ops", 1, "machine"], "M9"), "products[0].ops[1].machine", "M1, M2"),
    ("matrix-rows", _set(["transport", "times"], TIMES[:5]), "transport.times", "6 rows"),
    ("matrix-columns", _five_columns, "transport.times[2]", "6 columns"),
    ("negative-op-time", _set(["products", 0, "ops", 0, "time"], -5), "products[0].ops[0].time", ">= 0"),
    ("negative-travel", _set(["transport", "times", 1, 2], -1), "transport.times[1][2]", ">= 0"),
    ("fractional-op-time", _set(["products", 0, "ops", 0, "time"], 50.5), "products[0].ops[0].time", "fraction"),
    ("fractional-travel", _set(["transport", "times", 0, 1], 10.5), "transport.times[0][1]", "fraction"),
    ("n_dl-zero", _set(["cell", "n_dl"], 0), "cell.n_dl", ">= 1"),
    ("n_buf-zero", _set(["cell", "n_buf"], 0), "cell.n_buf", ">= 1"),
    ("n_wpc-zero", _set(["cell", "n_wpc"], 0), "cell.n_wpc", ">= 1"),
    ("agv_start-unknown", _set(["cell", "agv_start"], "M3.IB"), "cell.agv_start", "location name"),
    ("unknown-key-cell", _set(["cell", "n_wpcs"], 3), "cell.n_wpcs", "known keys"),
    ("unknown-key-top", _set(["product"], 3), "product", "known keys"),
    ("unknown-key-op", _set(["products", 0, "ops", 0, "duration"], 3), "products[0].ops[0].duration", "known keys"),
    ("several-products-no-release", _two_products, "release_sequence", "required with several product types"),
    ("release-unknown-product", _set(["release_sequence"], ["P1", "P7"]), "release_sequence", "product names"),
    ("off-diagonal-zero", _set(["transport", "times", 0, 1], 0), "transport.times[0][1]", ">= 1 off the diagonal"),
    ("diagonal-nonzero", _set(["transport", "times", 3, 3], 2), "transport.times[3][3]", "0 on the diagonal"),
    ("layout-missing-location", _layout_without_sink, "transport.layout.sink", "missing"),
]


@pytest.mark.parametrize(("mutate", "fld", "expected"), [c[1:] for c in BROKEN], ids=[c[0] for c in BROKEN])
def test_broken_file_is_refused_with_file_field_and_expectation(tmp_path, mutate, fld, expected):
    doc = base()
    mutate(doc)
    path = write(tmp_path, doc)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert str(path) in msg
    assert fld in msg
    assert expected in msg
    assert info.value.field.startswith(fld)


def test_invalid_toml_is_refused_naming_the_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("name = \n", encoding="utf-8")
    with pytest.raises(ScenarioError, match="bad.toml"):
        load_scenario(p)


def test_a_file_that_is_not_utf8_is_refused_naming_the_file_the_byte_and_the_line(tmp_path):
    text = (BUNDLED_DIR / "paper-set-1.toml").read_text(encoding="utf-8")
    p = tmp_path / "latin1.toml"
    p.write_bytes(("# cell\n" + text.replace('name = "paper-set-1"', 'name = "caf\u00e9"', 1)).encode("latin-1"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    assert info.value.field == "(encoding)" and str(p) in str(info.value)
    assert "UTF-8" in str(info.value) and "0xe9 on line 2" in str(info.value)


def test_unknown_bundled_name_is_refused():
    with pytest.raises(ScenarioError, match="paper-set-1"):  # the message lists the bundled names
        resolve_scenario("no-such-cell")


# -- valid files --------------------------------------------------------------------


def test_layout_and_speed_give_ceil_of_manhattan_over_speed(tmp_path):
    doc = base()
    doc["cell"]["machines"] = ["M1"]
    doc["products"] = [{"name": "P1", "ops": [{"machine": "M1", "time": 5}]}]
    doc["transport"] = {
        "layout": {"source": [0, 0], "M1.IB": [3, 1], "M1.OB": [3, 2], "sink": [0, 5]},
        "speed": 1.5,
    }
    sc = load_scenario(write(tmp_path, doc))
    # Manhattan distances / 1.5 m/s, rounded up:
    # source-IB 4 -> 2.67 -> 3; source-OB 5 -> 3.33 -> 4; source-sink 5 -> 4; IB-OB 1 -> 0.67 -> 1;
    # IB-sink 3 + 4 = 7 -> 4.67 -> 5; OB-sink 3 + 3 = 6 -> 4 exactly
    assert sc.travel == ((0, 3, 4, 4), (3, 0, 1, 5), (4, 1, 0, 4), (4, 5, 4, 0))
    assert all(isinstance(t, int) for row in sc.travel for t in row)


def test_per_machine_n_buf_tables(tmp_path):
    doc = base()
    del doc["cell"]["n_dl"]
    doc["cell"]["machines"] = [{"name": "M1", "n_buf": 2}, {"name": "M2", "n_buf": 1, "n_dl": 2}]
    sc = load_scenario(write(tmp_path, doc))
    # M1: own n_buf 2, default cap 2 * 2 + 1 = 5; M2: n_buf 1 with its own cap 2
    assert [(m.name, m.n_buf, m.n_dl) for m in sc.machines] == [("M1", 2, 5), ("M2", 1, 2)]
    doc["cell"]["n_dl"] = 4  # a cell-wide cap applies where a machine sets none
    sc = load_scenario(write(tmp_path, doc))
    assert [(m.n_buf, m.n_dl) for m in sc.machines] == [(2, 4), (1, 2)]
    # and the simulator uses them: a one-place IB on M2
    assert [(m.n_buf, m.n_dl) for m in Cell(sc).view.machines] == [(2, 4), (1, 2)]


def test_default_n_dl_is_no_extra_cap(tmp_path):
    doc = base()
    del doc["cell"]["n_dl"]
    sc = load_scenario(write(tmp_path, doc))
    assert [m.n_dl for m in sc.machines] == [7, 7]  # 2 * 3 + 1


def test_alternatives_and_release_sequence(tmp_path):
    doc = base()
    doc["products"] = [
        {"name": "A", "ops": [{"machine": ["M1", "M2"], "time": 20}]},
        {"name": "B", "ops": [{"machine": "M2", "time": 30}, {"machine": "M1", "time": 10}]},
    ]
    doc["release_sequence"] = ["A", "B", "B"]
    sc = load_scenario(write(tmp_path, doc))
    assert sc.release_sequence == (0, 1, 1)
    assert sc.products[0].ops[0].machines == (0, 1)
    assert [(o.machines, o.time) for o in sc.products[1].ops] == [((1,), 30), ((0,), 10)]


def test_paper_set_1_loads_as_in_the_paper():
    sc = resolve_scenario("paper-set-1")
    assert sc.name == "paper-set-1" and sc.travel == tuple(tuple(r) for r in TIMES)
    assert (sc.n_wpc, sc.n_agv, sc.locations) == (10, 1, ("source", "M1.IB", "M1.OB", "M2.IB", "M2.OB", "sink"))
    assert [(m.n_buf, m.n_dl) for m in sc.machines] == [(3, 4), (3, 4)]
    assert [(o.machines, o.time) for o in sc.products[0].ops] == [((0,), 50), ((1,), 50)]


REQUIRED = [f"paper-set-{i}" for i in range(1, 6)] + [
    "line-4m-2agv",
    "flex-alt",
    "mix-2types",
    "tight-2wpc",
    "reentrant-3m",
    "onebuf-3wpc",
]


def test_bundled_names_resolve():
    names = bundled_names()
    assert set(REQUIRED) <= set(names)
    for n in REQUIRED:
        assert resolve_scenario(n).name == n


@pytest.mark.parametrize("path", sorted(BUNDLED_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_every_bundled_scenario_loads(path):
    sc = load_scenario(path)
    assert sc.name == path.stem  # the file name is the scenario name
    assert sc.description.strip()
    # a runnable cell: the first request offers a valid action
    cell = Cell(sc)
    assert cell.requesting == 0 and any(cell.mask)


def test_bundled_layout_cell_uses_ceil_times():
    sc = resolve_scenario("line-4m-2agv")
    data = tomllib.loads((BUNDLED_DIR / "line-4m-2agv.toml").read_text(encoding="utf-8"))
    lay, speed = data["transport"]["layout"], data["transport"]["speed"]
    for i, a in enumerate(sc.locations):
        for j, b in enumerate(sc.locations):
            d = abs(lay[a][0] - lay[b][0]) + abs(lay[a][1] - lay[b][1])
            assert sc.travel[i][j] == math.ceil(d / speed)


# -- the hard cells: the bottleneck bound is not reachable ----------------------------

# bottleneck bound by hand: 3600 / (processing seconds per product on the busiest machine)
HARD = {
    "tight-2wpc": 3600 / 60,  # M2 60 s
    "reentrant-3m": 3600 / (30 + 30),  # M1 visited twice, 30 s each
    "onebuf-3wpc": 3600 / 50,  # M2 50 s
}


@pytest.mark.parametrize("name", sorted(HARD))
def test_hard_cells_stay_below_the_bottleneck_bound(name):
    from reference_sim import RefCell

    sc = resolve_scenario(name)
    b = bounds.simple_bounds(sc)
    assert b.machine == pytest.approx(HARD[name])
    r = exact.exact_optimum(sc)
    assert r is not None and r.cycle
    assert r.pph < b.best - 1  # not at any simple bound, the bottleneck bound included
    assert f"{r.pph:.2f} PPH" in sc.description  # the description documents the measured optimum
    # the optimal cycle replays in the independent reference simulator at the same exact rate
    ref = RefCell(sc)
    for a in r.ramp_up:
        ref.step(a)
    laps = []
    for _ in range(3):
        t0, f0 = ref.time, ref.finished
        for a in r.cycle:
            ref.step(a)
        laps.append((ref.time - t0, ref.finished - f0))
    assert laps == [(r.period_s, r.products)] * 3
    assert 3600 * r.products / r.period_s == pytest.approx(r.pph)
