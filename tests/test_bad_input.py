"""Bad input, command by command: exit status 2, one line on stderr that names the input, no traceback, no
warning, and nothing written or cached.

Each case runs :func:`mpcbench.cli.main` in this process, from an empty working folder, with an empty optimum cache
of its own; the folder that holds the broken inputs, the working folder and the caches must be byte for byte as
they were afterwards. (The ranges of ``train --set`` fields belong to the trainers' Config and are tested there.)
"""

from __future__ import annotations

import pickle
import shutil
import warnings
from pathlib import Path

import pytest

from mpcbench.cli import main
from mpcbench.families import generate
from mpcbench.scenario import BUNDLED_DIR

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The broken inputs, in one folder: scenario files, checkpoints, plays, manifests, a store, a file and a
    folder where the other is expected."""
    d = tmp_path_factory.mktemp("inputs")
    cell = (BUNDLED_DIR / "paper-set-1.toml").read_text(encoding="utf-8")
    (d / "latin1.toml").write_bytes(cell.replace('name = "paper-set-1"', 'name = "caf\u00e9"', 1).encode("latin-1"))
    (d / "malformed.toml").write_text("name = \n", encoding="utf-8")
    (d / "badfield.toml").write_text(cell.replace("n_wpc = 10", "n_wpc = 0", 1), encoding="utf-8")
    (d / "js6.toml").write_text(generate("jobshop-6", 4242), encoding="utf-8")
    (d / "cell-dir.toml").mkdir()
    (d / "a-file").write_text("a file where a folder is expected\n", encoding="utf-8")
    (d / "junk.pt").write_bytes(b"not a torch file at all")
    (d / "raw.pt").write_bytes(pickle.dumps({"format": 2}, protocol=4))
    (d / "truncated.play.json").write_text('{"format": 1, "kind": "windo', encoding="utf-8")
    (d / "latin1.play.json").write_bytes('{"scenario": "caf\u00e9"}'.encode("latin-1"))
    (d / "noactions.play.json").write_text('{"format": 1, "kind": "windowed"}', encoding="utf-8")
    (d / "manifest.json").write_text('{"line-12": {"controller": "family:line-12", "training_seeds": "1-3"}}')
    (d / "broken-manifest.json").write_text('{"line-12": ', encoding="utf-8")
    store = d / "store"
    shutil.copytree(DATA / "report_store", store)
    record = store / "records" / "paper-set-1" / "random" / "seed-0.json"
    record.write_bytes(record.read_bytes()[:50])  # truncated
    return d


def _tree(root: Path) -> dict[str, tuple[int, int]]:
    """Every file and folder under ``root``: (size, modification time) by relative path."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        out[p.relative_to(root).as_posix()] = (st.st_size if p.is_file() else -1, st.st_mtime_ns)
    return out


