"""A collection path library: one joint-space path per grid cell, planned once and replayed.

The collection box is fixed on the platform and its cells are known, so the collector's way from a
fixed ready pose above the box down to each cell can be planned once (the paper's collection paths
b1, b2, …) and replayed at every placement instead of being planned again.
:class:`CollectionPathLibrary` plans, stores, saves and loads those paths; :class:`LibraryController`
replays them in the ``collect`` task; ``runners.library.measure_library`` measures the planning time a placement
saves against planning it from scratch, and how well episodes go either way.

The paths are checked against what does not change between episodes — the deck and the box — with
the carried bunch hanging from the gripper. Canopy obstacles change every episode and are not in
them, so the library is measured on scenes without obstacles.
"""

from __future__ import annotations

import pickle
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch

from multipick.env.vec_env import VecEnv
from multipick.files import atomic_save
from multipick.planners.paths import clear_pose, straight_path_clear
from multipick.planners.scripted import lowering_pose, straight_step
from multipick.world.world import World

# File format tag and version of a saved library.
FORMAT = "multipick.collection-paths"
VERSION = 1
# Height of the via pose above a cell when the straight path down to it is not clear (m).
LIFT = 0.15
# Approach angles tried by inverse kinematics when choosing a pose (as the scripted controller does).
APPROACH_SAMPLES = 36
# A waypoint is reached when every joint is within this of it (rad).
ARRIVED = 1e-3
# Tensors a library file holds, and the floats.
TENSOR_FIELDS = ("ready_q", "cell_point", "waypoints", "counts", "clear", "plan_seconds")
FLOAT_FIELDS = ("plan_seconds_total", "lift")


