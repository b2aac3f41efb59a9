"""Task ``pick``: the picker drives its cutter from the start pose to the stem cutting point.

Success: the tool point within ``tol`` of the stem, no collision, inside the step limit (300 by
default). The paper's 95.5 % picking success is measured on this task.
"""

from __future__ import annotations

from dataclasses import dataclass

from multipick.env.config import TaskConfig
from multipick.env.task import Task


@dataclass
class PickConfig(TaskConfig):
    """The ``pick`` task: one agent, the paper's arm, one bunch, obstacles near the path."""

    name: str = "pick"
    """Task name."""
    agents: tuple[str, ...] = ("picker",)
    """The picker alone."""


class PickTask(Task):
    """One arm reaching a stem among obstacles: the task machine without a collector."""

    config_class = PickConfig
    training_defaults = {"max_std": 1.0, "final_std": 0.4, "std_decay_iterations": 200, "replay_failed": 3}
    """Action noise bounded at 1 and annealed to 0.4 over 200 iterations: with the entropy bonus alone
    the learned std climbs past 1 after the policy's best (about iteration 100) and the deterministic
    policy gets worse (98.9 % on validation scenes at best, 95.5 % at the end of 15 minutes). A failed
    scene comes back up to 3 times: the few scenes the policy still fails (about 1 %) get more of the
    training (see docs/measured.md)."""
