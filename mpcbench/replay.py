"""Action sequences: a ramp-up played once, then a cycle repeated (docs/spec.md sections 4 and 5).

:class:`SequenceController` is a controller of the suite's protocol that plays such
a sequence; :func:`cycle_rate` measures a cycle's exact steady rate: it replays
the sequence until the cell state at the start of a cycle repeats, and returns
products per period (``3600 K / T``), not a windowed count.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from .scenario import Scenario, resolve_scenario
from .sim import Cell

__all__ = ["CycleRate", "SequenceController", "SequenceError", "cycle_rate", "parse_actions", "policy_rate"]


class SequenceError(ValueError):
    """An action of the sequence is not valid where it is played (names the step)."""

    def __init__(self, step: int, phase: str, index: int, action: str, time: int, valid: list[str]):
        self.step, self.phase, self.index, self.action, self.time, self.valid = step, phase, index, action, time, valid
        super().__init__(
            f"step {step} ({phase} action {index + 1}, {action!r}) is not valid at t = {time} s; "
            f"valid there: {', '.join(valid) or 'none (deadlock)'}"
        )


def parse_actions(scenario: Scenario, names: str | Sequence[str | int]) -> list[int]:
    """Location names (``"source,M1.IB"`` or a list) or indices to action indices."""
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    out = []
    for n in names:
        out.append(n if isinstance(n, int) else scenario.location_index(n))
    return out


@dataclass(frozen=True)
class CycleRate:
    """The exact steady rate of a repeated cycle."""

    pph: float  # 3600 * products / period
    rate: Fraction  # products per second, exact
    period_s: int  # seconds between two equal cycle-start states
    products: int  # products finished in that period
    repetitions: int  # cycle repetitions in that period
    ramp_up_end_s: int  # time when the repeating state was first reached
    deadlock: bool = False


def _check(cell: Cell, a: int, step: int, phase: str, index: int) -> None:
    if cell.deadlock or not cell.mask[a]:
        names = cell.scenario.locations
        raise SequenceError(step, phase, index, names[a], cell.time, [names[i] for i, v in enumerate(cell.mask) if v])


def cycle_rate(
    scenario: Scenario | str, ramp_up: Sequence[int], cycle: Sequence[int], max_repetitions: int = 10_000
) -> CycleRate:
    """Replay ``ramp_up`` once, then ``cycle`` until the cycle-start state repeats."""
    sc = resolve_scenario(scenario)
    if not cycle:
        raise ValueError("the cycle is empty")
    cell = Cell(sc)
    step = 0
    for i, a in enumerate(ramp_up):
        _check(cell, a, step + 1, "ramp-up", i)
        cell.step(a)
        step += 1
    seen: dict[Any, tuple[int, int, int]] = {}
    for rep in range(max_repetitions):
        key = cell.state_key()
        if key in seen:
            t0, f0, r0 = seen[key]
            period, products = cell.time - t0, cell.finished - f0
            rate = Fraction(products, period) if period else Fraction(0)
            return CycleRate(float(3600 * rate), rate, period, products, rep - r0, t0)
        seen[key] = (cell.time, cell.finished, rep)
        for i, a in enumerate(cycle):
            _check(cell, a, step + 1, "cycle", i)
            cell.step(a)
            step += 1
    raise RuntimeError(f"no repeating state within {max_repetitions} repetitions of the cycle")


def policy_rate(scenario: Scenario | str, choose: Callable[[Cell], int], max_steps: int = 200_000) -> Fraction:
    """Exact long-run rate (products per second) of a policy whose action depends on the cell state only.

    Such a play is deterministic and eventually periodic: the rate is products over
    seconds between two visits of the first repeated decision state; 0 after a deadlock.
    """
    cell = Cell(resolve_scenario(scenario))
    seen: dict[Any, tuple[int, int]] = {}
    for _ in range(max_steps):
        if cell.deadlock:
            return Fraction(0)
        key = cell.state_key()
        if key in seen:
            t0, f0 = seen[key]
            return Fraction(cell.finished - f0, cell.time - t0) if cell.time > t0 else Fraction(0)
        seen[key] = (cell.time, cell.finished)
        cell.step(choose(cell))
    raise RuntimeError(f"no repeating state within {max_steps} steps")


class SequenceController:
    """Plays ``ramp_up`` once, then ``cycle`` forever (a controller of docs/spec.md section 7)."""

    def __init__(self, ramp_up: Sequence[int], cycle: Sequence[int], name: str = "sequence"):
        if not cycle:
            raise ValueError("the cycle is empty")
        self.ramp_up, self.cycle, self.name = list(ramp_up), list(cycle), name
        self._i = 0

    def reset(self, seed: int | None = None) -> None:
        self._i = 0

    def act(self, observation: Any, info: dict[str, Any]) -> int:
        i = self._i
        self._i += 1
        n = len(self.ramp_up)
        return self.ramp_up[i] if i < n else self.cycle[(i - n) % len(self.cycle)]
