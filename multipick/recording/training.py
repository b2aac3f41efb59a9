"""Recording during training: each worker's sampled worlds every ``K`` iterations, and the curves."""

from __future__ import annotations

import time
import uuid
from pathlib import Path

import multipick
from multipick.env.vec_env import VecEnv
from multipick.recording.episodes import EpisodeRecorder, RecordedEpisode
from multipick.recording.layout import world_root
from multipick.recording.writer import RecordingWriter

RECORDINGS_FOLDER = "recordings"
"""Sub-folder of a run folder that holds the workers' ``.rrd`` files."""


def new_recording_id(run_name: str) -> str:
    """A fresh recording id for a run, readable and unique."""
    return f"{run_name}-{uuid.uuid4().hex[:8]}"


def worker_recording_path(run_dir: str | Path, rank: int) -> Path:
    """``<run>/recordings/worker-<rank>.rrd``, or ``worker-<rank>.<k>.rrd`` with the first free ``k``
    when a resumed run finds earlier files (which are never overwritten)."""
    folder = Path(run_dir) / RECORDINGS_FOLDER
    path = folder / f"worker-{rank}.rrd"
    k = 1
    while path.exists():
        path = folder / f"worker-{rank}.{k}.rrd"
        k += 1
    return path


class TrainingRecorder:
    """Records the next episode of a worker's first ``worlds`` worlds at every ``every``-th iteration.

    Every worker writes its own file under one recording id; each sampled world is a root
    ``/worker-<rank>/world-<w>`` on the worker's env-step timeline. Rank 0 also logs the run's
    curves (success, collisions, reward per agent and term, losses, env-steps/s) on the
    ``iteration`` timeline.

    Args:
        env: The worker's batched environment.
        path: The worker's ``.rrd`` file.
        recording_id: The run's recording id.
        source: The run's settings (``task``, ``overrides``, ``compiled`` …) for the file.
        rank: The worker's rank.
        worlds: How many of its worlds to sample (its first ones).
        every: Iterations between recorded episodes.
        first_iteration: The iteration the run starts (or resumes) at.
        steps_per_iteration: Env steps per iteration (the ``step`` timeline counts env steps from
            the run's start, across resumes).
    """

    def __init__(
        self, env: VecEnv, path: Path, recording_id: str, source: dict, rank: int, worlds: int, every: int,
        first_iteration: int, steps_per_iteration: int,
    ):  # fmt: skip
        self.rank = rank
        self.every = every
        self.iteration = first_iteration
        self.sampled = list(range(min(worlds, env.num_envs)))
        self.writer = RecordingWriter(
            path, recording_id, {"kind": "training", **source}, env.world, env.agents, rank=rank,
            blueprint_root=world_root(0, 0),
        )  # fmt: skip
        self.recorder = EpisodeRecorder(
            env, self._write, steps_before=first_iteration * steps_per_iteration, iteration=lambda: self.iteration
        )
        self.episodes_written = 0
        self.curve_seconds = 0.0
        if first_iteration % every == 0:
            self.recorder.arm(self.sampled)

    def _write(self, episode: RecordedEpisode) -> None:
        """Writes a finished episode of a sampled world under its root."""
        offset = self.rank * len(self.sampled) + self.sampled.index(episode.world)
        self.writer.write_episode(episode, world_root(self.rank, episode.world), offset=offset)
        self.episodes_written += 1

    def on_iteration(self, record: dict) -> None:
        """Logs the curves (rank 0) and arms the sampled worlds at every ``every``-th iteration."""
        started = time.perf_counter()
        self.iteration = record["iteration"]
        if self.rank == 0:
            self.writer.log_iteration(self.iteration, record)
        if self.iteration % self.every == 0:
            self.recorder.arm(self.sampled)
        self.curve_seconds += time.perf_counter() - started

    @property
    def seconds(self) -> float:
        """Wall time spent recording episodes and curves so far."""
        return self.recorder.seconds + self.curve_seconds

    def close(self) -> None:
        """Stops recording (episodes still running are dropped) and closes the file."""
        self.recorder.detach()
        self.writer.close()


def training_recorder(config, env: VecEnv, rank: int, run_dir: Path, first_iteration: int) -> TrainingRecorder | None:
    """The recorder of one training worker, as ``run_training``'s ``observer_factory``; None when
    ``config.record_every`` is 0.

    Args:
        config: The run's ``TrainConfig`` (``record_every``, ``record_worlds``, ``recording_id``,
            ``task``, ``overrides``, ``compile_env``, ``steps_per_env``, ``run_name``).
    """
    if not config.record_every:
        return None
    recording_id = config.recording_id or (config.run_name or Path(run_dir).name)  # the same on every worker
    source = {
        "task": config.task, "overrides": dict(config.overrides), "compiled": bool(config.compile_env),
        "device": str(env.device), "run": Path(run_dir).name, "rank": rank, "num_worlds": env.num_envs,
        "multipick_version": multipick.__version__,
    }  # fmt: skip
    return TrainingRecorder(
        env, worker_recording_path(run_dir, rank), recording_id, source, rank, config.record_worlds,
        config.record_every, first_iteration, config.steps_per_env,
    )  # fmt: skip
