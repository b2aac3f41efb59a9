"""The ``pick`` task: reaching, contacts, truncation, configuration, observation layout."""

import numpy as np
import pytest
import torch

import multipick
from multipick.geometry.distance import point_obb_signed_distance
from multipick.rewards import terms


def _random_actions(env, rng):
    return {agent: rng.uniform(-1, 1, env.action_space(agent).shape).astype(np.float32) for agent in env.agents}


# ---------------------------------------------------------------------- PettingZoo
def test_observation_sets_have_different_sizes():
    sizes = {name: multipick.make_env("pick", seed=0, observations=name).observation_space("picker").shape[0]
             for name in ("minimal", "paper", "default", "full")}
    assert sizes["minimal"] < sizes["paper"] < sizes["default"] < sizes["full"]
    assert sizes["minimal"] == 4 * 2 + 3 + 1


# ---------------------------------------------------------------------- batched
def test_reaching_pays_k2_and_ends_the_episode():
    env = multipick.make_vec_env("pick", num_envs=2, seed=0, k2=7.5)
    env.world.stem_point[0, 0] = env.world.tool_point[0, 0]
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
    with pytest.raises(ValueError, match="obstacle_reward='fancy'.*'directional', 'apf', 'closing'"):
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


def test_link_offsets_reach_from_each_link_to_the_obstacle_listed_beside_them():
    env = multipick.make_vec_env("dual", num_envs=16, seed=2, link_offsets=True)
    plain = multipick.make_vec_env("dual", num_envs=16, seed=2)
    M, L = env.config.nearest_obstacles, env.world.n_capsules
    assert env.observation_dim == plain.observation_dim + M * 3 * L
    for _ in range(8):
        actions = {agent: torch.rand(16, 4) * 2 - 1 for agent in env.agents}
        obs, *_ = env.step(actions)
    layout = {name: slice(start, stop) for name, start, stop in env.observer.agent_layout()}
    world = env.world
    checked = 0
    for a, agent in enumerate(env.agents):
        o = obs[agent]
        links = world.link_capsules[:, a]  # (B, L, 2, 3)
        for i in range(M):
            present = o[:, layout[f"obstacle_{i}_present"]].squeeze(-1) > 0
            centre = o[:, layout[f"obstacle_{i}_centre"]] + world.tool_point[:, a]  # which obstacle slot i lists
            slot = (world.obstacles.centre - centre[:, None]).norm(dim=-1).argmin(dim=1)  # (B,)
            rows = torch.arange(16)
            offsets = o[:, layout[f"obstacle_{i}_link_offsets"]].view(16, L, 3)
            gaps = o[:, layout[f"obstacle_{i}_link_gaps"]]
            # The closest point on each link, found densely along it, then the box point the offset reaches
            t = torch.linspace(0, 1, 2001)
            along = links[:, :, :1] + t[None, None, :, None] * (links[:, :, 1:] - links[:, :, :1])  # (B, L, T, 3)
            box = dict(centre=world.obstacles.centre[rows, slot], rotation=world.obstacles.rotation[rows, slot],
                       half_extents=world.obstacles.half_extents[rows, slot])  # fmt: skip
            d = point_obb_signed_distance(along, *(v[:, None, None] for v in box.values()))  # (B, L, T)
            best = d.argmin(dim=-1)  # (B, L)
            closest = along.gather(2, best[..., None, None].expand(-1, -1, 1, 3)).squeeze(2)  # (B, L, 3)
            reached = closest + offsets
            on_box = point_obb_signed_distance(reached, *(v[:, None] for v in box.values()))  # (B, L)
            outside = present[:, None] & (gaps > 0)
            assert torch.allclose(on_box[outside], torch.zeros(()), atol=2e-3)
            assert torch.allclose(offsets.norm(dim=-1)[outside], d.amin(dim=-1)[outside], atol=2e-3)
            assert torch.equal(offsets[~present], torch.zeros_like(offsets[~present]))
            checked += int(outside.sum())
    assert checked > 100
    with pytest.raises(ValueError, match="link_offsets.*'default' or 'full'.*'minimal'"):
        multipick.make_env("dual", observations="minimal", link_offsets=True)


def test_near_gaps_magnify_the_last_centimetres_of_each_listed_link_gap():
    env = multipick.make_vec_env("dual", num_envs=32, seed=4, near_gaps=True)
    plain = multipick.make_vec_env("dual", num_envs=32, seed=4)
    M, L = env.config.nearest_obstacles, env.world.n_capsules
    assert env.observation_dim == plain.observation_dim + M * L
    layout = {name: slice(start, stop) for name, start, stop in env.observer.agent_layout()}
    near_values = []
    for _ in range(6):
        actions = {agent: torch.rand(32, 4) * 2 - 1 for agent in env.agents}
        obs, *_ = env.step(actions)
        plain_obs, *_ = plain.step(actions)
        for agent in env.agents:
            for i in range(M):
                gaps = obs[agent][:, layout[f"obstacle_{i}_link_gaps"]]
                near = obs[agent][:, layout[f"obstacle_{i}_link_gaps_near"]]
                assert torch.allclose(near, (gaps / 0.05).clamp(-1, 1), atol=1e-6)
                near_values.append(near[(near > -1) & (near < 1)])
            # The other features are those of the same world without the option
            kept = torch.cat([obs[agent][:, s] for name, s in layout.items() if not name.endswith("_gaps_near")], dim=1)
            assert torch.allclose(kept, plain_obs[agent], atol=1e-6)
    assert torch.cat(near_values).numel() > 20  # some links within 5 cm of a listed obstacle
    with pytest.raises(ValueError, match="near_gaps.*'default' or 'full'.*'paper'"):
        multipick.make_env("dual", observations="paper", near_gaps=True)


