"""The reward terms that follow from one move of the arms: guidance, obstacle repulsion and time.

One pure function of tensors, so that the batched step can compile it into a fused kernel.
Shapes: ``B`` worlds, ``A`` agents, ``L`` capsules per arm, ``K`` obstacle slots.
"""

from __future__ import annotations

import torch

from multipick.geometry.distance import segment_point
from multipick.rewards import terms
from multipick.rewards.config import RewardConfig


def motion_terms(
    config: RewardConfig,
    capsules_before: torch.Tensor,
    capsules_after: torch.Tensor,
    closest_param_before: torch.Tensor,
    obstacle_gap_after: torch.Tensor,
    obstacle_gap_before: torch.Tensor,
    link_radii: torch.Tensor,
    obstacle_centre: torch.Tensor,
    obstacle_support: torch.Tensor,
    tool_before: torch.Tensor,
    tool_after: torch.Tensor,
    targets: torch.Tensor,
    best_distance: torch.Tensor,
    start_distance: torch.Tensor,
    target_reached: torch.Tensor,
    solid: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Guidance, obstacle and time terms of a move.

    Args:
        config: Reward constants.
        capsules_before: Capsule segments before the move, ``(B, A, L, 2, 3)``.
        capsules_after: Capsule segments after the move, ``(B, A, L, 2, 3)``.
        closest_param_before: Segment parameter of each capsule's point closest to each obstacle
            before the move, ``(B, A, L, K)``.
        obstacle_gap_after: Capsule–obstacle distances after the move, ``(B, A, L, K)``.
        obstacle_gap_before: The same before the move, ``(B, A, L, K)`` (the closing term).
        link_radii: ``(A, L)``.
        obstacle_centre: ``(B, K, 3)``.
        obstacle_support: Obstacle half-widths along the world axes, ``(B, K, 3)``.
        tool_before: Tool points before the move, ``(B, A, 3)``.
        tool_after: Tool points after the move, ``(B, A, 3)``.
        targets: Current targets, ``(B, A, 3)``.
        best_distance: ``D_min`` before the move, ``(B, A)``.
        start_distance: ``D_s0``, ``(B, A)``.
        target_reached: Whether ``k2`` was already paid for the current target, ``(B, A)`` bool.
        solid: The obstacles that repel, ``(B, K)`` bool (None: all; see ``World.limit_obstacles``).

    Returns:
        ``(goal, obstacle, time, new_best_distance, within)``, each ``(B, A)``; ``within`` is ``D_t ≤ tol``.
    """
    distance = (targets - tool_after).norm(dim=-1)
    # Guidance against the best distance so far (the specification's) or the distance before the step
    distance_before = (targets - tool_before).norm(dim=-1) if config.guidance != "best" or config.k_hold else None
    reference = best_distance if config.guidance == "best" else distance_before
    goal, _, within = terms.guidance(distance, reference, target_reached, config.tol, config.k1, config.k2)
    if config.k_hold:  # the wait within tolerance pulled to the target's centre
        goal = goal + terms.hold_pull(distance, distance_before, config.tol, config.k_hold)
    new_best = torch.minimum(best_distance, distance)
    if config.obstacle_reward == "directional":
        point_before, point_after = closest_points(capsules_before, capsules_after, closest_param_before)
        obstacle = terms.obstacle_directional(
            point_before,
            point_after,
            (capsules_before[..., 0, :] + capsules_before[..., 1, :]) / 2,
            (capsules_before[..., 1, :] - capsules_before[..., 0, :]) / 2,
            link_radii,
            obstacle_centre,
            obstacle_support,
            config.k_r,
            config.rho,
            config.eps,
            config.obstacle_clip,
            solid,
        )
    elif config.obstacle_reward == "closing":
        obstacle = terms.obstacle_closing(
            obstacle_gap_before, obstacle_gap_after, config.k_close, config.rho, config.eps, config.obstacle_clip, solid
        )
    else:
        obstacle = terms.obstacle_apf(obstacle_gap_after, config.k_r, config.rho, config.eps, config.obstacle_clip, solid)
    time = terms.time_penalty(start_distance, config.k_t, config.time_floor)
    return goal, obstacle, time, new_best, within


def closest_points(before: torch.Tensor, after: torch.Tensor, param: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The link point closest to each obstacle before the move, and where the move took it.

    Args:
        before: Capsule segments before the move, ``(B, A, L, 2, 3)``.
        after: Capsule segments after the move, ``(B, A, L, 2, 3)``.
        param: Segment parameter of the closest point before the move, ``(B, A, L, K)``.

    Returns:
        Two ``(B, A, L, K, 3)`` tensors.
    """
    return segment_point(before, param), segment_point(after, param)
