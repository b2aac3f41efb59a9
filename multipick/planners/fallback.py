"""A planner to fall back on: RRT-Connect takes over a world whose policy has stopped getting closer.

A learned policy that does not collide can still fail by settling short of its target (a local
minimum: it keeps still, or circles, until the episode runs out). :class:`PlannerFallback` watches
the tool's distance to its target in every world; once a world has gone ``stall_steps`` steps
without coming ``min_progress`` closer than it was at its last progress (``late_stall_steps``
once its episode has run ``late_steps`` steps: twice the policy's usual episode, where the few
worlds left creep or circle, and each step of theirs costs a whole batch step), or a
:class:`~multipick.planners.shield.SafetyShield` around it has replaced ``blocked_steps`` of its
moves since then (the policy keeps pushing into something), it plans an RRT-Connect path from
where the arm stands to the target and follows it to the end of the episode, one straight move
per segment, as the ``rrt-connect`` method does. Worlds that keep making progress never plan, so
the planner's cost falls only on the few episodes that need it. One arm, one target: ``pick``.

A path planned with RRT-Connect's margin was checked at every configuration it visits against the
environment's collision model (see :mod:`.configuration_space`), so :meth:`PlannerFallback.checked_moves`
tells a :class:`~multipick.planners.shield.SafetyShield` around it that those moves need no test.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from multipick.configuration import check_range
from multipick.env.vec_env import VecEnv
from multipick.planners.configuration_space import (
    PLANNING_MARGIN,
    ROUNDING_MARGIN,
    ArmSpace,
)
from multipick.planners.follower import step_along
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
    """An actor that passes ``act``'s actions on until a world stalls, then follows RRT-Connect there.

    Args:
        env: The batched environment (one agent: the arm that plans); its world is read, never moved.
        act: The actor it falls back from, ``act(observations, env_ids)`` → actions ``(m, n)`` per agent.
        config: When to fall back.
        rrt: RRT-Connect's settings (the defaults when None).

    Attributes:
        plans: The plan of every world that fell back, by world index (its waypoints None when none was found).
        fallbacks: Whether each world's episode fell back on the planner, ``(B,)`` bool.
        blocked_fallbacks: Of those, the worlds that fell back because a shield kept replacing their
            moves, ``(B,)`` bool (the others had stalled).
    """

    def __init__(
        self, env: VecEnv, act: Callable, config: FallbackConfig | None = None, rrt: RRTConnectConfig | None = None
    ):
        if len(env.agents) != 1:
            raise ValueError(f"the planner fallback drives one arm (task pick); this task has agents {list(env.agents)}")
        self.env = env
        self.act = act
        self.config = config or FallbackConfig()
        self.config.validate()
        self.rrt = rrt
        self.agent = env.agents[0]
        self.targets = env.task.targets(env.world)[:, 0].clone()  # (B, 3) each world's target
        self.best = self._distance()  # (B,) the tool's distance at its last progress
        # (B,) steps taken without progress; the first call comes before any step, so it counts none
        self.since_progress = torch.full((env.num_envs,), -1, dtype=torch.int64, device=env.device)
        self.replaced = torch.zeros_like(self.since_progress)  # (B,) moves a shield replaced since the last progress
        self.plans: dict[int, PlannedPath] = {}
        self.fallbacks = torch.zeros(env.num_envs, dtype=torch.bool, device=env.device)  # (B,) worlds that planned
        self.blocked_fallbacks = torch.zeros_like(self.fallbacks)  # (B,) of those, the ones a shield kept blocking
        self.following = torch.zeros_like(self.fallbacks)  # (B,) worlds that follow a path found
        self.checked = torch.zeros_like(self.fallbacks)  # (B,) of those, the ones whose path kept a margin
        # The paths found, padded to the longest, (B, P, n); their waypoint counts and the waypoint approached, (B,)
        self._paths = torch.zeros(env.num_envs, 1, env.action_dim, device=env.device)
        self._count = torch.ones(env.num_envs, dtype=torch.int64, device=env.device)
        self._index = torch.zeros_like(self._count)

    def _distance(self) -> torch.Tensor:
        """The tool's distance to its target in every world, ``(B,)``."""
        return (self.env.world.tool_point[:, 0] - self.targets).norm(dim=-1)

    def __call__(self, observations: dict[str, torch.Tensor], env_ids: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """This step's actions for the worlds ``env_ids`` ``(m,)`` (default: all): the policy's, or the plan's."""
        env, c = self.env, self.config
        ids = torch.arange(env.num_envs, device=env.device) if env_ids is None else env_ids.to(env.device)
        # Progress since the last call, kept for every world at once (cheaper than gathering the
        # deciding worlds' rows and scattering them back, at every step)
        deciding = torch.zeros_like(self.fallbacks).index_fill_(0, ids, True)  # (B,)
        distance = self._distance()  # (B,)
        gained = deciding & (distance < self.best - c.min_progress)  # slow but steady progress counts too
        self.best = torch.where(gained, distance, self.best)
        self.since_progress = torch.where(gained, 0, self.since_progress + deciding)
        self.replaced.masked_fill_(gained, 0)
        # A world that stalled (late in its episode, sooner), or that a shield kept blocking, plans once
        window = c.stall_steps
        if c.late_steps is not None:
            window = torch.where(env.steps >= c.late_steps, c.late_stall_steps, c.stall_steps)  # (B,)
        stalled = self.since_progress >= window
        blocked = (self.replaced >= c.blocked_steps) & ~stalled
        takeover = (stalled | blocked) & deciding & ~self.fallbacks
        if bool(takeover.any()):
            self.blocked_fallbacks |= takeover & blocked
            for world in takeover.nonzero().squeeze(-1).tolist():
                self._plan(world)
        # The plan for the worlds that fell back, the policy for the others
        following = self.following.index_select(0, ids)  # (m,)
        if not bool(following.any()):
            return {self.agent: self.act(observations, ids)[self.agent].to(env.device)}
        action = torch.zeros(ids.shape[0], env.action_dim, device=env.device)  # (m, n)
        if not bool(following.all()):
            rows = (~following).nonzero().squeeze(-1)
            chosen = self.act({agent: o.index_select(0, rows) for agent, o in observations.items()}, ids[rows])
            action.index_copy_(0, rows, chosen[self.agent].to(env.device))
        rows = following.nonzero().squeeze(-1)  # the next straight move along each path, as rrt-connect's follower moves
        world = ids[rows]
        self._index[world], action[rows] = step_along(
            env.world.q[world, 0], self._paths[world], self._index[world], self._count[world], env.world.action_step
        )
        return {self.agent: action}

    def replaced_moves(self, env_ids: torch.Tensor) -> None:
        """Told by a shield that it replaced this step's moves of the worlds ``env_ids`` ``(j,)``."""
        self.replaced[env_ids] += 1

    def checked_moves(self, env_ids: torch.Tensor) -> torch.Tensor:
        """Whether the moves of the worlds ``env_ids`` ``(m,)`` at this step follow a path checked with
        a margin against the environment's collision model, ``(m,)`` bool (a shield need not test them)."""
        return self.checked[env_ids]

    def _plan(self, world: int) -> None:
        """Plans world ``world``'s path from where its arm stands to its target."""
        w = self.env.world
        space = ArmSpace(w, world, 0)
        start = w.q[world, 0]
        with torch.no_grad():
            gap = float(space.clearance(start[None])[0])
        # An arm that stalled inside the planning margin plans with the rounding one, or with none
        space.margin = next((m for m in (PLANNING_MARGIN, ROUNDING_MARGIN) if gap > m), 0.0)
        plan = RRTConnect(space, self.rrt, seed=int(w.world_seed[world])).plan_to_point(start, self.targets[world])
        self.plans[world] = plan
        self.fallbacks[world] = True
        if plan.waypoints is not None:
            plan.waypoints = plan.waypoints.to(self.env.device)
            count = plan.waypoints.shape[0]
            if count > self._paths.shape[1]:
                self._paths = torch.nn.functional.pad(self._paths, (0, 0, 0, count - self._paths.shape[1]))
            self._paths[world, :count] = plan.waypoints
            self._count[world] = count
            self.following[world] = True
            self.checked[world] = space.margin > 0  # without a margin, float rounding could still touch

    @property
    def planning_seconds(self) -> float:
        """Wall time of every plan made."""
        return sum(plan.seconds for plan in self.plans.values())