def test_bunch_gaps_list_the_carried_bunchs_gap_to_each_listed_obstacle_in_the_collectors_rows():
    env = multipick.make_vec_env("dual", num_envs=64, seed=3, bunch_gaps=True)
    plain = multipick.make_vec_env("dual", num_envs=64, seed=3)
    M = env.config.nearest_obstacles
    assert env.observation_dim == plain.observation_dim + M
    layout = {name: slice(start, stop) for name, start, stop in env.observer.agent_layout()}
    # Every collector carries a bunch (the flag set by hand, alike in both batches)
    world = env.world
    world.carrying[:] = True
    plain.world.carrying[:] = True
    obs, *_ = env.step({agent: torch.zeros(64, 4) for agent in env.agents})
    plain_obs, *_ = plain.step({agent: torch.zeros(64, 4) for agent in env.agents})
    carrying, checked = world.carrying, 0
    for a, agent in enumerate(env.agents):
        tool = world.tool_point[:, a]  # (B, 3)
        for i in range(M):
            gap = obs[agent][:, layout[f"obstacle_{i}_bunch_gap"]].squeeze(-1)  # (B,)
            present = obs[agent][:, layout[f"obstacle_{i}_present"]].squeeze(-1) > 0
            assert torch.equal(gap[~present], torch.zeros_like(gap[~present]))
            if agent != "collector":
                assert torch.equal(gap[present], torch.ones_like(gap[present]))
                continue
            # The listed obstacle's slot, found by its centre relative to the tool
            centre = obs[agent][:, layout[f"obstacle_{i}_centre"]] + tool  # (B, 3)
            slot = (world.obstacles.centre - centre[:, None]).norm(dim=-1).argmin(dim=-1)  # (B,)
            expected = world.bunch_gap.gather(1, slot[:, None]).squeeze(-1).clamp_max(1.0)
            expected = torch.where(carrying, expected, torch.ones_like(expected))
            assert torch.allclose(gap[present], expected[present], atol=1e-5)
            checked += int((present & carrying).sum())
        kept = torch.cat([obs[agent][:, s] for name, s in layout.items() if not name.endswith("_bunch_gap")], dim=1)
        assert torch.allclose(kept, plain_obs[agent], atol=1e-6)
    assert checked > 50
    assert bool((world.bunch_gap[carrying] < 1.0).any())  # some carried bunches near an obstacle
    with pytest.raises(ValueError, match="bunch_gaps.*'default' or 'full'.*'minimal'"):
        multipick.make_env("dual", observations="minimal", bunch_gaps=True)


def test_apf_reward_is_selectable():
    env = multipick.make_vec_env("pick", num_envs=16, seed=0, obstacle_reward="apf", rho=0.3, k_r=0.01)
    total = 0.0
    for _ in range(20):
        _, _, _, _, infos = env.step({"picker": torch.zeros(16, 4)})
        total += infos["picker"]["reward_terms"]["obstacle"].sum().item()
    assert total < 0  # standing still near obstacles costs under APF


def test_closing_reward_pays_each_step_for_the_gaps_it_closed():
    env = multipick.make_vec_env("pick", num_envs=32, seed=3, obstacle_reward="closing", k_close=0.1, obstacle_clip=0.5)
    env.autoreset = False
    still = {agent: torch.zeros(32, 4) for agent in env.agents}
    _, _, _, _, infos = env.step(still)
    assert all(bool((infos[agent]["reward_terms"]["obstacle"] == 0).all()) for agent in env.agents)
    generator, paid = torch.Generator().manual_seed(0), 0.0
    for _ in range(30):
        before = env.world.obstacle_gap.clone()
        actions = {agent: torch.rand(32, 4, generator=generator) * 2 - 1 for agent in env.agents}
        _, _, _, _, infos = env.step(actions)
        expected = terms.obstacle_closing(before, env.world.obstacle_gap, 0.1, env.config.rewards.rho,
                                          env.config.rewards.eps, 0.5, env.world.solid)  # fmt: skip
        running = env.steps > 0  # worlds whose episode did not end (a reset redraws the gaps)
        for a, agent in enumerate(env.agents):
            term = infos[agent]["reward_terms"]["obstacle"]
            assert torch.allclose(term[running], expected[running, a], atol=1e-6)
            paid += term.sum().item()
    assert paid < 0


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
        to_target = world.stem_point[:, 0] - world.tool_point[:, 0]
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
