"""What each command says when it is interrupted (Ctrl-C): what it kept, and how to go on.

Every command ends with exit status 130 and lines on stderr that say whether anything was kept and which
command resumes or redoes the work. ``run`` and ``train`` know more (the records on disk, the last checkpoint)
and say it themselves by raising :class:`Interrupted`; for the others :data:`RESUME` holds the line.
"""

from __future__ import annotations

import shlex
from collections.abc import Sequence
from pathlib import Path

__all__ = ["RESUME", "Interrupted", "interrupted_lines", "train_interrupted_lines"]

_AGAIN = "run the same command again"
RESUME: dict[str, str] = {
    "solve": f"nothing was cached (only a finished solve is); {_AGAIN} to solve from the start",
    "evaluate": f"nothing was stored; {_AGAIN}",
    "check": f"nothing was stored; {_AGAIN}",
    "report": f"each file of the report is either the old one or the new one (written whole); {_AGAIN} to write all",
    "replay": f"nothing was written; {_AGAIN}",
    "generate": f"nothing was written (the file is written whole or not at all); {_AGAIN}",
}


class Interrupted(KeyboardInterrupt):
    """Ctrl-C in a command that says itself what was kept and how to go on: ``lines``, printed on stderr."""

    def __init__(self, *lines: str) -> None:
        super().__init__("interrupted")
        self.lines = lines


def interrupted_lines(command: str) -> list[str]:
    """The line of a command that raised no :class:`Interrupted` of its own."""
    return [f"mpcbench {command}: interrupted; {RESUME.get(command, f'nothing was written; {_AGAIN}')}"]


def _without(argv: Sequence[str], option: str) -> list[str]:
    """``argv`` without ``option`` and its value (``--resume X`` or ``--resume=X``)."""
    out: list[str] = []
    skip = False
    for a in argv:
        if skip:
            skip = False
        elif a == option:
            skip = True
        elif not a.startswith(option + "="):
            out.append(a)
    return out


def _episode(ck: Path) -> int | None:
    """The episode (update) a checkpoint was written at; None when it does not read."""
    from ..agents.checkpoint import load_checkpoint
    from ..errors import UserError

    try:
        episode = load_checkpoint(ck).progress.get("episode")
    except (UserError, OSError, ValueError):
        return None
    return episode if isinstance(episode, int) else None


def train_interrupted_lines(out: Path, argv: Sequence[str], started: float) -> list[str]:
    """What an interrupted ``train`` says: its last checkpoint (one written since ``started``, a ``time.time()``) and
    the ``--resume`` command that continues from it (``argv``, the command's arguments, with ``--resume OUT``), or
    that there is none yet. A batch of seeds (``--seeds``) has a checkpoint per seed, in ``OUT/seed-<n>/``."""
    again = shlex.join(["mpcbench", *argv])
    mine = [ck for ck in [out / "checkpoint.pt", *sorted(out.glob("seed-*/checkpoint.pt"))] if _since(ck, started)]
    if not mine:
        return [
            f"mpcbench train: interrupted before its first checkpoint in {out}/; nothing to resume: {_AGAIN} to "
            f"start over: {again}"
        ]
    resume = shlex.join(["mpcbench", *_without(argv, "--resume"), "--resume", str(out)])
    if len(mine) == 1:
        episode = _episode(mine[0])
        at = "" if episode is None else f" (episode {episode})"
        kept = f"the last checkpoint is {mine[0]}{at}"
    else:
        kept = f"the last checkpoints are {out}/seed-<n>/checkpoint.pt ({len(mine)} seeds)"
    return [
        f"mpcbench train: interrupted; {kept}, the updates after it are lost",
        f"mpcbench train: resume from it with: {resume}",
    ]


def _since(ck: Path, started: float) -> bool:
    """Whether the checkpoint ``ck`` was written since ``started`` (by this run)."""
    try:
        return ck.stat().st_mtime >= started
    except OSError:
        return False
