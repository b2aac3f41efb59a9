"""Held-out validation during training: the deterministic policy on fixed scenes, and the best checkpoint."""

from __future__ import annotations

import torch
from tensordict import TensorDict

import multipick
from multipick.env.episodes import run_episodes

VALIDATION_SEED_BASE = 900_000_000
"""Validation scenes are the first episodes of worlds from this seed up: never trained on, never evaluated on."""
VALIDATION_KEYS = ("episodes", "success_rate", "alone_success_rate", "collision_rate", "timeout_rate", "mean_steps")
"""The figures of a validation that a checkpoint and the run's summary keep (``alone_success_rate``: blocking runs only)."""


def deterministic_actions(actor, agents: tuple[str, ...], observations: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """An rsl-rl actor's mean actions, clipped to [-1, 1], for per-agent observations ``(B, D)``.

    Rows are stacked agent after agent, ``(A * B, D)``, and split back per agent.
    """
    rows = torch.cat([observations[agent] for agent in agents], dim=0)
    actions = actor(TensorDict({"policy": rows}, batch_size=[rows.shape[0]]))
    return dict(zip(agents, actions.clamp(-1.0, 1.0).chunk(len(agents), dim=0)))


class Validation:
    """Plays the current policy on the same ``episodes`` held-out scenes at every checkpoint.

    The validation worlds are built once and reset to the same scenes every time, so that a compiled
    step is compiled only once.

    Args:
        task: Task name.
        overrides: Task fields, as training uses them.
        episodes: Scenes per validation.
        device: Device of the validation worlds.
        compile: Step the validation worlds with ``torch.compile`` (as training does by default).
        block_contacts: The cost of a blocked move when the run trains with blocked contacts: its
            validation blocks them too (see ``VecEnv.block_contacts``: as a shield that stands still,
            at the cost of a compiled step; the shield of ``evaluate`` tests 65 moves per blocked
            world, eagerly, which early in a run takes minutes per validation); None: a contact
            ends the episode. Such a validation also counts ``alone_success_rate``, the episodes that
            succeed with no move blocked: each plays exactly as with contacts ending the episode
            (the policy's own success, ``evaluate --planner policy``), and the best checkpoint is
            the one best by it. With the default observations the two counts agree: a blocked
            deterministic episode stands in the same state and asks for the same move for good.
            They can differ with the ``full`` set, which sees the time and the last action.
    """

    def __init__(
        self, task: str, overrides: dict, episodes: int, device: str, compile: bool = False, block_contacts: float | None = None
    ):
        self.task, self.overrides, self.episodes, self.device = task, dict(overrides), episodes, device
        self.compile, self.block_contacts = compile, block_contacts
        self.best_success = -1.0
        self._env = None

    @torch.inference_mode()
    def run(self, actor, agents: tuple[str, ...]) -> dict:
        """The policy's summary on the validation scenes (success, collision and timeout rates, …)."""
        if self._env is None:
            self._env = multipick.make_vec_env(
                self.task, num_envs=self.episodes, seed=VALIDATION_SEED_BASE, device=self.device, compile=self.compile,
                **self.overrides,
            )  # fmt: skip
            self._env.autoreset = False
            self._env.block_contacts(self.block_contacts)
        else:
            self._env.reset(seed=VALIDATION_SEED_BASE)  # world i's first episode again, as when it was built
        results = run_episodes(self._env, lambda obs: deterministic_actions(actor, agents, obs))
        summary = results.summary(agents)
        if self.block_contacts is not None:  # an episode that never blocked a move played as it would alone
            episodes = results.stats[agents[0]]
            alone = episodes["success"].bool() & (episodes["blocked_moves"] == 0)
            summary["alone_success_rate"] = alone.double().mean().item()
        return summary

    @property
    def criterion(self) -> str:
        """The figure the best checkpoint is chosen by: the policy's own success where moves are blocked."""
        return "success_rate" if self.block_contacts is None else "alone_success_rate"

    def improved(self, summary: dict) -> bool:
        """Whether ``summary`` beats every earlier validation (by :attr:`criterion`); remembers it if so."""
        if summary[self.criterion] > self.best_success:
            self.best_success = summary[self.criterion]
            return True
        return False
