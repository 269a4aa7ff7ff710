"""Several seeds' networks as one: stacked weights, one batched call per layer for all seeds.

A PPO update of the suite's small networks (64 x 64 MLPs) costs per call, not per multiply: S seeds' networks
evaluated as one batched matmul cost about what one costs. :func:`stack_modules` turns S networks of the same
shape (each initialised as a single seed's would be) into one module of the same structure whose every
``nn.Linear`` is a :class:`StackedLinear`: weight ``(S, out, in)``, inputs and outputs with a leading seed
dimension. The module's own code runs unchanged if it indexes dimensions from the end.

Each seed computes exactly what it would compute alone (checked bit for bit by tests/test_batched.py):
with S = 1 a :class:`StackedLinear` is ``F.linear`` of that seed's weights, today's single-network call; with
S > 1 it is one ``baddbmm`` with a backward written as ``nn.Linear``'s (``grad @ W``, ``grad^T @ x``,
``grad.sum``), which rounds as the per-seed matrix products do. MKL rounds thin products (few rows, few outputs)
by their operands' alignment (measured: 16-byte aligned operands round as freshly allocated ones), so where a
seed's matrices would not start on a 16-byte boundary in the batch, or the layer is a matrix-vector product (one
output) or has fewer than 16 rows per seed, it calls ``F.linear`` per seed, on an aligned copy of the seed's rows,
as the seed alone calls it. Bit-identity
between a seed in a batch and the seed alone is checked on the machine the tests run on; the single-seed path is
today's arithmetic on any machine.
Adam is element-wise, and :func:`clip_grad_norm_per_seed` clips each seed's gradients by its own global norm,
as ``torch.nn.utils.clip_grad_norm_`` does for one network.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = [
    "StackedLinear",
    "call_seed",
    "clip_grad_norm_per_seed",
    "keep_seeds",
    "load_seed_state",
    "seed_state",
    "generator_now",
    "stack_modules",
]

# F.linear per seed below this many rows per seed or outputs (a single output is a matrix-vector product in
# F.linear, a matrix product in a batch), or where a seed's matrices in the batch would not start on a 16-byte
# boundary (sizes a multiple of 4 floats): MKL's kernels round thin products by their operands' alignment
_FEW_ROWS = 16
_NARROW = 2
_ALIGN = 4


class _BatchedLinear(torch.autograd.Function):
    """``x @ W^T + b`` for every seed at once; the backward mirrors ``nn.Linear``'s matrix products."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        ctx.save_for_backward(x, w)
        return torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> tuple[torch.Tensor | None, ...]:  # type: ignore[override]
        x, w = ctx.saved_tensors
        gx = torch.bmm(g, w) if ctx.needs_input_grad[0] else None
        gw = torch.bmm(g.transpose(1, 2), x) if ctx.needs_input_grad[1] else None
        gb = g.sum(1) if ctx.needs_input_grad[2] else None
        return gx, gw, gb


