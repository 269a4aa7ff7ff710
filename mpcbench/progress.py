"""The progress display of the long commands (``run``, ``train``, ``solve``, ``check``).

:class:`Progress` counts finished units of a task. On a terminal it is a tqdm bar on stderr (counts,
elapsed time, an estimate of the time left); when stderr is not a terminal (a log file, CI, a pipe)
it prints plain lines instead, one per finished unit but at most one every ``every_s`` seconds
(and always the last one), each with the count, the elapsed time and the estimate::

    mpcbench run: 12/37 jobs (32%), 1:05 elapsed, about 2:15 left

:meth:`Progress.stage` names the stage a task has reached (the solver's bounds, each K, the
replay): the bar's description on a terminal, one plain line per stage otherwise. Library functions
never make one unless asked (their ``progress`` flag or callback); only the caller decides.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

__all__ = ["Progress", "clock_text"]


def clock_text(seconds: float) -> str:
    """``m:ss`` (``h:mm:ss`` from an hour on), the way tqdm shows times."""
    s = max(0, round(seconds))
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _is_tty(file: Any) -> bool:
    try:
        return bool(file.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed file
        return False


class Progress:
    """Finished units of a task: a tqdm bar on a terminal, else plain lines at a modest rate.

    ``total`` may be None (unknown: counts and elapsed time, no estimate); ``initial`` units are
    done already (a resumed sweep, a resumed training run) and do not count into the rate.
    ``enabled=False`` shows nothing; ``tty`` overrides the terminal test of ``file`` (stderr);
    ``leave=False`` clears the bar when it closes.
    """

    def __init__(
        self,
        total: int | None,
        desc: str,
        unit: str = "it",
        *,
        initial: int = 0,
        file: TextIO | None = None,
        enabled: bool = True,
        every_s: float = 10.0,
        tty: bool | None = None,
        leave: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total, self.desc, self.unit = total, desc, unit
        self.n = self.initial = initial
        self.file = file if file is not None else sys.stderr
        self.enabled = enabled
        self.tty = _is_tty(self.file) if tty is None else tty
        self.every_s = every_s
        self.clock = clock
        self.t0 = clock()
        self._last_line: float | None = None  # when the last plain line was printed
        self._last_n: int | None = None  # the count it showed
        self.bar: Any = None
        if enabled and self.tty:
            from tqdm import tqdm

            self.bar = tqdm(
                total=total,
                initial=initial,
                desc=desc,
                unit=unit.removesuffix("s") if len(unit) > 3 else unit,  # tqdm: "job/s", "s/job"
                file=self.file,
                dynamic_ncols=True,
                leave=leave,
            )

    # -- counting -----------------------------------------------------------------------
    def update(self, n: int = 1, postfix: str | None = None) -> None:
        """``n`` more units are finished; ``postfix``: a short status after the counts."""
        self.n += n
        if not self.enabled:
            return
        if self.bar is not None:
            if postfix is not None:
                self.bar.set_postfix_str(postfix, refresh=False)
            self.bar.update(n)
            return
        now = self.clock()
        done = self.total is not None and self.n >= self.total
        if done or self._last_line is None or now - self._last_line >= self.every_s:
            self._line(postfix, now)

    def stage(self, message: str, advance: int = 0) -> None:
        """The task reached a named stage, ``advance`` units further (the stages before it done): the bar's
        description, or one plain line (stages are few)."""
        self.n += advance
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_description_str(f"{self.desc}: {message}", refresh=False)
            self.bar.update(advance)
            if not advance:
                self.bar.refresh()
        else:
            print(f"{self.desc}: {message} ({clock_text(self.clock() - self.t0)} elapsed)", file=self.file, flush=True)

    def write(self, line: str, file: TextIO | None = None) -> None:
        """Print a line (stdout by default) without breaking the bar."""
        out = file if file is not None else sys.stdout
        if self.bar is not None:
            from tqdm import tqdm

            tqdm.write(line, file=out)
        else:
            print(line, file=out, flush=True)

    def finish(self) -> None:
        """The task is done: the bar jumps to its total (stages that were not needed are skipped); no plain line."""
        if self.total is None or self.n >= self.total:
            return
        if self.bar is not None:
            self.bar.update(self.total - self.n)
        self.n = self.total

    def close(self) -> None:
        """End the display; in plain mode the last count is printed if it was not yet."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        elif self.enabled and self._last_n is not None and self._last_n != self.n:
            self._line(None, self.clock())
        self.enabled = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- plain lines --------------------------------------------------------------------
    def text(self, postfix: str | None = None, now: float | None = None) -> str:
        """The plain line of the current count: ``desc: n/total unit (p%), elapsed, about T left``."""
        elapsed = (self.clock() if now is None else now) - self.t0
        if self.total:
            s = f"{self.desc}: {self.n}/{self.total} {self.unit} ({100 * self.n / self.total:.0f}%)"
        else:
            s = f"{self.desc}: {self.n} {self.unit}"
        s += f", {clock_text(elapsed)} elapsed"
        made = self.n - self.initial
        if self.total and made > 0 and self.n < self.total:
            s += f", about {clock_text(elapsed / made * (self.total - self.n))} left"
        if postfix:
            s += f"; {postfix}"
        return s

    def _line(self, postfix: str | None, now: float) -> None:
        print(self.text(postfix, now), file=self.file, flush=True)
        self._last_line, self._last_n = now, self.n
