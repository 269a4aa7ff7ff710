"""The Gymnasium environment of a modular production cell (docs/spec.md sections 2 and 3)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .action_features import CONTEXT, FEATURES, ActionFeatures
from .registration import ENV_ID, register_env
from .scenario import Scenario, resolve_scenario
from .sim import Cell

__all__ = ["ENV_ID", "ModularProductionEnv"]

_CACHE_MAX = 200_000  # distinct observations kept before the memo is cleared
# the memo of the small cells' observations, one per observation layout (scenario and observation options), shared
# by the envs of a process: a vector env's sub-envs of one cell revisit each other's observations
_MEMOS: dict[tuple[str, bool, bool, bool], dict[tuple, tuple[np.ndarray, np.ndarray]]] = {}


class ModularProductionEnv(gym.Env):
    """Control the AGVs of a modular production cell (Mayer et al. 2021).

    ## Description
    A source releases products on workpiece carriers (WPC); AGVs carry them between
    workstations (inbound buffer IB, processing slot, outbound buffer OB) and to a
    sink. Whenever an AGV asks for an action, the agent chooses its next
    destination. The cell is simulated by :class:`mpcbench.sim.Cell`, the one
    simulator of the suite; this class only encodes what the agent sees and earns.

    ## Action Space
    ``Discrete(2 * n_machines + 2)``: the destination, in location order
    ``source, M1.IB, M1.OB, ..., Mn.IB, Mn.OB, sink`` (paper Eq. 14). Going to the
    source or an OB is a pickup (an empty AGV), going to an IB or the sink is a
    drop (a loaded AGV). Which actions are valid is in the observation, in
    ``info["action_mask"]`` and in :meth:`action_masks` (int8, 1 = valid).

    ## Observation Space
    ``Box(0, high, (n,), float32)``. For the paper cell (2 machines, 1 AGV), the
    20 values of the paper's Fig. 4, in this order:

    | index | value | meaning |
    |-------|-------|---------|
    | 0     | ss    | WPCs waiting at the source |
    | 1-3   | ib_1, p_1, ob_1 | M1: products in IB, 1 if the slot holds a product, products in OB |
    | 4-6   | ib_2, p_2, ob_2 | M2: the same |
    | 7     | vo    | 1 if the AGV carries a product |
    | 8-13  | vp_1..vp_6 | the AGV's location, one-hot over the 6 locations (a moving AGV: its destination) |
    | 14-19 | va_1..va_6 | valid-action bits for the requesting AGV |

    Larger cells grow the same blocks: ``ss``; ``(ib, p, ob)`` per machine;
    ``(vo, vp one-hot)`` per AGV; the valid-action bits; with several AGVs a
    one-hot of the requesting AGV. Counts are physical (claims are not shown).
    Options append, after these: ``extra_features`` (per machine the remaining
    processing seconds of its slot, also while a breakdown suspends it; per AGV the index + 1 of the carried
    product's next operation, 0 when empty), ``route_features`` (per machine
    the index + 1 of the next operation of the product at the head of its OB
    and of the product in its slot, 0 when none: on a re-entrant route it says
    which visit a product is on, so where a pickup goes next) and
    ``machine_up`` (1 per machine when it is not broken down).

    With ``action_features`` the observation is a ``Dict`` instead: ``"observation"``, the flat ``Box`` above
    (options included); ``"action_features"``, ``Box(0, 10, (2 * n_machines + 2, F))``, one fixed-length row
    per action of the requesting AGV (travel there, for a pickup the product it would take and the work left on
    its route, the queue / slot / OB state of the machine, claims, other AGVs, validity under the mask handed
    out); ``"context"``, ``Box(0, high, (C,))``, the cell as a whole. F and C do not depend on the cell's size,
    so one network that scores each row runs on every cell (docs/spec.md section 3.1,
    :mod:`mpcbench.action_features`, ``FEATURES_VERSION``). SB3's ``MultiInputPolicy`` reads such a Dict.

    ## Action masks
    ``info["action_mask"]`` and :meth:`action_masks` give the valid actions of the
    requesting AGV (int8). With ``ready_first`` they are narrowed, as every
    classical rule narrows its choice: an empty AGV for which a *ready* pickup is
    valid (``source``, or an ``Mk.OB`` holding an unclaimed finished product) is
    offered only the ready pickups, not the parkings at a busy slot; otherwise the
    mask is unchanged. It is an action design for large fleets (a controller that
    parks while a product waits ages that product), not a rule of the cell: the
    valid-action bits of the observation stay the simulator's, and an action
    outside the narrowed mask that is valid is still carried out. With
    ``least_loaded_drops`` a loaded AGV with several valid drops (alternative
    machines) is offered only those at the machines with the fewest products
    (IB + slot + OB + IB places promised), as the rules choose.

    ## Rewards
    Paper Eq. 24, per step: ``-elapsed + r_bonus`` per product dropped at the sink
    during the step; ``r_punish`` for an invalid action; ``-elapsed`` otherwise.
    ``elapsed`` is the simulated time from this request to the next request of any
    AGV (waits included).

    ## Starting State
    The empty cell: all WPCs at the source, every AGV empty at ``agv_start``,
    t = 0; the first observation is AGV 0's request. Deterministic scenarios
    have no randomness; stochastic ones (``[dynamics]``) draw from
    ``self.np_random``, seeded by ``reset(seed=...)``.

    ## Episode End
    A continuing task: it terminates only when the cell deadlocks (no AGV can
    ever act again; ``info["deadlock"]`` is True and the mask is all zero) and is
    truncated only after ``max_steps`` steps, when that is set. An invalid
    action changes nothing, takes no time and the same request is asked again.

    ## Arguments
    * ``scenario``: a bundled scenario name (``"paper-set-1"``), a path to a
      TOML file, or a :class:`~mpcbench.scenario.Scenario`.
    * ``r_bonus`` (default 30), ``r_punish`` (default -100): paper Table 3.
    * ``max_steps``: truncate after that many steps (None: never).
    * ``extra_features``, ``route_features``, ``machine_up``: the optional
      observation blocks above (in that order when several are on).
    * ``ready_first``, ``least_loaded_drops``: narrow the action mask as in
      "Action masks" above.
    * ``action_features``: the Dict observation with the per-action feature block above (off by default).
    * ``render_mode``: ``"ansi"`` for a text picture of the cell.

    ## Info
    ``time`` (simulated s), ``elapsed`` (s of this step), ``finished`` (products
    dropped at the sink so far), ``valid`` (was the action valid), ``action_mask``
    (int8), ``deadlock``, ``requesting_agv`` (-1 after a deadlock, so vector envs
    can stack it), ``view`` (a read-only
    :class:`~mpcbench.sim.CellView` of the cell, for rule-based controllers).
    The view is live and shared, not copied: ``copy.copy`` and ``copy.deepcopy``
    of ``info`` (SB3's ``DummyVecEnv`` deep-copies the infos at every step) keep
    the same view, which goes on showing the cell's present state, and copy no
    state of the cell (docs/spec.md section 7). Everything else in ``info`` is a
    number or the small mask array.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        scenario: str | Scenario = "paper-set-1",
        r_bonus: float = 30.0,
        r_punish: float = -100.0,
        max_steps: int | None = None,
        extra_features: bool = False,
        machine_up: bool = False,
        render_mode: str | None = None,
        route_features: bool = False,
        ready_first: bool = False,
        least_loaded_drops: bool = False,
        action_features: bool = False,
    ) -> None:
        self.scenario = sc = resolve_scenario(scenario)
        self.r_bonus = float(r_bonus)
        self.r_punish = float(r_punish)
        self.max_steps = max_steps
        self.extra_features = extra_features
        self.machine_up = machine_up
        self.route_features = route_features
        self.ready_first = ready_first
        self.least_loaded_drops = least_loaded_drops
        self.action_features = action_features
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.n_loc = n_loc = sc.n_locations
        self.n_agv = sc.n_agv
        high = [sc.n_wpc]
        for m in sc.machines:
            high += [m.n_buf, 1, m.n_buf]
        high += ([1] * (1 + n_loc)) * sc.n_agv
        self._mask_slice = slice(len(high), len(high) + n_loc)
        high += [1] * n_loc
        if sc.n_agv > 1:
            high += [1] * sc.n_agv
        if extra_features:
            max_op = max(op.time for p in sc.products for op in p.ops)
            max_ops = max(len(p.ops) for p in sc.products)
            high += [max(1, max_op)] * sc.n_machines + [max_ops + 1] * sc.n_agv
        if route_features:
            high += [max(len(p.ops) for p in sc.products) + 1] * (2 * sc.n_machines)
        if machine_up:
            high += [1] * sc.n_machines
        self.observation_space = spaces.Box(0.0, np.array(high, dtype=np.float32), dtype=np.float32)
        self.action_space = spaces.Discrete(n_loc)
        self.cell = Cell(sc)
        self._steps = 0
        self._mask_arr = np.zeros(n_loc, dtype=np.int8)
        # observation -> (obs, mask) arrays, shared by the envs of this layout (a pure cache: hits are copied out)
        layout = (sc.content_hash, bool(extra_features), bool(route_features), bool(machine_up))
        self._obs_cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = _MEMOS.setdefault(layout, {})
        self._onehot = [[int(i == j) for j in range(n_loc)] for i in range(n_loc)]
        self._options = extra_features or route_features or machine_up
        self._n_obs = len(high)
        self._observe = self._observe_memo if self._n_obs <= 64 else self._observe_fill
        if ready_first or least_loaded_drops:
            self._observe_base, self._observe = self._observe, self._observe_narrowed
        if action_features:  # the flat observation (and mask) first, then the per-action block
            self.features = ActionFeatures(sc)
            flat = self.observation_space
            self.observation_space = spaces.Dict(
                {
                    "observation": flat,
                    "action_features": spaces.Box(
                        0.0, np.broadcast_to(self.features.high, (n_loc, len(FEATURES))).copy(), dtype=np.float32
                    ),
                    "context": spaces.Box(0.0, self.features.context_high, (len(CONTEXT),), dtype=np.float32),
                }
            )
            self._observe_flat, self._observe = self._observe, self._observe_with_features

    # -- observation -----------------------------------------------------------
    def _values(self) -> list:
        """The observation as a flat Python list (docs/spec.md section 3 order, then the options)."""
        cell = self.cell
        vals = [cell.source_free]
        for m in cell.machines:
            vals += (len(m.ib), m.slot is not None, len(m.ob))
        onehot = self._onehot
        for agv in cell.agvs:
            vals.append(agv.load is not None)
            vals += onehot[agv.loc]
        vals += cell.mask
        if self.n_agv > 1:
            req = [0] * self.n_agv
            if cell.requesting is not None:
                req[cell.requesting] = 1
            vals += req
        if self._options:
            vals += self._option_values()
        return vals

    def _option_values(self) -> list:
        cell = self.cell
        n_machines = self.scenario.n_machines
        vals = []
        if self.extra_features:  # running or suspended by a breakdown: the work left; 0 when none
            vals += [cell.remaining(k) or 0 for k in range(n_machines)]
            vals += [0 if a.load is None else a.load.done + 1 for a in cell.agvs]
        if self.route_features:  # Product.done is the next operation's index outside an IB
            for m in cell.machines:
                vals += (m.ob[0].done + 1 if m.ob else 0, 0 if m.slot is None else m.slot.done + 1)
        if self.machine_up:
            vals += [m.up for m in cell.machines]
        return vals

    def _observe_memo(self) -> np.ndarray:
        """Small cells: memoised, since they revisit few distinct observations and copying
        a cached array is cheaper than building one (the memo is shared by the envs of the same layout)."""
        vals = self._values()
        key = tuple(vals)
        hit = self._obs_cache.get(key)
        if hit is None:
            if len(self._obs_cache) >= _CACHE_MAX:
                self._obs_cache.clear()
            hit = self._obs_cache[key] = (np.array(vals, dtype=np.float32), np.array(vals[self._mask_slice], np.int8))
        self._mask_arr = hit[1].copy()
        return hit[0].copy()

    def _observe_fill(self) -> np.ndarray:
        """Large cells: fill a zero array block by block (the one-hots by index)."""
        cell = self.cell
        obs = np.zeros(self._n_obs, dtype=np.float32)
        head = [cell.source_free]
        for m in cell.machines:
            head += (len(m.ib), m.slot is not None, len(m.ob))
        obs[: len(head)] = head
        base, stride = len(head), 1 + self.n_loc
        ones = []
        for i, agv in enumerate(cell.agvs):
            b = base + i * stride
            if agv.load is not None:
                ones.append(b)
            ones.append(b + 1 + agv.loc)
        if self.n_agv > 1 and cell.requesting is not None:
            ones.append(self._mask_slice.stop + cell.requesting)
        obs[ones] = 1.0
        obs[self._mask_slice] = cell.mask
        if self._options:
            opts = self._option_values()
            obs[len(obs) - len(opts) :] = opts
        self._mask_arr = np.array(cell.mask, dtype=np.int8)
        return obs

    def _observe_narrowed(self) -> np.ndarray:
        """The observation, then the ``ready_first`` / ``least_loaded_drops`` narrowing of the mask (after
        the memo: readiness and promised places depend on claims, which the observation does not show)."""
        obs = self._observe_base()
        cell = self.cell
        g = cell.requesting
        if g is None:
            return obs
        mask = self._mask_arr
        sc = self.scenario
        keep: list[int] = []
        if cell.agvs[g].load is None:
            if self.ready_first:
                keep = [sc.source] if mask[sc.source] else []
                keep += [sc.ob(k) for k in range(sc.n_machines) if mask[sc.ob(k)] and cell.ready(k)]
        elif self.least_loaded_drops:  # products at the machine plus the IB places promised to other AGVs
            drops = [(cell.load(k), sc.ib(k)) for k in range(sc.n_machines) if mask[sc.ib(k)]]
            if len(drops) > 1:
                fewest = min(n for n, _ in drops)
                keep = [a for n, a in drops if n == fewest]
        if keep:
            narrow = np.zeros_like(mask)
            narrow[keep] = 1
            self._mask_arr = narrow
        return obs

    def _observe_with_features(self) -> dict[str, np.ndarray]:
        """The Dict observation of ``action_features``: the flat one, the per-action rows and the context."""
        flat = self._observe_flat()
        feats, ctx = self.features.compute(self.cell, self._mask_arr)
        return {"observation": flat, "action_features": feats, "context": ctx}

    def _info(self, elapsed: int, valid: bool) -> dict[str, Any]:
        cell = self.cell
        mask = self._mask_arr  # made by the observation just before
        return {
            "time": cell.time,
            "elapsed": elapsed,
            "finished": cell.finished,
            "valid": valid,
            "action_mask": mask,
            "deadlock": cell.deadlock,
            "requesting_agv": -1 if cell.requesting is None else cell.requesting,
            "view": cell.view,
        }

    # -- Gymnasium API ---------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.cell.reset(rng=self.np_random)
        self._steps = 0
        return self._observe(), self._info(0, True)

    def step(self, action):
        obs, reward, terminated, elapsed, valid, _ = self.step_raw(action)
        truncated = self.max_steps is not None and self._steps >= self.max_steps
        return obs, reward, terminated, truncated, self._info(elapsed, valid)

    def step_raw(self, action: int) -> tuple[Any, float, bool, int, bool, int]:
        """:meth:`step` without its info dict, for vector envs (:class:`mpcbench.vector.ModularProductionVectorEnv`):
        ``(observation, reward, terminated, elapsed, valid, dropped)``, ``dropped`` being the products dropped at
        the sink during the step; the mask handed out is :attr:`mask`. It counts towards ``max_steps`` as
        :meth:`step` does but reports no truncation."""
        cell = self.cell
        if cell.requesting is None:
            raise RuntimeError("the cell is deadlocked (the episode terminated): call reset()")
        a = int(action)
        if 0 <= a < self.n_loc and cell.mask[a]:
            elapsed, dropped = cell.advance(a)  # validity checked just above
            reward = self.r_bonus * dropped - elapsed
            valid = True
        else:
            elapsed, reward, valid, dropped = 0, self.r_punish, False, 0
        self._steps += 1
        return self._observe(), float(reward), cell.deadlock, elapsed, valid, dropped

    @property
    def mask(self) -> np.ndarray:
        """The valid-action mask handed out with the last observation (int8), the env's own array: read it before
        the next step, do not change it (:meth:`action_masks` returns a copy)."""
        return self._mask_arr

    def action_masks(self) -> np.ndarray:
        """The valid-action mask of the requesting AGV (int8), as sb3-contrib expects."""
        return self._mask_arr.copy()

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the observation memo (a pure cache, rebuilt on use): checkpoints that store the
        training environments stay small (a 2-AGV cell's memo made them ~80 MB each)."""
        state = self.__dict__.copy()
        state["_obs_cache"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """An unpickled (or deep-copied) env uses its layout's shared memo again."""
        self.__dict__.update(state)
        layout = (
            self.scenario.content_hash,
            bool(self.extra_features),
            bool(self.route_features),
            bool(self.machine_up),
        )
        self._obs_cache = _MEMOS.setdefault(layout, {})

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        return render_text(self.cell)


def render_text(cell: Cell) -> str:
    """A text picture of the cell: source, each machine's IB | slot | OB, the AGVs."""
    sc = cell.scenario
    names = sc.locations
    lines = [f"t = {cell.time} s   finished = {cell.finished}   source: {cell.source_free} WPC"]
    for spec, m in zip(sc.machines, cell.machines, strict=True):
        slot = "X" if m.blocked else ("#" if m.slot is not None else ".")
        ib = "o" * len(m.ib) + "." * (m.n_buf - len(m.ib))
        ob = "o" * len(m.ob) + "." * (m.n_buf - len(m.ob))
        down = "" if m.up else "  (down)"
        lines.append(f"{spec.name:>6}: [{ib}] [{slot}] [{ob}]{down}")
    for i, a in enumerate(cell.agvs):
        state = ("asks" if cell.requesting == i else "waits") if cell.want[i] else "moves to"
        load = "loaded" if a.load is not None else "empty"
        lines.append(f"  AGV{i}: {load}, {state} {names[a.loc]}")
    if cell.deadlock:
        lines.append("  DEADLOCK")
    return "\n".join(lines)


register_env()  # gym.make("mpcbench/ModularProduction-v0") after any import of this module
