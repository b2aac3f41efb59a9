"""PPO training of the multipick agents: rsl-rl's ``OnPolicyRunner`` on CPU or GPU workers.

Each rollout worker is one ``torch.distributed`` process (``gloo`` on CPU, ``nccl`` on CUDA) that
steps its own seeded batch of worlds and holds a replica of the policy; rsl-rl's PPO averages the
gradients of every mini-batch over the workers, so the replicas stay identical. Rank 0 writes the
checkpoints (atomically), TensorBoard logs and the progress line.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from pathlib import Path
from typing import Protocol

import torch
import torch.distributed as dist
from rsl_rl.runners import OnPolicyRunner

from multipick.files import atomic_save
from multipick.training.agent_rows import AgentRowsEnv, standardized_per_agent
from multipick.training.checkpoint import (
    AVERAGE_STATE,
    BEST_CHECKPOINT,
    read_checkpoint,
)
from multipick.training.collision_ramp import CollisionRamp
from multipick.training.curriculum import ObstacleCurriculum
from multipick.training.kl_decay import KlDecay
from multipick.training.models import MultipickMLPModel
from multipick.training.noise import ActionNoiseBound
from multipick.training.policy_average import PolicyAverage
from multipick.training.ppo import MultipickPPO
from multipick.training.progress import Progress, StopRequest, iteration_stats
from multipick.training.replay_schedule import ReplaySchedule
from multipick.training.return_scale import ReturnScale
from multipick.training.shield_imitation import ShieldImitation
from multipick.training.storage import RowGatherStorage
from multipick.training.validation import VALIDATION_KEYS, Validation
from multipick.training.workers import Workers


def fuse_adam(optimizer: torch.optim.Optimizer) -> None:
    """Has rsl-rl's Adam step every parameter in one fused kernel (torch's ``fused`` Adam): the same
    arithmetic, 0.28 against 1.63 ms a step for ``dual``'s networks on two CPU cores. Any other
    optimizer is left as it is."""
    if type(optimizer) is torch.optim.Adam:
        optimizer.defaults["fused"] = True
        for group in optimizer.param_groups:
            group["fused"] = True


class TrainingObserver(Protocol):
    """Something that follows a run iteration by iteration (a recorder, say)."""

    def on_iteration(self, record: dict) -> None:
        """Called on every worker after each iteration with its figures (see ``progress.iteration_stats``)."""

    def close(self) -> None:
        """Called once when training ends, however it ends."""


class MultipickRunner(OnPolicyRunner):
    """rsl-rl's on-policy runner with CPU (``gloo``) workers and multipick's run bookkeeping.

    Args:
        env: The (world, agent)-row environment.
        train_cfg: rsl-rl's configuration dictionary.
        workers: This process's place among the workers (its process group already started).
        log_dir: The run folder (written by rank 0 only).
        device: This worker's device.
        run_info: What a checkpoint records besides the networks (configs, agents, dimensions).
        validation: Held-out scenes to play at every checkpoint (rank 0), or None.
        noise_bound: The bound on the action noise at every iteration, or None for none.
        curriculum: The obstacle curriculum of the training episodes, or None for full scenes throughout.
        rollout_bfloat16: Run the rollout's policy and value passes under bfloat16 autocast.
        collision_ramp: The share of ``k_obs`` a training contact pays at every iteration, or None for all of it.
        kl_decay: The target KL of the adaptive learning rate at every iteration, or None for
            ``desired_kl`` throughout.
        compile_networks: Run the actor's and critic's passes over the rollout's rows and over a
            mini-batch through compiled kernels (``MultipickMLPModel.compile_network``).
        replay_schedule: When the training worlds start to replay the scenes they fail, or None
            when that is settled before the run (``VecEnv.replay_failed_scenes``).
        random_episode_start: Start every world at a random step of its first episode (rsl-rl's
            ``init_at_random_ep_len``), so that the batch's time-outs do not all come together.
        imitation: The shield imitation that labels the rollout's touching mean moves and fits the
            actor to them after each update, or None.
        average_decay: Keep a running average of the actor's weights (``PolicyAverage``) with this
            decay per update; validation plays it and checkpoints carry it as the run's policy. 0: none.
        scale_rewards: Divide the rewards PPO learns from by the running standard deviation of the
            discounted return (``ReturnScale``); the logged rewards stay in the task's units.
        advantages_per_role: Standardise the rollout's advantages over each agent's rows apart
            (``standardized_per_agent``) instead of over all rows together.
    """

    def __init__(
        self, env: AgentRowsEnv, train_cfg: dict, workers: Workers, log_dir: str, device: str, run_info: dict,
        validation: Validation | None = None, noise_bound: ActionNoiseBound | None = None,
        curriculum: ObstacleCurriculum | None = None, rollout_bfloat16: bool = False,
        collision_ramp: CollisionRamp | None = None, compile_networks: bool = False,
        replay_schedule: ReplaySchedule | None = None, random_episode_start: bool = False,
        imitation: ShieldImitation | None = None, average_decay: float = 0.0, scale_rewards: bool = False,
        advantages_per_role: bool = False, kl_decay: KlDecay | None = None,
    ):  # fmt: skip
        self.imitation = imitation
        self.advantages_per_role = advantages_per_role
        self.workers = workers
        self.random_episode_start = random_episode_start
        self.rollout_bfloat16 = rollout_bfloat16
        self.noise_bound = noise_bound
        self.curriculum = curriculum
        self.collision_ramp = collision_ramp
        self.kl_decay = kl_decay
        self.replay_schedule = replay_schedule
        self.run_info = run_info
        self.validation = validation
        self.validations: list[dict] = []
        self._saved_at, self._saved_path = None, None
        self.log_file = None
        self.observers: list[TrainingObserver] = []
        if workers.rank == 0:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            self.log_file = open(Path(log_dir) / "train.log", "a", encoding="utf-8")  # noqa: SIM115
        with self._quiet():
            super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        self.alg.storage = RowGatherStorage.sharing(self.alg.storage)
        fuse_adam(self.alg.optimizer)
        self.policy_average = PolicyAverage(self.alg.actor, average_decay) if average_decay > 0 else None
        self.return_scale = ReturnScale(env.num_envs, self.alg.gamma, self.device) if scale_rewards else None
        if compile_networks:
            self._compile_networks()

    def _compile_networks(self) -> None:
        """Compiles the actor's and the critic's passes for the rollout's rows and the update's
        mini-batches, and the update's losses."""
        rows = self.env.num_envs
        mini_batch = rows * self.cfg["num_steps_per_env"] // self.alg.num_mini_batches
        for model in (self.alg.actor, self.alg.critic):
            if isinstance(model, MultipickMLPModel):
                model.compile_network((rows, mini_batch))
        if isinstance(self.alg, MultipickPPO):
            self.alg.compile_losses()

    # ------------------------------------------------------------------ distributed set-up
    def _configure_multi_gpu(self) -> None:
        """rsl-rl's multi-worker configuration, for CPU workers as well as CUDA ones."""
        self.gpu_world_size = self.workers.world_size
        self.is_distributed = self.workers.distributed
        self.gpu_local_rank = self.workers.local_rank
        self.gpu_global_rank = self.workers.rank
        if not self.is_distributed:
            self.cfg["multi_gpu"] = None
            return
        self.cfg["multi_gpu"] = {
            "global_rank": self.workers.rank,
            "local_rank": self.workers.local_rank,
            "world_size": self.workers.world_size,
        }
        self.workers.start(self.device)

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str, infos: dict | None = None) -> None:
        """Writes a checkpoint atomically: the networks, optimiser, normaliser statistics and run info."""
        payload = self.alg.save()
        payload["iter"] = self.current_learning_iteration
        payload["infos"] = {**self.run_info, **(infos or {})}
        if self.curriculum is not None:
            payload["infos"]["curriculum"] = self.curriculum.state()
        if self.replay_schedule is not None:
            payload["infos"]["replay_schedule"] = self.replay_schedule.state()
        if self.imitation is not None:
            payload["infos"]["shield_imitation"] = self.imitation.state()
        if self.return_scale is not None:
            payload["infos"]["return_scale"] = self.return_scale.state()
        if self.policy_average is not None:  # the policy the checkpoint hands on (see ``checkpoint.Policy``)
            payload[AVERAGE_STATE] = self.policy_average.state_dict()
        atomic_save(payload, path)

    def load_checkpoint(self, path: str | Path) -> int:
        """Restores networks, optimiser and iteration count; returns the iterations done."""
        payload = read_checkpoint(path, map_location=self.device)
        fused = self.alg.optimizer.defaults.get("fused")
        for group in payload["optimizer_state_dict"]["param_groups"]:  # loading takes the saved settings
            group["fused"] = fused
        self.alg.load(payload, None, strict=True)
        self.current_learning_iteration = int(payload["iter"])
        if self.curriculum is not None and "curriculum" in payload["infos"]:
            self.curriculum.restore(payload["infos"]["curriculum"])
        if self.replay_schedule is not None and "replay_schedule" in payload["infos"]:
            self.replay_schedule.restore(payload["infos"]["replay_schedule"])
            self.env.replay_failed_scenes(self.replay_schedule.replays)
        if self.imitation is not None and "shield_imitation" in payload["infos"]:
            self.imitation.restore(payload["infos"]["shield_imitation"])
        if self.return_scale is not None and "return_scale" in payload["infos"]:
            self.return_scale.restore(payload["infos"]["return_scale"])
        if self.policy_average is not None:  # a checkpoint of a run without the average starts it afresh
            if AVERAGE_STATE in payload:
                self.policy_average.load_state_dict(payload[AVERAGE_STATE])
            else:
                self.policy_average.restart(self.alg.actor)
        return self.current_learning_iteration

    def parameters_identical(self) -> bool:
        """Whether every worker holds exactly the same networks and normaliser statistics."""
        state = [self.alg.actor.state_dict(), self.alg.critic.state_dict()]
        flat = torch.cat([t.detach().reshape(-1).double() for s in state for t in s.values()])
        if not self.workers.distributed:
            return True
        gathered = [torch.empty_like(flat) for _ in range(self.workers.world_size)]
        dist.all_gather(gathered, flat)
        return all(torch.equal(gathered[0], other) for other in gathered[1:])

    # ------------------------------------------------------------------ the training loop
    def train(self, iterations: int | None, minutes: float | None, progress: Progress | None) -> dict:
        """Collects and updates until the budget is spent or a stop is requested.

        Args:
            iterations: Iterations to run now (None: until ``minutes``).
            minutes: Wall-clock budget (None: until ``iterations``).
            progress: The progress line (rank 0), or None.

        Returns:
            Summary: iterations done, the last success rate, the last checkpoint, whether stopped early.
        """
        cfg, env, alg = self.cfg, self.env, self.alg
        stop = StopRequest()
        started = time.monotonic()
        deadline = None if minutes is None else started + 60.0 * minutes
        first = self.current_learning_iteration
        last = None if iterations is None else first + iterations
        if self.curriculum is not None:  # every world restarts under the curriculum's obstacle limit
            env.limit_obstacles(self.curriculum.limit, restart=not self.curriculum.done)
        if self.random_episode_start:  # each world's first episode ends early at random: the time-outs spread out
            env.episode_length_buf = torch.randint_like(env.episode_length_buf, high=int(env.max_episode_length))
        with torch.inference_mode():  # an inference copy, as every later step's: the compiled networks meet one kind of tensor
            obs = env.get_observations().to(self.device).clone()
        alg.train_mode()
        if self.is_distributed:
            alg.broadcast_parameters()
        with self._quiet():
            self.logger.init_logging_writer()
        summary = {"success_rate": math.nan, "stopped": False, "checkpoint": None}
        history: list[dict] = []
        env.episode_totals.pop()
        with stop:
            while last is None or self.current_learning_iteration < last:
                # Rollout, with the action noise inside this iteration's bound
                std_bound = None
                if self.noise_bound is not None:
                    std_bound = self.noise_bound.apply(alg.actor.distribution, self.current_learning_iteration)
                collision_share = None
                if self.collision_ramp is not None:
                    collision_share = self.collision_ramp.at(self.current_learning_iteration)
                    env.scale_collisions(collision_share, restart=self.current_learning_iteration == first)
                tic = time.monotonic()
                with torch.inference_mode():
                    for _ in range(cfg["num_steps_per_env"]):
                        with self._rollout_precision():
                            actions = alg.act(obs)
                        if self.imitation is not None:  # the mean move, tested before the step
                            self.imitation.label(obs, alg.transition.distribution_params[0])
                        obs, rewards, dones, extras = env.step(actions.to(env.device))
                        obs, rewards, dones = obs.to(self.device), rewards.to(self.device), dones.to(self.device)
                        self.logger.process_env_step(rewards, dones, extras, None)  # the task's units
                        if self.return_scale is not None:
                            rewards = self.return_scale(rewards, dones)
                        alg.process_env_step(obs, rewards, dones, extras)
                    collect_time = time.monotonic() - tic
                    tic = time.monotonic()
                    with self._rollout_precision():
                        alg.compute_returns(obs)
                    if self.advantages_per_role:  # the raw advantages standardised per arm, not over all rows as rsl-rl's
                        st = alg.storage
                        st.advantages = standardized_per_agent(st.returns - st.values, env.num_agents)
                    reward_factor = None
                    if self.return_scale is not None:  # this rollout's factor; the next one's from every worker's returns
                        reward_factor = self.return_scale.factor
                        self.return_scale.update()

                # Update (gradients averaged over the workers inside rsl-rl's PPO)
                if self.kl_decay is not None:  # the learning rate adapts to this iteration's target
                    alg.desired_kl = self.kl_decay.at(self.current_learning_iteration)
                losses = alg.update()
                if self.imitation is not None:
                    losses["imitation"] = self.imitation.fit(alg, lambda flag: self.workers.any(flag, self.device))
                if self.noise_bound is not None:  # the checkpoint's std inside the bound it was trained under
                    self.noise_bound.apply(alg.actor.distribution, self.current_learning_iteration)
                if self.policy_average is not None:
                    self.policy_average.update(alg.actor)
                learn_time = time.monotonic() - tic
                it = self.current_learning_iteration
                self.current_learning_iteration = it + 1

                # Log: TensorBoard and train.log as rsl-rl writes them, then the progress line
                with self._quiet():
                    self.logger.log(
                        it=it, start_it=first, total_it=last if last is not None else it + 1, collect_time=collect_time,
                        learn_time=learn_time, loss_dict=losses, learning_rate=alg.learning_rate,
                        action_std=alg.get_policy().output_std, rnd_weight=None,
                    )  # fmt: skip
                totals = self.workers.sum(env.episode_totals.pop().to(self.device)).cpu()
                worlds_stepped = cfg["num_steps_per_env"] * env.num_worlds * self.workers.world_size
                blocking = env.env.blocked_move_cost is not None  # then the steps per episode whose move was blocked
                stats = iteration_stats(totals, env.agents, worlds_stepped / (collect_time + learn_time), blocking)
                if stats["episodes"] > 0:
                    summary["success_rate"] = stats["success_rate"]
                if self.logger.writer is not None:
                    self.logger.writer.add_scalar("Perf/env_steps_per_second", stats["env_steps_per_second"], it)
                    self.logger.writer.add_scalar("Train/success_rate", stats["success_rate"], it)
                    if "blocked_moves" in stats:
                        self.logger.writer.add_scalar("Train/blocked_moves", stats["blocked_moves"], it)
                    self.logger.writer.add_scalar("Train/success_rate_vs_seconds", stats["success_rate"],
                                                  int(time.monotonic() - started))  # fmt: skip
                record = {"iteration": self.current_learning_iteration, "seconds": time.monotonic() - started,
                          **stats, "collect_seconds": collect_time, "update_seconds": learn_time,
                          "losses": dict(losses), "learning_rate": alg.learning_rate}  # fmt: skip
                if std_bound is not None:
                    record["max_std"] = std_bound
                if self.imitation is not None:  # how often this iteration's mean move would have touched
                    record["mean_move_touching"] = self.imitation.touching_share() if self.imitation.started else math.nan
                    if self.logger.writer is not None:
                        self.logger.writer.add_scalar("Train/mean_move_touching", record["mean_move_touching"], it)
                if self.kl_decay is not None:
                    record["desired_kl"] = alg.desired_kl
                if collision_share is not None:
                    record["collision_share"] = collision_share
                if reward_factor is not None:
                    record["reward_factor"] = reward_factor
                    if self.logger.writer is not None:
                        self.logger.writer.add_scalar("Train/reward_factor", reward_factor, it)
                if self.curriculum is not None:  # the limit new episodes had in this iteration
                    record["obstacle_limit"] = self.curriculum.limit
                    if self.curriculum.update(stats["success_rate"]):
                        env.limit_obstacles(self.curriculum.limit)
                    if self.logger.writer is not None:
                        self.logger.writer.add_scalar("Curriculum/obstacle_limit", record["obstacle_limit"], it)
                if self.replay_schedule is not None:  # the replays this iteration's episodes had
                    record["replay_failed"] = self.replay_schedule.replays
                    if self.logger.writer is not None:
                        self.logger.writer.add_scalar("Train/replay_failed", record["replay_failed"], it)
                    if self.replay_schedule.update(stats["success_rate"]):
                        env.replay_failed_scenes(self.replay_schedule.times)
                history.append(record)
                if progress is not None:
                    progress.update(record, last, deadline)
                for observer in self.observers:
                    observer.on_iteration(record)

                # Stop together: budget spent or a signal on any worker
                out_of_time = deadline is not None and time.monotonic() >= deadline
                if self.workers.any(stop.requested or out_of_time, self.device):
                    summary["stopped"] = stop.requested
                    break
                if self.current_learning_iteration % cfg["save_interval"] == 0:
                    summary["checkpoint"] = self._checkpoint()
                    if self.imitation is not None and not self.imitation.started:  # rank 0 validates; all start together
                        reached = self.imitation.reached(self.validations[-1]["success_rate"] if self.validations else math.nan)
                        if self.workers.any(reached, self.device):
                            self.imitation.start()
        summary["checkpoint"] = self._checkpoint()
        summary["iterations"] = self.current_learning_iteration
        summary["seconds"] = time.monotonic() - started
        summary["history"] = history
        summary["validation"] = self.validations
        best_path = Path(self.logger.log_dir) / BEST_CHECKPOINT
        if self.validations and best_path.is_file():  # the kept best, which a resumed run may not have beaten
            kept = read_checkpoint(best_path)
            summary["best"] = {"checkpoint": str(best_path), "iteration": int(kept["iter"]), **kept["infos"]["validation"]}
        timed = history[1:] or history  # the first iteration includes compiling the worlds' kernels
        summary["env_steps_per_second"] = sum(r["env_steps_per_second"] for r in timed) / max(1, len(timed))
        if self.logger.writer is not None:
            self.logger.writer.flush()
            self.logger.writer.close()
        if self.log_file is not None:
            self.log_file.close()
            self.log_file = None
        return summary

    def _checkpoint(self) -> str | None:
        """Checks the workers agree, then rank 0 writes ``model_<iterations done>.pt`` and validates it.

        A checkpoint that beats every earlier one on the validation scenes is also written as
        ``model_best.pt``.
        """
        it = self.current_learning_iteration
        if self._saved_at == it:
            return self._saved_path
        identical = self.parameters_identical()
        if not identical:
            raise RuntimeError("the workers' policy replicas differ after an update; gradients were not averaged")
        self._saved_at = it
        if self.workers.rank != 0:
            return None
        infos = {"workers_identical": identical, "workers": self.workers.world_size}
        if self.validation is not None:
            self.alg.eval_mode()
            played = self.alg.get_policy() if self.policy_average is None else self.policy_average.model
            result = self.validation.run(played, self.env.agents)
            self.alg.train_mode()
            infos["validation"] = {key: result[key] for key in VALIDATION_KEYS if key in result}
            self.validations.append({"iteration": it, **infos["validation"]})
            if self.logger.writer is not None:
                for key in infos["validation"].keys() - {"episodes"}:
                    self.logger.writer.add_scalar(f"Validation/{key}", result[key], it)
        path = Path(self.logger.log_dir) / f"model_{it}.pt"
        self.save(str(path), infos)
        if self.validation is not None and self.validation.improved(infos["validation"]):
            self.save(str(Path(self.logger.log_dir) / BEST_CHECKPOINT), infos)
        self._saved_path = str(path)
        return self._saved_path

    def _rollout_precision(self) -> torch.autocast:
        """The rollout's network passes: bfloat16 autocast when asked for (the update's precision), else float32.

        On a CPU with bfloat16 units this halves the rollout's policy and value time (about 9 → 4.5 ms
        a step for 4096 ``dual`` rows on two cores); the stored values and actions then carry
        bfloat16's precision, as the update's own passes do.
        """
        return torch.autocast(device_type=torch.device(self.device).type, dtype=torch.bfloat16, enabled=self.rollout_bfloat16)

    @contextlib.contextmanager
    def _quiet(self):
        """Sends rsl-rl's own printing to the run's ``train.log`` (rank 0) or nowhere."""
        target = self.log_file if self.log_file is not None else open(os.devnull, "w")  # noqa: SIM115
        try:
            with contextlib.redirect_stdout(target):
                yield
        finally:
            if target is not self.log_file:
                target.close()
            else:
                target.flush()