def plan_placement(
    world: World, q_from: torch.Tensor, point: torch.Tensor, lift: float = LIFT
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Plans the collector's way to placement points from scratch, carrying a bunch.

    The way is a straight joint path to the pose at the point chosen by :func:`clear_pose` (the
    nearest whose path keeps the arm and the hanging bunch clear of the deck and the box); where no
    such path exists, two: to a pose ``lift`` above the point, then down to the point, each chosen
    the same way. The scripted controller makes these calls at every placement (and one more: it
    always chooses the pose above the cell too, in case the direct path is not clear).

    Args:
        world: The world (its collector arm, deck and box).
        q_from: The collector's start configurations, ``(m, n)``.
        point: Placement points, ``(m, 3)``.
        lift: Height of the via pose above the point (m).

    Returns:
        ``(waypoints (m, 3, n), counts (m,), clear (m,))``: the first ``counts`` waypoints, starting
        at ``q_from``, are the path (the rest repeat its last); ``clear`` where every segment is.
    """
    a = world.collector
    direct, clear = clear_pose(world, a, q_from, point, approach_samples=APPROACH_SAMPLES)
    waypoints = torch.stack((q_from, direct, direct), dim=1)  # (m, 3, n)
    counts = torch.full(clear.shape, 2, dtype=torch.int64, device=q_from.device)

    # Blocked straight paths go through the pose above the point
    via = (~clear).nonzero(as_tuple=True)[0]
    if via.numel():
        above = point[via] + torch.tensor([0.0, 0.0, lift], device=point.device)
        over, over_clear = clear_pose(world, a, q_from[via], above, approach_samples=APPROACH_SAMPLES)
        down, down_clear = clear_pose(world, a, over, point[via], approach_samples=APPROACH_SAMPLES)
        waypoints[via, 1], waypoints[via, 2] = over, down
        counts[via] = 3
        clear[via] = over_clear & down_clear
    return waypoints, counts, clear


@dataclass
class CollectionPathLibrary:
    """One planned path per grid cell from a fixed ready pose, to replay at every placement.

    Shapes: ``C`` cells, ``W`` waypoints per path (padded), ``n`` joints.
    """

    ready_q: torch.Tensor
    """``(n,)`` the collector's ready pose every path starts from."""
    cell_point: torch.Tensor
    """``(C, 3)`` the placement points the paths were planned to."""
    waypoints: torch.Tensor
    """``(C, W, n)`` each cell's path; waypoint 0 is the ready pose, entries past the count repeat the last."""
    counts: torch.Tensor
    """``(C,)`` int64 waypoints of each path."""
    clear: torch.Tensor
    """``(C,)`` bool: every straight segment of the path passed :func:`straight_path_clear`."""
    plan_seconds: torch.Tensor
    """``(C,)`` float64 wall seconds spent planning each cell's path."""
    plan_seconds_total: float
    """Wall seconds spent planning the whole library."""
    lift: float
    """Height of the via pose above a cell (m)."""

    # ------------------------------------------------------------------ planning
    @classmethod
    def plan(cls, world: World, ready_q: torch.Tensor | None = None, lift: float = LIFT) -> CollectionPathLibrary:
        """Plans every cell's path once, one cell at a time, timing each.

        Args:
            world: A world with a collector (only its arm, deck and box are used).
            ready_q: The ready pose, ``(n,)``; defaults to the collector's home pose, above the box.
            lift: Height of the via pose above a cell (m).

        Raises:
            ValueError: without a collector, or for a ready pose of the wrong shape, outside the
                joint limits, or touching the deck or the box with the bunch hanging.
        """
        if world.collector is None:
            raise ValueError("a collection path library needs a world with a collector arm")
        a, n = world.collector, world.n_joints
        ready = world.start_q[a] if ready_q is None else torch.as_tensor(ready_q, dtype=torch.float32, device=world.device)
        if ready.shape != (n,):
            raise ValueError(f"ready_q has shape {tuple(ready.shape)}; allowed: ({n},), one angle per joint")
        if not bool(world.arms[a].within_limits(ready)):
            raise ValueError(f"ready_q={[round(v, 3) for v in ready.tolist()]} is outside the collector's joint limits")
        if not bool(straight_path_clear(world, a, ready[None], ready[None, None])[0, 0]):
            raise ValueError("ready_q touches the deck or the box with the bunch hanging; choose a pose higher up")

        # One cell at a time, as each would be planned at a placement
        parts, seconds = [], []
        start = time.perf_counter()
        for cell in range(world.num_cells):
            began = time.perf_counter()
            parts.append(plan_placement(world, ready[None], world.cell_point[cell : cell + 1], lift))
            seconds.append(time.perf_counter() - began)
        total = time.perf_counter() - start
        waypoints, counts, clear = (torch.cat(field) for field in zip(*parts))
        return cls(
            ready_q=ready.cpu(),
            cell_point=world.cell_point.cpu(),
            waypoints=waypoints.cpu(),
            counts=counts.cpu(),
            clear=clear.cpu(),
            plan_seconds=torch.tensor(seconds, dtype=torch.float64),
            plan_seconds_total=total,
            lift=float(lift),
        )

    # ------------------------------------------------------------------ replay
    def route(
        self, world: World, q_from: torch.Tensor, cells: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The collector's way from ``q_from`` into ``cells``: to the ready pose, then the stored path.

        The straight joint move to the ready pose is checked with the bunch hanging; where it is not
        clear, that placement is planned from scratch instead (:func:`plan_placement`).

        Args:
            world: The world the library is replayed in (on the library's device).
            q_from: The collector's configurations, ``(m, n)``.
            cells: The cell of each, ``(m,)`` int64.

        Returns:
            ``(route (m, W + 1, n), length (m,), clear (m,), planned (m,))``: the first ``length``
            waypoints are the way, starting at ``q_from`` (the rest repeat the last); ``clear`` where
            every segment is; ``planned`` where the placement was planned from scratch.
        """
        m, W = q_from.shape[0], self.waypoints.shape[1]
        ready = self.ready_q.expand(m, 1, -1)
        to_ready = straight_path_clear(world, world.collector, q_from, ready)[:, 0]
        route = torch.cat((q_from.unsqueeze(1), self.waypoints[cells]), dim=1)  # (m, W + 1, n)
        length = self.counts[cells] + 1
        clear = to_ready & self.clear[cells]

        # Where the way to the ready pose is blocked, plan from scratch
        planned = ~to_ready
        blocked = planned.nonzero(as_tuple=True)[0]
        if blocked.numel():
            waypoints, counts, fresh_clear = plan_placement(
                world, q_from[blocked], self.cell_point[cells[blocked]], self.lift
            )
            pad = waypoints[:, -1:].expand(-1, W + 1 - waypoints.shape[1], -1)
            route[blocked] = torch.cat((waypoints, pad), dim=1)
            length[blocked], clear[blocked] = counts, fresh_clear
        return route, length, clear, planned

    def to(self, device: str | torch.device) -> CollectionPathLibrary:
        """A copy with every tensor on ``device``."""
        fields = {name: getattr(self, name).to(device) for name in TENSOR_FIELDS}
        return CollectionPathLibrary(**fields, plan_seconds_total=self.plan_seconds_total, lift=self.lift)

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        """Writes the library to ``path`` atomically (a temporary file in the same folder, renamed over it).

        Returns:
            The path written.
        """
        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        data = {"format": FORMAT, "version": VERSION}
        data.update({name: getattr(self, name).cpu() for name in TENSOR_FIELDS})
        data.update({name: float(getattr(self, name)) for name in FLOAT_FIELDS})
        atomic_save(data, target)
        return target

    @classmethod
    def load(cls, path: str | Path) -> CollectionPathLibrary:
        """Reads a library written by :meth:`save` (tensors on the CPU).

        Raises:
            ValueError: one line, for a missing, unreadable, truncated or foreign file, or one whose
                fields do not fit together.
        """
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                data = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise ValueError(f"{path}: no such collection path library file") from None
        except (OSError, RuntimeError, EOFError, pickle.UnpicklingError, ValueError):
            raise ValueError(f"{path}: not a readable collection path library (truncated, or not a torch file)") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"{path}: not a multipick collection path library (no {FORMAT!r} format tag)")
        if data.get("version") != VERSION:
            raise ValueError(f"{path}: collection path library version {data.get('version')!r}; allowed: {VERSION}")
        fields = {name: data.get(name) for name in TENSOR_FIELDS + FLOAT_FIELDS}
        if not _consistent(fields):
            raise ValueError(f"{path}: collection path library with missing or mismatched fields")
        return cls(**fields)


def _consistent(fields: dict) -> bool:
    """Whether a loaded library's fields have the types and shapes that fit together."""
    tensors = [fields[name] for name in TENSOR_FIELDS]
    if not all(isinstance(t, torch.Tensor) for t in tensors) or not all(isinstance(fields[n], float) for n in FLOAT_FIELDS):
        return False
    ready, cells, waypoints, counts, clear, seconds = tensors
    if ready.dim() != 1 or waypoints.dim() != 3 or cells.dim() != 2 or cells.shape[1] != 3:
        return False
    C, W, n = waypoints.shape
    return (
        ready.shape[0] == n
        and cells.shape[0] == C
        and counts.shape == clear.shape == seconds.shape == (C,)
        and counts.dtype == torch.int64
        and clear.dtype == torch.bool
        and bool(((counts >= 1) & (counts <= W)).all())
    )


class LibraryController:
    """Replays a collection path library in the ``collect`` task.

    Each episode, the collector first lowers the bunch straight down by ``retreat`` (as the
    scripted controller does, a straight tool-point line through inverse kinematics), then takes
    the way of :meth:`CollectionPathLibrary.route` from there: a checked straight joint move to the
    ready pose and the stored path of the bunch's cell, waypoint by waypoint along straight
    joint-space lines (a blocked way to the ready pose is planned from scratch instead).

    Args:
        env: A batched ``collect`` environment.
        library: The library, planned for this platform (its cells are checked against the world's).
        speed: Tool-point distance per lowering step (m).
        retreat: How far the bunch is lowered first (m).
        approach_samples: Approach angles the inverse kinematics tries per lowering step.

    Raises:
        ValueError: for an environment whose collector does not start holding a bunch, or a library
            whose paths do not end at the world's cells.
    """

    def __init__(
        self,
        env: VecEnv,
        library: CollectionPathLibrary,
        speed: float = 0.01,
        retreat: float = 0.08,
        approach_samples: int = 72,
    ):
        world = env.world
        if world.collector is None or not env.task.start_holding:
            raise ValueError(
                f"LibraryController drives the collect task; task {env.config.name!r} does not start holding a bunch"
            )
        self.env, self.world, self.task = env, world, env.task
        self.library = library = library.to(world.device)
        self._check_fits(library)
        self.speed, self.approach_samples = speed, approach_samples
        self.retreat = torch.tensor([0.0, 0.0, retreat], device=world.device)
        B, n, W = world.num_worlds, world.n_joints, library.waypoints.shape[1]
        dev = world.device
        self.lowered = torch.zeros(B, dtype=torch.bool, device=dev)  # bunch lowered, way chosen
        self.route = torch.zeros(B, W + 1, n, device=dev)  # each world's way into its cell
        self.route_length = torch.ones(B, dtype=torch.int64, device=dev)
        self.waypoint = torch.zeros(B, dtype=torch.int64, device=dev)  # the waypoint it heads for
        self.decision_q = torch.zeros(B, n, device=dev)  # the pose the way was chosen from
        self.route_clear = torch.zeros(B, dtype=torch.bool, device=dev)
        self.decided = torch.zeros(B, dtype=torch.bool, device=dev)  # a way was chosen this episode
        self.planned = torch.zeros(B, dtype=torch.bool, device=dev)  # the way was planned from scratch

    def _check_fits(self, library: CollectionPathLibrary) -> None:
        """Raises ``ValueError`` unless every path ends with the gripper at the world's cell."""
        world, tol = self.world, self.env.config.rewards.tol
        if library.cell_point.shape != world.cell_point.shape or library.ready_q.shape[0] != world.n_joints:
            raise ValueError(
                f"the library has {library.cell_point.shape[0]} cells for a {library.ready_q.shape[0]}-joint arm; "
                f"this world has {world.num_cells} cells and {world.n_joints} joints"
            )
        cells = torch.arange(world.num_cells, device=world.device)
        last = library.waypoints[cells, library.counts - 1]  # (C, n)
        miss = (world.arms[world.collector].joint_positions(last)[:, -1] - world.cell_point).norm(dim=-1)
        if bool((miss > tol).any()):
            cell = int(miss.argmax())
            raise ValueError(f"the library does not fit this world: the path of cell {cell} ends {miss[cell]:.3f} m from it")

    def actions(self) -> dict[str, torch.Tensor]:
        """This step's actions: lowering, then along the chosen way; still once the bunch is placed."""
        world, task = self.world, self.task
        a, rows = world.collector, torch.arange(world.num_worlds, device=world.device)
        q_now = world.q[:, a]
        fresh = self.env.steps == 0  # worlds starting an episode forget the last one's way
        self.lowered &= ~fresh
        self.decided &= ~fresh
        self.planned &= ~fresh

        # Lowering, until the point below the hold point, or as far as the arm reaches
        lowering, at_bottom = self._lowering_pose()
        was_lowered = self.lowered
        self.lowered = world.carrying & (self.lowered | at_bottom)
        start = (self.lowered & ~was_lowered).nonzero(as_tuple=True)[0]
        if start.numel():
            cells = world.bunch_cell[start, task.carried_bunch[start]]
            route, length, clear, planned = self.library.route(world, q_now[start], cells)
            self.route[start], self.route_length[start], self.waypoint[start] = route, length, 0
            self.decision_q[start], self.route_clear[start], self.planned[start] = q_now[start], clear, planned
            self.decided[start] = True

        # Along the way: on to the next waypoint once this one is reached
        heading = self.route[rows, self.waypoint]
        reached = (q_now - heading).abs().amax(dim=-1) < ARRIVED
        self.waypoint = torch.where(reached & (self.waypoint < self.route_length - 1), self.waypoint + 1, self.waypoint)
        goal = torch.where(self.lowered.unsqueeze(-1), self.route[rows, self.waypoint], lowering)
        goal = torch.where(world.carrying.unsqueeze(-1), goal, q_now)
        step = straight_step(goal - q_now, world.action_step)
        return {agent: step if i == a else torch.zeros_like(step) for i, agent in enumerate(self.env.agents)}

    def _lowering_pose(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The collector's next pose lowering the bunch ``(B, n)``, and whether it is at the bottom ``(B,)``:
        the same straight line down as :class:`ScriptedController`'s."""
        return lowering_pose(self.env, self.retreat, self.speed, self.approach_samples)
