"""Task ``collect``: the collector carries a cut bunch from its picking pose to the bunch's cell.

Each episode starts with the collector's gripper at a bunch's hold point, holding the bunch; the
target is the placement point of the bunch's cell in the grid collection box. Success: the gripper
within ``tol`` of that point, no collision (the hanging bunch collides too), inside the step limit.
"""

from __future__ import annotations

from dataclasses import dataclass

from multipick.env.config import TaskConfig
from multipick.env.task import Task


@dataclass
class CollectConfig(TaskConfig):
    """The ``collect`` task: the collector alone, one bunch, from its picking pose to its cell."""

    name: str = "collect"
    """Task name."""
    agents: tuple[str, ...] = ("collector",)
    """The collector alone."""


class CollectTask(Task):
    """One arm carrying a bunch to the box: the task machine without a picker, starting in the gripper."""

    config_class = CollectConfig
    start_holding = True

    def __init__(self, config: CollectConfig):
        if config.scene.num_bunches != 1:
            raise ValueError(f"num_bunches={config.scene.num_bunches!r} is not allowed in collect; allowed: 1 (one bunch per episode)")
        if "collector" not in config.agents or "picker" in config.agents:
            raise ValueError(f"agents={config.agents!r} is not allowed in collect; allowed: ('collector',)")
        super().__init__(config)
