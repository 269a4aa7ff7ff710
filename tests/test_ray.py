"""``mpcbench run --executor ray``: killed with SIGKILL and resumed, the same store and tables as the local pool.

Every sweep here runs the real command line in a subprocess, in its own session, on a local Ray instance
that the subprocess starts (and stops). The Ray processes of a run are found by a marker in their
environment (the workers, which Ray starts in sessions of their own) and by the run's process group (Ray's
agents); whatever of them is left at the end of a test is killed, by pid.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from mpcbench.cli import main
from mpcbench.store import RecordStatus, iter_records

REPO = Path(__file__).resolve().parent.parent
TABLES = ("table4.md", "table4.csv", "results.csv")

SLOW_CONTROLLER = '''
import time
import numpy as np


class Slow:
    """Random valid actions, seeded; slow to reset so that a sweep can be killed in the middle."""

    stochastic = True

    def reset(self, seed):
        time.sleep(0.25)
        self.rng = np.random.default_rng(seed)

    def act(self, obs, info):
        valid = np.flatnonzero(info["action_mask"])
        return int(valid[self.rng.integers(len(valid))])
'''


@pytest.fixture
def ray_installed():
    pytest.importorskip("ray")


def _ours(tag: str, pgid: int, workers_only: bool = False) -> list[int]:
    """Live processes (not zombies) of the run: the marker in their environment, or the run's process group.

    ``workers_only``: those with the marker outside the group (Ray starts its workers in sessions of their own).
    """
    pids = []
    marker = f"MPCBENCH_TEST_RUN={tag}".encode()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            fields = (d / "stat").read_bytes().rsplit(b")", 1)[-1].split()
            if fields[0] == b"Z":
                continue
            in_group, marked = int(fields[2]) == pgid, marker in (d / "environ").read_bytes()
            if (marked and not in_group) if workers_only else (marked or in_group):
                pids.append(int(d.name))
        except (OSError, ValueError):
            continue
    return pids


def _describe(pids: list[int]) -> list[str]:
    out = []
    for pid in pids:
        with contextlib.suppress(OSError):
            stat = Path(f"/proc/{pid}/stat").read_bytes().rsplit(b")", 1)[-1].split()
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            out.append(f"{pid} (ppid {int(stat[1])}, {stat[0].decode()}): {cmd[:100]}")
    return out


def _gone(tag: str, pgid: int, timeout: float, workers_only: bool = False) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if not _ours(tag, pgid, workers_only):
            return True
        time.sleep(0.1)
    return False


def _kill_ours(tag: str, pgid: int) -> None:
    for pid in _ours(tag, pgid):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)


@contextlib.contextmanager
def _sweep(args: list[str], tmp_path: Path):
    """``mpcbench run ARGS`` in a subprocess of its own session; every process it started is gone afterwards."""
    tag = uuid.uuid4().hex
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(tmp_path), str(REPO)]),
        "MPLBACKEND": "Agg",
        "MPCBENCH_TEST_RUN": tag,
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpcbench.cli", "run", *args],
        env=env,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    proc.tag = tag  # type: ignore[attr-defined]
    try:
        yield proc
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        if proc.stdout:
            proc.stdout.close()
        if not _gone(tag, proc.pid, 2):
            _kill_ours(tag, proc.pid)
            assert _gone(tag, proc.pid, 10), "processes of the sweep are still running"


def _finish(proc: subprocess.Popen, timeout: float = 60) -> str:
    log = proc.communicate(timeout=timeout)[0].decode()
    assert proc.returncode == 0, log
    return log


def _valid_records(out: Path) -> dict[str, str]:
    return {str(p.relative_to(out)): rec["checksum"] for p, st, rec in iter_records(out) if st is RecordStatus.OK}


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_ray_sweep_killed_with_sigkill_then_resumed_matches_an_uninterrupted_local_run(tmp_path, ray_installed):
    (tmp_path / "slowctl.py").write_text(SLOW_CONTROLLER)
    args = ["paper-set-1", "paper-set-5", "--controllers", "slowctl:Slow", "--seeds", "8"]
    args += ["--optimum", "none", "--no-figures", "--no-progress", "--jobs", "2"]
    n_records = 2 * 8
    killed, clean = tmp_path / "killed", tmp_path / "clean"

    # the uninterrupted reference, on the local pool
    with _sweep([*args, "--out", str(clean)], tmp_path) as p:
        _finish(p)

    # on a local Ray instance, killed with SIGKILL once a few records exist
    with _sweep([*args, "--executor", "ray", "--out", str(killed)], tmp_path) as proc:
        deadline = time.monotonic() + 60
        while len(_valid_records(killed)) < 4 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        # the Ray workers notice that the driver is gone and stop, without storing the job they were running;
        # (Ray's agents, in the driver's process group, take a minute: the context manager ends them)
        if not _gone(proc.tag, proc.pid, 10, workers_only=True):
            pytest.fail(f"Ray workers outlived the killed sweep: {_describe(_ours(proc.tag, proc.pid, True))}")
        before = _valid_records(killed)
    assert 4 <= len(before) < n_records, f"{len(before)} records before the kill: not mid-way"
    assert _valid_records(killed) == before, "a record was written after the sweep was killed"
    assert not (killed / "table4.md").exists()

    # resumed, on Ray again
    with _sweep([*args, "--executor", "ray", "--out", str(killed)], tmp_path) as p:
        log = _finish(p)
    assert f"{len(before)} of {n_records} records already in" in log and "(ray)" in log
    assert json.loads((killed / "manifest.json").read_text())["executor"] == "ray"
    assert "--executor ray" in (killed / "report.md").read_text()
    after = _valid_records(killed)
    assert after.keys() == _valid_records(clean).keys()
    files = [p for p in (killed / "records").rglob("*") if p.is_file()]
    assert len(after) == n_records == len(files), "every record exactly once, no temporary files"
    assert all(after[k] == v for k, v in before.items()), "a finished record was made again"
    for name in TABLES:
        assert (killed / name).read_text() == (clean / name).read_text(), name


def test_ray_executor_without_ray_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails
    args = ["run", "paper-set-1", "--controllers", "fifo", "--seeds", "1", "--optimum", "none"]
    assert main([*args, "--executor", "ray", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip()
    assert "install mpcbench[ray]" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "a").exists()
    assert main([*args, "--address", "auto", "--out", str(tmp_path / "b")]) == 2  # --address is for ray


def test_unreachable_ray_address_is_a_one_line_error(tmp_path, ray_installed, capsys):
    with socket.socket() as s:  # a port that nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = ["run", "paper-set-1", "--controllers", "fifo", "--seeds", "1", "--optimum", "none", "--no-progress"]
    t0 = time.monotonic()
    assert main([*args, "--executor", "ray", "--address", f"127.0.0.1:{port}", "--out", str(tmp_path / "a")]) == 2
    assert time.monotonic() - t0 < 30
    err = capsys.readouterr().err.strip()
    assert "no Ray cluster answers there" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "a").exists()
