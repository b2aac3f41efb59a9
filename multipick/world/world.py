"""The batched world: ``B`` independent worlds of arms, a grape bunch and obstacles, as tensors."""

from __future__ import annotations

import math

import torch

from multipick.geometry.distance import capsule_capsule_distance, capsule_obb_distance, segment_obb_penetration
from multipick.robot.arm import Arm
from multipick.world.config import SceneConfig
from multipick.world.random import stream_keys, world_seeds
from multipick.world.scene import Obstacles, sample_obstacles, sample_targets, target_round

# Gap reported for capsule–obstacle pairs beyond any use (observations clip well below it).
FAR = 10.0
# Most worlds whose scenes are drawn in one call.
DRAW_CHUNK = 32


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
        compile: Fuse the move (kinematics and distances) into one kernel with ``torch.compile``.
    """

    def __init__(
        self, arms: list[Arm], scene: SceneConfig, num_worlds: int, seed: int = 0, device="cpu", compile: bool = False
    ):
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
        self._move = torch.compile(self._moved, dynamic=False) if compile else self._moved
        # Scene draws run on fixed-size chunks of worlds, so a compiled draw never meets a new shape
        self.draw_chunk = min(num_worlds, DRAW_CHUNK)
        self._target_round = torch.compile(target_round, dynamic=False) if compile else target_round
        self._draw_obstacles = torch.compile(self._obstacles_for, dynamic=False) if compile else self._obstacles_for
        start_points, start_capsules = self._kinematics(self.start_q.unsqueeze(0))
        self.start_points = start_points[0]  # (A, n + 1, 3) joint points of the start pose
        self.start_capsules = start_capsules[0]  # (A, L, 2, 3)
        # Capsules obstacles keep clear of: every arm's start pose, then the picker's goal pose
        self._keep_clear_radii = torch.cat((self.link_radii.reshape(-1), self.link_radii[0]))
        self._keep_clear_gaps = torch.cat(
            (
                torch.full((A * L,), scene.start_clearance, device=dev),
                torch.full((L,), scene.goal_clearance, device=dev),
            )
        )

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
        self.rigid_contact = torch.zeros(B, A, dtype=torch.bool, device=dev)  # touching a rigid obstacle or the deck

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
        stem, goal_q, obstacles, gap, param = self._draw_scenes(keys)
        self.stem_point[env_ids] = stem
        self.goal_q[env_ids] = goal_q
        for name in ("centre", "rotation", "half_extents", "flexible", "present"):
            getattr(self.obstacles, name)[env_ids] = getattr(obstacles, name)
        self.obstacle_support[env_ids] = obstacles.support
        self.q[env_ids] = self.start_q
        self.joint_points[env_ids] = self.start_points
        self.link_capsules[env_ids] = self.start_capsules
        self.obstacle_gap[env_ids] = gap
        self.closest_param[env_ids] = param
        self.rigid_contact[env_ids] = False  # the start pose keeps clear of obstacles and the deck

    def _draw_scenes(self, keys: torch.Tensor):
        """New scenes for the streams ``keys`` ``(m,)``: stem points, goal poses, obstacles, start-pose gaps.

        The worlds are drawn in chunks of :attr:`draw_chunk` (the last one padded by repeating its
        last key), so that the compiled draws always see the same shapes.
        """
        m, chunk = keys.shape[0], self.draw_chunk
        padded = torch.cat((keys, keys[-1:].expand((-m) % chunk)))
        parts = []
        for start in range(0, padded.shape[0], chunk):
            block = padded[start : start + chunk]
            stem, goal_q = sample_targets(self.arms[0], self.scene, block, self.start_points[0], self._target_round)
            parts.append((stem, goal_q, *self._draw_obstacles(block, stem, goal_q)))
        stem, goal_q, centre, rotation, half, flexible, present, gap, param = (
            torch.cat(field)[:m] for field in zip(*parts)
        )
        return stem, goal_q, Obstacles(centre, rotation, half, flexible, present), gap, param

    def _obstacles_for(self, keys: torch.Tensor, stem: torch.Tensor, goal_q: torch.Tensor):
        """Obstacles of new scenes, clear of the stem, every arm's start pose and the picker's goal
        pose, and the start pose's contact geometry among them."""
        m = keys.shape[0]
        goal_capsules = self.arms[0].link_segments(goal_q)  # (m, L, 2, 3)
        keep_clear = torch.cat((self.start_capsules.reshape(1, -1, 2, 3).expand(m, -1, 2, 3), goal_capsules), dim=1)
        obstacles = sample_obstacles(
            self.scene, keys, self.start_points[0, -1].expand(m, 3), stem, stem.unsqueeze(1), keep_clear,
            self._keep_clear_radii, self._keep_clear_gaps,
        )  # fmt: skip
        gap, param = self._capsule_obstacle_distance(
            self.start_capsules.expand(m, -1, -1, -1, -1), obstacles.centre, obstacles.rotation, obstacles.half_extents
        )
        o = obstacles
        return o.centre, o.rotation, o.half_extents, o.flexible, o.present, gap, param

    # ------------------------------------------------------------------ motion
    def move(self, actions: torch.Tensor) -> None:
        """Moves every arm by ``actions`` (in [-1, 1], scaled to the step limit), inside joint limits.

        Args:
            actions: ``(B, A, n)``.
        """
        obstacles = self.obstacles
        moved = self._move(self.q, actions, obstacles.centre, obstacles.rotation, obstacles.half_extents, obstacles.flexible)
        self.q, self.joint_points, self.link_capsules, self.obstacle_gap, self.closest_param, self.rigid_contact = moved

    def _moved(self, q, actions, centre, rotation, half_extents, flexible):
        """Configuration, joint points, capsules, obstacle distances, closest parameters and rigid contacts after a move."""
        q = torch.maximum(torch.minimum(q + actions.clamp(-1.0, 1.0) * self.action_step, self.joint_upper), self.joint_lower)
        points, capsules = self._kinematics(q)
        gap, param = self._capsule_obstacle_distance(capsules, centre, rotation, half_extents)
        touching = gap < 0  # (B, A, L, K)
        # Outside flexible mode every obstacle counts as rigid
        touching_rigid = touching & ~flexible[:, None, None, :] if self.scene.flexible else touching
        deck_gap = (capsules[..., 2].amin(dim=-1) - self.link_radii - self.scene.ground_z).amin(dim=-1)
        rigid_contact = touching_rigid.flatten(2).any(dim=-1) | (deck_gap < 0)  # (B, A)
        if self.num_arms > 1:
            rigid_contact = rigid_contact | (self.arm_gaps(capsules) < 0)
        return q, points, capsules, gap, param, rigid_contact

    def arm_gaps(self, capsules: torch.Tensor) -> torch.Tensor:
        """Smallest gap between each arm's capsules and any other arm's, ``(B, A)`` (exact segment–segment).

        Args:
            capsules: Capsule segments of every arm, ``(B, A, L, 2, 3)``.
        """
        A = self.num_arms
        radii = self.link_radii  # (A, L)
        gaps = [torch.full(capsules.shape[:1], FAR, device=capsules.device) for _ in range(A)]
        for i in range(A):
            for j in range(i + 1, A):
                gap = capsule_capsule_distance(
                    capsules[:, i, :, None, 0], capsules[:, i, :, None, 1], radii[i][:, None],
                    capsules[:, j, None, :, 0], capsules[:, j, None, :, 1], radii[j][None, :],
                ).flatten(1).amin(dim=-1)  # (B,) over every capsule pair  # fmt: skip
                gaps[i] = torch.minimum(gaps[i], gap)
                gaps[j] = torch.minimum(gaps[j], gap)
        return torch.stack(gaps, dim=1)

    @property
    def tool_point(self) -> torch.Tensor:
        """Tool points, ``(B, A, 3)``."""
        return self.joint_points[..., -1, :]

    # ------------------------------------------------------------------ contacts
    def contacts(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Terminal contacts and flexible penetration of every arm after the last move.

        Returns:
            ``(collided, flexible_penetration)``: ``(B, A)`` bool — touching a rigid obstacle or the
            deck (obstacles are all rigid outside flexible mode) — and ``(B, A)`` summed penetration
            depth into flexible obstacles (m).
        """
        penetration = torch.zeros(self.num_worlds, self.num_arms, device=self.device)
        if self.scene.flexible:
            pushed = (self.obstacle_gap < 0) & self.obstacles.flexible[:, None, None, :]
            if bool(pushed.any()):
                penetration = self._flexible_penetration(pushed)
        return self.rigid_contact, penetration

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

    def _capsule_obstacle_distance(self, capsules, centre, rotation, half_extents):
        """Distances ``(m, A, L, K)`` between capsules ``(m, A, L, 2, 3)`` and boxes ``(m, K, ...)``."""
        return capsule_obb_distance(
            capsules[..., 0, :].unsqueeze(-2),
            capsules[..., 1, :].unsqueeze(-2),
            self.link_radii[None, :, :, None],
            centre[:, None, None],
            rotation[:, None, None],
            half_extents[:, None, None],
        )
