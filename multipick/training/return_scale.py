"""Rewards scaled by the spread of the discounted return, so that the critic fits values near one.

``dual`` charges 20 for a blocked move and 50 for a collision against a few tenths a step for the
rest: its returns spread over tens, the critic's value loss stands in the hundreds, and PPO's value
clip (``clip_param``, 0.2 in the rewards' own units) lets a value move only a small part of that
spread per update. Divided by the running standard deviation of every row's discounted return (the
reward scaling of Stable-Baselines3's ``VecNormalize``), the values the critic fits spread about
one and the clip acts where it was meant to. One positive factor on every reward ranks every
policy as before, and PPO normalises the advantages anyway: only the critic's targets change.

The factor holds for a whole rollout (its rewards and the critic's values in one unit) and is
updated after it from every worker's returns, so the workers scale alike: the running statistics are
the project's observation normaliser's (``FusedNormalization``, all workers' batches together). A
checkpoint keeps them, so a resumed run goes on with its factor. The logged rewards stay in the
task's units.
"""

from __future__ import annotations

import torch

from multipick.training.normalization import FusedNormalization

EPSILON = 1e-4
"""Added to the standard deviation before dividing by it: at most 10⁴ for returns that never vary."""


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
        self.rollout: list[torch.Tensor] = []  # this rollout's returns, a (rows,) tensor per step
        self.statistics = FusedNormalization(shape=[], eps=EPSILON).to(device)
        """Running mean and variance of the returns counted so far, over every worker."""

    @property
    def factor(self) -> float:
        """The factor this rollout's rewards get: 1 before the first rollout has been counted."""
        if int(self.statistics.count) == 0:
            return 1.0
        return 1.0 / float(self.statistics._std + self.statistics.eps)

    # ------------------------------------------------------------------ per step
    def __call__(self, rewards: torch.Tensor, dones: torch.Tensor) -> torch.Tensor:
        """Counts this step's returns and gives the rewards times this rollout's factor.

        Args:
            rewards: ``(rows,)`` rewards of the step, in the task's units.
            dones: ``(rows,)`` whether each row's episode ended with this step.
        """
        self.returns.mul_(self.gamma).add_(rewards)
        self.rollout.append(self.returns.clone())
        self.returns.masked_fill_(dones.bool().reshape(self.returns.shape), 0.0)
        return rewards * self.factor

    # ------------------------------------------------------------------ per rollout
    def update(self) -> float:
        """Folds this rollout's returns (every worker's, in a distributed run) into the statistics; returns the next rollout's factor."""
        if self.rollout:
            self.statistics.update(torch.cat(self.rollout))
            self.rollout.clear()
        return self.factor

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict:
        """The statistics, as a checkpoint keeps them."""
        return {name: value.cpu() for name, value in self.statistics.state_dict().items()}

    def restore(self, state: dict) -> None:
        """Goes on from ``state()`` of an earlier run (the rows' returns start again at zero)."""
        self.statistics.load_state_dict(state)
