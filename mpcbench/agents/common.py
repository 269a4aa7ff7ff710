"""What the flat-observation agents (``ppo``, ``ppo-paper``) play with: the policy in numpy, the controller that
carries it, greedy evaluation and the policy of a checkpoint.

The algorithms live, each readable top to bottom, in :mod:`mpcbench.agents.ppo_paper` and :mod:`mpcbench.agents.ppo`;
what a training run does around them in :mod:`mpcbench.agents.harness`; the checkpoint format (data only: tensors
and JSON) and the separate training-resume file in :mod:`mpcbench.agents.checkpoint`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..env import ModularProductionEnv
from ..env_options import EnvOptions
from ..errors import CheckpointError
from ..scenario import Scenario, resolve_scenario
from .checkpoint import Checkpoint

__all__ = [
    "MASKED",
    "NumpyPolicy",
    "PolicyController",
    "greedy_pph",
    "greedy_pphs",
    "policy_from_checkpoint",
    "sample_gumbel",
    "sample_gumbel_seeds",
]

MASKED = -1e9  # logit of an invalid action when masking


# -- the policy as numpy (fast at play time: ~15 us for a batch forward) ---------------------------------------------
class NumpyPolicy:
    """A feed-forward policy ``obs -> logits`` from a list of (W, b) as torch lays them out (W ``(out, in)``),
    hidden activation ReLU or tanh. Stacked weights (W ``(S, out, in)``, b ``(S, out)``: S seeds' policies) map
    ``(S, N, n_obs)`` to ``(S, N, n_actions)``, each seed's rows computed as that seed's policy alone computes them."""

    def __init__(self, params: Sequence[np.ndarray], activation: str = "relu", obs_scale: np.ndarray | None = None):
        arrays = [np.asarray(p, dtype=np.float32) for p in params]
        self.stacked = arrays[0].ndim == 3
        self.W = [np.ascontiguousarray(np.swapaxes(arrays[i], -1, -2)) for i in range(0, len(arrays), 2)]
        self.b = [arrays[i][:, None, :] if self.stacked else arrays[i] for i in range(1, len(arrays), 2)]
        self.act = np.tanh if activation == "tanh" else _relu
        self.obs_scale = None if obs_scale is None else np.asarray(obs_scale, dtype=np.float32)

    def logits(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, dtype=np.float32)
        if self.obs_scale is not None:
            h = h * self.obs_scale
        last = len(self.W) - 1
        for i, (W, b) in enumerate(zip(self.W, self.b, strict=True)):
            h = h @ W + b
            if i < last:
                h = self.act(h)
        return h


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


def sample_gumbel(logits: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One categorical sample per row of ``logits`` (Gumbel-max trick)."""
    u = rng.random(logits.shape)
    return np.argmax(logits - np.log(-np.log(u + 1e-20) + 1e-20), axis=-1)


def sample_gumbel_seeds(logits: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
    """:func:`sample_gumbel` for S seeds at once: ``logits`` ``(S, ..., A)``, seed ``s``'s draws from ``rngs[s]``
    (the same draws and samples as ``sample_gumbel(logits[s], rngs[s])``)."""
    u = np.stack([rng.random(logits.shape[1:]) for rng in rngs])
    return np.argmax(logits - np.log(-np.log(u + 1e-20) + 1e-20), axis=-1)


class PolicyController:
    """A trained policy as a controller of the suite (docs/spec.md section 7).

    Greedy (default): the most probable *valid* action (the mask from ``info["action_mask"]``). With
    ``greedy=False`` it samples from the policy restricted to the valid actions (``stochastic = True``, so
    :func:`mpcbench.bench.evaluate` runs several seeds); ``masked=False`` samples from the raw softmax
    (invalid actions possible, as the paper's agent plays while it learns).
    """

    def __init__(
        self,
        policy: NumpyPolicy,
        greedy: bool = True,
        masked: bool = True,
        name: str = "ppo",
        env_options: EnvOptions | None = None,
    ):
        self.policy = policy
        # the observation options the policy was trained with (e.g. extra_features): evaluate() builds its env so
        self.env_options = env_options or EnvOptions()
        self.greedy = greedy
        self.masked = masked
        self.name = name
        self.stochastic = not greedy
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int | None) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> int:
        logits = self.policy.logits(observation[None, :])[0]
        mask = info.get("action_mask")
        if mask is not None and (self.masked or self.greedy) and np.any(mask):
            logits = np.where(np.asarray(mask) > 0, logits, MASKED)
        if self.greedy:
            return int(np.argmax(logits))
        return int(sample_gumbel(logits[None, :], self.rng)[0])


def greedy_pph(policy: NumpyPolicy, scenario: Scenario, options: EnvOptions | None = None) -> float:
    """PPH of the greedy policy from the empty cell (docs/spec.md section 4, via :func:`mpcbench.bench.evaluate`)."""
    from ..bench import evaluate

    return float(evaluate(PolicyController(policy, greedy=True, env_options=options), scenario).pph)


def greedy_pphs(policy: NumpyPolicy, scenario: Scenario, options: EnvOptions) -> list[float]:
    """:func:`greedy_pph` of every seed of a stacked policy, all at once: every run of every seed (one on a
    deterministic cell, one per evaluation seed on a stochastic one, :func:`mpcbench.bench.default_seeds`)
    played in lockstep with one batched forward per decision (:func:`mpcbench.bench.greedy_means`; the greedy
    policy has no memory, so a run on a deterministic cell stops where its state repeats and its end is
    computed); each run, and each seed's PPH (the mean over its runs), are those :func:`greedy_pph` gives it
    alone."""
    from ..bench import default_seeds, greedy_means

    S = policy.W[0].shape[0]
    per_run = _repeat_seeds(policy, len(default_seeds(not scenario.deterministic)))  # run j * E + e: seed j

    def decide(obs: np.ndarray, mask_batch: np.ndarray) -> np.ndarray:
        logits = per_run.logits(obs[:, None, :])[:, 0]
        masks = mask_batch > 0
        return np.argmax(np.where(masks | ~masks.any(1, keepdims=True), logits, MASKED), axis=-1)

    return greedy_means(decide, scenario, S, options)


def _repeat_seeds(policy: NumpyPolicy, E: int) -> NumpyPolicy:
    """A stacked policy with each seed's weights ``E`` times in a row (seed ``j``'s at ``j * E .. j * E + E-1``)."""
    if E == 1:
        return policy
    out = NumpyPolicy.__new__(NumpyPolicy)
    out.stacked, out.act, out.obs_scale = True, policy.act, policy.obs_scale
    out.W = [np.repeat(W, E, axis=0) for W in policy.W]
    out.b = [np.repeat(b, E, axis=0) for b in policy.b]
    return out


def policy_from_checkpoint(ck: Checkpoint, scenario: Scenario | str | None = None, strict: bool = False) -> NumpyPolicy:
    """The numpy policy of a checkpoint; checks that it fits the scenario's observation and action sizes."""
    if scenario is not None:
        sc = resolve_scenario(scenario)
        env = ModularProductionEnv(sc, **ck.env_options.env_kwargs())
        n_obs, n_act = env.observation_space.shape[0], env.action_space.n
        on = ck.scenario
        if (on.n_obs, on.n_actions) != (n_obs, n_act):
            raise CheckpointError(
                f"checkpoint trained on {on.name} ({on.n_obs} observations, {on.n_actions} actions) "
                f"does not fit {sc.name} ({n_obs}, {n_act})"
            )
        if strict and on.hash != sc.content_hash:
            raise CheckpointError(f"checkpoint trained on {on.name} ({on.hash}), not {sc.name} ({sc.content_hash})")
    return NumpyPolicy(ck.policy_params(), ck.activation, ck.obs_scale)
