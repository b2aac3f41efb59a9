"""The planner fallback: RRT-Connect takes over the worlds whose policy stops getting closer."""

import pytest
import torch

import multipick
from multipick.env.episodes import run_episodes
from multipick.planners.configuration_space import ArmSpace
from multipick.planners.fallback import FallbackConfig, PlannerFallback
from multipick.planners.follower import PathFollower
from multipick.planners.rrt_connect import RRTConnect
from multipick.planners.shield import SafetyShield, ShieldConfig
from runners.comparison import method_actor


def fresh_env(task: str = "pick", num_envs: int = 4, seed: int = 11, **overrides):
    env = multipick.make_vec_env(task, num_envs=num_envs, seed=seed, **overrides)
    env.autoreset = False
    return env


def still_actor(obs, env_ids):
    """Never moves: it stalls from the first step."""
    return {agent: torch.zeros(env_ids.shape[0], 4) for agent in obs}


def planned_worlds(fallback: PlannerFallback) -> list[int]:
    return [world for world, _, _ in fallback.plans]


def test_a_stalled_world_follows_the_plan_rrt_connect_makes_from_where_it_stands():
    env = fresh_env()
    fallback = PlannerFallback(env, still_actor, FallbackConfig(stall_steps=10))
    ended = run_episodes(env, fallback, act_on_running=True).stats["picker"]
    assert fallback.fallbacks.all() and fallback.planning_seconds > 0
    # The arm stood at its start pose, so its plan is the one rrt-connect makes before the episode
    planned = fresh_env()
    act, plans = method_actor("rrt-connect", planned, None)
    alone = run_episodes(planned, act).stats["picker"]
    assert [(world, arm) for world, arm, _ in fallback.plans] == [(world, 0) for world in range(env.num_envs)]
    for world, _, plan in fallback.plans:
        assert (plan.waypoints is None) == (plans[world].waypoints is None)
        if plan.waypoints is not None:
            assert torch.equal(plan.waypoints, plans[world].waypoints)
    assert torch.equal(ended["success"], alone["success"]) and ended["success"].any()
    solved = alone["success"].bool()
    assert torch.equal(ended["steps"][solved], alone["steps"][solved] + 10)  # ten steps of stalling first


def test_a_shield_does_not_test_again_the_moves_along_a_path_planned_with_the_margin():
    env = fresh_env()
    fallback = PlannerFallback(env, still_actor, FallbackConfig(stall_steps=10))
    shield = SafetyShield(env, fallback)
    tested = []
    contact_if_moved = env.world.contact_if_moved
    env.world.contact_if_moved = lambda actions, ids, *how: (tested.append((ids.clone(), fallback.following[ids].clone())),
                                                              contact_if_moved(actions, ids, *how))[1]  # fmt: skip
    run_episodes(env, shield, act_on_running=True)
    ids = torch.arange(env.num_envs)
    assert fallback.following.any()
    assert torch.equal(fallback.checked_moves(ids), fallback.following[:, 0])  # every plan kept the margin here
    assert all(not following.any() for _, following in tested)  # the followed moves went untested
    assert len(tested) >= 10  # the ten stalled steps before the plans were tested
    assert int(shield.interventions.sum()) == 0


def test_a_world_that_keeps_getting_closer_never_falls_back():
    env = fresh_env()
    _, plans = method_actor("rrt-connect", fresh_env(), None)
    paths = [plan.waypoints for plan in plans]
    follower = PathFollower(env, paths, "picker")
    fallback = PlannerFallback(env, lambda obs, env_ids: {"picker": follower.actions()["picker"][env_ids]},
                               FallbackConfig(stall_steps=400))  # fmt: skip
    run_episodes(env, fallback, act_on_running=True)
    assert not fallback.fallbacks.any() and fallback.planning_seconds == 0


def test_the_progress_that_counts_resets_the_stall():
    env = fresh_env(num_envs=2)
    fallback = PlannerFallback(env, still_actor, FallbackConfig(stall_steps=3, min_progress=0.0))
    obs = env.observations()
    for _ in range(2):
        fallback(obs)
    fallback.best[0] = 10.0  # as if world 0 had just come closer than ever
    fallback(obs)
    assert fallback.since_progress.tolist() == [[0], [2]] and not fallback.plans  # two steps taken, both stalled
    fallback(obs)
    assert fallback.since_progress.tolist() == [[1], [3]] and planned_worlds(fallback) == [1]


