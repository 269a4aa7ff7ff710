"""Many cells stepped in one call: a :class:`gymnasium.vector.VectorEnv` of :class:`~mpcbench.env.ModularProductionEnv`.

``ModularProductionVectorEnv("paper-set-2", num_envs=8)``, or through the registered id,
``gymnasium.make_vec("mpcbench/ModularProduction-v0", num_envs=8, scenario="paper-set-2")`` (its vector entry
point; ``vectorization_mode="sync"`` gives Gymnasium's own ``SyncVectorEnv`` of the same env instead). The
suite's trainers (:mod:`mpcbench.agents`) step all their environments, those of every seed of a batch, through
one of these.

* **Batches.** Observations ``(num_envs, n_obs)`` float32 (with ``action_features``, a dict of batches, below),
  rewards ``(num_envs,)``, terminations and truncations ``(num_envs,)`` bool; the masks as one batch,
  ``infos["action_mask"]`` ``(num_envs, n_actions)`` int8 and :meth:`action_masks` (bool, as sb3-contrib
  reads them); ``infos`` also holds ``elapsed`` (simulated seconds of each step), ``valid`` (was the action
  valid) and ``dropped`` (products dropped at the sink during the step), each ``(num_envs,)``.
* **Autoreset mode: same step** (:attr:`gymnasium.vector.AutoresetMode.SAME_STEP`). A sub-env that terminates
  (its cell deadlocked) or is truncated is reset within the same ``step``: the observation and mask returned
  are those of the fresh cell, the last observation before the reset is in ``infos["final_obs"][i]``
  (``infos["_final_obs"][i]`` is True; both keys only on a step where some sub-env ended). So every row of
  the mask batch is the mask of a cell that asks for an action; no action is ever ignored.
* **Periodic truncation.** With ``reset_every = K > 0`` each sub-env is truncated after every ``K`` of its own
  steps and restarts from the empty cell (the ramp-up remedy of the suite's PPO); the restarts are staggered,
  sub-env ``j`` of a group of ``g`` first after ``K + (j K) // g`` steps, so that they do not all restart at
  once. The cell itself never truncates (a continuing task).
* **Groups.** ``groups = S`` splits the sub-envs into ``S`` equal consecutive groups (a trainer's seeds), each
  staggered as if it were alone and each with its own pool generator; :meth:`keep_groups` drops groups (a
  seed that stopped training) and :meth:`group_state` / :meth:`set_group_state` save and restore one group
  for a resumed run.
* **A pool of cells** (``scenario`` a list of several, ``action_features`` required): each sub-env starts on
  cell ``j % len(pool)`` (``j`` its index in its group) and, at every restart, draws its next cell from its
  group's generator (``pool_rngs``, default seeded from the first ``reset`` seed of the group); an env is
  kept per (sub-env, cell) and continues from where it was. The cells differ in size, so the batch pads the
  per-action rows to the largest cell: ``{"action_features": (num_envs, A, F), "context": (num_envs, C),
  "present": (num_envs, A) int8}``, ``present`` marking the rows the sub-env's cell has and the mask 0 on the
  others. On one cell with ``action_features`` the batch is the env's dict (``observation`` included) plus
  ``present`` (all 1).

* **Compiled cells.** On one cell with the flat observation (no ``action_features``) the sub-envs are
  :class:`mpcbench.cell_kernel.CellBatch` rows, all stepped in one compiled call (a stochastic cell's each with
  the generator its env would have), step for step the same as the envs (``compiled=None``, the default, chooses it wherever it applies; ``compiled=False`` steps
  :class:`~mpcbench.env.ModularProductionEnv` objects, ``compiled=True`` refuses a pool or ``action_features``).
  The batches, infos and truncations are the same either way.

Rewards and observation options are the env's arguments (``r_bonus``, ``r_punish``, ``extra_features``, ...),
given one by one or as one :class:`~mpcbench.env_options.EnvOptions` (``options=``).
"""

from __future__ import annotations

import pickle
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from .env import ModularProductionEnv
from .env_options import EnvOptions
from .scenario import Scenario, resolve_scenario

__all__ = ["ModularProductionVectorEnv"]


class ModularProductionVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` :class:`~mpcbench.env.ModularProductionEnv` stepped in one loop (module docstring)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        scenario: str | Scenario | Sequence[str | Scenario] = "paper-set-1",
        num_envs: int = 1,
        *,
        options: EnvOptions | None = None,
        r_bonus: float = 30.0,
        r_punish: float = -100.0,
        reset_every: int = 0,
        groups: int = 1,
        pool_rngs: Sequence[np.random.Generator] | None = None,
        copy: bool = True,
        compiled: bool | None = None,
        **env_options: bool,
    ) -> None:
        cells = [resolve_scenario(s) for s in (scenario if isinstance(scenario, (list, tuple)) else [scenario])]
        if not cells:
            raise ValueError("scenario: expected a scenario or a non-empty list of them")
        if options is not None and env_options:
            raise ValueError("give the env options either as options=EnvOptions(...) or one by one, not both")
        opts = options if options is not None else EnvOptions(**env_options)
        if len(cells) > 1 and not opts.action_features:
            raise ValueError("a pool of several cells needs action_features (fixed-length rows, padded)")
        if num_envs < 1 or groups < 1 or num_envs % groups:
            raise ValueError(f"num_envs {num_envs} must be a positive multiple of groups {groups}")
        if reset_every < 0:
            raise ValueError(f"reset_every {reset_every}: expected 0 (never) or a number of steps")
        if pool_rngs is not None and len(pool_rngs) != groups:
            raise ValueError(f"pool_rngs: expected one generator per group ({groups}), got {len(pool_rngs)}")
        self.cells, self.options, self.reset_every, self.copy = cells, opts, int(reset_every), copy
        self.r_bonus, self.r_punish = float(r_bonus), float(r_punish)
        self.num_envs, self.groups = num_envs, groups
        self.group_size = g = num_envs // groups
        self.pool = len(cells) > 1
        self._pool_rngs: list[np.random.Generator] | None = None if pool_rngs is None else list(pool_rngs)
        from .cell_kernel import CellBatch, covers  # numba: imported by the processes that step compiled cells

        can_compile = not self.pool and covers(cells[0], opts)
        if compiled and not can_compile:
            raise ValueError(
                "compiled=True: the compiled cells cover one cell with the flat observation (no action_features)"
            )
        # sub-env i: its envs by cell (kept across restarts), its current cell, its steps since the last restart
        self._cache: list[dict[int, ModularProductionEnv]] = [{} for _ in range(num_envs)]
        self._cell = [(i % g) % len(cells) for i in range(num_envs)]
        since = [-((i % g) * self.reset_every) // g for i in range(num_envs)]  # each sub-env's steps
        self.kernel: Any = None  # a CellBatch
        if can_compile and compiled is not False:
            probe = ModularProductionEnv(cells[0], r_bonus=r_bonus, r_punish=r_punish, **opts.env_kwargs())
            self._cache = []
            self.envs: list[ModularProductionEnv] = []
            self.since: list[int] = []
            self.kernel = CellBatch(
                cells[0], num_envs, opts, probe.observation_space.shape[0], r_bonus, r_punish, reset_every, since
            )
        else:
            self.envs = [self._env(i, c) for i, c in enumerate(self._cell)]
            self.since = since
            probe = self.envs[0]
        self.n_actions = max(sc.n_locations for sc in cells)
        self.single_action_space = spaces.Discrete(self.n_actions)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.single_observation_space = self._single_space(probe)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        if self.kernel is not None:
            self._obs, self._masks = self.kernel.obs, self.kernel.masks
        else:
            self._obs = self._empty_batch()
            self._masks = np.zeros((num_envs, self.n_actions), dtype=np.int8)

    # -- construction ------------------------------------------------------------------------------------------------
    def _env(self, i: int, c: int) -> ModularProductionEnv:
        env = self._cache[i].get(c)
        if env is None:
            env = self._cache[i][c] = ModularProductionEnv(
                self.cells[c], r_bonus=self.r_bonus, r_punish=self.r_punish, **self.options.env_kwargs()
            )
        return env

    def _single_space(self, probe: ModularProductionEnv) -> spaces.Space:
        space = probe.observation_space
        if not self.options.action_features:
            return space
        assert isinstance(space, spaces.Dict)
        feats = space["action_features"]
        rows = spaces.Box(
            0.0, np.broadcast_to(feats.high[:1], (self.n_actions, feats.shape[1])).copy(), dtype=np.float32
        )
        parts = {"action_features": rows, "context": space["context"]}
        if not self.pool:
            parts = {"observation": space["observation"], **parts}
        return spaces.Dict({**parts, "present": spaces.MultiBinary(self.n_actions)})

    def _empty_batch(self) -> Any:
        n, sp = self.num_envs, self.single_observation_space
        if isinstance(sp, spaces.Dict):
            return {
                k: np.zeros((n, *s.shape), dtype=np.int8 if k == "present" else np.float32)
                for k, s in sp.spaces.items()
            }
        return np.zeros((n, *sp.shape), dtype=np.float32)

    # -- the batch ---------------------------------------------------------------------------------------------------
    def _put(self, i: int, obs: Any, mask: np.ndarray) -> None:
        if isinstance(self._obs, dict):
            a = len(obs["action_features"])
            b = self._obs
            b["action_features"][i, :a] = obs["action_features"]
            b["action_features"][i, a:] = 0.0
            b["context"][i] = obs["context"]
            b["present"][i, :a] = 1
            b["present"][i, a:] = 0
            if "observation" in b:
                b["observation"][i] = obs["observation"]
            self._masks[i, :a] = mask
            self._masks[i, a:] = 0
        else:
            self._obs[i] = obs
            self._masks[i] = mask

    def _row(self, i: int) -> Any:
        """Sub-env ``i``'s row of the observation batch, copied (a final observation)."""
        if isinstance(self._obs, dict):
            return {k: v[i].copy() for k, v in self._obs.items()}
        return self._obs[i].copy()

    def _out(self) -> Any:
        if not self.copy:
            return self._obs
        return {k: v.copy() for k, v in self._obs.items()} if isinstance(self._obs, dict) else self._obs.copy()

    # -- Gymnasium API -------------------------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Every sub-env from the empty cell; ``seed``: one int (sub-env ``i`` gets ``seed + i``) or one per sub-env."""
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds: list[int | None] = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed: expected {self.num_envs} seeds, one per sub-env, got {len(seeds)}")
        if self.pool and self._pool_rngs is None:
            g = self.group_size
            self._pool_rngs = [np.random.default_rng(seeds[k * g]) for k in range(self.groups)]
        if self.kernel is not None:
            self.kernel.reset(seeds)
        for i, env in enumerate(self.envs):
            obs, _ = env.reset(seed=seeds[i], options=options)
            self._put(i, obs, env.mask)
        return self._out(), {"action_mask": self._masks.copy()}

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One step of every sub-env, resetting those that end within the same step (module docstring)."""
        if self.kernel is not None:
            return self._step_compiled(actions)
        n, K = self.num_envs, self.reset_every
        since, envs = self.since, self.envs
        flat = not isinstance(self._obs, dict)
        obs_b, masks_b = self._obs, self._masks
        steps: list[tuple[Any, float, bool, int, bool, int]] = [None] * n  # type: ignore[list-item]
        ends: list[int] = []
        final: np.ndarray | None = None
        acts = np.asarray(actions).tolist()
        for i in range(n):
            env = envs[i]
            steps[i] = step = env.step_raw(acts[i])
            count = since[i] + 1
            if step[2] or (K and count >= K):
                if final is None:
                    final = np.full(n, None, dtype=object)
                self._put(i, step[0], env.mask)
                final[i] = self._row(i)
                ends.append(i)
                if self.pool:
                    assert self._pool_rngs is not None
                    self._cell[i] = int(self._pool_rngs[i // self.group_size].integers(len(self.cells)))
                    envs[i] = env = self._env(i, self._cell[i])
                obs, _ = env.reset()
                self._put(i, obs, env.mask)
                count = 0
            elif flat:
                obs_b[i] = step[0]
                masks_b[i] = env.mask
            else:
                self._put(i, step[0], env.mask)
            since[i] = count
        _, rewards, terms, elapsed, valid, dropped = zip(*steps, strict=True)
        terminated = np.array(terms, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        truncated[ends] = True
        truncated &= ~terminated
        infos: dict[str, Any] = {
            "action_mask": masks_b.copy(),
            "elapsed": np.array(elapsed, dtype=np.float64),
            "valid": np.array(valid, dtype=bool),
            "dropped": np.array(dropped, dtype=np.int64),
        }
        if final is not None:
            infos["final_obs"], infos["_final_obs"] = final, terminated | truncated
        return self._out(), np.array(rewards, dtype=np.float64), terminated, truncated, infos

    def _step_compiled(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        assert self.kernel is not None
        rewards, elapsed, valid, dropped, terminated, ended, final = self.kernel.step(np.asarray(actions))
        truncated = ended & ~terminated
        infos: dict[str, Any] = {
            "action_mask": self._masks.copy(),
            "elapsed": elapsed,
            "valid": valid,
            "dropped": dropped,
        }
        if ended.any():
            rows = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                rows[i] = final[i].copy()
            infos["final_obs"], infos["_final_obs"] = rows, ended
        return self._out(), rewards, terminated, truncated, infos

    def action_masks(self) -> np.ndarray:
        """The masks of all sub-envs, ``(num_envs, n_actions)`` bool (sb3-contrib's ``action_masks``)."""
        return self._masks > 0

    @property
    def masks(self) -> np.ndarray:
        """The mask batch itself (int8, updated in place by every step): for a trainer that copies it right away."""
        return self._masks

    @property
    def observations(self) -> Any:
        """The observation batch itself (updated in place by every step), as :meth:`step` returns it uncopied."""
        return self._obs

    # -- groups: a trainer's seeds -------------------------------------------------------------------------------------
    def keep_groups(self, keep: Sequence[int]) -> None:
        """Keep only the groups ``keep`` (in that order), dropping the others' sub-envs (a stopped seed)."""
        g = self.group_size
        if len(set(keep)) != len(keep):
            raise ValueError(f"keep_groups: each group at most once, got {list(keep)}")
        idx = [k * g + j for k in keep for j in range(g)]
        if self.kernel is not None:
            self.kernel.keep(idx)
            self._obs, self._masks = self.kernel.obs, self.kernel.masks
            self.num_envs, self.groups = len(idx), len(keep)
            self.action_space = batch_space(self.single_action_space, self.num_envs)
            self.observation_space = batch_space(self.single_observation_space, self.num_envs)
            return
        self.envs = [self.envs[i] for i in idx]
        self._cache = [self._cache[i] for i in idx]
        self._cell = [self._cell[i] for i in idx]
        self.since = [self.since[i] for i in idx]
        if self._pool_rngs is not None:
            self._pool_rngs = [self._pool_rngs[k] for k in keep]
        self.num_envs, self.groups = len(idx), len(keep)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._obs = {k: v[idx].copy() for k, v in self._obs.items()} if isinstance(self._obs, dict) else self._obs[idx]
        self._masks = self._masks[idx].copy()

    def group_state(self, k: int) -> bytes:
        """Group ``k`` in its present state, pickled (the simulator's state is Python objects, or the compiled
        cells' arrays): only for one's own training-resume file, never a checkpoint."""
        g = self.group_size
        rows = slice(k * g, (k + 1) * g)
        if self.kernel is not None:
            return self.kernel.rows_state(rows)
        obs = (
            {n: v[rows].copy() for n, v in self._obs.items()} if isinstance(self._obs, dict) else self._obs[rows].copy()
        )
        rng = None if self._pool_rngs is None else self._pool_rngs[k].bit_generator.state
        return pickle.dumps((self._cache[rows], self._cell[rows], self.since[rows], obs, self._masks[rows].copy(), rng))

    def set_group_state(self, k: int, blob: bytes) -> None:
        """Continue group ``k`` from :meth:`group_state` (unpickles: only a blob of one's own training run)."""
        g = self.group_size
        if self.kernel is not None:
            self.kernel.set_rows_state(slice(k * g, (k + 1) * g), blob)
            return
        saved = pickle.loads(blob)
        if not (isinstance(saved, tuple) and len(saved) == 6):
            raise ValueError("a saved group of compiled cells does not fit a batch of env objects (compiled=False)")
        cache, cells, since, obs, masks, rng = saved
        if len(cache) != g:
            raise ValueError(f"a saved group of {len(cache)} sub-envs does not fit groups of {g}")
        for j in range(g):
            i = k * g + j
            self._cache[i], self._cell[i] = cache[j], cells[j]
            self.envs[i] = cache[j][cells[j]]
        rows = slice(k * g, (k + 1) * g)
        self.since[rows] = list(since)
        if isinstance(self._obs, dict):
            for n, v in self._obs.items():
                v[rows] = obs[n]
        else:
            self._obs[rows] = obs
        self._masks[rows] = masks
        if rng is not None:
            if self._pool_rngs is None:
                self._pool_rngs = [np.random.default_rng(0) for _ in range(self.groups)]
            self._pool_rngs[k].bit_generator.state = rng

    def close_extras(self, **kwargs: Any) -> None:
        self.envs = []
        self._cache = []