class StackedLinear(nn.Module):
    """S linear layers of the same shape, one per seed: ``weight (S, out, in)``, ``bias (S, out)``; maps
    ``(S, ..., in)`` to ``(S, ..., out)``, seed ``s``'s rows by seed ``s``'s layer."""

    def __init__(self, layers: Sequence[nn.Linear]) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.stack([layer.weight.detach() for layer in layers]).clone())
        self.bias = nn.Parameter(torch.stack([layer.bias.detach() for layer in layers]).clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w, b = self.weight, self.bias
        S, n_out = w.shape[0], w.shape[1]
        if S == 1:
            return F.linear(x[0], w[0], b[0]).unsqueeze(0)
        lead = x.shape[1:-1]
        rows, n_in = math.prod(lead), x.shape[-1]
        # one batched product only where every seed's matrices start 16-byte aligned and the product is a matrix
        # product for each seed alone too; else F.linear per seed on aligned rows
        aligned = (rows * n_in) % _ALIGN == 0 and (rows * n_out) % _ALIGN == 0 and (n_out * n_in) % _ALIGN == 0
        if n_out < _NARROW or rows < _FEW_ROWS or not aligned or x.data_ptr() % 16:
            return torch.stack([F.linear(_aligned(x[s]), w[s], b[s]) for s in range(S)])
        y = _BatchedLinear.apply(x.reshape(S, rows, n_in), w, b)
        return y.reshape(S, *lead, n_out)

    def extra_repr(self) -> str:
        S, n_out, n_in = self.weight.shape
        return f"seeds={S}, in_features={n_in}, out_features={n_out}"


def _aligned(x: torch.Tensor) -> torch.Tensor:
    """``x``, copied when it does not start on a 64-byte boundary: MKL's small matrix-vector kernels round by the
    input's alignment, and a seed trained alone passes a freshly allocated (aligned) tensor."""
    return x if x.data_ptr() % 64 == 0 else x.clone()


def stack_modules(nets: Sequence[nn.Module]) -> nn.Module:
    """One module of ``nets[0]``'s structure whose ``nn.Linear`` layers hold all ``nets``' weights, stacked."""
    stacked = copy.deepcopy(nets[0])
    for name, module in list(stacked.named_modules()):
        if isinstance(module, nn.Linear):
            parent_name, _, attr = name.rpartition(".")
            parent = stacked.get_submodule(parent_name) if parent_name else stacked
            setattr(parent, attr, StackedLinear([net.get_submodule(name) for net in nets]))  # type: ignore[misc]
    return stacked


def seed_state(stacked: nn.Module, s: int) -> dict[str, torch.Tensor]:
    """Seed ``s``'s weights, named as in its own network's ``state_dict`` (``actor.0.weight``, ...)."""
    return {k: v[s].detach().clone() for k, v in stacked.state_dict().items()}


def load_seed_state(stacked: nn.Module, s: int, state: dict[str, torch.Tensor]) -> None:
    """Put one seed's ``state_dict`` (as :func:`seed_state` gives it) into slot ``s``."""
    own = stacked.state_dict()
    if set(own) != set(state):
        raise ValueError(f"weights {sorted(set(state) ^ set(own))} do not fit the network")
    with torch.no_grad():
        for k, v in own.items():
            v[s].copy_(state[k])


def keep_seeds(stacked: nn.Module, optimizer: torch.optim.Optimizer, keep: Sequence[int]) -> None:
    """Keep only the seeds ``keep`` (in that order) of the stacked weights and of the optimizer's state: new
    parameters (autograd keeps a parameter's shape), the optimizer's groups and state moved over to them."""
    idx = torch.tensor(list(keep), dtype=torch.long)
    moved: dict[int, nn.Parameter] = {}
    for module in stacked.modules():
        for name, old in list(module.named_parameters(recurse=False)):
            new = nn.Parameter(old.detach().index_select(0, idx).clone())
            setattr(module, name, new)
            state = optimizer.state.pop(old, None)
            if state:
                optimizer.state[new] = {
                    k: v.index_select(0, idx) if isinstance(v, torch.Tensor) and v.dim() > 0 else v
                    for k, v in state.items()
                }
            moved[id(old)] = new
    for group in optimizer.param_groups:
        group["params"] = [moved.get(id(p), p) for p in group["params"]]


def clip_grad_norm_per_seed(params: Sequence[torch.Tensor], max_norm: float) -> torch.Tensor:
    """``torch.nn.utils.clip_grad_norm_`` for each seed on its own (the leading dimension of every parameter):
    each seed's gradients scaled by ``min(1, max_norm / (its global norm + 1e-6))``; returns the seeds' norms."""
    grads = [p.grad for p in params if p.grad is not None]
    S = grads[0].shape[0]
    # (S, P), each seed's row contiguous: reduced as torch reduces one network's norms (a strided column would not be)
    norms = torch.stack([torch.linalg.vector_norm(g.reshape(S, -1), 2.0, dim=1) for g in grads], dim=1)
    total = torch.linalg.vector_norm(norms, 2.0, dim=1)
    coef = torch.clamp(max_norm / (total + 1e-6), max=1.0)
    for g in grads:
        g.mul_(coef.view(S, *([1] * (g.dim() - 1))))
    return total


def generator_now() -> torch.Generator:
    """A torch generator in the global one's present state. Called right after a seed's network is built under
    ``torch.manual_seed(seed)``, it continues that seed's stream (its minibatch permutations), as the global
    generator did when one seed was trained per process."""
    g = torch.Generator()
    g.set_state(torch.get_rng_state())
    return g


def call_seed(stacked: nn.Module, j: int, *args: torch.Tensor) -> Any:
    """``stacked``'s forward for seed ``j`` alone on ``args`` (no seed dimension): seed ``j``'s own network's call,
    for inputs whose row count differs between seeds (the final observations of truncations)."""
    params = {name: p[j : j + 1] for name, p in stacked.named_parameters()}
    out = torch.func.functional_call(stacked, params, tuple(a.unsqueeze(0) for a in args))
    return tuple(o[0] for o in out) if isinstance(out, tuple) else out[0]
