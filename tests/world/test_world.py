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
    assert world.stem_point.shape == (256, 1, 3) and world.goal_q.shape == (256, 1, 1, 4)
    q, valid = arm.inverse(world.stem_point[:, 0])
    assert valid.all()
    assert arm.within_limits(world.goal_q[:, 0, 0]).all()
    reached = arm.joint_positions(world.goal_q[:, 0, 0])[:, -1]
    assert (reached - world.stem_point[:, 0]).norm(dim=-1).max() < 1e-4


def test_obstacles_never_contain_the_target_nor_touch_the_start_pose():
    world = _world(num_envs=256, flexible=True)
    obstacles = world.obstacles
    gap = point_obb_signed_distance(
        world.stem_point, obstacles.centre, obstacles.rotation, obstacles.half_extents
    )  # (B, K)
    assert (gap[obstacles.present] >= world.scene.target_clearance - 1e-5).all()
    # At the start pose (the state after reset) every capsule keeps its clearance
    assert (world.obstacle_gap[obstacles.present[:, None, None, :].expand_as(world.obstacle_gap)] >= world.scene.start_clearance - 1e-5).all()
    # ... and so does the inverse-kinematics pose at the target
    capsules = world.arms[0].link_segments(world.goal_q[:, 0, 0])  # (B, L, 2, 3)
    goal_gap, _ = capsule_obb_distance(
        capsules[:, :, None, 0], capsules[:, :, None, 1], world.link_radii[0][:, None],
        obstacles.centre[:, None], obstacles.rotation[:, None], obstacles.half_extents[:, None],
    )
    assert (goal_gap[obstacles.present[:, None].expand_as(goal_gap)] >= world.scene.goal_clearance - 1e-5).all()


def test_obstacles_lie_near_the_tool_to_target_line():
    world = _world(num_envs=256)
    start = world.arms[0].joint_positions(world.start_q[0])[-1]
    line = world.stem_point[:, 0] - start  # (B, 3)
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
    world = multipick.make_vec_env("dual", num_envs=2, seed=0, num_obstacles=0, min_obstacles=0).world
    home = world.arm_gaps(world.link_capsules)
    assert (home > 0.05).all()  # the home poses keep well apart
    # World 0: the picker stretches out sideways over the collector's base, 0.35 m away; world 1 stays home
    q = world.q.clone()
    q[0, 0] = torch.tensor([-math.pi / 2, 0.0, 0.0, 0.0])
    world.place_arms(torch.arange(2), q)
    gaps = world.arm_gaps(world.link_capsules)
    assert (gaps[0] < 0).all() and torch.allclose(gaps[1], home[1])
    collided, _ = world.contacts()
    assert collided.tolist() == [[True, True], [False, False]]
    kinds = world.contact_kinds()
    assert kinds["other arm"].tolist() == [[True, True], [False, False]]
    assert not kinds["obstacle"].any() and not kinds["carried bunch"].any()


@pytest.mark.parametrize("task", ["pick", "dual"])
def test_a_move_closes_no_more_of_the_clearance_than_its_reach(task):
    world = multipick.make_vec_env(task, num_envs=64, seed=5).world
    generator = torch.Generator().manual_seed(2)
    inside = 0
    for step in range(40):
        before, q_before = world.clearance.amin(dim=-1), world.q.clone()  # (B,), (B, A, n)
        speed = torch.rand(64, 1, 1, generator=generator)
        world.move((torch.rand(world.q.shape, generator=generator) * 2 - 1) * speed)
        world.carrying.copy_(torch.rand(64, generator=generator) < 0.5)  # a bunch taken or placed after the move
        world.move(torch.zeros_like(world.q))  # the contacts and clearance with that bunch
        reach = world.move_reach(q_before, world.q).sum(dim=-1)  # (B,) every arm's reach
        assert (world.clearance.amin(dim=-1) >= before - reach - 1e-5).all(), step
        assert (world.clearance[world.rigid_contact] < 0).all()  # a contact is a negative clearance
        if task == "pick":
            assert torch.equal(world.rigid_contact, world.clearance < 0)
        inside += int((reach < before).sum())
    assert inside > 100  # many moves stayed inside their clearance


# ---------------------------------------------------------------------- dual: bunches, cells, the carried bunch
def _dual(num_envs=128, **overrides):
    return multipick.make_vec_env("dual", num_envs=num_envs, seed=3, **overrides).world


