"""Every task as a PettingZoo ParallelEnv and as the batched environment: the same contract."""

import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test, parallel_seed_test

import multipick
from multipick.env.vec_env import REWARD_TERMS

TASKS = ("pick", "dual", "collect")
AGENTS = {"pick": ["picker"], "dual": ["picker", "collector"], "collect": ["collector"]}


def _random_actions(env, rng):
    return {agent: rng.uniform(-1, 1, env.action_space(agent).shape).astype(np.float32) for agent in env.agents}


# ---------------------------------------------------------------------- PettingZoo
@pytest.mark.parametrize("task", TASKS)
def test_parallel_api_test_passes(task):
    parallel_api_test(multipick.make_env(task, seed=0), num_cycles=300)


@pytest.mark.parametrize("task", TASKS)
def test_pettingzoo_seed_test_passes(task):
    parallel_seed_test(lambda: multipick.make_env(task, seed=0))


@pytest.mark.parametrize("task", TASKS)
def test_spaces_and_agents(task):
    env = multipick.make_env(task, seed=0)
    assert env.possible_agents == AGENTS[task]
    for agent in env.possible_agents:
        space = env.action_space(agent)
        assert space.shape == (4,) and float(space.low.min()) == -1.0 and float(space.high.max()) == 1.0
    obs, infos = env.reset(seed=3)
    assert all(obs[agent].dtype == np.float32 for agent in env.possible_agents)
    assert env.state().shape == env.state_space.shape


def test_the_default_task_is_dual():
    assert multipick.make_env(seed=0).possible_agents == ["picker", "collector"]
    assert multipick.make_vec_env(num_envs=2).agents == ("picker", "collector")


@pytest.mark.parametrize("task", TASKS)
def test_observations_stay_inside_the_space_across_resets(task):
    for observations in ("default", "minimal", "paper", "full"):
        env = multipick.make_env(task, seed=1, observations=observations)
        rng = np.random.default_rng(0)
        obs, _ = env.reset(seed=1)
        for step in range(250):
            for agent in env.possible_agents:
                assert env.observation_space(agent).contains(obs[agent]), (observations, agent, step)
            assert env.state_space.contains(env.state())
            if not env.agents:
                obs, _ = env.reset()
            else:
                obs, *_ = env.step(_random_actions(env, rng))


@pytest.mark.parametrize("task", TASKS)
def test_multi_step_determinism_over_300_steps_with_resets(task):
    envs = [multipick.make_env(task, seed=7) for _ in range(2)]
    rngs = [np.random.default_rng(5) for _ in range(2)]
    first = [env.reset(seed=7)[0] for env in envs]
    for agent in envs[0].possible_agents:
        assert np.array_equal(first[0][agent], first[1][agent])
    for _ in range(300):
        outputs = []
        for env, rng in zip(envs, rngs):
            if not env.agents:
                outputs.append((env.reset()[0],))
            else:
                outputs.append(env.step(_random_actions(env, rng)))
        a, b = outputs
        assert len(a) == len(b)
        for agent in envs[0].possible_agents:
            assert np.array_equal(a[0][agent], b[0][agent])
        if len(a) > 1:
            assert a[1] == b[1] and a[2] == b[2] and a[3] == b[3] and a[4] == b[4]


@pytest.mark.parametrize("task", TASKS)
def test_reward_terms_sum_to_the_reward_and_episode_sums_match(task):
    env = multipick.make_env(task, seed=2)
    rng = np.random.default_rng(2)
    env.reset(seed=2)
    agents = env.possible_agents
    sums = {agent: dict.fromkeys(REWARD_TERMS, 0.0) for agent in agents}
    path = dict.fromkeys(agents, 0.0)
    steps = 0
    while env.agents:
        tool = env.world.tool_point[0].clone()
        _, rewards, _, _, infos = env.step(_random_actions(env, rng))
        for i, agent in enumerate(agents):
            path[agent] += (env.world.tool_point[0, i] - tool[i]).norm().item()
            parts = infos[agent]["reward_terms"]
            assert set(parts) == set(REWARD_TERMS)
            assert sum(parts.values()) == pytest.approx(rewards[agent], abs=1e-5)
            for name in REWARD_TERMS:
                sums[agent][name] += parts[name]
        steps += 1
    for agent in agents:
        episode = infos[agent]["episode"]
        assert episode["steps"] == steps
        assert episode["path_length"] == pytest.approx(path[agent], rel=1e-4)
        for name in REWARD_TERMS:
            assert episode[name] == pytest.approx(sums[agent][name], abs=1e-4)
        assert {"success", "collided", "steps", "path_length", "bunches_cut", "bunches_placed"} <= set(episode)


