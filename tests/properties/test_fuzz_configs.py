"""Fuzzing the batched environment with random valid task configurations (``multipick.make_vec_env``).

For each task (``pick``, ``dual``, ``collect``) hypothesis draws overrides of real configuration
fields from sensible ranges (obstacle counts and kinds, the obstacle reward, the action step, the
target tolerance, episode length, observation set, bunches and the collection grid, …), builds a
batch of worlds and drives it for 700 steps (more than the longest episode drawn) with random actions: uniform in [-1, 1], with some
steps scaled out of range (up to ±5) and some entries at exactly ±5, which the environment must
clip. Every step, every world:

* observations, rewards, every reward term, the critic state and the episode statistics are finite;
* the reward terms sum to the reward;
* the arms stay inside their joint limits, and a world that did not reset moved each joint by the
  clipped action times the step size (so out-of-range actions are clipped, never amplified).

Each example costs seconds (700 batched steps with resets), so there are few of them: per task,
hypothesis' first example (every field at the low end of its range: no obstacles, the finest
tolerance and step, the shortest episodes) and one drawn configuration, plus an explicit stress
case for ``pick`` (eight obstacles in every world, flexible mode, the APF reward, the full
observation set, the largest step); and no shrinking (a failure prints the overrides, seed and step
instead).
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import Phase, example, given, settings
from hypothesis import strategies as st

import multipick
from multipick.env.config import OBSERVATION_SETS
from multipick.env.vec_env import REWARD_TERMS
from multipick.rewards.config import OBSTACLE_REWARDS

pytestmark = pytest.mark.long

STEPS = 700  # beyond the longest episode drawn (max_steps <= 600), so every world resets by time-out too
# Worlds per batch: the step's cost hardly grows with it, the resets' cost does.
NUM_ENVS = 16
# Share of steps whose actions are scaled out of range, and share of entries set to exactly ±5.
OUT_OF_RANGE_STEPS = 0.1
SATURATED_ENTRIES = 0.02
OUT_OF_RANGE_SCALE = 5.0

FUZZ_SETTINGS = settings(
    max_examples=2, deadline=None, derandomize=True, database=None, phases=(Phase.explicit, Phase.generate)
)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Runs each fuzz test on one intra-op thread, then restores the setting.

    The batches are small (:data:`NUM_ENVS` worlds), where one thread is as fast as several and,
    unlike several, does not slow down tenfold when another process shares the cores.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# ------------------------------------------------------------------ configurations
@st.composite
def shared_overrides(draw) -> dict:
    """Overrides valid for every task: obstacles, obstacle reward, motion, tolerance, episodes, observations."""
    num_obstacles = draw(st.integers(0, 10))
    observations = draw(st.sampled_from(OBSERVATION_SETS))
    return {
        "num_obstacles": num_obstacles,
        "min_obstacles": draw(st.integers(0, num_obstacles)),
        "flexible": draw(st.booleans()),
        "flexible_fraction": draw(st.floats(0.0, 1.0)),
        "obstacle_spread": draw(st.floats(0.0, 0.15)),
        "obstacle_reward": draw(st.sampled_from(OBSTACLE_REWARDS)),
        "rho": draw(st.floats(0.01, 0.15)),
        "eps": draw(st.floats(0.001, 0.02)),
        "k_r": draw(st.floats(0.0, 0.05)),
        "k_close": draw(st.floats(0.0, 1.0)),
        "obstacle_clip": draw(st.floats(0.0, 1.0)),
        "action_step_deg": draw(st.floats(0.5, 8.0)),
        "tol": draw(st.floats(0.003, 0.05)),
        "max_steps": draw(st.integers(100, 600)),
        "observations": observations,
        "nearest_obstacles": draw(st.integers(0, 8)),
        "link_offsets": observations in ("default", "full") and draw(st.booleans()),
        "near_gaps": observations in ("default", "full") and draw(st.booleans()),
        "bunch_gaps": observations in ("default", "full") and draw(st.booleans()),
    }


@st.composite
def grid_overrides(draw) -> dict:
    """A collection box every cell of which the collector reaches: up to 4 × 4 cells of 5–10 cm."""
    return {
        "grid_rows": draw(st.integers(1, 4)),
        "grid_cols": draw(st.integers(1, 4)),
        "cell_size": draw(st.floats(0.05, 0.1)),
    }


@st.composite
def pick_overrides(draw) -> dict:
    """Overrides of the ``pick`` task."""
    return draw(shared_overrides())


@st.composite
def dual_overrides(draw) -> dict:
    """Overrides of the ``dual`` task: also the grid, bunches (at most one per cell) and the hold rule."""
    overrides = {**draw(shared_overrides()), **draw(grid_overrides())}
    cells = overrides["grid_rows"] * overrides["grid_cols"]
    overrides["num_bunches"] = draw(st.integers(1, min(4, cells)))
    overrides["cut_requires_hold"] = draw(st.booleans())
    return overrides


@st.composite
def collect_overrides(draw) -> dict:
    """Overrides of the ``collect`` task (one bunch per episode)."""
    return {**draw(shared_overrides()), **draw(grid_overrides())}


# ------------------------------------------------------------------ driving the worlds
def _random_actions(env, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Actions for every agent, (B, n_joints): uniform in [-1, 1], sometimes out of range.

    Args:
        env: The batched environment.
        generator: Stream of the actions.
    """
    shape = (env.num_envs, env.action_dim)
    actions = {}
    for agent in env.agents:
        action = torch.rand(shape, generator=generator) * 2.0 - 1.0
        if float(torch.rand((), generator=generator)) < OUT_OF_RANGE_STEPS:
            action = action * OUT_OF_RANGE_SCALE
        saturated = torch.rand(shape, generator=generator) < SATURATED_ENTRIES
        sign = torch.where(torch.rand(shape, generator=generator) < 0.5, -1.0, 1.0)
        actions[agent] = torch.where(saturated, OUT_OF_RANGE_SCALE * sign, action)
    return actions