def test_late_in_its_episode_a_world_stalls_sooner():
    env = fresh_env(num_envs=2)
    env.steps.copy_(torch.tensor([5, 6]))  # world 1 has run its late steps, world 0 not quite
    late = PlannerFallback(env, still_actor, FallbackConfig(stall_steps=50, late_steps=6, late_stall_steps=4))
    never = PlannerFallback(env, still_actor, FallbackConfig(stall_steps=50, late_steps=None, late_stall_steps=4))
    obs = env.observations()
    for _ in range(4):  # the first call counts no step: three steps without progress
        late(obs), never(obs)
    assert not late.plans
    late(obs), never(obs)
    assert planned_worlds(late) == [1] and not late.blocked_fallbacks.any()  # four steps without progress, late
    assert not never.plans and never.since_progress.tolist() == [[4], [4]]


def pushing_actor(obs, env_ids):
    """Full speed, every joint the same way in every world: it pushes into whatever it meets."""
    return {"picker": torch.tensor([[1.0, -1.0, 1.0, 1.0]]).expand(env_ids.shape[0], 4)}


def test_a_world_the_shield_keeps_blocking_plans_without_waiting_for_the_stall():
    env = fresh_env(num_envs=3)
    fallback = PlannerFallback(env, still_actor, FallbackConfig(stall_steps=100, min_progress=0.0, blocked_steps=2))
    obs = env.observations()
    fallback(obs)
    fallback.replaced_moves(torch.tensor([1, 2]))
    fallback(obs)
    fallback.best[2] = 10.0  # world 2 comes closer than ever at the next step: its replaced move no longer counts
    fallback.replaced_moves(torch.tensor([1, 2]))
    fallback(obs)
    assert planned_worlds(fallback) == [1]  # two moves replaced since its last progress
    assert fallback.blocked_fallbacks.tolist() == [False, True, False]
    # world 1's count starts afresh with its plan
    assert fallback.replaced.tolist() == [[0], [0], [0]] and fallback.since_progress.tolist() == [[2], [2], [0]]


def test_a_shielded_fallback_plans_for_the_worlds_the_shield_blocks():
    env = fresh_env(num_envs=12, seed=3, max_steps=90)
    fallback = PlannerFallback(env, pushing_actor, FallbackConfig(stall_steps=100))
    shield = SafetyShield(env, fallback, ShieldConfig(candidates=16))
    run_episodes(env, shield, act_on_running=True)
    assert fallback.blocked_fallbacks.any()  # no episode is long enough to stall: every plan came from the shield's blocks
    assert torch.equal(fallback.blocked_fallbacks, fallback.fallbacks)
    assert (shield.interventions[fallback.fallbacks] >= fallback.config.blocked_steps).all()


def test_bad_fallback_input_is_refused():
    with pytest.raises(ValueError, match="stall_steps=0 is out of range"):
        PlannerFallback(fresh_env(), still_actor, FallbackConfig(stall_steps=0))
    with pytest.raises(ValueError, match="blocked_steps=0 is out of range"):
        PlannerFallback(fresh_env(), still_actor, FallbackConfig(blocked_steps=0))
    with pytest.raises(ValueError, match="late_stall_steps=0 is out of range"):
        PlannerFallback(fresh_env(), still_actor, FallbackConfig(late_stall_steps=0))
    with pytest.raises(ValueError, match="late_steps=-1 is out of range"):
        PlannerFallback(fresh_env(), still_actor, FallbackConfig(late_steps=-1))


