"""Scenes drawn ahead give the very scenes drawn on demand, whatever the order of resets."""

import torch

import multipick
from multipick.world.random import stream_keys
from multipick.world.world import World


def _scene(world: World) -> list[torch.Tensor]:
    o = world.obstacles
    return [
        world.stem_point, world.hold_point, world.bunch_cell, world.goal_q, o.centre, o.rotation, o.half_extents,
        o.flexible, o.present, world.obstacle_support, world.episode_start_q, world.q, world.link_capsules,
        world.obstacle_gap, world.closest_param, world.bunch_gap, world.rigid_contact, world.carrying, world.episode,
    ]  # fmt: skip


def _pair(task: str, num_envs: int, chunk: int) -> tuple[World, World]:
    worlds = []
    for _ in range(2):
        world = multipick.make_vec_env(task, num_envs=num_envs, seed=11).world
        world.draw_chunk = chunk
        worlds.append(world)
    return worlds[0], worlds[1]


def _assert_same(on_demand: World, ahead: World) -> None:
    for a, b in zip(_scene(on_demand), _scene(ahead)):
        assert torch.equal(a, b)


def test_resets_drawn_ahead_equal_resets_drawn_on_demand():
    on_demand, ahead = _pair("dual", num_envs=10, chunk=4)
    used = []
    ready = ahead.next_scenes.ready
    ahead.next_scenes.ready = lambda *args: used.append(int(ready(*args).sum())) or ready(*args)
    generator = torch.Generator().manual_seed(0)
    for _ in range(12):
        # A few worlds at a time, sometimes the same world twice in a row
        ids = torch.randperm(10, generator=generator)[: int(torch.randint(1, 5, (1,), generator=generator))]
        on_demand.reset_idx(ids)
        ahead.reset_idx(ids, draw_ahead=True)
        _assert_same(on_demand, ahead)
    assert sum(used) > 0  # scenes drawn ahead were used


def test_scenes_drawn_ahead_are_not_used_after_a_reseed_or_a_reset_on_demand():
    on_demand, ahead = _pair("pick", num_envs=8, chunk=4)
    every = torch.arange(8)
    for world in (on_demand, ahead):
        world.reset_idx(every, draw_ahead=world is ahead)  # draws every world's next scene ahead
    _assert_same(on_demand, ahead)
    # New seeds make the scenes held for the old streams stale
    seeds, episodes = torch.arange(100, 108), torch.tensor([0, 3, 1, 0, 2, 0, 5, 1])
    for world in (on_demand, ahead):
        world.reseed(every, seeds, episodes)
        world.reset_idx(every[:3], draw_ahead=world is ahead)
    _assert_same(on_demand, ahead)
    # A reset on demand moves a world past the scene held for it
    ahead.reset_idx(every[3:5])
    on_demand.reset_idx(every[3:5])
    for world in (on_demand, ahead):
        world.reset_idx(every[3:6], draw_ahead=world is ahead)
    _assert_same(on_demand, ahead)


def test_training_resets_draw_ahead_and_keep_the_scenes_of_the_seeded_streams():
    env = multipick.make_vec_env("dual", num_envs=16, seed=5)
    env.world.draw_chunk = 4
    generator = torch.Generator().manual_seed(1)
    for _ in range(30):
        env.step({agent: torch.rand(16, env.action_dim, generator=generator) * 2 - 1 for agent in env.agents})
    assert (env.world.next_scenes.key >= 0).any()
    env.world.draw_next_scenes()
    assert env.world.next_scenes.waiting(stream_keys(env.world.world_seed, env.world.episode)).numel() == 0
    # Each world holds the scene of its stream's latest episode, as a world drawn on demand would
    replay = multipick.make_vec_env("dual", num_envs=16, seed=5).world
    replay.reseed(torch.arange(16), replay.world_seed.clone(), env.world.episode - 1)
    replay.reset_idx(torch.arange(16))
    assert torch.equal(replay.stem_point, env.world.stem_point)
    assert torch.equal(replay.obstacles.centre, env.world.obstacles.centre)
