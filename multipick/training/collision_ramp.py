"""A ramp on the collision reward: a contact costs a share of ``k_obs`` at first, all of it later.

With the full ``k_obs`` from the first iteration, two arms that have not yet learned to reach
touch an obstacle on most of their ways to a target, and keeping still pays better than reaching:
a ``dual`` run can spend many minutes with both arms still before it learns to reach. Here a
contact pays ``start`` × ``k_obs`` at iteration 0, rising linearly to the full ``k_obs`` after
``iterations`` iterations; a move blocked by ``block_contacts`` pays the same share of its cost.
Every contact not blocked still ends the episode (the obstacles are solid and seen
throughout, unlike the obstacle curriculum), and the validation scenes, scored by success alone,
never see the ramp. The ramp is counted in the run's iterations, so a resumed run goes on with it
and every worker applies the same share.
"""

from __future__ import annotations

from dataclasses import dataclass

from multipick.configuration import check_range


@dataclass
class CollisionRamp:
    """The share of the collision reward ``k_obs`` a training contact pays, iteration by iteration."""

    start: float
    """Share at iteration 0, in [0, 1]."""
    iterations: int
    """Iterations over which the share rises linearly to 1."""

    def __post_init__(self):
        check_range("collision_ramp_start", self.start, 0.0, 1.0)
        check_range("collision_ramp_iterations", self.iterations, 1)

    def at(self, iteration: int) -> float:
        """The share at ``iteration`` (iterations done so far in the run)."""
        done = min(max(iteration / self.iterations, 0.0), 1.0)
        return self.start + done * (1.0 - self.start)