# (argv, what the one line must name); {in} is the inputs folder
CASES: list[tuple[list[str], str]] = [
    # scenario files: not UTF-8, not TOML, a bad field, a folder, missing, a misspelled name
    (["show", "{in}/latin1.toml"], "{in}/latin1.toml: (encoding): expected UTF-8"),
    (["show", "{in}/malformed.toml"], "{in}/malformed.toml: (syntax)"),
    (["show", "{in}/badfield.toml"], "{in}/badfield.toml: cell.n_wpc"),
    (
        ["show", "{in}/cell-dir.toml"],
        "{in}/cell-dir.toml: (scenario): expected a scenario file, but this path is not a",
    ),
    (["show", "{in}/missing.toml"], "{in}/missing.toml: (scenario)"),
    (["show", "papr-set-1"], "did you mean 'paper-set-1'"),
    (["evaluate", "--controller", "fifo", "--scenario", "{in}/latin1.toml"], "{in}/latin1.toml: (encoding)"),
    (["solve", "{in}/latin1.toml"], "{in}/latin1.toml: (encoding)"),
    (["solve", "{in}/malformed.toml"], "{in}/malformed.toml: (syntax)"),
    (["run", "{in}/latin1.toml", "--out", "store"], "{in}/latin1.toml: (encoding)"),
    (["replay", "{in}/latin1.toml", "--cycle", "sink"], "{in}/latin1.toml: (encoding)"),
    (["check", "--agent", "fifo", "--scenarios", "{in}/latin1.toml"], "{in}/latin1.toml: (encoding)"),
    (["train", "--agent", "ppo", "--scenario", "{in}/latin1.toml", "--out", "run"], "{in}/latin1.toml: (encoding)"),
    (["train", "--agent", "ppo", "--scenario", "{in}/cell-dir.toml", "--out", "run"], "{in}/cell-dir.toml"),
    # unknown names in every naming option
    (["list", "--tier", "huge"], "unknown tier 'huge'"),
    (["evaluate", "--controller", "fifoo", "--scenario", "paper-set-1"], "did you mean 'fifo'"),
    (["evaluate", "--controller", "FIFO", "--scenario", "paper-set-1"], "did you mean 'fifo'"),
    (["evaluate", "--controller", "family:line13", "--scenario", "paper-set-1"], "did you mean 'family:line-12'"),
    (["evaluate", "--controller", "no_such_module_xyz:make", "--scenario", "paper-set-1"], "no_such_module_xyz"),
    (
        [
            "evaluate",
            "--controller",
            "fifo",
            "--scenario",
            "paper-set-1",
            "--warmup-controller",
            "nope",
            "--warmup-s",
            "60",
        ],
        "--warmup-controller: unknown controller 'nope'",
    ),
    (["run", "paper-set-1", "--controllers", "fifoo", "--out", "store"], "--controllers fifoo"),
    (["run", "--all", "--tier", "huge", "--out", "store"], "'huge'"),
    (["run", "paper-set-1", "--executor", "spark", "--out", "store"], "'spark'"),
    (["run", "paper-set-1", "--optimum", "maybe", "--out", "store"], "'maybe'"),
    (["check", "--agent", "nope", "--scenarios", "paper-set-1"], "unknown controller 'nope'"),
    (["train", "--agent", "ppoo", "--scenario", "paper-set-1"], "did you mean 'ppo'"),
    (["train", "--agent", "dispatch", "--family", "line13", "--train-seeds", "1-3"], "--family 'line13'"),
    (["train", "--agent", "ppo", "--scenario", "paper-set-1", "--set", "gama=0.9", "--out", "run"], "'gama'"),
    (["train", "--agent", "ppo", "--scenario", "paper-set-1", "--set", "lr=fast", "--out", "run"], "lr"),
    (["generate", "line6"], "did you mean 'line-6'"),
    # numbers out of range
    (["evaluate", "--controller", "fifo", "--scenario", "paper-set-1", "--seeds", "0"], "--seeds"),
    (["evaluate", "--controller", "fifo", "--scenario", "paper-set-1", "--warmup-s", "-5"], "--warmup-s"),
    (["solve", "paper-set-1", "--k-max", "0"], "--k-max"),
    (["solve", "paper-set-1", "--deterministic-time", "0"], "--deterministic-time"),
    (["solve", "paper-set-1", "--windowed-budget", "-1"], "--windowed-budget"),
    (["solve", "paper-set-1", "--workers", "0"], "--workers"),
    (["solve", "paper-set-1", "--jobs", "0"], "--jobs"),
    (["solve", "paper-set-1", "--seed", "-1"], "--seed"),
    (["run", "paper-set-1", "--seeds", "0", "--out", "store"], "--seeds"),
    (["run", "paper-set-1", "--jobs", "0", "--out", "store"], "--jobs"),
    (["run", "paper-set-1", "--time-limit", "nan", "--out", "store"], "--time-limit"),
    (["run", "paper-set-1", "--budget", "-1", "--out", "store"], "--budget"),
    (["run", "paper-set-1", "--episodes", "0", "--out", "store"], "--episodes"),
    (["check", "--agent", "fifo", "--min-ratio", "1.5"], "--min-ratio"),
    (["check", "--agent", "fifo", "--seeds", "0"], "--seeds"),
    (["check", "--agent", "fifo", "--budget", "-3"], "--budget"),
    (["train", "--agent", "ppo", "--scenario", "paper-set-1", "--episodes", "0"], "--episodes"),
    (["train", "--agent", "ppo", "--scenario", "paper-set-1", "--envs", "0"], "--envs"),
    (["train", "--agent", "ppo", "--scenario", "paper-set-1", "--seed", "-1"], "--seed"),
    (["train", "--agent", "dispatch", "--family", "line-6", "--train-seeds", "0-3"], "--train-seeds '0-3'"),
    (["generate", "line-6", "--seed", "-1"], "--seed"),
    (["report", "--out", "{in}/store", "--jobs", "0"], "--jobs"),
    # corrupt checkpoints, plays, manifests and records
    (["evaluate", "--controller", "ppo:{in}/junk.pt", "--scenario", "paper-set-1"], "{in}/junk.pt"),
    (["evaluate", "--controller", "ppo:{in}/raw.pt", "--scenario", "paper-set-1"], "{in}/raw.pt: refused"),
    (["evaluate", "--controller", "ppo-paper:{in}/missing.pt", "--scenario", "paper-set-1"], "{in}/missing.pt"),
    (["evaluate", "--controller", "dispatch:{in}/cell-dir.toml", "--scenario", "paper-set-1"], "{in}/cell-dir.toml"),
    (["check", "--agent", "ppo:{in}/junk.pt", "--scenarios", "paper-set-1"], "{in}/junk.pt"),
    (["train", "--agent", "ppo", "--scenario", "paper-set-1", "--resume", "{in}/junk.pt", "--out", "run"], "junk.pt"),
    (["replay", "paper-set-1", "--actions", "{in}/truncated.play.json"], "--actions {in}/truncated.play.json"),
    (["replay", "paper-set-1", "--actions", "{in}/latin1.play.json"], "--actions {in}/latin1.play.json"),
    (["replay", "paper-set-1", "--actions", "{in}/noactions.play.json"], "--actions {in}/noactions.play.json"),
    (["replay", "paper-set-1", "--actions", "{in}/cell-dir.toml"], "--actions {in}/cell-dir.toml"),
    (["replay", "paper-set-1", "--actions", "{in}/missing.play.json"], "--actions {in}/missing.play.json"),
    (["run", "line-12-seed0", "--family-policies", "{in}/manifest.json", "--out", "store"], "line-12.training_seeds"),
    (["run", "line-12-seed0", "--family-policies", "{in}/broken-manifest.json", "--out", "store"], "broken-manifest"),
    (["run", "line-12-seed0", "--family-policies", "{in}/cell-dir.toml", "--out", "store"], "{in}/cell-dir.toml"),
    (["run", "line-12-seed0", "--family-policies", "{in}/missing.json", "--out", "store"], "{in}/missing.json"),
    (["report", "--out", "{in}/store"], "{in}/store/records/paper-set-1/random/seed-0.json"),
    (["report", "--out", "{in}/no-store"], "{in}/no-store"),
    # output paths that are folders, files, or under a file
    (["generate", "line-6", "--out", "{in}/cell-dir.toml"], "--out {in}/cell-dir.toml"),
    (["generate", "line-6", "--out", "{in}/a-file/cell.toml"], "--out {in}/a-file/cell.toml"),
    (["solve", "paper-set-1", "--cycle-out", "{in}/a-file/cycle.json"], "--cycle-out {in}/a-file/cycle.json"),
    (["solve", "paper-set-1", "--play-out", "{in}/cell-dir.toml"], "--play-out {in}/cell-dir.toml"),
    (["solve", "paper-set-1", "--cache-dir", "{in}/a-file"], "--cache-dir {in}/a-file"),
    (["check", "--agent", "fifo", "--scenarios", "paper-set-1", "--junit", "{in}/a-file/j.xml"], "--junit"),
    (["run", "paper-set-1", "--controllers", "fifo", "--out", "{in}/a-file"], "--out {in}/a-file"),
    (["train", "--agent", "ppo", "--scenario", "paper-set-1", "--out", "{in}/a-file"], "--out {in}/a-file"),
]


@pytest.mark.parametrize(("argv", "names"), CASES, ids=[" ".join(a)[:60] for a, _ in CASES])
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(
    argv: list[str],
    names: str,
    inputs: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    work, cache = tmp_path / "work", tmp_path / "cache"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("MPCBENCH_OPTIMUM_CACHE", str(cache))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    argv = [a.replace("{in}", str(inputs)) for a in argv]
    before, around = _tree(inputs), _tree(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        status = main(argv)
    err = capsys.readouterr().err
    assert status == 2, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert names.replace("{in}", str(inputs)) in lines[0], lines[0]
    assert "Traceback" not in err
    assert not [w for w in caught if issubclass(w.category, UserWarning)], [str(w.message) for w in caught]
    assert _tree(inputs) == before, "an input was changed"
    assert _tree(tmp_path) == around, "something was written or cached"


def test_the_battery_is_broad() -> None:
    commands = {argv[0] for argv, _ in CASES}
    assert len(CASES) >= 40 and commands >= {"show", "list", "evaluate", "solve", "run", "replay", "check", "train"}
    assert commands >= {"generate", "report"}
