"""What a training run shows and hears: the progress line, the per-iteration figures, Ctrl-C."""

from __future__ import annotations

import datetime
import math
import os
import signal
import sys
import time

import torch

from multipick.env.vec_env import REWARD_TERMS
from multipick.training.agent_rows import EPISODE_COUNTS


def iteration_stats(
    totals: torch.Tensor, agents: tuple[str, ...], env_steps_per_second: float, blocking: bool = False
) -> dict:
    """The progress figures of one iteration from the summed episode totals of every worker.

    Args:
        totals: :class:`EpisodeTotals` of the iteration, summed over the workers.
        agents: Agent names, in row order.
        env_steps_per_second: World steps per second of the iteration (collection and update).
        blocking: Whether moves that would touch are blocked (``block_contacts``): then the figures
            include ``blocked_moves``, the steps per episode whose move was blocked.
    """
    episodes = float(totals[0])
    per = 1.0 / episodes if episodes > 0 else math.nan
    stats = {
        "episodes": int(episodes),
        "success_rate": float(totals[1]) * per,
        "collision_rate": float(totals[2]) * per,
        "mean_steps": float(totals[3]) * per,
        "bunches_placed": float(totals[4]) * per,
        "env_steps_per_second": env_steps_per_second,
    }
    if blocking:
        stats["blocked_moves"] = float(totals[5]) * per
    first_reward = len(EPISODE_COUNTS)
    stats["reward"] = {agent: float(totals[first_reward + i]) * per for i, agent in enumerate(agents)}
    first_term, T = first_reward + len(agents), len(REWARD_TERMS)
    stats["reward_terms"] = {
        agent: {term: float(totals[first_term + i * T + t]) * per for t, term in enumerate(REWARD_TERMS)}
        for i, agent in enumerate(agents)
    }
    return stats


class StopRequest:
    """Turns the first Ctrl-C (SIGINT) or SIGTERM into a request to stop after this iteration.

    A second signal interrupts at once (the last checkpoint stays intact, written atomically).
    """

    def __init__(self):
        self.requested = False
        self._previous = {}

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        if os.environ.get("RANK", "0") == "0":
                print("\nstopping after this iteration (checkpoint follows); press Ctrl-C again to quit at once",
                  file=sys.stderr, flush=True)  # fmt: skip

    def __enter__(self):
        for signum in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[signum] = signal.signal(signum, self._handle)
            except ValueError:  # not the main thread: signals stay as they are
                pass
        return self

    def __exit__(self, *exc):
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        return False


class Progress:
    """One progress line per iteration: success, reward per agent, env-steps/s, time left.

    On a terminal the line is redrawn in place; otherwise one line is printed every ``every``
    iterations and at the end.
    """

    def __init__(self, stream=None, every: int = 10, later_seconds: float = 0.0):
        self.later_seconds = later_seconds  # the budget of the run's phases after this one, shown in the time left
        self.stream = stream or sys.stdout
        self.every = every
        self.interactive = self.stream.isatty()
        self.started = time.monotonic()
        self.shown = 0

    def update(self, record: dict, last: int | None, deadline: float | None) -> None:
        """Shows one iteration's record (iterations done, seconds, rates, rewards) and the budget left."""
        now = time.monotonic()
        iteration, elapsed, stats = record["iteration"], now - self.started, record
        self.shown += 1
        left = []
        if deadline is not None:
            left.append(max(0.0, deadline - now) + self.later_seconds)
        if last is not None:
            left.append(elapsed / self.shown * max(0, last - iteration))
        remaining = _clock(min(left)) if left else "?"
        rewards = " ".join(f"{agent} {value:+.2f}" for agent, value in stats["reward"].items())
        total = "" if last is None else f"/{last}"
        placed = f" placed {stats['bunches_placed']:.2f}" if "collector" in stats["reward"] else ""
        if "obstacle_limit" in stats:
            placed += f" obstacles<={stats['obstacle_limit']}"
        if "blocked_moves" in stats:  # contacts blocked, never ending an episode: how many moves were
            contacts = f"blocked {stats['blocked_moves']:5.1f}"
        else:
            contacts = f"collision {stats['collision_rate']:6.1%}"
        outcome = f"success {stats['success_rate']:6.1%} {contacts}{placed} | reward {rewards}"
        if stats["episodes"] == 0:  # every episode still running (they may all end together, at the time limit)
            outcome = "no episode ended in this iteration"
        line = (
            f"it {iteration}{total} {_clock(elapsed)} | {outcome} | "
            f"{stats['env_steps_per_second']:,.0f} env-steps/s | {remaining} left"
        )
        if self.interactive:
            print("\r" + line.ljust(120), end="", file=self.stream, flush=True)
        elif iteration % self.every == 0 or iteration == 1:
            print(line, file=self.stream, flush=True)

    def close(self) -> None:
        """Ends the line in place on a terminal."""
        if self.interactive:
            print(file=self.stream, flush=True)


def _clock(seconds: float) -> str:
    return str(datetime.timedelta(seconds=int(seconds)))
