"""A planner to fall back on: RRT-Connect takes over an arm whose policy has stopped getting closer.

A learned policy that does not collide can still fail by settling short of its target (a local
minimum: it keeps still, or circles, until the episode runs out). :class:`PlannerFallback` watches
the tool's distance of every arm to its current target; once an arm that works towards its target
(reaching or carrying, not holding still at it for the other arm nor done) has gone ``stall_steps``
steps without coming ``min_progress`` closer than it was at its last progress (``late_stall_steps``
once its episode has run ``late_steps`` steps, where the few worlds left creep or circle, and each
step of theirs costs a whole batch step), or a :class:`~multipick.planners.shield.SafetyShield`
around it has replaced ``blocked_steps`` of its world's moves since then (the policy keeps pushing
into something), it plans an RRT-Connect path from where the arm stands to the target, around the
other arm where it stands, and follows it one straight move per segment, as the ``rrt-connect``
method does, while the other arm stands still. Within reach of its target it holds still there
until the task gives it its next target, while the other arm moves on (pushed off by a shield's
alternative, it goes back, its moves tested); then the policy drives it again, as it does an arm
whose path ended out of reach or whose moves a shield kept replacing. At a cut's meeting points
(the picker at a stem, the collector at the bunch's hold point) the goal pose is one that leaves
the other arm a free pose at its own. An arm plans once per target, and one arm of a world at a
time. Arms that keep making progress never plan, so the planner's cost falls only on the few
episodes that need it.

A path planned with RRT-Connect's margin was checked at every configuration it visits against the
environment's collision model, the other arms and a carried bunch where they stand included (see
:mod:`.configuration_space`), and the other arms stand still while it is followed, so
:meth:`PlannerFallback.checked_moves` tells a :class:`~multipick.planners.shield.SafetyShield`
around it that those moves need no test.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import torch

from multipick.configuration import check_range
from multipick.env.observations import PHASES
from multipick.env.vec_env import VecEnv
from multipick.planners.configuration_space import (
    PLANNING_MARGIN,
    ROUNDING_MARGIN,
    ArmSpace,
)
from multipick.planners.follower import WAYPOINT_REACHED, step_along
from multipick.planners.rrt_connect import PlannedPath, RRTConnect, RRTConnectConfig


@dataclass
class FallbackConfig:
    """When the planner takes over from the policy."""

    stall_steps: int = 60
    """Steps without getting ``min_progress`` closer to the target than at the last progress, after which the planner takes over."""
    min_progress: float = 0.001
    """Distance (m) the tool must gain on its best so far for a step to count as progress."""
    blocked_steps: int = 5
    """Moves replaced by a safety shield since the last progress, after which the planner takes over."""
    late_steps: int | None = 100
    """Steps of an episode after which a world stalls after ``late_stall_steps`` steps without progress instead of ``stall_steps`` (None: never)."""
    late_stall_steps: int = 10
    """Steps without progress after which a world that has run ``late_steps`` steps stalls."""

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        check_range("stall_steps", self.stall_steps, 1)
        check_range("min_progress", self.min_progress, 0.0)
        check_range("blocked_steps", self.blocked_steps, 1)
        if self.late_steps is not None:
            check_range("late_steps", self.late_steps, 0)
        check_range("late_stall_steps", self.late_stall_steps, 1)


class PlannerFallback:
    """An actor that passes ``act``'s actions on until an arm stalls, then follows RRT-Connect there.

    Args:
        env: The batched environment; its world is read, never moved.
        act: The actor it falls back from, ``act(observations, env_ids)`` → actions ``(m, n)`` per agent.
        config: When to fall back.
        rrt: RRT-Connect's settings (the defaults when None).

    Attributes:
        plans: Every plan made, in order, as ``(world, arm, plan)`` (its waypoints None when none was found).
        fallbacks: Whether each world's episode fell back on the planner, ``(B,)`` bool.
        blocked_fallbacks: Of those, the worlds that fell back because a shield kept replacing their
            moves, ``(B,)`` bool (the others had stalled).
        since_progress: Steps each arm has worked towards its target without progress, ``(B, A)``.
        replaced: The moves of each arm's world a shield replaced since the arm's last progress, ``(B, A)``.
        following: The arms that follow a path, ``(B, A)`` bool: moving along it (one per world at most)
            or parked at its end, at their target (see ``parked``).
        parked: The arms that stand at the end of their path until their target changes, ``(B, A)`` bool.
    """

    def __init__(
        self, env: VecEnv, act: Callable, config: FallbackConfig | None = None, rrt: RRTConnectConfig | None = None
    ):
        self.env = env
        self.act = act
        self.config = config or FallbackConfig()
        self.config.validate()
        self.rrt = rrt
        B, A, n, dev = env.num_envs, env.world.num_arms, env.action_dim, env.device
        self.targets = env.targets.clone()  # (B, A, 3) each arm's target when last seen
        self.best = self._distance()  # (B, A) the tool's distance at its last progress
        # (B, A) steps taken without progress; the first call comes before any step, so it counts none
        self.since_progress = torch.full((B, A), -1, dtype=torch.int64, device=dev)
        self.replaced = torch.zeros_like(self.since_progress)  # (B, A) moves a shield replaced since the last progress
        self.planned = torch.zeros(B, A, dtype=torch.bool, device=dev)  # (B, A) the arm has planned for its target
        self.plans: list[tuple[int, int, PlannedPath]] = []
        self.fallbacks = torch.zeros(B, dtype=torch.bool, device=dev)  # (B,) worlds that planned
        self.blocked_fallbacks = torch.zeros_like(self.fallbacks)  # (B,) of those, the ones a shield kept blocking
        self.following = torch.zeros_like(self.planned)  # (B, A) the arm follows a path found (moving or parked)
        self.parked = torch.zeros_like(self.planned)  # (B, A) of those, the arms at their path's end, at their target
        self.checked = torch.zeros_like(self.fallbacks)  # (B,) worlds whose path kept a margin and need no test
        # The paths found, padded to the longest, (B, A, P, n); their waypoint counts and the waypoint approached, (B, A)
        self._paths = torch.zeros(B, A, 1, n, device=dev)
        self._count = torch.ones(B, A, dtype=torch.int64, device=dev)
        self._index = torch.zeros_like(self._count)

    def _distance(self) -> torch.Tensor:
        """Every arm's tool distance to its target, ``(B, A)``."""
        return (self.env.world.tool_point - self.targets).norm(dim=-1)

    def _working(self) -> torch.Tensor | None:
        """The arms that work towards their target, ``(B, A)``: reaching or carrying, not holding still
        at it for the other arm nor done; None in a one-arm task, where every arm does (reaching the
        target ends its episode)."""
        if self.env.world.num_arms == 1:
            return None
        phase = self.env.task.phase(self.env.world, self.env.targets)
        return (phase == PHASES.index("reach")) | (phase == PHASES.index("carry"))

    def __call__(self, observations: dict[str, torch.Tensor], env_ids: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """This step's actions for the worlds ``env_ids`` ``(m,)`` (default: all): the policy's, or the plan's."""
        env, c = self.env, self.config
        ids = torch.arange(env.num_envs, device=env.device) if env_ids is None else env_ids.to(env.device)
        # A new target (the task moved on) starts the arm's count afresh, as at the first call, and ends its path
        moved_on = (env.targets != self.targets).any(dim=-1)  # (B, A)
        if bool(moved_on.any()):
            self.targets = env.targets.clone()
            self.best = torch.where(moved_on, self._distance(), self.best)
            self.since_progress.masked_fill_(moved_on, -1)
            self.replaced.masked_fill_(moved_on, 0)
            self.planned &= ~moved_on
            self.following &= ~moved_on
            self.parked &= ~moved_on
        # Progress since the last call, kept for every world at once (cheaper than gathering the
        # deciding worlds' rows and scattering them back, at every step); an arm not working
        # towards its target counts from where it stands
        deciding = torch.zeros_like(self.fallbacks).index_fill_(0, ids, True)[:, None]  # (B, 1)
        distance = self._distance()  # (B, A)
        working = self._working()  # (B, A), or None: every arm
        gained = distance < self.best - c.min_progress  # slow but steady progress counts too
        gained = deciding & (gained if working is None else gained | ~working)
        self.best = torch.where(gained, distance, self.best)
        self.since_progress = torch.where(gained, 0, self.since_progress + deciding)
        self.replaced.masked_fill_(gained, 0)
        # An arm on its path that has come within reach of its target holds still there until the
        # task gives it another, while the other arms move on. One pushed off its target (a
        # shield's alternative moves every arm) goes on along its path, from off the path, so its
        # moves are tested from then on; one whose path ended elsewhere, or whose moves a shield
        # kept replacing, goes back to the policy
        on_paths = bool(self.following.any())
        if on_paths:
            rows = torch.arange(env.num_envs, device=env.device)[:, None]
            last = self._paths[rows, torch.arange(self._paths.shape[1], device=env.device), self._count - 1]  # (B, A, n)
            arrived = (env.world.q - last).abs().amax(dim=-1) < WAYPOINT_REACHED
            parked = self.following & (distance <= env.config.rewards.tol)
            dropped = self.following & ~parked & (arrived | (self.replaced >= c.blocked_steps))
            pushed_off = self.parked & ~parked & deciding
            self.checked &= ~pushed_off.any(dim=-1)
            self.parked = torch.where(deciding, parked, self.parked)
            self.following &= ~(dropped & deciding)
        # A stalled arm (late in its episode, sooner), or one that a shield kept blocking, plans once
        # per target, when no arm of its world moves along a path
        window = c.stall_steps
        if c.late_steps is not None:
            window = torch.where(env.steps >= c.late_steps, c.late_stall_steps, c.stall_steps)[:, None]  # (B, 1)
        stalled = self.since_progress >= window
        blocked = (self.replaced >= c.blocked_steps) & ~stalled
        takeover = (stalled | blocked) & deciding & ~self.planned
        if working is not None:
            takeover &= working
        if on_paths:
            takeover &= ~(self.following & ~self.parked).any(dim=-1, keepdim=True)
        if bool(takeover.any()):
            first = takeover & (takeover.cumsum(dim=-1) == 1)  # the first such arm of each world
            self.blocked_fallbacks |= (first & blocked).any(dim=-1)
            for world, arm in first.nonzero().tolist():
                self._plan(world, arm)
        # An arm moving along its path takes the path's next straight move and the other arms of its
        # world stand still; an arm parked at its target stands still; the policy drives the rest
        following = self.following.index_select(0, ids)  # (m, A)
        if not bool(following.any()):
            return {agent: a.to(env.device) for agent, a in self.act(observations, ids).items()}
        moving = following & ~self.parked.index_select(0, ids)  # (m, A)
        action = torch.zeros(ids.shape[0], env.world.num_arms, env.action_dim, device=env.device)  # (m, A, n)
        driven = ~moving.any(dim=-1)  # (m,) worlds the policy drives
        if bool(driven.any()):
            rows = driven.nonzero().squeeze(-1)
            chosen = self.act({agent: o.index_select(0, rows) for agent, o in observations.items()}, ids[rows])
            chosen = torch.stack([chosen[agent].to(env.device) for agent in env.agents], dim=1)  # (r, A, n)
            action.index_copy_(0, rows, chosen.masked_fill(following[rows, :, None], 0.0))
        rows, arm = moving.nonzero(as_tuple=True)  # the next straight move along each path, as rrt-connect's follower moves
        world = ids[rows]
        self._index[world, arm], action[rows, arm] = step_along(
            env.world.q[world, arm], self._paths[world, arm], self._index[world, arm], self._count[world, arm],
            env.world.action_step,
        )  # fmt: skip
        return {agent: action[:, a] for a, agent in enumerate(env.agents)}

    def replaced_moves(self, env_ids: torch.Tensor) -> None:
        """Told by a shield that it replaced this step's moves of the worlds ``env_ids`` ``(j,)``."""
        self.replaced[env_ids] += 1

    def checked_moves(self, env_ids: torch.Tensor) -> torch.Tensor:
        """Whether the moves of the worlds ``env_ids`` ``(m,)`` at this step follow a path checked with
        a margin against the environment's collision model, ``(m,)`` bool (a shield need not test them)."""
        return self.checked[env_ids] & (self.following[env_ids] & ~self.parked[env_ids]).any(dim=-1)

    def _plan(self, world: int, arm: int) -> None:
        """Plans the path of arm ``arm`` of world ``world`` from where it stands to its target, around
        the other arms where they stand."""
        w = self.env.world
        space = ArmSpace(w, world, arm)
        start = w.q[world, arm]
        with torch.no_grad():
            gap = float(space.clearance(start[None])[0])
        # An arm that stalled inside the planning margin plans with the rounding one, or with none
        space.margin = next((m for m in (PLANNING_MARGIN, ROUNDING_MARGIN) if gap > m), 0.0)
        planner = RRTConnect(space, self.rrt, seed=int(w.world_seed[world]))
        tic = time.perf_counter()
        plan = planner.plan_to_poses(start, self._goal_poses(planner, world, arm))
        plan.seconds = time.perf_counter() - tic
        self.plans.append((world, arm, plan))
        self.planned[world, arm] = True
        self.fallbacks[world] = True
        if plan.waypoints is not None:
            plan.waypoints = plan.waypoints.to(self.env.device)
            count = plan.waypoints.shape[0]
            if count > self._paths.shape[2]:
                self._paths = torch.nn.functional.pad(self._paths, (0, 0, 0, count - self._paths.shape[2]))
            self._paths[world, arm, :count] = plan.waypoints
            self._count[world, arm] = count
            self._index[world, arm] = 0
            self.following[world, arm] = True
            self.parked[world, arm] = False
            self.replaced[world, arm] = 0
            self.checked[world] = space.margin > 0  # without a margin, float rounding could still touch

    def _goal_poses(self, planner: RRTConnect, world: int, arm: int) -> torch.Tensor:
        """The free poses ``(M, n)`` of arm ``arm`` at its target. When the target is where the arm
        meets the others for the next cut (in ``dual`` the picker at a stem, the collector at the
        bunch's hold point: see :meth:`Task.meeting_points`), it prefers the poses that leave each
        other arm a free pose at its own meeting point, so that parked there it does not block it."""
        w, space = self.env.world, planner.space
        goals = planner.goal_poses(self.targets[world, arm])
        if w.num_arms == 1 or goals.shape[0] == 0:
            return goals
        meeting, cut_to_come = self.env.task.meeting_points(w)  # (B, A, 3), (B,)
        if not bool(cut_to_come[world]) or not torch.equal(meeting[world, arm], self.targets[world, arm]):
            return goals
        for other in range(w.num_arms):
            if other == arm:
                continue
            theirs = ArmSpace(w, world, other, around_other_arms=False)
            their_goals = RRTConnect(theirs, self.rrt).goal_poses(meeting[world, other])
            if their_goals.shape[0] == 0:
                continue
            with torch.no_grad():
                gaps = space.arm_gaps(space.arm.link_segments(goals), theirs.arm.link_segments(their_goals), theirs.radii)
            leaves_room = (gaps > space.margin).any(dim=-1)  # (M,)
            if bool(leaves_room.any()):
                goals = goals[leaves_room]
        return goals

    @property
    def planning_seconds(self) -> float:
        """Wall time of every plan made."""
        return sum(plan.seconds for _, _, plan in self.plans)
