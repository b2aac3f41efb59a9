"""Observation normalisation for training: rsl-rl's empirical normaliser with cheaper CPU arithmetic."""

from __future__ import annotations

import torch
import torch.distributed as dist
from rsl_rl.modules import EmpiricalNormalization

from multipick.compiling import compiled


class FusedNormalization(EmpiricalNormalization):
    """rsl-rl's ``EmpiricalNormalization`` that normalises with one temporary instead of two and learns
    its statistics from the sums of the batch and of its squares around its first row, instead of
    ``torch.var``.

    The buffers, the state dict and the running-statistics rule are rsl-rl's, so checkpoints load in
    either class. Only the arithmetic is cheaper: on a 131,072 × 264 rollout ``torch.var`` over the
    rows costs ~170 ms on two CPU cores, a mean and then the mean square around it ~70–100 ms, and
    the two sums ~30 ms once :meth:`compile_moments` has fused them into one pass (shifted by a row
    of the batch, they are as precise as the two passes). The normalised mini-batch is ``x - mean``
    scaled in place by ``1 / (std + eps)``, ~25 % cheaper than a subtraction and a division that
    each allocate.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._moments = batch_moments

    def compile_moments(self) -> None:
        """Learns the statistics through one compiled kernel (:func:`compiled`, per batch shape)."""
        self._moments = compiled(batch_moments, self._mean.device)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(x - mean) / (std + eps)`` for a batch ``(N, D)``."""
        return (x - self._mean).mul_(1.0 / (self._std + self.eps))

    @torch.jit.unused
    def update(self, x: torch.Tensor) -> None:
        """Folds the batch ``x`` ``(N, D)`` into the running mean and variance (all workers' batches
        together in a distributed run, as rsl-rl does)."""
        if not self.training:
            return
        if self.until is not None and self.count >= self.until:
            return

        # Batch mean and variance (see batch_moments)
        count_x = torch.tensor(x.shape[0], dtype=self.count.dtype, device=self.count.device)
        mean_x, var_x = self._moments(x)  # (1, D) each

        # Every worker's batch: the global mean, then the local variances combined around it
        if dist.is_initialized():
            local_mean_x = mean_x
            dist.all_reduce(count_x)
            mean_sum_x = mean_x * x.shape[0]
            dist.all_reduce(mean_sum_x)
            mean_x = mean_sum_x / count_x
            var_sum_x = x.shape[0] * (var_x + (local_mean_x - mean_x).square())
            dist.all_reduce(var_sum_x)
            var_x = var_sum_x / count_x

        # Running statistics, rsl-rl's rule
        self.count += count_x
        rate = count_x / self.count
        delta_mean = mean_x - self._mean
        self._mean += rate * delta_mean
        self._var += rate * (var_x - self._var + delta_mean * (mean_x - self._mean))
        self._std = torch.sqrt(self._var)


def batch_moments(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and (biased) variance over the rows of ``x`` ``(N, D)``, each ``(1, D)``.

    From the sums of ``d = x - x[0]`` and of ``d²``: shifted by one of its own rows, the data's
    offset cancels before squaring (``E[d²] - E[d]²`` loses nothing to a large mean), and both sums
    read ``x`` once, in one fused pass when compiled.
    """
    shift = x[:1]  # (1, D)
    d = x - shift
    mean_d = d.sum(dim=0, keepdim=True) / x.shape[0]
    var = ((d * d).sum(dim=0, keepdim=True) / x.shape[0] - mean_d.square()).clamp_min(0.0)
    return shift + mean_d, var
