"""Observation sets (SPEC §6): per-agent feature blocks with fixed bounds, and the critic's global state."""

from __future__ import annotations

import math

import torch

from multipick.geometry.distance import point_obb_offset, segment_point
from multipick.geometry.rotations import rotation_to_6d
from multipick.world.world import World

# Phases an agent can be in (pick uses the first); the one-hot keeps every task's layout alike.
PHASES = ("reach", "hold", "carry", "done")
ROLE_SLOTS = ("picker", "collector")
# Bounds of the feature blocks: positions relative to the platform and distances (m).
POSITION_BOUND = 2.0
DISTANCE_BOUND = 4.0
GAP_LOW, GAP_HIGH = -0.5, 1.0
# The last centimetres to a target, magnified: the vector to it over NEAR_RANGE, clipped to [-1, 1],
# and its direction (a distance below DIRECTION_EPS gives a shorter vector rather than noise).
NEAR_RANGE = 0.05
DIRECTION_EPS = 1e-3


class ObservationBuilder:
    """Builds every agent's observation and the critic's global state from the world.

    Args:
        world: The batched world.
        agents: Agent names in arm order.
        observation_set: 'default', 'minimal', 'paper' or 'full'.
        nearest_obstacles: Number of obstacles ``M`` in an agent's observation.
        max_steps: Episode step limit (for the time feature of the full set).
        link_offsets: Add to each listed obstacle, per link, the vector from the link's closest
            point to the obstacle's nearest point ('default' and 'full' sets; ``TaskConfig`` checks it).
        near_gaps: Add to each listed obstacle its link gaps over ``NEAR_RANGE``, clipped to [-1, 1]:
            the last centimetres before a contact magnified, as ``target_near`` does for the target.
    """

    def __init__(
        self,
        world: World,
        agents: tuple[str, ...],
        observation_set: str,
        nearest_obstacles: int,
        max_steps: int,
        link_offsets: bool = False,
        near_gaps: bool = False,
        bunch_gaps: bool = False,
    ):
        self.link_offsets = link_offsets
        self.near_gaps = near_gaps
        self.bunch_gaps = bunch_gaps
        self.world = world
        self.agents = agents
        self.observation_set = observation_set
        self.max_steps = max_steps
        K = world.scene.num_obstacles
        self.num_listed = K if observation_set == "full" else min(nearest_obstacles, K)
        self.num_padding = 0 if observation_set == "full" else max(nearest_obstacles - K, 0)
        low, high = self._agent_bounds()
        self.agent_low, self.agent_high = low, high  # (D,)
        clow, chigh = self._critic_bounds()
        self.critic_low, self.critic_high = clow, chigh  # (Dc,)
        role = torch.zeros(len(agents), len(ROLE_SLOTS), device=world.device)
        for i, agent in enumerate(agents):
            role[i, ROLE_SLOTS.index(agent)] = 1.0
        self.role = role  # (A, 2) one-hot role of each agent

    # ------------------------------------------------------------------ sizes and bounds
    @property
    def agent_dim(self) -> int:
        """Length of one agent's observation."""
        return self.agent_low.shape[0]

    @property
    def critic_dim(self) -> int:
        """Length of the critic's global state."""
        return self.critic_low.shape[0]

    def agent_layout(self) -> list[tuple[str, int, int]]:
        """``(name, start, stop)`` of every block of an agent's observation, in order."""
        return _layout(self._agent_blocks())

    def critic_layout(self) -> list[tuple[str, int, int]]:
        """``(name, start, stop)`` of every block of the critic's global state, in order."""
        return _layout(self._critic_blocks())

    def _agent_blocks(self) -> list[tuple[str, int, float, float]]:
        """(name, size, low, high) of every block of an agent's observation, in order."""
        n, L = self.world.n_joints, self.world.n_capsules
        blocks = [
            ("joint_sin", n, -1.0, 1.0),
            ("joint_cos", n, -1.0, 1.0),
            ("to_target", 3, -DISTANCE_BOUND, DISTANCE_BOUND),
            ("target_distance", 1, 0.0, DISTANCE_BOUND),
        ]
        if self.observation_set == "minimal":
            return blocks

        def obstacle(i: int) -> list[tuple[str, int, float, float]]:
            fields = [
                (f"obstacle_{i}_centre", 3, -DISTANCE_BOUND, DISTANCE_BOUND),  # relative to the tool
                (f"obstacle_{i}_half_extents", 3, 0.0, 1.0),
                (f"obstacle_{i}_present", 1, 0.0, 1.0),
            ]
            if self.observation_set != "paper":
                fields += [
                    (f"obstacle_{i}_rotation", 6, -1.0, 1.0),
                    (f"obstacle_{i}_flexible", 1, 0.0, 1.0),
                    (f"obstacle_{i}_link_gaps", L, GAP_LOW, GAP_HIGH),
                ]
                if self.near_gaps:
                    fields.append((f"obstacle_{i}_link_gaps_near", L, -1.0, 1.0))
                if self.link_offsets:
                    fields.append((f"obstacle_{i}_link_offsets", 3 * L, -DISTANCE_BOUND, DISTANCE_BOUND))
                if self.bunch_gaps:
                    fields.append((f"obstacle_{i}_bunch_gap", 1, GAP_LOW, GAP_HIGH))
            return fields

        obstacles = [field for i in range(self.num_listed + self.num_padding) for field in obstacle(i)]
        if self.observation_set == "paper":
            return blocks + obstacles
        blocks += [
            ("joint_limit_margin", n, -1.0, 1.0),
            ("tool", 3, -POSITION_BOUND, POSITION_BOUND),
            ("best_distance", 1, 0.0, DISTANCE_BOUND),
            ("target_direction", 3, -1.0, 1.0),
            ("target_near", 3, -1.0, 1.0),
            ("phase", len(PHASES), 0.0, 1.0),
            ("role", len(ROLE_SLOTS), 0.0, 1.0),
            ("task_progress", 2, 0.0, 1.0),
            *obstacles,
            ("other_joint_sin", n, -1.0, 1.0),
            ("other_joint_cos", n, -1.0, 1.0),
            ("other_tool", 3, -POSITION_BOUND, POSITION_BOUND),
        ]
        if self.observation_set == "full":
            blocks += [("last_action", n, -1.0, 1.0), ("time_used", 1, 0.0, 1.0)]
        return blocks

    def _agent_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        return _bounds(self._agent_blocks(), self.world.device)

    def _critic_blocks(self) -> list[tuple[str, int, float, float]]:
        """(name, size, low, high) of every block of the critic's global state, in order."""
        n, A, K = self.world.n_joints, self.world.num_arms, self.world.scene.num_obstacles
        blocks = []
        for agent in self.agents:
            blocks += [
                (f"{agent}_joint_sin", n, -1.0, 1.0),
                (f"{agent}_joint_cos", n, -1.0, 1.0),
                (f"{agent}_joint_limit_margin", n, -1.0, 1.0),
                (f"{agent}_tool", 3, -POSITION_BOUND, POSITION_BOUND),
                (f"{agent}_to_target", 3, -DISTANCE_BOUND, DISTANCE_BOUND),
                (f"{agent}_target_distance", 1, 0.0, DISTANCE_BOUND),
                (f"{agent}_best_distance", 1, 0.0, DISTANCE_BOUND),
                (f"{agent}_phase", len(PHASES), 0.0, 1.0),
            ]
        blocks.append(("task_progress", 2, 0.0, 1.0))
        for k in range(K):
            blocks += [
                (f"obstacle_{k}_centre", 3, -POSITION_BOUND, POSITION_BOUND),
                (f"obstacle_{k}_half_extents", 3, 0.0, 1.0),
                (f"obstacle_{k}_rotation", 6, -1.0, 1.0),
                (f"obstacle_{k}_flexible", 1, 0.0, 1.0),
                (f"obstacle_{k}_present", 1, 0.0, 1.0),
                (f"obstacle_{k}_arm_gaps", A, GAP_LOW, GAP_HIGH),
            ]
        return blocks + [("time_used", 1, 0.0, 1.0)]

    def _critic_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        return _bounds(self._critic_blocks(), self.world.device)

    # ------------------------------------------------------------------ features
    def agent_observations(
        self,
        targets: torch.Tensor,
        best_distance: torch.Tensor,
        phase: torch.Tensor,
        progress: torch.Tensor,
        steps: torch.Tensor,
        last_action: torch.Tensor,
    ) -> torch.Tensor:
        """Observations of every agent, ``(B, A, D)``, clamped into the bounds.

        Args:
            targets: Current target of each agent, ``(B, A, 3)``.
            best_distance: ``D_min`` of each agent, ``(B, A)``.
            phase: Phase index of each agent, ``(B, A)`` int64.
            progress: Shares of the bunches cut and placed, ``(B, 2)``.
            steps: Steps taken in the episode, ``(B,)``.
            last_action: Previous action, ``(B, A, n)``.
        """
        world = self.world
        B, A = world.num_worlds, world.num_arms
        q = world.q
        tool = world.tool_point  # (B, A, 3)
        to_target = targets - tool
        distance = to_target.norm(dim=-1, keepdim=True)
        parts = [torch.sin(q), torch.cos(q), to_target, distance]
        if self.observation_set != "minimal":
            obstacle = self._nearest_obstacles(tool)  # (B, A, M, F)
            if self.observation_set == "paper":
                parts.append(obstacle[..., :7].flatten(2))
            else:
                span = world.joint_upper - world.joint_lower
                margin = 2 * (q - world.joint_lower) / span - 1
                parts += [
                    margin,
                    tool,
                    best_distance.unsqueeze(-1),
                    to_target / distance.clamp_min(DIRECTION_EPS),
                    (to_target / NEAR_RANGE).clamp(-1.0, 1.0),
                    _phase_one_hot(phase).to(q.dtype),
                    self.role.expand(B, A, -1),
                    progress.unsqueeze(1).expand(B, A, 2),
                    obstacle.flatten(2),
                ]
                parts += self._other_arm(q, tool)
                if self.observation_set == "full":
                    parts += [last_action, (steps.to(q.dtype) / self.max_steps)[:, None, None].expand(B, A, 1)]
        observation = torch.cat(parts, dim=-1)
        return torch.maximum(torch.minimum(observation, self.agent_high), self.agent_low)

    def critic_state(
        self, targets: torch.Tensor, best_distance: torch.Tensor, phase: torch.Tensor, progress: torch.Tensor, steps: torch.Tensor
    ):
        """The global state for a centralised critic, ``(B, Dc)``: both agents, the task's progress, every obstacle."""
        world = self.world
        B = world.num_worlds
        q = world.q
        tool = world.tool_point
        span = world.joint_upper - world.joint_lower
        agents = torch.cat(
            (
                torch.sin(q),
                torch.cos(q),
                2 * (q - world.joint_lower) / span - 1,
                tool,
                targets - tool,
                (targets - tool).norm(dim=-1, keepdim=True),
                best_distance.unsqueeze(-1),
                _phase_one_hot(phase).to(q.dtype),
            ),
            dim=-1,
        ).flatten(1)
        obstacles = world.obstacles
        present = obstacles.present.unsqueeze(-1)
        features = torch.cat(
            (
                obstacles.centre,
                obstacles.half_extents,
                rotation_to_6d(obstacles.rotation),
                obstacles.flexible.to(q.dtype).unsqueeze(-1),
                present.to(q.dtype),
            ),
            dim=-1,
        ) * present.to(q.dtype)  # (B, K, 14)
        gap = world.obstacle_gap.amin(dim=2).transpose(1, 2)  # (B, K, A): closest capsule of each arm
        present = world.obstacles.present.unsqueeze(-1)
        obstacles = torch.cat((features, torch.where(present, gap, torch.full_like(gap, GAP_HIGH))), dim=-1)
        state = torch.cat((agents, progress, obstacles.flatten(1), (steps.to(q.dtype) / self.max_steps).unsqueeze(-1)), dim=-1)
        return torch.maximum(torch.minimum(state, self.critic_high), self.critic_low).reshape(B, -1)

    def _nearest_obstacles(self, tool: torch.Tensor) -> torch.Tensor:
        """Features of the ``M`` obstacles nearest each tool, ``(B, A, M, F)``; empty slots are zeros."""
        world = self.world
        obstacles = world.obstacles
        B, A, K = world.num_worlds, world.num_arms, world.scene.num_obstacles
        dtype = tool.dtype
        relative = obstacles.centre.unsqueeze(1) - tool.unsqueeze(-2)  # (B, A, K, 3)
        present = obstacles.present.unsqueeze(1).expand(B, A, K)
        order = None  # (B, A, M, 1): the slot listed at each place, nearest the tool first; None: slot order
        if self.observation_set != "full":
            score = torch.where(present, relative.norm(dim=-1), torch.full_like(present, math.inf, dtype=dtype))
            order = _nearest_first(score, self.num_listed).unsqueeze(-1)

        def listed(per_slot: torch.Tensor) -> torch.Tensor:
            """``(B, A, K, F)`` → ``(B, A, M, F)``: the listed obstacles' rows, in their order."""
            return per_slot if order is None else torch.gather(per_slot, 2, order.expand(-1, -1, -1, per_slot.shape[-1]))

        # Each block picked out for the listed obstacles before the blocks are joined
        listed_present = listed(present.to(dtype).unsqueeze(-1))  # (B, A, M, 1)
        features = [
            listed(relative),
            listed(obstacles.half_extents.unsqueeze(1).expand(B, A, K, 3)),
            listed_present,
        ]
        if self.observation_set != "paper":
            gaps = listed(world.obstacle_gap.transpose(2, 3))  # (B, A, M, L)
            features += [
                listed(rotation_to_6d(obstacles.rotation).unsqueeze(1).expand(B, A, K, 6)),
                listed(obstacles.flexible.to(dtype).unsqueeze(1).expand(B, A, K).unsqueeze(-1)),
                gaps,
            ]
            if self.near_gaps:
                features.append((gaps / NEAR_RANGE).clamp(-1.0, 1.0))
            if self.link_offsets:
                features.append(listed(self._link_offsets()))
            if self.bunch_gaps:
                features.append(listed(self._bunch_gaps()))
        features = torch.cat(features, dim=-1) * listed_present  # (B, A, M, F)
        if self.num_padding:
            features = torch.cat((features, features.new_zeros(B, A, self.num_padding, features.shape[-1])), dim=2)
        return features

    def _link_offsets(self) -> torch.Tensor:
        """Per obstacle and link, the vector from the link's closest point to the obstacle's nearest
        point, ``(B, A, K, 3 L)`` (links in order, x y z each); zero where a link is inside."""
        world = self.world
        o = world.obstacles
        closest = segment_point(world.link_capsules, world.closest_param)  # (B, A, L, K, 3)
        offset = point_obb_offset(closest, o.centre[:, None, None], o.rotation[:, None, None], o.half_extents[:, None, None])
        return offset.transpose(2, 3).flatten(3)

    def _bunch_gaps(self) -> torch.Tensor:
        """Per obstacle, the carried bunch's gap in the collector's rows and ``GAP_HIGH`` in the
        others, ``(B, A, K, 1)`` (the world's gap is ``FAR`` while nothing is carried, which the
        observation's bounds clip to ``GAP_HIGH``)."""
        collector = self.role[:, ROLE_SLOTS.index("collector"), None] > 0  # (A, 1), from the role one-hot
        return torch.where(collector, self.world.bunch_gap.unsqueeze(1), GAP_HIGH).unsqueeze(-1)

    def _other_arm(self, q: torch.Tensor, tool: torch.Tensor) -> list[torch.Tensor]:
        """The other arm's joint angles (sin, cos) and tool point; zeros when the task has one arm."""
        if self.world.num_arms == 1:
            return [torch.zeros_like(q), torch.zeros_like(q), torch.zeros_like(tool)]
        other = q.flip(1)
        return [torch.sin(other), torch.cos(other), tool.flip(1)]


