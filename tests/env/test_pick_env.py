"""The ``pick`` task as a PettingZoo ParallelEnv and as the batched environment."""

import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test, parallel_seed_test

import multipick
from multipick.env.vec_env import REWARD_TERMS


def _random_actions(env, rng):
    return {agent: rng.uniform(-1, 1, env.action_space(agent).shape).astype(np.float32) for agent in env.agents}


# ---------------------------------------------------------------------- PettingZoo
def test_parallel_api_test_passes():
    parallel_api_test(multipick.make_env("pick", seed=0), num_cycles=300)


def test_pettingzoo_seed_test_passes():
    parallel_seed_test(lambda: multipick.make_env("pick", seed=0))


def test_spaces_and_agents():
    env = multipick.make_env("pick", seed=0)
    assert env.possible_agents == ["picker"]
    space = env.action_space("picker")
    assert space.shape == (4,) and float(space.low.min()) == -1.0 and float(space.high.max()) == 1.0
    obs, infos = env.reset(seed=3)
    assert obs["picker"].dtype == np.float32
    assert env.state().shape == env.state_space.shape


def test_observations_stay_inside_the_space_across_resets():
    for observations in ("default", "minimal", "paper", "full"):
        env = multipick.make_env("pick", seed=1, observations=observations)
        rng = np.random.default_rng(0)
        space = env.observation_space("picker")
        obs, _ = env.reset(seed=1)
        assert space.contains(obs["picker"]), observations
        for _ in range(400):
            if not env.agents:
                obs, _ = env.reset()
            else:
                obs, *_ = env.step(_random_actions(env, rng))
            assert space.contains(obs["picker"]), observations
            assert env.state_space.contains(env.state())


def test_observation_sets_have_different_sizes():
    sizes = {name: multipick.make_env("pick", seed=0, observations=name).observation_space("picker").shape[0]
             for name in ("minimal", "paper", "default", "full")}
    assert sizes["minimal"] < sizes["paper"] < sizes["default"] < sizes["full"]
    assert sizes["minimal"] == 4 * 2 + 3 + 1


def test_multi_step_determinism_over_300_steps_with_resets():
    envs = [multipick.make_env("pick", seed=7) for _ in range(2)]
    rngs = [np.random.default_rng(5) for _ in range(2)]
    first = [env.reset(seed=7)[0] for env in envs]
    assert np.array_equal(first[0]["picker"], first[1]["picker"])
    for _ in range(300):
        outputs = []
        for env, rng in zip(envs, rngs):
            if not env.agents:
                outputs.append((env.reset()[0],))
            else:
                outputs.append(env.step(_random_actions(env, rng)))
        a, b = outputs
        assert len(a) == len(b)
        assert np.array_equal(a[0]["picker"], b[0]["picker"])
        if len(a) > 1:
            assert a[1] == b[1] and a[2] == b[2] and a[3] == b[3] and a[4] == b[4]


def test_reward_terms_sum_to_the_reward_and_episode_sums_match():
    env = multipick.make_env("pick", seed=2)
    rng = np.random.default_rng(2)
    env.reset(seed=2)
    sums = dict.fromkeys(REWARD_TERMS, 0.0)
    steps, path = 0, 0.0
    while env.agents:
        tool = env.world.tool_point[0, 0].clone()
        _, rewards, _, _, infos = env.step(_random_actions(env, rng))
        path += (env.world.tool_point[0, 0] - tool).norm().item()
        parts = infos["picker"]["reward_terms"]
        assert set(parts) == set(REWARD_TERMS)
        assert sum(parts.values()) == pytest.approx(rewards["picker"], abs=1e-5)
        for name in REWARD_TERMS:
            sums[name] += parts[name]
        steps += 1
    episode = infos["picker"]["episode"]
    assert episode["steps"] == steps
    assert episode["path_length"] == pytest.approx(path, rel=1e-4)
    for name in REWARD_TERMS:
        assert episode[name] == pytest.approx(sums[name], abs=1e-4)
    assert {"success", "collided", "steps", "path_length"} <= set(episode)


