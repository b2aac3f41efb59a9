"""The safety shield: its contact test is the environment's, and it turns collisions into safe moves."""

import pytest
import torch

import multipick
from multipick.env.episodes import run_episodes
from multipick.planners.shield import SafetyShield, ShieldConfig
from runners.cli import main


def fresh_env(task: str, num_envs: int, seed: int = 3, **overrides):
    env = multipick.make_vec_env(task, num_envs=num_envs, seed=seed, **overrides)
    env.autoreset = False
    return env


@pytest.mark.parametrize("task", ["pick", "dual"])
def test_contact_if_moved_predicts_the_contact_of_the_move(task):
    env = fresh_env(task, 16)
    world = env.world
    generator = torch.Generator().manual_seed(1)
    predicted_contacts = 0
    ruled_out = 0
    for _ in range(60):
        speed = torch.rand(world.num_worlds, 3, 1, 1, generator=generator)  # small moves that the clearance rules out too
        candidates = torch.randn(world.num_worlds, 3, world.num_arms, world.n_joints, generator=generator).sign() * speed
        if world.collector is not None:  # a bunch taken or placed since the last move
            world.carrying.copy_(torch.rand(world.num_worlds, generator=generator) < 0.5)
        predicted = world.contact_if_moved(candidates)  # (B, 3, A)
        reach = world.move_reach(world.q.unsqueeze(1), world.moved_q(candidates)).sum(dim=-1)  # (B, 3)
        ruled_out += int((reach < world.clearance.amin(dim=-1, keepdim=True)).sum())
        some = torch.tensor([2, 5, 11])
        assert torch.equal(world.contact_if_moved(candidates[some], some), predicted[some])  # a subset of worlds
        world.move(candidates[:, 1])
        assert torch.equal(predicted[:, 1], world.rigid_contact)
        predicted_contacts += int(predicted.sum())
    assert predicted_contacts > 0  # contacts were predicted, not only their absence
    assert ruled_out > 0  # and moves were ruled safe by the clearance alone


def reckless_actor(obs, env_ids=None):
    """Full speed, always the same way for each world: it runs into whatever lies on its path."""
    rows = obs["picker"]
    return {"picker": torch.sin(13 * rows[:, :4].sum(-1, keepdim=True) + torch.arange(4)).sign()}


def test_the_shield_turns_every_pick_collision_into_a_safe_move():
    plain = run_episodes(fresh_env("pick", 12, max_steps=30), reckless_actor, act_on_running=True).stats["picker"]
    env = fresh_env("pick", 12, max_steps=30)
    shield = SafetyShield(env, reckless_actor, ShieldConfig(candidates=16))
    shielded = run_episodes(env, shield, act_on_running=True).stats["picker"]
    crashed = plain["collided"].bool()
    assert crashed.any()
    assert not shielded["collided"].bool().any()  # standing still is always safe in a still scene
    assert (shield.interventions[crashed] > 0).all()
    untouched = shield.interventions == 0  # no move replaced: the very same episode
    assert untouched.any()
    for key in ("success", "steps", "path_length"):
        assert torch.equal(plain[key][untouched], shielded[key][untouched]), key


class HalfChecked:
    """The reckless actor, saying that it checked the moves of the even-numbered worlds itself."""

    def __call__(self, obs, env_ids):
        return reckless_actor(obs)

    def checked_moves(self, env_ids):
        return env_ids % 2 == 0


def test_the_shield_does_not_test_the_moves_its_actor_checked():
    plain = run_episodes(fresh_env("pick", 12, max_steps=30), reckless_actor, act_on_running=True).stats["picker"]
    env = fresh_env("pick", 12, max_steps=30)
    shield = SafetyShield(env, HalfChecked(), ShieldConfig(candidates=16))
    shielded = run_episodes(env, shield, act_on_running=True).stats["picker"]
    even = torch.arange(12) % 2 == 0
    assert (shield.interventions[even] == 0).all()  # never tested, so never replaced: the plain episodes
    for key in ("success", "collided", "steps", "path_length"):
        assert torch.equal(plain[key][even], shielded[key][even]), key
    assert plain["collided"][even].bool().any()  # the actor's word is taken, even where it was wrong
    assert (shield.interventions[~even] > 0).any() and not shielded["collided"][~even].bool().any()


