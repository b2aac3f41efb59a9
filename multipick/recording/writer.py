"""Writes recorded episodes and training curves into one Rerun ``.rrd`` file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import rerun as rr
import torch

from multipick.env.episodes import outcome_name
from multipick.env.vec_env import REWARD_TERMS
from multipick.geometry.rotations import matrix_to_quaternion
from multipick.recording.episodes import RecordedEpisode
from multipick.recording.layout import (
    BOX_COLOUR,
    BUNCH_COLOURS,
    DECK_COLOUR,
    EPISODE,
    ITERATION,
    STEP,
    WORLD_SPACING,
    agent_colour,
    default_blueprint,
    obstacle_styles,
    run_prefix,
)
from multipick.world.scene import box_bounds
from multipick.world.world import World

APPLICATION_ID = "multipick"
"""Rerun application id of every recording."""
# Half side of the deck drawn under the arms (m).
DECK_HALF_SIDE = 0.8


class RecordingWriter:
    """One ``.rrd`` file: the run's settings, the static scene of each world root, the recorded
    episodes and (in training) the curves. Each episode is flushed to disk as soon as it is written,
    so an interrupted run leaves a file readable up to its last episode.

    Args:
        path: The file to write (its folder is created; an existing file is replaced).
        recording_id: Shared by every file of one run, so that the viewer merges them.
        source: What made the recording: ``kind`` (training, evaluate, play), ``task``, ``overrides``,
            ``compiled`` and anything else worth keeping; stored under ``<prefix>/run``.
        world: The environment's world (for the fixed scene and the arms' capsule radii).
        agents: Agent names, in the environment's order.
        rank: The training worker's rank, or None outside training.
        blueprint_root: The root whose reward terms the default blueprint plots.
    """

    def __init__(
        self,
        path: str | Path,
        recording_id: str,
        source: dict,
        world: World,
        agents: tuple[str, ...],
        rank: int | None = None,
        blueprint_root: str = "",
    ):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.agents = tuple(agents)
        self.rank = rank
        self.scene = world.scene
        self.has_box = world.collector is not None
        self.collector = world.collector
        self.link_radii = world.link_radii.cpu().numpy()  # (A, L)
        self.cell_point = world.cell_point.cpu().numpy()
        self.stream = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        self.stream.set_log_time_enabled(False)
        self.stream.set_log_tick_enabled(False)
        blueprint = default_blueprint(blueprint_root, self.agents, training=source.get("kind") == "training")
        self.stream.save(self.path, default_blueprint=blueprint)
        settings = {key: json.dumps(value) if isinstance(value, (dict, list, tuple)) else value for key, value in source.items()}
        self.stream.log(f"{run_prefix(rank)}/run", rr.AnyValues(agents=json.dumps(self.agents), **settings), static=True)
        self.roots: dict[str, dict] = {}  # root -> {"episodes": count, "next_step": step}
        self.closed = False

    # ------------------------------------------------------------------ episodes
    def write_episode(self, episode: RecordedEpisode, root: str = "", offset: int = 0, sequential: bool = False) -> None:
        """Writes one episode under ``root`` and flushes it to disk.

        Args:
            episode: The episode.
            root: Its world root (see :mod:`multipick.recording.layout`).
            offset: Position of the root in the 3-D view, in units of ``WORLD_SPACING`` along y.
            sequential: Place the episode right after the root's previous one on the ``step``
                timeline (evaluation) instead of at the episode's own ``first_step`` (training).
        """
        state = self.roots.get(root)
        if state is None:
            state = self.roots[root] = {"episodes": 0, "next_step": 0}
            self._log_scene(root, offset)
        first = state["next_step"] if sequential else episode.first_step
        number = state["episodes"]
        state["episodes"] += 1
        state["next_step"] = first + episode.steps + 1
        T = episode.steps
        frames = [rr.TimeColumn(STEP, sequence=first + np.arange(T + 1)), rr.TimeColumn(EPISODE, sequence=np.full(T + 1, number))]
        steps = [rr.TimeColumn(STEP, sequence=first + 1 + np.arange(T)), rr.TimeColumn(EPISODE, sequence=np.full(T, number))]
        send = self.stream.send_columns

        # What stays for the whole episode, at frame 0
        self.stream.set_time(STEP, sequence=first)
        self.stream.set_time(EPISODE, sequence=number)
        meta = {"world": episode.world, "world_seed": episode.world_seed, "stream_episode": episode.stream_episode,
                "steps": T}  # fmt: skip
        if episode.obstacle_limit is not None:
            meta["obstacle_limit"] = episode.obstacle_limit
        if episode.contacts_forgiven:
            meta["contacts_forgiven"] = episode.contacts_forgiven
        if episode.collision_share != 1.0:
            meta["collision_share"] = episode.collision_share
        if episode.blocked_move_cost is not None:
            meta["blocked_move_cost"] = episode.blocked_move_cost
        if episode.blocked_move_margin:
            meta["blocked_move_margin"] = episode.blocked_move_margin
        if episode.mid_task_share:
            meta["mid_task_share"] = episode.mid_task_share
        if episode.iteration is not None:
            meta["iteration"] = episode.iteration
            self.stream.set_time(ITERATION, sequence=episode.iteration)
        self.stream.log(f"{root}/episode", rr.AnyValues(**meta))
        colours, labels = obstacle_styles(episode.obstacle_flexible, episode.obstacle_solid)
        self.stream.log(
            f"{root}/scene/obstacles",
            rr.Boxes3D(
                centers=episode.obstacle_centre, half_sizes=episode.obstacle_half_extents,
                quaternions=_quaternions_xyzw(episode.obstacle_rotation),
                colors=colours, fill_mode="solid", labels=labels, show_labels=False,
            ),
        )  # fmt: skip
        self.stream.log(f"{root}/scene/stems", rr.Points3D(episode.stem_point, radii=0.008, colors=(40, 160, 40)))
        self.stream.log(f"{root}/scene/holds", rr.Points3D(episode.hold_point, radii=0.008, colors=(60, 60, 200)))
        for a, agent in enumerate(self.agents):
            trail = episode.joint_points[:, a, -1]
            self.stream.log(f"{root}/arms/{agent}/trail", rr.LineStrips3D([trail], radii=0.003, colors=agent_colour(agent)))
        self.stream.reset_time()

        # Every frame: the arms, their targets and the bunches
        for a, agent in enumerate(self.agents):
            colour = agent_colour(agent)
            send(f"{root}/arms/{agent}/links", frames,
                 rr.LineStrips3D.columns(strips=list(episode.joint_points[:, a]), colors=[colour] * (T + 1),
                                         radii=[0.006] * (T + 1)).partition([1] * (T + 1)))  # fmt: skip
            L = episode.link_capsules.shape[2]
            start, end = episode.link_capsules[:, a, :, 0].reshape(-1, 3), episode.link_capsules[:, a, :, 1].reshape(-1, 3)
            lengths, quaternions = _segment_poses(start, end)
            send(f"{root}/arms/{agent}/capsules", frames,
                 rr.Capsules3D.columns(lengths=lengths, radii=np.tile(self.link_radii[a], T + 1), translations=start,
                                       quaternions=quaternions, colors=[colour + (90,)] * ((T + 1) * L)).partition([L] * (T + 1)))  # fmt: skip
            send(f"{root}/arms/{agent}/target", frames,
                 rr.Points3D.columns(positions=episode.targets[:, a], radii=[0.012] * (T + 1),
                                     colors=[colour] * (T + 1)).partition([1] * (T + 1)))  # fmt: skip
        self._send_bunches(root, episode, frames)

        # Every step: reward terms and actions
        for a, agent in enumerate(self.agents):
            terms = episode.reward_terms[:, a].astype(np.float64)  # (T, len(REWARD_TERMS))
            for t, term in enumerate(REWARD_TERMS):
                send(f"{root}/reward/{agent}/{term}", steps, rr.Scalars.columns(scalars=terms[:, t]))
            send(f"{root}/reward/{agent}/total", steps, rr.Scalars.columns(scalars=terms.sum(axis=1)))
            send(f"{root}/action/{agent}", steps, rr.Scalars.columns(scalars=episode.actions[:, a].astype(np.float64)))

        # The outcome, at the last frame
        self.stream.set_time(STEP, sequence=first + T)
        self.stream.set_time(EPISODE, sequence=number)
        outcome = episode.outcome
        name = outcome_name(outcome["success"], outcome["collided"])
        text = f"{root or '/'} episode {number}: {name} after {T} steps"
        if self.has_box:
            text += f", {outcome['bunches_placed']} of {len(episode.stem_point)} bunches placed"
        self.stream.log(f"{root}/episode/outcome", rr.TextLog(text, level="INFO" if outcome["success"] else "WARN"))
        result = {key: outcome[key] for key in ("success", "collided", "steps", "bunches_cut", "bunches_placed")}
        result["outcome"] = name
        for agent, sums in outcome["agents"].items():
            result.update({f"{agent}.{key}": value for key, value in sums.items()})
        self.stream.log(f"{root}/episode/result", rr.AnyValues(**result))
        self.stream.reset_time()
        self.stream.flush()

    def _send_bunches(self, root: str, episode: RecordedEpisode, frames) -> None:
        """The bunches of every frame: hanging below the hold point, carried below the gripper, or in their cell."""
        T1, N = episode.joint_points.shape[0], episode.stem_point.shape[0]
        drop = np.array([0.0, 0.0, self.scene.bunch_length], dtype=np.float32)
        index = np.arange(N)
        hanging = index[None, :] >= episode.bunches_cut[:, None]  # (T + 1, N)
        carried = episode.carrying[:, None] & (index[None, :] == episode.carried_bunch[:, None])
        top = np.broadcast_to(episode.hold_point, (T1, N, 3)).copy()
        if self.collector is not None:
            gripper = episode.joint_points[:, self.collector, -1]  # (T + 1, 3)
            placed = ~hanging & ~carried
            top = np.where(placed[..., None], episode.cell_point[None], top)
            top = np.where(carried[..., None], gripper[:, None], top)
        state = np.where(hanging, "hanging", np.where(carried, "carried", "placed"))
        colours = [BUNCH_COLOURS[s] for s in state.reshape(-1)]
        self.stream.send_columns(
            f"{root}/scene/bunches", frames,
            rr.Capsules3D.columns(
                lengths=np.full(T1 * N, self.scene.bunch_length), radii=np.full(T1 * N, self.scene.bunch_radius),
                translations=(top - drop).reshape(-1, 3), colors=colours,
            ).partition([N] * T1),
        )  # fmt: skip

    def _log_scene(self, root: str, offset: int) -> None:
        """The static scene of a world root: deck, box and cells, and its place in the 3-D view."""
        if root:
            self.stream.log(root, rr.Transform3D(translation=(0.0, offset * WORLD_SPACING, 0.0)), static=True)
        ground = self.scene.ground_z
        self.stream.log(
            f"{root}/scene/deck",
            rr.Boxes3D(centers=[(0.0, 0.0, ground - 0.005)], half_sizes=[(DECK_HALF_SIDE, DECK_HALF_SIDE, 0.005)],
                       colors=DECK_COLOUR, fill_mode="solid"),
            static=True,
        )  # fmt: skip
        if self.has_box:
            centre, half = (x.cpu().numpy() for x in box_bounds(self.scene))
            self.stream.log(f"{root}/scene/box", rr.Boxes3D(centers=[centre], half_sizes=[half], colors=BOX_COLOUR), static=True)
            cols = self.scene.grid_cols
            labels = [f"cell {i // cols},{i % cols}" for i in range(len(self.cell_point))]
            self.stream.log(f"{root}/scene/cells", rr.Points3D(self.cell_point, radii=0.006, labels=labels, show_labels=False),
                            static=True)  # fmt: skip

    # ------------------------------------------------------------------ training curves
    def log_iteration(self, iteration: int, record: dict) -> None:
        """One point of every training curve on the ``iteration`` timeline (see ``progress.iteration_stats``)."""
        self.stream.set_time(ITERATION, sequence=iteration)
        scalars = {
            "success_rate": record.get("success_rate"), "collision_rate": record.get("collision_rate"),
            "bunches_placed": record.get("bunches_placed"), "env_steps_per_second": record.get("env_steps_per_second"),
            "learning_rate": record.get("learning_rate"),
        }  # fmt: skip
        for agent, value in record.get("reward", {}).items():
            scalars[f"reward/{agent}/total"] = value
        for agent, terms in record.get("reward_terms", {}).items():
            scalars.update({f"reward/{agent}/{term}": value for term, value in terms.items()})
        scalars.update({f"loss/{name}": value for name, value in record.get("losses", {}).items()})
        for name, value in scalars.items():
            if value is not None and np.isfinite(value):
                self.stream.log(f"/training/{name}", rr.Scalars(float(value)))
        self.stream.reset_time()

    def close(self) -> None:
        """Flushes everything and ends the file (its footer written)."""
        if not self.closed:
            self.closed = True
            self.stream.flush()
            self.stream.disconnect()


def _quaternions_xyzw(rotation: np.ndarray) -> np.ndarray:
    """Rerun's (x, y, z, w) quaternions of rotation matrices ``(m, 3, 3)``."""
    if rotation.shape[0] == 0:
        return np.zeros((0, 4), dtype=np.float32)
    wxyz = matrix_to_quaternion(torch.from_numpy(np.ascontiguousarray(rotation))).numpy()
    return wxyz[:, [1, 2, 3, 0]]


def _segment_poses(start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lengths ``(m,)`` and (x, y, z, w) rotations ``(m, 4)`` that turn +z onto each segment ``start → end``."""
    axis = end - start
    length = np.linalg.norm(axis, axis=-1)
    direction = axis / np.maximum(length, 1e-9)[:, None]
    z = np.array([0.0, 0.0, 1.0], dtype=np.float32)
    # Half-way quaternion between +z and the direction; a segment pointing straight down turns about x
    xyz = np.cross(np.broadcast_to(z, direction.shape), direction)
    w = 1.0 + direction[:, 2]
    quaternion = np.concatenate((xyz, w[:, None]), axis=1)
    flipped = w < 1e-6
    quaternion[flipped] = (1.0, 0.0, 0.0, 0.0)
    quaternion /= np.linalg.norm(quaternion, axis=1, keepdims=True)
    return length.astype(np.float32), quaternion.astype(np.float32)
