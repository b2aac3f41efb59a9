"""The reward factor: one over the running spread of the discounted return, held for a rollout."""

import math

import pytest
import torch

from multipick.training.return_scale import EPSILON, ReturnScale


def _play(scale: ReturnScale, rewards: torch.Tensor, dones: torch.Tensor) -> torch.Tensor:
    """Feeds ``(steps, rows)`` rewards and dones; returns the ``(steps, rows)`` scaled rewards."""
    return torch.stack([scale(r, d) for r, d in zip(rewards, dones)])


def _discounted(rewards: torch.Tensor, dones: torch.Tensor, gamma: float) -> torch.Tensor:
    """The ``(steps, rows)`` discounted returns so far, each episode's from its first step, by hand."""
    out, running = [], torch.zeros(rewards.shape[1], dtype=torch.float64)
    for r, d in zip(rewards.double(), dones):
        running = running * gamma + r
        out.append(running.clone())
        running[d] = 0.0
    return torch.stack(out)


def test_the_factor_holds_for_a_rollout_and_then_follows_the_returns():
    torch.manual_seed(0)
    rewards, dones = torch.randn(20, 6) * 30.0, torch.rand(20, 6) < 0.1
    scale = ReturnScale(rows=6, gamma=0.9, device="cpu")
    assert torch.equal(_play(scale, rewards, dones), rewards)  # nothing counted before the first rollout
    factor = scale.update()
    returns = _discounted(rewards, dones, 0.9).flatten()
    assert factor == pytest.approx(1.0 / (returns.var(unbiased=False).sqrt().item() + EPSILON), rel=1e-6)
    assert factor < 0.2  # returns spread over tens
    assert torch.allclose(_play(scale, rewards[:3], dones[:3]), rewards[:3] * factor)


def test_rollouts_merge_as_one_batch_and_an_episode_end_restarts_its_return():
    # the rows' returns run on from one rollout into the next, as episodes do
    torch.manual_seed(1)
    rewards, dones = torch.rand(30, 4) * 5.0, torch.rand(30, 4) < 0.2
    merged = ReturnScale(rows=4, gamma=0.95, device="cpu")
    _play(merged, rewards[:10], dones[:10])
    merged.update()
    _play(merged, rewards[10:], dones[10:])
    merged.update()
    returns = _discounted(rewards, dones, 0.95).flatten()
    statistics = merged.statistics
    assert int(statistics.count) == returns.numel()
    assert statistics.mean.item() == pytest.approx(returns.mean().item(), rel=1e-6)  # the rows' returns run in float32
    assert statistics._var.item() == pytest.approx(returns.var(unbiased=False).item(), rel=1e-5)


def test_returns_that_never_vary_give_a_finite_factor_and_the_state_round_trips():
    scale = ReturnScale(rows=3, gamma=0.99, device="cpu")
    _play(scale, torch.zeros(5, 3), torch.zeros(5, 3, dtype=torch.bool))
    assert math.isfinite(scale.update())
    other = ReturnScale(rows=3, gamma=0.99, device="cpu")
    other.restore(scale.state())
    assert other.factor == scale.factor and other.state().keys() == scale.state().keys()
    assert all(torch.equal(other.state()[name], value) for name, value in scale.state().items())
