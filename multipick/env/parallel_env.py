"""The single-world PettingZoo ``ParallelEnv`` of a task (numpy in, numpy out)."""

from __future__ import annotations

import secrets

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from multipick.env.task import Task
from multipick.env.vec_env import VecEnv


class MultiPickParallelEnv(ParallelEnv):
    """One world of a task as a PettingZoo parallel environment.

    It runs the batched environment with one world, so it computes exactly what world ``i`` of a
    batched run computes when both share the world's seed. ``reset(seed=s)`` restarts the world's
    stream at seed ``s``; ``reset()`` draws the stream's next episode. ``state()`` is the critic's
    global state.

    Args:
        task: The task.
        seed: Seed of the world's stream; a random one when None.
    """

    metadata = {"name": "multipick_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, task: Task, seed: int | None = None):
        self.task = task
        self._seed = secrets.randbits(31) if seed is None else int(seed)
        self._vec = VecEnv(task, num_envs=1, seed=self._seed, autoreset=False)
        self.possible_agents = list(self._vec.agents)
        self.agents = list(self.possible_agents)
        self.render_mode = None
        low = self._vec.observer.agent_low.cpu().numpy()
        high = self._vec.observer.agent_high.cpu().numpy()
        n = self._vec.action_dim
        self._observation_spaces = {a: spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents}
        self._action_spaces = {a: spaces.Box(-1.0, 1.0, (n,), dtype=np.float32) for a in self.possible_agents}
        clow = self._vec.observer.critic_low.cpu().numpy()
        chigh = self._vec.observer.critic_high.cpu().numpy()
        self.state_space = spaces.Box(clow, chigh, dtype=np.float32)
        self._needs_reset = True

    def observation_space(self, agent: str) -> spaces.Box:
        """The agent's observation space (the same object on every call)."""
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """``Box(-1, 1, (n_joints,))``: each joint moves by up to the step limit (2° by default)."""
        return self._action_spaces[agent]

    @property
    def world(self):
        """The underlying one-world :class:`~multipick.world.world.World`."""
        return self._vec.world

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Starts an episode; with ``seed``, restarts the world's stream there first."""
        if seed is not None:
            self._seed = int(seed)
        obs, infos = self._vec.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._needs_reset = False
        return self._numpy_obs(obs), {agent: {} for agent in self.agents}

    def step(self, actions: dict[str, np.ndarray]):
        """Steps the world; an agent without an action holds still."""
        if self._needs_reset or not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        n = self._vec.action_dim
        batched = {}
        for agent in self.possible_agents:
            value = actions.get(agent)
            if value is None:
                batched[agent] = torch.zeros(1, n)
                continue
            array = np.asarray(value, dtype=np.float32)
            if array.shape != (n,):
                raise ValueError(f"action for {agent!r} has shape {array.shape}; expected ({n},)")
            batched[agent] = torch.from_numpy(array).reshape(1, n)
        obs, rewards, terminations, truncations, infos = self._vec.step(batched)
        out_obs = self._numpy_obs(obs)
        out_rewards = {a: float(rewards[a][0]) for a in self.agents}
        out_term = {a: bool(terminations[a][0]) for a in self.agents}
        out_trunc = {a: bool(truncations[a][0]) for a in self.agents}
        out_infos = {a: _scalar_info(infos[a]) for a in self.agents}
        if any(out_term.values()) or any(out_trunc.values()):
            self.agents = []
            self._needs_reset = True
        return out_obs, out_rewards, out_term, out_trunc, out_infos

    def state(self) -> np.ndarray:
        """The critic's global state (both agents and every obstacle)."""
        return self._vec.critic_state()[0].cpu().numpy()

    def render(self):
        """No built-in rendering; recordings go to Rerun."""
        return None

    def close(self):
        """Nothing to release."""

    def _numpy_obs(self, obs: dict[str, torch.Tensor]) -> dict[str, np.ndarray]:
        return {agent: obs[agent][0].cpu().numpy().astype(np.float32) for agent in self.possible_agents}


def _scalar_info(info: dict) -> dict:
    """One world's info: tensors become Python numbers; ``episode`` appears only when it ended."""
    out = {"reward_terms": {name: float(value[0]) for name, value in info["reward_terms"].items()}}
    episode = info.get("episode")
    if episode is not None and bool(episode["done"][0]):
        out["episode"] = {
            name: (bool(value[0]) if value.dtype == torch.bool else value[0].item())
            for name, value in episode.items()
            if name != "done"
        }
    return out
