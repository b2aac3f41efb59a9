"""``evaluate``'s breakdowns: what each episode that ended in a collision touched, and the outcomes
grouped by the scene's obstacles and by the bunches placed and cut."""

import torch

import multipick
from multipick.env.episodes import run_episodes
from runners.comparison import (
    CollisionCauses,
    collisions_by_stage,
    outcome_lines,
    outcomes_by,
)


def post_scenes(worlds: int):
    """``dual`` worlds of five steps with one rigid post, out of reach until a test moves it."""
    env = multipick.make_vec_env("dual", num_envs=worlds, seed=4, num_obstacles=1, min_obstacles=1, max_steps=5)
    env.autoreset = False
    o = env.world.obstacles
    o.present[:, 0], o.flexible[:, 0] = True, False
    o.rotation[:, 0] = torch.eye(3)
    o.half_extents[:, 0] = torch.tensor([0.02, 0.02, 0.05])
    o.centre[:, 0] = torch.tensor([0.0, 0.0, -5.0])
    return env


def held_still(env):
    """The episodes of ``env`` with both arms still, and what the crashed ones touched."""
    causes = CollisionCauses()
    still = {agent: torch.zeros(env.num_envs, 4) for agent in env.agents}
    return run_episodes(env, lambda obs: still, on_step=causes), causes


def test_causes_count_each_crashed_episode_under_what_it_touched():
    env = post_scenes(3)
    env.world.obstacles.centre[0, 0] = env.world.tool_point[0, 0]  # world 0: a post through the picker's cutter
    results, causes = held_still(env)
    assert results.outcomes() == ["collision", "timeout", "timeout"]
    assert causes.counts == {"picker–obstacle": 1}
    assert causes.shares(3) == {"picker–obstacle": 1 / 3}
    assert causes.phases == {"picker reach": 1}  # on its way to the first stem, nothing cut yet
    assert causes.phase_shares(3) == {"picker reach": 1 / 3}


def test_phases_count_each_touching_arm_once_in_the_phase_it_was_in():
    env = post_scenes(2)
    env.world.obstacles.centre[1, 0] = env.world.tool_point[1, 1]  # world 1: a post through the collector's gripper
    env.world.hold_point[1, 0] = env.world.tool_point[1, 1]  # which stands at its first hold point
    results, causes = held_still(env)
    assert results.outcomes() == ["timeout", "collision"]
    assert causes.counts == {"collector–obstacle": 1}
    assert causes.phases == {"collector hold": 1}


def test_outcomes_group_by_one_integer_per_episode_and_print_the_failures():
    outcomes = ["success", "collision", "success", "timeout", "success"]
    by_obstacles = outcomes_by(torch.tensor([3, 5, 5, 3, 6]), outcomes)
    assert list(by_obstacles) == [3, 5, 6]
    assert by_obstacles[3] == {"episodes": 2, "success": 1, "collision": 0, "timeout": 1}
    assert by_obstacles[5] == {"episodes": 2, "success": 1, "collision": 1, "timeout": 0}
    by_placed = outcomes_by(torch.tensor([3, 1, 3, 2, 3]), outcomes)
    lines = outcome_lines({"by_obstacles": by_obstacles, "by_bunches_placed": by_placed})
    assert lines == [
        "  success by obstacles in the scene: 3: 50.0% of 2, 5: 50.0% of 2, 6: 100.0% of 1",
        "  failed episodes by bunches placed before the end: 1: 1 collided, 0 timed out; 2: 0 collided, 1 timed out",
    ]
    assert outcome_lines({}) == []


def test_collisions_count_by_the_bunches_cut_over_the_episodes_that_got_that_far():
    outcomes = ["success", "collision", "collision", "timeout", "success", "collision"]
    by_cut = outcomes_by(torch.tensor([3, 0, 2, 2, 3, 2]), outcomes)
    assert collisions_by_stage(by_cut) == {0: (1, 6), 2: (2, 5), 3: (0, 2)}
    lines = outcome_lines({"by_bunches_cut": by_cut})
    assert lines == ["  collisions by bunches cut so far (of the episodes that cut as many): 0: 16.7% of 6, 2: 40.0% of 5, 3: 0.0% of 2"]
    assert outcome_lines({"by_bunches_cut": outcomes_by(torch.tensor([3, 2]), ["success", "timeout"])}) == []  # no collision
