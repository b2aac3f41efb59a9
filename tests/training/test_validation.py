"""Validation at checkpoints: the same held-out scenes every time, on worlds built once."""

import torch

from multipick.training.validation import Validation


class SeededPolicy:
    """A fixed random linear policy on the observations (an rsl-rl actor's call signature)."""

    def __init__(self, obs_dim: int, action_dim: int):
        generator = torch.Generator().manual_seed(3)
        self.weight = torch.randn(obs_dim, action_dim, generator=generator) * 0.3

    def __call__(self, observations):
        return torch.tanh(observations["policy"] @ self.weight)


def test_repeated_validation_replays_the_same_scenes_as_fresh_worlds():
    reused = Validation("dual", {"max_steps": 40}, episodes=6, device="cpu")
    first = reused.run(lambda obs: torch.zeros(obs["policy"].shape[0], 4), ("picker", "collector"))
    env = reused._env
    policy = SeededPolicy(env.observation_dim, env.action_dim)
    again = reused.run(policy, ("picker", "collector"))
    assert reused._env is env  # built once
    fresh = Validation("dual", {"max_steps": 40}, episodes=6, device="cpu").run(policy, ("picker", "collector"))
    for summary in (first, again, fresh):
        summary.pop("decision_ms_per_step")  # wall time
    assert again == fresh
    assert first != again  # the policies differ, and so do their episodes
