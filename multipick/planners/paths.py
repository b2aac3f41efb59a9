"""Straight joint-space paths among the platform's fixed parts: which are clear, and which pose to take.

The checks cover what does not change between episodes — the deck, the collection box, the other
arm where it stands — and a bunch hanging from the gripper; canopy obstacles are not checked.
"""

from __future__ import annotations

import torch

from multipick.geometry.distance import capsule_capsule_distance
from multipick.world.scene import fixture_gap
from multipick.world.world import World

# Smallest gap a checked path keeps (m).
PATH_MARGIN = 0.005


def straight_path_clear(
    world: World,
    arm_index: int,
    q_from: torch.Tensor,
    q_to: torch.Tensor,
    other_capsules: torch.Tensor | None = None,
    carrying: bool = True,
    checks: int = 24,
) -> torch.Tensor:
    """Whether the straight joint-space paths ``q_from → q_to`` keep clear of the fixed parts.

    Args:
        world: The world (its scene, box and arms).
        arm_index: The moving arm.
        q_from: Start configurations, ``(m, n)``.
        q_to: End configurations, ``(m, M, n)`` (``M`` alternatives per start).
        other_capsules: Capsules of every other arm where it stands, ``(m, A', L, 2, 3)``, or None.
        carrying: Whether a bunch hangs from the tool point (it must clear them too).
        checks: Configurations checked along each path, ends included.

    Returns:
        ``(m, M)`` bool.
    """
    scene, arm = world.scene, world.arms[arm_index]
    t = torch.linspace(0.0, 1.0, checks, device=q_from.device)[:, None]
    path = q_from[:, None, None] + t * (q_to.unsqueeze(2) - q_from[:, None, None])  # (m, M, S, n)
    points = arm.joint_positions(path)
    capsules = arm.segments_from_points(points)  # (m, M, S, L, 2, 3)
    radii = arm.link_radii
    if carrying:
        drop = torch.tensor([0.0, 0.0, scene.bunch_length], device=q_from.device)
        bunch = torch.stack((points[..., -1, :], points[..., -1, :] - drop), dim=-2).unsqueeze(-3)
        capsules = torch.cat((capsules, bunch), dim=-3)  # the bunch collides like a link
        radii = torch.cat((radii, torch.full((1,), scene.bunch_radius, device=q_from.device)))
    clear = (fixture_gap(capsules, radii, scene, world.box) > PATH_MARGIN).all(dim=-1)
    if other_capsules is not None:
        for other in range(other_capsules.shape[1]):
            theirs = other_capsules[:, other][:, None, None, None]  # (m, 1, 1, 1, L, 2, 3)
            others = [i for i in range(world.num_arms) if i != arm_index]
            gap = capsule_capsule_distance(
                capsules[..., :, None, 0, :], capsules[..., :, None, 1, :], radii[:, None],
                theirs[..., 0, :], theirs[..., 1, :], world.link_radii[others[other]][None, :],
            )  # (m, M, S, L', L)  # fmt: skip
            clear &= (gap.flatten(-2).amin(dim=-1) > PATH_MARGIN).all(dim=-1)
    return clear


def clear_pose(
    world: World,
    arm_index: int,
    q_from: torch.Tensor,
    point: torch.Tensor,
    other_capsules: torch.Tensor | None = None,
    carrying: bool = True,
    approach_samples: int = 36,
    checks: int = 24,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The arm's pose at ``point`` nearest ``q_from`` whose straight joint path there is clear.

    Every closed-form inverse-kinematics solution at the point is a candidate; of those inside the
    joint limits whose path passes :func:`straight_path_clear`, the nearest (summed absolute joint
    angles) is kept.

    Args:
        q_from: Start configurations, ``(m, n)``.
        point: Tool-point goals, ``(m, 3)``.

    Returns:
        ``(q (m, n), clear (m,))``: where no path is clear, the nearest solution and False; where
        the point is out of reach, ``q_from`` and False.
    """
    arm = world.arms[arm_index]
    candidates, valid = arm.inverse_candidates(point, approach_samples)  # (m, M, n), (m, M)
    clear = straight_path_clear(world, arm_index, q_from, candidates, other_capsules, carrying, checks)
    cost = (candidates - q_from.unsqueeze(1)).abs().sum(dim=-1)
    usable = valid & clear
    cost = torch.where(usable, cost, torch.where(valid, cost + 1e3, torch.full_like(cost, float("inf"))))
    best = cost.argmin(dim=-1)
    chosen = candidates[torch.arange(point.shape[0], device=point.device), best]
    return torch.where(valid.any(dim=-1, keepdim=True), chosen, q_from), usable.any(dim=-1)
