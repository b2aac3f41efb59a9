"""One training run, as every worker runs it: build the worlds and the runner, resume, train, summarise."""

from __future__ import annotations

import datetime
import json
import os
from pathlib import Path

import torch
import torch.distributed as dist

import multipick
from multipick.env.vec_env import check_mid_task_starts
from multipick.files import atomic_write_text
from multipick.training.agent_rows import AgentRowsEnv
from multipick.training.checkpoint import (
    BEST_CHECKPOINT,
    latest_checkpoint,
    read_checkpoint,
)
from multipick.training.config import TrainConfig
from multipick.training.progress import Progress
from multipick.training.runner import MultipickRunner
from multipick.training.shield_imitation import ShieldImitation
from multipick.training.validation import Validation
from multipick.training.workers import Workers
from tasks import make_task

TRAINING_SEED_BASE = 1_000_000_000
"""Training worlds have seeds from here up, so evaluation seeds below it are never seen in training."""


LATE_SEED_OFFSET = 500_000
"""The late phase's worlds (``late_world_factor``) have seeds this far above the first phase's, so they draw new scenes."""


def world_seed(config: TrainConfig, rank: int, phase: int = 0) -> int:
    """Seed of the first world of worker ``rank`` in phase ``phase`` of the run (its worlds follow consecutively)."""
    return TRAINING_SEED_BASE + config.seed * 1_000_000 + phase * LATE_SEED_OFFSET + rank * config.envs_per_worker


def run_training(
    config: TrainConfig, resume: str | Path | None = None, quiet: bool = False, observer_factory=None
) -> dict:
    """Trains one worker's share of a run; every worker of a distributed run calls it.

    Args:
        config: The run (its ``run_name`` must be set for a distributed run so all workers agree).
        resume: A run folder to continue from its latest checkpoint.
        quiet: No progress line.
        observer_factory: ``observer_factory(config, vec_env, rank, run_dir, first_iteration)`` →
            a ``TrainingObserver`` or None, made once the worlds exist (a recorder, say).

    Returns:
        The summary of :meth:`MultipickRunner.train` plus ``run_dir``; with a ``late_world_factor``,
        the two phases' together (see :meth:`TrainConfig.phases`).
    """
    config.validate()
    workers = Workers()
    device = workers.device(config.device)
    if torch.device(device).type == "cpu" and workers.distributed:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // int(os.environ.get("LOCAL_WORLD_SIZE", "1"))))
    workers.start(device)
    torch.manual_seed(config.seed + workers.rank)
    run_dir = Path(resume) if resume is not None else Path(config.log_root) / (config.run_name or default_run_name(config))
    checkpoint = latest_checkpoint(run_dir) if resume is not None else None
    if resume is not None and checkpoint is None:
        raise ValueError(f"{run_dir} holds no checkpoint to resume from")

    # The run's phases, each continuing from the checkpoint the one before ended with
    num_agents = len(make_task(config.task, **config.overrides).config.agents)
    config.envs_per_worker = config.worlds_per_worker(num_agents)
    summaries, phases = [], config.phases(num_agents)
    for phase, phase_config in enumerate(phases):
        if summaries:
            if summaries[-1]["stopped"]:
                break
            if workers.distributed:
                dist.barrier()  # the first phase's last checkpoint is written before any worker reads it
            if phase_config.iterations is not None and config.late_after_minutes is not None:  # the iterations left
                phase_config.iterations -= sum(len(s["history"]) for s in summaries)
                if phase_config.iterations <= 0:
                    break
            checkpoint = latest_checkpoint(run_dir)
            if workers.rank == 0 and not quiet:
                print(f"from iteration {summaries[-1]['iterations']}: {phase_config.envs_per_worker} worlds per worker")
        saved = config if phase == 0 else phase_config  # config.json: the whole run's budget, or the late phase to resume
        later = sum(60.0 * p.minutes for p in phases[phase + 1 :] if p.minutes is not None)  # shown in the time left
        summaries.append(_train_phase(phase_config, saved, phase, later, run_dir, checkpoint, workers, device, quiet, observer_factory))
    summary = _joined(summaries)
    if workers.rank == 0:
        brief = {key: value for key, value in summary.items() if key != "history"}
        atomic_write_text(json.dumps(brief, indent=2) + "\n", run_dir / "summary.json")
    if workers.distributed:
        dist.barrier()
        dist.destroy_process_group()
    return summary