# ------------------------------------------------------------------ two arms (dual)
def test_in_dual_one_arm_at_a_time_follows_its_plan_and_a_still_policy_places_the_bunch():
    env = fresh_env("dual", num_envs=2, seed=11, num_bunches=1)
    fallback = PlannerFallback(env, still_actor, FallbackConfig(stall_steps=5))
    moving_arms, before = [], env.world.q.clone()

    def on_step(env, actions, rewards, infos, finished):
        nonlocal before
        moving_arms.append(int(((env.world.q - before).abs().amax(dim=-1) > 0).sum(dim=-1).max()))
        before = env.world.q.clone()

    ended = run_episodes(env, fallback, on_step, act_on_running=True).stats["picker"]
    assert ended["success"].all() and not ended["collided"].any()  # cut, carried and placed by plans alone
    assert max(moving_arms) == 1  # the other arm stands still (parked, or waiting) while one follows its path
    arms = sorted({(world, arm) for world, arm, _ in fallback.plans})
    assert arms == [(0, 0), (0, 1), (1, 0), (1, 1)] and all(plan.waypoints is not None for _, _, plan in fallback.plans)


def test_an_arm_holding_at_its_target_for_the_other_does_not_stall():
    env = fresh_env("dual", num_envs=2, seed=11)
    world, ids = env.world, torch.arange(2)
    at_stem = world.episode_start_q.clone()
    at_stem[:, 0] = world.goal_q[:, 0, 0]  # the picker at the first stem, the collector where it starts
    world.place_arms(ids, at_stem)
    fallback = PlannerFallback(env, still_actor, FallbackConfig(stall_steps=3))
    obs = env.observations()
    for _ in range(4):
        fallback(obs)
    assert env.task.phase(world).tolist() == [[1, 0], [1, 0]]  # the picker holds, the collector reaches
    assert fallback.since_progress[:, 0].tolist() == [0, 0]
    assert [(w, arm) for w, arm, _ in fallback.plans] == [(0, 1), (1, 1)]  # only the collector stalled


def test_a_new_target_restarts_the_arms_count_and_ends_its_path():
    env = fresh_env("dual", num_envs=2, seed=11)
    fallback = PlannerFallback(env, still_actor, FallbackConfig(stall_steps=3))
    obs = env.observations()
    for _ in range(5):
        fallback(obs)
    assert fallback.following[:, 0].all() and fallback.planned[:, 0].all()
    env.targets[1, 0] += 0.05  # as if the task had given world 1's picker its next stem
    fallback(obs)
    assert fallback.following[:, 0].tolist() == [True, False] and fallback.planned[:, 0].tolist() == [True, False]
    assert fallback.since_progress[1, 0] == 0 and torch.equal(fallback.targets, env.targets)


def test_a_pose_at_the_stem_leaves_the_collector_room_at_the_hold_point():
    env = fresh_env("dual", num_envs=6, seed=4)
    fallback = PlannerFallback(env, still_actor)
    for world in range(env.num_envs):
        planner = RRTConnect(ArmSpace(env.world, world, 0))
        everywhere = planner.goal_poses(env.targets[world, 0])
        chosen = fallback._goal_poses(planner, world, 0)
        assert chosen.shape[0] > 0 and all(bool((everywhere == pose).all(dim=-1).any()) for pose in chosen)
        collector = ArmSpace(env.world, world, 1, around_other_arms=False)
        holds = RRTConnect(collector).goal_poses(env.world.hold_point[world, 0])
        gaps = planner.space.arm_gaps(planner.space.arm.link_segments(chosen), collector.arm.link_segments(holds), collector.radii)
        assert bool((gaps > planner.space.margin).any(dim=-1).all())  # each leaves a free pose at the hold point


def test_an_arm_pushed_off_its_target_goes_back_along_its_path_with_its_moves_tested():
    env = fresh_env("dual", num_envs=2, seed=11)
    fallback = PlannerFallback(env, still_actor, FallbackConfig(stall_steps=3))
    obs = env.observations()
    for _ in range(60):  # the pickers stall, plan and follow their paths to the stems
        env.step(fallback(obs))
        obs = env.observations()
        if fallback.parked[:, 0].all():
            break
    ids = torch.arange(2)
    assert fallback.parked[:, 0].all() and fallback.checked.all()
    pushed = env.world.q.clone()
    pushed[1, 0, 0] += 0.1  # world 1's picker nudged off its stem (as a shield's alternative does)
    env.world.place_arms(ids, pushed)
    actions = fallback(obs)
    assert fallback.parked[:, 0].tolist() == [True, False] and fallback.following[:, 0].all()
    assert not fallback.checked_moves(ids)[1]  # off its path: world 1's moves are tested again
    assert bool(actions["picker"][1].abs().max() > 0)  # back it goes
