"""rsl-rl's PPO with each mini-batch's losses computed by one compiled kernel.

rsl-rl's ``PPO.update`` builds the losses of a mini-batch from three or four dozen small eager
operations on ``(rows, actions)`` tensors (the distribution's log-probabilities and entropy, the
clipped surrogate, the clipped value loss), each with its own backward step. :class:`MultipickPPO`
runs the same arithmetic, through the actor's own distribution, in one compiled function forward
and back: a ``dual`` update of 512 worlds took 156 against 179 ms (medians of ten, alternating in
one process on two CPU cores). The update is otherwise rsl-rl's, step for step: the same
mini-batches, the adaptive learning rate from the same KL, the gradients averaged over the workers,
clipped and stepped the same way. Only the sample of actions that rsl-rl's update draws and never
uses is not drawn, so the random numbers of later draws differ from an rsl-rl run's.
"""

from __future__ import annotations

import torch
from rsl_rl.algorithms import PPO
from torch import nn

from multipick.compiling import compiled


class MultipickPPO(PPO):
    """rsl-rl's :class:`PPO` whose feed-forward update computes each mini-batch's losses in one
    function, compiled by :meth:`compile_losses`.

    Recurrent models, models without ``network_output`` (see ``MultipickMLPModel``), symmetry and
    random network distillation take rsl-rl's own update.
    """

    _losses = None

    def compile_losses(self) -> None:
        """Computes each mini-batch's losses through one compiled kernel (:func:`compiled`, per mini-batch shape)."""
        self._losses = compiled(ppo_losses, self.device)

    def feed_forward(self) -> bool:
        """Whether this class's update applies (else rsl-rl's own runs)."""
        plain = not (self.actor.is_recurrent or self.critic.is_recurrent or self.rnd or self.symmetry)
        return plain and hasattr(self.actor, "network_output")

    def update(self) -> dict[str, float]:
        """Runs the optimisation epochs over the stored rollout; the mean losses, as rsl-rl's."""
        if not self.feed_forward():
            return super().update()
        losses_of = self._losses or ppo_losses
        mean_value_loss = mean_surrogate_loss = mean_entropy = 0.0
        for batch in self.storage.mini_batch_generator(self.num_mini_batches, self.num_learning_epochs):
            if self.normalize_advantage_per_mini_batch and batch.advantages.numel() > 1:
                with torch.no_grad():
                    batch.advantages = (batch.advantages - batch.advantages.mean()) / (batch.advantages.std() + 1e-8)

            # The networks' passes (in bfloat16 under mixed precision), then the losses in float32
            with torch.amp.autocast(
                device_type=torch.device(self.device).type, enabled=self.use_mixed_precision, dtype=torch.bfloat16
            ):
                output = self.actor.network_output(batch.observations)  # (rows, distribution inputs) float32
                values = self.critic(batch.observations)  # (rows, 1)
            self.actor.distribution.update(output)  # eager: the compiled losses never meet its bounds, which may anneal
            loss, surrogate_loss, value_loss, entropy, params = losses_of(
                self.actor.distribution, batch.actions, batch.old_actions_log_prob, batch.advantages,
                values, batch.values, batch.returns, self.clip_param, self.value_loss_coef, self.entropy_coef,
                self.use_clipped_value_loss,
            )  # fmt: skip

            # The adaptive learning rate, from KL(old || new) as rsl-rl computes it
            if self.desired_kl is not None and self.schedule == "adaptive":
                with torch.inference_mode():
                    kl_mean = self.actor.distribution.kl_divergence(batch.old_distribution_params, params).mean()
                    self._adapt_learning_rate(kl_mean)

            # Gradients, averaged over the workers, clipped, stepped
            self.optimizer.zero_grad()
            loss.backward()
            if self.is_multi_gpu:
                self.reduce_parameters()
            nn.utils.clip_grad_norm_(self.actor.parameters(), self.max_grad_norm)
            nn.utils.clip_grad_norm_(self.critic.parameters(), self.max_grad_norm)
            self.optimizer.step()

            mean_value_loss += value_loss.item()
            mean_surrogate_loss += surrogate_loss.item()
            mean_entropy += entropy.item()

        # The normalisers learn from the whole rollout
        obs = self.storage.observations.flatten(0, 1)
        self.actor.update_normalization(obs)
        self.critic.update_normalization(obs)

        num_updates = self.num_learning_epochs * self.num_mini_batches
        self.storage.clear()
        return {
            "value": mean_value_loss / num_updates,
            "surrogate": mean_surrogate_loss / num_updates,
            "entropy": mean_entropy / num_updates,
        }

    def _adapt_learning_rate(self, kl_mean: torch.Tensor) -> None:
        """rsl-rl's adaptive schedule: the learning rate down by 1.5 above twice the target KL, up below half of it."""
        if self.is_multi_gpu:
            torch.distributed.all_reduce(kl_mean, op=torch.distributed.ReduceOp.SUM)
            kl_mean /= self.gpu_world_size
        if self.gpu_global_rank == 0:
            if kl_mean > self.desired_kl * 2.0:
                self.learning_rate = max(1e-5, self.learning_rate / 1.5)
            elif kl_mean < self.desired_kl / 2.0 and kl_mean > 0.0:
                self.learning_rate = min(1e-2, self.learning_rate * 1.5)
        if self.is_multi_gpu:
            lr_tensor = torch.tensor(self.learning_rate, device=self.device)
            torch.distributed.broadcast(lr_tensor, src=0)
            self.learning_rate = lr_tensor.item()
        for param_group in self.optimizer.param_groups:
            param_group["lr"] = self.learning_rate


