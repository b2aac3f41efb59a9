"""The classic artificial potential field (APF) planner, batched over every world.

The tool point is attracted to its target by a conic-quadratic well (quadratic within
``switch_distance``, conic beyond, so far targets do not dominate the repulsion), and every link
capsule is repelled from every obstacle and from the deck within the influence range ``rho0``
by ``½ η (1/d − 1/ρ0)²`` (Khatib, 1986). Each step moves the joints down the gradient of the
summed potential in joint space (through the kinematics, by autograd), scaled by ``gain`` and
then, as a whole vector, down to at most one action (2° per joint by default). It is a reactive
planner: it can stall in a local minimum (the attraction and the repulsion cancel), which the
environment then counts as a timeout.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from multipick.configuration import check_range
from multipick.env.vec_env import VecEnv
from multipick.geometry.distance import capsule_obb_distance
from multipick.planners.scripted import straight_step


@dataclass
class PotentialFieldConfig:
    """Settings of the potential field."""

    attraction: float = 1.0
    """Attraction weight ``k_att`` (per m² within ``switch_distance``)."""
    switch_distance: float = 0.05
    """Distance beyond which the attraction grows linearly instead of quadratically (m)."""
    repulsion: float = 1e-6
    """Repulsion weight ``η`` (m²)."""
    influence: float = 0.04
    """Influence range ``ρ0`` of the repulsion (m)."""
    min_gap: float = 0.002
    """Smallest gap used in ``1/d`` (m), so the repulsion stays finite."""
    gain: float = 8.0
    """Joint step per unit of the potential's gradient (rad per unit), before the step limit."""
    avoid_flexible: bool = True
    """Whether flexible obstacles repel too (rigid avoidance); False lets the arm push through them."""

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        for name in ("attraction", "switch_distance", "influence", "min_gap", "gain"):
            check_range(name, getattr(self, name), 0.0, open_low=True)
        check_range("repulsion", self.repulsion, 0.0)


class PotentialField:
    """Gradient steps on the potential, for the arm of one agent in every world of ``env``.

    Args:
        env: The batched environment (task ``pick``: the picker's arm).
        config: Potential settings.
    """

    def __init__(self, env: VecEnv, config: PotentialFieldConfig | None = None):
        self.env = env
        self.world = env.world
        self.config = config or PotentialFieldConfig()
        self.config.validate()

    def potential(self, q: torch.Tensor, target: torch.Tensor, arm_index: int) -> torch.Tensor:
        """The potential of configurations ``q`` ``(B, n)`` with targets ``(B, 3)``, ``(B,)``."""
        world, c = self.world, self.config
        arm = world.arms[arm_index]
        points = arm.joint_positions(q)
        capsules = arm.segments_from_points(points)  # (B, L, 2, 3)
        radii = world.link_radii[arm_index]

        # Attraction of the tool point
        distance = (points[:, -1] - target).norm(dim=-1)
        d_star = c.switch_distance
        attraction = c.attraction * torch.where(
            distance <= d_star, 0.5 * distance.square(), d_star * distance - 0.5 * d_star**2
        )

        # Repulsion of every capsule from every counted obstacle and from the deck
        o = world.obstacles
        counted = o.present if c.avoid_flexible or not world.scene.flexible else o.present & ~o.flexible  # (B, K)
        gap, _ = capsule_obb_distance(
            capsules[:, :, None, 0], capsules[:, :, None, 1], radii[None, :, None],
            o.centre[:, None], o.rotation[:, None], o.half_extents[:, None],
        )  # (B, L, K)  # fmt: skip
        deck = capsules[..., 2].amin(dim=-1) - radii - world.scene.ground_z  # (B, L)
        gaps = torch.cat((torch.where(counted[:, None], gap, torch.full_like(gap, 1e3)), deck.unsqueeze(-1)), dim=-1)
        inverse = 1.0 / gaps.clamp_min(c.min_gap) - 1.0 / c.influence
        repulsion = 0.5 * c.repulsion * (inverse.clamp_min(0.0).square()).flatten(1).sum(dim=-1)
        return attraction + repulsion

    def actions(self) -> dict[str, torch.Tensor]:
        """This step's actions: the scaled negative gradient of the potential, at most one full step."""
        world, env = self.world, self.env
        targets = env.task.targets(world)  # (B, A, 3)
        steps = []
        for a in range(world.num_arms):
            with torch.enable_grad():
                q = world.q[:, a].detach().requires_grad_(True)
                (gradient,) = torch.autograd.grad(self.potential(q, targets[:, a], a).sum(), q)
            steps.append(straight_step(-self.config.gain * gradient, world.action_step))
        return {agent: steps[i] for i, agent in enumerate(env.agents)}
