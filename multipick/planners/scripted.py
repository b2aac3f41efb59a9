"""A scripted controller: inverse kinematics and straight moves, no learning.

It proves a task solvable and its bookkeeping right, and is the floor a policy must beat. Reaching
moves go straight in joint space to the inverse-kinematics pose the scene was sampled with (the
picker's from above the stem, the collector's from below the hold point, so the two poses keep
clear of each other). A carried bunch moves in a straight tool-point line instead: every step the
next point on the line goes through inverse kinematics (the solution nearest the current pose), so
the hanging bunch never dips toward the deck. Joints step at most one full action. It ignores
obstacles; in ``dual`` it keeps the two arms apart by timing alone: they take turns.
"""

from __future__ import annotations

import torch

from multipick.env.vec_env import VecEnv
from multipick.planners.paths import clear_pose


class ScriptedController:
    """Joint-space reaching and straight-line carrying.

    Args:
        env: The batched environment whose worlds it drives.
        speed: Tool-point distance per step along a carrying line (m); the joint step limit may slow it.
        retreat: How far the gripper first lowers a freshly cut bunch, away from the cutter (m).
        approach_samples: Approach angles the inverse kinematics tries per step of a straight tool-point line.
    """

    def __init__(
        self, env: VecEnv, speed: float = 0.01, retreat: float = 0.08, lift: float = 0.15, approach_samples: int = 72
    ):
        self.env = env
        self.world = world = env.world
        self.task = env.task
        self.speed = speed
        self.approach_samples = approach_samples
        self.path_approach_samples = 36
        self.retreat = torch.tensor([0.0, 0.0, retreat], device=world.device)
        self.lift = torch.tensor([0.0, 0.0, lift], device=world.device)
        B = world.num_worlds
        self.lowered = torch.zeros(B, dtype=torch.bool, device=world.device)  # cut bunch lowered
        self.via = torch.zeros(B, dtype=torch.bool, device=world.device)  # going through the pose above the cell
        self.transfer_q = world.q[:, 0].clone()  # (B, n) the collector's chosen pose above the carried bunch's cell

    @property
    def over_cell(self) -> torch.Tensor:
        """Whether each world's carried bunch is lowered and on its last leg to the cell, ``(B,)``."""
        return self.world.carrying & self.lowered & ~self.via

    def actions(self) -> dict[str, torch.Tensor]:
        """This step's actions.

        The arms take turns, so their paths never cross: the picker goes to its pose at the next
        stem while the collector waits where it is; once the picker holds there, the collector
        comes to its pose at the hold point. After the cut the collector lowers the bunch by
        ``retreat`` (away from the cutter) and carries it over its cell and down into it (see
        :meth:`_carry_pose`), while the picker holds still until the bunch is over the cell. With
        nothing left, both go home.
        """
        world, task = self.world, self.task
        B, N, tol = world.num_worlds, world.num_bunches, self.env.config.rewards.tol
        rows = torch.arange(B, device=world.device)
        fresh = self.env.steps == 0  # worlds starting an episode forget the last one's carry legs
        self.lowered &= ~fresh
        self.via &= ~fresh
        working = (task.bunches_cut < N).unsqueeze(-1)
        next_bunch = task.bunches_cut.clamp_max(N - 1)
        carrying = world.carrying.unsqueeze(-1)
        targets = task.targets(world)
        picker_ready = torch.ones_like(working)
        if world.picker is not None:
            p = world.picker
            picker_ready = ((targets[:, p] - world.tool_point[:, p]).norm(dim=-1) <= tol).unsqueeze(-1)
        steps = []
        for a, role in enumerate(world.roles):
            here, home = world.q[:, a], world.start_q[a].expand(B, -1)
            at_bunch = world.goal_q[rows, next_bunch, a]  # (B, n) the pose the scene was sampled with
            if role == "picker":
                holding_still = carrying & ~self.over_cell.unsqueeze(-1)
                goal = torch.where(holding_still, here, torch.where(working, at_bunch, home))
            else:
                goal = torch.where(working, torch.where(picker_ready, at_bunch, here), home)
                goal = torch.where(carrying, self._carry_pose(a, targets[:, a]), goal)
            steps.append(straight_step(goal - here, world.action_step))
        step = torch.stack(steps, dim=1)
        return {agent: step[:, i] for i, agent in enumerate(self.env.agents)}

    def _carry_pose(self, a: int, cell: torch.Tensor) -> torch.Tensor:
        """The collector's next pose while carrying, ``(B, n)``.

        First the bunch is lowered straight down. Then the collector moves straight in joint space
        to its pose at the cell, chosen among the inverse-kinematics solutions there as the nearest
        whose straight path keeps the arm and the bunch clear of the deck, the box and the picker;
        when no such path exists it goes through a pose ``lift`` above the cell, chosen the same way.
        """
        world = self.world
        q_now = world.q[:, a]
        lowering, at_bottom = lowering_pose(self.env, self.retreat, self.speed, self.approach_samples)
        was_lowered = self.lowered
        self.lowered = world.carrying & (self.lowered | at_bottom)
        start = (self.lowered & ~was_lowered).nonzero(as_tuple=True)[0]
        if start.numel():
            direct, clear = self._clear_pose(a, start, cell[start])
            over, _ = self._clear_pose(a, start, cell[start] + self.lift)
            self.transfer_q[start] = torch.where(clear.unsqueeze(-1), direct, over)
            self.via[start] = ~clear
        arrived = self.lowered & self.via & ((q_now - self.transfer_q).abs().amax(dim=-1) < 1e-3)
        onward = arrived.nonzero(as_tuple=True)[0]
        if onward.numel():
            self.transfer_q[onward], _ = self._clear_pose(a, onward, cell[onward])
            self.via[onward] = False
        return torch.where(self.lowered.unsqueeze(-1), self.transfer_q, lowering)

    def _clear_pose(self, a: int, worlds: torch.Tensor, point: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Arm ``a``'s pose at ``point`` ``(m, 3)`` nearest its current pose whose straight joint path
        keeps the arm and the carried bunch clear of the deck, the box and the other arm."""
        world = self.world
        others = [i for i in range(world.num_arms) if i != a]
        other_capsules = world.link_capsules[worlds][:, others] if others else None
        return clear_pose(
            world, a, world.q[worlds, a], point, other_capsules, carrying=True, approach_samples=self.path_approach_samples
        )


def lowering_pose(env: VecEnv, retreat: torch.Tensor, speed: float, approach_samples: int):
    """The collector's next pose lowering its bunch, ``(B, n)``, and whether it is at the bottom, ``(B,)``.

    A straight tool-point line down by ``retreat`` (a ``(3,)`` offset) from the carried bunch's
    hold point, no lower than keeps the bunch off the deck; "at the bottom" also where the arm
    reaches no lower.
    """
    world, task, tol = env.world, env.task, env.config.rewards.tol
    a, scene = world.collector, world.scene
    rows = torch.arange(world.num_worlds, device=world.device)
    tool, q_now = world.tool_point[:, a], world.q[:, a]
    below = world.hold_point[rows, task.carried_bunch] - retreat
    lowest = scene.ground_z + scene.bunch_length + scene.bunch_radius + 0.02
    below = torch.cat((below[:, :2], below[:, 2:].clamp_min(lowest)), dim=-1)
    step = (below - tool) * (speed / (below - tool).norm(dim=-1, keepdim=True).clamp_min(1e-9)).clamp_max(1.0)
    q, reachable = world.arms[a].inverse(tool + step, reference=q_now, approach_samples=approach_samples)
    at_bottom = ((tool - below).norm(dim=-1) <= tol) | ~reachable
    return torch.where(reachable.unsqueeze(-1), q, q_now), at_bottom


def straight_step(offset: torch.Tensor, action_step: float) -> torch.Tensor:
    """Actions that move every joint along the straight joint-space line of ``offset`` ``(B, n)``.

    The whole vector is scaled so that its largest joint moves at most one full step, so all joints
    arrive together and the arm follows the line (clipping each joint alone would bend it).
    """
    step = offset / action_step
    return step / step.abs().amax(dim=-1, keepdim=True).clamp_min(1.0)
