"""The ``dual`` task's per-agent rewards and phases, with hand-computed values.

Each test puts the arms of one obstacle-free world in chosen poses and steps with zero actions, so
nothing moves and every term follows from the distances alone.
"""

import math

import pytest
import torch

import multipick
from multipick.env.observations import PHASES

K1, K2, K_T, K_CUT, K_PLACE, K_DROP, K_OBS = 10.0, 8.0, -0.002, 3.0, 4.0, -6.0, -9.0


def _env(**overrides):
    settings = dict(num_obstacles=0, min_obstacles=0, k1=K1, k2=K2, k_t=K_T, k_cut=K_CUT, k_place=K_PLACE,
                    k_drop=K_DROP, k_obs=K_OBS)  # fmt: skip
    settings.update(overrides)
    return multipick.make_vec_env("dual", num_envs=1, seed=5, **settings)


def _place(env, picker=None, collector=None):
    q = env.world.q.clone()
    if picker is not None:
        q[0, 0] = picker
    if collector is not None:
        q[0, 1] = collector
    env.world.place_arms(torch.arange(1), q)


def _still(env):
    _, rewards, terms, truncs, infos = env.step({agent: torch.zeros(1, 4) for agent in env.agents})
    parts = {agent: {name: value[0].item() for name, value in infos[agent]["reward_terms"].items()} for agent in env.agents}
    return rewards, terms, truncs, infos, parts


def _distance(env, agent_index):
    return (env.task.targets(env.world)[0, agent_index] - env.world.tool_point[0, agent_index]).norm().item()


def _phases(env):
    return [PHASES[p] for p in env.task.phase(env.world)[0].tolist()]


def test_a_cut_needs_both_arms_in_tolerance_and_pays_both():
    env = _env()
    world, task = env.world, env.task
    start = env.start_distance[0].clone()  # D_s0 of both agents, set at reset
    # The picker alone at the stem: k2 for it, no cut, the collector's target is unchanged
    _place(env, picker=world.goal_q[0, 0, 0])
    _, terms, _, _, parts = _still(env)
    assert parts["picker"] == pytest.approx({"goal": K2, "obstacle": 0.0, "time": K_T / start[0].item(), "collision": 0.0, "team": 0.0})
    assert parts["collector"] == pytest.approx({"goal": 0.0, "obstacle": 0.0, "time": K_T / start[1].item(), "collision": 0.0, "team": 0.0})
    assert task.bunches_cut[0] == 0 and not world.carrying[0] and not terms["picker"][0]
    assert _phases(env) == ["hold", "reach"]
    # Waiting in tolerance earns no second k2
    _, _, _, _, parts = _still(env)
    assert parts["picker"]["goal"] == 0.0 and parts["picker"]["team"] == 0.0
    # The collector arrives at the hold point: the cut, k_cut to both, k2 to the collector
    _place(env, collector=world.goal_q[0, 0, 1])
    _, terms, _, _, parts = _still(env)
    assert parts["picker"]["team"] == K_CUT and parts["collector"]["team"] == K_CUT
    assert parts["picker"]["goal"] == 0.0 and parts["collector"]["goal"] == K2
    assert task.bunches_cut[0] == 1 and world.carrying[0] and task.carried_bunch[0] == 0
    assert not terms["picker"][0]
    # Targets switch: the picker to the next stem, the collector to the bunch's cell; D_min and D_s0 restart
    targets = task.targets(world)[0]
    assert torch.equal(targets[0], world.stem_point[0, 1])
    assert torch.equal(targets[1], world.cell_point[world.bunch_cell[0, 0]])
    assert env.best_distance[0].tolist() == pytest.approx([_distance(env, 0), _distance(env, 1)])
    assert env.start_distance[0].tolist() == pytest.approx([_distance(env, 0), _distance(env, 1)])
    assert _phases(env) == ["reach", "carry"]
    _, _, _, _, parts = _still(env)
    assert parts["picker"] == pytest.approx({"goal": 0.0, "obstacle": 0.0, "time": K_T / _distance(env, 0), "collision": 0.0, "team": 0.0})
    assert parts["collector"]["time"] == pytest.approx(K_T / _distance(env, 1))


def test_placing_pays_both_frees_the_collector_and_the_last_one_succeeds():
    env = _env()
    world, task = env.world, env.task
    for bunch in range(3):
        _place(env, picker=world.goal_q[0, bunch, 0], collector=world.goal_q[0, bunch, 1])
        _, terms, _, infos, parts = _still(env)
        assert parts["picker"]["team"] == K_CUT and world.carrying[0]
        cell = world.bunch_cell[0, bunch]
        _place(env, picker=world.start_q[0], collector=world.cell_q[cell])
        _, terms, _, infos, parts = _still(env)
        assert parts["picker"]["team"] == K_PLACE and parts["collector"]["team"] == K_PLACE
        assert parts["collector"]["goal"] == K2
        if bunch < 2:  # (after the last one the world has reset itself)
            assert not terms["picker"][0] and not world.carrying[0] and task.bunches_placed[0] == bunch + 1
            assert torch.equal(task.targets(world)[0, 1], world.hold_point[0, bunch + 1])  # free for the next
    episode = infos["collector"]["episode"]
    assert terms["picker"][0] and terms["collector"][0]
    assert episode["success"][0] and not episode["collided"][0]
    assert episode["bunches_cut"][0] == 3 and episode["bunches_placed"][0] == 3
    assert episode["team"][0].item() == pytest.approx(3 * (K_CUT + K_PLACE))


