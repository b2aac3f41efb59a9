"""Training episodes of ``dual`` that start right after an earlier cut (``VecEnv.start_mid_task``)."""

import pytest
import torch

import multipick
from multipick.env.observations import PHASES


def _env(num_envs=32, seed=3, share=1.0, **overrides):
    env = multipick.make_vec_env("dual", num_envs=num_envs, seed=seed, compile=False, **overrides)
    env.start_mid_task(share)
    env.reset()
    return env


def test_a_mid_task_start_is_the_state_just_after_an_earlier_cut():
    env = _env()
    world, task = env.world, env.task
    cut = task.bunches_cut  # (B,)
    assert set(cut.tolist()) == {1, 2}  # some episodes start after the first cut, some after the second
    assert torch.equal(task.bunches_placed, cut - 1) and torch.equal(task.carried_bunch, cut - 1)
    assert bool(world.carrying.all())
    rows = torch.arange(env.num_envs)
    stems, holds = world.stem_point[rows, cut - 1], world.hold_point[rows, cut - 1]
    assert torch.allclose(world.tool_point[:, 0], stems, atol=1e-4) and torch.allclose(world.tool_point[:, 1], holds, atol=1e-4)
    assert not any(bool(touched.any()) for touched in world.contact_kinds().values())  # the cut's poses touch nothing
    assert {tuple(PHASES[p] for p in row) for row in task.phase(world).tolist()} == {("reach", "carry")}
    targets = env.targets
    assert torch.equal(targets[:, 0], world.stem_point[rows, cut])  # the picker on to the next stem
    assert torch.equal(targets[:, 1], world.cell_point[world.bunch_cell[rows, cut - 1]])  # the bunch to its cell
    assert torch.allclose(env.start_distance, (targets - world.tool_point).norm(dim=-1))  # D_s0 from there


def test_the_share_is_drawn_per_world_from_its_scene_stream():
    half = _env(num_envs=64, share=0.5)
    moved = half.task.bunches_cut > 0
    assert 16 < int(moved.sum()) < 48
    assert torch.equal(half.task.bunches_placed[~moved], torch.zeros(int((~moved).sum()), dtype=torch.int64))
    again = _env(num_envs=16, share=0.5)  # world i's choice does not depend on the batch around it
    assert torch.equal(again.task.bunches_cut, half.task.bunches_cut[:16])
    assert bool((_env(share=0.0).task.bunches_cut == 0).all())  # off: every episode from the start pose


def test_a_mid_task_episode_succeeds_once_the_bunches_left_are_placed():
    env = _env(num_envs=1, num_obstacles=0, min_obstacles=0)
    world, task = env.world, env.task
    first, drawn = int(task.bunches_cut[0]), int(world.episode[0])
    one = torch.arange(1)

    def still():
        return env.step({agent: torch.zeros(1, 4) for agent in env.agents})

    def place(picker, collector):
        world.place_arms(one, torch.stack((picker, collector)).unsqueeze(0))

    place(world.q[0, 0], world.cell_q[world.bunch_cell[0, first - 1]])  # the held bunch into its cell
    _, _, terms, _, infos = still()
    assert task.bunches_placed[0] == first and not world.carrying[0]
    for bunch in range(first, 3):
        place(world.goal_q[0, bunch, 0], world.goal_q[0, bunch, 1])  # the next cut
        still()
        place(world.q[0, 0], world.cell_q[world.bunch_cell[0, bunch]])
        _, _, terms, _, infos = still()
    episode = infos["collector"]["episode"]
    assert terms["picker"][0] and episode["success"][0] and episode["bunches_placed"][0] == 3
    assert world.episode[0] == drawn + 1  # the world reset itself into its next scene


def test_mid_task_starts_need_both_arms_and_a_share_in_range():
    env = multipick.make_vec_env("pick", num_envs=2, seed=0, compile=False)
    with pytest.raises(ValueError, match=r"mid_task_starts=0.5 needs a picker, a collector and two bunches or more"):
        env.start_mid_task(0.5)
    env.start_mid_task(0.0)  # off is always allowed
    dual = multipick.make_vec_env("dual", num_envs=2, seed=0, compile=False)
    with pytest.raises(ValueError, match=r"mid_task_starts=1.5 is out of range"):
        dual.start_mid_task(1.5)