# ---------------------------------------------------------------------- batched
def test_batched_worlds_equal_single_world_environments():
    B, seed, steps = 4, 11, 150
    vec = multipick.make_vec_env("pick", num_envs=B, seed=seed)
    singles = [multipick.make_env("pick", seed=seed + i) for i in range(B)]
    obs, _ = vec.reset(seed=seed)
    single_obs = [env.reset(seed=seed + i)[0]["picker"] for i, env in enumerate(singles)]
    for i in range(B):
        assert np.allclose(obs["picker"][i].numpy(), single_obs[i], atol=1e-5)
    generator = torch.Generator().manual_seed(0)
    finished = 0
    for _ in range(steps):
        action = torch.rand(B, 4, generator=generator) * 2 - 1
        obs, rewards, terms, truncs, infos = vec.step({"picker": action})
        for i, env in enumerate(singles):
            s_obs, s_rew, s_term, s_trunc, s_info = env.step({"picker": action[i].numpy()})
            assert rewards["picker"][i].item() == pytest.approx(s_rew["picker"], abs=1e-5)
            assert bool(terms["picker"][i]) == s_term["picker"] and bool(truncs["picker"][i]) == s_trunc["picker"]
            for name in REWARD_TERMS:
                assert infos["picker"]["reward_terms"][name][i].item() == pytest.approx(
                    s_info["picker"]["reward_terms"][name], abs=1e-5
                )
            if not env.agents:  # the batched world has reset itself in place: so does the single one
                finished += 1
                s_obs, _ = env.reset()
            assert np.allclose(obs["picker"][i].numpy(), s_obs["picker"], atol=1e-4)
    assert finished > 0  # the comparison crossed at least one reset


def test_partial_reset_touches_only_the_finished_worlds():
    B = 6
    env = multipick.make_vec_env("pick", num_envs=B, seed=3)
    env.reset()
    world = env.world
    for _ in range(3):
        env.step({"picker": torch.zeros(B, 4)})
    world.stem_point[2] = world.tool_point[2, 0]  # world 2 reaches its target on the next step
    before = {
        "stem": world.stem_point.clone(),
        "centre": world.obstacles.centre.clone(),
        "episode": world.episode.clone(),
        "q": world.q.clone(),
    }
    action = torch.full((B, 4), 0.0)
    _, rewards, terms, _, infos = env.step({"picker": action})
    assert terms["picker"].tolist() == [i == 2 for i in range(B)]
    assert bool(infos["picker"]["episode"]["success"][2])
    others = [i for i in range(B) if i != 2]
    assert torch.equal(world.stem_point[others], before["stem"][others])
    assert torch.equal(world.obstacles.centre[others], before["centre"][others])
    assert torch.equal(world.episode[others], before["episode"][others])
    assert torch.equal(world.q[others], before["q"][others])
    assert env.steps[others].tolist() == [4] * (B - 1)
    assert world.episode[2] == before["episode"][2] + 1 and env.steps[2] == 0
    assert torch.equal(world.q[2], world.start_q)
    assert not torch.equal(world.stem_point[2], before["stem"][2])


def test_reaching_pays_k2_and_ends_the_episode():
    env = multipick.make_vec_env("pick", num_envs=2, seed=0, k2=7.5)
    env.world.stem_point[0] = env.world.tool_point[0, 0]
    _, rewards, terms, truncs, infos = env.step({"picker": torch.zeros(2, 4)})
    assert infos["picker"]["reward_terms"]["goal"][0].item() == pytest.approx(7.5)
    assert terms["picker"].tolist() == [True, False] and not truncs["picker"].any()
    assert infos["picker"]["episode"]["success"].tolist() == [True, False]


def test_rigid_contact_pays_k_obs_and_ends_the_episode():
    env = multipick.make_vec_env("pick", num_envs=2, seed=0, k_obs=-9.0)
    world = env.world
    world.obstacles.centre[0, 0] = world.tool_point[0, 0]
    world.obstacles.half_extents[0, 0] = 0.03
    world.obstacles.present[0, 0] = True
    world.obstacles.flexible[0, 0] = False
    _, rewards, terms, _, infos = env.step({"picker": torch.zeros(2, 4)})
    assert infos["picker"]["reward_terms"]["collision"][0].item() == pytest.approx(-9.0)
    assert terms["picker"].tolist() == [True, False]
    assert infos["picker"]["episode"]["collided"].tolist() == [True, False]
    assert not infos["picker"]["episode"]["success"][0]


def _leaf_on_the_tool(env, flexible):
    world = env.world
    tool = world.tool_point[0, 0]
    world.obstacles.centre[0, 0] = tool + torch.tensor([0.0, 0.0, 0.01])
    world.obstacles.half_extents[0, 0] = torch.tensor([0.05, 0.05, 0.005])
    world.obstacles.rotation[0, 0] = torch.eye(3)
    world.obstacles.present[0, 0] = True
    world.obstacles.flexible[0, 0] = flexible


