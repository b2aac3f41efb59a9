"""Re-simulates recorded episodes from their seeds and actions and checks every reward term against the recording."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import torch

from multipick.env.episodes import outcome_name
from multipick.env.vec_env import REWARD_TERMS, VecEnv
from multipick.recording.reader import EpisodeRecord


@dataclass
class Mismatch:
    """Where a re-simulated episode first departs from its recording."""

    episode: EpisodeRecord
    step: int | None
    """The step (1 for the first), or None when the episode's length or outcome differs."""
    message: str

    def __str__(self) -> str:
        where = f"step {self.step}" if self.step is not None else "episode end"
        return f"{self.episode.label} (world seed {self.episode.world_seed}, stream episode {self.episode.stream_episode}), {where}: {self.message}"


def verify_episodes(
    episodes: list[EpisodeRecord], make_env, compile: bool | None = None, atol: float = 0.0, batch: int = 256
) -> list[Mismatch]:
    """Replays every episode's recorded actions in a fresh world of its seed and stream episode.

    Episodes of one task configuration run side by side in one batch (a world's steps do not depend
    on its batch). Each step's reward terms must equal the recorded ones to ``atol`` (exactly, by
    default: on the CPU a recording re-simulates bit for bit with the same ``torch.compile``
    setting), and the episode must end on its recorded last step with its recorded outcome.

    Args:
        episodes: Recorded episodes (see :func:`multipick.recording.reader.read_episodes`).
        make_env: ``make_env(task, num_envs, compile, **overrides)`` → a :class:`VecEnv`.
        compile: Re-simulate with ``torch.compile`` on or off; None: as the recording was made.
        atol: Largest difference allowed per reward term.
        batch: Most episodes re-simulated at once.

    Returns:
        The first mismatch of each episode that has one (empty when everything matches).
    """
    groups: dict[tuple, list[EpisodeRecord]] = {}
    for episode in episodes:
        source = episode.source
        compiled = bool(source.get("compiled", False)) if compile is None else compile
        rules = (episode.obstacle_limit, episode.contacts_forgiven, episode.collision_share, episode.blocked_move_cost,
                 episode.blocked_move_margin, episode.mid_task_share)  # a training run's own
        key = (source["task"], json.dumps(source.get("overrides", {}), sort_keys=True), compiled, rules)
        groups.setdefault(key, []).append(episode)
    mismatches = []
    for (task, overrides, compiled, (obstacle_limit, forgiven, share, blocked, margin, mid_task)), members in groups.items():
        for start in range(0, len(members), batch):
            chunk = members[start : start + batch]
            env = make_env(task, len(chunk), compiled, **json.loads(overrides))
            if obstacle_limit is not None:  # the solid slots the training curriculum gave it
                env.world.limit_obstacles(obstacle_limit)
            env.forgive_contacts(forgiven)
            env.block_contacts(blocked, margin)
            env.scale_collisions(share)
            env.start_mid_task(mid_task)  # the stream's draw decides again which episodes started mid-task
            mismatches.extend(_replay(env, chunk, atol))
    return mismatches


def _replay(env: VecEnv, episodes: list[EpisodeRecord], atol: float) -> list[Mismatch]:
    """Re-simulates a batch of episodes, world ``i`` playing episode ``i``."""
    E = len(episodes)
    if tuple(env.agents) != episodes[0].agents:
        raise ValueError(f"the recording's agents {episodes[0].agents} are not the task's {env.agents}")
    env.autoreset = False
    seeds = torch.tensor([e.world_seed for e in episodes], dtype=torch.int64)
    streams = torch.tensor([e.stream_episode for e in episodes], dtype=torch.int64)
    env.reset_to_episodes(seeds, streams)
    longest = max(e.steps for e in episodes)
    A, n = len(env.agents), env.action_dim
    actions = torch.zeros(longest, E, A, n, dtype=torch.float32)
    for i, episode in enumerate(episodes):
        if episode.actions.shape[1:] != (A, n):
            raise ValueError(f"{episode.label}: recorded actions of shape {episode.actions.shape[1:]}, the task's are {(A, n)}")
        actions[: episode.steps, i] = torch.from_numpy(episode.actions.astype(np.float32))
    first: dict[int, Mismatch] = {}
    ended = np.zeros(E, dtype=bool)
    for t in range(longest):
        step_actions = {agent: actions[t, :, a] for a, agent in enumerate(env.agents)}
        _, _, terminated, truncated, infos = env.step(step_actions)
        terms = torch.stack(
            [torch.stack([infos[agent]["reward_terms"][name] for name in REWARD_TERMS], dim=-1) for agent in env.agents], dim=1
        ).double().cpu().numpy()  # (E, A, T)
        done = (terminated[env.agents[0]] | truncated[env.agents[0]]).cpu().numpy()
        episode_info = infos[env.agents[0]].get("episode")
        for i, episode in enumerate(episodes):
            if i in first or ended[i] or t >= episode.steps:
                continue
            recorded = episode.reward_terms[t]
            difference = np.abs(terms[i] - recorded)
            if not np.all(difference <= atol):
                a, k = np.unravel_index(int(np.argmax(difference)), difference.shape)
                first[i] = Mismatch(
                    episode, t + 1,
                    f"{env.agents[a]} {REWARD_TERMS[k]} recorded {float(recorded[a, k])!r}, re-simulated {float(terms[i, a, k])!r}",
                )  # fmt: skip
                continue
            last = t + 1 == episode.steps
            if bool(done[i]) != last:
                state = "ended" if done[i] else "had not ended"
                first[i] = Mismatch(episode, None, f"the re-simulated episode {state} at step {t + 1}; the recording has {episode.steps} steps")
                continue
            if last:
                ended[i] = True
                outcome = outcome_name(bool(episode_info["success"][i]), bool(episode_info["collided"][i]))
                if "outcome" in episode.result and outcome != episode.result["outcome"]:
                    first[i] = Mismatch(episode, None, f"outcome {outcome}, recorded {episode.result['outcome']}")
    return [first[i] for i in sorted(first)]