def _non_finite(named: dict[str, torch.Tensor]) -> list[str]:
    """Names of the tensors holding a NaN or an infinity."""
    return [name for name, value in named.items() if not bool(torch.isfinite(value).all())]


def _step_outputs(env, obs: dict, rewards: dict, infos: dict) -> dict[str, torch.Tensor]:
    """Every number a step hands out, by name: observations, rewards, reward terms, the critic's
    state and the statistics of the episodes ending now."""
    outputs = {"critic": env.critic_state()}
    for agent in env.agents:
        outputs[f"obs[{agent}]"] = obs[agent]
        outputs[f"reward[{agent}]"] = rewards[agent]
        for name in REWARD_TERMS:
            outputs[f"{name}[{agent}]"] = infos[agent]["reward_terms"][name]
        episode = infos[agent].get("episode")
        if episode is not None:
            done = episode["done"]
            outputs[f"episode path_length[{agent}]"] = episode["path_length"][done]
            for name in ("steps", *REWARD_TERMS):
                outputs[f"episode {name}[{agent}]"] = episode[name][done].float()
    return outputs


def _drive_and_check(task: str, overrides: dict, num_envs: int, seed: int) -> None:
    """Steps a batch of worlds :data:`STEPS` times with random actions, checking every step.

    The checks of a step are combined into one flag (one synchronisation per step); only when it
    fails are they taken apart to say which one failed.

    Args:
        task: Task name.
        overrides: Task config fields by name.
        num_envs: Worlds in the batch.
        seed: Seed of the worlds and of the actions.
    """
    env = multipick.make_vec_env(task, num_envs=num_envs, seed=seed, **overrides)
    world = env.world
    generator = torch.Generator().manual_seed(seed)
    step_size = math.radians(overrides["action_step_deg"])
    lower, upper = world.joint_lower, world.joint_upper  # (A, n)
    max_steps = overrides["max_steps"]
    where = f"task={task!r}, num_envs={num_envs}, seed={seed}, overrides={overrides!r}"
    obs, _ = env.reset()
    assert not _non_finite({f"reset obs[{a}]": obs[a] for a in env.agents} | {"critic": env.critic_state()}), where

    for step in range(STEPS):
        q_before = world.q.clone()
        actions = _random_actions(env, generator)
        obs, rewards, terminations, truncations, infos = env.step(actions)
        outputs = _step_outputs(env, obs, rewards, infos)

        # Every output finite, the critic's state included; no episode longer than its limit
        finite = torch.isfinite(torch.cat([value.reshape(-1) for value in outputs.values()])).all()
        episode_steps = [value for name, value in outputs.items() if name.startswith("episode steps")]
        within_episode_limit = torch.cat(episode_steps).le(max_steps).all() if episode_steps else torch.tensor(True)

        # The terms sum to the reward
        term_rows = [[infos[agent]["reward_terms"][name] for name in REWARD_TERMS] for agent in env.agents]
        terms = torch.stack([torch.stack(row, -1) for row in term_rows], 1)  # (B, A, T)
        reward = torch.stack([rewards[a] for a in env.agents], 1)  # (B, A)
        terms_sum = (terms.sum(-1) - reward).abs().le(1e-5).all()

        # Joints inside their limits; worlds that did not reset moved by the clipped action times the step
        inside_limits = ((world.q >= lower) & (world.q <= upper)).all()
        kept = ~(terminations[env.agents[0]] | truncations[env.agents[0]])
        clipped = torch.stack([actions[a] for a in env.agents], dim=1).clamp(-1.0, 1.0)
        expected = torch.maximum(torch.minimum(q_before + clipped * step_size, upper), lower)
        moved = (world.q - q_before)[kept]
        clipped_move = (world.q - expected)[kept].abs().le(1e-5).all() & moved.abs().le(step_size + 1e-5).all()

        checks = torch.stack((finite, within_episode_limit, terms_sum, inside_limits, clipped_move))
        if not bool(checks.all()):
            names = ("finite outputs", "episode step limit", "terms sum to the reward", "joint limits", "clipped move")
            failed = [name for name, ok in zip(names, checks.tolist()) if not ok]
            raise AssertionError(f"{failed} failed (non-finite: {_non_finite(outputs)}) at {where}, step={step}")


