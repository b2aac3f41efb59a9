"""Task configuration: the agents, episode limits, observations, scene and reward of a task."""

from __future__ import annotations

from dataclasses import dataclass, field

from multipick.configuration import check_choice, check_range
from multipick.rewards.config import RewardConfig
from multipick.world.config import SceneConfig

OBSERVATION_SETS = ("default", "minimal", "paper", "full")
ROLES = ("picker", "collector")


@dataclass
class TaskConfig:
    """One task; every field (nested ones included) can be overridden by name in ``make_env``."""

    name: str = "pick"
    """Task name, as ``make_env`` selects it."""
    agents: tuple[str, ...] = ("picker",)
    """The agents, each driving one arm, in order."""
    max_steps: int = 300
    """Step limit of an episode; reaching it truncates the episode."""
    observations: str = "default"
    """Observation set: 'default', 'minimal' (joints + target), 'paper' (+ obstacle centres and sizes), 'full'."""
    nearest_obstacles: int = 4
    """Obstacles in each agent's observation (M), nearest to its tool first."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    """How scenes are sampled."""
    rewards: RewardConfig = field(default_factory=RewardConfig)
    """Reward weights and thresholds."""

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        check_choice("observations", self.observations, OBSERVATION_SETS)
        check_range("max_steps", self.max_steps, 1)
        check_range("nearest_obstacles", self.nearest_obstacles, 0, 64)
        for agent in self.agents:
            check_choice("agents", agent, ROLES)
