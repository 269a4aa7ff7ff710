"""The results store: one JSON record per (scenario, controller, seed), crash-safe.

Layout under the store's root ``OUT`` (``results/`` by default)::

    OUT/records/<scenario>/<controller>/seed-<n>.json   one evaluation / training run
    OUT/records/<scenario>/optimum/solve.json           the optimum of the scenario
    OUT/runs/<scenario>/<controller>/seed-<n>/          a training run's checkpoint and curves (not kept)
    OUT/curves/<scenario>/<controller>/seed-<n>/        its learning curves, gzipped CSV (kept with the records)

Why it looks like this: a sweep may be killed at any instant (SIGKILL included)
and must resume where it stopped, never repeating a finished record nor trusting
a half-written one. So

* a record is written to a temporary file in the same folder, flushed, fsynced
  and renamed over the final name (:func:`os.replace` is atomic on POSIX): the
  final name holds either nothing or a complete record;
* every record carries a SHA-256 checksum of its own canonical JSON; a record
  that does not parse, lacks a required key or fails its checksum is *corrupt*
  and is redone;
* every record carries the content hash of its scenario and a hash of its job's
  config; a record whose scenario or config has changed is *stale* and is redone.

The learning curves (the paper's Fig. 5) are small and are what a report needs to redraw that figure, so
a training job copies them, compressed, beside the records (:func:`write_curves`, :func:`curve_files`):
a clone of the results redraws Fig. 5 without the training runs' folders, which hold the checkpoints and
are not kept.

The store knows nothing about how a record is made (that is :mod:`mpcbench.sweep`).
"""

from __future__ import annotations

import contextlib
import enum
import gzip
import hashlib
import json
import os
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .atomic import TMP_MARK, write_atomic, write_json_atomic

__all__ = [
    "SCHEMA",
    "RecordKey",
    "RecordStatus",
    "check_record",
    "clean_temporary",
    "config_hash",
    "corrupt_records",
    "curve_files",
    "curves_dir",
    "iter_records",
    "make_record",
    "read_record",
    "record_path",
    "run_dir",
    "safe_name",
    "write_curves",
    "write_json_atomic",
    "write_record",
]

SCHEMA = 2  # 2: a solve record's result is the optimum's layout 2 (:class:`mpcbench.records.OptimumResult`)
#: The envelopes this version reads. Schema 1 differs only in a solve record's result, which
#: :meth:`mpcbench.records.OptimumResult.from_dict` reads through :func:`mpcbench.records.migrate_optimum`.
READABLE_SCHEMAS = (1, 2)
REQUIRED_KEYS = (
    "schema",
    "kind",
    "scenario",
    "scenario_hash",
    "controller",
    "seed",
    "config",
    "config_hash",
    "versions",
    "wall_s",
    "result",
    "checksum",
)
_TMP_MARK = TMP_MARK
_UNSAFE = re.compile(r"[^A-Za-z0-9._+=@-]+")


def safe_name(name: str) -> str:
    """A folder name for a scenario or controller label (``pkg.mod:make`` -> ``pkg.mod_make``)."""
    s = _UNSAFE.sub("_", name).strip("._") or "_"
    return s[:120]


@dataclass(frozen=True, order=True)
class RecordKey:
    """What a record is about: a scenario, a controller label and a seed (None: the solve)."""

    scenario: str
    controller: str
    seed: int | None

    def relpath(self) -> Path:
        leaf = "solve.json" if self.seed is None else f"seed-{self.seed}.json"
        return Path("records") / safe_name(self.scenario) / safe_name(self.controller) / leaf


def record_path(out: str | os.PathLike[str], key: RecordKey) -> Path:
    """Where the record of ``key`` lives under the store root ``out``."""
    return Path(out) / key.relpath()


def run_dir(out: str | os.PathLike[str], key: RecordKey) -> Path:
    """The folder for a run's side files (checkpoints, learning curves)."""
    leaf = "solve" if key.seed is None else f"seed-{key.seed}"
    return Path(out) / "runs" / safe_name(key.scenario) / safe_name(key.controller) / leaf


CURVE_SUFFIX = ".csv.gz"


def curves_dir(out: str | os.PathLike[str], key: RecordKey) -> Path:
    """The folder of a training run's learning curves, kept with the records (``OUT/curves/...``)."""
    leaf = "solve" if key.seed is None else f"seed-{key.seed}"
    return Path(out) / "curves" / safe_name(key.scenario) / safe_name(key.controller) / leaf


def write_curves(out: str | os.PathLike[str], key: RecordKey, csvs: list[Path]) -> tuple[str, ...]:
    """Copy the curve CSVs ``csvs`` of the run ``key`` into :func:`curves_dir`, gzipped (atomic, and the same
    bytes for the same CSV: no time stamp in the gzip header); returns their paths relative to ``out``.
    An earlier run's curves of the same key are removed first."""
    folder = curves_dir(out, key)
    if folder.is_dir():
        for old in folder.glob(f"*{CURVE_SUFFIX}"):
            old.unlink()
    rel = []
    for c in csvs:
        dst = folder / (Path(c).stem + CURVE_SUFFIX)
        write_atomic(dst, gzip.compress(Path(c).read_bytes(), compresslevel=9, mtime=0))
        rel.append(dst.relative_to(Path(out)).as_posix())
    return tuple(rel)