def _phase_one_hot(phase: torch.Tensor) -> torch.Tensor:
    """The one-hot of each phase index, ``(..., len(PHASES))`` bool: a comparison, which compiled traces
    fuse, where ``one_hot`` first checks every index's range."""
    return phase.unsqueeze(-1) == torch.arange(len(PHASES), device=phase.device)


def _nearest_first(score: torch.Tensor, count: int) -> torch.Tensor:
    """Slots of the ``count`` lowest scores along the last dimension, lowest first, ``(..., count)``.

    Eagerly a ``topk``. In compiled traces each slot's rank is counted instead (the slots scoring lower,
    or as low in a lower slot): a few comparisons per slot pair that fuse into the observation's loop,
    where ``topk`` is a library call of its own. The order is the same, apart from ties: equal scores
    (the empty slots' infinities, whose features are zeros) are listed in slot order.
    """
    if not torch.compiler.is_compiling():
        return score.topk(count, dim=-1, largest=False).indices
    slots = score.shape[-1]
    rank = []  # (...,) per slot: the slots listed before it
    for k in range(slots):
        before = torch.zeros_like(score[..., k], dtype=torch.int64)
        for j in range(slots):
            if j != k:
                before = before + (score[..., j] < score[..., k] if j > k else score[..., j] <= score[..., k])
        rank.append(before)
    places = []
    for place in range(count):
        slot = torch.zeros_like(rank[0])
        for k in range(1, slots):
            slot = slot + (rank[k] == place) * k
        places.append(slot)
    return torch.stack(places, dim=-1)


def _bounds(blocks: list[tuple[str, int, float, float]], device) -> tuple[torch.Tensor, torch.Tensor]:
    """Low and high bound vectors from (name, size, low, high) blocks."""
    low = torch.cat([torch.full((size,), lo) for _, size, lo, _ in blocks]).to(device)
    high = torch.cat([torch.full((size,), hi) for _, size, _, hi in blocks]).to(device)
    return low, high


def _layout(blocks: list[tuple[str, int, float, float]]) -> list[tuple[str, int, int]]:
    """(name, start, stop) of consecutive blocks."""
    layout, start = [], 0
    for name, size, _, _ in blocks:
        layout.append((name, start, start + size))
        start += size
    return layout
