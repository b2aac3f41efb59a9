"""Task ``dual`` (the project's default): a picking arm and a collecting arm harvest several bunches.

The collector's gripper reaches the bunch's hold point while the picker's cutter reaches its stem;
the cut happens only while both are within ``tol``. The bunch then hangs from the gripper, which
carries it to its cell of the grid collection box while the picker moves on to the next stem;
placing it frees the collector for the next bunch. Team terms ``k_cut`` and ``k_place`` are paid to
both agents. Success: every bunch placed in its cell, no collision, inside the step limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from multipick.env.config import TaskConfig
from multipick.env.task import Task
from multipick.rewards.config import RewardConfig
from multipick.world.config import SceneConfig


def _dual_scene() -> SceneConfig:
    return SceneConfig(
        num_bunches=3, target_candidates=6, target_azimuth_deg=40.0, target_radius=(0.3, 0.55),
        target_elevation_deg=(-15.0, 35.0),
    )


@dataclass
class DualConfig(TaskConfig):
    """The ``dual`` task: picker and collector, three bunches, a 3 × 3 collection box."""

    name: str = "dual"
    """Task name."""
    agents: tuple[str, ...] = ("picker", "collector")
    """Both arms."""
    max_steps: int = 600
    """Step limit of an episode: room for three bunches cut, carried and placed."""
    scene: SceneConfig = field(default_factory=_dual_scene)
    """Scenes with three bunches per episode."""
    done_target: str = "stay"
    """After the last cut the picker holds its cutter where it cut while the collector carries the bunch away:
    success never needed the way home, where the picker met 11 of the 146 collisions of a 30-minute policy
    on 1000 held-out scenes. 30 minutes: 82.9 % alone against 81.0 % (seed 1), 81.5 % against 79.1 % (seed 3) and
    76.4 % against 80.9 % (seed 2): the same on average, the simpler task rather than a measured gain."""
    rewards: RewardConfig = field(default_factory=lambda: RewardConfig(obstacle_clip=0.02, collision_paid_by="contact"))
    """The default rewards with a smaller per-step obstacle clip (over 600 steps the default 0.1 adds up
    to a collision's −50), and a collision paid by the arm in contact only (it learns faster than a
    team penalty: 68.4 % against 67.6 % and 60.9 % against 58.3 %, two pairs of 30-minute runs)."""


class DualTask(Task):
    """Two cooperating arms: the whole task machine."""

    config_class = DualConfig
    training_defaults = {
        "entropy_coef": 0.0, "max_std": 1.0, "learning_epochs": 2, "block_contacts": -20.0, "collision_ramp_iterations": 480,
        "average_decay": 0.995, "envs_per_worker": 512, "save_interval": 40, "late_world_factor": 4, "late_after_minutes": 15.0,
    }  # fmt: skip
    """Bounded action noise and no entropy bonus: without them the learned std of the two
    arms grows past 3 (actions are clipped at ±1, so a larger std costs nothing) and dual never learns.
    Two passes over each rollout instead of four: an iteration takes 2.5 instead of 4.1 s, and per
    iteration it learns no slower (best validation in 30 minutes 77.1 % and 77.9 % in two runs, against
    70.7 %); one pass stalled (the arms learned to keep still before they learned to reach).
    Contacts blocked in training (first at a cost of 5) instead of ending the episode: ended by a contact,
    runs could place nothing for 9 to over 16 minutes (the arms keeping still); blocked, three runs left
    that in 2.5–4 minutes, and the policy alone is as good (30 minutes: 73.4 % and 74.8 % on 1000
    held-out scenes, against 73.6 % and 69.4 %), behind the shield 88.4 % and 89.4 %.
    A blocked move costs 20 rather than 5: on seed 3, 30 minutes, 79.2 % alone against 74.5 %
    (collisions 13.6 % against 20.5 %). The cost ramps up from a tenth over the first 120
    iterations (the collision ramp): at full cost from the start, a plain 15-minute run (seed 1)
    placed nothing on an AMD EPYC machine, at 20 as at 5; with the ramp it left that stall within
    4 minutes and did 60.8 % alone. The ramp slowed seed 3 (70.4 % after 30 minutes).
    The policy handed on is the running average of the actor's weights (decay 0.98 per update, about
    the last 50 updates): the same 30-minute seed-3 run gave 73.8 % alone with it, where its trained
    actor swung between 59.5 and 70.4 % over the last 80 iterations.
    Each worker steps 512 worlds rather than 2048: a quarter of the rows per update, so four times the
    updates in the same time. The ramp (480 iterations), the average (decay 0.995) and the validation
    (every 40 iterations, at each checkpoint) stay where they were in samples. Seed 3, 30 minutes:
    1781 iterations and 79.1 % alone (82.6 % on a second set of scenes), against 951 and 78.2 % (78.5 %)
    at 1024 worlds and 525 and 73.8 % (75.2 %) at 2048.
    After 15 minutes a run goes on with four times the worlds (2048): the small updates learn the task
    sooner, the large ones go on past the plateau of 512 worlds. 30 minutes, 1000 held-out scenes
    (seed 7): 86.2, 86.3 and 83.6 % alone against 82.9, 81.5 and 76.4 % on 512 worlds throughout
    (seeds 1, 3 and 2); three runs since (seeds 1, 1 and 3) 82.1, 79.6 and 85.0 %. Tied to the time rather than to half the budget, the 15-minute main job stays
    on 512 worlds: there the switch at half its budget gained nothing (80.6 % on the validation
    scenes, level with 512 worlds throughout)."""