# ---------------------------------------------------------------------- batched
@pytest.mark.parametrize("task", TASKS)
def test_batched_worlds_equal_single_world_environments(task):
    B, seed, steps = 4, 11, 150
    vec = multipick.make_vec_env(task, num_envs=B, seed=seed)
    singles = [multipick.make_env(task, seed=seed + i) for i in range(B)]
    agents = list(vec.agents)
    obs, _ = vec.reset(seed=seed)
    single_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(singles)]
    for i in range(B):
        for agent in agents:
            assert np.allclose(obs[agent][i].numpy(), single_obs[i][agent], atol=1e-5)
    generator = torch.Generator().manual_seed(0)
    finished = 0
    for _ in range(steps):
        actions = {agent: torch.rand(B, 4, generator=generator) * 2 - 1 for agent in agents}
        obs, rewards, terms, truncs, infos = vec.step(actions)
        for i, env in enumerate(singles):
            s_obs, s_rew, s_term, s_trunc, s_info = env.step({agent: actions[agent][i].numpy() for agent in agents})
            for agent in agents:
                assert rewards[agent][i].item() == pytest.approx(s_rew[agent], abs=1e-5)
                assert bool(terms[agent][i]) == s_term[agent] and bool(truncs[agent][i]) == s_trunc[agent]
                for name in REWARD_TERMS:
                    assert infos[agent]["reward_terms"][name][i].item() == pytest.approx(
                        s_info[agent]["reward_terms"][name], abs=1e-5
                    )
            if not env.agents:  # the batched world has reset itself in place: so does the single one
                finished += 1
                s_obs, _ = env.reset()
            for agent in agents:
                assert np.allclose(obs[agent][i].numpy(), s_obs[agent], atol=1e-4)
    assert finished > 0  # the comparison crossed at least one reset


@pytest.mark.parametrize("task", TASKS)
def test_partial_reset_touches_only_the_finished_worlds(task):
    B = 6
    env = multipick.make_vec_env(task, num_envs=B, seed=3, max_steps=50)
    env.reset()
    world = env.world
    zeros = {agent: torch.zeros(B, 4) for agent in env.agents}
    for _ in range(3):
        env.step(zeros)
    env.steps[2] = env.config.max_steps - 1  # world 2 runs out of time on the next step
    before = {
        "stem": world.stem_point.clone(),
        "centre": world.obstacles.centre.clone(),
        "episode": world.episode.clone(),
        "q": world.q.clone(),
        "carrying": world.carrying.clone(),
    }
    _, _, terms, truncs, infos = env.step(zeros)
    agent = env.agents[0]
    assert truncs[agent].tolist() == [i == 2 for i in range(B)] and not terms[agent].any()
    assert infos[agent]["episode"]["done"].tolist() == [i == 2 for i in range(B)]
    others = [i for i in range(B) if i != 2]
    assert torch.equal(world.stem_point[others], before["stem"][others])
    assert torch.equal(world.obstacles.centre[others], before["centre"][others])
    assert torch.equal(world.episode[others], before["episode"][others])
    assert torch.equal(world.q[others], before["q"][others])
    assert torch.equal(world.carrying[others], before["carrying"][others])
    assert env.steps[others].tolist() == [4] * (B - 1)
    assert world.episode[2] == before["episode"][2] + 1 and env.steps[2] == 0
    assert torch.equal(world.q[2], world.episode_start_q[2])
    assert not torch.equal(world.stem_point[2], before["stem"][2])


