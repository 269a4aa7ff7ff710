"""Checkpoints of the suite's PPO agents as data: a checkpoint from another lab can be evaluated without running
any of its code.

A training run writes two files, each atomically (:func:`mpcbench.atomic.write_atomic`):

``checkpoint.pt`` (format 3), everything needed to evaluate, read with ``torch.load(..., weights_only=True)``::

    {"format": 3,
     "meta": "<JSON>",                  # kind, config, policy {keys, activation}, scenario {name, hash, n_obs,
                                        # n_actions}, env_options (every option of EnvOptions), versions, progress
     "state_dict": {name: Tensor},      # the network's weights (ppo: actor and critic)
     "obs_scale": Tensor | None}        # the observation scaling of the policy's input

``policy.keys`` names the entries of ``state_dict`` that make the policy (W1, b1, W2, b2, ...), run in numpy at
play time. A file that holds anything but tensors and plain values (a pickled class, a function call) is refused
with :class:`mpcbench.errors.CheckpointError` before any of it runs; so is a checkpoint of an older format, with
the way to convert it: :func:`upgrade_checkpoint` (format 2, data like this one, and one's own format-1 pickles).
``env_options`` is the run's :class:`~mpcbench.env_options.EnvOptions`, all six options written out, so the
controller that loads the checkpoint builds the observation the policy was trained on.

``checkpoint.resume.pt`` (next to it, :func:`resume_path`), the *local training state* that makes
``train(..., resume=...)`` continue exactly where the run stopped, never needed to evaluate: the optimizer's
state of this seed, its numpy and torch random streams and its environments in their last state. Its container is
read with ``weights_only=True`` too, but the environments inside are a pickle
(:meth:`mpcbench.vector.ModularProductionVectorEnv.group_state`):
the simulator's state is a graph of Python objects that only the simulator could describe as data. So the resume
file is for one's own runs only; it is unpickled by nothing but a resumed training run.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import pickle
import platform
import signal
import sys
import threading
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..env_options import EnvOptions
from ..errors import CheckpointError
from ..scenario import Scenario

if TYPE_CHECKING:
    import torch

__all__ = [
    "CHECKPOINT_FORMAT",
    "Checkpoint",
    "ResumeState",
    "TrainedOn",
    "checkpoint_file",
    "load_checkpoint",
    "load_for_resume",
    "resume_path",
    "save_checkpoint",
    "scenario_info",
    "upgrade_checkpoint",
    "versions",
]

CHECKPOINT_FORMAT = 3
ACTIVATIONS = ("relu", "tanh")
EXPECTED = f"an mpcbench checkpoint of format {CHECKPOINT_FORMAT} (tensors and JSON only)"
EXPECTED_RESUME = f"an mpcbench training-resume file of format {CHECKPOINT_FORMAT}"


@dataclass(frozen=True)
class TrainedOn:
    """The scenario a checkpoint was trained on: its name, content hash and observation and action sizes."""

    name: str
    hash: str
    n_obs: int
    n_actions: int


@dataclass
class Checkpoint:
    """What a checkpoint holds: all that evaluating the policy needs, and the run's configuration and progress.

    ``config`` is the agent's ``Config`` as a dict (read back with :func:`mpcbench.agents.harness.config_from_dict`),
    ``env_options`` the environment's observation and mask options, ``progress`` the run's
    :class:`~mpcbench.agents.harness.TrainState` as a dict (seed, episode, actions, evaluations, times, the
    agent's own facts).
    """

    kind: str
    config: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    policy_keys: list[str]
    activation: str
    obs_scale: np.ndarray | None
    scenario: TrainedOn
    env_options: EnvOptions = field(default_factory=EnvOptions)
    progress: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)

    def policy_params(self) -> list[np.ndarray]:
        """The policy's layers as numpy arrays, in order: W1, b1, W2, b2, ..."""
        return [self.state_dict[k].detach().cpu().numpy() for k in self.policy_keys]


@dataclass
class ResumeState:
    """One seed's local training state that continues its run exactly: the optimizer's state of its weights (as
    ``torch.optim.Optimizer.state_dict`` of its own network), its numpy and torch random streams and its
    environments (``envs``, pickled: trusted only)."""

    episode: int
    actions: int
    optimizer: dict[str, Any]
    rng_numpy: dict[str, Any]
    rng_torch: torch.Tensor
    envs: bytes


def versions() -> dict[str, str]:
    """The versions a checkpoint is written with (mpcbench, torch and its CPU capability, numpy, Python, platform,
    CPU model)."""
    import torch

    from .. import __version__
    from ..machine import cpu_model, torch_cpu_capability

    return {
        "mpcbench": __version__,
        "torch": torch.__version__,
        "torch_cpu_capability": torch_cpu_capability() or "",
        "numpy": np.__version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpu": cpu_model(),
    }


def scenario_info(sc: Scenario, n_obs: int, n_actions: int) -> TrainedOn:
    """The record of the scenario a policy is trained on."""
    return TrainedOn(sc.name, sc.content_hash, int(n_obs), int(n_actions))


def checkpoint_file(path: str | os.PathLike[str]) -> Path:
    """The checkpoint file a path means: the path itself, or a training folder's ``checkpoint.pt``."""
    p = Path(path)
    return p / "checkpoint.pt" if p.is_dir() else p


def resume_path(checkpoint: str | os.PathLike[str]) -> Path:
    """The training-resume file that belongs to a checkpoint: ``checkpoint.pt`` -> ``checkpoint.resume.pt``."""
    p = checkpoint_file(checkpoint)
    return p.with_name(f"{p.stem}.resume{p.suffix}")


# -- writing ----------------------------------------------------------------------------------------------------------
def save_checkpoint(path: str | os.PathLike[str], ck: Checkpoint, resume: ResumeState | None = None) -> Path:
    """Write ``ck`` to ``path`` (format 2) and, when given, the training state ``resume`` to :func:`resume_path`.

    The resume file is written first; both carry the episode and action count, so a kill between the two writes
    is caught when resuming (:func:`load_for_resume`). A Ctrl-C during the writes waits until both are written
    (:func:`_interrupts_after`), so an interrupted run always leaves a pair it can resume from. Without ``resume``
    a stale resume file is removed.
    """
    with _interrupts_after():
        return _save_pair(path, ck, resume)


@contextlib.contextmanager
def _interrupts_after() -> Iterator[None]:
    """Hold a SIGINT that arrives inside the block and raise it (``KeyboardInterrupt``) once the block is done; in
    the main thread only (elsewhere signals are not delivered to Python code anyway)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if held:
        raise KeyboardInterrupt


def _save_pair(path: str | os.PathLike[str], ck: Checkpoint, resume: ResumeState | None) -> Path:
    import torch

    from ..atomic import write_atomic

    p = Path(path)
    if resume is None:
        resume_path(p).unlink(missing_ok=True)
    else:
        write_atomic(
            resume_path(p),
            _torch_bytes(
                {
                    "resume_format": CHECKPOINT_FORMAT,
                    "episode": int(resume.episode),
                    "actions": int(resume.actions),
                    "optimizer": resume.optimizer,
                    "rng_numpy": resume.rng_numpy,
                    "rng_torch": resume.rng_torch,
                    "envs": bytes(resume.envs),
                }
            ),
        )
    meta = {
        "kind": ck.kind,
        "config": ck.config,
        "policy": {"keys": list(ck.policy_keys), "activation": ck.activation},
        "scenario": asdict(ck.scenario),
        "env_options": ck.env_options.to_dict(),
        "versions": versions(),
        "progress": ck.progress,
    }
    obs_scale = None if ck.obs_scale is None else torch.from_numpy(np.array(ck.obs_scale, dtype=np.float32))
    payload = {
        "format": CHECKPOINT_FORMAT,
        "meta": json.dumps(meta),
        "state_dict": {k: v.detach().cpu() for k, v in ck.state_dict.items()},
        "obs_scale": obs_scale,
    }
    return write_atomic(p, _torch_bytes(payload))


def _torch_bytes(obj: Any) -> bytes:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


# -- reading ----------------------------------------------------------------------------------------------------------
def load_checkpoint(path: str | os.PathLike[str]) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint` (a folder means its ``checkpoint.pt``) as data only.

    Raises :class:`~mpcbench.errors.CheckpointError` for a file that carries code (nothing of it runs), an old
    format-1 checkpoint (with how to convert it) or anything else that is not a format-2 checkpoint.
    """
    p = checkpoint_file(path)
    raw = _load_data(p, EXPECTED)
    if not isinstance(raw, dict):
        raise CheckpointError(f"{p}: holds a {type(raw).__name__}, not a dict; expected {EXPECTED}")
    if "resume_format" in raw:
        raise CheckpointError(
            f"{p}: a training-resume file, not a checkpoint; pass the checkpoint next to it (expected {EXPECTED})"
        )
    fmt = raw.get("format")
    if fmt == 1:
        raise CheckpointError(_old_format_message(p))
    if fmt == 2:
        raise CheckpointError(
            f"{p}: a checkpoint of the older format 2 (its env options as keyword arguments); expected {EXPECTED}. "
            f'Convert it (data only, nothing runs): python -c "from mpcbench.agents import upgrade_checkpoint; '
            f"upgrade_checkpoint('{p}', 'NEW.pt')\""
        )
    if fmt != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{p}: format {fmt!r}; expected {EXPECTED}")
    return _parse_checkpoint(p, raw)


def load_for_resume(path: str | os.PathLike[str]) -> tuple[Checkpoint, ResumeState]:
    """The checkpoint and its training-resume file (local, trusted: see the module docstring) for a resumed run."""
    p = checkpoint_file(path)
    ck = load_checkpoint(p)
    rp = resume_path(p)
    if not rp.is_file():
        raise CheckpointError(
            f"{rp}: no training-resume file next to the checkpoint {p}; a run resumes only with the state its own "
            "training wrote (the checkpoint alone is enough to evaluate)"
        )
    import torch

    raw = _load_data(rp, EXPECTED_RESUME)
    types = {
        "episode": int,
        "actions": int,
        "optimizer": dict,
        "rng_numpy": dict,
        "rng_torch": torch.Tensor,
        "envs": bytes,
    }
    if not isinstance(raw, dict) or raw.get("resume_format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{rp}: not {EXPECTED_RESUME}")
    for key, t in types.items():
        if not isinstance(raw.get(key), t):
            raise CheckpointError(f"{rp}: {key!r} missing or not a {t.__name__}; expected {EXPECTED_RESUME}")
    state = ResumeState(
        raw["episode"], raw["actions"], raw["optimizer"], raw["rng_numpy"], raw["rng_torch"], raw["envs"]
    )
    mine = (ck.progress.get("episode"), ck.progress.get("actions"))
    if (state.episode, state.actions) != mine:
        raise CheckpointError(
            f"{rp}: training state of episode {state.episode} ({state.actions} actions), but the checkpoint {p} is "
            f"of episode {mine[0]} ({mine[1]} actions): the two files were not written together"
        )
    return ck, state


def _load_data(p: Path, expected: str) -> Any:
    """``torch.load`` with ``weights_only=True``: tensors and plain values only, no code runs."""
    import torch

    if not p.is_file():
        raise FileNotFoundError(f"no checkpoint at {p}")
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise CheckpointError(_refusal(p, expected)) from None
    except Exception as e:
        raise CheckpointError(f"{p}: not readable as a torch file ({type(e).__name__}); expected {expected}") from None


def _refusal(p: Path, expected: str) -> str:
    """Why a file is refused, from the globals its pickle would import (listed without running any)."""
    found = _unsafe_globals(p)
    if found and all(g.split(".")[0] == "numpy" for g in found):
        return _old_format_message(p)
    what = f"it carries code ({', '.join(found)})" if found else "it holds objects other than tensors and plain values"
    return f"{p}: refused, {what}, and nothing of it was run; expected {expected}"


def _unsafe_globals(p: Path) -> list[str]:
    from torch import serialization

    try:
        return list(serialization.get_unsafe_globals_in_checkpoint(p))
    except Exception:  # not a zip checkpoint, or a torch without the helper: no names to give
        return []


def _old_format_message(p: Path) -> str:
    return (
        f"{p}: a checkpoint of the old format 1 (pickled numpy arrays and environments), which this version does not "
        f"load, since unpickling can run code; nothing of it was run; expected {EXPECTED}. To convert a file of your "
        f"own: python -c \"from mpcbench.agents import upgrade_checkpoint; upgrade_checkpoint('{p}', 'NEW.pt')\" "
        "(this unpickles it: only for files you trust)"
    )


def _parse_checkpoint(p: Path, raw: dict[str, Any]) -> Checkpoint:
    import torch

    def bad(what: str) -> CheckpointError:
        return CheckpointError(f"{p}: {what}; expected {EXPECTED}")

    try:
        meta = json.loads(raw["meta"]) if isinstance(raw.get("meta"), str) else None
    except json.JSONDecodeError:
        meta = None
    if not isinstance(meta, dict):
        raise bad("no JSON 'meta'")
    state_dict = raw.get("state_dict")
    if not isinstance(state_dict, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state_dict.items()
    ):
        raise bad("'state_dict' is not a dict of named tensors")
    obs_scale = raw.get("obs_scale")
    if obs_scale is not None and not isinstance(obs_scale, torch.Tensor):
        raise bad("'obs_scale' is neither a tensor nor None")
    for key, t in (("kind", str), ("config", dict), ("policy", dict), ("scenario", dict)):
        if not isinstance(meta.get(key), t):
            raise bad(f"meta {key!r} missing or not a {t.__name__}")
    for key in ("env_options", "progress", "versions"):
        if not isinstance(meta.get(key, {}), dict):
            raise bad(f"meta {key!r} is not a dict")
    try:
        env_options = EnvOptions.from_dict(meta.get("env_options", {}), where="meta 'env_options'")
    except ValueError as e:
        raise bad(str(e)) from None
    keys, activation = meta["policy"].get("keys"), meta["policy"].get("activation")
    if not isinstance(keys, list) or not keys or len(keys) % 2 or not all(k in state_dict for k in keys):
        raise bad("meta 'policy.keys' must name pairs of weights and biases in 'state_dict'")
    if activation not in ACTIVATIONS:
        raise bad(f"meta 'policy.activation' {activation!r} is not one of {', '.join(ACTIVATIONS)}")
    sc = meta["scenario"]
    try:
        trained_on = TrainedOn(str(sc["name"]), str(sc["hash"]), int(sc["n_obs"]), int(sc["n_actions"]))
    except (KeyError, TypeError, ValueError):
        raise bad("meta 'scenario' needs name, hash, n_obs and n_actions") from None
    return Checkpoint(
        kind=meta["kind"],
        config=meta["config"],
        state_dict=dict(state_dict),
        policy_keys=keys,
        activation=activation,
        obs_scale=None if obs_scale is None else obs_scale.numpy().astype(np.float32),
        scenario=trained_on,
        env_options=env_options,
        progress=meta.get("progress", {}),
        versions=meta.get("versions", {}),
    )


# -- converting older checkpoints -------------------------------------------------------------------------------------
def upgrade_checkpoint(old: str | os.PathLike[str], new: str | os.PathLike[str]) -> Path:
    """Convert a checkpoint of an older format to format 3 at ``new``; returns the new checkpoint's path. The one
    migration of the suite's checkpoints: the weights, configuration, scenario and progress carry over unchanged
    and the env options become an :class:`~mpcbench.env_options.EnvOptions`, so the converted checkpoint plays
    the same actions.

    * Format 2 (tensors and JSON, ``env_kwargs`` naming the options that were on) is read as data
      (``weights_only=True``): safe for any file.
    * Format 1 (a pickle) only for files you trust, such as your own: it is loaded with
      ``torch.load(..., weights_only=False)``, which runs whatever code the file carries.

    The training-resume state is not converted (a run resumes only from the state its own version wrote): the
    new checkpoint evaluates, and training goes on from it with a fresh run.
    """
    import torch

    p = checkpoint_file(old)
    if not p.is_file():
        raise FileNotFoundError(f"no checkpoint at {p}")
    try:
        raw = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raw = torch.load(p, map_location="cpu", weights_only=False)  # format 1: the caller vouches for this file
    fmt = raw.get("format") if isinstance(raw, dict) else None
    if fmt == 2:
        ck = _from_format_2(p, raw)
    elif fmt == 1 and "policy" in raw and "state_dict" in raw:
        ck = _from_format_1(p, raw)
    else:
        raise CheckpointError(f"{p}: not an mpcbench checkpoint of format 1 or 2 (format {fmt!r}), nothing to upgrade")
    return save_checkpoint(new, ck)


def _options_of(p: Path, env_kwargs: Any) -> EnvOptions:
    try:
        return EnvOptions.from_dict(_plain(env_kwargs or {}), where=f"{p}: env_kwargs")
    except ValueError as e:
        raise CheckpointError(str(e)) from None


def _from_format_2(p: Path, raw: dict[str, Any]) -> Checkpoint:
    meta_text = raw.get("meta")
    meta = json.loads(meta_text) if isinstance(meta_text, str) else None
    if not isinstance(meta, dict) or not isinstance(raw.get("state_dict"), dict):
        raise CheckpointError(f"{p}: format 2 without its JSON 'meta' or 'state_dict', nothing to upgrade")
    upgraded = {**raw, "format": CHECKPOINT_FORMAT, "meta": json.dumps({**meta, "env_options": {}})}
    ck = _parse_checkpoint(p, upgraded)
    ck.env_options = _options_of(p, meta.get("env_kwargs"))
    return ck


def _from_format_1(p: Path, raw: dict[str, Any]) -> Checkpoint:
    state_dict = {k: v.detach().cpu() for k, v in raw["state_dict"].items()}
    policy = [np.asarray(w) for w in raw["policy"]]
    keys = list(state_dict)[: len(policy)]  # the policy's layers lead the state_dict (ppo: actor before critic)
    if len(keys) != len(policy) or not all(
        np.array_equal(state_dict[k].numpy(), w) for k, w in zip(keys, policy, strict=True)
    ):
        raise CheckpointError(f"{p}: its policy weights are not the first entries of its state_dict")
    obs_scale = raw.get("obs_scale")
    return Checkpoint(
        kind=str(raw["kind"]),
        config=_plain(raw["config"]),
        state_dict=state_dict,
        policy_keys=keys,
        activation=str(raw.get("activation", "relu")),
        obs_scale=None if obs_scale is None else np.asarray(obs_scale, dtype=np.float32),
        scenario=TrainedOn(**_plain(raw["scenario"])),
        env_options=_options_of(p, raw.get("env_kwargs")),
        progress=_plain(raw.get("progress", {})),
    )


def _plain(x: Any) -> Any:
    """``x`` as JSON values (tuples become lists, numpy scalars and arrays Python numbers and lists)."""
    return json.loads(json.dumps(x, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
