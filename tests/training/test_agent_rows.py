"""The rsl-rl adapter: one row per (world, agent), a role input, a critic group, time-outs, episode logs."""

import pytest
import torch

import multipick
from multipick.env.vec_env import REWARD_TERMS
from multipick.training.agent_rows import (
    AgentRowsEnv,
    EpisodeTotals,
    standardized_per_agent,
)


def make(task="dual", worlds=3, **overrides):
    return AgentRowsEnv(multipick.make_vec_env(task, num_envs=worlds, seed=11, **overrides))


def test_rows_are_world_major_agent_minor():
    env = make()
    vec = env.env
    obs = env.get_observations()
    assert env.num_envs == 6 and env.num_actions == vec.action_dim
    assert obs["policy"].shape == (6, vec.observation_dim)
    assert obs["critic"].shape == (6, vec.observation_dim + vec.critic_dim)
    per_agent = vec.observations()
    for w in range(3):
        for a, agent in enumerate(vec.agents):
            assert torch.equal(obs["policy"][2 * w + a], per_agent[agent][w])
    # The critic sees the agent's own observation and the same global state for both agents of a world
    assert torch.equal(obs["critic"][0, vec.observation_dim :], obs["critic"][1, vec.observation_dim :])


def test_role_input_tells_the_agents_apart():
    env = make()
    start, stop = dict((n, (a, b)) for n, a, b in env.env.observer.agent_layout())["role"]
    roles = env.get_observations()["policy"][:, start:stop]
    assert torch.equal(roles[0::2], torch.tensor([[1.0, 0.0]]).expand(3, 2))
    assert torch.equal(roles[1::2], torch.tensor([[0.0, 1.0]]).expand(3, 2))


def test_actions_reach_the_right_arm_and_rewards_come_back_per_row():
    env = make()
    reference = multipick.make_vec_env("dual", num_envs=3, seed=11)
    actions = torch.rand(6, env.num_actions) * 2 - 1
    _, rewards, dones, extras = env.step(actions)
    _, expected, _, _, _ = reference.step({"picker": actions[0::2], "collector": actions[1::2]})
    assert torch.equal(rewards[0::2], expected["picker"]) and torch.equal(rewards[1::2], expected["collector"])
    assert dones.shape == (6,) and extras["time_outs"].shape == (6,)


def test_time_outs_mark_truncated_worlds_and_episode_log_counts_them():
    env = make("pick", worlds=4, max_steps=3, num_obstacles=0, min_obstacles=0)
    zero = torch.zeros(4, env.num_actions)
    for _ in range(2):
        _, _, dones, extras = env.step(zero)
        assert not dones.any() and "log" not in extras
    _, _, dones, extras = env.step(zero)
    assert dones.all() and torch.equal(extras["time_outs"], torch.ones(4))
    log = extras["log"]
    assert log["Episode/steps"].tolist() == [3.0] * 4
    assert set(f"Reward/picker/{t}" for t in ("goal", "obstacle", "time", "collision", "team", "total")) <= set(log)
    totals = env.episode_totals.pop()
    assert totals[0] == 4 and totals[1] == 0  # four episodes, none a success
    assert torch.allclose(totals[6], log["Reward/picker/total"].sum().double())
    assert torch.allclose(totals[7:12], torch.stack([log[f"Reward/picker/{t}"].sum() for t in REWARD_TERMS]).double())
    assert env.episode_totals.pop().abs().sum() == 0  # cleared


def test_episode_log_holds_only_the_worlds_whose_episode_ends():
    totals = EpisodeTotals(("picker", "collector"), torch.device("cpu"))
    done = torch.tensor([True, False, True, False, False])
    values = torch.arange(5, dtype=torch.float32)
    episode = {"done": done, "success": done & (values < 1), "collided": done & (values > 1), "steps": values * 10,
               "bunches_placed": values, "blocked_moves": values * 2, "path_length": values / 10, **{term: values + t for t, term in enumerate(REWARD_TERMS)}}  # fmt: skip
    log = totals.add({"picker": {"episode": episode}, "collector": {"episode": episode}})
    assert log["Episode/steps"].tolist() == [0.0, 20.0]
    assert log["Episode/success"].tolist() == [1.0, 0.0] and log["Episode/collision"].tolist() == [0.0, 1.0]
    assert log["Episode/collector_path_length"].tolist() == pytest.approx([0.0, 0.2])
    assert log["Reward/picker/total"].tolist() == [sum(range(len(REWARD_TERMS))), sum(2 + t for t in range(len(REWARD_TERMS)))]
    counts = totals.pop()
    assert counts[:6].tolist() == [2.0, 1.0, 1.0, 20.0, 2.0, 4.0]  # episodes, successes, collisions, steps, bunches, blocked
    assert log["Episode/blocked_moves"].tolist() == [0.0, 4.0]


def test_random_initial_episode_lengths_set_each_worlds_step_count_and_its_time_out():
    env = make("pick", worlds=4, max_steps=10, num_obstacles=0, min_obstacles=0)
    env.episode_length_buf = torch.tensor([0, 9, 5, 7])  # one row per world in pick
    assert env.env.steps.tolist() == [0, 9, 5, 7] and torch.equal(env.episode_length_buf, env.env.steps)
    progress = env.get_observations()["policy"]
    assert torch.equal(progress, env._collect_observations(env.env.observations())["policy"])  # they see it
    _, _, dones, extras = env.step(torch.zeros(4, env.num_actions))
    assert dones.tolist() == [False, True, False, False] and extras["time_outs"].tolist() == [0.0, 1.0, 0.0, 0.0]
    two_arms = make("dual", worlds=2)
    two_arms.episode_length_buf = torch.tensor([3, 3, 8, 8])  # both rows of a world: one episode
    assert two_arms.env.steps.tolist() == [3, 8]
    with pytest.raises(ValueError, match=r"episode lengths must lie in \[0, 10\)"):
        env.episode_length_buf = torch.tensor([0, 10, 0, 0])


def test_advantages_standardised_per_agent_keep_each_agents_order():
    steps, worlds, agents = 4, 5, 2
    advantages = torch.randn(steps, worlds * agents, 1, generator=torch.Generator().manual_seed(0))
    advantages[:, 1::2] = advantages[:, 1::2] * 30.0 + 7.0  # the second agent's spread and mean far larger
    out = standardized_per_agent(advantages, agents)
    assert out.shape == advantages.shape
    for a in range(agents):
        rows, raw = out[:, a::agents], advantages[:, a::agents]  # agent a of every world
        assert abs(rows.mean().item()) < 1e-5 and abs(rows.std().item() - 1.0) < 1e-5
        assert torch.allclose(rows, (raw - raw.mean()) / raw.std(), atol=1e-5)
