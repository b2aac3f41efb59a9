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


def test_a_blocking_validation_counts_the_episodes_that_succeed_without_a_blocked_move(monkeypatch):
    from multipick.env import episodes as episode_module
    from multipick.training import validation as validation_module

    stats = {
        agent: {"success": torch.tensor([1.0, 1.0, 0.0, 1.0]), "collided": torch.zeros(4),
                "blocked_moves": torch.tensor([0.0, 2.0, 5.0, 0.0]), "steps": torch.full((4,), 9.0),
                "path_length": torch.ones(4), "bunches_placed": torch.zeros(4),
                **{term: torch.zeros(4) for term in ("goal", "obstacle", "time", "collision", "team")}}
        for agent in ("picker", "collector")
    }  # fmt: skip
    played = episode_module.EpisodeResults(stats, [], 0.0, 9)
    monkeypatch.setattr(validation_module, "run_episodes", lambda env, act: played)
    blocking = Validation("dual", {"max_steps": 9}, episodes=4, device="cpu", block_contacts=-1.0)
    summary = blocking.run(None, ("picker", "collector"))
    assert summary["success_rate"] == 0.75 and summary["alone_success_rate"] == 0.5
    assert blocking.criterion == "alone_success_rate" and blocking.improved(summary) and blocking.best_success == 0.5
    assert not blocking.improved({**summary, "success_rate": 1.0})  # the shielded success does not decide
    plain = Validation("dual", {"max_steps": 9}, episodes=4, device="cpu")
    assert "alone_success_rate" not in plain.run(None, ("picker", "collector")) and plain.criterion == "success_rate"
