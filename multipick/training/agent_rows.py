"""The batched environment as an rsl-rl ``VecEnv`` whose rows are (world, agent) pairs."""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv as RslVecEnv
from tensordict import TensorDict

from multipick.compiling import compiled
from multipick.env.vec_env import REWARD_TERMS, VecEnv

EPISODE_COUNTS = ("episodes", "successes", "collisions", "steps", "bunches_placed", "blocked_moves")
"""The counts that open :class:`EpisodeTotals`, in order: summed over the episodes that ended."""


class AgentRowsEnv(RslVecEnv):
    """Every agent of every world is one row: row ``w * A + a`` is agent ``a`` of world ``w``.

    Observation groups (a ``TensorDict`` of ``(B * A, ·)`` tensors):

    - ``policy``: the agent's own observation; its ``role`` block tells a shared policy which arm
      it drives.
    - ``critic``: the agent's observation followed by the world's global state (both arms, every
      obstacle, the task's progress), so one centralised critic values each agent (MAPPO).

    A world that ends ends for all its agents: ``dones`` and ``extras["time_outs"]`` (truncations,
    for bootstrapping) repeat per agent. ``extras["log"]``, on steps where episodes end, holds
    per-episode values (success, collision, steps, bunches placed, moves blocked and every agent's
    summed reward terms) that rsl-rl's logger averages into TensorBoard.

    Args:
        env: The batched multipick environment (with ``autoreset``).
    """

    def __init__(self, env: VecEnv):
        if not env.autoreset:
            raise ValueError("training needs an environment that resets finished worlds (autoreset=True)")
        self.env = env
        self.agents = env.agents
        self.num_agents = len(env.agents)
        self.num_worlds = env.num_envs
        self.num_envs = env.num_envs * self.num_agents
        self.num_actions = env.action_dim
        self.max_episode_length = env.config.max_steps
        self.device = env.device
        self.cfg = env.config
        self.episode_totals = EpisodeTotals(self.agents, self.device)
        # The rows of both groups written in one kernel (with the critic's state) when the worlds are compiled
        self._rows = compiled(self._observation_rows, env.device, env.compiled)
        self._observations = self._collect_observations(env.observations())

    # ------------------------------------------------------------------ rsl-rl interface
    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Steps taken in each row's current episode ``(B * A,)``."""
        return self.env.steps.repeat_interleave(self.num_agents)

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        """Sets the step count of each world's current episode from its first agent's row of ``value``
        ``(B * A,)`` (the rows of a world share one episode), as rsl-rl's ``init_at_random_ep_len``
        does; the observations, which see the episode's progress, follow."""
        steps = value.to(self.env.steps).view(self.num_worlds, self.num_agents)[:, 0]
        if bool(((steps < 0) | (steps >= self.max_episode_length)).any()):
            raise ValueError(f"episode lengths must lie in [0, {self.max_episode_length}) (max_steps)")
        self.env.steps.copy_(steps)
        self._observations = self._collect_observations(self.env.observations())

    def limit_obstacles(self, limit: int, restart: bool = False) -> None:
        """Only the first ``limit`` obstacle slots are solid in the episodes that start from now on (a
        curriculum); with ``restart`` every world starts a new episode now, under the limit."""
        self.env.world.limit_obstacles(limit)
        if restart:
            self.env.reset()
            self._observations = self._collect_observations(self.env.observations())

    def replay_failed_scenes(self, times: int) -> None:
        """A failed scene is played again up to ``times`` in a row (see :meth:`VecEnv.replay_failed_scenes`)."""
        self.env.replay_failed_scenes(times)

    def scale_collisions(self, share: float, restart: bool = False) -> None:
        """A contact in the episodes that start from now on pays ``share`` × ``k_obs`` (see :meth:`VecEnv.scale_collisions`)."""
        self.env.scale_collisions(share, restart)

    def get_observations(self) -> TensorDict:
        """The current observation groups."""
        return self._observations

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Steps every world with one row of actions per (world, agent).

        Args:
            actions: ``(B * A, n_joints)``; values outside [-1, 1] are clipped by the world.

        Returns:
            ``(observations, rewards (B * A,), dones (B * A,), extras)``.
        """
        per_world = actions.reshape(self.num_worlds, self.num_agents, self.num_actions)
        obs, rewards, terminated, truncated, infos = self.env.step(
            {agent: per_world[:, i] for i, agent in enumerate(self.agents)}
        )
        self._observations = self._collect_observations(obs)
        reward_rows = torch.stack([rewards[agent] for agent in self.agents], dim=1).reshape(-1)
        done_world = terminated[self.agents[0]] | truncated[self.agents[0]]
        extras = {"time_outs": truncated[self.agents[0]].repeat_interleave(self.num_agents).float()}
        if "episode" in infos[self.agents[0]]:
            extras["log"] = self.episode_totals.add(infos)
        return self._observations, reward_rows, done_world.repeat_interleave(self.num_agents).long(), extras

    # ------------------------------------------------------------------ helpers
    def _collect_observations(self, obs: dict[str, torch.Tensor]) -> TensorDict:
        """Per-agent observations and the global state as ``(B * A, ·)`` groups."""
        policy, critic = self._rows(obs)
        return TensorDict({"policy": policy, "critic": critic}, batch_size=[self.num_envs], device=self.device)

    def _observation_rows(self, obs: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``policy`` rows ``(B * A, D)`` and the ``critic`` rows ``(B * A, D + Dc)``."""
        own = torch.stack([obs[agent] for agent in self.agents], dim=1)  # (B, A, D)
        state = self.env.critic_state().unsqueeze(1).expand(-1, self.num_agents, -1)  # (B, A, Dc)
        critic = torch.cat((own, state), dim=-1)
        return own.reshape(self.num_envs, -1), critic.reshape(self.num_envs, -1)


