"""The bound on the policy's action noise: a largest standard deviation, constant or annealed.

rsl-rl's Gaussian clamps its learned log-std into a range when it builds the distribution. A clamp
alone passes no gradient once the parameter is past the bound, so a standard deviation pushed up to
the bound stays there for the rest of the run. Here the parameter itself is also projected back
inside the bound before every iteration: the noise can always come down again. The bound may
anneal linearly from ``max_std`` to ``final_std`` over the run's first ``decay_iterations``
iterations, counted like the run's iterations (a resumed run continues the schedule), so every
worker applies the same bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass
class ActionNoiseBound:
    """The largest standard deviation of the Gaussian actions at every iteration."""

    max_std: float
    """Bound at iteration 0."""
    final_std: float | None = None
    """Bound after ``decay_iterations`` iterations; None keeps ``max_std``."""
    decay_iterations: int = 1
    """Iterations over which the bound goes linearly from ``max_std`` to ``final_std``."""

    def at(self, iteration: int) -> float:
        """The bound at ``iteration`` (iterations done so far in the run)."""
        if self.final_std is None:
            return self.max_std
        share = min(max(iteration / self.decay_iterations, 0.0), 1.0)
        return self.max_std + share * (self.final_std - self.max_std)

    def apply(self, distribution, iteration: int) -> float:
        """Sets the bound of rsl-rl's Gaussian ``distribution`` for ``iteration`` and projects its
        learned std into it; returns the bound. A std computed per state by the actor
        (``HeteroscedasticGaussianDistribution``, ``StateGaussianDistribution``) is bounded when the
        distribution is built, clamped or softly; there is no parameter to project.

        Raises:
            ValueError: for a distribution without a Gaussian std (a ``std_type``), such as the Beta.
        """
        std_type = getattr(distribution, "std_type", None)
        if std_type not in ("log", "scalar"):
            raise ValueError(f"{type(distribution).__name__} has no learned std to bound; allowed: rsl-rl's Gaussian distributions")
        bound = self.at(iteration)
        distribution.std_range[1] = bound
        distribution.log_std_range[1] = math.log(bound)
        with torch.no_grad():
            if hasattr(distribution, "log_std_param") and std_type == "log":
                distribution.log_std_param.clamp_(max=math.log(bound))
            elif hasattr(distribution, "std_param"):
                distribution.std_param.clamp_(max=bound)
        return bound