def ppo_losses(
    distribution: nn.Module,
    actions: torch.Tensor,
    old_log_prob: torch.Tensor,
    advantages: torch.Tensor,
    values: torch.Tensor,
    old_values: torch.Tensor,
    returns: torch.Tensor,
    clip_param: float,
    value_loss_coef: float,
    entropy_coef: float,
    clipped_value_loss: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, tuple[torch.Tensor, ...]]:
    """PPO's losses of one mini-batch, term for term those of rsl-rl's ``PPO.update``.

    Args:
        distribution: The actor's rsl-rl distribution module, updated from the mini-batch's actor
            output (outside: its bounds are Python numbers, which a compiled kernel would be
            compiled again for whenever they move).
        actions, old_log_prob, advantages, old_values, returns: The mini-batch's rollout rows,
            ``(rows, actions)`` and ``(rows, 1)``.
        values: The critic's values now, ``(rows, 1)``.

    Returns:
        The loss to step, the surrogate loss, the value loss, the mean entropy and the
        distribution's parameters (for the KL against the rollout's).
    """
    log_prob = distribution.log_prob(actions)  # (rows,)
    entropy = distribution.entropy  # (rows,)

    # Clipped surrogate
    ratio = torch.exp(log_prob - old_log_prob.squeeze(-1))
    surrogate = -advantages.squeeze(-1) * ratio
    surrogate_clipped = -advantages.squeeze(-1) * torch.clamp(ratio, 1.0 - clip_param, 1.0 + clip_param)
    surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()

    # Value loss, clipped around the rollout's values
    if clipped_value_loss:
        value_clipped = old_values + (values - old_values).clamp(-clip_param, clip_param)
        value_loss = torch.max((values - returns).pow(2), (value_clipped - returns).pow(2)).mean()
    else:
        value_loss = (returns - values).pow(2).mean()

    entropy_mean = entropy.mean()
    loss = surrogate_loss + value_loss_coef * value_loss - entropy_coef * entropy_mean
    params = tuple(p.detach() for p in distribution.params)
    return loss, surrogate_loss, value_loss, entropy_mean, params