# ------------------------------------------------------------------ the fuzz tests
@FUZZ_SETTINGS
@given(overrides=pick_overrides(), num_envs=st.just(NUM_ENVS), seed=st.integers(0, 2**16))
@example(
    overrides={
        "num_obstacles": 8, "min_obstacles": 8, "flexible": True, "flexible_fraction": 0.5, "obstacle_spread": 0.0,
        "obstacle_reward": "apf", "rho": 0.15, "eps": 0.001, "k_r": 0.05, "obstacle_clip": 1.0,
        "action_step_deg": 8.0, "tol": 0.003, "max_steps": 100, "observations": "full", "nearest_obstacles": 8,
    },
    num_envs=16,
    seed=0,
)  # fmt: skip
def test_pick_worlds_stay_finite_under_random_actions(overrides, num_envs, seed):
    _drive_and_check("pick", overrides, num_envs, seed)


@FUZZ_SETTINGS
@given(overrides=dual_overrides(), num_envs=st.just(NUM_ENVS), seed=st.integers(0, 2**16))
def test_dual_worlds_stay_finite_under_random_actions(overrides, num_envs, seed):
    _drive_and_check("dual", overrides, num_envs, seed)


@FUZZ_SETTINGS
@given(overrides=collect_overrides(), num_envs=st.just(NUM_ENVS), seed=st.integers(0, 2**16))
def test_collect_worlds_stay_finite_under_random_actions(overrides, num_envs, seed):
    _drive_and_check("collect", overrides, num_envs, seed)
