"""The sweep: run every planned job whose record is not already in the store, resumably, on an executor.

The store is locked for the whole sweep (one writer per folder); temporary files of a killed earlier
run are removed first, then every job whose record is complete and made for the same scenario and
config is skipped. The rest go to an executor (:mod:`mpcbench.executors`), which hands each outcome
back as it completes; a line is printed whenever all seeds of a (scenario, controller) cell are done
(:mod:`.summary`), and the manifest (what was asked, the versions, whether it completed) is written
at the start and at the end.
"""

from __future__ import annotations

import fcntl
import os
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..executors import Executor, LocalPoolExecutor
from ..progress import Progress
from ..records import Reference
from ..store import RecordStatus, check_record, clean_temporary, write_json_atomic
from .jobs import Job, TrainBatch, batched
from .plan import label_text
from .summary import cell_line, reference
from .versions import versions

__all__ = ["MANIFEST", "SweepInterrupted", "SweepOutcome", "run_sweep", "store_lock", "stored_records"]

MANIFEST = "manifest.json"


@dataclass
class SweepOutcome:
    """What a sweep did: records skipped (already there), made, unavailable, failed."""

    planned: int = 0
    skipped: int = 0
    done: int = 0
    unavailable: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    wall_s: float = 0.0


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep: ``stored`` is the number of the plan's records in the store once its workers have
    stopped (counted on disk: a job may have stored its record after the last one the sweep heard of);
    ``outcome`` what the sweep heard until then."""

    def __init__(self, outcome: SweepOutcome, stored: int) -> None:
        super().__init__("interrupted")
        self.outcome = outcome
        self.stored = stored


def stored_records(out: Path, jobs: list[Job]) -> int:
    """How many of ``jobs`` have their record in the store at ``out``, complete and of the same scenario and config."""
    return sum(check_record(out, j.key, j.scenario_hash, j.config_hash)[0] is RecordStatus.OK for j in jobs)


@contextmanager
def store_lock(out: Path) -> Iterator[None]:
    """Hold the store's lock file for the block; ``RuntimeError`` when another sweep writes there."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise RuntimeError(f"another mpcbench run is writing to {out}") from None
        yield


def run_sweep(
    jobs: list[Job],
    out: str | os.PathLike[str],
    n_jobs: int = 1,
    *,
    progress: bool = True,
    echo: Callable[[str], None] | None = None,
    manifest: dict[str, Any] | None = None,
    executor: Executor | None = None,
    progress_every_s: float = 10.0,
) -> SweepOutcome:
    """Run every job whose record is not already in the store; returns what happened.

    ``executor`` runs the jobs (:mod:`mpcbench.executors`); by default the local one:
    ``n_jobs == 1`` runs inline (no subprocess), more uses a process pool. With ``progress``,
    one display on stderr counts every job of the sweep (:class:`mpcbench.progress.Progress`: a
    bar on a terminal, else a plain line at most every ``progress_every_s`` seconds); a line is
    printed (``echo``, default stdout) whenever all seeds of a (scenario, controller) cell are
    done, a Fig. 5 run's label in words (:func:`.plan.label_text`). Ctrl-C stops the jobs in flight (their
    records are not written) and raises :class:`SweepInterrupted`, which carries the records stored.
    """
    outp = Path(out)
    t_start = time.perf_counter()
    with store_lock(outp):
        clean_temporary(outp)
        vers = versions()
        if manifest is not None:
            write_json_atomic(outp / MANIFEST, {**manifest, "versions": vers, "status": "running"})
        outcome = SweepOutcome(planned=len(jobs))
        cells: dict[tuple[str, str], list[Job]] = defaultdict(list)
        for j in jobs:
            cells[j.cell].append(j)
        have: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
        optimum: dict[str, Reference | None] = {}
        todo: list[Job] = []
        for j in jobs:
            status, rec = check_record(outp, j.key, j.scenario_hash, j.config_hash)
            if status is RecordStatus.OK:
                assert rec is not None
                have[j.cell].append(rec)
                outcome.skipped += 1
                if j.kind == "solve":
                    optimum[j.scenario_name] = reference(rec)
            else:
                todo.append(j)
        pending: dict[tuple[str, str], int] = defaultdict(int)
        for j in todo:
            pending[j.cell] += 1
        bar = Progress(
            len(jobs), "mpcbench run", "jobs", initial=outcome.skipped, enabled=progress, every_s=progress_every_s
        )
        say = echo or bar.write
        if outcome.skipped:
            say(f"resuming: {outcome.skipped} of {len(jobs)} records already in {outp}, skipped")
        warned: set[str] = set()
        count = [outcome.skipped]

        def finished(task: Job | TrainBatch, status: str, payload: Any) -> None:
            if status not in ("ok", "unavailable"):  # a training batch's failure once, naming its seeds
                first, seeds = task.jobs[0], ", ".join(str(j.seed) for j in task.jobs)
                say(
                    f"FAILED {first.scenario_name} · {first.label} · seed{'s' * (len(task.jobs) > 1)} {seeds}:\n{payload}"
                )
            for i, job in enumerate(task.jobs):
                one_done(job, status, payload[i] if status == "ok" else payload)

        def one_done(job: Job, status: str, payload: Any) -> None:
            count[0] += 1
            pending[job.cell] -= 1
            if status == "ok":
                outcome.done += 1
                have[job.cell].append(payload)
                if job.kind == "solve":
                    optimum[job.scenario_name] = reference(payload)
            elif status == "unavailable":
                outcome.unavailable.append(f"{job.key}: {payload}")
                if payload not in warned:
                    warned.add(payload)
                    say(f"skipped: {payload}")
            else:
                outcome.failed.append(f"{job.key}: {payload}")
            if pending[job.cell] == 0 and have[job.cell]:
                recs = sorted(have[job.cell], key=lambda r: -1 if r["seed"] is None else r["seed"])
                shown = (job.scenario_name, label_text(job.label))
                line = cell_line(shown, recs, optimum.get(job.scenario_name), len(cells[job.cell]))
                say(f"[{count[0]}/{len(jobs)}] {line}")
            bar.update(1)

        try:
            (executor or LocalPoolExecutor(n_jobs)).run(batched(todo), outp, vers, finished)
        except KeyboardInterrupt:
            bar.close()
            outcome.wall_s = time.perf_counter() - t_start
            stored = stored_records(outp, jobs)
            if manifest is not None:
                write_json_atomic(
                    outp / MANIFEST,
                    {**manifest, "versions": vers, "status": "interrupted", "outcome": asdict(outcome)},
                )
            raise SweepInterrupted(outcome, stored) from None
        finally:
            bar.close()
        outcome.wall_s = time.perf_counter() - t_start
        if manifest is not None:
            status = "complete" if not outcome.failed and not outcome.unavailable else "incomplete"
            write_json_atomic(
                outp / MANIFEST,
                {**manifest, "versions": vers, "status": status, "outcome": asdict(outcome)},
            )
        return outcome
