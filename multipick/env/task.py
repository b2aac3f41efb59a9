"""What a task decides: its arms, each agent's target and phase, the cut and place events, success.

One state machine serves every task. Per world it counts the bunches cut and placed; the picker's
target is the stem of the next bunch to cut, the collector's the hold point of that bunch or, while
it carries a bunch, the placement point of the bunch's cell; an agent with nothing left to do goes
back to its home tool point (``done_target='stay'``: it holds its tool where its work ended).
``pick`` is the machine without a collector (reaching the stem is the cut, and the episode's goal),
``collect`` is the machine without a picker, starting with the bunch in the gripper, and ``dual``
is the whole machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from multipick.env.config import TaskConfig
from multipick.robot.arm import Arm
from multipick.world.world import World

# Tool capsules (radius, length back from the tool point), m.
CUTTER = (0.025, 0.05)
GRIPPER = (0.03, 0.06)


@dataclass
class TaskStep:
    """What happened in the task on one step; every field is per world or per (world, agent)."""

    success: torch.Tensor
    """``(B,)`` bool: the episode's goal is met."""
    failed: torch.Tensor
    """``(B,)`` bool: the goal can no longer be met (a bunch was dropped and nothing is left to do)."""
    team: torch.Tensor
    """``(B, A)`` team reward (``k_cut``, ``k_place``, ``k_drop``), the same for every agent."""


