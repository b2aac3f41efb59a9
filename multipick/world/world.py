"""The batched world: ``B`` independent worlds of arms, grape bunches, a collection box and obstacles."""

from __future__ import annotations

import math

import torch

from multipick.compiling import compiled
from multipick.configuration import check_range
from multipick.geometry.distance import (
    capsule_capsule_distance,
    capsule_obb_distance,
    obb_support_half_widths,
    segment_obb_penetration,
)
from multipick.robot.arm import Arm
from multipick.world.ahead_of_time import AheadOfTimeKernel
from multipick.world.config import SceneConfig
from multipick.world.next_scenes import NextScenes
from multipick.world.random import stream_keys, world_seeds
from multipick.world.scene import (
    Obstacles,
    assign_cells,
    box_bounds,
    bunch_round,
    capsule_fixture_gap,
    fixture_gap,
    grid_cells,
    sample_bunches,
    sample_obstacles,
)

# Gap reported for pairs beyond any use (observations clip well below it).
FAR = 10.0
# Gap (m) that covers the float rounding of a computed gap: a clearance must exceed a move's reach
# by it to rule out the move's contact.
CLEARANCE_SLACK = 1e-4
# Most worlds whose scenes are drawn in one call.
DRAW_CHUNK = 128
ROLES = ("picker", "collector")


def worlds_last(x: torch.Tensor) -> torch.Tensor:
    """``x`` ``(B, ...)`` as a view of a copy laid out worlds last, ``(..., B)``, with the same shape.

    The geometry a step computes (arm points and capsules, obstacle boxes, their distances) is
    stored this way: a compiled kernel then runs its loops over the worlds, with vector loads of
    consecutive worlds, rather than over a world's few links or obstacle slots.
    """
    return x.movedim(0, -1).contiguous().movedim(-1, 0)


