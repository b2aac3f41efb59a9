"""The planner baselines: the configuration space agrees with the environment, RRT-Connect paths
are collision-free and reach the stem, the potential field descends its potential."""

import math

import pytest
import torch

import multipick
from multipick.env.episodes import run_episodes
from multipick.planners.configuration_space import ArmSpace
from multipick.planners.follower import PathFollower
from multipick.planners.potential_field import PotentialField, PotentialFieldConfig
from multipick.planners.rrt_connect import RRTConnect, RRTConnectConfig
from runners.cli import main
from runners.comparison import evaluate_method


def pick_env(num_envs: int, seed: int = 7, **overrides):
    env = multipick.make_vec_env("pick", num_envs=num_envs, seed=seed, **overrides)
    env.autoreset = False
    return env


# ------------------------------------------------------------------ configuration space
def test_clearance_agrees_with_the_environments_contacts():
    env = pick_env(12)
    world = env.world
    generator = torch.Generator().manual_seed(0)
    agree = touching = 0
    for i in range(world.num_worlds):
        space = ArmSpace(world, i, 0, margin=0.0)
        q = space.sample(generator, 64)  # (64, n)
        gap = space.clearance(q)
        for k in range(64):
            world.place_arms(torch.tensor([i]), q[k][None, None])
            collided = bool(world.rigid_contact[i, 0])
            agree += collided == bool(gap[k] < 0)
            touching += collided
    assert agree == 12 * 64
    assert 0 < touching < 12 * 64  # both kinds of configuration were checked


@pytest.mark.parametrize("carrying", [False, True])
def test_each_arm_s_clearance_in_dual_agrees_with_the_environments_contacts(carrying):
    env = multipick.make_vec_env("dual", num_envs=4, seed=3)
    world = env.world
    world.carrying.fill_(carrying)
    generator = torch.Generator().manual_seed(1)
    agree = touching = 0
    for i in range(world.num_worlds):
        for arm in range(world.num_arms):
            ids = torch.tensor([i])
            world.place_arms(ids, world.episode_start_q[ids])  # the other arm (and its bunch) where it starts
            space = ArmSpace(world, i, arm, margin=0.0)
            q = space.sample(generator, 16)  # (16, n)
            gap = space.clearance(q)
            for k in range(16):
                both = world.episode_start_q[ids].clone()
                both[0, arm] = q[k]
                world.place_arms(ids, both)
                collided = bool(world.rigid_contact[i, arm]) or bool(world.rigid_contact[i, 1 - arm])  # either side of a touch
                agree += collided == bool(gap[k] < 0)
                touching += collided
    assert agree == 4 * 2 * 16
    assert 0 < touching < 4 * 2 * 16


def test_segment_points_are_the_configurations_a_follower_visits():
    env = pick_env(1, num_obstacles=0, min_obstacles=0)
    space = ArmSpace(env.world, 0, 0)
    start = env.world.q[0, 0].clone()
    goal = start + torch.tensor([0.5, -0.2, 0.31, 0.07])
    points = space.segment_points(start, goal)
    assert points.shape[0] == math.ceil(0.5 / env.world.action_step)
    assert torch.allclose(points[-1], goal)
    moves = (torch.cat((start[None], points))[1:] - torch.cat((start[None], points))[:-1]).abs().amax(dim=-1)
    assert bool((moves <= env.world.action_step + 1e-6).all())
    follower = PathFollower(env, [torch.stack((start, goal))], "picker")
    visited = []
    for _ in range(points.shape[0]):
        env.step(follower.actions())
        visited.append(env.world.q[0, 0].clone())
    assert torch.allclose(torch.stack(visited), points, atol=1e-5)


# ------------------------------------------------------------------ RRT-Connect
@pytest.fixture(scope="module")
def planned():
    env = pick_env(6)
    world = env.world
    plans = [RRTConnect(ArmSpace(world, i, 0), seed=i).plan_to_point(world.q[i, 0], world.stem_point[i, 0]) for i in range(6)]
    return env, plans


