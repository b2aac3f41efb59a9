"""One arm's configuration space in one world, under the environment's own collision model.

The planners (RRT-Connect, the potential field) ask the same questions the environment answers
after every move: do the arm's link capsules touch an obstacle, the deck, the collection box or
the other arm where it stands, and does a carried bunch (hanging from the collector's gripper)
touch any of them or the picker? Distances come from the same functions (``capsule_obb_distance``,
``fixture_gap``, ``capsule_capsule_distance``), so a path the planner accepts is a path the
environment accepts. Segments are checked at exactly the configurations the environment visits
when a path is followed with straight steps of at most one action (see :func:`segment_points`).
"""

from __future__ import annotations

import torch

from multipick.geometry.distance import capsule_capsule_distance, capsule_obb_distance
from multipick.world.scene import capsule_fixture_gap, fixture_gap
from multipick.world.world import CLEARANCE_SLACK, World

# Gap every checked configuration keeps (m): the float rounding of a followed path is far below it.
PLANNING_MARGIN = 0.002
# The least gap that still covers that rounding (m), the world's own allowance for it: for a start
# that stands inside PLANNING_MARGIN.
ROUNDING_MARGIN = CLEARANCE_SLACK


class ArmSpace:
    """Collision checks of arm ``arm_index`` in world ``world_index``; the other arms stand still.

    Args:
        world: The batched world (its state at construction is used: obstacles, other arms).
        world_index: Which world.
        arm_index: Which arm moves.
        avoid_flexible: Whether flexible obstacles count as obstacles (rigid avoidance); when
            False (flexible avoidance) the arm may push through them, as flexible mode allows.
        margin: Smallest gap a free configuration keeps (m).
        around_other_arms: Whether the other arms, where they stand, count as obstacles.
    """

    def __init__(
        self, world: World, world_index: int, arm_index: int, avoid_flexible: bool = True, margin: float = PLANNING_MARGIN,
        around_other_arms: bool = True,
    ):  # fmt: skip
        self.world = world
        self.arm = world.arms[arm_index]
        self.arm_index = arm_index
        self.margin = margin
        self.step = world.action_step
        self.lower = world.joint_lower[arm_index]  # (n,)
        self.upper = world.joint_upper[arm_index]  # (n,)
        o = world.obstacles
        counted = o.present[world_index].clone()
        if world.scene.flexible and not avoid_flexible:
            counted &= ~o.flexible[world_index]
        self.centre = o.centre[world_index, counted]  # (K', 3) the obstacles that count
        self.rotation = o.rotation[world_index, counted]  # (K', 3, 3)
        self.half_extents = o.half_extents[world_index, counted]  # (K', 3)
        self.radii = world.link_radii[arm_index]  # (L,)
        others = [i for i in range(world.num_arms) if i != arm_index and around_other_arms]
        self.other_capsules = world.link_capsules[world_index, others]  # (A', L, 2, 3) where they stand
        self.other_radii = world.link_radii[others]  # (A', L)
        self.box = world.box
        # A carried bunch hangs from the collector's gripper: it moves with the collector, and it
        # stands in the other arms' way, as in the world's own contact test
        carrying = world.collector is not None and bool(world.carrying[world_index])
        self.bunch_radius = world.scene.bunch_radius
        self.carries_bunch = carrying and arm_index == world.collector
        self.other_bunch = None  # (2, 3) the bunch another arm carries, where it hangs
        if carrying and arm_index != world.collector and around_other_arms:
            self.other_bunch = world.bunch_capsule(world.joint_points[world_index, world.collector, -1][None])[0]

    # ------------------------------------------------------------------ clearance
    def clearance(self, q: torch.Tensor) -> torch.Tensor:
        """Smallest gap between the arm in configurations ``q`` ``(m, n)`` and everything it may not touch, ``(m,)``.

        Differentiable in ``q`` (the distance functions give exact gradients).
        """
        points = self.arm.joint_positions(q)  # (m, n + 1, 3)
        capsules = self.arm.link_segments(q, points)  # (m, L, 2, 3)
        gap = fixture_gap(capsules, self.radii, self.world.scene, self.box)  # (m,)
        if self.centre.shape[0]:
            obstacle_gap = self.obstacle_gaps(capsules)  # (m, L, K')
            gap = torch.minimum(gap, obstacle_gap.flatten(1).amin(dim=-1))
        for other in range(self.other_capsules.shape[0]):
            arm_gap = self.arm_gaps(capsules, self.other_capsules[other, None], self.other_radii[other])  # (m, 1)
            gap = torch.minimum(gap, arm_gap[:, 0])
        if self.other_bunch is not None:
            bunch_gap = capsule_capsule_distance(
                capsules[..., 0, :], capsules[..., 1, :], self.radii, self.other_bunch[0], self.other_bunch[1], self.bunch_radius
            )  # (m, L)  # fmt: skip
            gap = torch.minimum(gap, bunch_gap.amin(dim=-1))
        if self.carries_bunch:
            gap = torch.minimum(gap, self._carried_bunch_gap(points[:, -1]))
        return gap

    def _carried_bunch_gap(self, gripper: torch.Tensor) -> torch.Tensor:
        """Smallest gap between the bunch hanging from gripper points ``(m, 3)`` and the obstacles,
        the deck, the box and the other arms, ``(m,)``."""
        bunch = self.world.bunch_capsule(gripper)  # (m, 2, 3)
        top, bottom, radius = bunch[:, None, 0], bunch[:, None, 1], self.bunch_radius
        gap = capsule_fixture_gap(bunch, radius, self.world.scene, self.box)  # (m,)
        if self.centre.shape[0]:
            obstacle_gap, _ = capsule_obb_distance(top, bottom, radius, self.centre, self.rotation, self.half_extents)  # (m, K')
            gap = torch.minimum(gap, obstacle_gap.amin(dim=-1))
        for other in range(self.other_capsules.shape[0]):
            theirs = self.other_capsules[other]  # (L', 2, 3)
            arm_gap = capsule_capsule_distance(top, bottom, radius, theirs[None, :, 0], theirs[None, :, 1], self.other_radii[other])
            gap = torch.minimum(gap, arm_gap.amin(dim=-1))
        return gap

    def arm_gaps(self, capsules: torch.Tensor, others: torch.Tensor, other_radii: torch.Tensor) -> torch.Tensor:
        """Gaps between the arm's capsules ``(m, L, 2, 3)`` and another arm's in ``k`` configurations
        ``(k, L', 2, 3)`` with radii ``(L',)``: every pair, ``(m, k)``."""
        gap = capsule_capsule_distance(
            capsules[:, None, :, None, 0], capsules[:, None, :, None, 1], self.radii[:, None],
            others[None, :, None, :, 0], others[None, :, None, :, 1], other_radii[None, :],
        )  # (m, k, L, L')  # fmt: skip
        return gap.flatten(2).amin(dim=-1)

    def obstacle_gaps(self, capsules: torch.Tensor) -> torch.Tensor:
        """Gaps between capsules ``(m, L, 2, 3)`` and every counted obstacle, ``(m, L, K')``."""
        gap, _ = capsule_obb_distance(
            capsules[:, :, None, 0], capsules[:, :, None, 1], self.radii[None, :, None],
            self.centre, self.rotation, self.half_extents,
        )  # fmt: skip
        return gap

    def free(self, q: torch.Tensor) -> torch.Tensor:
        """Whether configurations ``q`` ``(m, n)`` lie inside the joint limits and keep the margin, ``(m,)``."""
        with torch.no_grad():
            return self.arm.within_limits(q) & (self.clearance(q) > self.margin)

    # ------------------------------------------------------------------ segments
    def segment_points(self, q_from: torch.Tensor, q_to: torch.Tensor) -> torch.Tensor:
        """The configurations a straight move ``q_from → q_to`` ``(n,)`` visits, ``(S, n)``, end included.

        The largest joint moves one full action per step and the others in proportion, as the
        path follower drives it, so these are the configurations the environment checks.
        """
        span = (q_to - q_from).abs().amax()
        steps = max(1, int(torch.ceil(span / self.step - 1e-6)))
        t = (torch.arange(1, steps + 1, device=q_from.device, dtype=q_from.dtype) * (self.step / span.clamp_min(1e-12))).clamp_max(1.0)
        return q_from + t[:, None] * (q_to - q_from)

    def free_prefix(self, q_from: torch.Tensor, q_to: torch.Tensor) -> tuple[torch.Tensor, int]:
        """The configurations of the move ``q_from → q_to`` ``(S, n)`` and how many of them, from the
        start, are free (``S`` when the whole move is)."""
        points = self.segment_points(q_from, q_to)
        blocked = ~self.free(points)
        first = int(blocked.to(torch.int8).argmax()) if bool(blocked.any()) else points.shape[0]
        return points, first

    def segment_free(self, q_from: torch.Tensor, q_to: torch.Tensor) -> bool:
        """Whether every configuration of the straight move ``q_from → q_to`` is free."""
        points = self.segment_points(q_from, q_to)
        return bool(self.free(points).all())

    def sample(self, generator: torch.Generator, count: int = 1) -> torch.Tensor:
        """Configurations drawn uniformly inside the joint limits, ``(count, n)``."""
        u = torch.rand(count, self.lower.shape[0], generator=generator, device=self.lower.device)
        return self.lower + u * (self.upper - self.lower)