def test_a_failed_scene_comes_back_up_to_replay_failed_times_in_a_row():
    env = multipick.make_vec_env("pick", num_envs=16, seed=3, max_steps=30)
    env.replay_failed_scenes(2)
    generator = torch.Generator().manual_seed(0)
    replays = torch.zeros(16, dtype=torch.long)  # the times each world's scene has come again so far
    played_again = new_after_two = 0
    for _ in range(150):
        stem, stream_episode = env.world.stem_point.clone(), env.world.episode.clone()
        _, _, _, _, infos = env.step({a: torch.rand(16, env.action_dim, generator=generator) * 2 - 1 for a in env.agents})
        episode = infos["picker"].get("episode")
        if episode is None:
            continue
        for w in episode["done"].nonzero().flatten().tolist():
            again = not bool(episode["success"][w]) and replays[w] < 2
            assert bool(env.world.episode[w] == stream_episode[w]) == again  # the stream waits
            assert torch.equal(env.world.stem_point[w], stem[w]) == again  # the same scene
            new_after_two += int(not again and replays[w] == 2)
            played_again += int(again)
            replays[w] = replays[w] + 1 if again else 0
    assert played_again > 20 and new_after_two > 5
    with pytest.raises(ValueError, match="replay_failed=-1 is out of range"):
        env.replay_failed_scenes(-1)


def test_a_forgiven_contact_pays_k_obs_undoes_the_move_and_the_next_one_ends_the_episode():
    env = multipick.make_vec_env("pick", num_envs=64, seed=5, max_steps=200)
    env.forgive_contacts(2)
    k_obs = env.config.rewards.k_obs
    generator = torch.Generator().manual_seed(0)
    direction = torch.rand(64, env.action_dim, generator=generator) * 2 - 1  # each world keeps pushing one way
    contacts = torch.zeros(64, dtype=torch.long)
    forgiven = ended_by_contact = 0
    for _ in range(200):
        q_before = env.world.q.clone()
        _, rewards, terminations, _, infos = env.step({"picker": direction})
        touched = infos["picker"]["reward_terms"]["collision"] == k_obs  # (B,)
        for w in touched.nonzero().flatten().tolist():
            contacts[w] += 1
            if contacts[w] <= 2:  # forgiven: the arm stands where it stood, touching nothing, and plays on
                forgiven += 1
                assert not bool(terminations["picker"][w])
                assert torch.equal(env.world.q[w], q_before[w]) and not bool(env.world.rigid_contact[w].any())
            else:
                ended_by_contact += 1
                assert bool(terminations["picker"][w])
                episode = infos["picker"]["episode"]
                assert bool(episode["collided"][w]) and not bool(episode["success"][w])
                contacts[w] = 0
        episode = infos["picker"].get("episode")
        if episode is not None:  # an episode that ended otherwise starts its count afresh
            for w in episode["done"].nonzero().flatten().tolist():
                if bool(episode["success"][w]):
                    assert contacts[w] == 0  # a forgiven contact is no success
                contacts[w] = 0
    assert forgiven > 20 and ended_by_contact > 5
    with pytest.raises(ValueError, match="forgive_contacts=-1 is out of range"):
        env.forgive_contacts(-1)


def test_a_blocked_move_is_not_made_costs_the_arm_that_would_touch_and_the_episode_goes_on():
    env = multipick.make_vec_env("dual", num_envs=64, seed=5, max_steps=120)
    env.block_contacts(-0.5)
    generator = torch.Generator().manual_seed(0)
    direction = {agent: torch.rand(64, env.action_dim, generator=generator) * 2 - 1 for agent in env.agents}
    blocked = 0
    for _ in range(120):
        q_before = env.world.q.clone()
        would_touch = env.world.contact_if_moved(torch.stack([direction[a] for a in env.agents], dim=1)[:, None])[:, 0]  # (B, A)
        _, _, terminations, truncations, infos = env.step(direction)
        cost = torch.stack([infos[agent]["reward_terms"]["collision"] for agent in env.agents], dim=1)  # (B, A)
        stopped = would_touch.any(dim=-1)
        assert torch.equal(cost, torch.where(would_touch, -0.5, 0.0))  # the arm that would touch pays (dual: contact)
        assert not bool(terminations["picker"][stopped & ~truncations["picker"]].any())  # the episode goes on
        ended = terminations["picker"] | truncations["picker"]
        kept = stopped & ~ended  # worlds that were not reset by this step
        assert torch.equal(env.world.q[kept], q_before[kept])  # the arms stand where they stood
        assert not bool(env.world.rigid_contact.any())  # nothing ever touches
        blocked += int(stopped.sum())
        episode = infos["picker"].get("episode")
        if episode is not None:
            assert not bool(episode["collided"][episode["done"]].any())
    assert blocked > 50
    with pytest.raises(ValueError, match="block_contacts=0.5 is out of range"):
        env.block_contacts(0.5)
    with pytest.raises(ValueError, match="exclude each other"):
        env.forgive_contacts(2)
    env.block_contacts(None)  # off again: the next contact ends its episode
    for _ in range(40):
        _, _, terminations, _, infos = env.step(direction)
        touched = infos["picker"]["reward_terms"]["collision"] == env.config.rewards.k_obs
        assert bool(terminations["picker"][touched].all())


