"""rsl-rl's rollout storage with mini-batches gathered by ``index_select``.

rsl-rl draws each PPO mini-batch with advanced indexing (``rows[batch_idx]``). On the CPU that
takes 5–7× longer than ``index_select`` on the same rows, and it was a fifth of every update of
``dual``. This storage yields exactly the same mini-batches, in the same order from the same
random permutation, gathered with ``index_select``.
"""

from __future__ import annotations

from collections.abc import Generator

import torch
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict


class RowGatherStorage(RolloutStorage):
    """A :class:`RolloutStorage` whose feed-forward mini-batches are gathered row by row with ``index_select``."""

    @classmethod
    def sharing(cls, storage: RolloutStorage) -> RowGatherStorage:
        """The same storage (its buffers shared, nothing copied) with this class's mini-batch gathering."""
        adopted = cls.__new__(cls)
        vars(adopted).update(vars(storage))
        return adopted

    def mini_batch_generator(self, num_mini_batches: int, num_epochs: int = 8) -> Generator[RolloutStorage.Batch, None, None]:
        """Shuffled flat mini-batches for feed-forward updates, as rsl-rl's, without advanced indexing."""
        if self.training_type != "rl":
            raise ValueError("This function is only available for reinforcement learning training.")
        batch_size = self.num_envs * self.num_transitions_per_env
        if not 1 <= num_mini_batches <= batch_size:
            raise ValueError("num_mini_batches must be between 1 and the rollout batch size.")
        indices = torch.randperm(batch_size, requires_grad=False, device=self.device)

        # Transitions flattened to rows: (steps * rows, …) views of the buffers
        observations = self.observations.flatten(0, 1)
        actions = self.actions.flatten(0, 1)
        values = self.values.flatten(0, 1)
        returns = self.returns.flatten(0, 1)
        old_actions_log_prob = self.actions_log_prob.flatten(0, 1)
        advantages = self.advantages.flatten(0, 1)
        old_distribution_params = tuple(p.flatten(0, 1) for p in self.distribution_params)

        for _ in range(num_epochs):
            for i in range(num_mini_batches):
                batch_idx = indices[i * batch_size // num_mini_batches : (i + 1) * batch_size // num_mini_batches]
                yield RolloutStorage.Batch(
                    observations=gather_rows(observations, batch_idx),
                    actions=actions.index_select(0, batch_idx),
                    values=values.index_select(0, batch_idx),
                    advantages=advantages.index_select(0, batch_idx),
                    returns=returns.index_select(0, batch_idx),
                    old_actions_log_prob=old_actions_log_prob.index_select(0, batch_idx),
                    old_distribution_params=tuple(p.index_select(0, batch_idx) for p in old_distribution_params),
                )


def gather_rows(observations: TensorDict, rows: torch.Tensor) -> TensorDict:
    """``observations[rows]`` for a one-dimensional batch of observation groups, by ``index_select``."""
    return observations.apply(lambda group: group.index_select(0, rows), batch_size=[rows.shape[0]])