class World:
    """``B`` worlds with ``A`` arms on one platform, ``N`` bunches and ``K`` obstacle slots each.

    Every tensor has the world index first. ``reset_idx`` redraws the scenes of the given worlds
    only, each from its own seeded stream (world ``i`` of a run seeded ``s`` has seed ``s + i``).

    The ``picker`` arm cuts stems; the ``collector`` arm holds bunches below the stem and carries
    them to the cells of the collection box, which exists whenever there is a collector. While
    :attr:`carrying` is set, a cut bunch hangs from the collector's gripper as a vertical capsule
    that collides like a link.

    Shapes: ``n`` joints per arm, ``L`` capsules per arm, ``N`` bunches, ``K`` obstacle slots,
    ``C`` grid cells.

    Args:
        arms: One arm per agent (all with the same number of joints and capsules).
        roles: Each arm's role, ``picker`` or ``collector`` (at most one of each).
        scene: Scene configuration.
        num_worlds: ``B``.
        seed: Run seed.
        device: Torch device of every tensor.
        compile: Fuse the move (kinematics and distances) into one kernel with ``torch.compile``.
        start_holding: Start every episode with the collector in its pose at the first bunch's hold
            point, carrying that bunch (the ``collect`` task).
    """

    def __init__(
        self,
        arms: list[Arm],
        roles: tuple[str, ...],
        scene: SceneConfig,
        num_worlds: int,
        seed: int = 0,
        device="cpu",
        compile: bool = False,
        start_holding: bool = False,
    ):
        if num_worlds < 1:
            raise ValueError(f"num_worlds={num_worlds} must be >= 1")
        if len({(arm.n_joints, arm.n_capsules) for arm in arms}) != 1:
            raise ValueError("all arms of a world need the same number of joints and capsules")
        if len(roles) != len(arms) or len(set(roles)) != len(roles) or not set(roles) <= set(ROLES):
            raise ValueError(f"roles={roles!r} must name each arm once, from {ROLES!r}")
        self.device = dev = torch.device(device)
        self.arms = [arm.to(dev) for arm in arms]
        self.roles = tuple(roles)
        self.picker = roles.index("picker") if "picker" in roles else None
        self.collector = roles.index("collector") if "collector" in roles else None
        if start_holding and self.collector is None:
            raise ValueError("start_holding needs a collector arm")
        self.start_holding = start_holding
        self.scene = scene
        self.num_worlds = B = num_worlds
        self.num_arms = A = len(arms)
        self.n_joints = n = arms[0].n_joints
        self.n_capsules = L = arms[0].n_capsules
        self.num_bunches = N = scene.num_bunches
        K = scene.num_obstacles
        self.action_step = math.radians(scene.action_step_deg)
        self.joint_lower = torch.stack([arm.joint_lower for arm in self.arms])  # (A, n)
        self.joint_upper = torch.stack([arm.joint_upper for arm in self.arms])  # (A, n)
        self.start_q = torch.stack([arm.start_q for arm in self.arms])  # (A, n) home pose of every arm
        self.link_radii = torch.stack([arm.link_radii for arm in self.arms])  # (A, L)
        self.joint_reach = torch.stack([arm.joint_reach for arm in self.arms])  # (A, n) bound of a joint's lever (m)
        start_points, _, _ = self._kinematics(self.start_q.unsqueeze(0))
        self.start_points = start_points[0]  # (A, n + 1, 3) joint points of the home pose
        self.home_tool = self.start_points[:, -1]  # (A, 3)

        # Grid collection box: a solid block on the deck, cells on its top
        self.box = box_bounds(scene, dev) if self.collector is not None else None
        self.cell_point = grid_cells(scene, dev)  # (C, 3) where a bunch is released into each cell
        self.num_cells = C = self.cell_point.shape[0]
        if self.collector is not None:
            if N > C:
                raise ValueError(f"num_bunches={N} needs as many free cells; the box has {C} (grid_rows x grid_cols)")
            self.cell_q = self._cell_poses()  # (C, n) the collector's pose at each cell
        else:
            self.cell_q = torch.zeros(C, n, device=dev)

        # Compiled as separate kernels: fused into one, the distance kernel recomputes the kinematics
        # for every capsule–box pair and each part slows the others (measured on CPU, 4096 worlds)
        self._kernels = tuple(
            compiled(f, dev, compile)
            for f in (self._kinematics, self._capsule_obstacle_distance, self._arm_contacts, self._bunch_contacts)
        )
        self._move_kinematics = compiled(self._moved_kinematics, dev, compile)  # the step's: the action applied in the kernel
        # Scene draws run on fixed-size chunks of worlds, so a compiled draw never meets a new shape
        self.draw_chunk = min(num_worlds, DRAW_CHUNK)
        self._bunch_round = compiled(bunch_round, dev, compile)
        self._draw_obstacles = compiled(self._obstacles_for, dev, compile)

        # Streams
        self.world_seed = world_seeds(seed, B, dev)  # (B,)
        self.episode = torch.zeros(B, dtype=torch.int64, device=dev)  # (B,) episode index of each world
        self.next_key = stream_keys(self.world_seed, self.episode)  # (B,) stream key of each world's next scene

        # Arms
        self.episode_start_q = self.start_q.expand(B, A, n).clone()  # (B, A, n) pose each episode starts in
        self.q = self.episode_start_q.clone()  # (B, A, n)
        # Geometry is stored worlds last (see worlds_last), as the compiled move kernels leave it
        self.joint_points = worlds_last(torch.zeros(B, A, n + 1, 3, device=dev))  # every joint origin and the tool point
        self.link_capsules = worlds_last(torch.zeros(B, A, L, 2, 3, device=dev))  # capsule segments (start, end)
        # Tool points (B, A, 3), the last joint points kept apart worlds first: eager arithmetic on a
        # view of the worlds-last points runs about ten times slower at 4096 worlds
        self.tool_point = torch.zeros(B, A, 3, device=dev)

        # Grapes: stem cutting points, hold points, assigned cells and each arm's pose at its point
        self.stem_point = torch.zeros(B, N, 3, device=dev)
        self.hold_point = torch.zeros(B, N, 3, device=dev)
        self.bunch_cell = torch.zeros(B, N, dtype=torch.int64, device=dev)
        self.goal_q = torch.zeros(B, N, A, n, device=dev)
        self.carrying = torch.zeros(B, dtype=torch.bool, device=dev)  # a cut bunch hangs from the gripper

        # Obstacles
        self.obstacles = Obstacles(
            centre=worlds_last(torch.zeros(B, K, 3, device=dev)),
            rotation=worlds_last(torch.eye(3, device=dev).expand(B, K, 3, 3)),
            half_extents=worlds_last(torch.zeros(B, K, 3, device=dev)),
            flexible=worlds_last(torch.zeros(B, K, dtype=torch.bool, device=dev)),
            present=worlds_last(torch.zeros(B, K, dtype=torch.bool, device=dev)),
        )
        self.obstacle_support = worlds_last(torch.zeros(B, K, 3, device=dev))  # half-widths along world axes
        self.next_scenes = NextScenes(B, dev)  # scenes drawn ahead (see reset_idx)
        self.obstacle_limit = K  # obstacle slots that are solid in a new episode (a training curriculum lowers it)
        self.solid: torch.Tensor | None = None  # (B, K) slots that repel and collide; None: all (no episode limited)

        # Contact geometry of the current configuration, (B, A, L, K) views of worlds-last storage as
        # a move leaves them (see _capsule_obstacle_distance), so a compiled step sees one layout
        self.obstacle_gap = torch.full((A, L, K, B), FAR, device=dev).permute(3, 0, 1, 2)  # capsule–obstacle distance
        self.closest_param = torch.zeros(A, L, K, B, device=dev).permute(3, 0, 1, 2)  # segment parameter of the closest point
        self.bunch_gap = torch.full((B, K), FAR, device=dev)  # carried bunch–obstacle distance
        self.rigid_contact = torch.zeros(B, A, dtype=torch.bool, device=dev)  # a terminal contact
        self.clearance = torch.zeros(B, A, device=dev)  # least gap to anything a terminal contact touches
        self.contact_kernel: AheadOfTimeKernel | None = None  # the compiled contact test of moves (compile_contact_test)

        self.reset_idx(torch.arange(B, device=dev))

    # ------------------------------------------------------------------ resets
    def reseed(self, env_ids: torch.Tensor, seeds: torch.Tensor, episodes: torch.Tensor | None = None) -> None:
        """Gives worlds new seeds and restarts their episode count.

        Args:
            env_ids: The worlds, ``(m,)``.
            seeds: Their new seeds, ``(m,)``.
            episodes: The episode index of each stream that their next reset draws, ``(m,)``
                (default 0: the stream's first episode).
        """
        self.world_seed[env_ids] = seeds.to(self.device, torch.int64)
        self.episode[env_ids] = 0 if episodes is None else episodes.to(self.device, torch.int64)
        self.next_key[env_ids] = stream_keys(self.world_seed[env_ids], self.episode[env_ids])

    def reset_idx(self, env_ids: torch.Tensor, draw_ahead: bool = False, again: torch.Tensor | None = None) -> None:
        """Draws new scenes for the given worlds and puts their arms in the episode's start pose.

        Args:
            env_ids: Indices of the worlds to reset, ``(m,)`` int64.
            draw_ahead: Take each world's scene from those drawn ahead (see :mod:`.next_scenes`) and
                top those up in full batches: the same scenes, drawn at less cost per world when a
                few worlds reset at a time, as in training. Worlds whose scene is not drawn ahead
                are drawn in the same batch.
            again: ``(m,)`` bool: these worlds play their last episode's scene again (their stream
                does not advance); None: every world draws its next scene.
        """
        if env_ids.numel() == 0:
            return
        episode = self.episode[env_ids]  # (m,) the stream episode each world draws
        seeds = self.world_seed[env_ids]
        if again is None:
            keys = self.next_key[env_ids]
        else:
            episode = (episode - again.to(episode.dtype)).clamp_min(0)
            keys = stream_keys(seeds, episode)
        self.episode[env_ids] = episode + 1
        self.next_key[env_ids] = stream_keys(seeds, episode + 1)
        if not draw_ahead:
            self._store_scenes(env_ids, self._draw_scenes(keys))
            return

        # The scenes still missing: those of worlds whose scene was not drawn ahead
        missing = (~self.next_scenes.ready(env_ids, keys)).nonzero(as_tuple=True)[0]
        needed = missing.numel()
        # Next scenes to draw with them: as many full batches as the worlds waiting for one allow
        next_keys, waiting = self._waiting_next_scenes()
        chunk = self.draw_chunk
        batches = max((needed + waiting.numel()) // chunk, -(-needed // chunk))
        ahead = waiting[: max(0, min(waiting.numel(), batches * chunk - needed))]
        drawn = self._draw_scenes(torch.cat((keys[missing], next_keys[ahead]))) if needed or ahead.numel() else []
        if needed == env_ids.numel():
            scenes = [field[:needed] for field in drawn]
        else:
            scenes = self.next_scenes.take(env_ids)
            for field, value in zip(scenes, drawn):
                field[missing] = value[:needed]
        if ahead.numel():
            self.next_scenes.store(ahead, next_keys[ahead], [field[needed:] for field in drawn])
        self._store_scenes(env_ids, scenes)

    def draw_next_scenes(self) -> None:
        """Draws ahead the next scene of every world that has none drawn (the first reset that draws
        ahead does this too): what a benchmark calls before it times resets that draw ahead."""
        next_keys, waiting = self._waiting_next_scenes()
        if waiting.numel():
            self.next_scenes.store(waiting, next_keys[waiting], self._draw_scenes(next_keys[waiting]))

    def _waiting_next_scenes(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Every world's next stream key ``(B,)`` and the worlds whose next scene is not drawn yet ``(w,)``."""
        return self.next_key, self.next_scenes.waiting(self.next_key)

    def _store_scenes(self, env_ids: torch.Tensor, scenes: list[torch.Tensor]) -> None:
        """Makes ``scenes`` (fields in the order of :attr:`_SCENE`, each ``(m, ...)``) the scenes of ``env_ids``."""
        for name, value in zip(self._SCENE, scenes):
            owner = self.obstacles if name in self._OBSTACLE else self
            getattr(owner, name)[env_ids] = value
        o, limit = self.obstacles, self.obstacle_limit
        self.obstacle_support[env_ids] = obb_support_half_widths(o.rotation[env_ids], o.half_extents[env_ids])
        self.episode_start_q[env_ids] = self.q[env_ids]
        self.carrying[env_ids] = self.start_holding
        if limit < self.scene.num_obstacles or self.solid is not None:
            if self.solid is None:
                self.solid = torch.ones_like(o.present)
            self.solid[env_ids] = torch.arange(self.scene.num_obstacles, device=self.device) < limit

    def limit_obstacles(self, limit: int) -> None:
        """Makes only the first ``limit`` obstacle slots solid in every episode that starts from now on
        (a training curriculum); episodes under way keep theirs. The obstacles of the other slots are
        there and seen as usual, but they neither repel (no obstacle penalty) nor collide. The scenes are the
        same whatever the limit, and ``limit = num_obstacles`` (the default) makes every obstacle solid.

        Raises:
            ValueError: for a limit outside [0, num_obstacles].
        """
        check_range("obstacle limit", limit, 0, self.scene.num_obstacles)
        self.obstacle_limit = int(limit)

    def _soft(self, flexible: torch.Tensor, solid: torch.Tensor | None) -> torch.Tensor:
        """Obstacles whose touch is not a collision, ``(m, K)``: flexible ones (in flexible mode) and those
        not solid (``solid`` None: every obstacle is)."""
        soft = flexible if self.scene.flexible else torch.zeros_like(flexible)
        return soft if solid is None else soft | ~solid

    # What :meth:`_configured` returns, by attribute name
    _GEOMETRY = (
        "q", "joint_points", "link_capsules", "tool_point", "obstacle_gap", "closest_param", "bunch_gap", "rigid_contact",
        "clearance",
    )  # fmt: skip
    # A scene's fields, as :meth:`_draw_scenes` returns them (obstacle fields belong to :attr:`obstacles`)
    _OBSTACLE = ("centre", "rotation", "half_extents", "flexible", "present")
    _SCENE = ("stem_point", "hold_point", "bunch_cell", "goal_q", *_OBSTACLE, *_GEOMETRY)

    def place_arms(self, env_ids: torch.Tensor, q: torch.Tensor) -> None:
        """Puts the arms of the given worlds in configuration ``q`` ``(m, A, n)`` and updates their contacts."""
        o = self.obstacles
        geometry = self._configured(
            q.to(self.device), o.centre[env_ids], o.rotation[env_ids], o.half_extents[env_ids],
            self._soft(o.flexible[env_ids], None if self.solid is None else self.solid[env_ids]),
            self.carrying[env_ids],
        )  # fmt: skip
        for name, value in zip(self._GEOMETRY, geometry):
            getattr(self, name)[env_ids] = value

    def start_episodes_at(self, env_ids: torch.Tensor, q: torch.Tensor, carrying: bool) -> None:
        """Starts the episodes of the given worlds in configuration ``q`` ``(m, A, n)`` instead of the
        start pose, the collector holding a bunch if ``carrying`` (recordings draw frame 0 from it:
        ``episode_start_q``)."""
        self.carrying[env_ids] = carrying
        self.place_arms(env_ids, q)
        self.episode_start_q[env_ids] = self.q[env_ids]

    def shift_platform(self, env_ids: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        """Drives the platform of the given worlds by ``offset`` ``(m, 3)`` (m) and puts their arms in the
        episode's start pose; returns which of them still reach every target, ``(m,)``.

        The arms, the deck and the collection box ride on the platform, so the vine moves the other
        way: stems, hold points and obstacles are translated by ``-offset`` in the platform's frame.
        The inverse-kinematics pose of every arm at its points is solved again (nearest the old one);
        where a point is out of reach the old pose stays and the world is reported as not reaching.
        """
        offset = offset.to(self.device, self.stem_point.dtype)
        self.stem_point[env_ids] -= offset[:, None]
        self.hold_point[env_ids] -= offset[:, None]
        present = self.obstacles.present[env_ids].unsqueeze(-1)
        self.obstacles.centre[env_ids] -= torch.where(present, offset[:, None], torch.zeros_like(offset[:, None]))
        reaches = torch.ones(env_ids.shape[0], dtype=torch.bool, device=self.device)
        for a, role in enumerate(self.roles):
            points = self.stem_point[env_ids] if role == "picker" else self.hold_point[env_ids]
            q, found = self.arms[a].inverse(points, reference=self.goal_q[env_ids, :, a])
            self.goal_q[env_ids, :, a] = torch.where(found.unsqueeze(-1), q, self.goal_q[env_ids, :, a])
            reaches &= found.all(dim=-1)
        self.carrying[env_ids] = self.start_holding
        self.place_arms(env_ids, self.episode_start_q[env_ids])
        return reaches

    def _draw_scenes(self, keys: torch.Tensor) -> list[torch.Tensor]:
        """New scenes for the streams ``keys`` ``(m,)``: the fields of :attr:`_SCENE`, each ``(m, ...)``
        (stems, hold points, cells, goal poses, obstacles and the start pose's geometry).

        The worlds are drawn in chunks of :attr:`draw_chunk` (the last one padded by repeating its
        last key), so that the compiled draws always see the same shapes.
        """
        m, chunk = keys.shape[0], self.draw_chunk
        padded = torch.cat((keys, keys[-1:].expand((-m) % chunk)))
        parts = []
        for start in range(0, padded.shape[0], chunk):
            block = padded[start : start + chunk]
            stem, hold, goal_q = sample_bunches(
                self.arms, self.roles, self.scene, block, self.start_points, self.box, self._bunch_round
            )
            cells = assign_cells(block, self.num_bunches, self.num_cells)
            *obstacles, start_q = self._draw_obstacles(block, stem, hold, cells, goal_q)
            centre, rotation, half_extents, flexible, present = obstacles
            # The start pose's geometry, by the move's own (compiled) kernels: a draw of the whole
            # batch shares their compiled code, and the draw's own graph stays small
            carrying = torch.full((chunk,), self.start_holding, device=self.device)
            soft = self._soft(flexible & present, None)
            geometry = self._configured(start_q, centre, rotation, half_extents, soft, carrying, self._kernels)
            parts.append((stem, hold, cells, goal_q, *obstacles, *geometry))
        return [torch.cat(field)[:m] for field in zip(*parts)]

    def _obstacles_for(self, keys, stem, hold, cells, goal_q):
        """Obstacles of new scenes near each arm's way to its targets, clear of every target and pose,
        and the episode's start pose.

        Slot ``k`` lies near line ``k mod (N · A)``: from arm ``a``'s start tool point to its point
        of bunch ``j`` (the stem for the picker, the hold point for the collector), or, when the
        collector starts holding a bunch, from there to the bunch's cell. Obstacles keep clear of
        every stem, hold point and assigned cell, of the hanging bunches, of every arm's start pose,
        and of every arm's pose at its targets.
        """
        m, N, A, L, K = keys.shape[0], self.num_bunches, self.num_arms, self.n_capsules, self.scene.num_obstacles
        scene = self.scene
        start_q = self.start_q.expand(m, -1, -1).clone()
        if self.start_holding:
            start_q[:, self.collector] = goal_q[:, 0, self.collector]
        start_points, start_capsules, _ = self._kinematics(start_q)  # (m, A, n + 1, 3), (m, A, L, 2, 3)
        targets = torch.stack([stem if role == "picker" else hold for role in self.roles], dim=2)  # (m, N, A, 3)
        keep_targets = [stem, hold]
        keep_capsules = [start_capsules.reshape(m, A * L, 2, 3)]
        keep_radii = [self.link_radii.reshape(-1)]
        keep_gaps = [torch.full((A * L,), scene.start_clearance, device=self.device)]
        for a, arm in enumerate(self.arms):
            keep_capsules.append(arm.link_segments(goal_q[:, :, a]).reshape(m, N * L, 2, 3))
            keep_radii.append(self.link_radii[a].repeat(N))
            keep_gaps.append(torch.full((N * L,), scene.goal_clearance, device=self.device))
        drop = torch.tensor([0.0, 0.0, scene.bunch_length], device=self.device)
        bunches = [torch.stack((hold, hold - drop), dim=2)]  # (m, N, 2, 3) hanging bunches
        if self.collector is not None:
            cell_point = self.cell_point[cells]  # (m, N, 3)
            keep_targets.append(cell_point)
            keep_capsules.append(self.arms[self.collector].link_segments(self.cell_q[cells]).reshape(m, N * L, 2, 3))
            keep_radii.append(self.link_radii[self.collector].repeat(N))
            keep_gaps.append(torch.full((N * L,), scene.goal_clearance, device=self.device))
            bunches.append(torch.stack((cell_point, cell_point - drop), dim=2))  # placed bunches
        bunches = torch.cat(bunches, dim=1)
        keep_capsules.append(bunches)
        keep_radii.append(torch.full((bunches.shape[1],), scene.bunch_radius, device=self.device))
        keep_gaps.append(torch.full((bunches.shape[1],), scene.goal_clearance, device=self.device))

        # Lines the obstacles crowd: each arm's way to each of its targets
        if self.start_holding:
            line_start = start_points[:, self.collector, -1].unsqueeze(1)  # (m, 1, 3)
            line_end = self.cell_point[cells[:, :1]]
        else:
            line_start = start_points[:, None, :, -1].expand(m, N, A, 3).reshape(m, N * A, 3)
            line_end = targets.reshape(m, N * A, 3)
        slot_line = torch.arange(K, device=self.device) % line_start.shape[1]
        obstacles = sample_obstacles(
            scene, keys, line_start[:, slot_line], line_end[:, slot_line], torch.cat(keep_targets, dim=1),
            torch.cat(keep_capsules, dim=1), torch.cat(keep_radii), torch.cat(keep_gaps),
        )  # fmt: skip
        o = obstacles
        return o.centre, o.rotation, o.half_extents, o.flexible, o.present, start_q

    def _cell_poses(self) -> torch.Tensor:
        """The collector's inverse-kinematics pose at every cell; a cell it cannot reach is a ``ValueError``."""
        arm = self.arms[self.collector]
        q, reachable = arm.inverse(self.cell_point)
        drop = torch.tensor([0.0, 0.0, self.scene.bunch_length], device=self.device)
        bunch = torch.stack((self.cell_point, self.cell_point - drop), dim=1)  # (C, 2, 3)
        clearance = torch.minimum(
            fixture_gap(arm.link_segments(q), arm.link_radii, self.scene, self.box),
            fixture_gap(bunch.unsqueeze(1), torch.full((1,), self.scene.bunch_radius, device=self.device),
                        self.scene, self.box),
        )  # fmt: skip
        bad = ~reachable | (clearance < 0)
        if bool(bad.any()):
            cell = int(bad.nonzero()[0, 0])
            row, col = divmod(cell, self.scene.grid_cols)
            point = [round(v, 3) for v in self.cell_point[cell].tolist()]
            raise ValueError(
                f"grid cell (row {row}, col {col}) at {point} is out of the collector's reach or its pose touches the "
                "deck or the box; move the box (box_centre, box_top_z, place_height) or the collector's base"
            )
        return q

    # ------------------------------------------------------------------ motion
    def move(self, actions: torch.Tensor) -> None:
        """Moves every arm by ``actions`` (in [-1, 1], scaled to the step limit), inside joint limits.

        Args:
            actions: ``(B, A, n)``.
        """
        o = self.obstacles
        soft = self._soft(o.flexible, self.solid)
        q, *posed = self._move_kinematics(actions)
        geometry = self._configured(q, o.centre, o.rotation, o.half_extents, soft, self.carrying, self._kernels, posed)
        for name, value in zip(self._GEOMETRY, geometry):
            setattr(self, name, value)

    def geometry(self) -> tuple[torch.Tensor, ...]:
        """The arms' current configuration and contact geometry, in the order of :attr:`_GEOMETRY`
        (the tensors themselves: :meth:`move` replaces them, so they keep this state after it)."""
        return tuple(getattr(self, name) for name in self._GEOMETRY)

    def undo_move(self, env_ids: torch.Tensor, before: tuple[torch.Tensor, ...]) -> None:
        """Puts the arms of the given worlds back where they stood in ``before`` (a :meth:`geometry`
        taken before the last :meth:`move`), with that pose's contacts."""
        for name, value in zip(self._GEOMETRY, before):
            getattr(self, name)[env_ids] = value[env_ids]

    def moved_q(self, actions: torch.Tensor, q: torch.Tensor | None = None) -> torch.Tensor:
        """The joint angles that :meth:`move` would reach: ``q + actions × step``, inside joint limits.

        Args:
            actions: ``(m, A, n)``, or candidates ``(m, C, A, n)``.
            q: The joint angles moved from, ``(m, A, n)`` (default: every world's, ``m = B``).
        """
        q = self.q if q is None else q
        q = q if actions.dim() == 3 else q.unsqueeze(1)
        return torch.maximum(torch.minimum(q + actions.clamp(-1.0, 1.0) * self.action_step, self.joint_upper), self.joint_lower)

    def contact_if_moved(
        self, actions: torch.Tensor, env_ids: torch.Tensor | None = None, compiled: bool = False
    ) -> torch.Tensor:
        """Whether each arm would be in a terminal contact after each candidate move; nothing moves.

        The same contact test as :meth:`move` and :meth:`contacts` (rigid obstacles, the deck, the
        box, the other arm, the carried bunch), for ``C`` candidate actions of each world at once.
        A move whose reach (see :meth:`move_reach`) stays below the world's :attr:`clearance`
        touches nothing and is not tested: only the others run through the full test.

        Args:
            actions: Candidate actions of every arm, ``(m, C, A, n)``.
            env_ids: The ``m`` worlds tested, ``(m,)`` (default: all of them).
            compiled: Run the full test through one kernel compiled ahead of time for any number of
                moves (see :meth:`compile_contact_test`) instead of eagerly.

        Returns:
            ``(m, C, A)`` bool.
        """
        # index_select, not indexing: a few microseconds less a call, which the shield makes every step
        ids = torch.arange(self.num_worlds, device=self.device) if env_ids is None else env_ids
        q_from = self.q.index_select(0, ids)  # (m, A, n)
        q = self.moved_q(actions, q_from)  # (m, C, A, n)
        # Every arm moves at once, so the arms' reaches add up (two arms close in on each other)
        reach = self.move_reach(q_from.unsqueeze(1), q).sum(dim=-1)  # (m, C)
        unsure = reach + CLEARANCE_SLACK >= self.clearance.index_select(0, ids).amin(dim=-1, keepdim=True)  # (m, C)
        rows = unsure.flatten().nonzero().squeeze(-1)  # (u,) the unsure moves, as world × C + candidate
        contact = torch.zeros(unsure.numel(), self.num_arms, dtype=torch.bool, device=self.device)  # (m C, A)
        if rows.numel() > 0:
            tested = ids.index_select(0, rows.div(unsure.shape[1], rounding_mode="floor"))  # (u,)
            moved = q.flatten(0, 1).index_select(0, rows)  # (u, A, n)
            test = compiled_rigid_contact if compiled else rigid_contact
            contact.index_copy_(0, rows, test(self, moved, tested))
        return contact.view(*unsure.shape, self.num_arms)

    def compile_contact_test(self) -> float:
        """Compiles the kernel of ``contact_if_moved(..., compiled=True)`` ahead of time (for any
        number of moves of this world's fixed settings), or loads it from the cache folder; its wall
        time (s).

        On two CPU cores exporting takes ~6 s and compiling about a minute; a kernel compiled before
        (by any process, see :mod:`multipick.world.ahead_of_time`) loads at once. The full test of
        one move then costs ~0.1 instead of ~1.4 ms eagerly, of 1000 moves ~1.8 instead of ~6.6 ms
        (the kernel alone); through :meth:`contact_if_moved` on 1000 ``pick`` worlds, 65 candidate
        moves of one world cost ~0.65 instead of ~1.9 ms, one move of each world ~0.8 instead of
        ~2.3 ms, with the same contacts.
        """
        ids = torch.arange(2, device=self.device) % self.num_worlds
        with torch.inference_mode():
            rows = (self.q.index_select(0, ids), *_scene_rows(self, ids))
        self.contact_kernel = AheadOfTimeKernel(lambda *moves: _configured_contact(self, *moves), rows, "contact")
        return self.contact_kernel.seconds

    def move_reach(self, q_from: torch.Tensor, q_to: torch.Tensor) -> torch.Tensor:
        """Upper bound of how far any point of each arm's capsules moves from ``q_from`` to ``q_to``
        ``(..., A, n)``: ``Σ_j |Δq_j| · joint_reach[j]``, ``(..., A)`` (m).

        Every gap between an arm and an obstacle, the deck or the box shrinks by at most its arm's
        reach (the collector's carried bunch hangs from its tool point), and a gap between two arms
        by at most the sum of theirs.
        """
        return ((q_to - q_from).abs() * self.joint_reach).sum(dim=-1)

    def _moved_kinematics(self, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The joint angles :meth:`move` reaches with ``actions`` ``(B, A, n)`` and their joint points,
        capsules and tool points (see :meth:`_kinematics`): one kernel, compiled."""
        q = self.moved_q(actions)
        return (q, *self._kinematics(q))

    def _configured(self, q, centre, rotation, half_extents, soft, carrying, kernels=None, posed=None):
        """Joint points, capsules, obstacle distances, closest parameters, carried-bunch distances,
        terminal contacts and clearances of configuration ``q`` ``(m, A, n)``, in the order of
        :attr:`_GEOMETRY`.

        A terminal contact is touching a rigid obstacle (every obstacle outside flexible mode), the
        deck, the collection box or the other arm; the carried bunch touching any of them (or the
        picker) is a contact of the collector. An arm's clearance ``(m, A)`` is its least gap to
        anything whose touch is a terminal contact; the collector's also counts the gaps of the bunch
        hanging from its gripper whether or not it carries one, so that a bunch it takes after the
        move cannot make the clearance too large.

        Args:
            soft: Obstacles whose touch is no terminal contact, ``(m, K)`` (see :meth:`_soft`).
            kernels: The (compiled) kinematics, distance, arm-contact and bunch-contact functions for
                the whole batch; the plain methods when None (any number of worlds).
            posed: The joint points, capsules and tool points of ``q`` when already computed (see
                :meth:`_moved_kinematics`); None: computed here.
        """
        kinematics, distance, arm_contacts, bunch_contacts = kernels or (
            self._kinematics, self._capsule_obstacle_distance, self._arm_contacts, self._bunch_contacts
        )
        points, capsules, tool = kinematics(q) if posed is None else posed
        gap, param = distance(capsules, centre, rotation, half_extents)
        rigid_contact, clearance = arm_contacts(capsules, gap, soft)
        if self.collector is not None:
            bunch_gap, bunch_contact, bunch_clearance = bunch_contacts(
                points, capsules, centre, rotation, half_extents, soft, carrying
            )
            rigid_contact = rigid_contact | bunch_contact
            clearance = torch.minimum(clearance, bunch_clearance)
        else:
            bunch_gap = torch.full(centre.shape[:2], FAR, device=q.device)
        return q, points, capsules, tool, gap, param, bunch_gap, rigid_contact, clearance

    def _arm_contacts(self, capsules, gap, soft):
        """Whether each arm touches a rigid obstacle, the deck, the box or another arm, and its least
        gap to any of them: ``(m, A)`` each."""
        clearance = torch.stack(self._arm_gaps_by_kind(capsules, gap, soft)).amin(dim=0)
        return clearance < 0, clearance

    def _arm_gaps_by_kind(self, capsules, gap, soft):
        """Each arm's least gap to a rigid obstacle, to the deck or the box, and to another arm
        (``FAR`` for a single arm): three ``(m, A)``.

        The fixture and arm–arm gaps are computed worlds last (see :meth:`_capsule_obstacle_distance`).
        """
        rigid = _rigid_gaps(gap, soft)  # (m, A)
        links = capsules.permute(1, 2, 0, 3, 4)  # (A, L, m, 2, 3)
        fixture = capsule_fixture_gap(links, self.link_radii[:, :, None], self.scene, self.box).amin(dim=1)  # (A, m)
        arm = self._arm_gaps(links).T if self.num_arms > 1 else torch.full_like(rigid, FAR)
        return rigid, fixture.T, arm

    def contact_kinds(self) -> dict[str, torch.Tensor]:
        """What each arm touches after the last move, by kind: ``obstacle`` (rigid), ``fixture`` (the deck
        or the box), ``other arm`` and ``carried bunch`` (the collector's bunch touching anything), each
        ``(B, A)`` bool; their union is the terminal contact. For explaining failures, not the step."""
        o = self.obstacles
        soft = self._soft(o.flexible, self.solid)
        gaps = self._arm_gaps_by_kind(self.link_capsules, self.obstacle_gap, soft)
        kinds = {kind: gap < 0 for kind, gap in zip(("obstacle", "fixture", "other arm"), gaps)}
        if self.collector is not None:
            _, bunch, _ = self._bunch_contacts(
                self.joint_points, self.link_capsules, o.centre, o.rotation, o.half_extents, soft, self.carrying
            )
            kinds["carried bunch"] = bunch
        return kinds

    def obstacle_clearance(self) -> torch.Tensor:
        """Each arm's least gap to a rigid obstacle after the last move, the collector's counting
        the bunch it carries: ``(B, A)`` (m; ``FAR`` with no obstacle near, negative when touching).
        The deck, the box and the other arm are not counted."""
        soft = self._soft(self.obstacles.flexible, self.solid)  # (B, K)
        gap = _rigid_gaps(self.obstacle_gap, soft)  # (B, A)
        if self.collector is not None and soft.shape[-1] > 0:  # the carried bunch's gaps are FAR when nothing is carried
            bunch = self.bunch_gap.masked_fill(soft, FAR).amin(dim=-1)  # (B,)
            gap[:, self.collector] = torch.minimum(gap[:, self.collector], bunch)
        return gap

    def _bunch_contacts(self, points, capsules, centre, rotation, half_extents, soft, carrying):
        """The carried bunch's obstacle distances ``(m, K)`` (``FAR`` when nothing is carried), whether
        it touches a rigid obstacle, the deck, the box or the picker, as a contact of the collector
        ``(m, A)``, and the least gap to any of them of a bunch hanging from the gripper, carried or
        not, as a clearance of the collector ``(m, A)`` (``FAR`` for the other arms). Computed worlds
        last (see :meth:`_capsule_obstacle_distance`)."""
        device = points.device
        bunch = self.bunch_capsule(points[:, self.collector, -1])  # (m, 2, 3)
        top, bottom = bunch.unbind(dim=1)  # (m, 3) each
        radius = self.scene.bunch_radius
        bunch_gap, _ = capsule_obb_distance(
            top, bottom, radius, centre.transpose(0, 1), rotation.transpose(0, 1), half_extents.transpose(0, 1)
        )  # (K, m)
        bunch_gap = bunch_gap.T  # (m, K)
        clearance = capsule_fixture_gap(bunch, radius, self.scene, self.box)  # (m,)
        if bunch_gap.shape[-1] > 0:
            clearance = torch.minimum(clearance, bunch_gap.masked_fill(soft, FAR).amin(dim=-1))
        if self.picker is not None:
            picker = capsules[:, self.picker].transpose(0, 1)  # (L, m, 2, 3)
            picker_gap = capsule_capsule_distance(
                top, bottom, radius, picker[:, :, 0], picker[:, :, 1], self.link_radii[self.picker][:, None]
            ).amin(dim=0)  # fmt: skip
            clearance = torch.minimum(clearance, picker_gap)
        touch = (clearance < 0) & carrying
        bunch_gap = torch.where(carrying.unsqueeze(-1), bunch_gap, torch.full_like(bunch_gap, FAR))
        collector = torch.arange(self.num_arms, device=device) == self.collector
        clearance = torch.where(collector, clearance.unsqueeze(-1), FAR)
        return bunch_gap, touch.unsqueeze(-1) & collector, clearance

    def bunch_capsule(self, gripper: torch.Tensor) -> torch.Tensor:
        """The carried bunch hanging from gripper points ``(m, 3)``: capsule segments ``(m, 2, 3)``."""
        drop = torch.tensor([0.0, 0.0, self.scene.bunch_length], device=gripper.device)
        return torch.stack((gripper, gripper - drop), dim=1)

    def arm_gaps(self, capsules: torch.Tensor) -> torch.Tensor:
        """Smallest gap between each arm's capsules and any other arm's, ``(B, A)`` (exact segment–segment).

        Args:
            capsules: Capsule segments of every arm, ``(B, A, L, 2, 3)``.
        """
        return self._arm_gaps(capsules.permute(1, 2, 0, 3, 4)).T

    def _arm_gaps(self, links: torch.Tensor) -> torch.Tensor:
        """:meth:`arm_gaps` of capsules laid out worlds last, ``(A, L, m, 2, 3)``: ``(A, m)``."""
        A = self.num_arms
        radii = self.link_radii  # (A, L)
        gaps = [torch.full(links.shape[2:3], FAR, device=links.device) for _ in range(A)]
        for i in range(A):
            for j in range(i + 1, A):
                gap = capsule_capsule_distance(
                    links[i, :, None, :, 0], links[i, :, None, :, 1], radii[i][:, None, None],
                    links[j, None, :, :, 0], links[j, None, :, :, 1], radii[j][None, :, None],
                ).flatten(0, 1).amin(dim=0)  # (m,) over every capsule pair  # fmt: skip
                gaps[i] = torch.minimum(gaps[i], gap)
                gaps[j] = torch.minimum(gaps[j], gap)
        return torch.stack(gaps)

    # ------------------------------------------------------------------ contacts
    def contacts(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Terminal contacts and flexible penetration of every arm after the last move.

        Returns:
            ``(collided, flexible_penetration)``: ``(B, A)`` bool — touching a rigid obstacle, the
            deck, the box or the other arm (obstacles are all rigid outside flexible mode) — and
            ``(B, A)`` summed penetration depth into flexible obstacles (m); the carried bunch's
            depth, up to its radius, counts for the collector.
        """
        penetration = torch.zeros(self.num_worlds, self.num_arms, device=self.device)
        if self.scene.flexible:
            flexible = self.obstacles.flexible  # (B, K) flexible obstacles that push back
            if self.solid is not None:
                flexible = flexible & self.solid
            pushed = (self.obstacle_gap < 0) & flexible[:, None, None, :]
            if bool(pushed.any()):
                penetration = self._flexible_penetration(pushed)
            if self.collector is not None:
                bunch_depth = ((-self.bunch_gap).clamp_min(0.0) * flexible).sum(dim=-1)  # (B,)
                penetration[:, self.collector] += bunch_depth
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

    def arm_geometry(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint points ``(m, A, n + 1, 3)`` and link capsule segments ``(m, A, L, 2, 3)`` of the
        configurations ``q`` ``(m, A, n)``, without touching the world's state."""
        return self._kinematics(q.to(self.device))[:2]

    # ------------------------------------------------------------------ internals
    def _kinematics(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Joint points ``(m, A, n + 1, 3)``, capsule segments ``(m, A, L, 2, 3)`` and tool points ``(m, A, 3)``
        of ``q`` ``(m, A, n)``; a compiled trace lays the points and capsules out worlds last (the
        world's storage), eager code worlds first (what eager arithmetic reads fastest)."""
        if torch.compiler.is_compiling():  # by components, stored worlds last as computed (see Arm.joint_point_components)
            by_arm = [arm.joint_point_components(q[:, i]) for i, arm in enumerate(self.arms)]
            segments = [arm.segment_components(points) for arm, points in zip(self.arms, by_arm)]
            points, capsules = _stack_nested(by_arm), _stack_nested(segments)  # (A, n + 1, 3, m), (A, L, 2, 3, m)
            tool = torch.stack([torch.stack(points[-1], dim=-1) for points in by_arm], dim=1)
            return points.movedim(-1, 0), capsules.movedim(-1, 0), tool
        points = torch.stack([arm.joint_positions(q[:, i]) for i, arm in enumerate(self.arms)], dim=1)
        capsules = torch.stack([arm.segments_from_points(points[:, i]) for i, arm in enumerate(self.arms)], dim=1)
        return points, capsules, points[:, :, -1].contiguous()

    def _capsule_obstacle_distance(self, capsules, centre, rotation, half_extents):
        """Distances ``(m, A, L, K)`` between capsules ``(m, A, L, 2, 3)`` and boxes ``(m, K, ...)``, with
        the closest segment parameters ``(m, A, L, K)``.

        The pairs are laid out worlds last, ``(A, L, K, m)``, and the results returned as views in
        the world-first order: a compiled kernel then vectorises over the worlds, not over the few
        obstacle slots (2–3× faster on CPU, the same values).
        """
        start = capsules[..., 0, :].permute(1, 2, 0, 3).unsqueeze(2)  # (A, L, 1, m, 3)
        end = capsules[..., 1, :].permute(1, 2, 0, 3).unsqueeze(2)
        gap, param = capsule_obb_distance(
            start,
            end,
            self.link_radii[:, :, None, None],
            centre.transpose(0, 1),  # (K, m, 3)
            rotation.transpose(0, 1),
            half_extents.transpose(0, 1),
        )  # (A, L, K, m)
        return gap.permute(3, 0, 1, 2), param.permute(3, 0, 1, 2)


def _rigid_gaps(gap: torch.Tensor, soft: torch.Tensor) -> torch.Tensor:
    """Each arm's least gap to an obstacle that is not ``soft`` ``(m, K)``, from the per-link gaps
    ``gap`` ``(m, A, L, K)``: ``(m, A)`` (``FAR`` with no obstacle slot)."""
    if gap.shape[-1] == 0:
        return torch.full(gap.shape[:2], FAR, device=gap.device)
    return gap.masked_fill(soft[:, None, None, :], FAR).flatten(2).amin(dim=-1)


def _stack_nested(nested: list | torch.Tensor) -> torch.Tensor:
    """Nested lists of equally shaped tensors as one tensor, the list levels first."""
    return torch.stack([_stack_nested(item) for item in nested]) if isinstance(nested, list) else nested


# ------------------------------------------------------------------ the contact test of moves
def rigid_contact(world: World, q: torch.Tensor, env_ids: torch.Tensor) -> torch.Tensor:
    """Whether each arm touches anything whose touch is a terminal contact (see ``World._configured``)
    in configurations ``q`` ``(u, A, n)`` of the worlds ``env_ids`` ``(u,)`` (repeats allowed), ``(u, A)``."""
    return _configured_contact(world, q, *_scene_rows(world, env_ids))


def _scene_rows(world: World, env_ids: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """The obstacle boxes, soft obstacles and carried bunches of the worlds ``env_ids`` ``(u,)``, one row each."""
    o = world.obstacles
    take = lambda field: field.index_select(0, env_ids)  # noqa: E731
    soft = world._soft(take(o.flexible), None if world.solid is None else take(world.solid))
    return take(o.centre), take(o.rotation), take(o.half_extents), soft, take(world.carrying)


def _configured_contact(world: World, q, centre, rotation, half_extents, soft, carrying) -> torch.Tensor:
    """The terminal contacts ``(u, A)`` of ``World._configured`` for ``u`` rows of configurations and scenes."""
    return world._configured(q, centre, rotation, half_extents, soft, carrying)[World._GEOMETRY.index("rigid_contact")]


def compiled_rigid_contact(world: World, q: torch.Tensor, env_ids: torch.Tensor) -> torch.Tensor:
    """:func:`rigid_contact` through the world's ahead-of-time kernel (see :meth:`World.compile_contact_test`,
    compiled at the first call when it was not), for any number of rows.

    The kernel sees only row inputs, no tensor of the whole batch; a single move is tested twice,
    as the kernel takes two rows at least.
    """
    if world.contact_kernel is None:
        world.compile_contact_test()
    repeat = 2 if q.shape[0] == 1 else 1
    rows = (q.repeat(repeat, 1, 1), *_scene_rows(world, env_ids.repeat(repeat)))
    return world.contact_kernel(*rows)[: q.shape[0]]