def curve_files(out: str | os.PathLike[str], key: RecordKey) -> list[Path]:
    """The kept curve files of the run ``key`` (``curve_env0.csv.gz``, ``curve_env1.csv.gz``, ... in env order)."""

    def natural(p: Path) -> tuple:
        return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name))

    folder = curves_dir(out, key)
    if not folder.is_dir():
        return []
    return sorted((p for p in folder.glob(f"*{CURVE_SUFFIX}") if TMP_MARK not in p.name), key=natural)


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=True).encode()


def config_hash(config: dict[str, Any]) -> str:
    """A short SHA-256 of a job's config (canonical JSON): part of every record's identity."""
    return hashlib.sha256(_canonical(config)).hexdigest()[:16]


def _checksum(record: dict[str, Any]) -> str:
    body = {k: v for k, v in record.items() if k != "checksum"}
    return hashlib.sha256(_canonical(body)).hexdigest()


def make_record(
    kind: str,
    key: RecordKey,
    scenario_hash: str,
    config: dict[str, Any],
    versions: dict[str, Any],
    wall_s: float,
    result: dict[str, Any],
    **extra: Any,
) -> dict[str, Any]:
    """A complete record (checksum included) ready for :func:`write_record`."""
    rec: dict[str, Any] = {
        "schema": SCHEMA,
        "kind": kind,
        "scenario": key.scenario,
        "scenario_hash": scenario_hash,
        "controller": key.controller,
        "seed": key.seed,
        "config": config,
        "config_hash": config_hash(config),
        "versions": versions,
        "wall_s": round(float(wall_s), 4),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "result": result,
        **extra,
    }
    # round-trip through JSON so that what is checksummed is exactly what is read back
    rec = json.loads(_canonical(rec))
    rec["checksum"] = _checksum(rec)
    return rec


def write_record(out: str | os.PathLike[str], record: dict[str, Any]) -> Path:
    """Store ``record`` (from :func:`make_record`) atomically; returns its path."""
    key = RecordKey(record["scenario"], record["controller"], record["seed"])
    path = record_path(out, key)
    write_json_atomic(path, record)
    return path


class RecordStatus(enum.Enum):
    """What :func:`check_record` found at a record's place."""

    OK = "ok"
    MISSING = "missing"
    CORRUPT = "corrupt"  # unreadable, truncated, a key missing, checksum wrong
    STALE = "stale"  # the scenario or the config has changed since it was made


def read_record(path: str | os.PathLike[str]) -> tuple[RecordStatus, dict[str, Any] | None]:
    """Read and validate one record file: ``(OK, record)``, ``(MISSING, None)`` or ``(CORRUPT, None)``."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        return RecordStatus.MISSING, None
    except OSError:
        return RecordStatus.CORRUPT, None
    try:
        rec = json.loads(raw)
    except (ValueError, UnicodeDecodeError):
        return RecordStatus.CORRUPT, None
    if not isinstance(rec, dict) or any(k not in rec for k in REQUIRED_KEYS):
        return RecordStatus.CORRUPT, None
    if rec.get("schema") not in READABLE_SCHEMAS or rec.get("checksum") != _checksum(rec):
        return RecordStatus.CORRUPT, None
    if rec.get("config_hash") != config_hash(rec["config"]):
        return RecordStatus.CORRUPT, None
    return RecordStatus.OK, rec


def check_record(
    out: str | os.PathLike[str], key: RecordKey, scenario_hash: str, cfg_hash: str
) -> tuple[RecordStatus, dict[str, Any] | None]:
    """The record of ``key`` if it is complete and was made for this scenario and config."""
    status, rec = read_record(record_path(out, key))
    if status is not RecordStatus.OK:
        return status, None
    assert rec is not None
    if rec["scenario_hash"] != scenario_hash or rec["config_hash"] != cfg_hash:
        return RecordStatus.STALE, rec
    return RecordStatus.OK, rec


def iter_records(out: str | os.PathLike[str]) -> Iterator[tuple[Path, RecordStatus, dict[str, Any] | None]]:
    """Every record file under ``out/records`` (sorted), with its validation status."""
    root = Path(out) / "records"
    if not root.is_dir():
        return
    for p in sorted(root.rglob("*.json")):
        if _TMP_MARK in p.name:
            continue
        status, rec = read_record(p)
        yield p, status, rec


def corrupt_records(out: str | os.PathLike[str]) -> list[Path]:
    """The record files under ``out/records`` that are corrupt (:attr:`RecordStatus.CORRUPT`), sorted; a run of the
    sweep that plans them redoes them."""
    return [p for p, status, _ in iter_records(out) if status is RecordStatus.CORRUPT]


def clean_temporary(out: str | os.PathLike[str]) -> int:
    """Remove temporary files left by an interrupted write (a killed run); returns how many."""
    root = Path(out) / "records"
    n = 0
    if root.is_dir():
        for p in root.rglob(f"*{_TMP_MARK}*"):
            with contextlib.suppress(OSError):
                p.unlink()
                n += 1
    return n