def test_a_margin_blocks_the_moves_that_come_nearer_an_obstacle_inside_it_and_no_others():
    margin = 0.01
    env = multipick.make_vec_env("dual", num_envs=64, seed=5, max_steps=120)
    env.block_contacts(-0.5, margin)
    direction = {agent: torch.rand(64, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1 for agent in env.agents}
    inside = 0
    for _ in range(120):
        before = env.world.obstacle_clearance()  # (B, A)
        q_before = env.world.q.clone()
        moves = torch.stack([direction[a] for a in env.agents], dim=1)
        would_touch = env.world.contact_if_moved(moves[:, None])[:, 0]  # (B, A)
        _, _, terminations, truncations, infos = env.step(direction)
        cost = torch.stack([infos[agent]["reward_terms"]["collision"] for agent in env.agents], dim=1)  # (B, A)
        ended = terminations["picker"] | truncations["picker"]
        paid = cost == -0.5  # (B, A) the arms whose move was blocked
        assert bool(paid[would_touch].all())  # every contact is still blocked
        stopped = paid.any(dim=-1) & ~ended
        assert torch.equal(env.world.q[stopped], q_before[stopped])
        made = ~paid.any(dim=-1) & ~ended  # moves made: none ends nearer than the margin and nearer than it stood
        after = env.world.obstacle_clearance()
        assert not bool(((after < margin) & (after < before))[made].any())
        assert not bool(env.world.rigid_contact.any())
        inside += int((paid & ~would_touch).sum())
    assert inside > 10  # moves blocked by the margin alone
    with pytest.raises(ValueError, match="block_margin=0.01 needs block_contacts"):
        env.block_contacts(None, 0.01)
    with pytest.raises(ValueError, match="block_margin"):
        env.block_contacts(-0.5, 0.2)


def test_a_blocked_move_pays_the_collision_share_of_its_episode():
    env = multipick.make_vec_env("dual", num_envs=64, seed=5, max_steps=120)
    env.block_contacts(-0.5)
    env.scale_collisions(0.25, restart=True)  # a training ramp's first share, the episodes under way too
    direction = {agent: torch.rand(64, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1 for agent in env.agents}
    blocked = 0
    for _ in range(40):
        would_touch = env.world.contact_if_moved(torch.stack([direction[a] for a in env.agents], dim=1)[:, None])[:, 0]  # (B, A)
        _, _, _, _, infos = env.step(direction)
        cost = torch.stack([infos[agent]["reward_terms"]["collision"] for agent in env.agents], dim=1)  # (B, A)
        assert torch.equal(cost, torch.where(would_touch, -0.125, 0.0))
        blocked += int(would_touch.sum())
    assert blocked > 20


def test_an_episode_reports_how_many_of_its_moves_were_blocked():
    env = multipick.make_vec_env("dual", num_envs=64, seed=5, max_steps=30)
    env.block_contacts(-0.5)
    direction = {agent: torch.rand(64, env.action_dim, generator=torch.Generator().manual_seed(1)) * 2 - 1 for agent in env.agents}
    counted = torch.zeros(64, dtype=torch.int64)  # steps of the episode under way in which a move was blocked
    checked = 0
    for _ in range(70):
        would_touch = env.world.contact_if_moved(torch.stack([direction[a] for a in env.agents], dim=1)[:, None])[:, 0]
        counted += would_touch.any(dim=-1)
        _, _, _, _, infos = env.step(direction)
        episode = infos["picker"].get("episode")
        if episode is not None:
            ended = episode["done"]
            assert torch.equal(episode["blocked_moves"][ended], counted[ended])
            checked += int((counted[ended] > 0).sum())
            counted[ended] = 0
    assert checked > 5
    plain = multipick.make_vec_env("dual", num_envs=4, seed=5, max_steps=3)
    for _ in range(3):
        _, _, _, _, infos = plain.step({agent: torch.ones(4, plain.action_dim) for agent in plain.agents})
    assert int(infos["picker"]["episode"]["blocked_moves"].sum()) == 0  # nothing is blocked unless asked


def test_without_forgiven_contacts_the_first_contact_ends_the_episode():
    env = multipick.make_vec_env("pick", num_envs=64, seed=5, max_steps=200)
    direction = torch.rand(64, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
    ended = 0
    for _ in range(100):
        _, _, terminations, _, infos = env.step({"picker": direction})
        touched = infos["picker"]["reward_terms"]["collision"] < 0
        assert bool(terminations["picker"][touched].all())
        ended += int(touched.sum())
    assert ended > 5


def test_a_contact_pays_the_share_of_k_obs_its_episode_started_with():
    env = multipick.make_vec_env("pick", num_envs=64, seed=5, max_steps=200)
    k_obs = env.config.rewards.k_obs
    env.scale_collisions(0.25, restart=True)  # the episodes under way too
    share = torch.full((64,), 0.25)  # the share each world's current episode started with
    direction = torch.rand(64, env.action_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
    paid = {0.25: 0, 0.5: 0}
    for step in range(120):
        if step == 10:
            env.scale_collisions(0.5)  # only the episodes that start from now on
        _, _, _, _, infos = env.step({"picker": direction})
        collision = infos["picker"]["reward_terms"]["collision"]
        touched = collision < 0
        assert torch.equal(collision[touched], share[touched] * k_obs)
        for w in touched.nonzero().flatten().tolist():
            paid[float(share[w])] += 1
        episode = infos["picker"].get("episode")
        if episode is not None:
            share[episode["done"]] = env.collision_share
    assert paid[0.25] > 5 and paid[0.5] > 5
    with pytest.raises(ValueError, match="collision share=2.0 is out of range"):
        env.scale_collisions(2.0)


def test_with_progress_guidance_the_goal_terms_sum_to_the_distance_gained():
    env = multipick.make_vec_env("pick", num_envs=32, seed=6, max_steps=400, guidance="progress", num_obstacles=0, min_obstacles=0)
    start = (env.targets - env.world.tool_point).norm(dim=-1)[:, 0]
    generator = torch.Generator().manual_seed(1)
    paid = torch.zeros(32)
    for _ in range(20):  # random moves, far from the stems: no reach, no reset
        _, _, terminations, truncations, infos = env.step({"picker": torch.rand(32, env.action_dim, generator=generator) * 2 - 1})
        assert not bool((terminations["picker"] | truncations["picker"]).any())
        paid += infos["picker"]["reward_terms"]["goal"]
    gained = start - (env.targets - env.world.tool_point).norm(dim=-1)[:, 0]
    torch.testing.assert_close(paid, env.config.rewards.k1 * gained, rtol=1e-4, atol=1e-4)
    assert bool((env.best_distance[:, 0] <= start + 1e-6).all())  # D_min is still tracked for the observations


def test_with_a_hold_pull_a_wait_within_tolerance_pays_its_progress_toward_the_target():
    env = multipick.make_vec_env("dual", num_envs=8, seed=3, k_hold=20.0)
    world, picker = env.world, env.agents.index("picker")
    q = world.q.clone()
    q[:, picker] = world.goal_q[:, 0, picker]  # the picker at its first stem, the collector at its start
    world.place_arms(torch.arange(8), q)
    still = {agent: torch.zeros(8, env.action_dim) for agent in env.agents}
    _, _, _, _, infos = env.step(still)
    assert torch.allclose(infos["picker"]["reward_terms"]["goal"], torch.full((8,), env.config.rewards.k2))  # reached: k2 once
    generator = torch.Generator().manual_seed(0)
    for _ in range(3):  # small moves that stay within tolerance: no cut without the collector
        before = (env.targets - world.tool_point).norm(dim=-1)[:, picker]
        moves = dict(still, picker=(torch.rand(8, env.action_dim, generator=generator) * 2 - 1) * 0.1)
        _, _, _, _, infos = env.step(moves)
        after = (env.targets - world.tool_point).norm(dim=-1)[:, picker]
        assert bool((after <= env.config.rewards.tol).all())
        torch.testing.assert_close(infos["picker"]["reward_terms"]["goal"], 20.0 * (before - after), rtol=1e-4, atol=1e-6)
