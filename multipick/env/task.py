"""What a task decides: its arms, each agent's target, and when an episode succeeds."""

from __future__ import annotations

import torch

from multipick.env.config import TaskConfig
from multipick.robot.arm import Arm
from multipick.world.world import World


class Task:
    """A task on the batched world; subclasses in ``tasks/`` change the arms, targets and phases.

    The base behaviour is the ``pick`` task: one agent drives the picker's cutter to the bunch's
    stem cutting point; reaching it within ``tol`` ends the episode with success.

    Args:
        config: The task's configuration.
    """

    config_class = TaskConfig

    def __init__(self, config: TaskConfig):
        self.config = config

    def make_arms(self) -> list[Arm]:
        """One arm per agent (the paper's arm at the platform origin)."""
        return [Arm.paper() for _ in self.config.agents]

    def targets(self, world: World) -> torch.Tensor:
        """Each agent's current target, ``(B, A, 3)``."""
        return world.stem_point.unsqueeze(1).expand(-1, world.num_arms, -1)

    def phase(self, world: World) -> torch.Tensor:
        """Each agent's phase index (see ``observations.PHASES``), ``(B, A)``."""
        return torch.zeros(world.num_worlds, world.num_arms, dtype=torch.int64, device=world.device)

    def advance(self, world: World, reached: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """Updates the task's state after a step.

        Args:
            world: The world, after the move.
            reached: Whether each agent is within ``tol`` of its target, ``(B, A)``.

        Returns:
            ``(success, target_changed, team)``: ``(B,)`` bool — the episode's goal is met;
            ``(B, A)`` bool — the agent's target changed (its ``D_min`` and ``D_s0`` restart), or
            None when no target changes within an episode (as in ``pick``); ``(B, A)`` team reward.
        """
        success = reached.all(dim=-1)
        return success, None, torch.zeros(reached.shape, device=world.device)

    def reset_idx(self, world: World, env_ids: torch.Tensor) -> None:
        """Resets the task's own state of the given worlds (the world has already been reset)."""