def test_flexible_contact_is_penalised_but_not_terminal():
    env = multipick.make_vec_env("pick", num_envs=1, seed=0, flexible=True, k_flex=-20.0, k_obs=-10.0)
    _leaf_on_the_tool(env, flexible=True)
    _, _, terms, _, infos = env.step({"picker": torch.zeros(1, 4)})
    _, penetration = env.world.contacts()
    penalty = infos["picker"]["reward_terms"]["collision"][0].item()
    assert not terms["picker"][0]
    assert 0.0 < penetration[0, 0].item() < 0.1
    assert penalty == pytest.approx(-20.0 * penetration[0, 0].item(), rel=1e-5)
    # The same leaf, rigid, ends the episode
    env = multipick.make_vec_env("pick", num_envs=1, seed=0, flexible=True, k_obs=-10.0)
    _leaf_on_the_tool(env, flexible=False)
    _, _, terms, _, infos = env.step({"picker": torch.zeros(1, 4)})
    assert terms["picker"][0] and infos["picker"]["reward_terms"]["collision"][0].item() == pytest.approx(-10.0)
    # Outside flexible mode even a leaf is rigid
    env = multipick.make_vec_env("pick", num_envs=1, seed=0, k_obs=-10.0)
    _leaf_on_the_tool(env, flexible=True)
    _, _, terms, _, infos = env.step({"picker": torch.zeros(1, 4)})
    assert terms["picker"][0] and infos["picker"]["reward_terms"]["collision"][0].item() == pytest.approx(-10.0)


def test_truncation_at_the_step_limit():
    env = multipick.make_vec_env("pick", num_envs=3, seed=0, max_steps=5, num_obstacles=0, min_obstacles=0)
    for _ in range(5):
        _, _, terms, truncs, infos = env.step({"picker": torch.zeros(3, 4)})
    assert truncs["picker"].all() and not terms["picker"].any()
    assert infos["picker"]["episode"]["steps"].tolist() == [5, 5, 5]
    assert env.steps.tolist() == [0, 0, 0]


# ---------------------------------------------------------------------- configuration
def test_overrides_reject_unknown_fields_and_bad_values():
    with pytest.raises(ValueError, match="unknown task field 'num_obstacle'"):
        multipick.make_env("pick", num_obstacle=3)
    with pytest.raises(ValueError, match="obstacle_reward='fancy'.*'directional', 'apf'"):
        multipick.make_env("pick", obstacle_reward="fancy")
    with pytest.raises(ValueError, match="num_obstacles"):
        multipick.make_vec_env("pick", num_envs=2, num_obstacles=-1)
    with pytest.raises(ValueError, match="observations"):
        multipick.make_env("pick", observations="everything")
    with pytest.raises(ValueError, match="unknown task 'harvest'"):
        multipick.make_env("harvest")
    with pytest.raises(ValueError, match="max_steps"):
        multipick.make_env("pick", max_steps="long")
    with pytest.raises(ValueError, match="num_envs"):
        multipick.make_vec_env("pick", num_envs=0)
    with pytest.raises(ValueError, match="seed"):
        multipick.make_env("pick", seed="tomorrow")
    with pytest.raises(ValueError, match="device='gpu0'"):
        multipick.make_vec_env("pick", num_envs=2, device="gpu0")


def test_apf_reward_is_selectable():
    env = multipick.make_vec_env("pick", num_envs=16, seed=0, obstacle_reward="apf", rho=0.3, k_r=0.01)
    total = 0.0
    for _ in range(20):
        _, _, _, _, infos = env.step({"picker": torch.zeros(16, 4)})
        total += infos["picker"]["reward_terms"]["obstacle"].sum().item()
    assert total < 0  # standing still near obstacles costs under APF


def test_observation_layout_names_the_features():
    for observations in ("minimal", "paper", "default", "full"):
        env = multipick.make_vec_env("pick", num_envs=8, seed=4, observations=observations)
        obs, _ = env.reset()
        for _ in range(3):
            obs, *_ = env.step({"picker": torch.rand(8, 4) * 2 - 1})
        layout = {name: slice(start, stop) for name, start, stop in env.observer.agent_layout()}
        assert max(s.stop for s in layout.values()) == env.observation_dim
        world, o = env.world, obs["picker"]
        alive = env.steps > 0  # worlds that did not just reset
        to_target = world.stem_point - world.tool_point[:, 0]
        assert torch.allclose(o[alive][:, layout["to_target"]], to_target[alive], atol=1e-5)
        assert torch.allclose(o[:, layout["joint_sin"]], torch.sin(world.q[:, 0]), atol=1e-6)
        if observations in ("default", "full"):
            assert torch.allclose(o[:, layout["tool"]], world.tool_point[:, 0], atol=1e-6)
            assert torch.equal(o[:, layout["role"]], torch.tensor([[1.0, 0.0]]).expand(8, 2))
            present = world.obstacles.present.sum(dim=1).float()
            listed = sum(o[:, layout[f"obstacle_{i}_present"]].squeeze(-1) for i in range(env.config.nearest_obstacles))
            assert torch.equal(listed, present.clamp_max(env.config.nearest_obstacles))
    critic = {name: slice(start, stop) for name, start, stop in env.observer.critic_layout()}
    state = env.critic_state()
    assert state.shape == (8, env.critic_dim) == (8, max(s.stop for s in critic.values()))
    assert torch.allclose(state[:, critic["picker_tool"]], world.tool_point[:, 0], atol=1e-6)
