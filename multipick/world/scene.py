"""Scene sampling: reachable targets and obstacles that make avoidance matter (SPEC §3).

Every function draws from the counter-based streams of :mod:`multipick.world.random`, so a world's
scene depends only on its seed and episode index. Draw ranges are fixed per use (see ``_DRAWS``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from multipick.geometry.distance import capsule_obb_distance, obb_support_half_widths, point_obb_signed_distance
from multipick.geometry.rotations import random_rotation
from multipick.robot.arm import Arm
from multipick.world.config import SceneConfig
from multipick.world.random import uniform

# First draw index of each use of a world's stream in one reset (rounds of rejection sampling
# take consecutive blocks inside their range).
_DRAWS = {"target": 0, "count": 4096, "obstacles": 8192}
_TARGET_ROUNDS = 8
# Approach angles inverse kinematics tries per target candidate while sampling.
TARGET_APPROACH_SAMPLES = 16
# Where empty obstacle slots are parked: far below the deck, never near an arm.
PARKED_CENTRE = (0.0, 0.0, -100.0)
PARKED_HALF_EXTENT = 1e-3


@dataclass
class Obstacles:
    """Oriented bounding boxes of ``n`` worlds, ``K`` slots each."""

    centre: torch.Tensor  # (n, K, 3)
    rotation: torch.Tensor  # (n, K, 3, 3), columns are the box axes
    half_extents: torch.Tensor  # (n, K, 3)
    flexible: torch.Tensor  # (n, K) bool: leaf or shoot (True), rigid cane/wire/post (False)
    present: torch.Tensor  # (n, K) bool: False for empty (parked) slots

    @property
    def support(self) -> torch.Tensor:
        """Half-widths along the world axes, ``(n, K, 3)``."""
        return obb_support_half_widths(self.rotation, self.half_extents)


def sample_targets(
    arm: Arm, config: SceneConfig, keys: torch.Tensor, start_points: torch.Tensor, draw_round=None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Tool targets that the arm reaches inside its joint limits, with their IK configuration.

    Each round draws ``target_candidates`` points per world (see :func:`target_round`); worlds
    left without a valid candidate draw another round, up to ``_TARGET_ROUNDS``.

    Args:
        arm: The arm that must reach the targets.
        config: Scene configuration.
        keys: Stream keys of the worlds being reset, ``(n,)``.
        start_points: The arm's joint points in its start pose, ``(n_joints + 1, 3)``.
        draw_round: :func:`target_round` or a compiled version of it.

    Returns:
        ``(target, goal_q)``: ``(n, 3)`` points and ``(n, n_joints)`` configurations reaching them.
    """
    draw_round = target_round if draw_round is None else draw_round
    count = config.target_candidates
    target, goal_q, found = draw_round(arm, config, keys, start_points, torch.zeros((), dtype=torch.int64))
    for round_index in range(1, _TARGET_ROUNDS):
        if bool(found.all()):
            return target, goal_q
        first_draw = torch.tensor(round_index * count * 3, dtype=torch.int64)
        more_target, more_q, more_found = draw_round(arm, config, keys, start_points, first_draw)
        take = more_found & ~found
        target = torch.where(take.unsqueeze(-1), more_target, target)
        goal_q = torch.where(take.unsqueeze(-1), more_q, goal_q)
        found = found | take
    if bool(found.all()):
        return target, goal_q
    raise RuntimeError(
        "no reachable target found after "
        f"{_TARGET_ROUNDS * count} candidates; the target region (target_radius, target_azimuth_deg, "
        "target_elevation_deg) lies outside the arm's workspace"
    )