@pytest.mark.parametrize("done_target", ["home", "stay"])
def test_after_the_last_cut_the_picker_goes_home_or_stays_where_it_cut(done_target):
    env = _env(done_target=done_target)
    world, task = env.world, env.task
    for bunch in range(3):
        _place(env, picker=world.goal_q[0, bunch, 0], collector=world.goal_q[0, bunch, 1])
        _still(env)
        assert task.bunches_cut[0] == bunch + 1
        if bunch < 2:
            _place(env, collector=world.cell_q[world.bunch_cell[0, bunch]])
            _still(env)
    cut_at = world.tool_point[0, 0].clone()  # the picker has not moved since the last cut
    assert _phases(env) == ["done", "carry"]
    target = task.targets(world)[0, 0]
    waiting = _still(env)[-1]["picker"]["time"]  # while the collector carries the last bunch
    if done_target == "home":
        assert torch.equal(target, world.home_tool[0])
        assert waiting == pytest.approx(K_T / (cut_at - world.home_tool[0]).norm().item(), rel=1e-4)
    else:
        assert torch.equal(target, cut_at) and not torch.allclose(cut_at, world.home_tool[0])
        # a target it stands on: D_s0 ≈ 0, so each step of the wait pays k_t at its clamp, k_t / 1 mm
        assert waiting == pytest.approx(K_T / 1e-3, rel=1e-4)
        # It stays there however the arm moves afterwards, until the next episode starts it at home
        _place(env, picker=world.start_q[0])
        _still(env)
        assert torch.equal(task.targets(world)[0, 0], cut_at)
        env.reset()
        assert torch.equal(task.rest_point[0, 0], world.home_tool[0])


def test_arm_contact_ends_the_episode_for_both():
    env = _env()
    _place(env, picker=torch.tensor([-math.pi / 2, 0.0, 0.0, 0.0]))  # stretched over the collector
    _, terms, _, infos, parts = _still(env)
    assert parts["picker"]["collision"] == K_OBS and parts["collector"]["collision"] == K_OBS
    assert terms["picker"][0] and terms["collector"][0]
    assert infos["picker"]["episode"]["collided"][0] and not infos["picker"]["episode"]["success"][0]


@pytest.mark.parametrize("payer", ["contact", "team", None])
def test_the_arm_in_contact_pays_by_default_and_the_team_when_asked(payer):
    options = {} if payer is None else {"collision_paid_by": payer}
    env = _env(num_obstacles=1, min_obstacles=1, **options)
    o, gripper = env.world.obstacles, env.world.tool_point[0, 1]
    o.centre[0, 0] = gripper  # a rigid post through the gripper
    o.half_extents[0, 0] = torch.tensor([0.02, 0.02, 0.05])
    o.rotation[0, 0] = torch.eye(3)
    o.present[0, 0], o.flexible[0, 0] = True, False
    _, terms, _, infos, parts = _still(env)
    assert parts["collector"]["collision"] == K_OBS
    assert parts["picker"]["collision"] == (K_OBS if payer == "team" else 0.0)
    assert terms["picker"][0] and terms["collector"][0]  # the episode still ends for both
    assert infos["picker"]["episode"]["collided"][0]


def test_flexible_contact_of_the_collector_is_penalised_but_not_terminal():
    env = _env(flexible=True, num_obstacles=1, min_obstacles=1, k_flex=-20.0)
    o, gripper = env.world.obstacles, env.world.tool_point[0, 1]
    o.centre[0, 0] = gripper + torch.tensor([0.0, 0.0, 0.01])
    o.half_extents[0, 0] = torch.tensor([0.05, 0.05, 0.005])
    o.rotation[0, 0] = torch.eye(3)
    o.present[0, 0] = o.flexible[0, 0] = True
    _, terms, _, _, parts = _still(env)
    _, penetration = env.world.contacts()
    assert 0.0 < penetration[0, 1].item() < 0.1 and penetration[0, 0] == 0.0
    assert parts["collector"]["collision"] == pytest.approx(-20.0 * penetration[0, 1].item(), rel=1e-5)
    assert parts["picker"]["collision"] == 0.0
    assert not terms["picker"][0]


def test_without_cut_requires_hold_an_unheld_cut_drops_the_bunch():
    env = _env(cut_requires_hold=False)
    world, task = env.world, env.task
    _place(env, picker=world.goal_q[0, 0, 0])
    _, terms, _, _, parts = _still(env)
    assert parts["picker"]["team"] == K_DROP and parts["collector"]["team"] == K_DROP
    assert task.bunches_cut[0] == 1 and task.bunches_dropped[0] == 1 and not world.carrying[0]
    assert torch.equal(task.targets(world)[0, 1], world.hold_point[0, 1])  # the collector goes for the next
    assert not terms["picker"][0]
    # A cut while held still hangs the bunch in the gripper
    _place(env, picker=world.goal_q[0, 1, 0], collector=world.goal_q[0, 1, 1])
    _, _, _, _, parts = _still(env)
    assert parts["picker"]["team"] == K_CUT and world.carrying[0] and task.carried_bunch[0] == 1
