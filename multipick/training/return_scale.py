"""Rewards scaled by the spread of the discounted return, so that the critic fits values near one.

``dual`` charges 20 for a blocked move and 50 for a collision against a few tenths a step for the
rest: its returns spread over tens, the critic's value loss stands in the hundreds, and PPO's value
clip (``clip_param``, 0.2 in the rewards' own units) lets a value move only a small part of that
spread per update. Divided by the running standard deviation of every row's discounted return (the
reward scaling of Stable-Baselines3's ``VecNormalize``), the values the critic fits spread about
one and the clip acts where it was meant to. One positive factor on every reward ranks every
policy as before, and PPO normalises the advantages anyway: only the critic's targets change.

The factor holds for a whole rollout (its rewards and the critic's values in one unit) and is
updated after it from every worker's returns, so the workers scale alike; a checkpoint keeps the
statistics, so a resumed run goes on with its factor. The logged rewards stay in the task's units.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

EPSILON = 1e-8
"""Added to the variance before its square root (no division by zero for returns that never vary)."""


class ReturnScale:
    """The factor on the rewards PPO learns from: one over the running standard deviation of the discounted return.

    Args:
        rows: Agent rows of this worker's environment.
        gamma: PPO's discount factor, the one the returns are discounted with.
        device: Device of the environment's rewards.
    """

    def __init__(self, rows: int, gamma: float, device: str | torch.device):
        self.gamma = gamma
        self.returns = torch.zeros(rows, device=device)  # (rows,): each row's discounted return so far this episode
        self.rollout = torch.zeros(3, dtype=torch.float64, device=device)  # count, sum, sum of squares of this rollout's returns
        self.count = 0.0
        self.mean = 0.0
        self.var = 1.0
        self.factor = 1.0
        """The factor this rollout's rewards get (1 before the first rollout has been counted)."""

    # ------------------------------------------------------------------ per step
    def __call__(self, rewards: torch.Tensor, dones: torch.Tensor) -> torch.Tensor:
        """Counts this step's returns and gives the rewards times this rollout's factor.

        Args:
            rewards: ``(rows,)`` rewards of the step, in the task's units.
            dones: ``(rows,)`` whether each row's episode ended with this step.
        """
        self.returns.mul_(self.gamma).add_(rewards)
        counted = self.returns.double()
        self.rollout += torch.stack([counted.new_tensor(counted.numel()), counted.sum(), counted.square().sum()])
        self.returns.masked_fill_(dones.bool().reshape(self.returns.shape), 0.0)
        return rewards * self.factor

    # ------------------------------------------------------------------ per rollout
    def update(self, total: Callable[[torch.Tensor], torch.Tensor] = lambda moments: moments) -> float:
        """Merges this rollout's returns (summed over the workers by ``total``) into the statistics.

        Args:
            total: Sums a tensor over the workers (``Workers.sum``); the identity for one worker.

        Returns:
            The factor of the next rollout.
        """
        count, summed, squares = (float(v) for v in total(self.rollout))
        self.rollout.zero_()
        if count > 0:
            mean = summed / count
            var = max(squares / count - mean * mean, 0.0)
            merged = self.count + count  # Chan's parallel update of the running mean and variance
            delta = mean - self.mean
            self.var = (self.var * self.count + var * count + delta * delta * self.count * count / merged) / merged
            self.mean += delta * count / merged
            self.count = merged
            self.factor = 1.0 / math.sqrt(self.var + EPSILON)
        return self.factor

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict:
        """The statistics, as a checkpoint keeps them."""
        return {"count": self.count, "mean": self.mean, "var": self.var, "factor": self.factor}

    def restore(self, state: dict) -> None:
        """Goes on from ``state()`` of an earlier run (the rows' returns start again at zero)."""
        self.count, self.mean, self.var = float(state["count"]), float(state["mean"]), float(state["var"])
        self.factor = float(state["factor"])
