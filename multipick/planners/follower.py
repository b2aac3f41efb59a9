"""Following planned joint paths in the batched environment, one straight move per path segment."""

from __future__ import annotations

import torch

from multipick.env.vec_env import VecEnv
from multipick.planners.scripted import straight_step

# How close a joint configuration must come to a waypoint to count as there (rad).
WAYPOINT_REACHED = 1e-5


class PathFollower:
    """Drives one agent's arm in every world through its waypoints with straight joint moves.

    Each step moves the arm's largest joint by one full action toward the next waypoint (the
    others in proportion), the same moves :meth:`ArmSpace.segment_points` checks. A world
    without a path stands still until its episode runs out.

    Args:
        env: The batched environment.
        paths: One ``(P_i, n)`` tensor of waypoints per world (the first is the start pose), or None.
        agent: The agent whose arm follows the paths; other agents stand still.
    """

    def __init__(self, env: VecEnv, paths: list[torch.Tensor | None], agent: str):
        if len(paths) != env.num_envs:
            raise ValueError(f"PathFollower got {len(paths)} paths for {env.num_envs} worlds")
        self.env = env
        self.agent = agent
        self.arm_index = env.agents.index(agent)
        n, dev = env.world.n_joints, env.device
        longest = max((p.shape[0] for p in paths if p is not None), default=1)
        here = env.world.q[:, self.arm_index]
        self.waypoints = here[:, None].expand(-1, longest, n).clone()  # (B, P, n) padded with the last waypoint
        self.count = torch.ones(env.num_envs, dtype=torch.int64, device=dev)  # (B,) waypoints per world
        for i, path in enumerate(paths):
            if path is not None:
                self.waypoints[i, : path.shape[0]] = path.to(dev)
                self.waypoints[i, path.shape[0] :] = path[-1].to(dev)
                self.count[i] = path.shape[0]
        self.index = torch.zeros(env.num_envs, dtype=torch.int64, device=dev)  # (B,) waypoint being approached

    def actions(self) -> dict[str, torch.Tensor]:
        """This step's actions."""
        world = self.env.world
        self.index, step = step_along(world.q[:, self.arm_index], self.waypoints, self.index, self.count, world.action_step)
        return {agent: step if agent == self.agent else torch.zeros_like(step) for agent in self.env.agents}


def step_along(
    here: torch.Tensor, waypoints: torch.Tensor, index: torch.Tensor, count: torch.Tensor, action_step: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The next straight move of arms at ``here`` ``(m, n)`` along their paths ``(m, P, n)``.

    An arm that has reached its waypoint ``index`` ``(m,)`` heads for the next one, unless it was the
    last of its ``count`` ``(m,)``. Returns the waypoints now approached ``(m,)`` and the actions ``(m, n)``.
    """
    rows = torch.arange(here.shape[0], device=here.device)
    arrived = (here - waypoints[rows, index]).abs().amax(dim=-1) < WAYPOINT_REACHED
    index = torch.where(arrived & (index < count - 1), index + 1, index)
    return index, straight_step(waypoints[rows, index] - here, action_step)
