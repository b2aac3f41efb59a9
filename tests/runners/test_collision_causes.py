"""``evaluate``'s collision causes: what each episode that ended in a collision touched."""

import torch

import multipick
from multipick.env.episodes import run_episodes
from runners.comparison import CollisionCauses


def test_causes_count_each_crashed_episode_under_what_it_touched():
    env = multipick.make_vec_env("dual", num_envs=3, seed=4, num_obstacles=1, min_obstacles=1, max_steps=5)
    env.autoreset = False
    o = env.world.obstacles
    o.present[:, 0], o.flexible[:, 0] = True, False
    o.rotation[:, 0] = torch.eye(3)
    o.half_extents[:, 0] = torch.tensor([0.02, 0.02, 0.05])
    o.centre[:, 0] = torch.tensor([0.0, 0.0, -5.0])  # out of reach: worlds 1 and 2 time out
    o.centre[0, 0] = env.world.tool_point[0, 0]  # world 0: a post through the picker's cutter
    causes = CollisionCauses()
    results = run_episodes(env, lambda obs: {agent: torch.zeros(3, 4) for agent in env.agents}, on_step=causes)
    assert results.outcomes() == ["collision", "timeout", "timeout"]
    assert causes.counts == {"picker–obstacle": 1}
    assert causes.shares(3) == {"picker–obstacle": 1 / 3}
