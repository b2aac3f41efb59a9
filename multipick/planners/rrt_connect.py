"""Joint-space RRT-Connect with path shortcutting, the sampling-based planner baseline.

Two trees grow toward each other (Kuffner and LaValle, 2000): one from the start configuration,
one from every collision-free inverse-kinematics solution at the target (a forest of goal
roots). Each round one tree takes a step of at most ``step_deg`` toward a uniform random
configuration and the other greedily connects to the new node; the roles then swap. A found
path is shortened by shortcuts: ``shortcut_rounds`` random ones (two waypoints whose straight
move is free replace everything between them), then one pass along the path that drops every
waypoint whose neighbours a free straight move joins. The pass alone (the default) gives
shorter paths in less time than 60 random shortcuts before it: on 300 scenes each of
``--seed 2026`` and ``--seed 10000``, tool paths of 0.483 and 0.500 m against 0.530 and 0.549 m,
and 81–124 against 109–149 ms per target (the random shortcuts leave the pass fewer waypoints to
choose from). Every move is checked at the configurations the environment visits
when the path is followed (:class:`~multipick.planners.configuration_space.ArmSpace`), so a
planned path is collision-free in the environment too.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

from multipick.configuration import check_range
from multipick.planners.configuration_space import ArmSpace


@dataclass
class RRTConnectConfig:
    """Settings of the RRT-Connect planner."""

    step_deg: float = 10.0
    """Largest joint move of one tree extension (deg)."""
    max_samples: int = 3000
    """Random configurations drawn before the planner gives up on a target."""
    shortcut_rounds: int = 0
    """Random shortcut attempts on a found path, before the pass that drops every redundant waypoint."""
    goal_samples: int = 72
    """Approach angles the inverse kinematics tries at the target (every solution becomes a goal root)."""

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        check_range("step_deg", self.step_deg, 0.0, open_low=True)
        check_range("max_samples", self.max_samples, 1)
        check_range("shortcut_rounds", self.shortcut_rounds, 0)
        check_range("goal_samples", self.goal_samples, 2)


@dataclass
class PlannedPath:
    """One planning query's result."""

    waypoints: torch.Tensor | None
    """Configurations from the start to a goal, ``(P, n)``; None when no path was found."""
    seconds: float
    """Wall time of the query, inverse kinematics and shortcutting included."""
    samples: int
    """Random configurations drawn."""
    nodes: int
    """Nodes in both trees when the query ended."""
    reason: str = ""
    """Why no path was found (empty on success)."""

    @property
    def joint_length(self) -> float:
        """Summed Euclidean joint-space length of the path (rad); 0 without one."""
        if self.waypoints is None or self.waypoints.shape[0] < 2:
            return 0.0
        return float((self.waypoints[1:] - self.waypoints[:-1]).norm(dim=-1).sum())


class _Tree:
    """A tree of configurations grown from one or more roots."""

    def __init__(self, roots: torch.Tensor, capacity: int):
        n = roots.shape[-1]
        self.nodes = torch.empty(capacity + roots.shape[0], n, dtype=roots.dtype, device=roots.device)
        self.parent = [-1] * roots.shape[0]
        self.nodes[: roots.shape[0]] = roots
        self.size = roots.shape[0]

    def nearest(self, q: torch.Tensor) -> int:
        """Index of the node nearest ``q`` (Euclidean in joint space)."""
        return int((self.nodes[: self.size] - q).square().sum(dim=-1).argmin())

    def add(self, q: torch.Tensor, parent: int) -> int:
        """Adds ``q`` under ``parent``; returns its index (the tree is full when it returns -1)."""
        if self.size == self.nodes.shape[0]:
            return -1
        self.nodes[self.size] = q
        self.parent.append(parent)
        self.size += 1
        return self.size - 1

    def branch(self, index: int) -> list[int]:
        """The nodes from ``index`` up to its root."""
        chain = [index]
        while self.parent[chain[-1]] >= 0:
            chain.append(self.parent[chain[-1]])
        return chain


