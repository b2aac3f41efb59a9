"""Training of the constructive policy with REINFORCE and the shared POMO baseline, on the CPU.

Every step draws a batch of random instances (points uniform in the unit square, the size of
the policy's config), samples one tour from *every* start point of each instance, and lowers the
loss ``mean((L - mean_P L) · log p)``: the baseline of a tour is the mean length of the tours of
the same instance (Kwon et al., POMO), so no critic network is needed and a tour is reinforced
exactly when it is shorter than its siblings. The reward of an open-route policy leaves out the
way back. Adam, gradient norm clipped; the run stops after ``minutes`` or ``steps``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from multipick.planners.route.constructive import (
    PolicyConfig,
    RoutePolicy,
    policy_tours,
    tour_lengths,
)
from multipick.planners.route.instances import route_length


@dataclass
class TrainingConfig:
    """Settings of a training run."""

    minutes: float = 5.0
    """Wall-clock budget in minutes."""
    steps: int | None = None
    """Also stop after this many gradient steps (None: only the time budget)."""
    batch_size: int = 32
    """Instances per step (each rolled out from every start point)."""
    learning_rate: float = 1e-3
    """Adam's step size."""
    max_grad_norm: float = 1.0
    """Gradients are clipped to this norm."""
    seed: int = 0
    """Seed of the instances, the sampling and the initial weights."""
    validation_instances: int = 64
    """Fixed random instances the greedy policy is scored on now and then (0: none)."""
    validate_every: int = 50
    """Steps between two validations."""

    def validate(self) -> None:
        """Raises a one-line ``ValueError`` for a bad value."""
        if not self.minutes > 0:
            raise ValueError(f"minutes={self.minutes} must be > 0")
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"steps={self.steps} must be >= 1")
        if self.batch_size < 1 or not self.learning_rate > 0 or not self.max_grad_norm > 0:
            raise ValueError("batch_size must be >= 1, learning_rate and max_grad_norm > 0")
        if self.validation_instances < 0 or self.validate_every < 1:
            raise ValueError("validation_instances must be >= 0 and validate_every >= 1")


def train_policy(
    policy_config: PolicyConfig, config: TrainingConfig | None = None, progress=None
) -> tuple[RoutePolicy, dict]:
    """Trains a policy from scratch.

    Args:
        policy_config: The network and problem (its ``points`` and ``open``).
        config: Settings of the run (defaults: :class:`TrainingConfig`).
        progress: Called as ``progress(step, seconds, info)`` after each validation (None: silent).

    Returns:
        ``(policy, info)``: the trained policy in evaluation mode, and plain facts of the run:
        ``settings``, ``steps``, ``seconds``, ``instances`` seen, ``loss`` and ``mean_length`` per
        step (unit square), and ``validation`` (step, greedy mean length with symmetries) pairs.
    """
    config = config or TrainingConfig()
    config.validate()
    policy_config.validate()
    torch.manual_seed(config.seed)
    policy = RoutePolicy(policy_config)
    optimiser = torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
    generator = torch.Generator().manual_seed(config.seed)
    n = policy_config.points
    validation_seeds = ([config.seed, 1 << 20, k] for k in range(config.validation_instances))
    validation_set = [np.random.default_rng(seed).random((n, 2)) for seed in validation_seeds]  # (n, 2) each

    losses: list[float] = []
    lengths: list[float] = []
    validation: list[tuple[int, float]] = []
    began = time.perf_counter()
    step = 0
    while True:
        # Stop on the step budget or the time budget
        seconds = time.perf_counter() - began
        if (config.steps is not None and step >= config.steps) or seconds >= 60.0 * config.minutes:
            break

        # One batch: sample a tour from every start, each compared with its instance's mean
        policy.train()
        coords = torch.rand(config.batch_size, n, 2, generator=generator)  # (B, n, 2)
        tours, log_probs = policy.rollout(coords, greedy=False, generator=generator)  # (B, n, n), (B, n)
        length = tour_lengths(coords, tours, policy_config.open)  # (B, n)
        advantage = length - length.mean(dim=1, keepdim=True)  # (B, n) > 0: longer than its siblings
        loss = (advantage * log_probs).mean()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), config.max_grad_norm)
        optimiser.step()
        step += 1
        losses.append(loss.item())
        lengths.append(float(length.mean()))

        # Now and then: the greedy policy on the fixed validation instances
        if validation_set and step % config.validate_every == 0:
            validation.append((step, validation_length(policy, validation_set, policy_config.open)))
            if progress is not None:
                progress(step, time.perf_counter() - began, {"loss": losses[-1], "validation": validation[-1][1]})

    seconds = time.perf_counter() - began
    if validation_set and (not validation or validation[-1][0] != step):
        validation.append((step, validation_length(policy, validation_set, policy_config.open)))
    policy.eval()
    info = {
        "settings": asdict(config),
        "policy": asdict(policy_config),
        "steps": step,
        "seconds": seconds,
        "instances": step * config.batch_size,
        "threads": torch.get_num_threads(),
        "loss": losses,
        "mean_length": lengths,
        "validation": validation,
    }
    return policy, info


def validation_length(policy: RoutePolicy, instances: list[np.ndarray], open: bool) -> float:
    """Mean length of the policy's best greedy tour (every start, 8 symmetries) over unit-square instances."""
    total = 0.0
    for points in instances:
        (route,) = policy_tours(policy, points, keep=1)
        total += route_length(route, points, open)
    return total / len(instances)
