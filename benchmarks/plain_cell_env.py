"""A plain-Python Gymnasium env of a one-AGV, one-product cell, the yardstick of ``bench_sb3_rollout.py``.

It is what a user would write by hand for the paper's cell (paper set 2 by default): counters and a loop, no
event queue, no observers, no read-only view, nothing from ``mpcbench`` (the numbers are read from the scenario's
TOML file with ``tomllib``). It follows docs/spec.md sections 1 to 3 for one AGV and one product type, with the
same same-instant order (machine events before the AGV's arrival), so it is the same cell as
``ModularProductionEnv`` on that scenario: same observation (20 values), same 6 actions, same masks, rewards and
times step for step (``tests/test_env_copy.py`` checks it). It supports one AGV, one product type, operations
on one machine each, transport times as a matrix and no handling times or dynamics: enough for the benchmark,
not a second simulator of the suite.
"""

from __future__ import annotations

import tomllib
from collections import deque
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "paper-set-2.toml"


class PlainCellEnv(gym.Env):
    """The cell of a scenario file, written plainly: one AGV, one product type (paper set 2 by default).

    Locations and actions: ``source``, then ``Mk.IB``, ``Mk.OB`` per machine, then ``sink``. A product is the
    number of its operations started (``done``); a machine holds an IB deque and an OB deque of such numbers,
    a slot (``done`` of the product in it or None), the finish time of its operation and a blocked flag.
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario: str | Path = SCENARIO, r_bonus: float = 30.0, r_punish: float = -100.0) -> None:
        with open(scenario, "rb") as f:
            doc = tomllib.load(f)
        cell = doc["cell"]
        if cell.get("n_agv", 1) != 1 or len(doc["products"]) != 1 or "dynamics" in doc:
            raise ValueError("the plain env supports one AGV, one product type and no [dynamics]")
        names = [m if isinstance(m, str) else m["name"] for m in cell["machines"]]
        self.n_machines = n = len(names)
        self.n_loc = 2 * n + 2
        self.sink = self.n_loc - 1
        self.n_wpc = cell["n_wpc"]
        self.n_buf = cell["n_buf"]
        self.n_dl = cell.get("n_dl", 2 * self.n_buf + 1)
        locations = ["source"] + [f"{m}.{b}" for m in names for b in ("IB", "OB")] + ["sink"]
        self.start = locations.index(cell.get("agv_start", "source"))
        self.travel = doc["transport"]["times"]
        self.route = [(names.index(op["machine"]), op["time"]) for op in doc["products"][0]["ops"]]
        self.r_bonus, self.r_punish = float(r_bonus), float(r_punish)
        high = [self.n_wpc] + [self.n_buf, 1, self.n_buf] * n + [1] * (1 + self.n_loc) + [1] * self.n_loc
        self.observation_space = spaces.Box(0.0, np.array(high, dtype=np.float32), dtype=np.float32)
        self.action_space = spaces.Discrete(self.n_loc)
        self._reset_state()

    # -- the cell ---------------------------------------------------------------
    def _reset_state(self) -> None:
        n = self.n_machines
        self.time = 0
        self.finished = 0
        self.ss = self.n_wpc  # WPCs at the source
        self.ib = [deque() for _ in range(n)]
        self.ob = [deque() for _ in range(n)]
        self.slot: list[int | None] = [None] * n
        self.finish = [-1] * n  # when the slot's operation ends; -1 when none runs
        self.blocked = [False] * n
        self.loc = self.start
        self.load: int | None = None  # the carried product's operations done, None when empty
        self.deadlock = False
        self.mask = self._mask()
        if 1 not in self.mask:
            self._wait()

    def _count(self, k: int) -> int:
        return len(self.ib[k]) + (self.slot[k] is not None) + len(self.ob[k])

    def _drop_ok(self, done: int) -> bool:
        """Could a product with ``done`` operations started be dropped now (at its next machine or the sink)?"""
        if done == len(self.route):
            return True
        k = self.route[done][0]
        return len(self.ib[k]) < self.n_buf and self._count(k) < self.n_dl

    def _mask(self) -> list[int]:
        mask = [0] * self.n_loc
        if self.load is None:
            if self.ss >= 1 and self._drop_ok(0):
                mask[0] = 1
            for k in range(self.n_machines):
                head = self.ob[k][0] if self.ob[k] else self.slot[k]
                if head is not None and self._drop_ok(head):
                    mask[2 + 2 * k] = 1
        elif self.load == len(self.route):
            mask[self.sink] = 1
        else:
            k = self.route[self.load][0]
            if len(self.ib[k]) < self.n_buf and self._count(k) < self.n_dl:
                mask[1 + 2 * k] = 1
        return mask

    def _start(self, k: int) -> None:
        if self.slot[k] is None and self.ib[k]:
            done = self.ib[k].popleft()
            self.slot[k] = done + 1
            self.finish[k] = self.time + self.route[done][1]

    def _run_machines(self, until: int) -> None:
        """Machine completions up to and including ``until``, in time order (machine index at one instant)."""
        while True:
            due = [(self.finish[k], k) for k in range(self.n_machines) if 0 <= self.finish[k] <= until]
            if not due:
                return
            t, k = min(due)
            self.time = t
            self.finish[k] = -1
            if len(self.ob[k]) < self.n_buf:
                self.ob[k].append(self.slot[k])
                self.slot[k] = None
                self._start(k)
            else:
                self.blocked[k] = True

    def _take_ob(self, k: int) -> int:
        done = self.ob[k].popleft()
        if self.blocked[k]:
            self.blocked[k] = False
            self.ob[k].append(self.slot[k])
            self.slot[k] = None
            self._start(k)
        return done

    def _wait(self) -> None:
        """No action is valid: wait for the next machine completion, until one is (or nothing can change)."""
        while 1 not in self.mask:
            pending = [t for t in self.finish if t >= 0]
            if not pending:
                self.deadlock = True
                return
            self._run_machines(min(pending))
            self.mask = self._mask()

    def _advance(self, dest: int) -> int:
        """Go to ``dest``, act there and run to the next request; returns the products dropped at the sink."""
        arrive = self.time + self.travel[self.loc][dest]
        self._run_machines(arrive)
        self.time = arrive
        self.loc = dest
        dropped = 0
        if dest == 0:
            self.ss -= 1
            self.load = 0
        elif dest == self.sink:
            self.load = None
            self.finished += 1
            self.ss += 1
            dropped = 1
        elif dest % 2 == 1:  # Mk.IB
            k = (dest - 1) // 2
            self.ib[k].append(self.load)
            self.load = None
            self._start(k)
        else:  # Mk.OB: take the head, or wait at the parking for the product in the slot
            k = (dest - 2) // 2
            if not self.ob[k]:
                self._run_machines(self.finish[k])
            self.load = self._take_ob(k)
        self.mask = self._mask()
        self._wait()
        return dropped

    def _obs(self) -> np.ndarray:
        vals = [self.ss]
        for k in range(self.n_machines):
            vals += [len(self.ib[k]), self.slot[k] is not None, len(self.ob[k])]
        vals.append(self.load is not None)
        vals += [i == self.loc for i in range(self.n_loc)]
        vals += self.mask
        return np.array(vals, dtype=np.float32)

    def _info(self, elapsed: int, valid: bool) -> dict[str, Any]:
        return {
            "time": self.time,
            "elapsed": elapsed,
            "finished": self.finished,
            "valid": valid,
            "action_mask": np.array(self.mask, dtype=np.int8),
            "deadlock": self.deadlock,
        }

    # -- Gymnasium API ------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """The empty cell at t = 0, at the AGV's first request."""
        super().reset(seed=seed)
        self._reset_state()
        return self._obs(), self._info(0, True)

    def step(self, action):
        """Paper Eq. 24: ``-elapsed`` plus ``r_bonus`` per drop at the sink; ``r_punish`` for an invalid action."""
        if self.deadlock:
            raise RuntimeError("the cell is deadlocked: call reset()")
        a = int(action)
        if 0 <= a < self.n_loc and self.mask[a]:
            t0 = self.time
            dropped = self._advance(a)
            elapsed = self.time - t0
            reward = self.r_bonus * dropped - elapsed
            valid = True
        else:
            elapsed, reward, valid = 0, self.r_punish, False
        return self._obs(), float(reward), self.deadlock, False, self._info(elapsed, valid)

    def action_masks(self) -> np.ndarray:
        """The valid actions (int8), as sb3-contrib's MaskablePPO expects."""
        return np.array(self.mask, dtype=np.int8)
