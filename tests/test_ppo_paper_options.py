"""``ppo-paper``'s convergence criterion (both readings of the paper's wording) and its initial-policy option.

The paper: "The relative performance criterion is met if 10 consecutive trajectories yield a reward that is
within 0.1% deviation concerning the previous 100 trajectories." A converged policy on a cell whose cycle
length does not divide the trajectory length R gives trajectory scores that alternate (a product more in one
trajectory than in the next), so the 'each' reading never holds for it; the 'mean' reading does.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mpcbench.agents.ppo_paper import Config, converged, convergence_deviation, make_policy

ALTERNATING = [-320.0, -340.0] * 55  # 110 scores of a converged policy, mean -330


def test_mean_reading_holds_for_alternating_scores_of_a_converged_policy() -> None:
    assert converged(ALTERNATING, Config(convergence_rule="mean"))


def test_default_criterion_stops_a_converged_policy_with_alternating_scores() -> None:
    cfg = Config()
    assert cfg.stop_on_convergence and cfg.convergence_rule == "mean"
    assert converged(ALTERNATING, cfg)  # the old reading (each score within 0.1%) never held here


def test_each_reading_never_holds_for_alternating_scores() -> None:
    cfg = Config(convergence_rule="each")
    assert not converged(ALTERNATING, cfg)
    assert convergence_deviation(ALTERNATING, cfg) == pytest.approx(10 / 330)


def test_mean_reading_does_not_hold_while_scores_still_rise() -> None:
    rising = [-1000.0 + 5 * i for i in range(110)]
    dev = convergence_deviation(rising, Config(convergence_rule="mean"))
    assert dev is not None and dev > 0.001
    assert not converged(rising, Config(convergence_rule="mean"))


def test_criterion_needs_run_plus_window_scores() -> None:
    for rule in ("each", "mean"):
        cfg = Config(convergence_rule=rule)
        assert convergence_deviation(ALTERNATING[:109], cfg) is None
        assert not converged(ALTERNATING[:109], cfg)
        assert converged([-100.0] * 110, cfg)


def test_mean_reading_tolerance_is_relative_to_the_previous_window() -> None:
    cfg = Config(convergence_rule="mean")
    assert converged([-100.0] * 100 + [-100.09] * 10, cfg)  # 0.09% off the mean of the 100 before
    assert not converged([-100.0] * 100 + [-100.11] * 10, cfg)  # 0.11%


def test_zero_output_init_starts_uniform_and_still_learns_features() -> None:
    torch.manual_seed(0)
    net = make_policy(20, 6, (80, 40), init="zero_output")
    x = torch.rand(5, 20)
    probs = torch.softmax(net(x), dim=-1)
    assert torch.allclose(probs, torch.full_like(probs, 1 / 6))
    linear = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert all(float(m.weight.abs().sum()) > 0 for m in linear[:-1])  # hidden layers keep PyTorch's init
    loss = -torch.log_softmax(net(x), dim=-1)[:, 0].mean()
    loss.backward()
    assert float(linear[-1].weight.grad.abs().sum()) > 0


def test_unknown_options_are_refused() -> None:
    with pytest.raises(ValueError, match="convergence_rule"):
        Config(convergence_rule="median")
    with pytest.raises(ValueError, match="init"):
        Config(init="zeros")


def test_default_init_is_pytorchs() -> None:
    torch.manual_seed(0)
    a = make_policy(20, 6, (80, 40))
    torch.manual_seed(0)
    b = make_policy(20, 6, (80, 40), init="default")
    assert all(
        np.array_equal(p.detach().numpy(), q.detach().numpy())
        for p, q in zip(a.parameters(), b.parameters(), strict=True)
    )
    assert float(next(reversed(list(a.parameters()))).abs().sum()) > 0
