"""Collects whole episodes of chosen worlds from a running batched environment, step by step."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from multipick.env.vec_env import REWARD_TERMS, VecEnv


@dataclass
class RecordedEpisode:
    """One world's episode, every frame of it: frame 0 is the start, frame ``t`` the state after step ``t``.

    Shapes: ``T`` steps, ``A`` agents, ``n`` joints, ``L`` capsules per arm, ``N`` bunches, ``K``
    obstacle slots. Arrays are numpy, float32 unless said.
    """

    world: int
    """Row of the world in its batch."""
    world_seed: int
    """Seed of the world's stream."""
    stream_episode: int
    """Index of this episode in the world's stream (0 for its first): with ``world_seed`` it fixes the scene."""
    first_step: int
    """Value of the ``step`` counter of the source at frame 0 (a training worker counts its env steps)."""
    iteration: int | None
    """Training iteration in which the episode started (None outside training)."""
    obstacle_limit: int | None
    """Obstacle slots solid in the episode under a training curriculum (None: every slot)."""
    contacts_forgiven: int
    """Contacts the episode was to survive in training (``VecEnv.forgive_contacts``; 0: none)."""
    collision_share: float
    """Share of ``k_obs`` a contact of the episode paid under a training ramp (1: all of it)."""
    blocked_move_cost: float | None
    """What a move that would touch cost when training blocked such moves (``VecEnv.block_contacts``; None: not blocked)."""
    blocked_move_margin: float
    """Gap (m) to the rigid obstacles inside which training blocked a move that came nearer (``VecEnv.block_contacts``; 0: none)."""
    mid_task_share: float
    """Share of the training episodes started right after an earlier cut (``VecEnv.start_mid_task``; 0: none); with the stream it fixes whether this one was."""
    joint_points: np.ndarray
    """``(T + 1, A, n + 1, 3)`` every joint origin and the tool point."""
    link_capsules: np.ndarray
    """``(T + 1, A, L, 2, 3)`` capsule segments (start, end)."""
    targets: np.ndarray
    """``(T + 1, A, 3)`` the target each agent was rewarded against in the step leading to the frame
    (frame 0 repeats frame 1's)."""
    bunches_cut: np.ndarray
    """``(T + 1,)`` int64 bunches cut so far."""
    bunches_placed: np.ndarray
    """``(T + 1,)`` int64 bunches placed so far."""
    carrying: np.ndarray
    """``(T + 1,)`` bool: a bunch hangs from the collector's gripper."""
    carried_bunch: np.ndarray
    """``(T + 1,)`` int64 index of the carried bunch (valid while ``carrying``)."""
    actions: np.ndarray
    """``(T, A, n)`` the clipped actions of each step."""
    reward_terms: np.ndarray
    """``(T, A, len(REWARD_TERMS))`` every reward term of each step."""
    stem_point: np.ndarray
    """``(N, 3)`` stem cutting points."""
    hold_point: np.ndarray
    """``(N, 3)`` hold points."""
    cell_point: np.ndarray
    """``(N, 3)`` the placement point of each bunch's cell."""
    obstacle_centre: np.ndarray
    """``(K', 3)`` centres of the obstacles present."""
    obstacle_rotation: np.ndarray
    """``(K', 3, 3)`` their rotations (columns are the box axes)."""
    obstacle_half_extents: np.ndarray
    """``(K', 3)`` their half extents."""
    obstacle_flexible: np.ndarray
    """``(K',)`` bool: leaf or shoot (True), rigid (False)."""
    obstacle_solid: np.ndarray | None = None
    """``(K',)`` bool: the obstacle repels and collides (False: harmless, under a training curriculum);
    None: every obstacle does."""
    outcome: dict = field(default_factory=dict)
    """The environment's episode statistics: ``success``, ``collided``, ``steps``, ``bunches_cut``,
    ``bunches_placed``, and per agent ``path_length`` and its summed terms."""

    @property
    def steps(self) -> int:
        """Steps the episode took."""
        return self.actions.shape[0]


