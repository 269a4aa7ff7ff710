"""Progress displays that only the command line needs: ``check``'s bar over its scenarios, ``report``'s stages."""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import TextIO

from ..progress import Progress, clock_text

__all__ = ["ScenarioProgress", "StageProgress"]


class ScenarioProgress:
    """``check``'s progress callback: a bar over the scenarios, or one plain line per stage.

    :func:`mpcbench.check.check` says ``"NAME: solving the optimum"``, ``"NAME: training ..."``,
    ``"NAME: evaluating ..."``; a message about another scenario than the last means one more is done.
    ``scenarios``: what was asked (None: the check's default scenarios), for the total. The bar is
    cleared when the callback is released (after ``check`` returns), before the table is printed.
    """

    def __init__(
        self, desc: str, scenarios: Sequence[str] | None, *, file: TextIO | None = None, tty: bool | None = None
    ) -> None:
        if not scenarios:
            from ..check import default_scenarios

            scenarios = default_scenarios()
        self.total = len(scenarios)
        self.bar = Progress(self.total, desc, "scenarios", file=file, tty=tty, leave=False)
        self.current: str | None = None
        self.index = 0

    def __call__(self, message: str) -> None:
        name = message.partition(": ")[0]
        advance = 0
        if name != self.current:
            advance = 1 if self.current is not None else 0
            self.current = name
            self.index += 1
        self.bar.stage(f"[{min(self.index, self.total)}/{self.total}] {message}", advance=advance)

    def close(self) -> None:
        self.bar.close()

    def __del__(self) -> None:
        bar = getattr(self, "bar", None)
        if bar is not None:
            bar.close()


class StageProgress:
    """A progress callback ``(stage, done, total)`` for work done in named stages, some of them counted (``report``:
    reading the store, drawing the figures, writing the tables; :func:`mpcbench.report.write_report`).

    A stage without a count (``total`` 0) is one line; a counted one is a bar over its units on a terminal, else a
    plain line at most every ``every_s`` seconds and the last one (:class:`mpcbench.progress.Progress`).
    """

    def __init__(
        self,
        desc: str,
        unit: str,
        *,
        enabled: bool = True,
        file: TextIO | None = None,
        tty: bool | None = None,
        every_s: float = 10.0,
    ) -> None:
        self.desc, self.unit = desc, unit
        self.kw = {"enabled": enabled, "file": file, "tty": tty, "every_s": every_s}
        self.current: str | None = None
        self.bar: Progress | None = None
        self.t0 = time.monotonic()

    def __call__(self, stage: str, done: int, total: int) -> None:
        if stage != self.current:
            self.close()
            self.current = stage
            if not total:
                if self.kw["enabled"]:
                    elapsed = clock_text(time.monotonic() - self.t0)
                    print(f"{self.desc}: {stage} ({elapsed} elapsed)", file=self.kw["file"] or sys.stderr, flush=True)
                return
            self.bar = Progress(total, f"{self.desc}: {stage}", self.unit, leave=False, **self.kw)
        if self.bar is not None and done > self.bar.n:
            self.bar.update(done - self.bar.n)
        elif self.bar is not None and done == 0 and self.bar.n == 0 and not self.bar.tty:
            self.bar.update(0)  # the plain line that says the counted stage has begun

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