class Task:
    """A task on the batched world; the files in ``tasks/`` choose its configuration.

    Args:
        config: The task's configuration.
    """

    config_class = TaskConfig
    start_holding = False
    """Whether the collector starts every episode holding the first bunch (the ``collect`` task)."""
    training_defaults: dict = {}
    """Training settings (fields of ``multipick.training.config.TrainConfig``) this task trains with unless told otherwise."""

    def __init__(self, config: TaskConfig):
        self.config = config
        self.roles = tuple(config.agents)

    # ------------------------------------------------------------------ arms
    def make_arms(self) -> list[Arm]:
        """One arm per agent: the paper's arm with a cutter (picker) or a gripper (collector), on its base, in its home pose."""
        c = self.config
        arms = []
        for role in self.roles:
            if role == "picker":
                base, yaw, start, (radius, length) = c.picker_base, c.picker_base_yaw_deg, c.picker_start_deg, CUTTER
            else:
                base, yaw, start, (radius, length) = c.collector_base, c.collector_base_yaw_deg, c.collector_start_deg, GRIPPER
            arms.append(
                Arm.paper(
                    base_position=base,
                    base_yaw=math.radians(yaw),
                    tool_radius=radius,
                    tool_length=length,
                    start=tuple(math.radians(v) for v in start),
                )
            )
        return arms

    # ------------------------------------------------------------------ state
    def bind(self, world: World) -> None:
        """Allocates the task's per-world state for ``world``."""
        B, dev = world.num_worlds, world.device
        self.bunches_cut = torch.zeros(B, dtype=torch.int64, device=dev)  # picker's next bunch
        self.bunches_placed = torch.zeros(B, dtype=torch.int64, device=dev)
        self.bunches_dropped = torch.zeros(B, dtype=torch.int64, device=dev)
        self.carried_bunch = torch.zeros(B, dtype=torch.int64, device=dev)  # valid while world.carrying
        self.rest_point = world.home_tool.expand(B, -1, -1).clone()  # (B, A, 3) where each tool stood when its work ended
        self._rows = torch.arange(B, device=dev)

    def reset_idx(self, world: World, env_ids: torch.Tensor) -> None:
        """Resets the task's state of the given worlds (the world has already been reset)."""
        self.bunches_cut[env_ids] = 1 if self.start_holding else 0
        self.bunches_placed[env_ids] = 0
        self.bunches_dropped[env_ids] = 0
        self.carried_bunch[env_ids] = 0
        self.rest_point[env_ids] = world.tool_point[env_ids]

    # ------------------------------------------------------------------ targets and phases
    def targets(self, world: World) -> torch.Tensor:
        """Each agent's current target, ``(B, A, 3)``."""
        meeting, left = self.meeting_points(world)  # (B, A, 3), (B,) a bunch is still to cut
        columns = []
        stay = self.config.done_target == "stay"
        for a, role in enumerate(self.roles):
            home = self.rest_point[:, a] if stay else world.home_tool[a].expand(world.num_worlds, 3)
            target = torch.where(left.unsqueeze(-1), meeting[:, a], home)
            if role == "collector":
                cell = world.cell_point[world.bunch_cell[self._rows, self.carried_bunch]]
                target = torch.where(world.carrying.unsqueeze(-1), cell, target)
            columns.append(target)
        return torch.stack(columns, dim=1)

    def meeting_points(self, world: World) -> tuple[torch.Tensor, torch.Tensor]:
        """Where the arms must stand at the same time for the next cut: the picker at the next stem
        and the collector at that bunch's hold point, ``(B, A, 3)``, and whether a cut is still to
        come, ``(B,)`` bool (a planner picks poses at one that leave the other arm room at its own).
        """
        next_bunch = self.bunches_cut.clamp_max(world.num_bunches - 1)
        points = [
            (world.stem_point if role == "picker" else world.hold_point)[self._rows, next_bunch] for role in self.roles
        ]
        return torch.stack(points, dim=1), self.bunches_cut < world.num_bunches

    def phase(self, world: World, targets: torch.Tensor | None = None) -> torch.Tensor:
        """Each agent's phase index (see ``observations.PHASES``), ``(B, A)``.

        ``reach`` while going to a target, ``hold`` while waiting in tolerance of a stem or hold
        point for the other arm, ``carry`` while the collector carries a bunch, ``done`` once the
        agent has nothing left to do but go home.

        Args:
            targets: Each agent's current target, ``(B, A, 3)``; computed when None.
        """
        targets = self.targets(world) if targets is None else targets
        within = (targets - world.tool_point).norm(dim=-1) <= self.config.rewards.tol
        left = self.bunches_cut < world.num_bunches
        phases = []
        for a, role in enumerate(self.roles):
            working = left & ~world.carrying if role == "collector" else left
            phase = torch.where(working, torch.where(within[:, a], 1, 0), 3)
            if role == "collector":
                phase = torch.where(world.carrying, 2, phase)
            phases.append(phase)
        return torch.stack(phases, dim=1).to(torch.int64)

    def progress(self, world: World) -> torch.Tensor:
        """Shares of the episode's bunches cut and placed, ``(B, 2)``."""
        N = world.num_bunches
        return torch.stack((self.bunches_cut, self.bunches_placed), dim=-1).to(torch.float32) / N

    # ------------------------------------------------------------------ events
    def advance(self, world: World, within: torch.Tensor) -> TaskStep:
        """Cuts, holds and places bunches after a step.

        A cut happens when the picker is within ``tol`` of the next stem and, with a collector, the
        collector (not carrying) is within ``tol`` of that bunch's hold point; with
        ``cut_requires_hold`` off, the picker cuts alone and an unheld bunch drops. A held bunch
        hangs from the gripper until the collector is within ``tol`` of its cell's placement point.

        Args:
            world: The world, after the move.
            within: Whether each agent is within ``tol`` of its target and did not collide, ``(B, A)``.
        """
        c = self.config
        B, N, dev = world.num_worlds, world.num_bunches, world.device
        team = torch.zeros(B, device=dev)
        left = self.bunches_cut < N
        picker, collector = world.picker, world.collector
        if c.done_target == "stay":  # where each agent still at work stands: its rest point should this step end its work
            working = torch.stack([left | world.carrying if role == "collector" else left for role in self.roles], dim=1)
            self.rest_point.copy_(torch.where(working.unsqueeze(-1), world.tool_point, self.rest_point))
        holding = torch.zeros(B, dtype=torch.bool, device=dev)
        if collector is not None:
            holding = within[:, collector] & ~world.carrying & left
            placed = within[:, collector] & world.carrying
            self.bunches_placed += placed.to(torch.int64)
            team = team + placed * c.rewards.k_place
            carrying = world.carrying & ~placed
        if picker is not None:
            ready = within[:, picker] & left
            if collector is None:
                cut, held = ready, torch.zeros_like(ready)
            elif c.cut_requires_hold:
                cut = held = ready & holding
            else:
                cut, held = ready, ready & holding
            dropped = cut & ~held
            if collector is not None:
                team = team + held * c.rewards.k_cut + dropped * c.rewards.k_drop
                self.carried_bunch = torch.where(held, self.bunches_cut, self.carried_bunch)
                carrying = carrying | held
                self.bunches_dropped += dropped.to(torch.int64)
            self.bunches_cut += cut.to(torch.int64)
        if collector is not None:
            world.carrying.copy_(carrying)
            success = self.bunches_placed >= N
        else:
            success = self.bunches_cut >= N
        failed = (self.bunches_dropped > 0) & (self.bunches_cut >= N) & ~world.carrying
        return TaskStep(success=success, failed=failed, team=team.unsqueeze(-1).expand(B, world.num_arms))
