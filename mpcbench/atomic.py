"""Atomic file writes: a temporary file in the same folder, fsync, then a rename.

A reader never sees a half-written file, and an interrupted write (even SIGKILL)
leaves the old file, if any, as it was; at worst a temporary file whose name
holds ``TMP_MARK`` stays behind, which the results store sweeps away. Every file
the suite writes for later reading (records, the optimum cache, scenarios,
checkpoints) goes through :func:`write_atomic`.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

__all__ = ["TMP_MARK", "write_atomic", "write_json_atomic"]

TMP_MARK = ".tmp-"


def write_atomic(path: str | os.PathLike[str], data: bytes | str | Callable[[IO[bytes]], None]) -> Path:
    """Write ``data`` (bytes, text, or a function writing to a binary file) to ``path`` atomically."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=p.name + TMP_MARK, dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o644)  # mkstemp makes 0600; results are for everyone to read
            if callable(data):
                data(f)
            else:
                f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # make the rename itself durable
        dfd = os.open(p.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    return p


def write_json_atomic(path: str | os.PathLike[str], obj: Any, *, indent: int | None = 1) -> Path:
    """:func:`write_atomic` of ``obj`` as JSON (sorted keys, a final newline)."""
    text = json.dumps(obj, indent=indent, sort_keys=True, allow_nan=True, default=str) + "\n"
    return write_atomic(path, text)