def test_every_bunch_is_reachable_by_both_arms_whose_poses_keep_apart():
    world = _dual()
    scene = world.scene
    picker, collector = world.arms
    assert world.stem_point.shape == (128, 3, 3)
    assert torch.allclose(world.hold_point, world.stem_point - torch.tensor([0.0, 0.0, scene.hold_drop]))
    cut = picker.joint_positions(world.goal_q[:, :, 0])[..., -1, :]
    hold = collector.joint_positions(world.goal_q[:, :, 1])[..., -1, :]
    assert (cut - world.stem_point).norm(dim=-1).max() < 1e-4 and (hold - world.hold_point).norm(dim=-1).max() < 1e-4
    assert picker.within_limits(world.goal_q[:, :, 0]).all() and collector.within_limits(world.goal_q[:, :, 1]).all()
    capsules = torch.stack((picker.link_segments(world.goal_q[:, :, 0]), collector.link_segments(world.goal_q[:, :, 1])), 2)
    gaps = world.arm_gaps(capsules.flatten(0, 1))
    assert (gaps >= scene.arm_clearance - 1e-5).all()
    spacing = (world.stem_point[:, :, None] - world.stem_point[:, None]).norm(dim=-1) + torch.eye(3) * 10
    assert (spacing >= scene.bunch_spacing - 1e-5).all()


def test_each_bunch_has_its_own_cell_which_the_collector_reaches():
    world = _dual()
    cells = world.bunch_cell
    assert cells.min() >= 0 and cells.max() < world.scene.grid_rows * world.scene.grid_cols
    assert all(len(set(row)) == 3 for row in cells.tolist())
    assert len(set(cells[:, 0].tolist())) == 9  # every cell is used
    reached = world.arms[1].joint_positions(world.cell_q)[:, -1]
    assert (reached - world.cell_point).norm(dim=-1).max() < 1e-4
    assert torch.allclose(world.cell_point[4, :2], torch.tensor(world.scene.box_centre))  # the middle cell


def test_obstacles_keep_clear_of_stems_hold_points_and_cells():
    world = _dual(flexible=True)
    o = world.obstacles
    targets = torch.cat((world.stem_point, world.hold_point, world.cell_point[world.bunch_cell]), dim=1)  # (B, 9, 3)
    gap = point_obb_signed_distance(targets[:, :, None], o.centre[:, None], o.rotation[:, None], o.half_extents[:, None])
    assert (gap[o.present[:, None].expand_as(gap)] >= world.scene.target_clearance - 1e-5).all()
    assert o.present.sum(dim=1).float().mean() > 2.0


def test_an_unreachable_cell_is_a_clear_error():
    with pytest.raises(ValueError, match="grid cell .* out of the collector's reach"):
        _dual(num_envs=2, box_centre=(1.5, -0.7))
    with pytest.raises(ValueError, match="num_bunches=12 needs as many free cells"):
        _dual(num_envs=2, num_bunches=12)
    with pytest.raises(ValueError, match="grid_rows=0"):
        _dual(num_envs=2, grid_rows=0)


def test_the_carried_bunch_collides_only_while_carried():
    world = _dual(num_envs=2, num_obstacles=1, min_obstacles=1)
    o = world.obstacles
    gripper = world.tool_point[:, 1]
    o.centre[:, 0] = gripper + torch.tensor([0.0, -0.03, -0.075])  # a cane under the gripper, in the bunch
    o.half_extents[:, 0] = torch.tensor([0.01, 0.01, 0.01])
    o.rotation[:, 0] = torch.eye(3)
    o.present[:, 0] = True
    world.carrying[:] = torch.tensor([True, False])
    world.place_arms(torch.arange(2), world.q.clone())
    assert (world.obstacle_gap[:, 1] > 0).all()  # the arm itself keeps clear
    collided, _ = world.contacts()
    assert collided.tolist() == [[False, True], [False, False]]
    assert world.bunch_gap[0, 0] < 0 and world.bunch_gap[1, 0] > 5
    kinds = world.contact_kinds()
    assert kinds["carried bunch"].tolist() == collided.tolist() and not kinds["obstacle"].any()
    # The clearance counts the bunch under the gripper, carried or not: a bunch taken next cannot outrun it
    assert (world.clearance[:, 1] < 0).all() and (world.clearance[:, 0] > 0).all()
    taken = torch.zeros(2, 1, 2, 4)
    world.carrying[:] = True
    assert world.contact_if_moved(taken)[:, 0].tolist() == [[False, True], [False, True]]