def test_rrt_connect_paths_are_free_and_end_at_the_stem(planned):
    env, plans = planned
    world = env.world
    for i, plan in enumerate(plans):
        assert plan.waypoints is not None, plan.reason
        space = ArmSpace(world, i, 0)
        path = plan.waypoints
        assert torch.equal(path[0], world.q[i, 0])
        tool = world.arms[0].joint_positions(path[-1])[-1]
        assert float((tool - world.stem_point[i, 0]).norm()) < 1e-4
        assert all(space.segment_free(a, b) for a, b in zip(path[:-1], path[1:]))
        assert plan.joint_length > 0 and plan.seconds > 0 and plan.samples >= 1


def test_following_rrt_connect_paths_succeeds_without_collision(planned):
    env, plans = planned
    follower = PathFollower(env, [plan.waypoints for plan in plans], "picker")
    results = run_episodes(env, lambda obs: follower.actions())
    stats = results.stats["picker"]
    assert bool(stats["success"].all()) and not bool(stats["collided"].any())


def test_rrt_connect_is_reproducible_and_shortcuts_never_lengthen():
    env = pick_env(2)
    world = env.world
    space = ArmSpace(world, 1, 0)
    first = RRTConnect(space, seed=3).plan_to_point(world.q[1, 0], world.stem_point[1, 0])
    again = RRTConnect(space, seed=3).plan_to_point(world.q[1, 0], world.stem_point[1, 0])
    assert torch.equal(first.waypoints, again.waypoints)
    unsmoothed = RRTConnect(space, RRTConnectConfig(shortcut_rounds=0), seed=3)
    raw = unsmoothed.plan(world.q[1, 0], first.waypoints[-1:])
    shortened = unsmoothed.shortcut(raw.waypoints)
    length = lambda p: float((p[1:] - p[:-1]).norm(dim=-1).sum())  # noqa: E731
    assert length(shortened) <= length(raw.waypoints) + 1e-6
    assert all(space.segment_free(a, b) for a, b in zip(shortened[:-1], shortened[1:]))


def test_rrt_connect_reports_a_target_inside_an_obstacle():
    env = pick_env(1)
    world = env.world
    world.obstacles.centre[0, 0] = world.stem_point[0, 0]
    world.obstacles.half_extents[0, 0] = 0.05
    world.obstacles.present[0, 0] = True
    plan = RRTConnect(ArmSpace(world, 0, 0), RRTConnectConfig(max_samples=20)).plan_to_point(
        world.q[0, 0], world.stem_point[0, 0]
    )
    assert plan.waypoints is None and plan.reason == "no collision-free pose at the target"


def test_bad_planner_settings_name_the_field():
    with pytest.raises(ValueError, match="step_deg"):
        RRTConnectConfig(step_deg=0).validate()
    with pytest.raises(ValueError, match="influence"):
        PotentialFieldConfig(influence=-1).validate()


# ------------------------------------------------------------------ potential field
def test_potential_field_steps_go_downhill_within_the_step_limit():
    env = pick_env(16)
    field = PotentialField(env)
    world = env.world
    before = field.potential(world.q[:, 0], world.stem_point[:, 0], 0)
    action = field.actions()["picker"]
    assert float(action.abs().max()) <= 1.0 + 1e-6
    small = world.q[:, 0] + 1e-3 * action * world.action_step
    after = field.potential(small, world.stem_point[:, 0], 0)
    assert bool((after < before).all())


def test_potential_field_reaches_stems_without_obstacles():
    env = pick_env(20, num_obstacles=0, min_obstacles=0)
    field = PotentialField(env)
    results = run_episodes(env, lambda obs: field.actions())
    assert float(results.stats["picker"]["success"].mean()) >= 0.9


# ------------------------------------------------------------------ comparison and command line
def test_methods_share_the_scenes_and_report_paths_and_times():
    rrt = evaluate_method("rrt-connect", "pick", 4, 11)
    apf = evaluate_method("apf", "pick", 4, 11)
    for result in (rrt, apf):
        assert result["episodes"] == 4 and len(result["per_episode"]["success"]) == 4
        assert result["decision_ms_per_target"] > 0 and result["first_move_ms"] > 0
    assert rrt["success_rate"] == 1.0 and rrt["planning_ms_per_target"] > 0 and rrt["no_path"] == 0
    assert rrt["joint_path_rad_success"] > 0 and rrt["tool_path_m_success"] > 0
    env = multipick.make_vec_env("pick", num_envs=4, seed=11)  # the same scenes
    counts = env.world.obstacles.present.sum(dim=-1).tolist()
    for result in (rrt, apf):  # the outcomes grouped by each scene's obstacles
        assert {k: g["episodes"] for k, g in result["by_obstacles"].items()} == {k: counts.count(k) for k in set(counts)}
        assert sum(g["success"] for g in result["by_obstacles"].values()) == sum(result["per_episode"]["success"])
        assert "by_bunches_placed" not in result  # pick has no collector


