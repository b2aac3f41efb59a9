"""Training configuration: one dataclass, every field a command-line option of ``multipick train``."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import torch

from multipick.configuration import check_choice, check_range
from multipick.training.collision_ramp import CollisionRamp
from multipick.training.curriculum import ObstacleCurriculum
from multipick.training.kl_decay import KlDecay
from multipick.training.noise import ActionNoiseBound
from multipick.training.replay_schedule import ReplaySchedule

ROWS_PER_WORKER = 4096
"""Default (world, agent) rows per worker: as many samples per step whatever the number of agents."""
VALIDATION_ROWS = 2048
"""Default (scene, agent) rows of the validation at every checkpoint: enough scenes to tell 98.5 % from 99 %."""
POLICIES = ("shared", "per-role")
"""One policy for every agent (with a role input), or one policy network per role."""
MODELS = {"shared": "multipick.training.models:MultipickMLPModel", "per-role": "multipick.training.models:PerRoleMLPModel"}
"""The rsl-rl model class of each kind of network."""
ACTION_DISTRIBUTIONS = {
    "gaussian": "GaussianDistribution",
    "gaussian-per-state": "multipick.training.distributions:StateGaussianDistribution",
    "beta": "BetaDistribution",
}
"""The actions' distributions, by name, and the rsl-rl class of each."""


