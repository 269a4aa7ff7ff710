"""Progress displays that only the command line needs: ``check``'s bar over its scenarios."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TextIO

from ..progress import Progress

__all__ = ["ScenarioProgress"]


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
