"""The progress line: what an iteration shows, whether episodes ended in it or not."""

import io

import torch

from multipick.env.vec_env import REWARD_TERMS
from multipick.training.progress import Progress, iteration_stats

AGENTS = ("picker", "collector")


def record_of(episodes: int, successes: int, blocked_move_cost: float | None = None) -> dict:
    """An iteration's record from episode totals: ``episodes`` ended, ``successes`` of them placing every bunch."""
    totals = torch.zeros(5 + len(AGENTS) * (1 + len(REWARD_TERMS)))
    totals[:5] = torch.tensor([episodes, successes, 0.0, 600.0 * episodes, 2.5 * episodes])
    totals[5:7] = torch.tensor([-10.0, -20.0]) * episodes
    collision = 5 + len(AGENTS) + REWARD_TERMS.index("collision")
    totals[collision] = -5.0 * 3 * episodes  # three blocked moves of the picker per episode
    stats = iteration_stats(totals, AGENTS, 1234.0)
    if blocked_move_cost is not None:
        stats["blocked_moves"] = sum(t["collision"] for t in stats["reward_terms"].values()) / blocked_move_cost
    return {"iteration": 20, "seconds": 60.0, **stats}


def line_of(record: dict) -> str:
    stream = io.StringIO()
    Progress(stream, every=1).update(record, 40, None)
    return stream.getvalue()


def test_an_iteration_shows_success_contacts_rewards_and_speed():
    line = line_of(record_of(episodes=4, successes=3))
    assert "it 20/40" in line and "success  75.0%" in line and "collision   0.0%" in line
    assert "picker -10.00 collector -20.00" in line and "placed 2.50" in line and "1,234 env-steps/s" in line


def test_a_blocking_run_shows_the_moves_blocked_instead_of_collisions():
    line = line_of(record_of(episodes=2, successes=1, blocked_move_cost=-5.0))
    assert "blocked   3.0" in line and "collision" not in line


def test_an_iteration_in_which_no_episode_ended_says_so_instead_of_nan():
    line = line_of(record_of(episodes=0, successes=0, blocked_move_cost=-5.0))
    assert "no episode ended in this iteration" in line and "nan" not in line
    assert "1,234 env-steps/s" in line and "it 20/40" in line