def native_bfloat16(device: str) -> bool:
    """Whether ``device`` computes bfloat16 in hardware: a CUDA card that supports it, or a CPU with
    AVX-512 BF16 or AMX. Elsewhere bfloat16 is emulated, and a ``dual`` update took 5.33 s in it
    against 2.29 s in float32 (a CPU with AVX-512 but neither)."""
    if torch.device(device).type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    cpu = torch.cpu
    return any(getattr(cpu, probe, lambda: False)() for probe in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"))


@dataclass
class TrainConfig:
    """A training run: the task, the workers, the budget and PPO's settings."""

    task: str = "dual"
    """Task to train (see ``tasks.TASKS``)."""
    overrides: dict = field(default_factory=dict)
    """Task config fields set by name, as ``make_env`` takes them."""
    envs_per_worker: int | None = None
    """Worlds each rollout worker steps at once; None: 4096 agent rows (4096 worlds of one agent, 2048 of two); dual's training defaults set 512."""
    late_world_factor: int = 1
    """Once ``late_share`` of the budget is spent, the run goes on with this many times ``envs_per_worker`` worlds per worker (1: the same worlds throughout): more rows per update once the policy has learned the task."""
    late_share: float = 0.5
    """Share of the budget (minutes, iterations or both) run on ``envs_per_worker`` worlds before ``late_world_factor`` times as many."""
    late_after_minutes: float | None = None
    """Wall-clock minutes on ``envs_per_worker`` worlds before the late phase, in place of ``late_share``: a run of at most this many minutes has no late phase, a longer one (or one budgeted in iterations) goes on with the late worlds for the rest; None: ``late_share``."""
    iterations: int | None = None
    """PPO iterations (collect, then update); None runs until ``minutes`` are spent."""
    minutes: float | None = 15.0
    """Wall-clock budget; training stops after the iteration that crosses it (None: no limit)."""
    seed: int = 1
    """Run seed: worker ``r`` seeds its worlds from ``10**9 + seed * 10**6 + r * envs_per_worker`` on (the late worlds from ``500_000`` higher) and its torch RNG with ``seed + r``."""
    device: str = "cpu"
    """Torch device of the worlds and the networks ('cuda' gives each worker ``cuda:<local rank>``)."""
    compile_env: bool = True
    """Fuse the world's step with ``torch.compile``."""
    compile_networks: bool = True
    """Run the actor's and critic's rollout and update passes, and the update's losses, through compiled kernels (``torch.compile``); validation, evaluation and export stay eager."""
    policy: str = "shared"
    """'shared': one policy for every agent, a role input telling them apart; 'per-role': one network per role."""
    critic: str | None = None
    """The critic's networks: 'shared' (one for every agent, with the role input) or 'per-role' (one per role); None: as ``policy``."""
    steps_per_env: int = 32
    """Steps each world takes per iteration before the update."""
    hidden_dims: tuple[int, ...] = (128, 128)
    """Hidden layer sizes of the actor (and of the critic, unless ``critic_hidden_dims`` is set)."""
    critic_hidden_dims: tuple[int, ...] | None = None
    """Hidden layer sizes of the critic alone; None: ``hidden_dims``."""
    activation: str = "elu"
    """Activation of the hidden layers."""
    action_distribution: str = "gaussian"
    """The actions' distribution: 'gaussian' (one learned std per joint), 'gaussian-per-state' (the std a second output of the actor, softly bounded by ``max_std``, so the noise can differ from state to state), 'beta' (a Beta on [-1, 1] from the actor: never clipped, its spread bounded by its shape)."""
    init_std: float = 1.0
    """Initial standard deviation of the Gaussian actions (actions span [-1, 1])."""
    max_std: float | None = None
    """Largest standard deviation of the Gaussian actions, None for no bound (beyond ±1 actions are clipped)."""
    final_std: float | None = None
    """Bound the largest standard deviation anneals to, linearly from ``max_std``; None keeps ``max_std``."""
    std_decay_iterations: int = 250
    """Iterations over which the bound goes from ``max_std`` to ``final_std``; it stays at ``final_std`` after."""
    learning_rate: float = 1e-3
    """Adam's initial learning rate (adapted to ``desired_kl``)."""
    learning_epochs: int = 4
    """Passes over each rollout per update."""
    mini_batches: int = 4
    """Mini-batches per pass."""
    gamma: float = 0.99
    """Discount factor."""
    lam: float = 0.95
    """GAE lambda."""
    clip_param: float = 0.2
    """PPO's ratio clip."""
    entropy_coef: float = 0.005
    """Entropy bonus weight."""
    value_loss_coef: float = 1.0
    """Value loss weight."""
    desired_kl: float = 0.01
    """Target KL of the adaptive learning-rate schedule."""
    final_desired_kl: float | None = None
    """Target KL the adaptive learning rate anneals to, linearly from ``desired_kl`` (``KlDecay``); None keeps ``desired_kl``. 0.001 over 1900 iterations on ``dual`` (seed 1, 30 minutes): slower from iteration 400, then flat, 69.1 % alone against 82.9 %."""
    kl_decay_iterations: int = 2000
    """Iterations over which the target KL goes from ``desired_kl`` to ``final_desired_kl``; it stays there after."""
    max_grad_norm: float = 1.0
    """Gradient norm clip."""
    curriculum_obstacles: int | None = None
    """Obstacle slots solid at first in training episodes (touching the others is no collision), one more each time the training success rate reaches ``curriculum_success`` (validation is fully solid); None: every obstacle solid from the start."""
    curriculum_success: float = 0.5
    """Training success rate at which the obstacle curriculum adds a slot."""
    replay_failed: int = 0
    """Times a training world plays a scene it failed (collision, failure, time-out) again, in a row, before it draws a new one: hard scenes come back more often; 0: a new scene every episode."""
    replay_failed_from_success: float = 0.0
    """Training success rate from which ``replay_failed`` applies (it stays on once reached); 0: from the first iteration."""
    collision_ramp_iterations: int = 0
    """Iterations over which a training contact's ``k_obs`` (or a blocked move's cost) rises from ``collision_ramp_start`` × its value to all of it; 0: all of it from the start."""
    collision_ramp_start: float = 0.1
    """Share of ``k_obs`` (or of a blocked move's cost) a training contact pays at iteration 0 when ``collision_ramp_iterations`` is set."""
    forgive_contacts: int = 0
    """Contacts a training episode survives: each pays ``k_obs`` and is undone, and the episode goes on (validation, ``evaluate``: none)."""
    random_episode_start: bool = False
    """Start every world at a random step of its first episode (rsl-rl's ``init_at_random_ep_len``): the first episodes end early at random, so the batch's time-outs spread over the iterations instead of all coming at ``max_steps``."""
    block_contacts: float | None = None
    """Train as behind a safety shield: a move that would touch something is not made (the arms stand still), the arm pays this (≤ 0) instead of ``k_obs`` and the episode goes on; evaluate with ``--planner policy+shield``. None: a contact ends the episode."""
    mid_task_starts: float = 0.0
    """Share of the training episodes of ``dual`` that start right after the cut of an earlier bunch (``VecEnv.start_mid_task``, which checks the share): the picker leaving a stem among its obstacles and the collector carrying, where most failures are, played more often (each world's first episode starts in the start pose); 0: every episode from the start pose. 0.5 on ``dual`` (30 minutes): sooner at first (seed 2 without its stall), then flat, 74.0 % and 76.9 % alone on seeds 1 and 2 against 82.9 % and 76.4 %."""
    block_margin: float = 0.0
    """With ``block_contacts``: a training move that leaves an arm (or its carried bunch) nearer than this (m) to a rigid obstacle, and nearer than it stood, is blocked too, at the same cost (the obstacles grown in training only; validation and evaluation count contacts alone); 0: off."""
    imitate_shield: float = 0.0
    """Weight of the shield imitation (``ShieldImitation``): the mean move is tested at every rollout step and, where it would touch, the closest safe move becomes its target, fitted after each update; 0: off."""
    imitation_candidates: int = 32
    """Moves drawn around a touching mean move in search of the closest safe one (shield imitation)."""
    imitation_from_success: float = 0.0
    """Success rate on the validation scenes from which the shield imitation runs (it stays on once reached, checked at every checkpoint); 0: from the first iteration."""
    average_decay: float = 0.0
    """Share of the running average of the actor's weights kept at each update (``PolicyAverage``): validation, ``model_best.pt``, ``evaluate`` and ``export`` use the average; 0: the last weights."""
    clipped_value_loss: bool = True
    """Keep each value update within ``clip_param`` of the old value (PPO2's value clip); False fits the returns freely."""
    scale_rewards: bool = False
    """Divide the rewards PPO learns from by the running standard deviation of the discounted return (``ReturnScale``), so the critic fits values about one; the logged rewards stay in the task's units."""
    advantages_per_role: bool = False
    """Standardise the advantages over each arm's rows apart (``standardized_per_agent``) instead of over all rows together; off: on ``dual`` (seed 1, 30 minutes) sooner at first, then level, 79.3 % alone against 82.9 %."""
    mixed_precision: bool | None = None
    """Run the update's network passes in bfloat16 (rsl-rl's autocast; the losses and optimiser stay float32); None: where the device computes bfloat16 natively (``native_bfloat16``)."""
    rollout_bfloat16: bool = False
    """Run the rollout's policy and value passes in bfloat16 too (autocast): about twice as fast on CPUs with bfloat16 units, but pick trained with it reached 98.7 % against 99.3 % (one run each); off by default."""
    save_interval: int = 10
    """Iterations between checkpoints (one is always written at the end)."""
    validation_episodes: int | None = None
    """Held-out scenes the deterministic policy plays at every checkpoint, the best kept as model_best.pt; None: 2048 agent rows (2048 scenes of pick, 1024 of dual); 0: none."""
    record_every: int = 10
    """Iterations between the episodes each worker records into ``<run>/recordings/worker-<rank>.rrd`` (0: no recording)."""
    record_worlds: int = 2
    """Worlds of each worker whose next episode is recorded every ``record_every`` iterations."""
    recording_id: str | None = None
    """Rerun recording id shared by every worker's file, so the viewer merges them (set when the run starts)."""
    log_root: str = "logs"
    """Folder that holds the run folders."""
    run_name: str | None = None
    """Run folder name under ``log_root``; a time stamp with the task when None."""

    def validate(self) -> None:
        """Raises ``ValueError`` naming the first bad field."""
        check_choice("policy", self.policy, POLICIES)
        if self.critic is not None:
            check_choice("critic", self.critic, POLICIES)
        if self.envs_per_worker is not None:
            check_range("envs_per_worker", self.envs_per_worker, 1)
        check_range("late_world_factor", self.late_world_factor, 1)
        if not 0.0 < self.late_share < 1.0:
            raise ValueError(f"late_share={self.late_share} is out of range; allowed: > 0 and < 1")
        if self.late_after_minutes is not None and not self.late_after_minutes > 0.0:
            raise ValueError(f"late_after_minutes={self.late_after_minutes} is out of range; allowed: > 0 (or None)")
        check_range("steps_per_env", self.steps_per_env, 1)
        check_range("learning_epochs", self.learning_epochs, 1)
        check_range("mini_batches", self.mini_batches, 1)
        check_range("save_interval", self.save_interval, 1)
        if self.validation_episodes is not None:
            check_range("validation_episodes", self.validation_episodes, 0)
        check_range("replay_failed", self.replay_failed, 0)
        check_range("replay_failed_from_success", self.replay_failed_from_success, 0.0, 1.0)
        if self.replay_failed_from_success and not self.replay_failed:
            raise ValueError("replay_failed_from_success needs replay_failed: the replays it starts")
        check_range("forgive_contacts", self.forgive_contacts, 0)
        if self.block_contacts is not None:
            check_range("block_contacts", self.block_contacts, high=0.0)
            if self.forgive_contacts:
                raise ValueError(
                    "block_contacts and forgive_contacts exclude each other: a blocked move never ends an episode "
                    "(dual blocks by default; block_contacts=None forgives instead)"
                )
        check_range("block_margin", self.block_margin, 0.0, 0.05)
        if self.block_margin and self.block_contacts is None:
            raise ValueError(f"block_margin={self.block_margin} needs block_contacts: the margin blocks moves as a contact would")
        check_range("imitate_shield", self.imitate_shield, 0.0)
        check_range("imitation_candidates", self.imitation_candidates, 0)
        check_range("imitation_from_success", self.imitation_from_success, 0.0, 1.0)
        if self.imitation_from_success and self.validation_episodes == 0:
            raise ValueError("imitation_from_success needs validation scenes (validation_episodes > 0): it starts on their success rate")
        if not 0.0 <= self.average_decay < 1.0:
            raise ValueError(f"average_decay={self.average_decay!r} is out of range; allowed: >= 0.0 and < 1.0")
        check_range("collision_ramp_iterations", self.collision_ramp_iterations, 0)
        check_range("collision_ramp_start", self.collision_ramp_start, 0.0, 1.0)
        check_range("record_every", self.record_every, 0)
        check_range("record_worlds", self.record_worlds, 1)
        check_range("learning_rate", self.learning_rate, 0.0, open_low=True)
        check_range("desired_kl", self.desired_kl, 0.0, open_low=True)
        self.kl_decay()  # with final_desired_kl: checks it (in (0, desired_kl]) and kl_decay_iterations
        check_choice("action_distribution", self.action_distribution, tuple(ACTION_DISTRIBUTIONS))
        if self.action_distribution == "beta" and self.max_std is not None:
            raise ValueError(
                f"max_std={self.max_std} bounds a Gaussian's std and action_distribution=beta has none "
                "(its spread is bounded by its shape); give max_std=None with it"
            )
        check_range("init_std", self.init_std, 0.0, open_low=True)
        if self.max_std is not None:
            check_range("max_std", self.max_std, self.init_std)
        if self.final_std is not None:
            if self.max_std is None:
                raise ValueError("final_std needs max_std: the bound anneals from max_std to final_std")
            check_range("final_std", self.final_std, 0.0, self.max_std, open_low=True)
        check_range("std_decay_iterations", self.std_decay_iterations, 1)
        check_range("gamma", self.gamma, 0.0, 1.0)
        if self.curriculum_obstacles is not None:
            check_range("curriculum_obstacles", self.curriculum_obstacles, 0)
        check_range("curriculum_success", self.curriculum_success, 0.0, 1.0, open_low=True)
        check_range("lam", self.lam, 0.0, 1.0)
        if self.iterations is not None:
            check_range("iterations", self.iterations, 1)
        if self.minutes is not None:
            check_range("minutes", self.minutes, 0.0, open_low=True)
        if self.iterations is None and self.minutes is None:
            raise ValueError("iterations and minutes are both unset; give at least one budget")
        for name in ("hidden_dims", "critic_hidden_dims"):
            dims = getattr(self, name)
            if (dims is not None or name == "hidden_dims") and (not dims or min(dims) < 1):
                raise ValueError(f"{name}={dims!r} must be one or more positive layer sizes")

    def validation_scenes(self, num_agents: int) -> int:
        """``validation_episodes``, or the default for a task of ``num_agents`` agents."""
        if self.validation_episodes is not None:
            return self.validation_episodes
        return max(1, VALIDATION_ROWS // num_agents)

    def phases(self, num_agents: int) -> list[TrainConfig]:
        """The run as its phases, for a task of ``num_agents`` agents: itself, or with a
        ``late_world_factor`` above 1 the first part of its budget on ``envs_per_worker`` worlds and
        the rest on ``late_world_factor`` times as many (a phase left without a minute or an iteration
        is dropped). Each phase has its worlds per worker set.

        The first part is ``late_share`` of the budget, or with ``late_after_minutes`` that many
        minutes. Then the first phase keeps the run's whole iteration count, and so does the late one:
        it runs the iterations the first phase left (``run_training`` takes off those done)."""
        worlds = self.worlds_per_worker(num_agents)
        first = replace(self, overrides=dict(self.overrides), envs_per_worker=worlds)
        if self.late_world_factor == 1:
            return [first]
        late = replace(self, overrides=dict(self.overrides), envs_per_worker=worlds * self.late_world_factor, late_world_factor=1)
        if self.late_after_minutes is not None:  # the late worlds after a time, whatever the budget
            late.late_after_minutes = None
            if self.minutes is not None and self.minutes <= self.late_after_minutes:
                return [first]
            first.minutes = self.late_after_minutes
            late.minutes = None if self.minutes is None else self.minutes - self.late_after_minutes
            return [first, late]
        if self.minutes is not None:
            first.minutes = self.minutes * self.late_share
            late.minutes = self.minutes - first.minutes
        if self.iterations is not None:
            first.iterations = max(1, round(self.iterations * self.late_share))
            late.iterations = self.iterations - first.iterations
        return [phase for phase in (first, late) if phase.iterations is None or phase.iterations > 0]

    def worlds_per_worker(self, num_agents: int) -> int:
        """``envs_per_worker``, or the default for a task of ``num_agents`` agents."""
        return self.envs_per_worker if self.envs_per_worker is not None else max(1, ROWS_PER_WORKER // num_agents)

    def noise_bound(self) -> ActionNoiseBound | None:
        """The bound on the action noise at every iteration, None without ``max_std``."""
        if self.max_std is None:
            return None
        return ActionNoiseBound(self.max_std, self.final_std, self.std_decay_iterations)

    def replay_schedule(self) -> ReplaySchedule | None:
        """When the replays of failed scenes start, None when they run from the start (or never)."""
        if not self.replay_failed or not self.replay_failed_from_success:
            return None
        return ReplaySchedule(self.replay_failed, self.replay_failed_from_success)

    def kl_decay(self) -> KlDecay | None:
        """The annealed target KL of the adaptive learning rate, None without ``final_desired_kl``."""
        if self.final_desired_kl is None:
            return None
        return KlDecay(self.desired_kl, self.final_desired_kl, self.kl_decay_iterations)

    def collision_ramp(self) -> CollisionRamp | None:
        """The ramp on the training contacts' ``k_obs``, None without ``collision_ramp_iterations``."""
        if not self.collision_ramp_iterations:
            return None
        return CollisionRamp(self.collision_ramp_start, self.collision_ramp_iterations)

    def obstacle_curriculum(self, num_obstacles: int, max_steps: int) -> ObstacleCurriculum | None:
        """The obstacle curriculum of a task with ``num_obstacles`` slots and ``max_steps``-step episodes,
        None without ``curriculum_obstacles``."""
        if self.curriculum_obstacles is None:
            return None
        return ObstacleCurriculum.for_episodes(
            num_obstacles, self.curriculum_obstacles, self.curriculum_success, max_steps, self.steps_per_env
        )

    def update_in_bfloat16(self, device: str) -> bool:
        """Whether the update's network passes run in bfloat16 on ``device``: ``mixed_precision``, or
        where it is None, whether the device computes bfloat16 natively."""
        return native_bfloat16(device) if self.mixed_precision is None else self.mixed_precision

    def rsl_rl(self, device: str = "cpu") -> dict:
        """The ``train_cfg`` dictionary of rsl-rl's ``OnPolicyRunner`` for this run on ``device``."""
        actor, critic = (MODELS[kind] for kind in (self.policy, self.critic_kind))
        common = {"activation": self.activation, "obs_normalization": True}
        critic_dims = self.hidden_dims if self.critic_hidden_dims is None else self.critic_hidden_dims
        return {
            "num_steps_per_env": self.steps_per_env,
            "save_interval": self.save_interval,
            "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
            "actor": {
                "class_name": actor,
                "hidden_dims": list(self.hidden_dims),
                **common,
                "distribution_cfg": self.distribution_cfg(),
            },
            "critic": {"class_name": critic, "hidden_dims": list(critic_dims), **common},
            "algorithm": {
                "class_name": "multipick.training.ppo:MultipickPPO",
                "num_learning_epochs": self.learning_epochs,
                "num_mini_batches": self.mini_batches,
                "clip_param": self.clip_param,
                "gamma": self.gamma,
                "lam": self.lam,
                "value_loss_coef": self.value_loss_coef,
                "entropy_coef": self.entropy_coef,
                "learning_rate": self.learning_rate,
                "max_grad_norm": self.max_grad_norm,
                "use_clipped_value_loss": self.clipped_value_loss,
                "schedule": "adaptive",
                "desired_kl": self.desired_kl,
                "use_mixed_precision": self.update_in_bfloat16(device),
            },
            "check_for_nan": True,
            "logger": "tensorboard",
        }

    @property
    def critic_kind(self) -> str:
        """``critic``, or ``policy`` where it is None: 'shared' or 'per-role'."""
        return self.policy if self.critic is None else self.critic

    def distribution_cfg(self) -> dict:
        """The ``distribution_cfg`` of rsl-rl's actor model for ``action_distribution``."""
        class_name = ACTION_DISTRIBUTIONS[self.action_distribution]
        if self.action_distribution == "beta":
            return {"class_name": class_name}
        bound = {} if self.max_std is None else {"std_range": (1e-6, self.max_std)}
        return {"class_name": class_name, "init_std": self.init_std, "std_type": "log", **bound}

    def as_dict(self) -> dict:
        """Plain values, as written to the run's ``config.json``."""
        return asdict(self)
