"""The progress line: what an iteration shows, whether episodes ended in it or not."""

import io

import torch

from multipick.env.vec_env import REWARD_TERMS
from multipick.training.agent_rows import EPISODE_COUNTS
from multipick.training.progress import Progress, iteration_stats

AGENTS = ("picker", "collector")


def record_of(episodes: int, successes: int, blocking: bool = False) -> dict:
    """An iteration's record from episode totals: ``episodes`` ended, ``successes`` of them placing every bunch,
    each with three moves blocked (of which the collision term paid only a ramp's fifth)."""
    counts = len(EPISODE_COUNTS)
    totals = torch.zeros(counts + len(AGENTS) * (1 + len(REWARD_TERMS)))
    totals[:counts] = torch.tensor([episodes, successes, 0.0, 600.0 * episodes, 2.5 * episodes, 3.0 * episodes])
    totals[counts : counts + 2] = torch.tensor([-10.0, -20.0]) * episodes
    collision = counts + len(AGENTS) + REWARD_TERMS.index("collision")
    totals[collision] = -5.0 * 3 * episodes / 5  # the picker's three blocked moves at a fifth of a cost of 5
    stats = iteration_stats(totals, AGENTS, 1234.0, blocking)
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
    record = record_of(episodes=2, successes=1, blocking=True)
    assert record["blocked_moves"] == 3.0 and record["reward_terms"]["picker"]["collision"] == -3.0
    assert record["reward"] == {"picker": -10.0, "collector": -20.0}
    line = line_of(record)
    assert "blocked   3.0" in line and "collision" not in line  # counted, whatever share of their cost was paid
    assert "blocked_moves" not in record_of(episodes=2, successes=1)


def test_an_iteration_in_which_no_episode_ended_says_so_instead_of_nan():
    line = line_of(record_of(episodes=0, successes=0, blocking=True))
    assert "no episode ended in this iteration" in line and "nan" not in line
    assert "1,234 env-steps/s" in line and "it 20/40" in line


def test_the_time_left_counts_the_later_phases_of_the_budget():
    import time

    stream = io.StringIO()
    Progress(stream, every=1, later_seconds=900.0).update(record_of(episodes=1, successes=1), None, time.monotonic() + 60.0)
    assert "0:16:00 left" in stream.getvalue() or "0:15:59 left" in stream.getvalue()  # its own minute and 15 later