class Told:
    """The reckless actor, recording the worlds whose moves the shield says it replaced."""

    def __init__(self, num_worlds):
        self.replaced = torch.zeros(num_worlds, dtype=torch.int64)

    def __call__(self, obs, env_ids):
        return reckless_actor(obs)

    def replaced_moves(self, env_ids):
        assert env_ids.unique().numel() == env_ids.numel()
        self.replaced[env_ids] += 1


def test_the_shield_tells_its_actor_every_move_it_replaced():
    env = fresh_env("pick", 12, max_steps=30)
    actor = Told(12)
    shield = SafetyShield(env, actor, ShieldConfig(candidates=16))
    run_episodes(env, shield, act_on_running=True)
    assert shield.interventions.sum() > 0
    assert torch.equal(actor.replaced, shield.interventions)


def test_a_shield_that_stands_still_plays_the_episodes_of_blocked_training_moves():
    shielded_env = fresh_env("pick", 12, max_steps=30)
    shield = SafetyShield(shielded_env, reckless_actor, ShieldConfig(candidates=0))
    shielded = run_episodes(shielded_env, shield, act_on_running=True).stats["picker"]
    blocking_env = fresh_env("pick", 12, max_steps=30)
    blocking_env.block_contacts(-0.5)  # as --train block_contacts trains
    blocked = run_episodes(blocking_env, lambda obs, env_ids: reckless_actor(obs), act_on_running=True).stats["picker"]
    assert (shield.interventions > 0).any()
    for key in ("success", "collided", "steps", "path_length", "goal", "obstacle", "time"):
        assert torch.equal(shielded[key], blocked[key]), key
    assert torch.equal(blocked["collision"], -0.5 * shield.interventions.double())  # what the blocked moves cost


def test_a_safe_policy_passes_the_shield_unchanged():
    env = fresh_env("dual", 4)
    shield = SafetyShield(env, lambda obs, env_ids: {agent: torch.zeros(4, env.action_dim) for agent in env.agents})
    actions = shield(env.observations())
    assert set(actions) == set(env.agents) and all(bool((a == 0).all()) for a in actions.values())
    assert int(shield.interventions.sum()) == 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["evaluate", "--planner", "policy+shield"], "--planner policy+shield needs --checkpoint"),
        (["evaluate", "--planner", "apf", "--shield", "candidates=-1"], "candidates=-1 is out of range"),
        (["evaluate", "--planner", "apf", "--shield", "radius=1"], "--shield radius: unknown field; allowed: candidates"),
        (["evaluate", "--pipeline", "--planner", "policy+shield"], "--pipeline takes --planner policy, rrt-connect or apf"),
        (["evaluate", "--pipeline", "--planner", "policy+shield+rrt"], "--pipeline takes --planner policy, rrt-connect or apf"),
        (["evaluate", "--planner", "apf", "--fallback", "stall_steps=0"], "stall_steps=0 is out of range"),
        (["evaluate", "--planner", "apf", "--fallback", "blocked_steps=0"], "blocked_steps=0 is out of range"),
        (["evaluate", "--planner", "apf", "--fallback", "wait=3"], "--fallback wait: unknown field; allowed: stall_steps"),
        (["evaluate", "--task", "dual", "--planner", "policy+shield+rrt"], "needs --checkpoint"),
    ],
)
def test_bad_shield_input_is_one_line(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err


def test_play_puts_random_actions_behind_the_shield(capsys):
    assert main(["play", "--random", "--task", "pick", "--episodes", "6", "--shield"]) == 0
    summary = capsys.readouterr().out.strip().splitlines()[-1]
    assert "collision 0.0%" in summary and "the shield replaced" in summary
