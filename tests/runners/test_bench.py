"""The batched bench's random actions: fresh every step, as the PettingZoo loop draws its own."""

import torch

import multipick
from runners.bench import random_action_source


def test_every_step_gets_fresh_uniform_actions_from_a_seeded_stream():
    env = multipick.make_vec_env("dual", num_envs=5, seed=0)
    draw = random_action_source(env)
    first, second = draw(), draw()
    assert set(first) == set(env.agents)
    for agent in env.agents:
        assert first[agent].shape == (5, env.action_dim)
        assert first[agent].device == env.device
        assert bool((first[agent].abs() <= 1).all())
        assert not torch.equal(first[agent], second[agent])  # not a pool played in turn
    again = random_action_source(env)()
    assert all(torch.equal(first[agent], again[agent]) for agent in env.agents)