class RRTConnect:
    """Plans collision-free joint paths for one arm in one world.

    Args:
        space: The arm's configuration space (collision model and joint limits).
        config: Planner settings.
        seed: Seed of the planner's random samples.
    """

    def __init__(self, space: ArmSpace, config: RRTConnectConfig | None = None, seed: int = 0):
        self.space = space
        self.config = config or RRTConnectConfig()
        self.config.validate()
        self.generator = torch.Generator(device="cpu").manual_seed(seed)
        self.step = math.radians(self.config.step_deg)
        # Extensions add a node every `stride` checked configurations
        self.stride = max(1, round(self.step / space.step))

    # ------------------------------------------------------------------ queries
    def plan_to_point(self, start: torch.Tensor, point: torch.Tensor) -> PlannedPath:
        """A path from ``start`` ``(n,)`` to any configuration that puts the tool point at ``point`` ``(3,)``."""
        tic = time.perf_counter()
        result = self.plan_to_poses(start, self.goal_poses(point))
        result.seconds = time.perf_counter() - tic
        return result

    def goal_poses(self, point: torch.Tensor) -> torch.Tensor:
        """The free configurations ``(M, n)`` among ``goal_samples`` inverse-kinematics poses that put
        the tool point at ``point`` ``(3,)`` (M may be 0)."""
        candidates, valid = self.space.arm.inverse_candidates(point, self.config.goal_samples)  # (M, n), (M,)
        goals = candidates[valid]
        return goals[self.space.free(goals)] if goals.shape[0] else goals

    def plan_to_poses(self, start: torch.Tensor, goals: torch.Tensor) -> PlannedPath:
        """:meth:`plan`, or no path when there is no goal pose ``goals`` ``(M, n)`` (M = 0)."""
        if goals.shape[0] == 0:
            return PlannedPath(None, 0.0, 0, 1, "no collision-free pose at the target")
        return self.plan(start, goals)

    def plan(self, start: torch.Tensor, goals: torch.Tensor) -> PlannedPath:
        """A path from ``start`` ``(n,)`` to one of the goal configurations ``(M, n)``, shortcut."""
        tic = time.perf_counter()
        space = self.space
        if not bool(space.free(start[None])[0]):
            return PlannedPath(None, time.perf_counter() - tic, 0, 1, "the start configuration is not free")
        capacity = self.config.max_samples * (self.stride + 2) + 16
        start_tree, goal_tree = _Tree(start[None], capacity), _Tree(goals, capacity)
        grow, other = start_tree, goal_tree
        for sample in range(1, self.config.max_samples + 1):
            target = space.sample(self.generator)[0]
            new = self._extend(grow, target)
            if new >= 0:
                joint = self._connect(other, grow.nodes[new])
                if joint >= 0:
                    ends = (new, joint) if grow is start_tree else (joint, new)
                    path = self._path(start_tree, goal_tree, *ends)
                    path = self.shortcut(path)
                    nodes = start_tree.size + goal_tree.size
                    return PlannedPath(path, time.perf_counter() - tic, sample, nodes)
            grow, other = other, grow
        nodes = start_tree.size + goal_tree.size
        return PlannedPath(None, time.perf_counter() - tic, self.config.max_samples, nodes, "sample budget spent")

    # ------------------------------------------------------------------ tree growth
    def _extend(self, tree: _Tree, target: torch.Tensor) -> int:
        """One step of at most ``step_deg`` from the node nearest ``target`` toward it; the new node, or -1."""
        near = tree.nearest(target)
        q_near = tree.nodes[near]
        offset = target - q_near
        span = float(offset.abs().amax())
        q_new = target if span <= self.step else q_near + offset * (self.step / span)
        if not self.space.segment_free(q_near, q_new):
            return -1
        return tree.add(q_new, near)

    def _connect(self, tree: _Tree, target: torch.Tensor) -> int:
        """Greedy steps from the node nearest ``target`` toward it; the node at ``target`` if reached, else -1.

        The whole straight move is checked in one batch; its free part is added to the tree a
        node every ``stride`` checked configurations.
        """
        near = tree.nearest(target)
        points, free = self.space.free_prefix(tree.nodes[near], target)
        reached = free == points.shape[0]
        keep = list(range(self.stride - 1, free, self.stride))
        if reached and (not keep or keep[-1] != free - 1):
            keep.append(free - 1)
        parent = near
        for k in keep:
            parent = tree.add(points[k], parent)
            if parent < 0:
                return -1
        return parent if reached else -1

    @staticmethod
    def _path(start_tree: _Tree, goal_tree: _Tree, start_end: int, goal_end: int) -> torch.Tensor:
        """The waypoints start → goal through the two trees' meeting nodes, ``(P, n)``."""
        forward = start_tree.nodes[start_tree.branch(start_end)[::-1]]
        backward = goal_tree.nodes[goal_tree.branch(goal_end)]
        return torch.cat((forward, backward[1:]))  # the two meeting nodes are the same configuration

    # ------------------------------------------------------------------ smoothing
    def shortcut(self, path: torch.Tensor) -> torch.Tensor:
        """``path`` ``(P, n)`` with random shortcuts taken, then every waypoint that a free straight
        move between its neighbours makes redundant removed."""
        waypoints = list(path)
        for _ in range(self.config.shortcut_rounds):
            if len(waypoints) < 3:
                break
            i, j = sorted(torch.randint(len(waypoints), (2,), generator=self.generator).tolist())
            if j - i < 2:
                continue
            if self.space.segment_free(waypoints[i], waypoints[j]):
                waypoints = waypoints[: i + 1] + waypoints[j:]
        i = 0
        while i + 2 < len(waypoints):
            if self.space.segment_free(waypoints[i], waypoints[i + 2]):
                del waypoints[i + 1]
            else:
                i += 1
        return torch.stack(waypoints)
