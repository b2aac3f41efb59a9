"""A recording of evaluated or played episodes: one file, the episodes one after another."""

from __future__ import annotations

import uuid
from pathlib import Path

import multipick
from multipick.env.vec_env import VecEnv
from multipick.recording.episodes import EpisodeRecorder
from multipick.recording.writer import RecordingWriter


class EpisodeFile:
    """Records the first episodes of one or more batches into one ``.rrd`` file, under the root ``/``.

    Call :meth:`watch` on each freshly reset batch before it plays; each finished episode is written
    and flushed at once, so an interrupted evaluation leaves every finished episode readable.

    Args:
        path: The ``.rrd`` file (replaced if it exists).
        source: What is played: ``kind`` (evaluate, play), ``task``, ``overrides``, ``policy`` …
        limit: Most episodes to record (None: every episode).
    """

    def __init__(self, path: str | Path, source: dict, limit: int | None = None):
        path = Path(path)
        if path.suffix != ".rrd":
            raise ValueError(f"--record {path}: a recording is an .rrd file")
        if path.is_dir():
            raise ValueError(f"--record {path} is a folder; give a file name ending in .rrd")
        self.path = path
        self.source = {"multipick_version": multipick.__version__, **source}
        self.remaining = limit
        self.writer: RecordingWriter | None = None
        self.recorders: list[EpisodeRecorder] = []
        self.episodes = 0

    def watch(self, env: VecEnv) -> None:
        """Records the first episodes of ``env``'s worlds (as many as the limit still allows)."""
        if self.writer is None:
            source = {**self.source, "compiled": bool(env.compiled), "num_worlds": env.num_envs}
            self.writer = RecordingWriter(self.path, f"{self.source['kind']}-{uuid.uuid4().hex[:8]}", source, env.world, env.agents)
        count = env.num_envs if self.remaining is None else min(self.remaining, env.num_envs)
        if count <= 0:
            return
        if self.remaining is not None:
            self.remaining -= count
        recorder = EpisodeRecorder(env, self._write)
        recorder.arm(range(count))
        self.recorders.append(recorder)

    def _write(self, episode) -> None:
        self.writer.write_episode(episode, "", sequential=True)
        self.episodes += 1

    def close(self) -> None:
        """Stops recording and ends the file."""
        for recorder in self.recorders:
            recorder.detach()
        if self.writer is not None:
            self.writer.close()