class EpisodeRecorder:
    """A step observer of a :class:`VecEnv` that records whole episodes of chosen worlds.

    :meth:`arm` asks for the next episode of some worlds: a world that has not stepped yet in its
    episode records it, any other waits for its next one. Every recorded episode is handed to
    ``on_episode`` as a :class:`RecordedEpisode` when it ends. While no world is armed or
    recording, a step costs one comparison.

    Args:
        env: The batched environment; the recorder adds itself to its ``step_observers``.
        on_episode: Called with each finished :class:`RecordedEpisode`.
        steps_before: Steps the source took before the recorder started (a resumed training
            worker's env steps so far): frame ``t`` of an episode starting after ``s`` observed steps
            has ``step`` value ``steps_before + s + t``.
        iteration: Returns the current training iteration, or None.
    """

    def __init__(
        self,
        env: VecEnv,
        on_episode: Callable[[RecordedEpisode], None],
        steps_before: int = 0,
        iteration: Callable[[], int | None] | None = None,
    ):
        self.env = env
        self.on_episode = on_episode
        self.steps_seen = 0
        self.steps_before = steps_before
        self.iteration = iteration or (lambda: None)
        self.seconds = 0.0  # wall time spent recording (and in on_episode)
        self.armed: set[int] = set()  # worlds waiting for their next episode
        self.active: dict[int, dict] = {}  # world -> its episode so far
        env.step_observers.append(self)

    def arm(self, worlds) -> None:
        """Records the next episode of each of ``worlds`` (row indices), unless already recording one."""
        for world in (int(w) for w in worlds):
            if not 0 <= world < self.env.num_envs:
                raise ValueError(f"world {world} to record is out of range; the batch has {self.env.num_envs} worlds")
            if world not in self.active:
                self.armed.add(world)

    @property
    def busy(self) -> bool:
        """Whether a world is armed or recording."""
        return bool(self.armed or self.active)

    def detach(self) -> None:
        """Stops observing the environment; episodes in progress are dropped."""
        if self in self.env.step_observers:
            self.env.step_observers.remove(self)
        self.armed.clear()
        self.active.clear()

    # ------------------------------------------------------------------ the observer
    def __call__(self, env: VecEnv, action, targets, terms, episode) -> None:
        """Records this step of the armed and recording worlds (see ``VecEnv.step_observers``)."""
        self.steps_seen += 1
        if not (self.armed or self.active):
            return
        started = time.perf_counter()
        try:
            self._record(env, action, targets, terms, episode)
        finally:
            self.seconds += time.perf_counter() - started

    def _record(self, env: VecEnv, action, targets, terms, episode) -> None:
        """The work of one step while a world is armed or recording."""
        if self.armed:
            first_steps = [w for w in self.armed if int(env.steps[w]) == 1]
            for world in first_steps:
                self.armed.discard(world)
                self.active[world] = self._start(env, world, targets)
        if not self.active:
            return
        worlds = torch.tensor(sorted(self.active), device=env.device)
        frame = self._frame(env, worlds, action, targets, terms)
        done = episode["done"][worlds].tolist() if episode is not None else [False] * worlds.numel()
        for i, world in enumerate(worlds.tolist()):
            record = self.active[world]
            record["frames"].append({key: value[i] for key, value in frame.items()})
            if done[i]:
                del self.active[world]
                self.on_episode(self._finish(record, episode, world))

    # ------------------------------------------------------------------ helpers
    def _start(self, env: VecEnv, world: int, targets) -> dict:
        """The scene of ``world``'s episode that has just taken its first step, and its frame 0."""
        w = env.world
        present = w.obstacles.present[world]
        solid = None if w.solid is None or bool(w.solid[world].all()) else w.solid[world]  # (K,) under a curriculum
        start_points, start_capsules = w.arm_geometry(w.episode_start_q[world : world + 1])
        N, cut = w.num_bunches, int(env.episode_start_cuts[world])
        frame0 = {
            "joint_points": start_points[0],
            "link_capsules": start_capsules[0],
            "targets": targets[world],
            # the task at the episode's start: nothing cut, or (collect, a mid-task start) a bunch just cut and held
            "bunches_cut": torch.tensor(cut),
            "bunches_placed": torch.tensor(max(cut - 1, 0)),
            "carrying": torch.tensor(cut > 0 and w.collector is not None),
            "carried_bunch": torch.tensor(max(cut - 1, 0)),
        }
        return {
            "world": world,
            "world_seed": int(w.world_seed[world]),
            "stream_episode": int(w.episode[world]) - 1,
            "first_step": self.steps_before + self.steps_seen - 1,
            "iteration": self.iteration(),
            "obstacle_limit": None if solid is None else int(solid.sum()),
            "contacts_forgiven": env.contacts_forgiven,
            "collision_share": float(env.episode_collision_share[world]),
            "blocked_move_cost": env.blocked_move_cost,
            "blocked_move_margin": env.blocked_move_margin,
            "mid_task_share": env.mid_task_share,
            "stem_point": w.stem_point[world].cpu().numpy(),
            "hold_point": w.hold_point[world].cpu().numpy(),
            "cell_point": w.cell_point[w.bunch_cell[world]].cpu().numpy() if w.collector is not None else np.zeros((N, 3), np.float32),
            "obstacle_centre": w.obstacles.centre[world][present].cpu().numpy(),
            "obstacle_rotation": w.obstacles.rotation[world][present].cpu().numpy(),
            "obstacle_half_extents": w.obstacles.half_extents[world][present].cpu().numpy(),
            "obstacle_flexible": w.obstacles.flexible[world][present].cpu().numpy(),
            "obstacle_solid": None if solid is None else solid[present].cpu().numpy(),
            "frame0": frame0,
            "frames": [],
        }

    @staticmethod
    def _frame(env: VecEnv, worlds: torch.Tensor, action, targets, terms) -> dict[str, torch.Tensor]:
        """This step's state of ``worlds``, every value with the worlds first."""
        w, task = env.world, env.task
        return {
            "joint_points": w.joint_points[worlds],
            "link_capsules": w.link_capsules[worlds],
            "targets": targets[worlds],
            "bunches_cut": task.bunches_cut[worlds],
            "bunches_placed": task.bunches_placed[worlds],
            "carrying": w.carrying[worlds],
            "carried_bunch": task.carried_bunch[worlds],
            "actions": action[worlds],
            "reward_terms": terms[worlds],
        }

    def _finish(self, record: dict, episode: dict, world: int) -> RecordedEpisode:
        """The finished episode of ``world`` as arrays."""
        frames = record.pop("frames")
        frame0 = record.pop("frame0")
        frame0["targets"] = frames[0]["targets"]

        def stacked(key: str, with_start: bool = True) -> np.ndarray:
            values = ([frame0[key]] if with_start else []) + [f[key] for f in frames]
            return torch.stack([v.to("cpu") for v in values]).numpy()

        outcome = {
            "success": bool(episode["success"][world]),
            "collided": bool(episode["collided"][world]),
            "steps": int(episode["steps"][world]),
            "bunches_cut": int(episode["bunches_cut"][world]),
            "bunches_placed": int(episode["bunches_placed"][world]),
            "agents": {
                agent: {
                    "path_length": float(episode["path_length"][world, a]),
                    **{term: float(episode["terms"][world, a, t]) for t, term in enumerate(REWARD_TERMS)},
                }
                for a, agent in enumerate(self.env.agents)
            },
        }
        return RecordedEpisode(
            **record,
            joint_points=stacked("joint_points"),
            link_capsules=stacked("link_capsules"),
            targets=stacked("targets"),
            bunches_cut=stacked("bunches_cut").astype(np.int64),
            bunches_placed=stacked("bunches_placed").astype(np.int64),
            carrying=stacked("carrying").astype(bool),
            carried_bunch=stacked("carried_bunch").astype(np.int64),
            actions=stacked("actions", with_start=False),
            reward_terms=stacked("reward_terms", with_start=False),
            outcome=outcome,
        )
