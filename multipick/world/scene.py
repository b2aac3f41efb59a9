"""Scene sampling: reachable targets and obstacles that make avoidance matter (SPEC §3).

Every function draws from the counter-based streams of :mod:`multipick.world.random`, so a world's
scene depends only on its seed and episode index. Draw ranges are fixed per use (see ``_DRAWS``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from multipick.geometry.distance import (
    capsule_capsule_distance,
    capsule_obb_distance,
    obb_support_half_widths,
    point_obb_signed_distance,
)
from multipick.geometry.rotations import random_rotation
from multipick.robot.arm import Arm
from multipick.world.config import SceneConfig
from multipick.world.random import uniform

# First draw index of each use of a world's stream in one reset (rounds of rejection sampling
# take consecutive blocks inside their range).
_DRAWS = {"target": 0, "count": 1 << 20, "cells": (1 << 20) + 1, "obstacles": 1 << 21}
_TARGET_ROUNDS = 8
# Approach angles inverse kinematics tries per target candidate while sampling: around the full
# circle for one arm, inside each arm's approach range for two.
TARGET_APPROACH_SAMPLES = 16
RANGED_APPROACH_SAMPLES = 8
# Worlds drawn together in the rounds after the first (only those still missing a bunch).
LATE_ROUND_BLOCK = 8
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


def sample_bunches(
    arms: list[Arm],
    roles: tuple[str, ...],
    config: SceneConfig,
    keys: torch.Tensor,
    start_points: torch.Tensor,
    box: tuple[torch.Tensor, torch.Tensor] | None,
    draw_round=None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``num_bunches`` bunches per world that every arm reaches inside its joint limits.

    Each round draws ``target_candidates`` stems for every bunch still missing (see
    :func:`bunch_round`); worlds left with a missing bunch draw another round, up to
    ``_TARGET_ROUNDS``. Only the first round runs on every world; later rounds run on the few worlds
    still missing a bunch, in blocks of ``LATE_ROUND_BLOCK``, so that a compiled ``draw_round``
    meets two shapes only.

    Args:
        arms: The arms, one per agent.
        roles: Each arm's role: the ``picker`` reaches the stem, the ``collector`` the hold point.
        config: Scene configuration.
        keys: Stream keys of the worlds being reset, ``(n,)``.
        start_points: Every arm's joint points in its start pose, ``(A, n_joints + 1, 3)``.
        box: The collection box as ``(centre (3,), half_extents (3,))``, or None without one.
        draw_round: :func:`bunch_round` or a compiled version of it.

    Returns:
        ``(stem, hold, goal_q)``: ``(n, N, 3)`` stem cutting points, ``(n, N, 3)`` hold points and
        ``(n, N, A, n_joints)`` each arm's configuration at its point of each bunch.
    """
    draw_round = bunch_round if draw_round is None else draw_round
    n, N, A, count = keys.shape[0], config.num_bunches, len(arms), config.target_candidates
    device = keys.device
    stems = torch.zeros(n, N, 3, device=device)
    goal_q = torch.stack([arm.start_q for arm in arms]).expand(n, N, A, -1).clone()
    chosen = torch.zeros(n, N, dtype=torch.bool, device=device)
    for round_index in range(_TARGET_ROUNDS):
        first_draw = torch.tensor(round_index * N * count * 3, dtype=torch.int64)
        if round_index == 0:
            stems, goal_q, chosen = draw_round(arms, roles, config, keys, start_points, box, stems, goal_q, chosen, first_draw)
        else:
            # The few worlds still missing a bunch, in blocks of a fixed size (the last padded by
            # repeating a world: the repeat computes the same values again)
            missing = (~chosen.all(dim=-1)).nonzero(as_tuple=True)[0]
            block = min(LATE_ROUND_BLOCK, n)
            missing = torch.cat((missing, missing[-1:].expand((-missing.numel()) % block)))
            for start in range(0, missing.numel(), block):
                rows = missing[start : start + block]
                stems[rows], goal_q[rows], chosen[rows] = draw_round(
                    arms, roles, config, keys[rows], start_points, box, stems[rows], goal_q[rows], chosen[rows],
                    first_draw,
                )  # fmt: skip
        if bool(chosen.all()):
            hold = stems - torch.tensor([0.0, 0.0, config.hold_drop], device=device)
            return stems, hold, goal_q
    raise ValueError(
        f"no reachable bunch found after {_TARGET_ROUNDS * count} candidates; the target region "
        "(target_radius, target_azimuth_deg, target_elevation_deg) lies outside the arms' common "
        "workspace, or bunch_spacing / arm_clearance leave no room"
    )


