"""The batched world: scene sampling rules, seeded streams, motion limits."""

import math

import pytest
import torch

import multipick
from multipick.geometry.distance import capsule_obb_distance, point_obb_signed_distance
from multipick.world.random import stream_keys, uniform


def _world(num_envs=64, seed=0, **overrides):
    return multipick.make_vec_env("pick", num_envs=num_envs, seed=seed, **overrides).world


def test_streams_are_pure_functions_of_seed_and_episode():
    keys = stream_keys(torch.tensor([5, 5, 6]), torch.tensor([0, 1, 0]))
    draws = uniform(keys, 0, 1000)
    assert draws.shape == (3, 1000) and draws.min() >= 0 and draws.max() < 1
    assert not torch.equal(draws[0], draws[1]) and not torch.equal(draws[0], draws[2])
    assert torch.equal(uniform(stream_keys(torch.tensor([5]), torch.tensor([1])), 0, 1000)[0], draws[1])
    assert abs(draws.mean().item() - 0.5) < 0.02


def test_world_i_of_a_run_is_reproducible_alone():
    batch = _world(num_envs=5, seed=40)
    alone = _world(num_envs=1, seed=43)
    assert torch.equal(batch.stem_point[3], alone.stem_point[0])
    assert torch.equal(batch.obstacles.centre[3], alone.obstacles.centre[0])
    assert torch.equal(batch.obstacles.rotation[3], alone.obstacles.rotation[0])


def test_targets_are_reachable_inside_joint_limits():
    world = _world(num_envs=256)
    arm = world.arms[0]
    q, valid = arm.inverse(world.stem_point)
    assert valid.all()
    assert arm.within_limits(world.goal_q).all()
    reached = arm.joint_positions(world.goal_q)[:, -1]
    assert (reached - world.stem_point).norm(dim=-1).max() < 1e-4


def test_obstacles_never_contain_the_target_nor_touch_the_start_pose():
    world = _world(num_envs=256, flexible=True)
    obstacles = world.obstacles
    gap = point_obb_signed_distance(
        world.stem_point[:, None], obstacles.centre, obstacles.rotation, obstacles.half_extents
    )  # (B, K)
    assert (gap[obstacles.present] >= world.scene.target_clearance - 1e-5).all()
    # At the start pose (the state after reset) every capsule keeps its clearance
    assert (world.obstacle_gap[obstacles.present[:, None, None, :].expand_as(world.obstacle_gap)] >= world.scene.start_clearance - 1e-5).all()
    # ... and so does the inverse-kinematics pose at the target
    capsules = world.arms[0].link_segments(world.goal_q)  # (B, L, 2, 3)
    goal_gap, _ = capsule_obb_distance(
        capsules[:, :, None, 0], capsules[:, :, None, 1], world.link_radii[0][:, None],
        obstacles.centre[:, None], obstacles.rotation[:, None], obstacles.half_extents[:, None],
    )
    assert (goal_gap[obstacles.present[:, None].expand_as(goal_gap)] >= world.scene.goal_clearance - 1e-5).all()


def test_obstacles_lie_near_the_tool_to_target_line():
    world = _world(num_envs=256)
    start = world.arms[0].joint_positions(world.start_q[0])[-1]
    line = world.stem_point - start  # (B, 3)
    offset = world.obstacles.centre - start  # (B, K, 3)
    along = (offset * line[:, None]).sum(-1) / line.norm(dim=-1, keepdim=True) ** 2
    perpendicular = (offset - along[..., None] * line[:, None]).norm(dim=-1)
    present = world.obstacles.present
    assert (along[present] >= 0.25 - 1e-5).all() and (along[present] <= 0.85 + 1e-5).all()
    assert (perpendicular[present] <= world.scene.obstacle_spread + 1e-5).all()


def test_obstacle_count_varies_up_to_the_padded_maximum():
    world = _world(num_envs=256, num_obstacles=6, min_obstacles=2)
    counts = world.obstacles.present.sum(dim=1)
    assert counts.max() <= 6 and counts.min() >= 0
    assert len(set(counts.tolist())) >= 3
    # Empty slots are parked far away, so they never touch an arm
    assert (world.obstacle_gap[~world.obstacles.present[:, None, None, :].expand_as(world.obstacle_gap)] > 50).all()


def test_only_flexible_mode_has_flexible_obstacles():
    assert not _world(num_envs=128).obstacles.flexible.any()
    flexible = _world(num_envs=128, flexible=True).obstacles
    share = flexible.flexible[flexible.present].float().mean().item()
    assert 0.3 < share < 0.7


def test_moves_are_limited_to_the_step_and_the_joint_limits():
    world = _world(num_envs=4)
    start = world.q.clone()
    world.move(torch.full((4, 1, 4), 5.0))
    assert torch.allclose(world.q - start, torch.full_like(start, math.radians(2.0)), atol=1e-6)
    for _ in range(200):
        world.move(torch.ones(4, 1, 4))
    assert torch.equal(world.q, world.joint_upper.expand_as(world.q))


def test_arms_touching_each_other_is_a_rigid_contact_for_both():
    from multipick import Arm
    from multipick.world.config import SceneConfig
    from multipick.world.world import World

    # Two paper arms 0.8 m apart, facing each other: in the start pose the tools (radius 0.025) are
    # at x = 0.315 and 0.8 − 0.315 = 0.485 on the same line, so the gap is 0.17 − 2 × 0.025 = 0.12 m.
    arms = [Arm.paper(), Arm.paper(base_position=(0.8, 0.0, 0.0), base_yaw=math.pi)]
    world = World(arms, SceneConfig(num_obstacles=0, min_obstacles=0), num_worlds=2, seed=0)
    assert world.arm_gaps(world.link_capsules).flatten().tolist() == pytest.approx([0.12] * 4, abs=1e-5)
    # World 0: both elbows open by 20°, which swings the tools into each other; world 1 holds still
    step = torch.zeros(2, 2, 4)
    step[0, :, 2] = -1.0
    for _ in range(10):
        world.move(step)
    gaps = world.arm_gaps(world.link_capsules)
    assert (gaps[0] < 0).all() and gaps[1].tolist() == pytest.approx([0.12, 0.12], abs=1e-5)
    collided, _ = world.contacts()
    assert collided.tolist() == [[True, True], [False, False]]