def test_evaluate_compares_planners(capsys, tmp_path):
    out = tmp_path / "compare.json"
    argv = ["evaluate", "--planner", "rrt-connect,apf", "--episodes", "3", "--seed", "5", "--rounds", "3", "--json", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "rrt-connect" in printed and "apf" in printed and "every method solved" in printed
    assert "the median of 3 rounds" in printed and "apf decides" in printed and "by round:" in printed
    import json

    result = json.loads(out.read_text())
    assert [m["method"] for m in result["methods"]] == ["rrt-connect", "apf"]
    for method in result["methods"]:
        rounds = method["decision_ms_per_target_rounds"]
        assert len(rounds) == 3 and method["decision_ms_per_target"] == sorted(rounds)[1]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["evaluate", "--planner", "astar"], "--planner 'astar' is not a method"),
        (["evaluate", "--planner", "apf,apf"], "must name distinct methods"),
        (["evaluate", "--planner", "policy,apf"], "--planner policy needs --checkpoint"),
        (["evaluate", "--planner", "apf", "--task", "dual"], "allowed tasks: pick"),
        (["evaluate"], "evaluate needs --checkpoint PATH"),
        (["evaluate", "--planner", "rrt-connect", "--rrt", "steps=3"], "--rrt steps: unknown field; allowed: step_deg"),
        (["evaluate", "--planner", "apf", "--apf", "gain=0"], "gain=0 is out of range"),
        (["evaluate", "--pipeline", "--planner", "rrt-connect,apf"], "--pipeline takes one --planner method"),
        (["evaluate", "--planner", "apf", "--rounds", "0"], "--rounds=0 must be >= 1"),
        (["evaluate", "--pipeline", "--planner", "apf", "--rounds", "2"], "does not combine with --curve or --pipeline"),
        (["evaluate", "--pipeline", "--planner", "apf", "--task", "collect"], "allowed tasks: pick"),
    ],
)
def test_bad_planner_input_is_one_line(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


# ------------------------------------------------------------------ the paper's pipeline
def test_shifting_the_platform_moves_the_vine_the_other_way():
    env = pick_env(3)
    world = env.world
    stem, centre = world.stem_point.clone(), world.obstacles.centre.clone()
    present = world.obstacles.present.clone()
    env.step({"picker": torch.ones(3, 4)})
    offset = torch.tensor([[0.0, 0.05, 0.0], [-0.05, 0.0, 0.0], [0.0, 0.0, 0.0]])
    reaches = env.shift_platform(torch.arange(3), offset)
    assert bool(reaches.all())
    assert torch.allclose(world.stem_point, stem - offset[:, None])
    assert torch.allclose(world.obstacles.centre[present], (centre - offset[:, None])[present])
    assert torch.equal(world.obstacles.centre[~present], centre[~present])  # parked slots stay parked
    assert torch.equal(world.q, world.episode_start_q) and bool((env.steps == 0).all())
    tool = world.arms[0].joint_positions(world.goal_q[:, 0, 0])[:, -1]
    assert torch.allclose(tool, world.stem_point[:, 0], atol=1e-4)


def test_pipeline_counts_each_stage_once():
    from runners.pipeline import STAGES, run_pipeline

    result = run_pipeline("apf", "pick", 12, 7)
    assert sum(result["stages"].values()) == 12 and set(result["per_episode"]) <= set(STAGES)
    assert result["overrides"]["flexible"] is True
    assert result["success_rate"] == 1 - result["stages"]["failed"] / 12
    assert sum(result["shift_used"]) == result["stages"]["shifted"]