def bunch_round(
    arms: list[Arm],
    roles: tuple[str, ...],
    config: SceneConfig,
    keys: torch.Tensor,
    start_points: torch.Tensor,
    box: tuple[torch.Tensor, torch.Tensor] | None,
    stems: torch.Tensor,
    goal_q: torch.Tensor,
    chosen: torch.Tensor,
    first_draw: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One round of candidates for every bunch: each missing bunch keeps its first valid one.

    Stems are drawn in a spherical sector in front of the shoulders (their mid-point when there
    are two arms). A candidate is valid when inverse kinematics reaches each arm's point (the
    stem for the picker, the hold point for the collector) inside the joint limits (with two arms,
    inside each one's approach range: ``cutter_approach_deg``, ``gripper_approach_deg``), every such pose
    keeps ``fixture_clearance`` from the deck and the box, the two arms' poses keep
    ``arm_clearance`` from each other, each point lies at least ``min_target_distance`` from its
    arm's start tool point, the bunch does not hang over the collection box, and the stem keeps
    ``bunch_spacing`` from the bunches already chosen.

    Args:
        stems: Stems chosen so far, ``(n, N, 3)``.
        goal_q: Poses chosen so far, ``(n, N, A, n_joints)``.
        chosen: Which bunches are chosen, ``(n, N)`` bool.
        first_draw: First draw index of the round in the world's stream.

    Returns:
        The updated ``(stems, goal_q, chosen)``.
    """
    n, N, A, count = keys.shape[0], config.num_bunches, len(arms), config.target_candidates
    stems, goal_q, chosen = stems.clone(), goal_q.clone(), chosen.clone()
    shoulders = start_points[:, 1] if arms[0].n_joints > 1 else start_points[:, 0]  # (A, 3)
    u = uniform(keys, _DRAWS["target"] + first_draw, N * count * 3).view(n, N, count, 3)
    radius = config.target_radius[0] + u[..., 0] * (config.target_radius[1] - config.target_radius[0])
    azimuth = math.radians(config.target_azimuth_deg) * (2 * u[..., 1] - 1)
    el_low, el_high = (math.radians(v) for v in config.target_elevation_deg)
    elevation = el_low + u[..., 2] * (el_high - el_low)
    direction = torch.stack(
        (torch.cos(elevation) * torch.cos(azimuth), torch.cos(elevation) * torch.sin(azimuth), torch.sin(elevation)),
        dim=-1,
    )  # (n, N, C, 3) in the first arm's base frame
    stem = shoulders.mean(dim=0) + (radius.unsqueeze(-1) * direction) @ arms[0].base_rotation.T
    drop = torch.tensor([0.0, 0.0, config.hold_drop], device=keys.device)
    valid = (stem - drop)[..., 2] - config.bunch_length - config.bunch_radius > config.ground_z  # the bunch hangs clear of the deck
    if box is not None:  # no vine hangs over the collection box
        margin = box[1][:2] + config.bunch_radius + config.fixture_clearance
        valid = valid & ((stem[..., :2] - box[0][:2]).abs() > margin).any(dim=-1)
    poses, capsules = [], []
    for a, (arm, role) in enumerate(zip(arms, roles)):
        point = stem if role == "picker" else stem - drop
        # Two arms at one bunch keep apart: the cutter comes from above, the gripper from below
        approach = config.cutter_approach_deg if role == "picker" else config.gripper_approach_deg
        approach = tuple(math.radians(v) for v in approach) if A == 2 else None
        samples = TARGET_APPROACH_SAMPLES if approach is None else RANGED_APPROACH_SAMPLES
        q, reachable = arm.inverse(point, approach_samples=samples, approach_elevation=approach)
        segments = arm.link_segments(q)  # (n, N, C, L, 2, 3)
        clearance = fixture_gap(segments, arm.link_radii, config, box)  # (n, N, C)
        far_enough = (point - start_points[a, -1]).norm(dim=-1) >= config.min_target_distance
        valid = valid & reachable & (clearance >= config.fixture_clearance) & far_enough
        poses.append(q)
        capsules.append(segments)
    if A == 2:
        gap = capsule_capsule_distance(
            capsules[0][..., :, None, 0, :], capsules[0][..., :, None, 1, :], arms[0].link_radii[:, None],
            capsules[1][..., None, :, 0, :], capsules[1][..., None, :, 1, :], arms[1].link_radii[None, :],
        ).flatten(-2).amin(dim=-1)  # (n, N, C)  # fmt: skip
        valid = valid & (gap >= config.arm_clearance)
    candidate_q = torch.stack(poses, dim=3)  # (n, N, C, A, n_joints)
    rows = torch.arange(n, device=keys.device)
    others = ~torch.eye(N, dtype=torch.bool, device=keys.device)  # (N, N)
    for bunch in range(N):
        # Spacing from every other bunch chosen so far (in this round or an earlier one)
        spacing = (stem[:, bunch, :, None] - stems[:, None]).norm(dim=-1)  # (n, C, N)
        apart = ((spacing >= config.bunch_spacing) | ~(chosen & others[bunch]).unsqueeze(1)).all(dim=-1)
        ok = valid[:, bunch] & apart  # (n, C)
        first = ok.to(torch.int8).argmax(dim=-1)
        take = ok.any(dim=-1) & ~chosen[:, bunch]
        stems[:, bunch] = torch.where(take.unsqueeze(-1), stem[rows, bunch, first], stems[:, bunch])
        goal_q[:, bunch] = torch.where(take[:, None, None], candidate_q[rows, bunch, first], goal_q[:, bunch])
        chosen[:, bunch] = chosen[:, bunch] | take
    return stems, goal_q, chosen


def fixture_gap(
    capsules: torch.Tensor, radii: torch.Tensor, config: SceneConfig, box: tuple[torch.Tensor, torch.Tensor] | None
) -> torch.Tensor:
    """Smallest gap between an arm's capsules and the deck or the collection box.

    Args:
        capsules: ``(..., L, 2, 3)``.
        radii: ``(L,)``.
        box: ``(centre (3,), half_extents (3,))`` of the box, or None.

    Returns:
        ``(...)``.
    """
    return capsule_fixture_gap(capsules, radii, config, box).amin(dim=-1)


def capsule_fixture_gap(
    capsules: torch.Tensor,
    radius: torch.Tensor | float,
    config: SceneConfig,
    box: tuple[torch.Tensor, torch.Tensor] | None,
) -> torch.Tensor:
    """Gap between each capsule and the deck or the collection box, whichever is nearer.

    Args:
        capsules: Capsule segments, ``(..., 2, 3)``.
        radius: Their radii, broadcastable to ``(...)``.
        box: ``(centre (3,), half_extents (3,))`` of the box, or None.

    Returns:
        ``(...)``.
    """
    gap = capsules[..., 2].amin(dim=-1) - radius - config.ground_z
    if box is not None:
        centre, half = box
        box_gap, _ = capsule_obb_distance(
            capsules[..., 0, :], capsules[..., 1, :], radius, centre, torch.eye(3, device=centre.device), half
        )
        gap = torch.minimum(gap, box_gap)
    return gap


def grid_cells(config: SceneConfig, device="cpu") -> torch.Tensor:
    """Placement points of the collection box's cells, row by row, ``(rows · cols, 3)``.

    A cell's placement point lies ``place_height`` above the rim at the cell's centre.
    """
    rows, cols, size = config.grid_rows, config.grid_cols, config.cell_size
    r = (torch.arange(rows, dtype=torch.float32) - (rows - 1) / 2) * size
    c = (torch.arange(cols, dtype=torch.float32) - (cols - 1) / 2) * size
    rr, cc = torch.meshgrid(r, c, indexing="ij")
    x = config.box_centre[0] + cc.reshape(-1)
    y = config.box_centre[1] + rr.reshape(-1)
    z = torch.full_like(x, config.box_top_z + config.place_height)
    return torch.stack((x, y, z), dim=-1).to(device)


def box_bounds(config: SceneConfig, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """The collection box as an axis-aligned solid from the deck to its rim: ``(centre (3,), half_extents (3,))``."""
    half_x, half_y = config.grid_cols * config.cell_size / 2, config.grid_rows * config.cell_size / 2
    half_z = (config.box_top_z - config.ground_z) / 2
    centre = torch.tensor([config.box_centre[0], config.box_centre[1], config.ground_z + half_z], device=device)
    return centre, torch.tensor([half_x, half_y, half_z], device=device)


def assign_cells(keys: torch.Tensor, num_bunches: int, num_cells: int) -> torch.Tensor:
    """A distinct free cell for every bunch of an episode, ``(n, num_bunches)`` int64."""
    draws = uniform(keys, _DRAWS["cells"], num_cells)  # (n, C): a random order of the cells
    return draws.argsort(dim=-1)[:, :num_bunches]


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
        line_start: Where each slot's line starts (an arm's start tool point), ``(n, K, 3)``.
        line_end: Where each slot's line ends (that arm's target), ``(n, K, 3)``.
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
    along = line_end - line_start  # (n, K, 3)
    axis = along / along.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    helper = torch.where(
        axis[..., 2:3].abs() < 0.9, torch.tensor([0.0, 0.0, 1.0], device=device), torch.tensor([1.0, 0.0, 0.0], device=device)
    )
    side = torch.linalg.cross(axis, helper)
    side = side / side.norm(dim=-1, keepdim=True)
    up = torch.linalg.cross(axis, side)
    span_low, span_high = config.obstacle_line_span
    fraction = span_low + u[..., 0] * (span_high - span_low)  # (n, K, C)
    offset = config.obstacle_spread * torch.sqrt(u[..., 1])
    angle = 2 * math.pi * u[..., 2]
    centre = (
        line_start[:, :, None]
        + fraction.unsqueeze(-1) * along[:, :, None]
        + (offset * torch.cos(angle)).unsqueeze(-1) * side[:, :, None]
        + (offset * torch.sin(angle)).unsqueeze(-1) * up[:, :, None]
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
