"""A curriculum on the obstacles: few obstacle slots are solid at first, more as the episodes succeed.

With every obstacle from the first iteration, two arms that have not yet learned to reach collide
on most episodes; a run can spend many minutes learning to keep still before it learns to reach.
Here only the first ``limit`` obstacle slots of a training episode are solid (see
``World.limit_obstacles``): the other obstacles are in the scene and in the observations as usual,
but touching them is no collision. Each time the training success rate reaches ``success``, the
limit rises by one slot, until every obstacle is solid again. The observations never change their
make-up, so the normaliser's statistics of the obstacle features are learned from the start (with
the obstacles removed instead, their spread would be learned as zero and the first obstacles would
reach the policy as inputs near 100). The validation scenes are always fully solid, so the
checkpoint kept as best is judged on the task itself.

A rise waits until every episode under way has started since the previous one (``hold``
iterations), so the success that raises it is measured on episodes with the current limit. Every
worker sees the same summed success rate, so the workers raise their limits together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from multipick.configuration import check_range


@dataclass
class ObstacleCurriculum:
    """The solid obstacle slots of the episodes a training run starts, iteration by iteration."""

    full: int
    """The task's obstacle slots (``num_obstacles``): the limit never goes past it."""
    limit: int
    """Obstacle slots solid in the training episodes that start now."""
    success: float
    """Training success rate at which the limit rises by one slot."""
    hold: int
    """Iterations after a rise (or the start) before the next rise: an episode's longest span."""
    since: int = 0
    """Iterations since the last rise (or the start)."""

    @classmethod
    def for_episodes(cls, full: int, start: int, success: float, max_steps: int, steps_per_iteration: int):
        """A curriculum from ``start`` slots whose hold covers an episode of ``max_steps`` steps.

        Raises:
            ValueError: for a start outside [0, full] or a success rate outside (0, 1].
        """
        check_range("curriculum_obstacles", start, 0, full)  # at most the task's num_obstacles
        check_range("curriculum_success", success, 0.0, 1.0, open_low=True)
        return cls(full=full, limit=start, success=success, hold=math.ceil(max_steps / steps_per_iteration))

    @property
    def done(self) -> bool:
        """Whether training episodes hold every obstacle again."""
        return self.limit >= self.full

    def update(self, success_rate: float) -> bool:
        """Counts one iteration whose episodes succeeded at ``success_rate`` (NaN: none ended);
        returns whether the limit rose."""
        self.since += 1
        if self.done or self.since < self.hold or not success_rate >= self.success:
            return False
        self.limit += 1
        self.since = 0
        return True

    def state(self) -> dict:
        """What a checkpoint records, so that a resumed run goes on where this one was."""
        return {"limit": self.limit, "since": self.since}

    def restore(self, state: dict) -> None:
        """Goes on from a checkpoint's :meth:`state`."""
        self.limit = min(int(state["limit"]), self.full)
        self.since = int(state["since"])