def _train_phase(
    config: TrainConfig,
    saved: TrainConfig,
    phase: int,
    later_seconds: float,
    run_dir: Path,
    checkpoint: Path | None,
    workers: Workers,
    device,
    quiet: bool,
    observer_factory,
) -> dict:
    """Builds the worlds and the runner of phase ``phase`` (``config``), continues from ``checkpoint``
    (None: from the start), trains the phase's budget and appends its iterations to ``progress.json``;
    ``saved`` is the configuration written to ``config.json``, what a resume continues, and
    ``later_seconds`` the budget of the phases after this one."""
    task = make_task(config.task, **config.overrides)
    task_config = task.config
    check_mid_task_starts(task, config.mid_task_starts)  # checked before the worlds are built
    curriculum = config.obstacle_curriculum(task_config.scene.num_obstacles, task_config.max_steps)  # checked before the worlds are built
    vec = multipick.make_vec_env(
        config.task, num_envs=config.envs_per_worker, device=device, seed=world_seed(config, workers.rank, phase),
        compile=config.compile_env, **config.overrides,
    )  # fmt: skip
    replay_schedule = config.replay_schedule()
    vec.replay_failed_scenes(config.replay_failed if replay_schedule is None else replay_schedule.replays)
    vec.forgive_contacts(config.forgive_contacts)
    vec.block_contacts(config.block_contacts, config.block_margin)
    vec.start_mid_task(config.mid_task_starts)
    env = AgentRowsEnv(vec)
    train_cfg = config.rsl_rl(device)
    start, stop = dict((name, (a, b)) for name, a, b in vec.observer.agent_layout())["role"]
    for model, kind in (("actor", config.policy), ("critic", config.critic_kind)):
        if kind == "per-role":
            train_cfg[model]["role_columns"] = [start, stop]
    run_info = {
        "train_config": config.as_dict(),
        "agents": list(vec.agents),
        "dims": {"policy": vec.observation_dim, "critic": vec.observation_dim + vec.critic_dim, "actions": vec.action_dim},
        "rsl_rl": {key: train_cfg[key] for key in ("actor", "critic", "obs_groups", "algorithm")},
        "multipick_version": multipick.__version__,
    }
    if workers.rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(json.dumps(saved.as_dict(), indent=2, default=str) + "\n", run_dir / "config.json")
    validation = None
    scenes = config.validation_scenes(len(vec.agents))
    if scenes > 0 and workers.rank == 0:
        validation = Validation(
            config.task, config.overrides, scenes, device, compile=config.compile_env, block_contacts=config.block_contacts
        )
        best = run_dir / BEST_CHECKPOINT
        if checkpoint is not None and best.is_file():  # a resumed run keeps the best it already had
            kept = read_checkpoint(best)["infos"].get("validation", {})  # a best kept before the alone count: its success
            validation.best_success = kept.get(validation.criterion, kept.get("success_rate", -1.0))
    runner = MultipickRunner(
        env, train_cfg, workers, str(run_dir), device, run_info, validation, config.noise_bound(), curriculum,
        rollout_bfloat16=config.rollout_bfloat16, collision_ramp=config.collision_ramp(),
        compile_networks=config.compile_networks, replay_schedule=replay_schedule,
        random_episode_start=config.random_episode_start, average_decay=config.average_decay,
        scale_rewards=config.scale_rewards, advantages_per_role=config.advantages_per_role,
        kl_decay=config.kl_decay(),
        imitation=None if not config.imitate_shield else ShieldImitation(
            env, config.imitate_shield, config.imitation_candidates, seed=config.seed + workers.rank,
            from_success=config.imitation_from_success,
        ),
    )
    run_info["rsl_rl"]["obs_groups"] = runner.cfg["obs_groups"]
    if checkpoint is not None:
        runner.load_checkpoint(checkpoint)
    if observer_factory is not None:
        observer = observer_factory(config, vec, workers.rank, run_dir, runner.current_learning_iteration)
        if observer is not None:
            runner.observers.append(observer)
    progress = Progress(later_seconds=later_seconds) if workers.rank == 0 and not quiet else None
    try:
        summary = runner.train(config.iterations, config.minutes, progress)
    finally:
        if progress is not None:
            progress.close()
        for observer in runner.observers:
            observer.close()
    summary["run_dir"] = str(run_dir)
    summary["update_bfloat16"] = train_cfg["algorithm"]["use_mixed_precision"]  # mixed_precision as resolved here
    if workers.rank == 0:
        history_path = run_dir / "progress.json"
        earlier = json.loads(history_path.read_text()) if checkpoint is not None and history_path.is_file() else []
        offset = earlier[-1]["seconds"] if earlier else 0.0  # training time counts on across resumes
        later = [{**record, "seconds": record["seconds"] + offset} for record in summary["history"]]
        atomic_write_text(json.dumps(earlier + later, indent=1) + "\n", history_path)
    return summary


def _joined(summaries: list[dict]) -> dict:
    """One summary of consecutive phases: the last one's, with the time, the history and the
    env-steps/s of all of them."""
    summary = dict(summaries[-1])
    if len(summaries) > 1:
        seconds = sum(s["seconds"] for s in summaries)
        summary["seconds"] = seconds
        summary["env_steps_per_second"] = sum(s["env_steps_per_second"] * s["seconds"] for s in summaries) / max(seconds, 1e-9)
        summary["history"] = [record for s in summaries for record in s["history"]]
        summary["validation"] = [record for s in summaries for record in s["validation"]]
    return summary


def default_run_name(config: TrainConfig) -> str:
    """``<task>-<date>-<time>``, e.g. ``dual-20261213-114501``."""
    return f"{config.task}-{datetime.datetime.now().strftime('%Y%m%d-%H%M%S')}"