def target_round(
    arm: Arm, config: SceneConfig, keys: torch.Tensor, start_points: torch.Tensor, first_draw: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One round of target candidates: the first that inverse kinematics reaches is kept.

    Candidates are drawn in a spherical sector in front of the shoulder; a candidate is valid when
    inverse kinematics reaches it inside the joint limits, its pose clears the deck, and it lies
    at least ``min_target_distance`` from the start tool point.

    Returns:
        ``(target (n, 3), goal_q (n, n_joints), found (n,))``; where nothing was found the target
        is zero and the pose is the start pose.
    """
    n = keys.shape[0]
    shoulder = start_points[1] if arm.n_joints > 1 else start_points[0]
    count = config.target_candidates
    u = uniform(keys, _DRAWS["target"] + first_draw, count * 3).view(n, count, 3)
    radius = config.target_radius[0] + u[..., 0] * (config.target_radius[1] - config.target_radius[0])
    azimuth = math.radians(config.target_azimuth_deg) * (2 * u[..., 1] - 1)
    el_low, el_high = (math.radians(v) for v in config.target_elevation_deg)
    elevation = el_low + u[..., 2] * (el_high - el_low)
    direction = torch.stack(
        (torch.cos(elevation) * torch.cos(azimuth), torch.cos(elevation) * torch.sin(azimuth), torch.sin(elevation)),
        dim=-1,
    )  # (n, C, 3) in the base frame
    points = shoulder + (radius.unsqueeze(-1) * direction) @ arm.base_rotation.T
    q, reachable = arm.inverse(points, approach_samples=TARGET_APPROACH_SAMPLES)
    # Capsules lie between joint points, so the lowest joint point bounds the pose's lowest surface
    lowest = arm.joint_positions(q)[..., 2].amin(dim=-1)  # (n, C)
    clears_deck = lowest - arm.max_radius > config.ground_z
    far_enough = (points - start_points[-1]).norm(dim=-1) >= config.min_target_distance
    valid = reachable & clears_deck & far_enough  # (n, C)
    first = valid.to(torch.int8).argmax(dim=-1, keepdim=True)  # index of the first valid candidate
    found = valid.any(dim=-1)
    target = torch.gather(points, 1, first.unsqueeze(-1).expand(n, 1, 3)).squeeze(1)
    goal_q = torch.gather(q, 1, first.unsqueeze(-1).expand(n, 1, arm.n_joints)).squeeze(1)
    target = torch.where(found.unsqueeze(-1), target, torch.zeros_like(target))
    goal_q = torch.where(found.unsqueeze(-1), goal_q, arm.start_q.expand(n, arm.n_joints))
    return target, goal_q, found


def sample_obstacles(
    config: SceneConfig,
    keys: torch.Tensor,
    line_start: torch.Tensor,
    line_end: torch.Tensor,
    targets: torch.Tensor,
    keep_clear: torch.Tensor,
    keep_clear_radius: torch.Tensor,
    keep_clear_gap: torch.Tensor,
) -> Obstacles:
    """Obstacles near the tool-to-target line that never contain a target nor touch the given poses.

    Args:
        config: Scene configuration.
        keys: Stream keys, ``(n,)``.
        line_start: Start tool point the line starts from, ``(n, 3)``.
        line_end: Target point the line ends at, ``(n, 3)``.
        targets: Every target of the world that obstacles must keep clear of, ``(n, G, 3)``.
        keep_clear: Capsules the obstacles must not touch (start and goal poses), ``(n, C, 2, 3)``.
        keep_clear_radius: Their radii, ``(C,)``.
        keep_clear_gap: The smallest gap to each capsule, ``(C,)``.

    Returns:
        The obstacles, ``K = config.num_obstacles`` slots per world.
    """
    n, K, C = keys.shape[0], config.num_obstacles, config.obstacle_candidates
    device = keys.device
    draws = 11
    u = uniform(keys, _DRAWS["obstacles"], K * C * draws).view(n, K, C, draws)

    # Centres: along the line, offset in the plane perpendicular to it
    along = line_end - line_start  # (n, 3)
    axis = along / along.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    helper = torch.where(
        axis[:, 2:3].abs() < 0.9, torch.tensor([0.0, 0.0, 1.0], device=device), torch.tensor([1.0, 0.0, 0.0], device=device)
    )
    side = torch.linalg.cross(axis, helper)
    side = side / side.norm(dim=-1, keepdim=True)
    up = torch.linalg.cross(axis, side)
    span_low, span_high = config.obstacle_line_span
    fraction = span_low + u[..., 0] * (span_high - span_low)  # (n, K, C)
    offset = config.obstacle_spread * torch.sqrt(u[..., 1])
    angle = 2 * math.pi * u[..., 2]
    centre = (
        line_start[:, None, None]
        + fraction.unsqueeze(-1) * along[:, None, None]
        + (offset * torch.cos(angle)).unsqueeze(-1) * side[:, None, None]
        + (offset * torch.sin(angle)).unsqueeze(-1) * up[:, None, None]
    )  # (n, K, C, 3)

    # Kinds and sizes: rigid canes are long and thin, flexible leaves are flat
    flexible = (u[..., 3] < config.flexible_fraction) if config.flexible else torch.zeros_like(u[..., 3], dtype=torch.bool)
    rigid_half = torch.stack(
        (
            _lerp(config.rigid_radius, u[..., 4]),
            _lerp(config.rigid_radius, u[..., 5]),
            _lerp(config.rigid_half_length, u[..., 6]),
        ),
        dim=-1,
    )
    leaf_half = torch.stack(
        (
            _lerp(config.leaf_half_width, u[..., 4]),
            _lerp(config.leaf_half_width, u[..., 5]),
            _lerp(config.leaf_half_thickness, u[..., 6]),
        ),
        dim=-1,
    )
    half = torch.where(flexible.unsqueeze(-1), leaf_half, rigid_half)
    rotation = random_rotation(u[..., 7:10])  # (n, K, C, 3, 3)

    # Acceptance: clear of every target and of the start and goal poses
    target_gap = point_obb_signed_distance(
        targets[:, None, None, :, :], centre.unsqueeze(-2), rotation.unsqueeze(-3), half.unsqueeze(-2)
    ).amin(dim=-1)  # (n, K, C)
    capsule_gap, _ = capsule_obb_distance(
        keep_clear[:, None, None, :, 0],
        keep_clear[:, None, None, :, 1],
        keep_clear_radius,
        centre.unsqueeze(-2),
        rotation.unsqueeze(-3),
        half.unsqueeze(-2),
    )  # (n, K, C, capsules)
    valid = (target_gap >= config.target_clearance) & (capsule_gap >= keep_clear_gap).all(dim=-1)

    # One obstacle per slot: its first valid candidate; slots past the world's count stay empty
    count = config.min_obstacles + torch.floor(
        uniform(keys, _DRAWS["count"], 1)[:, 0] * (config.num_obstacles - config.min_obstacles + 1)
    ).to(torch.int64)
    wanted = torch.arange(K, device=device)[None] < count[:, None]  # (n, K)
    first = valid.to(torch.int8).argmax(dim=-1, keepdim=True)  # (n, K, 1)
    present = valid.any(dim=-1) & wanted

    def pick(x: torch.Tensor) -> torch.Tensor:
        index = first.view(n, K, 1, *([1] * (x.dim() - 3))).expand(n, K, 1, *x.shape[3:])
        return torch.gather(x, 2, index).squeeze(2)

    centre, rotation, half, flexible = pick(centre), pick(rotation), pick(half), pick(flexible)
    parked = torch.tensor(PARKED_CENTRE, device=device)
    centre = torch.where(present.unsqueeze(-1), centre, parked)
    half = torch.where(present.unsqueeze(-1), half, torch.full_like(half, PARKED_HALF_EXTENT))
    rotation = torch.where(present[..., None, None], rotation, torch.eye(3, device=device))
    return Obstacles(centre, rotation, half, flexible & present, present)


def _lerp(bounds: tuple[float, float], u: torch.Tensor) -> torch.Tensor:
    """``low + u (high − low)``."""
    return bounds[0] + u * (bounds[1] - bounds[0])
