"""A running average of the actor's weights: the policy a run validates, keeps and hands on."""

from __future__ import annotations

import copy

import torch
from torch import nn


class PolicyAverage:
    """An exponential moving average of the actor's parameters over the run's updates.

    On a plateau PPO's updates move the policy back and forth: from one checkpoint to the next,
    ten iterations apart, the deterministic ``dual`` policy's success on the validation scenes
    swings by several points. The average of the weights over the last updates sits between those
    swings and plays better than the checkpoints it averages (see the README's *Training*).

    After every update each parameter of the average moves ``1 − decay`` of the way to the actor's;
    the buffers (the observation normaliser's statistics) are the actor's own. The average is an
    eager copy of the actor made before any network is compiled; it is never trained.

    Args:
        actor: The training actor (an rsl-rl model), still uncompiled.
        decay: Share of the average kept at each update, in [0, 1).
    """

    def __init__(self, actor: nn.Module, decay: float):
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"average_decay={decay!r} is out of range; allowed: >= 0.0 and < 1.0")
        self.decay = decay
        self.model = copy.deepcopy(actor).eval()
        self.model.requires_grad_(False)

    @torch.no_grad()
    def update(self, actor: nn.Module) -> None:
        """Moves the average ``1 − decay`` of the way to ``actor``'s parameters and takes its buffers."""
        for average, live in zip(self.model.parameters(), actor.parameters(), strict=True):
            average.lerp_(live.detach(), 1.0 - self.decay)
        for average, live in zip(self.model.buffers(), actor.buffers(), strict=True):  # the normaliser's statistics
            average.copy_(live)

    @torch.no_grad()
    def restart(self, actor: nn.Module) -> None:
        """The average becomes ``actor`` itself (a run resumed from a checkpoint without one)."""
        self.model.load_state_dict(actor.state_dict())

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The averaged actor's state dict, as ``actor.state_dict()`` names it."""
        return self.model.state_dict()

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restores an average saved by :meth:`state_dict`."""
        self.model.load_state_dict(state)