def standardized_per_agent(advantages: torch.Tensor, num_agents: int) -> torch.Tensor:
    """The rollout's advantages ``(T, B * A, 1)`` standardised over each agent's rows apart.

    Row ``w * A + a`` is agent ``a`` of world ``w``; each agent's ``T * B`` advantages get mean 0 and
    standard deviation 1 of their own, so an arm whose returns spread less weighs as much in the
    policy's loss as the other.
    """
    per_agent = advantages.view(advantages.shape[0], -1, num_agents)  # (T, B, A)
    mean = per_agent.mean(dim=(0, 1), keepdim=True)
    std = per_agent.std(dim=(0, 1), keepdim=True)
    return ((per_agent - mean) / (std + 1e-8)).view_as(advantages)


class EpisodeTotals:
    """Counts of finished episodes and their summed reward terms, read out and cleared per iteration.

    Args:
        agents: Agent names, in row order.
        device: Device of the counters.
    """

    def __init__(self, agents: tuple[str, ...], device: torch.device):
        self.agents = agents
        self.device = device
        # EPISODE_COUNTS, then per agent its summed reward, then per agent and term the summed term
        self.totals = torch.zeros(
            len(EPISODE_COUNTS) + len(agents) * (1 + len(REWARD_TERMS)), dtype=torch.float64, device=device
        )

    def add(self, infos: dict) -> dict[str, torch.Tensor]:
        """Adds the episodes ending this step; returns their per-episode values for rsl-rl's logger."""
        first = infos[self.agents[0]]["episode"]
        ended = first["done"].nonzero().squeeze(1)  # (E,) the worlds whose episode ends now, found once

        def of_ended(values: torch.Tensor) -> torch.Tensor:
            return values.index_select(0, ended)

        log = {
            "Episode/success": of_ended(first["success"]).float(),
            "Episode/collision": of_ended(first["collided"]).float(),
            "Episode/steps": of_ended(first["steps"]).float(),
            "Episode/bunches_placed": of_ended(first["bunches_placed"]).float(),
            "Episode/blocked_moves": of_ended(first["blocked_moves"]).float(),  # steps whose move was blocked
        }
        returns, term_sums = [], []
        for agent in self.agents:
            episode = infos[agent]["episode"]
            total = torch.zeros_like(log["Episode/success"])
            for term in REWARD_TERMS:
                value = of_ended(episode[term])
                log[f"Reward/{agent}/{term}"] = value
                total = total + value
                term_sums.append(value.sum())
            log[f"Reward/{agent}/total"] = total
            log[f"Episode/{agent}_path_length"] = of_ended(episode["path_length"])
            returns.append(total.sum())
        counts = torch.stack(
            [log["Episode/success"].new_tensor(ended.numel()), log["Episode/success"].sum(),
             log["Episode/collision"].sum(), log["Episode/steps"].sum(), log["Episode/bunches_placed"].sum(),
             log["Episode/blocked_moves"].sum(), *returns, *term_sums]
        ).to(torch.float64)  # fmt: skip
        self.totals += counts
        return log

    def pop(self) -> torch.Tensor:
        """The totals since the last call ``(len(EPISODE_COUNTS) + A * (1 + len(REWARD_TERMS)),)``, then cleared."""
        totals = self.totals.clone()
        self.totals.zero_()
        return totals
