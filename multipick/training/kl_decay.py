"""The target KL of PPO's adaptive learning rate, constant or annealed.

rsl-rl's adaptive schedule moves the learning rate after every mini-batch so that the KL between
the rollout's policy and the updated one stays near ``desired_kl``. A constant target keeps the
steps as large late in a run as early on, when the policy is still far from good. Here the target
may fall linearly from ``desired_kl`` to ``final_desired_kl`` over the run's first
``decay_iterations`` iterations, the learning rate following it down, as CleanRL anneals its
learning rate. The schedule is counted in the run's iterations, so a resumed run goes on with it
and every worker applies the same target.
"""

from __future__ import annotations

from dataclasses import dataclass

from multipick.configuration import check_range


@dataclass
class KlDecay:
    """The target KL of the adaptive learning rate at every iteration."""

    start: float
    """Target at iteration 0 (``desired_kl``)."""
    final: float
    """Target after ``iterations`` iterations (``final_desired_kl``)."""
    iterations: int
    """Iterations over which the target goes linearly from ``start`` to ``final``; it stays at ``final`` after."""

    def __post_init__(self):
        check_range("final_desired_kl", self.final, 0.0, self.start, open_low=True)
        check_range("kl_decay_iterations", self.iterations, 1)

    def at(self, iteration: int) -> float:
        """The target at ``iteration`` (iterations done so far in the run)."""
        done = min(max(iteration / self.iterations, 0.0), 1.0)
        return self.start * (1.0 - done) + self.final * done
