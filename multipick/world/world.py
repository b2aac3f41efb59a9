"""The batched world: ``B`` independent worlds of arms, a grape bunch and obstacles, as tensors."""

from __future__ import annotations

import math

import torch

from multipick.geometry.distance import capsule_obb_distance, segment_obb_penetration
from multipick.robot.arm import Arm
from multipick.world.config import SceneConfig
from multipick.world.random import stream_keys, world_seeds
from multipick.world.scene import Obstacles, sample_obstacles, sample_targets

# Gap reported for capsule–obstacle pairs beyond any use (observations clip well below it).
FAR = 10.0


class World:
    """``B`` worlds with ``A`` arms on one platform, one bunch to pick and ``K`` obstacle slots each.

    Every tensor has the world index first. ``reset_idx`` redraws the scenes of the given worlds
    only, each from its own seeded stream (world ``i`` of a run seeded ``s`` has seed ``s + i``).

    Shapes: ``n`` joints per arm, ``L`` capsules per arm, ``K`` obstacle slots.

    Args:
        arms: One arm per agent (all with the same number of joints and capsules).
        scene: Scene configuration.
        num_worlds: ``B``.
        seed: Run seed.
        device: Torch device of every tensor.
    """

    def __init__(self, arms: list[Arm], scene: SceneConfig, num_worlds: int, seed: int = 0, device="cpu"):
        if num_worlds < 1:
            raise ValueError(f"num_worlds={num_worlds} must be >= 1")
        if len({(arm.n_joints, arm.n_capsules) for arm in arms}) != 1:
            raise ValueError("all arms of a world need the same number of joints and capsules")
        self.device = torch.device(device)
        self.arms = [arm.to(self.device) for arm in arms]
        self.scene = scene
        self.num_worlds = B = num_worlds
        self.num_arms = A = len(arms)
        self.n_joints = n = arms[0].n_joints
        self.n_capsules = L = arms[0].n_capsules
        K = scene.num_obstacles
        dev = self.device
        self.action_step = math.radians(scene.action_step_deg)
        self.joint_lower = torch.stack([arm.joint_lower for arm in self.arms])  # (A, n)
        self.joint_upper = torch.stack([arm.joint_upper for arm in self.arms])  # (A, n)
        self.start_q = torch.stack([arm.start_q for arm in self.arms])  # (A, n)
        self.link_radii = torch.stack([arm.link_radii for arm in self.arms])  # (A, L)

        # Streams
        self.world_seed = world_seeds(seed, B, dev)  # (B,)
        self.episode = torch.zeros(B, dtype=torch.int64, device=dev)  # (B,) episode index of each world

        # Arms
        self.q = self.start_q.expand(B, A, n).clone()  # (B, A, n)
        self.joint_points = torch.zeros(B, A, n + 1, 3, device=dev)  # every joint origin and the tool point
        self.link_capsules = torch.zeros(B, A, L, 2, 3, device=dev)  # capsule segments (start, end)

        # Grapes: the bunch's stem cutting point, and the arm pose that reaches it
        self.stem_point = torch.zeros(B, 3, device=dev)
        self.goal_q = torch.zeros(B, n, device=dev)

        # Obstacles
        self.obstacles = Obstacles(
            centre=torch.zeros(B, K, 3, device=dev),
            rotation=torch.eye(3, device=dev).expand(B, K, 3, 3).clone(),
            half_extents=torch.zeros(B, K, 3, device=dev),
            flexible=torch.zeros(B, K, dtype=torch.bool, device=dev),
            present=torch.zeros(B, K, dtype=torch.bool, device=dev),
        )
        self.obstacle_support = torch.zeros(B, K, 3, device=dev)  # half-widths along world axes

        # Contact geometry of the current configuration
        self.obstacle_gap = torch.full((B, A, L, K), FAR, device=dev)  # capsule–obstacle distance
        self.closest_param = torch.zeros(B, A, L, K, device=dev)  # segment parameter of the closest point

        self.reset_idx(torch.arange(B, device=dev))

    # ------------------------------------------------------------------ resets
    def reseed(self, env_ids: torch.Tensor, seeds: torch.Tensor) -> None:
        """Gives worlds new seeds and restarts their episode count (the next reset is episode 0)."""
        self.world_seed[env_ids] = seeds.to(self.device, torch.int64)
        self.episode[env_ids] = 0

    def reset_idx(self, env_ids: torch.Tensor) -> None:
        """Draws new scenes for the given worlds and puts their arms in the start pose.

        Args:
            env_ids: Indices of the worlds to reset, ``(m,)`` int64.
        """
        if env_ids.numel() == 0:
            return
        keys = stream_keys(self.world_seed[env_ids], self.episode[env_ids])
        self.episode[env_ids] += 1
        m = env_ids.shape[0]
        picker = self.arms[0]

        # Bunch and the pose that reaches it
        stem, goal_q = sample_targets(picker, self.scene, keys, self.scene.ground_z)
        self.stem_point[env_ids] = stem
        self.goal_q[env_ids] = goal_q

        # Obstacles: clear of the stem, of every arm's start pose and of the picker's goal pose
        start_capsules = torch.stack([arm.link_segments(arm.start_q) for arm in self.arms])  # (A, L, 2, 3)
        goal_capsules = picker.link_segments(goal_q)  # (m, L, 2, 3)
        keep_clear = torch.cat((start_capsules.reshape(1, -1, 2, 3).expand(m, -1, 2, 3), goal_capsules), dim=1)
        radii = torch.cat((self.link_radii.reshape(-1), picker.link_radii))
        gaps = torch.cat(
            (
                torch.full((self.num_arms * self.n_capsules,), self.scene.start_clearance, device=self.device),
                torch.full((self.n_capsules,), self.scene.goal_clearance, device=self.device),
            )
        )
        start_tool = picker.joint_positions(picker.start_q)[-1].expand(m, 3)
        obstacles = sample_obstacles(self.scene, keys, start_tool, stem, stem.unsqueeze(1), keep_clear, radii, gaps)
        for name in ("centre", "rotation", "half_extents", "flexible", "present"):
            getattr(self.obstacles, name)[env_ids] = getattr(obstacles, name)
        self.obstacle_support[env_ids] = obstacles.support

        # Arms back to the start pose
        self.q[env_ids] = self.start_q
        points, capsules = self._kinematics(self.q[env_ids])
        self.joint_points[env_ids] = points
        self.link_capsules[env_ids] = capsules
        gap, param = self._obstacle_distance(capsules, env_ids)
        self.obstacle_gap[env_ids] = gap
        self.closest_param[env_ids] = param

    # ------------------------------------------------------------------ motion
    def move(self, actions: torch.Tensor) -> None:
        """Moves every arm by ``actions`` (in [-1, 1], scaled to the step limit), inside joint limits.

        Args:
            actions: ``(B, A, n)``.
        """
        step = actions.clamp(-1.0, 1.0) * self.action_step
        self.q = torch.maximum(torch.minimum(self.q + step, self.joint_upper), self.joint_lower)
        self.joint_points, self.link_capsules = self._kinematics(self.q)
        self.obstacle_gap, self.closest_param = self._obstacle_distance(self.link_capsules)

    @property
    def tool_point(self) -> torch.Tensor:
        """Tool points, ``(B, A, 3)``."""
        return self.joint_points[..., -1, :]

    # ------------------------------------------------------------------ contacts
    def ground_gap(self) -> torch.Tensor:
        """Smallest gap between each arm's capsules and the deck, ``(B, A)``."""
        lowest = self.link_capsules[..., 2].amin(dim=-1)  # (B, A, L)
        return (lowest - self.link_radii - self.scene.ground_z).amin(dim=-1)

    def contacts(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Terminal contacts and flexible penetration of every arm.

        Returns:
            ``(collided, flexible_penetration)``: ``(B, A)`` bool — touching a rigid obstacle or the
            deck (a flexible obstacle outside flexible mode counts as rigid) — and ``(B, A)`` summed
            penetration depth into flexible obstacles (m), zero outside flexible mode.
        """
        touching = self.obstacle_gap < 0  # (B, A, L, K)
        flexible = self.obstacles.flexible[:, None, None, :]
        collided = (touching & ~flexible).flatten(2).any(dim=-1) | (self.ground_gap() < 0)
        penetration = torch.zeros(self.num_worlds, self.num_arms, device=self.device)
        if self.scene.flexible:
            pushed = touching & flexible
            if bool(pushed.any()):
                penetration = self._flexible_penetration(pushed)
        return collided, penetration

    def _flexible_penetration(self, pushed: torch.Tensor) -> torch.Tensor:
        """Penetration depth of capsules into flexible obstacles, summed per arm, ``(B, A)``."""
        w, a, link, k = pushed.nonzero(as_tuple=True)
        gap = self.obstacle_gap[w, a, link, k]
        radius = self.link_radii[a, link]
        segment = self.link_capsules[w, a, link]
        depth = radius - (gap + radius).clamp_min(0.0)  # capsule penetration while the axis is outside
        inside = (gap + radius) <= 0
        axis_depth = segment_obb_penetration(
            segment[:, 0],
            segment[:, 1],
            self.obstacles.centre[w, k],
            self.obstacles.rotation[w, k],
            self.obstacles.half_extents[w, k],
        )
        depth = torch.where(inside, radius + axis_depth, depth)
        penetration = torch.zeros(self.num_worlds, self.num_arms, device=self.device)
        return penetration.index_put_((w, a), depth, accumulate=True)

    # ------------------------------------------------------------------ internals
    def _kinematics(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint points ``(m, A, n + 1, 3)`` and capsule segments ``(m, A, L, 2, 3)`` of ``q`` ``(m, A, n)``."""
        points = torch.stack([arm.joint_positions(q[:, i]) for i, arm in enumerate(self.arms)], dim=1)
        capsules = torch.stack([arm.segments_from_points(points[:, i]) for i, arm in enumerate(self.arms)], dim=1)
        return points, capsules

    def _obstacle_distance(self, capsules: torch.Tensor, env_ids: torch.Tensor | None = None):
        """Capsule–obstacle distances and closest segment parameters, each ``(m, A, L, K)``."""
        obstacles = self.obstacles
        select = (lambda x: x) if env_ids is None else (lambda x: x[env_ids])
        centre = select(obstacles.centre)[:, None, None]  # (m, 1, 1, K, 3)
        rotation = select(obstacles.rotation)[:, None, None]
        half = select(obstacles.half_extents)[:, None, None]
        return capsule_obb_distance(
            capsules[..., 0, :].unsqueeze(-2),
            capsules[..., 1, :].unsqueeze(-2),
            self.link_radii[None, :, :, None],
            centre,
            rotation,
            half,
        )
