"""Run one episode per world of a batch, side by side, and collect each episode's statistics."""

from __future__ import annotations

import time
from collections.abc import Callable

import torch

from multipick.env.vec_env import REWARD_TERMS, VecEnv


def outcome_name(success: bool, collided: bool) -> str:
    """``success``, ``collision`` or ``timeout``: how an episode ended."""
    return "success" if success else ("collision" if collided else "timeout")


Actor = Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]]
"""Observations per agent ``(B, D)`` → actions per agent ``(B, n_joints)``."""


class EpisodeResults:
    """Per-episode statistics of a batch, one episode per world.

    Attributes:
        stats: Per agent, every episode key (``success``, ``collided``, ``steps``, ``path_length``,
            ``bunches_placed``, the reward terms …) as a float64 tensor ``(B,)``.
        trail: The tool points of world 0 while its episode ran, one ``(A, 3)`` per step.
        decision_seconds: Wall time spent choosing actions, summed over steps.
        steps_taken: Batched steps run until every episode ended.
    """

    def __init__(self, stats: dict[str, dict[str, torch.Tensor]], trail, decision_seconds: float, steps_taken: int):
        self.stats = stats
        self.trail = trail
        self.decision_seconds = decision_seconds
        self.steps_taken = steps_taken

    @classmethod
    def concatenate(cls, parts: list[EpisodeResults]) -> EpisodeResults:
        """The episodes of several batches as one (world 0's trail is the first batch's)."""
        agents = parts[0].stats.keys()
        stats = {
            agent: {key: torch.cat([part.stats[agent][key] for part in parts]) for key in parts[0].stats[agent]}
            for agent in agents
        }
        return cls(
            stats, parts[0].trail, sum(p.decision_seconds for p in parts), sum(p.steps_taken for p in parts)
        )

    @property
    def num_episodes(self) -> int:
        """Episodes in the batch."""
        return next(iter(self.stats.values()))["success"].numel()

    def outcomes(self) -> list[str]:
        """``success``, ``collision`` or ``timeout`` per episode."""
        first = next(iter(self.stats.values()))
        return [outcome_name(s, c) for s, c in zip(first["success"].tolist(), first["collided"].tolist())]

    def summary(self, agents: tuple[str, ...]) -> dict:
        """Rates and means over the episodes: the figures ``evaluate`` reports."""
        first = self.stats[agents[0]]
        outcomes = self.outcomes()
        n = len(outcomes)
        result = {
            "episodes": n,
            "success_rate": outcomes.count("success") / n,
            "collision_rate": outcomes.count("collision") / n,
            "timeout_rate": outcomes.count("timeout") / n,
            "mean_steps": first["steps"].mean().item(),
            "bunches_placed": first["bunches_placed"].mean().item(),
            "decision_ms_per_step": 1e3 * self.decision_seconds / max(1, self.steps_taken),
            "agents": {},
        }
        for agent in agents:
            row = self.stats[agent]
            terms = {term: row[term].mean().item() for term in REWARD_TERMS}
            result["agents"][agent] = {
                "path_length_m": row["path_length"].mean().item(),
                "reward": sum(terms.values()),
                "terms": terms,
            }
        return result


def run_episodes(
    env: VecEnv, act: Actor, on_step: Callable | None = None, act_on_running: bool = False
) -> EpisodeResults:
    """Plays the first episode of every world with ``act`` until all have ended.

    Finished worlds stand still (zero actions) while the others play on; ``env`` must not reset
    them (``autoreset`` off).

    Args:
        env: The batched environment, just reset.
        act: The policy.
        on_step: Called after each step with ``(env, actions, rewards, infos, finished_before)``.
        act_on_running: Ask ``act`` only for the worlds whose episode still runs, as
            ``act(observations, env_ids)``: their observation rows ``(R, D)`` (in world order) and
            indices ``(R,)``; it returns their actions ``(R, n)``. No decision is made (or timed)
            for a finished world.
    """
    if env.autoreset:
        raise ValueError("run_episodes needs an environment without autoreset")
    B = env.num_envs
    obs = env.observations()
    finished = torch.zeros(B, dtype=torch.bool, device=env.device)
    stats: dict[str, dict[str, torch.Tensor]] = {}
    trail = [env.world.tool_point[0].clone()]
    decision_seconds, steps_taken = 0.0, 0
    while not bool(finished.all()):
        tic = time.perf_counter()
        actions = act_on(running_rows(finished), act, obs) if act_on_running else act(obs)
        decision_seconds += time.perf_counter() - tic
        actions = {agent: torch.where(finished.unsqueeze(-1), 0.0, a.to(env.device)) for agent, a in actions.items()}
        obs, rewards, _, _, infos = env.step(actions)
        steps_taken += 1
        if on_step is not None:
            on_step(env, actions, rewards, infos, finished)
        if not bool(finished[0]):
            trail.append(env.world.tool_point[0].clone())
        episode_info = infos[env.agents[0]].get("episode")
        if episode_info is None:
            continue
        ending = episode_info["done"] & ~finished
        for agent in env.agents:
            info = infos[agent]["episode"]
            table = stats.setdefault(
                agent, {key: torch.zeros(B, dtype=torch.float64, device=env.device) for key in info if key != "done"}
            )
            for key, value in info.items():
                if key != "done":
                    table[key] = torch.where(ending, value.to(torch.float64), table[key])
        finished |= ending
    stats = {agent: {key: value.cpu() for key, value in table.items()} for agent, table in stats.items()}
    return EpisodeResults(stats, trail, decision_seconds, steps_taken)


def running_rows(finished: torch.Tensor) -> torch.Tensor:
    """The indices of the worlds whose episode still runs ``(R,)``, from the finished mask ``(B,)``."""
    return (~finished).nonzero().squeeze(-1)


def act_on(rows: torch.Tensor, act: Callable, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``act(observations, env_ids)`` on the worlds ``rows`` only; every other world gets a zero action."""
    chosen = act({agent: o.index_select(0, rows) for agent, o in obs.items()}, rows)
    B = next(iter(obs.values())).shape[0]
    return {agent: a.new_zeros(B, a.shape[-1]).index_copy_(0, rows.to(a.device), a) for agent, a in chosen.items()}