def test_contact_kinds_name_what_each_arm_touches():
    world = _dual(num_envs=3, num_obstacles=1, min_obstacles=1)
    o = world.obstacles
    o.present[:, 0], o.flexible[:, 0] = True, False
    o.rotation[:, 0] = torch.eye(3)
    o.half_extents[:, 0] = torch.tensor([0.02, 0.02, 0.05])
    o.centre[:, 0] = torch.tensor([0.0, 0.0, -5.0])  # far below: world 2 touches nothing
    o.centre[0, 0] = world.tool_point[0, 0]  # a post through the cutter
    q = world.q.clone()
    q[1, 1, 1], q[1, 1, 2] = -1.0, 0.0  # world 1: the collector's straightened arm reaches down through the deck
    world.place_arms(torch.arange(3), q)
    kinds = world.contact_kinds()
    collided, _ = world.contacts()
    union = torch.stack(list(kinds.values())).any(dim=0)
    assert torch.equal(union, collided)
    assert kinds["obstacle"].tolist() == [[True, False], [False, False], [False, False]]
    assert kinds["fixture"][1].tolist() == [False, True] and not kinds["fixture"][[0, 2]].any()
    assert not collided[2].any()


@pytest.mark.parametrize("draw_ahead", [False, True])
def test_an_obstacle_limit_makes_the_later_slots_of_new_episodes_harmless(draw_ahead):
    limited, full = _world(num_envs=32, seed=5), _world(num_envs=32, seed=5)
    limited.limit_obstacles(2)
    assert limited.solid is None  # episodes under way keep every obstacle solid
    ids = torch.arange(32)
    limited.reset_idx(ids, draw_ahead=draw_ahead)
    full.reset_idx(ids, draw_ahead=draw_ahead)
    for name in ("centre", "rotation", "half_extents", "present"):  # the same obstacles, seen the same
        assert torch.equal(getattr(limited.obstacles, name), getattr(full.obstacles, name))
    assert torch.equal(limited.obstacle_gap, full.obstacle_gap)
    assert limited.solid[:, :2].all() and not limited.solid[:, 2:].any()
    assert torch.equal(limited.solid.sum(dim=1), torch.full((32,), 2))

    # A post through the tool: a collision in a solid slot, nothing in a harmless one
    for world in (limited, full):
        o = world.obstacles
        o.centre[:2, 0], o.centre[:2, 3] = world.tool_point[:2, 0], world.tool_point[:2, 0]
        o.present[:2, 0], o.present[:2, 3] = True, True
        o.centre[0, 3] = o.centre[1, 0] = torch.tensor([0.0, 0.0, -100.0])  # world 0: slot 0; world 1: slot 3
        world.place_arms(torch.arange(2), world.q[:2].clone())
    assert limited.contacts()[0][:2, 0].tolist() == [True, False]
    assert full.contacts()[0][:2, 0].tolist() == [True, True]
    assert limited.contact_kinds()["obstacle"][:2, 0].tolist() == [True, False]
    limited.move(torch.zeros(32, 1, 4))
    assert limited.contacts()[0][:2, 0].tolist() == [True, False]  # a step's contacts agree

    limited.limit_obstacles(6)
    limited.reset_idx(ids, draw_ahead=draw_ahead)
    assert limited.solid.all() and torch.equal(limited.solid.sum(dim=1), torch.full((32,), 6))
    with pytest.raises(ValueError, match="obstacle limit=7 is out of range"):
        limited.limit_obstacles(7)


@pytest.mark.parametrize("draw_ahead", [False, True])
def test_a_world_asked_to_play_again_gets_its_last_scene_and_its_stream_waits(draw_ahead):
    world, reference = _world(num_envs=16, seed=9), _world(num_envs=16, seed=9)
    ids = torch.arange(16)
    world.reset_idx(ids, draw_ahead=draw_ahead)
    before = world.stem_point.clone(), world.obstacles.centre.clone(), world.episode.clone()
    again = ids % 2 == 0
    world.reset_idx(ids, draw_ahead=draw_ahead, again=again)
    assert torch.equal(world.stem_point[again], before[0][again])
    assert torch.equal(world.obstacles.centre[again], before[1][again])
    assert torch.equal(world.episode, before[2] + (~again).long())
    assert not torch.equal(world.stem_point[~again], before[0][~again])
    # The others go on with their streams as if none had waited; the ones that did catch up a reset later
    reference.reset_idx(ids, draw_ahead=draw_ahead)
    reference.reset_idx(ids, draw_ahead=draw_ahead)
    assert torch.equal(world.stem_point[~again], reference.stem_point[~again])
    world.reset_idx(ids, draw_ahead=draw_ahead)
    assert torch.equal(world.stem_point[again], reference.stem_point[again])
