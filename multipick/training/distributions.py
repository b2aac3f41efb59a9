"""A Gaussian action distribution whose standard deviation the actor computes per state, bounded softly.

rsl-rl's ``HeteroscedasticGaussianDistribution`` clamps the actor's log-std into its range. A
clamp passes no gradient past the bound, and nothing brings an output back from there: in a
``dual`` run that bounded the noise at 1 the actor's std sat at the bound in every state within a
few hundred iterations. Here the log-std is a smooth minimum of the actor's output and the bound,
``log σ = log σ_max − softplus(log σ_max − raw)``, so it never passes the bound and its gradient
never vanishes. ``ActionNoiseBound`` moves the bound (``log_std_range[1]``) as it does rsl-rl's.
"""

from __future__ import annotations

import math

import torch
from rsl_rl.modules.distribution import HeteroscedasticGaussianDistribution
from torch.distributions import Normal
from torch.nn import functional


class StateGaussianDistribution(HeteroscedasticGaussianDistribution):
    """A Gaussian with a per-state std from the actor's second output slice, softly bounded above.

    Args:
        output_dim: Number of actions.
        init_std: Standard deviation at the start, in every state; at most 0.9 of the bound, since
            the soft bound reaches the bound itself only for an infinite output.
        std_range: ``(min, max)`` standard deviation: a hard floor and the soft bound.
        std_type: Only ``"log"``: the actor outputs an unbounded log-std.
    """

    def __init__(
        self, output_dim: int, init_std: float = 1.0, std_range: tuple[float, float] = (1e-6, 1e6), std_type: str = "log"
    ) -> None:
        if std_type != "log":
            raise ValueError(f"std_type={std_type!r} is not allowed; allowed: 'log' (the soft bound works on the log-std)")
        super().__init__(output_dim, init_std, std_range, std_type)

    def log_std_of(self, raw: torch.Tensor) -> torch.Tensor:
        """The log-std for the actor's raw output ``raw`` ``(..., actions)``: under the bound, above the floor."""
        log_max = self.log_std_range[1]
        return (log_max - functional.softplus(log_max - raw)).clamp(min=self.log_std_range[0])

    def update(self, mlp_output: torch.Tensor) -> None:
        """Builds the distribution from the actor's output ``(..., mean | raw log-std, actions)``."""
        mean, raw = torch.unbind(mlp_output, dim=-2)
        self._distribution = Normal(mean, self.log_std_of(raw).exp())

    def init_mlp_weights(self, mlp: torch.nn.Module) -> None:
        """Zero weights for the std outputs and the bias that gives ``init_std`` (at most 0.9 of the bound)."""
        log_max = self.log_std_range[1]
        gap = max(log_max - math.log(self.init_std), math.log(1 / 0.9))  # softplus(log_max − raw) at the start
        raw = log_max - math.log(math.expm1(gap))
        torch.nn.init.zeros_(mlp[-2].weight[self.output_dim :])  # type: ignore[index]
        torch.nn.init.constant_(mlp[-2].bias[self.output_dim :], raw)  # type: ignore[index]
