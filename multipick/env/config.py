"""Task configuration: the agents, episode limits, observations, scene and reward of a task."""

from __future__ import annotations

from dataclasses import dataclass, field

from multipick.configuration import check_choice, check_range
from multipick.rewards.config import RewardConfig
from multipick.world.config import SceneConfig

OBSERVATION_SETS = ("default", "minimal", "paper", "full")
DONE_TARGETS = ("home", "stay")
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
    link_offsets: bool = False
    """Add to each listed obstacle, per link, the vector from the link's closest point to the obstacle's nearest point ('default' and 'full' sets)."""
    near_gaps: bool = False
    """Add to each listed obstacle its link gaps' last 5 cm magnified: gap / 0.05 clipped to [-1, 1] ('default' and 'full' sets)."""
    bunch_gaps: bool = False
    """Add to each listed obstacle the gap of the bunch the collector carries (the collector's rows; 1 when it carries none, and for the picker) ('default' and 'full' sets)."""
    picker_base: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Where the picker's base (joint 1) sits on the platform (m); the world frame's origin by default."""
    picker_base_yaw_deg: float = 0.0
    """Heading of the picker's base about the vertical (deg); 0 faces +x, toward the vine."""
    collector_base: tuple[float, float, float] = (0.0, -0.35, 0.0)
    """Where the collector's base sits on the platform (m): beside the picker, on the box's side."""
    collector_base_yaw_deg: float = 0.0
    """Heading of the collector's base about the vertical (deg)."""
    picker_start_deg: tuple[float, ...] = (0.0, -60.0, 120.0, 0.0)
    """The picker's home pose, where each episode starts (deg per joint)."""
    collector_start_deg: tuple[float, ...] = (-90.0, -60.0, 120.0, 0.0)
    """The collector's home pose (deg per joint): turned toward the box, out of the picker's way."""
    done_target: str = "home"
    """Where an agent with nothing left to do goes: 'home' (its home tool point) or 'stay' (it holds its tool where its work ended: the picker at its last cut, the collector at its last placement)."""
    cut_requires_hold: bool = True
    """The picker cuts only while the collector holds the bunch; when False it cuts alone and an unheld bunch drops (k_drop)."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    """How scenes are sampled."""
    rewards: RewardConfig = field(default_factory=RewardConfig)
    """Reward weights and thresholds."""

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        check_choice("observations", self.observations, OBSERVATION_SETS)
        check_choice("done_target", self.done_target, DONE_TARGETS)
        check_range("max_steps", self.max_steps, 1)
        check_range("nearest_obstacles", self.nearest_obstacles, 0, 64)
        for option in ("link_offsets", "near_gaps", "bunch_gaps"):
            if getattr(self, option) and self.observations in ("minimal", "paper"):
                raise ValueError(f"{option}=True needs the 'default' or 'full' observation set, not {self.observations!r}")
        for agent in self.agents:
            check_choice("agents", agent, ROLES)
        if len(set(self.agents)) != len(self.agents) or not self.agents:
            raise ValueError(f"agents={self.agents!r} must name one to two distinct roles from {ROLES!r}")
